"""Surface normals on the organized point image: KNN-PCA and Sobel cross products.

Every function returns ``normals (H, W, 3) float32`` (unit length, oriented to
face the camera, zeros where undefined) and ``ok (H, W) bool`` (where a normal
was estimated). Only pixels in ``valid`` are used: pixels outside it never
contribute to any normal.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["normals_knn", "normals_sobel", "orient_to_camera", "pca_normals"]

_TINY = np.float32(1e-12)


def orient_to_camera(normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Flip normals so that ``n . p <= 0`` (they face the camera at the origin).

    ``normals`` and ``points`` are (..., 3); returns a new array.
    """
    flip = np.einsum("...i,...i->...", normals, points) > 0
    return np.where(flip[..., None], -normals, normals)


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
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0].astype(np.float32)


def normals_knn(
    points: np.ndarray, valid: np.ndarray, *, k: int = 30, center: str = "mean",
    workers: int = -1,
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

    Returns
    -------
    normals : (H, W, 3) float32, ok : (H, W) bool
    """
    h, w = valid.shape
    normals = np.zeros((h, w, 3), dtype=np.float32)
    ok = np.zeros((h, w), dtype=bool)
    pts = points[valid]
    n = pts.shape[0]
    if n < 3:
        return normals, ok
    k = min(int(k), n)
    tree = cKDTree(pts)
    _, idx = tree.query(pts, k=k, workers=workers)
    if k == 1:
        return normals, ok
    nb = pts[idx]
    est = pca_normals(nb, pts if center == "point" else None)
    est = orient_to_camera(est, pts)
    normals[valid] = est
    ok[valid] = True
    return normals, ok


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
    n = np.cross(tu, tv)
    norm = np.linalg.norm(n, axis=2)
    ok = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8),
                   borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    ok &= norm > _TINY
    n = np.where(ok[..., None], n / np.maximum(norm, _TINY)[..., None], np.float32(0.0))
    n = orient_to_camera(n.astype(np.float32), pts)
    return n, ok
