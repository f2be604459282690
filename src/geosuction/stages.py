"""The per-object scorer as named stages over one small state.

:func:`geosuction.pipeline.score_object` runs :data:`STAGES` in order on an
:class:`ObjectState`. Each stage reads what the earlier ones left in the state
and adds its own fields; it returns ``None`` to go on, or a reason (a string)
when the object gets no grasp. Every stage is a plain function a test can
call on a state built by :func:`start`.

The stages, in order (the names are also the keys of the object's
``timings_ms``):

``backproject`` (:func:`crop`)
    Size the cup for the object (:func:`object_context`), cut the object's
    bounding box plus the largest window's margin, back-project it.
``visibility``
    Which mask pixels show the object's own surface: depth on or behind the
    support, flying pixels and holes are unmeasured (``params.visibility``).
``surface``
    The method's normals and flatness statistic (:data:`geosuction.methods.METHODS`).
``support``
    Where the whole cup rests on the object (``params.support``).
``flatness``
    The method's noise floor on the flat support beside the object, and the
    flatness term ``f``.
``cup_plane``
    The cup disk's own plane at every candidate: its normal (the approach a
    per-grasp policy follows), its RMS (the geometric support term), and the
    view-angle limit.
``tilt``
    The approach field, the tilt ``theta`` and the point score ``s = f * g``
    (:func:`geosuction.kernels.tilt_scores`).
``footprint``
    ``s`` averaged over the cup disk, capped by the support term.
``select``
    The selection rule, the ranked candidates and their poses; a confident
    pick is first held to the cup's physics on its own lip disk
    (:func:`seal_check`: plane residual and tilt), and demoted if it fails.

Conventions: camera frame x right, y down, z forward; arrays ``(h, w, ...)`` of
the object's crop; metres and radians inside.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from . import kernels
from .approach import check_approach
from .cloud import (
    MIN_SIZING_DEPTH_M,
    depth_to_points,
    radius_to_pixels,
    sizing_depth,
    sphere_window_px,
    valid_depth,
)
from .footprint import cup_support, disk_kernel, fill_small_holes, footprint_average
from .frame import Frame
from .methods import METHODS, Method, ObjectContext, SurfaceEstimate
from .moments import local_planes
from .params import ScoringParams
from .pose import grasp_pose
from .result import Grasp
from .scene import Plane, fraction_support
from .select import rank_candidates, select_by_rule

__all__ = [
    "FLOOR_PLANE_BAND_M",
    "FLOOR_SAMPLES",
    "MAX_CUP_RADIUS_PX",
    "MIN_FLOOR_PIXELS",
    "STAGES",
    "ObjectState",
    "object_context",
    "start",
]

#: Largest cup radius in pixels that is scored: the bound on every window's size
#: (a 15 mm cup at 0.3 m on a 12 MP camera is about 75 px; beyond this the
#: intrinsics or the depth unit are wrong, and the windows would need GiB).
MAX_CUP_RADIUS_PX = 160
#: Background pixels (support surface beside the object) needed to measure a noise floor.
MIN_FLOOR_PIXELS = 150
#: At most this many of them are evaluated (the floor is a median).
FLOOR_SAMPLES = 400
#: The plane floor's median is taken over at most about this many support disks: above it,
#: the disks on a regular grid of the background (a 12 MP crop has 100-300 thousand; every
#: real frame tested has under 58 thousand, so they are all solved there).
PLANE_FLOOR_DISKS = 65536
#: Background within this distance of the support plane counts as flat support.
FLOOR_PLANE_BAND_M = 0.005


@dataclass(eq=False)
class ObjectState:
    """One object on its way through :data:`STAGES` (mutable; the stages fill it in).

    The inputs come first (set by :func:`start`); every later field is
    ``None`` until the stage named beside it has run. Crop arrays are
    ``(h, w, ...)`` over rows ``r0:r1`` and columns ``c0:c1`` of the frame.
    """

    frame: Frame
    mask: np.ndarray  # (H, W) bool, C-contiguous
    approach: np.ndarray  # (3,) float64 unit: the support approach
    params: ScoringParams
    method: Method
    method_params: Any
    rng: np.random.Generator
    box: tuple[int, int, int, int]  # (x, y, w, h): the mask's bounding rectangle
    others: np.ndarray | None = None  # (H, W) bool: every object of the frame
    plane: Plane | None = None  # the support plane
    # Share of an offline segment's extent without depth (scene.unseen_fractions); None
    # for a given mask, which holds its own holes.
    unseen: float | None = None
    n_pixels: int = 0
    n_valid: int = 0
    notes: list[str] = field(default_factory=list)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    # crop
    ctx: ObjectContext | None = None
    crop: tuple[int, int, int, int] = (0, 0, 0, 0)  # r0, r1, c0, c1
    points: np.ndarray | None = None  # (h, w, 3) float32 metres
    crop_valid: np.ndarray | None = None  # (h, w) bool: any valid depth in the crop
    crop_mask: np.ndarray | None = None  # (h, w) bool: the mask in the crop
    valid: np.ndarray | None = None  # (h, w) bool: the mask's depth of the object's surface
    # visibility
    measured: np.ndarray | None = None  # (h, w) bool: mask pixels whose surface is measured
    seen: np.ndarray | None = None  # (h, w) bool: mask pixels with a sample of that surface
    samples: np.ndarray | None = None  # (h, w) bool: the crop's raw depth samples
    raw_points: np.ndarray | None = None  # (h, w, 3) float32: the crop's points before bridging
    plane_distance: np.ndarray | None = None  # (h, w) float64 metres: points' support-plane distance
    see_through: float = 0.0  # share of the mask's valid depth on or behind the support
    # surface
    est: SurfaceEstimate | None = None
    ok: np.ndarray | None = None  # (h, w) bool: valid and estimated
    # support
    eligible: np.ndarray | None = None  # (h, w) bool: where the cup may rest
    # flatness
    background: np.ndarray | None = None  # (h, w) bool: flat support beside the object
    floor: float = 0.0
    floor_source: str = "none"
    f: np.ndarray | None = None  # (h, w) float32 in [0, 1]
    # cup_plane
    solved: np.ndarray | None = None  # (h, w) bool: where the cup plane was solved
    cup_normals: np.ndarray | None = None  # (h, w, 3) float32 or None
    plane_floor: float = 0.0
    plane_term: np.ndarray | None = None  # (n_eligible,) float32 or None
    measured_term: np.ndarray | None = None  # (n_eligible,) float32 or None
    # tilt
    a_field: np.ndarray | None = None  # (h, w, 3) float32 unit
    theta: np.ndarray | None = None  # (h, w) float32 radians
    s: np.ndarray | None = None  # (h, w) float32 point score
    # footprint
    smooth: np.ndarray | None = None  # (h, w) float32 footprint-averaged score
    # select
    grasps: list[Grasp] = field(default_factory=list)
    fallback: bool = False
    rays: np.ndarray | None = None  # (h, w, 3) float64: the crop's pixel rays, for the seal check
    lip_samples: np.ndarray | None = None  # (h, w) bool: the mask's raw samples, for the seal check

    @property
    def method_name(self) -> str:
        return self.method.name


def sizing_floor_m(cup_radius_m: float) -> float:
    """The nearest depth (metres) that sizes an object's windows: ``max(MIN_SIZING_DEPTH_M,
    2.5 * cup radius)`` (:func:`object_context`, :func:`geosuction.grid.grid_step`)."""
    return max(MIN_SIZING_DEPTH_M, 2.5 * cup_radius_m)


def object_context(depth_m: np.ndarray, f_px: float, params: ScoringParams,
                   max_offaxis: float = 0.0) -> ObjectContext:
    """The object's scales in pixels, from its valid depths (metres).

    The sizing depth is the median of the depths that are at least
    :func:`sizing_floor_m`; the sphere window (the
    image radius holding any cup-radius sphere on the object) is sized from
    their 2nd percentile and the off-axis factor, so one stray near pixel
    never sizes a window. Raises ``ValueError`` when no depth qualifies.
    """
    r = params.cup_radius_m
    z, z_near = sizing_depth(depth_m, min_depth_m=sizing_floor_m(r), percentile=(50.0, 2.0))
    cup_px = max(radius_to_pixels(r, z, f_px), 0.5)
    window = max(3, round(params.window_scale * 2.0 * cup_px) | 1)
    sphere = max(sphere_window_px(r, z_near, f_px, max_offaxis), 1.0)
    return ObjectContext(f_px=float(f_px), depth_m=z, cup_radius_m=r, cup_radius_px=cup_px,
                         sphere_radius_px=sphere, window_px=window)


def start(frame: Frame, mask: np.ndarray, approach: np.ndarray, params: ScoringParams,
          method: str, rng: np.random.Generator, *, box: tuple[int, int, int, int] | None = None,
          others: np.ndarray | None = None, plane: Plane | None = None,
          unseen: float | None = None) -> ObjectState:
    """The state before the first stage: inputs checked by the caller, counts taken.

    ``unseen`` is the share of an offline segment's extent without depth
    (:func:`geosuction.scene.unseen_fractions`); None for a given mask."""
    bc, br, bw, bh = cv2.boundingRect(mask.view(np.uint8)) if box is None else box
    box_mask = mask[br : br + bh, bc : bc + bw]
    box_valid = box_mask & valid_depth(frame.depth_m[br : br + bh, bc : bc + bw])
    return ObjectState(frame=frame, mask=mask, approach=approach, params=params,
                       method=METHODS[method], method_params=params.for_method(method), rng=rng,
                       box=(bc, br, bw, bh), others=others, plane=plane, unseen=unseen,
                       n_pixels=int(np.count_nonzero(box_mask)),
                       n_valid=int(np.count_nonzero(box_valid)))


def crop(st: ObjectState) -> str | None:
    """Size the cup, cut the crop (the largest window's margin around the depth), back-project."""
    params, frame = st.params, st.frame
    if st.n_valid < params.min_object_pixels:
        return (f"only {st.n_valid} valid depth pixels in the mask "
                f"(min_object_pixels={params.min_object_pixels})")
    depth = frame.depth_m
    h, w = frame.shape
    bc, br, bw, bh = st.box
    box_valid = st.mask[br : br + bh, bc : bc + bw] & valid_depth(depth[br : br + bh, bc : bc + bw])
    k = frame.intrinsics
    corners_u = (np.array([bc, bc + bw]) - k.cx) / k.fx
    corners_v = (np.array([br, br + bh]) - k.cy) / k.fy
    offaxis = float(max(np.abs(corners_u).max(), np.abs(corners_v).max()))
    try:
        ctx = object_context(depth[br : br + bh, bc : bc + bw][box_valid], k.f_px, params, offaxis)
    except ValueError as exc:
        return f"cannot size the cup: {exc}"
    if ctx.cup_radius_px > MAX_CUP_RADIUS_PX or ctx.sphere_radius_px > 2 * MAX_CUP_RADIUS_PX:
        return (f"the cup would span {ctx.cup_radius_px:.0f} px in radius at "
                f"{ctx.depth_m:.3g} m (f = {k.f_px:.3g} px): more than {MAX_CUP_RADIUS_PX} px "
                "is no camera a suction cell uses; check the intrinsics and the depth unit")
    margin = math.ceil(max(ctx.window_px / 2, 2 * ctx.cup_radius_px + params.mask_margin_px,
                           ctx.sphere_radius_px)) + 2
    vc, vr, vw, vh = cv2.boundingRect(box_valid.view(np.uint8))
    r0, r1 = max(br + vr - margin, 0), min(br + vr + vh + margin, h)
    c0, c1 = max(bc + vc - margin, 0), min(bc + vc + vw + margin, w)
    st.ctx, st.crop = ctx, (r0, r1, c0, c1)
    st.points, st.crop_valid = depth_to_points(depth[r0:r1, c0:c1],
                                               k.crop(r0, c0, r1 - r0, c1 - c0))
    st.crop_mask = st.mask[r0:r1, c0:c1]
    st.valid = st.crop_mask & st.crop_valid
    return None


#: Support pixels beside the object within this distance of the support plane
#: measure the support's own noise and offset there.
SUPPORT_BAND_M = 0.01
#: The band of "on the support" is at least this (metres): below it no depth
#: sensor in a suction cell tells an object's surface from the support's.
MIN_SUPPORT_BAND_M = 0.0015
#: A jump between neighbouring depth pixels is a discontinuity when it exceeds
#: what a surface seen at ``max_view_rad`` gives, plus this many noise sigmas.
JUMP_NOISE_SIGMAS = 4.0


def _support_noise(st: ObjectState, distance: np.ndarray, objects: np.ndarray
                   ) -> tuple[float, float]:
    """Offset (median) and robust sigma (MAD) of the support beside the object, metres."""
    assert st.plane is not None and st.crop_valid is not None
    near = st.crop_valid & ~objects & (np.abs(distance) < SUPPORT_BAND_M)
    d = distance[near]
    if d.size >= MIN_FLOOR_PIXELS:
        off = float(np.median(d))
        return off, float(1.4826 * np.median(np.abs(d - off)))
    return 0.0, float(st.plane.rms_m)


def _discontinuities(z: np.ndarray, valid: np.ndarray, pitch: np.float32, noise: np.float32
                     ) -> np.ndarray:
    """(h, w) bool: pixels with a depth jump to an 8-neighbour beyond ``z * pitch + noise``.

    ``pitch`` is the depth step per metre of depth that a surface seen at the
    steepest measurable angle makes between neighbouring pixels (diagonal
    neighbours are one step further apart, which the sqrt(2) allows for).
    """
    h, w = z.shape
    edge = np.zeros((h, w), dtype=bool)
    for dr, dc, scale in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0))):
        # Pixel (r, c) of ``a`` and its neighbour (r + dr, c + dc) of ``b``.
        a = (slice(0, h - dr), slice(max(-dc, 0), w - max(dc, 0)))
        b = (slice(dr, h), slice(max(dc, 0), w - max(-dc, 0)))
        za, zb = z[a], z[b]
        jump = valid[a] & valid[b] & (
            np.abs(za - zb) > np.minimum(za, zb) * np.float32(pitch * scale) + noise)
        edge[a] |= jump
        edge[b] |= jump
    return edge


