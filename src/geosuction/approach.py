"""The approach: the direction the cup travels, per grasp, under a policy.

Normals face the camera, so the cup travels along minus the normal. Three
policies (``ScoringParams.approach``):

* ``"support"``: every grasp travels along the support approach (minus the
  conveyor normal; the paper, and a 3-DOF delta robot);
* ``"normal"``: each grasp travels along minus its surface normal at the
  cup's scale (SuctionNet-1Billion, Dex-Net);
* ``"cone"``: minus the surface normal, limited to a cone of half-angle
  ``cone_rad`` around the support approach (a 6-DOF arm in a cell, whose
  wrist and cable limit how far it leans).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import kernels

__all__ = ["check_approach", "check_support_approach", "approach_field", "tilt_angle"]


def check_approach(approach: Any, name: str = "approach") -> np.ndarray:
    """Return ``approach`` as a (3,) float64 unit vector.

    A non-unit vector is normalised; raises ``TypeError`` for a non-numeric
    value and ``ValueError`` naming ``name`` for a wrong shape, a non-finite
    or a (near-)zero vector.
    """
    try:
        a = np.asarray(approach, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a 3-vector of numbers, got {approach!r}") from None
    if a.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite non-zero 3-vector, got {a.tolist()}")
    scale = float(np.abs(a).max())
    if scale < 1e-300:
        raise ValueError(f"{name} must be a finite non-zero 3-vector, got {a.tolist()}")
    a = a / scale  # no overflow in the norm of a huge vector
    norm = float(np.linalg.norm(a))
    if scale * norm < 1e-9:
        raise ValueError(f"{name} must be a finite non-zero 3-vector, got {(a * scale).tolist()}")
    return a / norm


def check_support_approach(approach: Any, name: str = "approach") -> np.ndarray:
    """:func:`check_approach`, and the cup must travel away from the camera.

    Raises ``ValueError`` when the unit approach's z component (camera frame)
    is not positive: such a cup would move toward the camera or across its view.
    """
    a = check_approach(approach, name)
    if a[2] <= 0:
        raise ValueError(f"{name} {np.round(a, 4).tolist()} points toward the camera or "
                         "across its view: the cup travels away from the camera (its z "
                         "component, camera frame, must be positive)")
    return a


def approach_field(normals: np.ndarray, support_approach: np.ndarray, policy: str, *,
                   cone_rad: float = 0.0) -> np.ndarray:
    """Per-pixel unit approach directions under ``policy``.

    Parameters
    ----------
    normals : (..., 3) float, unit, facing the camera
        Surface normals at the cup's scale (ignored for ``"support"``).
    support_approach : (3,) float, unit
        Minus the support-plane normal (or the optical axis).
    policy : {"support", "normal", "cone"}
    cone_rad : float
        Half-angle of the cone (``"cone"`` only).

    Returns
    -------
    (..., 3) float32 unit approaches (the support approach where a normal is zero).
    """
    a_s = np.asarray(support_approach, dtype=np.float32)
    n = np.asarray(normals, dtype=np.float32)
    out = np.empty(n.shape, dtype=np.float32)
    out[...] = a_s
    if policy == "support":
        return out
    if policy not in ("normal", "cone"):
        raise ValueError(f"policy must be 'support', 'normal' or 'cone', got {policy!r}")
    shaped: np.ndarray = kernels.cone_approaches(n.reshape(-1, 3), a_s, policy,
                                                 cone_rad=cone_rad).reshape(n.shape)
    return shaped


def tilt_angle(normals: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """theta = arccos(|n . a|) in radians for (..., 3) normals and a (3,) or (..., 3) approach."""
    n = np.asarray(normals, dtype=np.float32)
    a = np.asarray(approach, dtype=np.float32)
    if a.ndim == 1:
        cos = n[..., 0] * a[0]
        cos += n[..., 1] * a[1]
        cos += n[..., 2] * a[2]
    else:
        cos = np.einsum("...i,...i->...", n, a)
    np.abs(cos, out=cos)
    theta: np.ndarray = np.arccos(np.clip(cos, 0.0, 1.0)).astype(np.float32)
    return theta
