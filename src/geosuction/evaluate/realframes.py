"""An independent seal check for suction grasps on real RGB-D frames.

The scorer (``geosuction.score_frame``) and this judge share no code and no
terms: the judge back-projects depth itself, fits its own planes and estimates
the sensor noise from the frame itself. It imports from geosuction only the
frame reader, the frame and parameter types, :func:`~geosuction.score_frame`
(to get the picks it judges) and :func:`~geosuction.params.preset`.

The check (:class:`SealCheck`, thresholds fixed by the cup, not tuned). For a
grasp at contact point ``p`` with approach ``a`` (unit, the way the cup travels)
on an object mask ``M``, cup lip radius ``r = D / 2``:

1. **Footprint.** (Seen at most ``max_view_deg`` from the line of sight, else
   "unmeasured".) The lip disk of radius ``r`` centred at ``p`` in the plane
   perpendicular to ``a``, seen by the camera: a pixel is in the footprint when
   its ray meets that plane inside the disk (the exact filled ellipse; the
   64-gon of the lip circle projected and filled with ``cv2.fillPoly`` gives the
   same pixels up to the boundary, which a test pins).
2. **Coverage.** At least ``min_on_mask`` of the footprint pixels are in ``M``
   ("overhang" otherwise), and at least ``min_valid`` of them are in ``M`` with
   a finite, positive depth ("unmeasured" otherwise).
3. **Flatness.** A least-squares plane (SVD, as the eigenvectors of the
   covariance) through the valid on-mask footprint points (at least 6,
   spanning two directions, else "unmeasured"); the 90th percentile of the
   absolute residuals must not exceed
   ``tol = sqrt(lip_compliance_m**2 + (noise_z * sigma(z_p))**2)`` ("not flat").
   This is lenient with steps: for a step through the cup's centre the plane
   tilts to split it, and a 3 mm step leaves p90 = 1.3 mm (``spread_m``, the
   5-95 % range of the signed residuals, reports 2.5 mm; it is not a criterion).
4. **Tilt.** The angle between that plane's normal and ``a`` (sign-insensitive)
   must not exceed ``max_tilt_deg`` ("tilt").

The noise model (:func:`frame_noise`): ``sigma(z) = max(c z**2, q(z) / sqrt(12))``.
``c`` comes from robust second differences of the depth along rows and columns,
``d2 = z[i-1] - 2 z[i] + z[i+1]`` (variance ``6 sigma**2`` for independent
noise; a plane contributes nothing measurable at one-pixel lags): triplets with
an invalid pixel or a jump above ``max_jump_m`` between neighbours (edges) are
dropped, and ``c = 1.4826 * median(|d2| / z**2) / sqrt(6)`` over every remaining
pixel of the frame. ``q(z)`` is the depth quantisation step near ``z``: the
median spacing of the distinct depth values within 2 cm of ``z``. Second
differences see the pixel-to-pixel noise; noise correlated over several pixels
(stereo matching, smoothing) is underestimated, which makes the tolerance
stricter, never looser. The tolerance uses the axial noise as the noise
perpendicular to the plane (an overestimate for a tilted surface).

Conventions: camera frame x right, y down, z forward; pixel ``(u, v) = (col,
row)``; metres.
"""

from __future__ import annotations

import math
import re
import time
import zlib
from collections import Counter, defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..frame import Frame, Intrinsics
from ..io import read_frame
from ..params import ScoringParams, preset
from ..pipeline import score_frame

__all__ = [
    "SealCheck",
    "CheckResult",
    "FrameNoise",
    "SearchResult",
    "EvalRow",
    "Evaluation",
    "check_grasp",
    "check_points",
    "frame_noise",
    "search_object",
    "random_baseline",
    "evaluate_frames",
    "summarise",
    "format_summary",
    "frame_sensor",
    "footprint_polygon",
    "failure_overlay",
]

#: Objects with fewer valid pixels than this are not evaluated (counted in a note).
MIN_VALID_PIXELS = 200
#: Fewest valid on-mask footprint points for a plane fit.
MIN_FIT_POINTS = 6
#: The fit's points must spread at least this fraction of the cup radius (standard
#: deviation) in their narrower in-plane direction; a full disk spreads r / 2.
MIN_SPAN_FRACTION = 0.1
REASONS = ("overhang", "unmeasured", "not flat", "tilt")
#: Pixels (candidates x window) processed at once by the batched check.
_CHUNK_PIXELS = 200_000


@dataclass(frozen=True)
class SealCheck:
    """The cup's physics: fixed thresholds of the independent seal check.

    Attributes
    ----------
    cup_diameter_m : float
        Lip diameter D (metres); take it from the scoring parameters with
        :meth:`for_params` so scorer and judge speak of the same cup.
    min_on_mask : float
        Fraction of footprint pixels that must lie on the object (0.95): a lip
        hanging over the edge leaks.
    min_valid : float
        Fraction of footprint pixels that must be on the object *and* measured
        (0.5): below that the judge cannot see the surface under the cup.
    lip_compliance_m : float
        Out-of-plane deviation a 15 mm silicone lip absorbs (2 mm).
    max_tilt_deg : float
        Largest angle between surface normal and approach the cup tolerates (20).
    noise_z : float
        One-sided 95 % normal quantile: the noise margin is ``noise_z * sigma``.
    max_view_deg : float
        The judge's own measurement limit, not the cup's: a lip disk seen more
        obliquely than this (angle between approach and line of sight, 80) has
        a sliver of a footprint whose pixels show the surface far off the disk,
        so the check cannot be made ("unmeasured").
    """

    cup_diameter_m: float = 0.015
    min_on_mask: float = 0.95
    min_valid: float = 0.5
    lip_compliance_m: float = 0.002
    max_tilt_deg: float = 20.0
    noise_z: float = 1.645
    max_view_deg: float = 80.0

    def __post_init__(self) -> None:
        # Not evaluate._checks.check_positive_fields: the judge imports nothing of the
        # package beyond frame, io, params and pipeline (a test pins that).
        for name in ("cup_diameter_m", "lip_compliance_m", "max_tilt_deg", "noise_z",
                     "max_view_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SealCheck.{name} must be a positive number, got {value!r}")
        for name in ("min_on_mask", "min_valid"):
            value = getattr(self, name)
            if not (0.0 <= value <= 1.0):
                raise ValueError(f"SealCheck.{name} must be in [0, 1], got {value!r}")

    @property
    def radius_m(self) -> float:
        return 0.5 * self.cup_diameter_m

    @classmethod
    def for_params(cls, params: ScoringParams, **changes: Any) -> SealCheck:
        """The default check for the cup of ``params`` (``cup_diameter_m``)."""
        return cls(cup_diameter_m=float(params.cup_diameter_m), **changes)


