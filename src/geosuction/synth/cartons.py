"""Parametric aseptic-carton meshes at the paper's three deformation levels, and distractors.

Cartons are built standing (base on z = 0, long axis +z), deformed in that
local frame, then laid down on the conveyor (:func:`rest_on_conveyor`).

Sizes (outer dimensions of common aseptic packs; rounded, from retailer
product sheets of Tetra Brik Aseptic "Slim"/"Base" and gable-top "Tetra Rex"
packs — close enough for suction, which only sees faces of a few centimetres):

=========== ======= ======================== ==========
kind        volume  width x depth x height   empty mass
=========== ======= ======================== ==========
brick       200 ml  53 x 36 x 105 mm         9 g
brick       250 ml  63 x 41 x 100 mm         10 g
brick       500 ml  65 x 52 x 150 mm         18 g
brick       1000 ml 95 x 64 x 195 mm         30 g
gable       500 ml  70 x 70 x 105 (+30) mm   22 g
gable       1000 ml 70 x 70 x 200 (+35) mm   35 g
=========== ======= ======================== ==========

Empty masses follow the ~25-35 g of a 1 l pack (paperboard ~75 %, PE ~20 %,
aluminium ~5 %) scaled by area. A waste carton may hold residual liquid
(:data:`RESIDUAL_LIQUID_PROB`, up to :data:`RESIDUAL_LIQUID_MAX_FRACTION` of
its volume, water density): this is what makes a carton heavy enough to peel
off a 15 mm cup when gripped far from its centre of mass.

Deformation levels (the paper, Sec. IV-A):

1. undeformed prism;
2. mild folding and surface irregularity: one or two gentle bends, panel
   bulging of a few millimetres, at most one shallow dent;
3. heavily crushed: partial flattening to 25-50 % of the depth, two or three
   sharp creases of 11-34 degrees, two to four dents of 3-10 mm, a sub-millimetre
   wrinkle; the original geometry is largely lost, but (paperboard being stiff)
   between the creases it stays faceted rather than finely crumpled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import Mesh, box_grid, heightfield_sheet, revolve, rotation_about, vertex_normals

__all__ = [
    "CARTON_SIZES",
    "DISTRACTOR_KINDS",
    "LEVELS",
    "RESIDUAL_LIQUID_MAX_FRACTION",
    "RESIDUAL_LIQUID_PROB",
    "CartonSpec",
    "deform",
    "make_carton",
    "make_distractor",
    "rest_on_conveyor",
]

LEVELS = (1, 2, 3)

#: (kind, volume ml, width, depth, body height, roof height, empty mass kg)
CARTON_SIZES = (
    ("brick", 200, 0.053, 0.036, 0.105, 0.0, 0.009),
    ("brick", 250, 0.063, 0.041, 0.100, 0.0, 0.010),
    ("brick", 500, 0.065, 0.052, 0.150, 0.0, 0.018),
    ("brick", 1000, 0.095, 0.064, 0.195, 0.0, 0.030),
    ("gable", 500, 0.070, 0.070, 0.105, 0.030, 0.022),
    ("gable", 1000, 0.070, 0.070, 0.200, 0.035, 0.035),
)

#: Probability that a waste carton still holds some liquid (assumption).
RESIDUAL_LIQUID_PROB = 0.2
#: Largest residual-liquid fraction of the nominal volume (assumption).
RESIDUAL_LIQUID_MAX_FRACTION = 0.25

DISTRACTOR_KINDS = ("bottle", "cup", "film")

#: Mesh grid spacing, metres: fine enough for 3-5 mm creases.
SPACING_M = 0.003

# Print colours of carton brands (linear RGB), and their accent stripes.
_CARTON_PALETTE = np.array(
    [
        [0.85, 0.85, 0.82], [0.10, 0.25, 0.65], [0.70, 0.10, 0.10], [0.15, 0.50, 0.20],
        [0.90, 0.70, 0.10], [0.95, 0.45, 0.10], [0.55, 0.75, 0.90], [0.30, 0.15, 0.45],
    ],
    dtype=np.float32,
)


@dataclass(frozen=True)
class CartonSpec:
    """What a generated carton is.

    Attributes
    ----------
    kind : str
        ``"brick"`` or ``"gable"`` for cartons; ``"bottle"``, ``"cup"``,
        ``"film"`` for distractors.
    level : int
        Deformation level 1-3 (0 for distractors).
    volume_ml : float
        Nominal volume (0 for distractors other than bottles and cups).
    size_m : (float, float, float)
        Undeformed outer width, depth, total height.
    mass_kg : float
        Total mass including residual liquid.
    liquid_kg : float
        Residual liquid mass.
    specular : bool
        Shiny or transparent surface (PET, film): the depth camera drops it.
    """

    kind: str
    level: int
    volume_ml: float
    size_m: tuple[float, float, float]
    mass_kg: float
    liquid_kg: float = 0.0
    specular: bool = False

    @property
    def is_carton(self) -> bool:
        return self.kind in ("brick", "gable")


def _carton_colors(vertices: np.ndarray, size: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per-vertex print: a base colour, a band of accent colour and a darker stripe."""
    base, accent = _CARTON_PALETTE[rng.choice(len(_CARTON_PALETTE), 2, replace=False)]
    z = vertices[:, 2] / max(size[2], 1e-6)
    lo = rng.uniform(0.25, 0.55)
    band = (z > lo) & (z < lo + rng.uniform(0.15, 0.3))
    colors = np.where(band[:, None], accent[None], base[None]).astype(np.float32)
    wave = np.sin(vertices[:, 0] * rng.uniform(40, 120) + vertices[:, 2] * rng.uniform(20, 60))
    colors *= (0.9 + 0.1 * wave)[:, None].astype(np.float32)
    return np.clip(colors, 0, 1)


