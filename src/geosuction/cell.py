"""The robot cell: camera mounting, suction tool, IO, workspace, speeds, poses.

An edge module (``import geosuction`` does not import it): it serves the UR
adapter (:mod:`geosuction.adapters.ur`) and the hardware CLI. It needs only
numpy and the standard library; a cell is written in TOML
(``examples/cell.toml`` is a commented example, ``docs/hardware.md`` explains
every key) and read with :func:`load_cell_config`.

Pose conventions (``docs/conventions.md``): transforms are named ``A2B`` and
map coordinates in frame A to frame B; a *UR pose* is ``(x, y, z, rx, ry, rz)``,
metres and an axis-angle rotation vector in radians, of the TCP in the robot
base frame, exactly what ``getActualTCPPose`` returns and ``moveL`` takes.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .frame import check_transform

__all__ = [
    "CellConfig",
    "Conveyor",
    "cell_config_from_mapping",
    "check_pose",
    "load_cell_config",
    "matrix_to_pose",
    "matrix_to_rotvec",
    "pose_to_matrix",
    "rotvec_to_matrix",
]


# ----------------------------------------------------------------------------- pose math


def rotvec_to_matrix(rotvec: Any) -> np.ndarray:
    """(3, 3) rotation of an axis-angle vector (radians), by Rodrigues' formula."""
    r = np.asarray(rotvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def matrix_to_rotvec(R: Any) -> np.ndarray:
    """(3,) axis-angle vector (radians, angle in [0, pi]) of a rotation matrix.

    Goes through a unit quaternion (Shepperd's method), so it stays accurate
    near 0 and near pi, where the arccos-of-trace formula fails.
    """
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    candidates = (tr, R[0, 0], R[1, 1], R[2, 2])
    i = int(np.argmax(candidates))
    if i == 0:
        w = math.sqrt(max(1.0 + tr, 0.0)) / 2.0
        x = (R[2, 1] - R[1, 2]) / (4 * w)
        y = (R[0, 2] - R[2, 0]) / (4 * w)
        z = (R[1, 0] - R[0, 1]) / (4 * w)
    elif i == 1:
        x = math.sqrt(max(1.0 + 2 * R[0, 0] - tr, 0.0)) / 2.0
        w = (R[2, 1] - R[1, 2]) / (4 * x)
        y = (R[0, 1] + R[1, 0]) / (4 * x)
        z = (R[0, 2] + R[2, 0]) / (4 * x)
    elif i == 2:
        y = math.sqrt(max(1.0 + 2 * R[1, 1] - tr, 0.0)) / 2.0
        w = (R[0, 2] - R[2, 0]) / (4 * y)
        x = (R[0, 1] + R[1, 0]) / (4 * y)
        z = (R[1, 2] + R[2, 1]) / (4 * y)
    else:
        z = math.sqrt(max(1.0 + 2 * R[2, 2] - tr, 0.0)) / 2.0
        w = (R[1, 0] - R[0, 1]) / (4 * z)
        x = (R[0, 2] + R[2, 0]) / (4 * z)
        y = (R[1, 2] + R[2, 1]) / (4 * z)
    q = np.array([w, x, y, z])
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-15:
        return np.zeros(3)
    angle = 2.0 * math.atan2(s, q[0])
    return q[1:] / s * angle


def pose_to_matrix(pose: Any) -> np.ndarray:
    """(4, 4) float64 transform of a UR pose ``(x, y, z, rx, ry, rz)`` (metres, radians)."""
    p = check_pose(pose, "pose")
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(p[3:])
    T[:3, 3] = p[:3]
    return T


def matrix_to_pose(T: Any) -> np.ndarray:
    """(6,) UR pose ``(x, y, z, rx, ry, rz)`` of a (4, 4) rigid transform."""
    T = check_transform(T, "T")
    return np.concatenate([T[:3, 3], matrix_to_rotvec(T[:3, :3])])


def check_pose(pose: Any, name: str) -> np.ndarray:
    """Return ``pose`` as a finite (6,) float64 array or raise ``ValueError`` naming it."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (6,):
        raise ValueError(f"{name} must be a UR pose [x, y, z, rx, ry, rz], got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite, got {p.tolist()}")
    return p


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


# ----------------------------------------------------------------------------- config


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


_MOUNTS = ("eye_in_hand", "fixed")
_DESCENTS = ("linear", "until_contact")
_TRANSFERS = ("moveL", "moveJ_IK")
_OUTPUT_KINDS = ("standard", "tool")
_SEAL_KINDS = ("none", "digital", "analog")


@dataclass(frozen=True, eq=False)
class CellConfig:
    """Everything about one robot cell that a pick needs; SI units throughout.

    Camera
        ``mount`` is ``"eye_in_hand"`` (camera on the wrist, images taken at
        ``capture_pose``; ``cam2flange`` from a hand-eye calibration) or
        ``"fixed"`` (``cam2base`` measured once).
    Tool
        ``tcp_offset``: UR pose of the suction-cup tip in the flange frame,
        its z-axis pointing out of the cup; sent with ``setTcp``.
    IO
        Vacuum on/off through digital output ``vacuum_output`` on the
        controller (``"standard"``) or tool connector (``"tool"``). Seal
        sensing through ``seal_input`` (digital input that reads
        ``seal_sealed_when`` when sealed, or analog input 0/1 that reads at
        least ``seal_threshold_v`` volts when sealed); ``"none"`` when no
        sensor is wired.
    Safety
        Every TCP position of a plan must lie in the base-frame box
        ``workspace_min_m``..``workspace_max_m``; the approach may tilt at most
        ``max_approach_tilt_rad`` from straight down (base -z).
    Motion
        Tool speeds and accelerations for free moves and for the approach,
        the pre-grasp ``standoff_m`` along the approach, ``press_m`` past the
        contact point, ``lift_m`` straight up, the vacuum ``dwell_s`` and
        ``release_s``, ``max_attempts`` candidates per object.
    ``approach_base``
        When set, a fixed approach direction (base frame), e.g. ``(0, 0, -1)``
        for a 3-DOF delta robot; scoring and the tool orientation then use it.
    """

    mount: str = "fixed"
    cam2flange: np.ndarray | None = None
    cam2base: np.ndarray | None = None
    tcp_offset: np.ndarray = field(default_factory=lambda: np.array([0, 0, 0.2, 0, 0, 0.0]))
    vacuum_output: int = 0
    vacuum_output_kind: str = "standard"
    seal_input_kind: str = "none"
    seal_input: int = 0
    seal_sealed_when: bool = True
    seal_threshold_v: float = 2.5
    workspace_min_m: np.ndarray = field(default_factory=lambda: np.array([-1.3, -1.3, 0.0]))
    workspace_max_m: np.ndarray = field(default_factory=lambda: np.array([1.3, 1.3, 1.3]))
    max_approach_tilt_rad: float = math.radians(45.0)
    speed_mps: float = 0.25
    accel_mps2: float = 0.5
    approach_speed_mps: float = 0.05
    approach_accel_mps2: float = 0.3
    joint_speed_rad_s: float = 1.0
    joint_accel_rad_s2: float = 1.0
    stop_decel_mps2: float = 2.0
    standoff_m: float = 0.08
    press_m: float = 0.005
    lift_m: float = 0.12
    dwell_s: float = 0.4
    release_s: float = 0.3
    descent: str = "linear"
    transfer: str = "moveL"
    max_attempts: int = 3
    capture_pose: np.ndarray | None = None
    dropoff_pose: np.ndarray | None = None
    approach_base: np.ndarray | None = None
    conveyor: Conveyor | None = None

    def __post_init__(self) -> None:
        def choose(name: str, options: tuple[str, ...]) -> None:
            if getattr(self, name) not in options:
                raise ValueError(f"{name} must be one of {options}, got {getattr(self, name)!r}")

        choose("mount", _MOUNTS)
        choose("descent", _DESCENTS)
        choose("transfer", _TRANSFERS)
        choose("vacuum_output_kind", _OUTPUT_KINDS)
        choose("seal_input_kind", _SEAL_KINDS)
        if self.cam2flange is not None:
            object.__setattr__(self, "cam2flange", check_transform(self.cam2flange, "cam2flange"))
        if self.cam2base is not None:
            object.__setattr__(self, "cam2base", check_transform(self.cam2base, "cam2base"))
        if self.mount == "eye_in_hand" and (self.cam2flange is None or self.capture_pose is None):
            raise ValueError("mount = 'eye_in_hand' needs cam2flange and capture_pose")
        if self.mount == "fixed" and self.cam2flange is not None:
            raise ValueError("cam2flange is for mount = 'eye_in_hand'; a fixed camera has cam2base")
        object.__setattr__(self, "tcp_offset", check_pose(self.tcp_offset, "tcp_offset"))
        for name in ("capture_pose", "dropoff_pose"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, check_pose(getattr(self, name), name))
        lo = _vec3(self.workspace_min_m, "workspace_min_m")
        hi = _vec3(self.workspace_max_m, "workspace_max_m")
        if np.any(lo >= hi):
            raise ValueError(f"workspace_min_m {lo.tolist()} must be below workspace_max_m {hi.tolist()}")
        object.__setattr__(self, "workspace_min_m", lo)
        object.__setattr__(self, "workspace_max_m", hi)
        if self.approach_base is not None:
            object.__setattr__(self, "approach_base",
                               _vec3(self.approach_base, "approach_base", unit=True))
        if not (0 <= self.max_approach_tilt_rad <= math.pi / 2):
            raise ValueError(
                f"max_approach_tilt must lie in [0, 90] degrees, got "
                f"{math.degrees(self.max_approach_tilt_rad):.1f}"
            )
        for name in ("speed_mps", "accel_mps2", "approach_speed_mps", "approach_accel_mps2",
                     "joint_speed_rad_s", "joint_accel_rad_s2", "stop_decel_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        for name in ("standoff_m", "press_m", "lift_m", "dwell_s", "release_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        if self.standoff_m <= self.press_m:
            raise ValueError(f"standoff_m ({self.standoff_m}) must exceed press_m ({self.press_m})")
        if not isinstance(self.max_attempts, int) or self.max_attempts < 1:
            raise ValueError(f"max_attempts must be a positive integer, got {self.max_attempts!r}")
        for name in ("vacuum_output", "seal_input"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
        if self.seal_input_kind == "analog" and self.seal_input not in (0, 1):
            raise ValueError(f"analog seal_input must be 0 or 1, got {self.seal_input}")

    def camera_to_base(self, tcp_pose: Any = None) -> np.ndarray:
        """(4, 4) ``cam2base``.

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
            out[f.name] = value
        return out


#: TOML table -> {key in the file: (CellConfig field, converter)}
_SCHEMA: dict[str, dict[str, tuple[str, Any]]] = {
    "camera": {"mount": ("mount", str), "cam2flange": ("cam2flange", np.asarray),
               "cam2base": ("cam2base", np.asarray)},
    "tool": {"tcp_offset": ("tcp_offset", np.asarray)},
    "io": {
        "vacuum_output": ("vacuum_output", int),
        "vacuum_output_kind": ("vacuum_output_kind", str),
        "seal_input_kind": ("seal_input_kind", str),
        "seal_input": ("seal_input", int),
        "seal_sealed_when": ("seal_sealed_when", bool),
        "seal_threshold_v": ("seal_threshold_v", float),
    },
    "workspace": {
        "min_m": ("workspace_min_m", np.asarray),
        "max_m": ("workspace_max_m", np.asarray),
        "max_approach_tilt_deg": ("max_approach_tilt_rad", lambda v: math.radians(float(v))),
    },
    "motion": {
        "speed_mps": ("speed_mps", float),
        "accel_mps2": ("accel_mps2", float),
        "approach_speed_mps": ("approach_speed_mps", float),
        "approach_accel_mps2": ("approach_accel_mps2", float),
        "joint_speed_rad_s": ("joint_speed_rad_s", float),
        "joint_accel_rad_s2": ("joint_accel_rad_s2", float),
        "stop_decel_mps2": ("stop_decel_mps2", float),
        "standoff_m": ("standoff_m", float),
        "press_m": ("press_m", float),
        "lift_m": ("lift_m", float),
        "dwell_s": ("dwell_s", float),
        "release_s": ("release_s", float),
        "descent": ("descent", str),
        "transfer": ("transfer", str),
        "max_attempts": ("max_attempts", int),
        "approach_base": ("approach_base", np.asarray),
    },
    "poses": {"capture": ("capture_pose", np.asarray), "dropoff": ("dropoff_pose", np.asarray)},
}
_CONVEYOR_KEYS = {"enabled", "direction", "speed_mps", "lead_time_s"}


def cell_config_from_mapping(data: Mapping[str, Any]) -> CellConfig:
    """Build a :class:`CellConfig` from parsed TOML tables.

    Unknown tables or keys raise ``ValueError`` naming them (a typo never
    silently falls back to a default).
    """
    kwargs: dict[str, Any] = {}
    for table, values in data.items():
        if table == "conveyor":
            if not isinstance(values, Mapping):
                raise ValueError("[conveyor] must be a table")
            unknown = set(values) - _CONVEYOR_KEYS
            if unknown:
                raise ValueError(f"unknown key(s) in [conveyor]: {', '.join(sorted(unknown))}")
            if values.get("enabled", True):
                try:
                    kwargs["conveyor"] = Conveyor(
                        direction_base=values["direction"],
                        speed_mps=float(values["speed_mps"]),
                        lead_time_s=float(values.get("lead_time_s", 1.0)),
                    )
                except KeyError as exc:
                    raise ValueError(f"[conveyor] needs {exc.args[0]!r}") from None
            continue
        schema = _SCHEMA.get(table)
        if schema is None:
            raise ValueError(
                f"unknown table [{table}] (known: {', '.join(sorted([*_SCHEMA, 'conveyor']))})"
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
    return CellConfig(**kwargs)


def load_cell_config(path: str | Path) -> CellConfig:
    """Read a cell config TOML file; ``ValueError`` names the file and the problem."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"cell config not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path.name}: not valid TOML ({exc})") from None
    try:
        return cell_config_from_mapping(data)
    except ValueError as exc:
        raise ValueError(f"{path.name}: {exc}") from None
