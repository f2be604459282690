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

An object may be marked ``material="transparent"`` (clear PET: the sensor
sees the surface behind it over most of its silhouette, with holes, a few
returns from its own surface and mixed depths) or ``"specular"`` (holes and
noisy patches where it reflects the scene's light into the camera), as
:class:`~geosuction.synth.camera.MaterialModel` describes. Its mask stays its
true silhouette, and ``truth["depth_ref"]`` (and ``Frame.depth_ref_m`` on such
scenes) keeps the depth of its real front surface, the surface a cup meets.
Objects are ``"opaque"`` by default, and scenes of opaque objects render as
before the materials existed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..frame import Frame, Intrinsics
from .camera import (
    DepthNoiseModel,
    apply_depth_noise,
    d455_intrinsics,
    see_through_depth,
    shade_rgb,
    specular_depth,
)
from .cartons import LEVELS, CartonSpec, make_carton, make_distractor, rest_on_conveyor
from .mesh import Mesh, rotation_about, vertex_normals

__all__ = [
    "DEFAULT_LIGHT_M",
    "MATERIALS",
    "CleanRender",
    "Scene",
    "SceneObject",
    "camera_pose",
    "compose_scene",
    "look_at_pose",
    "noisy_frame",
    "render_clean",
    "render_scene",
    "sensed_depth",
    "single_carton_scene",
]

#: Belt colour (dark grey rubber) and its size, metres.
BELT_ALBEDO = (0.16, 0.17, 0.18)
BELT_SIZE_M = 1.6
#: Surface materials of scene objects (see :class:`~geosuction.synth.camera.MaterialModel`).
MATERIALS = ("opaque", "transparent", "specular")
#: The light a scene uses when it names none: 1.5 m above the support's origin (world, metres).
DEFAULT_LIGHT_M = (0.0, 0.0, 1.5)
#: The colour image saturates within this angle of the mirror direction on specular objects, degrees.
HIGHLIGHT_RGB_DEG = 8.0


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
    material : {"opaque", "transparent", "specular"}
        How the depth sensor sees it (:data:`MATERIALS`); ``"opaque"`` keeps
        the sensor model's dark/specular dropout blobs (``spec.specular``).
    """

    mesh: Mesh
    spec: CartonSpec
    com_m: np.ndarray
    material: str = "opaque"

    def __post_init__(self) -> None:
        if self.material not in MATERIALS:
            raise ValueError(f"material must be one of {MATERIALS}, got {self.material!r}")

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
    given none; ``light_m`` the point light (world, metres) that specular
    objects reflect.
    """

    objects: tuple[SceneObject, ...]
    cam2world: np.ndarray
    intrinsics: Intrinsics
    seed: Any = None
    meta: dict = field(default_factory=dict)
    support: Mesh | None = None
    noise: DepthNoiseModel | None = None
    light_m: tuple[float, float, float] | None = None

    @property
    def light_position_m(self) -> np.ndarray:
        """(3,) float64, world metres: the point light specular objects reflect (:data:`DEFAULT_LIGHT_M` if unset)."""
        return np.asarray(self.light_m if self.light_m is not None else DEFAULT_LIGHT_M, dtype=np.float64)

    def indices(self, material: str) -> list[int]:
        """Indices of the objects of ``material``."""
        if material not in MATERIALS:
            raise ValueError(f"material must be one of {MATERIALS}, got {material!r}")
        return [i for i, o in enumerate(self.objects) if o.material == material]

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

    g = round(2 * half / cell)
    grid = np.zeros((g, g), np.uint8)
    pts = np.round((mesh.vertices[:, :2] + half) / cell).astype(np.int32)
    hull = cv2.convexHull(pts)
    cv2.fillConvexPoly(grid, hull, 1)
    return grid.astype(bool)


#: The placement grid: 5 mm cells over the 1.6 m support.
GRID_CELL_M = 0.005
GRID_N = round(BELT_SIZE_M / GRID_CELL_M)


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


def _check_composition(n_cartons: int, n_distractors: int, levels: tuple[int, ...] | None,
                       spread: float) -> None:
    """Raise ValueError naming the first bad argument of :func:`compose_scene`."""
    if n_cartons < 0 or n_distractors < 0:
        raise ValueError(f"n_cartons and n_distractors must be >= 0, got {n_cartons}, {n_distractors}")
    if levels is not None and len(levels) != n_cartons:
        raise ValueError(f"levels has {len(levels)} entries for {n_cartons} cartons")
    if levels is not None and any(lv not in LEVELS for lv in levels):
        raise ValueError(f"levels must be 1, 2 or 3, got {levels}")
    if not 0 < spread <= 1:
        raise ValueError(f"spread must be in (0, 1], got {spread}")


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
    _check_composition(n_cartons, n_distractors, levels, spread)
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
        What the colour camera sees; on a transparent object, 0.25 of its own
        colour and 0.75 of the surface behind it.
    dropout : (H, W) bool, pixels prone to depth holes (dark, specular; opaque-material objects only)
    specular : (H, W) bool
    behind_depth_m : (H, W) float32, metres, or None
        Depth of the first surface that is not a transparent object (inf where
        none); equal to ``depth_m`` off transparent objects. None when no
        transparent object is in view.
    behind_incidence_cos : (H, W) float32 or None
        As ``incidence_cos``, for that surface.
    transparent : (H, W) int32 or None
        The transparent object each pixel sees first (object index), -1 elsewhere.
    highlight_deg : (H, W) float32, degrees, or None
        On specular-material objects, the angle between the (interpolated)
        surface normal and the half-vector of the directions to the camera and
        to the scene's light; 180 elsewhere. None when no specular object is in view.
    """

    depth_m: np.ndarray
    index: np.ndarray
    incidence_cos: np.ndarray
    albedo: np.ndarray
    dropout: np.ndarray
    specular: np.ndarray
    behind_depth_m: np.ndarray | None = None
    behind_incidence_cos: np.ndarray | None = None
    transparent: np.ndarray | None = None
    highlight_deg: np.ndarray | None = None


def _surface_albedo(meshes: list[Mesh], ans: dict[str, np.ndarray], cols: np.ndarray,
                    rows: np.ndarray) -> np.ndarray:
    """(N, 3) float32 albedo of N ray hits (``ans`` flat), the belt's fabric texture included."""
    index = ans["index"]
    albedo = np.zeros(index.shape + (3,), np.float32)
    for i, m in enumerate(meshes):
        sel = index == i
        if not sel.any():
            continue
        tri = m.triangles[ans["triangle"][sel]]
        uv = ans["uv"][sel]
        w0 = 1 - uv[:, 0] - uv[:, 1]
        col = (w0[:, None] * m.colors[tri[:, 0]] + uv[:, 0:1] * m.colors[tri[:, 1]]
               + uv[:, 1:2] * m.colors[tri[:, 2]])
        albedo[sel] = col
    # belt texture: faint fabric noise so the RGB is not flat
    belt = index == 0
    albedo[belt] *= (1 + 0.06 * np.sin(cols[belt] * 0.9) * np.sin(rows[belt] * 0.7))[:, None]
    return albedo


def _incidence(rays: np.ndarray, normal: np.ndarray) -> np.ndarray:
    d = rays[..., 3:]
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.abs(np.einsum("...c,...c->...", dn, normal)).astype(np.float32)


def _highlight_deg(scene: Scene, meshes: list[Mesh], rays: np.ndarray, ans: dict[str, np.ndarray],
                   objects: list[int]) -> np.ndarray:
    """(H, W) float32 degrees between the normal and the camera/light half-vector on ``objects``; 180 elsewhere."""
    out = np.full(ans["index"].shape, 180.0, np.float32)
    light = scene.light_position_m
    for k in objects:
        sel = ans["index"] == k + 1
        if not sel.any():
            continue
        m = meshes[k + 1]
        vn = vertex_normals(m.vertices, m.triangles)
        tri = m.triangles[ans["triangle"][sel]]
        uv = ans["uv"][sel].astype(np.float64)
        n = ((1 - uv[:, 0] - uv[:, 1])[:, None] * vn[tri[:, 0]] + uv[:, 0:1] * vn[tri[:, 1]]
             + uv[:, 1:2] * vn[tri[:, 2]])
        r = rays[sel].astype(np.float64)
        p = r[:, :3] + ans["t_hit"][sel][:, None] * r[:, 3:]
        to_cam = r[:, :3] - p
        to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
        to_light = light - p
        to_light /= np.linalg.norm(to_light, axis=1, keepdims=True)
        half = to_cam + to_light
        half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-12)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        n *= np.where(np.einsum("ij,ij->i", n, to_cam) < 0, -1.0, 1.0)[:, None]  # the side facing the camera
        out[sel] = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, half), -1, 1)))
    return out


