"""``geosuction capture | pick | run`` through click's CliRunner, no hardware.

``pick --dry-run`` plans are checked against pose math done here from the
scored grasp (scipy for the rotations); robot runs use the in-memory RTDE
stand-ins of ``test_ur``; captures read recordings made with a software device.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from geosuction.cli import cli
from geosuction.frame import Frame, Intrinsics
from geosuction.io import read_frame, write_frame

EXAMPLE_CELL = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"

# camera 0.60 m above a table at base z = 0.02, looking straight down
CAM2BASE = np.array([
    [1.0, 0.0, 0.0, 0.30],
    [0.0, -1.0, 0.0, -0.65],
    [0.0, 0.0, -1.0, 0.62],
    [0.0, 0.0, 0.0, 1.0],
])
K = Intrinsics(200.0, 200.0, 79.5, 59.5, 160, 120)


def scene(with_pose=True, with_masks=True, timestamp_s=100.0):
    """A 60 x 40 px box top 5 cm above the table."""
    depth = np.full((120, 160), 0.60, np.float32)
    mask = np.zeros((1, 120, 160), bool)
    mask[0, 40:80, 50:110] = True
    depth[mask[0]] = 0.55
    rgb = np.full((120, 160, 3), 120, np.uint8)
    rgb[mask[0]] = (200, 180, 40)
    return Frame(rgb, depth, K, masks=mask if with_masks else None,
                 labels=("carton",) if with_masks else None,
                 cam2base=CAM2BASE if with_pose else None, timestamp_s=timestamp_s)


@pytest.fixture
def scene_file(tmp_path):
    return write_frame(tmp_path / "scene.npz", scene())


@pytest.fixture
def trusting_cell(tmp_path):
    """The example cell, told to plan with each frame's own cam2base."""
    text = EXAMPLE_CELL.read_text().replace('mount = "eye_in_hand"\n',
                                            'mount = "eye_in_hand"\ntrust_frame_cam2base = true\n')
    path = tmp_path / "trusting.toml"
    path.write_text(text)
    return path


def test_pick_dry_run_plan_matches_independent_pose_math(scene_file, trusting_cell):
    from geosuction.cell import load_cell_config
    from geosuction.pipeline import score_frame

    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--dry-run", "--json",
                                      "--config", str(trusting_cell)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    np.testing.assert_allclose(data["cam2base"], CAM2BASE)
    plans = data["objects"][0]["plans"]
    assert plans and all(p["reason"] is None for p in plans)
    cell = load_cell_config(EXAMPLE_CELL)
    # the same grasps, scored here, then moved to the base frame by hand
    grasps = score_frame(read_frame(scene_file), method="sobel", rng=0).objects[0].candidates
    assert len(plans) == min(len(grasps), cell.max_attempts)
    R_cb, t_cb = CAM2BASE[:3, :3], CAM2BASE[:3, 3]
    capture_x = Rotation.from_rotvec(cell.capture_pose[3:]).as_matrix()[:, 0]
    for plan, g in zip(plans, grasps):
        p_base = R_cb @ g.point_m + t_cb
        a_base = R_cb @ g.approach
        steps = {s["name"]: s for s in plan["steps"]}
        expected = {
            "pregrasp": p_base - cell.standoff_m * a_base,
            "contact": p_base + cell.press_m * a_base,
            "lift": p_base + cell.press_m * a_base + [0, 0, cell.lift_m],
        }
        for name, xyz in expected.items():
            pose = np.array(steps[name]["pose"])
            np.testing.assert_allclose(pose[:3], xyz, atol=2e-6)
            R = Rotation.from_rotvec(pose[3:]).as_matrix()
            np.testing.assert_allclose(R[:, 2], a_base, atol=1e-5)  # tool z = approach
            x_ref = capture_x - (capture_x @ a_base) * a_base
            np.testing.assert_allclose(R[:, 0], x_ref / np.linalg.norm(x_ref), atol=1e-5)
        np.testing.assert_allclose(steps["dropoff"]["pose"], cell.dropoff_pose, atol=1e-6)
        np.testing.assert_allclose(steps["capture"]["pose"], cell.capture_pose, atol=1e-6)
        assert steps["vacuum_on"]["value"] is True and steps["vacuum_off"]["value"] is False
        assert [s["name"] for s in plan["steps"]].index("vacuum_on") == 2
    # the box top is at base z = 0.62 - 0.55 = 0.07 m
    assert np.array(plans[0]["steps"][1]["pose"])[2] == pytest.approx(0.07 - cell.press_m, abs=1e-5)


