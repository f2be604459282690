"""Compose the stages: frame -> masks -> clouds -> method -> tilt -> footprint -> select -> pose.

The pipeline knows no method by name: it looks the method up in
:data:`geosuction.methods.METHODS` and hands it the object's metric scales,
already converted to pixels (:class:`~geosuction.methods.base.ObjectContext`).

>>> import geosuction as gs
>>> result = gs.score_frame(gs.read_frame("frame.npz"), method="ransac")  # doctest: +SKIP
>>> [g.point_m for g in result.grasps if g is not None]  # doctest: +SKIP
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import cv2
import numpy as np

from . import kernels
from .approach import approach_field, check_approach, check_support_approach, tilt_angle
from .cloud import MIN_SIZING_DEPTH_M, depth_to_points, radius_to_pixels, sizing_depth, valid_depth
from .footprint import cup_support, disk_kernel, fill_small_holes, footprint_average
from .frame import Frame, check_masks
from .methods import METHODS, ObjectContext
from .methods.ransac import sphere_window_px
from .moments import local_planes
from .params import ScoringParams
from .pose import grasp_pose
from .result import FrameResult, Grasp, ObjectResult
from .scene import Plane, estimate_approach, fraction_support, segment_objects
from .select import rank_candidates, select_by_rule
from .terms import tilt_feasibility
from .workspace import Workspace

__all__ = ["METHODS", "score_frame", "score_object", "object_context", "object_rng",
           "estimate_approach"]

#: Largest cup radius in pixels that is scored: the bound on every window's size
#: (a 15 mm cup at 0.3 m on a 12 MP camera is about 75 px; beyond this the
#: intrinsics or the depth unit are wrong, and the windows would need GiB).
MAX_CUP_RADIUS_PX = 160
#: Background pixels (support surface beside the object) needed to measure a noise floor.
MIN_FLOOR_PIXELS = 150
#: At most this many of them are evaluated (the floor is a median).
FLOOR_SAMPLES = 400
#: Background within this distance of the support plane counts as flat support.
FLOOR_PLANE_BAND_M = 0.005


def _ms(t: float) -> float:
    return (time.perf_counter() - t) * 1e3


def object_context(depth_m: np.ndarray, f_px: float, params: ScoringParams,
                   max_offaxis: float = 0.0) -> ObjectContext:
    """The object's scales in pixels, from its valid depths (metres).

    The sizing depth is the median of the depths that are at least
    ``max(MIN_SIZING_DEPTH_M, 2.5 * cup radius)``; the RANSAC sphere window is
    sized from their 2nd percentile and the off-axis factor, so one stray near
    pixel never sizes a window. Raises ``ValueError`` when no depth qualifies.
    """
    r = params.cup_radius_m
    floor = max(MIN_SIZING_DEPTH_M, 2.5 * r)
    z, z_near = sizing_depth(depth_m, min_depth_m=floor, percentile=(50.0, 2.0))
    cup_px = max(radius_to_pixels(r, z, f_px), 0.5)
    window = max(3, int(round(params.window_scale * 2.0 * cup_px)) | 1)
    sphere = max(sphere_window_px(r, z_near, f_px, max_offaxis), 1.0)
    return ObjectContext(f_px=float(f_px), depth_m=z, cup_radius_m=r, cup_radius_px=cup_px,
                         sphere_radius_px=sphere, window_px=window)


def object_rng(base: np.random.SeedSequence, key: tuple[int, ...]) -> np.random.Generator:
    """An object's own random stream: the frame's seed and a key from the object itself.

    Keyed by the mask's bounding box and pixel count, not by its position in
    the list, so an object scores the same alone and among others, in any order.
    """
    return np.random.default_rng(np.random.SeedSequence(base.entropy, spawn_key=tuple(key)))


def _seed_sequence(rng: Any) -> np.random.SeedSequence:
    if isinstance(rng, np.random.SeedSequence):
        return rng
    if isinstance(rng, np.random.Generator):
        return np.random.SeedSequence(int(rng.integers(0, 2**63)))
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)
                       and rng >= 0):
        return np.random.SeedSequence(None if rng is None else int(rng))
    raise ValueError(f"rng must be None, a non-negative int, a SeedSequence or a Generator, "
                     f"got {rng!r}")


def _noise_floor(method: Any, est: Any, points: np.ndarray, valid: np.ndarray,
                 background: np.ndarray | None, ctx: ObjectContext, mparams: Any,
                 rng: np.random.Generator, eligible: np.ndarray) -> tuple[float, str]:
    """The method's statistic on flat support beside the object, else the object's flattest fifth."""
    if background is not None and np.count_nonzero(background) >= MIN_FLOOR_PIXELS:
        inner = cv2.erode(background.view(np.uint8), np.ones((3, 3), np.uint8),
                          iterations=max(1, int(round(ctx.cup_radius_px)))).view(bool)
        rows, cols = np.nonzero(inner)
        if rows.size >= 30:
            pick = rng.choice(rows.size, min(rows.size, FLOOR_SAMPLES), replace=False)
            query = np.zeros_like(background)
            query[rows[pick], cols[pick]] = True
            bg = method.estimate(points, background, ctx=ctx, params=mparams, rng=rng,
                                 query=query)
            stat = bg.statistic[bg.ok & query]
            stat = stat[np.isfinite(stat)]
            if stat.size >= 20:
                return float(np.median(stat)), "support"
    stat = est.statistic[eligible & est.ok]
    stat = stat[np.isfinite(stat)]
    if stat.size:
        return float(np.percentile(stat, 20)), "object"
    return 0.0, "none"


def _plane_floor(points: np.ndarray, background: np.ndarray | None, disk: np.ndarray,
                 cup_rms: np.ndarray, eligible: np.ndarray, rng: np.random.Generator) -> float:
    """RMS from its plane of a cup disk on flat support beside the object (metres).

    The median over the background pixels whose whole disk is background; the
    object's flattest fifth when there is too little background.
    """
    if background is not None and np.count_nonzero(background) >= MIN_FLOOR_PIXELS:
        # Only the disks that are 95 % background are solved (min_count).
        _, rms, _, ok = local_planes(points, background, disk, min_count=0.95 * disk.sum())
        vals = rms[ok]
        if vals.size >= 20:
            return float(np.median(vals))
    vals = cup_rms[eligible]
    vals = vals[np.isfinite(vals)]
    return float(np.percentile(vals, 20)) if vals.size else 0.0


def _tilt_scores(points: np.ndarray, est: Any, ok: np.ndarray, eligible: np.ndarray,
                 solved: np.ndarray, cup_normals: np.ndarray | None, f: np.ndarray,
                 a_s: np.ndarray, params: ScoringParams
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The approach field, the tilt and the point score (the reference of ``kernels.tilt_scores``)."""
    a_field = np.empty(points.shape, dtype=np.float32)
    a_field[...] = a_s.astype(np.float32)
    if params.approach != "support":
        assert cup_normals is not None  # solved whenever the policy needs it
        # Elsewhere the cup normal is zero, whose approach is the support approach.
        a_field[solved] = approach_field(cup_normals[solved], a_s, params.approach,
                                         cone_rad=params.cone_rad)
    # The cup meets the surface at its own scale: with a per-grasp approach the
    # tilt is that of the cup disk's plane (0 inside the cone, the excess
    # beyond it); with the fixed support approach it is the method's normal's
    # (the paper). Computed where the score is (ok; the candidates are in it).
    tilt_normals = est.normals[ok]
    if cup_normals is not None:  # solved on the candidates only; elsewhere the method's
        tilt_normals[eligible[ok]] = cup_normals[eligible]
    theta = np.zeros(ok.shape, dtype=np.float32)
    theta[ok] = tilt_angle(tilt_normals, a_field[ok])
    s = np.zeros(ok.shape, dtype=np.float32)
    s[ok] = (f[ok] * tilt_feasibility(theta[ok], params.max_tilt_rad, params.tilt_band_rad)
             ).astype(np.float32)
    return a_field, theta, s


