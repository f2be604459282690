"""The paper's three experiments on synthetic scenes, judged by the seal and wrench models.

- :func:`run_consistency` (Table I): one carton in a fixed pose, ``frames``
  independently noisy frames, all methods on the same detection per frame; the
  3-D spread of the selected point per trial and the scoring time per frame.
- :func:`run_grasp` (Table II): one carton per pose; each method gets its own
  capture (the paper runs the pipeline once per method); the chosen grasp
  succeeds when the cup seals on the clean mesh and the carton stays on the cup
  during the lift (:mod:`.seal`, :mod:`.wrench`).
- :func:`run_clutter` (Table III): 35 scenes of 2-8 cartons among distractors;
  one detection-scoring cycle per scene, then sequential picks; picked cartons
  leave the scene before the next pick is judged.

Detection is ``"gt"`` (the visible ground-truth mask of every carton with at
least :data:`MIN_VISIBLE_PX` pixels: a perfect detector) or ``"offline"``
(:func:`geosuction.segment.segment_objects` on the noisy depth; a segment
counts as a detection of the carton it overlaps with IoU >= :data:`MATCH_IOU`;
segments of distractors are ignored, as if a classifier had rejected them).

Every runner is a pure function of its arguments (``seed`` included) and
returns an :class:`ExperimentResult` whose ``rows`` are the table, beside the
paper's own numbers (``PAPER_TABLE_*``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .seal import SealParams, evaluate_seal
from .stats import clutter_rates, consistency, point_spread, rate
from .wrench import VacuumParams, check_hold

__all__ = [
    "EXPERIMENTS",
    "MATCH_IOU",
    "MIN_VISIBLE_PX",
    "PAPER_TABLE_I",
    "PAPER_TABLE_II",
    "PAPER_TABLE_III",
    "ExperimentResult",
    "detect",
    "format_table",
    "judge_grasp",
    "run_clutter",
    "run_consistency",
    "run_grasp",
]

METHODS_ALL = ("knn", "sobel", "ransac")
DETECTIONS = ("gt", "offline")
MIN_VISIBLE_PX = 100
MATCH_IOU = 0.5

#: Table I of the paper: level -> method -> (N trials, SD mm, time ms mean, time ms sd).
PAPER_TABLE_I = {
    1: {"knn": (20, 7.0, 237, 50), "sobel": (20, 11.9, 127, 6), "ransac": (20, 4.5, 5610, 3157)},
    2: {"knn": (30, 12.4, 266, 65), "sobel": (30, 17.1, 135, 7), "ransac": (30, 12.2, 6105, 3423)},
    3: {"knn": (34, 9.2, 212, 27), "sobel": (34, 11.9, 137, 10), "ransac": (34, 9.8, 2116, 876)},
    "all": {"knn": (84, 9.9, 239, 55), "sobel": (84, 13.8, 134, 9), "ransac": (84, 9.4, 4477, 3249)},
}
#: Table II of the paper: level -> method -> (successes, attempts).
PAPER_TABLE_II = {
    1: {"knn": (30, 30), "sobel": (30, 30), "ransac": (30, 30)},
    2: {"knn": (26, 30), "sobel": (27, 30), "ransac": (26, 30)},
    3: {"knn": (23, 33), "sobel": (25, 33), "ransac": (26, 33)},
    "all": {"knn": (79, 93), "sobel": (82, 93), "ransac": (82, 93)},
}
#: Table III of the paper: group -> (scenes, recall %, grasp/det %, E2E %); all: 175 cartons,
#: 146 detected, 127 grasped.
PAPER_TABLE_III = {
    "2-4": (15, 86.7, 92.3, 80.0),
    "5-8": (20, 82.3, 85.0, 70.0),
    "all": (35, 83.4, 87.0, 72.6),
}
PAPER_CLUTTER_COUNTS = {"present": 175, "detected": 146, "grasped": 127}

Progress = Callable[[int, int], None]


@dataclass(frozen=True, eq=False)
class ExperimentResult:
    """What an experiment produced.

    Attributes
    ----------
    name : str
        ``"consistency"``, ``"grasp"`` or ``"clutter"``.
    rows : list of dict
        The table (one dict per row, sim and paper values side by side).
    records : list of dict
        Raw per-trial / per-attempt / per-carton data.
    meta : dict
        Arguments, runtime, sizes, notes (what was skipped and why).
    """

    name: str
    rows: list[dict]
    records: list[dict]
    meta: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name, "meta": self.meta, "rows": self.rows, "records": self.records}


# ---------------------------------------------------------------------------- helpers


def _check_common(scale: float, methods, detection: str) -> tuple[str, ...]:
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and 0 < scale <= 1):
        raise ValueError(f"scale must be in (0, 1], got {scale!r}")
    methods = tuple(methods)
    bad = [m for m in methods if m not in METHODS_ALL]
    if bad or not methods:
        raise ValueError(f"methods must be a non-empty subset of {METHODS_ALL}, got {methods}")
    if detection not in DETECTIONS:
        raise ValueError(f"detection must be one of {DETECTIONS}, got {detection!r}")
    return methods


def _scaled(n: int, scale: float) -> int:
    return max(1, int(round(n * scale)))


def _rng(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *[int(k) for k in keys]])


def _intrinsics(resolution):
    """D455-like intrinsics for ``(width, height)``."""
    from ..synth.camera import d455_intrinsics

    try:
        w, h = (int(x) for x in resolution)
    except (TypeError, ValueError):
        raise ValueError(f"resolution must be (width, height), got {resolution!r}") from None
    if w < 64 or h < 48:
        raise ValueError(f"resolution must be at least 64x48, got {w}x{h}")
    return d455_intrinsics(w, h)


def _params_meta(params) -> dict:
    """The scoring parameters used, and those that differ from the defaults."""
    from ..params import ScoringParams

    used = (params or ScoringParams()).to_dict()
    default = ScoringParams().to_dict()
    return {"scoring_params": used, "scoring_overrides": {k: v for k, v in used.items() if default[k] != v}}


def _tick(progress: Progress | None, done: int, total: int) -> None:
    if progress is not None:
        progress(done, total)


def detect(frame, truth: dict, detection: str, *, rng=None) -> tuple[list[tuple[np.ndarray, int]], dict]:
    """Carton detections of one frame.

    Returns
    -------
    detections : list of (mask (H, W) bool, object index)
    info : dict
        ``n_segments``, ``false_positives`` (segments matching no object),
        ``distractor_segments`` (ignored), ``merged`` (segments overlapping 2+ cartons).
    """
    instance = truth["instance"]
    is_carton = truth["is_carton"]
    visible = truth["visible_px"]
    if detection == "gt":
        dets = [(instance == i, int(i)) for i in np.flatnonzero(is_carton) if visible[i] >= MIN_VISIBLE_PX]
        return dets, {"n_segments": len(dets), "false_positives": 0, "distractor_segments": 0, "merged": 0}
    from ..cloud import depth_to_points
    from ..segment import segment_objects

    points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
    masks, _plane = segment_objects(points, valid, rng=rng)
    n_obj = len(is_carton)
    # IoU of every segment with every object
    inst_flat = instance.ravel()
    areas = np.bincount(inst_flat[inst_flat >= 0], minlength=n_obj)[:n_obj]
    pairs = []
    fp = distract = merged = 0
    for s, m in enumerate(masks):
        ids = inst_flat[m.ravel()]
        ids = ids[ids >= 0]
        inter = np.bincount(ids, minlength=n_obj)[:n_obj]
        union = areas + m.sum() - inter
        iou = np.divide(inter, union, out=np.zeros(n_obj), where=union > 0)
        if (inter[is_carton] > 0.2 * m.sum()).sum() >= 2:
            merged += 1
        j = int(np.argmax(iou)) if n_obj else -1
        if j < 0 or iou[j] < MATCH_IOU:
            fp += 1
            continue
        pairs.append((float(iou[j]), s, j))
    pairs.sort(reverse=True)
    used_s, used_o, dets = set(), set(), []
    for _iou, s, j in pairs:
        if s in used_s or j in used_o:
            continue
        used_s.add(s)
        used_o.add(j)
        if is_carton[j]:
            dets.append((masks[s], j))
        else:
            distract += 1
    dets.sort(key=lambda d: d[1])
    return dets, {"n_segments": len(masks), "false_positives": fp, "distractor_segments": distract,
                  "merged": merged}


def judge_grasp(scene, caster, grasp, target: int, *, seal: SealParams | None = None,
                vacuum: VacuumParams | None = None) -> dict:
    """Judge one grasp (camera frame) on the clean scene: seal, then the lift.

    Parameters
    ----------
    scene : geosuction.synth.Scene
    caster : geosuction.synth.MeshRaycaster
        Over ``scene.meshes(...)`` (belt = 0, object i = i + 1).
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


