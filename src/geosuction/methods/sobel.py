"""Sobel method: normals from the cross product of image-space tangents (Nakagawa et al.).

Two baselines:

* ``baseline="metric"`` (default): the point image is first averaged over a
  square window of the valid pixels (a masked box mean), then differentiated
  by central differences ``P(u + b) - P(u - b)`` with ``b`` = ``baseline_scale``
  times the cup radius in pixels: a Sobel operator scaled to a physical size,
  so one-pixel depth steps (quantisation, stereo noise) do not become the
  tangents.
* ``baseline="pixel"`` (the paper): 3x3 Sobel filters on each of x, y, z.

Flatness is the window rule shared with KNN: the spread of the normals over
the cup window above the sensor's flat-surface floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .. import kernels
from ..cloud import orient_to_camera
from .base import ObjectContext, check_fields, positive, spread_method

__all__ = ["METHOD", "SobelParams", "normals_sobel", "normals_sobel_pixel"]

_TINY = np.float32(1e-12)


@dataclass(frozen=True)
class SobelParams:
    """Parameters of the Sobel method.

    Attributes
    ----------
    baseline : {"metric", "pixel"}
        Tangents over a metric baseline (default) or the paper's 3x3 Sobel.
    baseline_scale : float
        The baseline (and the smoothing half-side) as a multiple of the cup radius.
    sigma_tol : float
        Normal spread above the sensor's flat-surface floor at which f = 0.
    """

    baseline: str = "metric"
    baseline_scale: float = positive(0.5)
    sigma_tol: float = positive(0.25)

    def __post_init__(self) -> None:
        check_fields(self, choices={"baseline": ("metric", "pixel")})
        if not 0.05 <= self.baseline_scale <= 4.0:
            raise ValueError(f"SobelParams.baseline_scale must be in [0.05, 4], "
                             f"got {self.baseline_scale!r}")

    @classmethod
    def paper(cls) -> SobelParams:
        """One-pixel Sobel and the tolerance the paper preset used (0.6)."""
        return cls(baseline="pixel", sigma_tol=0.6)


def normals_sobel(points: np.ndarray, valid: np.ndarray, baseline_px: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Normals from central differences of the box-averaged point image.

    Parameters
    ----------
    points : (H, W, 3) float32, metres
    valid : (H, W) bool
    baseline_px : int
        ``b >= 1``: the tangents are ``S(u + b) - S(u - b)`` of the masked box
        mean ``S`` over a ``(2b + 1)``-pixel square; ``S`` counts only where at
        least half of its window is valid.

    Returns
    -------
    normals : (H, W, 3) float32 (unit, facing the camera; zeros where not ok)
    ok : (H, W) bool: valid pixels whose four tangent samples exist
    """
    return kernels.sobel_normals(points, valid, baseline_px)


def _normals(points: np.ndarray, valid: np.ndarray, ctx: ObjectContext,
             params: SobelParams) -> tuple[np.ndarray, np.ndarray]:
    """The method's normals: tangents over the metric baseline, or the paper's one-pixel Sobel."""
    if params.baseline == "metric":
        b = int(round(ctx.metric_px(params.baseline_scale * ctx.cup_radius_m, min_px=1.0)))
        return normals_sobel(points, valid, b)
    return normals_sobel_pixel(points, valid)


METHOD = spread_method("sobel", SobelParams, _normals,
                       "tangents over a metric baseline; normal spread over the cup",
                       kernels=("sobel_normals", "spread_at"))


def normals_sobel_pixel(points: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normals from Sobel tangents of the organized point image (Nakagawa et al.).

    ``t_u = dP/du`` and ``t_v = dP/dv`` come from 3x3 Sobel filters applied to
    each of the x, y, z channels separately; ``n = t_u x t_v / |t_u x t_v|``.
    A normal is estimated only where the whole 3x3 stencil lies in ``valid``,
    so pixels outside the cloud never leak in.

    Parameters
    ----------
    points : (H, W, 3) float32, metres
    valid : (H, W) bool

    Returns
    -------
    normals : (H, W, 3) float32, ok : (H, W) bool
    """
    pts = np.ascontiguousarray(points, dtype=np.float32)
    # cv2.Sobel filters every channel on its own: no smoothing across x, y, z.
    tu = cv2.Sobel(pts, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    tv = cv2.Sobel(pts, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    ux, uy, uz = tu[..., 0], tu[..., 1], tu[..., 2]
    vx, vy, vz = tv[..., 0], tv[..., 1], tv[..., 2]
    n = np.empty_like(pts)
    np.subtract(uy * vz, uz * vy, out=n[..., 0])
    np.subtract(uz * vx, ux * vz, out=n[..., 1])
    np.subtract(ux * vy, uy * vx, out=n[..., 2])
    norm2 = n[..., 0] * n[..., 0]
    norm2 += n[..., 1] * n[..., 1]
    norm2 += n[..., 2] * n[..., 2]
    ok = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8),
                   borderType=cv2.BORDER_CONSTANT, borderValue=0).view(bool)
    ok &= norm2 > _TINY * _TINY
    scale = np.zeros(norm2.shape, dtype=np.float32)
    np.divide(np.float32(1.0), np.sqrt(norm2, out=norm2), out=scale, where=ok)
    n *= scale[..., None]
    orient_to_camera(n, pts, out=n)
    return n, ok
