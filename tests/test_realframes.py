"""The independent seal check (geosuction.evaluate.realframes) and `geosuction evaluate`.

Known answers on analytic depth, one test per rule, each failing without it: a
point 20 mm behind the reference surface is off the surface, a cup over a hole
wider than the lip bridges is unmeasured while grid-sparse depth on a flat face
is measured, the noise floor measured on the support is removed in quadrature,
the 30 degree tilt rule, overhang, folds and steps; the reference depth in the
frame schema (and never read by the scorer); the tables; on the real frames
random pixels mostly fail while the search finds a passing point on most objects.
"""

from __future__ import annotations

import ast
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.stats import binomtest

from geosuction import Intrinsics, ScoringParams, read_frame, write_frame
from tools.analytic import Box, Plane, make_frame, render, rotation_matrix
from geosuction.cli import cli
from geosuction.evaluate import realframes as rf
from geosuction.evaluate.realframes import (
    SealCheck,
    check_grasp,
    check_points,
    evaluate_frames,
    footprint_polygon,
    frame_noise,
    frame_sensor,
    random_baseline,
    search_object,
    summarise,
)

from .conftest import REALDATA_REASON, SUMMARY, realdata_files

K = Intrinsics(600.0, 600.0, 159.5, 119.5, 320, 240)
Z0 = 0.6
CENTRE = (160, 120)
DOWN = np.array([0.0, 0.0, 1.0])  # the cup travels along the optical axis


def plane_frame(normal=(0.0, 0.0, -1.0), z0=Z0, noise_m=0.0, rng=0):
    n = np.asarray(normal, dtype=np.float64)
    n /= np.linalg.norm(n)
    return make_frame([Plane(tuple(n), float(-n @ [0, 0, z0]))], K, object_ids=[0],
                      noise_m=noise_m, rng=rng)


def with_depth(frame, depth):
    return frame.replace(depth_m=np.asarray(depth, dtype=np.float32))


# ---------------------------------------------------------------------------
# the check's known answers


def test_flat_fronto_parallel_plane_passes():
    f = plane_frame()
    r = check_grasp(f, f.masks[0], CENTRE, DOWN)
    assert r.passed and r.reason is None
    assert r.coverage == 1.0 and r.measured_fraction == 1.0 and r.valid_fraction == 1.0
    assert r.p95_m < 1e-6 and r.tilt_deg < 0.1 and abs(r.off_surface_m) < 1e-6
    assert r.tol_m == pytest.approx(0.0015)  # 0.1 x the 15 mm cup
    # the cup disk seen at 0.6 m with f = 600 px: radius 7.5 px, area ~ 177 px
    assert r.n_footprint == pytest.approx(math.pi * 7.5**2, rel=0.05)


@pytest.mark.parametrize("deg, passes", [(28.0, True), (29.5, True), (30.5, False), (32.0, False)])
def test_the_30_degree_rule(deg, passes):
    f = plane_frame()
    a = rotation_matrix((1, 0, 0), math.radians(deg)) @ DOWN
    r = check_grasp(f, f.masks[0], CENTRE, a)
    assert r.passed is passes and r.reason == (None if passes else "tilt")
    assert r.tilt_deg == pytest.approx(deg, abs=0.1)
    assert r.p95_m < 1e-6  # the surface itself is flat
    assert check_grasp(f, f.masks[0], CENTRE, a, check=SealCheck(max_tilt_deg=35.0)).passed


def test_tilted_plane_passes_with_its_own_normal_and_fails_with_the_optical_axis():
    n = rotation_matrix((0, 1, 0), math.radians(40)) @ [0, 0, -1.0]
    f = plane_frame(normal=n)
    assert check_grasp(f, f.masks[0], CENTRE, -n).passed
    r = check_grasp(f, f.masks[0], CENTRE, DOWN)
    assert r.reason == "tilt" and r.tilt_deg == pytest.approx(40.0, abs=1.0)
    # the normal faces the camera, whatever the approach
    assert r.normal @ np.array([0, 0, 1.0]) < 0


def test_roof_fold_of_90_degrees_under_the_cup_fails_not_flat():
    f = plane_frame()
    depths = []
    for sign in (1, -1):
        n = rotation_matrix((0, 1, 0), sign * math.radians(45)) @ [0, 0, -1.0]
        depths.append(render([Plane(tuple(n), float(-n @ [0, 0, Z0]))], K)[0])
    g = with_depth(f, np.maximum(*depths))  # ridge along the image column at the centre
    r = check_grasp(g, g.masks[0], CENTRE, DOWN)
    assert not r.passed and r.reason == "not flat"
    assert r.p95_m > 2.5e-3  # about 3 mm for a 15 mm cup on a 90 degree fold


