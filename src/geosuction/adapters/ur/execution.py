"""Running plans on the robot: connect, move with checks, vacuum, seal, pick an object.

Every function that moves the robot takes the three ur_rtde interface
objects (``rtde_control.RTDEControlInterface``,
``rtde_receive.RTDEReceiveInterface``, ``rtde_io.RTDEIOInterface``) as
arguments, so tests pass in-memory stand-ins; :func:`connect` makes the real
ones. Every motion command is re-validated right before it is sent
(:mod:`.safety`), and each public function wraps all of its work in one
``try`` whose handler stops the arm and switches the vacuum off
(:mod:`.failsafe`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...cell import CellConfig, check_pose
from ...cell.limits import MAX_WAIT_S, UR_IO
from ...result import ObjectResult
from .. import require
from .failsafe import Link, PlanRefused, RobotError, abort
from .planning import PickPlan, Step, candidates, plan_pick
from .safety import MOTIONS, controller_problem, motion_problem, robot_state_problem

__all__ = [
    "Attempt",
    "PickOutcome",
    "connect",
    "execute_plan",
    "move_to",
    "pick_object",
    "prepare_robot",
]

#: Seconds between polls of an until-contact descent (the RTDE data rate is 500 Hz).
POLL_S = 0.008


def connect(host: str) -> tuple[Any, Any, Any]:
    """Open ``(rtde_control, rtde_receive, rtde_io)`` interfaces to the robot at ``host``."""
    with require("geosuction.adapters.ur", "ur_rtde to drive a robot", "ur"):
        import rtde_control
        import rtde_io
        import rtde_receive
    try:
        receive = rtde_receive.RTDEReceiveInterface(host)
        control = rtde_control.RTDEControlInterface(host)
        io = rtde_io.RTDEIOInterface(host)
    except RuntimeError as exc:
        raise RobotError(f"cannot connect to the robot at {host}: {exc}") from None
    return control, receive, io


def prepare_robot(control: Any, config: CellConfig) -> None:
    """Set the suction cup's TCP offset on the controller (``setTcp``)."""
    if not control.setTcp([float(v) for v in config.tcp_offset]):
        raise RobotError("setTcp was refused by the controller")


@dataclass(frozen=True)
class Attempt:
    """What one candidate's execution gave.

    ``status``: ``picked`` (sealed, lifted, released), ``unverified`` (the
    same, on a cell without a seal sensor), ``no_seal``, ``no_contact``
    (until-contact descent reached its travel limit), ``lost`` (the seal
    broke in the lift) or ``refused`` (nothing sent).
    """

    candidate: int
    status: str
    reason: str | None = None


@dataclass(frozen=True)
class PickOutcome:
    """The result of picking one object.

    ``status``: ``picked``, ``unverified`` (no seal sensor: done, not
    checked), ``failed`` (every candidate tried or refused) or ``aborted``
    (a fault stopped the pick; ``reason`` says what happened and what was
    done: motion stopped, vacuum off).
    """

    object_index: int
    status: str
    attempts: tuple[Attempt, ...]
    reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"object_index": self.object_index, "status": self.status, "reason": self.reason,
                "attempts": [a.__dict__ for a in self.attempts]}


# ----------------------------------------------------------------------------- commands


def _command_problem(link: Link, step: Step) -> str | None:
    why = motion_problem(step.action, step.name, step.pose, step.speed, step.accel, link.config)
    if why is None and step.action == "moveL_until_contact":
        d = np.asarray(step.direction if step.direction is not None else [np.nan] * 6, float)
        if d.shape != (6,) or not np.all(np.isfinite(d)) or abs(np.linalg.norm(d[:3]) - 1) > 1e-6:
            why = f"{step.name}: contact direction {d.tolist()} is not a unit vector"
    return why or controller_problem(link.control, step.name, step.pose)


