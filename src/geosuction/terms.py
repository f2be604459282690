"""The score terms: flatness f, tilt feasibility g, and the edge penalty.

All take and return (H, W) images; values outside ``valid`` are 0.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = [
    "normal_window_sigma",
    "flatness_from_sigma",
    "flatness_from_rms",
    "tilt_angle",
    "tilt_feasibility",
    "edge_penalty",
]


def _box(image: np.ndarray, size: int) -> np.ndarray:
    return cv2.boxFilter(image, cv2.CV_32F, (size, size), normalize=False,
                         borderType=cv2.BORDER_CONSTANT)


def normal_window_sigma(
    normals: np.ndarray, valid: np.ndarray, window_px: int
) -> np.ndarray:
    """Mean per-channel standard deviation of unit normals in a square window.

    Masked statistics: only pixels in ``valid`` enter the mean and variance of
    a window (pixels outside the object never count as zero normals).

    Parameters
    ----------
    normals : (H, W, 3) float32, unit
    valid : (H, W) bool
    window_px : int
        Odd window side in pixels.

    Returns
    -------
    sigma : (H, W) float32, dimensionless; ``inf`` where the window has fewer
    than two valid pixels or outside ``valid``.
    """
    size = int(window_px) | 1
    m = valid.astype(np.float32)
    m3 = cv2.merge([m, m, m])  # same layout as the normals: no broadcasting
    nm = np.multiply(normals, m3, dtype=np.float32)
    count = _box(m, size)
    s1 = _box(nm, size)
    s2 = _box(np.multiply(nm, nm, out=nm), size)
    inv = np.float32(1.0) / np.maximum(count, np.float32(1.0))
    inv3 = cv2.merge([inv, inv, inv])
    s1 *= inv3  # the window mean
    s2 *= inv3
    s2 -= s1 * s1  # the window variance
    np.maximum(s2, np.float32(0.0), out=s2)
    np.sqrt(s2, out=s2)
    sigma = s2[..., 0] + s2[..., 1]
    sigma += s2[..., 2]
    sigma *= np.float32(1.0 / 3.0)
    sigma[~(valid & (count >= 2))] = np.inf
    return sigma


def flatness_from_sigma(
    sigma: np.ndarray, sigma_tol: float, *, norm: str = "absolute", valid: np.ndarray | None = None
) -> np.ndarray:
    """f = clip(1 - sigma / sigma_tol, 0, 1) (``norm="absolute"``, the paper).

    ``norm="object_max"`` gives the ARC / SuctionNet rule ``1 - sigma / max(sigma)``
    over the finite sigmas in ``valid``; offered for comparison, never the default.
    """
    sigma = np.asarray(sigma, dtype=np.float32)
    finite = np.isfinite(sigma) if valid is None else (np.isfinite(sigma) & valid)
    if norm == "absolute":
        scale = np.float32(sigma_tol)
    elif norm == "object_max":
        scale = np.float32(sigma[finite].max()) if finite.any() else np.float32(1.0)
        scale = max(scale, np.float32(1e-12))
    else:
        raise ValueError(f"norm must be 'absolute' or 'object_max', got {norm!r}")
    f = np.clip(1.0 - sigma / scale, 0.0, 1.0)
    return np.where(finite, f, np.float32(0.0)).astype(np.float32)


def flatness_from_rms(rms_m: np.ndarray, seal_tol_m: float) -> np.ndarray:
    """f = clip(1 - RMS / tau_seal, 0, 1); non-finite RMS gives 0."""
    rms = np.asarray(rms_m, dtype=np.float32)
    f = np.clip(1.0 - rms / np.float32(seal_tol_m), 0.0, 1.0)
    return np.where(np.isfinite(rms), f, np.float32(0.0)).astype(np.float32)


def tilt_angle(normals: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """theta = arccos(|n . a|) in radians, for (..., 3) normals and a unit approach."""
    a = np.asarray(approach, dtype=np.float32)
    n = np.asarray(normals, dtype=np.float32)
    # Explicit products, not a BLAS gemv (its threads stall on a busy machine).
    cos = n[..., 0] * a[0]
    cos += n[..., 1] * a[1]
    cos += n[..., 2] * a[2]
    np.abs(cos, out=cos)
    return np.arccos(np.clip(cos, 0.0, 1.0)).astype(np.float32)


def tilt_feasibility(theta_rad: np.ndarray, max_tilt_rad: float, band_rad: float) -> np.ndarray:
    """g = 1 - clip((theta - (theta_max - beta)) / (2 beta), 0, 1)."""
    t = (np.asarray(theta_rad, dtype=np.float32) - np.float32(max_tilt_rad - band_rad))
    return (1.0 - np.clip(t / np.float32(2.0 * band_rad), 0.0, 1.0)).astype(np.float32)


def edge_penalty(
    valid: np.ndarray, depth_m: np.ndarray, f_px: float, radius_m: float
) -> np.ndarray:
    """Linear penalty ``clip(d / r, 0, 1)`` by metric distance d to the mask boundary.

    The image border counts as boundary. ``d`` is the pixel distance to the
    nearest pixel outside ``valid`` converted to metres at each pixel's depth.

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
