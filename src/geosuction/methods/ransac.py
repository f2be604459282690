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

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from .. import kernels
from ..cloud import disk_offsets, gather_relative, orient_to_camera, padded_channels
from .base import Method, ObjectContext, SurfaceEstimate, check_fields

__all__ = ["RansacParams", "METHOD", "local_ransac", "sphere_window_px", "MAX_SPHERE_OFFSETS"]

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
    inlier_tol_m: float = 0.003
    seal_tol_m: float = 0.003
    edge_penalty: bool = False

    def __post_init__(self) -> None:
        check_fields(self, positive=("inlier_tol_m", "seal_tol_m"),
                     ints={"hypotheses": 1, "eval_points": 0, "stride": 1},
                     bools=("edge_penalty",))
        if self.hypotheses > 1000 or self.stride > 16 or self.eval_points > 4096:
            raise ValueError(f"RansacParams: hypotheses <= 1000, eval_points <= 4096 and "
                             f"stride <= 16, got {self.hypotheses}, {self.eval_points}, "
                             f"{self.stride}")

    @classmethod
    def paper(cls) -> RansacParams:
        """The authors' values, tau_seal 2 mm and the paper's edge penalty."""
        return cls(seal_tol_m=0.002, edge_penalty=True)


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
                "local RANSAC planes on the cup sphere; inlier RMS against tau_seal")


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
    offsets, _ = disk_offsets(window_radius_px)
    if offsets.shape[0] > MAX_SPHERE_OFFSETS:
        # Bounded work: a window this large (a big cup close to the camera) is
        # sampled on a coarser pixel grid, so every pixel's cost stays within
        # MAX_SPHERE_OFFSETS neighbours; the sphere is still metric.
        step = int(np.ceil(np.sqrt(offsets.shape[0] / MAX_SPHERE_OFFSETS)))
        keep = (offsets[:, 0] % step == 0) & (offsets[:, 1] % step == 0)
        offsets = offsets[keep]
    R = int(np.ceil(window_radius_px))
    # pixels outside ``valid`` sit far outside every sphere
    planes, wp = padded_channels(points, valid, R, 1.0e4)
    off = (offsets[:, 0] * wp + offsets[:, 1]).astype(np.intp)
    if query is not None:
        query = query & valid
        stride = 1
    else:
        query = valid
    if stride > 1:
        query = np.zeros_like(valid)
        query[::stride, ::stride] = valid[::stride, ::stride]
    rows, cols = np.nonzero(query)
    if rows.size == 0:
        return normals, rms, ok
    centre_flat = (rows + R).astype(np.intp) * wp + (cols + R)
    r2 = np.float32(radius_m) ** 2
    tol = np.float32(inlier_tol_m)
    m = off.size
    # Bound each batch's (chunk, M) gathers to about 4 M entries whatever the window.
    chunk = max(8, min(int(chunk), int(4_000_000 // max(m, 1))))
    H = int(n_hypotheses)
    E = int(eval_points) if eval_points and eval_points < m else 0
    if E and kernels.compiled() is None:
        size = min(chunk, rows.size)
        dist_buf = np.empty((size, E, H), dtype=np.float32)
        less_buf = np.empty((size, E, H), dtype=bool)
    fast = kernels.compiled()
    for start in range(0, rows.size, chunk):
        sl = slice(start, start + chunk)
        cidx = centre_flat[sl]
        n = cidx.size
        if fast is not None:
            # The compiled batch: the same random draws, the same float32 steps.
            pick = rng.random((n, 3 * H + E), dtype=np.float32)
            bn, r, good = fast.ransac_planes(planes[0], planes[1], planes[2],
                                             cidx.astype(np.int64), off.astype(np.int64),
                                             r2, tol, H, E, pick)
            rr, cc = rows[sl][good], cols[sl][good]
            normals[rr, cc] = bn[good]
            rms[rr, cc] = r[good]
            ok[rr, cc] = True
            continue
        rel, d2 = gather_relative(planes, cidx, off)  # each (n, M)
        inside = d2 <= r2  # (n, M); the centre itself is always inside
        count = np.count_nonzero(inside, axis=1)
        # Uniform samples (with replacement) from each pixel's in-sphere list.
        flat = np.flatnonzero(inside)
        first = np.cumsum(count) - count
        n_samp = 3 * H + E
        pick = rng.random((n, n_samp), dtype=np.float32)
        pick *= count[:, None].astype(np.float32)
        pick = pick.astype(np.intp)
        np.minimum(pick, (count - 1)[:, None], out=pick)
        pick += first[:, None]
        pos = np.take(flat, pick)  # (n, n_samp) into the (n, M) grid
        sx, sy, sz = (np.take(v, pos) for v in rel)  # (n, n_samp)
        p0x, p1x, p2x = sx[:, :H], sx[:, H : 2 * H], sx[:, 2 * H : 3 * H]
        p0y, p1y, p2y = sy[:, :H], sy[:, H : 2 * H], sy[:, 2 * H : 3 * H]
        p0z, p1z, p2z = sz[:, :H], sz[:, H : 2 * H], sz[:, 2 * H : 3 * H]
        ax, ay, az = p1x - p0x, p1y - p0y, p1z - p0z
        bx, by, bz = p2x - p0x, p2y - p0y, p2z - p0z
        hyp = np.empty((n, 4, H), dtype=np.float32)  # rows: normal x, y, z, offset
        hx, hy, hz, hd = hyp[:, 0], hyp[:, 1], hyp[:, 2], hyp[:, 3]
        np.subtract(ay * bz, az * by, out=hx)
        np.subtract(az * bx, ax * bz, out=hy)
        np.subtract(ax * by, ay * bx, out=hz)
        hnorm = np.sqrt(hx * hx + hy * hy + hz * hz)
        e1e2 = np.sqrt((ax * ax + ay * ay + az * az) * (bx * bx + by * by + bz * bz))
        # Near-collinear triplets give unreliable normals: require sin(angle) > 0.1.
        degenerate = hnorm <= np.float32(0.1) * e1e2 + np.float32(1e-15)
        inv = np.float32(1.0) / np.maximum(hnorm, np.float32(1e-12))
        hx *= inv
        hy *= inv
        hz *= inv
        np.negative(hx * p0x + hy * p0y + hz * p0z, out=hd)
        if E:
            ev = np.empty((n, E, 4), dtype=np.float32)  # homogeneous eval points
            ev[:, :, 0] = sx[:, 3 * H :]
            ev[:, :, 1] = sy[:, 3 * H :]
            ev[:, :, 2] = sz[:, 3 * H :]
            ev[:, :, 3] = 1.0
            # (n, E, H) signed distances into buffers reused across chunks: a
            # fresh ~10 MB array per chunk costs its page faults every time.
            dist = np.matmul(ev, hyp, out=dist_buf[:n])
            np.abs(dist, out=dist)
            inside_e = np.less(dist, tol, out=less_buf[:n])
            if E < 256:  # count along E with a uint8 accumulator (no overflow)
                inl = np.einsum("neh->nh", inside_e.view(np.uint8)).astype(np.int16)
            else:
                inl = inside_e.sum(axis=1, dtype=np.int32)
        else:
            inl = np.zeros((n, H), dtype=np.int32)
            for j in range(H):
                dj = rel[0] * hx[:, j, None]
                dj += rel[1] * hy[:, j, None]
                dj += rel[2] * hz[:, j, None]
                dj += hd[:, j, None]
                np.abs(dj, out=dj)
                inl[:, j] = np.count_nonzero((dj < tol) & inside, axis=1)
        inl[degenerate] = -1
        best = np.argmax(inl, axis=1)  # first maximum
        rows_n = np.arange(n)  # one row per pixel of the chunk
        bn = np.stack([hx[rows_n, best], hy[rows_n, best], hz[rows_n, best]], axis=1)
        bd = hd[rows_n, best]
        full = rel[0] * bn[:, 0, None]
        full += rel[1] * bn[:, 1, None]
        full += rel[2] * bn[:, 2, None]
        full += bd[:, None]
        np.abs(full, out=full)
        full_in = (full < tol) & inside
        n_in = np.count_nonzero(full_in, axis=1)
        full *= full_in
        r = np.sqrt(np.einsum("ij,ij->i", full, full) / np.maximum(n_in, 1).astype(np.float32))
        good = (count >= 3) & ~degenerate[rows_n, best] & (n_in >= 3)
        centre = np.stack([np.take(p, cidx) for p in planes], axis=1)
        orient_to_camera(bn, centre, out=bn)
        rr, cc = rows[sl][good], cols[sl][good]
        normals[rr, cc] = bn[good]
        rms[rr, cc] = r[good]
        ok[rr, cc] = True
    if stride > 1 and ok.any():
        _fill_strided(normals, rms, ok, valid, stride)
        # Interpolated and copied normals face the camera at their own pixel.
        orient_to_camera(normals, points, out=normals)
    return normals, rms, ok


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
