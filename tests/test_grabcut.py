"""GrabCut box-to-mask fallback: known masks on rendered scenes, depth refinement, validation."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from geosuction.cloud import depth_to_points
from geosuction.frame import Frame, Intrinsics
from geosuction.perception import boxes_to_masks, boxes_to_masks_report, check_boxes
from geosuction.scene import fit_support_plane


def make_scene(h=240, w=320, seed=0, tilt_deg=8.0, colours=((200, 40, 40), (40, 60, 200))):
    """A textured grey table tilted about x and two coloured blocks 4 and 5 cm tall.

    Returns the frame, the true (2, H, W) masks and loose (2, 4) boxes around them.
    """
    rng = np.random.default_rng(seed)
    K = Intrinsics(300.0, 300.0, w / 2 - 0.5, h / 2 - 0.5, w, h)
    v = np.mgrid[0:h, 0:w][0].astype(np.float64)
    yn = (v - K.cy) / K.fy
    z_plane = 0.8 / (1.0 - np.tan(np.deg2rad(tilt_deg)) * yn)
    depth = z_plane.copy()
    rgb = np.clip(rng.normal(120, 12, (h, w, 3)), 0, 255)
    rects = [(40, 60, 130, 140), (170, 90, 260, 200)]
    heights = [0.04, 0.05]
    gt = np.zeros((2, h, w), bool)
    for i, ((c0, r0, c1, r1), col, hh) in enumerate(zip(rects, colours, heights)):
        gt[i, r0:r1, c0:c1] = True
        depth[r0:r1, c0:c1] = z_plane[r0:r1, c0:c1] - hh
        rgb[r0:r1, c0:c1] = np.clip(rng.normal(col, 15, (r1 - r0, c1 - c0, 3)), 0, 255)
    depth = depth + rng.normal(0, 0.001, depth.shape)
    depth[rng.random(depth.shape) < 0.02] = 0.0
    boxes = np.array([[c0 - 6, r0 - 8, c1 + 7, r1 + 5] for c0, r0, c1, r1 in rects], float)
    return Frame(rgb.astype(np.uint8), depth.astype(np.float32), K), gt, boxes


def iou(a, b):
    return float((a & b).sum() / max(1, (a | b).sum()))


def test_recovers_coloured_blocks_with_and_without_depth():
    frame, gt, boxes = make_scene()
    for use_depth in (True, False):
        masks = boxes_to_masks(frame, boxes, use_depth=use_depth, rng=0)
        assert masks.shape == gt.shape and masks.dtype == bool
        for i in range(2):
            assert iou(masks[i], gt[i]) > 0.95, (use_depth, i)


def test_depth_removes_table_when_colour_cannot():
    # Blocks with the table's own colour: GrabCut has nothing to go on but depth.
    frame, gt, boxes = make_scene(colours=((120, 120, 120), (120, 120, 120)))
    masks, notes = boxes_to_masks_report(frame, boxes, rng=1)
    for i in range(2):
        assert iou(masks[i], gt[i]) > 0.9
    box_only = np.zeros_like(gt)
    for i, (c0, r0, c1, r1) in enumerate(boxes.astype(int)):
        box_only[i, r0:r1, c0:c1] = True
    # the loose box itself is clearly worse than the refined mask
    assert iou(box_only[0], gt[0]) < 0.85


def test_explicit_plane_is_used():
    frame, gt, boxes = make_scene(colours=((120, 120, 120), (120, 120, 120)))
    points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
    outside = valid & ~gt.any(0)
    plane = fit_support_plane(points[outside], rng=0)
    good = boxes_to_masks(frame, boxes, plane=plane, rng=0)
    assert iou(good[1], gt[1]) > 0.9
    # A plane 20 cm nearer the camera than the table: everything is "below" it.
    import dataclasses

    wrong = dataclasses.replace(plane, offset_m=plane.offset_m - 0.2)
    masks, notes = boxes_to_masks_report(frame, boxes, plane=wrong, rng=0)
    assert all("used the whole box" in n or "empty mask" in n for n in notes) and len(notes) == 2


def test_masks_stay_inside_their_boxes_and_inputs_untouched():
    frame, gt, boxes = make_scene(seed=3)
    rgb0, depth0, boxes0 = frame.rgb.copy(), frame.depth_m.copy(), boxes.copy()
    masks = boxes_to_masks(frame, boxes, rng=0)
    for m, (x0, y0, x1, y1) in zip(masks, boxes):
        rows, cols = np.nonzero(m)
        assert rows.min() >= np.floor(y0) and rows.max() < np.ceil(y1)
        assert cols.min() >= np.floor(x0) and cols.max() < np.ceil(x1)
    np.testing.assert_array_equal(frame.rgb, rgb0)
    np.testing.assert_array_equal(frame.depth_m, depth0)
    np.testing.assert_array_equal(boxes, boxes0)


def test_seeded_runs_repeat():
    frame, _, boxes = make_scene(seed=5, colours=((130, 110, 110), (110, 110, 130)))
    a = boxes_to_masks(frame, boxes, rng=7)
    b = boxes_to_masks(frame, boxes, rng=7)
    np.testing.assert_array_equal(a, b)


def test_no_boxes_and_box_clipped_at_border():
    frame, gt, _ = make_scene()
    assert boxes_to_masks(frame, np.zeros((0, 4))).shape == (0, 240, 320)
    masks = boxes_to_masks(frame, [[-50.0, -20.0, 140.0, 150.0]], rng=0)
    assert iou(masks[0], gt[0]) > 0.9


def test_frame_without_depth_uses_colour():
    frame, gt, boxes = make_scene()
    no_depth = frame.replace(depth_m=np.zeros_like(frame.depth_m))
    masks, notes = boxes_to_masks_report(no_depth, boxes, rng=0)
    assert notes == ()
    assert min(iou(masks[i], gt[i]) for i in range(2)) > 0.9


@pytest.mark.parametrize(
    "boxes, match",
    [
        ([[1, 2, 3]], r"boxes_xyxy must have shape \(N, 4\)"),
        ([[10, 10, 5, 20]], r"boxes_xyxy\[0\] .* is empty"),
        ([[0, 0, 5, 5], [400, 10, 500, 20]], r"boxes_xyxy\[1\] .* lies outside the 320x240 image"),
        ([[0, 0, np.nan, 5]], "boxes_xyxy must be finite"),
    ],
)
def test_bad_boxes_raise(boxes, match):
    frame, _, _ = make_scene()
    with pytest.raises(ValueError, match=match):
        boxes_to_masks(frame, boxes)


def test_bad_options_raise():
    frame, _, boxes = make_scene()
    with pytest.raises(ValueError, match="frame must be a geosuction.Frame"):
        boxes_to_masks(frame.rgb, boxes)
    with pytest.raises(ValueError, match="iterations"):
        boxes_to_masks(frame, boxes, iterations=0)
    with pytest.raises(ValueError, match="min_height_m"):
        boxes_to_masks(frame, boxes, min_height_m=-1.0)
    assert check_boxes([], (10, 10)).shape == (0, 4)


def _realdata_dir() -> Path:
    env = os.environ.get("GEOSUCTION_REALDATA")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


@pytest.mark.realdata
def test_real_frame_boxes_from_ground_truth():
    path = _realdata_dir() / "m2t2_real_00.npz"
    if not path.is_file():
        pytest.skip(f"real data not found at {path} (set GEOSUCTION_REALDATA)")
    from geosuction.io import read_frame

    frame = read_frame(path)
    gt = frame.masks
    boxes = []
    for m in gt:
        r, c = np.nonzero(m)
        boxes.append([c.min(), r.min(), c.max() + 1, r.max() + 1])
    masks = boxes_to_masks(frame.replace(masks=None, labels=None), np.array(boxes, float), rng=0)
    ious = np.array([iou(masks[i], gt[i]) for i in range(len(gt))])
    # measured 0.75 median, 0.66 mean on this frame; the boxes themselves give 0.71 median
    assert np.median(ious) > 0.65
