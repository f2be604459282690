"""A ring seal model for a suction cup, evaluated on the clean mesh of a scene.

In the spirit of Dex-Net 3.0's compliant suction contact (Mahler et al., 2018:
a seal forms when the cup's perimeter can conform to the surface without
excessive deformation and the approach is within the cup's tilt tolerance) and
of SuctionNet-1Billion's seal score (Cao et al., 2021: the cup ring projected
onto the object, scored by the ring's deviation from a plane). It is a judge of a
chosen grasp, independent of the scorer: it sees the exact geometry, not the noisy depth.

The test, for a grasp point ``p`` and unit approach ``a`` (the way the cup travels):

1. Cast ``n_ring`` rays parallel to ``a`` through the cup's lip circle of radius
   ``r`` around the axis ``p + t a`` (they start ``standoff_m`` before ``p``),
   plus ``n_inner`` rays inside the lip (the centre and a circle of radius r / 2).
2. Every lip ray must hit the **same object**, on a **front face** (a ray that
   falls off the edge, through a hole, or onto another object breaks the seal).
   Back faces count as holes only on open meshes: on a closed (generated)
   carton they are where a fold made the surface pass through itself (the
   generator has no collision handling), and material is there all the same.
3. The lip hits are fitted with a least-squares plane. The largest distance of a
   lip hit from it must be at most ``max_ring_deviation_m`` (the lip's
   compliance: how far it can stretch out of its plane to follow a fold, crease or corner).
4. The perimeter strain (3-D length of the lip polygon on the surface over its
   length projected onto the plane, minus 1) must be at most
   ``max_perimeter_strain`` (Dex-Net 3.0's perimeter springs, crudely).
5. The angle between the plane's normal and ``a`` must be at most ``max_tilt_rad``.
6. No inner ray may find the surface more than ``max_inner_protrusion_m`` above
   the lip plane (a bump or ridge inside the cup lifts the lip off), and each
   must hit the same object on a front face (a hole inside the cup leaks).

Constants (defaults; all assumptions about a small soft silicone cup, stated
because the paper gives only the cup's diameter):

======================== ========= ==================================================
constant                 default   where it comes from
======================== ========= ==================================================
cup_radius_m             7.5 mm    the paper's 15 mm cup
n_ring                   32        lip samples (SuctionNet samples its ring similarly)
n_inner                  9         centre + 8 at r / 2
max_ring_deviation_m     1.0 mm    lip compliance of a ~15 mm flat silicone cup with a
                                   2-3 mm soft lip (vendor drawings of 15 mm flat cups),
                                   taken as about a third of the lip height; Dex-Net 3.0
                                   bounds the analogous spring stretch. With it the cup
                                   seals across a 20 deg convex crease, not a 30 deg one
max_perimeter_strain     0.05      a silicone lip stretches a few percent
max_tilt_rad             25 deg    flat cups tolerate ~20-30 deg on smooth faces; the
                                   scorer's band theta_max +/- beta spans 10-30 deg
max_inner_protrusion_m   2.5 mm    the cup's inner depth (flat cups are 2-4 mm deep)
standoff_m               50 mm     rays start well above the surface
======================== ========= ==================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..methods.base import check_fields, positive

__all__ = ["SealParams", "SealResult", "evaluate_seal", "ring_directions"]


@dataclass(frozen=True)
class SealParams:
    """Constants of the seal model (see the module docstring for their sources)."""

    cup_radius_m: float = positive(0.0075)
    n_ring: int = 32
    n_inner: int = 9
    max_ring_deviation_m: float = positive(0.001)
    max_perimeter_strain: float = positive(0.05)
    max_tilt_rad: float = positive(math.radians(25.0))
    max_inner_protrusion_m: float = positive(0.0025)
    standoff_m: float = positive(0.05)

    def __post_init__(self) -> None:
        check_fields(self, ints={"n_ring": 6, "n_inner": 1})


@dataclass(frozen=True, eq=False)
class SealResult:
    """The seal judgement of one grasp.

    Attributes
    ----------
    sealed : bool
    reason : str or None
        Why not (``"ring_off_object"``, ``"ring_on_other_object"``, ``"back_face"``,
        ``"ring_deviation"``, ``"perimeter_strain"``, ``"tilt"``, ``"inner_protrusion"``,
        ``"inner_leak"``); None when sealed.
    object_index : int
        Mesh index the lip's first ray hit (-1 when it hit nothing).
    contact_m : (3,) float64
        Where the cup axis meets the lip plane (the contact point), metres.
    plane_normal : (3,) float64
        Unit normal of the lip plane, facing against the approach.
    ring_points : (n_ring, 3) float64
        Lip hits (NaN where a ray missed).
    tilt_rad, max_deviation_m, perimeter_strain, inner_protrusion_m : float
        The measured quantities (NaN when not measurable).
    """

    sealed: bool
    reason: str | None
    object_index: int
    contact_m: np.ndarray
    plane_normal: np.ndarray
    ring_points: np.ndarray
    tilt_rad: float = float("nan")
    max_deviation_m: float = float("nan")
    perimeter_strain: float = float("nan")
    inner_protrusion_m: float = float("nan")

    def to_dict(self) -> dict:
        def f(x: float) -> float | None:
            return None if not np.isfinite(x) else round(float(x), 6)

        return {
            "sealed": self.sealed,
            "reason": self.reason,
            "object_index": self.object_index,
            "tilt_deg": None if not np.isfinite(self.tilt_rad) else round(math.degrees(self.tilt_rad), 3),
            "max_deviation_mm": None if not np.isfinite(self.max_deviation_m) else round(1e3 * self.max_deviation_m, 4),
            "perimeter_strain": f(self.perimeter_strain),
            "inner_protrusion_mm": None if not np.isfinite(self.inner_protrusion_m) else round(1e3 * self.inner_protrusion_m, 4),
        }


def ring_directions(approach: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) float64 unit vectors, equally spaced around the circle perpendicular to ``approach``.

    The circle's axes come from :func:`geosuction.pose.approach_frame` (x
    hint: world x, or world y when the approach is within ~25 deg of x); the
    samples start on its y axis and turn towards -x (the sample set of the
    seal model's original hand-built frame, so verdicts did not move).
    """
    from ..pose import approach_frame

    a = np.asarray(approach, dtype=np.float64)
    hint = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 * np.linalg.norm(a) else (0.0, 1.0, 0.0)
    frame = approach_frame(a, hint)
    phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.cos(phi)[:, None] * frame[:, 1] - np.sin(phi)[:, None] * frame[:, 0]


