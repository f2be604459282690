"""UR adapter: pose math against scipy, plans, safety, and execution on in-memory robots.

The stand-ins in ``fake_rtde`` have the method names and signatures of
ur_rtde 1.6 (checked here against the installed package when it is there),
record every call, and simulate a seal, no seal, a seal lost in the lift, a
contact, a lost connection and a protective stop. No robot and no ur_rtde
needed. Fault injection at every call index is in ``test_ur_faults.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geosuction.adapters import ur
from geosuction.cell import (
    CellConfig,
    Conveyor,
    cell_config_from_mapping,
    load_cell_config,
    matrix_to_pose,
    matrix_to_rotvec,
    pose_to_matrix,
    rotvec_to_matrix,
)
from geosuction.result import FrameResult, Grasp, ObjectResult

from .fake_rtde import FakeControl, FakeIO, FakeReceive, FakeRobot, interfaces

# ----------------------------------------------------------------------------- fixtures

# Camera 0.6 m above the table looking straight down: camera z = base -z.
CAM2BASE = np.array([
    [1.0, 0.0, 0.0, 0.10],
    [0.0, -1.0, 0.0, -0.60],
    [0.0, 0.0, -1.0, 0.70],
    [0.0, 0.0, 0.0, 1.0],
])


def make_grasp(point_cam, approach_cam=(0.0, 0.0, 1.0), score=0.9, with_base=False):
    from geosuction.pose import grasp_pose

    T = grasp_pose(np.asarray(point_cam, float), np.asarray(approach_cam, float))
    return Grasp(
        pixel_uv=(10, 10), point_m=np.asarray(point_cam, float),
        normal=-np.asarray(approach_cam, float), approach=np.asarray(approach_cam, float),
        grasp2cam=T, score=score, flatness=0.95, tilt_deg=0.0, method="sobel",
        grasp2base=CAM2BASE @ T if with_base else None,
    )


def make_object(points, index=0, label="carton"):
    grasps = tuple(make_grasp(p, score=0.9 - 0.1 * k) for k, p in enumerate(points))
    return ObjectResult(index=index, label=label, grasp=grasps[0], reason=None, candidates=grasps,
                        n_pixels=100, n_valid=100)


def base_config(**kw):
    defaults = {
        "mount": "fixed", "cam2base": CAM2BASE, "tcp_offset": [0, 0, 0.2, 0, 0, 0],
        "workspace_min_m": [-0.8, -1.0, 0.0], "workspace_max_m": [0.8, 0.0, 0.9],
        "max_approach_tilt_rad": math.radians(30), "standoff_m": 0.08, "press_m": 0.005, "lift_m": 0.12,
        "dropoff_pose": [0.5, -0.3, 0.4, math.pi, 0, 0], "capture_pose": [0.1, -0.6, 0.5, math.pi, 0, 0],
        "vacuum_output": 3, "seal_input_kind": "digital", "seal_input": 2, "max_attempts": 3,
    }
    defaults.update(kw)
    return CellConfig(**defaults)


# ----------------------------------------------------------------------------- pose math


def _random_rotations(n, seed):
    rng = np.random.default_rng(seed)
    rots = list(Rotation.random(n, random_state=seed))
    # angles at and near the awkward places: 0, pi, pi - eps, axis-aligned pi turns
    for axis in np.eye(3):
        rots.append(Rotation.from_rotvec(axis * math.pi))
        rots.append(Rotation.from_rotvec(axis * (math.pi - 1e-7)))
        rots.append(Rotation.from_rotvec(axis * 1e-9))
    v = rng.normal(size=3)
    rots.append(Rotation.from_rotvec(v / np.linalg.norm(v) * math.pi))
    rots.append(Rotation.identity())
    return rots


def test_rotvec_to_matrix_matches_scipy():
    for rot in _random_rotations(200, 1):
        rv = rot.as_rotvec()
        np.testing.assert_allclose(rotvec_to_matrix(rv), rot.as_matrix(), atol=1e-12)


def test_matrix_to_rotvec_round_trips_against_scipy():
    for rot in _random_rotations(200, 2):
        rv = matrix_to_rotvec(rot.as_matrix())
        assert np.linalg.norm(rv) <= math.pi + 1e-9
        # the same rotation (near pi the vector's sign is ambiguous, the rotation is not)
        np.testing.assert_allclose(Rotation.from_rotvec(rv).as_matrix(), rot.as_matrix(),
                                   atol=1e-9)
        ref = rot.as_rotvec()
        if np.linalg.norm(ref) < math.pi - 1e-3:
            np.testing.assert_allclose(rv, ref, atol=1e-9)


def test_pose_matrix_round_trip():
    rng = np.random.default_rng(3)
    for rot in _random_rotations(50, 4):
        t = rng.uniform(-1, 1, 3)
        pose = np.concatenate([t, rot.as_rotvec()])
        T = pose_to_matrix(pose)
        np.testing.assert_allclose(T[:3, :3], rot.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(T)), T, atol=1e-9)


def test_pose_validation_names_the_argument():
    with pytest.raises(ValueError, match="pose must be a UR pose"):
        pose_to_matrix([1, 2, 3])
    with pytest.raises(ValueError, match="pose must be finite"):
        pose_to_matrix([0, 0, 0, np.nan, 0, 0])


def test_tool_orientation_z_is_approach_and_x_follows_reference():
    rng = np.random.default_rng(5)
    for _ in range(100):
        a = rng.normal(size=3)
        ref = rng.normal(size=3)
        R = ur.tool_orientation(a, ref)
        z = a / np.linalg.norm(a)
        np.testing.assert_allclose(R[:, 2], z, atol=1e-12)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        # x is the reference with its approach component removed: the in-plane
        # direction closest to the reference (independent of the implementation)
        x_expected = ref - (ref @ z) * z
        np.testing.assert_allclose(R[:, 0], x_expected / np.linalg.norm(x_expected), atol=1e-9)
    # reference parallel to the approach still gives a valid frame
    R = ur.tool_orientation([0, 0, -1], [0, 0, 1])
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_eye_in_hand_composition_against_independent_chain():
    rng = np.random.default_rng(6)
    cam_rot = Rotation.from_euler("xyz", [3, -2, 91], degrees=True)
    cam_t = np.array([0.05, -0.03, 0.08])
    cam2flange = np.eye(4)
    cam2flange[:3, :3] = cam_rot.as_matrix()
    cam2flange[:3, 3] = cam_t
    tcp = np.array([0.0, 0.01, 0.21, 0.0, 0.0, 0.3])
    capture = np.array([0.3, -0.5, 0.6, 3.0, 0.4, -0.2])
    cfg = CellConfig(mount="eye_in_hand", cam2flange=cam2flange, tcp_offset=tcp,
                     capture_pose=capture, seal_input_kind="digital")
    C = cfg.camera_to_base()
    # independent: flange pose from the TCP pose and offset by scipy, then chain points
    r_tcp2base = Rotation.from_rotvec(capture[3:])
    r_tcp2flange = Rotation.from_rotvec(tcp[3:])
    r_flange2base = r_tcp2base * r_tcp2flange.inv()
    t_flange2base = capture[:3] - r_flange2base.apply(tcp[:3])
    for p in rng.uniform(-1, 1, (20, 3)):
        expected = r_flange2base.apply(cam_rot.apply(p) + cam_t) + t_flange2base
        np.testing.assert_allclose(C[:3, :3] @ p + C[:3, 3], expected, atol=1e-12)
    # a pose read from the robot overrides the configured capture pose
    other = capture + np.array([0.1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(cfg.camera_to_base(other)[:3, 3], C[:3, 3] + [0.1, 0, 0],
                               atol=1e-12)


# ----------------------------------------------------------------------------- plans


def test_plan_poses_match_independent_geometry():
    cfg = base_config()
    point_cam = np.array([0.02, -0.01, 0.55])
    plan = ur.plan_pick(make_grasp(point_cam), cfg, cam2base=CAM2BASE)
    assert plan.ok, plan.reason
    p_base = CAM2BASE[:3, :3] @ point_cam + CAM2BASE[:3, 3]
    a_base = CAM2BASE[:3, :3] @ [0, 0, 1.0]  # = (0, 0, -1): straight down
    np.testing.assert_allclose(a_base, [0, 0, -1])
    contact = np.array(plan.step("contact").pose)
    pre = np.array(plan.step("pregrasp").pose)
    lift = np.array(plan.step("lift").pose)
    np.testing.assert_allclose(contact[:3], p_base + 0.005 * a_base, atol=1e-12)
    np.testing.assert_allclose(pre[:3], p_base - 0.08 * a_base, atol=1e-12)
    np.testing.assert_allclose(lift[:3], contact[:3] + [0, 0, 0.12], atol=1e-12)
    for pose in (contact, pre, lift):
        R = Rotation.from_rotvec(pose[3:]).as_matrix()
        np.testing.assert_allclose(R[:, 2], a_base, atol=1e-9)  # tool z along the approach
        # tool x stays with the capture pose's x (no wrist spin for a round cup)
        np.testing.assert_allclose(R[:, 0], Rotation.from_rotvec(cfg.capture_pose[3:]).as_matrix()[:, 0],
                                   atol=1e-9)
    assert [s.name for s in plan.steps] == [
        "pregrasp", "contact", "vacuum_on", "dwell", "seal", "lift", "dropoff", "vacuum_off",
        "release", "capture",
    ]


def test_plan_uses_grasp2base_and_tilted_approach():
    cfg = base_config()
    tilt = math.radians(20)
    approach_cam = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    g = make_grasp([0.0, 0.0, 0.5], approach_cam, with_base=True)
    plan = ur.plan_pick(g, cfg)  # no cam2base needed: the grasp has grasp2base
    assert plan.ok
    R = pose_to_matrix(plan.step("contact").pose)[:3, :3]
    expected_axis = CAM2BASE[:3, :3] @ approach_cam
    np.testing.assert_allclose(R[:, 2], expected_axis, atol=1e-9)
    assert math.degrees(math.acos(-expected_axis[2])) == pytest.approx(20.0)


def test_refusals_name_the_problem_and_send_nothing():
    cfg = base_config()
    cases = {
        "outside the workspace box": make_grasp([0.0, 0.0, 0.9]),  # below the table: z < 0
        "tilts 40.0 deg": make_grasp([0, 0, 0.5], [math.sin(math.radians(40)), 0,
                                                   math.cos(math.radians(40))]),
        "no camera pose": None,
    }
    for why, g in cases.items():
        if g is None:  # no cam2base anywhere: not given, not in the grasp, not in the cell
            plan = ur.plan_pick(make_grasp([0, 0, 0.5]), base_config(cam2base=None))
        else:
            plan = ur.plan_pick(g, cfg, cam2base=CAM2BASE)
        assert not plan.ok and why in plan.reason and plan.steps == ()
        robot = FakeRobot()
        with pytest.raises(ValueError, match="refusing to execute"):
            ur.execute_plan(plan, *interfaces(robot), cfg, sleep=lambda s: None)
        assert robot.calls == []
    nan = make_grasp([0, 0, 0.5])
    bad = Grasp(**{**nan.__dict__, "grasp2cam": np.full((4, 4), np.nan)})
    plan = ur.plan_pick(bad, cfg, cam2base=CAM2BASE)
    assert not plan.ok and "not finite" in plan.reason
    # a drop-off outside the box refuses the whole plan
    plan = ur.plan_pick(make_grasp([0, 0, 0.5]), base_config(dropoff_pose=[2.0, 0, 0.3, 0, 0, 0]),
                        cam2base=CAM2BASE)
    assert not plan.ok and "dropoff position" in plan.reason


@pytest.mark.parametrize("robot_kw, message", [
    ({"safety_limits_ok": False}, "outside its safety limits"),
    ({"ik_ok": False}, "no inverse-kinematics solution within the joint limits"),
])
def test_controller_checks_refuse_before_motion(robot_kw, message):
    robot = FakeRobot(**robot_kw)
    cfg = base_config()
    plan = ur.plan_pick(make_grasp([0, 0, 0.5]), cfg, cam2base=CAM2BASE)
    with pytest.raises(ValueError, match=message):
        ur.execute_plan(plan, *interfaces(robot), cfg, sleep=lambda s: None)
    assert robot.moves() == [] and robot.calls == []
    # in a pick the candidate is refused (nothing sent) and the next one tried
    out = ur.pick_object(make_object([[0, 0, 0.5], [0.03, 0, 0.5]]), *interfaces(robot), cfg,
                         cam2base=CAM2BASE, sleep=lambda s: None)
    assert out.status == "failed" and [a.status for a in out.attempts] == ["refused"] * 2
    assert message in out.attempts[0].reason and robot.calls == []


# ----------------------------------------------------------------------------- execution


def test_successful_pick_sequence():
    robot = FakeRobot()
    cfg = base_config(dwell_s=0.4, release_s=0.3)
    slept = []
    obj = make_object([[0.0, 0.0, 0.5]])
    out = ur.pick_object(obj, *interfaces(robot), cfg, cam2base=CAM2BASE, sleep=slept.append)
    assert out.status == "picked" and [a.status for a in out.attempts] == ["picked"]
    # the seal sensor is read before the vacuum goes on (it must say "open"), after the
    # dwell and after the lift
    assert robot.names() == [
        "moveL", "moveL", "getDigitalInState", "setStandardDigitalOut", "getDigitalInState",
        "moveL", "getDigitalInState", "moveL", "setStandardDigitalOut", "moveL",
    ]
    assert robot.calls[3][2] == (3, True) and robot.calls[8][2] == (3, False)
    assert robot.calls[2][2] == (2,) and robot.calls[4][2] == (2,)
    assert slept == [0.4, 0.3]
    plan = ur.plan_pick(obj.grasp, cfg, cam2base=CAM2BASE)
    sent = [c[2][0] for c in robot.moves()]
    expected = [plan.step(n).pose for n in ("pregrasp", "contact", "lift", "dropoff", "capture")]
    np.testing.assert_allclose(np.array(sent), np.array(expected), atol=0)
    speeds = [c[2][1] for c in robot.moves()]
    assert speeds == [cfg.speed_mps, cfg.approach_speed_mps, cfg.approach_speed_mps,
                      cfg.speed_mps, cfg.speed_mps]
    assert not robot.vacuum


def test_no_seal_retreats_and_tries_next_candidate():
    robot = FakeRobot(seals=[False, True])
    cfg = base_config()
    obj = make_object([[0.0, 0.0, 0.5], [0.03, 0.0, 0.5], [0.0, 0.03, 0.5]])
    out = ur.pick_object(obj, *interfaces(robot), cfg, cam2base=CAM2BASE, sleep=lambda s: None)
    assert out.status == "picked"
    assert [(a.candidate, a.status) for a in out.attempts] == [(0, "no_seal"), (1, "picked")]
    moves = [c[2][0] for c in robot.moves()]
    p0 = ur.plan_pick(obj.candidates[0], cfg, cam2base=CAM2BASE)
    p1 = ur.plan_pick(obj.candidates[1], cfg, cam2base=CAM2BASE)
    # pregrasp, contact, (no seal) vacuum off, retreat to pregrasp, then candidate 1
    np.testing.assert_allclose(moves[2], p0.step("pregrasp").pose)
    np.testing.assert_allclose(moves[3], p1.step("pregrasp").pose)
    i_off = robot.names().index("setStandardDigitalOut", 4)
    assert robot.calls[i_off][2] == (3, False)
    assert robot.names()[i_off + 1] == "moveL"


def test_no_seal_on_every_candidate_stops_after_max_attempts():
    robot = FakeRobot(seals=[False] * 10)
    cfg = base_config(max_attempts=2)
    obj = make_object([[0.0, 0.0, 0.5], [0.03, 0.0, 0.5], [0.0, 0.03, 0.5]])
    out = ur.pick_object(obj, *interfaces(robot), cfg, cam2base=CAM2BASE, sleep=lambda s: None)
    assert out.status == "failed"
    assert [a.status for a in out.attempts] == ["no_seal", "no_seal"]
    assert "candidate 1: no_seal" in out.reason
    assert robot.names().count("setStandardDigitalOut") == 4 and not robot.vacuum


def test_refused_candidates_are_skipped_not_counted():
    robot = FakeRobot()
    cfg = base_config(max_attempts=1)
    obj = make_object([[0.0, 0.0, 0.9], [0.0, 0.0, 0.5]])  # the first lies below the table
    out = ur.pick_object(obj, *interfaces(robot), cfg, cam2base=CAM2BASE, sleep=lambda s: None)
    assert [a.status for a in out.attempts] == ["refused", "picked"]
    assert "workspace box" in out.attempts[0].reason


def test_seal_lost_in_lift_returns_home_without_retry():
    robot = FakeRobot(drop_on_lift=True)
    cfg = base_config()
    obj = make_object([[0.0, 0.0, 0.5], [0.03, 0.0, 0.5]])
    out = ur.pick_object(obj, *interfaces(robot), cfg, cam2base=CAM2BASE, sleep=lambda s: None)
    assert out.status == "failed" and [a.status for a in out.attempts] == ["lost"]
    assert not robot.vacuum
    np.testing.assert_allclose(robot.moves()[-1][2][0], cfg.capture_pose)


@pytest.mark.parametrize("fail_on, where", [(("moveL", 1), "contact"), (("moveL", 2), "lift"),
                                            (("moveL", 0), "pregrasp")])
def test_protective_stop_stops_and_vents(fail_on, where):
    robot = FakeRobot(fail_on=fail_on, failure="protective_stop")
    cfg = base_config()
    with pytest.raises(ur.RobotError, match=f"protective stop while moving to {where}.*motion "
                                            "stopped, vacuum off") as info:
        ur.pick_object(make_object([[0, 0, 0.5], [0.03, 0, 0.5]]), *interfaces(robot), cfg,
                       cam2base=CAM2BASE, sleep=lambda s: None)
    names = robot.names()
    assert names[-2:] == ["stopL", "setStandardDigitalOut"]
    assert robot.calls[-1][2] == (3, False) and not robot.vacuum
    assert robot.counts["moveL"] == fail_on[1] + 1  # nothing moved after the stop
    outcome = info.value.outcome
    assert outcome.status == "aborted" and outcome.reason == str(info.value)


def test_disconnect_reports_and_tries_to_vent():
    robot = FakeRobot(fail_on=("moveL", 2), failure="disconnect", reconnects=False)
    cfg = base_config()
    with pytest.raises(ur.RobotError, match="lost connection to the robot.*while moving to lift"
                       ) as info:
        ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), cfg, cam2base=CAM2BASE,
                       sleep=lambda s: None)
    # the link stays down: neither the stop nor the vacuum-off gets through, and it says so
    assert "stopL FAILED" in str(info.value) and "switch it off by hand" in str(info.value)
    assert robot.names()[-2:] == ["stopL", "setStandardDigitalOut"]
    assert [m for _, m, _ in robot.log if m == "reconnect"] == ["reconnect"] * 2


def test_disconnect_reconnects_once_to_stop_and_vent():
    robot = FakeRobot(fail_on=("moveL", 2), failure="disconnect", reconnects=True)
    with pytest.raises(ur.RobotError, match="motion stopped, vacuum off$"):
        ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), base_config(),
                       cam2base=CAM2BASE, sleep=lambda s: None)
    assert not robot.vacuum and not robot.moving and robot.connected


def test_stopped_robot_refuses_to_start():
    robot = FakeRobot()
    robot.safety_mode = 5
    cfg = base_config()
    with pytest.raises(ur.RobotError, match="SAFEGUARD_STOP before moving to pregrasp"):
        ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), cfg, cam2base=CAM2BASE,
                       sleep=lambda s: None)
    assert robot.moves() == []


def test_tool_output_analog_seal_and_bounded_until_contact():
    # moveUntilContact had no travel bound; the descent is now an asynchronous moveL whose
    # target is the travel limit (overtravel_m past the scored contact), stopped at contact
    robot = FakeRobot(seals=[True], contact_after_polls=2)
    cfg = base_config(vacuum_output_kind="tool", vacuum_output=1, seal_input_kind="analog",
                      seal_input=1, seal_threshold_v=2.0, descent="until_contact",
                      transfer="moveJ_IK", overtravel_m=0.015)
    out = ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), cfg, cam2base=CAM2BASE,
                         sleep=lambda s: None)
    assert out.status == "picked"
    names = robot.names()
    assert names[:3] == ["moveJ_IK", "moveL", "stopL"]  # the descent stopped at the contact
    pose, speed, _, asynchronous = robot.calls[1][2]
    p_base = CAM2BASE[:3, :3] @ [0, 0, 0.5] + CAM2BASE[:3, 3]
    np.testing.assert_allclose(pose[:3], p_base + [0, 0, -0.015], atol=1e-12)  # the limit
    assert asynchronous is True and speed == cfg.approach_speed_mps
    contact_polls = [a for _, m, a in robot.log if m == "toolContact"]
    assert len(contact_polls) == 2
    np.testing.assert_allclose(contact_polls[0][0], [0, 0, -1, 0, 0, 0], atol=1e-12)
    assert ("io", "setToolDigitalOut", (1, True)) in robot.calls
    assert "getStandardAnalogInput1" in names
    # an analog reading below the threshold is no seal
    robot = FakeRobot(seals=[False])
    out = ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), base_config(
        seal_input_kind="analog", seal_input=0, seal_threshold_v=2.0, max_attempts=1),
        cam2base=CAM2BASE, sleep=lambda s: None)
    assert [a.status for a in out.attempts] == ["no_seal"]


def test_until_contact_without_contact_stops_at_the_limit_and_retreats():
    robot = FakeRobot(contact_after_polls=None, limit_after_polls=3)
    cfg = base_config(descent="until_contact", max_attempts=1)
    out = ur.pick_object(make_object([[0, 0, 0.5], [0.03, 0, 0.5]]), *interfaces(robot), cfg,
                         cam2base=CAM2BASE, sleep=lambda s: None)
    assert out.status == "failed" and [a.status for a in out.attempts] == ["no_contact"]
    assert "20 mm past the scored contact" in out.attempts[0].reason
    plan = ur.plan_pick(make_grasp([0, 0, 0.5]), cfg, cam2base=CAM2BASE)
    # pregrasp, the bounded descent (never further than its target), back to pregrasp
    assert [c[2][0] for c in robot.moves()] == [list(plan.step("pregrasp").pose),
                                                list(plan.step("contact").pose),
                                                list(plan.step("pregrasp").pose)]
    assert "setStandardDigitalOut" not in robot.names() and not robot.vacuum


def test_until_contact_descent_that_never_ends_is_a_fault():
    robot = FakeRobot(contact_after_polls=None, limit_after_polls=10 ** 9)
    cfg = base_config(descent="until_contact")
    with pytest.raises(ur.RobotError, match="did not end within .* motion stopped, vacuum off"):
        ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), cfg, cam2base=CAM2BASE,
                       sleep=lambda s: None)
    assert not robot.moving and not robot.vacuum


def test_prepare_robot_sets_tcp():
    robot = FakeRobot()
    control, _, _ = interfaces(robot)
    ur.prepare_robot(control, base_config(tcp_offset=[0, 0, 0.25, 0, 0, 0]))
    assert robot.tcp_offset == [0, 0, 0.25, 0, 0, 0]


# ----------------------------------------------------------------------------- conveyor


def test_conveyor_shift_to_contact_time():
    belt = Conveyor(direction_base=[0, 2.0, 0], speed_mps=0.1, lead_time_s=1.0)
    cfg = base_config(conveyor=belt, workspace_min_m=[-0.8, -1.0, 0.0],
                      workspace_max_m=[0.8, 0.0, 0.9])
    g = make_grasp([0.0, 0.0, 0.5])
    static = ur.plan_pick(g, base_config(), cam2base=CAM2BASE)
    plan = ur.plan_pick(g, cfg, cam2base=CAM2BASE, timestamp_s=100.0, now_s=100.5)
    assert plan.ok and plan.contact_time_s == pytest.approx(101.5)
    # 1.5 s after capture at 0.1 m/s along +y
    np.testing.assert_allclose(plan.shift_m, [0, 0.15, 0], atol=1e-12)
    np.testing.assert_allclose(np.array(plan.step("contact").pose[:3]),
                               np.array(static.step("contact").pose[:3]) + [0, 0.15, 0], atol=1e-12)
    # the pre-grasp is where the object is when the descent starts
    descent_s = (cfg.standoff_m + cfg.press_m) / cfg.approach_speed_mps
    np.testing.assert_allclose(
        np.array(plan.step("pregrasp").pose[:3]),
        np.array(static.step("pregrasp").pose[:3]) + [0, 0.1 * max(1.5 - descent_s, 0.5), 0],
        atol=1e-12)
    # a belt speed read for this pick overrides the configured one
    fast = ur.plan_pick(g, cfg, cam2base=CAM2BASE, timestamp_s=100.0, now_s=100.5,
                        belt_speed_mps=0.2)
    np.testing.assert_allclose(fast.shift_m, [0, 0.3, 0], atol=1e-12)


def test_conveyor_skips_objects_leaving_the_window():
    belt = Conveyor(direction_base=[0, 1, 0], speed_mps=0.3, lead_time_s=1.0)
    cfg = base_config(conveyor=belt)
    g = make_grasp([0.0, 0.0, 0.5])  # base y = -0.6; the window ends at y = 0
    plan = ur.plan_pick(g, cfg, cam2base=CAM2BASE, timestamp_s=10.0, now_s=11.5)
    assert not plan.ok and "leaves the reachable window" in plan.reason
    assert "needs the frame's capture timestamp" in ur.plan_pick(g, cfg, cam2base=CAM2BASE).reason
    assert "clocks differ" in ur.plan_pick(g, cfg, cam2base=CAM2BASE, timestamp_s=10.0,
                                           now_s=9.0).reason
    # per-pick clock and belt reading through pick_object
    robot = FakeRobot()
    times = iter([10.2])
    out = ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), cfg, cam2base=CAM2BASE,
                         timestamp_s=10.0, clock=lambda: next(times), belt_speed=lambda: 0.05,
                         sleep=lambda s: None)
    assert out.status == "picked"
    contact_sent = robot.moves()[1][2][0]
    static = ur.plan_pick(make_grasp([0, 0, 0.5]), base_config(), cam2base=CAM2BASE)
    np.testing.assert_allclose(contact_sent[1] - static.step("contact").pose[1], 0.05 * 1.2,
                               atol=1e-12)


def test_fixed_vertical_approach_for_a_delta():
    cfg = base_config(approach_base=[0, 0, -1], max_approach_tilt_rad=0.0)
    tilted = make_grasp([0, 0, 0.5], [math.sin(0.3), 0, math.cos(0.3)])
    plan = ur.plan_pick(tilted, cfg, cam2base=CAM2BASE)
    assert plan.ok
    R = pose_to_matrix(plan.step("contact").pose)[:3, :3]
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)
    p_base = CAM2BASE[:3, :3] @ [0, 0, 0.5] + CAM2BASE[:3, 3]
    np.testing.assert_allclose(plan.step("pregrasp").pose[:3], p_base + [0, 0, 0.08], atol=1e-12)


# ----------------------------------------------------------------------------- config, loop


def test_example_cell_config_loads():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
    cfg = load_cell_config(path)
    assert cfg.mount == "eye_in_hand"
    C = cfg.camera_to_base()
    np.testing.assert_allclose(C[:3, :3].T @ C[:3, :3], np.eye(3), atol=1e-9)
    assert cfg.conveyor is None


def test_config_rejects_typos_and_bad_values():
    with pytest.raises(ValueError, match="unknown key 'vacum_output' in \\[io\\]"):
        cell_config_from_mapping({"io": {"vacum_output": 1}})
    with pytest.raises(ValueError, match="unknown table \\[robot\\]"):
        cell_config_from_mapping({"robot": {}})
    with pytest.raises(ValueError, match="needs cam2flange and capture_pose"):
        cell_config_from_mapping({"camera": {"mount": "eye_in_hand"}})
    with pytest.raises(ValueError, match="workspace_min_m"):
        cell_config_from_mapping({"workspace": {"min_m": [0, 0, 1], "max_m": [1, 1, 0.5]}})
    with pytest.raises(ValueError, match="standoff_m"):
        cell_config_from_mapping({"motion": {"standoff_m": 0.001, "press_m": 0.005}})
    cfg = cell_config_from_mapping({"workspace": {"max_approach_tilt_deg": 20}, **SENSOR,
                                    "conveyor": {"direction": [1, 1, 0], "speed_mps": 0.2}})
    assert cfg.max_approach_tilt_rad == pytest.approx(math.radians(20))
    np.testing.assert_allclose(cfg.conveyor.direction_base, [2 ** -0.5, 2 ** -0.5, 0])
    assert cell_config_from_mapping({"conveyor": {"enabled": False, "direction": [1, 0, 0],
                                                  "speed_mps": 0.1}, **SENSOR}).conveyor is None
    # a value of the wrong type is an error, never coerced (true is not 1, 2.7 is not 2)
    for table, key, value in (("io", "vacuum_output", True), ("motion", "max_attempts", 2.7),
                              ("motion", "speed_mps", "fast"), ("camera", "trust_frame_cam2base",
                                                                "yes")):
        data = {"io": dict(SENSOR["io"])}
        data.setdefault(table, {})[key] = value
        with pytest.raises(ValueError, match=f"\\[{table}\\] {key}: expected"):
            cell_config_from_mapping(data)


SENSOR = {"io": {"seal_input_kind": "digital", "seal_input": 0}}


def test_a_seal_sensor_is_required_unless_acknowledged():
    with pytest.raises(ValueError, match="a seal sensor is required"):
        cell_config_from_mapping({})
    with pytest.raises(ValueError, match="needs acknowledge_unverified_picks = true"):
        cell_config_from_mapping({"io": {"seal_check": "none"}})
    with pytest.raises(ValueError, match="contradicts seal_input_kind = 'digital'"):
        cell_config_from_mapping({"io": {"seal_check": "none", "seal_input_kind": "digital",
                                         "acknowledge_unverified_picks": True}})
    cfg = cell_config_from_mapping({"io": {"seal_check": "none",
                                           "acknowledge_unverified_picks": True}})
    assert not cfg.seal_verified


def test_unverified_cell_never_reports_picked():
    robot = FakeRobot()
    cfg = base_config(seal_input_kind="none", seal_check="none", acknowledge_unverified_picks=True)
    out = ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), cfg, cam2base=CAM2BASE,
                         sleep=lambda s: None)
    assert out.status == "unverified" and [a.status for a in out.attempts] == ["unverified"]
    assert "getDigitalInState" not in robot.names() and not robot.vacuum
    text = ur.format_plans([make_object([[0, 0, 0.5]])],
                           [[ur.plan_pick(make_grasp([0, 0, 0.5]), cfg, cam2base=CAM2BASE)]], cfg)
    assert "the pick ends 'unverified'" in text


@pytest.mark.parametrize("kw, message", [
    ({"speed_mps": 50.0}, "speed_mps = 50 exceeds the cell's max_speed_mps = 0.5"),
    ({"accel_mps2": 1000.0}, "accel_mps2 = 1000 exceeds the cell's max_accel_mps2"),
    ({"max_speed_mps": 3.0}, "max_speed_mps = 3 exceeds the UR10e's published limit 1"),
    ({"max_joint_speed_rad_s": 3.0}, "exceeds the UR10e's published limit 2.0944"),
    ({"joint_speed_rad_s": 1.5}, "joint_speed_rad_s = 1.5 exceeds the cell's max_joint_speed"),
    ({"approach_speed_mps": 0.0}, "approach_speed_mps must be positive"),
    ({"overtravel_m": 0.5}, "overtravel_m must be at most 0.1 m"),
    ({"fallback_min_score": 1.5}, "fallback_min_score must lie in \\[0, 1\\]"),
])
def test_speeds_and_accelerations_are_bounded(kw, message):
    with pytest.raises(ValueError, match=message):
        base_config(**kw)


def test_every_command_is_revalidated_right_before_it_is_sent():
    """A hand-built plan gets no free pass: NaN, outside the box, too fast, too tilted."""
    cfg = base_config()
    good = ur.plan_pick(make_grasp([0, 0, 0.5]), cfg, cam2base=CAM2BASE)
    lift = good.step("lift")
    tilted = Rotation.from_euler("x", 180 - 50, degrees=True).as_rotvec()  # 50 deg from down
    bad_steps = {
        "not six finite numbers": ur.Step("moveL", "lift", (np.nan,) * 6, 0.05, 0.3),
        "outside the workspace box": ur.Step("moveL", "lift", (0.0, -0.5, 2.0, math.pi, 0, 0),
                                             0.05, 0.3),
        "tool speed 50 m/s exceeds": ur.Step("moveL", "lift", lift.pose, 50.0, 0.3),
        "tool acceleration 1000 m/s\\^2 exceeds": ur.Step("moveL", "lift", lift.pose, 0.05, 1e3),
        "joint speed 9 rad/s exceeds": ur.Step("moveJ_IK", "lift", lift.pose, 9.0, 1.0),
        "tilts 50.0 deg": ur.Step("moveL", "lift", (*lift.pose[:3], *tilted), 0.05, 0.3),
        "unknown action .servoL.": ur.Step("servoL", "lift", lift.pose, 0.05, 0.3),
    }
    for why, bad in bad_steps.items():
        steps = tuple(bad if s.name == "lift" else s for s in good.steps)
        plan = ur.PickPlan(0, 0, None, good.grasp2base, good.tcp_contact, steps, score=0.9)
        robot = FakeRobot()
        with pytest.raises(ValueError, match=why):
            ur.execute_plan(plan, *interfaces(robot), cfg, sleep=lambda s: None)
        assert robot.calls == [], why  # refused before the first command
    # the same check at send time: the controller's answer changes after the plan started
    robot = FakeRobot()
    control, receive, io = interfaces(robot)
    calls = {"n": 0}

    def ik(x, *args):
        calls["n"] += 1
        robot.enter("control", "getInverseKinematicsHasSolution", list(x))
        return calls["n"] <= n_moves + 1  # the precheck passes, the second send does not

    n_moves = sum(st.action in ur.MOTIONS for st in good.steps)

    control.getInverseKinematicsHasSolution = ik
    with pytest.raises(ur.RobotError, match="refusing to send contact: the controller finds no "
                                            "inverse-kinematics.*motion stopped, vacuum off"):
        ur.execute_plan(good, control, receive, io, cfg, sleep=lambda s: None)
    assert [c[1] for c in robot.moves()] == ["moveL"]  # pregrasp only


def test_zero_approach_is_refused_with_a_clear_reason():
    g = make_grasp([0, 0, 0.5])
    T = g.grasp2cam.copy()
    T[:3, 2] = 0.0
    zero = Grasp(**{**g.__dict__, "grasp2cam": T})
    plan = ur.plan_pick(zero, base_config(), cam2base=CAM2BASE)
    assert not plan.ok and "approach (its z-axis) is zero" in plan.reason
    robot = FakeRobot()
    obj = ObjectResult(index=0, label=None, grasp=zero, reason=None, candidates=(zero,),
                       n_pixels=1, n_valid=1)
    out = ur.pick_object(obj, *interfaces(robot), base_config(), cam2base=CAM2BASE,
                         sleep=lambda s: None)
    assert out.status == "failed" and "approach (its z-axis) is zero" in out.reason
    assert robot.calls == []
    with pytest.raises(ValueError, match="approach must be a non-zero finite vector"):
        ur.approach_tilt_rad([0, 0, 0])


def test_fallback_grasps_need_a_minimum_score():
    g = make_grasp([0, 0, 0.5], score=0.04)
    fallback = Grasp(**{**g.__dict__, "fallback": True})
    plan = ur.plan_pick(fallback, base_config(), cam2base=CAM2BASE)
    assert not plan.ok and "fallback grasp (score 0.040" in plan.reason
    plan = ur.plan_pick(fallback, base_config(fallback_min_score=0.1), cam2base=CAM2BASE)
    assert not plan.ok and "below the cell's fallback_min_score 0.1" in plan.reason
    assert ur.plan_pick(fallback, base_config(fallback_min_score=0.03), cam2base=CAM2BASE).ok


def test_cell_calibration_wins_over_the_frame_cam2base():
    other = CAM2BASE.copy()
    other[:3, 3] += [0.2, 0.0, 0.0]  # a frame that claims the camera sits 20 cm elsewhere
    g = make_grasp([0, 0, 0.5])
    g = Grasp(**{**g.__dict__, "grasp2base": other @ g.grasp2cam})
    cfg = base_config()  # fixed camera, calibrated: cam2base = CAM2BASE
    plan = ur.plan_pick(g, cfg)
    np.testing.assert_allclose(plan.grasp2base, CAM2BASE @ g.grasp2cam)
    np.testing.assert_allclose(cfg.choose_cam2base(other), CAM2BASE)
    trusting = base_config(trust_frame_cam2base=True)
    np.testing.assert_allclose(ur.plan_pick(g, trusting).grasp2base, other @ g.grasp2cam)
    np.testing.assert_allclose(trusting.choose_cam2base(other), other)
    uncalibrated = base_config(cam2base=None)
    assert "does not trust" in ur.plan_pick(g, uncalibrated).reason
    with pytest.raises(ValueError, match="does not trust frames"):
        uncalibrated.choose_cam2base(other)
    with pytest.raises(ValueError, match="no camera pose"):
        uncalibrated.choose_cam2base(None)


def test_fakes_have_ur_rtde_method_names():
    rtde_control = pytest.importorskip("rtde_control", reason="ur_rtde not installed (extra 'ur')")
    import rtde_io
    import rtde_receive

    for fake, real in ((FakeControl, rtde_control.RTDEControlInterface),
                       (FakeReceive, rtde_receive.RTDEReceiveInterface),
                       (FakeIO, rtde_io.RTDEIOInterface)):
        public = [n for n in vars(fake) if not n.startswith("_")]
        assert [n for n in public if not hasattr(real, n)] == []
    status = rtde_control.AsyncOperationStatus
    assert hasattr(status, "isAsyncOperationRunning")


def test_scene_changed():
    a = np.full((40, 40), 0.6, np.float32)
    b = a.copy()
    b[:10, :10] = 0.5
    mask = np.zeros((40, 40), bool)
    mask[:10, :10] = True
    assert ur.scene_changed(a, b)
    assert not ur.scene_changed(a, b, mask)
    assert not ur.scene_changed(a, a + 0.002)


def test_run_cell_picks_each_object_and_rescans_on_change():
    from geosuction.frame import Frame, Intrinsics

    K = Intrinsics(100, 100, 20, 20, 40, 40)

    def frame(depth):
        return Frame(rgb=np.zeros((40, 40, 3), np.uint8), depth_m=depth, intrinsics=K,
                     cam2base=CAM2BASE, masks=np.zeros((2, 40, 40), bool))

    flat = np.full((40, 40), 0.6, np.float32)
    moved = flat.copy()
    moved[30:, 30:] = 0.5
    captures = iter([frame(flat), frame(moved), frame(moved), frame(moved), frame(moved)])
    scored = []

    def score(f):
        scored.append(f)
        n = 2 if len(scored) == 1 else (1 if len(scored) == 2 else 0)
        objs = tuple(make_object([[0.01 * k, 0, 0.5]], index=k) for k in range(n))
        return FrameResult(method="sobel", objects=objs, approach=np.array([0, 0, 1.0]),
                           approach_source="test", params={})

    robot = FakeRobot()
    outcomes = ur.run_cell(lambda: next(captures), lambda f: f, score, *interfaces(robot),
                           base_config(), sleep=lambda s: None, log=lambda m: None)
    # cycle 0: object 0 picked, the scene changed elsewhere -> rescan; cycle 1: one object;
    # cycle 2: nothing left
    assert [o.status for o in outcomes] == ["picked", "picked"]
    assert len(scored) == 3


def test_ctrl_c_in_a_pick_inside_the_loop_is_made_safe_once():
    from geosuction.frame import Frame, Intrinsics

    K = Intrinsics(100, 100, 20, 20, 40, 40)
    frame = Frame(rgb=np.zeros((40, 40, 3), np.uint8), depth_m=np.full((40, 40), 0.6, np.float32),
                  intrinsics=K, cam2base=CAM2BASE, masks=np.zeros((1, 40, 40), bool))

    def score(f):
        return FrameResult(method="sobel", objects=(make_object([[0, 0, 0.5]]),),
                           approach=np.array([0, 0, 1.0]), approach_source="test", params={})

    robot = FakeRobot(fail_on=("moveL", 1), failure="interrupt")
    with pytest.raises(KeyboardInterrupt) as info:
        ur.run_cell(lambda: frame, lambda f: f, score, *interfaces(robot), base_config(),
                    sleep=lambda s: None, log=lambda m: None)
    assert len(info.value.__notes__) == 1 and "motion stopped, vacuum off" in info.value.__notes__[0]
    assert robot.names().count("stopL") == 1 and not robot.vacuum


def test_an_old_ur_rtde_without_the_ik_check_refuses_to_move():
    robot = FakeRobot()
    control, receive, io = interfaces(robot)

    class OldControl:  # an ur_rtde from before the IK check
        def __getattr__(self, name):
            if name == "getInverseKinematicsHasSolution":
                raise AttributeError(name)
            return getattr(control, name)

    old = OldControl()
    out = ur.pick_object(make_object([[0, 0, 0.5]]), old, receive, io, base_config(),
                         cam2base=CAM2BASE, sleep=lambda s: None)
    assert out.status == "failed" and "upgrade ur-rtde" in out.reason and robot.calls == []


def test_lost_connection_at_vacuum_off_is_reported():
    robot = FakeRobot(seals=[False])
    control, receive, _ = interfaces(robot)

    class DroppingIO(FakeIO):
        def setStandardDigitalOut(self, output_id, signal_level):
            if not signal_level:  # the link drops just as the vacuum should go off
                self.r.connected = False
            return super().setStandardDigitalOut(output_id, signal_level)

    robot.reconnects = False
    with pytest.raises(ur.RobotError, match="lost connection to the robot.*while switching the "
                                            "vacuum off.*vacuum off FAILED"):
        ur.pick_object(make_object([[0, 0, 0.5]]), control, receive, DroppingIO(robot),
                       base_config(), cam2base=CAM2BASE, sleep=lambda s: None)
    assert robot.moves()[-1][2][0] == list(
        ur.plan_pick(make_grasp([0, 0, 0.5]), base_config(), cam2base=CAM2BASE).step("contact").pose)


# ----------------------------------------------------------------------------- issue 22 defect 11

EXAMPLE_CELL = __import__("pathlib").Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
# Every cell value bounded by what the UR's IO and the executor allow; a seal reading that
# cannot be true (sealed before the vacuum is on, inf, NaN) is a fault: stop, vacuum off.


@pytest.mark.parametrize("changes, match", [
    ({"seal_input_kind": "analog", "seal_input": 0, "seal_threshold_v": -math.inf},
     "seal_threshold_v must be a voltage in"),
    ({"seal_input_kind": "analog", "seal_input": 0, "seal_threshold_v": -5.0},
     "seal_threshold_v must be a voltage in"),
    ({"seal_input_kind": "analog", "seal_input": 0, "seal_threshold_v": 0.0},
     "every reading would count as sealed"),
    ({"seal_input_kind": "analog", "seal_input": 0, "seal_threshold_v": math.nan},
     "seal_threshold_v"),
    ({"seal_input_kind": "analog", "seal_input": 0, "seal_threshold_v": math.inf},
     "seal_threshold_v"),
    ({"seal_input_kind": "analog", "seal_input": 0, "seal_threshold_v": 11.0},
     "seal_threshold_v"),
    ({"vacuum_output": 1_000_000_000}, "a UR standard digital output is 0-7"),
    ({"vacuum_output": 8}, "a UR standard digital output is 0-7"),
    ({"vacuum_output": 2, "vacuum_output_kind": "tool"}, "a UR tool digital output is 0-1"),
    ({"seal_input": 99}, "a UR digital input is 0-17"),
    ({"seal_input_kind": "analog", "seal_input": 2}, "analog seal_input must be 0 or 1"),
    ({"dwell_s": 1e9}, "exceeds the executor's longest wait"),
    ({"dwell_s": 61.0}, "exceeds the executor's longest wait"),
    ({"release_s": 1e9}, "exceeds the executor's longest wait"),
    ({"lift_m": 5.0}, "exceeds the UR10e's reach"),
    ({"max_attempts": 10**6}, "max_attempts must be an integer in"),
    ({"conveyor": Conveyor([1, 0, 0], speed_mps=50.0)}, "the arm could not follow the belt"),
    ({"conveyor": Conveyor([1, 0, 0], speed_mps=0.1, lead_time_s=1e9)}, "lead_time_s"),
])
def test_cell_values_beyond_the_io_and_the_executor_are_refused(changes, match):
    with pytest.raises(ValueError, match=match):
        base_config(**changes)


def test_the_cell_file_names_the_bad_value(tmp_path):
    text = EXAMPLE_CELL.read_text()
    for old, new, match in [
        ('seal_threshold_v = 2.5', 'seal_threshold_v = -inf', "seal_threshold_v"),
        ('seal_input = 0', 'seal_input = 99', "seal_input = 99"),
        ('vacuum_output = 0', 'vacuum_output = 1000000000', "vacuum_output = 1000000000"),
        ('dwell_s = 0.4 ', 'dwell_s = 1e9 ', "dwell_s = 1e\\+09 s exceeds"),
    ]:
        assert old in text
        path = tmp_path / "cell.toml"
        path.write_text(text.replace(old, new, 1))
        with pytest.raises(ValueError, match=f"cell.toml: .*{match}"):
            load_cell_config(path)


def test_the_edges_of_the_io_ranges_are_accepted():
    base_config(vacuum_output=7, seal_input=17)
    base_config(vacuum_output=1, vacuum_output_kind="tool")
    base_config(seal_input_kind="analog", seal_input=1, seal_threshold_v=10.0)
    base_config(dwell_s=60.0, release_s=0.0)


def _stuck_digital(robot, receive):
    def stuck(input_id):
        robot.enter("receive", "getDigitalInState", input_id)
        return True  # "sealed" whatever the vacuum does

    receive.getDigitalInState = stuck


@pytest.mark.parametrize("fault", ["stuck_digital", "stuck_analog", "inf_open", "inf_sealed",
                                   "nan_sealed"])
def test_an_implausible_seal_reading_stops_the_pick_with_the_vacuum_off(fault):
    if fault == "stuck_digital":
        robot = FakeRobot()
        cfg = base_config()
    else:
        sealed_v, open_v = {"stuck_analog": (4.0, 4.0), "inf_open": (4.0, math.inf),
                            "inf_sealed": (math.inf, 0.5), "nan_sealed": (math.nan, 0.5)}[fault]
        robot = FakeRobot(analog_sealed_v=sealed_v, analog_open_v=open_v)
        cfg = base_config(seal_input_kind="analog", seal_input=0, seal_threshold_v=2.5)
    control, receive, io = interfaces(robot)
    if fault == "stuck_digital":
        _stuck_digital(robot, receive)
    obj = make_object([[0.0, 0.0, 0.5], [0.03, 0.0, 0.5]])
    with pytest.raises(ur.RobotError, match="seal sensor (stuck|fault)") as info:
        ur.pick_object(obj, control, receive, io, cfg, cam2base=CAM2BASE, sleep=lambda s: None)
    assert info.value.made_safe and "vacuum off" in str(info.value)
    assert info.value.outcome is not None and info.value.outcome.status == "aborted"
    assert robot.vacuum is False and not robot.moving
    if fault in ("stuck_digital", "stuck_analog", "inf_open"):  # caught before the vacuum went on
        assert ("io", "setStandardDigitalOut", (3, True)) not in robot.log


def test_a_sensor_that_reads_open_then_sealed_still_picks():
    robot = FakeRobot(analog_sealed_v=10.3, analog_open_v=-0.2)  # within the input's margin
    cfg = base_config(seal_input_kind="analog", seal_input=1, seal_threshold_v=2.5)
    out = ur.pick_object(make_object([[0.0, 0.0, 0.5]]), *interfaces(robot), cfg,
                         cam2base=CAM2BASE, sleep=lambda s: None)
    assert out.status == "picked"