def _score(frame, masks: list[np.ndarray], method: str, params, rng) -> Any:
    from ..pipeline import score_frame

    stack = np.stack(masks) if masks else np.zeros((0,) + frame.shape, bool)
    return score_frame(frame.with_masks(stack, ("carton",) * len(masks)), params, method=method, rng=rng)


# ---------------------------------------------------------------------------- Experiment 1


def _judge_cup(params, seal: SealParams | None, vacuum: VacuumParams | None
               ) -> tuple[SealParams, VacuumParams]:
    """The judge's seal and vacuum constants for the cup the scorer was told about.

    The scoring parameters and the judge describe one physical cup: the judge
    takes its size from ``params.cup_diameter_m``; explicit seal/vacuum
    constants of another size are an error, not silently overridden.
    """
    from dataclasses import replace

    from ..params import ScoringParams

    diameter = (params if params is not None else ScoringParams()).cup_diameter_m
    for name, given, key, value in (
        ("seal", seal, "cup_radius_m", 0.5 * diameter),
        ("vacuum", vacuum, "cup_diameter_m", diameter),
    ):
        if given is not None and not math.isclose(getattr(given, key), value):
            raise ValueError(f"{name}.{key}={getattr(given, key)} disagrees with the scoring "
                             f"cup (cup_diameter_m={diameter}): they describe one cup")
    seal = replace(seal or SealParams(), cup_radius_m=0.5 * diameter)
    vacuum = replace(vacuum or VacuumParams(), cup_diameter_m=diameter)
    return seal, vacuum


