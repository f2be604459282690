"""The field suite's scenes: what real frames look like where the paper's conveyor view does not.

Real RGB-D frames break the scorer in conditions the paper's set-up (a D455
looking straight down at a belt from 0.65-0.9 m) never shows: oblique
cameras, close range on a high-resolution stream with millimetre depth steps,
tabletops crowded with other objects, and masks from a detector that are a
few pixels off. :func:`field_scene` renders the first three; the fourth is
:mod:`geosuction.synth.mask_errors`.

One target carton (object 0, of the requested level) rests at the origin of
the support plane, with neighbours beside it:

================ ===================================================================
support          ``"conveyor"`` (the dark belt, 0-2 neighbours) or ``"tabletop"``
                 (a light table: wood, laminate or grey, with 1-3 neighbours),
                 equally likely
neighbours       each a carton of a random level (1/2) or a PET bottle, cup or film
                 wrapper (1/2), placed within :data:`NEIGHBOUR_GAP_M` (25 mm) of the
                 target's footprint, overlapping the footprints placed before it by
                 at most 3 %
camera           a D435 (:meth:`DepthNoiseModel.d435`) with depth aligned to colour,
                 1280x720 by default (f ~ 924 px), 1 mm depth unit; the optical axis
                 passes through the target's top surface above its footprint centre;
                 tilt from the support normal uniform in :data:`TILT_DEG` (0-50 deg),
                 azimuth uniform, distance from the camera to that point along the
                 optical axis uniform in :data:`DISTANCE_M` (0.3-0.6 m); the three are
                 drawn again (up to 20 times) until every vertex of the target
                 projects inside the image
================ ===================================================================

:func:`material_scene` (and :func:`material_suite`: many of them, seeded)
puts a see-through bottle or cup, or a specular bottle or carton, in the
target's place, with the same support, neighbours and camera draws.

World frame as in :mod:`geosuction.synth.scene`: the support is z = 0, z up.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np

from ..frame import Intrinsics
from .camera import DepthNoiseModel, d435_intrinsics
from .cartons import LEVELS, make_carton, make_distractor, rest_on_conveyor
from .mesh import rotation_about
from .scene import GRID_N, Scene, look_at_pose, place_object, resting_object, support_square

__all__ = [
    "DISTANCE_M",
    "LIGHT_HEIGHT_M",
    "LIGHT_XY_M",
    "MATERIAL_CASES",
    "NEIGHBOUR_GAP_M",
    "SUPPORTS",
    "TILT_DEG",
    "field_scene",
    "material_scene",
    "material_suite",
]

#: Camera tilt from the support normal, degrees (inclusive range).
TILT_DEG = (0.0, 50.0)
#: Distance from the camera to the target along the optical axis, metres.
DISTANCE_M = (0.3, 0.6)
SUPPORTS = ("conveyor", "tabletop")
#: Largest gap between a neighbour's footprint and the target's, metres.
NEIGHBOUR_GAP_M = 0.025
#: Table surfaces (linear RGB albedo): light wood, white laminate, grey.
TABLE_ALBEDOS = ((0.55, 0.40, 0.26), (0.72, 0.72, 0.68), (0.42, 0.43, 0.45))
#: Targets of :func:`material_scene`: (kind, material).
MATERIAL_CASES = (("bottle", "transparent"), ("cup", "transparent"), ("bottle", "specular"),
                  ("carton", "specular"))
#: The light's position over the support (x and y each, then height), metres.
LIGHT_XY_M = (-0.5, 0.5)
LIGHT_HEIGHT_M = (1.0, 2.0)


def _neighbours(n: int, occupied: np.ndarray, target_half_m: float, rng: np.random.Generator) -> list:
    """Up to ``n`` objects beside the target (whose footprint is ``occupied``, half-extent ``target_half_m``)."""
    import cv2

    from .scene import GRID_CELL_M

    reach = int(np.ceil(NEIGHBOUR_GAP_M / GRID_CELL_M))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1, 2 * reach + 1))
    near_target = cv2.dilate(occupied.astype(np.uint8), kernel).astype(bool)
    ys, xs = np.nonzero(near_target)
    half = 0.5 * GRID_N * GRID_CELL_M
    centre = np.array([xs.mean(), ys.mean()]) * GRID_CELL_M - half
    placed = []
    for _ in range(n):
        what = "carton" if rng.random() < 0.5 else "distractor"
        mesh, spec = resting_object(what, int(rng.integers(1, 4)), rng)
        reach_m = target_half_m + 0.5 * float(np.ptp(mesh.vertices[:, :2], axis=0).max())

        def sample_xy():
            angle = rng.uniform(0, 2 * np.pi)
            return centre + rng.uniform(0.4, 1.1) * reach_m * np.array([np.cos(angle), np.sin(angle)])

        obj = place_object(mesh, spec, occupied, sample_xy, max_overlap=0.03,
                           accept=lambda fp: bool((fp & near_target).any()))
        if obj is not None:
            placed.append(obj)
    return placed


def _aim_point(target_mesh) -> np.ndarray:
    """The target's top surface above the centre of its footprint (a vertical ray cast)."""
    from .raycast import MeshRaycaster

    v = target_mesh.vertices
    cx, cy = 0.5 * (v[:, 0].min() + v[:, 0].max()), 0.5 * (v[:, 1].min() + v[:, 1].max())
    top = v[:, 2].max() + 0.1
    hit = MeshRaycaster([target_mesh]).cast(np.array([[cx, cy, top]]), np.array([[0.0, 0.0, -1.0]]))
    t = float(hit["t_hit"][0])
    return np.array([cx, cy, top - t if np.isfinite(t) else v[:, 2].max()])


