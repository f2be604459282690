"""The visibility model (geosuction.stages.visibility): depth that cannot be the object is not the object.

Each rule has a scene where it decides the outcome: with ``visibility="none"``
(every valid depth pixel of a mask is the object) the same scene gives the
confident, wrong answer.
"""

from __future__ import annotations

import numpy as np
import pytest
from tools.analytic import Box, Plane, make_frame

import geosuction as gs
from geosuction import stages
from geosuction.frame import Intrinsics

K = Intrinsics(fx=300.0, fy=300.0, cx=119.5, cy=89.5, width=240, height=180)
NONE = gs.ScoringParams(visibility="none")


@pytest.fixture(scope="module")
def box_scene():
    """A 0.12 x 0.10 m box top 0.05 m above a table at 0.6 m, one mask, 0.3 mm noise."""
    return make_frame([Plane((0, 0, -1.0), 0.6), Box((0.0, 0.0, 0.575), (0.12, 0.10, 0.05))],
                      K, noise_m=0.0003, rng=1)


def _see_through(frame, fraction, rng=0):
    """The box's mask, but its left ``fraction`` shows the table 0.05 m behind it (a clear bottle)."""
    depth = frame.depth_m.copy()
    mask = frame.masks[0]
    cols = np.nonzero(mask.any(axis=0))[0]
    cut = cols[0] + round(fraction * cols.size)
    through = mask.copy()
    through[:, cut:] = False
    # The table behind: the plane at 0.6 m (noise like the rest of the table).
    depth[through] = 0.6 + np.random.default_rng(rng).normal(
        0, 0.0003, int(through.sum())).astype(np.float32)
    return frame.replace(depth_m=depth)


def test_a_bottle_whose_depth_shows_the_table_gets_no_confident_grasp(box_scene):
    # Like the real D435 capture of a clear bottle: most of its mask reads the table.
    frame = _see_through(box_scene, 0.7)
    blind = gs.score_frame(frame, NONE, method="sobel", rng=0).objects[0]
    assert blind.grasp is not None and not blind.grasp.fallback  # the failure this rule fixes
    assert blind.grasp.point_m[2] > 0.59  # on the table, 50 mm behind the object's face
    obj = gs.score_frame(frame, method="sobel", rng=0).objects[0]
    assert obj.grasp is None or obj.grasp.fallback
    assert obj.grasp is None or obj.grasp.score < gs.ScoringParams().s_min
    assert "depth shows the surface behind this object" in obj.reason
    assert obj.diagnostics["see_through_fraction"] == pytest.approx(0.7, abs=0.05)


@pytest.mark.parametrize("method", ["sobel", "knn", "ransac"])
def test_an_opaque_box_keeps_its_confident_grasp(box_scene, method):
    obj = gs.score_frame(box_scene, method=method, rng=0).objects[0]
    assert obj.grasp is not None and not obj.grasp.fallback and obj.grasp.score > 0.8
    assert obj.grasp.point_m[2] == pytest.approx(0.55, abs=0.002)
    assert obj.diagnostics["see_through_fraction"] < 0.05


def test_pixels_showing_the_table_are_not_the_object(box_scene):
    # A few see-through pixels: the object stays confident, and its point is on its face.
    frame = _see_through(box_scene, 0.2)
    obj = gs.score_frame(frame, method="sobel", rng=0).objects[0]
    assert obj.grasp is not None and not obj.grasp.fallback
    assert obj.grasp.point_m[2] == pytest.approx(0.55, abs=0.003)


def _with_hole(frame, centre_uv, radius_px):  # a round hole of no depth
    depth = frame.depth_m.copy()
    v, u = np.mgrid[: depth.shape[0], : depth.shape[1]]
    depth[(u - centre_uv[0]) ** 2 + (v - centre_uv[1]) ** 2 <= radius_px ** 2] = 0.0
    return frame.replace(depth_m=depth)


def _state_after(frame, params, upto, method="sobel"):
    st = stages.start(frame, np.ascontiguousarray(frame.masks[0]), np.array([0.0, 0.0, 1.0]),
                      params, method, np.random.default_rng(0))
    for name, stage in stages.STAGES:
        assert stage(st) is None, name
        if name == upto:
            return st
    return st


def test_a_cup_over_a_30_percent_hole_scores_lower_than_on_measured_depth(box_scene):
    params = gs.ScoringParams(selection="best")
    # KNN: its window statistics need no neighbour at a fixed offset (Sobel's tangents
    # do, and would lose the pixel beside the hole for that reason alone).
    full = _state_after(box_scene, params, "footprint", "knn")
    r0, _, c0, _ = full.crop
    cup_px = full.ctx.cup_radius_px
    # The cup centred on the box top at (u, v) = (120, 90); a hole over the 30 % of its
    # disk farthest to the right (the centre pixel keeps its depth).
    v, u = np.mgrid[: box_scene.shape[0], : box_scene.shape[1]]
    disk = (u - 120) ** 2 + (v - 90) ** 2 <= cup_px ** 2
    du = np.where(disk, u - 120, -np.inf).ravel()
    hole = np.zeros(disk.size, bool)
    hole[np.argsort(-du)[: round(0.3 * disk.sum())]] = True
    depth = box_scene.depth_m.copy()
    depth[hole.reshape(disk.shape)] = 0.0
    holed_frame = box_scene.replace(depth_m=depth)
    at = (90 - r0, 120 - c0)
    assert full.eligible[at] and full.smooth[at] > 0.8
    holed = _state_after(holed_frame, params, "footprint", "knn")
    assert holed.eligible[at]  # 70 % measured: still a candidate, but not a confident one
    assert holed.smooth[at] < params.s_min
    # Without the visibility model the hole leaves the average of the measured rest unchanged.
    blind = _state_after(holed_frame, params.replace(visibility="none"), "footprint", "knn")
    assert blind.eligible[at] and blind.smooth[at] > 0.8


