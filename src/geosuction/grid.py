"""The scoring grid: a frame whose cup covers many pixels is scored on every k-th pixel.

Every rule of the scorer is metric (the cup's radius, the gap the lip bridges,
the seal's residual), so its decisions do not depend on how finely the image
samples the surface, only its cost does: a 15 mm cup 0.8 m from a 12 MP camera
covers 22 px of radius, some 1,600 samples per disk, against 5-15 px on the
sensors of the real frames. :func:`grid_step` chooses the largest step ``k``
that leaves the cup at least ``ScoringParams.min_cup_radius_px`` pixels of
radius on every object; :func:`subsample` keeps every ``k``-th pixel of every
``k``-th row (real samples, never averaged across an edge) with the intrinsics
of that grid. A pixel ``(u, v)`` of the grid is the pixel ``(k u, k v)`` of
the frame and back-projects to the same point, so a grasp found on the grid
is a grasp of the frame (:func:`to_frame_grid`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import cv2
import numpy as np

from .cloud import radius_to_pixels, sizing_depth, valid_depth
from .frame import Frame, Intrinsics
from .params import ScoringParams
from .result import Grasp, ObjectResult
from .stages import sizing_floor_m
from .workspace import Workspace

__all__ = ["grid_step", "subsample", "subsample_workspace", "to_frame_grid", "upsample"]

#: The grid's shorter side is never cut below this many pixels.
MIN_GRID_SIDE_PX = 64

#: Pixels read per mask (a regular subsample of its bounding box) to size the cup: its
#: median depth to about 2 % (enough to choose an integer step).
SIZING_SAMPLES = 2000


def _cup_radius_px(depth_m: np.ndarray, f_px: float, params: ScoringParams,
                   percentile: float = 50.0) -> float | None:
    """The cup radius (pixels) at the depth that sizes an object with these depths (their
    median, as :func:`geosuction.stages.object_context` sizes it, or another ``percentile``);
    None when no depth sizes it."""
    r = params.cup_radius_m
    try:
        z = sizing_depth(depth_m, min_depth_m=sizing_floor_m(r), percentile=percentile)
    except ValueError:  # no depth far enough to size anything
        return None
    return float(radius_to_pixels(r, z, f_px))


def grid_step(frame: Frame, params: ScoringParams) -> tuple[int, float | None]:
    """``(k, radius_px)``: the grid step for ``frame`` and the smallest cup radius it keeps.

    ``radius_px`` is the smallest of the objects' cup radii in pixels at the
    frame's resolution (each from the object's own depth, as the scorer sizes
    it); without masks, the radius at the 90th percentile of the frame's
    depth (the far part of the scene, so that nothing is sized coarser than
    it). ``k = floor(radius_px / min_cup_radius_px)``, at least 1 and at most
    the frame's shorter side over :data:`MIN_GRID_SIDE_PX`; 1 when
    ``min_cup_radius_px`` is 0 or no depth sizes a cup. The masks are read
    until one gives ``k = 1`` (its radius is then returned).
    """
    limit = params.min_cup_radius_px
    if limit <= 0:
        return 1, None
    depth, f_px = frame.depth_m, frame.intrinsics.fx
    radii: list[float] = []
    if frame.masks is not None and frame.masks.shape[0]:
        for mask in frame.masks:
            bc, br, bw, bh = cv2.boundingRect(mask.view(np.uint8))
            if bw == 0:
                continue
            s = max(1, int(math.sqrt(bw * bh / SIZING_SAMPLES)))
            box = (slice(br, br + bh, s), slice(bc, bc + bw, s))
            if not mask[box].any():  # a thin mask the regular subsample misses
                box = (slice(br, br + bh), slice(bc, bc + bw))
            r = _cup_radius_px(depth[box][mask[box]], f_px, params)
            if r is not None and r < 2.0 * limit:
                return 1, r  # one object too small for a coarser grid decides it
            if r is not None:
                radii.append(r)
    else:
        s = max(1, int(math.sqrt(depth.size / (4 * SIZING_SAMPLES))))
        r = _cup_radius_px(depth[::s, ::s], f_px, params, percentile=90.0)
        if r is not None:
            radii.append(r)
    if not radii:
        return 1, None
    radius = min(radii)
    # The grid keeps at least MIN_GRID_SIDE_PX pixels across: a cup wider than a small image
    # (an absurd focal length) is no reason to collapse it.
    most = max(1, min(depth.shape) // MIN_GRID_SIDE_PX)
    return max(1, min(int(radius // limit), most)), radius


def subsample(frame: Frame, k: int) -> Frame:
    """``frame`` on every ``k``-th pixel of every ``k``-th row, with that grid's intrinsics.

    Pixel ``(u, v)`` of the result is pixel ``(k u, k v)`` of ``frame``;
    ``fx / k, fy / k, cx / k, cy / k`` make it back-project to the same point.
    Masks, labels, the colour (none for a depth-only frame), the pose, the
    time stamp, the reference and background depths and the meta are carried.
    """
    if k == 1:
        return frame
    K = frame.intrinsics
    depth = np.ascontiguousarray(frame.depth_m[::k, ::k])
    h, w = depth.shape
    grid = Intrinsics(K.fx / k, K.fy / k, K.cx / k, K.cy / k, w, h)
    masks = None if frame.masks is None else np.ascontiguousarray(frame.masks[:, ::k, ::k])
    ref = None if frame.depth_ref_m is None else np.ascontiguousarray(frame.depth_ref_m[::k, ::k])
    bg = (None if frame.depth_background_m is None
          else np.ascontiguousarray(frame.depth_background_m[::k, ::k]))
    rgb: Any = np.ascontiguousarray(frame.rgb[::k, ::k]) if frame.has_rgb else None
    return Frame(rgb=rgb, depth_m=depth, intrinsics=grid, masks=masks, labels=frame.labels,
                 cam2base=frame.cam2base, timestamp_s=frame.timestamp_s, meta=frame.meta,
                 depth_ref_m=ref, depth_background_m=bg)


def subsample_workspace(workspace: Workspace | None, k: int) -> Workspace | None:
    """``workspace`` on the grid of :func:`subsample`: its pixel rectangle in grid pixels
    (the grid pixels whose frame pixels it holds); depths and boxes are metric, unchanged."""
    if workspace is None or workspace.roi_px is None or k == 1:
        return workspace
    u0, v0, u1, v1 = workspace.roi_px
    roi = (-(-u0 // k), -(-v0 // k), max(-(-u1 // k), -(-u0 // k) + 1),
           max(-(-v1 // k), -(-v0 // k) + 1))
    return dataclasses.replace(workspace, roi_px=roi)


def upsample(image: np.ndarray, k: int, shape: tuple[int, int], *, axis: int = 0
             ) -> np.ndarray:
    """A grid image on the frame's pixels ``shape``: each grid pixel fills its ``k x k``
    block (the frame pixel ``(k u, k v)`` and the ones after it). Its rows are axis
    ``axis`` and its columns the next (0 for an (h, w, ...) map, 1 for (N, h, w) masks)."""
    if k == 1:
        return image
    out = np.repeat(np.repeat(image, k, axis=axis), k, axis=axis + 1)
    crop = (slice(None),) * axis + (slice(0, shape[0]), slice(0, shape[1]))
    return np.ascontiguousarray(out[crop])


def to_frame_grid(obj: ObjectResult, k: int, mask: np.ndarray, depth_m: np.ndarray
                  ) -> ObjectResult:
    """An object's result on the grid, on the frame's pixels: grasp pixels times ``k``, the
    mask's pixel counts at the frame's resolution (``mask``, ``depth_m``: the frame's), and
    the reason of an object left without a grasp marked as counted on the grid."""
    if k == 1:
        return obj

    def moved(g: Grasp) -> Grasp:
        return dataclasses.replace(g, pixel_uv=(int(g.pixel_uv[0]) * k, int(g.pixel_uv[1]) * k))

    bc, br, bw, bh = cv2.boundingRect(mask.view(np.uint8))
    box = (slice(br, br + bh), slice(bc, bc + bw))
    # A reason's counts are the grid's: said so.
    reason = obj.reason if obj.grasp is not None or obj.reason is None else (
        f"{obj.reason} (on the scoring grid of step {k})")
    candidates = tuple(moved(g) for g in obj.candidates)
    # The grasp stays one of the candidates (the same object, as the scorer returns it).
    grasp = next((c for g, c in zip(obj.candidates, candidates) if g is obj.grasp),
                 None if obj.grasp is None else moved(obj.grasp))
    return dataclasses.replace(
        obj, grasp=grasp, reason=reason, candidates=candidates,
        n_pixels=int(np.count_nonzero(mask[box])),
        n_valid=int(np.count_nonzero(mask[box] & valid_depth(depth_m[box]))),
        diagnostics={**obj.diagnostics, "grid_step": k})
