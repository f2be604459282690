"""Plane fits: least squares, the dominant support plane, and local per-point RANSAC."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from .cloud import gather_relative, padded_channels

__all__ = ["Plane", "fit_plane_lstsq", "fit_support_plane", "local_ransac", "sphere_offsets"]


@dataclass(frozen=True, eq=False)
class Plane:
    """A plane ``normal . p + offset_m = 0`` with ``normal`` facing the camera.

    Attributes
    ----------
    normal : (3,) float64, unit, ``normal . p < 0`` for points in front of the camera
    offset_m : float, metres (> 0 for a plane in front of the camera)
    inlier_fraction : float
        Fraction of the fitted points within ``inlier_tol_m``.
    rms_m : float
        RMS point-to-plane distance of the inliers.
    n_points : int
        Points the fit saw.
    """

    normal: np.ndarray
    offset_m: float
    inlier_fraction: float
    rms_m: float
    n_points: int

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (metres) of (..., 3) points; positive toward the camera."""
        return np.einsum("...i,i->...", np.asarray(points, dtype=np.float64),
                         self.normal) + self.offset_m


def fit_plane_lstsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through (N, 3) points: ``(normal (3,), offset)``, normal facing camera."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise ValueError(f"points must have shape (N>=3, 3), got {p.shape}")
    c = p.mean(axis=0)
    d = p - c
    # Smallest eigenvector of the 3x3 scatter = smallest right singular vector of d
    # (einsum, not a BLAS call: threads only add latency to a K=3 product).
    n = np.linalg.eigh(np.einsum("ni,nj->ij", d, d))[1][:, 0]
    if n @ c > 0:
        n = -n
    return n, float(-n @ c)