def test_the_cell_calibration_wins_over_the_frame_cam2base(scene_file):
    from geosuction.cell import load_cell_config

    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--dry-run", "--json",
                                      "--config", str(EXAMPLE_CELL)])
    assert result.exit_code in (0, 1), result.output
    used = np.array(json.loads(result.stdout)["cam2base"])
    np.testing.assert_allclose(used, load_cell_config(EXAMPLE_CELL).camera_to_base(), atol=1e-9)
    assert not np.allclose(used, CAM2BASE)


def test_pick_dry_run_text_shows_poses_and_io(scene_file):
    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--dry-run", "--config",
                                      str(EXAMPLE_CELL)])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "object 0 (carton):" in out
    assert "moveL    pregrasp" in out and "moveL    contact" in out
    assert "standard digital out 0 := True" in out and "standard digital out 0 := False" in out
    assert "digital in 0 == True" in out


def test_pick_dry_run_refuses_outside_workspace(scene_file, tmp_path):
    cfg = tmp_path / "small.toml"
    cfg.write_text("[camera]\ntrust_frame_cam2base = true\n[io]\nseal_input_kind = \"digital\"\n"
                   "[workspace]\nmin_m = [-0.1, -0.1, 0.3]\nmax_m = [0.1, 0.1, 0.9]\n")
    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--dry-run", "--config", str(cfg)])
    assert result.exit_code == 1
    assert "refused: pregrasp position" in result.stdout and "outside the workspace box" in result.stdout


def test_pick_needs_a_camera_pose_and_a_robot(tmp_path):
    bare = write_frame(tmp_path / "bare.npz", scene(with_pose=False))
    result = CliRunner().invoke(cli, ["pick", str(bare), "--dry-run"])
    assert result.exit_code == 2
    assert "no camera pose" in result.stderr
    result = CliRunner().invoke(cli, ["pick", str(bare)])
    assert result.exit_code == 2 and "needs --robot HOST and --config" in result.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[io]\nvacum_output = 1\n")
    result = CliRunner().invoke(cli, ["pick", str(bare), "--dry-run", "--config", str(bad)])
    assert result.exit_code == 2 and "unknown key 'vacum_output'" in result.stderr


def test_pick_uses_the_cell_camera_pose_when_the_frame_has_none(tmp_path):
    bare = write_frame(tmp_path / "bare.npz", scene(with_pose=False))
    cfg = tmp_path / "fixed.toml"
    rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in CAM2BASE)
    cfg.write_text(f'[camera]\nmount = "fixed"\ncam2base = [{rows}]\n[io]\nseal_input_kind = "digital"\n')
    result = CliRunner().invoke(cli, ["pick", str(bare), "--dry-run", "--json", "--config",
                                      str(cfg)])
    assert result.exit_code == 0, result.output
    np.testing.assert_allclose(json.loads(result.stdout)["cam2base"], CAM2BASE)


def _fake_connect(monkeypatch, **robot_kw):
    from geosuction.adapters import ur

    from .fake_rtde import FakeRobot, interfaces

    robot = FakeRobot(**robot_kw)
    monkeypatch.setattr(ur, "connect", lambda host: interfaces(robot))
    return robot


def test_pick_executes_on_a_fake_robot(scene_file, monkeypatch):
    robot = _fake_connect(monkeypatch, seals=[False, True])
    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--robot", "127.0.0.1",
                                      "--config", str(EXAMPLE_CELL), "--json"])
    assert result.exit_code == 0, result.output
    outcome = json.loads(result.stdout.strip().splitlines()[-1])
    assert outcome["status"] == "picked"
    assert [a["status"] for a in outcome["attempts"]] == ["no_seal", "picked"]
    assert robot.calls[0][1] == "setTcp" and robot.tcp_offset == [0.0, 0.0, 0.215, 0, 0, 0]
    assert not robot.vacuum


def test_pick_reports_a_protective_stop(scene_file, monkeypatch):
    _fake_connect(monkeypatch, fail_on=("moveL", 1))
    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--robot", "127.0.0.1",
                                      "--config", str(EXAMPLE_CELL)])
    assert result.exit_code == 1
    assert "protective stop while moving to contact" in result.stderr
    assert "motion stopped, vacuum off" in result.stderr


