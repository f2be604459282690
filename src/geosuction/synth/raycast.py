"""Thin wrapper over Open3D's ``RaycastingScene`` (the only place that imports open3d).

``open3d`` is imported when a function here first runs, never at package import.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .mesh import Mesh

__all__ = ["MeshRaycaster", "require_open3d"]


def require_open3d() -> Any:
    """Import and return ``open3d`` or raise a helpful ``ImportError``."""
    try:
        import open3d as o3d
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "geosuction.synth and geosuction.evaluate render with Open3D's RaycastingScene: "
            "pip install 'geosuction[sim]' (on Linux open3d also needs libusb-1.0-0 and libgomp1)"
        ) from exc
    return o3d


class MeshRaycaster:
    """Ray casts against a list of meshes; geometry index ``i`` is ``meshes[i]``.

    Parameters
    ----------
    meshes : list of Mesh
        In one common frame (metres).
    """

    def __init__(self, meshes: list[Mesh]) -> None:
        o3d = require_open3d()
        self._o3d = o3d
        self.meshes = list(meshes)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._id_to_index: dict[int, int] = {}
        for i, m in enumerate(self.meshes):
            if len(m.triangles) == 0:
                continue  # an empty slot keeps the indices of the others
            gid = self._scene.add_triangles(
                o3d.core.Tensor(m.vertices.astype(np.float32)),
                o3d.core.Tensor(m.triangles.astype(np.uint32)),
            )
            self._id_to_index[int(gid)] = i
        lut_size = max(self._id_to_index, default=0) + 1
        self._lut = np.full(lut_size, -1, dtype=np.int32)
        for gid, idx in self._id_to_index.items():
            self._lut[gid] = idx

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> dict[str, np.ndarray]:
        """First hits of rays.

        Parameters
        ----------
        origins, directions : (..., 3) float
            Ray origins and directions (need not be unit; ``t_hit`` is in units
            of the direction's length).

        Returns
        -------
        dict with
            ``t_hit`` (...,) float32 (inf when missed), ``index`` (...,) int32 mesh index
            (-1 when missed), ``triangle`` (...,) int64 (-1 when missed), ``uv`` (..., 2)
            float32 barycentric, ``normal`` (..., 3) float32 face normal of the hit.
        """
        o = np.asarray(origins, dtype=np.float32)
        d = np.asarray(directions, dtype=np.float32)
        o, d = np.broadcast_arrays(o, d)
        rays = np.concatenate([o, d], axis=-1)
        return self.cast_rays(rays)

    def cast_rays(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        """As :meth:`cast` for packed (..., 6) float32 rays ``[ox, oy, oz, dx, dy, dz]``."""
        o3d = self._o3d
        ans = self._scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays, dtype=np.float32)))
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        miss = gid == int(o3d.t.geometry.RaycastingScene.INVALID_ID)
        index = np.where(miss, -1, self._lut[np.where(miss, 0, gid)]).astype(np.int32)
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        prim[miss] = -1
        return {
            "t_hit": ans["t_hit"].numpy(),
            "index": index,
            "triangle": prim,
            "uv": ans["primitive_uvs"].numpy(),
            "normal": ans["primitive_normals"].numpy(),
        }

    def pinhole_rays(self, K: np.ndarray, world2cam: np.ndarray, width: int, height: int) -> np.ndarray:
        """(H, W, 6) float32 rays of a pinhole camera, pixel centres at integer ``(u, v)``.

        Open3D's ``create_rays_pinhole`` puts pixel centres at ``u + 0.5``; the
        project's convention (``docs/conventions.md``) is ``x = (u - cx) / fx``,
        so the principal point is shifted by half a pixel here. Directions have
        unit z in the camera frame, so ``t_hit`` is the depth along the optical axis.
        """
        o3d = self._o3d
        K2 = np.array(K, dtype=np.float64).copy()
        K2[0, 2] += 0.5
        K2[1, 2] += 0.5
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(K2), o3d.core.Tensor(np.asarray(world2cam, dtype=np.float64)),
            int(width), int(height),
        )
        return rays.numpy()
