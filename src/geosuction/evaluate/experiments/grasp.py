"""Experiment 2 (Table II): single-object grasp success per method and deformation level.

One carton per pose; each method gets its own noisy capture of the pose (the
paper runs the pipeline once per method), and every scoring parameter set
scores that same capture (so presets are compared on identical frames). The
chosen grasp succeeds when the cup seals on the clean mesh and the carton
stays on the cup through the lift (:mod:`..seal`, :mod:`..wrench`); a
detection miss counts as a failed attempt (as in the paper).

Two suites of conditions:

- ``"paper"``: the paper's set-up. One carton on the conveyor seen straight
  down (tilt <= 3 deg) from 0.65-0.9 m by the D455 model at 848x480, ground-truth masks.
- ``"field"``: what real frames look like (:func:`geosuction.synth.field_scene`):
  a D435 at 1280x720 with 1 mm depth steps, 0.3-0.6 m from the target, tilted
  0-50 deg from the support normal, conveyor or tabletop with 0-3
  neighbours beside the target; with ``detection="gt"`` the target's mask gets
  one realistic error (:func:`geosuction.synth.random_mask_error`: none,
  dilated or eroded by 1-4 px, jittered by 1-4 px, or bleeding 3-10 px onto a
  neighbour) before scoring.

The judge (seal and wrench constants) is the same in both.
"""

from __future__ import annotations

import time
from typing import Any

from ..stats import rate
from .common import (
    ExperimentResult,
    Progress,
    check_common,
    intrinsics_for,
    method_key,
    progress_counter,
    scaled,
    scoring_sets,
    seeded,
    sets_meta,
)
from .detections import detect
from .judging import judge_cup, judge_grasp, score_masks
from .paper import PAPER_TABLE_II

__all__ = ["BREAKDOWN", "SUITES", "run_grasp"]

SUITES = ("paper", "field")
#: The field suite's breakdown: condition -> (record key, bins); a bin is a
#: category, or ``(label, low, high)`` for ``low <= value < high``.
BREAKDOWN = {
    "camera tilt": ("camera_tilt_deg", [("0-15 deg", 0, 15), ("15-30 deg", 15, 30), ("30-50 deg", 30, 90)]),
    "distance": ("camera_distance_m", [("0.30-0.40 m", 0, 0.4), ("0.40-0.50 m", 0.4, 0.5),
                                       ("0.50-0.60 m", 0.5, 1.0)]),
    "support": ("support", ["conveyor", "tabletop"]),
    "mask error": ("mask_error", ["none", "dilate", "erode", "jitter", "bleed"]),
}


def _in_bin(value, b) -> bool:
    if isinstance(b, str):
        return value == b
    return b[1] <= value < b[2]


def _suite_setup(suite: str, resolution):
    """(intrinsics, resolution, scene factory(level, rng)) of a suite."""
    from ...synth import d435_intrinsics, field_scene, single_carton_scene

    if suite == "paper":
        resolution = tuple(resolution or (848, 480))
        K = intrinsics_for(resolution)
        return K, resolution, lambda lv, rng: single_carton_scene(lv, intrinsics=K, rng=rng)
    resolution = tuple(resolution or (1280, 720))
    K = intrinsics_for(resolution, d435_intrinsics)
    return K, resolution, lambda lv, rng: field_scene(lv, intrinsics=K, rng=rng)


def _capture(scene, clean, detection: str, suite: str, frng, mrng):
    """One noisy frame of the pose, the target's mask (with its field error) and what was done to it."""
    from ...synth import noisy_frame, random_mask_error

    frame, truth = noisy_frame(scene, clean, carton_masks=False, rng=frng)
    dets = [d for d in detect(frame, truth, detection, rng=frng)[0] if d[1] == 0]
    if not dets:
        return frame, None, {}
    mask = dets[0][0]
    if suite != "field" or detection != "gt":
        return frame, mask, {}
    mask, info = random_mask_error(mask, truth["instance"], 0, rng=mrng)
    return frame, mask, {"mask_error": info["kind"], "mask_error_px": info["px"],
                         "mask_error_shift_uv_px": info["shift_uv_px"], "mask_iou": info["iou"],
                         "mask_bleed_object": info["neighbour"]}


