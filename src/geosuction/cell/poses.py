"""UR poses and rigid transforms: one conversion each way, rotations by scipy.

A *UR pose* is ``(x, y, z, rx, ry, rz)``: metres and an axis-angle rotation
vector in radians, of the TCP in the robot base frame, exactly what
``getActualTCPPose`` returns and ``moveL`` takes. Transforms are named ``A2B``
and map coordinates in frame A to frame B (``docs/conventions.md``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..frame import check_transform

__all__ = ["check_pose", "matrix_to_pose", "matrix_to_rotvec", "pose_to_matrix", "rotvec_to_matrix"]


def check_pose(pose: Any, name: str) -> np.ndarray:
    """Return ``pose`` as a finite (6,) float64 array or raise ``ValueError`` naming it."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (6,):
        raise ValueError(f"{name} must be a UR pose [x, y, z, rx, ry, rz], got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite, got {p.tolist()}")
    return p


def rotvec_to_matrix(rotvec: Any) -> np.ndarray:
    """(3, 3) float64 rotation of an axis-angle vector (radians)."""
    return Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64).reshape(3)).as_matrix()


def matrix_to_rotvec(R: Any) -> np.ndarray:
    """(3,) float64 axis-angle vector (radians, angle in [0, pi]) of a (3, 3) rotation.

    scipy goes through a unit quaternion, so the result stays accurate near
    0 and near pi, where the arccos-of-trace formula fails.
    """
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64).reshape(3, 3)).as_rotvec()


def pose_to_matrix(pose: Any) -> np.ndarray:
    """(4, 4) float64 transform of a UR pose ``(x, y, z, rx, ry, rz)`` (metres, radians)."""
    p = check_pose(pose, "pose")
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(p[3:])
    T[:3, 3] = p[:3]
    return T


def matrix_to_pose(T: Any) -> np.ndarray:
    """(6,) float64 UR pose ``(x, y, z, rx, ry, rz)`` of a (4, 4) rigid transform."""
    T = check_transform(T, "T")
    return np.concatenate([T[:3, 3], matrix_to_rotvec(T[:3, :3])])
