"""Analytic scenes ray-cast to exact depth: planes, boxes, spheres, cylinders.

Numpy only; used by the tests (known answers), the benchmarks, the fuzzer
(``python -m tools.fuzz``) and the shipped example frame
(``python -m tools.make_example_frame``). A harness beside the package, not in
it: it lives in the source checkout's ``tools/`` and is not installed (0.1.0
shipped it as ``geosuction.analytic``). Every primitive is intersected with the
pixel rays of an :class:`~geosuction.frame.Intrinsics` in the camera frame; the
nearest hit wins.

>>> from geosuction import Intrinsics
>>> K = Intrinsics(500.0, 500.0, 32.0, 24.0, 64, 48)
>>> depth, ids = render([Plane((0, 0, -1), 1.0)], K)
>>> float(depth[0, 0]), int(ids[0, 0])
(1.0, 0)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from geosuction.frame import Frame, Intrinsics

__all__ = [
    "Plane",
    "Box",
    "Sphere",
    "Cylinder",
    "render",
    "rays",
    "make_frame",
    "open_shelf",
    "table_in_room",
    "rotation_matrix",
]


def rotation_matrix(axis, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_rad`` about ``axis`` (scipy's ``Rotation.from_rotvec``)."""
    from scipy.spatial.transform import Rotation

    a = np.asarray(axis, dtype=np.float64)
    return Rotation.from_rotvec(a / np.linalg.norm(a) * float(angle_rad)).as_matrix()


def rays(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) float64 ray directions with unit z: ``((u-cx)/fx, (v-cy)/fy, 1)``."""
    u = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
    d = np.empty((intrinsics.height, intrinsics.width, 3))
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    d[..., 2] = 1.0
    return d


@dataclass(frozen=True)
class Plane:
    """Infinite plane ``normal . p + offset = 0`` (camera frame, metres)."""

    normal: tuple
    offset: float

    def intersect(self, d: np.ndarray) -> np.ndarray:
        n = np.asarray(self.normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        denom = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -self.offset / denom
        return np.where((np.abs(denom) > 1e-12) & (t > 0), t, np.inf)


@dataclass(frozen=True)
class Box:
    """Oriented box: ``center`` (3,), ``size`` (3,) full extents, ``R`` box-to-camera rotation."""

    center: tuple
    size: tuple
    R: np.ndarray = field(default_factory=lambda: np.eye(3))

    def intersect(self, d: np.ndarray) -> np.ndarray:
        R = np.asarray(self.R, dtype=np.float64)
        o = -R.T @ np.asarray(self.center, dtype=np.float64)  # camera origin in box frame
        dl = d @ R  # directions in box frame
        half = 0.5 * np.asarray(self.size, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - o) / dl
            t2 = (half - o) / dl
        tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (tmin <= tmax) & (tmax > 0) & (tmin > 0)
        return np.where(hit, tmin, np.inf)


@dataclass(frozen=True)
class Sphere:
    """Sphere of ``radius`` (m) about ``center`` (3,)."""

    center: tuple
    radius: float

    def intersect(self, d: np.ndarray) -> np.ndarray:
        c = np.asarray(self.center, dtype=np.float64)
        a = np.einsum("...i,...i->...", d, d)
        b = -2.0 * (d @ c)
        cc = c @ c - self.radius**2
        disc = b * b - 4 * a * cc
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)
        return np.where((disc >= 0) & (t > 0), t, np.inf)


@dataclass(frozen=True)
class Cylinder:
    """Capped cylinder: axis along the local z of ``R``, ``radius``, full ``length``."""

    center: tuple
    radius: float
    length: float
    R: np.ndarray = field(default_factory=lambda: np.eye(3))

    def intersect(self, d: np.ndarray) -> np.ndarray:
        R = np.asarray(self.R, dtype=np.float64)
        o = -R.T @ np.asarray(self.center, dtype=np.float64)
        dl = d @ R
        hz = 0.5 * self.length
        a = dl[..., 0] ** 2 + dl[..., 1] ** 2
        b = 2 * (o[0] * dl[..., 0] + o[1] * dl[..., 1])
        c = o[0] ** 2 + o[1] ** 2 - self.radius**2
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            ts = (-b - np.sqrt(disc)) / (2 * a)
            zs = o[2] + ts * dl[..., 2]
            side = np.where((disc >= 0) & (ts > 0) & (np.abs(zs) <= hz), ts, np.inf)
            best = side
            for zc in (-hz, hz):
                tc = (zc - o[2]) / dl[..., 2]
                x = o[0] + tc * dl[..., 0]
                y = o[1] + tc * dl[..., 1]
                cap = np.where((tc > 0) & (x * x + y * y <= self.radius**2), tc, np.inf)
                best = np.minimum(best, cap)
        return best


def render(primitives, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast primitives; returns ``depth (H, W) float32`` metres (0 where nothing
    is hit) and ``ids (H, W) int32``: the index of the visible primitive, -1 for none."""
    d = rays(intrinsics)
    depth = np.full(d.shape[:2], np.inf)
    ids = np.full(d.shape[:2], -1, dtype=np.int32)
    for i, prim in enumerate(primitives):
        t = prim.intersect(d)
        closer = t < depth
        depth[closer] = t[closer]
        ids[closer] = i
    # With unit-z rays the ray parameter is the depth along the optical axis.
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    return depth, ids


