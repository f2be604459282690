"""Back-projection of depth to the organized point image, and metric radii to pixels.

Everything that turns a metric size into pixels goes through
:func:`radius_to_pixels` (one helper, used everywhere); every disk of pixel
offsets comes from :func:`disk_offsets`; every normal is turned to face the
camera by :func:`orient_to_camera`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .frame import Intrinsics
from .kernels import gather_relative  # one implementation, the kernels' reference

__all__ = [
    "MAX_VALID_DEPTH_M",
    "MIN_SIZING_DEPTH_M",
    "depth_to_points",
    "disk_offsets",
    "gather_relative",
    "orient_to_camera",
    "padded_channels",
    "radius_to_pixels",
    "sizing_depth",
    "sphere_window_px",
    "valid_depth",
]


#: Depth beyond this many metres is no depth sensor's reading: invalid (it would
#: also overflow float32 in back-projection).
MAX_VALID_DEPTH_M = 1000.0


def valid_depth(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) bool: finite, positive depth below :data:`MAX_VALID_DEPTH_M`."""
    d = np.asarray(depth_m)
    return (d > 0) & (d < MAX_VALID_DEPTH_M)


def depth_to_points(
    depth_m: np.ndarray, intrinsics: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth image to an organized point image.

    Parameters
    ----------
    depth_m : (H, W) float, metres
        Depth along the optical axis; NaN, inf and <= 0 are invalid.
    intrinsics : Intrinsics
        Of this grid (for a crop, use :meth:`Intrinsics.crop`).

    Returns
    -------
    points : (H, W, 3) float32, metres
        ``(x, y, z)`` in the OpenCV camera frame; zeros at invalid pixels.
    valid : (H, W) bool
        Pixels with a usable depth.

    Examples
    --------
    >>> K = Intrinsics(500.0, 500.0, 1.5, 1.5, 4, 4)
    >>> pts, ok = depth_to_points(np.full((4, 4), 2.0), K)
    >>> pts[0, 0].tolist(), bool(ok.all())
    ([-0.006000000052154064, -0.006000000052154064, 2.0], True)
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"depth_m has shape {depth.shape} but intrinsics are for "
            f"{intrinsics.height}x{intrinsics.width}"
        )
    valid = valid_depth(depth)
    z = np.where(valid, depth, np.float32(0.0))
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(h, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    points = np.empty((h, w, 3), dtype=np.float32)
    np.multiply(z, u[None, :], out=points[..., 0])
    np.multiply(z, v[:, None], out=points[..., 1])
    points[..., 2] = z
    return points, valid


def radius_to_pixels(radius_m: float, depth_m: Any, f_px: float) -> Any:
    """Image radius in pixels of a metric radius seen fronto-parallel at ``depth_m``.

    ``radius_m * f_px / depth_m``; ``depth_m`` may be a float (returns a
    float) or an array (returns a float32 array). Raises ``ValueError`` for a
    non-positive or non-finite scalar depth.
    """
    if np.ndim(depth_m) == 0:
        if not (np.isfinite(depth_m) and depth_m > 0):
            raise ValueError(f"depth_m must be positive, got {depth_m}")
        return float(radius_m) * float(f_px) / float(depth_m)
    z = np.asarray(depth_m, dtype=np.float32)
    return np.float32(float(radius_m) * float(f_px)) / z


#: Valid depth closer than this never sizes a window (no depth sensor used for
#: suction picking sees closer; a stray near pixel must not blow a window up).
MIN_SIZING_DEPTH_M = 0.1


def sizing_depth(depth_m: np.ndarray, *, min_depth_m: float = MIN_SIZING_DEPTH_M,
                 percentile: Any = 50.0) -> Any:
    """The depth (metres) that sizes an object's pixel windows: a robust percentile.

    ``depth_m`` (N,) are the object's valid depths. The ``percentile`` of the
    depths at least ``min_depth_m`` is returned, so one stray pixel never
    sizes a window (a window sized from the minimum depth of an object grows
    without bound as a single pixel approaches the camera); a sequence of
    percentiles gives a tuple of depths (one selection pass). Raises
    ``ValueError`` when no depth is at least ``min_depth_m``.
    """
    z = np.asarray(depth_m, dtype=np.float64).ravel()
    z = z[np.isfinite(z) & (z >= min_depth_m)]
    if z.size == 0:
        raise ValueError(f"no valid depth of at least {min_depth_m} m to size the windows")
    if np.ndim(percentile):
        return tuple(float(v) for v in np.percentile(z, percentile))
    return float(np.percentile(z, percentile))


def disk_offsets(radius_px: float) -> tuple[np.ndarray, float]:
    """Pixel offsets of an image disk, nearest first, and the exterior distance.

    Returns ``offsets (M, 2) int (drow, dcol)`` with ``drow**2 + dcol**2 <=
    radius_px**2`` (the centre always included) sorted by distance (ties
    row-major), and the smallest pixel distance of any offset *outside* the disk.
    """
    r = max(float(radius_px), 0.0)
    R = int(np.floor(r))
    yy, xx = np.mgrid[-R - 2 : R + 3, -R - 2 : R + 3]
    d2 = (yy * yy + xx * xx).ravel()
    inside = d2 <= r * r + 1e-9
    order = np.argsort(d2[inside], kind="stable")
    offsets = np.stack([yy.ravel()[inside], xx.ravel()[inside]], axis=1)[order]
    return offsets, float(np.sqrt(d2[~inside].min()))


def orient_to_camera(normals: np.ndarray, points: np.ndarray, *, out: np.ndarray | None = None
                     ) -> np.ndarray:
    """Flip normals so that ``n . p <= 0`` (they face the camera at the origin).

    ``normals`` and ``points`` are (..., 3) arrays of the same shape; returns
    ``out`` (a new array by default; pass ``out=normals`` to flip in place).
    """
    normals = np.asarray(normals)
    facing = normals[..., 0] * points[..., 0]
    facing += normals[..., 1] * points[..., 1]
    facing += normals[..., 2] * points[..., 2]
    sign = np.where(facing > 0, -1.0, 1.0).astype(normals.dtype)
    if out is None:
        flipped: np.ndarray = normals * sign[..., None]
        return flipped
    np.multiply(normals, sign[..., None], out=out)
    return out


def padded_channels(
    points: np.ndarray, valid: np.ndarray, pad: int, fill: float
) -> tuple[list[np.ndarray], int]:
    """The x, y, z channels of ``points`` padded by ``pad`` pixels, flattened.

    Pixels outside ``valid`` and the padding hold ``fill`` (a coordinate far
    from every real point, so they fall outside any neighbourhood sphere).
    Returns the three flat float32 channels and their row stride ``W + 2 pad``;
    pixel ``(r, c)`` of ``points`` is at flat index ``(r + pad) * stride + c + pad``.
    """
    h, w = valid.shape
    stride = w + 2 * pad
    channels = []
    for ch in range(3):
        plane = np.full((h + 2 * pad, stride), fill, dtype=np.float32)
        np.copyto(plane[pad : pad + h, pad : pad + w], points[..., ch], where=valid)
        channels.append(plane.ravel())
    return channels, stride


def sphere_window_px(radius_m: float, depth_m: float, f_px: float, max_offaxis: float) -> float:
    """Image radius (pixels) that holds any sphere of ``radius_m`` centred at depth >= ``depth_m``.

    For a centre ``p`` and a point ``q`` with ``|q - p| <= r``, the image
    distance is ``f |q_x/q_z - p_x/p_z| <= f r sqrt(1 + (p_x/p_z)^2) / (p_z - r)``
    (and likewise in y); ``max_offaxis`` is the largest ``|p_x/p_z|`` or
    ``|p_y/p_z|`` of the object. ``depth_m`` must exceed ``2 r``.
    """
    if not depth_m > 2.0 * radius_m:
        raise ValueError(f"sizing depth {depth_m} m must exceed twice the sphere radius {radius_m} m")
    return float(f_px * radius_m * math.sqrt(1.0 + max_offaxis ** 2) / (depth_m - radius_m))