def test_grid_sparse_depth_measures_the_surface():
    # A quarter of the pixels valid, on a grid (depth projected from another camera); at
    # 0.3 m a pixel is 1 mm, so every gap is within the lip's 1.5 mm of a sample.
    near = make_frame([Plane((0, 0, -1.0), 0.35), Box((0.0, 0.0, 0.325), (0.07, 0.06, 0.05))],
                      K, noise_m=0.0003, rng=2)
    depth = near.depth_m.copy()
    keep = np.zeros(depth.shape, bool)
    keep[::2, ::2] = True
    depth[~keep] = 0.0
    frame = near.replace(depth_m=depth)
    st = _state_after(frame, gs.ScoringParams(), "visibility")
    inner = frame.masks[0][st.crop[0]:st.crop[1], st.crop[2]:st.crop[3]]
    assert st.measured[inner].mean() > 0.97  # holes between samples are bridged
    obj = gs.score_frame(frame, method="ransac", rng=0).objects[0]
    assert obj.grasp is not None and not obj.grasp.fallback
    assert obj.grasp.point_m[2] == pytest.approx(0.30, abs=0.003)
    # At 0.6 m the same grid leaves 1.8 mm between a pixel and its sample: not bridged.
    assert gs.ScoringParams().gap_bridge_m < 0.6 / K.fx


def test_a_hole_wider_than_the_lip_bridges_is_unmeasured(box_scene):
    frame = _with_hole(box_scene, (120, 90), 4)  # 8 px = 16 mm across at 0.55 m
    st = _state_after(frame, gs.ScoringParams(), "visibility")
    r0, _, c0, _ = st.crop
    assert not st.measured[90 - r0, 120 - c0]
    assert st.measured[90 - r0, 120 + 10 - c0]


def test_flying_pixels_at_a_depth_edge_are_not_the_object(box_scene):
    # Mixed depths half-way between the box top and the table along the box's edge,
    # inside a mask grown by two pixels (as a box-prompted mask often is).
    import cv2

    mask = box_scene.masks[0]
    grown = cv2.dilate(mask.view(np.uint8), np.ones((5, 5), np.uint8)).view(bool)
    rim = grown & ~cv2.erode(mask.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
    depth = box_scene.depth_m.copy()
    depth[rim & ~mask] = 0.575
    frame = box_scene.replace(depth_m=depth, masks=grown[None])
    st = _state_after(frame, gs.ScoringParams(), "visibility")
    r0, r1, c0, c1 = st.crop
    flying = (rim & ~mask)[r0:r1, c0:c1]
    assert not st.valid[flying].any()
    assert st.diagnostics["flying_pixels"] > 0


def test_the_paper_preset_has_no_visibility_model(box_scene):
    frame = _see_through(box_scene, 0.7)
    a = gs.score_frame(frame, gs.ScoringParams.paper(), method="sobel", rng=0).objects[0]
    assert "depth shows the surface behind" not in (a.reason or "")


def test_the_default_call_is_reproducible():
    # rng=None seeds from the frame: the same input gives the same picks and scores.
    frame = make_frame([Plane((0, 0, -1.0), 0.6), Box((0.0, 0.0, 0.575), (0.12, 0.10, 0.05))],
                       K, noise_m=0.001, rng=3)
    a, b = gs.score_frame(frame, method="ransac"), gs.score_frame(frame, method="ransac")
    assert [g.pixel_uv for g in a.grasps] == [g.pixel_uv for g in b.grasps]
    assert [g.score for g in a.grasps] == [g.score for g in b.grasps]
    other = frame.replace(depth_m=frame.depth_m + np.float32(1e-4))
    assert gs.pipeline.frame_seed(other) != gs.pipeline.frame_seed(frame)


def test_discontinuities_match_a_brute_force_scan():
    rng = np.random.default_rng(0)
    for _ in range(5):
        z = rng.random((7, 9)).astype(np.float32)
        valid = rng.random((7, 9)) > 0.2
        edge = stages._discontinuities(z, valid, np.float32(0.3), np.float32(0.1))
        ref = np.zeros_like(valid)
        for r in range(7):
            for c in range(9):
                for dr in (-1, 0, 1):
                    for dc in (-1, 0, 1):
                        rr, cc = r + dr, c + dc
                        if (dr or dc) and 0 <= rr < 7 and 0 <= cc < 9 and valid[r, c] \
                                and valid[rr, cc]:
                            step = np.float32(0.3 * (np.sqrt(2.0) if dr and dc else 1.0))
                            if abs(z[r, c] - z[rr, cc]) > min(z[r, c], z[rr, cc]) * step + 0.1:
                                ref[r, c] = True
        assert (edge == ref).all()
