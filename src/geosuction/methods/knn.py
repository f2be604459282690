"""KNN method: PCA normals (Hoppe et al.) and the spread of those normals over the cup.

Two neighbourhoods:

* ``neighbourhood="metric"`` (default): the valid points of a square image
  window whose half-side is ``radius_scale`` times the cup radius, converted
  to pixels at the object's sizing depth. The covariance of every window comes
  from box-filtered moments (:mod:`geosuction.moments`, PCL's integral-image
  normals), so the cost per pixel does not depend on the window size, and the
  neighbourhood is the same physical size on every sensor and at every range.
* ``neighbourhood="k"`` (the paper): the ``k`` nearest 3-D neighbours. At
  0.5 m on a 1280x720 D435 thirty neighbours span about 1.6 mm and see the
  1 mm depth quantisation rather than the surface; kept for the paper preset.

Flatness is the paper's window rule: the mean per-channel standard deviation
sigma of the unit normals over a window the size of the cup,
``f = clip(1 - (sigma - floor) / sigma_tol, 0, 1)`` with ``floor`` the spread
this sensor shows on a flat surface at this scale (measured by the pipeline).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cloud import disk_offsets, gather_relative, orient_to_camera, padded_channels
from ..moments import local_planes, smallest_eigenvectors
from .base import ObjectContext, check_fields, positive, spread_method

__all__ = ["KNN_SEARCHES", "METHOD", "KnnParams", "normals_knn", "normals_pca_window"]

#: Neighbour searches of :func:`normals_knn`: ``"exact"`` (the k nearest 3-D
#: neighbours, as a k-d tree finds them) and ``"window"`` (the k nearest among
#: the pixels of an image disk around each pixel: an approximation).
KNN_SEARCHES = ("exact", "window")

_FAR = np.float32(1.0e4)  # coordinate given to pixels outside the cloud (metres)
_FAR_D2 = np.float32(1.0e7)  # squared distances above this involve a _FAR pixel


@dataclass(frozen=True)
class KnnParams:
    """Parameters of the KNN method.

    Attributes
    ----------
    neighbourhood : {"metric", "k"}
        A metric image window (default) or the k nearest neighbours (paper).
    radius_scale : float
        Half-side of the metric window as a multiple of the cup radius.
    k : int
        Neighbours per point for ``neighbourhood="k"``.
    center : {"mean", "point"}
        Covariance about the neighbourhood mean (Hoppe, Open3D) or about the
        query point (the paper's equation); ``"k"`` neighbourhoods only.
    search : {"exact", "window"}
        Neighbour search for ``neighbourhood="k"`` (see :func:`normals_knn`).
    window_radius_px : float
        First image disk of the ``"k"`` search, pixels (speed only for "exact").
    sigma_tol : float
        Normal spread above the sensor's flat-surface floor at which f = 0.
    """

    neighbourhood: str = "metric"
    radius_scale: float = positive(0.5, lo=0.05, hi=4.0)
    k: int = 30
    center: str = "mean"
    search: str = "exact"
    window_radius_px: float = positive(4.5, lo=1.0, hi=50.0)
    sigma_tol: float = positive(0.25)

    def __post_init__(self) -> None:
        check_fields(self, choices={"neighbourhood": ("metric", "k"), "center": ("mean", "point"),
                              "search": KNN_SEARCHES},
                     ints={"k": 3})

    @classmethod
    def paper(cls) -> KnnParams:
        """k = 30 nearest neighbours and the tolerance the paper preset used (0.35)."""
        return cls(neighbourhood="k", sigma_tol=0.35)


def normals_pca_window(points: np.ndarray, valid: np.ndarray, half_side_px: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """PCA normals over a square image window of the valid points around each pixel.

    ``half_side_px`` is rounded to the nearest integer (at least 1); the window
    side is ``2 * round(half_side_px) + 1``. Returns ``normals (H, W, 3)
    float32`` (unit, facing the camera, zeros where not ok) and ``ok (H, W)
    bool`` (valid pixels whose window holds at least 6 valid points).
    """
    half = max(int(round(half_side_px)), 1)  # noqa: RUF046 (int kept: a pure refactor)
    normals, _, _, ok = local_planes(points, valid, 2 * half + 1)
    return normals, ok


def _normals(points: np.ndarray, valid: np.ndarray, ctx: ObjectContext,
             params: KnnParams) -> tuple[np.ndarray, np.ndarray]:
    """The method's normals: PCA over the metric window, or the paper's k nearest neighbours."""
    if params.neighbourhood == "metric":
        half = ctx.metric_px(params.radius_scale * ctx.cup_radius_m, min_px=1.0)
        return normals_pca_window(points, valid, half)
    return normals_knn(points, valid, k=params.k, center=params.center,
                       search=params.search, window_radius_px=params.window_radius_px)


METHOD = spread_method("knn", KnnParams, _normals,
                       "PCA normals over a metric neighbourhood; normal spread over the cup",
                       kernels=("box_planes_at", "spread_at"))


#: Extra radius (pixels) of the retry disk for pixels the first disk could not certify.
_RETRY_EXTRA_PX = 3.0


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
            todo = _uncertified(points, valid, rows, cols, pts, kth, min(steps),
                                window_radius_px, k, chunk, mom, count)
        if todo.size:
            _kdtree_moments(pts, todo, k, workers, mom)
            count[todo] = k
    est = _covariance_normals(count.astype(np.float64), mom, center)
    good = (count >= 3) & np.all(np.isfinite(est), axis=1)
    est32 = orient_to_camera(est.astype(np.float32), pts)
    normals[rows[good], cols[good]] = est32[good]
    ok[rows[good], cols[good]] = True
    return normals, ok


def _uncertified(points, valid, rows, cols, pts, kth, step, window_radius_px, k, chunk,
                 mom, count) -> np.ndarray:
    """Indices (into ``rows``) whose window answer is not certified exact.

    ``kth`` (n,) float32 are the squared k-th window distances (m^2), ``step``
    the smaller of ``1/fx, 1/fy``. A pixel whose ``kth`` is within the exterior
    bound of the first disk is exact. The k-th window distance bounds the true
    k-th distance from above, so a disk whose exterior bound exceeds it is exact
    by construction: the pixels for which the retry disk (``_RETRY_EXTRA_PX``
    wider) suffices are redone and their ``mom`` and ``count`` overwritten in
    place; the rest are returned for the k-d tree.
    """
    z = pts[:, 2].astype(np.float64)
    dn = np.sqrt((pts[:, 0] / z) ** 2 + (pts[:, 1] / z) ** 2 + 1.0)

    def bound2(radius, which):
        t = disk_offsets(radius)[1] * step
        b = z[which] * t / (dn[which] + t)
        return b * b

    todo = np.flatnonzero(~(kth <= bound2(window_radius_px, np.arange(rows.size))))
    kd = np.sqrt(kth[todo].astype(np.float64))
    need = np.full(todo.size, np.inf)
    near = z[todo] > kd
    need[near] = kd[near] * dn[todo][near] / (z[todo][near] - kd[near]) / step
    retry = window_radius_px + _RETRY_EXTRA_PX
    group = todo[need <= disk_offsets(retry)[1]]
    if group.size:
        sub_mom = np.empty((9, group.size), dtype=np.float32)
        sub_count = np.full(group.size, k, dtype=np.intp)
        sub_kth = _window_moments(points, valid, rows[group], cols[group], retry, k,
                                  chunk, sub_mom, sub_count)
        sure = sub_kth <= bound2(retry, group)
        mom[:, group[sure]] = sub_mom[:, sure]
        count[group[sure]] = sub_count[sure]
        todo = np.setdiff1d(todo, group[sure], assume_unique=True)
    return todo


def _kdtree_moments(pts: np.ndarray, which: np.ndarray, k: int, workers: int,
                    mom: np.ndarray) -> None:
    """Exact k-nearest moments of ``pts[which]`` among all ``pts`` into ``mom[:, which]``."""
    from scipy.spatial import cKDTree  # here, not at import: scipy.spatial costs ~0.25 s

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
    offsets, _ = disk_offsets(radius_px)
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