def test_pick_interrupted_stops_the_arm_and_vents(scene_file, monkeypatch):
    robot = _fake_connect(monkeypatch, fail_on=("moveL", 1), failure="interrupt")
    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--robot", "127.0.0.1",
                                      "--config", str(EXAMPLE_CELL)])
    assert result.exit_code == 1
    assert "interrupted: interrupted (KeyboardInterrupt) while moving to contact" in result.stderr
    assert result.stderr.strip().endswith("motion stopped, vacuum off")
    assert robot.names()[-2:] == ["stopL", "setStandardDigitalOut"] and not robot.vacuum


def test_pick_without_a_seal_sensor_reports_unverified(scene_file, tmp_path, monkeypatch):
    text = EXAMPLE_CELL.read_text().replace(
        'seal_input_kind = "digital"', 'seal_check = "none"\nacknowledge_unverified_picks = true')
    cfg = tmp_path / "nosensor.toml"
    cfg.write_text(text)
    robot = _fake_connect(monkeypatch)
    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--robot", "127.0.0.1",
                                      "--config", str(cfg), "--json"])
    assert result.exit_code == 0, result.output
    outcome = json.loads(result.stdout.strip().splitlines()[-1])
    assert outcome["status"] == "unverified"
    assert "getDigitalInState" not in robot.names()
    # without the acknowledgement the cell file is refused before anything connects
    cfg.write_text(text.replace("acknowledge_unverified_picks = true\n", ""))
    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--robot", "127.0.0.1",
                                      "--config", str(cfg)])
    assert result.exit_code == 2 and "needs acknowledge_unverified_picks = true" in result.stderr


# ----------------------------------------------------------------------------- capture

@pytest.fixture
def rs():
    return pytest.importorskip("pyrealsense2",
                               reason="pyrealsense2 not installed (extra 'realsense')")


@pytest.fixture
def recording(tmp_path, rs):
    from geosuction.adapters.realsense import write_recording

    frames = [scene(with_masks=False, timestamp_s=50.0 + k / 30).replace(
        depth_m=scene().depth_m + np.float32(0.001 * k)) for k in range(4)]
    return write_recording(tmp_path / "run.db3", frames)


def test_capture_from_recording_with_averaging(recording, tmp_path):
    out = tmp_path / "cap.npz"
    result = CliRunner().invoke(cli, ["capture", "--from-recording", str(recording), "--out",
                                      str(out), "--frames", "2", "--average", "2"])
    assert result.exit_code == 0, result.output
    a = read_frame(tmp_path / "cap_000.npz")
    b = read_frame(tmp_path / "cap_001.npz")
    # frames 0+1 and 2+3 averaged: +0.5 mm and +2.5 mm over the table at 0.60 m
    assert np.median(a.depth_m) == pytest.approx(0.6005, abs=2e-4)
    assert np.median(b.depth_m) == pytest.approx(0.6025, abs=2e-4)
    assert a.intrinsics == K
    result = CliRunner().invoke(cli, ["capture", "--from-recording", str(recording), "--out",
                                      str(out), "--frames", "3", "--average", "2"])
    assert result.exit_code == 2 and "fewer than --frames 3" in result.stderr


def test_capture_stores_the_cell_camera_pose(recording, tmp_path):
    out = tmp_path / "posed.npz"
    result = CliRunner().invoke(cli, ["capture", "--from-recording", str(recording), "--out",
                                      str(out), "--config", str(EXAMPLE_CELL)])
    assert result.exit_code == 0, result.output
    from geosuction.cell import load_cell_config

    np.testing.assert_allclose(read_frame(out).cam2base,
                               load_cell_config(EXAMPLE_CELL).camera_to_base(), atol=1e-12)


def test_capture_errors(tmp_path):
    runner = CliRunner()
    result = runner.invoke(cli, ["capture"])
    assert result.exit_code == 2 and "exactly one of --out" in result.stderr
    result = runner.invoke(cli, ["capture", "--record", str(tmp_path / "x.bag"), "--seconds", "1"])
    assert result.exit_code == 2 and ".db3" in result.stderr
    result = runner.invoke(cli, ["capture", "--record", str(tmp_path / "x.db3")])
    assert result.exit_code == 2 and "--record needs --seconds" in result.stderr