def test_cup_two_pixels_inside_the_mask_edge_overhangs():
    f = plane_frame()
    mask = np.zeros(f.shape, bool)
    mask[:, : CENTRE[0] + 2] = True  # columns 160 and 161 are the last inside
    r = check_grasp(f, mask, CENTRE, DOWN)
    assert not r.passed and r.reason == "overhang"
    assert 0.5 < r.coverage < 0.7


def test_unmeasured_when_the_depth_under_the_cup_is_missing():
    f = plane_frame()
    depth = f.depth_m.copy()
    depth[:, : CENTRE[0]] = 0.0
    depth[:CENTRE[1], :] = np.nan
    g = with_depth(f, depth)
    r = check_grasp(g, g.masks[0], np.array([0.0005, 0.0005, Z0]), DOWN)
    assert r.reason == "unmeasured" and r.measured_fraction < 0.5
    assert check_grasp(g, g.masks[0], (10, 10), DOWN).reason == "unmeasured"


def test_a_disk_seen_edge_on_is_unmeasured():
    f = plane_frame()
    r = check_grasp(f, f.masks[0], CENTRE, (1.0, 0.0, 0.05))
    assert not r.passed and r.reason == "unmeasured" and r.view_deg > 80.0


# ---------------------------------------------------------------------------
# measured pixels: the size of a gap, not the fraction of valid pixels


def hole_frame(diameter_m):
    """The plane with a round hole (no depth) of this diameter under the cup's centre."""
    f = plane_frame()
    u = np.arange(K.width)[None, :] - CENTRE[0]
    v = np.arange(K.height)[:, None] - CENTRE[1]
    radius_px = 0.5 * diameter_m * K.fx / Z0
    depth = f.depth_m.copy()
    depth[u * u + v * v <= radius_px**2] = 0.0
    return with_depth(f, depth)


def test_a_cup_over_a_hole_wider_than_the_lip_bridges_fails():
    # an 8 mm hole under a 15 mm cup: its core, farther than 1.5 mm from every
    # sample, is (2.5 / 7.5)^2 ~ 11 % of the disk
    g = hole_frame(0.008)
    centre = np.array([0.0, 0.0, Z0])
    r = check_grasp(g, g.masks[0], centre, DOWN)
    assert not r.passed and r.reason == "unmeasured"
    assert 0.83 < r.measured_fraction < 0.93 and r.valid_fraction < 0.75
    # the old rule (half the disk with valid depth) would have passed it; so does a 2.5 mm
    # hole (every pixel within 1.25 mm of a sample: the lip bridges it)
    assert r.valid_fraction > 0.5
    small = check_grasp(hole_frame(0.0025), g.masks[0], centre, DOWN)
    assert small.passed and small.measured_fraction == 1.0 and small.valid_fraction < 0.98


def grid_frame(stride):
    """The plane with depth only on every ``stride``-th row and column (grid-sparse)."""
    f = plane_frame(noise_m=0.0003, rng=8)
    depth = np.zeros_like(f.depth_m)
    depth[::stride, ::stride] = f.depth_m[::stride, ::stride]
    return with_depth(f, depth)


def test_grid_sparse_depth_measures_a_flat_surface():
    # a quarter of the pixels valid, on a grid: every pixel within sqrt(2) px of a
    # sample, 1.41 mm at 0.6 m with f = 600 px
    g = grid_frame(2)
    assert g.valid.mean() == pytest.approx(0.25, abs=0.01)
    r = check_grasp(g, g.masks[0], np.array([0.0, 0.0, Z0]), DOWN)
    assert r.passed, r
    assert r.measured_fraction == 1.0 and 0.15 < r.valid_fraction < 0.35
    # one sample in 16 (gaps of 2.8 mm between samples' neighbourhoods): not measured
    r4 = check_grasp(grid_frame(4), g.masks[0], np.array([0.0, 0.0, Z0]), DOWN)
    assert r4.reason == "unmeasured" and r4.measured_fraction < 0.6
    # the same stride-2 grid twice as far: 2.8 mm between samples, not measured either
    far = plane_frame(z0=2 * Z0)
    depth = np.zeros_like(far.depth_m)
    depth[::2, ::2] = far.depth_m[::2, ::2]
    far = with_depth(far, depth)
    assert check_grasp(far, far.masks[0], np.array([0.0, 0.0, 2 * Z0]), DOWN).reason == "unmeasured"


