"""The scoring grid: a frame whose cup covers many pixels is scored on every k-th pixel."""

import numpy as np
import pytest
from tools.analytic import Box, Plane, make_frame

from geosuction import Intrinsics, depth_to_points, score_frame
from geosuction.grid import grid_step, subsample, subsample_workspace
from geosuction.params import ScoringParams, preset
from geosuction.workspace import Workspace

from .conftest import REALDATA_REASON, realdata_files


def _boxes(f_px: float, size: tuple[int, int] = (480, 640)):
    """Two 8 x 6 cm boxes on a table 0.6 m away, seen by a camera of focal ``f_px``."""
    h, w = size
    K = Intrinsics(f_px, f_px, (w - 1) / 2, (h - 1) / 2, w, h)
    prims = [Plane((0, 0, -1.0), 0.6),
             Box((-0.07, 0.0, 0.56), (0.08, 0.06, 0.08)),
             Box((0.07, 0.01, 0.57), (0.08, 0.06, 0.06))]
    return make_frame(prims, K, noise_m=0.0003, rng=1)


def test_grid_step_keeps_the_cup_at_least_min_cup_radius_px():
    p = ScoringParams()
    small = _boxes(600.0)  # cup 7.5 mm at 0.52-0.54 m: about 8.5 px
    k, radius = grid_step(small, p)
    assert k == 1 and 8.0 < radius < 9.0
    big = _boxes(1800.0, (1440, 1920))  # the same scene at 3x the resolution: about 25 px
    k, radius = grid_step(big, p)
    assert k == 2 and radius / k >= p.min_cup_radius_px
    assert grid_step(big, p.replace(min_cup_radius_px=8.0))[0] == 3
    assert grid_step(big, p.replace(min_cup_radius_px=0.0)) == (1, None)
    assert preset("paper").min_cup_radius_px == 0.0


def test_a_grid_pixel_back_projects_to_its_frame_pixel():
    frame = _boxes(1800.0, (1440, 1920))
    for k in (2, 3):
        sub = subsample(frame, k)
        assert sub.depth_m.shape == (-(-1440 // k), -(-1920 // k))
        p_full, _ = depth_to_points(frame.depth_m, frame.intrinsics)
        p_sub, _ = depth_to_points(sub.depth_m, sub.intrinsics)
        np.testing.assert_allclose(p_sub, p_full[::k, ::k], rtol=1e-6, atol=1e-7)
        assert np.array_equal(sub.masks, frame.masks[:, ::k, ::k])


def test_workspace_rectangle_on_the_grid_holds_the_grid_pixels_of_its_frame_pixels():
    ws = Workspace(roi_px=(101, 50, 603, 331))
    for k in (2, 3, 4):
        u0, v0, u1, v1 = subsample_workspace(ws, k).roi_px
        us = np.arange(0, 700 // k)
        inside = (us * k >= 101) & (us * k < 603)
        assert np.array_equal(inside, (us >= u0) & (us < u1)), k
        vs = np.arange(0, 400 // k)
        assert np.array_equal((vs * k >= 50) & (vs * k < 331), (vs >= v0) & (vs < v1)), k
    depth_only = Workspace(depth_range_m=(0.3, 0.9))
    assert subsample_workspace(depth_only, 3) is depth_only


def test_a_high_resolution_frame_is_scored_on_the_grid_with_the_full_grid_picks():
    frame = _boxes(1800.0, (1440, 1920))
    grid = score_frame(frame, method="sobel", rng=0, workers=1)
    full = score_frame(frame, ScoringParams(min_cup_radius_px=0.0), method="sobel", rng=0,
                       workers=1)
    assert any("every 2nd pixel" in n for n in grid.notes)
    assert not any("every" in n for n in full.notes)
    assert grid.score_map.shape == frame.depth_m.shape and grid.masks.shape == frame.masks.shape
    points, _ = depth_to_points(frame.depth_m, frame.intrinsics)
    for g_obj, f_obj, mask in zip(grid.objects, full.objects, frame.masks):
        g, f = g_obj.grasp, f_obj.grasp
        assert not g.fallback and not f.fallback
        u, v = g.pixel_uv
        assert u % 2 == 0 and v % 2 == 0 and mask[v, u]
        assert g is g_obj.candidates[0] and len(g_obj.candidates) == len(f_obj.candidates)
        assert all(c.pixel_uv[0] % 2 == 0 and c.pixel_uv[1] % 2 == 0 for c in g_obj.candidates)
        np.testing.assert_allclose(g.point_m, points[v, u], atol=1e-6)  # a sample of the frame
        assert np.linalg.norm(g.point_m - f.point_m) < 0.003  # within a fifth of the cup
        assert abs(g.score - f.score) < 0.05
        assert (g_obj.n_pixels, g_obj.n_valid) == (f_obj.n_pixels, f_obj.n_valid)
        assert g_obj.diagnostics["grid_step"] == 2


@pytest.mark.realdata
@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
def test_the_real_frames_are_scored_on_every_pixel():
    # Their sensors give the cup 5-15 px of radius: the grid is the frame (the judge's table
    # and the picks do not move).
    from geosuction import read_frame

    for path in realdata_files():
        frame = read_frame(path)
        if frame.masks is None:
            continue
        assert grid_step(frame, ScoringParams())[0] == 1, path.name


def test_an_object_too_small_for_the_grid_says_its_counts_are_the_grids():
    frame = _boxes(1800.0, (1440, 1920))
    tiny = np.zeros((1,) + frame.depth_m.shape, bool)
    tiny[0, 11, 11:14] = True  # 3 px on the table: none of them on the grid of step 2
    frame = type(frame)(frame.rgb, frame.depth_m, frame.intrinsics,
                        masks=np.concatenate([frame.masks, tiny]))
    res = score_frame(frame, method="sobel", rng=0, workers=1)
    last = res.objects[-1]
    assert last.grasp is None and (last.n_pixels, last.n_valid) == (3, 3)
    assert "min_object_pixels" in last.reason and "scoring grid of step 2" in last.reason
    assert all(o.grasp is not None and o.reason is None for o in res.objects[:-1])


def test_without_masks_the_segments_come_back_on_the_frames_pixels():
    frame = _boxes(1800.0, (1440, 1920))
    bare = type(frame)(frame.rgb, frame.depth_m, frame.intrinsics)
    res = score_frame(bare, method="sobel", rng=0, workers=1)
    assert any("every 2nd pixel" in n for n in res.notes)
    assert res.masks.shape == (2,) + frame.depth_m.shape
    for obj, mask in zip(res.objects, res.masks):
        u, v = obj.grasp.pixel_uv
        assert mask[v, u] and not obj.grasp.fallback
        # each segment is its grid's mask filled in 2 x 2 blocks
        assert np.array_equal(mask, np.repeat(np.repeat(mask[::2, ::2], 2, 0), 2, 1))
        best = max(frame.masks, key=lambda m: (m & mask).sum())
        assert (best & mask).sum() / (best | mask).sum() > 0.8