#: The widest gap (pixels) bridged by a dilation instead of a distance transform: the
#: dilation's cost grows with its disk's area, the transform's does not.
MAX_DILATION_GAP_PX = 8.0


def _near(seen: np.ndarray, gap_px: float) -> np.ndarray:
    """(h, w) bool: the pixels within ``gap_px`` (Euclidean) of a ``seen`` pixel.

    The same pixels as ``cv2.distanceTransform(~seen, DIST_L2, DIST_MASK_PRECISE) <=
    float32(gap_px)``: a pixel is in when the squared distance ``m`` (an integer) to its
    nearest ``seen`` pixel has ``sqrt(m) <= gap``. The transform computes that root in
    float32, within an ulp (its rounding depends on the image's size), so a small gap
    far from every ``sqrt(m)`` is the dilation of ``seen`` by the offsets with
    ``dr**2 + dc**2 < gap**2``, which costs a fraction of the transform; a gap within a
    few ulps of a root, or wider than :data:`MAX_DILATION_GAP_PX`, runs the transform.
    """
    gap = np.float32(gap_px)
    g = float(gap)
    if 0.0 < g <= MAX_DILATION_GAP_PX:
        # The roots nearest the gap are those of floor(g**2) and the next integer (g**2
        # is exact in float64); an ulp of a float32 g is 2**(e - 24) for g = m 2**e.
        m = math.floor(g * g)
        ulp = math.ldexp(1.0, math.frexp(g)[1] - 24)
        if min(abs(math.sqrt(m) - g), abs(math.sqrt(m + 1) - g)) > 4 * ulp:
            reach = int(g) + 1
            d = np.arange(-reach, reach + 1) ** 2
            disk = ((d[:, None] + d[None, :]) < g * g).astype(np.uint8)
            near: np.ndarray = cv2.dilate(np.ascontiguousarray(seen).view(np.uint8), disk,
                                          borderType=cv2.BORDER_CONSTANT, borderValue=0).view(bool)
            return near
    dist = cv2.distanceTransform((~seen).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    within: np.ndarray = dist <= gap
    return within


def _bridge(points: np.ndarray, seen: np.ndarray, region: np.ndarray, gap_px: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """The pixels of ``region`` within ``gap_px`` of a ``seen`` sample, and the points there.

    The gaps get the mean of the ``seen`` points in the ``2 ceil(gap_px) + 1``
    square around them (a copy of ``points`` when any is filled).
    """
    measured = region & _near(seen, gap_px)
    fill = measured & ~seen
    if fill.any():
        side = 2 * math.ceil(gap_px) + 1
        seen_f = seen.view(np.uint8).astype(np.float32)
        weight = cv2.boxFilter(seen_f, -1, (side, side), normalize=False,
                               borderType=cv2.BORDER_CONSTANT)
        sums = cv2.boxFilter(points * seen_f[..., None], -1, (side, side), normalize=False,
                             borderType=cv2.BORDER_CONSTANT)
        at = np.flatnonzero(fill)  # flat indices: a faster gather of (h, w, 3) rows
        points = points.copy()  # C order: its reshape is a view
        points.reshape(-1, 3)[at] = (np.take(sums.reshape(-1, 3), at, axis=0)
                                     / np.take(weight, at)[:, None])
    return measured, points


def visibility(st: ObjectState) -> str | None:
    """Which of the mask's pixels show the object's own surface (``params.visibility``).

    Depth that cannot be the object is not the object. Of the mask's valid
    depth pixels, those on or behind the support plane (within the band the
    support's own noise beside the object gives: the sensor sees the
    support through a transparent object, or the mask overlaps it) and those
    at depth discontinuities (flying pixels between a front surface and what
    lies behind it) are removed from ``valid``. ``measured`` is every mask pixel within
    ``gap_bridge_m`` (at the object's depth) of such a sample, whatever made
    it unmeasured: grid-sparse depth measures the surface between its
    samples, a wider hole does not. Those bridged pixels get the mean of the
    samples around them, and ``valid`` becomes ``measured``: the surface
    the methods see (a grasp's own pixel is always a sample: ``seen``). The
    depth around the object (``crop_valid``, where the noise floor is
    measured) is bridged the same way, from its own samples.
    ``see_through`` is the share of the valid depth on or behind the support.
    An offline segment most of whose extent gives no depth (``unseen`` above
    ``max_see_through_fraction``: a clear body around the piece the sensor
    returns) gets no confident grasp either: that depth lies behind its surface.
    """
    assert st.points is not None and st.valid is not None and st.crop_valid is not None
    assert st.crop_mask is not None and st.ctx is not None
    params = st.params
    if params.visibility == "none":
        st.measured = st.seen = st.valid
        st.samples, st.raw_points = st.crop_valid, st.points
        return None
    points, valid = st.points, st.valid
    z = points[..., 2]
    sigma = 0.0
    through = np.zeros_like(valid)
    if st.plane is not None:
        r0, r1, c0, c1 = st.crop
        objects = st.crop_mask if st.others is None else (st.others[r0:r1, c0:c1] | st.crop_mask)
        plane_distance = st.plane.distance(points)  # float64: kept for the noise floor
        distance = plane_distance.astype(np.float32)
        offset, sigma = _support_noise(st, distance, objects)
        band = offset + max(3.0 * sigma, MIN_SUPPORT_BAND_M)
        through = valid & (distance < np.float32(band))
        n_valid = int(np.count_nonzero(valid))
        st.see_through = float(np.count_nonzero(through)) / max(n_valid, 1)
    # Depth discontinuities between 8-neighbours with depth (any, not only the mask's).
    pitch = np.float32(math.tan(params.max_view_rad) / st.ctx.f_px)
    noise = np.float32(JUMP_NOISE_SIGMAS * max(sigma, MIN_SUPPORT_BAND_M / 3.0))
    edge = _discontinuities(z, st.crop_valid, pitch, noise)
    seen = valid & ~through & ~edge
    gap_px = radius_to_pixels(params.gap_bridge_m, st.ctx.depth_m, st.ctx.f_px)
    # The object and what lies around it are bridged apart: no gap of the mask is
    # filled from the support's samples, nor the other way round.
    st.measured, points = _bridge(points, seen, st.crop_mask, gap_px)
    around_seen = st.crop_valid & ~st.crop_mask & ~edge
    around, points = _bridge(points, around_seen, ~st.crop_mask, gap_px)
    if st.plane is not None:
        # The bridged points' distances, the others' as measured: the distance of
        # every point is the plane's own (per point), so the flatness stage reuses it.
        moved = np.flatnonzero((st.measured & ~seen) | (around & ~around_seen))
        np.put(plane_distance, moved,
               st.plane.distance(np.take(points.reshape(-1, 3), moved, axis=0)))
        st.plane_distance = plane_distance
    st.samples, st.raw_points = st.crop_valid, st.points
    st.points, st.valid, st.crop_valid = points, st.measured, st.measured | around
    st.seen = seen
    st.diagnostics.update(see_through_fraction=st.see_through,
                          flying_pixels=int(np.count_nonzero(valid & edge & ~through)))
    if st.see_through > params.max_see_through_fraction:
        st.notes.append(f"depth shows the surface behind this object (transparent or "
                        f"specular?): {st.see_through:.0%} of its depth lies on or behind the "
                        "support; no confident grasp")
    if st.unseen is not None:
        st.diagnostics["unseen_fraction"] = st.unseen
        if st.unseen > params.max_see_through_fraction:
            st.notes.append(f"most of this object gives no depth (transparent?): "
                            f"{st.unseen:.0%} of its extent has none around the part that does, "
                            "and the depth a clear body gives lies behind its surface; "
                            "no confident grasp")
    if not seen.any():
        return ("no measured surface: every depth pixel of the mask lies on or behind the "
                "support or at a depth discontinuity")
    return None


def surface(st: ObjectState) -> str | None:
    """The method's normals and raw flatness statistic on the object's valid pixels."""
    assert st.points is not None and st.valid is not None
    est = st.method.estimate(st.points, st.valid, ctx=st.ctx, params=st.method_params, rng=st.rng)
    st.timings.update({f"surface_{k}": v for k, v in est.timings_ms.items()})
    st.est, st.ok = est, est.ok & st.valid
    if not st.ok.any():
        return f"{st.method_name}: no surface estimate on the object's {st.n_valid} valid pixels"
    return None


def support(st: ObjectState) -> str | None:
    """Where the cup may rest: the whole disk on the object, clear of the mask error."""
    assert st.ctx is not None and st.ok is not None and st.valid is not None
    assert st.crop_mask is not None and st.points is not None
    params, cup_px, ok = st.params, st.ctx.cup_radius_px, st.ok
    if params.support == "cup":
        region = (fill_small_holes(st.crop_mask, math.pi * cup_px * cup_px) if params.fill_holes
                  else st.valid)
        # The disk's share of measured surface (holes the lip bridges included).
        assert st.measured is not None
        eligible, clearance = cup_support(region, st.measured, cup_px,
                                          margin_px=params.mask_margin_px,
                                          min_valid_fraction=params.min_valid_fraction)
        eligible &= ok
        if not eligible.any():
            eligible = ok & (clearance >= clearance[ok].max() - 0.5)
            st.notes.append(f"no pixel has the whole cup on the object {params.mask_margin_px:g} "
                            "px inside the mask; the most interior pixels are used")
    elif params.support == "fraction":
        eligible = ok & fraction_support(st.valid, st.points[..., 2], cup_px,
                                         step_tol_m=params.step_tol_m,
                                         min_fraction=params.min_support_fraction)
        if not eligible.any():
            eligible = ok
            st.notes.append(f"no pixel has {params.min_support_fraction:.0%} of the cup disk on "
                            "the object; support requirement relaxed")
    else:
        eligible = ok
    # A grasp's own pixel is a sample of the surface, never a bridged gap.
    assert st.seen is not None
    st.eligible = eligible & st.seen
    if not st.eligible.any():
        return f"{st.method_name}: no pixel with its own depth sample where the cup may rest"
    return None


def _noise_floor(st: ObjectState) -> tuple[float, str]:
    """The method's statistic on flat support beside the object, else the object's flattest fifth."""
    assert st.est is not None and st.eligible is not None and st.ctx is not None
    background, est = st.background, st.est
    if background is not None and np.count_nonzero(background) >= MIN_FLOOR_PIXELS:
        inner = cv2.erode(background.view(np.uint8), np.ones((3, 3), np.uint8),
                          iterations=max(1, round(st.ctx.cup_radius_px))).view(bool)
        rows, cols = np.nonzero(inner)
        if rows.size >= 30:
            pick = st.rng.choice(rows.size, min(rows.size, FLOOR_SAMPLES), replace=False)
            query = np.zeros_like(background)
            query[rows[pick], cols[pick]] = True
            bg = st.method.estimate(st.points, background, ctx=st.ctx, params=st.method_params,
                                    rng=st.rng, query=query)
            stat = bg.statistic[bg.ok & query]
            stat = stat[np.isfinite(stat)]
            if stat.size >= 20:
                return float(np.median(stat)), "support"
    stat = est.statistic[st.eligible & est.ok]
    stat = stat[np.isfinite(stat)]
    if stat.size:
        return float(np.percentile(stat, 20)), "object"
    return 0.0, "none"


def flatness(st: ObjectState) -> str | None:
    """The noise floor of the method's statistic, and the flatness term ``f``."""
    assert st.est is not None and st.points is not None and st.crop_valid is not None
    params = st.params
    if params.noise == "estimate" and st.plane is not None:
        r0, r1, c0, c1 = st.crop
        assert st.crop_mask is not None
        objects = st.crop_mask if st.others is None else (st.others[r0:r1, c0:c1] | st.crop_mask)
        distance = (st.plane.distance(st.points) if st.plane_distance is None
                    else st.plane_distance)
        st.background = st.crop_valid & ~objects & (np.abs(distance) < FLOOR_PLANE_BAND_M)
    if params.noise == "estimate":
        st.floor, st.floor_source = _noise_floor(st)
    f = st.method.flatness(st.est.statistic, st.floor, ctx=st.ctx, params=st.method_params,
                           norm=params.flatness_norm)
    st.f = f if st.est.penalty is None else f * st.est.penalty
    return None


def _plane_floor(st: ObjectState, disk: np.ndarray, cup_rms: np.ndarray) -> float:
    """RMS from its plane of a cup disk on flat support beside the object (metres).

    The median over the background pixels whose whole disk is background (on a
    grid of about :data:`PLANE_FLOOR_DISKS` of them when there are more); the
    object's flattest fifth when there is too little background.
    """
    assert st.eligible is not None and st.points is not None
    background = st.background
    n_background = 0 if background is None else int(np.count_nonzero(background))
    if background is not None and n_background >= MIN_FLOOR_PIXELS:
        where = background
        step = math.ceil(math.sqrt(n_background / PLANE_FLOOR_DISKS))
        if step > 1:  # a regular grid of the disks: the same median to sampling precision
            where = np.zeros_like(background)
            where[::step, ::step] = background[::step, ::step]
        # Only the disks that are 95 % background are solved (min_count).
        _, rms, _, ok = local_planes(st.points, background, disk, where=where,
                                     min_count=0.95 * disk.sum())
        vals = rms[ok]
        if vals.size >= 20:
            return float(np.median(vals))
    vals = cup_rms[st.eligible]
    vals = vals[np.isfinite(vals)]
    return float(np.percentile(vals, 20)) if vals.size else 0.0


def cup_plane(st: ObjectState) -> str | None:
    """The cup disk's own plane at every candidate: support term, normal, view limit.

    Everything per candidate is computed on the candidates only.
    """
    assert st.eligible is not None and st.points is not None and st.ctx is not None
    assert st.valid is not None
    params = st.params
    st.solved = st.eligible.copy()
    if not (params.support == "cup" or params.approach != "support"):
        return None
    disk = disk_kernel(st.ctx.cup_radius_px)
    cup_normals, cup_rms, _, cup_ok = local_planes(st.points, st.valid, disk, where=st.eligible)
    # A surface seen nearly edge-on is not measured by any depth sensor (its
    # footprint is a sliver of pixels, its depth the flank of a stereo match).
    solved = np.flatnonzero(st.solved)  # flat indices: a faster gather of (h, w, 3) rows
    p_s = np.take(st.points.reshape(-1, 3), solved, axis=0)
    n_s = np.take(cup_normals.reshape(-1, 3), solved, axis=0)
    ray = p_s / np.maximum(np.linalg.norm(p_s, axis=-1, keepdims=True), 1e-9)
    cos_view = np.abs(np.einsum("...i,...i->...", n_s, ray))
    cup_ok[st.solved] &= cos_view >= np.float32(np.cos(params.max_view_rad))
    st.eligible &= cup_ok
    st.cup_normals = cup_normals
    if not st.eligible.any():
        return f"{st.method_name}: no cup-scale plane on the object's {st.n_valid} valid pixels"
    if params.support == "cup":
        if params.noise == "estimate":
            st.plane_floor = _plane_floor(st, disk, cup_rms)
        rms_e = cup_rms[st.eligible]
        excess = np.sqrt(np.maximum(rms_e * rms_e - np.float32(st.plane_floor) ** 2, 0.0))
        st.plane_term = np.clip(1.0 - excess / np.float32(params.plane_tol_m), 0.0, 1.0)
    return None


def tilt(st: ObjectState) -> str | None:
    """The approach of every scored pixel, the tilt term and the point score ``s = f * g``.

    Every scored pixel's approach follows the policy from its own normal: the
    cup disk's plane normal at the candidates, the method's normal elsewhere
    (so a disk's neighbours, which the footprint average reads, are tilted
    against the approach they would get, not against the support's). With a
    per-grasp approach the tilt is the excess beyond the cone; with the fixed
    support approach it is the normal's angle to it (the paper).
    """
    assert st.est is not None and st.ok is not None and st.eligible is not None
    assert st.f is not None and st.solved is not None
    params, ok, est = st.params, st.ok, st.est
    normals = None
    if st.cup_normals is not None:  # the cup normals at the candidates, the method's elsewhere
        normals = est.normals.astype(np.result_type(st.cup_normals, est.normals), order="C")
        at = np.flatnonzero(st.eligible)
        normals.reshape(-1, 3)[at] = st.cup_normals.reshape(-1, 3)[at]  # a view: C order
    st.a_field, st.theta, st.s = kernels.tilt_scores(
        est.normals, st.f, ok, st.approach, policy=params.approach, cone_rad=params.cone_rad,
        max_tilt_rad=params.max_tilt_rad, tilt_band_rad=params.tilt_band_rad,
        cup_normals=normals, eligible=None if normals is None else ok,
        solved=None if normals is None else ok)
    return None


def footprint(st: ObjectState) -> str | None:
    """The point score averaged over the cup disk, capped by the cup plane's support term."""
    assert st.s is not None and st.ok is not None and st.ctx is not None
    smooth, _ = footprint_average(st.s, st.ok, st.ctx.cup_radius_px, where=st.ok)
    if st.plane_term is not None:
        # The support term caps the score rather than multiplying it: it measures
        # the flatness f already carries, at the cup's scale instead of the
        # method's (a product would count a gentle curvature twice).
        assert st.eligible is not None
        smooth[st.eligible] = np.minimum(smooth[st.eligible], st.plane_term)
    if st.params.visibility == "model":
        _visibility_caps(st, smooth)
    st.smooth = smooth
    return None


def _visibility_caps(st: ObjectState, smooth: np.ndarray) -> None:
    """Cap the averaged score by the cup's unmeasured share, and below ``s_min`` on a see-through object."""
    assert st.eligible is not None and st.measured is not None and st.ctx is not None
    params = st.params
    share, _ = footprint_average(st.measured.astype(np.float32),
                                 np.ones(st.measured.shape, dtype=bool), st.ctx.cup_radius_px,
                                 where=st.eligible)
    unmeasured = 1.0 - share[st.eligible]
    cap = 1.0 - (1.0 - params.s_min) * unmeasured / np.float32(params.max_unmeasured_fraction)
    st.measured_term = np.clip(cap, 0.0, 1.0).astype(np.float32)
    smooth[st.eligible] = np.minimum(smooth[st.eligible], st.measured_term)
    limit = params.max_see_through_fraction
    if st.see_through > limit or (st.unseen is not None and st.unseen > limit):
        # Every grasp of the object stays below s_min, in the same order.
        smooth *= np.float32(0.99 * params.s_min)


@dataclass(frozen=True)
class SealCheck:
    """The scorer's own check of one candidate's lip disk (``params.verify == "seal"``).

    ``residual_m`` is the 95th percentile of the absolute residuals from the
    disk's least-squares plane, with the sensor's floor removed in quadrature
    when the raw quantile exceeds the bound (below it, or past the tilt bound,
    the floor changes no verdict and is not measured: the raw quantile);
    ``tilt_rad`` the angle between that plane's normal and the grasp's
    approach; ``n_points`` the measured points in the disk.
    """

    passed: bool
    residual_m: float
    tilt_rad: float
    n_points: int


#: Fewest measured points in a lip disk for its plane to be checked.
MIN_SEAL_POINTS = 12


def _crop_rays(st: ObjectState) -> np.ndarray:
    """The crop's pixel rays ``((u - cx) / fx, (v - cy) / fy, 1)``, (h, w, 3) float64.

    Made once per object, for every seal check's window."""
    if st.rays is None:
        assert st.points is not None
        k = st.frame.intrinsics
        h, w = st.points.shape[:2]
        rays = np.empty((h, w, 3))
        rays[..., 0] = ((np.arange(st.crop[2], st.crop[2] + w) - k.cx) / k.fx)[None, :]
        rays[..., 1] = ((np.arange(st.crop[0], st.crop[0] + h) - k.cy) / k.fy)[:, None]
        rays[..., 2] = 1.0
        st.rays = rays
    return st.rays


def _lip_reach(st: ObjectState, p: np.ndarray) -> tuple[int, int]:
    """Rows and columns from the contact pixel within which every pixel under the lip lies.

    A lip point ``q = p + d`` (``|d| <= r``) is imaged ``fx |d_x - a d_z| / (p_z + d_z)`` columns
    from ``p``'s pixel, ``a = p_x / p_z``: at most ``fx r sqrt(1 + a**2) / (p_z - r)``, whatever
    the lip's tilt (rows likewise with ``fy`` and ``p_y``). Without a finite point beyond
    ``r``, a window of ``r`` at 1 mm (the crop, in practice: the check finds no points).
    """
    assert st.ctx is not None
    r_m = st.params.cup_radius_m
    x, y, z = p.tolist()
    k = st.frame.intrinsics
    if not (z > r_m and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        # No finite point beyond the lip: no bound.
        reach = math.ceil(radius_to_pixels(r_m, 1e-3, st.ctx.f_px)) + 1
        return reach, reach
    scale = r_m / (z - r_m)
    reach_c = math.ceil(k.fx * scale * math.hypot(1.0, x / z)) + 1
    reach_r = math.ceil(k.fy * scale * math.hypot(1.0, y / z)) + 1
    return reach_r, reach_c


def _percentile(values: np.ndarray, q: float) -> float:
    """``np.percentile(values, q)`` of 1-D float64 ``values`` (numpy's default linear method).

    Bit for bit numpy's arithmetic (the virtual index ``(n - 1) q / 100``, its
    two neighbours in order, interpolated from the nearer one; NaN when any
    value is NaN), with one partition instead of its general machinery: the
    seal check takes this quantile of every lip disk it fits.
    """
    n = int(values.shape[0])
    index = (n - 1) * (q / 100)
    if index >= n - 1:  # numpy takes the last value at indexes -1 and -1
        lo = hi = n - 1
        gamma = index + 1
    else:
        lo = math.floor(index)
        hi, gamma = lo + 1, index - lo
    part = np.partition(values, sorted({lo, hi, n - 1}))
    last = float(part[n - 1])
    if math.isnan(last):
        return last
    below, above = float(part[lo]), float(part[hi])
    diff = above - below
    value: float = above - diff * (1 - gamma) if gamma >= 0.5 else below + diff * gamma
    return value


def _lip_points(st: ObjectState, valid: np.ndarray, row: int, col: int,
                approach: np.ndarray) -> np.ndarray:
    """(n, 3) float64: the ``valid`` raw points under the lip at crop pixel ``(row, col)``, metres.

    Relative to the contact point, in row-major pixel order (see :func:`_disk_residual`).
    """
    assert st.raw_points is not None
    p = st.raw_points[row, col].astype(np.float64)
    r_m = st.params.cup_radius_m
    reach_r, reach_c = _lip_reach(st, p)
    h, w = valid.shape
    r0, r1 = max(row - reach_r, 0), min(row + reach_r + 1, h)
    c0, c1 = max(col - reach_c, 0), min(col + reach_c + 1, w)
    rays = _crop_rays(st)[r0:r1, c0:c1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = float(approach @ p) / (rays @ approach)
    hit = rays * t[..., None] - p
    under = np.einsum("ijk,ijk->ij", hit, hit) <= r_m * r_m
    under &= t > 0
    under &= valid[r0:r1, c0:c1]
    q: np.ndarray = st.raw_points[r0:r1, c0:c1][under].astype(np.float64) - p
    return q


def _plane_residual(q: np.ndarray, vecs: np.ndarray) -> tuple[float, np.ndarray, int]:
    """The 95th percentile |residual| of centred points ``q`` from the plane of normal ``vecs[:, 0]``."""
    normal = vecs[:, 0]
    return _percentile(np.abs(q @ normal), 95), normal, int(q.shape[0])


def _disk_residual(st: ObjectState, valid: np.ndarray, row: int, col: int,
                   approach: np.ndarray) -> tuple[float, np.ndarray, int]:
    """The lip disk at crop pixel ``(row, col)``: 95th percentile |plane residual|, normal, points.

    The disk is what the camera sees under the lip: the pixels whose rays meet
    the lip's plane (through the contact point, perpendicular to
    ``approach``) within the cup radius; their ``valid`` raw points (before
    any gap was bridged) are fitted.
    Fewer than :data:`MIN_SEAL_POINTS` give ``(inf, nan, n)``.
    """
    q = _lip_points(st, valid, row, col, approach)
    if q.shape[0] < MIN_SEAL_POINTS:
        return math.inf, np.full(3, np.nan), int(q.shape[0])
    q = q - q.mean(axis=0)
    return _plane_residual(q, np.linalg.eigh(q.T @ q)[1])


#: Support disks beside the object whose residual quantile gives the seal check's floor.
SEAL_FLOOR_DISKS = 24


def _seal_floor(st: ObjectState) -> float:
    """The residual quantile of :func:`_disk_residual` on flat support beside the object (metres).

    The median over up to :data:`SEAL_FLOOR_DISKS` disks wholly on the
    support; without enough of them, 0 (nothing is taken off: the check is
    then stricter, never looser). Computed once per object; the disks' planes
    are solved in one batch.
    """
    if "seal_floor_m" in st.diagnostics:
        return float(st.diagnostics["seal_floor_m"])
    assert st.ctx is not None
    floor = 0.0
    background = st.background
    if background is not None and np.count_nonzero(background) >= MIN_FLOOR_PIXELS:
        inner = cv2.erode(background.view(np.uint8), np.ones((3, 3), np.uint8),
                          iterations=max(1, math.ceil(st.ctx.cup_radius_px))).view(bool)
        rows, cols = np.nonzero(inner)
        if rows.size >= SEAL_FLOOR_DISKS:
            pick = st.rng.choice(rows.size, SEAL_FLOOR_DISKS, replace=False)
            assert st.samples is not None  # the support's own raw samples
            support = background & st.samples
            disks = [_lip_points(st, support, int(rows[i]), int(cols[i]), st.approach)
                     for i in pick]
            disks = [q - q.mean(axis=0) for q in disks if q.shape[0] >= MIN_SEAL_POINTS]
            vals = []  # as _disk_residual's, the planes solved in one batch
            if disks:
                vecs = np.linalg.eigh(np.stack([q.T @ q for q in disks]))[1]
                vals = [_plane_residual(q, v)[0] for q, v in zip(disks, vecs)]
            finite = [v for v in vals if math.isfinite(v)]
            if len(finite) >= SEAL_FLOOR_DISKS // 2:
                floor = float(np.median(finite))
    st.diagnostics["seal_floor_m"] = floor
    return floor


def seal_check(st: ObjectState, row: int, col: int, approach: np.ndarray) -> SealCheck:
    """Hold the lip disk at crop pixel ``(row, col)`` to the cup's physics.

    The plane through the disk's measured points (:func:`_disk_residual`)
    must leave a 95th-percentile residual, the same quantile on the support
    beside the object removed in quadrature (:func:`_seal_floor`), of at most
    ``seal_residual_per_diameter * cup_diameter_m``, and its normal must lie
    within ``seal_tilt_rad`` of ``approach``.
    """
    assert st.samples is not None and st.crop_mask is not None
    params = st.params
    # Every raw sample of the object under the lip, as the sensor gave it: a bridged
    # gap is a mean, which would hide a residual, and a discontinuity or the support
    # seen through the object under the lip is what the lip meets or leaks over.
    if st.lip_samples is None:
        st.lip_samples = st.samples & st.crop_mask
    residual, normal, n = _disk_residual(st, st.lip_samples, row, col, approach)
    if not math.isfinite(residual):
        return SealCheck(False, math.inf, math.pi, n)
    tilt_rad = math.acos(min(abs(float(normal @ approach)), 1.0))
    bound = params.seal_residual_per_diameter * params.cup_diameter_m
    if residual <= bound or tilt_rad > params.seal_tilt_rad:
        # Taking a floor off can only lower the residual: it changes no verdict
        # here, so it is not measured (the object's own generator draws it when
        # first needed, so the verdicts do not depend on the order of checks).
        return SealCheck(tilt_rad <= params.seal_tilt_rad, residual, tilt_rad, n)
    floor = _seal_floor(st)
    excess = math.sqrt(max(residual * residual - floor * floor, 0.0))
    return SealCheck(excess <= bound, excess, tilt_rad, n)


def _verified_pick(st: ObjectState, cand_pts: np.ndarray, cand_score: np.ndarray,
                   centroid: np.ndarray, er: np.ndarray, ec: np.ndarray) -> tuple[int, bool]:
    """The rule's pick, after demoting confident candidates whose lip disk fails :func:`seal_check`.

    A failed candidate, and every candidate within half a cup radius of it
    (they share most of its disk), is capped just below ``s_min``; the rule then
    picks again, at most ``params.verify_attempts`` times.
    """
    assert st.a_field is not None
    params = st.params
    for attempt in range(params.verify_attempts + 1):
        first, fallback = select_by_rule(cand_pts, cand_score, centroid, st.approach,
                                         rule=params.selection, s_min=params.s_min,
                                         balance=params.balance)
        if fallback or params.verify == "none" or attempt == params.verify_attempts:
            break
        r, c = int(er[first]), int(ec[first])
        check = seal_check(st, r, c, check_approach(st.a_field[r, c]))
        if check.passed:
            break
        near = np.einsum("ij,ij->i", cand_pts - cand_pts[first], cand_pts - cand_pts[first]) \
            <= (0.5 * params.cup_radius_m) ** 2
        cand_score[near] = np.minimum(cand_score[near], np.float32(0.99 * params.s_min))
        st.diagnostics["seal_check_rejected"] = st.diagnostics.get("seal_check_rejected", 0) + 1
    if st.diagnostics.get("seal_check_rejected"):
        st.notes.append(f"{st.diagnostics['seal_check_rejected']} confident candidate(s) failed "
                        "the lip-disk seal check and were demoted")
    return first, fallback


def _unit_normal(normal: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """``normal`` as a float64 unit vector (renormalised: float32 cross products of
    near-denormal depths lose their length), or ``-approach`` when it has none."""
    n = np.asarray(normal, dtype=np.float64)
    length = float(np.linalg.norm(n))
    return n / length if length > 1e-12 and math.isfinite(length) else -approach


def select(st: ObjectState) -> str | None:
    """The selection rule (with the lip-disk seal check), the ranked candidates and one pose each."""
    assert st.eligible is not None and st.smooth is not None and st.points is not None
    assert st.a_field is not None and st.theta is not None and st.f is not None
    assert st.est is not None and st.valid is not None
    params, frame = st.params, st.frame
    r0, _, c0, _ = st.crop
    at = np.flatnonzero(st.eligible)  # row-major, as a boolean mask would gather them
    cand_pts = np.take(st.points.reshape(-1, 3), at, axis=0).astype(np.float64)
    cand_score = st.smooth[st.eligible]
    er, ec = np.divmod(at, st.eligible.shape[1])
    centroid = np.array(cv2.mean(st.points, mask=st.valid.view(np.uint8))[:3])
    first, fallback = _verified_pick(st, cand_pts, cand_score, centroid, er, ec)
    picks = rank_candidates(cand_pts, cand_score, first, radius_m=params.cup_radius_m,
                            n=params.n_candidates)
    normals = st.est.normals if st.cup_normals is None else st.cup_normals
    for rank, i in enumerate(picks):
        r, c = int(er[i]), int(ec[i])
        a = check_approach(st.a_field[r, c])
        confident = bool(cand_score[i] >= params.s_min)
        if rank > 0 and confident and params.verify == "seal":
            confident = seal_check(st, r, c, a).passed
        pose = grasp_pose(cand_pts[i], a)
        st.grasps.append(Grasp(
            pixel_uv=(int(c + c0), int(r + r0)),
            point_m=cand_pts[i],
            normal=_unit_normal(normals[r, c], a),
            approach=a,
            grasp2cam=pose,
            score=float(cand_score[i]),
            flatness=float(st.f[r, c]),
            tilt_deg=float(np.degrees(st.theta[r, c])),
            method=st.method_name,
            fallback=bool(fallback) if rank == 0 else not confident,
            grasp2base=None if frame.cam2base is None else frame.cam2base @ pose,
        ))
    st.smooth[st.eligible] = cand_score  # the demoted scores, for the score map
    st.fallback = bool(fallback)
    if fallback:
        st.notes.append(f"no point reached s_min={params.s_min}; global maximum used")
    assert st.ctx is not None
    st.diagnostics.update(depth_m=st.ctx.depth_m, cup_radius_px=st.ctx.cup_radius_px,
                          noise_floor=st.floor, noise_floor_source=st.floor_source,
                          plane_floor_m=st.plane_floor, best_score=float(cand_score.max()))
    return None


#: The stages in the order :func:`geosuction.pipeline.score_object` runs them.
STAGES: tuple[tuple[str, Callable[[ObjectState], str | None]], ...] = (
    ("backproject", crop),
    ("visibility", visibility),
    ("surface", surface),
    ("support", support),
    ("flatness", flatness),
    ("cup_plane", cup_plane),
    ("tilt", tilt),
    ("footprint", footprint),
    ("select", select),
)


def run(st: ObjectState) -> str | None:
    """Run :data:`STAGES` on ``st``, timing each; the first reason to stop, or None."""
    for name, stage in STAGES:
        t = time.perf_counter()
        reason = stage(st)
        st.timings[name] = (time.perf_counter() - t) * 1e3
        if reason is not None:
            return reason
    return None
