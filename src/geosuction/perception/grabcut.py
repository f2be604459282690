"""Model-free box-to-mask segmentation: OpenCV GrabCut seeded by each box, refined with depth.

Boxes from any detector (a VLM, an open-vocabulary detector, a person) become
``(N, H, W)`` instance masks without torch. Each box seeds ``cv2.grabCut`` on
the RGB image: outside the box is background, inside is "probably
foreground". When the frame has usable depth, the support plane (the conveyor
or table, fitted by :func:`geosuction.scene.fit_support_plane` on the pixels
outside every box unless one is given) then removes from each mask the pixels
less than ``min_height_m`` above the plane; pixels without depth stay where
colour says foreground.

On four real frames with ground-truth masks (``shared/realdata`` m2t2_real_00/01,
gqcnn_primesense_clutter_0/1; 32 objects, boxes = the masks' bounding boxes) this
gave a mean IoU of 0.67 (median 0.71); colour alone 0.60 (0.65).

Only numpy and OpenCV (core dependencies): a segmenter of the perception edge
that needs no extra.
"""

from __future__ import annotations

import logging
from typing import Any

import cv2
import numpy as np

from ..cloud import depth_to_points
from ..frame import Frame
from ..scene import Plane, fit_support_plane
from .boxes import check_boxes

__all__ = ["boxes_to_masks", "boxes_to_masks_report"]

logger = logging.getLogger(__name__)


