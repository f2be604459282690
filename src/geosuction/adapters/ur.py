"""Suction picks on a Universal Robots arm (UR10e in the paper) through ur_rtde.

Needs the ``ur`` extra for a real robot (``pip install 'geosuction[ur]'``,
which brings ``ur-rtde``); planning, dry runs and the pose math need only
numpy. Every function that moves the robot takes the three ur_rtde interface
objects as arguments (``rtde_control.RTDEControlInterface``,
``rtde_receive.RTDEReceiveInterface``, ``rtde_io.RTDEIOInterface``), so tests
pass in-memory stand-ins; :func:`connect` makes the real ones.

The flow for one object:

1. :func:`plan_pick` turns a :class:`~geosuction.result.Grasp` into a
   :class:`PickPlan`: the grasp in the base frame (``cam2base @ grasp2cam``),
   the TCP pose with tool z along the approach, moved along the belt in
   conveyor mode, the pre-grasp standoff, descent, vacuum, dwell, seal check,
   lift, drop-off and return steps. Every pose is checked (finite, inside the
   workspace box, approach tilt) and a plan that fails a check carries a
   ``reason`` and no steps.
2. :func:`execute_plan` runs one plan; it refuses a plan with a reason before
   sending any command, checks the robot's state before each motion, and on a
   lost connection or a protective stop stops, switches the vacuum off and
   raises :class:`RobotError` saying what happened.
3. :func:`pick_object` tries the object's ranked candidates in turn (up to
   ``max_attempts``): no seal means vacuum off, retreat, next candidate.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..cell import CellConfig, check_pose, matrix_to_pose, pose_to_matrix
from ..frame import check_transform
from ..result import Grasp, ObjectResult

__all__ = [
    "SAFETY_MODES",
    "Attempt",
    "PickOutcome",
    "PickPlan",
    "RobotError",
    "Step",
    "approach_tilt_rad",
    "check_motion_poses",
    "connect",
    "conveyor_shift",
    "execute_plan",
    "format_plans",
    "grasp_to_tcp",
    "pick_object",
    "plan_object",
    "plan_pick",
    "prepare_robot",
    "robot_state_problem",
    "tool_orientation",
]

logger = logging.getLogger(__name__)

#: UR safety modes (``getSafetyMode``); motion is allowed in NORMAL and REDUCED.
SAFETY_MODES = {
    1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
    10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
_MOTION_OK = (1, 2)
DOWN = np.array([0.0, 0.0, -1.0])


class RobotError(RuntimeError):
    """The robot stopped or could not be reached; the message says what happened."""


def connect(host: str) -> tuple[Any, Any, Any]:
    """Open ``(rtde_control, rtde_receive, rtde_io)`` interfaces to the robot at ``host``."""
    try:
        import rtde_control
        import rtde_io
        import rtde_receive
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "geosuction.adapters.ur needs ur_rtde to drive a robot: pip install 'geosuction[ur]'"
        ) from exc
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


# ----------------------------------------------------------------------------- pose math


def tool_orientation(approach_base: Any, x_reference: Any = (1.0, 0.0, 0.0)) -> np.ndarray:
    """(3, 3) TCP rotation in the base frame with tool z along ``approach_base``.

    A round cup is symmetric about its axis, so the rotation about z is free:
    tool x is ``x_reference`` (typically the current or capture TCP x-axis)
    projected onto the plane normal to the approach, which keeps the wrist
    from spinning; base y (then base x) is used when the reference is parallel
    to the approach.
    """
    z = np.asarray(approach_base, dtype=np.float64).reshape(3)
    nz = float(np.linalg.norm(z))
    if not (np.isfinite(nz) and nz > 1e-9):
        raise ValueError(f"approach must be a non-zero finite vector, got {z.tolist()}")
    z = z / nz
    for hint in (np.asarray(x_reference, dtype=np.float64).reshape(3), np.array([0.0, 1, 0]),
                 np.array([1.0, 0, 0])):
        x = hint - (hint @ z) * z
        nx = float(np.linalg.norm(x))
        if nx > 1e-6:
            break
    x = x / nx
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def approach_tilt_rad(approach_base: Any) -> float:
    """Angle (radians) between an approach direction and straight down (base -z)."""
    a = np.asarray(approach_base, dtype=np.float64)
    a = a / np.linalg.norm(a)
    return float(math.acos(float(np.clip(a @ DOWN, -1.0, 1.0))))


def grasp_to_tcp(
    grasp2base: Any,
    *,
    approach_base: Any = None,
    x_reference: Any = (1.0, 0.0, 0.0),
    offset_m: float = 0.0,
) -> np.ndarray:
    """(4, 4) TCP pose in the base frame for a grasp pose in the base frame.

    The TCP origin is the contact point moved ``offset_m`` along the approach
    (negative: back off towards the robot, positive: press into the surface);
    tool z is the approach (the grasp's z-axis, or ``approach_base`` when the
    cell fixes it), tool x from :func:`tool_orientation`.
    """
    G = check_transform(grasp2base, "grasp2base")
    a = G[:3, 2] if approach_base is None else np.asarray(approach_base, dtype=np.float64)
    R = tool_orientation(a, x_reference)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = G[:3, 3] + float(offset_m) * R[:, 2]
    return T


def conveyor_shift(direction_base: Any, speed_mps: float, dt_s: float) -> np.ndarray:
    """(3,) base-frame displacement of an object on the belt after ``dt_s`` seconds."""
    d = np.asarray(direction_base, dtype=np.float64)
    return d / np.linalg.norm(d) * float(speed_mps) * float(dt_s)


def check_motion_poses(poses: dict[str, np.ndarray], config: CellConfig) -> str | None:
    """Why the named TCP poses may not be visited, or None when they all may.

    Checks each pose is six finite numbers and its position lies inside the
    workspace box.
    """
    lo, hi = config.workspace_min_m, config.workspace_max_m
    for name, pose in poses.items():
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (6,) or not np.all(np.isfinite(p)):
            return f"{name} pose is not finite: {np.round(p, 4).tolist()}"
        if np.any(p[:3] < lo - 1e-9) or np.any(p[:3] > hi + 1e-9):
            return (
                f"{name} position {np.round(p[:3], 4).tolist()} m lies outside the workspace box "
                f"{lo.tolist()}..{hi.tolist()}"
            )
    return None


# ----------------------------------------------------------------------------- plans


@dataclass(frozen=True)
class Step:
    """One robot command of a plan.

    ``action`` is one of ``moveL``, ``moveJ_IK``, ``moveUntilContact``,
    ``vacuum``, ``wait``, ``check_seal``; ``pose`` a UR pose (metres,
    radians) for moves, ``speed``/``accel`` in m/s, m/s^2 (rad/s, rad/s^2 for
    ``moveJ_IK``), ``value`` the vacuum state or the wait in seconds.
    """

    action: str
    name: str
    pose: tuple[float, ...] | None = None
    speed: float | None = None
    accel: float | None = None
    value: float | bool | None = None
    direction: tuple[float, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"action": self.action, "name": self.name}
        for key in ("pose", "speed", "accel", "value", "direction"):
            value = getattr(self, key)
            if value is not None:
                out[key] = [round(v, 6) for v in value] if isinstance(value, tuple) else value
        return out

    def describe(self, config: CellConfig) -> str:
        if self.pose is not None and self.action != "moveUntilContact":
            p = self.pose
            unit = "rad/s" if self.action == "moveJ_IK" else "m/s"
            return (f"{self.action:<8} {self.name:<10} xyz=({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) m"
                    f"  rxyz=({p[3]:+.4f}, {p[4]:+.4f}, {p[5]:+.4f}) rad  v={self.speed:g} {unit}")
        if self.action == "moveUntilContact":
            return (f"moveUntilContact {self.name}: along {np.round(self.direction[:3], 4).tolist()} "
                    f"at {self.speed:g} m/s until contact (planned contact "
                    f"xyz=({self.pose[0]:+.4f}, {self.pose[1]:+.4f}, {self.pose[2]:+.4f}))")
        if self.action == "vacuum":
            where = "tool" if config.vacuum_output_kind == "tool" else "standard"
            return f"vacuum   {'ON ' if self.value else 'OFF'}       {where} digital out " \
                   f"{config.vacuum_output} := {bool(self.value)}"
        if self.action == "wait":
            return f"wait     {self.name:<10} {self.value:g} s"
        if self.action == "check_seal":
            if config.seal_input_kind == "none":
                return "check    seal       (no vacuum sensor wired: not checked)"
            if config.seal_input_kind == "digital":
                return (f"check    seal       digital in {config.seal_input} == "
                        f"{config.seal_sealed_when} else: vacuum off, retreat, next candidate")
            return (f"check    seal       analog in {config.seal_input} >= "
                    f"{config.seal_threshold_v:g} V else: vacuum off, retreat, next candidate")
        return f"{self.action} {self.name}"


@dataclass(frozen=True, eq=False)
class PickPlan:
    """The motion and IO for one grasp candidate, or why it is refused.

    Attributes
    ----------
    object_index, candidate : int
        Which object and which of its ranked candidates (0 = the selected one).
    label : str or None
    grasp2base : (4, 4) float64 or None
        The grasp pose in the base frame as scored (before any belt motion).
    tcp_contact : (4, 4) float64 or None
        The TCP at contact (press depth included, belt motion included).
    steps : tuple of Step
        Empty when ``reason`` is set.
    reason : str or None
        Why this candidate is not executed (unsafe pose, leaves the belt window, ...).
    shift_m : (3,) float64
        Belt displacement applied to the contact pose (zeros without a conveyor).
    contact_time_s : float or None
        Planned contact time (conveyor mode), same clock as the frame timestamp.
    """

    object_index: int
    candidate: int
    label: str | None
    grasp2base: np.ndarray | None
    tcp_contact: np.ndarray | None
    steps: tuple[Step, ...]
    reason: str | None = None
    shift_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    contact_time_s: float | None = None
    score: float | None = None

    @property
    def ok(self) -> bool:
        return self.reason is None

    def step(self, name: str) -> Step:
        """The step called ``name`` (``pregrasp``, ``contact``, ``lift``, ...)."""
        for s in self.steps:
            if s.name == name:
                return s
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        def arr(a: np.ndarray | None) -> Any:
            return None if a is None else np.round(a, 6).tolist()

        return {
            "object_index": self.object_index,
            "candidate": self.candidate,
            "label": self.label,
            "score": self.score,
            "reason": self.reason,
            "grasp2base": arr(self.grasp2base),
            "tcp_contact": arr(self.tcp_contact),
            "tcp_contact_pose": None if self.tcp_contact is None
            else np.round(matrix_to_pose(self.tcp_contact), 6).tolist(),
            "shift_m": arr(self.shift_m),
            "contact_time_s": self.contact_time_s,
            "steps": [s.to_dict() for s in self.steps],
        }


def _refused(obj: int, cand: int, label: str | None, reason: str, G: np.ndarray | None = None,
             score: float | None = None) -> PickPlan:
    return PickPlan(obj, cand, label, G, None, (), reason=reason, score=score)


def _tuple(pose: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in pose)


def plan_pick(
    grasp: Grasp,
    config: CellConfig,
    *,
    cam2base: Any = None,
    object_index: int = 0,
    candidate: int = 0,
    label: str | None = None,
    timestamp_s: float | None = None,
    now_s: float | None = None,
    belt_speed_mps: float | None = None,
    x_reference: Any = None,
) -> PickPlan:
    """Plan the pick of one grasp candidate; a refused plan has a ``reason``.

    Parameters
    ----------
    grasp : Grasp
        Its ``grasp2base`` is used when set, else ``cam2base @ grasp2cam``.
    config : CellConfig
    cam2base : (4, 4) float64, optional
        Camera pose in the base frame, when the grasp has no ``grasp2base``.
    timestamp_s : float, optional
        The frame's capture time; required in conveyor mode.
    now_s : float, optional
        The planning time on the same clock (conveyor mode); default
        ``timestamp_s`` (a dry run plans as if at capture time).
    belt_speed_mps : float, optional
        A belt speed read for this pick; default the configured one.
    x_reference : (3,), optional
        Tool x to stay close to; default the capture pose's tool x, else base x.

    Returns
    -------
    PickPlan
        Steps: ``pregrasp`` (standoff along the approach), ``contact``
        (linear descent to ``press_m`` past the contact point, or
        moveUntilContact), ``vacuum`` on, ``dwell``, ``seal`` check, ``lift``
        (``lift_m`` straight up), ``dropoff``, vacuum off, ``release`` wait,
        ``capture`` (return). Poses absent from the config (drop-off, capture)
        are left out, and the plan says so in no step.
    """
    score = float(grasp.score)
    if grasp.grasp2base is not None:
        G = np.asarray(grasp.grasp2base, dtype=np.float64)
    elif cam2base is not None:
        C = check_transform(cam2base, "cam2base")
        G = C @ np.asarray(grasp.grasp2cam, dtype=np.float64)
    else:
        return _refused(object_index, candidate, label,
                        "no camera pose: the frame has no cam2base and none was given", score=score)
    if G.shape != (4, 4) or not np.all(np.isfinite(G)):
        return _refused(object_index, candidate, label, "grasp pose is not finite (NaN in the grasp)",
                        score=score)
    approach = G[:3, 2] if config.approach_base is None else config.approach_base
    tilt = approach_tilt_rad(approach)
    if tilt > config.max_approach_tilt_rad + 1e-9:
        return _refused(
            object_index, candidate, label,
            f"approach tilts {math.degrees(tilt):.1f} deg from vertical, more than the "
            f"{math.degrees(config.max_approach_tilt_rad):.1f} deg allowed", G, score)
    if x_reference is None:
        x_reference = (pose_to_matrix(config.capture_pose)[:3, 0] if config.capture_pose is not None
                       else (1.0, 0.0, 0.0))
    contact = grasp_to_tcp(G, approach_base=config.approach_base, x_reference=x_reference,
                           offset_m=config.press_m)
    pre = grasp_to_tcp(G, approach_base=config.approach_base, x_reference=x_reference,
                       offset_m=-config.standoff_m)
    shift = np.zeros(3)
    contact_time = None
    if config.conveyor is not None:
        if timestamp_s is None:
            return _refused(object_index, candidate, label,
                            "conveyor mode needs the frame's capture timestamp", G, score)
        now = float(timestamp_s if now_s is None else now_s)
        if now < timestamp_s - 1e-6:
            return _refused(object_index, candidate, label,
                            f"planning time {now:.3f} s precedes the frame timestamp "
                            f"{timestamp_s:.3f} s: the clocks differ", G, score)
        speed = config.conveyor.speed_mps if belt_speed_mps is None else float(belt_speed_mps)
        if not (math.isfinite(speed) and speed >= 0):
            return _refused(object_index, candidate, label,
                            f"belt speed reading {speed} is not a valid speed", G, score)
        contact_time = now + config.conveyor.lead_time_s
        descent_s = (config.standoff_m + config.press_m) / config.approach_speed_mps
        shift = conveyor_shift(config.conveyor.direction_base, speed, contact_time - timestamp_s)
        pre_shift = conveyor_shift(config.conveyor.direction_base, speed,
                                   max(contact_time - descent_s, now) - timestamp_s)
        contact = contact.copy()
        pre = pre.copy()
        contact[:3, 3] += shift
        pre[:3, 3] += pre_shift
    lift = contact.copy()
    lift[:3, 3] += np.array([0.0, 0.0, config.lift_m])
    poses = {"pregrasp": matrix_to_pose(pre), "contact": matrix_to_pose(contact),
             "lift": matrix_to_pose(lift)}
    if config.dropoff_pose is not None:
        poses["dropoff"] = config.dropoff_pose
    if config.capture_pose is not None:
        poses["capture"] = config.capture_pose
    why = check_motion_poses(poses, config)
    if why is not None:
        if config.conveyor is not None and any(k in why for k in ("pregrasp", "contact", "lift")):
            why = (f"object leaves the reachable window before contact (belt moves it "
                   f"{np.linalg.norm(shift):.3f} m by t={contact_time:.3f} s): {why}")
        return _refused(object_index, candidate, label, why, G, score)
    v, a = config.speed_mps, config.accel_mps2
    va, aa = config.approach_speed_mps, config.approach_accel_mps2

    def transfer(name: str, pose: np.ndarray) -> Step:
        if config.transfer == "moveJ_IK":
            return Step("moveJ_IK", name, _tuple(pose), config.joint_speed_rad_s,
                        config.joint_accel_rad_s2)
        return Step("moveL", name, _tuple(pose), v, a)

    steps = [transfer("pregrasp", poses["pregrasp"])]
    if config.descent == "linear":
        steps.append(Step("moveL", "contact", _tuple(poses["contact"]), va, aa))
    else:
        d = contact[:3, 2]
        steps.append(Step("moveUntilContact", "contact", _tuple(poses["contact"]), va, aa,
                          direction=(*(float(x) for x in d), 0.0, 0.0, 0.0)))
    steps += [
        Step("vacuum", "vacuum_on", value=True),
        Step("wait", "dwell", value=float(config.dwell_s)),
        Step("check_seal", "seal"),
        Step("moveL", "lift", _tuple(poses["lift"]), va, aa),
    ]
    if "dropoff" in poses:
        steps.append(transfer("dropoff", poses["dropoff"]))
    steps += [Step("vacuum", "vacuum_off", value=False),
              Step("wait", "release", value=float(config.release_s))]
    if "capture" in poses:
        steps.append(transfer("capture", poses["capture"]))
    return PickPlan(object_index, candidate, label, G, contact, tuple(steps), None, shift,
                    contact_time, score)


def _candidates(obj: ObjectResult) -> tuple[Grasp, ...]:
    if obj.candidates:
        return tuple(obj.candidates)
    return () if obj.grasp is None else (obj.grasp,)


def plan_object(obj: ObjectResult, config: CellConfig, **kwargs: Any) -> list[PickPlan]:
    """Plans for an object's ranked candidates, up to ``max_attempts`` executable ones.

    Refused candidates are kept in the list (with their reason) and do not
    count against ``max_attempts``. Keyword arguments go to :func:`plan_pick`.
    """
    plans: list[PickPlan] = []
    n_ok = 0
    for rank, grasp in enumerate(_candidates(obj)):
        plan = plan_pick(grasp, config, object_index=obj.index, candidate=rank, label=obj.label,
                         **kwargs)
        plans.append(plan)
        n_ok += plan.ok
        if n_ok >= config.max_attempts:
            break
    return plans


def format_plans(objects: Sequence[ObjectResult], plans: Sequence[Sequence[PickPlan]],
                 config: CellConfig) -> str:
    """Human-readable dry-run text: every pose (base frame) and IO change."""
    lines = [
        f"TCP offset (flange frame): {np.round(config.tcp_offset, 4).tolist()}",
        (f"workspace box: {config.workspace_min_m.tolist()} .. {config.workspace_max_m.tolist()} "
         f"m, max approach tilt {math.degrees(config.max_approach_tilt_rad):.1f} deg"),
    ]
    for obj, obj_plans in zip(objects, plans):
        head = f"object {obj.index}" + (f" ({obj.label})" if obj.label else "")
        if not obj_plans:
            lines.append(f"{head}: skipped: {obj.reason or 'no grasp'}")
            continue
        lines.append(f"{head}:")
        for plan in obj_plans:
            tag = f"  candidate {plan.candidate} (score {plan.score:.3f})"
            if not plan.ok:
                lines.append(f"{tag}: refused: {plan.reason}")
                continue
            extra = ""
            if plan.contact_time_s is not None:
                extra = (f", belt shift {np.round(plan.shift_m, 4).tolist()} m "
                         f"to contact at t={plan.contact_time_s:.3f} s")
            lines.append(f"{tag}{extra}:")
            lines.extend(f"    {s.describe(config)}" for s in plan.steps)
    return "\n".join(lines)


# ----------------------------------------------------------------------------- execution


@dataclass(frozen=True)
class Attempt:
    """What one candidate's execution gave: ``picked``, ``no_seal``, ``lost`` or ``refused``."""

    candidate: int
    status: str
    reason: str | None = None


