"""Grasp pose from a contact point and the approach direction."""

from __future__ import annotations

import math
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
    z0, z1, z2 = float(z[0]), float(z[1]), float(z[2])
    # The hint, else the camera y and x axes: one of them is far from parallel to z.
    # Scalar arithmetic: three-vectors cost more in numpy calls than in flops.
    for hint in (x_hint, (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)):
        h0, h1, h2 = (float(v) for v in np.asarray(hint, dtype=np.float64).reshape(3))
        dot = h0 * z0 + h1 * z1 + h2 * z2
        x0, x1, x2 = h0 - dot * z0, h1 - dot * z1, h2 - dot * z2
        nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        nh = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
        if math.isfinite(nx) and nx > 1e-3 * max(nh, 1e-12):
            break
    x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
    y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    return np.array([[x0, y0, z0], [x1, y1, z1], [x2, y2, z2]])


def grasp_pose(point_m: Any, approach: Any) -> np.ndarray:
    """(4, 4) float64 grasp pose (``grasp2cam`` when inputs are in the camera frame).

    Origin at ``point_m``; rotation from :func:`approach_frame`.
    """
    T = np.eye(4)
    T[:3, :3] = approach_frame(approach)
    T[:3, 3] = np.asarray(point_m, dtype=np.float64)
    return T