def _pixel_box(box: np.ndarray, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """Integer ``(c0, r0, c1, r1)`` (exclusive ends) of the pixels a float box covers."""
    h, w = shape
    c0 = int(np.clip(np.floor(box[0]), 0, w - 1))
    r0 = int(np.clip(np.floor(box[1]), 0, h - 1))
    c1 = int(np.clip(np.ceil(box[2]), c0 + 1, w))
    r1 = int(np.clip(np.ceil(box[3]), r0 + 1, h))
    return c0, r0, c1, r1


def _largest_component(mask: np.ndarray) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == best


def _check_options(
    iterations: int, margin_frac: float, max_side_px: int, min_height_m: float
) -> None:
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    if not (0.0 <= margin_frac <= 2.0):
        raise ValueError(f"margin_frac must be in [0, 2], got {margin_frac}")
    if max_side_px < 16:
        raise ValueError(f"max_side_px must be >= 16, got {max_side_px}")
    if not (np.isfinite(min_height_m) and min_height_m >= 0):
        raise ValueError(
            f"min_height_m must be a non-negative number of metres, got {min_height_m}"
        )


def _height_above_plane(
    frame: Frame, boxes: np.ndarray, plane: Plane | None, rng: np.random.Generator
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Height of every pixel above the support plane.

    Returns
    -------
    height : (H, W) float32, metres
        NaN where depth is invalid or no plane was found.
    notes : tuple of str
        One line when no support plane could be fitted.
    """
    height = np.full(frame.shape, np.nan, dtype=np.float32)
    if not frame.valid.any():
        return height, ()
    points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
    notes: tuple[str, ...] = ()
    if plane is None:
        outside = valid.copy()
        for box in boxes:
            c0, r0, c1, r1 = _pixel_box(box, frame.shape)
            outside[r0:r1, c0:c1] = False
        support = points[outside] if outside.sum() >= 500 else points[valid]
        plane = fit_support_plane(support, rng=rng)
        if plane is None:
            return height, ("grabcut: no support plane found; masks from colour alone",)
    dist = plane.distance(points).astype(np.float32)
    return np.where(valid, dist, np.float32(np.nan)), notes


def _seed_mask(
    box_px: tuple[int, int, int, int], roi: tuple[int, int, int, int]
) -> np.ndarray:
    """GrabCut's initial labels on the region: background outside the box, probable
    foreground inside (the region's border as probable background when the box fills it)."""
    c0, r0, c1, r1 = box_px
    C0, R0, C1, R1 = roi
    init = np.full((R1 - R0, C1 - C0), cv2.GC_BGD, dtype=np.uint8)
    init[r0 - R0 : r1 - R0, c0 - C0 : c1 - C0] = cv2.GC_PR_FGD
    if not (init == cv2.GC_BGD).any():
        # The box (with its margin) covers the whole image: take its border as
        # probable background so GrabCut has two classes to model.
        init[0, :] = init[-1, :] = cv2.GC_PR_BGD
        init[:, 0] = init[:, -1] = cv2.GC_PR_BGD
    return init


def _grabcut(
    img: np.ndarray, init: np.ndarray, iterations: int, max_side_px: int, seed: int
) -> tuple[np.ndarray | None, str | None]:
    """GrabCut on one region, downscaled to ``max_side_px``; the foreground at full size.

    Returns ``(mask, None)``, or ``(None, reason)`` when GrabCut cannot run (one
    class only, or OpenCV refuses the colour model).
    """
    roi_h, roi_w = init.shape
    scale = min(1.0, max_side_px / max(roi_h, roi_w))
    gc_mask = init
    if scale < 1.0:
        size = (max(2, int(round(roi_w * scale))), max(2, int(round(roi_h * scale))))
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        gc_mask = cv2.resize(init, size, interpolation=cv2.INTER_NEAREST)
    fg_seed = (gc_mask == cv2.GC_PR_FGD) | (gc_mask == cv2.GC_FGD)
    if not (fg_seed.any() and (~fg_seed).any()):
        return None, None
    bgd_model = np.zeros((1, 65), np.float64)
    fgd_model = np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(seed)
    try:
        cv2.grabCut(
            np.ascontiguousarray(img), gc_mask, None, bgd_model, fgd_model, iterations,
            cv2.GC_INIT_WITH_MASK,
        )
    except cv2.error as exc:  # e.g. a colour model that cannot be estimated
        return None, f"GrabCut failed ({str(exc).splitlines()[-1][:80]})"
    out = (gc_mask == cv2.GC_FGD) | (gc_mask == cv2.GC_PR_FGD)
    if scale < 1.0:
        out = cv2.resize(
            out.astype(np.uint8), (roi_w, roi_h), interpolation=cv2.INTER_NEAREST
        ).astype(bool)
    return out, None


def _box_mask(
    i: int,
    box: np.ndarray,
    bgr: np.ndarray,
    on_plane: np.ndarray,
    above: np.ndarray,
    *,
    iterations: int,
    margin_frac: float,
    max_side_px: int,
    largest_component: bool,
    seed: int,
) -> tuple[tuple[int, int, int, int], np.ndarray, list[str]]:
    """One box's mask on its region: GrabCut, depth refinement, fallback, largest component.

    Returns the region ``(C0, R0, C1, R1)``, the region's (R1 - R0, C1 - C0) bool
    mask and the notes for this box.
    """
    h, w = on_plane.shape
    c0, r0, c1, r1 = box_px = _pixel_box(box, (h, w))
    mc = max(4, int(round(margin_frac * (c1 - c0))))
    mr = max(4, int(round(margin_frac * (r1 - r0))))
    roi = C0, R0, C1, R1 = max(0, c0 - mc), max(0, r0 - mr), min(w, c1 + mc), min(h, r1 + mr)
    init = _seed_mask(box_px, roi)
    result, failure = _grabcut(bgr[R0:R1, C0:C1], init, iterations, max_side_px, seed)
    notes = [] if failure is None else [f"grabcut: box {i} {failure}"]
    roi_box = np.zeros(init.shape, dtype=bool)
    roi_box[r0 - R0 : r1 - R0, c0 - C0 : c1 - C0] = True
    if result is not None:
        # Depth refinement: drop pixels on the plane; pixels without depth stay
        # where colour said foreground. (Fixing on-plane pixels as background
        # before GrabCut was tried and lost to this on real frames whose
        # depth and colour are not perfectly registered.)
        result = result & roi_box & ~on_plane[R0:R1, C0:C1]
    if result is None or not result.any():
        roi_above = above[R0:R1, C0:C1]
        has_above = bool(roi_above[roi_box].any())
        what = "pixels above the support plane" if has_above else "the whole box"
        gave = "gave an empty mask; used" if result is not None else "used"
        notes.append(f"grabcut: box {i} {gave} {what} instead")
        result = roi_box & roi_above if has_above else roi_box
    if largest_component:
        result = _largest_component(result)
    return roi, result, notes


def boxes_to_masks_report(
    frame: Frame,
    boxes_xyxy: Any,
    *,
    plane: Plane | None = None,
    use_depth: bool = True,
    min_height_m: float = 0.005,
    iterations: int = 4,
    margin_frac: float = 0.15,
    max_side_px: int = 200,
    largest_component: bool = True,
    rng: int | np.random.Generator | None = None,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Like :func:`boxes_to_masks`, also returning notes on fallbacks and the plane.

    Returns
    -------
    masks : (N, H, W) bool
    notes : tuple of str
        One line for each box whose GrabCut result was empty or could not run
        (and what was used instead), and one when no support plane was found.
        Returned, not logged (:func:`boxes_to_masks`, which drops them, logs them).
    """
    if not isinstance(frame, Frame):
        raise ValueError(f"frame must be a geosuction.Frame, got {type(frame).__name__}")
    boxes = check_boxes(boxes_xyxy, frame.shape)
    _check_options(iterations, margin_frac, max_side_px, min_height_m)
    rng = np.random.default_rng(rng)
    masks = np.zeros((boxes.shape[0], *frame.shape), dtype=bool)
    if boxes.shape[0] == 0:
        return masks, ()
    notes: list[str] = []
    height = np.full(frame.shape, np.nan, dtype=np.float32)
    if use_depth:
        height, plane_notes = _height_above_plane(frame, boxes, plane, rng)
        notes.extend(plane_notes)
    has_height = np.isfinite(height)
    on_plane = has_height & (height < min_height_m)  # on the support plane (or below it)
    above = has_height & ~on_plane  # clearly above it
    bgr = np.ascontiguousarray(frame.rgb[..., ::-1])
    for i, box in enumerate(boxes):
        (C0, R0, C1, R1), result, box_notes = _box_mask(
            i, box, bgr, on_plane, above,
            iterations=iterations, margin_frac=margin_frac, max_side_px=max_side_px,
            largest_component=largest_component, seed=int(rng.integers(0, 2**31 - 1)),
        )
        masks[i, R0:R1, C0:C1] = result
        notes.extend(box_notes)
    return masks, tuple(notes)  # the caller reports them (detect / score log each once)


# The same keywords as boxes_to_masks_report, spelled out (not **options) so that the
# public function shows and documents them; the body only forwards.
def boxes_to_masks(
    frame: Frame, boxes_xyxy: Any, *, plane: Plane | None = None, use_depth: bool = True,
    min_height_m: float = 0.005, iterations: int = 4, margin_frac: float = 0.15,
    max_side_px: int = 200, largest_component: bool = True,
    rng: int | np.random.Generator | None = None,
) -> np.ndarray:
    """Turn pixel boxes into instance masks with GrabCut, refined by depth.

    Parameters
    ----------
    frame : Frame
        The RGB-D frame; its RGB drives GrabCut, its depth the plane refinement.
    boxes_xyxy : (N, 4) float, pixels
        ``[x0, y0, x1, y1]`` with ``x`` along columns; each must overlap the image.
    plane : Plane, optional
        The support plane (``geosuction.scene.Plane``). When None and the
        frame has depth, it is fitted on the valid pixels outside every box.
    use_depth : bool
        False segments from colour alone.
    min_height_m : float, metres
        Pixels less than this far above the plane are removed from every mask
        (pixels without depth are kept where colour says foreground).
    iterations : int
        GrabCut iterations.
    margin_frac : float
        Background context around each box, as a fraction of its size.
    max_side_px : int
        Each box's region is downscaled to at most this many pixels a side for
        GrabCut (speed); the mask is scaled back with nearest neighbour.
    largest_component : bool
        Keep only the largest 8-connected component of each mask.
    rng : seed or Generator
        Seeds OpenCV's RNG (``cv2.setRNGSeed``, a process-wide setting) before
        each GrabCut and the plane RANSAC, so results are reproducible.

    Returns
    -------
    masks : (N, H, W) bool
        One mask per box, inside its box. A box whose GrabCut result is empty
        gets the pixels above the plane in it (or the whole box); see
        :func:`boxes_to_masks_report` for the notes saying so.

    Examples
    --------
    >>> masks = boxes_to_masks(frame, [[10, 20, 60, 80]])  # doctest: +SKIP
    >>> masks.shape  # doctest: +SKIP
    (1, 480, 640)
    """
    masks, notes = boxes_to_masks_report(
        frame, boxes_xyxy, plane=plane, use_depth=use_depth, min_height_m=min_height_m,
        iterations=iterations, margin_frac=margin_frac, max_side_px=max_side_px,
        largest_component=largest_component, rng=rng,
    )
    for note in notes:  # nobody else sees them: logged here, once
        logger.warning(note)
    return masks