@dataclass(frozen=True)
class PickOutcome:
    """The result of picking one object: ``picked`` or ``failed`` with the attempts made."""

    object_index: int
    status: str
    attempts: tuple[Attempt, ...]
    reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"object_index": self.object_index, "status": self.status, "reason": self.reason,
                "attempts": [a.__dict__ for a in self.attempts]}


def robot_state_problem(control: Any, receive: Any, io: Any) -> str | None:
    """Why the robot may not move now (disconnected, stopped), or None."""
    for name, iface in (("rtde_control", control), ("rtde_receive", receive), ("rtde_io", io)):
        if not iface.isConnected():
            return f"lost connection to the robot ({name} disconnected)"
    if receive.isEmergencyStopped():
        return "emergency stop is active"
    if receive.isProtectiveStopped():
        return "protective stop"
    mode = int(receive.getSafetyMode())
    if mode not in _MOTION_OK:
        return f"robot safety mode is {SAFETY_MODES.get(mode, mode)}"
    return None


def _set_vacuum(io: Any, config: CellConfig, on: bool) -> bool:
    setter = io.setToolDigitalOut if config.vacuum_output_kind == "tool" else io.setStandardDigitalOut
    return bool(setter(config.vacuum_output, bool(on)))


def _sealed(receive: Any, config: CellConfig) -> bool | None:
    if config.seal_input_kind == "none":
        return None
    if config.seal_input_kind == "digital":
        return bool(receive.getDigitalInState(config.seal_input)) == config.seal_sealed_when
    read = receive.getStandardAnalogInput0 if config.seal_input == 0 else receive.getStandardAnalogInput1
    return float(read()) >= config.seal_threshold_v