def _lip_plane(ring: np.ndarray, p: np.ndarray, a: np.ndarray) -> tuple:
    """The lip hits' least-squares plane and what the seal test measures on it.

    Returns ``(centre, normal, max_dev_m, tilt_rad, contact_m, strain)``: the
    ring's centroid, the plane's unit normal facing against ``a``, the largest
    distance of a lip hit from the plane, the angle between the normal and
    ``-a``, where the cup axis through ``p`` meets the plane, and the
    perimeter strain (3-D lip length over its projection on the plane, minus 1).
    """
    centre = ring.mean(axis=0)
    _, _, vt = np.linalg.svd(ring - centre)
    normal = vt[2]
    if normal @ a > 0:
        normal = -normal
    dev = (ring - centre) @ normal
    tilt = float(np.arccos(np.clip(-normal @ a, -1.0, 1.0)))
    contact = p + ((centre - p) @ normal / (a @ normal)) * a
    seg3 = np.linalg.norm(np.diff(np.vstack([ring, ring[:1]]), axis=0), axis=1).sum()
    proj = ring - dev[:, None] * normal
    seg2 = np.linalg.norm(np.diff(np.vstack([proj, proj[:1]]), axis=0), axis=1).sum()
    return centre, normal, float(np.abs(dev).max()), tilt, contact, float(seg3 / max(seg2, 1e-12) - 1.0)


