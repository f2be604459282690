"""Plane fits: least squares, the dominant support plane, and local per-point RANSAC."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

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
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset_m


def fit_plane_lstsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through (N, 3) points: ``(normal (3,), offset)``, normal facing camera."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise ValueError(f"points must have shape (N>=3, 3), got {p.shape}")
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[2]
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
    p = p[np.all(np.isfinite(p), axis=1)]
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
    counts = (np.abs(score_set @ normals.T + offsets) < inlier_tol_m).sum(axis=0)
    best = int(np.argmax(counts))
    n, d = normals[best], offsets[best]
    for _ in range(3):  # refine on the inliers of all points
        inl = np.abs(p @ n + d) < inlier_tol_m
        if inl.sum() < 3:
            return None
        n, d = fit_plane_lstsq(p[inl])
    dist = p @ n + d
    inl = np.abs(dist) < inlier_tol_m
    frac = float(inl.mean())
    if frac < min_inlier_fraction:
        return None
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
    chunk: int = 2048,
    rng: int | np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-point RANSAC planes on the cup sphere around every valid pixel.

    For each pixel, the neighbours are the valid pixels within ``window_radius_px``
    in the image whose 3-D distance is at most ``radius_m`` (the cup sphere).
    ``n_hypotheses`` random neighbour triplets give planes; the one with the
    most inliers (distance < ``inlier_tol_m``) among ``eval_points`` random
    neighbours (0: all neighbours) wins and gives the normal. The RMS distance
    of that plane's inliers among *all* the sphere's neighbours is returned.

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
    pad_pts = np.pad(points.astype(np.float32), ((R, R), (R, R), (0, 0)))
    pad_valid = np.pad(valid, R)
    wp = w + 2 * R
    flat_pts = pad_pts.reshape(-1, 3)
    flat_valid = pad_valid.ravel()
    off_flat = offsets[:, 0] * wp + offsets[:, 1]
    query = valid.copy()
    if stride > 1:
        grid = np.zeros_like(valid)
        grid[::stride, ::stride] = True
        query &= grid
    rows, cols = np.nonzero(query)
    if rows.size == 0:
        return normals, rms, ok
    centre_flat = (rows + R) * wp + (cols + R)
    r2 = np.float32(radius_m) ** 2
    tol = np.float32(inlier_tol_m)
    m = off_flat.size
    for start in range(0, rows.size, chunk):
        sl = slice(start, start + chunk)
        cidx = centre_flat[sl]
        nidx = cidx[:, None] + off_flat[None, :]  # (n, M)
        nb = flat_pts[nidx]  # (n, M, 3)
        centre = flat_pts[cidx]  # (n, 3)
        rel = nb - centre[:, None, :]
        inside = flat_valid[nidx] & (np.einsum("nmi,nmi->nm", rel, rel) <= r2)
        count = inside.sum(axis=1)
        n = cidx.size
        # Put each pixel's in-sphere neighbours first, in random order.
        keys = np.where(inside, rng.random((n, m), dtype=np.float32), np.float32(2.0))
        order = np.argsort(keys, axis=1)
        cnt = np.maximum(count, 1)[:, None, None]
        tri = (rng.random((n, n_hypotheses, 3)) * cnt).astype(np.int64)
        tri_idx = np.take_along_axis(order, tri.reshape(n, -1), axis=1).reshape(n, n_hypotheses, 3)
        tp = np.take_along_axis(rel, tri_idx.reshape(n, -1)[..., None], axis=1).reshape(
            n, n_hypotheses, 3, 3
        )
        hn = np.cross(tp[:, :, 1] - tp[:, :, 0], tp[:, :, 2] - tp[:, :, 0])
        hnorm = np.linalg.norm(hn, axis=2)
        # Near-collinear triplets give unreliable normals: require sin(angle) > 0.1.
        e1 = np.linalg.norm(tp[:, :, 1] - tp[:, :, 0], axis=2)
        e2 = np.linalg.norm(tp[:, :, 2] - tp[:, :, 0], axis=2)
        degenerate = hnorm <= 0.1 * e1 * e2 + 1e-15
        hn = hn / np.maximum(hnorm, 1e-12)[..., None]
        hd = -np.einsum("nhi,nhi->nh", hn, tp[:, :, 0])
        if eval_points and eval_points < m:
            ev = (rng.random((n, eval_points)) * np.maximum(count, 1)[:, None]).astype(np.int64)
            ev_idx = np.take_along_axis(order, ev, axis=1)
            ev_pts = np.take_along_axis(rel, ev_idx[..., None], axis=1)  # (n, E, 3)
            ev_ok = np.take_along_axis(inside, ev_idx, axis=1)
        else:
            ev_pts, ev_ok = rel, inside
        dist = np.abs(np.einsum("nei,nhi->nhe", ev_pts, hn) + hd[:, :, None])
        inl = ((dist < tol) & ev_ok[:, None, :]).sum(axis=2)
        inl[degenerate] = -1
        best = np.argmax(inl, axis=1)
        bn = hn[np.arange(n), best]  # (n, 3)
        bd = hd[np.arange(n), best]
        full = np.abs(np.einsum("nmi,ni->nm", rel, bn) + bd[:, None])
        full_in = (full < tol) & inside
        n_in = full_in.sum(axis=1)
        r = np.sqrt((np.where(full_in, full, 0.0) ** 2).sum(axis=1) / np.maximum(n_in, 1))
        good = (count >= 3) & ~degenerate[np.arange(n), best] & (n_in >= 3)
        flip = np.einsum("ni,ni->n", bn, centre) > 0
        bn = np.where(flip[:, None], -bn, bn)
        rr, cc = rows[sl][good], cols[sl][good]
        normals[rr, cc] = bn[good]
        rms[rr, cc] = r[good]
        ok[rr, cc] = True
    if stride > 1 and ok.any():
        # Copy each evaluated result to the nearest valid pixel (within the object).
        _, (ir, ic) = ndimage.distance_transform_edt(~ok, return_indices=True)
        fill = valid & ~ok
        normals[fill] = normals[ir[fill], ic[fill]]
        rms[fill] = rms[ir[fill], ic[fill]]
        ok[fill] = ok[ir[fill], ic[fill]]
    return normals, rms, ok
