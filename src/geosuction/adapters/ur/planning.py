"""Plans: a scored grasp -> the UR commands of one pick, or the reason it is refused.

Pure; nothing here talks to a robot. A :class:`PickPlan` holds every pose in
the base frame and every IO change, so a dry run can print it and the
executor can run it. Every pose of a plan passes :mod:`.safety`'s checks or
the plan carries a ``reason`` and no steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...cell import CellConfig, matrix_to_pose, pose_to_matrix
from ...frame import check_transform
from ...result import Grasp, ObjectResult
from .kinematics import approach_tilt_rad, conveyor_shift, grasp_to_tcp
from .safety import check_motion_poses

__all__ = ["PickPlan", "Step", "candidates", "format_plans", "plan_object", "plan_pick"]


@dataclass(frozen=True)
class Step:
    """One robot command of a plan.

    ``action`` is one of ``moveL``, ``moveJ_IK``, ``moveL_until_contact``
    (an asynchronous ``moveL`` towards ``pose``, the travel limit, stopped at
    the first contact along ``direction``), ``vacuum``, ``wait``,
    ``check_seal``; ``pose`` a UR pose (metres, radians) for moves,
    ``speed``/``accel`` in m/s, m/s^2 (rad/s, rad/s^2 for ``moveJ_IK``),
    ``value`` the vacuum state or the wait in seconds.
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
        """One line of dry-run text (SI units, base frame)."""
        p = self.pose
        if self.action == "moveL_until_contact":
            return (f"moveL    {self.name:<10} until contact along "
                    f"{np.round(self.direction[:3], 4).tolist()} at {self.speed:g} m/s, at most to "
                    f"xyz=({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) m "
                    f"({config.overtravel_m * 1000:g} mm past the scored contact)")
        if p is not None:
            unit = "rad/s" if self.action == "moveJ_IK" else "m/s"
            return (f"{self.action:<8} {self.name:<10} xyz=({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) m"
                    f"  rxyz=({p[3]:+.4f}, {p[4]:+.4f}, {p[5]:+.4f}) rad  v={self.speed:g} {unit}")
        if self.action == "vacuum":
            where = "tool" if config.vacuum_output_kind == "tool" else "standard"
            return f"vacuum   {'ON ' if self.value else 'OFF'}       {where} digital out " \
                   f"{config.vacuum_output} := {bool(self.value)}"
        if self.action == "wait":
            return f"wait     {self.name:<10} {self.value:g} s"
        if self.action == "check_seal":
            return _describe_seal(config)
        return f"{self.action} {self.name}"


def _describe_seal(config: CellConfig) -> str:
    if not config.seal_verified:
        return "check    seal       (seal_check = 'none': not checked; the pick ends 'unverified')"
    if config.seal_input_kind == "digital":
        return (f"check    seal       digital in {config.seal_input} == "
                f"{config.seal_sealed_when} else: vacuum off, retreat, next candidate")
    return (f"check    seal       analog in {config.seal_input} >= "
            f"{config.seal_threshold_v:g} V else: vacuum off, retreat, next candidate")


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
    score : float or None
        The grasp's score.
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


def _tuple(pose: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in pose)


# ----------------------------------------------------------------------------- plan_pick


def _fallback_problem(grasp: Grasp, config: CellConfig) -> str | None:
    if not grasp.fallback:
        return None
    if config.fallback_min_score is None:
        return (f"fallback grasp (score {float(grasp.score):.3f}: no point cleared s_min) is not "
                "executed; set [motion] fallback_min_score to allow fallbacks")
    if float(grasp.score) < config.fallback_min_score:
        return (f"fallback grasp score {float(grasp.score):.3f} is below the cell's "
                f"fallback_min_score {config.fallback_min_score:g}")
    return None


