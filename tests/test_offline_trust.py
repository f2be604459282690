"""Without masks, no confident grasp on an object whose extent is mostly missing depth.

The offline segmenter finds a clear bottle by the few pieces that return depth (its cap,
a patch of its body); the rest of it is a hole in the depth, and the depth it does give
lies behind its surface. :func:`geosuction.scene.unseen_fractions` measures that share
and the visibility model makes every grasp of such a segment a fallback.
"""

import numpy as np
import pytest
from tools.analytic import Box, Cylinder, Plane, render

from geosuction import Frame, Intrinsics, depth_to_points, score_frame
from geosuction.scene import Plane as SupportPlane
from geosuction.scene import segment_objects, trim_edge_veils, unseen_fractions

from .conftest import REALDATA_REASON, read_real_frame, realdata_files

K = Intrinsics(300.0, 300.0, 119.5, 89.5, 240, 180)

#: The table, a clear bottle standing on it (a body that gives no depth, a cap that does)
#: and an opaque box beside it.
PRIMS = [Plane((0, 0, -1.0), 0.7),
         Cylinder((0.05, 0.0, 0.64), 0.04, 0.12),    # 1: the clear body
         Cylinder((0.05, 0.0, 0.57), 0.018, 0.02),   # 2: its cap
         Box((-0.08, 0.0, 0.66), (0.08, 0.06, 0.08))]  # 3: the opaque box