def test_capture_live_without_a_camera_says_so(tmp_path, rs):
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected here")
    result = CliRunner().invoke(cli, ["capture", "--out", str(tmp_path / "f.npz")])
    assert result.exit_code == 2
    assert "no RealSense device found" in result.stderr


def test_score_scores_every_frame_of_a_recording(recording):
    result = CliRunner().invoke(cli, ["score", str(recording), "--json"])
    assert result.exit_code == 0, result.output
    lines = [json.loads(x) for x in result.stdout.strip().splitlines()]
    assert len(lines) == 4
    assert all(rec["n_grasps"] >= 1 for rec in lines)


def test_run_closed_loop_on_a_replayed_camera(recording, monkeypatch):
    robot = _fake_connect(monkeypatch)
    result = CliRunner().invoke(cli, ["run", "--robot", "127.0.0.1", "--camera", str(recording),
                                      "--config", str(EXAMPLE_CELL), "--detector", "plane",
                                      "--max-cycles", "2", "--json"])
    assert result.exit_code == 0, result.output
    outcomes = [json.loads(x) for x in result.stdout.strip().splitlines()]
    assert outcomes and all(o["status"] == "picked" for o in outcomes)
    # every cycle starts at the capture pose and ends there
    from geosuction.cell import load_cell_config

    capture = load_cell_config(EXAMPLE_CELL).capture_pose
    moves = robot.moves()
    np.testing.assert_allclose(moves[0][2][0], capture)
    np.testing.assert_allclose(moves[-1][2][0], capture)
    assert math.isfinite(moves[1][2][0][2])


def test_missing_ur_extra_names_the_install(scene_file, monkeypatch):
    import sys

    for name in ("rtde_control", "rtde_receive", "rtde_io"):
        monkeypatch.setitem(sys.modules, name, None)
    result = CliRunner().invoke(cli, ["pick", str(scene_file), "--robot", "127.0.0.1",
                                      "--config", str(EXAMPLE_CELL)])
    assert result.exit_code == 2
    assert "pip install 'geosuction[ur]'" in result.stderr


def test_missing_realsense_extra_names_the_install(recording, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    result = CliRunner().invoke(cli, ["capture", "--from-recording", str(recording), "--out",
                                      str(tmp_path / "f.npz")])
    assert result.exit_code == 2
    assert "pip install 'geosuction[realsense]'" in result.stderr


# ----------------------------------------------------------------------------- issue 22 defect 11


@pytest.mark.parametrize("old, new", [
    ('seal_input_kind = "digital"', 'seal_input_kind = "analog"\nseal_threshold_v = -inf'),
    ('seal_input_kind = "digital"', 'seal_input_kind = "analog"\nseal_threshold_v = -5.0'),
    ("vacuum_output = 0", "vacuum_output = 1000000000"),
    ("seal_input = 0", "seal_input = 99"),
    ("dwell_s = 0.4 ", "dwell_s = 1e9 "),
])
def test_pick_dry_run_refuses_a_cell_beyond_the_io_and_the_executor(scene_file, tmp_path, old,
                                                                   new):
    text = EXAMPLE_CELL.read_text()
    if "seal_threshold_v" in new:
        text = text.replace("seal_threshold_v = 2.5\n", "")
    assert old in text
    cell = tmp_path / "cell.toml"
    cell.write_text(text.replace(old, new, 1))
    r = CliRunner().invoke(cli, ["pick", str(scene_file), "--dry-run", "--config", str(cell)])
    assert r.exit_code == 2, r.output
    assert r.stderr.count("\n") == 1 and "cell.toml" in r.stderr and "Traceback" not in r.output


def test_pick_with_a_stuck_seal_sensor_stops_and_vents(scene_file, monkeypatch):
    robot = _fake_connect(monkeypatch)
    from .fake_rtde import FakeReceive

    monkeypatch.setattr(FakeReceive, "getDigitalInState",
                        lambda self, i: self.r.enter("receive", "getDigitalInState", i) or True)
    r = CliRunner().invoke(cli, ["pick", str(scene_file), "--robot", "127.0.0.1",
                                 "--config", str(EXAMPLE_CELL)])
    assert r.exit_code == 1, r.output  # made safe: the robot stopped
    assert "seal sensor stuck" in r.stderr and "vacuum off" in r.stderr
    assert not robot.vacuum and not any(c[1] == "setStandardDigitalOut" and c[2][1]
                                        for c in robot.log)
