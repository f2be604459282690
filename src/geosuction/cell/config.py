"""The robot cell: camera mounting, suction tool, IO, workspace, speeds, poses.

A cell is written in TOML (``examples/cell.toml`` is a commented example,
``docs/hardware.md`` explains every key) and read with
:func:`load_cell_config`; SI units inside, degrees only in the file's
``*_deg`` keys. Unknown tables and keys are errors, and so is a value of the
wrong type (``true`` where a number belongs), so a typo never falls back to
a default.

Fail-safe defaults: a cell needs a seal sensor unless it says
``seal_check = "none"`` *and* ``acknowledge_unverified_picks = true``; the
cell's own calibration wins over a frame's ``cam2base`` unless it says
``trust_frame_cam2base = true``; fallback grasps (no point cleared ``s_min``)
are executed only when ``fallback_min_score`` is set; every speed and
acceleration lies within the cell's ``[limits]`` and the arm's published
limits (:mod:`geosuction.cell.limits`).
"""

from __future__ import annotations

import math
import os
import stat
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..frame import check_transform
from ..workspace import Workspace
from .limits import MAX_WAIT_S, UR10E, UR_IO, ArmLimits
from .poses import check_pose, pose_to_matrix

__all__ = [
    "CELL_TABLES",
    "MAX_CONFIG_BYTES",
    "CellConfig",
    "Conveyor",
    "cell_config_from_mapping",
    "load_cell_config",
    "read_toml",
]

#: The largest config file read (a cell file is a few kB; anything bigger is not one).
MAX_CONFIG_BYTES = 1 << 20
#: The most candidates a pick tries per object.
MAX_ATTEMPTS = 100


def _vec3(value: Any, name: str, *, unit: bool = False) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    if unit:
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            raise ValueError(f"{name} must be a non-zero direction, got {value!r}")
        v = v / n
    return v


@dataclass(frozen=True, eq=False)
class Conveyor:
    """A belt moving objects at constant speed along ``direction_base``.

    Parameters
    ----------
    direction_base : (3,) float64
        Unit direction of belt travel in the robot base frame.
    speed_mps : float
        Belt speed, m/s (>= 0); a value read per pick overrides it.
    lead_time_s : float
        Planned time from planning a pick to the cup touching the object.
    """

    direction_base: np.ndarray
    speed_mps: float
    lead_time_s: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "direction_base",
                           _vec3(self.direction_base, "conveyor.direction", unit=True))
        if not (math.isfinite(self.speed_mps) and self.speed_mps >= 0):
            raise ValueError(f"conveyor.speed_mps must be >= 0, got {self.speed_mps}")
        if not (math.isfinite(self.lead_time_s) and self.lead_time_s >= 0):
            raise ValueError(f"conveyor.lead_time_s must be >= 0, got {self.lead_time_s}")


_CHOICES = {
    "mount": ("eye_in_hand", "fixed"),
    "descent": ("linear", "until_contact"),
    "transfer": ("moveL", "moveJ_IK"),
    "vacuum_output_kind": ("standard", "tool"),
    "seal_input_kind": ("none", "digital", "analog"),
    "seal_check": ("sensor", "none"),
}
#: field -> the [limits] field it may not exceed
_BOUNDED_BY = {
    "speed_mps": "max_speed_mps", "approach_speed_mps": "max_speed_mps",
    "accel_mps2": "max_accel_mps2", "approach_accel_mps2": "max_accel_mps2",
    "joint_speed_rad_s": "max_joint_speed_rad_s", "joint_accel_rad_s2": "max_joint_accel_rad_s2",
}
#: [limits] field or stop deceleration -> the ArmLimits field it may not exceed
_ARM_BOUND = {
    "max_speed_mps": "tcp_speed_mps", "max_accel_mps2": "tcp_accel_mps2",
    "max_joint_speed_rad_s": "joint_speed_rad_s", "max_joint_accel_rad_s2": "joint_accel_rad_s2",
    "stop_decel_mps2": "tcp_accel_mps2", "stop_joint_decel_rad_s2": "joint_accel_rad_s2",
}