def _abort(control: Any, io: Any, config: CellConfig, what: str) -> RobotError:
    """Stop motion and switch the vacuum off, each tried on its own; describe it all."""
    done = []
    try:
        control.stopL(config.stop_decel_mps2)
        done.append("motion stopped")
    except Exception as exc:  # noqa: BLE001 - report, never mask the original problem
        done.append(f"stopL failed ({exc})")
    try:
        ok = _set_vacuum(io, config, False)
        done.append("vacuum off" if ok else "vacuum off refused by the controller")
    except Exception as exc:  # noqa: BLE001
        done.append(f"vacuum off FAILED ({exc}): switch it off by hand")
    return RobotError(f"{what}; {', '.join(done)}")


def _move(control: Any, receive: Any, io: Any, config: CellConfig, step: Step, where: str) -> None:
    problem = _safe_problem(control, receive, io)
    if problem is not None:
        raise _abort(control, io, config, f"{problem} before {step.name} ({where})")
    try:
        pose = list(step.pose)
        if step.action == "moveL":
            ok = control.moveL(pose, step.speed, step.accel)
        elif step.action == "moveJ_IK":
            ok = control.moveJ_IK(pose, step.speed, step.accel)
        elif step.action == "moveUntilContact":
            d = np.asarray(step.direction[:3])
            xd = [*(d * step.speed).tolist(), 0.0, 0.0, 0.0]
            ok = control.moveUntilContact(xd, list(step.direction), step.accel)
        else:  # pragma: no cover - plans only hold the actions above
            raise ValueError(f"not a motion step: {step.action}")
    except RuntimeError as exc:
        problem = _safe_problem(control, receive, io) or f"ur_rtde error ({exc})"
        raise _abort(control, io, config, f"{problem} during {step.name} ({where})") from None
    if not ok:
        problem = _safe_problem(control, receive, io) or f"{step.action} returned False"
        raise _abort(control, io, config, f"{problem} during {step.name} ({where})")