# ---------------------------------------------------------------------------
# the reference depth: the judge checks the physical surface


def see_through_frame(behind_m):
    """Raw depth showing a surface ``behind_m`` behind the reference one (0.6 m)."""
    ref = plane_frame()
    raw = plane_frame(z0=Z0 + behind_m)
    return raw.replace(depth_ref_m=ref.depth_m)


def test_the_judge_fails_a_point_20mm_behind_the_reference_surface():
    f = see_through_frame(0.020)
    pick = np.array([0.0, 0.0, Z0 + 0.020])  # on the raw depth: what a scorer sees
    r = check_grasp(f, f.masks[0], pick, DOWN)
    assert not r.passed and r.reason == "off surface"
    assert r.off_surface_m == pytest.approx(0.020, abs=1e-4)  # > 0: behind the surface
    assert r.off_ray_m == pytest.approx(0.020, abs=1e-4)
    # the same frame without its reference: the raw depth is all the judge has
    raw = f.replace(depth_ref_m=None)
    assert check_grasp(raw, raw.masks[0], pick, DOWN).passed
    # 4 mm behind and 4 mm in front are within the bellows' stroke; 6 mm is not
    for dz, ok in ((0.004, True), (-0.004, True), (0.006, False), (-0.006, False)):
        got = check_grasp(f, f.masks[0], np.array([0.0, 0.0, Z0 + dz]), DOWN)
        assert got.passed is ok, (dz, got)
    # a pixel pick is back-projected with the reference depth
    assert check_grasp(f, f.masks[0], CENTRE, DOWN).passed


def test_off_surface_is_measured_along_the_approach_not_the_grazing_ray():
    # a plane seen at 80 degrees from the line of sight, a point 1 mm in front of it
    n = rotation_matrix((1, 0, 0), math.radians(80)) @ [0, 0, -1.0]
    f = plane_frame(normal=n)
    z = float(f.depth_m[CENTRE[1], CENTRE[0]])
    p = np.array([(CENTRE[0] - K.cx) * z / K.fx, (CENTRE[1] - K.cy) * z / K.fy, z]) + 0.001 * n
    a = rotation_matrix((1, 0, 0), math.radians(-10)) @ -n  # 10 degrees off the normal
    r = check_grasp(f, f.masks[0], p, a, check=SealCheck(max_view_deg=89.0))
    assert r.off_surface_m == pytest.approx(-0.001 / math.cos(math.radians(10)), rel=0.05)
    assert abs(r.off_ray_m) > 0.005  # along the ray the same point is > 5 mm off
    assert r.reason != "off surface"


def test_the_scorer_never_reads_the_reference_depth():
    from geosuction import score_frame

    f = box_scene()
    odd = f.replace(depth_ref_m=np.full(f.shape, 0.3, np.float32))
    a, b = score_frame(f, rng=0), score_frame(odd, rng=0)
    ga, gb = a.objects[0].grasp, b.objects[0].grasp
    assert ga is not None and ga.pixel_uv == gb.pixel_uv and ga.score == gb.score
    np.testing.assert_array_equal(ga.point_m, gb.point_m)


def test_reference_depth_in_the_frame_schema(tmp_path):
    import copy
    import pickle

    f = see_through_frame(0.02)
    assert f.depth_ref_m.dtype == np.float32 and f.depth_ref_m.shape == f.shape
    for g in (pickle.loads(pickle.dumps(f)), copy.deepcopy(f), f.with_masks(f.masks),
              f.replace(labels=None)):
        np.testing.assert_array_equal(g.depth_ref_m, f.depth_ref_m)
    assert plane_frame().depth_ref_m is None
    back = read_frame(write_frame(tmp_path / "ref.npz", f))
    np.testing.assert_array_equal(back.depth_ref_m, f.depth_ref_m)
    assert "ignored_keys" not in back.meta
    with np.load(tmp_path / "ref.npz") as z:
        assert "depth_ref" in z.files
        arrays = {k: z[k] for k in z.files}
    # ClearGrasp's name for it is read as the same thing
    arrays["depth_opaque_ref"] = arrays.pop("depth_ref").astype(np.float64)
    np.savez(tmp_path / "cg.npz", **arrays)
    cg = read_frame(tmp_path / "cg.npz")
    assert cg.depth_ref_m.dtype == np.float32
    np.testing.assert_array_equal(cg.depth_ref_m, f.depth_ref_m)
    np.savez(tmp_path / "both.npz", **arrays, depth_ref=arrays["depth_opaque_ref"])
    with pytest.raises(ValueError, match="both.npz: both 'depth_ref' and 'depth_opaque_ref'"):
        read_frame(tmp_path / "both.npz")
    arrays["depth_opaque_ref"] = arrays["depth_opaque_ref"][:10]
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(ValueError, match="depth_opaque_ref must have the depth's shape"):
        read_frame(tmp_path / "short.npz")
    with pytest.raises(ValueError, match="depth_ref_m is 320x10 but the depth is 320x240"):
        f.replace(depth_ref_m=f.depth_ref_m[:10])
    with pytest.raises(ValueError, match="depth_ref_m looks like millimetres"):
        f.replace(depth_ref_m=f.depth_ref_m * 1000)