def score_object(
    frame: Frame,
    mask: np.ndarray,
    approach: np.ndarray,
    params: ScoringParams,
    method: str,
    *,
    index: int = 0,
    label: str | None = None,
    rng: Any = None,
    score_map: np.ndarray | None = None,
    others: np.ndarray | None = None,
    plane: Plane | None = None,
    _patches: list[Any] | None = None,
    _box: tuple[int, int, int, int] | None = None,
) -> ObjectResult:
    """Score one instance mask of ``frame``; only its bounding box (plus a margin) is processed.

    Parameters
    ----------
    frame : Frame
    mask : (H, W) bool
    approach : (3,) float
        The support approach (normalised here if it is not unit).
    params : ScoringParams
    method : str
        A key of :data:`METHODS`.
    rng : seed, SeedSequence or Generator
        This object's random stream (see :func:`object_rng`).
    score_map : (H, W) float32, optional
        Receives the footprint-averaged scores of the object's pixels.
    others : (H, W) bool, optional
        Pixels of any object (the union of the frame's masks): never support.
    plane : Plane, optional
        The support plane: background within 5 mm of it gives the noise floor.
    _patches : list, optional
        Internal (parallel :func:`score_frame`): receives the score-map patch
        ``(r0, c0, ok, scores)`` instead of writing ``score_map``, so that the
        patches are written in object order.
    _box : (x, y, w, h), optional
        Internal: the mask's bounding rectangle (``cv2.boundingRect``), when known.
    """
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    if not isinstance(params, ScoringParams):
        raise TypeError(f"params must be a ScoringParams, got {type(params).__name__}")
    m = METHODS[method]
    mparams = params.for_method(method)
    a_s = check_approach(approach)
    rng = np.random.default_rng(rng)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    depth = frame.depth_m
    h, w = frame.shape
    mask = np.asarray(mask)
    if mask.shape != (h, w):
        raise ValueError(f"mask has shape {mask.shape} but the frame is {h}x{w}")
    mask = np.ascontiguousarray(check_masks(mask[None], (h, w), name="mask")[0])
    # _box: the mask's bounding rectangle when score_frame has it already.
    bc, br, bw, bh = cv2.boundingRect(mask.view(np.uint8)) if _box is None else _box
    box_mask = mask[br : br + bh, bc : bc + bw]
    box_valid = box_mask & valid_depth(depth[br : br + bh, bc : bc + bw])
    n_pixels = int(np.count_nonzero(box_mask))
    n_valid = int(np.count_nonzero(box_valid))
    notes: list[str] = []
    diagnostics: dict[str, Any] = {}

    def done(reason: str | None, grasp: Grasp | None = None,
             candidates: Any = ()) -> ObjectResult:
        timings["total"] = _ms(t0)
        return ObjectResult(index, label, grasp, reason, tuple(candidates), n_pixels, n_valid,
                            timings, diagnostics)

    if n_valid < params.min_object_pixels:
        return done(f"only {n_valid} valid depth pixels in the mask "
                    f"(min_object_pixels={params.min_object_pixels})")
    k = frame.intrinsics
    corners_u = (np.array([bc, bc + bw]) - k.cx) / k.fx
    corners_v = (np.array([br, br + bh]) - k.cy) / k.fy
    offaxis = float(max(np.abs(corners_u).max(), np.abs(corners_v).max()))
    try:
        ctx = object_context(depth[br : br + bh, bc : bc + bw][box_valid], k.f_px, params, offaxis)
    except ValueError as exc:
        return done(f"cannot size the cup: {exc}")
    if ctx.cup_radius_px > MAX_CUP_RADIUS_PX or ctx.sphere_radius_px > 2 * MAX_CUP_RADIUS_PX:
        return done(f"the cup would span {ctx.cup_radius_px:.0f} px in radius at "
                    f"{ctx.depth_m:.3g} m (f = {k.f_px:.3g} px): more than {MAX_CUP_RADIUS_PX} px "
                    "is no camera a suction cell uses; check the intrinsics and the depth unit")
    margin = int(math.ceil(max(ctx.window_px / 2, 2 * ctx.cup_radius_px + params.mask_margin_px,
                               ctx.sphere_radius_px))) + 2
    vc, vr, vw, vh = cv2.boundingRect(box_valid.view(np.uint8))
    r0, r1 = max(br + vr - margin, 0), min(br + vr + vh + margin, h)
    c0, c1 = max(bc + vc - margin, 0), min(bc + vc + vw + margin, w)
    t = time.perf_counter()
    points, crop_valid = depth_to_points(depth[r0:r1, c0:c1], k.crop(r0, c0, r1 - r0, c1 - c0))
    crop_mask = mask[r0:r1, c0:c1]
    valid = crop_mask & crop_valid
    timings["backproject"] = _ms(t)

    t = time.perf_counter()
    est = m.estimate(points, valid, ctx=ctx, params=mparams, rng=rng)
    timings["surface"] = _ms(t)
    timings.update({f"surface_{k_}": v for k_, v in est.timings_ms.items()})
    ok = est.ok & valid
    if not ok.any():
        return done(f"{method}: no surface estimate on the object's {n_valid} valid pixels")

    # Where the cup may rest: the whole disk on the object, clear of the mask error.
    t = time.perf_counter()
    cup_px = ctx.cup_radius_px
    if params.support == "cup":
        region = (fill_small_holes(crop_mask, math.pi * cup_px * cup_px) if params.fill_holes
                  else valid)
        eligible, clearance = cup_support(region, valid, cup_px, margin_px=params.mask_margin_px,
                                          min_valid_fraction=params.min_valid_fraction)
        eligible &= ok
        if not eligible.any():
            near = ok & (clearance >= clearance[ok].max() - 0.5)
            eligible = near
            notes.append(f"no pixel has the whole cup on the object {params.mask_margin_px:g} px "
                         "inside the mask; the most interior pixels are used")
    elif params.support == "fraction":
        eligible = ok & fraction_support(valid, points[..., 2], cup_px,
                                         step_tol_m=params.step_tol_m,
                                         min_fraction=params.min_support_fraction)
        if not eligible.any():
            eligible = ok
            notes.append(f"no pixel has {params.min_support_fraction:.0%} of the cup disk on the "
                         "object; support requirement relaxed")
    else:
        eligible = ok
    timings["support"] = _ms(t)

    # The noise floors of this method's statistic and of the cup-disk plane.
    t = time.perf_counter()
    floor, floor_source, plane_floor = 0.0, "none", 0.0
    background = None
    if params.noise == "estimate" and plane is not None:
        bg = crop_valid & ~(crop_mask if others is None else (others[r0:r1, c0:c1] | crop_mask))
        background = bg & (np.abs(plane.distance(points)) < FLOOR_PLANE_BAND_M)
    if params.noise == "estimate":
        floor, floor_source = _noise_floor(m, est, points, valid, background, ctx, mparams, rng,
                                           eligible)
    f = m.flatness(est.statistic, floor, ctx=ctx, params=mparams, norm=params.flatness_norm)
    if est.penalty is not None:
        f = f * est.penalty
    timings["flatness"] = _ms(t)

    # The cup disk's own plane: the geometric support and the normal the approach follows.
    # Everything per candidate is computed on the candidates only (index arrays).
    t = time.perf_counter()
    cup_normals = None
    plane_term = None
    solved = eligible.copy()  # the pixels whose cup plane is solved
    if params.support == "cup" or params.approach != "support":
        disk = disk_kernel(cup_px)
        cup_normals, cup_rms, _, cup_ok = local_planes(points, valid, disk, where=eligible)
        # A surface seen nearly edge-on is not measured by any depth sensor (its
        # footprint is a sliver of pixels, its depth the flank of a stereo match).
        p_s, n_s = points[solved], cup_normals[solved]
        ray = p_s / np.maximum(np.linalg.norm(p_s, axis=-1, keepdims=True), 1e-9)
        cos_view = np.abs(np.einsum("...i,...i->...", n_s, ray))
        cup_ok[solved] &= cos_view >= np.float32(np.cos(params.max_view_rad))
        eligible &= cup_ok
        if not eligible.any():
            return done(f"{method}: no cup-scale plane on the object's {n_valid} valid pixels")
        if params.support == "cup":
            if params.noise == "estimate":
                plane_floor = _plane_floor(points, background, disk, cup_rms, eligible, rng)
            rms_e = cup_rms[eligible]
            excess = np.sqrt(np.maximum(rms_e * rms_e - np.float32(plane_floor) ** 2, 0.0))
            plane_term = np.clip(1.0 - excess / np.float32(params.plane_tol_m), 0.0, 1.0)
    timings["cup_plane"] = _ms(t)

    # The approach of every candidate, the tilt term, the point score.
    t = time.perf_counter()
    fast = kernels.compiled()
    if fast is not None:  # one compiled pass, the same steps
        a_field, theta, s = fast.tilt_scores(
            np.ascontiguousarray(ok),
            np.ascontiguousarray(eligible if cup_normals is not None else np.zeros_like(ok)),
            solved,
            np.ascontiguousarray(est.normals, dtype=np.float32),
            np.zeros_like(est.normals, dtype=np.float32) if cup_normals is None else cup_normals,
            np.ascontiguousarray(f, dtype=np.float32), a_s.astype(np.float32),
            {"support": 0, "normal": 1, "cone": 2}[params.approach],
            float(np.cos(params.cone_rad)), float(np.sin(params.cone_rad)),
            np.float32(params.max_tilt_rad - params.tilt_band_rad),
            np.float32(2.0 * params.tilt_band_rad))
    else:
        a_field, theta, s = _tilt_scores(points, est, ok, eligible, solved, cup_normals, f,
                                         a_s, params)
    timings["tilt"] = _ms(t)

    t = time.perf_counter()
    smooth, _ = footprint_average(s, ok, cup_px, where=ok)  # read only on ok pixels
    if plane_term is not None:
        # The support term caps the score rather than multiplying it: it measures
        # the flatness f already carries, at the cup's scale instead of the
        # method's (a product would count a gentle curvature twice).
        smooth[eligible] = np.minimum(smooth[eligible], plane_term)
    timings["footprint"] = _ms(t)

    t = time.perf_counter()
    cand_pts = points[eligible].astype(np.float64)
    cand_score = smooth[eligible]
    centroid = np.array(cv2.mean(points, mask=valid.view(np.uint8))[:3])
    first, fallback = select_by_rule(cand_pts, cand_score, centroid, a_s, rule=params.selection,
                                     s_min=params.s_min, balance=params.balance)
    picks = rank_candidates(cand_pts, cand_score, first, radius_m=params.cup_radius_m,
                            n=params.n_candidates)
    er, ec = np.nonzero(eligible)
    grasps = []
    for rank, i in enumerate(picks):
        r, c = int(er[i]), int(ec[i])
        a = check_approach(a_field[r, c])
        pose = grasp_pose(cand_pts[i], a)
        normal = (est.normals if cup_normals is None else cup_normals)[r, c].astype(np.float64)
        grasps.append(Grasp(
            pixel_uv=(int(c + c0), int(r + r0)),
            point_m=cand_pts[i],
            normal=normal,
            approach=a,
            grasp2cam=pose,
            score=float(cand_score[i]),
            flatness=float(f[r, c]),
            tilt_deg=float(np.degrees(theta[r, c])),
            method=method,
            fallback=bool(fallback) if rank == 0 else bool(cand_score[i] < params.s_min),
            grasp2base=None if frame.cam2base is None else frame.cam2base @ pose,
        ))
    timings["select"] = _ms(t)
    if _patches is not None:
        _patches.append((r0, c0, ok, smooth))
    elif score_map is not None:
        view = score_map[r0:r1, c0:c1]
        view[ok] = smooth[ok]
    if fallback:
        notes.append(f"no point reached s_min={params.s_min}; global maximum used")
    diagnostics.update(depth_m=ctx.depth_m, cup_radius_px=ctx.cup_radius_px,
                       noise_floor=floor, noise_floor_source=floor_source,
                       plane_floor_m=plane_floor,
                       best_score=float(cand_score.max()))
    return done("; ".join(notes) if notes else None, grasps[0], grasps)