def move_to(control: Any, receive: Any, io: Any, config: CellConfig, pose: Any,
            name: str = "move") -> None:
    """Move the TCP to a UR pose, with the workspace and robot-state checks of a plan.

    Raises ``ValueError`` for a pose outside the workspace (nothing sent) and
    :class:`RobotError` as :func:`execute_plan` does.
    """
    p = check_pose(pose, name)
    why = check_motion_poses({name: p}, config)
    if why is not None:
        raise ValueError(f"refusing to move: {why}")
    if config.transfer == "moveJ_IK":
        step = Step("moveJ_IK", name, _tuple(p), config.joint_speed_rad_s, config.joint_accel_rad_s2)
    else:
        step = Step("moveL", name, _tuple(p), config.speed_mps, config.accel_mps2)
    _move(control, receive, io, config, step, name)


__all__.append("move_to")


def _safe_problem(control: Any, receive: Any, io: Any) -> str | None:
    try:
        return robot_state_problem(control, receive, io)
    except RuntimeError as exc:
        return f"lost connection to the robot ({exc})"


def execute_plan(
    plan: PickPlan,
    control: Any,
    receive: Any,
    io: Any,
    config: CellConfig,
    *,
    sleep: Callable[[float], None] = time.sleep,
) -> Attempt:
    """Run one plan; returns ``picked``, ``no_seal`` (after retreating) or ``lost``.

    ``no_seal``: the seal check failed after the dwell; the vacuum is switched
    off and the TCP retreats to the pre-grasp pose. ``lost``: the seal broke
    during the lift (the object fell); vacuum off, return to the capture pose.

    Raises
    ------
    ValueError
        The plan was refused (its ``reason``); nothing is sent to the robot.
    RobotError
        Lost connection, protective or emergency stop, or a refused command;
        motion is stopped and the vacuum switched off first.
    """
    if not plan.ok:
        raise ValueError(f"refusing to execute: {plan.reason}")
    where = f"object {plan.object_index}, candidate {plan.candidate}"
    for step in plan.steps:
        if (step.pose is not None and hasattr(control, "isPoseWithinSafetyLimits")
                and not control.isPoseWithinSafetyLimits(list(step.pose))):
            raise ValueError(
                f"refusing to execute: the controller reports the {step.name} pose outside "
                f"its safety limits ({where})"
            )
    held = False
    for step in plan.steps:
        if step.action in ("moveL", "moveJ_IK", "moveUntilContact"):
            _move(control, receive, io, config, step, where)
            if held and step.name == "lift" and _sealed(receive, config) is False:
                _move_home_after_loss(control, receive, io, config, plan, where)
                return Attempt(plan.candidate, "lost", "seal broke during the lift")
        elif step.action == "vacuum":
            try:
                ok = _set_vacuum(io, config, bool(step.value))
            except RuntimeError as exc:
                raise _abort(control, io, config, f"lost connection setting the vacuum ({exc}), "
                             f"{where}") from None
            if not ok:
                raise _abort(control, io, config, f"controller refused vacuum "
                             f"{'on' if step.value else 'off'} ({where})")
            held = bool(step.value)
        elif step.action == "wait":
            sleep(float(step.value))
        elif step.action == "check_seal":
            try:
                sealed = _sealed(receive, config)
            except RuntimeError as exc:
                raise _abort(control, io, config, f"lost connection reading the vacuum sensor "
                             f"({exc}), {where}") from None
            if sealed is False:
                _vacuum_off_or_abort(control, io, config, where)
                _move(control, receive, io, config, plan.step("pregrasp"), where)
                return Attempt(plan.candidate, "no_seal", "no vacuum seal after the dwell")
    return Attempt(plan.candidate, "picked")


