"""The per-object stages (geosuction.stages): their order, their state, and the lip-disk seal check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tools.analytic import Box, Plane, make_frame

import geosuction as gs
from geosuction import stages
from geosuction.frame import Intrinsics

K = Intrinsics(fx=300.0, fy=300.0, cx=119.5, cy=89.5, width=240, height=180)


@pytest.fixture(scope="module")
def step_scene():
    """Two box tops 4 mm apart in height side by side on a table at 0.6 m, one mask over both."""
    frame = make_frame([Plane((0, 0, -1.0), 0.6), Box((-0.03, 0.0, 0.575), (0.06, 0.10, 0.05)),
                        Box((0.03, 0.0, 0.577), (0.06, 0.10, 0.046))], K, noise_m=0.0002, rng=4)
    return frame.with_masks(frame.masks.any(axis=0)[None])


def _run(frame, params, method="sobel"):
    st = stages.start(frame, np.ascontiguousarray(frame.masks[0]), np.array([0.0, 0.0, 1.0]),
                      params, method, np.random.default_rng(0))
    assert stages.run(st) is None
    return st


def test_the_stages_run_in_their_documented_order():
    names = [name for name, _ in stages.STAGES]
    assert names == ["backproject", "visibility", "surface", "support", "flatness", "cup_plane",
                     "tilt", "footprint", "select"]


def test_every_stage_is_timed(step_scene):
    obj = gs.score_frame(step_scene, method="sobel", rng=0).objects[0]
    assert {name for name, _ in stages.STAGES} <= set(obj.timings_ms)


def test_the_seal_check_fails_a_disk_across_a_step_and_passes_a_flat_one(step_scene):
    st = _run(step_scene, gs.ScoringParams())
    r0, _, c0, _ = st.crop
    down = np.array([0.0, 0.0, 1.0])
    # The step is at x = 0: u = cx. A disk centred on it holds both heights.
    on_step = stages.seal_check(st, 90 - r0, 120 - c0, down)
    assert not on_step.passed and on_step.residual_m > 0.0015
    flat = stages.seal_check(st, 90 - r0, 120 - 30 - c0, down)  # 30 px = 55 mm left of the step
    assert flat.passed and flat.residual_m < 0.0008 and flat.tilt_rad < math.radians(2)
    # A 40-degree approach onto the flat top is beyond the bellows' 30 degrees.
    tilted = np.array([math.sin(math.radians(40)), 0.0, math.cos(math.radians(40))])
    assert not stages.seal_check(st, 90 - r0, 90 - c0, tilted).passed


def test_a_confident_pick_never_straddles_a_step(step_scene):
    # The centroid rule picks the middle of the union, on the 4 mm step; the check moves it.
    # (Along the support approach: a cup free to tilt 27 degrees lays its lip across the
    # step's two faces, which the lip's compliance then does bridge.)
    params = gs.ScoringParams(selection="centroid", s_min=0.3, approach="support")
    blind = gs.score_frame(step_scene, params.replace(verify="none"), method="sobel",
                           rng=0).objects[0].grasp
    assert blind is not None and not blind.fallback and abs(blind.point_m[0]) < 0.002
    obj = gs.score_frame(step_scene, params, method="sobel", rng=0).objects[0]
    g = obj.grasp
    assert g is not None and not g.fallback
    assert obj.diagnostics["seal_check_rejected"] >= 1
    assert abs(g.point_m[0]) > 0.005  # the disk now holds at most a sliver of the step
    assert "failed the lip-disk seal check" in obj.reason


def test_the_paper_preset_does_not_check_the_seal(step_scene):
    st = _run(step_scene, gs.ScoringParams.paper())
    assert "seal_check_rejected" not in st.diagnostics
    assert st.params.verify == "none"


def test_a_grasp_normal_is_unit_on_near_denormal_depth():
    # Issue 22 defect 13: the fuzzer's seed 7, frame 105 (denormal and tiny depths, the
    # paper preset, RANSAC) reported normals of length 0.001-0.04.
    from tools import fuzz

    report = fuzz.run(1, ["ransac"], seed=7, start=105)
    assert report.frames == 1 and report.failures == [], report.failures
    n = stages._unit_normal(np.array([3e-20, 0.0, -4e-20], np.float32), np.array([0, 0, 1.0]))
    assert np.linalg.norm(n) == pytest.approx(1.0) and n[2] < 0
    assert (stages._unit_normal(np.zeros(3), np.array([0, 0, 1.0])) == [0, 0, -1.0]).all()


def test_the_seal_floor_is_measured_only_when_it_could_change_a_verdict(step_scene):
    # Below the bound (or past the tilt bound) the floor, which only lowers the
    # residual, is skipped; every verdict must equal the one with the floor taken.
    params = gs.ScoringParams()
    bound = params.seal_residual_per_diameter * params.cup_diameter_m
    st = _run(step_scene, params)
    down = np.array([0.0, 0.0, 1.0])
    rows, cols = np.nonzero(st.eligible)
    pick = np.random.default_rng(1).choice(rows.size, 40, replace=False)
    floor = stages._seal_floor(st)
    verdicts = 0
    for r, c in zip(rows[pick], cols[pick]):
        lazy = stages.seal_check(st, int(r), int(c), down)
        raw, normal, _ = stages._disk_residual(st, st.samples & st.crop_mask, int(r), int(c), down)
        tilt = math.acos(min(abs(float(normal @ down)), 1.0)) if math.isfinite(raw) else math.pi
        eager = (math.sqrt(max(raw * raw - floor * floor, 0.0)) <= bound
                 and tilt <= params.seal_tilt_rad)
        assert lazy.passed == eager
        verdicts += lazy.passed
    assert 0 < verdicts < 40  # both verdicts occur: the disks sample the step and the flat tops


def test_a_flat_box_whose_checks_pass_draws_no_seal_floor():
    frame = make_frame([Plane((0, 0, -1.0), 0.6), Box((0.0, 0.0, 0.575), (0.08, 0.10, 0.05))], K,
                       noise_m=0.0002, rng=5)
    st = _run(frame, gs.ScoringParams())
    assert st.grasps and not st.grasps[0].fallback
    assert "seal_floor_m" not in st.diagnostics
    st_step = _run(frame, gs.ScoringParams(seal_residual_per_diameter=1e-6))  # every check fails
    assert "seal_floor_m" in st_step.diagnostics


def test_the_lip_window_holds_every_pixel_under_the_lip(step_scene, monkeypatch):
    # The window is bounded by the lip's geometry (stages._lip_reach); a window three times
    # wider must find the same points, residual and normal, at any tilt of the lip.
    st = _run(step_scene, gs.ScoringParams(cup_diameter_m=0.04))  # a lip 11 px in radius
    rows, cols = np.nonzero(st.samples & st.crop_mask)
    pick = np.random.default_rng(2).choice(rows.size, 30, replace=False)
    valid = st.samples & st.crop_mask
    approaches = [np.array([0.0, 0.0, 1.0])] + [
        np.array([math.sin(a) * math.cos(b), math.sin(a) * math.sin(b), math.cos(a)])
        for a, b in ((math.radians(60), 0.3), (math.radians(75), 2.0), (math.radians(45), 4.0))]
    tight = [stages._disk_residual(st, valid, int(r), int(c), a)
             for r, c in zip(rows[pick], cols[pick]) for a in approaches]
    reach = stages._lip_reach
    monkeypatch.setattr(stages, "_lip_reach", lambda s, p: tuple(3 * x for x in reach(s, p)))
    wide = [stages._disk_residual(st, valid, int(r), int(c), a)
            for r, c in zip(rows[pick], cols[pick]) for a in approaches]
    assert [t[2] for t in tight] == [w[2] for w in wide] and max(t[2] for t in tight) > 0
    for (res_t, n_t, _), (res_w, n_w, _) in zip(tight, wide):
        assert res_t == res_w or (math.isinf(res_t) and math.isinf(res_w))
        assert np.array_equal(n_t, n_w, equal_nan=True)


def test_the_plane_floor_on_a_grid_of_disks_is_the_full_median_to_sampling_precision(
        step_scene, monkeypatch):
    from geosuction.scene import estimate_approach

    approach, _, plane = estimate_approach(step_scene, exclude=step_scene.masks[0], rng=0)
    st = stages.start(step_scene, np.ascontiguousarray(step_scene.masks[0]), approach,
                      gs.ScoringParams(), "sobel", np.random.default_rng(0), plane=plane)
    assert plane is not None and stages.run(st) is None
    disk = stages.disk_kernel(st.ctx.cup_radius_px)
    n = int(np.count_nonzero(st.background))
    full = stages._plane_floor(st, disk, np.zeros(st.eligible.shape, np.float32))
    monkeypatch.setattr(stages, "PLANE_FLOOR_DISKS", n // 9)  # a grid of every third pixel
    grid = stages._plane_floor(st, disk, np.zeros(st.eligible.shape, np.float32))
    assert n > 2000 and full > 0.0
    assert grid != full and abs(grid - full) <= 0.05 * full


def test_the_seal_quantile_is_numpys_percentile_bit_for_bit():
    rng = np.random.default_rng(3)
    for n in [1, 2, 3, 12, 13, 20, 21, 45, 101, 1000]:
        for q in (0.0, 2.0, 20.0, 50.0, 95.0, 99.9, 100.0):
            x = np.abs(rng.normal(size=n)) * 10.0 ** rng.uniform(-6, 0)
            x[: n // 3] = x[0]  # ties
            assert stages._percentile(x.copy(), q) == float(np.percentile(x, q))
    assert math.isnan(stages._percentile(np.array([1.0, np.nan, 2.0] * 8), 95))


def test_the_bridge_reach_is_the_distance_transforms(monkeypatch):
    # _near dilates by a disk where the transform's float32 root cannot straddle the gap.
    import cv2

    rng = np.random.default_rng(4)
    for gap in [0.5, 1.04, 1.17, 1.63, 2.51, 2.93, 4.4, 7.9, 9.5]:
        for p in (0.0, 0.05, 0.5, 0.95):
            seen = rng.random(tuple(rng.integers(5, 90, 2))) < p
            dist = cv2.distanceTransform((~seen).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            assert np.array_equal(stages._near(seen, gap), dist <= np.float32(gap))
    calls = []
    dt = cv2.distanceTransform
    monkeypatch.setattr(cv2, "distanceTransform", lambda *a: calls.append(1) or dt(*a))
    stages._near(seen, 2.5)
    assert calls == []
    stages._near(seen, float(np.float32(math.sqrt(5.0))))  # on a root: the transform decides
    assert calls == [1]


def test_the_batched_seal_floor_is_the_median_of_the_disk_residuals(step_scene):
    import cv2

    from geosuction.scene import estimate_approach

    approach, _, plane = estimate_approach(step_scene, exclude=step_scene.masks[0], rng=0)
    st = stages.start(step_scene, np.ascontiguousarray(step_scene.masks[0]), approach,
                      gs.ScoringParams(), "sobel", np.random.default_rng(0), plane=plane)
    assert stages.run(st) is None
    for seed in range(3):
        st.diagnostics.pop("seal_floor_m", None)
        st.rng = np.random.default_rng(seed)
        floor = stages._seal_floor(st)
        # The same disks one at a time (the generator's draw repeated).
        inner = cv2.erode(st.background.view(np.uint8), np.ones((3, 3), np.uint8),
                          iterations=math.ceil(st.ctx.cup_radius_px)).view(bool)
        rows, cols = np.nonzero(inner)
        pick = np.random.default_rng(seed).choice(rows.size, stages.SEAL_FLOOR_DISKS,
                                                  replace=False)
        vals = [stages._disk_residual(st, st.background & st.samples, int(rows[i]),
                                      int(cols[i]), st.approach)[0] for i in pick]
        assert floor > 0.0 and floor == float(np.median([v for v in vals if math.isfinite(v)]))


def test_the_support_distance_kept_for_the_noise_floor_is_the_bridged_points(step_scene):
    from geosuction.scene import estimate_approach

    approach, _, plane = estimate_approach(step_scene, exclude=step_scene.masks[0], rng=0)
    st = stages.start(step_scene, np.ascontiguousarray(step_scene.masks[0]), approach,
                      gs.ScoringParams(gap_bridge_m=0.004), "sobel", np.random.default_rng(0),
                      plane=plane)
    assert stages.run(st) is None
    assert not np.array_equal(st.points, st.raw_points)  # some gap was bridged
    assert np.array_equal(st.plane_distance, plane.distance(st.points))
