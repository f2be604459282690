"""The score terms shared by every method: tilt feasibility g and the edge penalty.

Each method's flatness f lives with the method (:mod:`geosuction.methods`).
All take and return (H, W) images.
"""

from __future__ import annotations

import cv2
import numpy as np

from .approach import tilt_angle

__all__ = ["tilt_angle", "tilt_feasibility", "edge_penalty"]


def tilt_feasibility(theta_rad: np.ndarray, max_tilt_rad: float, band_rad: float) -> np.ndarray:
    """g = 1 - clip((theta - (theta_max - beta)) / (2 beta), 0, 1) (the paper's eq. 3)."""
    t = (np.asarray(theta_rad, dtype=np.float32) - np.float32(max_tilt_rad - band_rad))
    g: np.ndarray = (1.0 - np.clip(t / np.float32(2.0 * band_rad), 0.0, 1.0)).astype(np.float32)
    return g


def edge_penalty(
    valid: np.ndarray, depth_m: np.ndarray, f_px: float, radius_m: float
) -> np.ndarray:
    """Linear penalty ``clip(d / r, 0, 1)`` by metric distance d to the mask boundary.

    The image border counts as boundary. ``d`` is the pixel distance to the
    nearest pixel outside ``valid`` converted to metres at each pixel's depth;
    0 outside ``valid``.

    Parameters
    ----------
    valid : (H, W) bool
    depth_m : (H, W) float, metres
    f_px : float
        Focal length in pixels.
    radius_m : float
        Cup radius: points farther than this from the boundary get 1.
    """
    padded = np.pad(valid.astype(np.uint8), 1)
    dist_px = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    z = np.where(valid, depth_m, 0.0).astype(np.float32)
    dist_m = dist_px * z / np.float32(f_px)
    return np.where(valid, np.clip(dist_m / np.float32(radius_m), 0.0, 1.0), 0.0).astype(np.float32)
