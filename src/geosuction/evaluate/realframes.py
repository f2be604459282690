"""An independent seal check for suction grasps on real RGB-D frames.

The scorer (``geosuction.score_frame``) and this judge share no code and no
terms: the judge back-projects depth itself, fits its own planes, finds the
frame's support itself and measures the sensor's noise floor on it. It imports
from geosuction only the frame reader, the frame and parameter types,
:func:`~geosuction.score_frame` (to get the picks it judges) and
:func:`~geosuction.params.preset`.

**The judged surface** is the best geometry the frame has: its reference depth
(``Frame.depth_ref_m``: the ``depth_ref`` key of the ``.npz``, or ClearGrasp's
``depth_opaque_ref``, the same view captured with the transparent objects
replaced by opaque copies) when it carries one, its raw depth otherwise. The
scorer never reads the reference, so a pick made on depth that shows the table
through a bottle is judged against the bottle. Everything below (points,
footprint, measured pixels, planes, the support and its noise floor) is read
from the judged surface.

The check (:class:`SealCheck`), for a grasp at contact point ``p`` with
approach ``a`` (unit, the way the cup travels) on an object mask ``M``, cup
lip diameter ``D`` (the scoring parameters' ``cup_diameter_m``, 15 mm by
default) and radius ``r = D / 2``. The thresholds are those of a 15 mm
silicone bellows cup (1.5 folds), fixed from its physics before any result was
seen, and never tuned to one:

1. **Footprint.** The lip disk of radius ``r`` centred at ``p`` in the plane
   perpendicular to ``a``, seen by the camera: a pixel is in the footprint when
   its ray meets that plane inside the disk (the exact filled ellipse; the
   64-gon of the lip circle filled with ``cv2.fillPoly`` gives the same pixels
   up to the boundary, which a test pins). A disk seen more than
   ``max_view_deg`` (80) from the line of sight is "unmeasured": a limit of
   the judge, whose sliver of a footprint would show the surface far off the
   disk, not of the cup.
2. **On the surface** ("off surface"). A least-squares plane (the smallest
   eigenvector of the covariance) is fitted to the judged points of the
   footprint pixels on ``M`` (at least 6, spanning two directions, else
   "unmeasured"). Going from ``p`` along the approach, the plane must be met
   within ``max_off_surface_m`` = 5 mm (the tilt taken at most
   ``max_tilt_deg``: ``|n . (p - c)| / max(|n . a|, cos 30 deg)`` for the
   plane through ``c`` with normal ``n``). The robot drives the cup to ``p``;
   the bellows' stroke (a few millimetres for a 15 mm 1.5-fold bellows) takes
   up a surface that is a little nearer or farther. A point more than that
   behind the surface drives the cup into the object, a point more than that
   in front never touches it. A point seen through a transparent object (the
   depth shows the table 5-11 cm behind the bottle's face) lies behind the
   object's surface along the approach as along the camera ray. The distance
   is taken along the approach, the way the cup travels, and not along the
   ray: on a face seen at grazing incidence (a table top 80 degrees from the
   line of sight) a point 1 mm above the surface is 6-8 mm from it along the
   ray while the cup travels 1 mm. The ray distance is reported
   (``off_ray_m``) as a diagnostic.
3. **On the object and measured.** At least ``min_on_mask`` = 95 % of the
   footprint pixels lie in ``M`` ("overhang" otherwise: a lip over the edge
   leaks), and at least ``min_measured`` = 95 % lie in ``M`` *and* are
   measured ("unmeasured" otherwise). A pixel is measured when a valid depth
   sample lies within ``max_gap_m`` = 1.5 mm of it (the image-plane distance
   between pixel centres, in metres at the footprint's depth: a distance
   transform of the invalid pixels). The lip is a ring of silicone a few
   millimetres wide: it bridges an unmeasured strip up to about 3 mm wide
   between samples (grid-sparse depth projected from another camera, as in
   the ``apc2016_shelf_*`` frames, leaves one-pixel gaps, about 1 mm at
   0.6 m), and the surface there is as well known as anywhere; a hole wider
   than that has a core farther than 1.5 mm from every sample, which could be
   a hole in the object the lip sinks into or a transparent face the sensor
   did not see. The 5 % slack is the pixelated boundary of the disk (a 15 mm
   disk at 0.6 m with a 600 px focal length covers about 177 pixels, a fifth
   of them on its rim).
4. **Flat** ("not flat"). The ``residual_quantile`` (95th percentile) of the
   absolute residuals of that plane, with the sensor's own noise floor removed
   in quadrature, ``sqrt(max(p95**2 - floor(z)**2, 0))``, is at most
   ``residual_per_diameter * D`` = 1.5 mm for the 15 mm cup. The lip must
   deform to meet the surface's departure from a plane before the vacuum
   holds; the silicone of a 15 mm lip gives about 1.5 mm. The bound scales
   with ``D`` (``residual_per_diameter`` = 0.1): a geometrically similar cup
   has a lip whose height, width and so the deviation it absorbs grow in
   proportion to its size. The measured p95 is the surface's departure and the sensor's noise added
   (independent, so their squares add); the noise part is measured on the
   frame's flat support (below) and removed. Cross-check: SuctionNet-1Billion
   scores the seal of a 10 mm-radius ring (a 20 mm cup) as
   ``exp(-1e5 * mean((h - mean(h))**2))`` over the lip heights ``h``
   (metres) in 72 sectors, no plane fitted: 0.8 at 1.5 mm RMS, 0.5 at 2.6 mm.
   A p95 of 1.5 mm is an RMS of about 0.77 mm for Gaussian residuals: our
   bound on a 15 mm cup is stricter than their 0.8 level on a 20 mm one,
   as the smaller lip requires. Their ring is also required on the object in
   every 5 degree sector, as the 95 % coverage is here.
5. **Tilt** ("tilt"). The angle between that plane's normal and ``a``
   (sign-insensitive) is at most ``max_tilt_deg`` = 30 degrees: the bellows'
   folds let the lip turn to meet a surface inclined to the approach; beyond
   that the lip touches on one side first and slides or peels. (A flat cup
   tolerates much less; SuctionNet's labels approach along the surface normal
   and allow no tilt.)

**The noise floor** (:func:`frame_noise`). The judge finds the frame's support
itself: planes are fitted to cup-sized disks on a grid over the valid pixels
outside every mask, the one with the most inliers (within ``max(3 mm,
3 sigma)``) among those pixels is refined by least squares, and its inliers are
the flat support. On a grid of cup-sized disks on the support, seen along its
normal and fully measured, the same fit gives the p95 of the residuals; the
median over at least 20 disks is the floor at the support's depth ``z_s``.
At another depth ``floor(z) = floor_s * min(1, (z / z_s)**2)`` (axial noise of
triangulating sensors grows with ``z**2``; never more than on the support, so
an object in front of the support is judged more strictly, never less). A
frame with no such support has no floor (0): the check is then stricter.

A second, diagnostic noise model is reported per frame: ``sigma(z) =
max(c z**2, q(z) / sqrt(12))``, ``c`` from robust second differences of the
depth along rows and columns (``d2 = z[i-1] - 2 z[i] + z[i+1]``, variance
``6 sigma**2`` for independent noise; triplets with an invalid pixel or a jump
above ``max_jump_m`` are dropped; ``c = 1.4826 median(|d2| / z**2) /
sqrt(6)``) and ``q(z)`` the median spacing of the distinct depth values within
2 cm of ``z``. It sets the support's inlier tolerance; it is not a criterion.

Conventions: camera frame x right, y down, z forward; pixel ``(u, v) = (col,
row)``; metres.
"""

from __future__ import annotations

import math
import re
import time
import zlib
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..frame import Frame, Intrinsics
from ..io import read_frame
from ..params import ScoringParams, preset
from ..pipeline import METHODS, score_frame

