"""score_frame on analytic scenes: known answers and invariants, for every method."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geosuction import METHODS, Intrinsics, ScoringParams, score_frame
from tools.analytic import Box, Cylinder, Plane, Sphere, make_frame, rotation_matrix

K = Intrinsics(400.0, 400.0, 99.5, 79.5, 200, 160)
ALL = sorted(METHODS)
DOWN = np.array([0.0, 0.0, 1.0])


def slab_scene(tilt_deg=0.0, noise=0.0, rng=0):
    R = rotation_matrix((1, 0, 0), np.radians(tilt_deg))
    return make_frame([Plane((0, 0, -1.0), 0.6), Box((0.0, 0.0, 0.55), (0.12, 0.09, 0.02), R)],
                      K, noise_m=noise, rng=rng)


@pytest.mark.parametrize("method", ALL)
def test_flat_top_scores_one_and_is_picked_at_the_centre(method):
    res = score_frame(slab_scene(), method=method, approach=DOWN, rng=0)
    g = res.grasps[0]
    assert g is not None and not g.fallback
    assert g.flatness == pytest.approx(1.0, abs=1e-3) and g.score == pytest.approx(1.0, abs=1e-3)
    assert g.tilt_deg < 0.1
    np.testing.assert_allclose(g.point_m[:2], [0, 0], atol=0.003)  # the top's centre
    assert g.point_m[2] == pytest.approx(0.54, abs=1e-4)


@pytest.mark.parametrize("method", ALL)
@pytest.mark.parametrize("tilt, expected_g", [(5.0, 1.0), (18.0, 0.6), (25.0, 0.25), (35.0, 0.0)])
def test_tilted_top_follows_the_tilt_band(method, tilt, expected_g):
    # The paper's policy: every grasp approaches along the support normal.
    params = ScoringParams(approach="support")
    res = score_frame(slab_scene(tilt), params, method=method, approach=DOWN, rng=0)
    g = res.grasps[0]
    assert g.fallback == (expected_g < params.s_min)
    if expected_g == 0:  # nothing on the top is feasible: the global maximum is low
        assert g.score < 0.3
        return
    assert g.tilt_deg == pytest.approx(tilt, abs=0.2)
    # The top's typical score is g(tilt); the selected (possibly global-maximum)
    # point may sit where planes fitted across the slab's edge score a little more.
    assert np.nanmedian(res.score_map) == pytest.approx(expected_g, abs=0.03)
    # RANSAC's global maximum may be a plane fitted across the slab's edge, whose
    # normal leans back toward the approach: up to 0.1 above the top's g.
    assert g.score == pytest.approx(expected_g, abs=0.03 if method != "ransac" else 0.1)


@pytest.mark.parametrize("method", ALL)
def test_curvature_lowers_flatness(method):
    flat = []
    for radius in (0.2, 0.05, 0.02):
        scene = [Plane((0, 0, -1.0), 0.6), Sphere((0.0, 0.0, 0.55 - radius + 0.05 + radius), radius)]
        scene = [Plane((0, 0, -1.0), 0.6), Sphere((0.0, 0.0, 0.6 - radius), radius)]
        res = score_frame(make_frame(scene, K), method=method, approach=DOWN, rng=0)
        o = res.objects[0]
        flat.append(max(c.flatness for c in o.candidates))
    assert flat[0] > flat[1] > flat[2] or (method == "ransac" and flat[0] >= flat[1] >= flat[2])
    assert flat[2] < flat[0] - 0.1


@pytest.mark.parametrize("method", ALL)
def test_cylinder_ridge_beats_its_flanks(method):
    R = rotation_matrix((0, 1, 0), np.pi / 2)
    scene = [Plane((0, 0, -1.0), 0.6), Cylinder((0.0, 0.0, 0.57), 0.03, 0.15, R)]
    res = score_frame(make_frame(scene, K), method=method, approach=DOWN, rng=0)
    g = res.grasps[0]
    assert abs(g.point_m[1]) < 0.006  # on the ridge (y ~ 0), not a flank


@pytest.mark.parametrize("method", ALL)
def test_step_edge_and_box_corner_score_low(method):
    # Two boxes of different heights side by side, one mask over both.
    scene = [Plane((0, 0, -1.0), 0.6), Box((-0.03, 0, 0.57), (0.06, 0.06, 0.06)),
             Box((0.03, 0, 0.555), (0.06, 0.06, 0.09))]
    frame = make_frame(scene, K, object_ids=[1])
    mask = (frame.masks[0] | make_frame(scene, K, object_ids=[2]).masks[0])[None]
    frame = frame.with_masks(mask)
    res = score_frame(frame, method=method, approach=DOWN, rng=0)
    smap = res.score_map
    u_step = int(round(K.cx))  # the step at x = 0
    row = int(round(K.cy))
    g = res.grasps[0]
    # The cup disk (radius 7.5 mm) never straddles the 3 cm step: at most the
    # 10 % of the disk that min_support_fraction=0.9 allows may touch it.
    assert abs(g.point_m[0]) > 0.006
    for c in res.objects[0].candidates:
        assert abs(c.point_m[0]) > 0.006
    if method == "sobel":  # Sobel normals see the step itself
        assert np.nanmax(smap[row - 2 : row + 3, u_step - 1 : u_step + 1]) < 0.9


@pytest.mark.parametrize("method", ALL)
def test_scores_in_unit_interval_and_grasps_on_valid_mask_pixels(method):
    frame = slab_scene(tilt_deg=10, noise=0.001)
    depth = frame.depth_m.copy()
    rng = np.random.default_rng(0)
    holes = rng.random(depth.shape) < 0.2
    depth[holes] = 0.0
    frame = frame.replace(depth_m=depth)
    res = score_frame(frame, method=method, approach=DOWN, rng=0)
    smap = res.score_map
    finite = np.isfinite(smap)
    assert finite.any() and smap[finite].min() >= 0 and smap[finite].max() <= 1
    assert not (finite & ~frame.masks[0]).any()
    for c in res.objects[0].candidates:
        u, v = c.pixel_uv
        assert frame.masks[0][v, u] and frame.valid[v, u]
        assert 0 <= c.score <= 1


@pytest.mark.parametrize("method", ALL)
def test_masks_never_leak_into_each_other(method):
    scene = [Plane((0, 0, -1.0), 0.6), Box((-0.04, 0, 0.57), (0.07, 0.07, 0.06)),
             Sphere((0.04, 0.0, 0.57), 0.03)]
    frame = make_frame(scene, K)
    both = score_frame(frame, method=method, approach=DOWN, rng=0)
    alone = score_frame(frame.with_masks(frame.masks[:1]), method=method, approach=DOWN, rng=0)
    a, b = both.grasps[0], alone.grasps[0]
    assert a.pixel_uv == b.pixel_uv and a.score == pytest.approx(b.score)
    np.testing.assert_allclose(both.score_map[frame.masks[0]], alone.score_map[frame.masks[0]])


@settings(max_examples=6, deadline=None)
@given(st.floats(-0.02, 0.02), st.floats(-0.02, 0.02), st.floats(-12, 12))
def test_rigid_motion_moves_the_grasp_with_the_scene(dx, dy, yaw):
    R = rotation_matrix((0, 0, 1), np.radians(yaw))
    base = [Plane((0, 0, -1.0), 0.6)]
    scene0 = base + [Box((0.0, 0.0, 0.57), (0.08, 0.05, 0.06))]
    scene1 = base + [Box((dx, dy, 0.57), (0.08, 0.05, 0.06), R)]
    for method in ALL:
        g0 = score_frame(make_frame(scene0, K), method=method, approach=DOWN, rng=0).grasps[0]
        g1 = score_frame(make_frame(scene1, K), method=method, approach=DOWN, rng=0).grasps[0]
        expected = R @ g0.point_m - R @ np.array([0, 0, 0.57]) + np.array([dx, dy, 0.57])
        np.testing.assert_allclose(g1.point_m, expected, atol=0.004)


def test_default_approach_is_the_support_plane_normal():
    n = rotation_matrix((1, 0, 0), np.radians(30)) @ np.array([0, 0, -1.0])
    R = rotation_matrix((1, 0, 0), np.radians(30))
    frame = make_frame([Plane(tuple(n), 0.6), Box(tuple(R @ [0, 0, 0.03] + [0, 0, 0.55]),
                                                   (0.1, 0.08, 0.02), R)], K)
    res = score_frame(frame, rng=0)
    assert res.approach_source == "support_plane"
    np.testing.assert_allclose(res.approach, -n, atol=1e-3)
    assert res.grasps[0].tilt_deg < 1.0  # the top is parallel to the belt


def test_no_support_plane_falls_back_to_optical_axis():
    frame = make_frame([Sphere((0, 0, 0.5), 0.05)], K, object_ids=[0])
    res = score_frame(frame, rng=0)
    assert res.approach_source == "optical_axis"
    np.testing.assert_array_equal(res.approach, DOWN)
    assert any("optical axis" in n for n in res.notes)


def test_small_or_empty_masks_are_reported_not_dropped():
    frame = slab_scene()
    tiny = np.zeros_like(frame.masks[0])
    tiny[0, 0] = True
    frame = frame.with_masks(np.stack([frame.masks[0], tiny]))
    res = score_frame(frame, approach=DOWN)
    assert res.objects[1].grasp is None and "valid depth pixels" in res.objects[1].reason
    assert res.n_grasps == 1


def test_frame_without_masks_is_segmented_offline():
    frame = slab_scene()
    res = score_frame(frame.replace(masks=None), rng=0)
    assert res.mask_source == "offline" and len(res.objects) == 1 and res.n_grasps == 1


def test_cam2base_gives_the_pose_in_the_base_frame():
    T = np.eye(4)
    T[:3, :3] = rotation_matrix((1, 0, 0), np.pi)
    T[:3, 3] = [0.4, 0.1, 1.2]
    frame = slab_scene().replace(cam2base=T)
    g = score_frame(frame, approach=DOWN).grasps[0]
    # By hand: a half turn about x maps (x, y, z) to (x, -y, -z), then the offset.
    x, y, z = g.point_m
    np.testing.assert_allclose(g.grasp2base[:3, 3], [0.4 + x, 0.1 - y, 1.2 - z], atol=1e-9)
    np.testing.assert_allclose(g.grasp2base[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)  # cup goes down
    np.testing.assert_allclose(g.grasp2cam[:3, 2], DOWN)


def test_result_is_json_serialisable_and_carries_timings():
    res = score_frame(slab_scene(), method="ransac", approach=DOWN, rng=0)
    d = json.loads(json.dumps(res.to_dict()))
    obj = d["objects"][0]
    assert set(obj["timings_ms"]) >= {"backproject", "surface", "tilt", "footprint", "select"}
    assert obj["grasp"]["method"] == "ransac" and len(obj["candidates"]) >= 1
    assert d["params"]["cup_diameter_m"] == 0.015


def test_ransac_is_reproducible_with_a_seed():
    frame = slab_scene(tilt_deg=8, noise=0.001)
    a = score_frame(frame, method="ransac", approach=DOWN, rng=5).grasps[0]
    b = score_frame(frame, method="ransac", approach=DOWN, rng=5).grasps[0]
    assert a.pixel_uv == b.pixel_uv and a.score == b.score


def test_bad_arguments():
    frame = slab_scene()
    with pytest.raises(ValueError, match="method must be one of"):
        score_frame(frame, method="pca")
    with pytest.raises(ValueError, match="approach must be a finite non-zero 3-vector"):
        score_frame(frame, approach=[0, 0, 0])
    with pytest.raises(TypeError, match="params must be a ScoringParams"):
        score_frame(frame, {"s_min": 0.3})
    with pytest.raises(TypeError, match="frame must be a geosuction.Frame"):
        score_frame(None)
    with pytest.raises(TypeError, match="frame must be a geosuction.Frame"):
        score_frame("frame.npz")


def test_arc_normalisation_changes_the_flatness_of_a_noisy_top():
    # object_max rescales by the object's own worst spread: the same pixel gets a
    # different flatness than under the absolute rule (a check that can fail).
    frame = slab_scene(noise=0.001)
    absolute = score_frame(frame, ScoringParams(approach="support"), method="sobel",
                           approach=DOWN, rng=0)
    relative = score_frame(frame, ScoringParams(approach="support", flatness_norm="object_max"),
                           method="sobel", approach=DOWN, rng=0)
    assert relative.params["flatness_norm"] == "object_max"
    assert not np.allclose(np.nan_to_num(absolute.score_map), np.nan_to_num(relative.score_map))