def score_frame(
    frame: Frame,
    params: ScoringParams | None = None,
    *,
    method: str = "sobel",
    approach: np.ndarray | None = None,
    rng: Any = None,
    workers: int | None = None,
    workspace: Workspace | None = None,
) -> FrameResult:
    """Score every object of a frame and pick one suction grasp per object.

    Parameters
    ----------
    frame : Frame
        Its masks are scored one by one (never merged); a frame without masks
        is segmented first with :func:`geosuction.scene.segment_objects`.
    params : ScoringParams, optional
        Default: ``ScoringParams()`` (``geosuction.params.preset("paper")``
        for the paper's rules).
    method : str
        A key of :data:`METHODS` (``"knn"``, ``"sobel"``, ``"ransac"``).
    approach : (3,) float, optional
        The support approach (the way the cup travels), camera frame; a
        non-unit vector is normalised. Default: minus the normal of the
        support plane fitted on non-object pixels, else the optical axis.
    rng : None, int, SeedSequence or Generator
        Seeds every random stage; each object gets its own stream
        (:func:`object_rng`).
    workers : int, optional
        Threads scoring the objects in parallel (numpy and OpenCV release the
        GIL in their kernels). Default: every core this process may use;
        ``1`` scores them one after the other. The result does not depend on
        it: each object has its own random stream and the score map is
        written in object order.
    workspace : Workspace, optional
        Where the offline segmentation looks (a frame without masks only):
        :class:`geosuction.workspace.Workspace`.

    Returns
    -------
    FrameResult
    """
    if not isinstance(frame, Frame):
        raise TypeError(f"frame must be a geosuction.Frame, got {type(frame).__name__} "
                        "(read one with geosuction.read_frame)")
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    params = ScoringParams() if params is None else params
    if not isinstance(params, ScoringParams):
        raise TypeError(f"params must be a ScoringParams, got {type(params).__name__}")
    seq = _seed_sequence(rng)
    scene_rng = np.random.default_rng(seq.spawn(1)[0])
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    notes: list[str] = []
    plane = None
    mask_source = "frame"
    masks, labels = frame.masks, frame.labels
    if masks is None:
        t = time.perf_counter()
        points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
        if workspace is not None and not isinstance(workspace, Workspace):
            raise TypeError(f"workspace must be a geosuction.Workspace, got "
                            f"{type(workspace).__name__}")
        masks, plane = segment_objects(points, valid, rng=scene_rng, workspace=workspace,
                                       cam2base=frame.cam2base)
        labels = None
        mask_source = "offline"
        timings["segment"] = _ms(t)
        notes.append(f"no masks in the frame: offline segmentation found {masks.shape[0]} objects")
    t = time.perf_counter()
    exclude = masks if masks.shape[0] else None
    if approach is not None:
        a, source = check_support_approach(approach), "given"
        if plane is None and params.noise == "estimate":
            _, _, plane = estimate_approach(frame, exclude=exclude, rng=scene_rng)
    elif plane is not None:
        a, source = -plane.normal, "support_plane"
    else:
        a, source, plane = estimate_approach(frame, exclude=exclude, rng=scene_rng)
        if plane is None:
            notes.append("no support plane found: approach is the camera's optical axis")
    timings["approach"] = _ms(t)
    n_obj = masks.shape[0]
    if workers is None:
        try:
            workers = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):  # not Linux
            workers = os.cpu_count() or 1
    elif isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be None or a positive integer, got {workers!r}")
    workers = max(1, min(int(workers), n_obj))
    others: np.ndarray | None = np.asarray(masks.any(axis=0)) if n_obj > 1 else None
    score_map = np.full(frame.shape, np.nan, dtype=np.float32)

    def one(i: int, patches: list[Any] | None) -> ObjectResult:
        bc, br, bw, bh = cv2.boundingRect(np.ascontiguousarray(masks[i]).view(np.uint8))
        key = (br, bc, bh, bw, int(np.count_nonzero(masks[i, br : br + bh, bc : bc + bw])))
        return score_object(
            frame, masks[i], a, params, method, index=i,
            label=None if labels is None else labels[i], rng=object_rng(seq, key),
            score_map=score_map, others=others, plane=plane, _patches=patches,
            _box=(bc, br, bw, bh),
        )

    if workers <= 1:
        objects = [one(i, None) for i in range(n_obj)]
    else:
        patches: list[list[Any]] = [[] for _ in range(n_obj)]
        with ThreadPoolExecutor(max_workers=workers) as pool:
            # Largest objects first, so no thread is left with a big one at the end.
            order = sorted(range(n_obj), key=lambda i: -int(np.count_nonzero(masks[i])))
            futures = {i: pool.submit(one, i, patches[i]) for i in order}
            objects = [futures[i].result() for i in range(n_obj)]
        for patch in patches:  # in object order, as the serial loop writes them
            for r0, c0, ok, smooth in patch:
                view = score_map[r0 : r0 + ok.shape[0], c0 : c0 + ok.shape[1]]
                view[ok] = smooth[ok]
    timings["objects"] = sum(o.timings_ms.get("total", 0.0) for o in objects)
    timings["total"] = _ms(t0)
    return FrameResult(
        method=method,
        objects=tuple(objects),
        approach=a,
        approach_source=source,
        params=params.to_dict(),
        timings_ms=timings,
        source=frame.meta.get("source"),
        mask_source=mask_source,
        score_map=score_map,
        masks=masks,
        notes=tuple(notes),
    )
