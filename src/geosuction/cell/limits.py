"""What the arm itself allows: the ceiling for every speed and acceleration a cell sets.

Values for the UR10e:

- TCP speed 1 m/s: the "typical TCP speed" of UR's UR10e datasheet.
- Joint speed 120 deg/s: the datasheet gives 120 deg/s for the base and
  shoulder joints and 180 deg/s for elbow and wrists; ``moveJ`` speed is the
  speed of the leading axis, which may be any joint, so the slowest maximum
  is the one a command may ask for.
- Accelerations: UR publishes no maximum; these are ur_rtde's own command
  bounds (``UR_TOOL_ACCELERATION_MAX`` 150 m/s^2, ``UR_JOINT_ACCELERATION_MAX``
  40 rad/s^2 in ``rtde_control_interface.h``), which ur_rtde enforces anyway.
- Reach 1.3 m from the base axis (datasheet).

A cell's own maxima (``[limits]`` in the cell file) must lie at or below these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["UR10E", "ArmLimits"]


@dataclass(frozen=True)
class ArmLimits:
    """Published limits of one arm model (SI units)."""

    name: str
    tcp_speed_mps: float
    tcp_accel_mps2: float
    joint_speed_rad_s: float
    joint_accel_rad_s2: float
    reach_m: float


UR10E = ArmLimits(
    name="UR10e",
    tcp_speed_mps=1.0,
    tcp_accel_mps2=150.0,
    joint_speed_rad_s=math.radians(120.0),
    joint_accel_rad_s2=40.0,
    reach_m=1.3,
)