def _grasp_in_base(grasp: Grasp, config: CellConfig,
                   cam2base: Any) -> tuple[np.ndarray | None, str | None]:
    """The grasp pose in the base frame, or why there is none.

    Source, in order: an explicit ``cam2base``; the grasp's own ``grasp2base``
    (made from the frame's cam2base) only when the cell trusts frames; the
    cell's calibration.
    """
    grasp2cam = np.asarray(grasp.grasp2cam, dtype=np.float64)
    if cam2base is not None:
        G = check_transform(cam2base, "cam2base") @ grasp2cam
    elif grasp.grasp2base is not None and config.trust_frame_cam2base:
        G = np.asarray(grasp.grasp2base, dtype=np.float64)
    elif config.has_calibration:
        G = config.camera_to_base() @ grasp2cam
    elif grasp.grasp2base is not None:
        return None, ("the grasp's base pose comes from the frame's cam2base, which the cell "
                      "does not trust (trust_frame_cam2base) and it has no calibration of its own")
    else:
        return None, "no camera pose: the frame has no cam2base and none was given"
    if G.shape != (4, 4) or not np.all(np.isfinite(G)):
        return None, "grasp pose is not finite (NaN in the grasp)"
    if np.linalg.norm(G[:3, 2]) < 1e-9:
        return None, "the grasp's approach (its z-axis) is zero"
    try:
        return check_transform(G, "grasp pose"), None
    except ValueError as exc:
        return None, str(exc)


def _belt_shifts(config: CellConfig, timestamp_s: float | None, now_s: float | None,
                 belt_speed_mps: float | None) -> tuple[np.ndarray, np.ndarray, float] | str:
    """(contact shift, pre-grasp shift, contact time) along the belt, or why not."""
    if timestamp_s is None:
        return "conveyor mode needs the frame's capture timestamp"
    now = float(timestamp_s if now_s is None else now_s)
    if not (math.isfinite(now) and now >= timestamp_s - 1e-6):
        return (f"planning time {now:.3f} s precedes the frame timestamp {timestamp_s:.3f} s: "
                "the clocks differ")
    speed = config.conveyor.speed_mps if belt_speed_mps is None else float(belt_speed_mps)
    if not (math.isfinite(speed) and speed >= 0):
        return f"belt speed reading {speed} is not a valid speed"
    contact_time = now + config.conveyor.lead_time_s
    descent_s = (config.standoff_m + config.press_m) / config.approach_speed_mps
    direction = config.conveyor.direction_base
    shift = conveyor_shift(direction, speed, contact_time - timestamp_s)
    pre_shift = conveyor_shift(direction, speed, max(contact_time - descent_s, now) - timestamp_s)
    return shift, pre_shift, contact_time


def _tcp_targets(G: np.ndarray, config: CellConfig, x_reference: Any, timestamp_s: float | None,
                 now_s: float | None, belt_speed_mps: float | None) -> tuple | str:
    """The TCP poses of a pick, ``(poses, contact (4, 4), belt shift, contact time)``, or why not.

    ``poses`` maps step names to UR poses: ``pregrasp``, ``contact``, ``lift``,
    ``travel_limit`` (until-contact descent only), ``dropoff`` and ``capture``
    (when configured). In conveyor mode the contact and travel limit move
    with the belt to the contact time, the pre-grasp to the descent's start.
    """
    if x_reference is None:
        x_reference = (pose_to_matrix(config.capture_pose)[:3, 0] if config.capture_pose is not None
                       else (1.0, 0.0, 0.0))

    def tcp(offset_m: float) -> np.ndarray:
        return grasp_to_tcp(G, approach_base=config.approach_base, x_reference=x_reference,
                            offset_m=offset_m)

    contact, pre, limit = tcp(config.press_m), tcp(-config.standoff_m), tcp(config.overtravel_m)
    shift, contact_time = np.zeros(3), None
    if config.conveyor is not None:
        belt = _belt_shifts(config, timestamp_s, now_s, belt_speed_mps)
        if isinstance(belt, str):
            return belt
        shift, pre_shift, contact_time = belt
        contact[:3, 3] += shift
        limit[:3, 3] += shift
        pre[:3, 3] += pre_shift
    lift = contact.copy()
    lift[:3, 3] += np.array([0.0, 0.0, config.lift_m])
    poses = {"pregrasp": matrix_to_pose(pre), "contact": matrix_to_pose(contact),
             "lift": matrix_to_pose(lift)}
    if config.descent == "until_contact":
        poses["travel_limit"] = matrix_to_pose(limit)
    for name, pose in (("dropoff", config.dropoff_pose), ("capture", config.capture_pose)):
        if pose is not None:
            poses[name] = pose
    return poses, contact, shift, contact_time