def _fail(reason: str, index: int, ring: np.ndarray, **kw) -> SealResult:
    nan3 = np.full(3, np.nan)
    return SealResult(False, reason, index, kw.pop("contact", nan3), kw.pop("normal", nan3), ring, **kw)


def evaluate_seal(caster, point_m: np.ndarray, approach: np.ndarray, params: SealParams | None = None,
                  *, target_index: int | None = None) -> SealResult:
    """Judge whether the cup seals at ``point_m`` travelling along ``approach``.

    Parameters
    ----------
    caster : geosuction.synth.MeshRaycaster
        The clean scene (every object, so occluders count).
    point_m : (3,) float, metres
        The grasp point, in the caster's frame. Only the cup axis through it
        matters: the contact is found on the mesh along the axis.
    approach : (3,) float
        Direction the cup travels (into the surface), same frame; normalised here.
    params : SealParams, optional
    target_index : int, optional
        When given, a lip on any other mesh fails with ``"ring_on_other_object"``.

    Returns
    -------
    SealResult
    """
    params = params or SealParams()
    p = np.asarray(point_m, dtype=np.float64).reshape(3)
    a = np.asarray(approach, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(a)) and np.linalg.norm(a) > 1e-9):
        raise ValueError(f"point_m and approach must be finite and approach non-zero, got {p}, {a}")
    a = a / np.linalg.norm(a)
    r = params.cup_radius_m
    dirs = ring_directions(a, params.n_ring)
    n_in = params.n_inner - 1
    inner = np.concatenate([np.zeros((1, 3)), 0.5 * r * ring_directions(a, n_in)]) if n_in else np.zeros((1, 3))
    offsets = np.concatenate([r * dirs, inner])
    origins = p - params.standoff_m * a + offsets
    ans = caster.cast(origins, np.broadcast_to(a, origins.shape))
    t = ans["t_hit"].astype(np.float64)
    idx = ans["index"]
    facing = (ans["normal"].astype(np.float64) @ a) < 0
    hits = origins + np.where(np.isfinite(t), t, np.nan)[:, None] * a
    nr = params.n_ring
    ring_idx, ring_t, ring = idx[:nr], t[:nr], hits[:nr]
    first = int(ring_idx[0])
    if np.any(ring_idx < 0) or not np.all(np.isfinite(ring_t)):
        return _fail("ring_off_object", first, ring)
    if np.any(ring_idx != first):
        return _fail("ring_off_object", first, ring)
    if target_index is not None and first != target_index:
        return _fail("ring_on_other_object", first, ring)
    # A back face means a hole only in an open mesh; on a closed one it is a
    # self-intersection of a generated fold, with material there all the same.
    open_mesh = not getattr(caster.meshes[first], "closed", False)
    if open_mesh and not np.all(facing[:nr]):
        return _fail("back_face", first, ring)
    centre, normal, max_dev, tilt, contact, strain = _lip_plane(ring, p, a)
    kw = dict(contact=contact, normal=normal, tilt_rad=tilt, max_deviation_m=max_dev, perimeter_strain=strain)
    if max_dev > params.max_ring_deviation_m:
        return _fail("ring_deviation", first, ring, **kw)
    if strain > params.max_perimeter_strain:
        return _fail("perimeter_strain", first, ring, **kw)
    if tilt > params.max_tilt_rad:
        return _fail("tilt", first, ring, **kw)
    in_idx, in_t, in_hits = idx[nr:], t[nr:], hits[nr:]
    if np.any(in_idx != first) or not np.all(np.isfinite(in_t)) or (open_mesh and not np.all(facing[nr:])):
        return _fail("inner_leak", first, ring, **kw)
    protrusion = float(((in_hits - centre) @ normal).max())
    kw["inner_protrusion_m"] = protrusion
    if protrusion > params.max_inner_protrusion_m:
        return _fail("inner_protrusion", first, ring, **kw)
    return SealResult(True, None, first, contact, normal, ring, tilt, max_dev, strain, protrusion)