def run_consistency(*, scale: float = 1.0, methods=METHODS_ALL, detection: str = "gt", frames: int = 15,
                    seed: int = 0, params=None, resolution: tuple[int, int] = (848, 480),
                    progress: Progress | None = None) -> ExperimentResult:
    """Table I: scoring consistency and runtime under sensor noise.

    Parameters
    ----------
    scale : float in (0, 1]
        Fraction of the paper's 20 / 30 / 34 trials per level (at least 1 each).
    methods : iterable of {"knn", "sobel", "ransac"}
    detection : {"gt", "offline"}
    frames : int, >= 2
        Noisy frames per trial (the paper: 15).
    seed : int
    params : geosuction.ScoringParams, optional
    progress : callable(done, total), optional

    Returns
    -------
    ExperimentResult
        ``rows``: per level and pooled, per method: trials, mean 3-D SD of the
        selected point (mm), largest per-trial deviation (mm), scoring time
        (ms, mean and SD over frames), sealed fraction of the frames' grasps.
    """
    from ..synth import noisy_frame, render_clean, single_carton_scene
    from ..synth.raycast import MeshRaycaster

    methods = _check_common(scale, methods, detection)
    K = _intrinsics(resolution)
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 2:
        raise ValueError(f"frames must be an integer >= 2, got {frames!r}")
    t_start = time.perf_counter()
    n_trials = {lv: _scaled(PAPER_TABLE_I[lv]["knn"][0], scale) for lv in (1, 2, 3)}
    total = sum(n_trials.values()) * frames
    done = 0
    _tick(progress, done, total)
    records = []
    for lv in (1, 2, 3):
        for trial in range(n_trials[lv]):
            scene = single_carton_scene(lv, intrinsics=K, rng=_rng(seed, 1, lv, trial))
            clean = render_clean(scene)
            caster = MeshRaycaster(scene.meshes())
            pts = {m: [] for m in methods}
            times = {m: [] for m in methods}
            sealed = {m: 0 for m in methods}
            no_grasp = {m: 0 for m in methods}
            excluded = 0
            for f in range(frames):
                frng = _rng(seed, 11, lv, trial, f)
                frame, truth = noisy_frame(scene, clean, carton_masks=False, rng=frng)
                dets, _info = detect(frame, truth, detection, rng=frng)
                dets = [d for d in dets if d[1] == 0]
                if not dets:
                    excluded += 1
                    done += 1
                    _tick(progress, done, total)
                    continue
                for m in methods:
                    res = _score(frame, [dets[0][0]], m, params, _rng(seed, 12, lv, trial, f))
                    times[m].append(float(res.timings_ms.get("total", float("nan"))))
                    g = res.objects[0].grasp
                    if g is None:
                        no_grasp[m] += 1
                        continue
                    pts[m].append(np.asarray(g.point_m, dtype=np.float64))
                    sealed[m] += bool(judge_grasp(scene, caster, g, 0)["success"])
                done += 1
                _tick(progress, done, total)
            for m in methods:
                arr = np.array(pts[m]).reshape(-1, 3)
                sd, mx = point_spread(arr)
                records.append({
                    "level": lv, "trial": trial, "method": m, "kind": scene.objects[0].spec.kind,
                    "volume_ml": scene.objects[0].spec.volume_ml, "frames": frames,
                    "frames_excluded": excluded, "frames_no_grasp": no_grasp[m], "n_points": len(arr),
                    "sd_mm": None if not np.isfinite(sd) else round(1e3 * sd, 4),
                    "max_dev_mm": None if not np.isfinite(mx) else round(1e3 * mx, 4),
                    "time_ms_mean": None if not times[m] else round(float(np.mean(times[m])), 3),
                    "time_ms_sd": None if not times[m] else round(float(np.std(times[m])), 3),
                    "times_ms": [round(t, 3) for t in times[m]],
                    "sealed_frames": sealed[m],
                    "points_m": arr.round(6).tolist(),
                })
    rows = []
    for lv in (1, 2, 3, "all"):
        for m in methods:
            recs = [r for r in records if r["method"] == m and (lv == "all" or r["level"] == lv)]
            trials = [np.array(r["points_m"]).reshape(-1, 3) for r in recs]
            c = consistency(trials)
            t = [x for r in recs for x in r["times_ms"]]
            n_frames = sum(r["n_points"] for r in recs)
            pn, psd, pt, pts_ = PAPER_TABLE_I[lv][m]
            rows.append({
                "level": lv, "method": m, "n": c["n"],
                "sd_mm": None if not c["n"] else round(1e3 * c["sd_mean_m"], 2),
                "max_dev_mm": None if not c["n"] else round(1e3 * c["max_dev_m"], 1),
                "time_ms_mean": None if not t else round(float(np.mean(t)), 1),
                "time_ms_sd": None if not t else round(float(np.std(t)), 1),
                "sealed": rate(sum(r["sealed_frames"] for r in recs), n_frames).to_dict(),
                "frames_excluded": sum(r["frames_excluded"] for r in recs),
                "paper_n": pn, "paper_sd_mm": psd, "paper_time_ms_mean": pt, "paper_time_ms_sd": pts_,
            })
    meta = {"experiment": "consistency", "scale": scale, "methods": list(methods), "detection": detection,
            "frames": frames, "seed": seed, "trials_per_level": n_trials, "resolution": list(resolution),
            **_params_meta(params),
            "runtime_s": round(time.perf_counter() - t_start, 2),
            "notes": ["frames in which detection found no matching carton are excluded (as in the paper)",
                      ("time is geosuction.score_frame's total per frame (support-plane fit + scoring "
                       "of the one mask), on this machine")]}
    return ExperimentResult("consistency", rows, records, meta)


