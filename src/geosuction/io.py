"""Disk I/O: the frame ``.npz`` schema, result JSON and PNGs, all written atomically.

This is the only core module that touches the file system.

Frame schema (``docs/conventions.md`` has the full table):

=============== ================= ==========================================
key             shape, dtype      meaning
=============== ================= ==========================================
``rgb``         (H, W, 3) uint8   colour registered to the depth grid
``depth``       (H, W) float      metres; NaN, inf, <= 0 are invalid
``depth_raw``   (H, W) uint16     instead of ``depth``: raw units ...
``depth_scale`` () float          ... times this many metres per unit
``K``           (3, 3) float      pinhole intrinsics of the grid
``masks``       (N, H, W) bool    optional instance masks
``labels``      (N,) str          optional, one per mask
``cam2base``    (4, 4) float      optional camera pose in the robot base
``timestamp_s`` () float          optional capture time, seconds
``meta``        () str            optional JSON provenance
=============== ================= ==========================================

Any other key is kept out of the frame and named in ``frame.meta["ignored_keys"]``.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .frame import Frame, Intrinsics, check_depth

__all__ = [
    "read_frame",
    "write_frame",
    "write_json",
    "write_png",
    "write_bytes",
    "atomic_path",
    "FRAME_KEYS",
    "frame_to_arrays",
]

FRAME_KEYS = (
    "rgb", "depth", "depth_raw", "depth_scale", "K", "masks", "labels", "cam2base",
    "timestamp_s", "meta",
)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    On any exception the temporary file is removed and ``path`` is untouched, so
    a reader never sees a half-written output.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise ValueError(f"output directory does not exist: {directory}")
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=suffix if suffix is not None else path.suffix,
        dir=directory,
    )
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    return write_bytes(path, (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode())


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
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


def _scalar(data: Any, key: str, path: Path) -> Any:
    value = np.asarray(data[key])
    if value.shape != ():
        raise ValueError(f"{path.name}: '{key}' must be a scalar, got shape {value.shape}")
    return value.item()


def read_frame(path: str | os.PathLike) -> Frame:
    """Read a frame ``.npz`` (see the module docstring for the schema).

    Raises ``ValueError`` with a one-line message naming the file and key for a
    missing file or key, a wrong shape or dtype, mismatched sizes, a bad ``K``
    or a depth that looks like millimetres stored as metres.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no such frame file: {path}")
    with open(path, "rb") as fh:  # we own the handle: closed on every error path
        try:
            npz = np.load(fh, allow_pickle=False)
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise ValueError(f"{path.name}: not a readable .npz file ({exc})") from None
        except ValueError as exc:
            raise ValueError(f"{path.name}: cannot load ({exc})") from None
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise ValueError(f"{path.name}: a single .npy array, not an .npz archive")
        with npz as data:
            try:
                return _frame_from_npz(data, path)
            except ValueError as exc:
                msg = str(exc)
                raise ValueError(msg if msg.startswith(path.name) else f"{path.name}: {msg}") from None
            except (zipfile.BadZipFile, OSError, EOFError) as exc:
                raise ValueError(f"{path.name}: corrupt .npz member ({exc})") from None


def _frame_from_npz(data: Any, path: Path) -> Frame:
    keys = set(data.files)
    if "rgb" not in keys:
        raise ValueError("missing key 'rgb'")
    if "K" not in keys:
        raise ValueError("missing key 'K'")
    rgb = data["rgb"]
    if "depth" in keys:
        if "depth_raw" in keys:
            raise ValueError("both 'depth' and 'depth_raw' given: keep one")
        depth = check_depth(data["depth"], "depth")
    elif "depth_raw" in keys:
        raw = np.asarray(data["depth_raw"])
        if raw.dtype != np.uint16:
            raise ValueError(f"depth_raw must be uint16, got {raw.dtype}")
        if "depth_scale" not in keys:
            raise ValueError("depth_raw needs 'depth_scale' (metres per unit)")
        scale = float(_scalar(data, "depth_scale", path))
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"depth_scale must be a positive number of metres, got {scale}")
        depth = check_depth(raw.astype(np.float32) * np.float32(scale), "depth_raw*depth_scale")
    else:
        raise ValueError("missing key 'depth' (or 'depth_raw' with 'depth_scale')")
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must have shape (H, W, 3), got {rgb.shape}")
    if depth.ndim == 2 and rgb.shape[:2] != depth.shape:
        raise ValueError(
            f"rgb is {rgb.shape[0]}x{rgb.shape[1]} but depth is {depth.shape[0]}x{depth.shape[1]}"
        )
    intrinsics = Intrinsics.from_K(data["K"], width=depth.shape[1], height=depth.shape[0])
    masks = data["masks"] if "masks" in keys else None
    labels = None
    if "labels" in keys:
        raw_labels = np.asarray(data["labels"])
        if raw_labels.ndim != 1 or raw_labels.dtype.kind not in "US":
            raise ValueError(f"labels must be a 1-D array of str, got {raw_labels.shape} {raw_labels.dtype}")
        labels = tuple(str(x) for x in raw_labels)
    cam2base = data["cam2base"] if "cam2base" in keys else None
    timestamp = float(_scalar(data, "timestamp_s", path)) if "timestamp_s" in keys else None
    meta: dict[str, Any] = {"source": str(path)}
    if "meta" in keys:
        raw_meta = _scalar(data, "meta", path)
        try:
            parsed = json.loads(str(raw_meta))
        except json.JSONDecodeError:
            parsed = {"text": str(raw_meta)}
        meta["file_meta"] = parsed if isinstance(parsed, dict) else {"value": parsed}
    ignored = sorted(keys - set(FRAME_KEYS))
    if ignored:
        meta["ignored_keys"] = ignored
    return Frame(
        rgb=rgb,
        depth_m=depth,
        intrinsics=intrinsics,
        masks=masks,
        labels=labels,
        cam2base=cam2base,
        timestamp_s=timestamp,
        meta=meta,
    )


def frame_to_arrays(frame: Frame) -> dict[str, np.ndarray]:
    """The ``.npz`` members that :func:`write_frame` stores for ``frame``."""
    arrays: dict[str, np.ndarray] = {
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
    meta = {k: v for k, v in frame.meta.items() if k not in ("source", "ignored_keys")}
    if meta:
        arrays["meta"] = np.asarray(json.dumps(meta, default=str))
    return arrays


def write_frame(
    path: str | os.PathLike, frame: Frame, extra: dict[str, np.ndarray] | None = None
) -> Path:
    """Write ``frame`` to a compressed ``.npz`` atomically; returns the path.

    ``extra`` arrays (ground truth, say) are stored beside the schema keys;
    :func:`read_frame` ignores them and names them in ``meta["ignored_keys"]``.
    """
    arrays = frame_to_arrays(frame)
    for key, value in (extra or {}).items():
        if key in arrays or key in FRAME_KEYS:
            raise ValueError(f"extra key {key!r} clashes with a frame key")
        arrays[key] = np.asarray(value)
    for key, value in arrays.items():
        if value.dtype == object:
            raise ValueError(f"array {key!r} has dtype object: not storable without pickle")
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)
    return Path(path)