def _undeformed_carton(kind: str, w: float, d: float, h: float, roof: float) -> np.ndarray:
    """Vertices and triangles of the standing prism (gable top folded into a roof)."""
    verts, tris = box_grid((w, d, h + roof), SPACING_M)
    if roof > 0:
        z = verts[:, 2]
        t = np.clip((z - h) / roof, 0.0, 1.0)
        fin = 0.002  # half thickness of the sealed top fin
        verts[:, 0] = verts[:, 0] * (1 - t) + np.sign(verts[:, 0]) * np.minimum(
            np.abs(verts[:, 0]), fin
        ) * t
    return verts, tris


def _fold(verts: np.ndarray, point: np.ndarray, normal: np.ndarray, axis: np.ndarray,
          angle: float, width: float) -> np.ndarray:
    """Bend the half-space beyond a plane about an axis in it; ``width`` spreads the crease."""
    s = (verts - point) @ normal
    frac = np.clip(s / max(width, 1e-6), 0.0, 1.0)
    R = rotation_about(axis, angle * frac)  # (V, 3, 3)
    return np.einsum("vij,vj->vi", R, verts - point) + point


def _dents(verts: np.ndarray, normals: np.ndarray, centers: np.ndarray, radii: np.ndarray,
           depths: np.ndarray) -> np.ndarray:
    """Push the surface inward along the normals with Gaussian dents."""
    disp = np.zeros(len(verts))
    for c, r, dep in zip(centers, radii, depths):
        d2 = np.sum((verts - c) ** 2, axis=1)
        disp += dep * np.exp(-d2 / (2 * r * r))
    return verts - normals * disp[:, None]


def _noise_field(verts: np.ndarray, wavelength: float, rng: np.random.Generator, terms: int = 12) -> np.ndarray:
    """A smooth random scalar field of unit RMS from random plane waves."""
    k = rng.normal(size=(terms, 3))
    k *= (2 * np.pi / wavelength) / np.linalg.norm(k, axis=1, keepdims=True)
    k *= rng.uniform(0.6, 1.4, size=(terms, 1))
    phase = rng.uniform(0, 2 * np.pi, terms)
    return np.sqrt(2.0 / terms) * np.cos(verts @ k.T + phase).sum(axis=1)


