"""UR adapter: pose math against scipy, plans, safety, and execution on in-memory robots.

The fakes below have the method names and signatures of ur_rtde 1.6
(RTDEControlInterface / RTDEReceiveInterface / RTDEIOInterface), record every
call, and can simulate a seal, no seal, a seal lost in the lift, a lost
connection and a protective stop. No robot and no ur_rtde needed.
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

# ----------------------------------------------------------------------------- fakes


class FakeRobot:
    """Shared state of a simulated UR controller."""

    def __init__(self, *, seals=(), fail_on=None, failure="protective_stop", drop_on_lift=False,
                 analog_sealed_v=4.0, analog_open_v=0.5, safety_limits_ok=True):
        self.calls: list[tuple[str, str, tuple]] = []
        self.seals = list(seals)  # one bool per vacuum-on; default True when exhausted
        self.fail_on = fail_on  # (method name, 0-based count of that method)
        self.failure = failure
        self.drop_on_lift = drop_on_lift
        self.connected = True
        self.pstop = False
        self.estop = False
        self.safety_mode = 1
        self.tcp = [0.0, -0.5, 0.5, math.pi, 0.0, 0.0]
        self.tcp_offset = [0.0] * 6
        self.vacuum = False
        self.sealed = False
        self.analog = (analog_sealed_v, analog_open_v)
        self.counts: dict[str, int] = {}
        self.safety_limits_ok = safety_limits_ok

    def record(self, iface, method, *args):
        self.calls.append((iface, method, args))
        n = self.counts.get(method, 0)
        self.counts[method] = n + 1
        if self.fail_on == (method, n):
            if self.failure == "protective_stop":
                self.pstop = True
                self.safety_mode = 3
                return False
            if self.failure == "disconnect":
                self.connected = False
                raise RuntimeError("RTDE control script is not running")
        return True

    def moves(self):
        return [c for c in self.calls if c[1] in ("moveL", "moveJ_IK", "moveUntilContact")]

    def names(self):
        return [c[1] for c in self.calls]


class FakeControl:
    def __init__(self, robot: FakeRobot):
        self.r = robot

    def moveL(self, pose, speed=0.25, acceleration=1.2, asynchronous=False):
        ok = self.r.record("control", "moveL", list(pose), speed, acceleration, asynchronous)
        if ok:
            self.r.tcp = list(pose)
            if self.r.drop_on_lift and self.r.vacuum and self.r.counts["moveL"] >= 3:
                self.r.sealed = False
        return ok

    def moveJ_IK(self, pose, speed=1.05, acceleration=1.4, asynchronous=False):
        ok = self.r.record("control", "moveJ_IK", list(pose), speed, acceleration, asynchronous)
        if ok:
            self.r.tcp = list(pose)
        return ok

    def moveUntilContact(self, xd, direction=[0.0] * 6, acceleration=1.2):
        return self.r.record("control", "moveUntilContact", list(xd), list(direction), acceleration)

    def stopL(self, a=10.0, asynchronous=False):
        self.r.calls.append(("control", "stopL", (a, asynchronous)))
        if not self.r.connected:
            raise RuntimeError("not connected")

    def isConnected(self):
        return self.r.connected

    def setTcp(self, tcp):
        self.r.calls.append(("control", "setTcp", (list(tcp),)))
        self.r.tcp_offset = list(tcp)
        return True

    def isPoseWithinSafetyLimits(self, pose):
        return self.r.safety_limits_ok


class FakeReceive:
    def __init__(self, robot: FakeRobot):
        self.r = robot

    def isConnected(self):
        return self.r.connected

    def isProtectiveStopped(self):
        return self.r.pstop

    def isEmergencyStopped(self):
        return self.r.estop

    def getSafetyMode(self):
        return self.r.safety_mode

    def getActualTCPPose(self):
        return list(self.r.tcp)

    def getDigitalInState(self, input_id):
        self.r.calls.append(("receive", "getDigitalInState", (input_id,)))
        if not self.r.connected:
            raise RuntimeError("not connected")
        return self.r.vacuum and self.r.sealed

    def getStandardAnalogInput0(self):
        self.r.calls.append(("receive", "getStandardAnalogInput0", ()))
        return self.r.analog[0] if (self.r.vacuum and self.r.sealed) else self.r.analog[1]

    def getStandardAnalogInput1(self):
        self.r.calls.append(("receive", "getStandardAnalogInput1", ()))
        return self.r.analog[0] if (self.r.vacuum and self.r.sealed) else self.r.analog[1]


class FakeIO:
    def __init__(self, robot: FakeRobot):
        self.r = robot

    def isConnected(self):
        return self.r.connected

    def _set(self, method, output_id, signal_level):
        self.r.calls.append(("io", method, (output_id, signal_level)))
        if not self.r.connected:
            raise RuntimeError("not connected")
        if signal_level and not self.r.vacuum:
            self.r.sealed = self.r.seals.pop(0) if self.r.seals else True
        self.r.vacuum = bool(signal_level)
        if not signal_level:
            self.r.sealed = False
        return True

    def setStandardDigitalOut(self, output_id, signal_level):
        return self._set("setStandardDigitalOut", output_id, signal_level)

    def setToolDigitalOut(self, output_id, signal_level):
        return self._set("setToolDigitalOut", output_id, signal_level)


def interfaces(robot):
    return FakeControl(robot), FakeReceive(robot), FakeIO(robot)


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
                     capture_pose=capture)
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
        if g is None:
            plan = ur.plan_pick(make_grasp([0, 0, 0.5]), cfg)  # no cam2base anywhere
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


def test_controller_safety_limits_refuse_before_motion():
    robot = FakeRobot(safety_limits_ok=False)
    cfg = base_config()
    plan = ur.plan_pick(make_grasp([0, 0, 0.5]), cfg, cam2base=CAM2BASE)
    with pytest.raises(ValueError, match="outside its safety limits"):
        ur.execute_plan(plan, *interfaces(robot), cfg, sleep=lambda s: None)
    assert robot.moves() == [] and robot.calls == []


# ----------------------------------------------------------------------------- execution


def test_successful_pick_sequence():
    robot = FakeRobot()
    cfg = base_config(dwell_s=0.4, release_s=0.3)
    slept = []
    obj = make_object([[0.0, 0.0, 0.5]])
    out = ur.pick_object(obj, *interfaces(robot), cfg, cam2base=CAM2BASE, sleep=slept.append)
    assert out.status == "picked" and [a.status for a in out.attempts] == ["picked"]
    assert robot.names() == [
        "moveL", "moveL", "setStandardDigitalOut", "getDigitalInState", "moveL",
        "getDigitalInState", "moveL", "setStandardDigitalOut", "moveL",
    ]
    assert robot.calls[2][2] == (3, True) and robot.calls[7][2] == (3, False)
    assert robot.calls[3][2] == (2,)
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
    i_off = robot.names().index("setStandardDigitalOut", 3)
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
    with pytest.raises(ur.RobotError, match=f"protective stop during {where}.*motion stopped, "
                                            "vacuum off"):
        ur.pick_object(make_object([[0, 0, 0.5], [0.03, 0, 0.5]]), *interfaces(robot), cfg,
                       cam2base=CAM2BASE, sleep=lambda s: None)
    names = robot.names()
    assert names[-2:] == ["stopL", "setStandardDigitalOut"]
    assert robot.calls[-1][2] == (3, False) and not robot.vacuum
    assert robot.counts["moveL"] == fail_on[1] + 1  # nothing moved after the stop


def test_disconnect_reports_and_tries_to_vent():
    robot = FakeRobot(fail_on=("moveL", 2), failure="disconnect")
    cfg = base_config()
    with pytest.raises(ur.RobotError, match="lost connection to the robot.*during lift") as info:
        ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), cfg, cam2base=CAM2BASE,
                       sleep=lambda s: None)
    assert "vacuum off FAILED" in str(info.value)  # the fake cannot vent when disconnected
    assert robot.names()[-2:] == ["stopL", "setStandardDigitalOut"]


def test_stopped_robot_refuses_to_start():
    robot = FakeRobot()
    robot.safety_mode = 5
    cfg = base_config()
    with pytest.raises(ur.RobotError, match="SAFEGUARD_STOP before pregrasp"):
        ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), cfg, cam2base=CAM2BASE,
                       sleep=lambda s: None)
    assert robot.moves() == []


def test_tool_output_analog_seal_and_move_until_contact():
    robot = FakeRobot(seals=[True])
    cfg = base_config(vacuum_output_kind="tool", vacuum_output=1, seal_input_kind="analog",
                      seal_input=1, seal_threshold_v=2.0, descent="until_contact",
                      transfer="moveJ_IK")
    out = ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), cfg, cam2base=CAM2BASE,
                         sleep=lambda s: None)
    assert out.status == "picked"
    names = robot.names()
    assert names[:2] == ["moveJ_IK", "moveUntilContact"]
    xd, direction, _ = robot.calls[1][2]
    np.testing.assert_allclose(direction[:3], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(xd, [0, 0, -cfg.approach_speed_mps, 0, 0, 0], atol=1e-12)
    assert ("io", "setToolDigitalOut", (1, True)) in robot.calls
    assert "getStandardAnalogInput1" in names
    # an analog reading below the threshold is no seal
    robot = FakeRobot(seals=[False])
    out = ur.pick_object(make_object([[0, 0, 0.5]]), *interfaces(robot), base_config(
        seal_input_kind="analog", seal_input=0, seal_threshold_v=2.0, max_attempts=1),
        cam2base=CAM2BASE, sleep=lambda s: None)
    assert [a.status for a in out.attempts] == ["no_seal"]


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
    cfg = cell_config_from_mapping({"workspace": {"max_approach_tilt_deg": 20},
                                    "conveyor": {"direction": [1, 1, 0], "speed_mps": 0.2}})
    assert cfg.max_approach_tilt_rad == pytest.approx(math.radians(20))
    np.testing.assert_allclose(cfg.conveyor.direction_base, [2 ** -0.5, 2 ** -0.5, 0])
    assert cell_config_from_mapping({"conveyor": {"enabled": False, "direction": [1, 0, 0],
                                                  "speed_mps": 0.1}}).conveyor is None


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


def test_lost_connection_at_vacuum_off_is_reported():
    robot = FakeRobot(seals=[False])
    control, receive, _ = interfaces(robot)

    class DroppingIO(FakeIO):
        def setStandardDigitalOut(self, output_id, signal_level):
            if not signal_level:  # the link drops just as the vacuum should go off
                self.r.connected = False
            return super().setStandardDigitalOut(output_id, signal_level)

    with pytest.raises(ur.RobotError, match="lost connection switching the vacuum off.*"
                                            "vacuum off FAILED"):
        ur.pick_object(make_object([[0, 0, 0.5]]), control, receive, DroppingIO(robot),
                       base_config(), cam2base=CAM2BASE, sleep=lambda s: None)
    assert robot.moves()[-1][2][0] == list(
        ur.plan_pick(make_grasp([0, 0, 0.5]), base_config(), cam2base=CAM2BASE).step("contact").pose)
