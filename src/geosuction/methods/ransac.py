"""RANSAC method: a plane per point from random triplets of its cup-sphere neighbours.

For each pixel the neighbours are the object's valid pixels within one cup
radius in 3-D (the cup sphere). The plane with most inliers among random
triplet hypotheses gives the normal; the RMS of its inliers over the whole
sphere is the statistic, and ``f = clip(1 - sqrt(max(RMS^2 - floor^2, 0)) /
seal_tol_m, 0, 1)``: the RMS a flat surface shows on this sensor (``floor``)
is taken out in quadrature, so a flat face scores near 1 on every sensor
while a ripple of ``seal_tol_m`` RMS still scores 0.

The image window that holds the sphere is sized from a robust depth of the
object with the off-axis factor of its pixels, never from one extreme pixel
(see :func:`sphere_window_px`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from .. import kernels
from ..cloud import disk_offsets, orient_to_camera, padded_channels, sphere_window_px
from .base import Method, ObjectContext, SurfaceEstimate, check_fields, positive

__all__ = ["MAX_SPHERE_OFFSETS", "METHOD", "RansacParams", "local_ransac", "sphere_window_px"]

#: Most neighbour offsets a pixel's sphere window gathers (a 62 px radius); larger
#: windows are sampled on a coarser grid. Worst case per masked pixel: this many
#: gathers plus hypotheses x (eval_points or this many) distance evaluations.
MAX_SPHERE_OFFSETS = 12000


@dataclass(frozen=True)
class RansacParams:
    """Parameters of the RANSAC method.

    Attributes
    ----------
    hypotheses : int
        Plane hypotheses (random neighbour triplets) per point.
    eval_points : int
        Neighbours per point used to count the inliers of every hypothesis; 0
        uses the whole sphere (exact, slower). The winning plane's RMS is always
        over the whole sphere.
    stride : int
        Evaluate every ``stride``-th pixel and interpolate in between (1: all).
    inlier_tol_m : float
        d_thr, the point-to-plane inlier distance.
    seal_tol_m : float
        tau_seal: inlier RMS above the sensor floor at which f = 0.
    edge_penalty : bool
        The paper's linear penalty within one cup radius of the mask boundary
        (redundant once the whole cup must lie on the object; paper preset only).
    """

    hypotheses: int = 50
    eval_points: int = 48
    stride: int = 1
    inlier_tol_m: float = positive(0.003)
    seal_tol_m: float = positive(0.003)
    edge_penalty: bool = False

    def __post_init__(self) -> None:
        check_fields(self, ints={"hypotheses": 1, "eval_points": 0, "stride": 1},
                     bools=("edge_penalty",))
        if self.hypotheses > 1000 or self.stride > 16 or self.eval_points > 4096:
            raise ValueError(f"RansacParams: hypotheses <= 1000, eval_points <= 4096 and "
                             f"stride <= 16, got {self.hypotheses}, {self.eval_points}, "
                             f"{self.stride}")

    @classmethod
    def paper(cls) -> RansacParams:
        """The authors' values, tau_seal 2 mm and the paper's edge penalty."""
        return cls(seal_tol_m=0.002, edge_penalty=True)


def estimate(points, valid, *, ctx: ObjectContext, params: RansacParams, rng=None,
             query: np.ndarray | None = None) -> SurfaceEstimate:
    """Local RANSAC planes on the cup sphere; the statistic is their inlier RMS (metres)."""
    t = time.perf_counter()
    normals, rms, ok = local_ransac(
        points, valid, radius_m=ctx.cup_radius_m, window_radius_px=ctx.sphere_radius_px,
        inlier_tol_m=params.inlier_tol_m, n_hypotheses=params.hypotheses,
        eval_points=params.eval_points, stride=params.stride, query=query, rng=rng,
    )
    t_n = (time.perf_counter() - t) * 1e3
    penalty = None
    if params.edge_penalty:
        from ..terms import edge_penalty

        penalty = edge_penalty(valid, points[..., 2], ctx.f_px, ctx.cup_radius_m)
    return SurfaceEstimate(normals, np.where(ok, rms, np.inf).astype(np.float32), ok,
                           {"normals": t_n}, penalty=penalty)


def flatness(statistic, floor: float, *, ctx: ObjectContext, params: RansacParams,
             norm: str = "absolute") -> np.ndarray:
    """``clip(1 - sqrt(max(RMS^2 - floor^2, 0)) / seal_tol_m, 0, 1)``."""
    rms = np.asarray(statistic, dtype=np.float32)
    finite = np.isfinite(rms)
    excess = np.sqrt(np.maximum(np.where(finite, rms, 0.0) ** 2 - np.float32(floor) ** 2, 0.0))
    f = np.clip(1.0 - excess / np.float32(params.seal_tol_m), 0.0, 1.0)
    return np.where(finite, f, 0.0).astype(np.float32)


METHOD = Method("ransac", RansacParams, estimate, flatness,
                "local RANSAC planes on the cup sphere; inlier RMS against tau_seal",
                kernels=("ransac_planes",))


def local_ransac(
    points: np.ndarray,
    valid: np.ndarray,
    *,
    radius_m: float,
    window_radius_px: float,
    inlier_tol_m: float,
    n_hypotheses: int = 50,
    eval_points: int = 48,
    stride: int = 1,
    chunk: int = 256,
    query: np.ndarray | None = None,
    rng: int | np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-point RANSAC planes on the cup sphere around every valid pixel.

    For each pixel, the neighbours are the valid pixels within ``window_radius_px``
    in the image whose 3-D distance is at most ``radius_m`` (the cup sphere).
    ``n_hypotheses`` random neighbour triplets give planes (near-collinear
    triplets, sine of the angle at the first point below 0.1, are discarded);
    the one with the most inliers (distance < ``inlier_tol_m``) among
    ``eval_points`` random neighbours (0: all neighbours) wins and gives the
    normal. The RMS distance of that plane's inliers among *all* the sphere's
    neighbours is returned.

    Everything is vectorised over batches of pixels, float32, pixel axis
    innermost; neighbours are sampled uniformly (with replacement) from each
    pixel's compacted list of in-sphere neighbours, no sorting.

    Parameters
    ----------
    points : (H, W, 3) float32, metres
    valid : (H, W) bool
    radius_m : float
        Cup radius.
    window_radius_px : float
        Image radius that contains the cup sphere's projection.
    inlier_tol_m : float
        d_thr.
    n_hypotheses, eval_points : int
    stride : int
        Evaluate every ``stride``-th row and column only and fill the pixels in
        between by bilinear interpolation of the evaluated grid nodes (the
        nearest evaluated pixel where no node surrounds them); 1: every pixel.
    chunk : int
        Pixels per vectorised batch (bounds memory).
    query : (H, W) bool, optional
        Evaluate only these pixels (their neighbours still come from
        ``valid``); no filling between them. Overrides ``stride``.
    rng : seed or Generator

    Returns
    -------
    normals : (H, W, 3) float32, facing the camera
    rms_m : (H, W) float32, inf where no plane was found
    ok : (H, W) bool
    """
    rng = np.random.default_rng(rng)
    h, w = valid.shape
    normals = np.zeros((h, w, 3), dtype=np.float32)
    rms = np.full((h, w), np.inf, dtype=np.float32)
    ok = np.zeros((h, w), dtype=bool)
    offsets = _sphere_offsets(window_radius_px)
    R = int(np.ceil(window_radius_px))
    # pixels outside ``valid`` sit far outside every sphere
    planes, wp = padded_channels(points, valid, R, 1.0e4)
    off = (offsets[:, 0] * wp + offsets[:, 1]).astype(np.intp)
    query, stride = _query_pixels(valid, query, stride)
    rows, cols = np.nonzero(query)
    if rows.size == 0:
        return normals, rms, ok
    centre_flat = (rows + R).astype(np.intp) * wp + (cols + R)
    _planes_in_batches(planes, centre_flat, off, rows, cols, (normals, rms, ok),
                       radius_m=radius_m, inlier_tol_m=inlier_tol_m, n_hypotheses=n_hypotheses,
                       eval_points=eval_points, chunk=chunk, rng=rng)
    if stride > 1 and ok.any():
        _fill_strided(normals, rms, ok, valid, stride)
        # Interpolated and copied normals face the camera at their own pixel.
        orient_to_camera(normals, points, out=normals)
    return normals, rms, ok