# ---------------------------------------------------------------------------
# flatness: the residual with the sensor's noise floor removed in quadrature


def quantised(depth, step):
    return np.round(np.asarray(depth, dtype=np.float64) / step) * step


def test_noisy_quantised_plane_passes():
    f = plane_frame(noise_m=0.0005, rng=3)
    g = with_depth(f, quantised(f.depth_m, 0.001))
    noise = frame_noise(g)
    r = check_grasp(g, g.masks[0], CENTRE, DOWN, noise=noise)
    assert r.passed, r
    assert float(noise.quant_step_m(Z0)) == pytest.approx(0.001, rel=0.01)
    # total per-pixel noise sqrt(0.5**2 + 1/12) mm ~ 0.58 mm: p95 of |residual| ~ 1.1 mm
    assert r.p95_m == pytest.approx(1.96 * 0.00058, rel=0.2)


def test_the_noise_floor_is_measured_on_the_support_and_removed_in_quadrature():
    # 0.9 mm noise: a flat face's p95 is ~1.75 mm, above the 1.5 mm bound
    f = plane_frame(noise_m=0.0009, rng=5)
    obj = np.zeros(f.shape, bool)
    obj[60:180, 100:220] = True
    g = f.with_masks(obj[None])  # the rest of the plane is the support
    noise = frame_noise(g)
    assert noise.floor_n_disks >= 100 and noise.support_pixels == (~obj).sum()
    assert abs(noise.support_normal @ [0, 0, 1.0]) == pytest.approx(1.0, abs=1e-3)
    assert float(noise.floor_m(Z0)) == pytest.approx(1.96 * 0.0009, rel=0.1)
    # falls as z^2 nearer than the support, held beyond it
    assert float(noise.floor_m(Z0 / 2)) == pytest.approx(float(noise.floor_m(noise.floor_depths_m[0])) / 4, rel=0.01)
    assert float(noise.floor_m(2 * Z0)) == pytest.approx(float(noise.floor_p95s_m[-1]))
    r = check_grasp(g, obj, CENTRE, DOWN, noise=noise)
    assert r.passed, r
    z_pick = float(g.depth_m[CENTRE[1], CENTRE[0]])  # the pixel's noisy depth
    assert r.p95_m > 0.0015 and r.floor_m == pytest.approx(float(noise.floor_m(z_pick)))
    assert r.residual_m == pytest.approx(math.sqrt(max(r.p95_m**2 - r.floor_m**2, 0.0)))
    # without a support (the object covers the frame) there is no floor: the check is stricter
    whole = f.with_masks(np.ones((1,) + f.shape, bool))
    bare = check_grasp(whole, whole.masks[0], CENTRE, DOWN)
    assert bare.floor_m == 0.0 and bare.reason == "not flat"
    # a 5 mm step under the cup stays not flat with the floor removed (noise-free it shows
    # p95 = 1.95 mm, below); the removal is exact for Gaussian parts and takes a little
    # more from a step's two-level residuals (4 mm: 1.48 mm left of a noise-free 1.65)
    depth = f.depth_m.astype(np.float64)
    depth[:, CENTRE[0]:] += 0.005
    step = with_depth(g, depth)
    rs = check_grasp(step, obj, CENTRE, DOWN, noise=noise)
    assert rs.reason == "not flat" and rs.residual_m > 0.0017
    # a noise model measured with another cup is refused
    with pytest.raises(ValueError, match="noise was measured with a 15 mm cup"):
        check_grasp(g, obj, CENTRE, DOWN, noise=noise, check=SealCheck(cup_diameter_m=0.03))


def step_frame(height_m):
    """The plane with a noise-free step of ``height_m`` through the cup's centre."""
    f = plane_frame()
    depth = f.depth_m.astype(np.float64)
    depth[:, CENTRE[0]:] += height_m
    return with_depth(f, depth)