def _steps(config: CellConfig, poses: dict[str, np.ndarray], approach: np.ndarray) -> list[Step]:
    v, a = config.speed_mps, config.accel_mps2
    va, aa = config.approach_speed_mps, config.approach_accel_mps2

    def transfer(name: str) -> Step:
        if config.transfer == "moveJ_IK":
            return Step("moveJ_IK", name, _tuple(poses[name]), config.joint_speed_rad_s,
                        config.joint_accel_rad_s2)
        return Step("moveL", name, _tuple(poses[name]), v, a)

    steps = [transfer("pregrasp")]
    if config.descent == "linear":
        steps.append(Step("moveL", "contact", _tuple(poses["contact"]), va, aa))
    else:
        steps.append(Step("moveL_until_contact", "contact", _tuple(poses["travel_limit"]), va, aa,
                          direction=(*(float(x) for x in approach), 0.0, 0.0, 0.0)))
    steps += [
        Step("vacuum", "vacuum_on", value=True),
        Step("wait", "dwell", value=float(config.dwell_s)),
        Step("check_seal", "seal"),
        Step("moveL", "lift", _tuple(poses["lift"]), va, aa),
    ]
    if "dropoff" in poses:
        steps.append(transfer("dropoff"))
    steps += [Step("vacuum", "vacuum_off", value=False),
              Step("wait", "release", value=float(config.release_s))]
    if "capture" in poses:
        steps.append(transfer("capture"))
    return steps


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
    """Plan the pick of one grasp candidate; a refused plan has a ``reason`` and no steps.

    Parameters
    ----------
    grasp : Grasp
    config : CellConfig
    cam2base : (4, 4) float64, optional
        Camera pose in the base frame chosen by the caller (e.g. with
        :meth:`CellConfig.choose_cam2base`). Without it the cell's calibration
        is used, or the grasp's ``grasp2base`` when the cell trusts frames.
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
        (linear descent to ``press_m`` past the contact point, or an
        until-contact descent bounded at ``overtravel_m`` past it), ``vacuum``
        on, ``dwell``, ``seal`` check, ``lift`` (``lift_m`` straight up),
        ``dropoff``, vacuum off, ``release`` wait, ``capture`` (return). Poses
        absent from the config (drop-off, capture) are left out.
        Refused: a fallback grasp the cell does not allow, no camera pose, a
        non-finite or degenerate grasp (zero approach), a tilt beyond the
        limit, a pose outside the workspace, an object leaving the belt window.
    """
    score = float(grasp.score)

    def refuse(reason: str, G: np.ndarray | None = None) -> PickPlan:
        return PickPlan(object_index, candidate, label, G, None, (), reason=reason, score=score)

    why = _fallback_problem(grasp, config)
    G, why = (None, why) if why else _grasp_in_base(grasp, config, cam2base)
    if why is not None:
        return refuse(why, G)
    approach = G[:3, 2] if config.approach_base is None else config.approach_base
    tilt = approach_tilt_rad(approach)
    if tilt > config.max_approach_tilt_rad + 1e-9:
        return refuse(f"approach tilts {math.degrees(tilt):.1f} deg from vertical, more than the "
                      f"{math.degrees(config.max_approach_tilt_rad):.1f} deg allowed", G)
    targets = _tcp_targets(G, config, x_reference, timestamp_s, now_s, belt_speed_mps)
    if isinstance(targets, str):
        return refuse(targets, G)
    poses, contact, shift, contact_time = targets
    why = check_motion_poses(poses, config)
    if why is not None:
        if config.conveyor is not None and not why.startswith(("dropoff", "capture")):
            why = (f"object leaves the reachable window before contact (belt moves it "
                   f"{np.linalg.norm(shift):.3f} m by t={contact_time:.3f} s): {why}")
        return refuse(why, G)
    steps = _steps(config, poses, contact[:3, 2])
    return PickPlan(object_index, candidate, label, G, contact, tuple(steps), None, shift,
                    contact_time, score)


# ----------------------------------------------------------------------------- objects


def candidates(obj: ObjectResult) -> tuple[Grasp, ...]:
    """An object's ranked grasp candidates, best first (the selected grasp alone if none)."""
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
    for rank, grasp in enumerate(candidates(obj)):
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
        (f"limits: tool {config.max_speed_mps:g} m/s, {config.max_accel_mps2:g} m/s^2; joints "
         f"{config.max_joint_speed_rad_s:g} rad/s, {config.max_joint_accel_rad_s2:g} rad/s^2 "
         f"({config.arm.name})"),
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
