"""What every scoring method receives and returns.

A method turns one object's organized point image into per-pixel unit
normals, a raw flatness *statistic* in the method's own unit (a normal spread,
an RMS in metres) and a flatness ``f`` in [0, 1] from that statistic. The
pipeline hands it an :class:`ObjectContext` with the object's metric scales
already converted to pixels; a method never sizes a window from its own
reading of the depth.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import kernels

__all__ = [
    "Method",
    "ObjectContext",
    "SurfaceEstimate",
    "bounded",
    "check_fields",
    "normal_spread",
    "positive",
    "spread_estimate",
    "spread_flatness",
    "spread_method",
    "spread_method_flatness",
]


@dataclass(frozen=True)
class ObjectContext:
    """One object's scales, in pixels at its sizing depth, and its noise floor.

    Attributes
    ----------
    f_px : float
        Focal length in pixels.
    depth_m : float
        The sizing depth (a robust percentile of the object's valid depths).
    cup_radius_m, cup_radius_px : float
        The cup radius in metres and in pixels at ``depth_m``.
    sphere_radius_px : float
        Image radius that holds the projection of any cup-radius sphere
        centred on an object point (near depths and off-axis pixels included).
    window_px : int
        Odd side of the square window of the normal-spread flatness.
    """

    f_px: float
    depth_m: float
    cup_radius_m: float
    cup_radius_px: float
    sphere_radius_px: float
    window_px: int

    def metric_px(self, radius_m: float, *, min_px: float = 1.0) -> float:
        """``radius_m`` in pixels at the sizing depth, at least ``min_px``."""
        from ..cloud import radius_to_pixels

        return max(radius_to_pixels(radius_m, self.depth_m, self.f_px), min_px)


@dataclass(frozen=True, eq=False)
class SurfaceEstimate:
    """What a method returns for one object crop.

    normals : (h, w, 3) float32 unit, facing the camera (zeros outside ``ok``)
    statistic : (h, w) float32, the method's raw flatness statistic (lower is
        flatter; inf outside ``ok``)
    ok : (h, w) bool, where both were estimated
    timings_ms : dict, stage times of the method ("normals", "statistic")
    penalty : (h, w) float32 in [0, 1], optional: a factor on f (the paper's
        RANSAC edge penalty)
    """

    normals: np.ndarray
    statistic: np.ndarray
    ok: np.ndarray
    timings_ms: dict = field(default_factory=dict)
    penalty: np.ndarray | None = None


@dataclass(frozen=True)
class Method:
    """A scoring method: its name, its parameter type and its two functions.

    ``estimate(points, valid, *, ctx, params, rng, query=None) -> SurfaceEstimate``
    (``query``: evaluate only these pixels, neighbours still from ``valid``) and
    ``flatness(statistic, floor, *, ctx, params) -> f (h, w) float32 in [0, 1]``
    where ``floor`` is the statistic a flat surface of this sensor shows at
    this scale (0 when the noise is not estimated). ``kernels`` names the
    compiled kernels its ``estimate`` calls (:data:`geosuction.kernels.KERNEL_NAMES`),
    which :func:`geosuction.kernels.session` loads up front with the frame's.
    """

    name: str
    params_type: type
    estimate: Callable[..., SurfaceEstimate]
    flatness: Callable[..., np.ndarray]
    summary: str = ""
    kernels: tuple[str, ...] = ()


def positive(default: float, *, lo: float = 0.0, hi: float = math.inf,
             what: str | None = None) -> Any:
    """A dataclass field default: a positive finite number (and in ``[lo, hi]``).

    Declared with the field (``radius_m: float = positive(0.01)``), so the
    rule stands beside the default and the name is written once;
    :func:`check_fields` checks it. ``what`` says the range in the user's
    units for the message (default ``"(0, hi]"``, or ``"[lo, hi]"``).
    """
    if what is None:
        what = f"(0, {hi:g}]" if lo == 0 else f"[{lo:g}, {hi:g}]"
    return field(default=default, metadata={"range": (lo, hi, True, what)})


def bounded(default: float, lo: float = 0.0, hi: float = math.inf,
            what: str | None = None) -> Any:
    """A dataclass field default: a finite number in ``[lo, hi]``, checked by :func:`check_fields`."""
    what = f"[{lo:g}, {hi:g}]" if what is None else what
    return field(default=default, metadata={"range": (lo, hi, False, what)})


def _check_number(owner: str, f: str, v: Any, lo: float, hi: float, positive: bool,
                  what: str) -> None:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                              np.floating)):
        raise TypeError(f"{owner}.{f} must be a number, got {v!r}")
    if positive and not (np.isfinite(v) and v > 0):
        raise ValueError(f"{owner}.{f} must be a positive finite number, got {v!r}")
    if not np.isfinite(v):
        raise ValueError(f"{owner}.{f} must be finite, got {v!r}")
    if not lo <= v <= hi:
        raise ValueError(f"{owner}.{f} must be in {what}, got {v!r}")


def check_fields(obj: Any, choices: dict | None = None, ints: dict | None = None,
                 bools: tuple[str, ...] = ()) -> None:
    """Validate dataclass fields: declared number rules, choices, integer floors, bools.

    The fields declared with :func:`positive` or :func:`bounded` are checked
    first, in field order, then those named here. Raises ``TypeError`` for a
    wrong type and ``ValueError`` for a wrong value, naming the field. Numpy
    scalars are accepted and stored as Python numbers (so ``to_dict()`` stays
    JSON-serialisable).
    """
    import dataclasses

    name = type(obj).__name__
    declared = dataclasses.fields(obj)
    for fld in declared:
        v = getattr(obj, fld.name)
        if isinstance(v, np.generic):
            object.__setattr__(obj, fld.name, v.item())
    for fld in declared:
        if "range" in fld.metadata:
            _check_number(name, fld.name, getattr(obj, fld.name), *fld.metadata["range"])
    for f, allowed in (choices or {}).items():
        v = getattr(obj, f)
        if v not in allowed:
            raise ValueError(f"{name}.{f} must be one of {tuple(allowed)}, got {v!r}")
    for f, low in (ints or {}).items():
        v = getattr(obj, f)
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name}.{f} must be an integer, got {v!r}")
        if v < low:
            raise ValueError(f"{name}.{f} must be >= {low}, got {v!r}")
    for f in bools:
        v = getattr(obj, f)
        if not isinstance(v, (bool, np.bool_)):
            raise TypeError(f"{name}.{f} must be true or false, got {v!r}")


def normal_spread(normals: np.ndarray, valid: np.ndarray, window_px: int, *,
                  min_fraction: float = 0.0, where: np.ndarray | None = None) -> np.ndarray:
    """Mean per-channel standard deviation of unit normals in a square window.

    Masked statistics: only pixels in ``valid`` enter the mean and variance of
    a window (pixels outside the object never count as zero normals).

    Parameters
    ----------
    normals : (H, W, 3) float32, unit
    valid : (H, W) bool
    window_px : int
        Odd window side in pixels.
    min_fraction : float
        Windows with fewer valid pixels than this fraction of the window get
        ``inf`` (a window mostly off the object says nothing about the cup;
        it must not look flat because its few pixels agree).
    where : (H, W) bool, optional
        Only these pixels are wanted (default: all); the others get ``inf``.

    Returns
    -------
    sigma : (H, W) float32, dimensionless; ``inf`` outside ``valid``, where
    the window has fewer than two valid pixels or fewer than ``min_fraction``.
    """
    size = int(window_px) | 1
    min_count = max(2.0, min_fraction * size * size - 1e-3)
    return kernels.normal_spread(normals, valid, size, min_count=min_count, where=where)


def spread_flatness(sigma: np.ndarray, floor: float, sigma_tol: float, *,
                    norm: str = "absolute") -> np.ndarray:
    """``f = clip(1 - (sigma - floor) / sigma_tol, 0, 1)`` for a normal spread.

    ``floor`` is the spread a flat surface shows with this sensor at this
    scale (0 reproduces the paper's ``1 - sigma / sigma_tol``).
    ``norm="object_max"`` gives the ARC / SuctionNet rule ``1 - sigma / max(sigma)``
    over the finite sigmas (for comparison only).
    """
    sigma = np.asarray(sigma, dtype=np.float32)
    finite = np.isfinite(sigma)
    if norm == "absolute":
        excess = sigma - np.float32(floor)
        f = 1.0 - excess / np.float32(sigma_tol)
    elif norm == "object_max":
        scale = np.float32(sigma[finite].max()) if finite.any() else np.float32(1.0)
        f = 1.0 - sigma / max(scale, np.float32(1e-12))
    else:
        raise ValueError(f"norm must be 'absolute' or 'object_max', got {norm!r}")
    f = np.clip(f, 0.0, 1.0)
    return np.where(finite, f, np.float32(0.0)).astype(np.float32)


def spread_method_flatness(statistic: np.ndarray, floor: float, *, ctx: ObjectContext,
                           params: Any, norm: str = "absolute") -> np.ndarray:
    """The ``flatness`` of a normal-spread method (KNN, Sobel): :func:`spread_flatness`
    with the method's ``params.sigma_tol``, ``clip(1 - (sigma - floor) / sigma_tol, 0, 1)``."""
    return spread_flatness(statistic, floor, params.sigma_tol, norm=norm)


def spread_estimate(normals: np.ndarray, ok: np.ndarray, ctx: ObjectContext,
                    query: np.ndarray | None, normals_ms: float) -> SurfaceEstimate:
    """The estimate of a normal-spread method (KNN, Sobel) from its normals.

    The statistic is :func:`normal_spread` over the cup window; with
    ``query`` only those pixels are kept (the filters are dense: every pixel
    costs the same, so nothing is saved by evaluating fewer).
    """
    import time

    t = time.perf_counter()
    sigma = normal_spread(normals, ok, ctx.window_px, where=query)
    if query is not None:
        ok = ok & query
        sigma = np.where(ok, sigma, np.float32(np.inf))
    return SurfaceEstimate(normals, sigma, ok, {"normals": normals_ms,
                                                "statistic": (time.perf_counter() - t) * 1e3})


def spread_method(name: str, params_type: type,
                  normals: Callable[[np.ndarray, np.ndarray, ObjectContext, Any],
                                    tuple[np.ndarray, np.ndarray]],
                  summary: str, kernels: tuple[str, ...] = ()) -> Method:
    """A normal-spread method (KNN, Sobel) from its normals alone.

    ``normals(points, valid, ctx, params) -> (normals (H, W, 3) float32, ok
    (H, W) bool)``; the method's ``estimate`` times it and takes the spread
    over the cup window (:func:`spread_estimate`), its ``flatness`` is
    :func:`spread_method_flatness`.
    """
    import time

    def estimate(points: np.ndarray, valid: np.ndarray, *, ctx: ObjectContext, params: Any,
                 rng: Any = None, query: np.ndarray | None = None) -> SurfaceEstimate:
        t = time.perf_counter()
        n, ok = normals(points, valid, ctx, params)
        return spread_estimate(n, ok, ctx, query, (time.perf_counter() - t) * 1e3)

    estimate.__doc__ = f"{name} normals and their spread over the cup window (the raw statistic)."
    return Method(name, params_type, estimate, spread_method_flatness, summary, kernels=kernels)