def _in_view(vertices: np.ndarray, cam2world: np.ndarray, K: Intrinsics) -> bool:
    w2c = np.linalg.inv(cam2world)
    p = vertices @ w2c[:3, :3].T + w2c[:3, 3]
    if np.any(p[:, 2] <= 0):
        return False
    u = K.fx * p[:, 0] / p[:, 2] + K.cx
    v = K.fy * p[:, 1] / p[:, 2] + K.cy
    return bool(u.min() >= 0 and v.min() >= 0 and u.max() <= K.width - 1 and v.max() <= K.height - 1)


def _surround(target, occupied: np.ndarray, support: str, K: Intrinsics, rng: np.random.Generator):
    """Neighbours, the support's mesh and an oblique camera around ``target`` (the field suite's draws, in order)."""
    n_near = int(rng.integers(1, 4)) if support == "tabletop" else int(rng.integers(0, 3))
    half_m = 0.5 * float(np.ptp(target.mesh.vertices[:, :2], axis=0).max())
    objects = (target, *_neighbours(n_near, occupied, half_m, rng))
    if support == "tabletop":
        plane = support_square(albedo=TABLE_ALBEDOS[int(rng.integers(len(TABLE_ALBEDOS)))])
    else:
        plane = support_square()
    aim = _aim_point(target.mesh)
    for _draw in range(20):
        tilt = np.radians(rng.uniform(*TILT_DEG))
        azimuth = rng.uniform(0, 2 * np.pi)
        distance = rng.uniform(*DISTANCE_M)
        cam2world = look_at_pose(aim, distance, tilt, azimuth)
        in_view = _in_view(target.mesh.vertices, cam2world, K)
        if in_view:
            break
    meta = {"support": support,
            "camera_tilt_deg": float(np.degrees(tilt)), "camera_distance_m": float(distance),
            "camera_azimuth_deg": float(np.degrees(azimuth)), "aim_point_m": aim.tolist(),
            "n_neighbours": len(objects) - 1, "in_view": in_view, "n_skipped_no_room": n_near - len(objects) + 1}
    return objects, plane, cam2world, meta


def field_scene(level: int, *, intrinsics: Intrinsics | None = None, support: str | None = None,
                rng=None) -> Scene:
    """One target carton (object 0) among neighbours, seen obliquely from close range.

    Parameters
    ----------
    level : {1, 2, 3}
        The target's deformation level.
    intrinsics : Intrinsics, optional
        Default: :func:`d435_intrinsics` at 1280x720.
    support : {"conveyor", "tabletop"}, optional
        Default: drawn, equally likely.
    rng : seed or Generator
        The scene is a pure function of it.

    Returns
    -------
    Scene
        With ``noise`` = :meth:`DepthNoiseModel.d435`; ``meta`` holds
        ``support``, ``camera_tilt_deg``, ``camera_distance_m``,
        ``camera_azimuth_deg``, ``aim_point_m`` (world, metres),
        ``n_neighbours`` and ``in_view`` (False when no draw fitted the target in the image).
    """
    if level not in LEVELS:
        raise ValueError(f"level must be 1, 2 or 3, got {level!r}")
    if support is not None and support not in SUPPORTS:
        raise ValueError(f"support must be one of {SUPPORTS}, got {support!r}")
    seed = rng if isinstance(rng, (int, np.integer)) else None
    rng = np.random.default_rng(rng)
    K = intrinsics or d435_intrinsics()
    support = support or SUPPORTS[int(rng.integers(2))]
    mesh, spec = make_carton(level, rng=rng)
    mesh, _ = rest_on_conveyor(mesh, spec, rng=rng)
    occupied = np.zeros((GRID_N,) * 2, bool)
    target = place_object(mesh, spec, occupied, lambda: np.zeros(2), max_overlap=0.0, attempts=1)
    objects, plane, cam2world, meta = _surround(target, occupied, support, K, rng)
    meta = {"generator": "geosuction.synth.field_scene", **meta}
    return Scene(objects, cam2world, K, seed, meta, support=plane, noise=DepthNoiseModel.d435())


