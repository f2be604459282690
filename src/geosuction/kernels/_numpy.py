"""The numpy/OpenCV references of the compiled kernels: the same names, signatures and results.

Each function here answers the call of the numba function of the same name
in :mod:`geosuction.kernels._numba` (the code that ran before that kernel
existed): the same float32 steps, the sums in another order where the kernel
uses prefix sums (the results agree to rounding; ``tests/test_kernels.py``
holds each kernel to its reference). They run when numba is not installed,
fails to load, ``GEOSUCTION_KERNELS=numpy`` is set, or a call is too small to
repay loading the compiled kernels (:func:`geosuction.kernels.choose`).

Also here, because both backends use them: :func:`smallest_eigenvectors`
(the closed-form 3x3 solve the plane kernels repeat) and
:func:`window_moments` (box-filtered coordinate moments), re-exported by
:mod:`geosuction.moments`.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

__all__ = [
    "box_planes_at",
    "cone_approaches",
    "disk_average",
    "disk_coverage",
    "disk_planes_at",
    "gather_relative",
    "kernel_from_spans",
    "plane_counts",
    "plane_refine",
    "ransac_planes",
    "smallest_eigenvectors",
    "sobel_normals",
    "spread_at",
    "tilt_scores",
    "window_moments",
    "window_planes",
    "window_sums_at",
]

_TINY = np.float32(1e-12)

#: A window whose points spread less than this (the trace of their covariance,
#: m^2: a micrometre RMS) has no plane: copies of one point, whose covariance
#: is rounding noise and whose "normal" would be arbitrary.
MIN_SPREAD_M2 = 1e-12


def smallest_eigenvectors(
    cxx: np.ndarray, cxy: np.ndarray, cxz: np.ndarray,
    cyy: np.ndarray, cyz: np.ndarray, czz: np.ndarray,
    *, return_eigenvalue: bool = False,
) -> Any:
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
    out: np.ndarray
    if isinstance(kernel, (int, np.integer)):
        size = int(kernel)
        out = cv2.boxFilter(image, cv2.CV_64F, (size, size), normalize=False,
                            borderType=cv2.BORDER_CONSTANT)
    else:
        out = cv2.filter2D(image, cv2.CV_64F, kernel, borderType=cv2.BORDER_CONSTANT)
    return out


def _moment_sums(points: np.ndarray, valid: np.ndarray, kernel: np.ndarray | int,
                 origin: np.ndarray) -> list[np.ndarray]:
    """The window sums of the ten moment layers of the valid points, centred on ``origin``.

    Returns ten ``(h, w)`` float64 images: the count and the sums of x, y, z,
    xx, xy, xz, yy, yz, zz (metres, m^2) over each pixel's window. Each layer
    is filtered on its own (contiguous planes: OpenCV filters the channels of
    an image independently, so the sums are those of a channel-last stack,
    bit for bit).
    """
    invalid = ~valid
    c = np.moveaxis(points, -1, 0).astype(np.float64)  # (3, h, w); float32 -> float64 exact
    for i in range(3):
        c[i] -= origin[i]
        np.copyto(c[i], 0.0, where=invalid)
    c0, c1, c2 = c
    layers = [valid.astype(np.float64), c0, c1, c2, c0 * c0, c0 * c1, c0 * c2, c1 * c1,
              c1 * c2, c2 * c2]
    return [_filter(layer, kernel) for layer in layers]


def _moments_from_sums(count: np.ndarray, sums: list[np.ndarray], origin: np.ndarray
                       ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Mean ``(..., 3)`` and the six covariance entries from a window's count and nine sums.

    Element by element (any shape): the same steps wherever they are taken.
    """
    inv = 1.0 / np.maximum(count, 1.0)
    mx, my, mz = sums[0] * inv, sums[1] * inv, sums[2] * inv
    cov = []
    for j, (a, b) in enumerate(((mx, mx), (mx, my), (mx, mz), (my, my), (my, mz), (mz, mz))):
        cj = np.multiply(sums[3 + j], inv)
        cj -= a * b
        cov.append(cj)
    mean = np.empty(count.shape + (3,))
    np.add(mx, origin[0], out=mean[..., 0])
    np.add(my, origin[1], out=mean[..., 1])
    np.add(mz, origin[2], out=mean[..., 2])
    return mean, cov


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
    if not valid.any():
        z = np.zeros(valid.shape)
        return z, np.zeros(valid.shape + (3,)), np.zeros((6,) + valid.shape)
    if origin is None:
        origin = points[valid].astype(np.float64).mean(axis=0)
    out = _moment_sums(points, valid, kernel, origin)
    count = out[0]
    mean, cov_list = _moments_from_sums(count, out[1:], origin)
    return count, mean, np.stack(cov_list)


