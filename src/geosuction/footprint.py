"""The cup's footprint: averaging over its disk, and whether it rests on the object."""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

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
    score: np.ndarray, valid: np.ndarray, radius_px: float, *, support: np.ndarray | None = None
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

    Returns
    -------
    average : (H, W) float32
        ``sum(disk * score * valid) / sum(disk * valid)``; 0 where no valid pixel.
    coverage : (H, W) float32
        Fraction of the disk's pixels in ``support``.
    """
    k = disk_kernel(radius_px)
    m = valid.astype(np.float32)
    sup = m if support is None else support.astype(np.float32)
    stack = cv2.merge([np.multiply(score, m, dtype=np.float32), m, sup])
    out = cv2.filter2D(stack, cv2.CV_32F, k, borderType=cv2.BORDER_CONSTANT)
    num, den, cov = out[..., 0], out[..., 1], out[..., 2]
    avg = np.zeros(num.shape, dtype=np.float32)
    np.divide(num, den, out=avg, where=den > 1e-6)
    np.clip(avg, 0.0, 1.0, out=avg)
    coverage = cov * np.float32(1.0 / k.sum())
    np.clip(coverage, 0.0, 1.0, out=coverage)
    return avg, coverage


def fill_small_holes(mask: np.ndarray, max_area_px: float) -> np.ndarray:
    """``mask`` with its enclosed holes of at most ``max_area_px`` pixels filled."""
    filled = ndimage.binary_fill_holes(mask)
    holes = filled & ~mask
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
    have = cv2.filter2D(valid.astype(np.float32), cv2.CV_32F, k,
                        borderType=cv2.BORDER_CONSTANT) / np.float32(k.sum())
    eligible = valid & (clearance > margin_px) & (have >= min_valid_fraction)
    return eligible, clearance
