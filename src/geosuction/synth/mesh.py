"""A plain triangle mesh with per-vertex colour, and the geometry helpers the generators share.

Everything here is numpy only; Open3D is needed only to render (``geosuction.synth.camera``)
and to ray-cast the seal model (``geosuction.evaluate.seal``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Mesh",
    "box_grid",
    "concatenate",
    "heightfield_sheet",
    "revolve",
    "rotation_about",
    "vertex_normals",
]


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    Attributes
    ----------
    vertices : (V, 3) float64, metres
        Vertex positions.
    triangles : (M, 3) int32
        Vertex indices, counter-clockwise seen from outside (normals point out).
    colors : (V, 3) float32 in [0, 1]
        Per-vertex albedo (linear RGB), interpolated by the renderer.
    closed : bool
        True when the surface was built watertight (before any deformation;
        folds keep it closed, they may make it self-intersect).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray
    closed: bool = True

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        t = np.asarray(self.triangles, dtype=np.int32)
        c = np.asarray(self.colors, dtype=np.float32)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
        if t.ndim != 2 or t.shape[1] != 3:
            raise ValueError(f"triangles must have shape (M, 3), got {t.shape}")
        if c.shape != v.shape:
            raise ValueError(f"colors must have shape {v.shape}, got {c.shape}")
        if t.size and (t.min() < 0 or t.max() >= len(v)):
            raise ValueError("triangles index vertices that do not exist")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", t)
        object.__setattr__(self, "colors", c)

    def transformed(self, T: np.ndarray) -> Mesh:
        """This mesh moved by the (4, 4) rigid transform ``T`` (a copy)."""
        T = np.asarray(T, dtype=np.float64)
        v = self.vertices @ T[:3, :3].T + T[:3, 3]
        return Mesh(v, self.triangles, self.colors, self.closed)

    def with_vertices(self, vertices: np.ndarray) -> Mesh:
        return Mesh(vertices, self.triangles, self.colors, self.closed)

    @property
    def triangle_normals(self) -> np.ndarray:
        """(M, 3) float64 unit face normals (zero for degenerate faces)."""
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        n = np.cross(b - a, c - a)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)

    @property
    def area_m2(self) -> float:
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())

    def volume_and_centroid(self) -> tuple[float, np.ndarray]:
        """Enclosed volume (m^3) and its centroid (3,) from signed tetrahedra.

        Meaningful for closed meshes; for an open or badly self-intersecting one
        (volume <= 0) the area-weighted surface centroid is returned with volume 0.
        """
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        signed = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
        volume = float(signed.sum())
        if self.closed and volume > 1e-9:
            centroid = (signed[:, None] * (a + b + c) / 4.0).sum(axis=0) / volume
            return volume, centroid
        areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        centroid = (areas[:, None] * (a + b + c) / 3.0).sum(axis=0) / max(areas.sum(), 1e-12)
        return 0.0, centroid


def concatenate(meshes: list[Mesh]) -> Mesh:
    """One mesh made of several (closed only if all are)."""
    offset = 0
    tris = []
    for m in meshes:
        tris.append(m.triangles + offset)
        offset += len(m.vertices)
    return Mesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate(tris),
        np.concatenate([m.colors for m in meshes]),
        all(m.closed for m in meshes),
    )


def box_grid(size_m: tuple[float, float, float], spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Surface of an axis-aligned box subdivided into a grid, watertight.

    The box spans ``[-sx/2, sx/2] x [-sy/2, sy/2] x [0, sz]``.

    Returns
    -------
    vertices : (V, 3) float64, metres
    triangles : (M, 3) int32, outward-facing
    """
    size = np.asarray(size_m, dtype=np.float64)
    n = np.maximum(np.ceil(size / spacing_m).astype(int), 1)
    shape = tuple(int(k) + 1 for k in n)
    faces = []
    # (normal axis, side, in-plane axes a, b with a x b = +/- normal)
    for axis in range(3):
        a, b = [(1, 2), (2, 0), (0, 1)][axis]
        for side in (0, shape[axis] - 1):
            ia, ib = np.meshgrid(np.arange(shape[a]), np.arange(shape[b]), indexing="ij")
            idx = np.zeros(ia.shape + (3,), dtype=np.int64)
            idx[..., axis] = side
            idx[..., a] = ia
            idx[..., b] = ib
            flat = np.ravel_multi_index((idx[..., 0], idx[..., 1], idx[..., 2]), shape)
            q00, q10 = flat[:-1, :-1], flat[1:, :-1]
            q11, q01 = flat[1:, 1:], flat[:-1, 1:]
            t1 = np.stack([q00, q10, q11], axis=-1).reshape(-1, 3)
            t2 = np.stack([q00, q11, q01], axis=-1).reshape(-1, 3)
            tri = np.concatenate([t1, t2])
            if side == 0:
                tri = tri[:, ::-1]
            faces.append(tri)
    tri = np.concatenate(faces)
    used, inverse = np.unique(tri, return_inverse=True)
    i, j, k = np.unravel_index(used, shape)
    verts = np.stack(
        [
            (i / n[0] - 0.5) * size[0],
            (j / n[1] - 0.5) * size[1],
            (k / n[2]) * size[2],
        ],
        axis=1,
    )
    return verts, inverse.reshape(-1, 3).astype(np.int32)


