"""Scene geometry, apart from scoring: the support plane, the approach, offline masks.

The support plane (conveyor, table, tote floor) is fitted by RANSAC on pixels
outside every object; minus its normal is the paper's approach. Without a
detector, objects are cut out of the depth alone: above the plane and between
depth discontinuities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from . import kernels
from .cloud import depth_to_points
from .footprint import footprint_average
from .frame import Frame

__all__ = [
    "OPTICAL_AXIS",
    "Plane",
    "depth_edges",
    "estimate_approach",
    "fit_support_plane",
    "fraction_support",
    "segment_objects",
    "support_plane_from_points",
]

#: The camera's viewing direction: the approach when no support plane is found.
OPTICAL_AXIS = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)
class Plane:
    """A plane ``normal . p + offset_m = 0`` with ``normal`` facing the camera.

    Attributes
    ----------
    normal : (3,) float64, unit, ``normal . p < 0`` for points in front of the camera
    offset_m : float, metres (> 0 for a plane in front of the camera)
    inlier_fraction : float
        Fraction of the fitted points within ``inlier_tol_m``.
    rms_m : float
        RMS point-to-plane distance of the inliers.
    n_points : int
        Points the fit saw.
    """

    normal: np.ndarray
    offset_m: float
    inlier_fraction: float
    rms_m: float
    n_points: int

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (metres) of (..., 3) points; positive toward the camera."""
        return np.einsum("...i,i->...", np.asarray(points, dtype=np.float64),
                         self.normal) + self.offset_m


