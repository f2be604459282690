"""Local plane statistics from box-filtered moments (integral-image style).

The covariance of the points in an image window around every pixel, computed
with box (or disk) filters of the coordinate moments: the cost per pixel is
independent of the window size for square windows (OpenCV's running-sum box
filter) and the same for every pixel. This is PCL's integral-image normal
estimation in its covariance mode. Its smallest eigenvector is the window's
least-squares plane normal, and the square root of its smallest eigenvalue
the RMS distance of the window's points from that plane.

Only pixels in ``valid`` enter any window; the sums are float64 on
coordinates centred on the crop's mean, so the variances of millimetre-scale
neighbourhoods one metre from the camera keep their precision.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from . import kernels

__all__ = ["disk_spans", "local_planes", "smallest_eigenvectors", "window_moments"]


def smallest_eigenvectors(
    cxx: np.ndarray, cxy: np.ndarray, cxz: np.ndarray,
    cyy: np.ndarray, cyz: np.ndarray, czz: np.ndarray,
    *, return_eigenvalue: bool = False,
):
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
    return_eigenvalue : bool
        Also return the smallest eigenvalues.

    Returns
    -------
    (N, 3) float64 unit vectors (sign arbitrary), and with
    ``return_eigenvalue`` the (N,) float64 smallest eigenvalues (>= 0 up to
    rounding, in the unit of the entries).
    """
    a, b, c, d, e, f = (np.asarray(v, dtype=np.float64) for v in (cxx, cxy, cxz, cyy, cyz, czz))
    # Scale each matrix to unit magnitude for a well-conditioned cubic.
    s = np.abs(a) + np.abs(d) + np.abs(f) + 2.0 * (np.abs(b) + np.abs(c) + np.abs(e))
    s = np.where(s > 0, s, 1.0)
    a, b, c, d, e, f = a / s, b / s, c / s, d / s, e / s, f / s
    q = (a + d + f) / 3.0
    aq, dq, fq = a - q, d - q, f - q
    p1 = b * b + c * c + e * e
    p = np.sqrt((aq * aq + dq * dq + fq * fq + 2.0 * p1) / 6.0)
    ps = np.where(p > 0, p, 1.0)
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
        w, vec = np.linalg.eigh(cov[degenerate])
        v[degenerate] = vec[:, :, 0]
        lam = lam.copy()
        lam[degenerate] = w[:, 0]
    if return_eigenvalue:
        return v, np.maximum(lam, 0.0) * s
    return v


def _filter(image: np.ndarray, kernel: np.ndarray | int) -> np.ndarray:
    if isinstance(kernel, (int, np.integer)):
        size = int(kernel)
        return cv2.boxFilter(image, cv2.CV_64F, (size, size), normalize=False,
                             borderType=cv2.BORDER_CONSTANT)
    return cv2.filter2D(image, cv2.CV_64F, kernel, borderType=cv2.BORDER_CONSTANT)


def _kernel_reach(kernel: np.ndarray | int) -> tuple[int, int]:
    """Half-extent (rows, cols) of a window: how far a pixel's window reaches."""
    if isinstance(kernel, (int, np.integer)):
        return int(kernel) // 2, int(kernel) // 2
    return kernel.shape[0] // 2, kernel.shape[1] // 2