def render_clean(scene: Scene, noise: DepthNoiseModel | None = None) -> CleanRender:
    """Ray-cast every pixel once with Open3D's ``RaycastingScene`` (twice where a transparent object is seen)."""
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
    inc = _incidence(rays, ans["normal"])
    yy, xx = np.mgrid[: K.height, : K.width]
    albedo = _surface_albedo(meshes, ans, xx, yy)
    specular = np.zeros(depth.shape, bool)
    for i in range(1, len(meshes)):
        if scene.objects[i - 1].spec.specular:
            specular[ans["index"] == i] = True
    dark = albedo.mean(axis=-1) < noise.dark_albedo
    dropout = (specular | dark) & hit & (ans["index"] > 0)
    special = [i for i, o in enumerate(scene.objects) if o.material != "opaque"]
    if not special:
        return CleanRender(depth, ans["index"], inc, albedo, dropout, specular)
    obj = ans["index"] - 1
    dropout &= ~np.isin(obj, special)  # the material model replaces the dropout blobs there
    behind = behind_inc = transparent = highlight = None
    see_through = scene.indices("transparent")
    if np.isin(obj, see_through).any():
        transparent = np.where(np.isin(obj, see_through), obj, -1).astype(np.int32)
        sel = transparent >= 0
        back = MeshRaycaster(scene.meshes(exclude=set(see_through))).cast_rays(rays[sel])
        behind = depth.copy()
        behind[sel] = np.where(back["index"] >= 0, back["t_hit"], np.inf)
        behind_inc = inc.copy()
        behind_inc[sel] = _incidence(rays[sel], back["normal"])
        albedo[sel] = 0.25 * albedo[sel] + 0.75 * _surface_albedo(meshes, back, xx[sel], yy[sel])
    shiny = scene.indices("specular")
    if np.isin(obj, shiny).any():
        highlight = _highlight_deg(scene, meshes, rays, ans, shiny)
    return CleanRender(depth, ans["index"], inc, albedo, dropout, specular, behind, behind_inc,
                       transparent, highlight)