@dataclass(frozen=True, eq=False)
class CellConfig:
    """Everything about one robot cell that a pick needs; SI units throughout.

    Camera
        ``mount`` is ``"eye_in_hand"`` (camera on the wrist, images taken at
        ``capture_pose``; ``cam2flange`` from a hand-eye calibration) or
        ``"fixed"`` (``cam2base`` measured once). ``trust_frame_cam2base``:
        plan with a frame's own ``cam2base`` instead of the calibration.
    Tool
        ``tcp_offset``: UR pose of the suction-cup tip in the flange frame,
        its z-axis pointing out of the cup; sent with ``setTcp``.
    IO
        Vacuum on/off through digital output ``vacuum_output`` on the
        controller (``"standard"``) or tool connector (``"tool"``). Seal
        sensing through ``seal_input`` (digital input that reads
        ``seal_sealed_when`` when sealed, or analog input 0/1 that reads at
        least ``seal_threshold_v`` volts when sealed). Without a sensor
        (``seal_input_kind = "none"``) the cell must say ``seal_check =
        "none"`` and ``acknowledge_unverified_picks = True``; picks then end
        ``unverified``, never ``picked``.
    Safety
        Every TCP pose of a plan lies in the base-frame box
        ``workspace_min_m``..``workspace_max_m`` with its tool z-axis at most
        ``max_approach_tilt_rad`` from straight down (base -z). Speeds and
        accelerations lie within ``max_*`` (the cell's limits), which lie
        within ``arm`` (the arm's published limits).
    Motion
        Tool speeds and accelerations for free moves and for the approach,
        the pre-grasp ``standoff_m`` along the approach, ``press_m`` past the
        contact point (linear descent), ``overtravel_m`` past it at most
        (``until_contact`` descent), ``lift_m`` straight up, the vacuum
        ``dwell_s`` and ``release_s``, ``max_attempts`` candidates per object,
        ``fallback_min_score`` (None: fallback grasps are never executed).
    ``approach_base``
        When set, a fixed approach direction (base frame), e.g. ``(0, 0, -1)``
        for a 3-DOF delta robot; scoring and the tool orientation then use it.
    """

    mount: str = "fixed"
    cam2flange: np.ndarray | None = None
    cam2base: np.ndarray | None = None
    trust_frame_cam2base: bool = False
    tcp_offset: np.ndarray = field(default_factory=lambda: np.array([0, 0, 0.2, 0, 0, 0.0]))
    vacuum_output: int = 0
    vacuum_output_kind: str = "standard"
    seal_check: str = "sensor"
    acknowledge_unverified_picks: bool = False
    seal_input_kind: str = "none"
    seal_input: int = 0
    seal_sealed_when: bool = True
    seal_threshold_v: float = 2.5
    workspace_min_m: np.ndarray = field(default_factory=lambda: np.array([-1.3, -1.3, 0.0]))
    workspace_max_m: np.ndarray = field(default_factory=lambda: np.array([1.3, 1.3, 1.3]))
    max_approach_tilt_rad: float = math.radians(45.0)
    max_speed_mps: float = 0.5
    max_accel_mps2: float = 1.2
    max_joint_speed_rad_s: float = 1.05
    max_joint_accel_rad_s2: float = 1.4
    speed_mps: float = 0.25
    accel_mps2: float = 0.5
    approach_speed_mps: float = 0.05
    approach_accel_mps2: float = 0.3
    joint_speed_rad_s: float = 1.0
    joint_accel_rad_s2: float = 1.0
    stop_decel_mps2: float = 2.0
    stop_joint_decel_rad_s2: float = 2.0
    standoff_m: float = 0.08
    press_m: float = 0.005
    overtravel_m: float = 0.02
    lift_m: float = 0.12
    dwell_s: float = 0.4
    release_s: float = 0.3
    descent: str = "linear"
    transfer: str = "moveL"
    max_attempts: int = 3
    fallback_min_score: float | None = None
    capture_pose: np.ndarray | None = None
    dropoff_pose: np.ndarray | None = None
    approach_base: np.ndarray | None = None
    look_roi_px: np.ndarray | None = None
    look_depth_range_m: np.ndarray | None = None
    look_min_m: np.ndarray | None = None
    look_max_m: np.ndarray | None = None
    conveyor: Conveyor | None = None
    arm: ArmLimits = UR10E

    def __post_init__(self) -> None:
        for name, options in _CHOICES.items():
            if getattr(self, name) not in options:
                raise ValueError(f"{name} must be one of {options}, got {getattr(self, name)!r}")
        self._check_camera()
        self._check_geometry()
        self._check_motion()
        self._check_io()

    # -- validation, one concern each ------------------------------------------------

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)

    def _check_camera(self) -> None:
        for name in ("cam2flange", "cam2base"):
            if getattr(self, name) is not None:
                self._set(name, check_transform(getattr(self, name), name))
        if self.mount == "eye_in_hand" and (self.cam2flange is None or self.capture_pose is None):
            raise ValueError("mount = 'eye_in_hand' needs cam2flange and capture_pose")
        if self.mount == "fixed" and self.cam2flange is not None:
            raise ValueError("cam2flange is for mount = 'eye_in_hand'; a fixed camera has cam2base")
        if not isinstance(self.trust_frame_cam2base, bool):
            raise TypeError(f"trust_frame_cam2base must be true or false, "
                            f"got {self.trust_frame_cam2base!r}")

    def _check_geometry(self) -> None:
        self._set("tcp_offset", check_pose(self.tcp_offset, "tcp_offset"))
        for name in ("capture_pose", "dropoff_pose"):
            if getattr(self, name) is not None:
                self._set(name, check_pose(getattr(self, name), name))
        lo = _vec3(self.workspace_min_m, "workspace_min_m")
        hi = _vec3(self.workspace_max_m, "workspace_max_m")
        if np.any(lo >= hi):
            raise ValueError(f"workspace_min_m {lo.tolist()} must be below workspace_max_m {hi.tolist()}")
        self._set("workspace_min_m", lo)
        self._set("workspace_max_m", hi)
        try:
            self.look_workspace()
        except ValueError as exc:
            raise ValueError(f"[workspace] {exc}") from None
        if self.approach_base is not None:
            self._set("approach_base", _vec3(self.approach_base, "approach_base", unit=True))
        if not (0 <= self.max_approach_tilt_rad <= math.pi / 2):
            raise ValueError(
                f"max_approach_tilt must lie in [0, 90] degrees, got "
                f"{math.degrees(self.max_approach_tilt_rad):.1f}"
            )

    def _check_motion(self) -> None:
        positive = ("max_speed_mps", "max_accel_mps2", "max_joint_speed_rad_s",
                    "max_joint_accel_rad_s2", "stop_decel_mps2", "stop_joint_decel_rad_s2",
                    "overtravel_m", *_BOUNDED_BY)
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        for name, arm_name in _ARM_BOUND.items():
            if getattr(self, name) > getattr(self.arm, arm_name) + 1e-12:
                raise ValueError(f"{name} = {getattr(self, name):g} exceeds the {self.arm.name}'s "
                                 f"published limit {getattr(self.arm, arm_name):g}")
        for name, limit in _BOUNDED_BY.items():
            if getattr(self, name) > getattr(self, limit) + 1e-12:
                raise ValueError(f"{name} = {getattr(self, name):g} exceeds the cell's "
                                 f"{limit} = {getattr(self, limit):g} ([limits])")
        for name in ("standoff_m", "press_m", "lift_m", "dwell_s", "release_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        for name in ("standoff_m", "press_m", "lift_m"):
            if getattr(self, name) > self.arm.reach_m:
                raise ValueError(f"{name} = {getattr(self, name):g} m exceeds the {self.arm.name}'s "
                                 f"reach ({self.arm.reach_m:g} m)")
        for name in ("dwell_s", "release_s"):
            if getattr(self, name) > MAX_WAIT_S:
                raise ValueError(f"{name} = {getattr(self, name):g} s exceeds the executor's "
                                 f"longest wait ({MAX_WAIT_S:g} s)")
        if self.conveyor is not None:
            if self.conveyor.speed_mps > self.arm.tcp_speed_mps:
                raise ValueError(f"conveyor speed_mps = {self.conveyor.speed_mps:g} exceeds the "
                                 f"{self.arm.name}'s TCP speed ({self.arm.tcp_speed_mps:g} m/s): "
                                 "the arm could not follow the belt")
            if self.conveyor.lead_time_s > MAX_WAIT_S:
                raise ValueError(f"conveyor lead_time_s = {self.conveyor.lead_time_s:g} s exceeds "
                                 f"{MAX_WAIT_S:g} s")
        if self.standoff_m <= self.press_m:
            raise ValueError(f"standoff_m ({self.standoff_m}) must exceed press_m ({self.press_m})")
        if self.overtravel_m > 0.1:
            raise ValueError(f"overtravel_m must be at most 0.1 m, got {self.overtravel_m}")
        if isinstance(self.max_attempts, bool) or not isinstance(self.max_attempts, int) \
                or not 1 <= self.max_attempts <= MAX_ATTEMPTS:
            raise ValueError(f"max_attempts must be an integer in [1, {MAX_ATTEMPTS}], "
                             f"got {self.max_attempts!r}")
        if self.fallback_min_score is not None and not (0.0 <= self.fallback_min_score <= 1.0):
            raise ValueError(f"fallback_min_score must lie in [0, 1], got {self.fallback_min_score}")

    def _check_io(self) -> None:
        for name in ("vacuum_output", "seal_input"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
        outputs = UR_IO.tool_outputs if self.vacuum_output_kind == "tool" else UR_IO.standard_outputs
        if self.vacuum_output not in outputs:
            raise ValueError(f"vacuum_output = {self.vacuum_output}: a UR {self.vacuum_output_kind} "
                             f"digital output is {outputs.start}-{outputs.stop - 1}")
        if self.seal_input_kind == "analog" and self.seal_input not in UR_IO.analog_inputs:
            raise ValueError(f"analog seal_input must be 0 or 1, got {self.seal_input}")
        if self.seal_input not in UR_IO.digital_inputs:
            raise ValueError(f"seal_input = {self.seal_input}: a UR digital input is "
                             f"0-{UR_IO.digital_inputs.stop - 1} (0-7 standard, 8-15 "
                             "configurable, 16-17 tool)")
        v = self.seal_threshold_v
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or not UR_IO.analog_min_v < v <= UR_IO.analog_max_v:
            raise ValueError(f"seal_threshold_v must be a voltage in ({UR_IO.analog_min_v:g}, "
                             f"{UR_IO.analog_max_v:g}] (the UR analog input's range; at or below "
                             f"{UR_IO.analog_min_v:g} V every reading would count as sealed), "
                             f"got {v!r}")
        if not isinstance(self.seal_sealed_when, bool):
            raise TypeError(f"seal_sealed_when must be true or false, got {self.seal_sealed_when!r}")
        if self.seal_check == "sensor" and self.seal_input_kind == "none":
            raise ValueError(
                "a seal sensor is required: set [io] seal_input_kind = 'digital' or 'analog' "
                "(and seal_input), or, with no sensor wired, seal_check = 'none' and "
                "acknowledge_unverified_picks = true (picks are then reported 'unverified')"
            )
        if self.seal_check == "none":
            if self.seal_input_kind != "none":
                raise ValueError(f"seal_check = 'none' contradicts seal_input_kind = "
                                 f"{self.seal_input_kind!r}: remove one of them")
            if self.acknowledge_unverified_picks is not True:
                raise ValueError(
                    "seal_check = 'none' needs acknowledge_unverified_picks = true in [io]: "
                    "without a seal sensor a failed grasp is seen only at the drop-off"
                )

    # -- use ----------------------------------------------------------------------

    @property
    def seal_verified(self) -> bool:
        """Whether picks are checked by a seal sensor (else they end ``unverified``)."""
        return self.seal_check == "sensor"

    @property
    def has_calibration(self) -> bool:
        """Whether the cell knows its camera pose (fixed ``cam2base`` or a hand-eye calibration)."""
        return self.cam2base is not None or self.cam2flange is not None

    def camera_to_base(self, tcp_pose: Any = None) -> np.ndarray:
        """(4, 4) float64 ``cam2base`` from the cell's calibration.

        Fixed camera: the configured ``cam2base``. Eye-in-hand:
        ``tcp2base @ inv(tcp2flange) @ cam2flange`` with the TCP at
        ``tcp_pose`` (the pose read from the robot when the image was taken)
        or, by default, at ``capture_pose``.
        """
        if self.mount == "fixed":
            if self.cam2base is None:
                raise ValueError("the cell config has no cam2base for its fixed camera")
            return self.cam2base.copy()
        pose = self.capture_pose if tcp_pose is None else check_pose(tcp_pose, "tcp_pose")
        flange2base = pose_to_matrix(pose) @ np.linalg.inv(pose_to_matrix(self.tcp_offset))
        return flange2base @ self.cam2flange

    def look_workspace(self) -> Workspace | None:
        """Where offline segmentation looks: the ``[workspace]`` table's ``roi_px``,
        ``depth_range_m`` and the base-frame box ``look_min_m``..``look_max_m``
        (with the cell's fixed ``cam2base`` when it has one). None when none is set.
        """
        if (self.look_roi_px is None and self.look_depth_range_m is None
                and self.look_min_m is None and self.look_max_m is None):
            return None
        box = self.look_min_m is not None or self.look_max_m is not None
        fixed = self.cam2base if self.mount == "fixed" else None
        return Workspace(
            roi_px=None if self.look_roi_px is None else tuple(self.look_roi_px.tolist()),
            depth_range_m=(None if self.look_depth_range_m is None
                           else tuple(self.look_depth_range_m.tolist())),
            box_min_m=None if self.look_min_m is None else tuple(self.look_min_m.tolist()),
            box_max_m=None if self.look_max_m is None else tuple(self.look_max_m.tolist()),
            box_frame="base" if box else "camera",
            cam2base=None if fixed is None or not box else tuple(map(tuple, fixed.tolist())),
        )

    def choose_cam2base(self, frame_cam2base: Any = None, tcp_pose: Any = None) -> np.ndarray:
        """(4, 4) float64 camera pose to plan with: the calibration unless frames are trusted.

        A frame's ``cam2base`` is untrusted input (anyone can write it into an
        ``.npz``); it is used only when the cell says ``trust_frame_cam2base``.
        ``ValueError`` says what is missing.
        """
        if self.trust_frame_cam2base and frame_cam2base is not None:
            return check_transform(frame_cam2base, "the frame's cam2base")
        if self.has_calibration:
            return self.camera_to_base(tcp_pose)
        if frame_cam2base is not None:
            raise ValueError(
                "the frame carries a cam2base, but the cell config has no calibration of its own "
                "and does not trust frames: set [camera] cam2base (or cam2flange), or "
                "trust_frame_cam2base = true"
            )
        raise ValueError("no camera pose: the frame has no cam2base and the cell config has none "
                         "(give --config with cam2base or a hand-eye calibration)")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (SI units, arrays as lists)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, Conveyor):
                value = {"direction_base": value.direction_base.tolist(),
                         "speed_mps": value.speed_mps, "lead_time_s": value.lead_time_s}
            elif isinstance(value, ArmLimits):
                value = value.__dict__.copy()
            out[f.name] = value
        return out


# ----------------------------------------------------------------------------- TOML


def _bool(value: Any) -> bool:
    if not isinstance(value, bool):
        raise TypeError(f"expected true or false, got {value!r}")
    return value


def _int(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"expected an integer, got {value!r}")
    return value


def _float(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"expected a number, got {value!r}")
    return float(value)


def _str(value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError(f"expected a string, got {value!r}")
    return value


def _array(value: Any) -> np.ndarray:
    if not isinstance(value, list):
        raise TypeError(f"expected an array, got {value!r}")
    return np.asarray(value, dtype=np.float64)


def _degrees(value: Any) -> float:
    return math.radians(_float(value))


#: TOML table -> {key in the file: (CellConfig field, converter)}
_SCHEMA: dict[str, dict[str, tuple[str, Any]]] = {
    "camera": {"mount": ("mount", _str), "cam2flange": ("cam2flange", _array),
               "cam2base": ("cam2base", _array),
               "trust_frame_cam2base": ("trust_frame_cam2base", _bool)},
    "tool": {"tcp_offset": ("tcp_offset", _array)},
    "io": {
        "vacuum_output": ("vacuum_output", _int),
        "vacuum_output_kind": ("vacuum_output_kind", _str),
        "seal_check": ("seal_check", _str),
        "acknowledge_unverified_picks": ("acknowledge_unverified_picks", _bool),
        "seal_input_kind": ("seal_input_kind", _str),
        "seal_input": ("seal_input", _int),
        "seal_sealed_when": ("seal_sealed_when", _bool),
        "seal_threshold_v": ("seal_threshold_v", _float),
    },
    "workspace": {
        "min_m": ("workspace_min_m", _array),
        "max_m": ("workspace_max_m", _array),
        "max_approach_tilt_deg": ("max_approach_tilt_rad", _degrees),
        "roi_px": ("look_roi_px", _array),
        "depth_range_m": ("look_depth_range_m", _array),
        "look_min_m": ("look_min_m", _array),
        "look_max_m": ("look_max_m", _array),
    },
    "limits": {name: (name, _float) for name in (
        "max_speed_mps", "max_accel_mps2", "max_joint_speed_rad_s", "max_joint_accel_rad_s2")},
    "motion": {
        **{name: (name, _float) for name in (
            "speed_mps", "accel_mps2", "approach_speed_mps", "approach_accel_mps2",
            "joint_speed_rad_s", "joint_accel_rad_s2", "stop_decel_mps2",
            "stop_joint_decel_rad_s2", "standoff_m", "press_m", "overtravel_m", "lift_m",
            "dwell_s", "release_s", "fallback_min_score")},
        "descent": ("descent", _str),
        "transfer": ("transfer", _str),
        "max_attempts": ("max_attempts", _int),
        "approach_base": ("approach_base", _array),
    },
    "poses": {"capture": ("capture_pose", _array), "dropoff": ("dropoff_pose", _array)},
}
_CONVEYOR_KEYS = {"enabled", "direction", "speed_mps", "lead_time_s"}
#: The tables of a cell file (a ``[scoring]`` table may sit beside them).
CELL_TABLES = (*_SCHEMA, "conveyor")


def _conveyor(values: Any) -> Conveyor | None:
    if not isinstance(values, Mapping):
        raise ValueError("[conveyor] must be a table")  # noqa: TRY004 - config input
    unknown = set(values) - _CONVEYOR_KEYS
    if unknown:
        raise ValueError(f"unknown key(s) in [conveyor]: {', '.join(sorted(unknown))}")
    try:
        if not _bool(values.get("enabled", True)):
            return None
        return Conveyor(direction_base=_array(values["direction"]),
                        speed_mps=_float(values["speed_mps"]),
                        lead_time_s=_float(values.get("lead_time_s", 1.0)))
    except KeyError as exc:
        raise ValueError(f"[conveyor] needs {exc.args[0]!r}") from None
    except TypeError as exc:
        raise ValueError(f"[conveyor]: {exc}") from None


def cell_config_from_mapping(data: Mapping[str, Any]) -> CellConfig:
    """Build a :class:`CellConfig` from parsed TOML tables.

    Unknown tables or keys, and values of the wrong type, raise
    ``ValueError`` naming them (a typo never silently falls back to a default).
    """
    if not isinstance(data, Mapping):
        raise TypeError(f"a cell config is a mapping of tables, got {type(data).__name__}")
    kwargs: dict[str, Any] = {}
    for table, values in data.items():
        if table == "scoring":  # the cell's scoring parameters: read by the scoring commands
            continue
        if table == "conveyor":
            kwargs["conveyor"] = _conveyor(values)
            continue
        schema = _SCHEMA.get(table)
        if schema is None:
            raise ValueError(
                f"unknown table [{table}] "
                f"(known: {', '.join(sorted([*_SCHEMA, 'conveyor', 'scoring']))})"
            )
        if not isinstance(values, Mapping):
            raise ValueError(f"[{table}] must be a table")  # noqa: TRY004 - config input
        for key, value in values.items():
            if key not in schema:
                raise ValueError(
                    f"unknown key {key!r} in [{table}] (known: {', '.join(sorted(schema))})"
                )
            name, convert = schema[key]
            try:
                kwargs[name] = convert(value)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"[{table}] {key}: {exc}") from None
    try:
        return CellConfig(**kwargs)
    except TypeError as exc:
        raise ValueError(str(exc)) from None


def read_toml(path: str | os.PathLike[str], what: str = "config file") -> dict[str, Any]:
    """Parse a TOML file; ``ValueError`` naming the file for anything that is not one.

    The file must be a regular file (a FIFO or a device is refused, never read
    or waited on: it is opened non-blocking and checked before the first read)
    of at most :data:`MAX_CONFIG_BYTES`, UTF-8 text, valid TOML.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise ValueError(f"{what} not found: {path}") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot open the {what} ({exc.strerror or exc})") from None
    with os.fdopen(fd, "rb") as fh:
        info = os.fstat(fh.fileno())
        if not stat.S_ISREG(info.st_mode):
            kind = ("a directory" if stat.S_ISDIR(info.st_mode) else "a FIFO"
                    if stat.S_ISFIFO(info.st_mode) else "not a regular file")
            raise ValueError(f"{path}: the {what} is {kind}; give a TOML file")
        if info.st_size > MAX_CONFIG_BYTES:
            raise ValueError(f"{path}: the {what} is {info.st_size} bytes; at most "
                             f"{MAX_CONFIG_BYTES} are read")
        data = fh.read(MAX_CONFIG_BYTES + 1)
    if len(data) > MAX_CONFIG_BYTES:
        raise ValueError(f"{path}: the {what} is over {MAX_CONFIG_BYTES} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text file (byte {exc.start} is not UTF-8); "
                         f"the {what} must be TOML") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None


def load_cell_config(path: str | Path) -> CellConfig:
    """Read a cell config TOML file; ``ValueError`` names the file and the problem.

    A ``[scoring]`` table is allowed (the scoring parameters of this cell, read
    by ``score``, ``evaluate`` and ``pick``) and not part of the cell.
    """
    data = read_toml(path, "cell config")
    data.pop("scoring", None)
    try:
        return cell_config_from_mapping(data)
    except ValueError as exc:
        raise ValueError(f"{Path(path).name}: {exc}") from None