def _planes_in_batches(planes: list[np.ndarray], centre_flat: np.ndarray, off: np.ndarray,
                       rows: np.ndarray, cols: np.ndarray,
                       out: tuple[np.ndarray, np.ndarray, np.ndarray], *,
                       radius_m: float, inlier_tol_m: float, n_hypotheses: int,
                       eval_points: int, chunk: int, rng: np.random.Generator) -> None:
    """Run ``kernels.ransac_planes`` over batches of pixels, writing ``out`` in place.

    ``planes`` are the three flat float32 padded channels of
    :func:`~geosuction.cloud.padded_channels`, ``centre_flat`` the (N,)
    intp flat padded index of each pixel ``(rows, cols)``, ``off`` the (M,) intp
    flat sphere offsets; ``out`` is ``(normals, rms_m, ok)`` of :func:`local_ransac`.
    """
    normals, rms, ok = out
    m = off.size
    # Bound each batch's (chunk, M) gathers to about 4 M entries whatever the window.
    chunk = max(8, min(int(chunk), int(4_000_000 // max(m, 1))))
    H = int(n_hypotheses)
    E = int(eval_points) if eval_points and eval_points < m else 0
    for start in range(0, rows.size, chunk):
        sl = slice(start, start + chunk)
        cidx = centre_flat[sl]
        # The same random draws for both backends, the same float32 steps.
        pick = rng.random((cidx.size, 3 * H + E), dtype=np.float32)
        bn, r, good = kernels.ransac_planes(planes[0], planes[1], planes[2], cidx, off,
                                            radius_m, inlier_tol_m, H, E, pick)
        rr, cc = rows[sl][good], cols[sl][good]
        normals[rr, cc] = bn[good]
        rms[rr, cc] = r[good]
        ok[rr, cc] = True


def _sphere_offsets(window_radius_px: float) -> np.ndarray:
    """(M, 2) intp pixel offsets of the sphere window, at most ``MAX_SPHERE_OFFSETS``.

    Bounded work: a window larger than that (a big cup close to the camera) is
    sampled on a coarser pixel grid, so every pixel's cost stays within
    ``MAX_SPHERE_OFFSETS`` neighbours; the sphere itself is still metric.
    """
    offsets, _ = disk_offsets(window_radius_px)
    if offsets.shape[0] > MAX_SPHERE_OFFSETS:
        step = int(np.ceil(np.sqrt(offsets.shape[0] / MAX_SPHERE_OFFSETS)))
        keep = (offsets[:, 0] % step == 0) & (offsets[:, 1] % step == 0)
        offsets = offsets[keep]
    return offsets


def _query_pixels(valid: np.ndarray, query: np.ndarray | None,
                  stride: int) -> tuple[np.ndarray, int]:
    """The (H, W) bool pixels to evaluate and the stride in force.

    An explicit ``query`` (restricted to ``valid``) overrides ``stride`` (1);
    otherwise every ``stride``-th row and column of ``valid``.
    """
    if query is not None:
        return query & valid, 1
    if stride > 1:
        grid = np.zeros_like(valid)
        grid[::stride, ::stride] = valid[::stride, ::stride]
        return grid, stride
    return valid, stride


def _fill_strided(normals, rms, ok, valid, stride):
    """Fill the valid pixels between the evaluated grid nodes, in place.

    Bilinear interpolation of the RMS and of the normals (renormalised) from
    the evaluated nodes of the surrounding grid cell, weighted by which of them
    gave a plane; pixels with no such node copy the nearest evaluated pixel.
    """
    h, w = valid.shape
    g_ok = ok[::stride, ::stride].astype(np.float32)
    layers = [g_ok] + [normals[::stride, ::stride, c] * g_ok for c in range(3)]
    layers.append(np.where(ok, rms, 0.0)[::stride, ::stride].astype(np.float32) * g_ok)
    grid = np.ascontiguousarray(np.stack(layers, axis=-1))
    # dst(x, y) = grid(x / stride, y / stride), bilinear; outside the grid: no weight.
    M = np.array([[1.0 / stride, 0.0, 0.0], [0.0, 1.0 / stride, 0.0]])
    up = cv2.warpAffine(grid, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    wsum = up[..., 0]
    fill = valid & ~ok & (wsum > 1e-3)
    n = up[..., 1:4][fill]
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-6
    idx = tuple(a[good] for a in np.nonzero(fill))
    normals[idx] = n[good] / norm[good, None]
    rms[idx] = up[..., 4][idx] / wsum[idx]
    ok[idx] = True
    rest = valid & ~ok
    if rest.any():
        # No evaluated node around: copy the nearest evaluated pixel.
        from scipy import ndimage  # here, not at import (the stride option only)

        _, (ir, ic) = ndimage.distance_transform_edt(~ok, return_indices=True)
        normals[rest] = normals[ir[rest], ic[rest]]
        rms[rest] = rms[ir[rest], ic[rest]]
        ok[rest] = ok[ir[rest], ic[rest]]
