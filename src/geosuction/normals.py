"""Surface normals on the organized point image: KNN-PCA and Sobel cross products.

Every function returns ``normals (H, W, 3) float32`` (unit length, oriented to
face the camera, zeros where undefined) and ``ok (H, W) bool`` (where a normal
was estimated). Only pixels in ``valid`` are used: pixels outside it never
contribute to any normal.

Speed notes (see ``docs/performance.md``): coordinates stay float32 and are
handled channel by channel; the 3x3 eigenproblems are solved in closed form
(float64); KNN neighbours are first looked for in an image window around each
pixel, and the window result is used only where it is *provably* the exact
k-nearest set (search ``"exact"``), or everywhere (search ``"window"``, a
documented approximation).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .cloud import gather_relative, padded_channels

__all__ = [
    "KNN_SEARCHES",
    "normals_knn",
    "normals_sobel",
    "orient_to_camera",
    "pca_normals",
    "smallest_eigenvectors",
    "window_offsets",
]

#: Neighbour searches of :func:`normals_knn`: ``"exact"`` (the k nearest 3-D
#: neighbours, as a k-d tree finds them) and ``"window"`` (the k nearest among
#: the pixels of an image disk around each pixel: an approximation).
KNN_SEARCHES = ("exact", "window")

_TINY = np.float32(1e-12)
_FAR = np.float32(1.0e4)  # coordinate given to pixels outside the cloud (metres)
_FAR_D2 = np.float32(1.0e7)  # squared distances above this involve a _FAR pixel


def orient_to_camera(normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Flip normals so that ``n . p <= 0`` (they face the camera at the origin).

    ``normals`` and ``points`` are (..., 3); returns a new array.
    """
    flip = np.einsum("...i,...i->...", normals, points) > 0
    return np.where(flip[..., None], -normals, normals)