# ---------------------------------------------------------------------------- Experiment 2


def run_grasp(*, scale: float = 1.0, methods=METHODS_ALL, detection: str = "gt", seed: int = 0,
              params=None, seal: SealParams | None = None, vacuum: VacuumParams | None = None,
              resolution: tuple[int, int] = (848, 480), progress: Progress | None = None) -> ExperimentResult:
    """Table II: single-object grasp success per method and deformation level.

    ``scale`` shrinks the paper's 30 / 30 / 33 poses per level (at least 1 each).
    A detection miss counts as a failed attempt (as in the paper).
    """
    from ..synth import noisy_frame, render_clean, single_carton_scene
    from ..synth.raycast import MeshRaycaster

    methods = _check_common(scale, methods, detection)
    seal, vacuum = _judge_cup(params, seal, vacuum)
    K = _intrinsics(resolution)
    t_start = time.perf_counter()
    n_poses = {lv: _scaled(PAPER_TABLE_II[lv]["knn"][1], scale) for lv in (1, 2, 3)}
    total = sum(n_poses.values()) * len(methods)
    done = 0
    _tick(progress, done, total)
    records = []
    for lv in (1, 2, 3):
        for pose in range(n_poses[lv]):
            scene = single_carton_scene(lv, intrinsics=K, rng=_rng(seed, 2, lv, pose))
            clean = render_clean(scene)
            caster = MeshRaycaster(scene.meshes())
            obj = scene.objects[0]
            for m in methods:
                # Keyed by the method's name, not its place in ``methods``: a run of
                # one method sees the same noisy frames as that method in a full run.
                mi = METHODS_ALL.index(m)
                frng = _rng(seed, 21, lv, pose, mi)
                frame, truth = noisy_frame(scene, clean, carton_masks=False, rng=frng)
                dets = [d for d in detect(frame, truth, detection, rng=frng)[0] if d[1] == 0]
                rec = {"level": lv, "pose": pose, "method": m, "kind": obj.spec.kind,
                       "volume_ml": obj.spec.volume_ml, "mass_g": round(1e3 * obj.spec.mass_kg, 2)}
                if not dets:
                    rec.update(success=False, failure="detection_miss", score=None)
                else:
                    res = _score(frame, [dets[0][0]], m, params, _rng(seed, 22, lv, pose, mi))
                    g = res.objects[0].grasp
                    j = judge_grasp(scene, caster, g, 0, seal=seal, vacuum=vacuum)
                    rec.update(success=j["success"], failure=j["failure"],
                               score=None if g is None else round(float(g.score), 4),
                               fallback=None if g is None else bool(g.fallback),
                               offset_mm=j["offset_mm"], seal=j["seal"], wrench=j["wrench"])
                records.append(rec)
                done += 1
                _tick(progress, done, total)
    rows = []
    for lv in (1, 2, 3, "all"):
        row: dict[str, Any] = {"level": lv}
        for m in methods:
            recs = [r for r in records if r["method"] == m and (lv == "all" or r["level"] == lv)]
            row[m] = rate(sum(r["success"] for r in recs), len(recs)).to_dict()
            pk, pn = PAPER_TABLE_II[lv][m]
            row[f"paper_{m}"] = rate(pk, pn).to_dict()
            fails: dict[str, int] = {}
            for r in recs:
                if not r["success"]:
                    fails[r["failure"]] = fails.get(r["failure"], 0) + 1
            row[f"failures_{m}"] = dict(sorted(fails.items()))
        rows.append(row)
    meta = {"experiment": "grasp", "scale": scale, "methods": list(methods), "detection": detection,
            "seed": seed, "poses_per_level": n_poses, "resolution": list(resolution), **_params_meta(params), "runtime_s": round(time.perf_counter() - t_start, 2),
            "seal_params": seal.__dict__, "vacuum_params": vacuum.__dict__,
            "notes": ["each method gets its own noisy capture of the same pose",
                      "a detection miss counts as a failed attempt"]}
    return ExperimentResult("grasp", rows, records, meta)