def fit_support_plane(
    points: np.ndarray,
    *,
    inlier_tol_m: float = 0.01,
    n_hypotheses: int = 256,
    max_points: int = 20000,
    min_inlier_fraction: float = 0.3,
    rng: int | np.random.Generator | None = None,
) -> Plane | None:
    """Fit the dominant plane (the conveyor or table) by RANSAC, then refine it.

    Parameters
    ----------
    points : (N, 3) float, metres
        Candidate support points, e.g. the valid pixels outside every mask.
    inlier_tol_m : float
        Inlier distance for hypothesis scoring and refinement.
    n_hypotheses : int
        Random triplets tried (vectorised).
    max_points : int
        At most this many points are used (a random subset).
    min_inlier_fraction : float
        Return None when the best plane explains fewer of the points.
    rng : seed or Generator

    Returns
    -------
    Plane or None when there are fewer than 3 points or no plane is dominant.
    """
    rng = np.random.default_rng(rng)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(p)
    if not finite.all():
        p = p[finite.all(axis=1)]
    if p.shape[0] < 3:
        return None
    if p.shape[0] > max_points:
        p = p[rng.choice(p.shape[0], max_points, replace=False)]
    n_pts = p.shape[0]
    score_set = p if n_pts <= 4000 else p[rng.choice(n_pts, 4000, replace=False)]
    tri = p[rng.integers(0, n_pts, size=(n_hypotheses, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-12
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    offsets = -np.einsum("hi,hi->h", normals, tri[good, 0])
    # (hypotheses, points) float32 distances, counted along rows. einsum, not
    # BLAS: a K=3 product is memory-bound and BLAS threads only add latency.
    # Blocks of hypotheses whose distances stay in cache (same values).
    nf, of = normals.astype(np.float32), offsets.astype(np.float32)
    st = np.ascontiguousarray(score_set.T, dtype=np.float32)
    fast = kernels.compiled()
    if fast is not None:  # the same float32 counts and refinement steps, compiled
        counts = fast.plane_counts(nf, of, st, np.float32(inlier_tol_m))
        best = int(np.argmax(counts))
        n, d, frac, rms, ok = fast.plane_refine(np.ascontiguousarray(p), normals[best],
                                                float(offsets[best]), float(inlier_tol_m), 3)
        if not ok or frac < min_inlier_fraction:
            return None
        return Plane(normal=n, offset_m=float(d), inlier_fraction=float(frac),
                     rms_m=float(rms), n_points=n_pts)
    block = max(1, 32768 // max(st.shape[1], 1))
    buf = np.empty((min(block, nf.shape[0]), st.shape[1]), dtype=np.float32)
    near = np.empty(buf.shape, dtype=bool)
    tol32 = np.float32(inlier_tol_m)
    counts = np.empty(nf.shape[0], dtype=np.intp)
    for s0 in range(0, nf.shape[0], block):
        s1 = min(s0 + block, nf.shape[0])
        dist = np.einsum("hk,kn->hn", nf[s0:s1], st, out=buf[: s1 - s0])
        dist += of[s0:s1, None]
        np.abs(dist, out=dist)
        hit = np.less(dist, tol32, out=near[: s1 - s0])
        counts[s0:s1] = np.count_nonzero(hit, axis=1)
    best = int(np.argmax(counts))
    n, d = normals[best], offsets[best]
    # Refine on the inliers of all points: least squares from weighted moments of
    # contiguous, centred coordinate columns (no gathers, no BLAS calls).
    origin = p.mean(axis=0)
    cols = [np.ascontiguousarray(p[:, i] - origin[i]) for i in range(3)]
    d = d + n @ origin  # the plane in centred coordinates

    def distance(n, d):
        return cols[0] * n[0] + cols[1] * n[1] + cols[2] * n[2] + d

    for _ in range(3):
        w = (np.abs(distance(n, d)) < inlier_tol_m).astype(np.float64)
        cnt = w.sum()
        if cnt < 3:
            return None
        wc = [w * c for c in cols]
        m = np.array([v.sum() for v in wc]) / cnt
        S = np.array([[np.einsum("i,i->", wc[i], cols[j]) for j in range(3)]
                      for i in range(3)]) / cnt
        n = np.linalg.eigh(S - np.outer(m, m))[1][:, 0]
        d = -float(n @ m)
    dist = distance(n, d)
    inl = np.abs(dist) < inlier_tol_m
    frac = float(inl.mean())
    if frac < min_inlier_fraction:
        return None
    d = d - n @ origin  # back to camera coordinates
    if n @ p[inl].mean(axis=0) > 0:
        n, d = -n, -d
    return Plane(
        normal=n, offset_m=float(d), inlier_fraction=frac,
        rms_m=float(np.sqrt(np.mean(dist[inl] ** 2))), n_points=n_pts,
    )


def support_plane_from_points(
    points: np.ndarray,
    valid: np.ndarray,
    *,
    exclude: np.ndarray | None = None,
    max_points: int = 20000,
    inlier_tol_m: float = 0.01,
    rng: int | np.random.Generator | None = None,
) -> Plane | None:
    """Fit the support plane on an organized point image's valid pixels outside ``exclude``.

    ``points`` (H, W, 3) float32 metres, ``valid`` and ``exclude`` (H, W) bool.
    A regular grid subsample of at most ``max_points`` pixels is used.
    """
    cand = valid if exclude is None else (valid & ~exclude)
    n = int(cand.sum())
    if n < 3:
        return None
    step = max(1, int(np.sqrt(n / max_points)))
    sub = cand[::step, ::step]
    return fit_support_plane(
        points[::step, ::step][sub], inlier_tol_m=inlier_tol_m, max_points=max_points, rng=rng
    )


def depth_edges(depth_m: np.ndarray, valid: np.ndarray, *, jump_m: float = 0.01,
                jump_rel: float = 0.02) -> np.ndarray:
    """(H, W) bool: pixels next to a depth discontinuity.

    A 4-neighbour pair is a discontinuity when both are valid and their depths
    differ by more than ``jump_m + jump_rel * z``; both pixels are marked.
    """
    z = np.where(valid, depth_m, np.nan).astype(np.float32)
    edges = np.zeros(valid.shape, dtype=bool)
    for axis in (0, 1):
        a = z[:-1, :] if axis == 0 else z[:, :-1]
        b = z[1:, :] if axis == 0 else z[:, 1:]
        with np.errstate(invalid="ignore"):
            jump = np.abs(a - b) > (jump_m + jump_rel * np.fmin(a, b))
        jump &= np.isfinite(a) & np.isfinite(b)
        if axis == 0:
            edges[:-1, :] |= jump
            edges[1:, :] |= jump
        else:
            edges[:, :-1] |= jump
            edges[:, 1:] |= jump
    return edges


def segment_objects(
    points: np.ndarray,
    valid: np.ndarray,
    *,
    plane: Plane | None = None,
    min_height_m: float = 0.006,
    min_area_px: int = 150,
    jump_m: float = 0.01,
    jump_rel: float = 0.02,
    max_background_fraction: float = 0.3,
    rng: int | np.random.Generator | None = None,
) -> tuple[np.ndarray, Plane | None]:
    """Instance masks without a model: support-plane removal plus
    depth-discontinuity-aware connected components.

    Parameters
    ----------
    points : (H, W, 3) float32, metres
    valid : (H, W) bool
    plane : Plane, optional
        The support plane; fitted on all valid pixels when omitted.
    min_height_m : float
        Pixels at most this far above the plane are support.
    min_area_px : int
        Smaller components are dropped.
    jump_m, jump_rel : float
        Depth-discontinuity threshold (see :func:`depth_edges`).
    max_background_fraction : float
        Without a plane, components larger than this fraction of the valid
        pixels are taken as background.
    rng : seed or Generator

    Returns
    -------
    masks : (N, H, W) bool, largest first
    plane : the support plane used (None when none was found)
    """
    if plane is None:
        plane = support_plane_from_points(points, valid, rng=rng)
    if plane is not None:
        height = points @ plane.normal.astype(np.float32) + np.float32(plane.offset_m)
        fg = valid & (height > min_height_m)
    else:
        fg = valid.copy()
    fg &= ~depth_edges(points[..., 2], valid, jump_m=jump_m, jump_rel=jump_rel)
    fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=4)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= min_area_px) + 1
    if plane is None:
        total = max(int(valid.sum()), 1)
        keep = keep[areas[keep - 1] <= max_background_fraction * total]
    keep = keep[np.argsort(-areas[keep - 1], kind="stable")]
    masks = labels[None, :, :] == keep[:, None, None]
    return masks, plane


def estimate_approach(
    frame: Frame, *, exclude: np.ndarray | None = None, rng=None, max_points: int = 20000
) -> tuple[np.ndarray, str, Plane | None]:
    """Default approach: minus the support-plane normal, else the optical axis.

    Only a regular grid of about ``max_points`` pixels is back-projected and
    searched for the plane (never the whole frame).

    Parameters
    ----------
    frame : Frame
    exclude : (H, W) or (N, H, W) bool, optional
        Pixels that are not support (e.g. the instance masks; with N masks
        their union is taken on the sampled grid only).
    rng : seed or Generator
    max_points : int
        Grid size budget.

    Returns
    -------
    ``(approach (3,), source, plane)`` with source ``"support_plane"`` or
    ``"optical_axis"``.
    """
    h, w = frame.shape
    step = max(1, int(math.ceil(math.sqrt(h * w / max_points))))
    k = frame.intrinsics
    depth = frame.depth_m[::step, ::step]
    grid_k = type(k)(k.fx / step, k.fy / step, k.cx / step, k.cy / step,
                     depth.shape[1], depth.shape[0])
    points, valid = depth_to_points(depth, grid_k)
    if exclude is not None:
        ex = np.asarray(exclude, dtype=bool)
        ex = ex[..., ::step, ::step]
        exclude = ex.any(axis=0) if ex.ndim == 3 else ex
    plane = support_plane_from_points(points, valid, exclude=exclude, max_points=max_points,
                                      rng=rng)
    if plane is None:
        return OPTICAL_AXIS.copy(), "optical_axis", None
    return -plane.normal, "support_plane", plane


def fraction_support(valid: np.ndarray, depth_m: np.ndarray, radius_px: float, *,
                     step_tol_m: float, min_fraction: float) -> np.ndarray:
    """0.1's rule: ``min_fraction`` of the disk is valid object away from depth jumps.

    A 4-neighbour depth jump above ``step_tol_m`` marks both pixels as no support.
    """
    support = valid & ~depth_edges(depth_m, valid, jump_m=step_tol_m, jump_rel=0.0)
    _, coverage = footprint_average(np.zeros(valid.shape, np.float32), valid, radius_px,
                                    support=support)
    return valid & (coverage >= min_fraction)
