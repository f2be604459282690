"""Scoring a synthetic frame and judging the chosen grasps: seal on the clean mesh, then the lift."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from ..seal import SealParams, evaluate_seal
from ..wrench import VacuumParams, check_hold

__all__ = ["judge_cup", "judge_grasp", "score_masks"]


def judge_grasp(scene, caster, grasp, target: int, *, seal: SealParams | None = None,
                vacuum: VacuumParams | None = None) -> dict:
    """Judge one grasp (camera frame) on the clean scene: seal, then the lift.

    Parameters
    ----------
    scene : geosuction.synth.Scene
    caster : geosuction.synth.MeshRaycaster
        Over ``scene.meshes(...)`` (support = 0, object i = i + 1).
    grasp : geosuction.Grasp or None
    target : int
        Object index the grasp is meant for.

    Returns
    -------
    dict with ``success`` (bool), ``failure`` (None, ``"no_grasp"``, ``"seal:<reason>"``
    or ``"lift:<reason>"``), ``seal`` and ``wrench`` (dicts) and ``offset_mm``.
    """
    if grasp is None:
        return {"success": False, "failure": "no_grasp", "seal": None, "wrench": None, "offset_mm": None}
    T = scene.cam2world
    p = T[:3, :3] @ np.asarray(grasp.point_m, dtype=np.float64) + T[:3, 3]
    a = T[:3, :3] @ np.asarray(grasp.approach, dtype=np.float64)
    s = evaluate_seal(caster, p, a, seal, target_index=target + 1)
    if not s.sealed:
        return {"success": False, "failure": f"seal:{s.reason}", "seal": s.to_dict(), "wrench": None,
                "offset_mm": None}
    obj = scene.objects[target]
    w = check_hold(s.contact_m, a, obj.com_m, obj.spec.mass_kg, vacuum)
    return {"success": bool(w.holds), "failure": None if w.holds else f"lift:{w.reason}",
            "seal": s.to_dict(), "wrench": w.to_dict(), "offset_mm": round(1e3 * w.offset_m, 3)}


def judge_cup(params, seal: SealParams | None, vacuum: VacuumParams | None
              ) -> tuple[SealParams, VacuumParams]:
    """The judge's seal and vacuum constants for the cup the scorer was told about.

    The scoring parameters and the judge describe one physical cup: the judge
    takes its size from ``params.cup_diameter_m`` (``params`` is a
    ``ScoringParams``, or an iterable of them that must agree on the cup);
    explicit seal/vacuum constants of another size are an error, not silently
    overridden.
    """
    from ...params import ScoringParams

    if params is None:
        params = ScoringParams()
    sets = [params] if isinstance(params, ScoringParams) else list(params) or [ScoringParams()]
    diameters = {p.cup_diameter_m for p in sets}
    if len(diameters) > 1:
        raise ValueError(f"the scoring parameter sets disagree on cup_diameter_m ({sorted(diameters)}): "
                         "the judge has one cup")
    diameter = diameters.pop()
    for name, given, key, value in (
        ("seal", seal, "cup_radius_m", 0.5 * diameter),
        ("vacuum", vacuum, "cup_diameter_m", diameter),
    ):
        if given is not None and not math.isclose(getattr(given, key), value):
            raise ValueError(f"{name}.{key}={getattr(given, key)} disagrees with the scoring "
                             f"cup (cup_diameter_m={diameter}): they describe one cup")
    return (replace(seal or SealParams(), cup_radius_m=0.5 * diameter),
            replace(vacuum or VacuumParams(), cup_diameter_m=diameter))


def score_masks(frame, masks: list[np.ndarray], method: str, params, rng) -> Any:
    """:func:`geosuction.score_frame` on ``frame`` with ``masks`` (labelled ``"carton"``)."""
    from ...pipeline import score_frame

    stack = np.stack(masks) if masks else np.zeros((0,) + frame.shape, bool)
    return score_frame(frame.with_masks(stack, ("carton",) * len(masks)), params, method=method, rng=rng)
