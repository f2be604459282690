"""`geosuction score` through click's CliRunner: output, files and exit codes."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from tools.analytic import Box, Plane, Sphere, make_frame

from geosuction import Intrinsics, write_frame
from geosuction.cli import cli

from .conftest import ROOT, run_cli

EXAMPLE = ROOT / "examples" / "data" / "boxes_on_plane.npz"
CARTONS = ROOT / "examples" / "data" / "cartons_848x480.npz"
K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)


run = run_cli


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


# --------------------------------------------------------------------------- batches, resume


def _records(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def _comparable(rec):
    rec = {k: v for k, v in rec.items() if k != "timings_ms"}
    rec["objects"] = [{k: v for k, v in o.items() if k != "timings_ms"} for o in rec["objects"]]
    return rec


@pytest.fixture
def five_frames(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    for k in range(5):
        f = make_frame([Plane((0, 0, -1.0), 0.6), Box((0.005 * k, 0, 0.57), (0.05, 0.04, 0.06))],
                       K, noise_m=0.0005, rng=k)
        write_frame(d / f"f{k}.npz", f)
    return d


def test_directories_globs_and_jobs_give_the_serial_results(five_frames, tmp_path):
    serial, pooled = tmp_path / "serial.jsonl", tmp_path / "pooled.jsonl"
    r = run("score", five_frames, "--jobs", 1, "--method", "ransac", "--out", serial)
    assert r.exit_code == 0, r.output
    r = run("score", str(five_frames / "f*.npz"), "--jobs", 2, "--method", "ransac",
            "--out", pooled)
    assert r.exit_code == 0, r.output
    a, b = _records(serial), _records(pooled)
    assert [x["frame"] for x in a] == [f"f{k}" for k in range(5)]
    assert [_comparable(x) for x in a] == [_comparable(x) for x in b]


def test_an_interrupted_run_resumes_without_redoing_or_losing_frames(five_frames, tmp_path,
                                                                     monkeypatch):
    import geosuction.batch as batch
    from geosuction.service import score_files

    full = tmp_path / "full.jsonl"
    assert run("score", five_frames, "--jobs", 1, "--out", full).exit_code == 0
    out = tmp_path / "part.jsonl"
    real, calls = batch.score_frame, []

    def crash_on_third(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the third frame
        return real(*args, **kwargs)

    monkeypatch.setattr(batch, "score_frame", crash_on_third)
    with pytest.raises(KeyboardInterrupt):
        for _ in score_files([five_frames], jobs=1, out=out):
            pass
    assert [x["frame"] for x in _records(out)] == ["f0", "f1"]  # both finished frames kept
    monkeypatch.setattr(batch, "score_frame", real)
    with open(out, "a") as fh:
        fh.write('{"frame_id": "cut mid-li')  # and a line cut by a kill
    r = run("score", five_frames, "--jobs", 1, "--out", out, "--resume", "--json")
    assert r.exit_code == 0, r.output
    assert [json.loads(x)["frame"] for x in r.stdout.splitlines()] == ["f2", "f3", "f4"]
    # the cut line is kept (resume never truncates) and skipped; nothing twice, nothing missing
    lines = out.read_text().splitlines()
    assert lines.count('{"frame_id": "cut mid-li') == 1
    resumed = [json.loads(x) for x in lines if x != '{"frame_id": "cut mid-li']
    assert sorted(x["frame"] for x in resumed) == [f"f{k}" for k in range(5)]
    by_frame = {x["frame"]: _comparable(x) for x in resumed}
    assert by_frame == {x["frame"]: _comparable(x) for x in _records(full)}
    # a second resume scores nothing and keeps the exit code of the results
    r = run("score", five_frames, "--out", out, "--resume", "--json")
    assert r.exit_code == 0 and r.stdout == "" and out.read_text().splitlines() == lines


def test_a_killed_process_keeps_every_finished_frame(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    d = tmp_path / "cartons"
    d.mkdir()
    for k in range(5):
        (d / f"c{k}.npz").write_bytes(CARTONS.read_bytes())
    out = tmp_path / "r.jsonl"
    cmd = [sys.executable, "-m", "geosuction", "score", str(d), "--method", "ransac",
           "--jobs", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if out.exists() and out.read_text().count("\n") >= 1:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = [json.loads(x)["frame"] for x in out.read_text().splitlines()]
    assert 1 <= len(kept) < 5
    done = subprocess.run(cmd + ["--resume", "--json"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    again = [json.loads(x)["frame"] for x in done.stdout.splitlines()]
    assert sorted(kept + again) == [f"c{k}" for k in range(5)]
    assert sorted(json.loads(x)["frame"] for x in out.read_text().splitlines()) == sorted(
        kept + again)


def test_only_fallback_grasps_exit_three(tmp_path):
    f = make_frame([Plane((0, 0, -1.0), 0.6), Sphere((0, 0, 0.57), 0.025)], K)
    p = write_frame(tmp_path / "sphere.npz", f)
    r = run("score", p, "--s-min", "0.99", "--json")
    assert r.exit_code == 3, r.output
    grasp = json.loads(r.stdout)["objects"][0]["grasp"]
    assert grasp is not None and grasp["fallback"] is True
    assert "fallback" in run("score", p, "--s-min", "0.99").stdout


# --------------------------------------------------------------------------- output safety


def test_outputs_never_overwrite_an_input(frame_path):
    before = frame_path.read_bytes()
    for args in (("--out", frame_path), ("--overlay", frame_path)):
        r = run("score", frame_path, *args)
        assert r.exit_code == 2
        assert r.stderr.strip().splitlines() == [
            f"geosuction score: {args[0]}: {frame_path} is an input file; refusing to write over it"]
    assert frame_path.read_bytes() == before


def test_two_outputs_on_one_path_are_refused(frame_path, tmp_path):
    same = tmp_path / "x.png"
    r = run("score", frame_path, "--out", same, "--overlay", same)
    assert r.exit_code == 2 and "are the same file" in r.stderr and not same.exists()
    assert len(r.stderr.strip().splitlines()) == 1


def test_trailing_slash_is_a_directory_and_parents_are_created(frame_path, tmp_path):
    r = run("score", frame_path, "--out", f"{tmp_path}/new/deeper/", "--overlay",
            f"{tmp_path}/pngs/")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "new" / "deeper" / "results.jsonl").is_file()
    assert (tmp_path / "pngs" / "box_sobel.png").read_bytes()[:4] == b"\x89PNG"
    r = run("score", frame_path, "--out", tmp_path / "made" / "r.json")
    assert r.exit_code == 0 and json.loads((tmp_path / "made" / "r.json").read_text())["frames"]


def test_an_unusable_output_fails_before_scoring(frame_path, tmp_path, monkeypatch):
    import geosuction.batch as batch

    monkeypatch.setattr(batch, "score_frame", lambda *a, **k: pytest.fail("scored anyway"))
    (tmp_path / "file").write_text("not a directory")
    r = run("score", frame_path, "--out", tmp_path / "file" / "r.jsonl")
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert r.stderr.strip().splitlines() == [
        f"geosuction score: --out: cannot create directory {tmp_path / 'file'}: "
        "a file of that name is in the way"]
    r = run("score", frame_path, "--overlay", tmp_path / "file" / "o.png")
    assert r.exit_code == 2 and "--overlay: cannot create directory" in r.stderr
    r = run("score", frame_path, "--resume", "--out", tmp_path / "r.json")
    assert r.exit_code == 2 and "resume needs a JSON-lines results file" in r.stderr


def test_outputs_get_the_umask_permissions(frame_path, tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        stale = tmp_path / "o.png"
        stale.write_bytes(b"old")
        os.chmod(stale, 0o644)
        for out in ("r.jsonl", "r.json"):
            r = run("score", frame_path, "--out", tmp_path / out, "--overlay", stale)
            assert r.exit_code == 0, r.output
            for p in (tmp_path / out, stale):
                assert stat.S_IMODE(p.stat().st_mode) == 0o644, p
        assert stale.read_bytes()[:4] == b"\x89PNG"
    finally:
        os.umask(old)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


@pytest.mark.parametrize("text", ["0,0,-1", "1,0,0", "0,0,0", "a,b,c"])
def test_a_bad_approach_is_an_option_error_before_any_frame(frame_path, text):
    r = CliRunner().invoke(cli, ["score", str(frame_path), "--approach", text])
    assert r.exit_code == 2
    assert "--approach" in r.stderr and str(frame_path) not in r.stderr  # not the frame's fault
