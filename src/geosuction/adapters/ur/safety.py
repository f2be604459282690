"""The checks every motion command passes, at planning time and again right before it is sent.

One rule set, used twice: :func:`plan_pick` refuses a candidate whose poses
fail it, and the executor re-validates each command immediately before
sending it (a hand-built or edited :class:`PickPlan` gets no free pass).

A motion command may be sent only when

- its action is one of :data:`MOTIONS`;
- its pose is six finite numbers, the position lies inside the cell's
  workspace box and the tool z-axis tilts at most ``max_approach_tilt_rad``
  from straight down;
- its speed and acceleration are positive, finite and within the cell's
  ``[limits]`` (tool limits for linear moves, joint limits for ``moveJ_IK``),
  which the cell config already holds within the arm's published limits;
- the controller says the pose is within its safety limits
  (``isPoseWithinSafetyLimits``) and has an inverse-kinematics solution
  within the joint limits (``getInverseKinematicsHasSolution``);
- the robot is connected, not stopped, and in safety mode NORMAL or REDUCED.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ...cell import CellConfig, rotvec_to_matrix
from .kinematics import DOWN

__all__ = [
    "MOTIONS",
    "SAFETY_MODES",
    "check_motion_poses",
    "controller_problem",
    "motion_problem",
    "pose_problem",
    "robot_state_problem",
]

#: The only motion commands geosuction sends (``moveL_until_contact`` is an
#: asynchronous ``moveL`` to the travel limit, stopped at contact).
MOTIONS = ("moveL", "moveJ_IK", "moveL_until_contact")

#: UR safety modes (``getSafetyMode``); motion is allowed in NORMAL and REDUCED.
SAFETY_MODES = {
    1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
    10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
_MOTION_OK = (1, 2)
_TOL = 1e-9


def pose_problem(name: str, pose: Any, config: CellConfig) -> str | None:
    """Why the TCP may not go to ``pose`` (finite, workspace box, tilt), or None."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        return f"{name} pose is not six finite numbers: {np.round(p, 4).tolist()}"
    lo, hi = config.workspace_min_m, config.workspace_max_m
    if np.any(p[:3] < lo - _TOL) or np.any(p[:3] > hi + _TOL):
        return (
            f"{name} position {np.round(p[:3], 4).tolist()} m lies outside the workspace box "
            f"{lo.tolist()}..{hi.tolist()}"
        )
    tool_z = rotvec_to_matrix(p[3:])[:, 2]
    tilt = math.acos(float(np.clip(tool_z @ DOWN, -1.0, 1.0)))
    if tilt > config.max_approach_tilt_rad + _TOL:
        return (f"{name} tool axis tilts {math.degrees(tilt):.1f} deg from straight down, more "
                f"than the {math.degrees(config.max_approach_tilt_rad):.1f} deg allowed")
    return None


def check_motion_poses(poses: Mapping[str, Any], config: CellConfig) -> str | None:
    """Why the named TCP poses may not all be visited, or None (see :func:`pose_problem`)."""
    for name, pose in poses.items():
        why = pose_problem(name, pose, config)
        if why is not None:
            return why
    return None


def _number(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def motion_problem(action: str, name: str, pose: Any, speed: Any, accel: Any,
                   config: CellConfig) -> str | None:
    """Why a motion command may not be sent, from the command alone (no robot), or None."""
    if action not in MOTIONS:
        return f"{name}: {action!r} is not a motion command geosuction sends ({', '.join(MOTIONS)})"
    why = pose_problem(name, pose, config)
    if why is not None:
        return why
    if action == "moveJ_IK":
        limits = (("joint speed", speed, config.max_joint_speed_rad_s, "rad/s"),
                  ("joint acceleration", accel, config.max_joint_accel_rad_s2, "rad/s^2"))
    else:
        limits = (("tool speed", speed, config.max_speed_mps, "m/s"),
                  ("tool acceleration", accel, config.max_accel_mps2, "m/s^2"))
    for what, value, limit, unit in limits:
        v = _number(value)
        if v is None or v <= 0:
            return f"{name}: {what} {value!r} is not a positive finite number"
        if v > limit + _TOL:
            return f"{name}: {what} {v:g} {unit} exceeds the cell's limit {limit:g} {unit}"
    return None


def controller_problem(control: Any, name: str, pose: Any) -> str | None:
    """Ask the controller about ``pose``: safety limits and reachability; None when both pass.

    ``isPoseWithinSafetyLimits`` checks the controller's safety planes, TCP
    orientation limits and range; ``getInverseKinematicsHasSolution`` checks
    that an IK solution within the joint limits exists (it needs URScript's
    ``get_inverse_kin_has_solution``, new in the 5.9 software series per
    ur_rtde issue #65). ur_rtde errors propagate (the caller stops the robot).
    """
    p = [float(v) for v in pose]
    if not hasattr(control, "getInverseKinematicsHasSolution"):
        return ("this ur_rtde has no getInverseKinematicsHasSolution, so reachability cannot be "
                "checked: upgrade ur-rtde (1.6 has it)")
    if not control.isPoseWithinSafetyLimits(p):
        return f"the controller reports the {name} pose outside its safety limits"
    if not control.getInverseKinematicsHasSolution(p):
        return (f"the controller finds no inverse-kinematics solution within the joint limits "
                f"for the {name} pose")
    return None


def robot_state_problem(control: Any, receive: Any, io: Any) -> str | None:
    """Why the robot may not move now (disconnected, stopped, safety mode), or None."""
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
