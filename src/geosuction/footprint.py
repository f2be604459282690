"""The cup's footprint: averaging over its disk, and whether it rests on the object."""

from __future__ import annotations

import cv2
import numpy as np

from . import kernels
from .cloud import disk_offsets

__all__ = ["disk_kernel", "footprint_average", "cup_support", "fill_small_holes"]


def disk_kernel(radius_px: float) -> np.ndarray:
    """(2R+1, 2R+1) float32 disk of the pixels whose centres lie within ``radius_px``.

    ``R = floor(radius_px)`` (at least the centre pixel).
    """
    offsets, _ = disk_offsets(radius_px)
    R = int(np.abs(offsets).max()) if offsets.size else 0
    k = np.zeros((2 * R + 1, 2 * R + 1), dtype=np.float32)
    k[offsets[:, 0] + R, offsets[:, 1] + R] = 1.0
    return k


def footprint_average(
    score: np.ndarray, valid: np.ndarray, radius_px: float, *, support: np.ndarray | None = None,
    where: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Masked normalised convolution of ``score`` with the cup disk.

    Parameters
    ----------
    score : (H, W) float32 in [0, 1]
    valid : (H, W) bool
        Pixels whose score counts; others do not enter the average.
    radius_px : float
        Cup radius in pixels.
    support : (H, W) bool, optional
        Pixels counted by ``coverage`` (default ``valid``).
    where : (H, W) bool, optional
        The pixels whose average is wanted (default: all). Elsewhere the
        compiled backend leaves 0 (the reference computes every pixel anyway).
        The backend is :mod:`geosuction.kernels`' choice, with or without ``support``.

    Returns
    -------
    average : (H, W) float32
        ``sum(disk * score * valid) / sum(disk * valid)``; 0 where no valid pixel.
    coverage : (H, W) float32
        Fraction of the disk's pixels in ``support``.
    """
    return kernels.disk_average(score, valid, disk_kernel(radius_px), support=support,
                                where=where)


def fill_small_holes(mask: np.ndarray, max_area_px: float) -> np.ndarray:
    """``mask`` with its enclosed holes of at most ``max_area_px`` pixels filled.

    A hole is a 4-connected component of non-mask pixels that does not reach
    the image border (as :func:`scipy.ndimage.binary_fill_holes` defines it).
    """
    h, w = mask.shape
    # Flood the outside from a ring around the image; what stays 0 is enclosed.
    padded = np.zeros((h + 2, w + 2), dtype=np.uint8)
    padded[1:-1, 1:-1] = mask
    cv2.floodFill(padded, None, (0, 0), 2, flags=4)
    holes = padded[1:-1, 1:-1] == 0
    if not holes.any():
        return mask.copy()
    n, labels, stats, _ = cv2.connectedComponentsWithStats(holes.view(np.uint8), connectivity=4)
    small = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] <= max_area_px) + 1
    return mask | np.isin(labels, small)


def cup_support(region: np.ndarray, valid: np.ndarray, radius_px: float, *, margin_px: float,
                min_valid_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels where the whole cup disk rests on the object, with a margin for mask error.

    Parameters
    ----------
    region : (H, W) bool
        The object (its mask, small holes filled); everything else, and the
        image border, is off the object.
    valid : (H, W) bool
        Object pixels with depth.
    radius_px, margin_px : float
        Cup radius and the mask error to clear, pixels.
    min_valid_fraction : float
        Fraction of the disk that must have depth.

    Returns
    -------
    eligible : (H, W) bool
        Distance to the nearest off-object pixel above ``radius_px + margin_px``
        and enough depth under the disk.
    clearance_px : (H, W) float32
        That distance minus the cup radius (how far the lip stays inside).
    """
    padded = np.pad(region.astype(np.uint8), 1)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    clearance = dist - np.float32(radius_px)
    k = disk_kernel(radius_px)
    inside = valid & (clearance > margin_px)
    have = kernels.disk_coverage(valid, k, where=inside)  # at the pixels that can be eligible
    eligible = inside & (have >= min_valid_fraction)
    return eligible, clearance
