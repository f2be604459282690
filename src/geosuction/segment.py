"""Model-free segmentation: the support plane and instance masks from depth alone."""

from __future__ import annotations

import cv2
import numpy as np

from .planes import Plane, fit_support_plane

__all__ = ["depth_edges", "segment_objects", "support_plane_from_points"]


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
