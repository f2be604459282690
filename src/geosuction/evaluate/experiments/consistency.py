"""Experiment 1 (Table I): scoring consistency and runtime under sensor noise.

One carton in a fixed pose per trial, ``frames`` independently noisy frames of
it, all methods on the same detection per frame; the 3-D spread of the
selected point per trial and the scoring time per frame. Frames in which the
detection finds no matching carton are excluded, as in the paper.
"""

from __future__ import annotations

import time

import numpy as np

from ..stats import consistency, point_spread, rate
from .common import (
    ExperimentResult,
    Progress,
    check_common,
    intrinsics_for,
    progress_counter,
    scaled,
    seeded,
    single_set,
)
from .detections import detect
from .judging import judge_grasp, score_masks
from .paper import PAPER_TABLE_I

__all__ = ["run_consistency"]


def _trial(scene, methods, detection, frames, seed, key, params, on_frame) -> list[dict]:
    """Records (one per method) of one trial: ``frames`` noisy frames of ``scene``."""
    from ...synth import noisy_frame, render_clean
    from ...synth.raycast import MeshRaycaster

    lv, trial = key
    clean = render_clean(scene)
    caster = MeshRaycaster(scene.meshes())
    pts = {m: [] for m in methods}
    times = {m: [] for m in methods}
    sealed = dict.fromkeys(methods, 0)
    no_grasp = dict.fromkeys(methods, 0)
    excluded = 0
    for f in range(frames):
        frng = seeded(seed, 11, lv, trial, f)
        frame, truth = noisy_frame(scene, clean, carton_masks=False, rng=frng)
        dets = [d for d in detect(frame, truth, detection, rng=frng)[0] if d[1] == 0]
        if not dets:
            excluded += 1
        for m in methods if dets else ():
            res = score_masks(frame, [dets[0][0]], m, params, seeded(seed, 12, lv, trial, f))
            times[m].append(float(res.timings_ms.get("total", float("nan"))))
            g = res.objects[0].grasp
            if g is None:
                no_grasp[m] += 1
                continue
            pts[m].append(np.asarray(g.point_m, dtype=np.float64))
            sealed[m] += bool(judge_grasp(scene, caster, g, 0)["success"])
        on_frame()
    spec = scene.objects[0].spec
    records = []
    for m in methods:
        arr = np.array(pts[m]).reshape(-1, 3)
        sd, mx = point_spread(arr)
        t = times[m]
        records.append({
            "level": lv, "trial": trial, "method": m, "kind": spec.kind, "volume_ml": spec.volume_ml,
            "frames": frames, "frames_excluded": excluded, "frames_no_grasp": no_grasp[m],
            "n_points": len(arr),
            "sd_mm": None if not np.isfinite(sd) else round(1e3 * sd, 4),
            "max_dev_mm": None if not np.isfinite(mx) else round(1e3 * mx, 4),
            "time_ms_mean": None if not t else round(float(np.mean(t)), 3),
            "time_ms_sd": None if not t else round(float(np.std(t)), 3),
            "times_ms": [round(x, 3) for x in t],
            "sealed_frames": sealed[m],
            "points_m": arr.round(6).tolist(),
        })
    return records


def _rows(records: list[dict], methods) -> list[dict]:
    """Table I rows: per level and pooled, per method."""
    rows = []
    for lv in (1, 2, 3, "all"):
        for m in methods:
            recs = [r for r in records if r["method"] == m and (lv == "all" or r["level"] == lv)]
            c = consistency([np.array(r["points_m"]).reshape(-1, 3) for r in recs])
            t = [x for r in recs for x in r["times_ms"]]
            pn, psd, pt, pts_ = PAPER_TABLE_I[lv].get(m, (None,) * 4)  # a method the paper lacks
            rows.append({
                "level": lv, "method": m, "n": c["n"],
                "sd_mm": None if not c["n"] else round(1e3 * c["sd_mean_m"], 2),
                "max_dev_mm": None if not c["n"] else round(1e3 * c["max_dev_m"], 1),
                "time_ms_mean": None if not t else round(float(np.mean(t)), 1),
                "time_ms_sd": None if not t else round(float(np.std(t)), 1),
                "sealed": rate(sum(r["sealed_frames"] for r in recs), sum(r["n_points"] for r in recs)).to_dict(),
                "frames_excluded": sum(r["frames_excluded"] for r in recs),
                "paper_n": pn, "paper_sd_mm": psd, "paper_time_ms_mean": pt, "paper_time_ms_sd": pts_,
            })
    return rows


def run_consistency(*, scale: float = 1.0, methods=None, detection: str = "gt", frames: int = 15,
                    seed: int = 0, params=None, resolution: tuple[int, int] = (848, 480),
                    progress: Progress | None = None) -> ExperimentResult:
    """Table I: scoring consistency and runtime under sensor noise.

    Parameters
    ----------
    scale : float in (0, 1]
        Fraction of the paper's 20 / 30 / 34 trials per level (at least 1 each).
    methods : iterable of str, optional
        Keys of :data:`geosuction.methods.METHODS` (default: every registered method).
    detection : {"gt", "offline"}
    frames : int, >= 2
        Noisy frames per trial (the paper: 15).
    seed : int
    params : ScoringParams or {preset name: ScoringParams}, optional
    resolution : (width, height)
    progress : callable(done, total), optional

    Returns
    -------
    ExperimentResult
        ``rows``: per level and pooled, per method: trials, mean 3-D SD of the
        selected point (mm), largest per-trial deviation (mm), scoring time
        (ms, mean and SD over frames), sealed fraction of the frames' grasps.
    """
    from ...synth import single_carton_scene

    methods = check_common(scale, methods, detection)
    _label, params, set_meta = single_set(params)
    K = intrinsics_for(resolution)
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 2:
        raise ValueError(f"frames must be an integer >= 2, got {frames!r}")
    t_start = time.perf_counter()
    n_trials = {lv: scaled(PAPER_TABLE_I[lv]["knn"][0], scale) for lv in (1, 2, 3)}
    total = sum(n_trials.values()) * frames
    on_frame = progress_counter(progress, total)
    records = []
    for lv in (1, 2, 3):
        for trial in range(n_trials[lv]):
            scene = single_carton_scene(lv, intrinsics=K, rng=seeded(seed, 1, lv, trial))
            records += _trial(scene, methods, detection, frames, seed, (lv, trial), params, on_frame)
    meta = {"experiment": "consistency", "scale": scale, "methods": list(methods), "detection": detection,
            "frames": frames, "seed": seed, "trials_per_level": n_trials, "resolution": list(resolution),
            **set_meta,
            "runtime_s": round(time.perf_counter() - t_start, 2),
            "notes": ["frames in which detection found no matching carton are excluded (as in the paper)",
                      ("time is geosuction.score_frame's total per frame (support-plane fit + scoring "
                       "of the one mask), on this machine")]}
    return ExperimentResult("consistency", _rows(records, methods), records, meta)
