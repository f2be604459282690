"""Fault injection: every call of a pick fails in turn, with every kind of fault.

For each scenario (a pick that retries after a failed seal, a conveyor pick,
an until-contact pick with joint-space transfers) the pick is first run
without faults to count its calls (controller, receive and IO calls, queries
included, plus the host's sleep / clock / belt reads). Then, for each call
index k and each fault kind (RuntimeError, TimeoutError, a disconnect, a
protective stop, KeyboardInterrupt), a fresh stand-in robot fails call k and
the pick runs again. Every case must end with

- the vacuum off and the arm not moving;
- no motion command after the fault, and a stop (stopL/stopJ) after it when
  the pick was aborted;
- every motion command ever sent inside the checked set: one of the planned
  poses, finite, inside the workspace box, within the tilt limit, speed and
  acceleration within the cell's and the UR10e's limits, and the controller
  asked about that exact pose (isPoseWithinSafetyLimits and
  getInverseKinematicsHasSolution) and the robot state read after the
  previous motion command;
- the outcome reported: a PickOutcome, or a RobotError whose outcome is
  ``aborted`` and whose message ends "motion stopped, vacuum off", or a
  KeyboardInterrupt carrying that report as a note.

The number of cases is printed (``pytest tests/test_ur_faults.py -q -rA``
shows it in the passes section; it also goes to the terminal directly).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geosuction.adapters import ur
from geosuction.cell import UR10E, Conveyor

from .fake_rtde import FAULTS, MOTION_METHODS, FakeRobot, interfaces
from .test_ur import CAM2BASE, base_config, make_object

STATE_CHECK = ["isConnected", "isConnected", "isConnected", "isEmergencyStopped",
               "isProtectiveStopped", "getSafetyMode"]


def _scenarios():
    belt = Conveyor(direction_base=[0, 1, 0], speed_mps=0.05, lead_time_s=1.0)
    return {
        # candidate 0 does not seal: vacuum off, retreat, candidate 1 is picked
        "pick (no seal, then picked)": dict(
            config=base_config(), robot=dict(seals=[False, True]),
            points=[[0.0, 0.0, 0.5], [0.03, 0.0, 0.5]], kwargs={}),
        "conveyor pick": dict(
            config=base_config(conveyor=belt), robot=dict(),
            points=[[0.0, 0.0, 0.5]], kwargs=dict(timestamp_s=10.0, host_clock=True)),
        "until-contact pick, moveJ_IK transfers": dict(
            config=base_config(descent="until_contact", transfer="moveJ_IK"),
            robot=dict(contact_after_polls=2), points=[[0.0, 0.0, 0.5]], kwargs={}),
    }


def _run(scenario, robot):
    kwargs = dict(scenario["kwargs"])
    if kwargs.pop("host_clock", False):
        kwargs.update(clock=robot.clock, belt_speed=robot.belt_speed)
    obj = make_object(scenario["points"])
    return ur.pick_object(obj, *interfaces(robot), scenario["config"], cam2base=CAM2BASE,
                          sleep=robot.sleep, **kwargs)


def _planned_poses(scenario):
    """Every pose the planner would command for this scenario's candidates."""
    cfg, kw = scenario["config"], dict(scenario["kwargs"])
    if kw.pop("host_clock", False):
        kw.update(now_s=10.2, belt_speed_mps=0.05)
    obj = make_object(scenario["points"])
    poses = []
    for rank, g in enumerate(obj.candidates):
        plan = ur.plan_pick(g, cfg, cam2base=CAM2BASE, candidate=rank, **kw)
        assert plan.ok, plan.reason
        poses += [list(s.pose) for s in plan.steps if s.pose is not None]
    return poses


