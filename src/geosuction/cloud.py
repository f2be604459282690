"""Back-projection of depth to the organized point image, and metric radii to pixels."""

from __future__ import annotations

import numpy as np

from .frame import Intrinsics

__all__ = [
    "depth_to_points",
    "gather_relative",
    "padded_channels",
    "radius_to_pixels",
    "valid_depth",
]


def valid_depth(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) bool: finite and positive depth."""
    return np.isfinite(depth_m) & (depth_m > 0)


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


def radius_to_pixels(radius_m: float, depth_m: float, f_px: float) -> float:
    """Image radius in pixels of a metric radius seen fronto-parallel at ``depth_m``.

    ``radius_m * f_px / depth_m``; raises ``ValueError`` for a non-positive depth.
    """
    if not (np.isfinite(depth_m) and depth_m > 0):
        raise ValueError(f"depth_m must be positive, got {depth_m}")
    return float(radius_m) * float(f_px) / float(depth_m)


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


def gather_relative(
    channels: list[np.ndarray], centre: np.ndarray, offsets: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray]:
    """Neighbour coordinates relative to each centre, and their squared distances.

    ``channels`` from :func:`padded_channels`; ``centre`` (n,) flat indices;
    ``offsets`` (M,) flat offsets. Returns ``[dx, dy, dz]``, each (n, M)
    float32, and ``d2`` (n, M) float32.
    """
    idx = centre[:, None] + offsets[None, :]
    rel = []
    for plane in channels:
        v = np.take(plane, idx)
        v -= np.take(plane, centre)[:, None]
        rel.append(v)
    d2 = rel[0] * rel[0]
    d2 += rel[1] * rel[1]
    d2 += rel[2] * rel[2]
    return rel, d2