def _scene(shadow_px: int = 8, bottom: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``depth (H, W)`` metres, 0.3 mm noise, the bottle's body without depth and a
    ``shadow_px`` wide band without depth on the table along the box's left side and (with
    ``bottom``) under its bottom edge (a stereo shadow, wider than a D435 casts at 0.7 m);
    and the ids."""
    depth, ids = render(PRIMS, K)
    depth = depth + np.random.default_rng(3).normal(0.0, 0.0003, depth.shape)
    hole = ids == 1
    box = ids == 3
    rows, cols = np.flatnonzero(box.any(axis=1)), np.flatnonzero(box.any(axis=0))
    band = np.zeros_like(hole)
    band[rows[0]:rows[-1] + 1 + shadow_px, cols[0] - shadow_px:cols[0]] = True
    if bottom:
        band[rows[-1] + 1:rows[-1] + 1 + shadow_px, cols[0] - shadow_px:cols[-1] + 1] = True
    hole |= band & (ids == 0)
    return np.where(hole, 0.0, depth).astype(np.float32), ids


def _overlap(mask: np.ndarray, ids: np.ndarray, i: int) -> float:
    return float((mask & (ids == i)).sum()) / float((mask | (ids == i)).sum())


def test_a_cap_on_a_body_without_depth_is_mostly_unseen_a_box_by_its_shadow_is_not():
    depth, ids = _scene()
    points, valid = depth_to_points(depth, K)
    masks, _ = segment_objects(points, valid, rng=0)
    assert masks.shape[0] == 2
    cap = int(np.argmax([_overlap(m, ids, 2) for m in masks]))
    box = 1 - cap
    assert _overlap(masks[cap], ids, 2) > 0.8 and _overlap(masks[box], ids, 3) > 0.8
    share = unseen_fractions(masks, valid)
    # The cap (r = 18 mm) sits in a ring of missing depth out to the body's 40 mm; the
    # inner half of the ring is nearer the cap than the table (0.61 of the extent).
    assert share[cap] > 0.55
    # The shadow is a thin band beside the box: a small part of its extent.
    assert share[box] < 0.25
    # However deep a band on one side, it stays short of half the extent (0.36 for a square).
    deep = _scene(shadow_px=60, bottom=False)[0]
    points, valid = depth_to_points(deep, K)
    masks, _ = segment_objects(points, valid, rng=0)
    box = int(np.argmax([_overlap(m, ids, 3) for m in masks]))
    assert 0.2 < unseen_fractions(masks, valid)[box] < 0.4
    # Gaps the segmenter closes (grid-sparse depth) are no holes.
    sparse = valid.copy()
    sparse[::2, ::2] = False
    assert unseen_fractions(masks[box:box + 1] & valid, sparse)[0] == pytest.approx(
        unseen_fractions(masks[box:box + 1] & valid, valid)[0], abs=0.02)


def test_unseen_fractions_of_nothing_and_of_a_frame_full_of_depth():
    valid = np.ones((20, 30), bool)
    assert unseen_fractions(np.zeros((0, 20, 30), bool), valid).shape == (0,)
    m = np.zeros((1, 20, 30), bool)
    m[0, 5:10, 5:10] = True
    assert unseen_fractions(m, valid)[0] == 0.0
    assert unseen_fractions(np.zeros((1, 20, 30), bool), valid)[0] == 0.0


def test_without_masks_the_clear_bottle_gets_no_confident_grasp_the_box_does():
    depth, ids = _scene()
    frame = Frame(rgb=np.full((*depth.shape, 3), 100, np.uint8), depth_m=depth, intrinsics=K)
    res = score_frame(frame, rng=0, workers=1)
    assert len(res.objects) == 2
    by_id = {}
    for o in res.objects:
        assert o.grasp is not None
        u, v = o.grasp.pixel_uv
        by_id[int(ids[v, u])] = o
    cap, box = by_id[2], by_id[3]
    assert cap.grasp.fallback and cap.grasp.score < 0.5
    assert "gives no depth" in cap.reason
    assert cap.diagnostics["unseen_fraction"] > 0.5
    assert not box.grasp.fallback and box.grasp.score > 0.5
    assert box.diagnostics["unseen_fraction"] < 0.25
    # The same segments given as masks: a given mask holds its own holes (the visibility
    # model judges them), so the rule is the offline segmenter's, and the cap's flat face
    # alone would be a confident grasp.
    given = score_frame(Frame(rgb=frame.rgb, depth_m=depth, intrinsics=K, masks=res.masks),
                        rng=0, workers=1)
    cap_given = given.objects[cap.index]
    assert not cap_given.grasp.fallback
    assert "unseen_fraction" not in cap_given.diagnostics


def test_the_plane_detector_hands_on_no_segment_it_cannot_see():
    # Its masks are scored as given (without the rule above), so the detector itself skips
    # the cap, and says so; the box stays.
    from geosuction.perception import detect_frame

    depth, ids = _scene()
    frame = Frame(rgb=np.full((*depth.shape, 3), 100, np.uint8), depth_m=depth, intrinsics=K)
    found = detect_frame(frame, detector="plane", rng=0)
    assert found.frame.masks.shape[0] == 1
    assert _overlap(found.frame.masks[0], ids, 3) > 0.8
    skipped = [n for n in found.notes if "skipped 1 segment(s)" in n]
    assert len(skipped) == 1 and "transparent?" in skipped[0]
    res = score_frame(found.frame, rng=0, workers=1)
    assert [o.grasp.fallback for o in res.objects] == [False]


def test_before_a_back_wall_the_unseen_floor_is_no_hidden_body():
    # A shelf seen from the front (tests/test_scene.py's bin): the floor the box stands on
    # is polished metal and gives no depth. That missing depth lies along one side of the
    # box, like a stereo shadow: its share stays far below the rule's 0.5, and the box keeps
    # its confident grasp.
    from .test_scene import _shelf

    depth, _ = _shelf()
    points, valid = depth_to_points(depth, K)
    masks, plane = segment_objects(points, valid, rng=0)
    assert masks.shape[0] == 1 and abs(plane.offset_m - 0.75) < 1e-3  # the back wall
    share = unseen_fractions(masks, valid)[0]
    assert 0.0 < share < 0.36
    res = score_frame(Frame(rgb=np.zeros(depth.shape + (3,), np.uint8), depth_m=depth,
                            intrinsics=K), rng=0, workers=1)
    assert len(res.objects) == 1 and res.objects[0].grasp is not None
    assert not res.objects[0].grasp.fallback
    assert res.objects[0].diagnostics["unseen_fraction"] == pytest.approx(share)


@pytest.mark.realdata
@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
def test_real_transparent_frame_no_confident_grasp_inside_a_bottle():
    # ClearGrasp's transparent frame without masks: the three standing bottles are found by
    # a cap or a patch of body whose depth lies 14-51 mm behind their surface; none of them
    # is a confident grasp, and the two opaque cases beside them still are.
    f = read_real_frame("cleargrasp_d435_080_transparent")
    res = score_frame(f.with_masks(None), method="sobel", rng=0)
    inside, outside = [], []
    for o in res.objects:
        if o.grasp is None:
            continue
        u, v = o.grasp.pixel_uv
        (inside if f.masks[:, v, u].any() else outside).append(o)
    assert len(inside) >= 3
    assert all(o.grasp.fallback for o in inside)
    assert all(o.diagnostics["unseen_fraction"] > 0.5 for o in inside)
    assert outside and not any(o.grasp.fallback for o in outside)
    assert all(o.diagnostics["unseen_fraction"] < 0.5 for o in outside)


def test_a_segments_rim_loses_its_veil_of_flying_pixels_and_nothing_else():
    # A box top 5 cm above a table, seen from above, and at its right edge the strip of
    # mixed depth a sensor returns there (6 px running from the box back to the table, 8 mm
    # a pixel: no step cut separates it). The strip is cut from the segment; the box top,
    # a surface seen obliquely (a tilted slab, every pixel 50 degrees from the line of
    # sight) and a mask that is all veil are kept.
    depth = np.full((K.height, K.width), 0.8, np.float32)
    box = np.zeros(depth.shape, bool)
    box[60:120, 80:140] = True
    depth[box] = 0.75
    veil = np.zeros_like(box)
    veil[60:120, 140:146] = True
    depth[veil] = np.broadcast_to(np.linspace(0.755, 0.795, 6, dtype=np.float32), (60, 6)).ravel()
    depth += np.random.default_rng(0).normal(0.0, 0.0003, depth.shape).astype(np.float32)
    points, valid = depth_to_points(depth, K)
    table = SupportPlane(np.array([0.0, 0.0, -1.0]), 0.8, 1.0, 0.0, 100)
    out = trim_edge_veils(np.stack([box | veil, box, veil]), points, valid, table)
    assert (out[0] & veil).sum() <= 0.05 * veil.sum()
    assert (out[0] & box).sum() >= 0.98 * box.sum() and not (out[0] & ~(box | veil)).any()
    assert (out[1] & box).sum() >= 0.98 * box.sum()
    assert (out[2] == veil).all()  # all veil: less than half would stay, left whole
    # A slab tilted 50 degrees about the x axis, filling the view: nothing but its rim goes.
    v = np.arange(K.height, dtype=np.float32)[:, None]
    slope = np.tan(np.radians(50.0))
    tilted = (0.6 / (1.0 - slope * (v - K.cy) / K.fy)).astype(np.float32)
    tilted = np.broadcast_to(tilted, depth.shape).copy()
    p2, ok2 = depth_to_points(tilted, K)
    slab = np.zeros(depth.shape, bool)
    slab[40:140, 40:200] = True
    kept = trim_edge_veils(slab[None], p2, ok2, table)[0]
    assert kept.sum() >= 0.97 * slab.sum()
    assert trim_edge_veils(np.zeros((0, *depth.shape), bool), points, valid, None).shape[0] == 0
    empty = np.zeros((1, *depth.shape), bool)
    assert not trim_edge_veils(empty, points, valid, None).any()
    row = np.ones((1, 1, 5), bool)  # one row of pixels: no gradient, kept as it is
    assert trim_edge_veils(row, points[:1, :5], valid[:1, :5], None).all()


@pytest.mark.realdata
@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
def test_real_table_frames_without_masks_every_confident_grasp_on_an_object_passes():
    # The m2t2 table frames without their masks: a toy plane's tail fin stands before the
    # table, and the pixels between its edge and the table beyond (8-80 mm behind it) ran
    # on from its segment; the cup's footprint at the fin's edge counted on them and the
    # seal check failed it ("overhang", at 0.74 and 0.81). Trimmed, every confident grasp
    # that lies on a ground-truth object passes.
    from geosuction.evaluate.offline import evaluate_offline

    frames = [(s, read_real_frame(s)) for s in ("m2t2_real_00", "m2t2_real_01")
              if s in {p.stem for p in realdata_files()}]
    if not frames:
        pytest.skip("no m2t2_real_* frames among the real frames")
    rows, _ = evaluate_offline(frames, method="sobel", rng=0)
    confident = [o for r in rows for o in r.objects if o.grasp_inside and o.fallback is False]
    assert len(confident) >= 15
    assert [(o.frame, o.object, o.reason) for o in confident if not o.passed] == []