def _check_motions(robot, cfg, planned):
    """Every motion command sent lies in the checked set (independent checks, see above)."""
    since_last = []
    for iface, method, args in robot.log:
        if method not in MOTION_METHODS:
            since_last.append((method, args))
            continue
        pose, speed, accel = np.asarray(args[0], float), float(args[1]), float(args[2])
        assert any(np.allclose(pose, p, atol=1e-12) for p in planned), pose
        assert np.all(np.isfinite(pose))
        assert np.all(pose[:3] >= cfg.workspace_min_m) and np.all(pose[:3] <= cfg.workspace_max_m)
        tool_z = Rotation.from_rotvec(pose[3:]).as_matrix()[:, 2]
        assert math.acos(np.clip(-tool_z[2], -1, 1)) <= cfg.max_approach_tilt_rad + 1e-9
        if method == "moveJ_IK":
            assert 0 < speed <= min(cfg.max_joint_speed_rad_s, UR10E.joint_speed_rad_s)
            assert 0 < accel <= min(cfg.max_joint_accel_rad_s2, UR10E.joint_accel_rad_s2)
        else:
            assert 0 < speed <= min(cfg.max_speed_mps, UR10E.tcp_speed_mps)
            assert 0 < accel <= min(cfg.max_accel_mps2, UR10E.tcp_accel_mps2)
        asked = {m for m, a in since_last if m in ("isPoseWithinSafetyLimits",
                                                   "getInverseKinematicsHasSolution")
                 and np.allclose(a[0], pose, atol=0)}
        assert asked == {"isPoseWithinSafetyLimits", "getInverseKinematicsHasSolution"}, method
        names = [m for m, _ in since_last]
        assert any(names[i:i + 6] == STATE_CHECK for i in range(len(names))), names
        since_last = []


def _check_case(robot, cfg, planned, outcome, error):
    """The invariants of one injected case; returns how the pick ended."""
    assert robot.injected is not None, "the fault never fired"
    k = robot.injected[0]
    assert not robot.vacuum, "vacuum left on"
    assert not robot.moving, "arm left moving"
    _check_motions(robot, cfg, planned)
    if error is None:
        assert outcome.status in ("picked", "unverified", "failed"), outcome
        return "completed"
    after = [m for _, m, _ in robot.log[k + 1:]]
    assert not [m for m in after if m in MOTION_METHODS], f"motion after the fault: {after}"
    assert any(m in ("stopL", "stopJ") for m in after), f"no stop after the fault: {after}"
    if isinstance(error, KeyboardInterrupt):
        report = " ".join(getattr(error, "__notes__", []))
        assert report.endswith("motion stopped, vacuum off"), report
        return "interrupted, reported"
    assert isinstance(error, ur.RobotError) and error.made_safe, repr(error)
    assert str(error).endswith("motion stopped, vacuum off"), str(error)
    assert error.outcome.status == "aborted" and error.outcome.reason == str(error)
    return "aborted, reported"


def test_every_fault_at_every_call_index_leaves_the_cell_safe(capsys):
    rows, total = [], 0
    for name, scenario in _scenarios().items():
        nominal = FakeRobot(**scenario["robot"])
        outcome = _run(scenario, nominal)
        assert outcome.status == "picked", outcome
        planned = _planned_poses(scenario)
        _check_motions(nominal, scenario["config"], planned)
        n_calls = len(nominal.log)
        for kind in FAULTS:
            ends: dict[str, int] = {}
            for k in range(n_calls):
                robot = FakeRobot(**scenario["robot"], inject=(k, kind))
                outcome = error = None
                try:
                    outcome = _run(scenario, robot)
                except (ur.RobotError, KeyboardInterrupt) as exc:
                    error = exc
                try:
                    end = _check_case(robot, scenario["config"], planned, outcome, error)
                except AssertionError as exc:
                    raise AssertionError(f"{name}, {kind} at call {k} "
                                         f"({robot.injected}): {exc}") from exc
                ends[end] = ends.get(end, 0) + 1
            total += n_calls
            rows.append((name, kind, n_calls, ends))
    lines = ["", "robot fault injection: scenario | fault | call indices | result"]
    for name, kind, n, ends in rows:
        lines.append(f"  {name} | {kind} | {n} | "
                     + ", ".join(f"{v} {k}" for k, v in sorted(ends.items())))
    lines.append(f"robot fault injection: {total} cases, {total} safe (vacuum off, motion "
                 f"stopped, only checked commands, outcome reported)")
    text = "\n".join(lines)
    print(text)  # in the -rA passes section
    with capsys.disabled():
        print(text)  # and straight to the terminal
    assert total > 0


def test_a_failed_stop_still_switches_the_vacuum_off():
    robot = FakeRobot(fail_on=("moveL", 2), failure="disconnect", reconnects=False)
    robot.connected = True
    control, receive, io = interfaces(robot)

    def broken_stop(a=10.0, asynchronous=False):
        robot.enter("control", "stopL", a, asynchronous)
        raise KeyboardInterrupt  # a second Ctrl-C during the safe stop

    control.stopL = broken_stop
    robot.reconnects = True
    with pytest.raises(ur.RobotError, match="stopL FAILED .*: check the arm, vacuum off$"):
        ur.pick_object(make_object([[0, 0, 0.5]]), control, receive, io, base_config(),
                       cam2base=CAM2BASE, sleep=lambda s: None)
    assert not robot.vacuum