def _orient(normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``normals`` flipped so that ``n . p <= 0`` (the steps of ``cloud.orient_to_camera``)."""
    facing = normals[..., 0] * points[..., 0]
    facing += normals[..., 1] * points[..., 1]
    facing += normals[..., 2] * points[..., 2]
    sign = np.where(facing > 0, -1.0, 1.0).astype(normals.dtype)
    flipped = np.empty(normals.shape, dtype=np.result_type(normals, sign))
    for i in range(normals.shape[-1]):  # one channel at a time: no three-element inner loop
        np.multiply(normals[..., i], sign, out=flipped[..., i])
    return flipped


def kernel_from_spans(col_lo: np.ndarray, col_hi: np.ndarray) -> np.ndarray:
    """The (k, k) float32 0/1 window whose row ``d`` holds columns ``col_lo[d] .. col_hi[d]``."""
    k = col_lo.shape[0]
    offset = np.arange(k) - k // 2  # column offsets of the window
    inside = (offset >= col_lo[:, None]) & (offset <= col_hi[:, None])
    kernel: np.ndarray = inside.astype(np.float32)
    return kernel


def window_planes(points: np.ndarray, valid: np.ndarray, where: np.ndarray,
                  kernel: np.ndarray | int, min_count: float, origin: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The planes of :func:`disk_planes_at` for any window (an odd side, or any 0/1 footprint).

    The moment sums of every pixel's window (:func:`window_moments`'s
    filters), their mean and covariance taken and solved only at the
    ``where`` pixels whose window holds ``min_count`` valid pixels spread
    more than ``MIN_SPREAD_M2`` (the trace of their covariance). The same
    outputs as :func:`disk_planes_at`; ``degenerate`` is all False (the few
    windows without a simple smallest eigenvalue are solved with LAPACK here)
    and ``count`` holds every pixel's count.
    """
    h, w = valid.shape
    normals = np.zeros((h, w, 3), dtype=np.float32)
    rms = np.full((h, w), np.inf, dtype=np.float32)
    ok = np.zeros((h, w), dtype=bool)
    if not valid.any():
        return normals, rms, ok, np.zeros((h, w), dtype=bool), np.zeros((h, w), dtype=np.float32)
    sums = _moment_sums(points, valid, kernel, origin)
    count = sums[0]
    # The mean and covariance only where they are read (element by element:
    # the values :func:`window_moments` gives there).
    at = np.flatnonzero(where & (count >= min_count))
    if at.size:
        cols = [np.take(layer, at) for layer in sums]
        mean, cov = _moments_from_sums(cols[0], cols[1:], origin)
        # A window of copies of one point has no plane (its covariance is rounding noise).
        spread = cov[0] + cov[3] + cov[5] > MIN_SPREAD_M2
        at = at[spread]
        if at.size:
            n, lam = smallest_eigenvectors(*(cv[spread] for cv in cov), return_eigenvalue=True)
            n = _orient(n, _take_rows(mean, np.flatnonzero(spread)))
            good = np.flatnonzero(np.isfinite(n[:, 0]) & np.isfinite(n[:, 1])
                                  & np.isfinite(n[:, 2]))
            at = at[good]
            _put_rows(normals, at, _take_rows(n, good))
            np.put(rms, at, np.sqrt(lam[good]))
            np.put(ok, at, True)
    return normals, rms, ok, np.zeros((h, w), dtype=bool), count.astype(np.float32)


def box_planes_at(points: np.ndarray, valid: np.ndarray, where: np.ndarray, half: int,
                  min_count: float, origin: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`window_planes` for a ``2 half + 1`` square window (OpenCV's box filter)."""
    return window_planes(points, valid, where, 2 * int(half) + 1, min_count, origin)


def disk_planes_at(points: np.ndarray, valid: np.ndarray, where: np.ndarray,
                   col_lo: np.ndarray, col_hi: np.ndarray, min_count: float, origin: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares plane of the valid points in a row-convex window at the ``where`` pixels.

    Parameters
    ----------
    points, valid, where, min_count, origin
        As in :func:`geosuction.kernels.window_planes`.
    col_lo, col_hi : (k,) int64
        Window row ``d`` (offset ``d - k // 2``) spans columns ``c + col_lo[d]
        .. c + col_hi[d]`` (``lo > hi``: an empty row).

    Returns
    -------
    normals, rms, ok
        As in :func:`geosuction.kernels.window_planes`.
    degenerate : (h, w) bool, windows left to the caller's LAPACK solve
    count : (h, w) float32, valid pixels in the window
    """
    return window_planes(points, valid, where, kernel_from_spans(col_lo, col_hi), min_count,
                         origin)


def window_sums_at(points: np.ndarray, valid: np.ndarray, origin: np.ndarray,
                   col_lo: np.ndarray, col_hi: np.ndarray, rows: np.ndarray, cols: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Count ``(N,)`` and moment sums ``(N, 9)`` (x, y, z, xx, xy, xz, yy, yz, zz) at given pixels.

    The valid points of the row-convex window (see :func:`disk_planes_at`)
    around each ``(rows[i], cols[i])``, minus ``origin``, summed in float64.
    """
    h, w = valid.shape
    reach = col_lo.shape[0] // 2
    p = points.astype(np.float64) - np.asarray(origin, dtype=np.float64)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    layers = np.stack([np.ones((h, w)), x, y, z, x * x, x * y, x * z, y * y, y * z, z * z], -1)
    layers[~valid] = 0.0
    prefix = np.zeros((h, w + 1, 10))
    np.cumsum(layers, axis=1, out=prefix[:, 1:])
    acc = np.zeros((rows.shape[0], 10))
    for d in range(col_lo.shape[0]):
        rr = rows + d - reach
        lo = np.maximum(cols + col_lo[d], 0)
        hi = np.minimum(cols + col_hi[d], w - 1)
        use = (rr >= 0) & (rr < h) & (hi >= lo)
        acc[use] += prefix[rr[use], hi[use] + 1] - prefix[rr[use], lo[use]]
    return acc[:, 0].copy(), np.ascontiguousarray(acc[:, 1:])


def gather_relative(channels: list[np.ndarray], centre: np.ndarray, offsets: np.ndarray
                    ) -> tuple[list[np.ndarray], np.ndarray]:
    """Neighbour coordinates relative to each centre, and their squared distances.

    ``channels`` from :func:`geosuction.cloud.padded_channels`; ``centre`` (n,)
    flat indices; ``offsets`` (M,) flat offsets. Returns ``[dx, dy, dz]``, each
    (n, M) float32, and ``d2`` (n, M) float32. (Re-exported as
    ``geosuction.cloud.gather_relative``.)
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


def ransac_planes(px: np.ndarray, py: np.ndarray, pz: np.ndarray, centre: np.ndarray,
                  off: np.ndarray, r2: np.float32, tol: np.float32, n_hyp: int, n_eval: int,
                  uniform: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local RANSAC planes for a batch of pixels (the reference of the compiled batch).

    Parameters
    ----------
    px, py, pz : (P,) float32, metres
        The padded flat channels (``cloud.padded_channels``).
    centre : (n,) int64
        The pixels' flat indices into them.
    off : (M,) int64
        The window's flat offsets.
    r2, tol : float32
        Squared sphere radius (m^2) and inlier tolerance (m).
    n_hyp, n_eval : int
        Hypotheses per pixel; evaluation points (0: count over the whole sphere).
    uniform : (n, 3 n_hyp + n_eval) float32 in [0, 1)
        The random numbers that pick the samples from each in-sphere list.

    Returns
    -------
    normals : (n, 3) float32, facing the camera; rms : (n,) float32 metres; good : (n,) bool
    """
    H, E = int(n_hyp), int(n_eval)
    planes = [px, py, pz]
    n = centre.shape[0]
    rel, d2 = gather_relative(planes, centre, off)  # each (n, M)
    inside = d2 <= r2  # (n, M); the centre itself is always inside
    count = np.count_nonzero(inside, axis=1)
    sx, sy, sz = _sphere_samples(rel, inside, count, uniform)
    hyp, degenerate = _triplet_planes(sx, sy, sz, H)
    if E:
        inl = _eval_inliers(hyp, sx, sy, sz, H, E, tol)
    else:
        inl = _sphere_inliers(hyp, rel, inside, tol)
    inl[degenerate] = -1
    best = np.argmax(inl, axis=1)  # first maximum
    rows_n = np.arange(n)  # one row per pixel of the batch
    hx, hy, hz, hd = hyp[:, 0], hyp[:, 1], hyp[:, 2], hyp[:, 3]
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
    centre_pts = np.stack([np.take(p, centre) for p in planes], axis=1)
    bn = _orient(bn, centre_pts)
    normals = np.where(good[:, None], bn, np.float32(0.0)).astype(np.float32)
    rms = np.where(good, r, np.float32(np.inf)).astype(np.float32)
    return normals, rms, good


def _sphere_samples(rel: list[np.ndarray], inside: np.ndarray, count: np.ndarray,
                    uniform: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform samples (with replacement) from each pixel's in-sphere list.

    ``rel`` are the (n, M) float32 relative coordinates, ``inside`` (n, M) bool
    the in-sphere neighbours, ``count`` (n,) their number per pixel and
    ``uniform`` (n, S) float32 in [0, 1). Returns the x, y, z (n, S) float32 of
    the picked neighbours, in offset order of the compacted list.
    """
    flat = np.flatnonzero(inside)
    first = np.cumsum(count) - count
    pick = uniform * count[:, None].astype(np.float32)
    pick = pick.astype(np.intp)
    np.minimum(pick, (count - 1)[:, None], out=pick)
    pick += first[:, None]
    pos = np.take(flat, pick)  # (n, n_samp) into the (n, M) grid
    sx, sy, sz = (np.take(v, pos) for v in rel)  # (n, n_samp)
    return sx, sy, sz


def _triplet_planes(sx: np.ndarray, sy: np.ndarray, sz: np.ndarray, H: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The planes through the ``H`` sample triplets of each pixel.

    Sample ``h``, ``H + h`` and ``2 H + h`` of ``sx, sy, sz`` (n, S) float32 form
    triplet ``h``. Returns ``hyp (n, 4, H)`` float32 (rows: unit normal x, y, z
    and offset, metres) and ``degenerate (n, H)`` bool, the near-collinear
    triplets (sine of the angle at the first point at most 0.1).
    """
    n = sx.shape[0]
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
    return hyp, degenerate


def _eval_inliers(hyp: np.ndarray, sx: np.ndarray, sy: np.ndarray, sz: np.ndarray,
                  H: int, E: int, tol: np.float32) -> np.ndarray:
    """(n, H) int16 or int32 inlier counts of each hypothesis among the ``E`` eval samples.

    The eval samples are the last ``E`` of ``sx, sy, sz`` (after the ``3 H``
    triplet samples); ``hyp`` as :func:`_triplet_planes` returns it.
    """
    n = sx.shape[0]
    ev = np.empty((n, E, 4), dtype=np.float32)  # homogeneous eval points
    ev[:, :, 0] = sx[:, 3 * H :]
    ev[:, :, 1] = sy[:, 3 * H :]
    ev[:, :, 2] = sz[:, 3 * H :]
    ev[:, :, 3] = 1.0
    dist = np.matmul(ev, hyp)  # (n, E, H) signed distances
    np.abs(dist, out=dist)
    inside_e = np.less(dist, tol)
    inl: np.ndarray
    if E < 256:  # count along E with a uint8 accumulator (no overflow)
        inl = np.einsum("neh->nh", inside_e.view(np.uint8)).astype(np.int16)
    else:
        inl = np.asarray(inside_e.sum(axis=1, dtype=np.int32))  # (typed: sum is Any)
    return inl


def _sphere_inliers(hyp: np.ndarray, rel: list[np.ndarray], inside: np.ndarray,
                    tol: np.float32) -> np.ndarray:
    """(n, H) int32 inlier counts of each hypothesis over the whole sphere (``inside``)."""
    n, _, H = hyp.shape
    hx, hy, hz, hd = hyp[:, 0], hyp[:, 1], hyp[:, 2], hyp[:, 3]
    inl = np.zeros((n, H), dtype=np.int32)
    for j in range(H):
        dj = rel[0] * hx[:, j, None]
        dj += rel[1] * hy[:, j, None]
        dj += rel[2] * hz[:, j, None]
        dj += hd[:, j, None]
        np.abs(dj, out=dj)
        inl[:, j] = np.count_nonzero((dj < tol) & inside, axis=1)
    return inl


def _rows(a: np.ndarray) -> np.ndarray:
    """A C-contiguous ``(..., 3)`` array as a flat array of whole rows (one opaque item per row).

    Gathers and scatters of rows by flat index (:func:`numpy.take`,
    :func:`numpy.put`) then copy one item per row instead of walking a
    three-element axis: several times faster than boolean-mask indexing on
    crops, and the same bytes.
    """
    if not a.flags.c_contiguous:  # (a reshape would copy, and a scatter would be lost)
        raise ValueError("_rows needs a C-contiguous array")
    flat = a.reshape(-1, a.shape[-1])
    return flat.view(np.dtype((np.void, flat.itemsize * flat.shape[1]))).reshape(-1)


def _take_rows(a: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Rows ``at`` (flat pixel indices) of a C-contiguous ``(..., c)`` array, as ``(n, c)``."""
    out: np.ndarray = np.take(_rows(a), at).view(a.dtype).reshape(-1, a.shape[-1])
    return out


def _put_rows(a: np.ndarray, at: np.ndarray, values: np.ndarray) -> None:
    """``a``'s rows ``at`` (flat pixel indices) set to ``values (n, c)`` (same dtype), in place."""
    np.put(_rows(a), at, _rows(np.ascontiguousarray(values, dtype=a.dtype)))


def _div_rows(a: np.ndarray, d: np.ndarray) -> None:
    """``a (n, c) /= d (n,)`` in place, a channel at a time (``a / d[:, None]``'s values)."""
    for i in range(a.shape[1]):
        a[:, i] /= d


def _fill_rows(shape: tuple[int, ...], row: np.ndarray) -> np.ndarray:
    """A new float32 array of ``shape (..., c)`` whose every row is ``row (c,)``."""
    out = np.empty(shape, dtype=np.float32)
    for i in range(shape[-1]):  # one channel at a time: no three-element inner loop
        out[..., i] = row[i]
    return out


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a . b`` of ``(n, 3)`` arrays (``b`` may be ``(3,)``): ``(a0 b0 + a1 b1) + a2 b2``."""
    bt = b[None, :] if b.ndim == 1 else b
    out: np.ndarray = a[:, 0] * bt[:, 0]
    out += a[:, 1] * bt[:, 1]
    out += a[:, 2] * bt[:, 2]
    return out


def cone_approaches(normals: np.ndarray, support: np.ndarray, cos_cone: float, sin_cone: float,
                    free: bool) -> np.ndarray:
    """Per-normal approaches: minus the normal (``free``, or inside the cone), else the cone's edge.

    Parameters
    ----------
    normals : (N, 3) float32, unit, facing the camera (zero: no normal)
    support : (3,) float32, unit, the support approach
    cos_cone, sin_cone : float
        The cone's half-angle.
    free : bool
        The ``"normal"`` policy (no cone).

    Returns
    -------
    (N, 3) float32 unit approaches (the support approach for a zero normal,
    or one exactly opposite it).
    """
    a_s = np.asarray(support, dtype=np.float32)
    n = np.ascontiguousarray(normals, dtype=np.float32)
    out = _fill_rows(n.shape, a_s)
    d = -n
    has = _dot3(d, d) > 0.5
    if free:
        at = np.flatnonzero(has)
        _put_rows(out, at, _take_rows(d, at))
        return out
    cos_phi = _dot3(d, a_s)
    inside = has & (cos_phi >= np.float32(cos_cone))
    at = np.flatnonzero(inside)
    _put_rows(out, at, _take_rows(d, at))
    lean = np.flatnonzero(has & ~inside)
    if lean.size:
        dl, cl = _take_rows(d, lean), cos_phi[lean]
        perp = dl - cl[:, None] * a_s[None, :]
        norm = np.linalg.norm(perp, axis=1)
        ok = norm > 1e-6
        perp[ok] /= norm[ok, None]
        a = np.float64(cos_cone) * a_s[None, :] + np.float64(sin_cone) * perp
        a[~ok] = a_s  # a normal exactly opposite the support approach
        _put_rows(out, lean, a.astype(np.float32))
    return out


def tilt_scores(ok: np.ndarray, eligible: np.ndarray, solved: np.ndarray,
                method_normals: np.ndarray, cup_normals: np.ndarray, flat: np.ndarray,
                support: np.ndarray, policy: int, cos_cone: float, sin_cone: float,
                tilt_lo: np.float32, tilt_span: np.float32
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The approach field, the tilt and the point score ``s = f g`` (the reference of the kernel).

    ``policy`` 0 (support), 1 (normal) or 2 (cone): at the ``solved`` pixels
    the approach follows the cup normal (:func:`cone_approaches`), elsewhere
    it is ``support``. The tilt normal is the cup's on ``eligible`` pixels and
    the method's elsewhere; ``theta = arccos(|n . a|)``, ``g = 1 - clip((theta
    - tilt_lo) / tilt_span, 0, 1)``, ``s = f g`` on ``ok`` pixels (0
    elsewhere). Returns ``approach (h, w, 3)``, ``theta (h, w)`` radians and
    ``score (h, w)``, float32. Arrays C-contiguous, as
    :func:`geosuction.kernels.tilt_scores` passes them.
    """
    a_field = _fill_rows(method_normals.shape, support)
    at = np.flatnonzero(ok)
    if policy != 0:
        # Elsewhere the cup normal is zero, whose approach is the support approach.
        at_solved = at if np.array_equal(solved, ok) else np.flatnonzero(solved)
        a_solved = cone_approaches(_take_rows(cup_normals, at_solved), support, cos_cone,
                                   sin_cone, policy == 1)
        _put_rows(a_field, at_solved, a_solved)
        a_ok = a_solved if at_solved is at else _take_rows(a_field, at)
    else:
        a_ok = _take_rows(a_field, at)
    from_cup = np.take(eligible, at)
    if from_cup.all():
        tilt_normals = _take_rows(cup_normals, at)
    else:
        tilt_normals = _take_rows(method_normals, at)
        cup_at = np.flatnonzero(from_cup)
        _put_rows(tilt_normals, cup_at, _take_rows(cup_normals, at[cup_at]))
    cos = _dot3(tilt_normals, a_ok)
    np.abs(cos, out=cos)
    th = np.arccos(np.clip(cos, 0.0, 1.0)).astype(np.float32)
    theta = np.zeros(ok.shape, dtype=np.float32)
    np.put(theta, at, th)
    t = th - np.float32(tilt_lo)
    g = (1.0 - np.clip(t / np.float32(tilt_span), 0.0, 1.0)).astype(np.float32)
    s = np.zeros(ok.shape, dtype=np.float32)
    np.put(s, at, (np.take(flat, at) * g).astype(np.float32))
    return a_field, theta, s


def disk_average(score: np.ndarray, valid: np.ndarray, support: np.ndarray, where: np.ndarray,
                 col_lo: np.ndarray, col_hi: np.ndarray, size: np.float32
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Masked mean of ``score`` over a row-convex window, and the window's ``support`` coverage.

    ``sum(score * valid) / sum(valid)`` over the window (0 where no valid
    pixel) clipped to [0, 1], and ``sum(support) / size`` clipped to [0, 1]
    (OpenCV's ``filter2D`` of every pixel; ``where`` is what the caller reads).
    ``score (h, w) float32``, masks ``(h, w) bool``, window as in
    :func:`disk_planes_at`, ``size`` its pixel count.
    """
    k = kernel_from_spans(col_lo, col_hi)
    m = valid.astype(np.float32)
    # Each channel is filtered on its own: when the coverage counts the valid
    # pixels (the usual call) their filtered plane serves both.
    same = support is valid or np.array_equal(support, valid)
    layers = [np.multiply(score, m, dtype=np.float32), m]
    if not same:
        layers.append(support.astype(np.float32))
    out = cv2.filter2D(cv2.merge(layers), cv2.CV_32F, k, borderType=cv2.BORDER_CONSTANT)
    num, den = out[..., 0], out[..., 1]
    cov = den if same else out[..., 2]
    avg = np.zeros(num.shape, dtype=np.float32)
    np.divide(num, den, out=avg, where=den > 1e-6)
    np.clip(avg, 0.0, 1.0, out=avg)
    coverage = cov * np.float32(1.0 / size)
    np.clip(coverage, 0.0, 1.0, out=coverage)
    return avg, coverage


def disk_coverage(valid: np.ndarray, where: np.ndarray, col_lo: np.ndarray,
                  col_hi: np.ndarray, size: np.float32) -> np.ndarray:
    """The fraction ``(h, w) float32`` of a row-convex window's pixels in ``valid`` (not clipped)."""
    k = kernel_from_spans(col_lo, col_hi)
    have: np.ndarray = cv2.filter2D(valid.astype(np.float32), cv2.CV_32F, k,
                                    borderType=cv2.BORDER_CONSTANT) / np.float32(size)
    return have


def sobel_normals(points: np.ndarray, valid: np.ndarray, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Normals from central differences ``S(u + b) - S(u - b)`` of the masked box mean ``S``.

    ``points (h, w, 3) float32`` metres, ``valid (h, w) bool``, ``b >= 1``
    pixels; ``S`` counts only where at least half of its ``2 b + 1`` square is
    valid. Returns ``normals (h, w, 3) float32`` (unit, facing the camera,
    zeros where not ok) and ``ok (h, w) bool``. The means, tangents and
    normals are computed at the pixels whose four neighbours at ``b`` have a
    mean (element by element: the values a whole-image pass gives there).
    """
    size = 2 * b + 1
    h, w = valid.shape
    m = valid.astype(np.float32)
    pts = np.array(points, dtype=np.float32, order="C")
    _put_rows(pts, np.flatnonzero(~valid), np.zeros((1, 3), dtype=np.float32))

    def box(img: np.ndarray) -> np.ndarray:
        out: np.ndarray = cv2.boxFilter(img, cv2.CV_32F, (size, size), normalize=False,
                                        borderType=cv2.BORDER_CONSTANT)
        return out

    count = box(m)
    sums = box(pts)
    good = count >= 0.5 * size * size
    # ok: valid, and a mean at all four neighbours b pixels away (inside the image).
    ok = np.zeros((h, w), dtype=bool)
    if h > 2 * b and w > 2 * b:
        inner = (slice(b, h - b), slice(b, w - b))
        ok[inner] = (valid[inner] & good[b:h - b, 2 * b:] & good[b:h - b, : w - 2 * b]
                     & good[2 * b:, b:w - b] & good[: h - 2 * b, b:w - b])
    at = np.flatnonzero(ok)
    flat_count = count.reshape(-1)

    def mean_at(idx: np.ndarray) -> np.ndarray:
        res = _take_rows(sums, idx)
        _div_rows(res, np.maximum(np.take(flat_count, idx), 1.0))
        return res

    tu = mean_at(at + b) - mean_at(at - b)
    tv = mean_at(at + b * w) - mean_at(at - b * w)
    # The cross product tu x tv, component by component (numpy.cross's steps).
    n = np.empty((at.size, 3), dtype=np.float32)
    for i, (j, k) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(tu[:, j], tv[:, k], out=n[:, i])
        n[:, i] -= tu[:, k] * tv[:, j]
    norm = np.sqrt(_dot3(n, n))
    good_n = norm > _TINY
    if not good_n.all():
        keep = np.flatnonzero(good_n)
        at, n, norm = at[keep], _take_rows(n, keep), norm[keep]
    _div_rows(n, norm)
    ok.reshape(-1)[:] = False
    np.put(ok, at, True)
    normals = np.zeros((h, w, 3), dtype=np.float32)
    _put_rows(normals, at, _orient(n, _take_rows(np.ascontiguousarray(points), at)))
    return normals, ok


def _box32(image: np.ndarray, size: int) -> np.ndarray:
    out: np.ndarray = cv2.boxFilter(image, cv2.CV_32F, (size, size), normalize=False,
                                    borderType=cv2.BORDER_CONSTANT)
    return out


def spread_at(normals: np.ndarray, valid: np.ndarray, where: np.ndarray, size: int,
              min_count: float) -> np.ndarray:
    """Mean per-channel standard deviation of the normals over an odd ``size`` square.

    Masked: only ``valid`` pixels enter a window. ``inf`` where the pixel is
    not valid, not in ``where``, or its window has fewer than ``min_count``
    valid pixels. ``normals (h, w, 3) float32``; returns ``(h, w) float32``.
    The moments are filtered everywhere and finished where they are read.
    """
    m = valid.astype(np.float32)
    m3 = cv2.merge([m, m, m])
    nm = np.multiply(normals, m3, dtype=np.float32)
    count = _box32(m, size)
    s1_img = _box32(nm, size)
    s2_img = _box32(np.multiply(nm, nm, out=nm), size)
    sigma = np.full(valid.shape, np.inf, dtype=np.float32)
    at = np.flatnonzero(valid & (count >= min_count) & where)
    inv = np.float32(1.0) / np.maximum(np.take(count, at), np.float32(1.0))
    s1 = _take_rows(s1_img, at)
    s2 = _take_rows(s2_img, at)
    for i in range(3):  # one channel at a time: no three-element inner loop
        s1[:, i] *= inv
        s2[:, i] *= inv
    s2 -= s1 * s1
    np.maximum(s2, np.float32(0.0), out=s2)
    np.sqrt(s2, out=s2)
    sig = s2[:, 0] + s2[:, 1]
    sig += s2[:, 2]
    sig *= np.float32(1.0 / 3.0)
    np.put(sigma, at, sig)
    return sigma


def plane_counts(normals: np.ndarray, offsets: np.ndarray, points_t: np.ndarray,
                 tol: np.float32) -> np.ndarray:
    """Inliers ``(S,) int64`` of every plane hypothesis: ``|n . p + d| < tol`` over (3, P) points.

    ``normals (S, 3)``, ``offsets (S,)``, ``points_t (3, P)``, float32 metres.
    """
    # (hypotheses, points) float32 distances, counted along rows. einsum, not
    # BLAS: a K=3 product is memory-bound and BLAS threads only add latency.
    # Blocks of hypotheses whose distances stay in cache (same values).
    block = max(1, 32768 // max(points_t.shape[1], 1))
    buf = np.empty((min(block, normals.shape[0]), points_t.shape[1]), dtype=np.float32)
    near = np.empty(buf.shape, dtype=bool)
    tol32 = np.float32(tol)
    counts = np.empty(normals.shape[0], dtype=np.int64)
    for s0 in range(0, normals.shape[0], block):
        s1 = min(s0 + block, normals.shape[0])
        dist = np.einsum("hk,kn->hn", normals[s0:s1], points_t, out=buf[: s1 - s0])
        dist += offsets[s0:s1, None]
        np.abs(dist, out=dist)
        hit = np.less(dist, tol32, out=near[: s1 - s0])
        counts[s0:s1] = np.count_nonzero(hit, axis=1)
    return counts


def plane_refine(points: np.ndarray, normal: np.ndarray, offset: float, tol: float, iters: int
                 ) -> tuple[np.ndarray, float, float, float, bool]:
    """Least-squares refinement of a plane on its inliers (the support plane's last step).

    ``iters`` rounds of: inliers within ``tol`` metres of the plane, their
    covariance, its smallest eigenvector (LAPACK); coordinates centred on the
    points' mean. ``points (N, 3) float64`` metres. Returns ``(normal (3,),
    offset_m, inlier_fraction, rms_m, ok)`` in camera coordinates, the normal
    facing the camera; ``ok`` False when a round had fewer than 3 inliers.
    """
    p = points
    n, d = normal, float(offset)
    # Least squares from weighted moments of contiguous, centred coordinate
    # columns (no gathers, no BLAS calls).
    origin = p.mean(axis=0)
    cols = [np.ascontiguousarray(p[:, i] - origin[i]) for i in range(3)]
    d = d + n @ origin  # the plane in centred coordinates

    def distance(n: np.ndarray, d: float) -> np.ndarray:
        out: np.ndarray = cols[0] * n[0] + cols[1] * n[1] + cols[2] * n[2] + d
        return out

    for _ in range(int(iters)):
        w = (np.abs(distance(n, d)) < tol).astype(np.float64)
        cnt = w.sum()
        if cnt < 3:
            return np.zeros(3), 0.0, 0.0, 0.0, False
        wc = [w * c for c in cols]
        m = np.array([v.sum() for v in wc]) / cnt
        S = np.array([[np.einsum("i,i->", wc[i], cols[j]) for j in range(3)]
                      for i in range(3)]) / cnt
        n = np.linalg.eigh(S - np.outer(m, m))[1][:, 0]
        d = -float(n @ m)
    dist = distance(n, d)
    inl = np.abs(dist) < tol
    frac = float(inl.mean())
    d = d - n @ origin  # back to camera coordinates
    if not inl.any():
        return n, float(d), frac, 0.0, True
    if n @ p[inl].mean(axis=0) > 0:
        n, d = -n, -d
    return n, float(d), frac, float(np.sqrt(np.mean(dist[inl] ** 2))), True
