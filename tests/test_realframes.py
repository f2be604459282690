"""The independent seal check (geosuction.evaluate.realframes) and `geosuction evaluate`.

Known answers on analytic depth: flat passes, tilted approach, fold, overhang and
large steps fail for the stated reason; the noise estimator recovers a known
sigma; on the real frames random pixels mostly fail while the search finds a
passing point on most objects.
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
    assert r.coverage == 1.0 and r.valid_fraction == 1.0
    assert r.p90_m < 1e-6 and r.tilt_deg < 0.1
    assert r.tol_m == pytest.approx(0.002)
    # the cup disk seen at 0.6 m with f = 600 px: radius 7.5 px, area ~ 177 px
    assert r.n_footprint == pytest.approx(math.pi * 7.5**2, rel=0.05)


def test_approach_tilted_30_degrees_fails_with_tilt():
    f = plane_frame()
    a = rotation_matrix((1, 0, 0), math.radians(30)) @ DOWN
    r = check_grasp(f, f.masks[0], CENTRE, a)
    assert not r.passed and r.reason == "tilt"
    assert r.tilt_deg == pytest.approx(30.0, abs=0.5)
    assert r.p90_m < 1e-6  # the surface itself is flat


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
    assert r.p90_m > 2.5e-3  # about 3 mm for a 15 mm cup on a 90 degree fold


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
    assert r.reason == "unmeasured" and r.valid_fraction < 0.5
    assert check_grasp(g, g.masks[0], (10, 10), DOWN).reason == "unmeasured"


def test_a_disk_seen_edge_on_is_unmeasured():
    f = plane_frame()
    r = check_grasp(f, f.masks[0], CENTRE, (1.0, 0.0, 0.05))
    assert not r.passed and r.reason == "unmeasured" and r.view_deg > 80.0


def quantised(depth, step):
    return np.round(np.asarray(depth, dtype=np.float64) / step) * step


def test_noisy_quantised_plane_passes():
    f = plane_frame(noise_m=0.0005, rng=3)
    g = with_depth(f, quantised(f.depth_m, 0.001))
    noise = frame_noise(g)
    r = check_grasp(g, g.masks[0], CENTRE, DOWN, noise=noise)
    assert r.passed, r
    assert float(noise.quant_step_m(Z0)) == pytest.approx(0.001, rel=0.01)
    # total per-pixel noise sqrt(0.5**2 + 1/12) mm ~ 0.58 mm
    assert r.sigma_noise_m == pytest.approx(0.00058, rel=0.3)
    assert r.tol_m > 0.002


def step_frame(height_m, noise_m=0.0005, quant_m=0.001):
    f = plane_frame(noise_m=noise_m, rng=4)
    depth = f.depth_m.astype(np.float64)
    depth[:, CENTRE[0]:] += height_m
    return with_depth(f, quantised(depth, quant_m))


@pytest.mark.xfail(strict=True, reason=(
    "the specified criterion p90(|residual|) <= 2 mm cannot see a 3 mm step under the "
    "cup: the least-squares plane tilts ~19 degrees to split it, residuals stay below "
    "~1.5 mm (p90 ~1.3 mm); the spread_m diagnostic (~2.5 mm) does see it. Kept as the "
    "specification's open question, see docs/evaluation.md"))
def test_a_3mm_step_under_the_cup_fails():
    g = step_frame(0.003)
    assert not check_grasp(g, g.masks[0], CENTRE, DOWN).passed


def test_what_the_check_says_about_steps():
    g = step_frame(0.003)
    r3 = check_grasp(g, g.masks[0], CENTRE, DOWN)
    assert r3.p90_m < 0.002 and r3.spread_m > 0.002  # the limitation above, pinned
    g = step_frame(0.006)
    r6 = check_grasp(g, g.masks[0], CENTRE, DOWN)
    assert not r6.passed and r6.reason == "tilt"  # p90 ~2.2 mm is still within tolerance
    g = step_frame(0.010)
    assert check_grasp(g, g.masks[0], CENTRE, DOWN).reason == "not flat"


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
        assert one.p90_m == pytest.approx(b.p90_m, rel=1e-9, abs=1e-12)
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
                           "objects_skipped_small": 1}
    assert s["random"][-1]["n"] == 40
    json.dumps(ev.to_dict(), allow_nan=False)
    json.dumps(s, allow_nan=False)
    assert "Picks judged by the seal check" in rf.format_summary(s)


def test_identical_parameter_sets_give_identical_rows():
    f = box_scene()
    ev = evaluate_frames([f], ["sobel"], {"a": ScoringParams(), "b": ScoringParams()})
    a, b = ev.rows
    assert (a.preset, b.preset) == ("a", "b")
    assert a.pick_uv == b.pick_uv and a.pick.p90_m == b.pick.p90_m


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