def make_frame(
    primitives,
    intrinsics: Intrinsics,
    *,
    object_ids=None,
    noise_m: float = 0.0,
    rng: int | np.random.Generator | None = None,
    labels=None,
) -> Frame:
    """A :class:`Frame` of the rendered primitives with one mask per object id.

    ``object_ids`` (default: every primitive but the first) become instance
    masks; ``noise_m`` adds Gaussian axial depth noise. The RGB is a shaded
    rendering (grey support, a distinct colour per object).
    """
    rng = np.random.default_rng(rng)
    depth, ids = render(primitives, intrinsics)
    if object_ids is None:
        object_ids = list(range(1, len(primitives)))
    if noise_m > 0:
        hit = depth > 0
        depth = depth + np.where(hit, rng.normal(0.0, noise_m, depth.shape), 0.0).astype(np.float32)
    masks = np.stack([ids == i for i in object_ids]) if len(object_ids) else np.zeros(
        (0,) + depth.shape, bool)
    palette = np.array([[200, 70, 60], [60, 160, 200], [230, 190, 60], [120, 200, 90],
                        [190, 110, 210], [240, 140, 60], [90, 110, 220], [200, 200, 200]])
    rgb = np.full(depth.shape + (3,), 90, dtype=np.uint8)
    rgb[ids == 0] = (120, 120, 120)
    for k, i in enumerate(object_ids):
        rgb[ids == i] = palette[k % len(palette)]
    shade = np.clip(1.1 - 0.3 * (depth - depth[depth > 0].min()) / max(np.ptp(depth[depth > 0]), 1e-6),
                    0.5, 1.0) if (depth > 0).any() else 1.0
    rgb = (rgb * np.asarray(shade)[..., None]).astype(np.uint8)
    return Frame(rgb=rgb, depth_m=depth, intrinsics=intrinsics, masks=masks,
                 # the provenance label evaluate.realframes recognises (kept from 0.1.0)
                 labels=labels, meta={"source": "geosuction.analytic"})


