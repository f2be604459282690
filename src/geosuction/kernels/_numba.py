"""The numba kernels, each compiled (or loaded from numba's cache) on first use.

Only :func:`load` compiles: it turns one of the plain functions below into a
numba function for its one explicit signature (any memory layout), cached on
disk and releasing the GIL, so the worker threads of ``score_frame`` run them
in parallel. A process loads only the kernels its calls use (each costs a
cache load, see docs/performance.md); :mod:`geosuction.kernels` decides when
and says why. The helpers (``_row_prefix``, ``_solve_window``, ...) are
typed by their callers and compiled into them, so loading a kernel from the
cache compiles nothing else.

Each function here has a numpy/OpenCV reference of the same name and
signature in :mod:`geosuction.kernels._numpy`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numba import njit

from ._numpy import MIN_SPREAD_M2  # a constant, frozen into the kernels when they compile

__all__ = ["KERNELS", "load"]

_SIG = ("Tuple((float64[::1], float64[:, ::1]))"
        "(float32[:, :, ::1], boolean[:, ::1], float64[::1], int64[::1], int64[::1], int64[::1],"
        " int64[::1])")


@njit(nogil=True)
def _row_prefix(points, valid, ox, oy, oz):  # pragma: no cover - compiled
    """Per-row prefix sums (h, w + 1, 10) of count, x, y, z and their six products, centred."""
    h, w = valid.shape
    prefix = np.zeros((h, w + 1, 10))
    for r in range(h):
        # Ten scalar accumulators, written out (as in plane_refine): they stay in
        # registers; a shared helper returning a 10-tuple or an array would not be
        # guaranteed to, on the hottest loop of the planes kernels.
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = a9 = 0.0
        for c in range(w):
            if valid[r, c]:
                x = np.float64(points[r, c, 0]) - ox
                y = np.float64(points[r, c, 1]) - oy
                z = np.float64(points[r, c, 2]) - oz
                a0 += 1.0
                a1 += x
                a2 += y
                a3 += z
                a4 += x * x
                a5 += x * y
                a6 += x * z
                a7 += y * y
                a8 += y * z
                a9 += z * z
            p = prefix[r, c + 1]
            p[0] = a0
            p[1] = a1
            p[2] = a2
            p[3] = a3
            p[4] = a4
            p[5] = a5
            p[6] = a6
            p[7] = a7
            p[8] = a8
            p[9] = a9
    return prefix


# The clipping of a window row to the image (rr, lo, hi) is written out here
# on purpose: an inline="always" helper returning the span gave bit-identical
# results but made the per-pixel loops about 2.4 times slower. The disk
# kernels sum a whole image row at a time instead (_add_window_rows).
def window_sums_at(points, valid, origin, col_lo, col_hi, rows, cols):  # pragma: no cover - compiled
    """Count and raw moment sums of the valid points in a row-convex window at given pixels.

    The window around pixel (r, c) is, for row offset ``d - R`` (``R =
    len(col_lo) // 2``), the columns ``c + col_lo[d] .. c + col_hi[d]``
    (an empty row has ``col_lo > col_hi``); pixels outside the image count as
    invalid. Sums are of the coordinates minus ``origin`` in float64, from
    per-row prefix sums: two reads per window row, whatever its width.

    Returns ``count (N,)`` and ``sums (N, 9)``: x, y, z, xx, xy, xz, yy, yz, zz.
    """
    h, w = valid.shape
    prefix = _row_prefix(points, valid, origin[0], origin[1], origin[2])
    n = rows.shape[0]
    reach = col_lo.shape[0] // 2
    count = np.zeros(n)
    sums = np.zeros((n, 9))
    acc = np.zeros(10)
    for i in range(n):
        r, c = rows[i], cols[i]
        acc[:] = 0.0
        for d in range(col_lo.shape[0]):
            rr = r + d - reach
            if rr < 0 or rr >= h:
                continue
            lo = max(c + col_lo[d], 0)
            hi = min(c + col_hi[d], w - 1)
            if hi < lo:
                continue
            top = prefix[rr, hi + 1]
            bottom = prefix[rr, lo]
            for k in range(10):
                acc[k] += top[k] - bottom[k]
        count[i] = acc[0]
        for k in range(9):
            sums[i, k] = acc[k + 1]
    return count, sums


_TOO_FEW, _DEGENERATE, _NOT_FINITE, _SOLVED, _NO_SPREAD = 0, 1, 2, 3, 4


@njit(nogil=True, inline="always")
def _solve_window(s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, ox, oy, oz,
                  min_count):  # pragma: no cover - compiled
    """The plane of a window from its count and centred moment sums (see disk_planes_at).

    Returns ``(status, nx, ny, nz, rms)``: status ``_TOO_FEW`` (count below
    ``min_count``), ``_NO_SPREAD`` (points spread less than ``MIN_SPREAD_M2``),
    ``_DEGENERATE`` (no unique normal), ``_NOT_FINITE`` or ``_SOLVED``; the
    normal faces the camera, the rms is metres.
    """
    zero = np.float32(0.0)
    if s0 < min_count:
        return _TOO_FEW, zero, zero, zero, zero
    inv = 1.0 / max(s0, 1.0)
    mx, my, mz = s1 * inv, s2 * inv, s3 * inv
    a = s4 * inv - mx * mx
    b = s5 * inv - mx * my
    c = s6 * inv - mx * mz
    d = s7 * inv - my * my
    e = s8 * inv - my * mz
    f = s9 * inv - mz * mz
    if not a + d + f > MIN_SPREAD_M2:
        return _NO_SPREAD, zero, zero, zero, zero
    s = abs(a) + abs(d) + abs(f) + 2.0 * (abs(b) + abs(c) + abs(e))
    if not s > 0:
        s = 1.0
    a, b, c, d, e, f = a / s, b / s, c / s, d / s, e / s, f / s
    q = (a + d + f) / 3.0
    aq, dq, fq = a - q, d - q, f - q
    p1 = b * b + c * c + e * e
    p = np.sqrt((aq * aq + dq * dq + fq * fq + 2.0 * p1) / 6.0)
    ps = p if p > 0 else 1.0
    det = aq * (dq * fq - e * e) - b * (b * fq - e * c) + c * (b * e - dq * c)
    rc = min(max(det / (2.0 * ps ** 3), -1.0), 1.0)
    phi = np.arccos(rc) / 3.0
    lam = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    a0, d0, f0 = a - lam, d - lam, f - lam
    be, bb, cc, ee = b * e, b * b, c * c, e * e
    v10, v11, v12 = be - c * d0, c * b - a0 * e, a0 * d0 - bb
    v20, v21, v22 = b * f0 - c * e, cc - a0 * f0, a0 * e - b * c
    v30, v31, v32 = d0 * f0 - ee, e * c - b * f0, be - d0 * c
    n1 = v10 * v10 + v11 * v11 + v12 * v12
    n2 = v20 * v20 + v21 * v21 + v22 * v22
    n3 = v30 * v30 + v31 * v31 + v32 * v32
    if n1 >= n2 and n1 >= n3:
        x, y, z, nn = v10, v11, v12, n1
    elif n2 >= n3:
        x, y, z, nn = v20, v21, v22, n2
    else:
        x, y, z, nn = v30, v31, v32, n3
    norm = np.sqrt(nn)
    if not norm > 1e-30:
        return _DEGENERATE, zero, zero, zero, zero
    inv_n = 1.0 / norm
    x, y, z = x * inv_n, y * inv_n, z * inv_n
    if x * (mx + ox) + y * (my + oy) + z * (mz + oz) > 0:
        x, y, z = -x, -y, -z
    if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
        return _NOT_FINITE, zero, zero, zero, zero
    return (_SOLVED, np.float32(x), np.float32(y), np.float32(z),
            np.float32(np.sqrt(max(lam, 0.0) * s)))


@njit(nogil=True)
def _plane_outputs(h, w):  # pragma: no cover - compiled
    """Empty plane outputs on an (h, w) grid: normals, rms (inf), ok, degenerate, count."""
    return (np.zeros((h, w, 3), dtype=np.float32), np.full((h, w), np.inf, dtype=np.float32),
            np.zeros((h, w), dtype=np.bool_), np.zeros((h, w), dtype=np.bool_),
            np.zeros((h, w), dtype=np.float32))


@njit(inline="always", nogil=True)
def _store(status, x, y, z, r, r0, c0, normals, rms, ok, degenerate):  # pragma: no cover
    """Write one window's solve into the plane outputs (inlined into the loops)."""
    if status == _DEGENERATE:
        degenerate[r0, c0] = True
    elif status == _SOLVED:
        normals[r0, c0, 0], normals[r0, c0, 1], normals[r0, c0, 2] = x, y, z
        rms[r0, c0] = r
        ok[r0, c0] = True


_BOX_SIG = ("Tuple((float32[:, :, ::1], float32[:, ::1], boolean[:, ::1], boolean[:, ::1],"
            " float32[:, ::1]))"
            "(float32[:, :, ::1], boolean[:, ::1], boolean[:, ::1], int64, float64,"
            " float64[::1])")


def box_planes_at(points, valid, where, half, min_count, origin):  # pragma: no cover - compiled
    """:func:`disk_planes_at` for a ``2 half + 1`` square window, from a summed-area table.

    Four reads per moment whatever the window's size (cost independent of the
    neighbourhood); the table is float64 on coordinates centred on ``origin``.
    The same outputs as :func:`disk_planes_at`.
    """
    h, w = valid.shape
    ox, oy, oz = origin[0], origin[1], origin[2]
    table = np.zeros((h + 1, w + 1, 10))
    row = np.zeros(10)
    for r in range(h):
        row[:] = 0.0
        for c in range(w):
            if valid[r, c]:
                x = np.float64(points[r, c, 0]) - ox
                y = np.float64(points[r, c, 1]) - oy
                z = np.float64(points[r, c, 2]) - oz
                row[0] += 1.0
                row[1] += x
                row[2] += y
                row[3] += z
                row[4] += x * x
                row[5] += x * y
                row[6] += x * z
                row[7] += y * y
                row[8] += y * z
                row[9] += z * z
            for k in range(10):
                table[r + 1, c + 1, k] = table[r, c + 1, k] + row[k]
    normals, rms, ok, degenerate, count = _plane_outputs(h, w)
    for r0 in range(h):
        ra, rb = max(r0 - half, 0), min(r0 + half, h - 1) + 1
        for c0 in range(w):
            if not where[r0, c0]:
                continue
            ca, cb = max(c0 - half, 0), min(c0 + half, w - 1) + 1
            t11, t01, t10, t00 = table[rb, cb], table[ra, cb], table[rb, ca], table[ra, ca]
            s0 = (t11[0] - t01[0]) - (t10[0] - t00[0])
            count[r0, c0] = s0
            status, x, y, z, rr = _solve_window(
                s0, (t11[1] - t01[1]) - (t10[1] - t00[1]), (t11[2] - t01[2]) - (t10[2] - t00[2]),
                (t11[3] - t01[3]) - (t10[3] - t00[3]), (t11[4] - t01[4]) - (t10[4] - t00[4]),
                (t11[5] - t01[5]) - (t10[5] - t00[5]), (t11[6] - t01[6]) - (t10[6] - t00[6]),
                (t11[7] - t01[7]) - (t10[7] - t00[7]), (t11[8] - t01[8]) - (t10[8] - t00[8]),
                (t11[9] - t01[9]) - (t10[9] - t00[9]), ox, oy, oz, min_count)
            _store(status, x, y, z, rr, r0, c0, normals, rms, ok, degenerate)
    return normals, rms, ok, degenerate, count


@njit(nogil=True)
def _span(mask_row, w):  # pragma: no cover - compiled
    """The first and last True column of a (w,) bool row (first > last when none)."""
    first, last = w, -1
    for c in range(w):
        if mask_row[c]:
            first = c
            break
    for c in range(w - 1, first - 1, -1):
        if mask_row[c]:
            last = c
            break
    return first, last


@njit(nogil=True)
def _add_window_rows(prefix, acc, r0, first, last, col_lo, col_hi):  # pragma: no cover
    """Set ``acc[c] = `` the window sums at pixel ``(r0, c)`` for ``c`` in ``first .. last``.

    ``prefix (h, w + 1, K)`` float64 row prefix sums (:func:`_row_prefix`),
    ``acc (w, K)``; the window is that of :func:`window_sums_at`. Each sum
    starts at 0 and takes one term per window row ``d``, in ascending ``d``:
    for every pixel the additions of a per-pixel loop, in its order. The
    columns whose window rows lie inside the image are one contiguous loop
    over ``(c, K)`` (the K channels of a column are adjacent in both arrays,
    and so are the columns), up to four window rows per pass (fewer trips
    through ``acc``); the few columns at the image borders are clipped.
    """
    h, w1, nk = prefix.shape
    w = w1 - 1
    reach = col_lo.shape[0] // 2
    flat = prefix.reshape(h * w1 * nk)
    out = acc.reshape(w * nk)
    out[first * nk:(last + 1) * nk] = 0.0
    rows = np.empty(col_lo.shape[0], dtype=np.int64)  # the window rows with a term, ascending
    m = 0
    for d in range(col_lo.shape[0]):
        rr = r0 + d - reach
        if 0 <= rr < h and col_lo[d] <= col_hi[d]:  # in the image, not an empty window row
            rows[m] = d
            m += 1
    j = 0
    while j < m:
        g = 4 if m - j >= 4 else (2 if m - j >= 2 else 1)
        # The columns [a, b] need no clipping in any of the g rows.
        a, b = first, last
        for q in range(g):
            d = rows[j + q]
            a = max(a, -col_lo[d])
            b = min(b, w - 1 - col_hi[d])
        if a > b:  # no such column: all clipped
            a, b = last + 1, last
        for c in range(first, a):
            for q in range(g):
                d = rows[j + q]
                _add_clipped(prefix, acc, r0 + d - reach, c, col_lo[d], col_hi[d], w, nk)
        if a <= b:
            # Slices indexed from 0: numba drops the negative-index wraparound
            # and LLVM vectorizes (indexing flat[t + i] directly does not).
            n = (b + 1 - a) * nk
            into = out[a * nk:a * nk + n]
            d = rows[j]
            t = ((r0 + d - reach) * w1 + a + col_hi[d] + 1) * nk
            u = ((r0 + d - reach) * w1 + a + col_lo[d]) * nk
            t0, u0 = flat[t:t + n], flat[u:u + n]
            if g == 1:
                for i in range(n):
                    into[i] += t0[i] - u0[i]
            else:
                d = rows[j + 1]
                t = ((r0 + d - reach) * w1 + a + col_hi[d] + 1) * nk
                u = ((r0 + d - reach) * w1 + a + col_lo[d]) * nk
                t1, u1 = flat[t:t + n], flat[u:u + n]
                if g == 2:
                    for i in range(n):
                        into[i] = (into[i] + (t0[i] - u0[i])) + (t1[i] - u1[i])
                else:
                    d = rows[j + 2]
                    t = ((r0 + d - reach) * w1 + a + col_hi[d] + 1) * nk
                    u = ((r0 + d - reach) * w1 + a + col_lo[d]) * nk
                    t2, u2 = flat[t:t + n], flat[u:u + n]
                    d = rows[j + 3]
                    t = ((r0 + d - reach) * w1 + a + col_hi[d] + 1) * nk
                    u = ((r0 + d - reach) * w1 + a + col_lo[d]) * nk
                    t3, u3 = flat[t:t + n], flat[u:u + n]
                    for i in range(n):
                        into[i] = ((((into[i] + (t0[i] - u0[i])) + (t1[i] - u1[i]))
                                    + (t2[i] - u2[i])) + (t3[i] - u3[i]))
        for c in range(b + 1, last + 1):
            for q in range(g):
                d = rows[j + q]
                _add_clipped(prefix, acc, r0 + d - reach, c, col_lo[d], col_hi[d], w, nk)
        j += g


@njit(nogil=True, inline="always")
def _add_clipped(prefix, acc, rr, c, lo_off, hi_off, w, nk):  # pragma: no cover - compiled
    """One window row's term at column ``c``, the row clipped to the image (see above)."""
    lo = max(c + lo_off, 0)
    hi = min(c + hi_off, w - 1)
    if hi >= lo:
        for k in range(nk):
            acc[c, k] += prefix[rr, hi + 1, k] - prefix[rr, lo, k]


_PLANES_SIG = ("Tuple((float32[:, :, ::1], float32[:, ::1], boolean[:, ::1], boolean[:, ::1],"
               " float32[:, ::1]))"
               "(float32[:, :, ::1], boolean[:, ::1], boolean[:, ::1], int64[::1], int64[::1],"
               " float64, float64[::1])")


def disk_planes_at(points, valid, where, col_lo, col_hi, min_count, origin):  # pragma: no cover
    """The least-squares plane of the valid points in a row-convex window at the ``where`` pixels.

    The window is that of :func:`window_sums_at`; the sums are centred on
    ``origin`` (3,) float64 metres (the caller passes the valid points' mean). The normal is the smallest
    eigenvector of the window's covariance in the closed form of
    :func:`geosuction.moments.smallest_eigenvectors` (same operations, same
    scaling), turned to face the camera at the window's mean.

    Returns, on the image grid, ``normals (h, w, 3) float32`` (zeros where
    not ok), ``rms (h, w) float32`` (metres, inf where not ok), ``ok (h, w)
    bool`` (count >= ``min_count`` and a finite normal), ``degenerate (h, w)
    bool`` (a smallest eigenvalue that is not simple, no unique direction:
    the caller solves those few with LAPACK) and the windows' ``count (h, w)
    float32`` (0 outside ``where``).
    """
    h, w = valid.shape
    ox, oy, oz = origin[0], origin[1], origin[2]
    prefix = _row_prefix(points, valid, ox, oy, oz)
    normals, rms, ok, degenerate, count = _plane_outputs(h, w)
    size = 0
    for d in range(col_lo.shape[0]):
        size += max(col_hi[d] - col_lo[d] + 1, 0)
    # A demanding count (the plane floor asks for 95 % of the disk) is summed
    # first, on the count channel alone: most failing windows skip the rest.
    precheck = min_count > 0.5 * size
    # The count channel alone, contiguous (only the precheck reads it).
    counts = prefix[:, :, 0:1].copy() if precheck else prefix[:1, :1, 0:1].copy()
    count_acc = np.zeros((w, 1))
    # One image row at a time: the window sums of its span of `where` pixels
    # into a row buffer, window row d outer and the columns inner (contiguous
    # reads, SIMD). Each pixel's sums take their terms in the same order (d
    # ascending) as a per-pixel loop, so they are the same numbers.
    acc = np.zeros((w, 10))
    for r0 in range(h):
        first, last = _span(where[r0], w)
        if first > last:
            continue
        if precheck:
            _add_window_rows(counts, count_acc, r0, first, last, col_lo, col_hi)
            lo_pass, hi_pass = w, -1
            for c0 in range(first, last + 1):
                if where[r0, c0]:
                    if count_acc[c0, 0] < min_count:
                        count[r0, c0] = count_acc[c0, 0]
                    else:
                        lo_pass = min(lo_pass, c0)
                        hi_pass = c0
            first, last = lo_pass, hi_pass
            if first > last:
                continue
        _add_window_rows(prefix, acc, r0, first, last, col_lo, col_hi)
        for c0 in range(first, last + 1):
            if not where[r0, c0]:
                continue
            sums = acc[c0]
            s0 = sums[0]
            if precheck and s0 < min_count:
                continue
            count[r0, c0] = s0
            status, x, y, z, r = _solve_window(s0, sums[1], sums[2], sums[3], sums[4], sums[5],
                                               sums[6], sums[7], sums[8], sums[9], ox, oy, oz,
                                               min_count)
            _store(status, x, y, z, r, r0, c0, normals, rms, ok, degenerate)
    return normals, rms, ok, degenerate, count


_RANSAC_SIG = ("Tuple((float32[:, ::1], float32[::1], boolean[::1]))"
               "(float32[::1], float32[::1], float32[::1], int64[::1], int64[::1], float32, float32,"
               " int64, int64, float32[:, ::1])")


def ransac_planes(px, py, pz, centre, off, r2, tol, n_hyp, n_eval, uniform):  # pragma: no cover
    """Local RANSAC planes of :func:`geosuction.methods.ransac.local_ransac` for a batch of pixels.

    ``px, py, pz`` are the padded flat channels (``cloud.padded_channels``),
    ``centre`` the pixels' flat indices, ``off`` the window's flat offsets,
    ``uniform (n, 3 n_hyp + n_eval)`` float32 in [0, 1) the random numbers of
    the reference (the same Generator draws): the same float32 steps, so the
    same samples, hypotheses, inlier counts and winning plane as the numpy
    batches (but for the rounding of sums: the eval distances and the RMS).
    ``n_eval = 0`` counts inliers over the whole sphere.

    Returns ``normals (n, 3)`` (facing the camera), ``rms (n,)`` and ``good (n,)``.
    """
    n = centre.shape[0]
    m = off.shape[0]
    normals = np.zeros((n, 3), dtype=np.float32)
    rms = np.full(n, np.inf, dtype=np.float32)
    good = np.zeros(n, dtype=np.bool_)
    rx = np.empty(m + 1, dtype=np.float32)
    ry = np.empty(m + 1, dtype=np.float32)
    rz = np.empty(m + 1, dtype=np.float32)
    n_samp = 3 * n_hyp + n_eval
    sx = np.empty(n_samp, dtype=np.float32)
    sy = np.empty(n_samp, dtype=np.float32)
    sz = np.empty(n_samp, dtype=np.float32)
    ex = np.empty(max(n_eval, 1), dtype=np.float32)
    ey = np.empty(max(n_eval, 1), dtype=np.float32)
    ez = np.empty(max(n_eval, 1), dtype=np.float32)
    hx = np.empty(n_hyp, dtype=np.float32)
    hy = np.empty(n_hyp, dtype=np.float32)
    hz = np.empty(n_hyp, dtype=np.float32)
    hd = np.empty(n_hyp, dtype=np.float32)
    degen = np.empty(n_hyp, dtype=np.bool_)
    for i in range(n):
        c = centre[i]
        cx, cy, cz = px[c], py[c], pz[c]
        count = _sphere_neighbours(px, py, pz, c, off, r2, rx, ry, rz)
        _draw_samples(uniform, i, count, rx, ry, rz, sx, sy, sz, ex, ey, ez, n_hyp, n_eval)
        _triplet_planes(sx, sy, sz, n_hyp, hx, hy, hz, hd, degen)
        best = _best_hypothesis(hx, hy, hz, hd, degen, ex, ey, ez, rx, ry, rz, count, n_eval,
                                tol)
        nx, ny, nz, d = hx[best], hy[best], hz[best], hd[best]
        n_in = 0
        ss = np.float32(0.0)
        for e in range(count):
            dist = abs(rx[e] * nx + ry[e] * ny + rz[e] * nz + d)
            inlier = dist < tol
            n_in += 1 if inlier else 0
            ss += dist * dist if inlier else np.float32(0.0)
        if count >= 3 and not degen[best] and n_in >= 3:
            if nx * cx + ny * cy + nz * cz > 0:
                nx, ny, nz = -nx, -ny, -nz
            normals[i, 0], normals[i, 1], normals[i, 2] = nx, ny, nz
            rms[i] = np.sqrt(ss / np.float32(max(n_in, 1)))
            good[i] = True
    return normals, rms, good


# The helpers of ransac_planes, one per step of a pixel; inline="always" puts
# them into its loop at numba's IR level (no call, no array reference counting
# per pixel), the same float32 operations in the same order.


@njit(inline="always", nogil=True)
def _sphere_neighbours(px, py, pz, c, off, r2, rx, ry, rz):  # pragma: no cover - compiled
    """The in-sphere neighbours of flat pixel ``c``, compacted in offset order into ``rx, ry, rz``.

    Coordinates relative to the pixel (float32, metres); returns their number.
    """
    cx, cy, cz = px[c], py[c], pz[c]
    count = 0
    for j in range(off.shape[0]):
        k = c + off[j]
        dx = px[k] - cx
        dy = py[k] - cy
        dz = pz[k] - cz
        # Branch-free compaction: always store, advance only when inside.
        rx[count] = dx
        ry[count] = dy
        rz[count] = dz
        count += 1 if dx * dx + dy * dy + dz * dz <= r2 else 0
    return count


@njit(inline="always", nogil=True)
def _draw_samples(uniform, i, count, rx, ry, rz, sx, sy, sz, ex, ey, ez, n_hyp,
                  n_eval):  # pragma: no cover - compiled
    """Row ``i`` of ``uniform`` picks the samples ``sx, sy, sz`` from the compacted list.

    The last ``n_eval`` samples (after the ``3 n_hyp`` triplet samples) are
    copied to ``ex, ey, ez``.
    """
    cf = np.float32(count)
    for j in range(sx.shape[0]):
        q = min(np.int64(uniform[i, j] * cf), count - 1)
        sx[j] = rx[q]
        sy[j] = ry[q]
        sz[j] = rz[q]
    for e in range(n_eval):
        ex[e] = sx[3 * n_hyp + e]
        ey[e] = sy[3 * n_hyp + e]
        ez[e] = sz[3 * n_hyp + e]


@njit(inline="always", nogil=True)
def _triplet_planes(sx, sy, sz, n_hyp, hx, hy, hz, hd, degen):  # pragma: no cover - compiled
    """The unit plane ``(hx, hy, hz, hd)`` through each sample triplet ``h, n_hyp + h, 2 n_hyp + h``.

    ``degen[h]``: near-collinear (sine of the angle at the first point <= 0.1).
    """
    one_tenth = np.float32(0.1)
    tiny = np.float32(1e-15)
    eps = np.float32(1e-12)
    for h in range(n_hyp):
        p0x, p0y, p0z = sx[h], sy[h], sz[h]
        ax = sx[n_hyp + h] - p0x
        ay = sy[n_hyp + h] - p0y
        az = sz[n_hyp + h] - p0z
        bx = sx[2 * n_hyp + h] - p0x
        by = sy[2 * n_hyp + h] - p0y
        bz = sz[2 * n_hyp + h] - p0z
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        hn = np.sqrt(nx * nx + ny * ny + nz * nz)
        e1e2 = np.sqrt((ax * ax + ay * ay + az * az) * (bx * bx + by * by + bz * bz))
        degen[h] = hn <= one_tenth * e1e2 + tiny
        inv = np.float32(1.0) / max(hn, eps)
        nx *= inv
        ny *= inv
        nz *= inv
        hx[h], hy[h], hz[h] = nx, ny, nz
        hd[h] = -(nx * p0x + ny * p0y + nz * p0z)


@njit(inline="always", nogil=True)
def _best_hypothesis(hx, hy, hz, hd, degen, ex, ey, ez, rx, ry, rz, count, n_eval,
                     tol):  # pragma: no cover - compiled
    """The first hypothesis with the most inliers (``|distance| < tol``).

    Counted among the ``n_eval`` eval samples, or over the whole sphere (the
    ``count`` compacted neighbours) when ``n_eval`` is 0; degenerate ones count -1.
    """
    best = -1
    best_inl = -2
    for h in range(hx.shape[0]):
        inl = 0
        if degen[h]:
            inl = -1
        else:
            # Branch-free counts (SIMD); inlined by hand: a call per
            # hypothesis would pay the arrays' reference counting.
            nx, ny, nz, d = hx[h], hy[h], hz[h], hd[h]
            acc = np.int32(0)
            if n_eval > 0:
                for e in range(n_eval):
                    v = ex[e] * nx + ey[e] * ny + ez[e] * nz + d
                    acc += np.int32(1) if abs(v) < tol else np.int32(0)
            else:
                for e in range(count):
                    v = rx[e] * nx + ry[e] * ny + rz[e] * nz + d
                    acc += np.int32(1) if abs(v) < tol else np.int32(0)
            inl = acc
        if inl > best_inl:  # the first maximum
            best_inl = inl
            best = h
    return best


@njit(inline="always", nogil=True)
def _approach_of(nx, ny, nz, ax, ay, az, cos_cone, sin_cone, free):  # pragma: no cover
    """One pixel's approach for a float32 normal ``n`` and support approach ``a``.

    Minus the normal (``free``, or inside the cone), else the cone's edge
    towards it (in float64, as the reference); the support approach for a
    zero normal or one exactly opposite it.
    """
    dx, dy, dz = -nx, -ny, -nz
    if not dx * dx + dy * dy + dz * dz > np.float32(0.5):
        return ax, ay, az
    c = dx * ax + dy * ay + dz * az
    if free or c >= np.float32(cos_cone):
        return dx, dy, dz
    px, py, pz = dx - c * ax, dy - c * ay, dz - c * az
    norm = np.sqrt(px * px + py * py + pz * pz)
    if not norm > np.float32(1e-6):  # exactly opposite the support approach
        return ax, ay, az
    px, py, pz = px / norm, py / norm, pz / norm
    return (np.float32(cos_cone * np.float64(ax) + sin_cone * np.float64(px)),
            np.float32(cos_cone * np.float64(ay) + sin_cone * np.float64(py)),
            np.float32(cos_cone * np.float64(az) + sin_cone * np.float64(pz)))


def cone_approaches(normals, support, cos_cone, sin_cone, free):  # pragma: no cover - compiled
    """The approach of :func:`geosuction.approach.approach_field` for (N, 3) normals.

    ``free``: the ``"normal"`` policy (minus the normal); else the ``"cone"``
    policy (minus the normal inside the cone, else the cone's edge towards
    it). A zero normal gets the support approach. The same float32 steps as
    the reference (the cone edge in float64, as there).
    """
    n = normals.shape[0]
    out = np.empty((n, 3), dtype=np.float32)
    ax, ay, az = support[0], support[1], support[2]
    for i in range(n):
        out[i, 0], out[i, 1], out[i, 2] = _approach_of(
            normals[i, 0], normals[i, 1], normals[i, 2], ax, ay, az, cos_cone, sin_cone, free)
    return out


@njit(nogil=True)
def _score_prefix(score, valid, support):  # pragma: no cover - compiled
    """Per-row prefix sums (h, w + 1, 3) of the valid scores, the valid count and the support
    count (float64: exact counts), for :func:`disk_average`."""
    h, w = valid.shape
    prefix = np.zeros((h, w + 1, 3))
    for r in range(h):
        a = 0.0
        b = 0.0
        e = 0.0
        for c in range(w):
            if valid[r, c]:
                a += np.float64(score[r, c])
                b += 1.0
            if support[r, c]:
                e += 1.0
            prefix[r, c + 1, 0] = a
            prefix[r, c + 1, 1] = b
            prefix[r, c + 1, 2] = e
    return prefix


def disk_average(score, valid, support, where, col_lo, col_hi, size):  # pragma: no cover
    """Masked mean of ``score`` over a row-convex window at the ``where`` pixels, clipped to [0, 1].

    ``sum(score * valid) / sum(valid)`` over the window (0 where no valid
    pixel, and outside ``where``), the sums from float64 row prefix sums
    (exact counts); and the coverage ``sum(support) / size`` clipped to [0, 1].
    """
    h, w = valid.shape
    prefix = _score_prefix(score, valid, support)
    out = np.zeros((h, w), dtype=np.float32)
    cover = np.zeros((h, w), dtype=np.float32)
    acc = np.zeros((w, 3))  # one image row's window sums (see disk_planes_at)
    for r in range(h):
        first, last = _span(where[r], w)
        if first > last:
            continue
        _add_window_rows(prefix, acc, r, first, last, col_lo, col_hi)
        for c in range(first, last + 1):
            if not where[r, c]:
                continue
            sn, sd, ss = acc[c, 0], acc[c, 1], acc[c, 2]
            if sd > 0.5:
                v = np.float32(sn) / np.float32(sd)
                out[r, c] = min(max(v, np.float32(0.0)), np.float32(1.0))
            cover[r, c] = min(np.float32(ss) / size, np.float32(1.0))
    return out, cover


@njit(nogil=True)
def _integral(values, valid, squares):  # pragma: no cover - compiled
    """Summed-area table (h + 1, w + 1, 1 + C [+ C]) of valid count, values [and their squares]."""
    h, w = valid.shape
    nc = values.shape[2]
    depth = 1 + nc + (nc if squares else 0)
    table = np.zeros((h + 1, w + 1, depth))
    row = np.zeros(depth)
    for r in range(h):
        row[:] = 0.0
        for c in range(w):
            if valid[r, c]:
                row[0] += 1.0
                for k in range(nc):
                    v = values[r, c, k]
                    row[1 + k] += np.float64(v)
                    if squares:
                        row[1 + nc + k] += np.float64(v * v)  # the float32 square, as the reference
            for k in range(depth):
                table[r + 1, c + 1, k] = table[r, c + 1, k] + row[k]
    return table


def sobel_normals(points, valid, b):  # pragma: no cover - compiled
    """:func:`geosuction.methods.sobel.normals_sobel`: tangents of the masked box mean over ``b``.

    The box sums come from a float64 summed-area table (OpenCV's box filter
    sums in float64 too), then the reference's float32 steps.
    """
    h, w = valid.shape
    size = 2 * b + 1
    table = _integral(points, valid, False)
    mean = np.zeros((h, w, 3), dtype=np.float32)
    good = np.zeros((h, w), dtype=np.bool_)
    half_area = np.float32(0.5 * size * size)
    for r in range(h):
        r0, r1 = max(r - b, 0), min(r + b, h - 1) + 1
        for c in range(w):
            c0, c1 = max(c - b, 0), min(c + b, w - 1) + 1
            cnt = np.float32(table[r1, c1, 0] - table[r0, c1, 0] - table[r1, c0, 0]
                             + table[r0, c0, 0])
            good[r, c] = cnt >= half_area
            inv = max(cnt, np.float32(1.0))
            for k in range(3):
                sk = np.float32(table[r1, c1, 1 + k] - table[r0, c1, 1 + k]
                                - table[r1, c0, 1 + k] + table[r0, c0, 1 + k])
                mean[r, c, k] = sk / inv
    normals = np.zeros((h, w, 3), dtype=np.float32)
    ok = np.zeros((h, w), dtype=np.bool_)
    tiny = np.float32(1e-12)
    for r in range(b, h - b):
        for c in range(b, w - b):
            if not (valid[r, c] and good[r, c + b] and good[r, c - b] and good[r + b, c]
                    and good[r - b, c]):
                continue
            ux = mean[r, c + b, 0] - mean[r, c - b, 0]
            uy = mean[r, c + b, 1] - mean[r, c - b, 1]
            uz = mean[r, c + b, 2] - mean[r, c - b, 2]
            vx = mean[r + b, c, 0] - mean[r - b, c, 0]
            vy = mean[r + b, c, 1] - mean[r - b, c, 1]
            vz = mean[r + b, c, 2] - mean[r - b, c, 2]
            nx = uy * vz - uz * vy
            ny = uz * vx - ux * vz
            nz = ux * vy - uy * vx
            norm = np.sqrt(nx * nx + ny * ny + nz * nz)
            if not norm > tiny:
                continue
            nx, ny, nz = nx / norm, ny / norm, nz / norm
            if nx * points[r, c, 0] + ny * points[r, c, 1] + nz * points[r, c, 2] > 0:
                nx, ny, nz = -nx, -ny, -nz
            normals[r, c, 0], normals[r, c, 1], normals[r, c, 2] = nx, ny, nz
            ok[r, c] = True
    return normals, ok


def spread_at(normals, valid, where, size, min_count):  # pragma: no cover - compiled
    """:func:`geosuction.methods.base.normal_spread` at the ``where`` pixels (inf elsewhere).

    Masked per-channel standard deviation of the normals over the odd
    ``size`` square, averaged over x, y, z; inf where the pixel is not valid
    or its window has fewer than ``min_count`` valid pixels. Window sums from
    a float64 summed-area table, then the reference's float32 steps.
    """
    h, w = valid.shape
    half = size // 2
    table = _integral(normals, valid, True)
    sigma = np.full((h, w), np.inf, dtype=np.float32)
    third = np.float32(1.0 / 3.0)
    for r in range(h):
        r0, r1 = max(r - half, 0), min(r + half, h - 1) + 1
        for c in range(w):
            if not (where[r, c] and valid[r, c]):
                continue
            c0, c1 = max(c - half, 0), min(c + half, w - 1) + 1
            cnt = np.float32(table[r1, c1, 0] - table[r0, c1, 0] - table[r1, c0, 0]
                             + table[r0, c0, 0])
            if not cnt >= min_count:
                continue
            inv = np.float32(1.0) / max(cnt, np.float32(1.0))
            total = np.float32(0.0)
            for k in range(3):
                s1 = np.float32(table[r1, c1, 1 + k] - table[r0, c1, 1 + k]
                                - table[r1, c0, 1 + k] + table[r0, c0, 1 + k]) * inv
                s2 = np.float32(table[r1, c1, 4 + k] - table[r0, c1, 4 + k]
                                - table[r1, c0, 4 + k] + table[r0, c0, 4 + k]) * inv
                s2 = max(s2 - s1 * s1, np.float32(0.0))
                total += np.sqrt(s2)
            sigma[r, c] = total * third
    return sigma


def plane_counts(normals, offsets, points_t, tol):  # pragma: no cover - compiled
    """Inliers of every plane hypothesis: ``|n . p + d| < tol`` over (3, S) points, float32."""
    n_h = normals.shape[0]
    n_p = points_t.shape[1]
    counts = np.zeros(n_h, dtype=np.int64)
    x, y, z = points_t[0], points_t[1], points_t[2]
    for h in range(n_h):
        a, b, c, d = normals[h, 0], normals[h, 1], normals[h, 2], offsets[h]
        k = 0
        for i in range(n_p):
            v = a * x[i] + b * y[i] + c * z[i] + d
            k += 1 if abs(v) < tol else 0
        counts[h] = k
    return counts


def plane_refine(points, normal, offset, tol, iters):  # pragma: no cover - compiled
    """Least-squares refinement of a plane on its inliers, as ``scene.fit_support_plane`` does.

    ``iters`` rounds of: inliers within ``tol``, their covariance, its
    smallest eigenvector (LAPACK); coordinates centred on the points' mean.
    Returns ``(normal, offset, inlier_fraction, rms, ok)`` in camera
    coordinates, the normal facing the camera; ``ok`` False when a round had
    fewer than 3 inliers.
    """
    n_p = points.shape[0]
    ox = oy = oz = 0.0
    for i in range(n_p):
        ox += points[i, 0]
        oy += points[i, 1]
        oz += points[i, 2]
    ox, oy, oz = ox / n_p, oy / n_p, oz / n_p
    nx, ny, nz = normal[0], normal[1], normal[2]
    d = offset + nx * ox + ny * oy + nz * oz
    for _ in range(iters):
        # Scalar register accumulators written out on purpose, as in _row_prefix.
        cnt = 0.0
        sx = sy = sz = sxx = sxy = sxz = syy = syz = szz = 0.0
        for i in range(n_p):
            x, y, z = points[i, 0] - ox, points[i, 1] - oy, points[i, 2] - oz
            if abs(x * nx + y * ny + z * nz + d) < tol:
                cnt += 1.0
                sx += x
                sy += y
                sz += z
                sxx += x * x
                sxy += x * y
                sxz += x * z
                syy += y * y
                syz += y * z
                szz += z * z
        if cnt < 3:
            return np.zeros(3), 0.0, 0.0, 0.0, False
        mx, my, mz = sx / cnt, sy / cnt, sz / cnt
        cov = np.empty((3, 3))
        cov[0, 0] = sxx / cnt - mx * mx
        cov[0, 1] = cov[1, 0] = sxy / cnt - mx * my
        cov[0, 2] = cov[2, 0] = sxz / cnt - mx * mz
        cov[1, 1] = syy / cnt - my * my
        cov[1, 2] = cov[2, 1] = syz / cnt - my * mz
        cov[2, 2] = szz / cnt - mz * mz
        vec = np.linalg.eigh(cov)[1]
        nx, ny, nz = vec[0, 0], vec[1, 0], vec[2, 0]
        d = -(nx * mx + ny * my + nz * mz)
    n_in = 0
    ss = 0.0
    px = py = pz = 0.0
    for i in range(n_p):
        x, y, z = points[i, 0] - ox, points[i, 1] - oy, points[i, 2] - oz
        dist = x * nx + y * ny + z * nz + d
        if abs(dist) < tol:
            n_in += 1
            ss += dist * dist
            px += points[i, 0]
            py += points[i, 1]
            pz += points[i, 2]
    d = d - (nx * ox + ny * oy + nz * oz)
    if n_in > 0 and nx * px + ny * py + nz * pz > 0:
        nx, ny, nz, d = -nx, -ny, -nz, -d
    out = np.empty(3)
    out[0], out[1], out[2] = nx, ny, nz
    return out, d, n_in / n_p, np.sqrt(ss / max(n_in, 1)), True


_TILT_SIG = ("Tuple((float32[:, :, ::1], float32[:, ::1], float32[:, ::1]))"
             "(boolean[:, ::1], boolean[:, ::1], boolean[:, ::1], float32[:, :, ::1],"
             " float32[:, :, ::1], float32[:, ::1], float32[::1], int64, float64, float64,"
             " float32, float32)")


def tilt_scores(ok, eligible, solved, method_normals, cup_normals, flat, support, policy,
                cos_cone, sin_cone, tilt_lo, tilt_span):  # pragma: no cover - compiled
    """The approach field, the tilt and the point score ``s = f g`` of ``score_object``.

    ``policy`` 0 (support), 1 (normal) or 2 (cone): at the ``solved`` pixels
    the approach follows the cup normal (:func:`cone_approaches`), elsewhere
    it is ``support``. The tilt normal is the cup's on ``eligible`` pixels and
    the method's elsewhere; ``theta = arccos(|n . a|)``, ``g = 1 - clip((theta
    - tilt_lo) / tilt_span, 0, 1)`` (the paper's eq. 3 with ``tilt_lo =
    theta_max - beta``, ``tilt_span = 2 beta``), ``s = f g`` on ``ok`` pixels
    (0 elsewhere). float32 throughout, as the reference.
    """
    h, w = ok.shape
    approach = np.empty((h, w, 3), dtype=np.float32)
    theta = np.zeros((h, w), dtype=np.float32)
    score = np.zeros((h, w), dtype=np.float32)
    ax, ay, az = support[0], support[1], support[2]
    one = np.float32(1.0)
    zero = np.float32(0.0)
    for r in range(h):
        for c in range(w):
            bx, by, bz = ax, ay, az
            if policy != 0 and solved[r, c]:
                bx, by, bz = _approach_of(cup_normals[r, c, 0], cup_normals[r, c, 1],
                                          cup_normals[r, c, 2], ax, ay, az, cos_cone, sin_cone,
                                          policy == 1)
            approach[r, c, 0], approach[r, c, 1], approach[r, c, 2] = bx, by, bz
            if not ok[r, c]:
                continue
            if eligible[r, c]:
                nx, ny, nz = cup_normals[r, c, 0], cup_normals[r, c, 1], cup_normals[r, c, 2]
            else:
                nx, ny, nz = (method_normals[r, c, 0], method_normals[r, c, 1],
                              method_normals[r, c, 2])
            cos = abs(nx * bx + ny * by + nz * bz)
            t = np.arccos(min(max(cos, zero), one))
            theta[r, c] = t
            g = one - min(max((t - tilt_lo) / tilt_span, zero), one)
            score[r, c] = flat[r, c] * g
    return approach, theta, score


_DISK_AVG_SIG = ("Tuple((float32[:, ::1], float32[:, ::1]))"
                 "(float32[:, ::1], boolean[:, ::1], boolean[:, ::1], boolean[:, ::1], int64[::1],"
                 " int64[::1], float32)")

#: Every kernel's numba signature (the only types it is compiled for).
KERNELS: dict[str, str] = {
    "box_planes_at": _BOX_SIG,
    "cone_approaches": "float32[:, ::1](float32[:, ::1], float32[::1], float64, float64, boolean)",
    "disk_average": _DISK_AVG_SIG,
    "disk_planes_at": _PLANES_SIG,
    "plane_counts": "int64[::1](float32[:, ::1], float32[::1], float32[:, ::1], float32)",
    "plane_refine": ("Tuple((float64[::1], float64, float64, float64, boolean))"
                     "(float64[:, ::1], float64[::1], float64, float64, int64)"),
    "ransac_planes": _RANSAC_SIG,
    "sobel_normals": ("Tuple((float32[:, :, ::1], boolean[:, ::1]))"
                      "(float32[:, :, ::1], boolean[:, ::1], int64)"),
    "spread_at": ("float32[:, ::1]"
                  "(float32[:, :, ::1], boolean[:, ::1], boolean[:, ::1], int64, float64)"),
    "tilt_scores": _TILT_SIG,
    "window_sums_at": _SIG,
}


def load(name: str) -> tuple[Any, float]:
    """The numba function ``name`` (compiled, or loaded from the cache) and the seconds it took."""
    t = time.perf_counter()
    fn = njit(KERNELS[name], cache=True, nogil=True)(globals()[name])
    return fn, time.perf_counter() - t
