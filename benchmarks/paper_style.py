"""A "paper-style" scorer: the reference point for the speed ratios.

Written for the benchmarks from the paper's description (Maletic & Vasiljevic,
Sec. III) and the issue's description of the authors' released scorers:
per-point Python loops around k-d tree queries and full-frame image filters.
No code was copied from anywhere. It mirrors the usual research-code layout:

* the whole frame is back-projected (float32) for every object;
* KNN: one batched ``cKDTree.query(k=30)`` on the object's points, covariances
  and ``np.linalg.eigh`` per point (batched), normals scattered into a
  full-frame normal image;
* Sobel: ``cv2.Sobel`` on the full-frame point image, ``np.cross`` over the
  whole frame;
* flatness: full-frame ``cv2.blur`` mean/variance of the normal image (zeros
  outside the mask count, as in much research code);
* RANSAC: a Python loop over the object's points, each with a
  ``query_ball_point`` on the cup sphere, 50 random triplets and the inlier
  count over the whole sphere; full-frame distance transform for the edge
  penalty;
* footprint: full-frame ``cv2.filter2D`` with the cup disk; selection as in
  the paper (centroid-nearest above ``s_min``, else the maximum).

OpenCV is used for the image filters (as such code usually does); with
``scipy.ndimage`` float64 filters instead, the Sobel baseline is ~7x slower,
which would flatter geosuction's ratios.

It is a timing baseline, not a reference for correctness: its flatness near
mask borders is biased by the zero-filled normal image (geosuction's masked
statistics fix that), so its selected points are not expected to match.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree


def _backproject(depth, K):
    v, u = np.indices(depth.shape, dtype=np.float32)
    z = depth.astype(np.float32)
    return np.dstack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z]).astype(np.float32)


def _orient(n, p):
    flip = (n * p).sum(axis=-1) > 0
    n[flip] *= -1
    return n


def _knn_normals(P, mask, k):
    pts = P[mask]
    tree = cKDTree(pts)
    _, idx = tree.query(pts, k=k)
    nb = pts[idx]
    d = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", d, d)
    _, vecs = np.linalg.eigh(cov)
    N = np.zeros(P.shape)
    N[mask] = _orient(vecs[:, :, 0], pts)
    return N


def _sobel_normals(P, mask):
    tu = cv2.Sobel(P, cv2.CV_32F, 1, 0, ksize=3)
    tv = cv2.Sobel(P, cv2.CV_32F, 0, 1, ksize=3)
    n = np.cross(tu, tv)
    n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)
    N = np.zeros(P.shape)
    N[mask] = _orient(n[mask], P[mask])
    return N


def _window_flatness(N, window, sigma_tol):
    N = N.astype(np.float32)
    mean = cv2.blur(N, (window, window))
    mean2 = cv2.blur(N * N, (window, window))
    sigma = np.sqrt(np.maximum(mean2 - mean * mean, 0)).mean(axis=2)
    return np.clip(1 - sigma / sigma_tol, 0, 1)


def _ransac(P, mask, radius, tol, seal_tol, n_hyp, rng):
    pts = P[mask]
    tree = cKDTree(pts)
    normals = np.zeros_like(pts)
    rms = np.full(len(pts), np.inf)
    for i in range(len(pts)):  # the per-point Python loop
        nb = pts[tree.query_ball_point(pts[i], radius)]
        if len(nb) < 3:
            continue
        tri = nb[rng.integers(0, len(nb), (n_hyp, 3))]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1)
        good = norm > 1e-12
        if not good.any():
            continue
        n = n[good] / norm[good, None]
        d = -(n * tri[good, 0]).sum(axis=1)
        dist = np.abs(nb @ n.T + d)
        best = np.argmax((dist < tol).sum(axis=0))
        inl = dist[:, best] < tol
        if inl.sum() < 3:
            continue
        normals[i] = n[best]
        rms[i] = np.sqrt(np.mean(dist[inl, best] ** 2))
    N = np.zeros(P.shape)
    N[mask] = _orient(normals, pts)
    F = np.zeros(mask.shape)
    F[mask] = np.clip(1 - rms / seal_tol, 0, 1)
    return N, F


def _disk(radius_px):
    R = int(np.ceil(radius_px))
    yy, xx = np.mgrid[-R : R + 1, -R : R + 1]
    return (xx * xx + yy * yy <= radius_px * radius_px).astype(np.float64)


def score_object_paper_style(frame, mask, method, params, approach, rng=0):
    """Score one mask the paper-style way; returns ``(pixel_uv, point_m)``.

    ``params`` should be ``geosuction.params.preset("paper")``: the method
    constants (k, sigma_tol, hypotheses, tolerances) come from its
    ``for_method(method)``.
    """
    rng = np.random.default_rng(rng)
    mp = params.for_method(method)
    K = frame.intrinsics
    P = _backproject(frame.depth_m, K)
    mask = mask & (frame.depth_m > 0)
    z_med = float(np.median(P[mask][:, 2]))
    r_px = params.cup_radius_m * K.f_px / z_med
    window = max(3, int(round(2 * r_px)) | 1)
    if method == "knn":
        N = _knn_normals(P, mask, mp.k)
        F = _window_flatness(N, window, mp.sigma_tol)
    elif method == "sobel":
        N = _sobel_normals(P, mask)
        F = _window_flatness(N, window, mp.sigma_tol)
    elif method == "ransac":
        N, F = _ransac(P, mask, params.cup_radius_m, mp.inlier_tol_m, mp.seal_tol_m,
                       mp.hypotheses, rng)
        dist_px = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
        F = F * np.clip(dist_px * P[..., 2] / K.f_px / params.cup_radius_m, 0, 1)
    else:
        raise ValueError(method)
    a = np.asarray(approach, dtype=np.float64)
    theta = np.arccos(np.clip(np.abs(N @ a), 0, 1))
    g = 1 - np.clip((theta - (params.max_tilt_rad - params.tilt_band_rad))
                    / (2 * params.tilt_band_rad), 0, 1)
    S = F * g * mask
    disk = _disk(r_px)
    num = cv2.filter2D(S.astype(np.float32), cv2.CV_32F, disk)
    den = cv2.filter2D(mask.astype(np.float32), cv2.CV_32F, disk)
    smooth = np.where(den > 0, num / np.maximum(den, 1e-9), 0)
    rows, cols = np.nonzero(mask)
    pts = P[rows, cols]
    sc = smooth[rows, cols]
    centroid = pts.mean(axis=0)
    above = np.flatnonzero(sc >= params.s_min)
    if above.size:
        d = pts[above] - centroid
        off = np.linalg.norm(d - (d @ a)[:, None] * a, axis=1)
        i = above[np.argmin(off)]
    else:
        i = int(np.argmax(sc))
    return (int(cols[i]), int(rows[i])), pts[i]
