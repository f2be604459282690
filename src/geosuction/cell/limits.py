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

What the controller's IO allows (:data:`UR_IO`), from ur_rtde's interfaces:
``setStandardDigitalOut`` takes outputs 0-7, ``setToolDigitalOut`` 0-1,
``getDigitalInState`` inputs 0-17 (0-7 standard, 8-15 configurable, 16-17
tool), and the standard analog inputs 0 and 1 measure 0-10 V in voltage mode
(UR's e-Series IO specification). The executor waits at most
:data:`MAX_WAIT_S` in one step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["MAX_WAIT_S", "UR10E", "UR_IO", "ArmLimits", "IOLimits"]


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


@dataclass(frozen=True)
class IOLimits:
    """What a UR controller's IO accepts (ur_rtde's ranges; volts for the analog inputs)."""

    standard_outputs: range
    tool_outputs: range
    digital_inputs: range
    analog_inputs: range
    analog_min_v: float
    analog_max_v: float
    #: How far outside [analog_min_v, analog_max_v] a reading may lie before it is a fault
    #: (the input's offset and noise); beyond it the transducer or its wiring is broken.
    analog_margin_v: float


UR_IO = IOLimits(
    standard_outputs=range(8),
    tool_outputs=range(2),
    digital_inputs=range(18),
    analog_inputs=range(2),
    analog_min_v=0.0,
    analog_max_v=10.0,
    analog_margin_v=0.5,
)

#: The longest wait (dwell, release) one plan step may ask for, seconds.
MAX_WAIT_S = 60.0