@pytest.mark.parametrize("height_mm, p95_mm, tilt_deg, reason", [
    (2, 0.89, 12.9, None), (3, 1.30, 19.3, None), (4, 1.65, 25.6, "not flat"),
    (6, 2.19, 37.3, "not flat"), (10, 2.70, 54.1, "not flat")])
def test_what_the_check_says_about_steps(height_mm, p95_mm, tilt_deg, reason):
    # The fitted plane tilts to split a step through the cup's centre, as a bellows
    # tilts to rest on both levels; what is left is the lip's deformation from that
    # plane. Up to 3 mm it stays within the 1.5 mm the lip absorbs (a 15 mm cup
    # tilted 19 degrees), from 4 mm it does not.
    g = step_frame(1e-3 * height_mm)
    r = check_grasp(g, g.masks[0], CENTRE, DOWN)
    assert r.reason == reason
    assert 1e3 * r.p95_m == pytest.approx(p95_mm, rel=0.05)
    assert r.tilt_deg == pytest.approx(tilt_deg, abs=1.5)
    assert r.spread_m > 0.45 * 1e-3 * height_mm  # the 5-95 % range sees the step


@pytest.mark.parametrize("sigma", [0.0005, 0.001, 0.003])
@pytest.mark.parametrize("tilt_deg", [0.0, 40.0])
def test_noise_estimator_recovers_a_known_sigma(sigma, tilt_deg):
    n = rotation_matrix((1, 0, 0), math.radians(tilt_deg)) @ [0, 0, -1.0]
    f = plane_frame(normal=n, noise_m=sigma, rng=5)
    noise = frame_noise(f)
    assert float(noise.sigma_m(Z0)) == pytest.approx(sigma, rel=0.3)
    # sigma = c z^2: twice as far, four times the noise
    assert float(noise.sigma_m(2 * Z0)) == pytest.approx(4 * float(noise.sigma_m(Z0)), rel=1e-6)


def test_noise_ignores_depth_edges():
    clean = frame_noise(plane_frame(noise_m=0.001, rng=6))
    f = plane_frame(noise_m=0.001, rng=6)
    depth = f.depth_m.copy()
    depth[:, ::8] += 0.05  # a comb of 5 cm jumps
    edged = frame_noise(with_depth(f, depth))
    assert edged.c_per_m == pytest.approx(clean.c_per_m, rel=0.15)


