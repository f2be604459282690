"""Scene geometry, apart from scoring: the support plane, the approach, offline masks.

The support plane (conveyor, table, tote floor) is fitted by RANSAC on pixels
outside every object; minus its normal is the paper's approach. Without a
detector, objects are cut out of the depth alone (:func:`segment_objects`):
what stands on the support (floor and walls), between depth discontinuities
and concave creases, inside an optional workspace.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from . import kernels
from .cloud import depth_to_points
from .footprint import footprint_average
from .frame import Frame
from .workspace import Workspace

__all__ = [
    "OPTICAL_AXIS",
    "Plane",
    "background_behind",
    "depth_edges",
    "estimate_approach",
    "fit_support_plane",
    "fraction_support",
    "frame_background",
    "segment_frame",
    "segment_objects",
    "support_plane_from_points",
    "trim_edge_veils",
    "unseen_fractions",
]

#: Gaps of up to ``2 FILL_PX - 1`` pixels in the depth are closed before segmenting
#: (grid-sparse depth is no hole): :func:`segment_objects`' and :func:`unseen_fractions`' default.
FILL_PX = 1

#: A background (the empty scene) with more than this share of the pixels both show lying
#: behind it is of another view (:func:`background_behind`): the tote or the camera moved.
MAX_BACKGROUND_BEHIND = 0.02

#: A background (the empty scene) measuring fewer than this share of the pixels a frame
#: measures is too holey to compare against (:func:`frame_background`).
MIN_BACKGROUND_COVER = 0.5

#: Pixels an empty scene may be put back off by (a tote after a conveyor's stop): each pixel
#: is compared with the nearest (farthest) background this many pixels around it.
BACKGROUND_SHIFT_PX = 3

#: A piece with at least this many pixels in the edge band of the region looked at is cut
#: off by it (not seen whole); a wall with as many reaches it (:func:`_reaches_edge`).
CUT_OFF_PX = 10

#: Before a back wall, a piece stands clear of it when this percentile of its height above
#: the wall exceeds ``stand_m``: the box in a shelf's bin has its mirror image in the
#: polished floor hanging below it, nearer the wall (3.8 % of a box's pixels on one view).
CLEAR_PCT = 5.0

#: A dominant plane parallel to another and more than this far below it (metres) is the
#: room's floor beyond a raised support (a table, a conveyor on its legs), not the support:
#: what a suction cup picks off a support is shorter (three tables 0.50-0.74 m high).
RAISED_M = 0.3

#: A piece whose centroid lies less than this (metres) before a side wall of a bin, or
#: behind it, is no object in the bin: the wall's own edge or bend, or the next bin seen
#: past the wall. What leans on a wall holds its centroid 1.8-3.7 cm before it on the
#: shelf views, a strip of a wall's edge 0-0.1 cm.
SIDE_CLEAR_M = 0.01

#: The camera's viewing direction: the approach when no support plane is found.
OPTICAL_AXIS = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)
class Plane:
    """A plane ``normal . p + offset_m = 0`` with ``normal`` facing the camera.

    Attributes
    ----------
    normal : (3,) float64, unit, ``normal . p < 0`` for points in front of the camera
    offset_m : float, metres (> 0 for a plane in front of the camera)
    inlier_fraction : float
        Fraction of the fitted points within ``inlier_tol_m``.
    rms_m : float
        RMS point-to-plane distance of the inliers.
    n_points : int
        Points the fit saw.
    """

    normal: np.ndarray
    offset_m: float
    inlier_fraction: float
    rms_m: float
    n_points: int

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (metres) of (..., 3) points; positive toward the camera."""
        return np.einsum("...i,i->...", np.asarray(points, dtype=np.float64),
                         self.normal) + self.offset_m