# ---------------------------------------------------------------------------- Experiment 3


def _clutter_plan(scale: float) -> list[tuple[str, int]]:
    """(group, n_cartons) per scene: 15 sparse (2, 3, 4 cycling) and 20 dense (5..8) = 175 cartons."""
    sparse = [("2-4", 2 + i % 3) for i in range(_scaled(15, scale))]
    dense = [("5-8", 5 + i % 4) for i in range(_scaled(20, scale))]
    return sparse + dense


def run_clutter(*, scale: float = 1.0, method: str = "sobel", detection: str = "gt", seed: int = 0,
                params=None, seal: SealParams | None = None, vacuum: VacuumParams | None = None,
                resolution: tuple[int, int] = (848, 480), progress: Progress | None = None) -> ExperimentResult:
    """Table III: detection recall, conditional grasp success and retrieval in clutter.

    The paper's Sobel method by default. ``scale`` shrinks the 15 sparse and 20
    dense scenes (at least one of each).
    """
    from ..synth import compose_scene, noisy_frame, render_clean
    from ..synth.raycast import MeshRaycaster

    _check_common(scale, (method,), detection)
    seal, vacuum = _judge_cup(params, seal, vacuum)
    K = _intrinsics(resolution)
    t_start = time.perf_counter()
    plan = _clutter_plan(scale)
    total = len(plan)
    _tick(progress, 0, total)
    records = []
    scene_info = []
    for si, (group, n_cartons) in enumerate(plan):
        srng = _rng(seed, 3, si)
        dense = group == "5-8"
        n_distract = int(srng.integers(2, 6) if dense else srng.integers(1, 4))
        scene = compose_scene(n_cartons, n_distract, intrinsics=K, spread=0.8 if dense else 1.0,
                              max_overlap=0.1 if dense else 0.03, rng=srng)
        clean = render_clean(scene)
        frame, truth = noisy_frame(scene, clean, carton_masks=False, rng=srng)
        dets, info = detect(frame, truth, detection, rng=srng)
        detected = {j: k for k, (_m, j) in enumerate(dets)}
        res = _score(frame, [d[0] for d in dets], method, params, srng) if dets else None
        removed: set[int] = set()
        for j in scene.carton_indices:
            rec = {"scene": si, "group": group, "object": j, "level": int(scene.objects[j].spec.level),
                   "kind": scene.objects[j].spec.kind, "visible_px": int(truth["visible_px"][j]),
                   "mass_g": round(1e3 * scene.objects[j].spec.mass_kg, 2), "detected": j in detected}
            records.append(rec)
        # sequential picks in detection order; picked cartons leave the scene
        for j, k in sorted(detected.items(), key=lambda x: x[1]):
            caster = MeshRaycaster(scene.meshes(exclude=removed))
            g = res.objects[k].grasp
            jd = judge_grasp(scene, caster, g, j, seal=seal, vacuum=vacuum)
            rec = next(r for r in records if r["scene"] == si and r["object"] == j)
            rec.update(grasped=jd["success"], failure=jd["failure"], offset_mm=jd["offset_mm"],
                       seal=jd["seal"], wrench=jd["wrench"])
            if jd["success"]:
                removed.add(j)
        for r in records:
            if r["scene"] == si and not r["detected"]:
                r.update(grasped=False, failure="detection_miss")
        scene_info.append({"scene": si, "group": group, "n_cartons": len(scene.carton_indices),
                           "n_distractors": len(scene.objects) - len(scene.carton_indices),
                           "n_skipped_no_room": scene.meta["n_skipped_no_room"], **info})
        _tick(progress, si + 1, total)
    rows = []
    for group in ("2-4", "5-8", "all"):
        recs = [r for r in records if group == "all" or r["group"] == group]
        present = len(recs)
        det = sum(r["detected"] for r in recs)
        got = sum(r["grasped"] for r in recs)
        rates = clutter_rates(present, det, got)
        n_sc = len({r["scene"] for r in recs}) if recs else 0
        p_sc, p_rec, p_cond, p_e2e = PAPER_TABLE_III[group]
        rows.append({"group": group, "scenes": n_sc, "cartons": present, "detected": det, "grasped": got,
                     **{k: v.to_dict() for k, v in rates.items()},
                     "paper_scenes": p_sc, "paper_recall_pct": p_rec, "paper_conditional_pct": p_cond,
                     "paper_retrieval_pct": p_e2e})
    fails: dict[str, int] = {}
    for r in records:
        if not r["grasped"]:
            fails[r["failure"]] = fails.get(r["failure"], 0) + 1
    meta = {"experiment": "clutter", "scale": scale, "method": method, "detection": detection, "seed": seed,
            "resolution": list(resolution), **_params_meta(params),
            "seal_params": seal.__dict__, "vacuum_params": vacuum.__dict__,
            "scenes": scene_info, "failures": dict(sorted(fails.items())),
            "runtime_s": round(time.perf_counter() - t_start, 2),
            "notes": ["one detection-scoring cycle per scene, then sequential picks without re-planning",
                      "offline detection: segments of distractors are ignored (an ideal classifier)",
                      f"gt detection: cartons with fewer than {MIN_VISIBLE_PX} visible pixels are missed"]}
    return ExperimentResult("clutter", rows, records, meta)


