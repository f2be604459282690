"""Scenes of cartons and distractors on a conveyor, rendered to project frames with ground truth.

World frame: the support plane (the conveyor, or a table in the field suite,
:mod:`geosuction.synth.field`) is z = 0 (z up, metres). The camera looks
down from ``camera_height_m`` (0.5-1 m, as the paper's wrist-mounted D455 at its
home pose), optionally tilted by a few degrees. ``Frame.cam2base`` is the
camera pose in this world frame, so a grasp's ``grasp2base`` is in support
coordinates.

Objects are placed by rejection sampling of their footprints on a 5 mm grid:
a new object may overlap the ones already placed by at most
``max_overlap`` of its own footprint, so scenes are intermixed but never
piled deep (the paper's clutter protocol: "heavy occlusion and deep piles
were avoided, with cartons mostly visible from above"). Objects that overlap
a little simply interpenetrate there (no physics); the camera sees the upper
surface of the union.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..frame import Frame, Intrinsics
from .camera import DepthNoiseModel, apply_depth_noise, d455_intrinsics, shade_rgb
from .cartons import LEVELS, CartonSpec, make_carton, make_distractor, rest_on_conveyor
from .mesh import Mesh, rotation_about

__all__ = [
    "CleanRender",
    "Scene",
    "SceneObject",
    "camera_pose",
    "compose_scene",
    "look_at_pose",
    "noisy_frame",
    "render_clean",
    "render_scene",
    "single_carton_scene",
]

#: Belt colour (dark grey rubber) and its size, metres.
BELT_ALBEDO = (0.16, 0.17, 0.18)
BELT_SIZE_M = 1.6


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One object on the belt.

    Attributes
    ----------
    mesh : Mesh
        In world (conveyor) coordinates, metres.
    spec : CartonSpec
        Kind, level, mass.
    com_m : (3,) float64
        Centre of mass in world coordinates (volume centroid for closed
        meshes, liquid assumed spread through the volume; surface centroid for film).
    """

    mesh: Mesh
    spec: CartonSpec
    com_m: np.ndarray

    @property
    def is_carton(self) -> bool:
        return self.spec.is_carton


def support_square(size_m: float = BELT_SIZE_M, albedo=BELT_ALBEDO) -> Mesh:
    """A square support plane at z = 0 centred at the origin (two triangles facing up)."""
    s = size_m / 2
    v = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], dtype=np.float64)
    t = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    c = np.tile(np.array(albedo, dtype=np.float32), (4, 1))
    return Mesh(v, t, c, closed=False)


@dataclass(frozen=True, eq=False)
class Scene:
    """Objects on a support plane (conveyor or table) and the camera looking at them.

    ``belt`` (the support) is mesh index 0 of the ray-casting scene;
    ``objects[i]`` is index ``i + 1``. ``support`` replaces the default dark
    conveyor belt; ``noise`` is the scene's depth sensor (default: the D455
    model), used by :func:`render_clean` and :func:`noisy_frame` when they are
    given none.
    """

    objects: tuple[SceneObject, ...]
    cam2world: np.ndarray
    intrinsics: Intrinsics
    seed: Any = None
    meta: dict = field(default_factory=dict)
    support: Mesh | None = None
    noise: DepthNoiseModel | None = None

    @property
    def belt(self) -> Mesh:
        """The support plane's mesh (the conveyor unless ``support`` is given)."""
        return self.support if self.support is not None else support_square()

    def meshes(self, exclude: set[int] | frozenset[int] = frozenset()) -> list[Mesh]:
        """Belt first, then the objects (those in ``exclude`` replaced by an empty mesh)."""
        empty = Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 3)), closed=False)
        return [self.belt] + [empty if i in exclude else o.mesh for i, o in enumerate(self.objects)]

    @property
    def carton_indices(self) -> list[int]:
        return [i for i, o in enumerate(self.objects) if o.is_carton]


