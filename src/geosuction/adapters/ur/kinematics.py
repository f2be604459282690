"""From a grasp to a TCP pose: the tool frame, the approach tilt, the belt motion.

Pure numpy; no robot. The tool frame around an approach comes from
:func:`geosuction.pose.approach_frame` (the one helper for "a frame with z
along a direction"); UR pose conversions are in :mod:`geosuction.cell.poses`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...frame import check_transform
from ...pose import approach_frame

__all__ = ["DOWN", "approach_tilt_rad", "conveyor_shift", "grasp_to_tcp", "tool_orientation"]

#: Straight down in the robot base frame.
DOWN = np.array([0.0, 0.0, -1.0])


def _unit(v: Any, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not (math.isfinite(n) and n > 1e-9):
        raise ValueError(f"{name} must be a non-zero finite vector, got {a.tolist()}")
    return a / n


def tool_orientation(approach_base: Any, x_reference: Any = (1.0, 0.0, 0.0)) -> np.ndarray:
    """(3, 3) float64 TCP rotation in the base frame with tool z along ``approach_base``.

    A round cup is symmetric about its axis, so the rotation about z is free:
    tool x is ``x_reference`` (typically the capture pose's tool x-axis)
    projected onto the plane normal to the approach, which keeps the wrist
    from spinning. This is :func:`geosuction.pose.approach_frame` in the base
    frame (base y, then base x, when the reference is parallel to the
    approach). ``ValueError`` for a zero or non-finite approach.
    """
    return approach_frame(_unit(approach_base, "approach"), x_reference)


def approach_tilt_rad(approach_base: Any) -> float:
    """Angle (radians) between an approach direction and straight down (base -z).

    ``ValueError`` for a zero or non-finite direction (never a NaN tilt).
    """
    a = _unit(approach_base, "approach")
    return float(math.acos(float(np.clip(a @ DOWN, -1.0, 1.0))))


def grasp_to_tcp(
    grasp2base: Any,
    *,
    approach_base: Any = None,
    x_reference: Any = (1.0, 0.0, 0.0),
    offset_m: float = 0.0,
) -> np.ndarray:
    """(4, 4) float64 TCP pose in the base frame for a grasp pose in the base frame.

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
    """(3,) float64 base-frame displacement (metres) of an object on the belt after ``dt_s``."""
    return _unit(direction_base, "belt direction") * float(speed_mps) * float(dt_s)