def open_shelf(intrinsics: Intrinsics, lean_deg: float = 15.0, pitch_deg: float = 0.0,
               slab_y: float | None = None, book_h: float = 0.15, lift_m: float = 0.0,
               book_t: float = 0.012, book_gap: float = 0.01
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A shelf bin seen from the front (upright camera pitched down by ``pitch_deg``), 0.4 mm
    noise: back wall at 0.75 m, plumb side walls at x = +-0.13 m, a top plate, the shelf's
    frame at 0.4 m (no bottom beam: the floor, which gives no depth, runs out of the view),
    and a book (``book_h`` x 0.2 m, ``book_t`` thick, its top ``book_gap`` from the wall)
    leaning ``lean_deg`` on the left wall (``lift_m`` above the
    floor: held there by nothing), or with ``slab_y`` a 2 cm slab lying on a floor at that
    height instead. Returns ``depth``, ``ids`` (0 the back wall,
    1 the floor, 2-3 the side walls, 4 the top plate, 5 the book or the slab, 6-8 the frame)
    and the camera pose in a base frame with +z up."""
    R = rotation_matrix((1, 0, 0), np.radians(pitch_deg))  # world (y down) to camera
    floor_y = 0.08 if slab_y is None else slab_y
    tilt = np.radians(lean_deg)
    if slab_y is None:
        h = book_h
        thing = Box((-0.13 + book_gap + 0.5 * book_t + 0.5 * h * np.sin(tilt),
                     floor_y - lift_m - 0.5 * h * np.cos(tilt),
                     0.56),
                    (book_t, h, 0.2), rotation_matrix((0, 0, 1), -tilt))
    else:
        thing = Box((0.03, slab_y - 0.01, 0.55), (0.10, 0.02, 0.12))
    top_y, beam_y, beam_h = (0.10, -0.145, 0.15) if slab_y is None else (0.06, -0.115, 0.11)
    world = [Plane((0, 0, -1.0), 0.75), Plane((0, -1.0, 0), floor_y),
             Plane((1.0, 0, 0), 0.13), Plane((-1.0, 0, 0), 0.13), Plane((0, 1.0, 0), top_y),
             thing, Box((0.0, beam_y, 0.40), (0.6, beam_h, 0.04)),
             Box((-0.185, 0.0, 0.40), (0.15, 0.5, 0.04)), Box((0.185, 0.0, 0.40), (0.15, 0.5, 0.04))]
    prims = _rotated(world, R)
    depth, ids = render(prims, intrinsics)
    noise = np.random.default_rng(7).normal(0.0, 0.0004, depth.shape)
    cam2base = np.eye(4)
    cam2base[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]) @ R.T
    return np.where(ids == 1, 0.0, depth + noise).astype(np.float32), ids, cam2base


def table_in_room(intrinsics: Intrinsics, pitch_deg: float = 35.0, table_y: float = 0.5
                  ) -> tuple[np.ndarray, np.ndarray]:
    """A table top ``table_y`` above the room's floor (no legs; 0.5 x 0.4 m, 4 cm thick)
    with two boxes on it, seen by an upright camera 1 m above the floor pitched down by
    ``pitch_deg``, the floor all around it; 0.4 mm noise. Returns ``depth`` and ``ids``
    (0 the floor, 1 the table, 2-3 the boxes)."""
    R = rotation_matrix((1, 0, 0), np.radians(pitch_deg))  # world (y down) to camera
    top = 1.0 - table_y
    world = [Plane((0, -1.0, 0), 1.0), Box((0.0, top + 0.02, 0.75), (0.5, 0.04, 0.4)),
             Box((-0.1, top - 0.04, 0.7), (0.10, 0.08, 0.10)),
             Box((0.1, top - 0.05, 0.82), (0.12, 0.10, 0.08))]
    prims = _rotated(world, R)
    depth, ids = render(prims, intrinsics)
    noise = np.random.default_rng(7).normal(0.0, 0.0004, depth.shape)
    return np.where(depth > 0, depth + noise, 0.0).astype(np.float32), ids


def _rotated(world: list, R: np.ndarray) -> list:
    """The planes and boxes of ``world`` turned by ``R`` about the camera (world to camera)."""
    return [Plane(tuple(R @ np.asarray(p.normal, float)), p.offset) if isinstance(p, Plane)
            else Box(tuple(R @ np.asarray(p.center, float)), p.size, R @ p.R) for p in world]