def test_footprint_matches_the_filled_64_gon_of_the_lip_circle():
    import cv2

    n = rotation_matrix((1, 1, 0), math.radians(35)) @ [0, 0, -1.0]
    f = plane_frame(normal=n)
    u, v = 180, 100
    z = float(f.depth_m[v, u])
    p = np.array([(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z])
    poly = footprint_polygon(p, -n, K, 0.0075)
    filled = np.zeros(f.shape, np.uint8)
    cv2.fillPoly(filled, [np.round(poly * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    r = check_grasp(f, np.ones(f.shape, bool), (u, v), -n)
    assert r.passed
    # the exact ellipse has the polygon's area; fillPoly adds the boundary pixels
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
    perimeter = np.linalg.norm(poly - np.roll(poly, 1, axis=0), axis=1).sum()
    assert r.n_footprint == pytest.approx(area, rel=0.05)
    assert 0 <= filled.sum() - r.n_footprint <= perimeter
    # every footprint pixel is inside the filled polygon
    assert check_grasp(f, filled.astype(bool), (u, v), -n).coverage == 1.0


def test_batched_check_equals_one_by_one_and_pixel_equals_point():
    f = plane_frame(noise_m=0.0007, rng=7)
    mask = f.masks[0].copy()
    mask[:, 200:] = False
    noise = frame_noise(f)
    uvs = [(160, 120), (195, 100), (199, 60), (40, 200)]
    pts = np.array([[(u - K.cx) * f.depth_m[v, u] / K.fx, (v - K.cy) * f.depth_m[v, u] / K.fy,
                     f.depth_m[v, u]] for u, v in uvs])
    batch = check_points(f, mask, pts, DOWN, noise=noise)
    for (u, v), b in zip(uvs, batch):
        one = check_grasp(f, mask, (u, v), DOWN, noise=noise)
        assert (one.passed, one.reason) == (b.passed, b.reason)
        assert one.p95_m == pytest.approx(b.p95_m, rel=1e-9, abs=1e-12)
    assert [b.reason for b in batch] == [None, "overhang", "overhang", None]


def test_input_validation_names_the_argument():
    f = plane_frame()
    with pytest.raises(ValueError, match="mask must have shape"):
        check_grasp(f, np.ones((3, 3), bool), CENTRE, DOWN)
    with pytest.raises(ValueError, match="approach must be a finite non-zero 3-vector"):
        check_grasp(f, f.masks[0], CENTRE, (0, 0, 0))
    with pytest.raises(ValueError, match="point must be"):
        check_grasp(f, f.masks[0], (1, 2, 3, 4), DOWN)
    with pytest.raises(ValueError, match="outside the 320x240 image"):
        check_grasp(f, f.masks[0], (400, 10), DOWN)
    with pytest.raises(ValueError, match="SealCheck.min_on_mask"):
        SealCheck(min_on_mask=1.5)


def test_seal_check_follows_the_scoring_cup():
    assert SealCheck.for_params(ScoringParams(cup_diameter_m=0.03)).radius_m == pytest.approx(0.015)
    assert SealCheck().cup_diameter_m == pytest.approx(ScoringParams().cup_diameter_m)


# ---------------------------------------------------------------------------
# search and random baseline


def box_scene():
    """A 6 x 4 cm box top 3 cm above a table at 0.6 m, seen from above."""
    return make_frame([Plane((0, 0, -1.0), Z0), Box((0.0, 0.0, Z0 - 0.015), (0.06, 0.04, 0.03))], K)


def test_search_finds_the_box_top_and_the_tilted_plane():
    f = box_scene()
    s = search_object(f, f.masks[0], DOWN)
    assert s.support_passed and s.any_passed
    assert s.n_candidates <= 1500
    u, v = s.support_best_uv
    assert f.masks[0][v, u]
    n = rotation_matrix((0, 1, 0), math.radians(40)) @ [0, 0, -1.0]
    g = plane_frame(normal=n)
    s = search_object(g, g.masks[0], DOWN, max_candidates=200)
    assert not s.support_passed and s.support_reason == "tilt"
    assert s.any_passed and s.any_best.tilt_deg < 1.0
    assert s.any_best_approach @ -n == pytest.approx(1.0, abs=1e-3)
    assert s.n_candidates <= 200


def test_random_baseline_is_seeded_and_per_call():
    f = box_scene()
    a = [r.reason for r in random_baseline(f, f.masks[0], DOWN, n=20, rng=1)]
    b = [r.reason for r in random_baseline(f, f.masks[0], DOWN, n=20, rng=1)]
    assert a == b and len(a) == 20
    # near the box edges the cup overhangs, in the middle it seals
    assert set(a) <= {None, "overhang"}


# ---------------------------------------------------------------------------
# evaluate_frames, summarise


def scene_with_thin_strip():
    """Box top plus a strip mask narrower than the cup (every pick overhangs)."""
    f = box_scene()
    strip = np.zeros(f.shape, bool)
    strip[90:150, 158:163] = True
    return f.with_masks(np.stack([f.masks[0], strip]))


def test_evaluate_frames_rows_notes_and_summary():
    f = scene_with_thin_strip()
    tiny = f.masks[0].copy()
    tiny[:] = False
    tiny[10:15, 10:15] = True
    f3 = f.with_masks(np.concatenate([f.masks, tiny[None]]))
    no_masks = f.replace(masks=None)
    calls = []
    ev = evaluate_frames([f3, no_masks], ["sobel"], {"default": ScoringParams()}, rng=0,
                         progress=lambda done, total, name: calls.append((done, total)))
    assert calls == [(1, 2), (2, 2)]
    assert any("no instance masks" in n for n in ev.notes)
    small = "1 object(s) skipped with fewer than 200 valid pixels (indices 2)"
    assert any(small in n for n in ev.notes)
    assert [r.object for r in ev.rows] == [0, 1]
    top, strip = ev.rows
    assert top.pick_passed and top.search_any_passed
    # no cup fits the strip: the scorer returns no grasp or one that overhangs
    assert not strip.pick_passed and strip.pick_reason in ("overhang", "no grasp")
    assert not strip.search.support_passed and not strip.search_any_passed
    s = summarise(ev)
    m = s["methods"][0]
    assert m["key"] == ["default", "sobel"] and m["objects"] == 2
    assert m["picks_pass"]["k"] == 1 and m["search_any"]["k"] == 1
    assert m["picks_pass_where_reachable"]["k"] == 1 and m["picks_pass_where_reachable"]["n"] == 1
    ci = binomtest(1, 2).proportion_ci(method="wilson")
    assert m["picks_pass"]["ci95"] == [round(ci.low, 4), round(ci.high, 4)]
    assert s["counts"] == {"frames_evaluated": 1, "frames_skipped": 1, "objects_evaluated": 2,
                           "objects_skipped_small": 1, "frames_with_reference_depth": 0}
    # the confident picks, the fallbacks and the reliability bins count the same picks
    assert m["confident_pass"]["n"] + m["fallbacks"] + m["no_grasp"] == 2
    assert m["confident_off_surface"] == 0
    rel = s["reliability"][0]
    assert rel["key"] == ["default", "sobel"]
    assert [b["score_min"] for b in rel["bins"]] == list(rf.SCORE_BINS[:-1])
    assert sum(b["n"] for b in rel["bins"]) == 2 - m["no_grasp"]
    assert sum(b["k"] for b in rel["bins"]) == m["picks_pass"]["k"]
    assert ev.frames[0]["surface"] == "raw" and "floor_depths_m" in ev.frames[0]["noise"]
    assert s["random"][-1]["n"] == 40
    json.dumps(ev.to_dict(), allow_nan=False)
    json.dumps(s, allow_nan=False)
    assert "Picks judged by the seal check" in rf.format_summary(s)


def test_identical_parameter_sets_give_identical_rows():
    f = box_scene()
    ev = evaluate_frames([f], ["sobel"], {"a": ScoringParams(), "b": ScoringParams()})
    a, b = ev.rows
    assert (a.preset, b.preset) == ("a", "b")
    assert a.pick_uv == b.pick_uv and a.pick.p95_m == b.pick.p95_m


def test_sensor_from_the_camera_field_else_the_file_name():
    f = box_scene()
    camera = "Photoneo PhoXi S (structured light) - per docs"
    cam = f.replace(meta={"file_meta": {"camera": camera}})
    assert frame_sensor(cam, "x") == "Photoneo PhoXi S"
    unstated = f.replace(meta={"file_meta": {"camera": "unstated (RealSense D4xx-like)"}})
    assert frame_sensor(unstated, "m2t2_real_00") == "m2t2_real"
    assert frame_sensor(f, "gqcnn_phoxi_dexnet4_0") == "gqcnn_phoxi"
    assert frame_sensor(f, "cleargrasp_d435_080_opaque") == "cleargrasp_d435"


# ---------------------------------------------------------------------------
# independence and imports


def test_the_judge_imports_none_of_the_scorers_modules():
    src = Path(rf.__file__).read_text()
    imported = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            imported.add(node.module)
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("geosuction"):
            imported.add(node.module)
        elif isinstance(node, ast.Import):
            imported |= {a.name for a in node.names if a.name.startswith("geosuction")}
    assert imported <= {"frame", "io", "params", "pipeline"}, imported


def test_importing_the_judge_loads_no_heavy_package():
    heavy = ["open3d", "matplotlib", "torch", "geosuction.synth"]
    code = ("import sys, json; import geosuction.evaluate.realframes; "
            f"print(json.dumps([m for m in {heavy!r} if m in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == []


# ---------------------------------------------------------------------------
# the CLI


def run(*args):
    return CliRunner().invoke(cli, list(map(str, args)))


@pytest.fixture
def frame_path(tmp_path):
    return write_frame(tmp_path / "strip_scene.npz", scene_with_thin_strip())


def test_cli_table(frame_path):
    r = run("evaluate", frame_path, "--method", "sobel", "--preset", "default")
    assert r.exit_code == 0, r.output
    assert "Picks judged by the seal check" in r.stdout
    assert "default  sobel" in r.stdout and "Random valid mask pixels" in r.stdout
    assert "frames: 1 evaluated, 0 skipped; objects: 2 evaluated" in r.stdout
    # readable headers (issue 23): full words, every column aligned under its header
    for header in ("search finds a passing point", "picks pass where the search finds a point",
                   "confident picks pass", "confident picks off the surface",
                   "fallback picks pass", "Reliability: picks passing per grasp-score bin",
                   "score 0.90-0.95", "floor p95 (mm)"):
        assert header in r.stdout, header
    assert "fallb|reach" not in r.stdout and "reach (support)" not in r.stdout
    lines = r.stdout.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("preset   method  objects"))
    assert len(lines[head + 1]) == len(lines[head])  # right-aligned cells end with the header


def test_cli_json_out_and_failure_overlays(frame_path, tmp_path):
    import cv2

    out = tmp_path / "eval.json"
    overlays = tmp_path / "ov"
    r = run("evaluate", frame_path, "--method", "knn", "--json", "--out", out,
            "--overlay-failures", overlays, "--seed", "3")
    assert r.exit_code == 0, r.output
    record = json.loads(r.stdout)
    assert record == json.loads(out.read_text())
    assert {(row["preset"], row["object"]) for row in record["rows"]} == {
        ("default", 0), ("default", 1), ("paper", 0), ("paper", 1)}
    assert record["seed"] == 3
    # the JSON carries the same tables as the text
    summary = record["summary"]
    assert {"methods", "reliability", "frames", "sensors", "random", "noise"} <= set(summary)
    assert {"confident_pass", "fallback_pass", "confident_off_surface", "no_grasp",
            "fallbacks_where_reachable"} <= set(summary["methods"][0])
    assert record["rows"][0]["pick"] is None or "off_surface_mm" in record["rows"][0]["pick"]
    pngs = sorted(p.name for p in overlays.iterdir())
    assert pngs == ["strip_scene_knn_default_obj1.png", "strip_scene_knn_paper_obj1.png"]
    img = cv2.imread(str(overlays / pngs[0]))
    assert img is not None and img.shape[0] > 300


def colour_pixels(img, channel):
    others = [c for c in range(3) if c != channel]
    return ((img[..., channel] > 200) & (img[..., others[0]] < 90)
            & (img[..., others[1]] < 90)).sum()


def test_failure_overlay_draws_the_pick_red_and_the_best_point_green():
    import dataclasses

    f = box_scene()
    row = evaluate_frames([f], ["sobel"], {"default": ScoringParams()}).rows[0]
    failed = dataclasses.replace(row, pick_passed=False, pick_reason="tilt")
    img = rf.failure_overlay(f, failed)
    assert img.dtype == np.uint8 and img.ndim == 3
    assert colour_pixels(img, 0) > 20 and colour_pixels(img, 1) > 20
    no_pick = dataclasses.replace(failed, pick=None, pick_point_m=None, pick_approach=None,
                                  pick_reason="no grasp", scorer_reason="no surface")
    assert colour_pixels(rf.failure_overlay(f, no_pick), 0) == 0


def test_cli_bad_input_exits_2_naming_the_file(frame_path, tmp_path):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not an npz")
    r = run("evaluate", bad, frame_path, "--method", "sobel", "--preset", "default")
    assert r.exit_code == 2
    lines = [line for line in r.stderr.splitlines() if "broken.npz" in line]
    assert len(lines) == 1 and lines[0].startswith("geosuction evaluate: skipped")
    assert "default  sobel" in r.stdout  # the good frame was still evaluated
    cfg = tmp_path / "cell.toml"
    cfg.write_text("[scoring]\nno_such_key = 1\n")
    r = run("evaluate", frame_path, "--config", cfg)
    assert r.exit_code == 2 and "no_such_key" in r.stderr


def test_cli_config_reaches_the_judges_cup(frame_path, tmp_path):
    cfg = tmp_path / "cell.toml"
    cfg.write_text("[scoring]\ncup_diameter_mm = 30\n")
    r = run("evaluate", frame_path, "--method", "sobel", "--preset", "default", "--config", cfg,
            "--json")
    assert r.exit_code == 0, r.output
    rows = json.loads(r.stdout)["rows"]
    # a 30 mm cup on the box top at 0.57 m, f = 600 px: radius 15.8 px
    assert rows[0]["pick"]["n_footprint"] == pytest.approx(math.pi * (0.015 * 600 / 0.57) ** 2,
                                                           rel=0.1)


# ---------------------------------------------------------------------------
# the real frames


@pytest.mark.realdata
@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
def test_real_frames_random_pixels_mostly_fail_and_the_search_mostly_succeeds():
    ev = evaluate_frames(realdata_files(), ["sobel"], {"default": ScoringParams()}, rng=0)
    assert any("arc_suction_demo: skipped, no instance masks" in n for n in ev.notes)
    s = summarise(ev)
    rand = [t for t in s["random"] if t["key"][1] == "all"][0]
    reach = s["methods"][0]["search_any"]
    SUMMARY.append(f"seal check, real frames: random pixels pass {rand['k']}/{rand['n']}; "
                   f"search(any) passes on {reach['k']}/{reach['n']} objects; sobel picks pass "
                   f"{s['methods'][0]['picks_pass']['k']}/{s['methods'][0]['picks_pass']['n']}")
    assert rand["n"] >= 20 * 40
    assert rand["rate"] < 0.5
    assert reach["rate"] >= 0.8


@pytest.mark.realdata
@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
def test_real_frames_noise_models_are_plausible():
    for path in realdata_files():
        f = read_frame(path)
        noise = frame_noise(f)
        z = noise.median_depth_m
        assert 0.0 <= float(noise.sigma_m(z)) < 0.005, path.name
        assert float(noise.quant_step_m(z)) < 0.003, path.name