def sensed_depth(scene: Scene, clean: CleanRender, noise: DepthNoiseModel | None = None, *,
                 rng=None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The surface the depth sensor measures, before its noise: see-through and specular objects applied.

    Parameters
    ----------
    scene : Scene
    clean : CleanRender
    noise : DepthNoiseModel, optional
        Its ``materials`` decide; default: the scene's sensor, else the D455 model.
    rng : seed or Generator
        Drawn from only when a transparent or specular object is in view.

    Returns
    -------
    depth_m : (H, W) float32, metres, inf where nothing is measured
    incidence_cos : (H, W) float32, of the surface measured
    exempt : (H, W) bool or None
        The transparent objects' pixels, whose fractions were measured after
        everything the sensor does (``exempt`` of :func:`~geosuction.synth.camera.apply_depth_noise`).
    """
    noise = noise or scene.noise or DepthNoiseModel()
    materials = noise.materials
    depth, inc = clean.depth_m, clean.incidence_cos
    exempt = None
    if clean.transparent is not None and clean.behind_depth_m is not None and materials.see_through:
        exempt = clean.transparent >= 0
        rng = np.random.default_rng(rng)
        depth = see_through_depth(depth, clean.behind_depth_m, clean.transparent, scene.intrinsics,
                                  materials, rng=rng)
        behind_inc = clean.behind_incidence_cos if clean.behind_incidence_cos is not None else inc
        inc = np.where((clean.transparent >= 0) & (depth == clean.behind_depth_m), behind_inc, inc)
    if clean.highlight_deg is not None and materials.specular:
        rng = np.random.default_rng(rng)
        depth = specular_depth(depth, clean.highlight_deg, materials, rng=rng)
    return depth, inc, exempt


def noisy_frame(scene: Scene, clean: CleanRender, *, noise: DepthNoiseModel | None = None,
                carton_masks: bool = True, min_visible_px: int = 1, mask_objects=None,
                rng=None) -> tuple[Frame, dict]:
    """One sensor frame of a rendered scene: noisy depth, RGB, masks, ground truth.

    Parameters
    ----------
    scene : Scene
    clean : CleanRender
        From :func:`render_clean` (render once, sample many noisy frames).
    noise : DepthNoiseModel, optional
        Default: the scene's sensor (``scene.noise``), else the D455 model.
    carton_masks : bool
        Put the visible objects' masks in ``frame.masks``, as a detector
        prompted for them would; False leaves masks None (the pipeline then
        segments offline).
    min_visible_px : int
        Objects with fewer visible pixels get no mask (they count as present but hidden).
    mask_objects : sequence of int, optional
        The objects that get masks (when visible). Default: the cartons and
        every transparent or specular object. Labels are ``"carton"`` for
        cartons, the object's kind otherwise.
    rng : seed or Generator

    Returns
    -------
    frame : Frame
        ``depth_m`` float32 metres with 0 where invalid; ``cam2base`` = cam2world;
        ``depth_ref_m`` = ``truth["depth_ref"]`` when the scene has a
        transparent or specular object (None otherwise).
    truth : dict
        ``instance`` (H, W) int16 (-1 belt/background, else object index),
        ``depth_clean`` (H, W) float32, ``depth_ref`` (H, W) float32 (the same:
        the true front surface, 0 where nothing is hit), ``depth_behind`` (H, W)
        float32 (the first non-transparent surface, 0 where none),
        ``mask_object`` (N,) int (object of each mask), ``kinds``, ``levels``,
        ``materials``, ``mass_kg``, ``com_cam_m`` (M, 3), ``visible_px`` (M,),
        ``is_carton`` (M,) bool, and ``scene`` (the :class:`Scene`, meshes included).
    """
    rng = np.random.default_rng(rng)
    K = scene.intrinsics
    noise = noise or scene.noise or DepthNoiseModel()
    depth_in, inc_in, exempt = sensed_depth(scene, clean, noise, rng=rng)
    depth = apply_depth_noise(depth_in, inc_in, clean.dropout, K, noise, exempt=exempt, rng=rng)
    hit = clean.index >= 0
    rgb = shade_rgb(clean.albedo, clean.incidence_cos, clean.specular, hit=hit, rng=rng)
    if clean.highlight_deg is not None:
        glare = clean.highlight_deg <= HIGHLIGHT_RGB_DEG
        rgb[glare] = 255
    instance = (clean.index - 1).astype(np.int16)
    instance[instance < 0] = -1
    n = len(scene.objects)
    visible = np.bincount(instance[instance >= 0].ravel(), minlength=n)[:n]
    world2cam = np.linalg.inv(scene.cam2world)
    com = np.array([o.com_m for o in scene.objects]).reshape(-1, 3)
    com_cam = com @ world2cam[:3, :3].T + world2cam[:3, 3]
    mask_object = _masked_objects(scene, mask_objects, visible, min_visible_px)
    masks, labels = _frame_masks(scene, instance, mask_object) if carton_masks else (None, None)
    meta = {"source": "geosuction.synth", "scene_seed": None if scene.seed is None else int(scene.seed),
            "camera": f"synthetic {noise.name}", **scene.meta}
    depth_ref = np.where(np.isfinite(clean.depth_m), clean.depth_m, 0).astype(np.float32)
    behind = clean.behind_depth_m if clean.behind_depth_m is not None else clean.depth_m
    special = any(o.material != "opaque" for o in scene.objects)
    reference: dict[str, Any] = {"depth_ref_m": depth_ref} if special else {}
    frame = Frame(rgb=rgb, depth_m=depth, intrinsics=K, masks=masks, labels=labels,
                  cam2base=scene.cam2world, meta=meta, **reference)
    truth = {
        "instance": instance,
        "depth_clean": depth_ref,
        "depth_ref": depth_ref,
        "depth_behind": np.where(np.isfinite(behind), behind, 0).astype(np.float32),
        "mask_object": np.asarray(mask_object, dtype=np.int32),
        **_object_truth(scene),
        "com_cam_m": com_cam,
        "visible_px": visible.astype(np.int64),
        "is_carton": np.asarray([o.is_carton for o in scene.objects], dtype=bool),
        "scene": scene,
    }
    return frame, truth


def _masked_objects(scene: Scene, mask_objects, visible: np.ndarray, min_visible_px: int) -> list[int]:
    """The objects of :func:`noisy_frame` that get a mask: wanted and visible.

    ``mask_objects`` None wants the cartons and every transparent or specular
    object; ``visible`` (N,) int are the visible pixels of each object.
    """
    n = len(scene.objects)
    if mask_objects is None:
        wanted = [i for i, o in enumerate(scene.objects) if o.is_carton or o.material != "opaque"]
    else:
        wanted = [int(i) for i in mask_objects]
        if any(not 0 <= i < n for i in wanted):
            raise ValueError(f"mask_objects must index the scene's {n} objects, got {list(mask_objects)}")
    return [i for i in wanted if visible[i] >= max(min_visible_px, 1)]


def _frame_masks(scene: Scene, instance: np.ndarray, mask_object: list[int]
                 ) -> tuple[np.ndarray, tuple[str, ...]]:
    """(N, H, W) bool masks of the ``mask_object`` in ``instance`` and their labels."""
    masks = np.stack([instance == i for i in mask_object]) if mask_object else np.zeros((0,) + instance.shape, bool)
    labels = tuple("carton" if scene.objects[i].is_carton else scene.objects[i].spec.kind for i in mask_object)
    return masks, labels


def _object_truth(scene: Scene) -> dict[str, np.ndarray]:
    """Per-object ground truth: ``kinds``, ``levels``, ``materials``, ``mass_kg`` (N,)."""
    return {
        "kinds": np.asarray([o.spec.kind for o in scene.objects], dtype=str),
        "levels": np.asarray([o.spec.level for o in scene.objects], dtype=np.int8),
        "materials": np.asarray([o.material for o in scene.objects], dtype=str),
        "mass_kg": np.asarray([o.spec.mass_kg for o in scene.objects], dtype=np.float64),
    }


def render_scene(scene: Scene, *, noise: DepthNoiseModel | None = None, carton_masks: bool = True,
                 mask_objects=None, rng=None) -> tuple[Frame, dict]:
    """Render ``scene`` once and return one noisy frame and its ground truth (see :func:`noisy_frame`)."""
    clean = render_clean(scene, noise)
    return noisy_frame(scene, clean, noise=noise, carton_masks=carton_masks, mask_objects=mask_objects,
                       rng=rng)