EXPERIMENTS = {"consistency": run_consistency, "grasp": run_grasp, "clutter": run_clutter}


# ---------------------------------------------------------------------------- tables


def _fmt_rate(d: dict) -> str:
    from .stats import Rate

    if not d["n"]:
        return f"{d['k']}/{d['n']} (-)"
    return str(Rate(d["k"], d["n"], d["ci95"][0], d["ci95"][1]))


def _grid(header: list[str], body: list[list[str]]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *body)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    out = [line, "-" * len(line)]
    out += ["  ".join(str(c).ljust(w) for c, w in zip(row, widths)) for row in body]
    return "\n".join(out)


def _num(x, fmt="{:.1f}") -> str:
    return "-" if x is None else fmt.format(x)


def format_table(result: ExperimentResult) -> str:
    """The result as a text table shaped like the paper's, the paper's numbers beside it."""
    name = result.name
    m = result.meta
    head = f"{name} (synthetic, detection={m.get('detection')}, scale={m.get('scale')}, seed={m.get('seed')})"
    if name == "clutter":
        head += f", method={m.get('method')}"
    if m.get("scoring_overrides"):
        head += "\nscoring overrides: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                                   for k, v in m["scoring_overrides"].items())
    if "seal_params" in m:
        sp, vp = m["seal_params"], m["vacuum_params"]
        head += (f"\njudge: lip compliance {1e3 * sp['max_ring_deviation_m']:.2g} mm, cup tilt "
                 f"{math.degrees(sp['max_tilt_rad']):.3g} deg, vacuum {vp['vacuum_kpa']:.3g} kPa "
                 f"(hold force {vp['vacuum_kpa'] * 1e3 * math.pi * (vp['cup_diameter_m'] / 2) ** 2:.3g} N)")
    if name == "consistency":
        header = ["Lvl", "Method", "N", "SD (mm)", "max dev (mm)", "Time (ms)", "sealed",
                  "| paper N", "SD (mm)", "Time (ms)"]
        body = []
        for r in result.rows:
            body.append([str(r["level"]), r["method"], str(r["n"]), _num(r["sd_mm"]), _num(r["max_dev_mm"]),
                         f"{_num(r['time_ms_mean'], '{:.0f}')} +/- {_num(r['time_ms_sd'], '{:.0f}')}",
                         _fmt_rate(r["sealed"]).split(" [")[0],
                         f"| {r['paper_n']}", f"{r['paper_sd_mm']:.1f}",
                         f"{r['paper_time_ms_mean']} +/- {r['paper_time_ms_sd']}"])
        return head + "\nTable I: consistency (mean 3-D SD of the selected point) and scoring time\n" + _grid(header, body)
    if name == "grasp":
        methods = m["methods"]
        header = ["Lvl", "source"] + [x.upper() if x != "sobel" else "Sobel" for x in methods]
        body = []
        for r in result.rows:
            body.append([str(r["level"]), "sim"] + [_fmt_rate(r[x]) for x in methods])
            body.append(["", "paper"] + [_fmt_rate(r[f"paper_{x}"]) for x in methods])
        text = head + "\nTable II: single-object grasp success, successes/attempts (rate) [Wilson 95% CI]\n"
        text += _grid(header, body)
        fl = [f"  {x}: " + ", ".join(f"{k} {v}" for k, v in result.rows[-1][f"failures_{x}"].items())
              for x in methods if result.rows[-1][f"failures_{x}"]]
        if fl:
            text += "\nfailures (all levels):\n" + "\n".join(fl)
        return text
    if name == "clutter":
        header = ["Cartons", "source", "Sc.", "Det. recall", "Grasp/Det.", "E2E"]
        body = []
        for r in result.rows:
            label = r["group"] if r["group"] != "all" else f"all ({r['cartons']})"
            body.append([label, "sim", str(r["scenes"]), _fmt_rate(r["detection_recall"]),
                         _fmt_rate(r["conditional_success"]), _fmt_rate(r["retrieval"])])
            body.append(["", "paper", str(r["paper_scenes"]), f"{r['paper_recall_pct']}%",
                         f"{r['paper_conditional_pct']}%", f"{r['paper_retrieval_pct']}%"])
        text = head + "\nTable III: cluttered scenes\n" + _grid(header, body)
        if m.get("failures"):
            text += "\nnot retrieved: " + ", ".join(f"{k} {v}" for k, v in m["failures"].items())
        return text
    raise ValueError(f"unknown experiment {name!r}")
