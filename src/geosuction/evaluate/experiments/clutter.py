"""Experiment 3 (Table III): detection recall, conditional grasp success and retrieval in clutter.

35 scenes (15 with 2-4 cartons, 20 with 5-8; 175 cartons) among distractors;
one detection-scoring cycle per scene, then sequential picks in detection
order without re-planning; a picked carton leaves the scene before the next
pick is judged.
"""

from __future__ import annotations

import time

from ..stats import clutter_rates
from .common import ExperimentResult, Progress, check_common, intrinsics_for, scaled, seeded, single_set, tick
from .detections import MIN_VISIBLE_PX, detect
from .judging import judge_cup, judge_grasp, score_masks
from .paper import PAPER_TABLE_III

__all__ = ["clutter_plan", "run_clutter"]


def clutter_plan(scale: float) -> list[tuple[str, int]]:
    """(group, n_cartons) per scene: 15 sparse (2, 3, 4 cycling) and 20 dense (5..8) = 175 cartons."""
    sparse = [("2-4", 2 + i % 3) for i in range(scaled(15, scale))]
    dense = [("5-8", 5 + i % 4) for i in range(scaled(20, scale))]
    return sparse + dense


def _scene(si: int, group: str, n_cartons: int, *, K, detection, method, params, seed, seal, vacuum
           ) -> tuple[list[dict], dict]:
    """Records (one per carton) and the scene summary of clutter scene ``si``."""
    from ...synth import compose_scene, noisy_frame, render_clean
    from ...synth.raycast import MeshRaycaster

    srng = seeded(seed, 3, si)
    dense = group == "5-8"
    n_distract = int(srng.integers(2, 6) if dense else srng.integers(1, 4))
    scene = compose_scene(n_cartons, n_distract, intrinsics=K, spread=0.8 if dense else 1.0,
                          max_overlap=0.1 if dense else 0.03, rng=srng)
    frame, truth = noisy_frame(scene, render_clean(scene), carton_masks=False, rng=srng)
    dets, info = detect(frame, truth, detection, rng=srng)
    detected = {j: k for k, (_m, j) in enumerate(dets)}
    res = score_masks(frame, [d[0] for d in dets], method, params, srng) if dets else None
    records = {}
    for j in scene.carton_indices:
        spec = scene.objects[j].spec
        records[j] = {"scene": si, "group": group, "object": j, "level": int(spec.level), "kind": spec.kind,
                      "visible_px": int(truth["visible_px"][j]), "mass_g": round(1e3 * spec.mass_kg, 2),
                      "detected": j in detected, "grasped": False, "failure": "detection_miss"}
    removed: set[int] = set()
    for j, k in sorted(detected.items(), key=lambda x: x[1]):
        caster = MeshRaycaster(scene.meshes(exclude=removed))
        jd = judge_grasp(scene, caster, res.objects[k].grasp, j, seal=seal, vacuum=vacuum)
        records[j].update(grasped=jd["success"], failure=jd["failure"], offset_mm=jd["offset_mm"],
                          seal=jd["seal"], wrench=jd["wrench"])
        if jd["success"]:
            removed.add(j)
    summary = {"scene": si, "group": group, "n_cartons": len(scene.carton_indices),
               "n_distractors": len(scene.objects) - len(scene.carton_indices),
               "n_skipped_no_room": scene.meta["n_skipped_no_room"], **info}
    return list(records.values()), summary


def _rows(records: list[dict]) -> list[dict]:
    rows = []
    for group in ("2-4", "5-8", "all"):
        recs = [r for r in records if group == "all" or r["group"] == group]
        present = len(recs)
        det = sum(r["detected"] for r in recs)
        got = sum(r["grasped"] for r in recs)
        rates = clutter_rates(present, det, got)
        p_sc, p_rec, p_cond, p_e2e = PAPER_TABLE_III[group]
        rows.append({"group": group, "scenes": len({r["scene"] for r in recs}), "cartons": present,
                     "detected": det, "grasped": got, **{k: v.to_dict() for k, v in rates.items()},
                     "paper_scenes": p_sc, "paper_recall_pct": p_rec, "paper_conditional_pct": p_cond,
                     "paper_retrieval_pct": p_e2e})
    return rows


def run_clutter(*, scale: float = 1.0, method: str = "sobel", detection: str = "gt", seed: int = 0,
                params=None, seal=None, vacuum=None, resolution: tuple[int, int] = (848, 480),
                progress: Progress | None = None) -> ExperimentResult:
    """Table III: detection recall, conditional grasp success and retrieval in clutter.

    Parameters
    ----------
    scale : float in (0, 1]
        Shrinks the 15 sparse and 20 dense scenes (at least one of each).
    method : str
        A key of :data:`geosuction.methods.METHODS`.
        The paper's Sobel by default.
    detection : {"gt", "offline"}
    seed : int
    params : ScoringParams or {preset name: ScoringParams}, optional
    seal : SealParams, optional; vacuum : VacuumParams, optional
        The judge's constants (the cup's size follows ``params``).
    resolution : (width, height)
    progress : callable(done, total), optional
    """
    check_common(scale, (method,), detection)
    _label, params, set_meta = single_set(params)
    seal, vacuum = judge_cup(params, seal, vacuum)
    K = intrinsics_for(resolution)
    t_start = time.perf_counter()
    plan = clutter_plan(scale)
    tick(progress, 0, len(plan))
    records, scene_info = [], []
    for si, (group, n_cartons) in enumerate(plan):
        recs, info = _scene(si, group, n_cartons, K=K, detection=detection, method=method, params=params,
                            seed=seed, seal=seal, vacuum=vacuum)
        records += recs
        scene_info.append(info)
        tick(progress, si + 1, len(plan))
    fails: dict[str, int] = {}
    for r in records:
        if not r["grasped"]:
            fails[r["failure"]] = fails.get(r["failure"], 0) + 1
    meta = {"experiment": "clutter", "scale": scale, "method": method, "detection": detection, "seed": seed,
            "resolution": list(resolution), **set_meta,
            "seal_params": seal.__dict__, "vacuum_params": vacuum.__dict__,
            "scenes": scene_info, "failures": dict(sorted(fails.items())),
            "runtime_s": round(time.perf_counter() - t_start, 2),
            "notes": ["one detection-scoring cycle per scene, then sequential picks without re-planning",
                      "offline detection: segments of distractors are ignored (an ideal classifier)",
                      f"gt detection: cartons with fewer than {MIN_VISIBLE_PX} visible pixels are missed"]}
    return ExperimentResult("clutter", _rows(records), records, meta)