def deform(verts: np.ndarray, tris: np.ndarray, size: np.ndarray, level: int,
           rng: np.random.Generator) -> np.ndarray:
    """Deform a standing carton's vertices to ``level`` (1 returns them unchanged).

    Parameters
    ----------
    verts : (V, 3) float64, metres; tris : (M, 3) int32
    size : (3,) float64, metres — undeformed width, depth, height
    level : 1, 2 or 3
    """
    if level not in LEVELS:
        raise ValueError(f"level must be 1, 2 or 3, got {level!r}")
    v = verts.copy()
    if level == 1:
        return v
    h = size[2]
    centre = np.array([0.0, 0.0, h / 2])
    if level == 2:
        # Gentle bends about horizontal axes across the long side.
        for _ in range(rng.integers(1, 3)):
            z0 = rng.uniform(0.3, 0.7) * h
            axis = np.array([1.0, 0.0, 0.0]) if rng.random() < 0.6 else np.array([0.0, 1.0, 0.0])
            v = _fold(v, np.array([0, 0, z0]), np.array([0, 0, 1.0]), axis,
                      rng.uniform(0.05, 0.2) * rng.choice([-1, 1]), rng.uniform(0.02, 0.05))
        n = vertex_normals(v, tris)
        v = v + n * (rng.uniform(0.001, 0.0025) * _noise_field(v, rng.uniform(0.05, 0.09), rng))[:, None]
        if rng.random() < 0.5:
            n = vertex_normals(v, tris)
            c = v[rng.integers(len(v))][None]
            v = _dents(v, n, c, np.array([rng.uniform(0.01, 0.02)]), np.array([rng.uniform(0.002, 0.005)]))
        return v
    # Level 3: partial flattening along the depth axis, stronger near one end.
    squash = rng.uniform(0.25, 0.5)
    t = np.clip((v[:, 2] / h - rng.uniform(0.0, 0.4)) / 0.6, 0, 1)
    if rng.random() < 0.5:
        t = 1 - t
    fy = 1 - (1 - squash) * t
    v[:, 1] *= fy
    v[:, 0] *= 1 + 0.25 * (1 - fy) * (1 - (2 * v[:, 2] / h - 1) ** 2)
    # Sharp creases along random planes.
    for _ in range(rng.integers(2, 4)):
        normal = rng.normal(size=3)
        normal[2] += 2.0 * rng.choice([-1, 1])
        normal /= np.linalg.norm(normal)
        point = centre + rng.uniform(-0.3, 0.3, 3) * size
        axis = np.cross(normal, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        v = _fold(v, point, normal, axis, rng.uniform(0.2, 0.6) * rng.choice([-1, 1]),
                  rng.uniform(0.002, 0.006))
    # Dents, then a low wrinkle: paperboard is stiff, it facets along creases
    # rather than wrinkling finely, so the wrinkle stays below a millimetre.
    n = vertex_normals(v, tris)
    k = rng.integers(2, 5)
    v = _dents(v, n, v[rng.integers(len(v), size=k)], rng.uniform(0.012, 0.025, k),
               rng.uniform(0.003, 0.010, k))
    n = vertex_normals(v, tris)
    v = v + n * (rng.uniform(0.0004, 0.001) * _noise_field(v, rng.uniform(0.03, 0.06), rng, 16))[:, None]
    return v


def make_carton(level: int, *, kind: str | None = None, volume_ml: float | None = None,
                rng=None) -> tuple[Mesh, CartonSpec]:
    """A carton mesh, standing in its local frame, at a deformation level.

    Parameters
    ----------
    level : 1, 2 or 3
        The paper's deformation level.
    kind : ``"brick"`` or ``"gable"``, optional
        Random when None.
    volume_ml : float, optional
        One of the sizes in :data:`CARTON_SIZES` for that kind; random when None.
    rng : seed or numpy Generator, optional

    Returns
    -------
    mesh : Mesh
        Base on z = 0 before deformation; metres.
    spec : CartonSpec
    """
    rng = np.random.default_rng(rng)
    if level not in LEVELS:
        raise ValueError(f"level must be 1, 2 or 3, got {level!r}")
    if kind is not None and kind not in ("brick", "gable"):
        raise ValueError(f"kind must be 'brick' or 'gable', got {kind!r}")
    options = [s for s in CARTON_SIZES if (kind is None or s[0] == kind)
               and (volume_ml is None or s[1] == volume_ml)]
    if not options:
        raise ValueError(f"no carton of kind {kind!r} and volume_ml {volume_ml!r}; see CARTON_SIZES")
    k, vol, w, d, h, roof, empty = options[rng.integers(len(options))]
    verts, tris = _undeformed_carton(k, w, d, h, roof)
    size = np.array([w, d, h + roof])
    colors = _carton_colors(verts, size, rng)
    verts = deform(verts, tris, size, level, rng)
    liquid = 0.0
    if rng.random() < RESIDUAL_LIQUID_PROB:
        liquid = float(rng.uniform(0.02, RESIDUAL_LIQUID_MAX_FRACTION) * vol * 1e-3)
        if level == 3:
            liquid *= 0.3  # a crushed carton has squeezed most of it out
    spec = CartonSpec(k, level, float(vol), (w, d, h + roof), empty + liquid, liquid)
    return Mesh(verts, tris, colors, True), spec


def make_distractor(kind: str | None = None, *, rng=None) -> tuple[Mesh, CartonSpec]:
    """A packaging-waste distractor: a PET bottle, a cup or a crumpled film wrapper.

    Returned in a local frame; :func:`rest_on_conveyor` lays it down.
    """
    rng = np.random.default_rng(rng)
    if kind is None:
        kind = DISTRACTOR_KINDS[rng.integers(len(DISTRACTOR_KINDS))]
    if kind == "bottle":
        R = rng.uniform(0.028, 0.045)
        L = rng.uniform(0.15, 0.28)
        neck = 0.0135
        r = np.array([0.0, 0.85 * R, R, R, 0.8 * R, neck, neck, 1.2 * neck, 1.2 * neck, 0.0])
        z = np.array([0.0, 0.0, 0.02, 0.65, 0.78, 0.88, 0.92, 0.92, 1.0, 1.0]) * L
        verts, tris = revolve(r, z, 40)
        if rng.random() < 0.5:  # a squashed bottle
            verts[:, 0] *= rng.uniform(0.5, 0.9)
        tint = rng.choice([0, 1, 2])
        col = np.array([[0.75, 0.85, 0.9], [0.3, 0.6, 0.35], [0.35, 0.5, 0.8]][tint], dtype=np.float32)
        colors = np.broadcast_to(col, verts.shape).copy()
        cap = verts[:, 2] > 0.96 * L
        colors[cap] = np.array([0.8, 0.1, 0.1] if rng.random() < 0.5 else [0.1, 0.3, 0.8])
        spec = CartonSpec("bottle", 0, 0.0, (2 * R, 2 * R, L), float(rng.uniform(0.02, 0.04)),
                          specular=True)
        return Mesh(verts, tris, colors, True), spec
    if kind == "cup":
        rb, rt, H, t = rng.uniform(0.022, 0.03), rng.uniform(0.033, 0.045), rng.uniform(0.07, 0.11), 0.002
        # walk: bottom centre -> out along bottom -> up the outside -> rim -> down inside -> centre
        rr = np.concatenate([np.linspace(0, rb, 4), np.linspace(rb, rt, 12)[1:], [rt - t],
                             np.linspace(rt - t, rb - t, 12)[1:], np.linspace(rb - t, 0, 4)[1:]])
        zz = np.concatenate([np.zeros(4), np.linspace(0, H, 12)[1:], [H],
                             np.linspace(H, t, 12)[1:], np.full(3, t)])
        verts, tris = revolve(rr, zz, 40)
        col = np.array([0.92, 0.92, 0.9] if rng.random() < 0.6 else [0.85, 0.3, 0.2], dtype=np.float32)
        colors = np.broadcast_to(col, verts.shape).copy()
        spec = CartonSpec("cup", 0, 0.0, (2 * rt, 2 * rt, H), float(rng.uniform(0.005, 0.012)))
        return Mesh(verts, tris, colors, True), spec
    if kind == "film":
        sx, sy = rng.uniform(0.10, 0.22), rng.uniform(0.08, 0.18)
        spacing = 0.004
        cols, rows = int(sx / spacing) + 1, int(sy / spacing) + 1
        yy, xx = np.meshgrid(np.linspace(-1, 1, rows), np.linspace(-1, 1, cols), indexing="ij")
        pts = np.stack([xx * sx / 2, yy * sy / 2, np.zeros_like(xx)], -1).reshape(-1, 3)
        height = np.abs(_noise_field(pts, rng.uniform(0.03, 0.06), rng, 16)) * rng.uniform(0.004, 0.012)
        height += np.abs(_noise_field(pts, 0.012, rng, 12)) * 0.002
        height = height.reshape(rows, cols) * (1 - 0.5 * (xx ** 2 + yy ** 2) / 2)
        verts, tris = heightfield_sheet(height, spacing)
        col = _CARTON_PALETTE[rng.integers(len(_CARTON_PALETTE))] * 0.8 + 0.2
        colors = np.broadcast_to(col.astype(np.float32), verts.shape).copy()
        spec = CartonSpec("film", 0, 0.0, (sx, sy, float(height.max())), float(rng.uniform(0.002, 0.006)),
                          specular=True)
        return Mesh(verts, tris, colors, False), spec
    raise ValueError(f"distractor kind must be one of {DISTRACTOR_KINDS}, got {kind!r}")


def _stable_rotation(mesh: Mesh, rng: np.random.Generator) -> np.ndarray:
    """A rotation putting a quasi-statically stable facet of the convex hull down.

    Hull triangles are grouped into planar facets (normals within ~3 deg, offsets
    within 1 mm); a facet is stable when the centre of mass projects inside it.
    One stable facet is drawn with probability proportional to its area (large
    flat sides are where a crushed carton comes to rest).
    """
    from scipy.spatial import ConvexHull

    from ..pose import approach_frame

    v = mesh.vertices
    _, com = mesh.volume_and_centroid()
    hull = ConvexHull(v)
    normals, offsets = hull.equations[:, :3], hull.equations[:, 3]
    a, b, c = (v[hull.simplices[:, i]] for i in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    order = np.argsort(-areas)
    group = -np.ones(len(areas), int)
    reps: list[int] = []
    for i in order:
        for g, j in enumerate(reps):
            if normals[i] @ normals[j] > 0.9986 and abs(offsets[i] - offsets[j]) < 0.001:
                group[i] = g
                break
        else:
            group[i] = len(reps)
            reps.append(i)
    weights = []
    for g, j in enumerate(reps):
        n = normals[j]
        idx = np.unique(hull.simplices[group == g])
        # 2-D basis of the facet plane; is the projected centre of mass inside?
        e1, e2 = approach_frame(n)[:, :2].T
        pts = np.stack([v[idx] @ e1, v[idx] @ e2], axis=1)
        q = np.array([com @ e1, com @ e2])
        inside = False
        if len(idx) >= 3:
            try:
                h2 = ConvexHull(pts)
                inside = bool(np.all(h2.equations[:, :2] @ q + h2.equations[:, 2] <= -1e-4))
            except Exception:  # degenerate (collinear) facet  # noqa: BLE001
                inside = False
        weights.append(areas[group == g].sum() if inside else 0.0)
    weights = np.asarray(weights)
    if weights.sum() <= 0:
        weights = np.array([areas[group == g].sum() for g in range(len(reps))])
    g = int(rng.choice(len(reps), p=weights / weights.sum()))
    n = normals[reps[g]]  # outward facet normal: turn it to -z
    target = np.array([0.0, 0.0, -1.0])
    axis = np.cross(n, target)
    s_, c_ = np.linalg.norm(axis), float(n @ target)
    if s_ < 1e-9:
        return np.eye(3) if c_ > 0 else rotation_about([1.0, 0, 0], np.pi)
    return rotation_about(axis / s_, np.arctan2(s_, c_))


def rest_on_conveyor(mesh: Mesh, spec: CartonSpec, rng=None) -> tuple[Mesh, np.ndarray]:
    """Lay an object down as it lands on a belt: choose a resting side and a yaw.

    Undeformed cartons lie on a large face (70 %), a narrow side (20 %) or stand
    (10 %); deformed ones (levels 2-3) rest on a stable facet of their convex
    hull drawn by area (:func:`_stable_rotation`); bottles lie down; cups stand
    or lie; film stays flat. The result is centred at x = y = 0 with its lowest point at z = 0.

    Returns
    -------
    mesh : Mesh
        In conveyor coordinates (z up), metres.
    local2conveyor : (4, 4) float64
    """
    rng = np.random.default_rng(rng)
    R = np.eye(3)
    if spec.is_carton and spec.level > 1:
        R = _stable_rotation(mesh, rng)
    elif spec.is_carton:
        u = rng.random()
        if u < 0.7 or spec.level == 3:
            R = rotation_about([1.0, 0, 0], np.pi / 2 * rng.choice([-1, 1]))  # on a large face
        elif u < 0.9:
            R = rotation_about([0, 1.0, 0], np.pi / 2 * rng.choice([-1, 1]))  # on a narrow side
    elif spec.kind == "bottle" or (spec.kind == "cup" and rng.random() < 0.5):
        R = rotation_about([0, 1.0, 0], np.pi / 2)
    yaw = rotation_about([0, 0, 1.0], rng.uniform(0, 2 * np.pi))
    R = yaw @ R
    T = np.eye(4)
    T[:3, :3] = R
    moved = mesh.transformed(T)
    lo, hi = moved.vertices.min(axis=0), moved.vertices.max(axis=0)
    T[:3, 3] = [-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]]
    return mesh.transformed(T), T