@dataclass(frozen=True)
class CheckResult:
    """Outcome of the seal check for one grasp.

    Attributes
    ----------
    passed : bool
    reason : str or None
        First failed criterion: "overhang", "unmeasured", "not flat", "tilt".
    coverage : float
        Fraction of footprint pixels on the mask.
    valid_fraction : float
        Fraction of footprint pixels on the mask with valid depth.
    p90_m, tol_m : float, metres
        90th percentile of |plane residual| and its tolerance (NaN if unfitted).
    tilt_deg : float
        Angle between fitted normal and approach, degrees (NaN if unfitted).
    sigma_noise_m : float, metres
        Depth noise at the contact depth used in ``tol_m``.
    normal : (3,) float64
        Unit normal of the fitted plane, facing the camera; NaN if unfitted.
    n_footprint : int
        Footprint pixels.
    view_deg : float
        Angle between the approach and the line of sight to the contact.
    spread_m : float, metres
        Diagnostic, not a criterion: 95th minus 5th percentile of the signed
        residuals, i.e. how far the lip must deform from its first contact to
        the last (a step under the cup's centre shows here, not in ``p90_m``).
    """

    passed: bool
    reason: str | None
    coverage: float
    valid_fraction: float
    p90_m: float
    tol_m: float
    tilt_deg: float
    sigma_noise_m: float
    normal: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    n_footprint: int = 0
    spread_m: float = math.nan
    view_deg: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "passed": bool(self.passed),
            "reason": self.reason,
            "coverage": _num(self.coverage, 4),
            "valid_fraction": _num(self.valid_fraction, 4),
            "p90_mm": _num(1e3 * self.p90_m, 4),
            "tol_mm": _num(1e3 * self.tol_m, 4),
            "tilt_deg": _num(self.tilt_deg, 3),
            "sigma_noise_mm": _num(1e3 * self.sigma_noise_m, 4),
            "n_footprint": int(self.n_footprint),
            "spread_mm": _num(1e3 * self.spread_m, 4),
            "view_deg": _num(self.view_deg, 3),
        }


def _vec(v: np.ndarray | None) -> list[float] | None:
    return None if v is None else np.round(np.asarray(v, dtype=np.float64), 6).tolist()


def _num(x: float, ndigits: int) -> float | None:
    x = float(x)
    return round(x, ndigits) if math.isfinite(x) else None


# ---------------------------------------------------------------------------
# geometry (own code: nothing from the scorer)


def _back_project(depth: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) float64 camera-frame points and (H, W) bool validity."""
    z = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(z) & (z > 0)
    z = np.where(valid, z, 0.0)
    h, w = z.shape
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    points = np.empty((h, w, 3))
    points[..., 0] = (u - intrinsics.cx) * z / intrinsics.fx
    points[..., 1] = (v - intrinsics.cy) * z / intrinsics.fy
    points[..., 2] = z
    return points, valid


def _project(points: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(..., 2) pixel (u, v) of (..., 3) camera points (z must be > 0)."""
    z = points[..., 2]
    return np.stack([intrinsics.fx * points[..., 0] / z + intrinsics.cx,
                     intrinsics.fy * points[..., 1] / z + intrinsics.cy], axis=-1)


