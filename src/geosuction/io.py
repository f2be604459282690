"""Disk I/O: the frame ``.npz`` schema, result JSON and PNGs, all written atomically.

This is the only core module that touches the file system.

Frame schema (``docs/conventions.md`` has the full table):

==================== ================= ==========================================
key                  shape, dtype      meaning
==================== ================= ==========================================
``rgb``              (H, W, 3) uint8   colour registered to the depth grid
``depth``            (H, W) float      metres; NaN, inf, <= 0 are invalid
``depth_raw``        (H, W) uint16     instead of ``depth``: raw units ...
``depth_scale``      () float          ... times this many metres per unit (0.001
                                       for mm; Open3D's depth_scale is the inverse:
                                       store that as ``depth_units_per_m``)
``K``                (3, 3) float      pinhole intrinsics of the grid
``masks``            (N, H, W) bool    optional instance masks
``labels``           (N,) str          optional, one per mask
``cam2base``         (4, 4) float      optional camera pose in the robot base
``timestamp_s``      () float          optional capture time, seconds
``meta``             () str            optional JSON provenance
``depth_ref``        (H, W) float      optional reference depth, metres, 0 = not
                                       measured (``depth_opaque_ref`` also read)
``depth_background`` (H, W) float      optional depth of the empty scene, metres,
                                       0 = not measured (offline segmentation)
==================== ================= ==========================================

Any other key is kept out of the frame and named in ``frame.meta["ignored_keys"]``.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import stat
import struct
import types
import warnings
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Literal, Mapping, cast

import numpy as np

from .frame import Frame, Intrinsics, check_depth_scale

__all__ = [
    "read_frame",
    "write_frame",
    "write_json",
    "write_png",
    "write_bytes",
    "atomic_path",
    "check_output_paths",
    "FRAME_KEYS",
    "frame_to_arrays",
    "DEFAULT_MAX_PIXELS",
    "DEFAULT_MAX_BYTES",
    "DEFAULT_MAX_MASKS",
    "DEFAULT_MAX_EXPANSION",
    "DEFAULT_MAX_MASK_COVER",
    "PEAK_BYTES_PER_PIXEL",
    "WORK_FLOOR_BYTES",
]

#: RealSense recordings (rosbag2 ``.db3``, ROS 1 ``.bag``): the one list every reader,
#: lister and command uses.
RECORDING_SUFFIXES = (".db3", ".bag")

FRAME_KEYS = (
    "rgb", "depth", "depth_raw", "depth_scale", "depth_units_per_m", "K", "masks", "labels",
    "cam2base", "timestamp_s", "meta", "depth_ref", "depth_opaque_ref", "depth_background",
)
#: Keys read as ``Frame.depth_ref_m`` (the second is ClearGrasp's name for it).
DEPTH_REF_KEYS = ("depth_ref", "depth_opaque_ref")

#: Largest image grid :func:`read_frame` accepts by default (pixels): a 50 MP
#: frame is larger than any RGB-D sensor's; a header declaring more is refused
#: before anything is decompressed.
DEFAULT_MAX_PIXELS = 50_000_000

#: Largest total of decompressed array bytes :func:`read_frame` reads by default.
DEFAULT_MAX_BYTES = 2 * 1024**3

#: Most instance masks :func:`read_frame` accepts by default. Each mask is an object
#: to score (milliseconds each, however small it is), so the count bounds the work
#: per frame: 10^4 masks on a 96x128 frame took over a minute.
DEFAULT_MAX_MASKS = 1000

#: How many times over the masks' bounding boxes may cover the image by default. An object
#: is scored over its bounding box, so the sum of the boxes' areas is the work of scoring
#: the masks; real masks cover the image less than once (overlapping ones twice at most).
DEFAULT_MAX_MASK_COVER = 4.0

#: Peak memory of scoring a frame, per pixel of its grid, beyond its decoded arrays
#: (``geosuction score`` measured 133-175 B/px at 4-9 MP, numba or numpy, offline segmentation
#: included, the interpreter's own ~100 MB counted in).
PEAK_BYTES_PER_PIXEL = 150

#: A frame's *work*: ``PEAK_BYTES_PER_PIXEL * H * W`` plus every decoded array (masks x H x W
#: included) plus the bool copy of integer masks. Any file may ask for this much, whatever
#: its size: a 4 MP frame, or a noise-free synthetic frame that compresses to nothing.
WORK_FLOOR_BYTES = 640 * 2**20

#: Beyond :data:`WORK_FLOOR_BYTES`, how many times its own size a file's work may be. Real
#: RGB-D frames ask for 30-70x their file (docs/reliability.md); a deflate bomb for
#: thousands. With the defaults a file under 2 MB is scored in under 1 GB.
DEFAULT_MAX_EXPANSION = 256

_NPY_MAGIC = b"\x93NUMPY"

_inflate_lib: types.ModuleType
try:  # zlib-ng inflates the same deflate streams 2-4x faster (docs/performance.md)
    from zlib_ng import zlib_ng as _inflate_lib
except ImportError:  # pragma: no cover - a core dependency; the standard library otherwise
    _inflate_lib = zlib
#: The deflate errors a read can meet (either library's).
_ZLIB_ERRORS: tuple[type[Exception], ...] = (
    (zlib.error,) if _inflate_lib is zlib else (zlib.error, _inflate_lib.error))
#: What a damaged archive raises below read_frame's own checks (one line each, exit 2).
_READ_ERRORS: tuple[type[Exception], ...] = (
    zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, EOFError, OSError,
    *_ZLIB_ERRORS)
_ZIP_LOCAL_HEADER = struct.Struct("<4s2B4HL2L2H")  # zipfile's sizeFileHeader layout


# ---------------------------------------------------------------- writing


def _umask() -> int:
    """The process umask, read without changing it where the OS allows."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)  # elsewhere: the classic read-and-restore
    os.umask(mask)
    return mask