def fit_support_plane(
    points: np.ndarray,
    *,
    inlier_tol_m: float = 0.01,
    n_hypotheses: int = 256,
    max_points: int = 20000,
    min_inlier_fraction: float = 0.3,
    rng: int | np.random.Generator | None = None,
) -> Plane | None:
    """Fit the dominant plane (the conveyor or table) by RANSAC, then refine it.

    Parameters
    ----------
    points : (N, 3) float, metres
        Candidate support points, e.g. the valid pixels outside every mask.
    inlier_tol_m : float
        Inlier distance for hypothesis scoring and refinement.
    n_hypotheses : int
        Random triplets tried (vectorised).
    max_points : int
        At most this many points are used (a random subset).
    min_inlier_fraction : float
        Return None when the best plane explains fewer of the points.
    rng : seed or Generator

    Returns
    -------
    Plane or None when there are fewer than 3 points or no plane is dominant.
    """
    rng = np.random.default_rng(rng)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(p)
    if not finite.all():
        p = p[finite.all(axis=1)]
    if p.shape[0] < 3:
        return None
    if p.shape[0] > max_points:
        p = p[rng.choice(p.shape[0], max_points, replace=False)]
    n_pts = p.shape[0]
    score_set = p if n_pts <= 4000 else p[rng.choice(n_pts, 4000, replace=False)]
    tri = p[rng.integers(0, n_pts, size=(n_hypotheses, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-12
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    offsets = -np.einsum("hi,hi->h", normals, tri[good, 0])
    # (hypotheses, points) float32 distances, counted along rows. einsum, not
    # BLAS: a K=3 product is memory-bound and BLAS threads only add latency.
    dist = np.einsum("hk,kn->hn", normals.astype(np.float32),
                     np.ascontiguousarray(score_set.T, dtype=np.float32))
    dist += offsets.astype(np.float32)[:, None]
    np.abs(dist, out=dist)
    counts = np.count_nonzero(dist < np.float32(inlier_tol_m), axis=1)
    best = int(np.argmax(counts))
    n, d = normals[best], offsets[best]
    # Refine on the inliers of all points: least squares from weighted moments of
    # contiguous, centred coordinate columns (no gathers, no BLAS calls).
    origin = p.mean(axis=0)
    cols = [np.ascontiguousarray(p[:, i] - origin[i]) for i in range(3)]
    d = d + n @ origin  # the plane in centred coordinates

    def distance(n, d):
        return cols[0] * n[0] + cols[1] * n[1] + cols[2] * n[2] + d

    for _ in range(3):
        w = (np.abs(distance(n, d)) < inlier_tol_m).astype(np.float64)
        cnt = w.sum()
        if cnt < 3:
            return None
        wc = [w * c for c in cols]
        m = np.array([v.sum() for v in wc]) / cnt
        S = np.array([[np.einsum("i,i->", wc[i], cols[j]) for j in range(3)]
                      for i in range(3)]) / cnt
        n = np.linalg.eigh(S - np.outer(m, m))[1][:, 0]
        d = -float(n @ m)
    dist = distance(n, d)
    inl = np.abs(dist) < inlier_tol_m
    frac = float(inl.mean())
    if frac < min_inlier_fraction:
        return None
    d = d - n @ origin  # back to camera coordinates
    if n @ p[inl].mean(axis=0) > 0:
        n, d = -n, -d
    return Plane(
        normal=n, offset_m=float(d), inlier_fraction=frac,
        rms_m=float(np.sqrt(np.mean(dist[inl] ** 2))), n_points=n_pts,
    )


def sphere_offsets(radius_px: float) -> np.ndarray:
    """(M, 2) int (drow, dcol) pixel offsets within ``radius_px`` of the centre."""
    R = int(np.ceil(radius_px))
    yy, xx = np.mgrid[-R : R + 1, -R : R + 1]
    keep = yy * yy + xx * xx <= radius_px * radius_px + 1e-9
    return np.stack([yy[keep], xx[keep]], axis=1)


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
        Evaluate every ``stride``-th row and column only and copy each result to
        the nearest unevaluated valid pixels (1: every pixel, exact).
    chunk : int
        Pixels per vectorised batch (bounds memory).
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
    offsets = sphere_offsets(window_radius_px)
    R = int(np.ceil(window_radius_px))
    # pixels outside ``valid`` sit far outside every sphere
    planes, wp = padded_channels(points, valid, R, 1.0e4)
    off = (offsets[:, 0] * wp + offsets[:, 1]).astype(np.intp)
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
    H = int(n_hypotheses)
    E = int(eval_points) if eval_points and eval_points < m else 0
    if E:
        size = min(chunk, rows.size)
        dist_buf = np.empty((size, E, H), dtype=np.float32)
        less_buf = np.empty((size, E, H), dtype=bool)
    for start in range(0, rows.size, chunk):
        sl = slice(start, start + chunk)
        cidx = centre_flat[sl]
        n = cidx.size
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
        cols_n = np.arange(n)
        bn = np.stack([hx[cols_n, best], hy[cols_n, best], hz[cols_n, best]], axis=1)
        bd = hd[cols_n, best]
        full = rel[0] * bn[:, 0, None]
        full += rel[1] * bn[:, 1, None]
        full += rel[2] * bn[:, 2, None]
        full += bd[:, None]
        np.abs(full, out=full)
        full_in = (full < tol) & inside
        n_in = np.count_nonzero(full_in, axis=1)
        full *= full_in
        r = np.sqrt(np.einsum("ij,ij->i", full, full) / np.maximum(n_in, 1).astype(np.float32))
        good = (count >= 3) & ~degenerate[cols_n, best] & (n_in >= 3)
        centre = np.stack([np.take(p, cidx) for p in planes], axis=1)
        flip = np.einsum("ni,ni->n", bn, centre) > 0
        bn[flip] *= -1.0
        rr, cc = rows[sl][good], cols[sl][good]
        normals[rr, cc] = bn[good]
        rms[rr, cc] = r[good]
        ok[rr, cc] = True
    if stride > 1 and ok.any():
        _fill_strided(normals, rms, ok, valid, stride)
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
        _, (ir, ic) = ndimage.distance_transform_edt(~ok, return_indices=True)
        normals[rest] = normals[ir[rest], ic[rest]]
        rms[rest] = rms[ir[rest], ic[rest]]
        ok[rest] = ok[ir[rest], ic[rest]]
