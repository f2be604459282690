"""Grasp pose from a contact point and the approach direction."""

from __future__ import annotations

from typing import Any

import numpy as np

from .approach import check_approach

__all__ = ["grasp_pose", "approach_frame"]


def approach_frame(approach: Any, x_hint: Any = (1.0, 0.0, 0.0)) -> np.ndarray:
    """(3, 3) rotation whose columns are the grasp axes in the parent frame.

    z is the unit approach (the way the cup travels; a non-unit vector is
    normalised); x is ``x_hint`` (default the camera x-axis) made orthogonal to
    z, or the camera y-axis (then x-axis) when the hint is (nearly) parallel to
    z or zero; y = z x x, so the frame is right-handed.
    """
    z = check_approach(approach)
    # The hint, else the camera y and x axes: one of them is far from parallel to z.
    for hint in (np.asarray(x_hint, dtype=np.float64), np.array([0.0, 1.0, 0.0]),
                 np.array([1.0, 0.0, 0.0])):
        x = hint - float(hint @ z) * z
        nx = float(np.linalg.norm(x))
        if np.isfinite(nx) and nx > 1e-3 * max(float(np.linalg.norm(hint)), 1e-12):
            break
    x = x / nx
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def grasp_pose(point_m: Any, approach: Any) -> np.ndarray:
    """(4, 4) float64 grasp pose (``grasp2cam`` when inputs are in the camera frame).

    Origin at ``point_m``; rotation from :func:`approach_frame`.
    """
    T = np.eye(4)
    T[:3, :3] = approach_frame(approach)
    T[:3, 3] = np.asarray(point_m, dtype=np.float64)
    return T