def _pose_records(scene, key, *, methods, detection, suite, seed, sets, seal, vacuum, on_attempt) -> list[dict]:
    """Records of one pose: per method one capture, scored by every parameter set and judged."""
    from ...synth import render_clean
    from ...synth.raycast import MeshRaycaster

    lv, pose = key
    clean = render_clean(scene)
    caster = MeshRaycaster(scene.meshes())
    spec = scene.objects[0].spec
    base: dict[str, Any] = {"level": lv, "pose": pose, "suite": suite, "kind": spec.kind,
                            "volume_ml": spec.volume_ml, "mass_g": round(1e3 * spec.mass_kg, 2)}
    if suite == "field":
        base.update({k: scene.meta[k] for k in ("support", "camera_tilt_deg", "camera_distance_m",
                                                "n_neighbours", "in_view")})
    records = []
    for m in methods:
        # Keyed by the method's name, not its place in ``methods``: a run of
        # one method sees the same noisy frames as that method in a full run.
        mi = method_key(m)
        frame, mask, mask_info = _capture(scene, clean, detection, suite, seeded(seed, 21, lv, pose, mi),
                                          seeded(seed, 23, lv, pose, mi))
        for label, params in sets.items():
            rec = {**base, "method": m, "preset": label, **mask_info}
            if mask is None:
                rec.update(success=False, failure="detection_miss", score=None)
            else:
                res = score_masks(frame, [mask], m, params, seeded(seed, 22, lv, pose, mi))
                g = res.objects[0].grasp
                j = judge_grasp(scene, caster, g, 0, seal=seal, vacuum=vacuum)
                rec.update(success=j["success"], failure=j["failure"],
                           score=None if g is None else round(float(g.score), 4),
                           fallback=None if g is None else bool(getattr(g, "fallback", False)),
                           offset_mm=j["offset_mm"], seal=j["seal"], wrench=j["wrench"])
            records.append(rec)
            on_attempt()
    return records


def _cell(recs: list[dict]) -> tuple[dict, dict, int]:
    """Success rate, failure counts and fallbacks of some records."""
    fails: dict[str, int] = {}
    for r in recs:
        if not r["success"]:
            fails[r["failure"]] = fails.get(r["failure"], 0) + 1
    return (rate(sum(r["success"] for r in recs), len(recs)).to_dict(), dict(sorted(fails.items())),
            sum(bool(r.get("fallback")) for r in recs))


def _rows(records: list[dict], methods, labels, suite: str) -> list[dict]:
    """Table II rows: per level and pooled; ``sim[label][method]``, and the robot's in the paper suite."""
    rows = []
    for lv in (1, 2, 3, "all"):
        row: dict[str, Any] = {"level": lv, "sim": {}, "failures": {}, "fallbacks": {}}
        for label in labels:
            for key in ("sim", "failures", "fallbacks"):
                row[key][label] = {}
            for m in methods:
                recs = [r for r in records if r["method"] == m and r["preset"] == label
                        and (lv == "all" or r["level"] == lv)]
                row["sim"][label][m], row["failures"][label][m], row["fallbacks"][label][m] = _cell(recs)
        if suite == "paper":
            row["robot"] = {m: rate(*PAPER_TABLE_II[lv][m]).to_dict() for m in methods
                            if m in PAPER_TABLE_II[lv]}  # the paper ran knn, sobel, ransac
        rows.append(row)
    return rows


