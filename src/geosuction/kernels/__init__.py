"""The hot loops, compiled (numba) or numpy/OpenCV, chosen in one place.

Every kernel has two implementations with one signature: a numba function
in :mod:`~geosuction.kernels._numba` and its numpy/OpenCV reference in
:mod:`~geosuction.kernels._numpy`, which give the same results to rounding
(``tests/test_kernels.py``). The functions of this module are what the rest
of geosuction calls; none of it asks which backend runs.

Which backend runs is decided by :func:`choose`, from ``GEOSUCTION_KERNELS``
(``auto``, the default; ``numba``; ``numpy``) and, under ``auto``, from the
size of the work: loading numba and a kernel from its cache costs more than
a small frame's whole scoring (docs/performance.md), so a call of fewer than
:func:`break_even_px` object pixels (it depends on the method's kernels)
runs the references and loads nothing.
The decision depends on the call alone (never on what this process loaded
before), so a frame gets the same result in every process. ``score_frame``
makes it once per frame with :func:`session`; a call outside a session uses
the compiled kernels when numba is there (``auto``, ``numba``). Each
compiled kernel is loaded on first use (``import geosuction`` never imports
numba), and :func:`session` loads the ones a frame needs up front, so
``--profile`` books the loading to its own stage, ``kernels[numba]`` (or
``kernels[numpy]``, nothing loaded).

>>> from geosuction import kernels
>>> kernels.choose(work_px=100).backend
'numpy'
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import importlib.util
import logging
import math
import os
import threading
import time
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from . import _numpy

__all__ = [
    "ENV",
    "FRAME_KERNELS",
    "KERNEL_NAMES",
    "LOAD_MS",
    "SAVES_NS_PER_PX",
    "Choice",
    "backend",
    "break_even_px",
    "choose",
    "compile_seconds",
    "cone_approaches",
    "disk_average",
    "disk_coverage",
    "failure",
    "gather_relative",
    "load_seconds",
    "normal_spread",
    "plane_counts",
    "plane_refine",
    "ransac_planes",
    "row_spans",
    "session",
    "smallest_eigenvectors",
    "sobel_normals",
    "tilt_scores",
    "window_moments",
    "window_planes",
]

#: Environment variable choosing the backend: ``auto`` (default: compiled
#: for a frame big enough to repay loading, :func:`choose`), ``numba``
#: (compiled whenever numba loads) or ``numpy`` (the references, always).
ENV = "GEOSUCTION_KERNELS"

#: The kernels, by name (each in both backends).
KERNEL_NAMES = ("box_planes_at", "cone_approaches", "disk_average", "disk_planes_at",
                "plane_counts", "plane_refine", "ransac_planes", "sobel_normals", "spread_at",
                "tilt_scores", "window_sums_at")

#: The kernels every frame's scoring calls (support plane, cup support and
#: footprint, cup planes, tilt): :func:`session` loads them up front.
FRAME_KERNELS = ("plane_counts", "plane_refine", "disk_average", "disk_planes_at", "tilt_scores")

#: Under ``auto``: what each compiled kernel saves over its reference, in
#: nanoseconds per object pixel of a frame, and what loading costs: numba's
#: import and start-up (``"start"``) and each kernel's cache load
#: (``"per_kernel"``), milliseconds. Measured on the reference machine
#: (docs/performance.md, "The one-shot path"); a frame runs compiled when the
#: saving beats the loading (:func:`break_even_px`).
SAVES_NS_PER_PX = {
    "box_planes_at": 620.0, "cone_approaches": 0.0, "disk_average": 100.0,
    "disk_planes_at": 200.0, "plane_counts": 50.0, "plane_refine": 20.0,
    "ransac_planes": 4080.0, "sobel_normals": 200.0, "spread_at": 190.0, "tilt_scores": 80.0,
    "window_sums_at": 0.0,
}
LOAD_MS = {"start": 700.0, "per_kernel": 25.0}

smallest_eigenvectors = _numpy.smallest_eigenvectors
window_moments = _numpy.window_moments
gather_relative = _numpy.gather_relative  # numpy only; cloud re-exports it

logger = logging.getLogger(__name__)
_lock = threading.Lock()
_state: dict[str, Any] = {"module": None, "failed": None, "import_s": None, "installed": None}
_loaded: dict[str, Any] = {}
_load_s: dict[str, float] = {}


@dataclass(frozen=True)
class Choice:
    """Which backend a call runs, and why.

    Attributes
    ----------
    backend : {"numba", "numpy"}
    reason : str
        One line: the setting, the missing numba, or the work against the threshold.
    """

    backend: str
    reason: str


@dataclass
class _Session:
    choice: Choice
    load_ms: float = 0.0
    loaded: list[str] = field(default_factory=list)


_current: contextvars.ContextVar[_Session | None] = contextvars.ContextVar(
    "geosuction_kernels_session", default=None)


def _mode() -> str:
    mode = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if mode not in ("auto", "numba", "numpy"):
        raise ValueError(f"{ENV} must be 'auto', 'numba' or 'numpy', got {mode!r}")
    return mode


def _numba_installed() -> bool:
    """Whether numba can be imported (looked up once; a failed load says no from then on)."""
    if _state["failed"] is not None:
        return False
    if _state.get("installed") is None:
        try:
            _state["installed"] = importlib.util.find_spec("numba") is not None
        except (ImportError, ValueError):  # sys.modules["numba"] = None, a broken install
            _state["installed"] = False
    return bool(_state["installed"])


def break_even_px(kernels: Iterable[str] = ()) -> int:
    """Object pixels from which loading :data:`FRAME_KERNELS` and ``kernels`` pays in one frame.

    ``LOAD_MS`` over the sum of their :data:`SAVES_NS_PER_PX`.
    """
    names = tuple(dict.fromkeys((*FRAME_KERNELS, *kernels)))
    cost_ms = LOAD_MS["start"] + LOAD_MS["per_kernel"] * len(names)
    rate = sum(SAVES_NS_PER_PX.get(n, 0.0) for n in names)
    return math.ceil(cost_ms * 1e6 / rate) if rate > 0 else 2**62


def choose(work_px: int | None = None, also: Iterable[str] = ()) -> Choice:
    """The backend for a call of ``work_px`` object pixels (None: not sized), and why.

    The one decision. ``GEOSUCTION_KERNELS=numpy`` or no usable numba give
    the references; ``numba`` the compiled kernels; ``auto`` (the default)
    the compiled kernels for a call of unknown size or of at least
    :func:`break_even_px` pixels for the :data:`FRAME_KERNELS` and the
    kernels in ``also`` (a method's), else the references: below that,
    loading the kernels costs more than they save. It depends on the
    arguments and the environment only, never on what this process loaded
    before. Nothing is imported or loaded here.
    """
    mode = _mode()
    if mode == "numpy":
        return Choice("numpy", f"{ENV}=numpy")
    if not _numba_installed():
        why = _state["failed"] or "numba is not installed"
        return Choice("numpy", f"no compiled kernels ({why})")
    if mode == "numba":
        return Choice("numba", f"{ENV}=numba")
    if work_px is None:
        return Choice("numba", "compiled kernels (a call outside score_frame is not sized)")
    need = break_even_px(also)
    if work_px < need:
        return Choice("numpy", f"{work_px} object pixels < {need}: loading the compiled "
                               "kernels would cost more than they save")
    return Choice("numba", f"{work_px} object pixels >= {need}: the compiled kernels repay "
                           "their loading")


@contextlib.contextmanager
def session(work_px: int | None = None, *, also: Iterable[str] = (),
            timings: dict[str, float] | None = None) -> Iterator[Choice]:
    """Run the kernel calls of one piece of work (a frame) on one backend.

    The backend is :func:`choose`'s for ``work_px``; with the compiled
    backend the :data:`FRAME_KERNELS` and the kernels named in ``also`` (a
    method's, :attr:`geosuction.methods.base.Method.kernels`) are loaded on
    entry, any other on first use, and the milliseconds that took go to
    ``timings["kernels[numba]"]`` (or ``"kernels[numpy]"``, 0.0: nothing
    loaded), so ``--profile`` shows the choice and the loading as one stage;
    the choice and its reason are logged at INFO (``-v``). Threads started
    inside see the session when they run in a copy of this context
    (``contextvars.copy_context().run``).

    >>> with session(work_px=100) as choice:
    ...     choice.backend
    'numpy'
    """
    choice = choose(work_px, also)
    t = time.perf_counter()
    if choice.backend == "numba":
        for name in dict.fromkeys((*FRAME_KERNELS, *also)):
            if _get(name) is None:  # broken numba: warned once, the references run
                choice = Choice("numpy", f"no compiled kernels ({_state['failed']})")
                break
    load_ms = (time.perf_counter() - t) * 1e3
    if timings is not None:  # the stage names the backend: --profile shows the choice
        timings[f"kernels[{choice.backend}]"] = load_ms
    logger.info("kernels: %s (%s); loading took %.0f ms", choice.backend, choice.reason, load_ms)
    token = _current.set(_Session(choice, load_ms))
    try:
        yield choice
    finally:
        _current.reset(token)


def _active() -> Choice:
    s = _current.get()
    return s.choice if s is not None else choose()


def _module() -> ModuleType | None:
    """The numba module (imported once), or None when numba is missing or broken."""
    if _state["module"] is not None or _state["failed"] is not None:
        done: ModuleType | None = _state["module"]
        return done
    with _lock:
        if _state["module"] is None and _state["failed"] is None:
            t = time.perf_counter()
            try:
                from . import _numba
            except ImportError as exc:  # not installed: the references, silently
                _state["failed"] = f"{type(exc).__name__}: {exc}"
            except Exception as exc:  # noqa: BLE001 - installed but broken: say so, once
                _fail(exc)
            else:
                _state["module"] = _numba
                _state["import_s"] = time.perf_counter() - t
    module: ModuleType | None = _state["module"]
    return module


def _fail(exc: BaseException) -> None:
    first = str(exc).splitlines()[0] if str(exc) else ""
    _state["failed"] = f"{type(exc).__name__}: {first}"
    warnings.warn(f"geosuction.kernels: the numba kernels failed to load ({_state['failed']}); "
                  "using the numpy reference implementations", RuntimeWarning, stacklevel=4)


def _get(name: str) -> Any:
    """The compiled kernel ``name`` (loaded once per process), or None."""
    fn = _loaded.get(name)
    if fn is not None:
        return fn
    nb = _module()
    if nb is None:
        return None
    with _lock:
        if name not in _loaded and _state["failed"] is None:
            if not _cache_is_warm(name):
                logger.warning("compiling geosuction's numba kernel %s: once, a few seconds; "
                               "later runs load it from the cache", name)
            try:
                _loaded[name], _load_s[name] = nb.load(name)
            except Exception as exc:  # noqa: BLE001 - a compile or LLVM failure
                _fail(exc)
    return _loaded.get(name)


def _impl(name: str) -> Any:
    """The implementation of kernel ``name`` the active choice runs."""
    if _active().backend == "numba":
        fn = _get(name)
        if fn is not None:
            return fn
    return getattr(_numpy, name)


def _cache_is_warm(name: str = "*") -> bool:
    """Whether numba's cache holds kernel ``name`` (beside the module, or in NUMBA_CACHE_DIR)."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    # numba caches in NUMBA_CACHE_DIR when it is set, else beside the module (or,
    # where that is not writable, in a user cache this check does not look at).
    places = [Path(env)] if env else [Path(__file__).with_name("__pycache__")]
    for place in places:
        try:
            if next(place.rglob(f"_numba.{name}-*.nbi"), None) is not None:
                return True
        except OSError:
            continue
    return False


def backend() -> str:
    """``"numba"`` when a call made now (outside a session: unsized) runs compiled, else ``"numpy"``.

    With the compiled backend this loads one small kernel, so a numba that
    is installed but broken shows here (one ``RuntimeWarning``).
    """
    if _active().backend == "numba" and _get("cone_approaches") is not None:
        return "numba"
    return "numpy"


def failure() -> str | None:
    """Why the compiled kernels cannot be used (None when they can, or were not tried)."""
    if _mode() != "numpy":
        _module()
    why: str | None = _state["failed"]
    return why


def load_seconds() -> dict[str, float]:
    """Seconds each step of loading took in this process: ``"import"`` (numba) and each kernel."""
    out = {} if _state["import_s"] is None else {"import": _state["import_s"]}
    out.update(_load_s)
    return out


def compile_seconds() -> float | None:
    """Total seconds this process spent importing numba and loading kernels, or None (none loaded)."""
    steps = load_seconds()
    return sum(steps.values()) if steps else None


# ---------------------------------------------------------------------------
# The rules for when a compiled kernel applies, and the calls.


@functools.lru_cache(maxsize=64)
def _spans_cached(shape: tuple[int, int], data: bytes) -> tuple[np.ndarray, np.ndarray] | None:
    k = np.frombuffer(data, dtype=np.float64).reshape(shape)
    if k.shape[0] != k.shape[1] or k.shape[0] % 2 == 0 or not np.all((k == 0) | (k == 1)):
        return None
    half = k.shape[1] // 2
    lo = np.full(k.shape[0], 1, dtype=np.int64)
    hi = np.zeros(k.shape[0], dtype=np.int64)
    for i, row in enumerate(k != 0):
        idx = np.flatnonzero(row)
        if idx.size == 0:
            continue
        if idx[-1] - idx[0] + 1 != idx.size:
            return None
        lo[i], hi[i] = idx[0] - half, idx[-1] - half
    return lo, hi


def row_spans(kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Per row of a 0/1 window, the first and last column offset of its ones; None if not row-convex.

    An odd square 0/1 kernel (a disk from
    :func:`geosuction.footprint.disk_kernel`) whose rows are each one
    contiguous run of ones (or empty) is what the kernels sum with two reads
    per row; an empty row has ``lo > hi``.
    """
    k = np.asarray(kernel, dtype=np.float64)
    if k.ndim != 2:
        return None
    return _spans_cached(k.shape, k.tobytes())


def _disk_spans(kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    spans = row_spans(kernel)
    if spans is None:
        raise ValueError("kernel must be an odd square 0/1 array whose rows are single runs")
    return spans


def _c(a: np.ndarray, dtype: Any) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=dtype)


def window_planes(points: np.ndarray, valid: np.ndarray, where: np.ndarray,
                  kernel: np.ndarray | int, *, min_count: float, origin: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares plane of the valid points in a window around the ``where`` pixels.

    Parameters
    ----------
    points : (h, w, 3) float32, metres
    valid, where : (h, w) bool
    kernel : int or (k, k) 0/1 array
        An odd square side, or a footprint. Squares (a summed-area table) and
        windows whose rows are single runs (row prefix sums) are compiled;
        any other footprint runs the filtered-moments reference.
    min_count : float
        Fewer valid pixels in a window give no plane.
    origin : (3,) float64, metres
        The point the moment sums are centred on (sets only their rounding).

    Returns
    -------
    normals : (h, w, 3) float32, unit, facing the camera (zeros where not ok)
    rms : (h, w) float32, metres (inf where not ok)
    count : (h, w) float32, valid pixels of the window at the ``where``
        pixels (the references: at every pixel)
    ok : (h, w) bool
    """
    pts, val, at = _c(points, np.float32), _c(valid, bool), _c(where, bool)
    org = _c(origin, np.float64)
    if isinstance(kernel, (int, np.integer)):
        half = int(kernel) // 2
        spans = (np.full(2 * half + 1, -half, dtype=np.int64),
                 np.full(2 * half + 1, half, dtype=np.int64))
        out = _impl("box_planes_at")(pts, val, at, half, float(min_count), org)
    else:
        maybe = row_spans(kernel)
        if maybe is None:  # two runs in a row: only the filtered moments sum it
            n, r, ok, _, cnt = _numpy.window_planes(pts, val, at, kernel, min_count, org)
            return n, r, cnt, ok
        spans = maybe
        out = _impl("disk_planes_at")(pts, val, at, spans[0], spans[1], float(min_count), org)
    normals, rms, ok, degenerate, count = out
    if degenerate.any():  # no unique direction: LAPACK, as smallest_eigenvectors does
        dr, dc = np.nonzero(degenerate)
        n_d, sums = _impl("window_sums_at")(pts, val, org, spans[0], spans[1],
                                             dr.astype(np.int64), dc.astype(np.int64))
        m = sums[:, :3] / n_d[:, None]
        pairs = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
        cov = [sums[:, 3 + j] / n_d - m[:, a] * m[:, b] for j, (a, b) in enumerate(pairs)]
        n, lam = smallest_eigenvectors(*cov, return_eigenvalue=True)
        n = _numpy._orient(n, m + org)
        fin = np.all(np.isfinite(n), axis=1)
        normals[dr[fin], dc[fin]] = n[fin]
        rms[dr[fin], dc[fin]] = np.sqrt(lam[fin])
        ok[dr[fin], dc[fin]] = True
    return normals, rms, count, ok


def disk_average(score: np.ndarray, valid: np.ndarray, kernel: np.ndarray, *,
                 support: np.ndarray | None = None, where: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Masked mean of ``score`` over a disk window, and the disk's coverage by ``support``.

    Parameters
    ----------
    score : (H, W) float32
    valid : (H, W) bool
        Pixels whose score counts.
    kernel : (k, k) 0/1 array
        The disk (rows single runs; ValueError otherwise).
    support : (H, W) bool, optional
        Pixels counted by the coverage (default ``valid``).
    where : (H, W) bool, optional
        The pixels whose values are wanted (default all); the compiled
        kernel leaves 0 elsewhere, the reference computes every pixel.

    Returns
    -------
    average : (H, W) float32 in [0, 1], 0 where no valid pixel
    coverage : (H, W) float32 in [0, 1], fraction of the disk in ``support``
    """
    lo, hi = _disk_spans(kernel)
    val = _c(valid, bool)
    sup = val if support is None else _c(support, bool)
    at = np.ones(val.shape, dtype=bool) if where is None else _c(where, bool)
    size = np.float32(np.asarray(kernel, dtype=np.float32).sum())
    avg, cover = _impl("disk_average")(_c(score, np.float32), val, sup, at, lo, hi, size)
    return avg, cover


def disk_coverage(valid: np.ndarray, kernel: np.ndarray, *, where: np.ndarray) -> np.ndarray:
    """The fraction ``(H, W) float32`` of the disk ``kernel`` on ``valid`` pixels, at ``where``.

    Exact counts over the disk size; the references filter every pixel.
    """
    lo, hi = _disk_spans(kernel)
    val, at = _c(valid, bool), _c(where, bool)
    size = np.float32(np.asarray(kernel, dtype=np.float32).sum())
    if _active().backend == "numba" and _get("disk_average") is not None:
        zeros = np.zeros(val.shape, dtype=np.float32)
        cover: np.ndarray = _get("disk_average")(zeros, val, val, at, lo, hi, size)[1]
        return cover
    return _numpy.disk_coverage(val, at, lo, hi, size)


def cone_approaches(normals: np.ndarray, support_approach: np.ndarray, policy: str, *,
                    cone_rad: float = 0.0) -> np.ndarray:
    """Per-normal approaches ``(N, 3) float32`` under ``policy`` ``"normal"`` or ``"cone"``.

    ``normals (N, 3)`` unit, facing the camera (zero: the support approach);
    ``support_approach (3,)`` unit; ``cone_rad`` the cone's half-angle.
    """
    if policy not in ("normal", "cone"):
        raise ValueError(f"policy must be 'normal' or 'cone', got {policy!r}")
    out: np.ndarray = _impl("cone_approaches")(
        _c(np.asarray(normals).reshape(-1, 3), np.float32), _c(support_approach, np.float32),
        float(np.cos(cone_rad)), float(np.sin(cone_rad)), policy == "normal")
    return out


_POLICIES = {"support": 0, "normal": 1, "cone": 2}


def tilt_scores(method_normals: np.ndarray, flat: np.ndarray, ok: np.ndarray,
                support_approach: np.ndarray, *, policy: str, cone_rad: float,
                max_tilt_rad: float, tilt_band_rad: float,
                cup_normals: np.ndarray | None = None, eligible: np.ndarray | None = None,
                solved: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The approach field, the tilt and the point score ``s = f g`` of one object.

    Parameters
    ----------
    method_normals : (H, W, 3) float32, unit, facing the camera
        The method's normals.
    flat : (H, W) float32 in [0, 1]
        The flatness ``f``.
    ok : (H, W) bool
        Pixels with a score (0 elsewhere).
    support_approach : (3,) float, unit
    policy : {"support", "normal", "cone"}
    cone_rad, max_tilt_rad, tilt_band_rad : float, radians
        The cone's half-angle, the paper's theta_max and beta (eq. 3).
    cup_normals : (H, W, 3) float32, optional
        The cup disk's plane normals (needed unless ``policy="support"``).
    eligible : (H, W) bool, optional
        Pixels whose tilt is the cup normal's (default none).
    solved : (H, W) bool, optional
        Pixels whose approach follows the cup normal (default ``eligible``).

    Returns
    -------
    approach : (H, W, 3) float32, unit
    theta : (H, W) float32, radians (0 outside ``ok``)
    score : (H, W) float32, ``f * g`` on ``ok`` (0 elsewhere)
    """
    if policy not in _POLICIES:
        raise ValueError(f"policy must be 'support', 'normal' or 'cone', got {policy!r}")
    okc = _c(ok, bool)
    if cup_normals is None:
        if policy != "support":
            raise ValueError(f"policy {policy!r} needs cup_normals")
        cup = np.zeros(okc.shape + (3,), dtype=np.float32)
        elig = np.zeros(okc.shape, dtype=bool)
    else:
        cup = _c(cup_normals, np.float32)
        elig = np.zeros(okc.shape, dtype=bool) if eligible is None else _c(eligible, bool)
    sol = elig if solved is None else _c(solved, bool)
    out: tuple[np.ndarray, np.ndarray, np.ndarray] = _impl("tilt_scores")(
        okc, elig, sol, _c(method_normals, np.float32), cup, _c(flat, np.float32),
        _c(support_approach, np.float32), _POLICIES[policy], float(np.cos(cone_rad)),
        float(np.sin(cone_rad)), np.float32(max_tilt_rad - tilt_band_rad),
        np.float32(2.0 * tilt_band_rad))
    return out


def sobel_normals(points: np.ndarray, valid: np.ndarray, baseline_px: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Normals ``(H, W, 3) float32`` and ``ok (H, W) bool`` from the box-mean tangents over ``b``.

    See :func:`geosuction.methods.sobel.normals_sobel`.
    """
    out: tuple[np.ndarray, np.ndarray] = _impl("sobel_normals")(
        _c(points, np.float32), _c(valid, bool), max(int(baseline_px), 1))
    return out


def normal_spread(normals: np.ndarray, valid: np.ndarray, size: int, *, min_count: float,
                  where: np.ndarray | None = None) -> np.ndarray:
    """Mean per-channel std ``(H, W) float32`` of the normals over an odd ``size`` square.

    ``inf`` outside ``valid`` and ``where`` and where fewer than
    ``min_count`` valid pixels are in the window. See
    :func:`geosuction.methods.base.normal_spread`.
    """
    val = _c(valid, bool)
    at = np.ones(val.shape, dtype=bool) if where is None else _c(where, bool)
    sigma: np.ndarray = _impl("spread_at")(_c(normals, np.float32), val, at, int(size),
                                           float(min_count))
    return sigma


def plane_counts(normals: np.ndarray, offsets: np.ndarray, points_t: np.ndarray,
                 tol_m: float) -> np.ndarray:
    """Inliers ``(S,) int64`` of each plane ``n . p + d`` within ``tol_m`` over ``(3, P)`` points.

    ``normals (S, 3)``, ``offsets (S,)``, ``points_t (3, P)``, float32 metres.
    """
    counts: np.ndarray = _impl("plane_counts")(
        _c(normals, np.float32), _c(offsets, np.float32), _c(points_t, np.float32),
        np.float32(tol_m))
    return counts


def plane_refine(points: np.ndarray, normal: np.ndarray, offset_m: float, tol_m: float,
                 iters: int = 3) -> tuple[np.ndarray, float, float, float, bool]:
    """Least-squares refinement of a plane on its inliers (``iters`` rounds).

    ``points (N, 3) float64`` metres. Returns ``(normal (3,), offset_m,
    inlier_fraction, rms_m, ok)``, the normal facing the camera; ``ok`` False
    when a round had fewer than 3 inliers.
    """
    n, d, frac, rms, good = _impl("plane_refine")(
        _c(points, np.float64), _c(normal, np.float64), float(offset_m), float(tol_m), int(iters))
    return np.asarray(n), float(d), float(frac), float(rms), bool(good)


def ransac_planes(px: np.ndarray, py: np.ndarray, pz: np.ndarray, centre: np.ndarray,
                  offsets: np.ndarray, radius_m: float, tol_m: float, n_hypotheses: int,
                  eval_points: int, uniform: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local RANSAC planes for a batch of pixels (see :func:`_numpy.ransac_planes`).

    ``px, py, pz`` the padded flat channels, ``centre (n,)`` and ``offsets
    (M,)`` flat indices, ``uniform (n, 3 n_hypotheses + eval_points)``
    float32 in [0, 1). Returns ``normals (n, 3) float32``, ``rms (n,)
    float32`` metres (inf where not good) and ``good (n,) bool``.
    """
    out: tuple[np.ndarray, np.ndarray, np.ndarray] = _impl("ransac_planes")(
        px, py, pz, _c(centre, np.int64), _c(offsets, np.int64),
        np.float32(radius_m) ** 2, np.float32(tol_m), int(n_hypotheses), int(eval_points),
        _c(uniform, np.float32))
    return out
