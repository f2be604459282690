"""Averaging scores over the suction cup's disk."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["disk_kernel", "footprint_average"]


def disk_kernel(radius_px: float) -> np.ndarray:
    """(2R+1, 2R+1) float32 disk of pixels whose centres lie within ``radius_px``.

    ``R = ceil(radius_px)``; always contains at least the centre pixel.
    """
    r = max(float(radius_px), 0.0)
    R = int(np.ceil(r))
    yy, xx = np.mgrid[-R : R + 1, -R : R + 1]
    k = (xx * xx + yy * yy <= r * r + 1e-9).astype(np.float32)
    k[R, R] = 1.0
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
        Pixels that count as "cup on the object" for the coverage (default ``valid``).

    Returns
    -------
    average : (H, W) float32
        ``sum(disk * score * valid) / sum(disk * valid)``; 0 where no valid pixel.
    coverage : (H, W) float32
        Fraction of the disk covered by ``support``.
    """
    k = disk_kernel(radius_px)
    m = valid.astype(np.float32)
    sup = m if support is None else support.astype(np.float32)
    # One 3-channel filter for numerator, denominator and coverage.
    stack = cv2.merge([np.multiply(score, m, dtype=np.float32), m, sup])
    out = cv2.filter2D(stack, cv2.CV_32F, k, borderType=cv2.BORDER_CONSTANT)
    num, den, cov = out[..., 0], out[..., 1], out[..., 2]
    avg = np.zeros(num.shape, dtype=np.float32)
    np.divide(num, den, out=avg, where=den > 1e-6)
    np.clip(avg, 0.0, 1.0, out=avg)
    coverage = cov * np.float32(1.0 / k.sum())
    np.clip(coverage, 0.0, 1.0, out=coverage)
    return avg, coverage