def smallest_eigenvectors(
    cxx: np.ndarray, cxy: np.ndarray, cxz: np.ndarray,
    cyy: np.ndarray, cyz: np.ndarray, czz: np.ndarray,
) -> np.ndarray:
    """Unit eigenvectors of the smallest eigenvalue of batched symmetric 3x3 matrices.

    Closed form (no LAPACK call): the smallest eigenvalue from the
    trigonometric solution of the characteristic cubic, the eigenvector as the
    longest cross product of two rows of ``C - lambda I``. Where the smallest
    eigenvalue is (numerically) not simple the direction is arbitrary within
    its eigenspace, as with :func:`numpy.linalg.eigh`.

    Parameters
    ----------
    cxx, cxy, cxz, cyy, cyz, czz : (N,) float
        The six distinct entries of each matrix (any consistent unit).

    Returns
    -------
    (N, 3) float64 unit vectors (sign arbitrary).
    """
    a, b, c, d, e, f = (np.asarray(v, dtype=np.float64) for v in (cxx, cxy, cxz, cyy, cyz, czz))
    # Scale each matrix to unit trace-ish magnitude for a well-conditioned cubic.
    s = np.abs(a) + np.abs(d) + np.abs(f) + 2.0 * (np.abs(b) + np.abs(c) + np.abs(e))
    s = np.where(s > 0, s, 1.0)
    a, b, c, d, e, f = a / s, b / s, c / s, d / s, e / s, f / s
    q = (a + d + f) / 3.0
    aq, dq, fq = a - q, d - q, f - q
    p1 = b * b + c * c + e * e
    p = np.sqrt((aq * aq + dq * dq + fq * fq + 2.0 * p1) / 6.0)
    ps = np.where(p > 0, p, 1.0)
    # det((C - qI) / p) / 2
    det = aq * (dq * fq - e * e) - b * (b * fq - e * c) + c * (b * e - dq * c)
    r = np.clip(det / (2.0 * ps ** 3), -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    lam = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    a0, d0, f0 = a - lam, d - lam, f - lam
    # Rows (a0, b, c), (b, d0, e), (c, e, f0); their pairwise cross products,
    # component by component (1-D arrays: no stacking, no broadcasting).
    be, bb, cc, ee = b * e, b * b, c * c, e * e
    v1 = (be - c * d0, c * b - a0 * e, a0 * d0 - bb)
    v2 = (b * f0 - c * e, cc - a0 * f0, a0 * e - b * c)
    v3 = (d0 * f0 - ee, e * c - b * f0, be - d0 * c)
    n1 = v1[0] * v1[0] + v1[1] * v1[1] + v1[2] * v1[2]
    n2 = v2[0] * v2[0] + v2[1] * v2[1] + v2[2] * v2[2]
    n3 = v3[0] * v3[0] + v3[1] * v3[1] + v3[2] * v3[2]
    use1 = (n1 >= n2) & (n1 >= n3)
    use2 = ~use1 & (n2 >= n3)
    nv = np.sqrt(np.maximum(np.maximum(n1, n2), n3))
    degenerate = ~(nv > 1e-30)
    inv = 1.0 / np.where(degenerate, 1.0, nv)
    v = np.empty((a.shape[0], 3))
    for i in range(3):
        v[:, i] = np.where(use1, v1[i], np.where(use2, v2[i], v3[i])) * inv
    if degenerate.any():
        # Isotropic or rank <= 1 matrices: every direction (or a plane of them)
        # is an eigenvector; fall back to LAPACK for those few.
        cov = np.stack([np.stack([a, b, c], 1), np.stack([b, d, e], 1), np.stack([c, e, f], 1)], 1)
        v[degenerate] = np.linalg.eigh(cov[degenerate])[1][:, :, 0]
    return v


def pca_normals(neighbours: np.ndarray, centers: np.ndarray | None = None) -> np.ndarray:
    """Smallest-eigenvalue eigenvectors of batched neighbourhood covariances.

    Parameters
    ----------
    neighbours : (N, k, 3) float, metres
        The k neighbours of each of N points.
    centers : (N, 3) float, optional
        Centre of each covariance (``sum (p_j - c)(p_j - c)^T``); the
        neighbourhood mean when omitted.

    Returns
    -------
    (N, 3) float32 unit normals (sign arbitrary).
    """
    nb = np.asarray(neighbours, dtype=np.float64)
    c = nb.mean(axis=1) if centers is None else np.asarray(centers, dtype=np.float64)
    d = nb - c[:, None, :]
    cov = np.einsum("nki,nkj->nij", d, d)
    return smallest_eigenvectors(
        cov[:, 0, 0], cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 1], cov[:, 1, 2], cov[:, 2, 2]
    ).astype(np.float32)


def window_offsets(radius_px: float) -> tuple[np.ndarray, float]:
    """Pixel offsets of an image disk, nearest first, and the exterior distance.

    Returns ``offsets (M, 2) int (drow, dcol)`` with ``drow**2 + dcol**2 <=
    radius_px**2`` sorted by distance (ties row-major), and the smallest pixel
    distance of any offset *outside* the disk.
    """
    R = int(np.floor(radius_px))
    yy, xx = np.mgrid[-R - 2 : R + 3, -R - 2 : R + 3]
    d2 = (yy * yy + xx * xx).ravel()
    inside = d2 <= radius_px * radius_px + 1e-9
    order = np.argsort(d2[inside], kind="stable")
    offsets = np.stack([yy.ravel()[inside], xx.ravel()[inside]], axis=1)[order]
    return offsets, float(np.sqrt(d2[~inside].min()))


