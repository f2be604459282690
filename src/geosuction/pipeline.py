"""Compose the stages: frame -> masks -> clouds -> surface terms -> footprint -> grasp.

>>> import geosuction as gs
>>> result = gs.score_frame(gs.read_frame("frame.npz"), method="ransac")  # doctest: +SKIP
>>> [g.point_m for g in result.grasps if g is not None]  # doctest: +SKIP
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import cv2
import numpy as np

from .cloud import depth_to_points, valid_depth
from .footprint import footprint_average
from .frame import Frame
from .normals import normals_knn, normals_sobel
from .params import ScoringParams
from .planes import local_ransac
from .pose import grasp_pose
from .result import FrameResult, Grasp, ObjectResult
from .segment import depth_edges, segment_objects, support_plane_from_points
from .select import rank_candidates, select_point
from .terms import (
    edge_penalty,
    flatness_from_rms,
    flatness_from_sigma,
    normal_window_sigma,
    tilt_angle,
    tilt_feasibility,
)

__all__ = [
    "METHODS",
    "SurfaceEstimate",
    "ObjectContext",
    "score_frame",
    "score_object",
    "estimate_approach",
    "object_scales",
]

OPTICAL_AXIS = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)
class SurfaceEstimate:
    """What a method returns for one object crop.

    normals : (h, w, 3) float32 unit, facing the camera
    flatness : (h, w) float32 in [0, 1], the method's f (edge penalty included)
    ok : (h, w) bool, where both were estimated
    timings_ms : dict, optional stage times of the method ("normals", "flatness")
    """

    normals: np.ndarray
    flatness: np.ndarray
    ok: np.ndarray
    timings_ms: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ObjectContext:
    """Per-object scales handed to a method.

    window_px : odd side of the normal-consistency window (pixels)
    cup_radius_px : cup radius in pixels at the object's median depth
    sphere_radius_px : image radius containing the cup sphere at the object's nearest point
    f_px : focal length in pixels
    """

    window_px: int
    cup_radius_px: float
    sphere_radius_px: float
    f_px: float


Method = Callable[..., SurfaceEstimate]


def _window_flatness(normals, ok, ctx: ObjectContext, params: ScoringParams,
                     sigma_tol: float) -> np.ndarray:
    sigma = normal_window_sigma(normals, ok, ctx.window_px)
    return flatness_from_sigma(sigma, sigma_tol, norm=params.flatness_norm, valid=ok)


def _ms_since(t: float) -> float:
    return (time.perf_counter() - t) * 1e3


def surface_knn(points, valid, *, ctx: ObjectContext, params: ScoringParams, rng=None):
    """KNN-PCA normals, window flatness."""
    t = time.perf_counter()
    normals, ok = normals_knn(points, valid, k=params.knn_k, center=params.knn_center,
                              search=params.knn_search,
                              window_radius_px=params.knn_window_radius_px)
    t_n, t = _ms_since(t), time.perf_counter()
    f = _window_flatness(normals, ok, ctx, params, params.sigma_tol)
    return SurfaceEstimate(normals, f, ok, {"normals": t_n, "flatness": _ms_since(t)})


def surface_sobel(points, valid, *, ctx: ObjectContext, params: ScoringParams, rng=None):
    """Sobel cross-product normals, window flatness."""
    t = time.perf_counter()
    normals, ok = normals_sobel(points, valid)
    t_n, t = _ms_since(t), time.perf_counter()
    f = _window_flatness(normals, ok, ctx, params, params.sigma_tol_sobel)
    return SurfaceEstimate(normals, f, ok, {"normals": t_n, "flatness": _ms_since(t)})


def surface_ransac(points, valid, *, ctx: ObjectContext, params: ScoringParams, rng=None):
    """Local RANSAC planes on the cup sphere, RMS flatness, edge penalty.

    Timings: "normals" is the local RANSAC (planes and their inlier RMS),
    "flatness" the RMS-to-f mapping and the edge penalty.
    """
    t = time.perf_counter()
    normals, rms, ok = local_ransac(
        points, valid,
        radius_m=params.cup_radius_m,
        window_radius_px=ctx.sphere_radius_px,
        inlier_tol_m=params.inlier_tol_m,
        n_hypotheses=params.ransac_hypotheses,
        eval_points=params.ransac_eval_points,
        stride=params.ransac_stride,
        rng=rng,
    )
    t_n, t = _ms_since(t), time.perf_counter()
    f = flatness_from_rms(rms, params.seal_tol_m)
    if params.edge_penalty:
        f = f * edge_penalty(valid, points[..., 2], ctx.f_px, params.cup_radius_m)
    f = np.where(ok, f, 0.0).astype(np.float32)
    return SurfaceEstimate(normals, f, ok, {"normals": t_n, "flatness": _ms_since(t)})


#: The scoring methods: name -> function(points, valid, *, ctx, params, rng) -> SurfaceEstimate.
METHODS: Mapping[str, Method] = {
    "knn": surface_knn,
    "sobel": surface_sobel,
    "ransac": surface_ransac,
}


def object_scales(depth_m: np.ndarray, f_px: float, params: ScoringParams) -> ObjectContext:
    """Pixel scales of the cup for an object with these valid depths (metres)."""
    z_med = float(np.median(depth_m))
    z_min = float(np.min(depth_m))
    r_px = params.cup_radius_m * f_px / z_med
    window = max(3, int(round(params.window_scale * 2.0 * r_px)) | 1)
    sphere = params.cup_radius_m * f_px / max(z_min - params.cup_radius_m, 1e-3)
    return ObjectContext(window, max(r_px, 0.5), max(sphere, 1.0), f_px)


def estimate_approach(
    frame: Frame, *, exclude: np.ndarray | None = None, rng=None, max_points: int = 20000
) -> tuple[np.ndarray, str, object]:
    """Default approach: minus the support-plane normal, else the optical axis.

    Only a regular grid of about ``max_points`` pixels is back-projected and
    searched for the plane (never the whole frame).

    Parameters
    ----------
    frame : Frame
    exclude : (H, W) or (N, H, W) bool, optional
        Pixels that are not support (e.g. the instance masks; with N masks
        their union is taken on the sampled grid only).
    rng : seed or Generator
    max_points : int
        Grid size budget.

    Returns
    -------
    ``(approach (3,), source, plane)`` with source ``"support_plane"`` or
    ``"optical_axis"``.
    """
    h, w = frame.shape
    step = max(1, int(math.ceil(math.sqrt(h * w / max_points))))
    k = frame.intrinsics
    depth = frame.depth_m[::step, ::step]
    grid_k = type(k)(k.fx / step, k.fy / step, k.cx / step, k.cy / step,
                     depth.shape[1], depth.shape[0])
    points, valid = depth_to_points(depth, grid_k)
    if exclude is not None:
        ex = np.asarray(exclude, dtype=bool)
        ex = ex[..., ::step, ::step]
        exclude = ex.any(axis=0) if ex.ndim == 3 else ex
    plane = support_plane_from_points(points, valid, exclude=exclude, max_points=max_points,
                                      rng=rng)
    if plane is None:
        return OPTICAL_AXIS.copy(), "optical_axis", None
    return -plane.normal, "support_plane", plane


def _check_approach(approach) -> np.ndarray:
    a = np.asarray(approach, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
        raise ValueError(f"approach must be a finite non-zero 3-vector, got {a.tolist()}")
    return a / np.linalg.norm(a)


def score_object(
    frame: Frame,
    mask: np.ndarray,
    approach: np.ndarray,
    params: ScoringParams,
    method: str,
    *,
    index: int = 0,
    label: str | None = None,
    rng=None,
    score_map: np.ndarray | None = None,
) -> ObjectResult:
    """Score one instance mask of ``frame``; only its bounding box is processed.

    ``score_map`` (H, W) float32, when given, receives the footprint-averaged
    scores of the object's pixels.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    depth = frame.depth_m
    h, w = frame.shape
    # Only the mask's bounding box is ever looked at: the one full-frame pass
    # is OpenCV's bounding-rectangle scan of the (uint8 view of the) mask.
    mask = np.ascontiguousarray(mask, dtype=bool)
    bc, br, bw, bh = cv2.boundingRect(mask.view(np.uint8))
    box_mask = mask[br : br + bh, bc : bc + bw]
    box_valid = box_mask & valid_depth(depth[br : br + bh, bc : bc + bw])
    n_pixels = int(np.count_nonzero(box_mask))
    n_valid = int(np.count_nonzero(box_valid))

    def done(reason: str | None, grasp=None, candidates=()) -> ObjectResult:
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return ObjectResult(index, label, grasp, reason, tuple(candidates), n_pixels, n_valid,
                            timings)

    if n_valid < params.min_object_pixels:
        return done(f"only {n_valid} valid depth pixels in the mask "
                    f"(min_object_pixels={params.min_object_pixels})")
    vc, vr, vw, vh = cv2.boundingRect(box_valid.view(np.uint8))
    ctx = object_scales(depth[br : br + bh, bc : bc + bw][box_valid], frame.intrinsics.f_px,
                        params)
    margin = int(math.ceil(max(ctx.window_px / 2, ctx.cup_radius_px, ctx.sphere_radius_px))) + 2
    r0, r1 = max(br + vr - margin, 0), min(br + vr + vh + margin, h)
    c0, c1 = max(bc + vc - margin, 0), min(bc + vc + vw + margin, w)
    crop_k = frame.intrinsics.crop(r0, c0, r1 - r0, c1 - c0)
    t = time.perf_counter()
    points, crop_valid = depth_to_points(depth[r0:r1, c0:c1], crop_k)
    valid = mask[r0:r1, c0:c1] & crop_valid
    timings["backproject"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    est = METHODS[method](points, valid, ctx=ctx, params=params, rng=rng)
    timings["surface"] = (time.perf_counter() - t) * 1e3
    timings.update(est.timings_ms)
    ok = est.ok & valid
    if not ok.any():
        return done(f"{method}: no surface estimate on the object's {n_valid} valid pixels")

    t = time.perf_counter()
    theta = tilt_angle(est.normals, approach.astype(np.float32))
    g = tilt_feasibility(theta, params.max_tilt_rad, params.tilt_band_rad)
    s = np.where(ok, est.flatness * g, 0.0).astype(np.float32)
    timings["tilt"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    # The cup needs object surface under its whole disk: pixels next to a depth
    # step larger than the cup's compliance do not count as support.
    support = valid & ~depth_edges(points[..., 2], valid, jump_m=params.step_tol_m, jump_rel=0.0)
    smooth, coverage = footprint_average(s, ok, ctx.cup_radius_px, support=support)
    timings["footprint"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    eligible = ok & (coverage >= params.min_support_fraction)
    relaxed = not eligible.any()
    if relaxed:
        eligible = ok
    cand_pts = points[eligible].astype(np.float64)
    cand_score = smooth[eligible]
    centroid = np.array(cv2.mean(points, mask=valid.view(np.uint8))[:3])  # float64 sums
    first, fallback = select_point(cand_pts, cand_score, centroid, approach, s_min=params.s_min)
    picks = rank_candidates(cand_pts, cand_score, first, radius_m=params.cup_radius_m,
                            n=params.n_candidates)
    er, ec = np.nonzero(eligible)
    grasps = []
    pose0 = grasp_pose(np.zeros(3), approach)  # the rotation depends on the approach only
    for rank, i in enumerate(picks):
        r, c = int(er[i]), int(ec[i])
        pose = pose0.copy()
        pose[:3, 3] = cand_pts[i]
        grasps.append(Grasp(
            pixel_uv=(int(c + c0), int(r + r0)),
            point_m=cand_pts[i],
            normal=est.normals[r, c].astype(np.float64),
            approach=approach.copy(),
            grasp2cam=pose,
            score=float(cand_score[i]),
            flatness=float(est.flatness[r, c]),
            tilt_deg=float(np.degrees(theta[r, c])),
            method=method,
            fallback=bool(fallback) if rank == 0 else bool(cand_score[i] < params.s_min),
            grasp2base=None if frame.cam2base is None else frame.cam2base @ pose,
        ))
    timings["select"] = (time.perf_counter() - t) * 1e3
    if score_map is not None:
        view = score_map[r0:r1, c0:c1]
        view[ok] = smooth[ok]
    reason = None
    if relaxed:
        reason = (f"no pixel has {params.min_support_fraction:.0%} of the cup disk on the object; "
                  "support requirement relaxed")
    elif fallback:
        reason = f"no point reached s_min={params.s_min}; global maximum used"
    return done(reason, grasps[0], grasps)


def score_frame(
    frame: Frame,
    params: ScoringParams | None = None,
    *,
    method: str = "sobel",
    approach: np.ndarray | None = None,
    rng: int | np.random.Generator | None = None,
) -> FrameResult:
    """Score every object of a frame and pick one suction grasp per object.

    Parameters
    ----------
    frame : Frame
        Its masks are scored one by one (never merged); a frame without masks
        is segmented first with :func:`geosuction.segment.segment_objects`.
    params : ScoringParams, optional
    method : {"knn", "sobel", "ransac"}
    approach : (3,) float, optional
        Unit direction the cup travels, camera frame. Default: minus the normal
        of the support plane fitted on non-object pixels, else the optical axis.
    rng : seed or Generator
        For the RANSAC stages.

    Returns
    -------
    FrameResult
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    params = ScoringParams() if params is None else params
    if not isinstance(params, ScoringParams):
        raise ValueError(f"params must be a ScoringParams, got {type(params).__name__}")
    rng = np.random.default_rng(rng)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    notes: list[str] = []
    plane = None
    mask_source = "frame"
    masks, labels = frame.masks, frame.labels
    if masks is None:
        t = time.perf_counter()
        points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
        masks, plane = segment_objects(points, valid, rng=rng)
        labels = None
        mask_source = "offline"
        timings["segment"] = (time.perf_counter() - t) * 1e3
        notes.append(f"no masks in the frame: offline segmentation found {masks.shape[0]} objects")
    t = time.perf_counter()
    if approach is not None:
        a, source = _check_approach(approach), "given"
    elif plane is not None:
        a, source = -plane.normal, "support_plane"
    else:
        # The union of the masks is taken on estimate_approach's sampled grid only.
        exclude = masks if masks.shape[0] else None
        a, source, plane = estimate_approach(frame, exclude=exclude, rng=rng)
        if plane is None:
            notes.append("no support plane found: approach is the camera's optical axis")
    timings["approach"] = (time.perf_counter() - t) * 1e3
    score_map = np.full(frame.shape, np.nan, dtype=np.float32)
    objects = []
    for i in range(masks.shape[0]):
        objects.append(score_object(
            frame, masks[i], a, params, method, index=i,
            label=None if labels is None else labels[i], rng=rng, score_map=score_map,
        ))
    timings["objects"] = sum(o.timings_ms.get("total", 0.0) for o in objects)
    timings["total"] = (time.perf_counter() - t0) * 1e3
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
