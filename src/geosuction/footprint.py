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
    kw = dict(ddepth=cv2.CV_32F, kernel=k, borderType=cv2.BORDER_CONSTANT)
    num = cv2.filter2D(np.ascontiguousarray(score * m, dtype=np.float32), **kw)
    den = cv2.filter2D(m, **kw)
    avg = np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0).astype(np.float32)
    if support is None:
        cov = den
    else:
        cov = cv2.filter2D(support.astype(np.float32), **kw)
    coverage = np.clip(cov / np.float32(k.sum()), 0.0, 1.0).astype(np.float32)
    return np.clip(avg, 0.0, 1.0), coverage