def _move(link: Link, step: Step, *, asynchronous: bool = False) -> None:
    """Check the command, then the robot's state, then send it; a refusal or failure raises.

    The state check comes last so that nothing but the send itself lies
    between it and the command (a protective stop in that instant makes the
    controller refuse the command, which is caught as ``False``).
    """
    link.doing = f"moving to {step.name} ({link.where})"
    why = _command_problem(link, step)
    if why is not None:
        error = PlanRefused if link.plan_sent == 0 else RobotError
        raise error(f"refusing to send {step.name}: {why} ({link.where})")
    problem = robot_state_problem(link.control, link.receive, link.io)  # last, right before
    if problem is not None:
        raise RobotError(f"{problem} before {link.doing}")
    pose = [float(v) for v in step.pose]
    link.stop = "stopJ" if step.action == "moveJ_IK" else "stopL"
    link.plan_sent += 1
    if step.action == "moveJ_IK":
        ok = link.control.moveJ_IK(pose, step.speed, step.accel)
    elif asynchronous:
        ok = link.control.moveL(pose, step.speed, step.accel, True)
    else:
        ok = link.control.moveL(pose, step.speed, step.accel)
    if not ok:
        problem = robot_state_problem(link.control, link.receive, link.io)
        raise RobotError(f"{problem or step.action + ' returned False'} while {link.doing}")


def _descend_until_contact(link: Link, step: Step, start: Step) -> bool:
    """Asynchronous ``moveL`` to the travel limit, stopped at the first contact.

    The controller is commanded to the travel limit itself, so the cup can
    never go further; the loop polls the robot state, ``toolContact`` and
    the async status every :data:`POLL_S` and gives up (a fault) after
    1.5x the travel time plus 2 s. Returns True at contact, False when the
    limit was reached without one.
    """
    limit = np.asarray(step.pose[:3])
    travel_m = float(np.linalg.norm(limit - np.asarray(start.pose[:3])))
    budget_s = 1.5 * travel_m / float(step.speed) + 2.0
    _move(link, step, asynchronous=True)
    link.doing = f"descending until contact ({link.where})"
    direction = [float(v) for v in step.direction]
    control, receive = link.control, link.receive
    for _ in range(math.ceil(budget_s / POLL_S)):
        problem = robot_state_problem(control, receive, link.io)
        if problem is not None:
            raise RobotError(f"{problem} while {link.doing}")
        if control.toolContact(direction) > 0:
            control.stopL(link.config.stop_decel_mps2)
            return True
        if not control.getAsyncOperationProgressEx().isAsyncOperationRunning():
            tcp = np.asarray(receive.getActualTCPPose()[:3], dtype=np.float64)
            if np.linalg.norm(tcp - limit) < 0.002:
                return False  # else the move has not started yet: keep polling
        link.sleep(POLL_S)
    raise RobotError(f"the until-contact descent did not end within {budget_s:.1f} s "
                     f"({link.where})")


def _vacuum(link: Link, on: bool) -> None:
    link.doing = f"switching the vacuum {'on' if on else 'off'} ({link.where})"
    link.plan_sent += 1
    if not link.set_vacuum(on):
        raise RobotError(f"the controller refused vacuum {'on' if on else 'off'} ({link.where})")


def _sealed(link: Link) -> bool | None:
    """The seal sensor's verdict, or None on a cell without one (``seal_check = "none"``).

    A reading that cannot be a vacuum transducer's (not finite, or outside the
    analog input's range by more than its margin) is a sensor fault: ``RobotError``
    (the caller's handler stops the arm and switches the vacuum off).
    """
    config = link.config
    if not config.seal_verified:
        return None
    link.doing = f"reading the seal sensor ({link.where})"
    if config.seal_input_kind == "digital":
        return bool(link.receive.getDigitalInState(config.seal_input)) == config.seal_sealed_when
    read = (link.receive.getStandardAnalogInput0 if config.seal_input == 0
            else link.receive.getStandardAnalogInput1)
    volts = float(read())
    lo, hi = UR_IO.analog_min_v - UR_IO.analog_margin_v, UR_IO.analog_max_v + UR_IO.analog_margin_v
    if not (math.isfinite(volts) and lo <= volts <= hi):
        raise RobotError(f"seal sensor fault: analog input {config.seal_input} reads {volts!r} V, "
                         f"outside [{lo:g}, {hi:g}] V ({link.where})")
    return volts >= config.seal_threshold_v