def fit_support_plane(
    points: np.ndarray,
    *,
    inlier_tol_m: float = 0.01,
    n_hypotheses: int = 256,
    max_points: int = 20000,
    min_inlier_fraction: float = 0.3,
    rng: int | np.random.Generator | None = None,
) -> Plane | None:
    """Fit the dominant plane (the conveyor or table) by RANSAC, then refine it.

    Parameters
    ----------
    points : (N, 3) float, metres
        Candidate support points, e.g. the valid pixels outside every mask.
    inlier_tol_m : float
        Inlier distance for hypothesis scoring and refinement.
    n_hypotheses : int
        Random triplets tried (vectorised).
    max_points : int
        At most this many points are used (a random subset).
    min_inlier_fraction : float
        Return None when the best plane explains fewer of the points.
    rng : seed or Generator

    Returns
    -------
    Plane or None when there are fewer than 3 points or no plane is dominant.
    """
    rng = np.random.default_rng(rng)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(p)
    if not finite.all():
        p = p[finite.all(axis=1)]
    if p.shape[0] < 3:
        return None
    if p.shape[0] > max_points:
        p = p[rng.choice(p.shape[0], max_points, replace=False)]
    n_pts = p.shape[0]
    score_set = p if n_pts <= 4000 else p[rng.choice(n_pts, 4000, replace=False)]
    tri = p[rng.integers(0, n_pts, size=(n_hypotheses, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-12
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    offsets = -np.einsum("hi,hi->h", normals, tri[good, 0])
    # Every hypothesis's float32 inlier count, then the best one refined by
    # least squares on its inliers (kernels.plane_counts / plane_refine).
    counts = kernels.plane_counts(normals, offsets, score_set.T, inlier_tol_m)
    best = int(np.argmax(counts))
    n, d, frac, rms, ok = kernels.plane_refine(p, normals[best], float(offsets[best]),
                                               inlier_tol_m, 3)
    if not ok or frac < min_inlier_fraction:
        return None
    return Plane(normal=n, offset_m=d, inlier_fraction=frac, rms_m=rms, n_points=n_pts)


def support_plane_from_points(
    points: np.ndarray,
    valid: np.ndarray,
    *,
    exclude: np.ndarray | None = None,
    max_points: int = 20000,
    inlier_tol_m: float = 0.01,
    min_inlier_fraction: float = 0.3,
    rng: int | np.random.Generator | None = None,
) -> Plane | None:
    """Fit the support plane on an organized point image's valid pixels outside ``exclude``.

    ``points`` (H, W, 3) float32 metres, ``valid`` and ``exclude`` (H, W) bool.
    A regular grid subsample of at most ``max_points`` pixels is used;
    ``min_inlier_fraction`` as in :func:`fit_support_plane`.
    """
    cand = valid if exclude is None else (valid & ~exclude)
    n = int(cand.sum())
    if n < 3:
        return None
    step = max(1, int(np.sqrt(n / max_points)))
    sub = cand[::step, ::step]
    return fit_support_plane(
        points[::step, ::step][sub], inlier_tol_m=inlier_tol_m, max_points=max_points,
        min_inlier_fraction=min_inlier_fraction, rng=rng,
    )


def depth_edges(depth_m: np.ndarray, valid: np.ndarray, *, jump_m: float = 0.01,
                jump_rel: float = 0.02) -> np.ndarray:
    """(H, W) bool: pixels next to a depth discontinuity.

    A 4-neighbour pair is a discontinuity when both are valid and their depths
    differ by more than ``jump_m + jump_rel * z``; both pixels are marked.
    """
    z = np.where(valid, depth_m, np.nan).astype(np.float32)
    edges = np.zeros(valid.shape, dtype=bool)
    for axis in (0, 1):
        a = z[:-1, :] if axis == 0 else z[:, :-1]
        b = z[1:, :] if axis == 0 else z[:, 1:]
        with np.errstate(invalid="ignore"):
            jump = np.abs(a - b) > (jump_m + jump_rel * np.fmin(a, b))
        jump &= np.isfinite(a) & np.isfinite(b)
        _mark_pairs(edges, jump, axis)
    return edges


def _mark_pairs(edges: np.ndarray, jump: np.ndarray, axis: int) -> None:
    """Mark in ``edges`` both pixels of every 4-neighbour pair along ``axis`` that ``jump``
    flags (``jump`` is (H - 1, W) for axis 0, (H, W - 1) for axis 1)."""
    if axis == 0:
        edges[:-1, :] |= jump
        edges[1:, :] |= jump
    else:
        edges[:, :-1] |= jump
        edges[:, 1:] |= jump


def segment_objects(
    points: np.ndarray, valid: np.ndarray, *, plane: Plane | None = None,
    workspace: Workspace | None = None, cam2base: np.ndarray | None = None,
    min_height_m: float = 0.004, noise_k: float = 4.0, min_area_m2: float = 3e-4,
    min_area_px: int = 40, jump_m: float = 0.006, jump_slope: float = 3.0,
    jump_rel: float | None = None, crease_deg: float = 40.0, max_walls: int = 4,
    wall_min_fraction: float = 0.04, fill_px: int = FILL_PX, max_background_fraction: float = 0.3,
    stand_m: float = 0.035, keep_cut_off: bool = False, veil_deg: float = 60.0,
    background: np.ndarray | None = None, rng: int | np.random.Generator | None = None,
) -> tuple[np.ndarray, Plane | None]:
    """Instance masks without a model: the objects that stand on the support.

    The stages (docs/methods.md, "Offline segmentation", gives each rule and its reason):

    1. **Where to look**: the valid pixels inside ``workspace``, small gaps closed (``fill_px``).
    2. **The support**: of four dominant planes (six if all have much behind them), the one
       with least behind it (no heap's top, no room's floor beyond a table), refitted, noise
       ``c z**2``; up to ``max_walls`` walls (steep, reaching the edge looked at; before a back
       wall: plumb, square, bounding the bin). What lies within ``max(min_height_m, noise_k
       sigma(z))`` of them, or behind, is support; with ``background``, what is nearer not.
    3. **Cuts**: depth steps beyond the noise and the slope ``jump_slope`` allows, concave
       creases (more than ``crease_deg``), necks of at most 4 px to a piece the view cuts off.
    4. **Objects**: connected components of at least ``min_area_m2`` and ``min_area_px`` that
       rise above the support by more than its noise, stand over its extent (before a back
       wall: clear of it, between its side walls), are not seen edge-on (``veil_deg``), have
       their foot on the floor (on such an object: a heap; hidden in a hole of the depth; before
       a back wall: lying flat, leaning, or upright and facing the camera, clear of its side
       walls), not cut off by the view's edge (``keep_cut_off``). Cut pixels join the nearest.

    Parameters
    ----------
    points : (H, W, 3) float32, metres, camera frame
    valid : (H, W) bool
    plane : Plane, optional
        The support plane; searched for inside the workspace when omitted.
    workspace, cam2base : Workspace, (4, 4) float64, optional
        Where to look (:class:`geosuction.workspace.Workspace`); the camera pose (a
        base-frame box; its +z is up, for the floor unseen before a back wall).
    min_height_m, noise_k, jump_m, jump_slope, crease_deg : float
        Thresholds (stages 2, 3): metres, the support's noise units, metres, slope, degrees.
    min_area_m2, min_area_px, jump_rel : float, int, float or None
        Smaller components are dropped (m^2, px); ``jump_rel``: 0.1's ``jump_m + jump_rel z``.
    max_walls, wall_min_fraction : int, float
        Walls searched besides the floor (0: the floor only); a wall's least pixel fraction.
    fill_px, max_background_fraction : int, float
        Gaps of up to ``2 fill_px - 1`` pixels are closed (0: none). Without a support plane,
        components above this fraction of the valid pixels are background.
    stand_m, veil_deg, keep_cut_off : float, float, bool
        Stands on the floor: the lowest 2 % within this height of it (or seen touching it).
        A component seen at more degrees to the line of sight (and more than the floor's own
        plus 10) is no object. Keep components touching the edge of the region looked at.
    background, rng : (H, W, 3) float32 (the empty scene's points, 0 without depth), seed
        Stage 2 against an empty scene (:func:`_background_objects`); the random stages' seed.

    Returns
    -------
    masks, plane : (N, H, W) bool, disjoint, largest first; the support plane used (or None)
    """
    rng, valid = np.random.default_rng(rng), np.asarray(valid, dtype=bool)
    look = valid if workspace is None else workspace.mask(points, valid, cam2base=cam2base)
    pts, ok = _close_gaps(points, look, fill_px)
    if not ok.any():
        return np.zeros((0, *ok.shape), dtype=bool), plane
    if background is not None:
        return _background_objects(pts, ok, look, background, plane, min_height_m, noise_k,
                                   jump_m, jump_slope, jump_rel, crease_deg, min_area_m2,
                                   min_area_px, fill_px, keep_cut_off, veil_deg, rng)
    plane = _floor(pts, ok, rng) if plane is None else plane
    if plane is None:
        return _unsupported_objects(pts, ok, jump_m, jump_slope, jump_rel, min_area_m2,
                                    min_area_px, max_background_fraction), None
    height, thr, above, support = _support(pts, ok, look, plane, min_height_m, noise_k,
                                           max_walls, wall_min_fraction, rng)
    above, where = _bin(pts, ok, look, plane, height, thr, above, support, cam2base,
                        wall_min_fraction, rng)
    f_px = _focal_px(pts, ok)
    labels, keep, boxes = _pieces(pts, above, ok, jump_m, noise_k, jump_slope, jump_rel,
                                  crease_deg, min_area_m2, min_area_px, f_px, look, keep_cut_off)
    return _objects(labels, keep, boxes, pts, look, plane, height, thr, above, stand_m,
                    keep_cut_off, veil_deg, f_px, where), plane


def _unsupported_objects(points: np.ndarray, ok: np.ndarray, jump_m: float, jump_slope: float,
                         jump_rel: float | None, min_area_m2: float, min_area_px: int,
                         max_background_fraction: float) -> np.ndarray:
    """(N, H, W) bool: without a support plane, the components between fixed depth steps
    (``jump_m``) that hold at most ``max_background_fraction`` of the pixels looked at."""
    z = points[..., 2]
    f_px = _focal_px(points, ok)
    edges = _step_edges(z, ok, np.full(z.shape, jump_m, np.float32), f_px, jump_slope,
                        jump_rel)
    labels, keep, _ = _components(ok & ~edges, z, f_px, min_area_m2, min_area_px)
    total = max(int(ok.sum()), 1)
    areas = np.array([(labels == k).sum() for k in keep], dtype=np.int64)
    keep = [k for k, a in zip(keep, areas) if a <= max_background_fraction * total]
    return _masks(labels, keep)


def segment_frame(frame: Frame, *, rng: int | np.random.Generator | None = None,
                  **options: Any) -> tuple[np.ndarray, Plane | None, np.ndarray, list[str]]:
    """A frame's offline segments as the scorer and the plane detector take them.

    The frame is segmented (:func:`segment_objects`, with its ``cam2base`` and, when
    usable, its background depth, :func:`frame_background`; ``options`` go to
    :func:`segment_objects`), each segment's unseen share is measured on the whole
    segment (:func:`unseen_fractions`), and then the segments' rims are trimmed
    (:func:`trim_edge_veils`).

    Returns
    -------
    masks, plane, unseen, notes : (N, H, W) bool; the support plane (or None); (N,) float64;
        what became of the background depth (empty without one)
    """
    points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
    background, note = frame_background(frame, points, valid)
    masks, plane = segment_objects(points, valid, rng=rng, cam2base=frame.cam2base,
                                   background=background, **options)
    unseen = unseen_fractions(masks, valid)  # before the trim: over the whole extent
    masks = trim_edge_veils(masks, points, valid, plane)
    return masks, plane, unseen, [] if note is None else [note]


def trim_edge_veils(masks: np.ndarray, points: np.ndarray, valid: np.ndarray,
                    plane: Plane | None, *, veil_deg: float = 60.0, rel_deg: float = 15.0,
                    median_px: int = 5, min_keep: float = 0.5,
                    fill_px: int = FILL_PX) -> np.ndarray:
    """Offline segments without the veil of flying pixels at their rim.

    Where an object's edge stands before something farther, the sensor returns pixels of
    mixed depth between the two: a strip running from the edge away from the camera, seen
    almost edge-on (on ``m2t2_real_01``, 8-80 mm behind a toy plane's tail fin, at 81
    degrees to the line of sight at the median, the fin itself at 53). No step cuts it
    (4-5 mm a pixel), so the segment runs on over it and a cup's footprint at the edge
    counts on a surface that is not there. Each pixel's angle to the line of sight comes
    from the depth gradient (as :func:`_view_slope`; 90 where it has no depth), median
    filtered over ``median_px`` (a depth quantised in rows shows one-pixel stripes seen
    steeper than the surface); a mask's pixels seen more than ``rel_deg`` more edge-on
    than the mask's own median, and beyond the veil angle (``veil_deg``, or 10 more than
    the support ``plane`` itself is seen there), that connect to the mask's rim are cut
    from it. A mask that would keep less than ``min_keep`` of itself is left whole.

    Parameters
    ----------
    masks : (N, H, W) bool
    points, valid : (H, W, 3) float32 metres, (H, W) bool (gaps up to ``2 fill_px - 1``
        pixels are closed first, as :func:`segment_objects` closes them)
    plane : Plane or None

    Returns
    -------
    (N, H, W) bool, each mask within its input
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.shape[0] == 0 or min(masks.shape[1:]) < 2:
        return masks  # no mask, or a view too thin for a depth gradient
    pts, ok = _close_gaps(points, np.asarray(valid, dtype=bool), fill_px)
    z = np.where(ok, pts[..., 2], np.nan).astype(np.float32)
    gy, gx = np.gradient(z)
    t = np.hypot(gx, gy) * np.float32(_focal_px(pts, ok)) / np.maximum(z, np.float32(1e-3))
    with np.errstate(invalid="ignore"):
        deg = np.degrees(np.arctan(t))
    deg = np.where(np.isfinite(deg), deg, 90.0).astype(np.float32)
    if median_px > 1:
        deg = cv2.medianBlur(deg, median_px)
    out = masks.copy()
    rim_kernel = np.ones((3, 3), np.uint8)
    for i, whole in enumerate(masks):
        rows, cols = np.flatnonzero(whole.any(axis=1)), np.flatnonzero(whole.any(axis=0))
        if rows.size == 0:
            continue
        sl = (slice(max(rows[0] - 1, 0), rows[-1] + 2), slice(max(cols[0] - 1, 0), cols[-1] + 2))
        m, d = whole[sl], deg[sl]
        if not (m & ok[sl]).any():
            continue  # nothing measured in it: nothing to judge
        veil = veil_deg
        if plane is not None:
            veil = math.degrees(math.atan(_veil_slope(pts[sl][m & ok[sl]].mean(axis=0), plane,
                                                      veil_deg)))
        steep = m & (d > max(veil, float(np.median(d[m])) + rel_deg))
        if not steep.any():
            continue
        _, lab = cv2.connectedComponents(steep.astype(np.uint8), connectivity=8)
        rim = m & cv2.dilate((~m).astype(np.uint8), rim_kernel).astype(bool)
        touching = np.unique(lab[rim & steep])
        kept = m & ~np.isin(lab, touching[touching > 0])
        if kept.sum() >= min_keep * m.sum():
            out[i][sl] = kept
    return out


def _background_points(background: np.ndarray, points: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) float32 empty-scene points and where they have depth; ``ValueError`` when
    they are not on the grid of ``points``."""
    bg = np.asarray(background, dtype=np.float32)
    if bg.shape != points.shape:
        raise ValueError(f"background has shape {bg.shape}, the points {points.shape}")
    return bg, np.isfinite(bg).all(axis=-1) & (bg[..., 2] > 0)


def background_behind(points: np.ndarray, valid: np.ndarray, background: np.ndarray, *,
                      tol_m: float = 0.006, shift_px: int = BACKGROUND_SHIFT_PX) -> float:
    """The share of the pixels with depth in both views that lie farther than the empty
    scene ``background`` ((H, W, 3) points, zeros without depth) by more than ``tol_m``,
    against the farthest background within ``shift_px``.

    Objects put into a scene only bring surfaces nearer; a frame that sees behind its
    background in more than :data:`MAX_BACKGROUND_BEHIND` of its pixels is of another view,
    and :func:`segment_objects` should not be given that background.
    """
    bg, b_ok = _background_points(background, points)
    size = 2 * shift_px + 1
    far = cv2.dilate(np.where(b_ok, bg[..., 2], -np.inf).astype(np.float32),
                     np.ones((size, size), np.uint8))
    both = np.asarray(valid, dtype=bool) & b_ok
    n = int(both.sum())
    if n == 0:
        return 0.0
    return float(np.count_nonzero(both & (points[..., 2] - far > tol_m))) / n


def frame_background(frame: Frame, points: np.ndarray, valid: np.ndarray
                     ) -> tuple[np.ndarray | None, str | None]:
    """The points of ``frame.depth_background_m`` for :func:`segment_objects` and a note:
    ``(None, None)`` without one; ``(None, why)`` when it measures fewer than
    :data:`MIN_BACKGROUND_COVER` of the pixels the frame measures, or the frame sees behind it
    in more than :data:`MAX_BACKGROUND_BEHIND` of them (:func:`background_behind`)."""
    if frame.depth_background_m is None:
        return None, None
    background, b_valid = depth_to_points(frame.depth_background_m, frame.intrinsics)
    n = max(int(np.count_nonzero(valid)), 1)
    cover = np.count_nonzero(b_valid & valid) / n
    if cover < MIN_BACKGROUND_COVER:
        return None, (f"background depth ignored: it measures {cover:.0%} of the pixels the "
                      f"frame does (fewer than {MIN_BACKGROUND_COVER:.0%})")
    behind = background_behind(points, valid, background)
    if behind > MAX_BACKGROUND_BEHIND:
        return None, (f"background depth ignored: {behind:.1%} of the pixels lie behind it "
                      f"(more than {MAX_BACKGROUND_BEHIND:.0%}: the scene or camera moved)")
    return background, "offline segmentation against the background depth (the empty scene)"


def _background_objects(points: np.ndarray, ok: np.ndarray, look: np.ndarray,
                        background: np.ndarray, plane: Plane | None, min_height_m: float,
                        noise_k: float, jump_m: float, jump_slope: float,
                        jump_rel: float | None, crease_deg: float, min_area_m2: float,
                        min_area_px: int, fill_px: int, keep_cut_off: bool, veil_deg: float,
                        rng: np.random.Generator, shift_px: int = BACKGROUND_SHIFT_PX
                        ) -> tuple[np.ndarray, Plane | None]:
    """:func:`segment_objects` against an empty scene: ``(masks, plane)``.

    The support plane (when not given) is the empty scene's floor (:func:`_find_floor`,
    refitted), and its noise ``sigma(z) = c z**2`` is measured there. A pixel rises when it
    lies nearer than the background by more than ``max(min_height_m, noise_k sqrt(2)
    sigma(z))`` (two noisy readings are compared), or, where the empty scene gave no depth,
    above the plane by more than ``max(min_height_m, noise_k sigma(z))``. What rises is cut
    as in stage 3; a piece is an object unless it barely rises (a patch: its 90th
    percentile within 1.5 thresholds), is seen edge-on (``veil_deg``) or is cut off by the
    view's edge. Nothing in the empty scene (walls, rims, the floor) can be an object, so
    the tests of standing on the support are not needed.
    """
    bg, bg_valid = _background_points(background, points)
    bpts, bok = _close_gaps(np.where(bg_valid[..., None], bg, 0), bg_valid, fill_px)
    if plane is None and bok.any():
        plane = _floor(bpts, bok, rng)
    z = points[..., 2]
    # The nearest background within ``shift_px``: an empty tote put back a few pixels off
    # (a conveyor's stop) must not make its own walls rise.
    size = 2 * shift_px + 1
    zb = -cv2.dilate(np.where(bok, -bpts[..., 2], -np.inf).astype(np.float32),
                     np.ones((size, size), np.uint8))
    bok = np.isfinite(zb) & bok
    zb = np.where(bok, zb, 0).astype(np.float32)
    sigma = np.float32(0.0)
    height = np.zeros(z.shape, np.float32)
    if plane is not None:
        hb = bpts @ plane.normal.astype(np.float32) + np.float32(plane.offset_m)
        offset, c = _floor_peak(hb, bpts[..., 2], bok)
        sigma = np.float32(c)
        height = points @ plane.normal.astype(np.float32) + np.float32(plane.offset_m - offset)
    thr = np.maximum(np.float32(min_height_m), np.float32(noise_k) * sigma * z * z)
    rise = np.where(bok, zb - z, height if plane is not None else 0).astype(np.float32)
    limit = np.where(bok, np.maximum(np.float32(min_height_m), np.float32(math.sqrt(2)) * thr),
                     thr)
    above = ok & (rise > limit)
    if plane is None:
        above &= bok  # without a floor, only what the empty scene shows can be compared
    f_px = _focal_px(points, ok)
    labels, keep, boxes = _pieces(points, above, ok, jump_m, noise_k, jump_slope, jump_rel,
                                  crease_deg, min_area_m2, min_area_px, f_px, look, keep_cut_off)
    edge = _edge_band(look, 2)
    objects = []
    for k in keep:
        sl = _label_box(boxes, k)
        m = labels[sl] == k
        if np.percentile(rise[sl][m], 90) <= 1.5 * float(np.median(limit[sl][m])):
            continue  # barely nearer than the empty scene: a patch of it
        centroid = points[sl][m].mean(axis=0)
        if plane is not None and (_view_slope(points[sl][..., 2], m, f_px)
                                  > _veil_slope(centroid, plane, veil_deg)):
            continue  # seen edge-on: a veil of flying pixels, not a surface
        if not keep_cut_off and np.count_nonzero(m & edge[sl]) >= CUT_OFF_PX:
            continue  # cut off by the edge of the view: not seen whole
        objects.append(k)
    return _masks(_grow(labels, objects, above), objects), plane


def _support(points: np.ndarray, ok: np.ndarray, look: np.ndarray, plane: Plane,
             min_height_m: float, noise_k: float, max_walls: int, wall_min_fraction: float,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stage 2 of :func:`segment_objects`: the floor's height threshold, then the walls.

    Returns the (H, W) float32 ``height`` above ``plane`` and its threshold ``thr``, metres,
    and the (H, W) bool pixels ``above`` the support and ``support`` (floor and walls).
    """
    z = points[..., 2]
    height = (points @ plane.normal.astype(np.float32) + np.float32(plane.offset_m))
    offset, c = _floor_peak(height, z, ok)
    height -= np.float32(offset)
    sigma = np.float32(c)
    thr = np.maximum(np.float32(min_height_m), np.float32(noise_k) * sigma * z * z)
    above = ok & (height > thr)
    support = ok & ~above
    # Walls: further support planes among the pixels above the floor.
    for _ in range(max_walls):
        if above.sum() < wall_min_fraction * ok.sum():
            break
        wall = support_plane_from_points(points, above, inlier_tol_m=0.005, rng=rng,
                                         max_points=8000)
        if wall is None or abs(float(wall.normal @ plane.normal)) > math.cos(math.radians(45)):
            break
        dist = points @ wall.normal.astype(np.float32) + np.float32(wall.offset_m)
        on = above & (dist < np.maximum(thr, np.float32(0.005)))
        if on.sum() < wall_min_fraction * ok.sum() or not _reaches_edge(on, look):
            break
        support |= on
        above &= ~on
    return height, thr, above, support


def _pieces(points: np.ndarray, above: np.ndarray, ok: np.ndarray, jump_m: float,
            noise_k: float, jump_slope: float, jump_rel: float | None, crease_deg: float,
            min_area_m2: float, min_area_px: int, f_px: float, look: np.ndarray,
            keep_cut_off: bool) -> tuple[np.ndarray, list[int], np.ndarray]:
    """Stage 3 of :func:`segment_objects`: cut ``above`` at depth steps and concave creases;
    the labels of the pieces, those large enough and their boxes (:func:`_components`).
    ``f_px``: the focal length in pixels (:func:`_focal_px`). Unless ``keep_cut_off``,
    pieces cut off by the edge of ``look`` (the region looked at) give up what hangs on
    them by a neck (:func:`_free_from_cut`)."""
    z = points[..., 2]
    pixel_sigma = _pixel_sigma(z, ok)
    step = np.maximum(np.float32(jump_m), np.float32(2.0 * noise_k) * pixel_sigma * z * z)
    cut = _step_edges(z, ok, step, f_px, jump_slope, jump_rel)
    if crease_deg < 180:
        rows = np.flatnonzero(above.any(axis=1))
        cols = np.flatnonzero(above.any(axis=0))
        if rows.size:  # only around what rises above the support
            pad = 8
            sl = (slice(max(rows[0] - pad, 0), rows[-1] + 1 + pad),
                  slice(max(cols[0] - pad, 0), cols[-1] + 1 + pad))
            cut[sl] |= _concave_creases(points[sl], above[sl], f_px, crease_deg)
    fg = cv2.morphologyEx((above & ~cut).astype(np.uint8), cv2.MORPH_OPEN,
                          np.ones((3, 3), np.uint8)).astype(bool)
    labels, keep, boxes = _components(fg, z, f_px, min_area_m2, min_area_px)
    if not keep_cut_off:
        labels, keep, boxes = _free_from_cut(labels, keep, boxes, points, look, f_px,
                                             min_area_m2, min_area_px)
    if crease_deg >= 180:
        return labels, keep, boxes
    return _split_valleys(labels, keep, boxes, points, f_px, crease_deg, 10 * min_area_m2)


def _split_valleys(labels: np.ndarray, keep: list[int], boxes: np.ndarray, points: np.ndarray,
                   f_px: float, crease_deg: float, min_area_m2: float, tol_m: float = 0.005,
                   min_share: float = 0.2, min_explained: float = 0.85, gap_m: float = 0.01
                   ) -> tuple[np.ndarray, list[int], np.ndarray]:
    """End of stage 3: a piece (of at least ``min_area_m2``) that is two planes meeting in a
    valley, or in a step, is two pieces. Two planes (RANSAC, ``tol_m``), the second on what
    the first leaves, each holding ``min_share`` of the piece and together
    ``min_explained``, meet at more than ``crease_deg``, and one's inliers lie more than
    ``gap_m`` before the other plane (seen from the camera): both ways, a valley; one way,
    a step, one surface running on past the other (a book standing behind a box lying
    before its foot). A box's two faces make a ridge, each behind the other's plane, and
    stay one piece. Each pixel goes to the nearer plane. Where depth is sparse the
    pixel-wise crease test finds no normals there (a book and the crayon box lying
    against its foot on the shelf views: two planes at 76 degrees, 63 % and 27 % of the
    piece, each 5-7 cm before the other; on `apc2016_shelf_2` at 79 degrees, the box's
    4.5 cm before the book's plane, the book's 0.8 cm behind the box's)."""
    labels, keep, rows = labels.copy(), list(keep), list(boxes)
    cos_crease = math.cos(math.radians(crease_deg))
    for k in list(keep):
        sl = _label_box(boxes, k)
        m = labels[sl] == k
        p = points[sl]
        n = int(m.sum())
        if float(((p[..., 2][m] / f_px) ** 2).sum()) < min_area_m2:
            continue
        rng = np.random.default_rng(0)
        a = support_plane_from_points(p, m, inlier_tol_m=tol_m, rng=rng, min_inlier_fraction=0.0)
        if a is None:
            continue
        da = np.abs(a.distance(p))
        on_a = m & (da < tol_m)
        rest = m & ~on_a
        b = (support_plane_from_points(p, rest, inlier_tol_m=tol_m, rng=rng,
                                       min_inlier_fraction=0.0)
             if rest.sum() >= min_share * n else None)
        if b is None or abs(float(a.normal @ b.normal)) > cos_crease:
            continue
        db = np.abs(b.distance(p))
        on_b = rest & (db < tol_m)
        n_a, n_b = int(on_a.sum()), int(on_b.sum())
        if min(n_a, n_b) < min_share * n or n_a + n_b < min_explained * n:
            continue
        if (a.distance(p[on_b].mean(axis=0)[None])[0] <= gap_m
                and b.distance(p[on_a].mean(axis=0)[None])[0] <= gap_m):
            continue  # a ridge: a box's edge
        part = m & (db < da)
        if not part.any() or not (m & ~part).any():
            continue
        labels[sl][part] = len(rows)
        keep.append(len(rows))
        rows[k] = _box_row(m & ~part, sl)
        rows.append(_box_row(part, sl))
    return labels, keep, np.array(rows, dtype=boxes.dtype).reshape(-1, boxes.shape[1])


def _box_row(mask: np.ndarray, sl: tuple[slice, slice]) -> np.ndarray:
    """A label's row of :func:`_components`' boxes (left, top, width, height, area) from its
    (h, w) bool ``mask`` within the bounding slices ``sl`` (:func:`_label_box`)."""
    ys, xs = np.nonzero(mask)
    return np.array([sl[1].start + xs.min(), sl[0].start + ys.min(), np.ptp(xs) + 1,
                     np.ptp(ys) + 1, len(xs)])


def _free_from_cut(labels: np.ndarray, keep: list[int], boxes: np.ndarray, points: np.ndarray,
                   look: np.ndarray, f_px: float, min_area_m2: float, min_area_px: int,
                   neck_px: int = 2) -> tuple[np.ndarray, list[int], np.ndarray]:
    """Between stages 3 and 4: a piece cut off by the edge of the region looked at (stage 4
    drops it: not seen whole) gives up what hangs on it by a neck narrower than
    ``2 neck_px + 1`` pixels and does not come near that edge: an object touching a bin's
    rim, whose piece runs out of the view, across a strip of no depth step. Such a part
    (what a morphological opening of the piece leaves of it, at least ``min_area_px``) is
    cut free along a one-pixel ring and becomes a piece of its own; the rest of the piece
    is left as it was. Returns the labels, the kept labels and their boxes
    (:func:`_components`; all unchanged when nothing is cut free).
    """
    edge = _edge_band(look, 2)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * neck_px + 1,) * 2)
    near_edge = cv2.dilate(edge.astype(np.uint8), kernel).astype(bool)
    ring_kernel = np.ones((3, 3), np.uint8)
    fg = np.isin(labels, keep)
    freed = False
    for k in keep:
        sl = _label_box(boxes, k)
        m = labels[sl] == k
        if np.count_nonzero(m & edge[sl]) < CUT_OFF_PX:
            continue
        opened = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, kernel)
        n, parts = cv2.connectedComponents(opened, connectivity=4)
        if n <= 2:
            continue  # the opening left the piece in one part (or none): no neck
        for c in range(1, n):
            part = parts == c
            if np.count_nonzero(part) < min_area_px or (part & near_edge[sl]).any():
                continue
            ring = cv2.dilate(part.astype(np.uint8), ring_kernel).astype(bool) & m & ~part
            fg[sl][ring] = False
            freed = True
    if not freed:
        return labels, keep, boxes
    return _components(fg, points[..., 2], f_px, min_area_m2, min_area_px)


def _objects(labels: np.ndarray, keep: list[int], boxes: np.ndarray, points: np.ndarray,
             look: np.ndarray, plane: Plane, height: np.ndarray, thr: np.ndarray, above: np.ndarray,
             stand_m: float, keep_cut_off: bool, veil_deg: float, f_px: float,
             where: _Bin) -> np.ndarray:
    """Stage 4 of :func:`segment_objects`: (N, H, W) bool masks of the pieces that rise above
    the support, stand over it, are seen whole and stand on the floor (or on such a piece),
    grown back into the cut pixels, largest first. ``where``: the floor region, and before
    a back wall its side walls and up (:func:`_bin`)."""
    floor, wall, up, plumb = where.floor, where.back_wall, where.up, where.plumb
    # Before a back wall, the bin reaches out to its side walls, and down to its floor:
    # at least as low as the lowest point seen (a standing box hides the wall's foot).
    hull = None if floor is None else _support_hull(
        points, floor if where.side_walls is None else floor | where.side_walls, plane,
        down_to=(up, float(np.percentile(points[look] @ up.astype(np.float32), 1)))
        if wall and plumb else None)
    near_floor = (np.zeros(look.shape, bool) if floor is None else
                  cv2.dilate(floor.astype(np.uint8), np.ones((17, 17), np.uint8)).astype(bool))
    holes, hole_area = _floor_holes(points[..., 2] > 0, look, near_floor)
    candidates, standing = [], []
    edge = _edge_band(look, 2)
    # The middle of the back wall's visible height: what stands on the floor reaches below.
    middle = float(np.median(points[floor] @ up.astype(np.float32))) if wall else 0.0
    for k in keep:
        sl = _label_box(boxes, k)
        m = labels[sl] == k
        hk = height[sl][m]
        if np.percentile(hk, 90) <= 1.5 * float(np.median(thr[sl][m])):
            continue  # a patch of the support, not something standing on it
        centroid = points[sl][m].mean(axis=0)
        # Clear of a back wall: standing before it, on an unseen floor (CLEAR_PCT).
        clear = wall and np.percentile(hk, CLEAR_PCT) > stand_m
        pose = (_floor_pose(points[sl][m], up, plane, plumb=plumb, below_m=middle)
                if clear else None)
        if pose == "standing" and floor is not None and _surrounds(m, floor[sl]):
            pose = None  # the shelf's frame, around the opening the wall is seen through
        if _seen_edge_on(_view_slope(points[sl][..., 2], m, f_px), centroid, plane, veil_deg,
                         pose, up, m, None if where.side_walls is None else where.side_walls[sl]):
            continue  # seen edge-on: a veil of flying pixels, not a surface
        beside = np.count_nonzero(m & near_floor[sl]) >= 10
        # Clear of a back wall and seen beside it: its centroid may project beyond the part
        # of the wall it leaves visible.
        if hull is not None and not (_over_support(centroid, plane, hull) or (clear and beside)):
            continue  # beyond the support's edge: the far background
        if any(w.distance(centroid) < SIDE_CLEAR_M for w in where.sides):
            continue  # within 1 cm of a side wall: its edge or a bend; behind it: the next bin
        if not keep_cut_off and np.count_nonzero(m & edge[sl]) >= CUT_OFF_PX:
            continue  # cut off by the edge of the view: not seen whole
        if wall and not clear:
            continue  # touching a back wall: its relief (a panel's edge, a lip), not standing
        candidates.append(k)
        if np.percentile(hk, 2) <= stand_m or beside:
            standing.append(k)  # its foot is seen on the support
        elif _hidden_foot(labels, k, sl, holes, hole_area):
            standing.append(k)  # its foot hidden in a hole of the depth reaching the floor
        elif pose is not None:
            standing.append(k)  # lying on, or leaning from, the floor unseen before the wall
    objects = _stacked(labels, candidates, standing)
    return _masks(_grow(labels, objects, above), objects)


@dataclass(frozen=True, eq=False)
class _Bin:
    """What stage 4 knows of the support besides its plane (:func:`_bin`).

    ``floor``: (H, W) bool, the support's large connected region (or None); ``back_wall``:
    it is a back wall seen from the front (:func:`_back_wall`); ``up``, ``plumb``: up in
    the camera frame and whether it is gravity's (:func:`_camera_up`); ``sides``,
    ``side_walls``: before a back wall, the side walls square to it (:func:`_side_walls`)
    and their (H, W) bool pixels (None without any).
    """

    floor: np.ndarray | None
    back_wall: bool
    up: np.ndarray
    plumb: bool
    sides: tuple[Plane, ...] = ()
    side_walls: np.ndarray | None = None


def _bin(points: np.ndarray, ok: np.ndarray, look: np.ndarray, plane: Plane,
         height: np.ndarray, thr: np.ndarray, above: np.ndarray, support: np.ndarray,
         cam2base: np.ndarray | None, wall_min_fraction: float, rng: np.random.Generator
         ) -> tuple[np.ndarray, _Bin]:
    """Between stages 2 and 3 of :func:`segment_objects`: the floor region, whether it is a
    back wall, up (``cam2base``'s +z; before a back wall without a pose, square to the
    wall's outline, :func:`_outline_roll`) and, when up is gravity's, the side walls.

    Returns ``above`` without the side walls' pixels, and the :class:`_Bin`.
    """
    floor = _support_region(support & (np.abs(height) <= np.maximum(thr, np.float32(0.01))))
    wall = floor is not None and _back_wall(points, plane, floor, look, height, above)
    up, plumb = _camera_up(cam2base), cam2base is not None
    if wall and floor is not None and not plumb:
        roll = _outline_roll(floor)  # a back wall's outline is square to gravity
        if roll is not None:
            up, plumb = _plumb_up(_rolled_up(roll), plane), True
    if not (wall and plumb) or floor is None:
        return above, _Bin(floor, wall, up, plumb)
    sides, on = _side_walls(points, ok, plane, floor, thr, above, up, wall_min_fraction, rng)
    return above & ~on, _Bin(floor, wall, up, plumb, sides, on if sides else None)


def _side_walls(points: np.ndarray, ok: np.ndarray, back: Plane, back_region: np.ndarray,
                thr: np.ndarray, above: np.ndarray, up: np.ndarray, min_fraction: float,
                rng: np.random.Generator, square_deg: float = 6.5, tries: int = 8,
                beyond_m: float = 0.01, max_beyond: float = 0.02
                ) -> tuple[tuple[Plane, ...], np.ndarray]:
    """The side walls of a bin before the ``back`` wall: planes among the pixels ``above``
    it (RANSAC, 5 mm; ``tries`` planes, the largest first: the shelf's frame, the top plate
    and the books leaning on the walls come before them, and on the held-out shelf views a
    side wall came fifth and eighth) that are plumb and square to the
    back wall (their normal within ``square_deg`` of ``up x back.normal``: bins are built
    square), hold at least ``min_fraction`` of the ``ok`` pixels and bound the bin: at most
    ``max_beyond`` of the back wall's region (``back_region``, (H, W) bool) lies more than
    ``beyond_m`` beyond them, on the side away from the camera. On the shelf views that
    share is 0 on every wall, 0.02-0.04 on the leaning books, 0.11-0.81 on the other plumb
    planes (through a standing box's side face and the next bin's contents, 6.5 degrees
    off square at one seed).

    Returns the walls and their (H, W) bool pixels (within ``max(thr, 5 mm)`` of one). On
    the shelf views the walls lie 0.7-6.0 degrees off that direction (without a pose, up
    comes from the back wall's outline and errs by 1-6.5 degrees), the nearest other
    planes 7.2 (5.5 off square to the back wall) and 7.6 degrees (a book leaning on a side
    wall); a book joined to the wall it leans on is cut from it once the wall is support.
    """
    side = np.cross(up, back.normal)
    side /= np.linalg.norm(side)
    inner = points[back_region]
    cand = above.copy()
    on_any = np.zeros_like(above)
    walls: list[Plane] = []
    ons: list[np.ndarray] = []
    for _ in range(tries):
        if cand.sum() < min_fraction * ok.sum():
            break
        wall = support_plane_from_points(points, cand, inlier_tol_m=0.005, rng=rng,
                                         max_points=8000, min_inlier_fraction=0.0)
        if wall is None:
            break
        dist = points @ wall.normal.astype(np.float32) + np.float32(wall.offset_m)
        on = cand & (np.abs(dist) < np.maximum(thr, np.float32(0.005)))
        cand &= ~on
        if (abs(float(wall.normal @ side)) >= math.cos(math.radians(square_deg))
                and on.sum() >= min_fraction * ok.sum()
                and np.count_nonzero(wall.distance(inner) < -beyond_m)
                <= max_beyond * len(inner)):
            walls.append(wall)
            ons.append(on)
    keep = _one_wall_a_side(walls, inner)
    for i in keep:
        on_any |= ons[i]
    return tuple(walls[i] for i in keep), on_any


def _one_wall_a_side(walls: list[Plane], inner: np.ndarray, parallel_deg: float = 10.0,
                     reach_m: float = 0.05) -> list[int]:
    """The indices of the side walls to keep, one a side: of parallel walls on one side of
    the back wall's points ``inner`` ((n, 3), on each wall's positive side), the outermost
    the back wall comes within ``reach_m`` of (the bin's corner; a book leaning 1.7 cm
    before the wall is a plane of its own, square enough), else the innermost (the next
    bin's wall, seen past this one's, lies a bin's width beyond the back wall's end)."""
    if len(walls) < 2:
        return list(range(len(walls)))
    centre = inner.astype(np.float64).mean(axis=0)
    cos = math.cos(math.radians(parallel_deg))
    keep: list[int] = []
    left = list(range(len(walls)))
    while left:
        side = [j for j in left if float(walls[j].normal @ walls[left[0]].normal) >= cos]
        left = [j for j in left if j not in side]
        side.sort(key=lambda j: -float(walls[j].distance(centre)))  # outermost first
        reach = [j for j in side if float(np.min(walls[j].distance(inner))) <= reach_m]
        keep.append(reach[0] if reach else side[-1])
    return sorted(keep)


def _camera_up(cam2base: np.ndarray | None) -> np.ndarray:
    """(3,) float64: up in the camera frame: the base frame's +z with a pose, else the
    image's up (minus the camera's y axis: an upright camera)."""
    if cam2base is None:
        return np.array([0.0, -1.0, 0.0])
    up = np.asarray(cam2base, dtype=np.float64)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    return up / np.linalg.norm(up)


def _outline_roll(region: np.ndarray, within_deg: float = 3.0, min_share: float = 0.5
                  ) -> float | None:
    """The camera's roll, degrees, from the straight edges of a back wall's region (its top
    where the top plate meets it, its sides at the bin's corners: square to gravity), or None.

    Line segments (Hough) on the region's outline, their angles taken modulo 90 degrees: the
    length-weighted mean of those within ``within_deg`` of the strongest direction, when they
    hold at least ``min_share`` of the outline's segment length (an edge along a leaning
    book is one of the others). On the shelf views, with their depth rotated about the
    principal point by 0, +-5, +-10 and 15 degrees, it came within 1.0 degree of the roll
    (or gave none: one view at 5 and one at 15 degrees).
    """
    mask = cv2.morphologyEx(region.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    edges = cv2.Canny(mask * 255, 50, 150)
    min_len = max(20, int(0.05 * min(region.shape)))
    lines = cv2.HoughLinesP(edges, 1, np.pi / 360, 30, minLineLength=min_len, maxLineGap=5)
    if lines is None:
        return None
    x1, y1, x2, y2 = (lines.reshape(-1, 4).astype(np.float64)).T
    ang = (np.degrees(np.arctan2(y2 - y1, x2 - x1)) + 45.0) % 90.0 - 45.0
    length = np.hypot(x2 - x1, y2 - y1)
    if length.sum() <= 0:
        return None
    hist, bins = np.histogram(ang, bins=90, range=(-45.0, 45.0), weights=length)
    smooth = np.convolve(np.r_[hist[-2:], hist, hist[:2]], np.ones(5), mode="valid")
    peak = float(bins[int(np.argmax(smooth))]) + 0.5
    near = np.abs((ang - peak + 45.0) % 90.0 - 45.0) <= within_deg
    if length[near].sum() < min_share * length.sum():
        return None
    return float(np.average(ang[near], weights=length[near]))


def _rolled_up(roll_deg: float) -> np.ndarray:
    """(3,) the up of an upright camera rolled so that a level line runs at ``roll_deg`` in
    the image (degrees, image axes: x right, y down)."""
    r = math.radians(roll_deg)
    return np.array([math.sin(r), -math.cos(r), 0.0])


def _plumb_up(up: np.ndarray, wall: Plane) -> np.ndarray:
    """(3,) ``up`` made square to a plumb ``wall``'s normal (unit): the image's up rolled by
    the outline's roll is gravity's only for a level camera; a camera pitched down by 10 or
    20 degrees (the shelf views' other poses) sees the back wall tilted by as much, and
    gravity lies in the wall's plane. On those views this takes the error in up from 10-20
    degrees to 1.4-2.4 (5.5 on one), measured against their camera poses."""
    u = up - float(up @ wall.normal) * wall.normal
    n = float(np.linalg.norm(u))
    return up if n < 1e-6 else u / n


def _floor_pose(p: np.ndarray, up: np.ndarray, wall: Plane, *, plumb: bool,
                below_m: float = math.inf, flat_deg: float = 20.0, plumb_deg: float = 5.0,
                steep_deg: float = 45.0, across_deg: float = 60.0, max_rms_m: float = 0.004,
                facing_deg: float = 30.0, upright_deg: float = 15.0, min_tall_m: float = 0.07
                ) -> str | None:
    """How a piece's surface (its (n, 3) points) sits on the floor unseen before the back
    ``wall``: ``"lying"`` when it faces up (its normal within ``flat_deg`` of ``up``);
    with ``plumb`` (``up`` is gravity's: from a pose, or square to the back wall's outline,
    :func:`_outline_roll`), ``"standing"`` when it faces the camera as the wall does (its
    normal within ``facing_deg`` of the wall's) and is upright (within ``upright_deg`` of
    plumb; a box before the wall: its face and the floor's mirror image of it below need
    not be one flat slab) and at least ``min_tall_m`` tall (the shelf's front rail, a strip
    a few centimetres tall, faces the camera too), ``"leaning"`` when it is off plumb by
    ``plumb_deg`` to ``steep_deg`` (a book against a bin's side wall, or standing 9 degrees
    off plumb; the walls are built plumb, and those square to the back wall are support
    already, :func:`_side_walls`: what is left of them lies 0.5-2.1 degrees off plumb on
    the shelf views) and one plane (at most ``max_rms_m`` off its least-squares plane: a
    book joined to the wall it leans on lies between the two, 7-10 degrees off plumb);
    else None. Lying and leaning run from the front of the bin to its back: the normal at
    least ``across_deg`` from the wall's (a shelf's top plate and its lip face the camera).
    Every pose reaches down to the floor: its lowest 1 % along ``up`` lies below ``below_m`` (the
    middle of the back wall's visible height; a piece high in the bin stands on nothing).

    The image's own up (an upright camera) serves only the first test: a camera rolled by
    10 degrees shows plumb side walls 10 degrees off plumb (on the shelf views, rolling
    the points by 5-15 degrees made walls "leaning" objects: 1-7 segments off every
    object), while a surface lying flat still faces up within ``flat_deg``."""
    q = p.astype(np.float64)
    if len(q) < 3 or np.percentile(q @ up, 1) > below_m:
        return None
    q = q[:: max(1, len(q) // 5000)]
    w, v = np.linalg.eigh(np.cov((q - q.mean(axis=0)).T))
    n = v[:, 0]
    if n @ q.mean(axis=0) > 0:  # facing the camera
        n = -n
    along = float(n @ up)
    if abs(float(n @ wall.normal)) > math.cos(math.radians(across_deg)):
        facing = abs(float(n @ wall.normal)) >= math.cos(math.radians(facing_deg))
        upright = abs(along) <= math.sin(math.radians(upright_deg))
        h = q @ up
        tall = float(np.percentile(h, 98) - np.percentile(h, 2)) >= min_tall_m
        return "standing" if plumb and facing and upright and tall else None
    if along >= math.cos(math.radians(flat_deg)):
        return "lying"
    off_plumb = math.degrees(math.asin(min(abs(along), 1.0)))
    flat = math.sqrt(max(float(w[0]), 0.0)) <= max_rms_m  # one slab, not joined to its wall
    return "leaning" if plumb and flat and plumb_deg <= off_plumb <= steep_deg else None


def _surrounds(m: np.ndarray, wall: np.ndarray, max_share: float = 0.1) -> bool:
    """True when the back ``wall``'s pixels fill more than ``max_share`` of the image convex
    hull of piece ``m`` (both (h, w) bool over the piece's box): a frame around the opening
    the wall is seen through, not a face standing before it (a face is convex and hides the
    wall behind it)."""
    if np.count_nonzero(m) < 3:
        return False
    inside = _image_hull(m)
    area = max(int(inside.sum()), 1)
    return bool(np.count_nonzero(inside & wall & ~m) > max_share * area)


def _image_hull(m: np.ndarray) -> np.ndarray:
    """(h, w) bool: the image convex hull of the pixels of ``m`` (not empty), from the
    first and last pixel of each of its rows (the hull of all of them)."""
    rows = np.flatnonzero(m.any(axis=1))
    first = m[rows].argmax(axis=1)
    last = m.shape[1] - 1 - m[rows, ::-1].argmax(axis=1)
    pts = np.concatenate([np.stack([first, rows], axis=1), np.stack([last, rows], axis=1)])
    inside = np.zeros(m.shape, np.uint8)
    cv2.fillConvexPoly(inside, cv2.convexHull(pts.astype(np.int32)), 1)
    return inside.view(bool)


def _floor_holes(has_point: np.ndarray, look: np.ndarray, near_floor: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The holes in the depth (pixels without a point, ``~has_point``, inside the bounding box
    of ``look``; pixels a workspace leaves out are no hole) that could hide a foot: not
    touching the box's edge, and reaching ``near_floor``.

    Returns the (H, W) int32 hole labels (8-connected) and, per label, its area in pixels
    where it qualifies, else 0 (the background label 0 has area 0).
    """
    border = _edge_band(look, 1)
    box = ~border & ~has_point
    rows, cols = np.flatnonzero(look.any(axis=1)), np.flatnonzero(look.any(axis=0))
    if rows.size:
        box[: rows[0]], box[rows[-1] + 1:], box[:, : cols[0]], box[:, cols[-1] + 1:] = (
            False, False, False, False)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(box.astype(np.uint8), connectivity=8)
    area = stats[:, cv2.CC_STAT_AREA].astype(np.int64)
    area[0] = 0
    outer = np.zeros(n, bool)
    outer[np.unique(lab[cv2.dilate(border.astype(np.uint8),
                                   np.ones((3, 3), np.uint8)).astype(bool)])] = True
    reach = np.zeros(n, bool)
    reach[np.unique(lab[near_floor])] = True
    area[outer | ~reach] = 0
    return lab, area


def _hidden_foot(labels: np.ndarray, k: int, sl: tuple[slice, slice], holes: np.ndarray,
                 hole_area: np.ndarray, touch_px: int = 2) -> bool:
    """True when piece ``k`` (bounding slices ``sl``) touches a hole of :func:`_floor_holes`
    at least as large as itself: the body under a cap or a label that gives no depth (clear
    plastic, glass) hides its foot, and the hole reaches the floor."""
    pad = touch_px
    r = slice(max(sl[0].start - pad, 0), sl[0].stop + pad)
    c = slice(max(sl[1].start - pad, 0), sl[1].stop + pad)
    m = labels[r, c] == k
    ring = cv2.dilate(m.astype(np.uint8), np.ones((2 * pad + 1,) * 2, np.uint8)).astype(bool)
    ids = np.unique(holes[r, c][ring & ~m])
    return bool((hole_area[ids] >= np.count_nonzero(m)).any())


def unseen_fractions(masks: np.ndarray, valid: np.ndarray, *, fill_px: int = FILL_PX) -> np.ndarray:
    """The share of each object's extent that gives no depth: its mask and its hidden body.

    A pixel without depth is the continuation of the nearest surface that gives some: its
    *hidden body* is every pixel without depth whose nearest pixel with depth lies in the
    mask, within the mask's equivalent radius ``sqrt(area / pi)`` of it (a hole farther away
    is no part of it). A clear bottle found by its cap, or by the one patch of its body the
    sensor returns, has a body of missing depth larger than itself around that piece (share
    above 0.5), and the depth it does give lies behind its surface (the sensor sees partly
    through: 14-51 mm on ClearGrasp's frame). An opaque object keeps at most a thin band of
    missing depth (a stereo shadow, its dark edges) along a side: a band on one side of a
    square piece, however deep, is at most 0.36 of the extent.
    So does a floor that gives no depth (a shelf's polished metal before a back wall): it
    lies along one side of what stands on it (0.09-0.18 on the shelf frames here).

    Parameters
    ----------
    masks : (N, H, W) bool
        Disjoint object masks (those of :func:`segment_objects`).
    valid : (H, W) bool
        Pixels with depth.
    fill_px : int
        Gaps of up to ``2 fill_px - 1`` pixels are depth, as :func:`segment_objects` closes
        them (grid-sparse depth is no hole).

    Returns
    -------
    (N,) float64 in [0, 1): ``hidden / (hidden + area)`` per mask, pixels.
    """
    masks, valid = np.asarray(masks, dtype=bool), np.asarray(valid, dtype=bool)
    if valid.ndim != 2 or masks.ndim != 3 or masks.shape[1:] != valid.shape:
        raise ValueError(f"masks must be (N, H, W) and valid (H, W) of the same H, W; got "
                         f"masks {masks.shape} and valid {valid.shape}")
    n = masks.shape[0]
    out = np.zeros(n, dtype=np.float64)
    boxes = [cv2.boundingRect(np.ascontiguousarray(m).view(np.uint8)) for m in masks]
    area = np.array([np.count_nonzero(m[y:y + h, x:x + w]) for m, (x, y, w, h) in
                     zip(masks, boxes)], dtype=np.int64)
    if n == 0 or not area.any():
        return out
    radius = np.sqrt(area / math.pi)
    # Only around the masks: a hole pixel within r of a mask has its nearest pixel with
    # depth within r of itself, so within 2 r of the mask.
    pad = math.ceil(2.0 * float(radius.max())) + 2
    hh, ww = valid.shape
    used = [b for b, a in zip(boxes, area) if a]
    r0 = max(min(y for _, y, _, _ in used) - pad, 0)
    r1 = min(max(y + h for _, y, _, h in used) + pad, hh)
    c0 = max(min(x for x, _, _, _ in used) - pad, 0)
    c1 = min(max(x + w for x, _, w, _ in used) + pad, ww)
    owner = np.zeros((r1 - r0, c1 - c0), dtype=np.int32)  # 1 + the mask's index, 0 for none
    for i, (x, y, w, h) in enumerate(boxes):
        if area[i]:
            sub = owner[y - r0:y - r0 + h, x - c0:x - c0 + w]
            sub[masks[i, y:y + h, x:x + w]] = i + 1
    seen = valid[r0:r1, c0:c1] | (owner > 0)
    if fill_px > 0:
        size = 2 * fill_px + 1
        seen = cv2.morphologyEx(seen.view(np.uint8), cv2.MORPH_CLOSE,
                                np.ones((size, size), np.uint8)).view(bool)
    hole = ~seen
    if not hole.any():
        return out
    # The discrete Voronoi diagram of the pixels with depth (each its own label).
    dist, near = cv2.distanceTransformWithLabels(hole.view(np.uint8), cv2.DIST_L2, 5,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    by_label = np.zeros(int(near.max()) + 1, dtype=np.int32)
    by_label[near[seen]] = owner[seen]
    at = np.flatnonzero(hole)
    who = by_label[near.ravel()[at]]
    reach = np.concatenate([[-1.0], radius]).astype(np.float32)
    hidden = np.bincount(who[dist.ravel()[at] <= reach[who]], minlength=n + 1)[1:]
    out = np.where(area > 0, hidden / np.maximum(hidden + area, 1), 0.0)
    return out.astype(np.float64)


def _back_wall(points: np.ndarray, plane: Plane, floor: np.ndarray, look: np.ndarray,
               height: np.ndarray, above: np.ndarray, max_deg: float = 30.0,
               depth_ratio: float = 0.25) -> bool:
    """True when the support is a back wall seen from the front, its floor unseen.

    The support region ``floor`` ((H, W) bool) is seen through an opening (it does not
    reach the edge of ``look``, the region looked at), its normal lies within ``max_deg``
    of the line of sight to its centre, and what rises above it (``above``; ``height``
    (H, W) float32, metres) lies at the median more than ``depth_ratio`` of the wall's
    distance in front of it: a shelf's frame and the objects on its floor (polished metal,
    no depth), half-way to the camera. A floor seen from above holds things small against
    the camera's height (at most 0.13 of it on the real frames, 0.41-0.49 in the shelf
    views).
    """
    if not above.any() or _reaches_edge(floor, look):
        return False
    c = points[floor].astype(np.float64).mean(axis=0)
    cos = abs(float(plane.normal @ c)) / max(float(np.linalg.norm(c)), 1e-9)
    if cos < math.cos(math.radians(max_deg)):
        return False
    return float(np.median(height[above])) > depth_ratio * float(np.median(points[floor][:, 2]))


def _floor(points: np.ndarray, ok: np.ndarray, rng: np.random.Generator) -> Plane | None:
    """The support plane (:func:`_find_floor`) refitted on itself (:func:`_refine_floor`)."""
    plane = _find_floor(points, ok, rng)
    return None if plane is None else _refine_floor(points, ok, plane, rng)


def _find_floor(points: np.ndarray, ok: np.ndarray, rng: np.random.Generator, *,
                n_planes: int = 4, min_fraction: float = 0.1, behind_m: float = 0.02,
                behind_slack: float = 0.05, more_planes: int = 2, more_fraction: float = 0.05
                ) -> Plane | None:
    """The support under everything: of the few dominant planes, the one with least behind it.

    Up to ``n_planes`` planes are peeled off one after the other (each
    holding at least ``min_fraction`` of the pixels; a tote floor may be a
    fifth of the view, the walls take the rest). The top of a heap or a large
    box face is a plane too, but much of the scene lies behind it; the floor
    has (almost) nothing more than ``behind_m`` behind it. Of the planes
    within ``behind_slack`` of the least such fraction, the largest wins.
    A plane that is the room's floor beyond a raised support (:func:`_beyond`)
    is none; then what lies more than ``RAISED_M`` behind a plane is not
    counted against it (a table has the room's floor behind it, a heap's top
    its bin's floor within reach). When all ``n_planes`` are found and even the
    best has more than ``behind_slack`` behind it, it is no floor either:
    ``more_planes`` smaller planes (at least ``more_fraction``) are peeled too.
    A shelf bin seen at a yaw shows its side walls, a leaning book and the top
    plate first; its back wall holds 9-12 % of the view and 0.5-1.1 % of the
    view behind it, the side wall taken before 7-10 %.
    """
    cand = ok.copy()
    n_ok = max(int(ok.sum()), 1)
    # size, plane, (H, W) bool inliers, pixels behind it: all, and within RAISED_M
    found: list[tuple[int, Plane, np.ndarray, int, int]] = []

    def peel(count: int, fraction: float) -> None:
        for _ in range(count):
            if cand.sum() < fraction * n_ok:
                return
            plane = support_plane_from_points(points, cand, min_inlier_fraction=0.0, rng=rng)
            if plane is None:
                return
            height = points @ plane.normal.astype(np.float32) + np.float32(plane.offset_m)
            inliers = cand & (np.abs(height) < 0.01)
            n_in = int(inliers.sum())
            if n_in < fraction * n_ok:
                return
            behind = ok & (height < -behind_m)
            found.append((n_in, plane, inliers, int(np.count_nonzero(behind)),
                          int(np.count_nonzero(behind & (height >= -RAISED_M)))))
            cand[inliers] = False

    def best() -> tuple[float, int, Plane]:
        beyond = _beyond(points, [(plane, inliers) for _, plane, inliers, _, _ in found])
        scored = [((near if beyond else every) / n_ok, n_in, plane)
                  for j, (n_in, plane, _, every, near) in enumerate(found) if j not in beyond]
        least = min(b for b, _, _ in scored)
        return max((f for f in scored if f[0] <= least + behind_slack), key=lambda f: f[1])

    peel(n_planes, min_fraction)
    if not found:
        return None
    chosen = best()
    if len(found) == n_planes and chosen[0] > behind_slack:
        peel(more_planes, more_fraction)
        chosen = best()
    return chosen[2]


def _beyond(points: np.ndarray, found: list[tuple[Plane, np.ndarray]],
            parallel_deg: float = 10.0, max_inside: float = 0.2) -> set[int]:
    """The indices of the planes in ``found`` (plane, (H, W) bool inliers among the
    (H, W, 3) ``points``) that are the room's floor beyond a raised support (a table, a
    conveyor on its legs): parallel to another plane (within ``parallel_deg``), more than
    ``RAISED_M`` below its inliers (their median), and seen around it, not through it: at
    most ``max_inside`` of its inliers lie inside the image convex hull of the other's. A
    shelf's frame stands 0.41-0.43 m before its back wall, but the wall is seen through it
    (0.99-1.0 inside); three tables 0.50-0.74 m above a carpet hold 0.001-0.044 of it."""
    out: set[int] = set()
    for j, (low, low_in) in enumerate(found):
        for i, (high, high_in) in enumerate(found):
            if (i != j and abs(float(high.normal @ low.normal))
                    >= math.cos(math.radians(parallel_deg))
                    and float(np.median(low.distance(points[high_in]))) > RAISED_M
                    and np.count_nonzero(_image_hull(high_in) & low_in)
                    <= max_inside * np.count_nonzero(low_in)):
                out.add(j)
                break
    return out


def _label_box(boxes: np.ndarray, k: int) -> tuple[slice, slice]:
    """The bounding slices (rows, columns) of label ``k`` from :func:`_components`' boxes."""
    c, r, w, h = (int(v) for v in boxes[k, :4])
    return slice(r, r + h), slice(c, c + w)


def _masks(labels: np.ndarray, keep: list[int]) -> np.ndarray:
    """(N, H, W) bool masks of the kept labels, largest first."""
    if not keep:
        return np.zeros((0, *labels.shape), dtype=bool)
    counts = np.bincount(labels.ravel(), minlength=max(keep) + 1)
    order = sorted(keep, key=lambda k: (-int(counts[k]), k))
    ids = np.asarray(order)
    out: np.ndarray = labels[None, :, :] == ids[:, None, None]
    return out


def _close_gaps(points: np.ndarray, ok: np.ndarray, fill_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Close gaps of up to ``2 fill_px - 1`` pixels; the new pixels take the mean of their
    valid neighbours."""
    if fill_px <= 0:
        return points, ok
    size = 2 * fill_px + 1
    closed = cv2.morphologyEx(ok.astype(np.uint8), cv2.MORPH_CLOSE,
                              np.ones((size, size), np.uint8)).astype(bool)
    new = closed & ~ok
    if not new.any():
        return points, ok
    w = ok.astype(np.float32)
    count = cv2.boxFilter(w, cv2.CV_32F, (size, size), normalize=False)
    pts = points.copy()
    for c in range(3):  # the mean of the valid neighbours
        total = cv2.boxFilter(np.where(ok, points[..., c], 0).astype(np.float32), cv2.CV_32F,
                              (size, size), normalize=False)
        pts[..., c][new] = total[new] / np.maximum(count[new], 1.0)
    return pts, closed


def _focal_px(points: np.ndarray, ok: np.ndarray) -> float:
    """The focal length in pixels, from the spacing of neighbouring points."""
    both = ok[:, 1:] & ok[:, :-1]
    dx = (points[:, 1:, 0] - points[:, :-1, 0])[both]
    zz = points[:, :-1, 2][both]
    good = np.abs(dx) > 1e-9
    if not good.any():
        return 500.0
    return float(np.median(zz[good] / np.abs(dx[good])))


def _pixel_sigma(z: np.ndarray, ok: np.ndarray, max_jump_m: float = 0.01) -> np.float32:
    """``c`` of the pixel-to-pixel depth noise ``sigma(z) = c z**2``: robust second differences.

    ``d2 = z[i-1] - 2 z[i] + z[i+1]`` along rows and columns has variance
    ``6 sigma**2`` for independent noise; triplets across a jump above
    ``max_jump_m`` are left out.
    """
    vals = []
    for zz, good in ((z, ok), (z.T, ok.T)):
        a, b, c = zz[:, :-2], zz[:, 1:-1], zz[:, 2:]
        m = good[:, :-2] & good[:, 1:-1] & good[:, 2:]
        m &= (np.abs(a - b) < max_jump_m) & (np.abs(c - b) < max_jump_m)
        vals.append((np.abs(a - 2 * b + c) / np.maximum(b, 1e-3) ** 2)[m])
    v = np.concatenate(vals)
    if v.size < 50:
        return np.float32(0.0)
    return np.float32(1.4826 * np.median(v) / math.sqrt(6.0))


def _floor_peak(height: np.ndarray, z: np.ndarray, ok: np.ndarray, window_m: float = 0.01,
                bin_m: float = 0.0005, max_points: int = 100000) -> tuple[float, float]:
    """The floor's own level and noise about a plane: ``(offset_m, c)``, ``sigma(z) = c z**2``.

    Of the pixels within ``window_m`` of the plane, the floor is the most common height (the
    peak of a histogram of ``bin_m`` bins, smoothed over three). Things lying flat on the
    floor spread the heights above the peak, nothing lies below it: the noise is the robust
    spread (1.4826 times the median distance) of the pixels *below* the peak. With fewer
    than 50 pixels, ``(0.0, 0.0)``. A regular grid of about ``max_points`` pixels is used.
    """
    step = max(1, int(math.sqrt(max(int(ok.sum()), 1) / max_points)))
    height, z, ok = height[::step, ::step], z[::step, ::step], ok[::step, ::step]
    near = ok & (np.abs(height) < window_m)
    if near.sum() < 50:
        return 0.0, 0.0
    h = height[near].astype(np.float64)
    edges = np.arange(-window_m, window_m + bin_m, bin_m)
    counts = np.convolve(np.histogram(h, bins=edges)[0], np.ones(3), mode="same")
    i = int(np.argmax(counts))
    mode = 0.5 * (edges[i] + edges[i + 1])
    low = h < mode
    if low.sum() < 25:
        return mode, 0.0
    z2 = np.maximum(z[near][low].astype(np.float64), 1e-3) ** 2
    return mode, float(1.4826 * np.median((mode - h[low]) / z2))


def _refine_floor(points: np.ndarray, ok: np.ndarray, plane: Plane, rng: np.random.Generator,
                  *, search_m: float = 0.02, tight_tol_m: float = 0.002,
                  max_iterations: int = 30, tol_m: float = 2e-5, min_band_m: float = 0.001,
                  max_points: int = 20000) -> Plane:
    """The floor refitted on itself: RANSAC again with a ``tight_tol_m`` inlier distance
    among the pixels within ``search_m`` of ``plane``, then least squares on the pixels within
    2 sigma (at least ``min_band_m``) of its peak (:func:`_floor_peak`), repeated until the
    plane moves less than ``tol_m`` over the points used (at most ``max_iterations`` times).

    RANSAC's 1 cm inlier band lets the plane tilt by a degree or two over a bin floor, and
    things lying flat on it pull it up; a floor threshold of a few sigma needs the floor
    itself, not a plane through the band. Iterated to its fixed point, the refit no longer
    depends on where RANSAC's random samples started it (two refits stopped after two
    steps differed by 0.5 mm in offset with the seed on ``m2t2_real_01``, enough to move a
    piece across a threshold; at the fixed point they agree to 0.01 mm).
    """
    step = max(1, int(np.sqrt(max(int(ok.sum()), 1) / max_points)))
    p = points[::step, ::step]
    good = ok[::step, ::step]
    z = p[..., 2]
    normal, offset = plane.normal.astype(np.float64), float(plane.offset_m)
    h = p @ normal.astype(np.float32) + np.float32(offset)
    tight = fit_support_plane(p[good & (np.abs(h) < search_m)], inlier_tol_m=tight_tol_m,
                              min_inlier_fraction=0.0, rng=rng)
    if tight is not None and abs(float(tight.normal @ normal)) > math.cos(math.radians(10)):
        normal, offset = tight.normal, float(tight.offset_m)
    for _ in range(max_iterations):
        h = p @ normal.astype(np.float32) + np.float32(offset)
        mode, c = _floor_peak(h, z, good)
        band = max(2.0 * c * float(np.median(z[good]) ** 2), min_band_m)
        near = good & (np.abs(h - np.float32(mode)) < band)
        if near.sum() < 50:
            break
        q = p[near].astype(np.float64)
        centre = q.mean(axis=0)
        n = np.linalg.svd(q - centre, full_matrices=False)[2][2]
        if n @ centre > 0:  # facing the camera
            n = -n
        # The largest move of a used point between the two planes.
        moved = float(np.max(np.abs(q @ (n - normal) + (float(-n @ centre) - offset))))
        normal, offset = n, float(-n @ centre)
        if moved < tol_m:
            break
    if normal is plane.normal:
        return plane
    h = p @ normal.astype(np.float32) + np.float32(offset)
    near = good & (np.abs(h) < 0.01)
    return Plane(normal=normal, offset_m=offset,
                 inlier_fraction=float(near.sum()) / max(int(good.sum()), 1),
                 rms_m=float(np.sqrt(np.mean(h[near] ** 2))) if near.any() else 0.0,
                 n_points=int(good.sum()))


def _step_edges(z: np.ndarray, ok: np.ndarray, step_m: np.ndarray, f_px: float,
                slope: float, jump_rel: float | None) -> np.ndarray:
    """(H, W) bool: both pixels of every 4-neighbour pair whose depths jump."""
    zz = np.where(ok, z, np.nan).astype(np.float32)
    edges = np.zeros(ok.shape, dtype=bool)
    for axis in (0, 1):
        a = zz[:-1, :] if axis == 0 else zz[:, :-1]
        b = zz[1:, :] if axis == 0 else zz[:, 1:]
        s = step_m[:-1, :] if axis == 0 else step_m[:, :-1]
        near = np.fmin(a, b)
        with np.errstate(invalid="ignore"):
            if jump_rel is not None:
                limit = s + np.float32(jump_rel) * near
            else:
                limit = np.maximum(s, np.float32(slope / f_px) * near) + s * 0.5
            jump = np.abs(a - b) > limit
        jump &= np.isfinite(a) & np.isfinite(b)
        _mark_pairs(edges, jump, axis)
    return edges


def _box_mean(values: np.ndarray, weight: np.ndarray, k: int) -> np.ndarray:
    """Masked box mean of (H, W, C) float32 values over a k x k window."""
    wsum = cv2.boxFilter(weight, cv2.CV_32F, (k, k), normalize=False)
    out = np.empty_like(values)
    for c in range(values.shape[-1]):
        out[..., c] = cv2.boxFilter(values[..., c] * weight, cv2.CV_32F, (k, k),
                                    normalize=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        out /= wsum[..., None]
    return out


def _concave_creases(points: np.ndarray, ok: np.ndarray, f_px: float,
                     crease_deg: float) -> np.ndarray:
    """(H, W) bool: pixels on a concave crease (a valley between two surfaces).

    Normals from the box-smoothed points (a window of about 6 mm); a pair of
    pixels ``s`` apart is concave when ``(n_p - n_q) . (p - q) / |p - q|`` is
    below ``-2 sin(crease_deg / 2)`` (normals facing the camera).
    """
    zmed = float(np.median(points[..., 2][ok])) if ok.any() else 1.0
    k = max(3, int(round(0.006 * f_px / max(zmed, 1e-3))) | 1)
    s = max(1, k // 2)
    wgt = ok.astype(np.float32)
    sm = _box_mean(np.where(ok[..., None], points, 0).astype(np.float32), wgt, k)
    # A window without a valid pixel, or of depths near the float32 limits, has no
    # finite mean: such pixels are no crease (``good`` below), and give no warning.
    finite = np.isfinite(sm).all(axis=-1)
    sm = np.where(finite[..., None], sm, np.float32(0.0))
    du = np.zeros_like(sm)
    dv = np.zeros_like(sm)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        du[:, s:-s] = sm[:, 2 * s:] - sm[:, : -2 * s]
        dv[s:-s, :] = sm[2 * s:, :] - sm[: -2 * s, :]
        n = np.cross(du, dv)
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        n = n / norm
    flip = np.einsum("...i,...i->...", n, sm) > 0
    n[flip] *= -1
    # As before the zeros: a pixel's normal needs finite means on both sides of it.
    sides = np.zeros_like(finite)
    sides[s:-s, s:-s] = (finite[s:-s, 2 * s:] & finite[s:-s, : -2 * s]
                         & finite[2 * s:, s:-s] & finite[: -2 * s, s:-s])
    good = ok & finite & sides & np.isfinite(n).all(axis=-1)
    limit = -2.0 * math.sin(math.radians(crease_deg) / 2.0)
    out = np.zeros(ok.shape, dtype=bool)
    for axis in (0, 1):
        sl_a = (slice(None, -s), slice(None)) if axis == 0 else (slice(None), slice(None, -s))
        sl_b = (slice(s, None), slice(None)) if axis == 0 else (slice(None), slice(s, None))
        d = sm[sl_a] - sm[sl_b]
        dn = np.linalg.norm(d, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.einsum("...i,...i->...", n[sl_a] - n[sl_b], d) / dn
            hit = (c < limit) & good[sl_a] & good[sl_b]
        out[sl_a] |= hit
        out[sl_b] |= hit
    return out & ok


def _components(fg: np.ndarray, z: np.ndarray, f_px: float, min_area_m2: float,
                min_area_px: int) -> tuple[np.ndarray, list[int], np.ndarray]:
    """Labels of 4-connected components, those of at least the minimum areas, and every
    label's bounding box (OpenCV's ``(n, 5)`` stats: left, top, width, height, area)."""
    n, labels, boxes, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), connectivity=4)
    if n <= 1:
        return labels, [], boxes
    lab = labels.ravel()
    px = np.bincount(lab, minlength=n)
    zz = np.where(fg, z, 0).astype(np.float64).ravel()
    area = np.bincount(lab, weights=(zz / f_px) ** 2, minlength=n)
    keep = [k for k in range(1, n) if px[k] >= min_area_px and area[k] >= min_area_m2]
    return labels, keep, boxes


def _edge_band(look: np.ndarray, band_px: int) -> np.ndarray:
    """(H, W) bool: the ``band_px`` wide border of the bounding box of ``look``."""
    edge = np.zeros(look.shape, dtype=bool)
    rows = np.flatnonzero(look.any(axis=1))
    cols = np.flatnonzero(look.any(axis=0))
    if rows.size == 0:
        return edge
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    sub = edge[r0:r1, c0:c1]
    b = band_px
    sub[:b, :] = True
    sub[-b:, :] = True
    sub[:, :b] = True
    sub[:, -b:] = True
    return edge


def _reaches_edge(on: np.ndarray, look: np.ndarray, band_px: int = 4) -> bool:
    """True when ``on`` touches the edge of the region looked at (its bounding box)."""
    return int(np.count_nonzero(on & _edge_band(look, band_px))) >= CUT_OFF_PX


def _plane_axes(plane: Plane) -> np.ndarray:
    """(2, 3) two unit vectors spanning the plane."""
    n = plane.normal
    t = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t /= np.linalg.norm(t)
    return np.stack([t, np.cross(n, t)])


def _support_region(support: np.ndarray) -> np.ndarray | None:
    """(H, W) bool: the large connected parts of the support (the floor itself)."""
    # Thin bridges (a row of pixels along a table's edge) do not join the
    # support to the background beside it: eroded first.
    core = cv2.erode(support.astype(np.uint8), np.ones((7, 7), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(core, connectivity=4)
    if n <= 1:
        return None
    # The floor seen around a heap may be broken into pieces: every large one.
    area = stats[:, cv2.CC_STAT_AREA].copy()
    area[0] = 0
    floor: np.ndarray = (area >= 0.2 * area.max())[lab]
    if floor.sum() < 50:
        return None
    return floor


def _support_hull(points: np.ndarray, floor: np.ndarray, plane: Plane,
                  down_to: tuple[np.ndarray, float] | None = None) -> np.ndarray:
    """Convex hull (K, 1, 2) float32 of the floor's pixels in plane coordinates, metres.

    ``down_to = (up, low_m)``: each pixel also counts as reaching down (along ``-up``) to
    the height ``low_m`` (a back wall reaches down to its floor, unseen behind what stands
    before it)."""
    step = max(1, int(np.sqrt(floor.sum() / 20000)))
    p = points[::step, ::step][floor[::step, ::step]].astype(np.float64)
    if down_to is not None:
        up, low = np.asarray(down_to[0], dtype=np.float64), down_to[1]
        drop = np.maximum(p @ up - low, 0.0)
        p = np.concatenate([p, p - drop[:, None] * up])
    uv = (p @ _plane_axes(plane).T).astype(np.float32)
    hull: np.ndarray = cv2.convexHull(uv)
    return hull


def _over_support(centroid: np.ndarray, plane: Plane, hull: np.ndarray,
                  margin_m: float = 0.01) -> bool:
    """True when the centroid seen along the plane normal lies within the hull (+ margin)."""
    uv = _plane_axes(plane) @ centroid.astype(np.float64)
    d = cv2.pointPolygonTest(hull, (float(uv[0]), float(uv[1])), True)
    return bool(d >= -margin_m)


def _veil_slope(centroid: np.ndarray, plane: Plane, veil_deg: float,
                margin_deg: float = 10.0) -> float:
    """The view slope (``tan``) above which a piece at ``centroid`` is a veil: ``veil_deg``, or
    ``margin_deg`` steeper than the floor itself is seen there (an oblique view of a table
    sees the table, and anything lying flat on it, at 60 degrees or more)."""
    c = centroid.astype(np.float64)
    cos = abs(float(plane.normal @ c)) / max(float(np.linalg.norm(c)), 1e-9)
    floor_deg = math.degrees(math.acos(min(cos, 1.0)))
    return math.tan(math.radians(min(max(veil_deg, floor_deg + margin_deg), 89.0)))


def _seen_edge_on(slope: float, centroid: np.ndarray, plane: Plane, veil_deg: float,
                  pose: str | None, up: np.ndarray, m: np.ndarray,
                  side_walls: np.ndarray | None, wall_px: int = 3) -> bool:
    """Stage 4's veil test: a piece seen at view slope ``slope`` (:func:`_view_slope`) is
    a veil of flying pixels when it is steeper than :func:`_veil_slope` allows on the
    support ``plane``; before a back wall, what leans on the unseen floor is not, and what
    lies flat on it (``pose``) is judged by that floor's slant (normal ``up``) instead, as an
    oblique view of a table sees what lies on it: the crayon box lying at the front of a
    shelf bin is seen at 60.4-60.5 degrees. Not where the piece comes within ``wall_px`` of
    a side wall (``side_walls``, the piece's box; ``m`` its mask there): the cardboard
    foot of a divider lies flat there too."""
    if pose == "leaning" or slope <= _veil_slope(centroid, plane, veil_deg):
        return False
    if pose != "lying":
        return True
    if side_walls is not None:
        k = 2 * wall_px + 1
        near = cv2.dilate(m.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
        if (near & side_walls).any():
            return True
    floor = Plane(np.asarray(up, dtype=np.float64), 0.0, 1.0, 0.0, 0)
    return slope > _veil_slope(centroid, floor, veil_deg)


def _view_slope(z: np.ndarray, m: np.ndarray, f_px: float) -> float:
    """Median ``tan`` of the angle between the surface of ``m`` and the image plane, from the
    depth gradient: ``|grad z| / (z / f_px)`` (0 for a surface facing the camera; the cut
    threshold's ``jump_slope`` is the same measure). ``z`` (h, w) metres, ``m`` (h, w) bool."""
    zz = np.where(m, z, np.nan).astype(np.float32)
    if zz.shape[0] < 2 or zz.shape[1] < 2:
        return 0.0
    gy, gx = np.gradient(zz)
    t = np.hypot(gx, gy)[m] * np.float32(f_px) / np.maximum(zz[m], np.float32(1e-3))
    t = t[np.isfinite(t)]
    return float(np.median(t)) if t.size else 0.0


def _stacked(labels: np.ndarray, candidates: list[int], standing: list[int],
             touch_px: int = 2) -> list[int]:
    """The standing candidates and those resting on them, transitively (image adjacency)."""
    accepted = set(standing)
    rest = [k for k in candidates if k not in accepted]
    kernel = np.ones((2 * touch_px + 1, 2 * touch_px + 1), np.uint8)
    while rest:
        near = cv2.dilate(np.isin(labels, list(accepted)).astype(np.uint8), kernel).astype(bool)
        touching = set(np.unique(labels[near]).tolist())
        new = [k for k in rest if k in touching]
        if not new:
            break
        accepted.update(new)
        rest = [k for k in rest if k not in accepted]
    return [k for k in candidates if k in accepted]


def _grow(labels: np.ndarray, keep: list[int], allowed: np.ndarray,
          grow_px: float = 2.0) -> np.ndarray:
    """Give the unlabelled ``allowed`` pixels to a kept label within ``grow_px`` (8-neighbour steps)."""
    if not keep:
        return labels
    kept = np.isin(labels, keep)
    out = np.where(kept, labels, 0).astype(np.float32)  # labels are exact in float32
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(int(grow_px)):  # one pixel (8-neighbours) per pass; the larger label wins
        grown = cv2.dilate(out, kernel)
        take = allowed & (out == 0) & (grown > 0)
        out[take] = grown[take]
    result: np.ndarray = out.astype(labels.dtype)
    return result


def estimate_approach(
    frame: Frame, *, exclude: np.ndarray | None = None, rng=None, max_points: int = 20000
) -> tuple[np.ndarray, str, Plane | None]:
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


def fraction_support(valid: np.ndarray, depth_m: np.ndarray, radius_px: float, *,
                     step_tol_m: float, min_fraction: float) -> np.ndarray:
    """0.1's rule: ``min_fraction`` of the disk is valid object away from depth jumps.

    A 4-neighbour depth jump above ``step_tol_m`` marks both pixels as no support.
    """
    support = valid & ~depth_edges(depth_m, valid, jump_m=step_tol_m, jump_rel=0.0)
    _, coverage = footprint_average(np.zeros(valid.shape, np.float32), valid, radius_px,
                                    support=support)
    return valid & (coverage >= min_fraction)