def camera_pose(height_m: float, tilt_rad: float = 0.0, tilt_azimuth_rad: float = 0.0,
                target_xy_m: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """(4, 4) cam2world of a camera ``height_m`` above the belt whose optical axis meets it at ``target_xy_m``.

    Camera x is world x and camera y world -y when untilted (OpenCV: z forward = down).
    """
    target = (float(target_xy_m[0]), float(target_xy_m[1]), 0.0)
    return look_at_pose(target, height_m / np.cos(tilt_rad), tilt_rad, tilt_azimuth_rad)


def look_at_pose(target_m, distance_m: float, tilt_rad: float, azimuth_rad: float = 0.0) -> np.ndarray:
    """(4, 4) cam2world of a camera whose optical axis passes through ``target_m`` at ``distance_m``.

    The optical axis makes the angle ``tilt_rad`` with straight down (-z, the
    support normal reversed): the camera is turned by ``tilt_rad`` about the
    horizontal axis at ``azimuth_rad`` from world x. Untilted, camera x is
    world x and camera y world -y (OpenCV: z forward).
    """
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    if tilt_rad:
        axis = np.array([np.cos(azimuth_rad), np.sin(azimuth_rad), 0.0])
        R = rotation_about(axis, tilt_rad) @ R
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(target_m, dtype=np.float64) - distance_m * R[:, 2]
    return T


def _object(mesh: Mesh, spec: CartonSpec) -> SceneObject:
    _, com = mesh.volume_and_centroid()
    return SceneObject(mesh, spec, com)


def _footprint(mesh: Mesh, cell: float, half: float) -> np.ndarray:
    """(G, G) bool occupancy of the mesh's convex xy footprint on the belt grid."""
    import cv2

    g = int(round(2 * half / cell))
    grid = np.zeros((g, g), np.uint8)
    pts = np.round((mesh.vertices[:, :2] + half) / cell).astype(np.int32)
    hull = cv2.convexHull(pts)
    cv2.fillConvexPoly(grid, hull, 1)
    return grid.astype(bool)


#: The placement grid: 5 mm cells over the 1.6 m support.
GRID_CELL_M = 0.005
GRID_N = int(round(BELT_SIZE_M / GRID_CELL_M))


def resting_object(what: str, level: int, rng: np.random.Generator) -> tuple[Mesh, CartonSpec]:
    """A carton of ``level`` or a random distractor, resting on the support at the origin."""
    if what == "carton":
        mesh, spec = make_carton(level, rng=rng)
    else:
        mesh, spec = make_distractor(rng=rng)
    mesh, _ = rest_on_conveyor(mesh, spec, rng=rng)
    return mesh, spec


def place_object(mesh: Mesh, spec: CartonSpec, occupied: np.ndarray, sample_xy, *, max_overlap: float,
                 inside_xy: tuple[float, float, float, float] | None = None, accept=None,
                 attempts: int = 60) -> SceneObject | None:
    """Rejection-sample a position of a resting object on the support grid.

    Parameters
    ----------
    mesh : Mesh
        Resting at the origin (:func:`rest_on_conveyor`).
    occupied : (GRID_N, GRID_N) bool
        Footprints placed so far; updated in place when the object is placed.
    sample_xy : callable() -> (2,) float, metres
        Draws a candidate centre.
    max_overlap : float
        Largest fraction of the footprint that may overlap ``occupied``.
    inside_xy : (x0, y0, x1, y1), metres, optional
        The object must lie inside this rectangle.
    accept : callable(footprint (G, G) bool) -> bool, optional
        A further condition on the candidate footprint.

    Returns
    -------
    SceneObject, or None when no candidate passed in ``attempts`` draws.
    """
    half = BELT_SIZE_M / 2
    for _attempt in range(attempts):
        T = np.eye(4)
        T[:2, 3] = sample_xy()
        cand = mesh.transformed(T)
        lo, hi = cand.vertices.min(0), cand.vertices.max(0)
        if inside_xy is not None and (lo[0] < inside_xy[0] or lo[1] < inside_xy[1]
                                      or hi[0] > inside_xy[2] or hi[1] > inside_xy[3]):
            continue
        fp = _footprint(cand, GRID_CELL_M, half)
        area = fp.sum()
        if area == 0 or (fp & occupied).sum() > max_overlap * area:
            continue
        if accept is not None and not accept(fp):
            continue
        occupied |= fp
        return _object(cand, spec)
    return None


def _visible_extent(intrinsics: Intrinsics, height_m: float, margin: float = 0.85) -> tuple[float, float]:
    """Half-extents (x, y) in metres of the belt area seen from ``height_m``."""
    hx = margin * height_m * (intrinsics.width / 2) / intrinsics.fx
    hy = margin * height_m * (intrinsics.height / 2) / intrinsics.fy
    return hx, hy


def compose_scene(
    n_cartons: int,
    n_distractors: int = 0,
    *,
    levels: tuple[int, ...] | None = None,
    intrinsics: Intrinsics | None = None,
    camera_height_m: float | None = None,
    max_tilt_deg: float = 3.0,
    max_overlap: float = 0.08,
    spread: float = 1.0,
    rng=None,
) -> Scene:
    """Cartons and distractors intermixed on a conveyor.

    Parameters
    ----------
    n_cartons : int, >= 0
    n_distractors : int, >= 0
    levels : tuple of int, optional
        Deformation level of each carton (length ``n_cartons``); random 1-3 when None.
    intrinsics : Intrinsics, optional
        Default: D455 at 848x480.
    camera_height_m : float, optional
        Default: uniform in [0.65, 0.9] m, so that the top of a standing 1 l
        gable-top carton (0.235 m) stays beyond the D455's minimum depth (0.4 m).
    max_tilt_deg : float
        Largest camera tilt from straight down.
    max_overlap : float
        Largest fraction of an object's footprint that may overlap objects placed before it.
    spread : float in (0, 1]
        Fraction of the visible belt area objects are placed in.
    rng : seed or Generator
        The scene is a pure function of it.

    Returns
    -------
    Scene
    """
    if n_cartons < 0 or n_distractors < 0:
        raise ValueError(f"n_cartons and n_distractors must be >= 0, got {n_cartons}, {n_distractors}")
    if levels is not None and len(levels) != n_cartons:
        raise ValueError(f"levels has {len(levels)} entries for {n_cartons} cartons")
    if levels is not None and any(lv not in LEVELS for lv in levels):
        raise ValueError(f"levels must be 1, 2 or 3, got {levels}")
    if not 0 < spread <= 1:
        raise ValueError(f"spread must be in (0, 1], got {spread}")
    seed = rng if isinstance(rng, (int, np.integer)) else None
    rng = np.random.default_rng(rng)
    K = intrinsics or d455_intrinsics()
    height = float(camera_height_m if camera_height_m is not None else rng.uniform(0.65, 0.9))
    tilt = np.radians(rng.uniform(0, max_tilt_deg))
    cam2world = camera_pose(height, tilt, rng.uniform(0, 2 * np.pi))
    vx, vy = _visible_extent(K, height)  # objects must lie inside this
    hx, hy = vx * spread, vy * spread  # their centres are drawn inside this
    if levels is None:
        levels = tuple(int(x) for x in rng.integers(1, 4, n_cartons))
    kinds = [("carton", lv) for lv in levels] + [("distractor", 0)] * n_distractors
    order = rng.permutation(len(kinds))
    occupied = np.zeros((GRID_N,) * 2, bool)
    placed: list[tuple[int, SceneObject]] = []
    skipped = 0
    inside = (-vx, -vy, vx, vy)
    for idx in order:
        mesh, spec = resting_object(*kinds[idx], rng)
        obj = place_object(mesh, spec, occupied, lambda: rng.uniform([-hx, -hy], [hx, hy]),
                           max_overlap=max_overlap, inside_xy=inside)
        if obj is None:
            skipped += 1
        else:
            placed.append((int(idx), obj))
    placed.sort(key=lambda p: p[0])
    objects = tuple(o for _, o in placed)
    meta = {
        "generator": "geosuction.synth.compose_scene",
        "n_cartons_requested": int(n_cartons),
        "n_distractors_requested": int(n_distractors),
        "n_skipped_no_room": int(skipped),
        "camera_height_m": height,
        "camera_tilt_deg": float(np.degrees(tilt)),
    }
    return Scene(objects, cam2world, K, seed, meta)


def single_carton_scene(level: int, *, intrinsics: Intrinsics | None = None,
                        camera_height_m: float | None = None, rng=None) -> Scene:
    """One carton at ``level`` on an empty belt near the image centre (Experiments 1-2).

    Raises ``RuntimeError`` if the carton could not be placed in view (it always
    fits at the default heights; a very low camera may not see a 1 l carton whole).
    """
    scene = compose_scene(1, 0, levels=(level,), intrinsics=intrinsics,
                          camera_height_m=camera_height_m, spread=0.35, rng=rng)
    if len(scene.objects) != 1:
        raise RuntimeError("the carton did not fit in the camera's view; raise camera_height_m")
    return scene


@dataclass(frozen=True, eq=False)
class CleanRender:
    """The ideal render of a scene, before the sensor model.

    Attributes
    ----------
    depth_m : (H, W) float32, metres, inf where nothing is hit
    index : (H, W) int32, -1 nothing, 0 belt, i + 1 object i
    incidence_cos : (H, W) float32, |cos| between the ray and the surface normal
    albedo : (H, W, 3) float32
    dropout : (H, W) bool, pixels prone to depth holes (dark, specular)
    specular : (H, W) bool
    """

    depth_m: np.ndarray
    index: np.ndarray
    incidence_cos: np.ndarray
    albedo: np.ndarray
    dropout: np.ndarray
    specular: np.ndarray


def render_clean(scene: Scene, noise: DepthNoiseModel | None = None) -> CleanRender:
    """Ray-cast every pixel once with Open3D's ``RaycastingScene``."""
    from .raycast import MeshRaycaster

    noise = noise or scene.noise or DepthNoiseModel()
    K = scene.intrinsics
    meshes = scene.meshes()
    caster = MeshRaycaster(meshes)
    world2cam = np.linalg.inv(scene.cam2world)
    rays = caster.pinhole_rays(K.K, world2cam, K.width, K.height)
    ans = caster.cast_rays(rays)
    hit = ans["index"] >= 0
    depth = np.where(hit, ans["t_hit"], np.inf).astype(np.float32)
    d = rays[..., 3:]
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    inc = np.abs(np.einsum("hwc,hwc->hw", dn, ans["normal"])).astype(np.float32)
    albedo = np.zeros(depth.shape + (3,), np.float32)
    specular = np.zeros(depth.shape, bool)
    for i, m in enumerate(meshes):
        sel = ans["index"] == i
        if not sel.any():
            continue
        tri = m.triangles[ans["triangle"][sel]]
        uv = ans["uv"][sel]
        w0 = 1 - uv[:, 0] - uv[:, 1]
        col = (w0[:, None] * m.colors[tri[:, 0]] + uv[:, 0:1] * m.colors[tri[:, 1]]
               + uv[:, 1:2] * m.colors[tri[:, 2]])
        albedo[sel] = col
        if i > 0 and scene.objects[i - 1].spec.specular:
            specular[sel] = True
    # belt texture: faint fabric noise so the RGB is not flat
    yy, xx = np.mgrid[: K.height, : K.width]
    belt = ans["index"] == 0
    albedo[belt] *= (1 + 0.06 * np.sin(xx[belt] * 0.9) * np.sin(yy[belt] * 0.7))[:, None]
    dark = albedo.mean(axis=-1) < noise.dark_albedo
    dropout = (specular | dark) & hit & (ans["index"] > 0)
    return CleanRender(depth, ans["index"], inc, albedo, dropout, specular)


def noisy_frame(scene: Scene, clean: CleanRender, *, noise: DepthNoiseModel | None = None,
                carton_masks: bool = True, min_visible_px: int = 1, rng=None) -> tuple[Frame, dict]:
    """One sensor frame of a rendered scene: noisy depth, RGB, masks, ground truth.

    Parameters
    ----------
    scene : Scene
    clean : CleanRender
        From :func:`render_clean` (render once, sample many noisy frames).
    noise : DepthNoiseModel, optional
        Default: the scene's sensor (``scene.noise``), else the D455 model.
    carton_masks : bool
        Put the visible cartons' masks in ``frame.masks`` (labels ``"carton"``),
        as a detector prompted for cartons would; False leaves masks None (the
        pipeline then segments offline).
    min_visible_px : int
        Cartons with fewer visible pixels get no mask (they count as present but hidden).
    rng : seed or Generator

    Returns
    -------
    frame : Frame
        ``depth_m`` float32 metres with 0 where invalid; ``cam2base`` = cam2world.
    truth : dict
        ``instance`` (H, W) int16 (-1 belt/background, else object index),
        ``depth_clean`` (H, W) float32, ``mask_object`` (N,) int (object of each mask),
        ``kinds``, ``levels``, ``mass_kg``, ``com_cam_m`` (M, 3), ``visible_px`` (M,),
        ``is_carton`` (M,) bool, and ``scene`` (the :class:`Scene`, meshes included).
    """
    rng = np.random.default_rng(rng)
    K = scene.intrinsics
    noise = noise or scene.noise or DepthNoiseModel()
    depth = apply_depth_noise(clean.depth_m, clean.incidence_cos, clean.dropout, K, noise, rng=rng)
    hit = clean.index >= 0
    rgb = shade_rgb(clean.albedo, clean.incidence_cos, clean.specular, hit=hit, rng=rng)
    instance = (clean.index - 1).astype(np.int16)
    instance[instance < 0] = -1
    n = len(scene.objects)
    visible = np.bincount(instance[instance >= 0].ravel(), minlength=n)[:n]
    world2cam = np.linalg.inv(scene.cam2world)
    com = np.array([o.com_m for o in scene.objects]).reshape(-1, 3)
    com_cam = com @ world2cam[:3, :3].T + world2cam[:3, 3]
    mask_object = [i for i in scene.carton_indices if visible[i] >= max(min_visible_px, 1)]
    masks = None
    labels = None
    if carton_masks:
        masks = np.stack([instance == i for i in mask_object]) if mask_object else np.zeros((0,) + depth.shape, bool)
        labels = ("carton",) * len(mask_object)
    meta = {"source": "geosuction.synth", "scene_seed": None if scene.seed is None else int(scene.seed),
            "camera": f"synthetic {noise.name}", **scene.meta}
    frame = Frame(rgb=rgb, depth_m=depth, intrinsics=K, masks=masks, labels=labels,
                  cam2base=scene.cam2world, meta=meta)
    truth = {
        "instance": instance,
        "depth_clean": np.where(np.isfinite(clean.depth_m), clean.depth_m, 0).astype(np.float32),
        "mask_object": np.asarray(mask_object, dtype=np.int32),
        "kinds": np.asarray([o.spec.kind for o in scene.objects], dtype=str),
        "levels": np.asarray([o.spec.level for o in scene.objects], dtype=np.int8),
        "mass_kg": np.asarray([o.spec.mass_kg for o in scene.objects], dtype=np.float64),
        "com_cam_m": com_cam,
        "visible_px": visible.astype(np.int64),
        "is_carton": np.asarray([o.is_carton for o in scene.objects], dtype=bool),
        "scene": scene,
    }
    return frame, truth


def render_scene(scene: Scene, *, noise: DepthNoiseModel | None = None, carton_masks: bool = True,
                 rng=None) -> tuple[Frame, dict]:
    """Render ``scene`` once and return one noisy frame and its ground truth."""
    clean = render_clean(scene, noise)
    return noisy_frame(scene, clean, noise=noise, carton_masks=carton_masks, rng=rng)
