"""Local plane statistics from box-filtered moments (integral-image style).

The covariance of the points in an image window around every pixel, computed
with box (or disk) filters of the coordinate moments: the cost per pixel is
independent of the window size for square windows (OpenCV's running-sum box
filter) and the same for every pixel. This is PCL's integral-image normal
estimation in its covariance mode. Its smallest eigenvector is the window's
least-squares plane normal, and the square root of its smallest eigenvalue
the RMS distance of the window's points from that plane.

Only pixels in ``valid`` enter any window; the sums are float64 on
coordinates centred on the crop's mean, so the variances of millimetre-scale
neighbourhoods one metre from the camera keep their precision.
"""

from __future__ import annotations

import cv2
import numpy as np

from . import kernels
from .kernels import smallest_eigenvectors, window_moments

__all__ = ["local_planes", "smallest_eigenvectors", "window_moments"]


def _kernel_reach(kernel: np.ndarray | int) -> tuple[int, int]:
    """Half-extent (rows, cols) of a window: how far a pixel's window reaches."""
    if isinstance(kernel, (int, np.integer)):
        return int(kernel) // 2, int(kernel) // 2
    return kernel.shape[0] // 2, kernel.shape[1] // 2


def local_planes(
    points: np.ndarray, valid: np.ndarray, kernel: np.ndarray | int, *,
    where: np.ndarray | None = None, min_count: float = 6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares plane of the valid points in a window around every pixel.

    Only the bounding box of ``where``, widened by the window's reach, is
    filtered (a cup-plane query on an object's interior skips the crop's
    margin); the sums are centred on the mean of all valid points, as in
    :func:`window_moments`, so the result does not depend on that box (but
    for rounding). :func:`geosuction.kernels.window_planes` solves them: compiled,
    a square window from a summed-area table and a disk (any odd 0/1 kernel
    whose rows are single runs) from row prefix sums, at the ``where``
    pixels only; the reference filters the moments (:func:`window_moments`).
    The same planes to rounding.

    Parameters
    ----------
    points, valid, kernel
        As in :func:`window_moments` (``points`` float32).
    where : (H, W) bool, optional
        Pixels to solve for (default ``valid``).
    min_count : float
        Fewer valid pixels in a window give no plane.

    Returns
    -------
    normals : (H, W, 3) float32, unit, facing the camera (zeros where not ok)
    rms_m : (H, W) float32, RMS point-to-plane distance (inf where not ok)
    count : (H, W) float32, valid pixels in the window at the ``where``
        pixels (elsewhere 0, or with the reference backend the counts of the
        box filtered)
    ok : (H, W) bool
    """
    h, w = valid.shape
    where = valid if where is None else where
    bc, br, bw, bh = cv2.boundingRect(np.ascontiguousarray(where, dtype=bool).view(np.uint8))
    if bw == 0 or not valid.any():
        return (np.zeros((h, w, 3), dtype=np.float32), np.full((h, w), np.inf, dtype=np.float32),
                np.zeros((h, w), dtype=np.float32), np.zeros((h, w), dtype=bool))
    ry, rx = _kernel_reach(kernel)
    r0, r1 = max(br - ry, 0), min(br + bh + ry, h)
    c0, c1 = max(bc - rx, 0), min(bc + bw + rx, w)
    box = (slice(r0, r1), slice(c0, c1))
    # The valid points by flat index (np.take: the rows boolean indexing
    # gives, several times faster).
    rows = np.take(np.ascontiguousarray(points).reshape(-1, 3), np.flatnonzero(valid), axis=0)
    origin = rows.astype(np.float64).mean(axis=0)
    nrm, rms_b, cnt, ok_b = kernels.window_planes(points[box], valid[box], where[box], kernel,
                                                  min_count=min_count, origin=origin)
    if (r1 - r0, c1 - c0) == (h, w):  # the box is the whole image
        return nrm, rms_b, cnt, ok_b
    normals = np.zeros((h, w, 3), dtype=np.float32)
    rms = np.full((h, w), np.inf, dtype=np.float32)
    count_full = np.zeros((h, w), dtype=np.float32)
    ok = np.zeros((h, w), dtype=bool)
    normals[box] = nrm
    rms[box] = rms_b
    ok[box] = ok_b
    count_full[box] = cnt
    return normals, rms, count_full, ok
