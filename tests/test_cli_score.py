"""`geosuction score` through click's CliRunner: output, files and exit codes."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from geosuction import Intrinsics, write_frame
from geosuction.analytic import Box, Plane, Sphere, make_frame
from geosuction.cli import cli

from .conftest import ROOT

EXAMPLE = ROOT / "examples" / "data" / "boxes_on_plane.npz"
CARTONS = ROOT / "examples" / "data" / "cartons_848x480.npz"
K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)


@pytest.fixture
def frame_path(tmp_path):
    f = make_frame([Plane((0, 0, -1.0), 0.6), Box((0, 0, 0.57), (0.08, 0.06, 0.06))], K)
    return write_frame(tmp_path / "box.npz", f)


def run(*args):
    return CliRunner().invoke(cli, list(map(str, args)))


def test_table_and_exit_zero_on_the_shipped_example():
    r = run("score", EXAMPLE)
    assert r.exit_code == 0, r.output
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("frame") and len(lines) == 1 + 6
    assert "tilted box" in r.stdout


def test_json_lines_and_out_file(frame_path, tmp_path):
    out = tmp_path / "res.json"
    r = run("score", frame_path, "--method", "all", "--json", "--out", out)
    assert r.exit_code == 0, r.output
    records = [json.loads(line) for line in r.stdout.strip().splitlines()]
    assert [rec["method"] for rec in records] == ["knn", "ransac", "sobel"]
    assert all(rec["objects"][0]["grasp"] is not None for rec in records)
    saved = json.loads(out.read_text())
    assert len(saved["frames"]) == 3


def test_overlay_png_is_written(frame_path, tmp_path):
    import cv2

    png = tmp_path / "o.png"
    r = run("score", frame_path, "--overlay", png)
    assert r.exit_code == 0, r.output
    img = cv2.imread(str(png))
    assert img.shape == (120, 160, 3)
    # the green grasp marker is there
    assert ((img[..., 1] > 200) & (img[..., 2] < 80) & (img[..., 0] < 80)).sum() > 5


def test_no_grasp_exits_one(tmp_path):
    f = make_frame([Plane((0, 0, -1.0), 0.6)], K, object_ids=[])
    p = write_frame(tmp_path / "empty.npz", f)
    r = run("score", p)
    assert r.exit_code == 1


def test_bad_input_exits_two_with_one_line(tmp_path, frame_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, rgb=np.zeros((4, 4, 3), np.uint8))
    r = run("score", bad, frame_path)
    assert r.exit_code == 2
    err = [line for line in r.stderr.splitlines() if "skipped" in line]
    assert len(err) == 1 and "missing key 'K'" in err[0]
    assert "Traceback" not in r.output
    assert "box" in r.stdout  # the good frame was still scored


def test_config_file_and_overrides_in_user_units(frame_path, tmp_path):
    cfg = tmp_path / "cell.toml"
    cfg.write_text("[scoring]\ncup_diameter_mm = 30\nmax_tilt_deg = 25\n")
    r = run("score", frame_path, "--config", cfg, "--s-min", "0.7", "--json")
    assert r.exit_code == 0, r.output
    params = json.loads(r.stdout)["params"]
    assert params["cup_diameter_m"] == pytest.approx(0.03)
    assert params["max_tilt_rad"] == pytest.approx(np.radians(25))
    assert params["s_min"] == 0.7


def test_config_errors_name_the_key(frame_path, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[scoring]\ncup_diamter_mm = 30\n")
    r = run("score", frame_path, "--config", cfg)
    assert r.exit_code == 2 and "unknown scoring parameter 'cup_diamter_mm'" in r.stderr
    r = run("score", frame_path, "--s-min", "1.5")
    assert r.exit_code == 2 and "s_min must be in [0, 1]" in r.stderr
    r = run("score", frame_path, "--approach", "0,1")
    assert r.exit_code == 2 and "--approach" in r.stderr


def test_profile_prints_stage_times(frame_path):
    r = run("score", frame_path, "--profile", "--method", "ransac")
    assert r.exit_code == 0
    assert "obj.surface=" in r.stderr and "obj.footprint=" in r.stderr


def test_frame_without_masks_uses_offline_segmentation(tmp_path):
    f = make_frame([Plane((0, 0, -1.0), 0.6), Box((-0.03, 0, 0.57), (0.04, 0.04, 0.06)),
                    Sphere((0.04, 0.0, 0.57), 0.025)], K)
    p = write_frame(tmp_path / "nomask.npz", f.replace(masks=None))
    r = run("score", p, "--json")
    assert r.exit_code == 0, r.output
    rec = json.loads(r.stdout)
    assert rec["mask_source"] == "offline" and rec["n_objects"] == 2
    assert "offline segmentation found 2 objects" in r.stderr


def test_several_frames_in_one_call(frame_path, tmp_path):
    r = run("score", frame_path, EXAMPLE, "--json")
    assert r.exit_code == 0
    assert len(r.stdout.strip().splitlines()) == 2


def test_python_dash_m_runs(frame_path):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "geosuction", "score", str(frame_path), "--json"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["n_grasps"] == 1


def test_readme_example_scores_every_carton():
    r = run("score", CARTONS, "--json")
    assert r.exit_code == 0, r.output
    rec = json.loads(r.stdout)
    assert rec["n_objects"] >= 3 and rec["n_grasps"] == rec["n_objects"]