def window_moments(
    points: np.ndarray, valid: np.ndarray, kernel: np.ndarray | int, *,
    origin: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Count, mean and covariance of the valid points in a window around every pixel.

    Parameters
    ----------
    points : (H, W, 3) float, metres
    valid : (H, W) bool
        Pixels that enter the windows.
    kernel : int or (k, k) array
        An odd side for a square window, or a 0/1 footprint (e.g. a disk from
        :func:`geosuction.footprint.disk_kernel`).
    origin : (3,) float, optional
        The point the sums are centred on (default: the mean of the valid
        points); the covariance does not depend on it, its rounding does.

    Returns
    -------
    count : (H, W) float64, the valid pixels in each window
    mean : (H, W, 3) float64, metres (undefined where count is 0)
    cov : (6, H, W) float64, m^2: xx, xy, xz, yy, yz, zz of the population
        covariance (divided by count).
    """
    h, w = valid.shape
    if not valid.any():
        z = np.zeros(valid.shape)
        return z, np.zeros(valid.shape + (3,)), np.zeros((6,) + valid.shape)
    if origin is None:
        origin = points[valid].astype(np.float64).mean(axis=0)
    # The ten moment layers, written straight into channel-last groups of
    # four (cv2 filters at most 4 channels per call in some builds): no
    # cv2.merge / cv2.split copies.
    groups = [np.empty((h, w, 4)), np.empty((h, w, 4)), np.empty((h, w, 2))]
    layer = [g[..., i] for g in groups for i in range(g.shape[2])]
    np.copyto(layer[0], valid)
    for i in range(3):
        np.subtract(points[..., i], origin[i], out=layer[1 + i], dtype=np.float64)
        layer[1 + i][~valid] = 0.0
    c0, c1, c2 = layer[1], layer[2], layer[3]
    for j, (a, b) in enumerate(((c0, c0), (c0, c1), (c0, c2), (c1, c1), (c1, c2), (c2, c2))):
        np.multiply(a, b, out=layer[4 + j])
    out = []
    for g in groups:
        res = _filter(g, kernel)
        out.extend(res[..., i] for i in range(res.shape[2]))
    count = out[0]
    inv = 1.0 / np.maximum(count, 1.0)
    mx, my, mz = out[1] * inv, out[2] * inv, out[3] * inv
    cov = np.empty((6,) + valid.shape)
    for j, (a, b) in enumerate(((mx, mx), (mx, my), (mx, mz), (my, my), (my, mz), (mz, mz))):
        np.multiply(out[4 + j], inv, out=cov[j])
        cov[j] -= a * b
    mean = np.empty((h, w, 3))
    np.add(mx, origin[0], out=mean[..., 0])
    np.add(my, origin[1], out=mean[..., 1])
    np.add(mz, origin[2], out=mean[..., 2])
    return count, mean, cov


def local_planes(
    points: np.ndarray, valid: np.ndarray, kernel: np.ndarray | int, *,
    where: np.ndarray | None = None, min_count: float = 6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares plane of the valid points in a window around every pixel.

    Only the bounding box of ``where``, widened by the window's reach, is
    filtered (a cup-plane query on an object's interior skips the crop's
    margin); the sums are centred on the mean of all valid points, as in
    :func:`window_moments`, so the result does not depend on that box (but
    for rounding). With the compiled backend (:mod:`geosuction.kernels`) a
    square window is solved from a summed-area table and a disk (any odd 0/1
    kernel whose rows are single runs) from row prefix sums, at the
    ``where`` pixels only: the same planes to rounding.

    Parameters
    ----------
    points : (H, W, 3) float32, metres
    valid : (H, W) bool
        Pixels that enter the windows.
    kernel : int or (k, k) array
        Window: odd side of a square, or a 0/1 footprint.
    where : (H, W) bool, optional
        Pixels to solve for (default ``valid``).
    min_count : float
        Fewer valid pixels in a window give no plane.

    Returns
    -------
    normals : (H, W, 3) float32, unit, facing the camera (zeros where not ok)
    rms_m : (H, W) float32, RMS point-to-plane distance (inf where not ok)
    count : (H, W) float32, valid pixels in the window at the ``where``
        pixels (elsewhere 0, or with the reference backend the counts of the
        box filtered)
    ok : (H, W) bool
    """
    from .cloud import orient_to_camera

    h, w = valid.shape
    where = valid if where is None else where
    normals = np.zeros((h, w, 3), dtype=np.float32)
    rms = np.full((h, w), np.inf, dtype=np.float32)
    count_full = np.zeros((h, w), dtype=np.float32)
    ok = np.zeros((h, w), dtype=bool)
    bc, br, bw, bh = cv2.boundingRect(np.ascontiguousarray(where, dtype=bool).view(np.uint8))
    if bw == 0 or not valid.any():
        return normals, rms, count_full, ok
    ry, rx = _kernel_reach(kernel)
    r0, r1 = max(br - ry, 0), min(br + bh + ry, h)
    c0, c1 = max(bc - rx, 0), min(bc + bw + rx, w)
    box = (slice(r0, r1), slice(c0, c1))
    square = isinstance(kernel, (int, np.integer))
    spans = _square_spans(int(kernel)) if square else _row_spans(kernel)
    fast = kernels.compiled() if spans is not None else None
    if fast is not None:
        # The compiled path: moments only at the pixels solved (row prefix
        # sums, two reads per window row) and the plane solved in the same
        # pass; the same planes to rounding. The sums are centred on the mean
        # of the box's valid points (the rounding of the sums is all it sets).
        pts_b, valid_b = np.ascontiguousarray(points[box]), np.ascontiguousarray(valid[box])
        if square:  # a summed-area table: O(1) in the side
            nrm, rms_b, ok_b, degenerate, cnt = fast.box_planes_at(
                pts_b, valid_b, np.ascontiguousarray(where[box]), int(kernel) // 2,
                float(min_count))
        else:
            nrm, rms_b, ok_b, degenerate, cnt = fast.disk_planes_at(
                pts_b, valid_b, np.ascontiguousarray(where[box]), spans[0], spans[1],
                float(min_count))
        if degenerate.any():  # no unique direction: LAPACK, as smallest_eigenvectors does
            dr, dc = np.nonzero(degenerate)
            origin = pts_b[valid_b].astype(np.float64).mean(axis=0)
            n_d, sums = fast.window_sums_at(pts_b, valid_b, origin, spans[0], spans[1],
                                            dr.astype(np.int64), dc.astype(np.int64))
            m = sums[:, :3] / n_d[:, None]
            cov = [sums[:, 3 + j] / n_d - m[:, a] * m[:, b] for j, (a, b) in enumerate(_PAIRS)]
            n, lam = smallest_eigenvectors(*cov, return_eigenvalue=True)
            n = orient_to_camera(n, m + origin)
            fin = np.all(np.isfinite(n), axis=1)
            nrm[dr[fin], dc[fin]] = n[fin]
            rms_b[dr[fin], dc[fin]] = np.sqrt(lam[fin])
            ok_b[dr[fin], dc[fin]] = True
        normals[box] = nrm
        rms[box] = rms_b
        ok[box] = ok_b
        count_full[box] = cnt
        return normals, rms, count_full, ok
    origin = points[valid].astype(np.float64).mean(axis=0)
    count, mean_box, cov_box = window_moments(points[box], valid[box], kernel, origin=origin)
    count_full[box] = count
    okb = where[box] & (count >= min_count)
    if okb.any():
        n, lam = smallest_eigenvectors(*(cv[okb] for cv in cov_box), return_eigenvalue=True)
        n = orient_to_camera(n, mean_box[okb])
        good = np.all(np.isfinite(n), axis=1)
        rr, cc = np.nonzero(okb)
        rr, cc = rr[good] + r0, cc[good] + c0
        normals[rr, cc] = n[good]
        rms[rr, cc] = np.sqrt(lam[good])
        ok[rr, cc] = True
    return normals, rms, count_full, ok


_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


@functools.lru_cache(maxsize=64)
def _row_spans_cached(shape: tuple[int, int], data: bytes) -> tuple[np.ndarray, np.ndarray] | None:
    k = np.frombuffer(data, dtype=np.float64).reshape(shape)
    if k.shape[0] != k.shape[1] or k.shape[0] % 2 == 0 or not np.all((k == 0) | (k == 1)):
        return None
    half = k.shape[1] // 2
    lo = np.full(k.shape[0], 1, dtype=np.int64)
    hi = np.zeros(k.shape[0], dtype=np.int64)
    for i, row in enumerate(k != 0):
        idx = np.flatnonzero(row)
        if idx.size == 0:
            continue
        if idx[-1] - idx[0] + 1 != idx.size:
            return None
        lo[i], hi[i] = idx[0] - half, idx[-1] - half
    return lo, hi


@functools.lru_cache(maxsize=64)
def _square_spans(size: int) -> tuple[np.ndarray, np.ndarray]:
    """The row spans of an odd square window of side ``size``."""
    half = size // 2
    return (np.full(2 * half + 1, -half, dtype=np.int64),
            np.full(2 * half + 1, half, dtype=np.int64))


def disk_spans(kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) column offsets of each row of a row-convex 0/1 kernel (a disk); ValueError otherwise."""
    spans = _row_spans(kernel)
    if spans is None:
        raise ValueError("kernel must be an odd square 0/1 array whose rows are single runs")
    return spans


def _row_spans(kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Per kernel row, the first and last column offset of its ones; None if a row is not one run.

    An odd square 0/1 kernel (a disk from
    :func:`geosuction.footprint.disk_kernel`) whose rows are each one
    contiguous run of ones (or empty) is what the compiled path sums; an
    empty row has ``lo > hi``.
    """
    k = np.asarray(kernel, dtype=np.float64)
    if k.ndim != 2:
        return None
    return _row_spans_cached(k.shape, k.tobytes())