def _pinhole_steps(points: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> tuple[float, float] | None:
    """``(1/fx, 1/fy)`` when the valid points are a pinhole back-projection, else None.

    Checks that ``x/z`` is affine in the column and ``y/z`` in the row (to 1e-3
    pixel); the certificate of the window search relies on it.
    """
    z = points[rows, cols, 2].astype(np.float64)
    if not np.all(z > 0):
        return None
    steps = []
    for coord, idx in ((points[rows, cols, 0], cols), (points[rows, cols, 1], rows)):
        ratio = coord.astype(np.float64) / z
        lo, hi = int(np.argmin(idx)), int(np.argmax(idx))
        if idx[hi] == idx[lo]:
            return None
        step = (ratio[hi] - ratio[lo]) / float(idx[hi] - idx[lo])
        if not step > 0:
            return None
        resid = ratio - (ratio[lo] + step * (idx - idx[lo]))
        if np.abs(resid).max() > 1e-3 * step:
            return None
        steps.append(float(step))
    return steps[0], steps[1]


def _select_k(d2: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row, exactly ``min(k, #finite)`` smallest entries of (n, M) squared distances.

    Returns ``(selected (n, M) bool, count (n,) int, kth (n,) float32)``;
    ties at the k-th distance are taken in column order (nearest offsets first).
    """
    srt = np.sort(d2, axis=1)
    kth = np.ascontiguousarray(srt[:, k - 1])
    sel = d2 <= kth[:, None]
    count = np.full(d2.shape[0], k, dtype=np.intp)
    if d2.shape[1] > k:
        over = np.flatnonzero(srt[:, k] == kth)
        if over.size:
            sub = d2[over]
            below = sub < kth[over, None]
            eq = sub == kth[over, None]
            strict = np.count_nonzero(below, axis=1)
            sel[over] = below | (eq & (np.cumsum(eq, axis=1) <= (k - strict)[:, None]))
    short = np.flatnonzero(kth >= _FAR_D2)
    if short.size:
        sel[short] &= d2[short] < _FAR_D2
        count[short] = np.count_nonzero(sel[short], axis=1)
    return sel, count, kth


def _moments(dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, sel: np.ndarray | None,
             out: np.ndarray) -> None:
    """First and second moments of the selected relative coordinates into ``out`` (9, n).

    ``dx, dy, dz`` (n, M) float32 are zeroed in place outside ``sel``. Rows of
    ``out``: sx, sy, sz, sxx, sxy, sxz, syy, syz, szz. The sums are float32:
    the coordinates are relative to the query point (millimetres), so the
    relative rounding stays near 1e-7.
    """
    if sel is not None:
        np.multiply(dx, sel, out=dx)
        np.multiply(dy, sel, out=dy)
        np.multiply(dz, sel, out=dz)
    for i, v in enumerate((dx, dy, dz)):
        np.einsum("ij->i", v, out=out[i])
    for i, (u, v) in enumerate(((dx, dx), (dx, dy), (dx, dz), (dy, dy), (dy, dz), (dz, dz))):
        np.einsum("ij,ij->i", u, v, out=out[3 + i])


def _covariance_normals(cnt: np.ndarray, mom: np.ndarray, center: str) -> np.ndarray:
    """Normals (n, 3) float64 from (9, n) moments about the query point."""
    m = mom.astype(np.float64)
    s1, (sxx, sxy, sxz, syy, syz, szz) = m[:3], m[3:]
    if center == "mean":
        inv = 1.0 / np.maximum(cnt, 1.0)
        mx, my, mz = s1[0] * inv, s1[1] * inv, s1[2] * inv
        sxx = sxx - s1[0] * mx
        sxy = sxy - s1[0] * my
        sxz = sxz - s1[0] * mz
        syy = syy - s1[1] * my
        syz = syz - s1[1] * mz
        szz = szz - s1[2] * mz
    return smallest_eigenvectors(sxx, sxy, sxz, syy, syz, szz)


#: Extra radius (pixels) of the retry disk for pixels the first disk could not certify.
_RETRY_EXTRA_PX = 3.0


def normals_knn(
    points: np.ndarray, valid: np.ndarray, *, k: int = 30, center: str = "mean",
    workers: int = -1, search: str = "exact", window_radius_px: float = 4.5,
    chunk: int = 1024,
) -> tuple[np.ndarray, np.ndarray]:
    """Normals by PCA of the k nearest 3-D neighbours (Hoppe et al.).

    Parameters
    ----------
    points : (H, W, 3) float32, metres
        Organized point image.
    valid : (H, W) bool
        Pixels that belong to the cloud (an object's valid masked pixels).
    k : int
        Neighbours per point, the point itself included (clamped to the cloud size).
    center : {"mean", "point"}
        Covariance about the neighbourhood mean (Hoppe, Open3D) or about the
        query point itself (the paper's equation).
    workers : int
        Threads for the k-d tree query (-1: all cores).
    search : {"exact", "window"}
        ``"exact"``: the k nearest 3-D neighbours among all of ``valid``. The
        k nearest among the pixels of an image disk of ``window_radius_px``
        are computed first. A point outside a disk of exterior pixel distance
        rho lies at least ``z t / (|d| + t)`` from the query (``t = rho /
        max(fx, fy)``, ``d = (x/z, y/z, 1)``: the angle between pixel rays;
        valid for a pinhole back-projection, which is checked). Where the
        k-th window distance is below that bound the window answer *is* the
        exact one. The k-th window distance also bounds the true k-th
        distance from above, so for the other pixels (about 20% on real
        1280x720 frames, mostly along mask borders) a disk 3 px wider is
        exact wherever its bound exceeds that distance; the remaining pixels
        are queried in a k-d tree.
        ``"window"``: the first disk's answer everywhere (an approximation:
        near mask borders and on steep surfaces a true neighbour may lie
        outside the disk). Ties at the k-th distance may be broken
        differently from a k-d tree.
    window_radius_px : float
        Radius of the first image disk of candidate neighbours (pixels).
    chunk : int
        Pixels per vectorised batch (bounds memory; cache-sized by default).

    Returns
    -------
    normals : (H, W, 3) float32, ok : (H, W) bool
    """
    if search not in KNN_SEARCHES:
        raise ValueError(f"search must be one of {KNN_SEARCHES}, got {search!r}")
    if center not in ("mean", "point"):
        raise ValueError(f"center must be 'mean' or 'point', got {center!r}")
    h, w = valid.shape
    normals = np.zeros((h, w, 3), dtype=np.float32)
    ok = np.zeros((h, w), dtype=bool)
    rows, cols = np.nonzero(valid)
    n = rows.size
    k = min(int(k), n)
    if k < 3:
        return normals, ok
    pts = np.ascontiguousarray(points[rows, cols], dtype=np.float32)
    mom = np.empty((9, n), dtype=np.float32)
    count = np.full(n, k, dtype=np.intp)
    steps = _pinhole_steps(points, rows, cols) if search == "exact" else None
    if search == "window" or steps is not None:
        kth = _window_moments(points, valid, rows, cols, window_radius_px, k, chunk, mom, count)
    if search == "exact":
        todo = np.arange(n)
        if steps is not None:
            z = pts[:, 2].astype(np.float64)
            dn = np.sqrt((pts[:, 0] / z) ** 2 + (pts[:, 1] / z) ** 2 + 1.0)
            step = min(steps)

            def bound2(radius, which):
                t = window_offsets(radius)[1] * step
                b = z[which] * t / (dn[which] + t)
                return b * b

            todo = np.flatnonzero(~(kth <= bound2(window_radius_px, todo)))
            # The k-th window distance bounds the true k-th distance from above, so
            # a disk whose exterior bound exceeds it is exact by construction: redo
            # the pixels for which the retry disk suffices, the rest go to the tree.
            kd = np.sqrt(kth[todo].astype(np.float64))
            need = np.full(todo.size, np.inf)
            near = z[todo] > kd
            need[near] = kd[near] * dn[todo][near] / (z[todo][near] - kd[near]) / step
            retry = window_radius_px + _RETRY_EXTRA_PX
            group = todo[need <= window_offsets(retry)[1]]
            if group.size:
                sub_mom = np.empty((9, group.size), dtype=np.float32)
                sub_count = np.full(group.size, k, dtype=np.intp)
                sub_kth = _window_moments(points, valid, rows[group], cols[group], retry, k,
                                          chunk, sub_mom, sub_count)
                sure = sub_kth <= bound2(retry, group)
                mom[:, group[sure]] = sub_mom[:, sure]
                count[group[sure]] = sub_count[sure]
                todo = np.setdiff1d(todo, group[sure], assume_unique=True)
        if todo.size:
            _kdtree_moments(pts, todo, k, workers, mom)
            count[todo] = k
    est = _covariance_normals(count.astype(np.float64), mom, center)
    good = (count >= 3) & np.all(np.isfinite(est), axis=1)
    est32 = est.astype(np.float32)
    flip = np.einsum("ij,ij->i", est32, pts) > 0
    est32[flip] *= -1.0
    normals[rows[good], cols[good]] = est32[good]
    ok[rows[good], cols[good]] = True
    return normals, ok


def _kdtree_moments(pts: np.ndarray, which: np.ndarray, k: int, workers: int,
                    mom: np.ndarray) -> None:
    """Exact k-nearest moments of ``pts[which]`` among all ``pts`` into ``mom[:, which]``."""
    tree = cKDTree(pts)
    q = pts[which]
    # Thread start-up costs more than it saves on small batches.
    _, idx = tree.query(q, k=k, workers=workers if q.shape[0] > 4096 else 1)
    dx = pts[idx, 0] - q[:, 0, None]
    dy = pts[idx, 1] - q[:, 1, None]
    dz = pts[idx, 2] - q[:, 2, None]
    sub = np.empty((9, which.size), dtype=np.float32)
    _moments(dx, dy, dz, None, sub)
    mom[:, which] = sub


def _window_moments(points, valid, rows, cols, radius_px, k, chunk, mom, count) -> np.ndarray:
    """Window-candidate KNN moments of the valid pixels ``(rows, cols)``.

    Fills ``mom`` (9, n) and ``count`` (n,) (neighbours used: fewer than k
    only where the disk held fewer cloud points); returns the squared distance
    of the k-th selected neighbour (n,) float32, inf where there was none.
    """
    offsets, _ = window_offsets(radius_px)
    R = int(np.abs(offsets).max())
    planes, wp = padded_channels(points, valid, R, _FAR)
    off = (offsets[:, 0] * wp + offsets[:, 1]).astype(np.intp)
    centre = (rows + R).astype(np.intp) * wp + (cols + R)
    n = rows.size
    kth_all = np.empty(n, dtype=np.float32)
    kk = min(k, off.size)
    for start in range(0, n, chunk):
        sl = slice(start, start + chunk)
        rel, d2 = gather_relative(planes, centre[sl], off)
        sel, cnt, kth = _select_k(d2, kk)
        _moments(rel[0], rel[1], rel[2], sel, mom[:, sl])
        count[sl] = cnt
        kth[kth >= _FAR_D2] = np.inf
        if kk < k:
            kth[:] = np.inf
        kth_all[sl] = kth
    return kth_all


def normals_sobel(points: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
    # Scale by +-1/|n| (negative where n . p > 0, so normals face the camera), 0 outside ok.
    facing = n[..., 0] * pts[..., 0]
    facing += n[..., 1] * pts[..., 1]
    facing += n[..., 2] * pts[..., 2]
    scale = np.zeros(norm2.shape, dtype=np.float32)
    np.divide(np.float32(1.0), np.sqrt(norm2, out=norm2), out=scale, where=ok)
    np.negative(scale, out=scale, where=facing > 0)
    n *= scale[..., None]
    return n, ok