def _vacuum_off_or_abort(control: Any, io: Any, config: CellConfig, where: str) -> None:
    try:
        ok = _set_vacuum(io, config, False)
    except RuntimeError as exc:
        raise _abort(control, io, config, f"lost connection switching the vacuum off ({exc}), "
                     f"{where}") from None
    if not ok:
        raise _abort(control, io, config, f"controller refused vacuum off ({where})")


def _move_home_after_loss(control: Any, receive: Any, io: Any, config: CellConfig, plan: PickPlan,
                          where: str) -> None:
    _vacuum_off_or_abort(control, io, config, where)
    for step in plan.steps:
        if step.name == "capture":
            _move(control, receive, io, config, step, where)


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
    per pick when given). Refused candidates are skipped with their reason;
    at most ``config.max_attempts`` are executed. A :class:`RobotError`
    (connection lost, protective stop) propagates: the cell must be looked at.
    """
    attempts: list[Attempt] = []
    executed = 0
    for rank, grasp in enumerate(_candidates(obj)):
        if executed >= config.max_attempts:
            break
        plan = plan_pick(
            grasp, config, cam2base=cam2base, object_index=obj.index, candidate=rank,
            label=obj.label, timestamp_s=timestamp_s,
            now_s=None if clock is None else clock(),
            belt_speed_mps=None if belt_speed is None else belt_speed(),
            x_reference=x_reference,
        )
        if not plan.ok:
            attempts.append(Attempt(rank, "refused", plan.reason))
            continue
        executed += 1
        attempt = execute_plan(plan, control, receive, io, config, sleep=sleep)
        attempts.append(attempt)
        if attempt.status == "picked":
            return PickOutcome(obj.index, "picked", tuple(attempts))
        if attempt.status == "lost":
            break  # the object fell and moved: re-capture before trying again
    if not attempts:
        reason = obj.reason or "no grasp candidates"
    else:
        reason = "; ".join(f"candidate {a.candidate}: {a.status}"
                           + (f" ({a.reason})" if a.reason else "") for a in attempts)
    return PickOutcome(obj.index, "failed", tuple(attempts), reason)


def scene_changed(
    depth_before_m: np.ndarray,
    depth_after_m: np.ndarray,
    ignore: np.ndarray | None = None,
    *,
    tol_m: float = 0.01,
    min_fraction: float = 0.005,
) -> bool:
    """Whether the depth moved by more than ``tol_m`` on more than ``min_fraction`` of pixels.

    ``ignore`` (H, W) bool excludes pixels (the picked object's mask). Pixels
    without depth in either image are not compared.
    """
    a = np.asarray(depth_before_m, dtype=np.float32)
    b = np.asarray(depth_after_m, dtype=np.float32)
    if a.shape != b.shape:
        return True
    both = np.isfinite(a) & np.isfinite(b) & (a > 0) & (b > 0)
    if ignore is not None:
        both &= ~np.asarray(ignore, dtype=bool)
    n = int(both.sum())
    if n == 0:
        return True
    moved = int((np.abs(a - b)[both] > tol_m).sum())
    return moved > min_fraction * n


__all__.append("scene_changed")


def run_cell(
    capture: Callable[[], Any],
    detect: Callable[[Any], Any],
    score: Callable[[Any], Any],
    control: Any,
    receive: Any,
    io: Any,
    config: CellConfig,
    *,
    max_cycles: int = 10,
    clock: Callable[[], float] | None = None,
    sleep: Callable[[float], None] = time.sleep,
    log: Callable[[str], None] = logger.info,
) -> list[PickOutcome]:
    """Closed loop: capture, detect, score, pick each object, re-capture when the scene changed.

    ``capture() -> Frame`` (with ``cam2base``), ``detect(frame) -> Frame`` with
    masks, ``score(frame) -> FrameResult``. After each pick a new frame is
    captured; when the depth outside the picked object changed
    (:func:`scene_changed`) the remaining objects are detected and scored
    again from it. Stops when a fresh capture finds nothing to pick or after
    ``max_cycles`` detection cycles.
    """
    outcomes: list[PickOutcome] = []
    frame = capture()
    for cycle in range(max_cycles):
        frame = detect(frame)
        result = score(frame)
        todo = [o for o in result.objects if o.grasp is not None]
        for o in result.objects:
            if o.grasp is None:
                log(f"cycle {cycle}: object {o.index} skipped: {o.reason}")
        if not todo:
            log(f"cycle {cycle}: nothing to pick")
            break
        rescan = False
        after = frame
        for obj in todo:
            outcome = pick_object(obj, control, receive, io, config, cam2base=frame.cam2base,
                                  timestamp_s=frame.timestamp_s, clock=clock, sleep=sleep)
            outcomes.append(outcome)
            log(f"cycle {cycle}: object {obj.index}: {outcome.status}"
                + (f" ({outcome.reason})" if outcome.reason else ""))
            after = capture()
            mask = frame.masks[obj.index] if frame.masks is not None else None
            if scene_changed(frame.depth_m, after.depth_m, mask):
                frame = after
                rescan = True
                break
        if not rescan:
            frame = after if after is not frame else capture()
    return outcomes


__all__.append("run_cell")