def _material_target(kind: str, rng: np.random.Generator):
    """A target of ``kind`` resting at the origin, and whether it stands (a bottle stands or lies, equally likely)."""
    if kind == "carton":
        mesh, spec = make_carton(int(rng.integers(1, 4)), rng=rng)
        return rest_on_conveyor(mesh, spec, rng=rng)[0], spec, False
    mesh, spec = make_distractor(kind, rng=rng)
    if kind == "bottle" and rng.random() < 0.5:  # upright, as the standing ClearGrasp bottles
        T = np.eye(4)
        T[:3, :3] = rotation_about(np.array([0.0, 0.0, 1.0]), rng.uniform(0, 2 * np.pi))
        moved = mesh.transformed(T)
        lo, hi = moved.vertices.min(axis=0), moved.vertices.max(axis=0)
        T[:3, 3] = [-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]]
        return mesh.transformed(T), spec, True
    return rest_on_conveyor(mesh, spec, rng=rng)[0], spec, False


def material_scene(kind: str | None = None, material: str | None = None, *,
                   intrinsics: Intrinsics | None = None, support: str | None = None, rng=None) -> Scene:
    """A see-through or specular target (object 0) among opaque neighbours, drawn as :func:`field_scene` draws.

    The camera, support and neighbours are drawn as in :func:`field_scene`; the
    target is one of :data:`MATERIAL_CASES`: a clear PET bottle (standing or
    lying, equally likely) or cup, marked ``"transparent"``, or a glossy bottle
    or carton (of a random level), marked ``"specular"``. The light that
    specular objects reflect hangs above the support, its x and y uniform in
    :data:`LIGHT_XY_M` and its height in :data:`LIGHT_HEIGHT_M` (assumptions:
    a ceiling lamp over the cell).

    Parameters
    ----------
    kind : {"bottle", "cup", "carton"}, optional
    material : {"transparent", "specular"}, optional
        Default: the case is drawn from :data:`MATERIAL_CASES`, equally likely,
        among those that match what is given.
    intrinsics, support, rng
        As in :func:`field_scene`.

    Returns
    -------
    Scene
        ``noise`` = :meth:`DepthNoiseModel.d435` (its ``materials``:
        :class:`~geosuction.synth.camera.MaterialModel`), ``light_m`` set,
        ``meta`` as :func:`field_scene`'s plus ``target_kind``,
        ``target_material``, ``target_standing`` and ``light_m``. Rendered
        with :func:`~geosuction.synth.scene.render_scene`, the target gets a
        mask (its true silhouette) and ``Frame.depth_ref_m`` its true surface.
    """
    cases = [c for c in MATERIAL_CASES if kind in (None, c[0]) and material in (None, c[1])]
    if not cases:
        raise ValueError(f"no material case for kind={kind!r}, material={material!r}; "
                         f"choose from {MATERIAL_CASES}")
    if support is not None and support not in SUPPORTS:
        raise ValueError(f"support must be one of {SUPPORTS}, got {support!r}")
    seed = rng if isinstance(rng, (int, np.integer)) else None
    rng = np.random.default_rng(rng)
    K = intrinsics or d435_intrinsics()
    kind, material = cases[int(rng.integers(len(cases)))]
    support = support or SUPPORTS[int(rng.integers(2))]
    mesh, spec, standing = _material_target(kind, rng)
    occupied = np.zeros((GRID_N,) * 2, bool)
    placed = place_object(mesh, spec, occupied, lambda: np.zeros(2), max_overlap=0.0, attempts=1)
    if placed is None:  # cannot happen on the empty support; a clear error if it ever does
        raise RuntimeError(f"the {kind} target did not fit on the empty support")
    target = replace(placed, material=material)
    objects, plane, cam2world, meta = _surround(target, occupied, support, K, rng)
    light = (float(rng.uniform(*LIGHT_XY_M)), float(rng.uniform(*LIGHT_XY_M)),
             float(rng.uniform(*LIGHT_HEIGHT_M)))
    meta = {"generator": "geosuction.synth.material_scene", "target_kind": kind, "target_material": material,
            "target_standing": standing, "light_m": list(light), **meta}
    return Scene(objects, cam2world, K, seed, meta, support=plane, noise=DepthNoiseModel.d435(), light_m=light)


def material_suite(n: int, *, seed: int = 0, kind: str | None = None, material: str | None = None,
                   intrinsics: Intrinsics | None = None, support: str | None = None) -> Iterator[Scene]:
    """``n`` seeded :func:`material_scene` cases; case ``k`` is drawn from ``np.random.default_rng([seed, k])``.

    Any case can be rebuilt alone from ``(seed, k)``, so a run at scale can be
    split across workers or resumed. ``kind``, ``material``, ``intrinsics``
    and ``support`` are passed to every case.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    for k in range(n):
        yield material_scene(kind, material, intrinsics=intrinsics, support=support,
                             rng=np.random.default_rng([seed, k]))