def revolve(radius_m: np.ndarray, z_m: np.ndarray, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution of a profile about the z-axis.

    Parameters
    ----------
    radius_m, z_m : (P,) float
        The profile from one pole to the other; a radius of 0 closes the end.
        Walk it so that the outside lies to the right of the direction of
        travel in the (r, z) half-plane (up the outside, down the inside).
    segments : int
        Divisions of the full turn.

    Returns
    -------
    vertices : (P * segments, 3) float64
    triangles : (M, 3) int32, outward-facing for a profile walked as described
    """
    r = np.asarray(radius_m, dtype=np.float64)
    z = np.asarray(z_m, dtype=np.float64)
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    verts = np.stack(
        [r[:, None] * np.cos(phi)[None], r[:, None] * np.sin(phi)[None],
         np.broadcast_to(z[:, None], (len(r), segments))],
        axis=-1,
    ).reshape(-1, 3)
    p = np.arange(len(r) - 1)[:, None]
    s = np.arange(segments)[None, :]
    s1 = (s + 1) % segments
    a = p * segments + s
    b = p * segments + s1
    c = (p + 1) * segments + s1
    d = (p + 1) * segments + s
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, tri.astype(np.int32)


def heightfield_sheet(
    height_m: np.ndarray, spacing_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """An open sheet z = height[i, j] on a regular grid centred at the origin, normals up.

    Parameters
    ----------
    height_m : (R, C) float64, metres
    spacing_m : float
        Grid spacing in x (columns) and y (rows).
    """
    rows, cols = height_m.shape
    y, x = np.meshgrid(
        (np.arange(rows) - (rows - 1) / 2) * spacing_m,
        (np.arange(cols) - (cols - 1) / 2) * spacing_m,
        indexing="ij",
    )
    verts = np.stack([x, y, height_m], axis=-1).reshape(-1, 3)
    idx = np.arange(rows * cols).reshape(rows, cols)
    q00, q01 = idx[:-1, :-1], idx[:-1, 1:]
    q11, q10 = idx[1:, 1:], idx[1:, :-1]
    tri = np.concatenate(
        [np.stack([q00, q01, q11], -1).reshape(-1, 3), np.stack([q00, q11, q10], -1).reshape(-1, 3)]
    )
    return verts, tri.astype(np.int32)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(V, 3) float64 area-weighted unit vertex normals."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    fn = np.cross(b - a, c - a)
    vn = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(vn, triangles[:, i], fn)
    length = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, length, out=np.zeros_like(vn), where=length > 0)


def rotation_about(axis: np.ndarray, angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation matrices about ``axis`` (normalised here) by ``angle_rad`` (right-handed).

    (3, 3) float64 for a scalar angle, (..., 3, 3) for an array of angles;
    scipy's :class:`~scipy.spatial.transform.Rotation` does the work.
    """
    from scipy.spatial.transform import Rotation

    k = np.asarray(axis, dtype=np.float64).reshape(3)
    k = k / np.linalg.norm(k)
    angle = np.asarray(angle_rad, dtype=np.float64)
    mats = Rotation.from_rotvec(angle.reshape(-1, 1) * k).as_matrix()
    return mats.reshape(angle.shape + (3, 3))
