"""Does a sealed cup hold the carton through the lift? Vacuum force against weight and peel.

The cup holds with ``F = dP * pi r^2`` (pressure difference times the cup's
area). Gravity acts at the carton's centre of mass; the model checks, with a
safety factor ``s`` on the loads (it also covers the lift's acceleration):

1. pull-off: ``s * N <= F``, with ``N`` the weight's component along the cup
   axis pulling the carton off the cup;
2. shear: ``s * S <= mu * (F - N)``, with ``S`` the weight's component across the
   axis, resisted by friction of the lip (matters only for tilted approaches);
3. peel: the weight's moment about the contact, ``M``, tips the carton about the
   lip's edge on the side of the centre of mass. Moments about that edge point:
   the vacuum resultant at the axis restores ``F r``, the weight overturns
   ``W (d - r)`` for an offset ``d`` from the axis, so the lip holds while
   ``s * (M - N r) <= F r`` (a rigid-lip peel model; a soft lip peels earlier,
   which the safety factor stands in for).

This reproduces the paper's failure "the seal formed but broke during lift due
to gravitational torque" (Sec. IV-C): a 1 l carton with residual liquid
gripped a few centimetres from its centre of mass peels off the 15 mm cup,
while the same carton gripped at its centre, or an empty one, holds.

Constants (defaults):

==================== ======== ==========================================================
constant             default  where it comes from
==================== ======== ==========================================================
supply_pressure_bar  4.5      the paper: pneumatic vacuum generator supplied at 4.5 bar
vacuum_kpa           60       assumption: single-stage venturi generators at 4-5 bar reach
                              about -80 to -88 kPa with a closed port (vendor catalogue
                              curves); on coated paperboard with some leakage we assume
                              -60 kPa at the cup (the brief's -0.6 to -0.8 bar, low end)
cup_diameter_m       15 mm    the paper
safety_factor        2.0      vendors' sizing guides use >= 1.5 for horizontal and >= 2
                              for vertical or accelerated handling
friction_coeff       0.5      silicone on PE-coated board, dry (assumption)
gravity_m_s2         9.81
==================== ======== ==========================================================

With these, ``F = 60 kPa * pi * (7.5 mm)^2 = 10.6 N``: far above an empty
carton's 0.1-0.35 N, so weight alone almost never fails; the peel moment does,
for heavy cartons gripped off centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..methods.base import check_fields, positive

__all__ = ["GRAVITY_WORLD", "VacuumParams", "WrenchResult", "check_hold"]

#: Gravity direction in the synthetic world frame (conveyor plane z = 0, z up).
GRAVITY_WORLD = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class VacuumParams:
    """Vacuum gripper constants (see the module docstring for sources)."""

    supply_pressure_bar: float = positive(4.5)
    vacuum_kpa: float = positive(60.0)
    cup_diameter_m: float = positive(0.015)
    safety_factor: float = positive(2.0)
    friction_coeff: float = positive(0.5)
    gravity_m_s2: float = positive(9.81)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.vacuum_kpa >= 101.325:
            raise ValueError(f"vacuum_kpa must be below atmospheric pressure (101.3 kPa), got {self.vacuum_kpa}")

    @property
    def cup_radius_m(self) -> float:
        return 0.5 * self.cup_diameter_m

    @property
    def hold_force_n(self) -> float:
        """Theoretical holding force ``dP * pi r^2``, newtons."""
        return self.vacuum_kpa * 1e3 * math.pi * self.cup_radius_m ** 2


@dataclass(frozen=True)
class WrenchResult:
    """Whether the lift holds, and the numbers behind it (SI units)."""

    holds: bool
    reason: str | None
    hold_force_n: float
    weight_n: float
    pull_n: float
    shear_n: float
    offset_m: float
    peel_moment_nm: float
    peel_capacity_nm: float

    def to_dict(self) -> dict:
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def check_hold(contact_m: np.ndarray, approach: np.ndarray, com_m: np.ndarray, mass_kg: float,
               params: VacuumParams | None = None, *, gravity: np.ndarray = GRAVITY_WORLD) -> WrenchResult:
    """Check that a sealed cup at ``contact_m`` lifts a carton of ``mass_kg``.

    Parameters
    ----------
    contact_m : (3,) float, metres
        Contact point (the cup axis on the surface), world frame.
    approach : (3,) float
        Unit cup axis, the way the cup travels into the surface.
    com_m : (3,) float, metres
        Centre of mass, world frame.
    mass_kg : float, > 0
    params : VacuumParams, optional
    gravity : (3,) float
        Unit gravity direction in the same frame.

    Returns
    -------
    WrenchResult
        ``reason`` is ``"weight"``, ``"shear"`` or ``"peel"`` when it does not hold.
    """
    params = params or VacuumParams()
    if not (math.isfinite(mass_kg) and mass_kg > 0):
        raise ValueError(f"mass_kg must be a positive number, got {mass_kg!r}")
    c = np.asarray(contact_m, dtype=np.float64).reshape(3)
    a = np.asarray(approach, dtype=np.float64).reshape(3)
    a = a / np.linalg.norm(a)
    g = np.asarray(gravity, dtype=np.float64).reshape(3)
    g = g / np.linalg.norm(g)
    W = mass_kg * params.gravity_m_s2
    F = params.hold_force_n
    r = params.cup_radius_m
    s = params.safety_factor
    pull = W * float(g @ a)  # along the axis, away from the cup (a points into the carton)
    shear = W * float(np.linalg.norm(g - (g @ a) * a))
    lever = np.asarray(com_m, dtype=np.float64).reshape(3) - c
    moment = np.cross(lever, W * g)
    m_perp = float(np.linalg.norm(moment - (moment @ a) * a))
    offset = float(np.linalg.norm(lever - (lever @ a) * a))
    capacity = F * r
    reason = None
    if s * pull > F:
        reason = "weight"
    elif s * shear > params.friction_coeff * max(F - pull, 0.0):
        reason = "shear"
    elif s * (m_perp - max(pull, 0.0) * r) > capacity:
        reason = "peel"
    return WrenchResult(reason is None, reason, F, W, pull, shear, offset, m_perp, capacity)