def _basis(approach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two (N, 3) unit vectors spanning the plane perpendicular to each (N, 3) approach."""
    a = approach
    helper = np.where(np.abs(a[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]),
                      np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(a, e1)
    return e1, e2


def _circle(centres: np.ndarray, approach: np.ndarray, radius_m: float, n: int = 64) -> np.ndarray:
    """(N, n, 3) points of each centre's lip circle, perpendicular to its approach."""
    e1, e2 = _basis(approach)
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return (centres[:, None, :] + radius_m * (np.cos(t)[None, :, None] * e1[:, None, :]
                                              + np.sin(t)[None, :, None] * e2[:, None, :]))


def footprint_polygon(point_m: Any, approach: Any, intrinsics: Intrinsics, radius_m: float,
                      n: int = 64) -> np.ndarray | None:
    """(n, 2) float64 pixel (u, v) polygon of the projected lip circle, or None
    when part of the circle is not in front of the camera."""
    p = np.asarray(point_m, dtype=np.float64).reshape(1, 3)
    a = _unit(approach, "approach").reshape(1, 3)
    ring = _circle(p, a, radius_m, n)[0]
    if np.any(ring[:, 2] <= 1e-6):
        return None
    return _project(ring, intrinsics)


def _unit(v: Any, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-12:
        raise ValueError(f"{name} must be a finite non-zero 3-vector, got {np.asarray(v).tolist()}")
    return v / np.linalg.norm(v)


# ---------------------------------------------------------------------------
# noise


@dataclass(frozen=True, eq=False)
class FrameNoise:
    """A frame's depth noise model ``sigma(z) = max(c z**2, q(z) / sqrt(12))``.

    Attributes
    ----------
    c_per_m : float, 1/m
        Axial noise coefficient: ``sigma = c z**2`` (z in metres).
    quant_depths_m, quant_steps_m : (B,) float64, metres
        Depth quantisation step ``q`` estimated at these depths (interpolated
        between them, held constant beyond).
    n_samples : int
        Second-difference samples ``c`` was estimated from.
    median_depth_m : float
        Median valid depth of the frame (for reports).
    """

    c_per_m: float
    quant_depths_m: np.ndarray
    quant_steps_m: np.ndarray
    n_samples: int
    median_depth_m: float

    def quant_step_m(self, z: Any) -> np.ndarray:
        """Quantisation step (metres) at depth(s) ``z`` (0 when unknown)."""
        z = np.asarray(z, dtype=np.float64)
        if self.quant_depths_m.size == 0:
            return np.zeros_like(z)
        return np.interp(z, self.quant_depths_m, self.quant_steps_m)

    def sigma_m(self, z: Any) -> np.ndarray:
        """Depth noise (metres, 1 sigma) at depth(s) ``z`` (metres)."""
        z = np.asarray(z, dtype=np.float64)
        return np.maximum(self.c_per_m * z * z, self.quant_step_m(z) / math.sqrt(12.0))

    def to_dict(self) -> dict[str, Any]:
        z = self.median_depth_m
        return {
            "c_per_m": _num(self.c_per_m, 6),
            "median_depth_m": _num(z, 4),
            "sigma_at_median_mm": _num(1e3 * float(self.sigma_m(z)), 4),
            "quant_step_at_median_mm": _num(1e3 * float(self.quant_step_m(z)), 4),
            "n_samples": int(self.n_samples),
        }


def frame_noise(frame: Frame, *, max_jump_m: float = 0.01, window_m: float = 0.02) -> FrameNoise:
    """Estimate the frame's depth noise model from its own depth (see the module docstring).

    Parameters
    ----------
    frame : Frame
    max_jump_m : float, metres
        Second-difference triplets with a larger jump between neighbours are
        edges and are dropped.
    window_m : float, metres
        Half-width of the depth window in which the quantisation step is measured.

    Returns
    -------
    FrameNoise
    """
    z = np.asarray(frame.depth_m, dtype=np.float64)
    valid = np.isfinite(z) & (z > 0)
    if not valid.any():
        return FrameNoise(0.0, np.zeros(0), np.zeros(0), 0, math.nan)
    z = np.where(valid, z, np.nan)
    ratios = []
    for zz in (z, z.T):
        a, b, c = zz[:, :-2], zz[:, 1:-1], zz[:, 2:]
        with np.errstate(invalid="ignore"):
            keep = (np.abs(b - a) <= max_jump_m) & (np.abs(c - b) <= max_jump_m)
        ratios.append(np.abs(a - 2.0 * b + c)[keep] / (b[keep] ** 2))
    ratio = np.concatenate(ratios)
    c_est = 1.4826 * float(np.median(ratio)) / math.sqrt(6.0) if ratio.size else 0.0
    levels = np.unique(z[valid])
    lo, hi = float(levels[0]), float(levels[-1])
    centres = np.arange(lo, hi + window_m, window_m)
    depths, steps = [], []
    for zc in centres:
        i0, i1 = np.searchsorted(levels, [zc - window_m, zc + window_m])
        if i1 - i0 >= 3:
            depths.append(zc)
            steps.append(float(np.median(np.diff(levels[i0:i1]))))
    return FrameNoise(c_est, np.asarray(depths), np.asarray(steps), int(ratio.size),
                      float(np.median(z[valid])))


# ---------------------------------------------------------------------------
# the check, batched over candidates


def _check_batch(points: np.ndarray, valid: np.ndarray, mask: np.ndarray,
                 intrinsics: Intrinsics, centres: np.ndarray, approaches: np.ndarray,
                 check: SealCheck, noise: FrameNoise) -> dict[str, np.ndarray]:
    """The seal check for N contacts at once; every output is (N,) (normals (N, 3))."""
    n = centres.shape[0]
    r = check.radius_m
    out = {
        "coverage": np.zeros(n), "valid_fraction": np.zeros(n), "p90": np.full(n, np.nan),
        "spread": np.full(n, np.nan),
        "tilt": np.full(n, np.nan), "normal": np.full((n, 3), np.nan),
        "n_fp": np.zeros(n, np.int64), "ok_geom": np.zeros(n, bool),
        "view_deg": np.full(n, np.nan),
    }
    out["sigma"] = noise.sigma_m(centres[:, 2])
    out["tol"] = np.sqrt(check.lip_compliance_m ** 2 + (check.noise_z * out["sigma"]) ** 2)
    if n == 0:
        return out
    ring = _circle(centres, approaches, r)
    ok = np.all(ring[..., 2] > 1e-6, axis=1) & (centres[:, 2] > 1e-6)
    sight = np.abs(np.einsum("nk,nk->n", approaches, centres)) / np.linalg.norm(centres, axis=1)
    out["view_deg"] = np.degrees(np.arccos(np.clip(sight, 0.0, 1.0)))
    ok &= out["view_deg"] <= check.max_view_deg
    safe = np.where(ok[:, None, None], ring, 1.0)
    uv = np.where(ok[:, None, None], _project(safe, intrinsics), 0.0)
    u0 = np.floor(uv[..., 0].min(axis=1)).astype(np.int64) - 1
    v0 = np.floor(uv[..., 1].min(axis=1)).astype(np.int64) - 1
    wu = np.ceil(uv[..., 0].max(axis=1)).astype(np.int64) + 2 - u0
    wv = np.ceil(uv[..., 1].max(axis=1)).astype(np.int64) + 2 - v0
    ok &= (wu < 4000) & (wv < 4000)
    out["ok_geom"] = ok
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    h, w = mask.shape
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    # Chunks of candidates whose windows share one padded size.
    order = idx[np.argsort(wu[idx] * wv[idx], kind="stable")]
    area = (wu * wv)[order]
    start = 0
    while start < order.size:
        # The largest chunk whose padded windows stay within the pixel budget.
        cost = np.arange(1, order.size - start + 1) * area[start:]
        stop = start + max(1, int(np.searchsorted(cost, _CHUNK_PIXELS, side="right")))
        sel = order[start:stop]
        side_u, side_v = int(wu[sel].max()), int(wv[sel].max())
        start = stop
        uu = u0[sel, None, None] + np.arange(side_u)[None, None, :]
        vv = v0[sel, None, None] + np.arange(side_v)[None, :, None]
        uu, vv = np.broadcast_arrays(uu, vv)
        rays = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones(uu.shape)], axis=-1)
        p = centres[sel]
        a = approaches[sel]
        num = np.einsum("nk,nk->n", a, p)[:, None, None]
        den = np.einsum("nijk,nk->nij", rays, a)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / den
        hit = rays * t[..., None] - p[:, None, None, :]
        with np.errstate(invalid="ignore"):
            fp = (t > 0) & np.isfinite(t) & (np.einsum("nijk,nijk->nij", hit, hit) <= r * r)
        inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
        ui = np.clip(uu, 0, w - 1)
        vi = np.clip(vv, 0, h - 1)
        on = fp & inside & mask[vi, ui]
        good = on & valid[vi, ui]
        n_fp = fp.sum(axis=(1, 2))
        n_on = on.sum(axis=(1, 2))
        n_good = good.sum(axis=(1, 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            out["coverage"][sel] = np.where(n_fp > 0, n_on / n_fp, 0.0)
            out["valid_fraction"][sel] = np.where(n_fp > 0, n_good / n_fp, 0.0)
        out["n_fp"][sel] = n_fp
        fit = n_good >= MIN_FIT_POINTS
        if not fit.any():
            continue
        q = points[vi, ui] - p[:, None, None, :]  # relative to the contact: no cancellation
        wgt = good.astype(np.float64)
        cnt = np.maximum(n_good, 1).astype(np.float64)
        mean = np.einsum("nij,nijk->nk", wgt, q) / cnt[:, None]
        qc = (q - mean[:, None, None, :]) * wgt[..., None]
        cov = np.einsum("nijk,nijl->nkl", qc, qc) / cnt[:, None, None]
        vals, vecs = np.linalg.eigh(cov)
        # A plane needs points that span two directions (not a sliver or a line of pixels).
        fit &= np.sqrt(np.maximum(vals[:, 1], 0.0)) >= MIN_SPAN_FRACTION * r
        normal = vecs[:, :, 0]
        # Face the camera (the ray to the contact is p): then -normal travels into the surface.
        normal *= np.where(np.einsum("nk,nk->n", normal, p) > 0, -1.0, 1.0)[:, None]
        signed = np.einsum("nijk,nk->nij", qc, normal).reshape(len(sel), -1)
        member = good.reshape(len(sel), -1)
        p90 = _quantile(np.where(member, np.abs(signed), np.inf), n_good, 0.9)
        signed = np.where(member, signed, np.inf)
        spread = _quantile(signed, n_good, 0.95) - _quantile(signed, n_good, 0.05)
        cosang = np.abs(np.einsum("nk,nk->n", normal, a))
        tilt = np.degrees(np.arccos(np.clip(cosang, 0.0, 1.0)))
        out["p90"][sel] = np.where(fit, p90, np.nan)
        out["spread"][sel] = np.where(fit, spread, np.nan)
        out["tilt"][sel] = np.where(fit, tilt, np.nan)
        out["normal"][sel] = np.where(fit[:, None], normal, np.nan)
    return out


def _quantile(values: np.ndarray, n: np.ndarray, q: float) -> np.ndarray:
    """Per-row ``np.percentile(row[:n], 100 q)`` (linear) of rows padded with +inf."""
    values = np.sort(values, axis=1)
    pos = q * np.maximum(n - 1, 0)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    rows = np.arange(values.shape[0])
    frac = pos - lo
    return values[rows, lo] + np.where(frac > 0, (values[rows, hi] - values[rows, lo]) * frac, 0.0)


def _verdicts(out: dict[str, np.ndarray], check: SealCheck) -> tuple[np.ndarray, list[str | None]]:
    reasons: list[str | None] = []
    for i in range(out["coverage"].shape[0]):
        if not out["ok_geom"][i] or out["n_fp"][i] == 0:
            reasons.append("unmeasured")
        elif out["coverage"][i] < check.min_on_mask:
            reasons.append("overhang")
        elif out["valid_fraction"][i] < check.min_valid or not np.isfinite(out["p90"][i]):
            reasons.append("unmeasured")
        elif out["p90"][i] > out["tol"][i]:
            reasons.append("not flat")
        elif out["tilt"][i] > check.max_tilt_deg:
            reasons.append("tilt")
        else:
            reasons.append(None)
    return np.array([r is None for r in reasons], bool), reasons


def _result(out: dict[str, np.ndarray], i: int, passed: bool, reason: str | None) -> CheckResult:
    return CheckResult(
        passed=bool(passed), reason=reason, coverage=float(out["coverage"][i]),
        valid_fraction=float(out["valid_fraction"][i]), p90_m=float(out["p90"][i]),
        tol_m=float(out["tol"][i]), tilt_deg=float(out["tilt"][i]),
        sigma_noise_m=float(out["sigma"][i]), normal=out["normal"][i].copy(),
        n_footprint=int(out["n_fp"][i]), spread_m=float(out["spread"][i]),
        view_deg=float(out["view_deg"][i]),
    )


def _check_mask(frame: Frame, mask: Any) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.shape != frame.shape:
        raise ValueError(f"mask must have shape {frame.shape}, got {mask.shape}")
    if mask.dtype != np.bool_:
        raise ValueError(f"mask must be bool, got {mask.dtype}")
    return mask


def check_points(frame: Frame, mask: np.ndarray, points_m: Any, approaches: Any, *,
                 check: SealCheck | None = None, noise: FrameNoise | None = None,
                 ) -> list[CheckResult]:
    """The seal check for many contacts on one object at once.

    Parameters
    ----------
    frame : Frame
    mask : (H, W) bool
        The object's mask.
    points_m : (N, 3) float, metres
        Contact points, camera frame.
    approaches : (3,) or (N, 3) float
        Approach directions (normalised here).
    check : SealCheck, optional
        Default ``SealCheck()`` (a 15 mm cup).
    noise : FrameNoise, optional
        Default ``frame_noise(frame)``.

    Returns
    -------
    list of CheckResult, one per contact
    """
    check = SealCheck() if check is None else check
    mask = _check_mask(frame, mask)
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"points_m must be finite (N, 3), got {pts.shape}")
    app = np.asarray(approaches, dtype=np.float64)
    if app.shape == (3,):
        app = np.broadcast_to(app, pts.shape)
    if app.shape != pts.shape or not np.all(np.isfinite(app)):
        raise ValueError(f"approaches must be (3,) or {pts.shape}, got {app.shape}")
    norm = np.linalg.norm(app, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("approaches must be non-zero")
    noise = frame_noise(frame) if noise is None else noise
    cloud, valid = _back_project(frame.depth_m, frame.intrinsics)
    out = _check_batch(cloud, valid, mask, frame.intrinsics, pts, app / norm, check, noise)
    passed, reasons = _verdicts(out, check)
    return [_result(out, i, passed[i], reasons[i]) for i in range(pts.shape[0])]


def check_grasp(frame: Frame, mask: np.ndarray, point: Any, approach: Any, *,
                check: SealCheck | None = None, noise: FrameNoise | None = None) -> CheckResult:
    """The seal check for one grasp.

    Parameters
    ----------
    frame : Frame
    mask : (H, W) bool
        The object's mask.
    point : (3,) float metres, or (2,) int pixel (u, v)
        The contact point in the camera frame, or its pixel (back-projected
        with the frame's depth there; an invalid depth is "unmeasured").
    approach : (3,) float
        Direction the cup travels (into the surface), camera frame.
    check : SealCheck, optional
        Default ``SealCheck()`` (a 15 mm cup); ``SealCheck.for_params(params)``
        to judge the scorer's cup.
    noise : FrameNoise, optional
        Default ``frame_noise(frame)`` (pass it in when checking many grasps).

    Returns
    -------
    CheckResult

    Examples
    --------
    >>> from geosuction import Frame, Intrinsics
    >>> f = Frame.from_arrays(np.zeros((120, 160, 3), np.uint8), np.full((120, 160), 0.5, np.float32),
    ...                       Intrinsics(300, 300, 79.5, 59.5, 160, 120))
    >>> m = np.ones(f.shape, bool)
    >>> check_grasp(f, m, (80, 60), (0, 0, 1)).passed
    True
    """
    p = np.asarray(point, dtype=np.float64).ravel()
    a = _unit(approach, "approach")
    if p.shape == (2,):
        u, v = int(round(p[0])), int(round(p[1]))
        h, w = frame.shape
        if not (0 <= u < w and 0 <= v < h):
            raise ValueError(f"pixel (u, v) = ({u}, {v}) is outside the {w}x{h} image")
        z = float(frame.depth_m[v, u])
        if not (math.isfinite(z) and z > 0):
            _check_mask(frame, mask)
            return CheckResult(False, "unmeasured", math.nan, math.nan, math.nan, math.nan,
                               math.nan, math.nan)
        K = frame.intrinsics
        p = np.array([(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z])
    elif p.shape != (3,):
        raise ValueError(
            f"point must be a (3,) point in metres or a (2,) pixel (u, v), got {p.shape}")
    return check_points(frame, mask, p[None], a, check=check, noise=noise)[0]


# ---------------------------------------------------------------------------
# search for the best achievable point


@dataclass(frozen=True, eq=False)
class SearchResult:
    """Where on an object a grasp passes the seal check.

    Attributes
    ----------
    n_candidates, stride_px : int
        Grid candidates tried (every ``stride_px``-th valid mask pixel).
    support_passed, any_passed : bool
        Some candidate passes with the support approach / with the footprint
        plane's own normal as approach.
    support_n_pass, any_n_pass : int
    support_best_uv, any_best_uv : (int, int) or None
        The passing candidate with the smallest ``p90 / tol`` (pixel (u, v)).
    support_best, any_best : CheckResult or None
    any_best_approach : (3,) float64 or None
        The approach of that "any approach" candidate.
    support_reason, any_reason : str or None
        The commonest failure reason among the candidates when none passes.
    """

    n_candidates: int
    stride_px: int
    support_passed: bool
    support_n_pass: int
    support_best_uv: tuple[int, int] | None
    support_best: CheckResult | None
    support_reason: str | None
    any_passed: bool
    any_n_pass: int
    any_best_uv: tuple[int, int] | None
    any_best: CheckResult | None
    any_best_approach: np.ndarray | None
    any_reason: str | None


def _grid(mask: np.ndarray, valid: np.ndarray, max_candidates: int) -> tuple[np.ndarray, int]:
    """(N, 2) int (row, col) grid candidates over ``mask & valid`` and the stride."""
    good = mask & valid
    n = int(good.sum())
    stride = max(1, math.ceil(math.sqrt(n / max(max_candidates, 1))))
    while True:
        rows, cols = np.nonzero(good)
        keep = (rows % stride == 0) & (cols % stride == 0)
        if keep.sum() <= max_candidates:
            return np.stack([rows[keep], cols[keep]], axis=1), stride
        stride += 1


def _best(out: dict[str, np.ndarray], passed: np.ndarray) -> int | None:
    if not passed.any():
        return None
    ratio = np.where(passed, out["p90"] / out["tol"], np.inf)
    return int(np.argmin(ratio))


def search_object(frame: Frame, mask: np.ndarray, approach: Any, *, check: SealCheck | None = None,
                  noise: FrameNoise | None = None, max_candidates: int = 1500) -> SearchResult:
    """Try the seal check on a grid of candidate pixels over the object.

    Two modes: (a) every candidate with ``approach`` (the frame's support
    approach); (b) "any approach": a plane is fitted under the footprint of the
    support approach, the footprint is re-projected with that plane's normal as
    the approach and the check is run with it (its own refit decides flatness
    and tilt).

    Parameters
    ----------
    frame : Frame
    mask : (H, W) bool
    approach : (3,) float
        Support approach (camera frame, into the surface).
    check, noise : see :func:`check_grasp`
    max_candidates : int
        At most this many candidates (the grid stride grows until it fits).

    Returns
    -------
    SearchResult
    """
    check = SealCheck() if check is None else check
    mask = _check_mask(frame, mask)
    a = _unit(approach, "approach")
    noise = frame_noise(frame) if noise is None else noise
    cloud, valid = _back_project(frame.depth_m, frame.intrinsics)
    cand, stride = _grid(mask, valid, max_candidates)
    centres = cloud[cand[:, 0], cand[:, 1]]
    app = np.broadcast_to(a, centres.shape)
    out_s = _check_batch(cloud, valid, mask, frame.intrinsics, centres, app, check, noise)
    pass_s, reasons_s = _verdicts(out_s, check)
    fitted = np.all(np.isfinite(out_s["normal"]), axis=1)
    # The normal faces the camera, so -normal travels into the surface.
    app_any = np.where(fitted[:, None], -out_s["normal"], app)
    out_a = _check_batch(cloud, valid, mask, frame.intrinsics, centres, app_any, check, noise)
    pass_a, reasons_a = _verdicts(out_a, check)

    def uv(i: int | None) -> tuple[int, int] | None:
        return None if i is None else (int(cand[i, 1]), int(cand[i, 0]))

    def common(reasons: list[str | None]) -> str | None:
        c = Counter(r for r in reasons if r is not None)
        return c.most_common(1)[0][0] if c else None

    bs, ba = _best(out_s, pass_s), _best(out_a, pass_a)
    return SearchResult(
        n_candidates=int(cand.shape[0]), stride_px=stride,
        support_passed=bool(pass_s.any()), support_n_pass=int(pass_s.sum()),
        support_best_uv=uv(bs),
        support_best=None if bs is None else _result(out_s, bs, True, None),
        support_reason=None if pass_s.any() else common(reasons_s),
        any_passed=bool(pass_a.any()), any_n_pass=int(pass_a.sum()), any_best_uv=uv(ba),
        any_best=None if ba is None else _result(out_a, ba, True, None),
        any_best_approach=None if ba is None else app_any[ba].copy(),
        any_reason=None if pass_a.any() else common(reasons_a),
    )


def random_baseline(frame: Frame, mask: np.ndarray, approach: Any, *, n: int = 20,
                    rng: int | np.random.Generator | None = None,
                    check: SealCheck | None = None, noise: FrameNoise | None = None,
                    ) -> list[CheckResult]:
    """The seal check at ``n`` random valid pixels of the mask (without replacement).

    Returns one :class:`CheckResult` per sampled pixel (fewer when the mask has
    fewer valid pixels).
    """
    rng = np.random.default_rng(rng)
    mask = _check_mask(frame, mask)
    cloud, valid = _back_project(frame.depth_m, frame.intrinsics)
    rows, cols = np.nonzero(mask & valid)
    if rows.size == 0:
        return []
    pick = rng.choice(rows.size, size=min(n, rows.size), replace=False)
    points = cloud[rows[pick], cols[pick]]
    return check_points(frame, mask, points, approach, check=check, noise=noise)


# ---------------------------------------------------------------------------
# evaluation over frames, methods and parameter sets


@dataclass(frozen=True, eq=False)
class EvalRow:
    """One object, one method, one parameter set: the pick and where a passing point exists."""

    frame: str
    sensor: str
    object: int
    label: str | None
    method: str
    preset: str
    n_valid: int
    pick_passed: bool
    pick_reason: str | None
    fallback: bool | None
    pick_uv: tuple[int, int] | None
    pick_point_m: np.ndarray | None
    pick_approach: np.ndarray | None
    pick: CheckResult | None
    search: SearchResult
    support_approach: np.ndarray
    random_passed: int
    random_n: int
    scorer_reason: str | None = None

    @property
    def search_any_passed(self) -> bool:
        return self.search.any_passed

    @property
    def search_support_passed(self) -> bool:
        return self.search.support_passed

    def to_dict(self) -> dict[str, Any]:
        s = self.search
        return {
            "frame": self.frame, "sensor": self.sensor, "object": self.object,
            "label": self.label, "method": self.method, "preset": self.preset,
            "n_valid": self.n_valid, "pick_passed": self.pick_passed,
            "pick_reason": self.pick_reason, "fallback": self.fallback,
            "pick_uv": None if self.pick_uv is None else list(self.pick_uv),
            "pick_point_m": _vec(self.pick_point_m),
            "pick_approach": _vec(self.pick_approach),
            "pick": None if self.pick is None else self.pick.to_dict(),
            "scorer_reason": self.scorer_reason,
            "support_approach": _vec(self.support_approach),
            "search_any_passed": s.any_passed, "search_support_passed": s.support_passed,
            "search": {
                "n_candidates": s.n_candidates, "stride_px": s.stride_px,
                "support_n_pass": s.support_n_pass,
                "support_best_uv": None if s.support_best_uv is None else list(s.support_best_uv),
                "support_best": None if s.support_best is None else s.support_best.to_dict(),
                "support_reason": s.support_reason,
                "any_n_pass": s.any_n_pass,
                "any_best_uv": None if s.any_best_uv is None else list(s.any_best_uv),
                "any_best": None if s.any_best is None else s.any_best.to_dict(),
                "any_best_approach": _vec(s.any_best_approach),
                "any_reason": s.any_reason,
            },
            "random_passed": self.random_passed, "random_n": self.random_n,
        }


@dataclass(frozen=True, eq=False)
class Evaluation:
    """What :func:`evaluate_frames` measured.

    Attributes
    ----------
    rows : tuple of EvalRow
        One per evaluated object, method and parameter set.
    frames : tuple of dict
        Per frame: name, sensor, objects evaluated and skipped, noise model.
    notes : tuple of str
        One line per skipped frame or object group.
    seconds : float
        Wall time of the evaluation.
    """

    rows: tuple[EvalRow, ...]
    frames: tuple[dict[str, Any], ...]
    notes: tuple[str, ...]
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"rows": [r.to_dict() for r in self.rows], "frames": list(self.frames),
                "notes": list(self.notes), "seconds": round(self.seconds, 3)}

    def __add__(self, other: Evaluation) -> Evaluation:
        return Evaluation(self.rows + other.rows, self.frames + other.frames,
                          self.notes + other.notes, self.seconds + other.seconds)


def frame_sensor(frame: Frame, name: str) -> str:
    """The sensor a frame came from, for grouping.

    The ``camera`` field of the file's ``meta`` JSON, up to its first
    parenthesis, " - " or comma, unless it says the camera is unstated or not
    named; otherwise the first two underscore-separated parts of ``name``
    (stopping at a purely numeric part): ``gqcnn_phoxi_dexnet4_0`` ->
    ``gqcnn_phoxi``, ``m2t2_real_00`` -> ``m2t2_real``.
    """
    cam = frame.meta.get("file_meta", {}).get("camera") if isinstance(frame.meta, dict) else None
    if isinstance(cam, str):
        short = re.split(r"\s\(|\s-\s|,|;", cam.strip())[0].strip()
        if short and not re.match(r"(unstated|not named|unknown|none)\b", short, re.I):
            return short
    parts = []
    for part in name.split("_"):
        if part.isdigit() or len(parts) == 2:
            break
        parts.append(part)
    return "_".join(parts) or name


def _frame_name(frame: Frame, i: int) -> str:
    src = frame.meta.get("source") if isinstance(frame.meta, dict) else None
    if src and src != "geosuction.analytic":
        return Path(str(src)).stem
    return f"frame{i}"


def _object_rng(seed: int, frame_name: str, index: int) -> np.random.Generator:
    """One stream per object, so no object's sample depends on another's."""
    return np.random.default_rng([seed, zlib.crc32(frame_name.encode()), index])


def evaluate_frames(
    paths_or_frames: Sequence[str | Path | Frame],
    methods: Sequence[str] = ("knn", "sobel", "ransac"),
    params: ScoringParams | Mapping[str, ScoringParams] | None = None,
    *,
    rng: int = 0,
    progress: Callable[[int, int, str], None] | None = None,
    n_random: int = 20,
    max_candidates: int = 1500,
) -> Evaluation:
    """Score frames with the project's scorer and judge every pick with the seal check.

    Parameters
    ----------
    paths_or_frames : sequence of path or Frame
        Frames with instance masks; a frame without masks is skipped with a note
        (its masks would come from the scorer's own segmenter), so is every
        object with fewer than 200 valid pixels (counted in a note).
    methods : sequence of str
        Scoring methods (``geosuction.METHODS`` keys).
    params : ScoringParams or mapping name -> ScoringParams, optional
        Parameter sets; a single one is named ``"params"``; default
        ``{"default": preset("default")}``. The judge's cup follows each set's
        ``cup_diameter_m``. Identical sets are scored once.
    rng : int
        Seed of the scorer (``score_frame(rng=rng)``) and of the random-pixel
        baseline (one stream per object from ``(rng, frame name, index)``).
    progress : callable(done, total, frame_name), optional
        Called after each frame.
    n_random : int
        Random valid pixels per object for the baseline.
    max_candidates : int
        Search grid size per object.

    Returns
    -------
    Evaluation
    """
    t_start = time.perf_counter()
    if params is None:
        param_sets: dict[str, ScoringParams] = {"default": preset("default")}
    elif isinstance(params, ScoringParams):
        param_sets = {"params": params}
    else:
        param_sets = dict(params)
    for name, p in param_sets.items():
        if not isinstance(p, ScoringParams):
            raise ValueError(f"params[{name!r}] must be a ScoringParams, got {type(p).__name__}")
    rows: list[EvalRow] = []
    frames_info: list[dict[str, Any]] = []
    notes: list[str] = []
    total = len(paths_or_frames)
    for i, item in enumerate(paths_or_frames):
        frame = item if isinstance(item, Frame) else read_frame(item)
        name = Path(item).stem if not isinstance(item, Frame) else _frame_name(frame, i)
        sensor = frame_sensor(frame, name)
        if frame.masks is None or frame.masks.shape[0] == 0:
            notes.append(f"{name}: skipped, no instance masks (the judge needs masks from the "
                         "data, not from the scorer's own segmenter)")
            frames_info.append({"frame": name, "sensor": sensor, "skipped": "no instance masks"})
            if progress is not None:
                progress(i + 1, total, name)
            continue
        noise = frame_noise(frame)
        _, valid = _back_project(frame.depth_m, frame.intrinsics)
        n_valid = (frame.masks & valid[None]).sum(axis=(1, 2))
        keep = [k for k in range(frame.masks.shape[0]) if n_valid[k] >= MIN_VALID_PIXELS]
        small = [k for k in range(frame.masks.shape[0]) if n_valid[k] < MIN_VALID_PIXELS]
        if small:
            notes.append(f"{name}: {len(small)} object(s) skipped with fewer than "
                         f"{MIN_VALID_PIXELS} valid pixels (indices {', '.join(map(str, small))})")
        frames_info.append({"frame": name, "sensor": sensor, "n_objects": len(keep),
                            "n_skipped_small": len(small), "noise": noise.to_dict()})
        scored: list[tuple[str, ScoringParams, Any]] = []  # params may hold dicts: not hashable
        searches: dict[tuple, tuple[SearchResult, int, int]] = {}
        for pname, p in param_sets.items():
            check = SealCheck.for_params(p)
            for m in methods:
                res = next((r for sm, sp, r in scored if sm == m and sp == p), None)
                if res is None:  # an identical parameter set is scored once
                    res = score_frame(frame, p, method=m, rng=rng)
                    scored.append((m, p, res))
                support = np.asarray(res.approach, dtype=np.float64)
                by_index = {o.index: o for o in res.objects}
                for k in keep:
                    mask = frame.masks[k]
                    skey = (k, check, tuple(np.round(support, 9)))
                    if skey not in searches:
                        search = search_object(frame, mask, support, check=check, noise=noise,
                                               max_candidates=max_candidates)
                        rnd = random_baseline(frame, mask, support, n=n_random, check=check,
                                              noise=noise, rng=_object_rng(rng, name, k))
                        searches[skey] = (search, sum(r.passed for r in rnd), len(rnd))
                    search, r_pass, r_n = searches[skey]
                    obj = by_index.get(k)
                    g = None if obj is None else obj.grasp
                    if g is None:
                        why = "not scored" if obj is None else obj.reason
                        rows.append(EvalRow(
                            name, sensor, k, _label(frame, k), m, pname, int(n_valid[k]), False,
                            "no grasp", None, None, None, None, None, search, support, r_pass, r_n,
                            scorer_reason=why))
                        continue
                    pick = check_grasp(frame, mask, np.asarray(g.point_m), np.asarray(g.approach),
                                       check=check, noise=noise)
                    rows.append(EvalRow(
                        name, sensor, k, _label(frame, k), m, pname, int(n_valid[k]), pick.passed,
                        pick.reason, bool(g.fallback), (int(g.pixel_uv[0]), int(g.pixel_uv[1])),
                        np.asarray(g.point_m, dtype=np.float64).copy(),
                        np.asarray(g.approach, dtype=np.float64).copy(), pick, search, support,
                        r_pass, r_n))
        if progress is not None:
            progress(i + 1, total, name)
    return Evaluation(tuple(rows), tuple(frames_info), tuple(notes), time.perf_counter() - t_start)


def _label(frame: Frame, k: int) -> str | None:
    return None if frame.labels is None else frame.labels[k]


# ---------------------------------------------------------------------------
# tables


def _rate(k: int, n: int) -> dict[str, Any]:
    from scipy.stats import binomtest

    if n == 0:
        return {"k": 0, "n": 0, "rate": None, "ci95": None}
    ci = binomtest(int(k), int(n)).proportion_ci(method="wilson")
    return {"k": int(k), "n": int(n), "rate": round(k / n, 4),
            "ci95": [round(float(ci.low), 4), round(float(ci.high), 4)]}


def _group_table(rows: Sequence[EvalRow], key: Callable[[EvalRow], tuple]) -> list[dict[str, Any]]:
    groups: dict[tuple, list[EvalRow]] = defaultdict(list)
    for r in rows:
        groups[key(r)].append(r)
    table = []
    for k, rs in groups.items():
        reachable = [r for r in rs if r.search.any_passed]
        table.append({
            "key": list(k),
            "objects": len(rs),
            "picks_pass": _rate(sum(r.pick_passed for r in rs), len(rs)),
            "search_any": _rate(len(reachable), len(rs)),
            "search_support": _rate(sum(r.search.support_passed for r in rs), len(rs)),
            "picks_pass_where_reachable": _rate(sum(r.pick_passed for r in reachable),
                                                len(reachable)),
            "fallbacks_where_reachable": sum(bool(r.fallback) for r in reachable),
            "fallbacks": sum(bool(r.fallback) for r in rs),
            "fail_reasons": dict(Counter(r.pick_reason for r in rs if not r.pick_passed)),
        })
    return table


def summarise(evaluation: Evaluation | Sequence[EvalRow]) -> dict[str, Any]:
    """Tables of an evaluation (plain dicts, JSON-ready).

    ``methods``: per (preset, method), picks passing the check over all objects
    and over the objects where the "any approach" search finds a passing point
    (Wilson 95 % intervals), fallbacks among those; ``frames`` and ``sensors``:
    the same per frame and per sensor; ``random``: per (preset, sensor) and in
    total, the fraction of random valid mask pixels passing with the support
    approach (each object counted once per preset, not once per method).
    """
    if isinstance(evaluation, Evaluation):
        rows, frames, notes = evaluation.rows, evaluation.frames, evaluation.notes
    else:
        rows, frames, notes = tuple(evaluation), (), ()
    out: dict[str, Any] = {
        "methods": _group_table(rows, lambda r: (r.preset, r.method)),
        "frames": _group_table(rows, lambda r: (r.preset, r.method, r.frame)),
        "sensors": _group_table(rows, lambda r: (r.preset, r.method, r.sensor)),
    }
    once: dict[tuple, EvalRow] = {}
    for r in rows:
        once.setdefault((r.preset, r.frame, r.object), r)
    random: dict[tuple, list[int]] = defaultdict(lambda: [0, 0])
    for (preset_name, _, _), r in once.items():
        for key in ((preset_name, r.sensor), (preset_name, "all")):
            random[key][0] += r.random_passed
            random[key][1] += r.random_n
    order = sorted(random, key=lambda k: (k[0], k[1] == "all", k[1]))
    out["random"] = [{"key": list(k), **_rate(*random[k])} for k in order]
    out["noise"] = [{"frame": f["frame"], "sensor": f["sensor"], **f["noise"]}
                    for f in frames if "noise" in f]
    n_frames = sum("noise" in f for f in frames)
    out["counts"] = {
        "frames_evaluated": n_frames,
        "frames_skipped": len(frames) - n_frames,
        "objects_evaluated": sum(f.get("n_objects", 0) for f in frames),
        "objects_skipped_small": sum(f.get("n_skipped_small", 0) for f in frames),
    }
    out["notes"] = list(notes)
    return out


def _fmt_rate(r: dict[str, Any]) -> str:
    if not r["n"]:
        return "-"
    lo, hi = r["ci95"]
    return f"{r['k']}/{r['n']} {100 * r['rate']:.0f}% [{100 * lo:.0f}-{100 * hi:.0f}]"


def format_summary(summary: dict[str, Any]) -> str:
    """The tables of :func:`summarise` as plain text."""
    lines: list[str] = []
    c = summary.get("counts")
    if c and (c["frames_evaluated"] or c["frames_skipped"]):
        lines.append(f"frames: {c['frames_evaluated']} evaluated, {c['frames_skipped']} skipped; "
                     f"objects: {c['objects_evaluated']} evaluated, {c['objects_skipped_small']} "
                     f"skipped (< {MIN_VALID_PIXELS} valid px)")
        lines.append("")
    head = (f"{'preset':<8} {'method':<7} {'obj':>4} {'reachable (any)':>20} "
            f"{'reach (support)':>20} {'picks pass':>20} {'picks pass | reachable':>22} "
            f"{'fallb|reach':>11}  fail reasons")
    lines.append("Picks judged by the seal check (k/n rate [Wilson 95%])")
    lines.append(head)
    for t in summary["methods"]:
        preset_name, method = t["key"]
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(t["fail_reasons"].items()))
        lines.append(f"{preset_name:<8} {method:<7} {t['objects']:>4} "
                     f"{_fmt_rate(t['search_any']):>20} "
                     f"{_fmt_rate(t['search_support']):>20} {_fmt_rate(t['picks_pass']):>20} "
                     f"{_fmt_rate(t['picks_pass_where_reachable']):>22} "
                     f"{t['fallbacks_where_reachable']:>11}  {reasons}")
    for title, key, width in (("Per sensor", "sensors", 22), ("Per frame", "frames", 34)):
        lines.append("")
        lines.append(title)
        lines.append(f"{'preset':<8} {'method':<7} {title.split()[1]:<{width}} {'obj':>4} "
                     f"{'reachable (any)':>20} {'picks pass':>20} {'picks pass | reachable':>22}")
        for t in sorted(summary[key], key=lambda t: (t["key"][0], t["key"][2], t["key"][1])):
            preset_name, method, what = t["key"]
            lines.append(f"{preset_name:<8} {method:<7} {what:<{width}} {t['objects']:>4} "
                         f"{_fmt_rate(t['search_any']):>20} {_fmt_rate(t['picks_pass']):>20} "
                         f"{_fmt_rate(t['picks_pass_where_reachable']):>22}")
    lines.append("")
    lines.append("Random valid mask pixels passing with the support approach (baseline)")
    for t in summary["random"]:
        lines.append(f"{t['key'][0]:<8} {t['key'][1]:<30} {_fmt_rate(t)}")
    if summary.get("noise"):
        lines.append("")
        lines.append("Depth noise model sigma(z) = max(c z^2, q(z)/sqrt(12)), at the median depth")
        lines.append(f"{'frame':<34} {'c (1/m)':>9} {'z (m)':>7} {'sigma (mm)':>10} {'q (mm)':>8}")
        for n in summary["noise"]:
            lines.append(f"{n['frame']:<34} {n['c_per_m']:>9.5f} {n['median_depth_m']:>7.3f} "
                         f"{n['sigma_at_median_mm']:>10.3f} {n['quant_step_at_median_mm']:>8.4f}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------
# failure overlays


def failure_overlay(frame: Frame, row: EvalRow, *, check: SealCheck | None = None,
                    min_height: int = 360) -> np.ndarray:
    """(h, w, 3) uint8 RGB image of a failed pick.

    The object's crop (enlarged to at least ``min_height`` rows) with its mask
    outline (white), the pick's footprint (red), the best passing search point's
    footprint (green: with the support approach if one passes, else the
    any-approach one) and the reason in a header.
    """
    import cv2

    check = SealCheck() if check is None else check
    mask = frame.masks[row.object]
    cloud, valid = _back_project(frame.depth_m, frame.intrinsics)
    on = mask & valid
    z = float(np.median(cloud[..., 2][on])) if on.any() else 1.0
    margin = int(max(20, 2 * check.cup_diameter_m * frame.intrinsics.f_px / z))
    rows_, cols_ = np.nonzero(mask)
    h, w = frame.shape
    r0, r1 = max(0, rows_.min() - margin), min(h, rows_.max() + margin + 1)
    c0, c1 = max(0, cols_.min() - margin), min(w, cols_.max() + margin + 1)
    scale = max(1, math.ceil(min_height / (r1 - r0)))
    size = ((c1 - c0) * scale, (r1 - r0) * scale)
    img = cv2.resize(np.ascontiguousarray(frame.rgb[r0:r1, c0:c1]), size,
                     interpolation=cv2.INTER_NEAREST)
    img = (0.75 * img).astype(np.uint8)
    m = cv2.resize(mask[r0:r1, c0:c1].astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, (255, 255, 255), 1)
    shift = 4  # sub-pixel drawing: coordinates in 1/16 px

    def to_px(uv: np.ndarray) -> np.ndarray:
        # original pixel centre u -> enlarged pixel centre (u - c0 + 0.5) * scale - 0.5
        xy = (np.asarray(uv) - [c0 - 0.5, r0 - 0.5]) * scale - 0.5
        return np.round(xy * (1 << shift)).astype(np.int32)

    def draw(point: np.ndarray, approach: np.ndarray, colour: tuple[int, int, int]) -> None:
        poly = footprint_polygon(point, approach, frame.intrinsics, check.radius_m)
        if poly is None:
            return
        cv2.polylines(img, [to_px(poly)], True, colour, 2, cv2.LINE_AA, shift)
        centre = to_px(_project(np.asarray(point, dtype=np.float64), frame.intrinsics))
        cv2.circle(img, (int(centre[0]), int(centre[1])), 3 << shift, colour, -1, cv2.LINE_AA,
                   shift)

    s = row.search
    best_uv, best_app = None, None
    if s.support_best_uv is not None:
        best_uv, best_app = s.support_best_uv, row.support_approach
    elif s.any_best_uv is not None:
        best_uv, best_app = s.any_best_uv, s.any_best_approach
    if best_uv is not None:
        draw(cloud[best_uv[1], best_uv[0]], best_app, (40, 220, 40))
    if row.pick_point_m is not None:
        draw(row.pick_point_m, row.pick_approach, (255, 40, 40))
    p = row.pick
    text = [f"{row.frame} obj{row.object} {row.method}/{row.preset}: {row.pick_reason}"]
    if p is not None:
        text.append(f"cover {p.coverage:.2f} valid {p.valid_fraction:.2f} "
                    f"p90 {1e3 * p.p90_m:.2f}/{1e3 * p.tol_m:.2f} mm tilt {p.tilt_deg:.1f} deg "
                    f"view {p.view_deg:.0f} deg" + (" fallback" if row.fallback else ""))
    elif row.scorer_reason:
        text.append(f"scorer: {row.scorer_reason}"[:90])
    text.append("green: best passing search point" if best_uv is not None
                else "no passing point found by the search")
    bar = np.full((18 * len(text) + 8, max(img.shape[1], 560), 3), 30, np.uint8)
    for i, line in enumerate(text):
        cv2.putText(bar, line, (6, 18 * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (240, 240, 240), 1, cv2.LINE_AA)
    canvas = np.full((bar.shape[0] + img.shape[0], bar.shape[1], 3), 30, np.uint8)
    canvas[: bar.shape[0]] = bar
    canvas[bar.shape[0]:, : img.shape[1]] = img
    return canvas