def _check_sensor_open(link: Link) -> None:
    """Before the vacuum goes on, the seal sensor must read "not sealed": a sensor that says
    sealed with no vacuum is stuck (or wired wrong), and every pick would be reported made."""
    if _sealed(link) is True:
        raise RobotError(f"seal sensor stuck: it reads sealed before the vacuum is on "
                         f"({link.where}); check the sensor and its wiring")


# ----------------------------------------------------------------------------- plans


def _precheck(link: Link, plan: PickPlan) -> None:
    """Refuse (``PlanRefused``, nothing sent) a plan with any step that fails the checks."""
    if not plan.ok:
        raise PlanRefused(f"refusing to execute: {plan.reason}")
    for step in plan.steps:
        link.doing = f"checking {step.name} ({link.where})"
        if step.action in MOTIONS:
            why = _command_problem(link, step)
        elif step.action == "wait":
            value = step.value
            ok = isinstance(value, (int, float)) and 0 <= value <= MAX_WAIT_S
            why = None if ok else f"{step.name}: wait {value!r} s is not in [0, {MAX_WAIT_S:g}]"
        elif step.action in ("vacuum", "check_seal"):
            why = None
        else:
            why = f"{step.name}: unknown action {step.action!r}"
        if why is not None:
            raise PlanRefused(f"refusing to execute: {why} ({link.where})")
    names = [s.name for s in plan.steps]
    if "pregrasp" not in names:
        raise PlanRefused(f"refusing to execute: the plan has no pregrasp to retreat to "
                          f"({link.where})")


def _execute(link: Link, plan: PickPlan) -> Attempt:
    """Run one plan's steps (no safe stop here: the caller's handler does it)."""
    link.where = f"object {plan.object_index}, candidate {plan.candidate}"
    link.plan_sent = 0
    _precheck(link, plan)
    held = False
    for step in plan.steps:
        if step.action == "moveL_until_contact":
            if not _descend_until_contact(link, step, plan.step("pregrasp")):
                _move(link, plan.step("pregrasp"))
                return Attempt(plan.candidate, "no_contact",
                               f"no contact within {link.config.overtravel_m * 1000:g} mm past "
                               "the scored contact point")
        elif step.action in MOTIONS:
            _move(link, step)
            if held and step.name == "lift" and _sealed(link) is False:
                _vacuum(link, False)
                for s in plan.steps:
                    if s.name == "capture":
                        _move(link, s)
                return Attempt(plan.candidate, "lost", "seal broke during the lift")
        elif step.action == "vacuum":
            if step.value and not held:
                _check_sensor_open(link)
            _vacuum(link, bool(step.value))
            held = bool(step.value)
        elif step.action == "wait":
            link.doing = f"waiting ({step.name}, {link.where})"
            link.sleep(float(step.value))
        elif step.action == "check_seal" and _sealed(link) is False:
            _vacuum(link, False)
            _move(link, plan.step("pregrasp"))
            return Attempt(plan.candidate, "no_seal", "no vacuum seal after the dwell")
    return Attempt(plan.candidate, "picked" if link.config.seal_verified else "unverified")


def execute_plan(
    plan: PickPlan,
    control: Any,
    receive: Any,
    io: Any,
    config: CellConfig,
    *,
    sleep: Callable[[float], None] = time.sleep,
) -> Attempt:
    """Run one plan; returns an :class:`Attempt` (``picked``, ``unverified``, ``no_seal``, ...).

    ``no_seal``: the seal check failed after the dwell; the vacuum is switched
    off and the TCP retreats to the pre-grasp pose. ``lost``: the seal broke
    during the lift (the object fell); vacuum off, return to the capture pose.

    Raises
    ------
    ValueError
        (:class:`PlanRefused`) The plan, or one of its commands, fails the
        checks (a reason, a pose outside the box or the controller's limits,
        a speed above the cell's limits); nothing is sent to the robot.
    RobotError
        Anything that went wrong once commands were sent (lost connection,
        protective stop, a refused command, any exception); motion is
        stopped and the vacuum switched off first. A ``KeyboardInterrupt``
        is re-raised after the same safe stop, with the report as a note.
    """
    link = Link(control, receive, io, config, sleep)
    try:
        return _execute(link, plan)
    except PlanRefused:  # raised only before the plan's first command
        raise
    except BaseException as exc:
        abort(link, exc)