def _new_file_mode(path: Path) -> int:
    """The mode a plain ``open(path, "w")`` would leave: an existing file keeps its
    mode, a new one gets 0666 minus the umask."""
    with contextlib.suppress(OSError):
        st = path.stat()
        if stat.S_ISREG(st.st_mode):
            return stat.S_IMODE(st.st_mode)
    return 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    On any exception the temporary file is removed and ``path`` is untouched, so
    a reader never sees a half-written output. The file ends with the
    permissions a normal write would give it (an existing file keeps its mode,
    a new one gets 0666 minus the umask), and its data is flushed to disk
    before the rename.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise ValueError(f"output directory does not exist: {directory}")
    mode = _new_file_mode(path)
    sfx = suffix if suffix is not None else path.suffix
    for attempt in range(100):
        tmp_path = directory / f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}{sfx}"
        try:
            fd = os.open(tmp_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 random collisions
        raise OSError(f"could not create a temporary file in {directory}")
    os.close(fd)
    try:
        yield tmp_path
        os.chmod(tmp_path, mode)
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    return write_bytes(path, (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode())


def write_png(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB (or (H, W) uint8 grey) image as PNG atomically."""
    import cv2

    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"image must be (H, W) or (H, W, 3) uint8, got {image.shape} {image.dtype}")
    bgr = image[..., ::-1] if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr))
    if not ok:
        raise ValueError(f"could not encode PNG for {path}")
    return write_bytes(path, buf.tobytes())


def _same_file(a: Path, b: Path) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_output_paths(
    outputs: Mapping[str, str | os.PathLike[str] | None],
    inputs: Iterable[str | os.PathLike[str]] = (),
    *,
    default_names: Mapping[str, str] | None = None,
    create_dirs: bool = True,
) -> dict[str, Path]:
    """Check where outputs will go before any work is done; return the final paths.

    Parameters
    ----------
    outputs : mapping of name -> path or None
        ``{"--out": "results.json", "--overlay": "sub/"}``; the names only
        label the messages. ``None`` entries are skipped; ``"-"`` means
        standard output and is returned as ``Path("-")`` (at most one output
        may use it).
    inputs : paths
        Files that are read: no output may be one of them (symlinks and hard
        links included).
    default_names : mapping of name -> file name, optional
        The file written inside an output given as a directory: a path ending
        in ``/`` (created if missing) or an existing directory. ``""``: the
        output is the directory itself (its files are named later); it is
        created and checked writable, and returned as it is.
    create_dirs : bool
        Create missing parent directories (default); else refuse them.

    Returns
    -------
    dict of name -> Path
        The path each output will be written to (symlinks resolved, so the
        atomic rename replaces the file the link points at).

    Raises
    ------
    ValueError
        One line naming the output and the problem: it is an input, two outputs
        share a path, a directory was given without a default file name, the
        target is not a regular file, or its directory cannot be created or
        written.
    """
    if not isinstance(outputs, Mapping):
        raise TypeError(f"outputs must be a mapping of name -> path, got {type(outputs).__name__}")
    default_names = dict(default_names or {})
    input_paths = [Path(p) for p in inputs if p is not None and os.fspath(p) != "-"]
    final: dict[str, Path] = {}
    whole_dirs: set[str] = set()
    stdout_user: str | None = None
    for name, raw in outputs.items():
        if raw is None:
            continue
        text = os.fspath(raw)
        if text == "-":
            if stdout_user is not None:
                raise ValueError(f"{stdout_user} and {name} both write to standard output ('-')")
            stdout_user = name
            final[name] = Path("-")
            continue
        if not text:
            raise ValueError(f"{name}: empty output path")
        final[name], whole_dir = _resolve_output(name, text, default_names, input_paths, final)
        if whole_dir:
            whole_dirs.add(name)
    for name, path in final.items():
        if path == Path("-"):
            continue
        directory = path if name in whole_dirs else path.parent if str(path.parent) else Path(".")
        _check_output_dir(name, directory, create_dirs)
    return final


def _resolve_output(name: str, text: str, default_names: Mapping[str, str],
                    input_paths: list[Path], final: Mapping[str, Path]) -> tuple[Path, bool]:
    """One output's final path, and whether it is a whole directory (``default_names[name]``
    is ``""``); refused when it is an input or the same file as an output in ``final``."""
    is_dir = text.endswith(("/", os.sep)) or Path(text).is_dir()
    path = Path(text)
    if is_dir:
        if name not in default_names:
            raise ValueError(f"{name}: {text} is a directory; give a file name")
        if not default_names[name]:  # "": the output is the directory itself
            if path.exists() and not path.is_dir():
                raise ValueError(f"{name}: {path} exists and is not a directory")
            return path, True
        path = path / default_names[name]
    if path.is_symlink() or path.exists():
        path = Path(os.path.realpath(path))
    if path.exists() and not path.is_file():
        raise ValueError(f"{name}: {path} exists and is not a regular file "
                         "(use '-' for standard output)")
    for inp in input_paths:
        if _same_file(path, inp):
            raise ValueError(f"{name}: {path} is an input file; refusing to write over it")
    for other, other_path in final.items():
        if other_path != Path("-") and _same_file(path, other_path):
            raise ValueError(f"{name} and {other} are the same file ({path}); give two paths")
    return path, False


def _check_output_dir(name: str, directory: Path, create_dirs: bool) -> None:
    """Create ``directory`` if missing (when ``create_dirs``) and check it is writable."""
    if not directory.is_dir():
        if not create_dirs:
            raise ValueError(f"{name}: output directory does not exist: {directory}")
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError):
            raise ValueError(f"{name}: cannot create directory {directory}: a file of "
                             "that name is in the way") from None
        except OSError as exc:
            raise ValueError(f"{name}: cannot create directory {directory} "
                             f"({exc.strerror or exc})") from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ValueError(f"{name}: cannot write in {directory} (permission denied)")


# ---------------------------------------------------------------- reading


@dataclass
class _Member:
    """One ``.npy`` member of the archive, its header parsed, its data not read."""

    key: str
    info: zipfile.ZipInfo
    shape: tuple[int, ...]
    dtype: np.dtype
    fortran: bool
    data_offset: int  # bytes of .npy header before the data

    @property
    def nbytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize


def _sniff(head: bytes) -> str:
    """Why a file that is not a zip archive cannot be a frame (one phrase)."""
    if not head:
        return "empty file, not an .npz archive"
    if head.startswith(_NPY_MAGIC):
        return "a single .npy array, not an .npz archive"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        text = None
    if text is not None and all(c.isprintable() or c in "\r\n\t" for c in text[:256]):
        first = text.strip().splitlines()[0][:40] if text.strip() else ""
        return f"a text file, not an .npz archive (it starts {first!r})"
    return "not an .npz archive (no zip signature)"


def _header(fp: Any, key: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    try:
        version = np.lib.format.read_magic(fp)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a Python 2 header: parsed all the same
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
            else:
                raise ValueError(f".npy format version {version} is not supported")
    except (zipfile.BadZipFile, zlib.error) as exc:  # the zip layer: CRC, deflate stream
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"member '{key}' is corrupt ({first})") from None
    except (ValueError, EOFError, OSError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"member '{key}' is not a valid .npy array ({first})") from None
    if dtype.hasobject:
        raise ValueError(f"'{key}' holds Python objects (dtype {dtype}): "
                         "stored with pickle, which is refused")
    if any(int(n) < 0 for n in shape):
        raise ValueError(f"'{key}' declares a negative shape {shape}")
    return tuple(int(n) for n in shape), bool(fortran), dtype


def _members(zf: zipfile.ZipFile) -> tuple[dict[str, _Member], list[str]]:
    """Headers of the schema members (no array data read) and the other keys."""
    seen: set[str] = set()
    members: dict[str, _Member] = {}
    others: list[str] = []
    for info in zf.infolist():
        name = info.filename
        key = name[:-4] if name.endswith(".npy") else name
        if key in seen:
            raise ValueError(f"member '{key}' appears twice in the archive")
        seen.add(key)
        if key not in FRAME_KEYS:
            others.append(key)
            continue
        if info.flag_bits & 0x1:
            raise ValueError(f"member '{key}' is encrypted")
        with zf.open(info) as fp:
            shape, fortran, dtype = _header(fp, key)
            offset = fp.tell()
        members[key] = _Member(key, info, shape, dtype, fortran, offset)
    return members, others


def _grid(m: _Member, what: str, max_pixels: int) -> tuple[int, int]:
    h, w = m.shape[-2:] if what == "masks" else m.shape[:2]
    if h * w > max_pixels:
        raise ValueError(f"'{m.key}' declares a {h}x{w} image ({h * w / 1e6:.1f} MP), above the "
                         f"{max_pixels / 1e6:g} MP limit (read_frame(max_pixels=...))")
    return h, w


def _check_headers(members: dict[str, _Member], max_pixels: int, max_bytes: int, *,
                   max_masks: int = DEFAULT_MAX_MASKS,
                   max_expansion: float = DEFAULT_MAX_EXPANSION,
                   file_bytes: int | None = None) -> None:
    """Every shape and dtype check that needs no array data, before any is read."""
    h, w = _check_image_headers(members, max_pixels)
    _check_other_headers(members, h, w, max_masks)
    _check_sizes(members, h * w, max_bytes, max_expansion, file_bytes)


def _check_image_headers(members: dict[str, _Member], max_pixels: int) -> tuple[int, int]:
    """The colour, depth and reference depth members: present, shaped, typed, one grid."""
    for key in ("rgb", "K"):
        if key not in members:
            raise ValueError(f"missing key '{key}'")
    if "depth" in members and "depth_raw" in members:
        raise ValueError("both 'depth' and 'depth_raw' given: keep one")
    if "depth" not in members and "depth_raw" not in members:
        raise ValueError("missing key 'depth' (or 'depth_raw' with 'depth_scale')")
    rgb = members["rgb"]
    if len(rgb.shape) != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must have shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8, got {rgb.dtype}")
    _grid(rgb, "rgb", max_pixels)
    if "depth" in members:
        d = members["depth"]
        if len(d.shape) != 2:
            raise ValueError(f"depth must have shape (H, W), got {d.shape}")
        if d.dtype.kind != "f":
            raise ValueError(f"depth must be float metres, got {d.dtype} "
                             "(store integer depth as depth_raw with depth_scale)")
    else:
        d = members["depth_raw"]
        if len(d.shape) != 2:
            raise ValueError(f"depth_raw must have shape (H, W), got {d.shape}")
        if d.dtype != np.uint16:
            raise ValueError(f"depth_raw must be uint16, got {d.dtype}")
        if "depth_scale" not in members and "depth_units_per_m" not in members:
            raise ValueError("depth_raw needs 'depth_scale' (metres per unit, 0.001 for mm) "
                             "or 'depth_units_per_m' (Open3D's depth_scale, 1000 for mm)")
    h, w = _grid(d, d.key, max_pixels)
    if h == 0 or w == 0:
        raise ValueError(f"{d.key} is empty: shape {d.shape}")
    if rgb.shape[:2] != (h, w):
        raise ValueError(f"rgb is {rgb.shape[0]}x{rgb.shape[1]} but depth is {h}x{w}")
    refs = [members[k] for k in DEPTH_REF_KEYS if k in members]
    if len(refs) > 1:
        raise ValueError("both 'depth_ref' and 'depth_opaque_ref' given: keep one")
    for ref in refs + [members[k] for k in ("depth_background",) if k in members]:
        if ref.shape != (h, w):
            raise ValueError(f"{ref.key} must have the depth's shape ({h}, {w}), got {ref.shape}")
        if ref.dtype.kind != "f":
            raise ValueError(f"{ref.key} must be float metres, got {ref.dtype}")
    return h, w


def _check_other_headers(members: dict[str, _Member], h: int, w: int, max_masks: int) -> None:
    """K, cam2base, the scalars, the masks (at most ``max_masks``) and the labels."""
    fixed = {"K": ((3, 3), "fi"), "cam2base": ((4, 4), "fi"), "depth_scale": ((), "fiu"),
             "depth_units_per_m": ((), "fiu"),
             "timestamp_s": ((), "fiu"), "meta": ((), "USfiub")}
    for key, (shape, kinds) in fixed.items():
        m = members.get(key)
        if m is None:
            continue
        if m.shape != shape:
            what = "a scalar" if shape == () else f"shape {shape}"
            raise ValueError(f"{key} must have {what}, got shape {m.shape}")
        if m.dtype.kind not in kinds:
            raise ValueError(f"{key} must be {'a scalar' if key == 'meta' else 'numeric'}, "
                             f"got {m.dtype}")
    if "masks" in members:
        m = members["masks"]
        if len(m.shape) != 3:
            raise ValueError(f"masks must have shape (N, H, W), got {m.shape}")
        if m.shape[1:] != (h, w):
            raise ValueError(f"masks have size {m.shape[1]}x{m.shape[2]} but the depth is {h}x{w}")
        if m.dtype.kind not in "biu":
            raise ValueError(f"masks must be bool (or 0/1 integers), got {m.dtype}")
        if m.shape[0] > max_masks:
            raise ValueError(f"masks declare {m.shape[0]} instance masks, above the "
                             f"{max_masks}-mask limit (each is an object to score; "
                             f"read_frame(max_masks=...))")
    if "labels" in members:
        m = members["labels"]
        if len(m.shape) != 1 or m.dtype.kind not in "US":
            raise ValueError(f"labels must be a 1-D array of str, got {m.shape} {m.dtype}")


def _check_sizes(members: dict[str, _Member], pixels: int, max_bytes: int, max_expansion: float,
                 file_bytes: int | None) -> None:
    """The byte cap, the work limit and each member's stream length against its header."""
    total = sum(m.nbytes for m in members.values())
    if total > max_bytes:
        biggest = max(members.values(), key=lambda m: m.nbytes)
        raise ValueError(f"the arrays declare {total / 2**20:.0f} MiB ('{biggest.key}' "
                         f"{biggest.shape} {biggest.dtype}: {biggest.nbytes / 2**20:.0f} MiB), "
                         f"above the {max_bytes / 2**20:.0f} MiB limit (read_frame(max_bytes=...))")
    if file_bytes is not None:
        _check_work(members, total, pixels, file_bytes, max_expansion)
    for m in members.values():
        if m.info.file_size != m.data_offset + m.nbytes:
            raise ValueError(f"member '{m.key}' holds {m.info.file_size - m.data_offset} bytes "
                             f"but its header declares {m.nbytes} ({m.shape} {m.dtype})")


def _check_work(members: dict[str, _Member], total: int, pixels: int, file_bytes: int,
                max_expansion: float) -> None:
    """Refuse a frame whose work (memory of reading and scoring it) its file cannot justify."""
    masks = members.get("masks")
    copy = int(np.prod(masks.shape)) if masks is not None and masks.dtype != np.bool_ else 0
    work = PEAK_BYTES_PER_PIXEL * pixels + total + copy
    allowed = max(float(WORK_FLOOR_BYTES), max_expansion * file_bytes)
    if work > allowed:
        n = 0 if masks is None else masks.shape[0]
        raise ValueError(
            f"scoring it needs about {work / 2**20:.0f} MiB ({pixels / 1e6:.1f} MP at "
            f"{PEAK_BYTES_PER_PIXEL} B per pixel, {total / 2**20:.0f} MiB of decoded arrays, "
            f"{n} masks) from a {file_bytes / 2**20:.2f} MiB file: above the "
            f"{WORK_FLOOR_BYTES >> 20} MiB any file may ask for and {max_expansion:g}x the "
            f"file's size (read_frame(max_expansion=...))")


def _check_mask_cover(masks: np.ndarray, max_cover: float) -> None:
    """Refuse masks whose bounding boxes cover the image more than ``max_cover`` times."""
    n, h, w = masks.shape
    if n == 0 or h * w == 0:
        return
    rows: np.ndarray = np.asarray(masks.any(axis=2))  # (N, H): the rows each mask touches
    cols: np.ndarray = np.asarray(masks.any(axis=1))  # (N, W)
    extent_r = np.where(rows.any(axis=1), h - rows[:, ::-1].argmax(axis=1) - rows.argmax(axis=1), 0)
    extent_c = np.where(cols.any(axis=1), w - cols[:, ::-1].argmax(axis=1) - cols.argmax(axis=1), 0)
    cover = float(np.dot(extent_r.astype(np.float64), extent_c)) / (h * w)
    if cover > max_cover:
        raise ValueError(f"the {n} masks' bounding boxes cover the {h}x{w} image "
                         f"{cover:.1f} times, above the {max_cover:g}x limit (each object is "
                         f"scored over its box; read_frame(max_mask_cover=...))")


def _stored_data_start(fh: Any, info: zipfile.ZipInfo) -> int:
    fh.seek(info.header_offset)
    raw = fh.read(_ZIP_LOCAL_HEADER.size)
    if len(raw) != _ZIP_LOCAL_HEADER.size or raw[:4] != b"PK\x03\x04":
        raise zipfile.BadZipFile("bad local file header")
    fields: tuple[int, ...] = _ZIP_LOCAL_HEADER.unpack(raw)
    return info.header_offset + _ZIP_LOCAL_HEADER.size + fields[10] + fields[11]


def _read_member(fh: Any, m: _Member, mapped: Any = None) -> Any:
    """The member's array, read once into its final buffer, never past its declared size.

    Stored (uncompressed) members are read straight from the file into the
    array (or, with ``mapped``, are a copy-on-write view of the mapped file:
    no copy, no CRC). A deflated member's raw stream is read and a callable
    returned that inflates it (:func:`_inflate_member`), in one call with an
    output limit of its declared size, so a stream that holds more is refused
    without inflating the rest. The zip CRC is checked on everything read.
    """
    n = m.nbytes
    order: Literal["C", "F"] = "F" if m.fortran else "C"
    start = _stored_data_start(fh, m.info)
    if m.info.compress_type == zipfile.ZIP_STORED:
        if mapped is not None:
            if start + m.data_offset + n > len(mapped):
                raise ValueError(f"member '{m.key}' is truncated")
            flat = np.frombuffer(mapped, dtype=m.dtype, count=math.prod(m.shape),
                                 offset=start + m.data_offset)
            return flat.reshape(m.shape, order=order)
        arr = np.empty(m.shape, dtype=m.dtype, order=order)
        fh.seek(start)
        header = fh.read(m.data_offset)
        # .data, not memoryview(...): numpy types ndarray as a Buffer only on Python >= 3.12
        buf = arr.reshape(-1, order="A").view(np.uint8).data
        got = fh.readinto(buf) if n else 0
        if got != n:
            raise ValueError(f"member '{m.key}' is truncated ({got} of {n} bytes)")
        if _inflate_lib.crc32(buf, _inflate_lib.crc32(header)) != m.info.CRC:
            raise ValueError(f"member '{m.key}' is corrupt (CRC mismatch)")
        return arr
    if m.info.compress_type != zipfile.ZIP_DEFLATED:
        raise ValueError(f"member '{m.key}' uses zip compression {m.info.compress_type} "
                         "(only stored and deflated are read)")
    fh.seek(start)
    raw = fh.read(m.info.compress_size)
    if len(raw) != m.info.compress_size:
        raise ValueError(f"member '{m.key}' is truncated")
    return functools.partial(_inflate_member, raw, m)


#: Inflated in pieces of this many bytes, copied into the array as they come: the
#: array is the only large buffer touched (no whole-member bytes object, no copy of it).
_INFLATE_CHUNK = 1 << 20


def _inflate_member(raw: bytes, m: _Member) -> np.ndarray:
    """A deflated member's array from its raw stream (zlib releases the GIL: run in threads).

    Inflated piece by piece into the array's own (writable) buffer, never
    past the declared size; the CRC is accumulated over the pieces.
    """
    n = m.nbytes
    order: Literal["C", "F"] = "F" if m.fortran else "C"
    arr = np.empty(m.shape, dtype=m.dtype, order=order)
    out = arr.reshape(-1, order="A").view(np.uint8)
    inflater = _inflate_lib.decompressobj(-zlib.MAX_WBITS)
    total = m.data_offset + n  # the .npy header, then the array's bytes
    crc, got, pending = 0, 0, raw
    try:
        while got < total:
            piece = inflater.decompress(pending, min(_INFLATE_CHUNK, total - got))
            pending = inflater.unconsumed_tail
            if not piece:
                break
            crc = _inflate_lib.crc32(piece, crc)
            start = got
            got += len(piece)
            lo = max(start, m.data_offset)
            if got > lo:
                out[lo - m.data_offset : got - m.data_offset] = np.frombuffer(
                    piece, dtype=np.uint8)[lo - start :]
    except _ZLIB_ERRORS as exc:
        raise ValueError(f"member '{m.key}' is corrupt ({exc})") from None
    del raw
    if got != total:
        raise ValueError(f"member '{m.key}' is truncated ({max(got - m.data_offset, 0)} of {n} "
                         "bytes)")
    if pending or not inflater.eof:
        raise ValueError(f"member '{m.key}' holds more data than its header declares")
    if crc != m.info.CRC:
        raise ValueError(f"member '{m.key}' is corrupt (CRC mismatch)")
    return arr


#: Deflated members at least this large are inflated on worker threads, side by side.
_PARALLEL_INFLATE_BYTES = 1 << 20


def _inflate_all(arrays: dict[str, Any]) -> dict[str, np.ndarray]:
    """Run the pending inflations; the large ones side by side (zlib and crc32 drop the GIL).

    The first error in member order is raised, as a serial read would.
    """
    pending = [k for k, v in arrays.items() if callable(v)]
    big = [k for k in pending if arrays[k].args[1].nbytes >= _PARALLEL_INFLATE_BYTES]
    futures: dict[str, Any] = {}
    if len(big) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=min(len(big), os.cpu_count() or 1)) as pool:
            futures = {k: pool.submit(arrays[k]) for k in big}
            for k in futures:
                futures[k].exception()  # wait for all before raising any
    out: dict[str, np.ndarray] = {}
    for k, v in arrays.items():
        if k in futures:
            out[k] = futures[k].result()
        elif callable(v):
            out[k] = v()
        else:
            out[k] = v
    return out


def read_frame(
    path: str | os.PathLike[str],
    *,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    max_bytes: int = DEFAULT_MAX_BYTES,
    mmap: bool = False,
    rgb: bool = True,
    max_masks: int = DEFAULT_MAX_MASKS,
    max_expansion: float = DEFAULT_MAX_EXPANSION,
    max_mask_cover: float = DEFAULT_MAX_MASK_COVER,
) -> Frame:
    """Read a frame ``.npz`` (see the module docstring for the schema).

    Every member's ``.npy`` header (shape, dtype) is checked before any array
    data is decompressed: an image above ``max_pixels`` pixels, arrays above
    ``max_bytes`` bytes in total, more than ``max_masks`` masks, a frame
    whose work (:data:`PEAK_BYTES_PER_PIXEL` x H x W plus every decoded
    array, masks x H x W included) is above both
    :data:`WORK_FLOOR_BYTES` (640 MiB) and ``max_expansion`` times the
    file's size, a member whose stream does not match its header, a wrong
    shape or dtype, mismatched sizes are refused without inflating anything
    large (a deflate bomb costs its header, not its payload). Members that
    are not part of the schema are never read. With the defaults a file
    under 2 MB is read and scored in under 1 GB (docs/reliability.md).

    Parameters
    ----------
    path : path-like
    max_pixels : int
        Largest image grid (H * W) accepted; default 50 MP.
    max_bytes : int
        Largest total of array bytes read; default 2 GiB.
    max_masks : int
        Most instance masks (``masks.shape[0]``) accepted; default 1000. Each
        is an object to score, so this bounds the work per frame.
    max_expansion : float
        Largest ratio of a frame's work (bytes, see above) to its file's
        size, applied above :data:`WORK_FLOOR_BYTES`; default 256 (real
        frames ask for 30-70x). ``math.inf`` turns it off.
    max_mask_cover : float
        Largest sum of the masks' bounding-box areas, in images: each object
        is scored over its box, so this bounds the work of scoring the masks
        (checked once they are decoded, before scoring); default 4.
    mmap : bool
        Map the file and return its stored (uncompressed, see
        ``write_frame(compress=False)``) arrays as copy-on-write views of it:
        no copy and no CRC check, so reading costs only the validation pass
        over the depth. The file must not be truncated in place while the
        frame is used (files written by :func:`write_frame` are replaced
        atomically, never truncated). Deflated members are read as usual.
    rgb : bool
        False: the colour member is not decompressed (scoring never reads it;
        ``geosuction score`` without an overlay reads this way). Its header
        is still checked; the frame is depth-only (``has_rgb`` False, ``rgb``
        a rendering of the depth when read) and ``meta["rgb_skipped"]`` is True.

    Returns
    -------
    Frame

    Raises
    ------
    ValueError
        One line starting with the file name: a missing file or key, not an
        ``.npz`` (a text file, a bare ``.npy``), a truncated or corrupt member,
        a limit exceeded, a wrong shape or dtype, mismatched sizes, a bad
        ``K``, a depth with no valid pixel (all NaN, zero or negative) or that
        looks like millimetres stored as metres.
    """
    path = _check_read_args(path, max_pixels, max_bytes, max_masks, max_expansion,
                            max_mask_cover, mmap, rgb)
    return _read_frame_file(path, max_pixels, max_bytes, max_masks, max_expansion,
                            max_mask_cover, mmap=mmap, rgb=rgb)


def _check_read_args(path: str | os.PathLike[str], max_pixels: Any, max_bytes: Any,
                     max_masks: Any, max_expansion: Any, max_mask_cover: Any, mmap: Any,
                     rgb: Any) -> Path:
    """:func:`read_frame`'s arguments type- and range-checked; the path of an existing file."""
    for name, value in (("max_pixels", max_pixels), ("max_bytes", max_bytes)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise TypeError(f"{name} must be an int, got {value!r}")
        if value <= 0:
            raise ValueError(f"{name} must be positive, got {value}")
    if isinstance(max_masks, bool) or not isinstance(max_masks, (int, np.integer)):
        raise TypeError(f"max_masks must be an int, got {max_masks!r}")
    if max_masks < 0:
        raise ValueError(f"max_masks must be >= 0, got {max_masks}")
    for name, limit in (("max_expansion", max_expansion), ("max_mask_cover", max_mask_cover)):
        if isinstance(limit, bool) or not isinstance(limit, (int, float, np.number)):
            raise TypeError(f"{name} must be a number, got {limit!r}")
        if not limit > 0:  # NaN too
            raise ValueError(f"{name} must be positive, got {limit}")
    for name, flag in (("mmap", mmap), ("rgb", rgb)):
        if not isinstance(flag, (bool, np.bool_)):
            raise TypeError(f"{name} must be True or False, got {flag!r}")
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no such frame file: {path}" if not path.exists()
                         else f"{path.name}: not a regular file")
    return path


def _read_frame_file(path: Path, max_pixels: int, max_bytes: int, max_masks: int,
                     max_expansion: float, max_mask_cover: float, *, mmap: bool,
                     rgb: bool) -> Frame:
    """The frame in ``path`` (arguments checked); every error one line starting with its name."""
    try:
        arrays, others = _read_arrays(path, int(max_pixels), int(max_bytes), int(max_masks),
                                      float(max_expansion), mmap=mmap, rgb=rgb)
        arrays = _inflate_all(arrays)
        if "masks" in arrays:
            _check_mask_cover(arrays["masks"], float(max_mask_cover))
        return _frame_from_arrays(arrays, others, path, rgb=rgb)
    except ValueError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else "invalid frame"
        raise ValueError(msg if msg.startswith(path.name) else f"{path.name}: {msg}") from None
    except _READ_ERRORS as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{path.name}: not a readable .npz file ({first})") from None


def _read_arrays(path: Path, max_pixels: int, max_bytes: int, max_masks: int,
                 max_expansion: float, *, mmap: bool,
                 rgb: bool) -> tuple[dict[str, Any], list[str]]:
    """Every header checked, then the schema members read (deflated ones pending, see
    :func:`_read_member`; ``rgb`` False skips the colour) and the other keys."""
    with open(path, "rb") as fh:  # we own the handle: closed on every error path
        if not zipfile.is_zipfile(fh):
            fh.seek(0)
            raise ValueError(_sniff(fh.read(512)))
        fh.seek(0)
        with zipfile.ZipFile(fh) as zf:
            members, others = _members(zf)
            _check_headers(members, max_pixels, max_bytes, max_masks=max_masks,
                           max_expansion=max_expansion,
                           file_bytes=os.fstat(fh.fileno()).st_size)
            mapped = None
            if mmap and any(m.info.compress_type == zipfile.ZIP_STORED and m.nbytes
                            for m in members.values()):
                import mmap as _mmap

                mapped = _mmap.mmap(fh.fileno(), 0, access=_mmap.ACCESS_COPY)
            arrays = {k: _read_member(fh, m, mapped) for k, m in members.items()
                      if rgb or k != "rgb"}
    return arrays, others


def _no_valid_depth(depth: np.ndarray, name: str) -> str:
    n = depth.size
    nan = int(np.count_nonzero(np.isnan(depth)))
    inf = int(np.count_nonzero(np.isinf(depth)))
    zero = int(np.count_nonzero(depth == 0))
    neg = int(np.count_nonzero(depth < 0))
    for count, what in ((nan, "NaN"), (zero, "zero"), (neg, "negative"), (inf, "infinite")):
        if count == n:
            return f"{name} has no valid pixel: all {n} are {what}"
    return (f"{name} has no valid pixel (of {n}: {nan} NaN, {inf} infinite, {zero} zero, "
            f"{neg} negative)")


def _frame_from_arrays(arrays: dict[str, np.ndarray], others: list[str], path: Path, *,
                       rgb: bool = True) -> Frame:
    """Build the Frame from member arrays whose headers :func:`_check_headers` passed."""
    if "depth" in arrays:
        depth, name = arrays["depth"], "depth"
        if depth.dtype != np.float32:
            depth = depth.astype(np.float32)
    else:
        given = {k: float(arrays[k].item()) for k in ("depth_scale", "depth_units_per_m")
                 if k in arrays}
        scale = check_depth_scale(**given)
        if scale is None:  # not reached: _check_headers requires one of the two keys
            raise ValueError("depth_raw needs 'depth_scale'")
        depth, name = arrays["depth_raw"].astype(np.float32), "depth_raw*depth_scale"
        depth *= np.float32(scale)
    if not np.count_nonzero((depth > 0) & (depth < np.inf)):
        raise ValueError(_no_valid_depth(depth, name))
    h, w = depth.shape
    intrinsics = Intrinsics.from_K(arrays["K"], width=w, height=h)
    labels = None
    if "labels" in arrays:
        labels = tuple(str(x) for x in arrays["labels"])
    timestamp = float(arrays["timestamp_s"].item()) if "timestamp_s" in arrays else None
    meta: dict[str, Any] = {"source": str(path)}
    if "meta" in arrays:
        raw_meta = str(arrays["meta"].item())
        try:
            parsed = json.loads(raw_meta)
        except json.JSONDecodeError:
            parsed = {"text": raw_meta}
        meta["file_meta"] = parsed if isinstance(parsed, dict) else {"value": parsed}
    if others:
        meta["ignored_keys"] = sorted(others)
    if not rgb:
        meta["rgb_skipped"] = True
    ref = next((arrays[k] for k in DEPTH_REF_KEYS if k in arrays), None)
    return Frame(
        rgb=arrays["rgb"] if rgb else cast(Any, None),  # None: a depth-only frame
        depth_m=depth,
        intrinsics=intrinsics,
        masks=arrays.get("masks"),
        labels=labels,
        cam2base=arrays.get("cam2base"),
        timestamp_s=timestamp,
        meta=meta,
        depth_ref_m=None if ref is None else ref.astype(np.float32, copy=False),
        depth_background_m=(arrays["depth_background"].astype(np.float32, copy=False)
                            if "depth_background" in arrays else None),
    )


def frame_to_arrays(frame: Frame) -> dict[str, np.ndarray | np.float64]:
    """The ``.npz`` members that :func:`write_frame` stores for ``frame``."""
    arrays: dict[str, np.ndarray | np.float64] = {
        "rgb": frame.rgb,
        "depth": frame.depth_m.astype(np.float32, copy=False),
        "K": frame.intrinsics.K,
    }
    if frame.masks is not None:
        arrays["masks"] = frame.masks
    if frame.labels is not None:
        arrays["labels"] = np.asarray(frame.labels, dtype=str)
    if frame.cam2base is not None:
        arrays["cam2base"] = frame.cam2base
    if frame.timestamp_s is not None:
        arrays["timestamp_s"] = np.float64(frame.timestamp_s)
    if frame.depth_ref_m is not None:
        arrays["depth_ref"] = frame.depth_ref_m.astype(np.float32, copy=False)
    if frame.depth_background_m is not None:
        arrays["depth_background"] = frame.depth_background_m.astype(np.float32, copy=False)
    meta = {k: v for k, v in frame.meta.items() if k not in ("source", "ignored_keys")}
    if meta:
        arrays["meta"] = np.asarray(json.dumps(meta, default=str))
    return arrays


def write_frame(
    path: str | os.PathLike[str], frame: Frame, extra: dict[str, np.ndarray] | None = None,
    *, compress: bool = True,
) -> Path:
    """Write ``frame`` to an ``.npz`` atomically; returns the path.

    ``compress=False`` stores the arrays uncompressed: a larger file that
    :func:`read_frame` reads several times faster (with ``mmap=True``, without
    copying).

    ``extra`` arrays (ground truth, say) are stored beside the schema keys;
    :func:`read_frame` ignores them and names them in ``meta["ignored_keys"]``.

    Raises
    ------
    TypeError
        ``frame`` is not a :class:`~geosuction.frame.Frame` (``None`` included),
        ``path`` is not a str or path, ``extra`` is not a mapping.
    ValueError
        ``path`` is a directory (or ends in a separator), an ``extra`` key
        clashes with a frame key, an array has dtype object.
    OSError
        The file cannot be written (permissions, a full disk); nothing is left
        behind (the write is atomic).
    """
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    if not isinstance(frame, Frame):
        raise TypeError(f"frame must be a geosuction.Frame, got {type(frame).__name__}")
    if extra is not None and not isinstance(extra, Mapping):
        raise TypeError(f"extra must be a mapping of name -> array, got {type(extra).__name__}")
    text = os.fspath(path)
    if Path(path).is_dir() or str(text).endswith(("/", os.sep)):
        raise ValueError(f"{text} is a directory; give write_frame a file name")
    arrays = frame_to_arrays(frame)
    for key, value in (extra or {}).items():
        if key in arrays or key in FRAME_KEYS:
            raise ValueError(f"extra key {key!r} clashes with a frame key")
        arrays[key] = np.asarray(value)
    for key, array in arrays.items():
        if array.dtype == object:
            raise ValueError(f"array {key!r} has dtype object: not storable without pickle")
    # Any: the stubs' **kwds would also match savez's allow_pickle: bool
    members: Mapping[str, Any] = arrays
    with atomic_path(path, suffix=".npz") as tmp:
        (np.savez_compressed if compress else np.savez)(tmp, **members)
    return Path(path)