__all__ = [
    "SealCheck",
    "CheckResult",
    "FrameNoise",
    "SearchResult",
    "EvalRow",
    "Evaluation",
    "REASONS",
    "SCORE_BINS",
    "judged_depth",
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

#: Objects with fewer valid (judged) pixels than this are not evaluated (counted in a note).
MIN_VALID_PIXELS = 200
#: Fewest valid on-mask footprint points for a plane fit.
MIN_FIT_POINTS = 6
#: The fit's points must spread at least this fraction of the cup radius (standard
#: deviation) in their narrower in-plane direction; a full disk spreads r / 2.
MIN_SPAN_FRACTION = 0.1
#: Failure reasons, in the order they are tested.
REASONS = ("unmeasured", "off surface", "overhang", "not flat", "tilt")
#: Edges of the grasp-score bins of the reliability table (the last bin includes 1).
SCORE_BINS = (0.0, 0.5, 0.7, 0.8, 0.9, 0.95, 1.0)
#: A support needs this many inlier pixels, its floor this many fully measured disks
#: (per depth group; at most MAX_FLOOR_GROUPS groups).
MIN_SUPPORT_PIXELS = 2000
MIN_FLOOR_DISKS = 30
MAX_FLOOR_GROUPS = 8
#: The support is found with the inlier tolerance max(this, 3 sigma(z)) (metres) ...
SUPPORT_TOL_M = 0.01
#: ... and measured on the disks whose own plane lies within this angle of it.
SUPPORT_MAX_ANGLE_DEG = 15.0
#: Pixels (candidates x window) processed at once by the batched check.
_CHUNK_PIXELS = 200_000


@dataclass(frozen=True)
class SealCheck:
    """The cup's physics: the fixed thresholds of the independent seal check.

    The module docstring gives the physical reason for each value.

    Attributes
    ----------
    cup_diameter_m : float, metres
        Lip diameter D; take it from the scoring parameters with
        :meth:`for_params` so scorer and judge speak of the same cup (15 mm).
    max_off_surface_m : float, metres
        Largest distance, along the camera ray through the reported point,
        between that point and the judged surface under the cup (5 mm: the
        bellows' stroke).
    min_on_mask : float
        Fraction of footprint pixels that must lie on the object (0.95).
    min_measured : float
        Fraction of footprint pixels that must be on the object *and*
        measured (0.95).
    max_gap_m : float, metres
        A pixel is measured when a valid depth sample lies within this
        distance of it at the surface (1.5 mm: the gap the lip bridges is
        twice this).
    residual_quantile : float
        Quantile of the absolute plane residuals that is bounded (0.95).
    residual_per_diameter : float
        Bound on that quantile, noise floor removed, as a fraction of D
        (0.1: 1.5 mm for the 15 mm cup).
    max_tilt_deg : float, degrees
        Largest angle between surface normal and approach (30: the bellows).
    max_view_deg : float, degrees
        The judge's own measurement limit (80): a lip disk seen more obliquely
        than this is "unmeasured".
    """

    cup_diameter_m: float = 0.015
    max_off_surface_m: float = 0.005
    min_on_mask: float = 0.95
    min_measured: float = 0.95
    max_gap_m: float = 0.0015
    residual_quantile: float = 0.95
    residual_per_diameter: float = 0.1
    max_tilt_deg: float = 30.0
    max_view_deg: float = 80.0

    def __post_init__(self) -> None:
        # Not methods.base.check_fields (positive fields): the judge imports nothing of the
        # package beyond frame, io, params and pipeline (a test pins that).
        for name in ("cup_diameter_m", "max_off_surface_m", "max_gap_m",
                     "residual_per_diameter", "max_tilt_deg", "max_view_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SealCheck.{name} must be a positive number, got {value!r}")
        for name in ("min_on_mask", "min_measured", "residual_quantile"):
            value = getattr(self, name)
            if not (0.0 <= value <= 1.0):
                raise ValueError(f"SealCheck.{name} must be in [0, 1], got {value!r}")

    @property
    def radius_m(self) -> float:
        """Lip radius D / 2, metres."""
        return 0.5 * self.cup_diameter_m

    @property
    def residual_tol_m(self) -> float:
        """Bound on the residual quantile, noise floor removed (metres)."""
        return self.residual_per_diameter * self.cup_diameter_m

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
        First failed criterion (see :data:`REASONS`): "unmeasured",
        "off surface", "overhang", "not flat", "tilt".
    coverage : float
        Fraction of footprint pixels on the mask.
    measured_fraction : float
        Fraction of footprint pixels on the mask and measured (a valid sample
        within ``max_gap_m``).
    valid_fraction : float
        Fraction of footprint pixels on the mask with a valid sample at the
        pixel itself (diagnostic).
    p95_m, floor_m, residual_m, tol_m : float, metres
        Residual quantile of the fitted plane, the noise floor at the contact
        depth, the quantile with the floor removed in quadrature, and its
        bound (NaN if unfitted).
    off_surface_m : float, metres
        Signed distance from the reported point to the fitted plane along the
        approach (with the tilt taken at most ``max_tilt_deg``): what the
        bellows must take up; positive when the point lies behind the surface
        (NaN if unfitted).
    off_ray_m : float, metres
        Diagnostic: the same distance along the camera ray through the point
        (1 / cos(incidence) times the perpendicular one: on a surface seen at
        grazing incidence it grows without the cup travelling farther).
    tilt_deg : float, degrees
        Angle between fitted normal and approach (NaN if unfitted).
    normal : (3,) float64
        Unit normal of the fitted plane, facing the camera; NaN if unfitted.
    n_footprint : int
        Footprint pixels.
    view_deg : float, degrees
        Angle between the approach and the line of sight to the contact.
    spread_m : float, metres
        Diagnostic: 95th minus 5th percentile of the signed residuals (how far
        the lip deforms from its first contact to its last).
    """

    passed: bool
    reason: str | None
    coverage: float = math.nan
    measured_fraction: float = math.nan
    valid_fraction: float = math.nan
    p95_m: float = math.nan
    floor_m: float = math.nan
    residual_m: float = math.nan
    tol_m: float = math.nan
    off_surface_m: float = math.nan
    off_ray_m: float = math.nan
    tilt_deg: float = math.nan
    normal: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    n_footprint: int = 0
    spread_m: float = math.nan
    view_deg: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "passed": bool(self.passed),
            "reason": self.reason,
            "coverage": _num(self.coverage, 4),
            "measured_fraction": _num(self.measured_fraction, 4),
            "valid_fraction": _num(self.valid_fraction, 4),
            "p95_mm": _num(1e3 * self.p95_m, 4),
            "floor_mm": _num(1e3 * self.floor_m, 4),
            "residual_mm": _num(1e3 * self.residual_m, 4),
            "tol_mm": _num(1e3 * self.tol_m, 4),
            "off_surface_mm": _num(1e3 * self.off_surface_m, 3),
            "off_ray_mm": _num(1e3 * self.off_ray_m, 3),
            "tilt_deg": _num(self.tilt_deg, 3),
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


def judged_depth(frame: Frame) -> tuple[np.ndarray, str]:
    """The depth the judge reads and its name.

    Returns
    -------
    depth : (H, W) float32, metres
        ``frame.depth_ref_m`` when the frame carries a reference depth, else
        ``frame.depth_m``.
    surface : str
        ``"reference"`` or ``"raw"``.
    """
    if frame.depth_ref_m is not None:
        return frame.depth_ref_m, "reference"
    return frame.depth_m, "raw"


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


@dataclass(frozen=True, eq=False)
class _Surface:
    """The judged surface of one frame, computed once.

    cloud (H, W, 3) float64 metres; valid (H, W) bool; gap_px (H, W) float32,
    the distance in pixels from each pixel centre to the nearest valid one
    (0 on valid pixels, inf when the frame has none); surface "reference" or "raw".
    """

    cloud: np.ndarray
    valid: np.ndarray
    gap_px: np.ndarray
    surface: str


def _surface(frame: Frame) -> _Surface:
    import cv2

    depth, name = judged_depth(frame)
    cloud, valid = _back_project(depth, frame.intrinsics)
    if valid.all():
        gap = np.zeros(valid.shape, np.float32)
    elif not valid.any():
        gap = np.full(valid.shape, np.inf, np.float32)
    else:
        # distance of every non-zero (invalid) pixel to the nearest zero (valid) one
        gap = cv2.distanceTransform((~valid).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return _Surface(cloud, valid, gap, name)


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
# noise: the diagnostic model and the floor measured on the support


@dataclass(frozen=True, eq=False)
class FrameNoise:
    """A frame's noise: the floor of the residual quantile, and a diagnostic model.

    Attributes
    ----------
    c_per_m : float, 1/m
        Diagnostic axial noise coefficient: ``sigma = c z**2`` (z in metres).
    quant_depths_m, quant_steps_m : (B,) float64, metres
        Depth quantisation step ``q`` estimated at these depths (interpolated
        between them, held constant beyond).
    n_samples : int
        Second-difference samples ``c`` was estimated from.
    median_depth_m : float, metres
        Median valid depth of the frame (for reports).
    floor_depths_m, floor_p95s_m : (B,) float64, metres
        The residual quantile of cup-sized disks on the frame's flat support:
        the disks sorted by depth in groups of at least 20, each group's
        median depth and median quantile (empty when no support was found).
    floor_n_disks : int
        Disks the floor was measured on.
    floor_radius_m : float, metres
        Disk radius the floor was measured with (the cup's).
    support_pixels : int
        Inlier pixels of the support plane (0 when none was found).
    support_normal : (3,) float64
        Unit normal of the support, facing the camera (NaN without one).
    surface : str
        "reference" or "raw": the depth all of this was measured on.
    """

    c_per_m: float
    quant_depths_m: np.ndarray
    quant_steps_m: np.ndarray
    n_samples: int
    median_depth_m: float
    floor_depths_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    floor_p95s_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    floor_n_disks: int = 0
    floor_radius_m: float = math.nan
    support_pixels: int = 0
    support_normal: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    surface: str = "raw"

    def quant_step_m(self, z: Any) -> np.ndarray:
        """Quantisation step (metres) at depth(s) ``z`` (0 when unknown)."""
        z = np.asarray(z, dtype=np.float64)
        if self.quant_depths_m.size == 0:
            return np.zeros_like(z)
        return np.interp(z, self.quant_depths_m, self.quant_steps_m)

    def sigma_m(self, z: Any) -> np.ndarray:
        """Diagnostic depth noise (metres, 1 sigma) at depth(s) ``z`` (metres)."""
        z = np.asarray(z, dtype=np.float64)
        return np.maximum(self.c_per_m * z * z, self.quant_step_m(z) / math.sqrt(12.0))

    def floor_m(self, z: Any) -> np.ndarray:
        """Noise floor of the residual quantile (metres) at depth(s) ``z`` (metres).

        Interpolated between the support's depth groups; nearer than the
        nearest group it falls as ``z**2`` (never above the measured value),
        farther than the farthest it is held; 0 without a support.
        """
        z = np.asarray(z, dtype=np.float64)
        d, f = self.floor_depths_m, self.floor_p95s_m
        if d.size == 0:
            return np.zeros_like(z)
        near = f[0] * np.minimum(1.0, (z / d[0]) ** 2)
        return np.where(z < d[0], near, np.interp(z, d, f))

    def to_dict(self) -> dict[str, Any]:
        z = self.median_depth_m
        return {
            "surface": self.surface,
            "c_per_m": _num(self.c_per_m, 6),
            "median_depth_m": _num(z, 4),
            "sigma_at_median_mm": _num(1e3 * float(self.sigma_m(z)), 4),
            "quant_step_at_median_mm": _num(1e3 * float(self.quant_step_m(z)), 4),
            "n_samples": int(self.n_samples),
            "floor_at_median_mm": (_num(1e3 * float(self.floor_m(z)), 4)
                                   if self.floor_n_disks else None),
            "floor_depths_m": np.round(self.floor_depths_m, 4).tolist(),
            "floor_p95s_mm": np.round(1e3 * self.floor_p95s_m, 4).tolist(),
            "floor_n_disks": int(self.floor_n_disks),
            "support_pixels": int(self.support_pixels),
            "support_normal": (None if not np.all(np.isfinite(self.support_normal))
                               else _vec(self.support_normal)),
        }


def _noise_model(depth: np.ndarray, max_jump_m: float,
                 window_m: float) -> tuple[float, np.ndarray, np.ndarray, int, float]:
    """c, quantisation depths and steps, samples and median depth of ``depth``."""
    z = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(z) & (z > 0)
    if not valid.any():
        return 0.0, np.zeros(0), np.zeros(0), 0, math.nan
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
    return (c_est, np.asarray(depths), np.asarray(steps), int(ratio.size),
            float(np.median(z[valid])))


def _plane_through(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane (centroid, unit normal facing the camera) of (N, 3) points."""
    centroid = points.mean(axis=0)
    q = points - centroid
    _, vecs = np.linalg.eigh(q.T @ q)
    normal = vecs[:, 0]
    if normal @ centroid > 0:
        normal = -normal
    return centroid, normal


def _support(surf: _Surface, outside: np.ndarray, intrinsics: Intrinsics, check: SealCheck,
             tol_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The frame's flat support, measured with cup-sized disks.

    Deterministic. Disks on a grid over the valid pixels of ``outside`` (the
    pixels of no object) are fitted; those fully on ``outside`` and measured
    are the flat candidates, and their planes the hypotheses. The hypothesis
    with the most valid ``outside`` pixels within ``tol_m`` is refined by least
    squares on them (twice). The support's disks are the flat candidates
    centred within ``tol_m`` of it whose own plane lies within
    ``SUPPORT_MAX_ANGLE_DEG`` of it: ``tol_m`` finds the support, the disks'
    own fits measure it, so a support that is warped over its extent (a
    stereo camera's depth bias across a long table) is still measured
    locally.

    Returns
    -------
    (inliers (H, W) bool, anchor (3,), normal (3,) facing the camera,
    disk centres (D, 3)) or None when fewer than ``MIN_SUPPORT_PIXELS``
    inliers or ``MIN_FLOOR_DISKS`` disks are found.
    """
    good = outside & surf.valid
    if int(good.sum()) < MIN_SUPPORT_PIXELS:
        return None
    cand, _ = _grid(outside, surf.valid, 600)
    centres = surf.cloud[cand[:, 0], cand[:, 1]]
    optical = np.broadcast_to(np.array([0.0, 0.0, 1.0]), centres.shape)
    out = _check_batch(surf, outside, intrinsics, centres, optical, check, np.zeros(len(cand)))
    flat = (out["fitted"] & (out["coverage"] >= check.min_on_mask)
            & (out["measured_fraction"] >= check.min_measured))
    if flat.sum() < MIN_FLOOR_DISKS:
        return None
    normals, anchors = out["normal"][flat], out["centroid"][flat]
    pts = surf.cloud[good]
    sample = pts[:: max(1, pts.shape[0] // 20000)]
    counts = (np.abs(sample @ normals.T - np.einsum("hk,hk->h", normals, anchors)) < tol_m).sum(0)
    best = int(np.argmax(counts))
    normal, anchor = normals[best], anchors[best]
    for _ in range(2):
        inl = np.abs((pts - anchor) @ normal) < tol_m
        if inl.sum() < 3:
            return None
        anchor, normal = _plane_through(pts[inl][:: max(1, int(inl.sum()) // 200000)])
    inliers = np.zeros(outside.shape, bool)
    inliers[good] = np.abs((pts - anchor) @ normal) < tol_m
    if inliers.sum() < MIN_SUPPORT_PIXELS:
        return None
    cos_max = math.cos(math.radians(SUPPORT_MAX_ANGLE_DEG))
    on = (flat & (np.abs((centres - anchor) @ normal) < tol_m)
          & (np.abs(np.nan_to_num(out["normal"]) @ normal) >= cos_max))
    if on.sum() < MIN_FLOOR_DISKS:
        return None
    return inliers, anchor, normal, centres[on]


def frame_noise(frame: Frame, *, check: SealCheck | None = None, max_jump_m: float = 0.01,
                window_m: float = 0.02) -> FrameNoise:
    """Measure the frame's noise floor on its flat support (and the diagnostic model).

    See the module docstring. Everything is read from the judged surface
    (:func:`judged_depth`); the support is searched outside every mask of the
    frame (over the whole frame when it has none). Deterministic.

    Parameters
    ----------
    frame : Frame
    check : SealCheck, optional
        The cup whose disk the floor is measured with; default ``SealCheck()``.
    max_jump_m : float, metres
        Second-difference triplets with a larger jump between neighbours are
        edges and are dropped (diagnostic model).
    window_m : float, metres
        Half-width of the depth window in which the quantisation step is measured.

    Returns
    -------
    FrameNoise
    """
    check = SealCheck() if check is None else check
    return _frame_noise(frame, _surface(frame), check, max_jump_m, window_m)


def _frame_noise(frame: Frame, surf: _Surface, check: SealCheck, max_jump_m: float = 0.01,
                 window_m: float = 0.02) -> FrameNoise:
    depth, _ = judged_depth(frame)
    c, qd, qs, n, zmed = _noise_model(depth, max_jump_m, window_m)
    base = FrameNoise(c, qd, qs, n, zmed, floor_radius_m=check.radius_m, surface=surf.surface)
    if not math.isfinite(zmed):  # no valid depth at all
        return base
    masks = frame.masks
    outside = (np.ones(surf.valid.shape, bool) if masks is None or masks.shape[0] == 0
               else ~masks.any(axis=0))
    tol = max(SUPPORT_TOL_M, 3.0 * float(base.sigma_m(zmed)))
    found = _support(surf, outside, frame.intrinsics, check, tol)
    if found is None:
        return base
    inliers, _, normal, centres = found
    # The floor: the same disks seen along the support's normal, as the check sees a contact.
    into = np.broadcast_to(-normal, centres.shape)
    out = _check_batch(surf, outside, frame.intrinsics, centres, into, check,
                       np.zeros(len(centres)))
    keep = (out["fitted"] & (out["coverage"] >= check.min_on_mask)
            & (out["measured_fraction"] >= check.min_measured))
    common = dict(c_per_m=c, quant_depths_m=qd, quant_steps_m=qs, n_samples=n,
                  median_depth_m=zmed, floor_radius_m=check.radius_m,
                  support_pixels=int(inliers.sum()), support_normal=normal.copy(),
                  surface=surf.surface)
    n_keep = int(keep.sum())
    if n_keep < MIN_FLOOR_DISKS:
        return FrameNoise(**common)
    order = np.argsort(centres[keep, 2], kind="stable")
    z_sorted, p_sorted = centres[keep, 2][order], out["p95"][keep][order]
    groups = np.array_split(np.arange(n_keep), min(n_keep // MIN_FLOOR_DISKS, MAX_FLOOR_GROUPS))
    return FrameNoise(**common,
                      floor_depths_m=np.array([np.median(z_sorted[g]) for g in groups]),
                      floor_p95s_m=np.array([np.median(p_sorted[g]) for g in groups]),
                      floor_n_disks=n_keep)


# ---------------------------------------------------------------------------
# the check, batched over candidates


def _check_batch(surf: _Surface, mask: np.ndarray, intrinsics: Intrinsics, centres: np.ndarray,
                 approaches: np.ndarray, check: SealCheck,
                 floor_m: np.ndarray) -> dict[str, np.ndarray]:
    """The seal check's measurements for N contacts at once.

    Every output is (N,) (``normal`` and ``centroid`` (N, 3)); ``floor_m`` (N,)
    is the noise floor at each contact.
    """
    n = centres.shape[0]
    out = _empty_measurements(n, check, floor_m)
    if n == 0:
        return out
    dist = np.linalg.norm(centres, axis=1)
    u0, v0, wu, wv = _disk_windows(centres, approaches, dist, intrinsics, check, out)
    idx = np.flatnonzero(out["ok_geom"])
    if idx.size == 0:
        return out
    for sel, side_u, side_v in _window_chunks(idx, wu, wv):
        _measure_chunk(surf, mask, intrinsics, centres[sel], approaches[sel], dist[sel], check,
                       out, sel, u0[sel], v0[sel], side_u, side_v)
    with np.errstate(invalid="ignore"):
        out["residual"] = np.sqrt(np.maximum(out["p95"] ** 2 - out["floor"] ** 2, 0.0))
    out["residual"][~out["fitted"]] = np.nan
    return out


def _empty_measurements(n: int, check: SealCheck, floor_m: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`_check_batch`'s outputs before any contact is measured (NaN, zero, False)."""
    nan = np.full(n, np.nan)
    out = {
        "coverage": np.zeros(n), "measured_fraction": np.zeros(n), "valid_fraction": np.zeros(n),
        "p95": nan.copy(), "spread": nan.copy(), "off_surface": nan.copy(),
        "off_ray": nan.copy(), "tilt": nan.copy(),
        "normal": np.full((n, 3), np.nan), "centroid": np.full((n, 3), np.nan),
        "n_fp": np.zeros(n, np.int64), "ok_geom": np.zeros(n, bool),
        "fitted": np.zeros(n, bool), "view_deg": nan.copy(),
        "floor": np.asarray(floor_m, dtype=np.float64).copy(),
        "tol": np.full(n, check.residual_tol_m),
    }
    out["residual"] = nan.copy()
    return out


def _disk_windows(centres: np.ndarray, approaches: np.ndarray, dist: np.ndarray,
                  intrinsics: Intrinsics, check: SealCheck,
                  out: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """Each cup disk's pixel window ``(u0, v0, wu, wv)`` (N,) int64 each; ``out["view_deg"]``
    and ``out["ok_geom"]`` (in front of the camera, seen at most ``max_view_deg`` off its
    axis, a window under 4000 px a side) are set."""
    ring = _circle(centres, approaches, check.radius_m)
    ok = np.all(ring[..., 2] > 1e-6, axis=1) & (centres[:, 2] > 1e-6)
    sight = np.abs(np.einsum("nk,nk->n", approaches, centres)) / np.maximum(dist, 1e-12)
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
    return u0, v0, wu, wv


def _window_chunks(idx: np.ndarray, wu: np.ndarray,
                   wv: np.ndarray) -> Iterator[tuple[np.ndarray, int, int]]:
    """Chunks of the candidates ``idx`` whose windows share one padded size (the largest
    chunk whose padded windows stay within :data:`_CHUNK_PIXELS`), with that size."""
    order = idx[np.argsort(wu[idx] * wv[idx], kind="stable")]
    area = (wu * wv)[order]
    start = 0
    while start < order.size:
        cost = np.arange(1, order.size - start + 1) * area[start:]
        stop = start + max(1, int(np.searchsorted(cost, _CHUNK_PIXELS, side="right")))
        sel = order[start:stop]
        yield sel, int(wu[sel].max()), int(wv[sel].max())
        start = stop


def _measure_chunk(surf: _Surface, mask: np.ndarray, intrinsics: Intrinsics, p: np.ndarray,
                   a: np.ndarray, dist: np.ndarray, check: SealCheck, out: dict[str, np.ndarray],
                   sel: np.ndarray, u0: np.ndarray, v0: np.ndarray, side_u: int,
                   side_v: int) -> None:
    """Measure the contacts ``sel`` (centres ``p``, approaches ``a``, ranges ``dist``) into
    ``out``: the footprint's fractions, then the plane fit where enough pixels are valid."""
    vi, ui, fp, on, measured, good = _footprint_pixels(surf, mask, intrinsics, p, a, check,
                                                       u0, v0, side_u, side_v)
    n_fp = fp.sum(axis=(1, 2))
    n_good = good.sum(axis=(1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        for key, what in (("coverage", on), ("measured_fraction", measured),
                          ("valid_fraction", good)):
            out[key][sel] = np.where(n_fp > 0, what.sum(axis=(1, 2)) / n_fp, 0.0)
    out["n_fp"][sel] = n_fp
    fit = n_good >= MIN_FIT_POINTS
    if not fit.any():
        return
    fitted = _fit_planes(surf, vi, ui, good, n_good, p, a, dist, check, fit)
    out["fitted"][sel] = fit
    for key in ("p95", "spread", "tilt", "off_surface", "off_ray"):
        out[key][sel] = np.where(fit, fitted[key], np.nan)
    for key in ("normal", "centroid"):
        out[key][sel] = np.where(fit[:, None], fitted[key], np.nan)


def _footprint_pixels(surf: _Surface, mask: np.ndarray, intrinsics: Intrinsics, p: np.ndarray,
                      a: np.ndarray, check: SealCheck, u0: np.ndarray, v0: np.ndarray,
                      side_u: int, side_v: int) -> tuple[np.ndarray, ...]:
    """The pixels of each contact's padded window (``vi``, ``ui``, clipped to the image) and
    (n, side_v, side_u) bool: in the cup disk (``fp``), on the mask, measured near the disk,
    and on the mask with a valid judged depth (``good``)."""
    h, w = mask.shape
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    gap_limit_px_m = check.max_gap_m * intrinsics.f_px  # gap_px * z / f <= max_gap
    r = check.radius_m
    uu = u0[:, None, None] + np.arange(side_u)[None, None, :]
    vv = v0[:, None, None] + np.arange(side_v)[None, :, None]
    uu, vv = np.broadcast_arrays(uu, vv)
    rays = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones(uu.shape)], axis=-1)
    num = np.einsum("nk,nk->n", a, p)[:, None, None]
    den = np.einsum("nijk,nk->nij", rays, a)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den  # the disk plane's depth z at each pixel (rays have z = 1)
    hit = rays * t[..., None] - p[:, None, None, :]
    with np.errstate(invalid="ignore"):
        fp = (t > 0) & np.isfinite(t) & (np.einsum("nijk,nijk->nij", hit, hit) <= r * r)
    inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
    ui = np.clip(uu, 0, w - 1)
    vi = np.clip(vv, 0, h - 1)
    on = fp & inside & mask[vi, ui]
    with np.errstate(invalid="ignore"):
        near = surf.gap_px[vi, ui] * np.where(fp, t, 0.0) <= gap_limit_px_m
    return vi, ui, fp, on, on & near, on & surf.valid[vi, ui]


def _fit_planes(surf: _Surface, vi: np.ndarray, ui: np.ndarray, good: np.ndarray,
                n_good: np.ndarray, p: np.ndarray, a: np.ndarray, dist: np.ndarray,
                check: SealCheck, fit: np.ndarray) -> dict[str, np.ndarray]:
    """A plane through each contact's ``good`` pixels: its residual quantile ``p95``,
    ``spread``, ``tilt`` (degrees), ``off_surface`` and ``off_ray`` (metres), ``normal``
    and ``centroid``; ``fit`` (n,) bool is cleared where the points span no plane."""
    r = check.radius_m
    q = surf.cloud[vi, ui] - p[:, None, None, :]  # relative to the contact: no cancellation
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
    signed = np.einsum("nijk,nk->nij", qc, normal).reshape(len(p), -1)
    member = good.reshape(len(p), -1)
    p95 = _quantile(np.where(member, np.abs(signed), np.inf), n_good, check.residual_quantile)
    signed = np.where(member, signed, np.inf)
    spread = _quantile(signed, n_good, 0.95) - _quantile(signed, n_good, 0.05)
    cosang = np.abs(np.einsum("nk,nk->n", normal, a))
    tilt = np.degrees(np.arccos(np.clip(cosang, 0.0, 1.0)))
    # The plane n . (x - c) = 0, c = p + mean. Along the approach the cup travels
    # n . (c - p) / (n . a) from p to the plane; with the tilt taken at most
    # max_tilt_deg that is -(n . (p - c)) / max(|n . a|, cos max_tilt) (> 0: p behind).
    centroid = p + mean
    height = -np.einsum("nk,nk->n", normal, mean)  # n . (p - c): > 0 in front
    off = -height / np.maximum(cosang, math.cos(math.radians(check.max_tilt_deg)))
    # Diagnostic: along the camera ray through p the plane is met at s = n . c / (n . p / |p|).
    along = np.einsum("nk,nk->n", normal, p) / dist
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.einsum("nk,nk->n", normal, centroid) / along
    off_ray = np.where(np.abs(along) > 1e-9, dist - s, np.nan)
    return {"p95": p95, "spread": spread, "tilt": tilt, "off_surface": off, "off_ray": off_ray,
            "normal": normal, "centroid": centroid}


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
        fitted = bool(out["fitted"][i])
        if not out["ok_geom"][i] or out["n_fp"][i] == 0:
            reasons.append("unmeasured")
        elif fitted and not abs(out["off_surface"][i]) <= check.max_off_surface_m:
            reasons.append("off surface")  # NaN (a plane along the ray) fails here too
        elif out["coverage"][i] < check.min_on_mask:
            reasons.append("overhang")
        elif out["measured_fraction"][i] < check.min_measured or not fitted:
            reasons.append("unmeasured")
        elif out["residual"][i] > out["tol"][i]:
            reasons.append("not flat")
        elif out["tilt"][i] > check.max_tilt_deg:
            reasons.append("tilt")
        else:
            reasons.append(None)
    return np.array([r is None for r in reasons], bool), reasons


def _result(out: dict[str, np.ndarray], i: int, passed: bool, reason: str | None) -> CheckResult:
    return CheckResult(
        passed=bool(passed), reason=reason, coverage=float(out["coverage"][i]),
        measured_fraction=float(out["measured_fraction"][i]),
        valid_fraction=float(out["valid_fraction"][i]), p95_m=float(out["p95"][i]),
        floor_m=float(out["floor"][i]), residual_m=float(out["residual"][i]),
        tol_m=float(out["tol"][i]), off_surface_m=float(out["off_surface"][i]),
        off_ray_m=float(out["off_ray"][i]),
        tilt_deg=float(out["tilt"][i]), normal=out["normal"][i].copy(),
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


def _noise_for(frame: Frame, surf: _Surface, check: SealCheck,
               noise: FrameNoise | None) -> FrameNoise:
    if noise is None:
        return _frame_noise(frame, surf, check)
    if noise.floor_n_disks and not math.isclose(noise.floor_radius_m, check.radius_m,
                                                rel_tol=1e-6):
        raise ValueError(f"noise was measured with a {2e3 * noise.floor_radius_m:g} mm cup, the "
                         f"check is for {1e3 * check.cup_diameter_m:g} mm: "
                         "frame_noise(frame, check=check)")
    return noise


def _check_points(frame: Frame, surf: _Surface, mask: np.ndarray, pts: np.ndarray,
                  app: np.ndarray, check: SealCheck, noise: FrameNoise) -> list[CheckResult]:
    out = _check_batch(surf, mask, frame.intrinsics, pts, app, check, noise.floor_m(pts[:, 2]))
    passed, reasons = _verdicts(out, check)
    return [_result(out, i, passed[i], reasons[i]) for i in range(pts.shape[0])]


def check_points(frame: Frame, mask: np.ndarray, points_m: Any, approaches: Any, *,
                 check: SealCheck | None = None, noise: FrameNoise | None = None,
                 ) -> list[CheckResult]:
    """The seal check for many contacts on one object at once.

    Parameters
    ----------
    frame : Frame
        Judged on its reference depth when it has one (:func:`judged_depth`).
    mask : (H, W) bool
        The object's mask.
    points_m : (N, 3) float, metres
        Contact points, camera frame.
    approaches : (3,) or (N, 3) float
        Approach directions (normalised here).
    check : SealCheck, optional
        Default ``SealCheck()`` (a 15 mm cup).
    noise : FrameNoise, optional
        Default ``frame_noise(frame, check=check)``; pass it in when checking
        many grasps on one frame (it must be measured with the same cup).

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
    surf = _surface(frame)
    noise = _noise_for(frame, surf, check, noise)
    return _check_points(frame, surf, mask, pts, app / norm, check, noise)


def check_grasp(frame: Frame, mask: np.ndarray, point: Any, approach: Any, *,
                check: SealCheck | None = None, noise: FrameNoise | None = None) -> CheckResult:
    """The seal check for one grasp.

    Parameters
    ----------
    frame, mask : Frame, (H, W) bool
        As for :func:`check_points`: the frame, judged on its reference depth
        when it has one (:func:`judged_depth`), and the object's mask.
    point : (3,) float metres, or (2,) int pixel (u, v)
        The contact point in the camera frame, or its pixel (back-projected
        with the judged depth there; an invalid depth is "unmeasured").
    approach : (3,) float
        Direction the cup travels (into the surface), camera frame.
    check : SealCheck, optional
        Default ``SealCheck()`` (a 15 mm cup); ``SealCheck.for_params(params)``
        to judge the scorer's cup.
    noise : FrameNoise, optional
        Default ``frame_noise(frame, check=check)`` (pass it in when checking
        many grasps).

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
        z = float(judged_depth(frame)[0][v, u])
        if not (math.isfinite(z) and z > 0):
            _check_mask(frame, mask)
            return CheckResult(False, "unmeasured")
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
        The passing candidate with the smallest ``residual / tol`` (pixel (u, v)).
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
    rows, cols = np.nonzero(good)
    while True:
        keep = (rows % stride == 0) & (cols % stride == 0)
        if keep.sum() <= max_candidates:
            return np.stack([rows[keep], cols[keep]], axis=1), stride
        stride += 1


def _best(out: dict[str, np.ndarray], passed: np.ndarray) -> int | None:
    if not passed.any():
        return None
    ratio = np.where(passed, out["residual"] / out["tol"], np.inf)
    return int(np.argmin(ratio))


def search_object(frame: Frame, mask: np.ndarray, approach: Any, *, check: SealCheck | None = None,
                  noise: FrameNoise | None = None, max_candidates: int = 1500) -> SearchResult:
    """Try the seal check on a grid of candidate points over the object.

    The candidates are the judged surface's points on a grid over the mask's
    valid pixels. Two modes: (a) every candidate with ``approach`` (the
    frame's support approach); (b) "any approach": a plane is fitted under the
    footprint of the support approach, the footprint is re-projected with that
    plane's normal as the approach and the check is run with it (its own refit
    decides flatness and tilt).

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
    surf = _surface(frame)
    noise = _noise_for(frame, surf, check, noise)
    return _search(frame, surf, mask, a, check, noise, max_candidates)


def _search(frame: Frame, surf: _Surface, mask: np.ndarray, a: np.ndarray, check: SealCheck,
            noise: FrameNoise, max_candidates: int) -> SearchResult:
    cand, stride = _grid(mask, surf.valid, max_candidates)
    centres = surf.cloud[cand[:, 0], cand[:, 1]]
    floor = noise.floor_m(centres[:, 2])
    app = np.broadcast_to(a, centres.shape)
    out_s = _check_batch(surf, mask, frame.intrinsics, centres, app, check, floor)
    pass_s, reasons_s = _verdicts(out_s, check)
    fitted = np.all(np.isfinite(out_s["normal"]), axis=1)
    # The normal faces the camera, so -normal travels into the surface.
    app_any = np.where(fitted[:, None], -out_s["normal"], app)
    out_a = _check_batch(surf, mask, frame.intrinsics, centres, app_any, check, floor)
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

    Valid in the judged depth; returns one :class:`CheckResult` per sampled
    pixel (fewer when the mask has fewer valid pixels).
    """
    check = SealCheck() if check is None else check
    mask = _check_mask(frame, mask)
    a = _unit(approach, "approach")
    surf = _surface(frame)
    noise = _noise_for(frame, surf, check, noise)
    return _random(frame, surf, mask, a, n, np.random.default_rng(rng), check, noise)


def _random(frame: Frame, surf: _Surface, mask: np.ndarray, a: np.ndarray, n: int,
            rng: np.random.Generator, check: SealCheck, noise: FrameNoise) -> list[CheckResult]:
    rows, cols = np.nonzero(mask & surf.valid)
    if rows.size == 0:
        return []
    pick = rng.choice(rows.size, size=min(n, rows.size), replace=False)
    points = surf.cloud[rows[pick], cols[pick]]
    return _check_points(frame, surf, mask, points, np.broadcast_to(a, points.shape), check,
                         noise)


# ---------------------------------------------------------------------------
# evaluation over frames, methods and parameter sets


@dataclass(frozen=True, eq=False)
class EvalRow:
    """One object, one method, one parameter set: the pick and where a passing point exists.

    ``fallback`` is None when the scorer returned no grasp; ``pick_score`` is
    the grasp's score in [0, 1] (None without a grasp).
    """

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
    pick_score: float | None = None

    @property
    def search_any_passed(self) -> bool:
        return self.search.any_passed

    @property
    def search_support_passed(self) -> bool:
        return self.search.support_passed

    @property
    def confident(self) -> bool:
        """The scorer returned a grasp that is not a fallback (a robot takes it)."""
        return self.fallback is False

    def to_dict(self) -> dict[str, Any]:
        s = self.search
        return {
            "frame": self.frame, "sensor": self.sensor, "object": self.object,
            "label": self.label, "method": self.method, "preset": self.preset,
            "n_valid": self.n_valid, "pick_passed": self.pick_passed,
            "pick_reason": self.pick_reason, "fallback": self.fallback,
            "pick_score": None if self.pick_score is None else round(float(self.pick_score), 6),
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
        Per frame: name, sensor, judged surface, objects evaluated and
        skipped, noise (floor and diagnostic model).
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
    methods: Sequence[str] | None = None,
    params: ScoringParams | Mapping[str, ScoringParams] | None = None,
    *,
    rng: int = 0,
    progress: Callable[[int, int, str], None] | None = None,
    n_random: int = 20,
    max_candidates: int = 1500,
) -> Evaluation:
    """Score frames with the project's scorer and judge every pick with the seal check.

    The scorer sees the frame as it is (it never reads ``depth_ref_m``); the
    judge reads the reference depth when the frame carries one.

    Parameters
    ----------
    paths_or_frames : sequence of path or Frame
        Frames with instance masks; a frame without masks is skipped with a note
        (its masks would come from the scorer's own segmenter), so is every
        object with fewer than 200 valid (judged) pixels (counted in a note).
    methods : sequence of str, optional
        Scoring methods (``geosuction.METHODS`` keys); default every registered one.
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
    param_sets = _check_param_sets(params)
    methods = list(METHODS) if methods is None else methods
    rows: list[EvalRow] = []
    frames_info: list[dict[str, Any]] = []
    notes: list[str] = []
    total = len(paths_or_frames)
    for i, item in enumerate(paths_or_frames):
        frame = item if isinstance(item, Frame) else read_frame(item)
        name = Path(item).stem if not isinstance(item, Frame) else _frame_name(frame, i)
        frames_info.append(_evaluate_frame(frame, name, methods, param_sets, rows, notes, rng=rng,
                                           n_random=n_random, max_candidates=max_candidates))
        if progress is not None:
            progress(i + 1, total, name)
    return Evaluation(tuple(rows), tuple(frames_info), tuple(notes), time.perf_counter() - t_start)


def _check_param_sets(
    params: ScoringParams | Mapping[str, ScoringParams] | None,
) -> dict[str, ScoringParams]:
    """:func:`evaluate_frames`'s ``params`` as a non-empty mapping of name -> ScoringParams."""
    if params is None:
        param_sets: dict[str, ScoringParams] = {"default": preset("default")}
    elif isinstance(params, ScoringParams):
        param_sets = {"params": params}
    else:
        param_sets = dict(params)
    if not param_sets:
        raise ValueError("params must hold at least one parameter set")
    for name, p in param_sets.items():
        if not isinstance(p, ScoringParams):
            raise ValueError(f"params[{name!r}] must be a ScoringParams, got {type(p).__name__}")
    return param_sets


@dataclass(frozen=True, eq=False)
class _Judged:
    """One frame under evaluation: its judged surface, name, sensor, valid pixels per mask."""

    frame: Frame
    surf: _Surface
    name: str
    sensor: str
    n_valid: np.ndarray  # (N,) int: judged valid pixels in each mask


def _evaluate_frame(frame: Frame, name: str, methods: Sequence[str],
                    param_sets: dict[str, ScoringParams], rows: list[EvalRow], notes: list[str],
                    *, rng: int, n_random: int, max_candidates: int) -> dict[str, Any]:
    """Score one frame with every method and parameter set, append a row per object and pick
    to ``rows`` (and notes to ``notes``); the frame's entry of ``Evaluation.frames``."""
    sensor = frame_sensor(frame, name)
    if frame.masks is None or frame.masks.shape[0] == 0:
        notes.append(f"{name}: skipped, no instance masks (the judge needs masks from the "
                     "data, not from the scorer's own segmenter)")
        return {"frame": name, "sensor": sensor, "skipped": "no instance masks"}
    surf = _surface(frame)
    noises: dict[SealCheck, FrameNoise] = {}
    n_valid = (frame.masks & surf.valid[None]).sum(axis=(1, 2))
    keep = [k for k in range(frame.masks.shape[0]) if n_valid[k] >= MIN_VALID_PIXELS]
    small = [k for k in range(frame.masks.shape[0]) if n_valid[k] < MIN_VALID_PIXELS]
    if small:
        notes.append(f"{name}: {len(small)} object(s) skipped with fewer than "
                     f"{MIN_VALID_PIXELS} valid pixels (indices {', '.join(map(str, small))})")
    judged = _Judged(frame, surf, name, sensor, n_valid)
    scored: list[tuple[str, ScoringParams, Any]] = []  # params may hold dicts: not hashable
    searches: dict[tuple, tuple[SearchResult, int, int]] = {}
    for pname, p in param_sets.items():
        check = SealCheck.for_params(p)
        if check not in noises:
            noises[check] = _frame_noise(frame, surf, check)
        noise = noises[check]
        for m in methods:
            res = next((r for sm, sp, r in scored if sm == m and sp == p), None)
            if res is None:  # an identical parameter set is scored once
                res = score_frame(frame, p, method=m, rng=rng)
                scored.append((m, p, res))
            support = np.asarray(res.approach, dtype=np.float64)
            by_index = {o.index: o for o in res.objects}
            for k in keep:
                baseline = _baselines(judged, k, support, check, noise, searches, rng=rng,
                                      n_random=n_random, max_candidates=max_candidates)
                rows.append(_pick_row(judged, k, m, pname, by_index.get(k), support, check,
                                      noise, baseline))
    first = noises[SealCheck.for_params(next(iter(param_sets.values())))]
    return {"frame": name, "sensor": sensor, "surface": surf.surface,
            "n_objects": len(keep), "n_skipped_small": len(small), "noise": first.to_dict()}


def _baselines(judged: _Judged, k: int, support: np.ndarray, check: SealCheck,
               noise: FrameNoise, searches: dict[tuple, tuple[SearchResult, int, int]], *,
               rng: int, n_random: int,
               max_candidates: int) -> tuple[SearchResult, int, int]:
    """Object ``k``'s grid search and random-pixel baseline (passed, tried) along the support
    approach; computed once per object, cup and approach (cached in ``searches``)."""
    skey = (k, check, tuple(np.round(support, 9)))
    if skey not in searches:
        frame, surf, mask = judged.frame, judged.surf, judged.frame.masks[k]
        search = _search(frame, surf, mask, _unit(support, "support approach"),
                         check, noise, max_candidates)
        rnd = _random(frame, surf, mask, _unit(support, "support approach"),
                      n_random, _object_rng(rng, judged.name, k), check, noise)
        searches[skey] = (search, sum(r.passed for r in rnd), len(rnd))
    return searches[skey]


def _pick_row(judged: _Judged, k: int, method: str, pname: str, obj: Any, support: np.ndarray,
              check: SealCheck, noise: FrameNoise,
              baseline: tuple[SearchResult, int, int]) -> EvalRow:
    """The row of object ``k`` (``obj``, the scorer's result for it, or None) under ``method``
    and parameter set ``pname``: its pick judged by ``check``, beside its baselines."""
    frame, name, sensor = judged.frame, judged.name, judged.sensor
    search, r_pass, r_n = baseline
    n_valid = int(judged.n_valid[k])
    g = None if obj is None else obj.grasp
    if g is None:
        why = "not scored" if obj is None else obj.reason
        return EvalRow(
            name, sensor, k, _label(frame, k), method, pname, n_valid, False,
            "no grasp", None, None, None, None, None, search, support, r_pass, r_n,
            scorer_reason=why)
    point = np.asarray(g.point_m, dtype=np.float64)
    app = _unit(g.approach, "grasp approach")
    pick = _check_points(frame, judged.surf, frame.masks[k], point[None], app[None], check,
                         noise)[0]
    return EvalRow(
        name, sensor, k, _label(frame, k), method, pname, n_valid, pick.passed,
        pick.reason, bool(g.fallback), (int(g.pixel_uv[0]), int(g.pixel_uv[1])),
        point.copy(), np.asarray(g.approach, dtype=np.float64).copy(), pick,
        search, support, r_pass, r_n, pick_score=float(g.score))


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
        confident = [r for r in rs if r.fallback is False]
        fallback = [r for r in rs if r.fallback is True]
        table.append({
            "key": list(k),
            "objects": len(rs),
            "picks_pass": _rate(sum(r.pick_passed for r in rs), len(rs)),
            "search_any": _rate(len(reachable), len(rs)),
            "search_support": _rate(sum(r.search.support_passed for r in rs), len(rs)),
            "picks_pass_where_reachable": _rate(sum(r.pick_passed for r in reachable),
                                                len(reachable)),
            "confident_pass": _rate(sum(r.pick_passed for r in confident), len(confident)),
            "fallback_pass": _rate(sum(r.pick_passed for r in fallback), len(fallback)),
            "confident_off_surface": sum(r.pick_reason == "off surface" for r in confident),
            "fallbacks": len(fallback),
            "fallbacks_where_reachable": _rate(sum(r.fallback is True for r in reachable),
                                               len(reachable)),
            "no_grasp": sum(r.fallback is None for r in rs),
            "fail_reasons": dict(Counter(r.pick_reason for r in rs if not r.pick_passed)),
        })
    return table


def _reliability(rows: Sequence[EvalRow]) -> list[dict[str, Any]]:
    """Per (preset, method): picks (with a grasp) binned by score, and how many pass."""
    groups: dict[tuple, list[EvalRow]] = defaultdict(list)
    for r in rows:
        if r.pick_score is not None:
            groups[(r.preset, r.method)].append(r)
    edges = SCORE_BINS
    out = []
    for key, rs in groups.items():
        scores = np.array([r.pick_score for r in rs], dtype=np.float64)
        # bins [lo, hi), the last one [lo, 1]
        which = np.clip(np.searchsorted(edges, scores, side="right") - 1, 0, len(edges) - 2)
        bins = []
        for b in range(len(edges) - 1):
            members = [r for r, w in zip(rs, which) if w == b]
            bins.append({"score_min": edges[b], "score_max": edges[b + 1],
                         **_rate(sum(r.pick_passed for r in members), len(members)),
                         "fallbacks": sum(bool(r.fallback) for r in members)})
        out.append({"key": list(key), "bins": bins})
    return out


def summarise(evaluation: Evaluation | Sequence[EvalRow]) -> dict[str, Any]:
    """Tables of an evaluation (plain dicts, JSON-ready).

    ``methods``: per (preset, method), picks passing the check over all
    objects and over the objects where the "any approach" search finds a
    passing point; confident picks (a grasp that is not a fallback) passing,
    fallbacks passing, confident picks off the surface, fallbacks among the
    objects where the search finds a point, objects without a grasp, failure
    reasons (rates as k/n with Wilson 95 % intervals). ``reliability``: per
    (preset, method), picks binned by grasp score (:data:`SCORE_BINS`) and
    how many of each bin pass. ``frames`` and ``sensors``: the method table
    per frame and per sensor; ``random``: per (preset, sensor) and in total,
    the fraction of random valid mask pixels passing with the support approach
    (each object counted once per preset, not once per method); ``noise``: per
    frame, the judged surface, the noise floor and the diagnostic model.
    """
    if isinstance(evaluation, Evaluation):
        rows, frames, notes = evaluation.rows, evaluation.frames, evaluation.notes
    else:
        rows, frames, notes = tuple(evaluation), (), ()
    out: dict[str, Any] = {
        "methods": _group_table(rows, lambda r: (r.preset, r.method)),
        "reliability": _reliability(rows),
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
        "frames_with_reference_depth": sum(f.get("surface") == "reference" for f in frames),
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


def _fmt_short(r: dict[str, Any]) -> str:
    return "-" if not r["n"] else f"{r['k']}/{r['n']} {100 * r['rate']:.0f}%"


def _table(header: Sequence[str], body: Sequence[Sequence[str]], n_left: int) -> list[str]:
    """Aligned text rows: the first ``n_left`` columns left-aligned, the rest right."""
    widths = [max([len(h)] + [len(row[i]) for row in body]) for i, h in enumerate(header)]

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.ljust(w) if i < n_left else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return [line(header)] + [line(row) for row in body]


def _reasons(t: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(t["fail_reasons"].items())) or "-"


def format_summary(summary: dict[str, Any]) -> str:
    """The tables of :func:`summarise` as plain text (columns sized to their contents)."""
    lines: list[str] = []
    c = summary.get("counts")
    if c and (c["frames_evaluated"] or c["frames_skipped"]):
        lines.append(f"frames: {c['frames_evaluated']} evaluated, {c['frames_skipped']} skipped; "
                     f"objects: {c['objects_evaluated']} evaluated, {c['objects_skipped_small']} "
                     f"skipped (fewer than {MIN_VALID_PIXELS} valid pixels); judged on a "
                     f"reference depth: {c.get('frames_with_reference_depth', 0)} frame(s), on "
                     "the raw depth: the others")
        lines.append("")
    methods = sorted(summary["methods"], key=lambda t: tuple(t["key"]))
    lines.append("Picks judged by the seal check, per preset and method "
                 "(passing/total, rate, Wilson 95% interval)")
    lines += _table(
        ["preset", "method", "objects", "search finds a passing point", "picks pass",
         "picks pass where the search finds a point", "fallbacks where the search finds a point"],
        [[*t["key"], str(t["objects"]), _fmt_rate(t["search_any"]), _fmt_rate(t["picks_pass"]),
          _fmt_rate(t["picks_pass_where_reachable"]), _fmt_rate(t["fallbacks_where_reachable"])]
         for t in methods], 2)
    lines.append("")
    lines.append("Confident picks (a grasp that is not a fallback) against fallbacks")
    lines += _table(
        ["preset", "method", "confident picks pass", "confident picks off the surface",
         "fallback picks pass", "objects with no grasp", "failure reasons"],
        [[*t["key"], _fmt_rate(t["confident_pass"]), str(t["confident_off_surface"]),
          _fmt_rate(t["fallback_pass"]), str(t["no_grasp"]), _reasons(t)] for t in methods], 2)
    rel = sorted(summary.get("reliability", []), key=lambda t: tuple(t["key"]))
    if rel:
        lines.append("")
        lines.append("Reliability: picks passing per grasp-score bin (passing/picks, rate)")
        bins = rel[0]["bins"]
        lines += _table(
            ["preset", "method"] + [f"score {b['score_min']:.2f}-{b['score_max']:.2f}"
                                    for b in bins],
            [[*t["key"]] + [_fmt_short(b) for b in t["bins"]] for t in rel], 2)
    for title, key, what in (("Per sensor", "sensors", "sensor"), ("Per frame", "frames", "frame")):
        lines.append("")
        lines.append(title)
        lines += _table(
            ["preset", "method", what, "objects", "search finds a passing point", "picks pass",
             "confident picks pass", "fallbacks"],
            [[*t["key"], str(t["objects"]), _fmt_rate(t["search_any"]),
              _fmt_rate(t["picks_pass"]), _fmt_rate(t["confident_pass"]), str(t["fallbacks"])]
             for t in sorted(summary[key], key=lambda t: (t["key"][0], t["key"][2],
                                                          t["key"][1]))], 3)
    lines.append("")
    lines.append("Random valid mask pixels passing with the support approach (baseline)")
    lines += _table(["preset", "sensor", "random pixels pass"],
                    [[*t["key"], _fmt_rate(t)] for t in summary["random"]], 2)
    if summary.get("noise"):
        lines.append("")
        lines.append("Noise floor: residual p95 of cup-sized disks on the flat support (over its "
                     "depths), and at the frame's median depth; diagnostic sigma(z) = "
                     "max(c z^2, q(z)/sqrt(12)) there")

        def mm(x: float | None, fmt: str = ".3f") -> str:
            return "-" if x is None else format(x, fmt)

        def span(xs: Sequence[float], fmt: str) -> str:
            if not xs:
                return "none"
            lo, hi = format(min(xs), fmt), format(max(xs), fmt)
            return lo if lo == hi else f"{lo}-{hi}"

        lines += _table(
            ["frame", "judged surface", "support (px)", "disks", "floor p95 (mm)",
             "over depths (m)", "median depth (m)", "floor there (mm)", "sigma there (mm)",
             "q there (mm)"],
            [[n["frame"], n["surface"], str(n["support_pixels"]), str(n["floor_n_disks"]),
              span(n["floor_p95s_mm"], ".2f"), span(n["floor_depths_m"], ".2f"),
              mm(n["median_depth_m"], ".2f"), mm(n["floor_at_median_mm"], ".2f"),
              mm(n["sigma_at_median_mm"], ".2f"), mm(n["quant_step_at_median_mm"], ".2f")]
             for n in summary["noise"]], 2)
    return "\n".join(lines)


# ---------------------------------------------------------------------------
# failure overlays


def _overlay_text(row: EvalRow, check: SealCheck) -> list[str]:
    """The header lines of a failure overlay."""
    text = [f"{row.frame} obj{row.object} {row.method}/{row.preset}: {row.pick_reason}"
            + ("" if row.pick_score is None else f" (score {row.pick_score:.2f}"
               + (", fallback)" if row.fallback else ", confident)"))]
    p = row.pick
    if p is not None:
        text.append(f"off surface {1e3 * p.off_surface_m:+.1f} mm (max "
                    f"{1e3 * check.max_off_surface_m:g})  on mask {p.coverage:.2f}  measured "
                    f"{p.measured_fraction:.2f} (min {check.min_measured:g})  "
                    f"view {p.view_deg:.0f} deg")
        text.append(f"residual p95 {1e3 * p.p95_m:.2f} mm, floor {1e3 * p.floor_m:.2f}, "
                    f"without it {1e3 * p.residual_m:.2f} (max {1e3 * p.tol_m:.2f})  "
                    f"tilt {p.tilt_deg:.1f} deg (max {check.max_tilt_deg:g})")
    elif row.scorer_reason:
        text.append(f"scorer: {row.scorer_reason}"[:90])
    return text


def failure_overlay(frame: Frame, row: EvalRow, *, check: SealCheck | None = None,
                    min_height: int = 360) -> np.ndarray:
    """(h, w, 3) uint8 RGB image of a failed pick.

    The object's crop (enlarged to at least ``min_height`` rows) with its mask
    outline (white), the pick's footprint (red), the best passing search point's
    footprint (green: with the support approach if one passes, else the
    any-approach one) and the reason and measurements in a header.
    """
    import cv2

    check = SealCheck() if check is None else check
    mask = frame.masks[row.object]
    cloud, valid = _back_project(judged_depth(frame)[0], frame.intrinsics)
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
    text = _overlay_text(row, check)
    text.append("red: the pick's cup footprint; green: best passing search point" if
                best_uv is not None else "red: the pick's cup footprint; no passing point found "
                "by the search")
    width = max(img.shape[1], 8 * max(len(t) for t in text) + 12)
    bar = np.full((18 * len(text) + 8, width, 3), 30, np.uint8)
    for i, line in enumerate(text):
        cv2.putText(bar, line, (6, 18 * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (240, 240, 240), 1, cv2.LINE_AA)
    canvas = np.full((bar.shape[0] + img.shape[0], bar.shape[1], 3), 30, np.uint8)
    canvas[: bar.shape[0]] = bar
    canvas[bar.shape[0]:, : img.shape[1]] = img
    return canvas