def move_to(control: Any, receive: Any, io: Any, config: CellConfig, pose: Any,
            name: str = "move") -> None:
    """Move the TCP to a UR pose, with the checks and the safe stop of a plan.

    Raises ``ValueError`` for a pose that fails the checks (nothing sent) and
    :class:`RobotError` as :func:`execute_plan` does.
    """
    p = check_pose(pose, name)
    if config.transfer == "moveJ_IK":
        step = Step("moveJ_IK", name, tuple(p), config.joint_speed_rad_s, config.joint_accel_rad_s2)
    else:
        step = Step("moveL", name, tuple(p), config.speed_mps, config.accel_mps2)
    why = motion_problem(step.action, name, step.pose, step.speed, step.accel, config)
    if why is not None:
        raise PlanRefused(f"refusing to move: {why}")
    link = Link(control, receive, io, config, where=name)
    try:
        _move(link, step)
    except PlanRefused:
        raise
    except BaseException as exc:
        abort(link, exc)


def _pick(link: Link, obj: ObjectResult, attempts: list[Attempt], *, clock: Any,
          belt_speed: Any, **plan_kwargs: Any) -> PickOutcome:
    executed = 0
    for rank, grasp in enumerate(candidates(obj)):
        if executed >= link.config.max_attempts:
            break
        link.doing = f"planning object {obj.index}, candidate {rank}"
        try:
            plan = plan_pick(
                grasp, link.config, object_index=obj.index, candidate=rank, label=obj.label,
                now_s=None if clock is None else clock(),
                belt_speed_mps=None if belt_speed is None else belt_speed(), **plan_kwargs)
        except ValueError as exc:  # a degenerate grasp or camera pose: refuse, never move
            attempts.append(Attempt(rank, "refused", f"cannot plan: {exc}"))
            continue
        if not plan.ok:
            attempts.append(Attempt(rank, "refused", plan.reason))
            continue
        try:
            attempt = _execute(link, plan)
        except PlanRefused as exc:
            attempts.append(Attempt(rank, "refused", str(exc)))
            continue
        executed += 1
        attempts.append(attempt)
        if attempt.status in ("picked", "unverified"):
            return PickOutcome(obj.index, attempt.status, tuple(attempts))
        if attempt.status == "lost":
            break  # the object fell and moved: re-capture before trying again
    if not attempts:
        reason = obj.reason or "no grasp candidates"
    else:
        reason = "; ".join(f"candidate {a.candidate}: {a.status}"
                           + (f" ({a.reason})" if a.reason else "") for a in attempts)
    return PickOutcome(obj.index, "failed", tuple(attempts), reason)


def pick_object(
    obj: ObjectResult,
    control: Any,
    receive: Any,
    io: Any,
    config: CellConfig,
    *,
    cam2base: Any = None,
    timestamp_s: float | None = None,
    clock: Callable[[], float] | None = None,
    belt_speed: Callable[[], float] | None = None,
    sleep: Callable[[float], None] = time.sleep,
    x_reference: Any = None,
) -> PickOutcome:
    """Pick one object, trying its ranked candidates until one seals.

    Each candidate is planned just before it runs (so in conveyor mode the
    belt motion is computed from ``clock()`` then, and ``belt_speed()`` is read
    per pick when given). Refused candidates (by the planner or by the checks
    before their first command) are skipped with their reason; at most
    ``config.max_attempts`` are executed. ``cam2base``: see :func:`plan_pick`.

    The whole pick runs inside one ``try``: on any exception or a
    ``KeyboardInterrupt`` the arm is stopped and the vacuum switched off, and
    a :class:`RobotError` is raised whose ``outcome`` is the
    :class:`PickOutcome` (status ``aborted``, the attempts so far, and the
    report); a ``KeyboardInterrupt`` is re-raised with the report as a note.
    """
    link = Link(control, receive, io, config, sleep, where=f"object {obj.index}")
    attempts: list[Attempt] = []
    try:
        return _pick(link, obj, attempts, clock=clock, belt_speed=belt_speed,
                     cam2base=cam2base, timestamp_s=timestamp_s, x_reference=x_reference)
    except BaseException as exc:
        abort(link, exc,
              outcome=lambda report: PickOutcome(obj.index, "aborted", tuple(attempts), report))