def _breakdown(records: list[dict], methods, labels) -> list[dict]:
    """Success per field condition (all levels pooled): one row per condition bin."""
    rows = []
    for condition, (key, bins) in BREAKDOWN.items():
        for b in bins:
            sel = [r for r in records if r.get(key) is not None and _in_bin(r[key], b)]
            rows.append({"condition": condition, "bin": b if isinstance(b, str) else b[0], "sim": {
                label: {m: _cell([r for r in sel if r["method"] == m and r["preset"] == label])[0]
                        for m in methods} for label in labels}})
    return rows


def run_grasp(*, scale: float = 1.0, methods=None, detection: str = "gt", seed: int = 0,
              suite: str = "paper", params=None, seal=None, vacuum=None, resolution=None,
              progress: Progress | None = None) -> ExperimentResult:
    """Table II: single-object grasp success per method, deformation level and parameter set.

    Parameters
    ----------
    scale : float in (0, 1]
        Shrinks the paper's 30 / 30 / 33 poses per level (at least 1 each).
    methods : iterable of str, optional
        Keys of :data:`geosuction.methods.METHODS` (default: every registered method).
    detection : {"gt", "offline"}
    seed : int
    suite : {"paper", "field"}
        The conditions (see the module docstring).
    params : ScoringParams, or mapping of name -> ScoringParams, optional
        One set (labelled ``"default"``) or several side by side, e.g.
        ``preset_params("both")``; they must agree on the cup's size.
    seal : SealParams, optional; vacuum : VacuumParams, optional
        The judge's constants (the cup's size follows ``params``).
    resolution : (width, height), optional
        Default: the suite's (848x480 paper, 1280x720 field).
    progress : callable(done, total), optional

    Returns
    -------
    ExperimentResult
        ``rows``: per level and pooled: ``sim[set][method]`` (a rate with its
        Wilson interval), ``failures`` and ``fallbacks`` likewise, and
        ``robot[method]`` (the paper's Table II) in the paper suite; the field
        suite adds ``meta["breakdown"]`` (success per condition bin).
    """
    methods = check_common(scale, methods, detection)
    if suite not in SUITES:
        raise ValueError(f"suite must be one of {SUITES}, got {suite!r}")
    sets = scoring_sets(params)
    seal, vacuum = judge_cup(list(sets.values()), seal, vacuum)
    K, resolution, make_scene = _suite_setup(suite, resolution)
    t_start = time.perf_counter()
    n_poses = {lv: scaled(PAPER_TABLE_II[lv]["knn"][1], scale) for lv in (1, 2, 3)}
    total = sum(n_poses.values()) * len(methods) * len(sets)
    on_attempt = progress_counter(progress, total)
    records = []
    scene_key = 2 if suite == "paper" else 4
    for lv in (1, 2, 3):
        for pose in range(n_poses[lv]):
            scene = make_scene(lv, seeded(seed, scene_key, lv, pose))
            records += _pose_records(scene, (lv, pose), methods=methods, detection=detection, suite=suite,
                                     seed=seed, sets=sets, seal=seal, vacuum=vacuum, on_attempt=on_attempt)
    labels = list(sets)
    meta = {"experiment": "grasp", "suite": suite, "scale": scale, "methods": list(methods),
            "detection": detection, "seed": seed, "presets": labels, "poses_per_level": n_poses,
            "resolution": list(resolution), "camera": f"synthetic {'D455' if suite == 'paper' else 'D435'}",
            "scoring": sets_meta(sets), "runtime_s": round(time.perf_counter() - t_start, 2),
            "seal_params": seal.__dict__, "vacuum_params": vacuum.__dict__,
            "notes": ["each method gets its own noisy capture of the same pose; every parameter set "
                      "scores that same capture", "a detection miss counts as a failed attempt"]}
    if suite == "field":
        meta["breakdown"] = _breakdown(records, methods, labels)
        meta["notes"].append("gt masks get one drawn error each (none/dilate/erode/jitter/bleed) before scoring"
                             if detection == "gt" else "offline masks are scored as segmented (no added error)")
    return ExperimentResult("grasp", _rows(records, methods, labels, suite), records, meta)
