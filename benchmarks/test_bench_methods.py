"""Per-frame scoring time of every method: synthetic scenes, real frames, the
issue's reference object against a paper-style baseline, and a stage breakdown.

Public API only (``geosuction.score_frame`` and friends); seeded; medians of
several rounds after a warm-up round.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest
from _registry import RESULTS, record
from _scenes import (
    REALDATA_REASON,
    REFERENCE_FRAME,
    REFERENCE_OBJECT,
    RESOLUTIONS,
    box_scene,
    mask_pixels,
    real_frame,
    realdata_files,
)
from paper_style import score_object_paper_style

import geosuction as gs
from tools.analytic import rotation_matrix
from geosuction.params import params_from_mapping, preset
from geosuction.scene import estimate_approach

METHODS = ["sobel", "knn", "ransac"]
ROUNDS = {"sobel": 25, "knn": 9, "ransac": 5}
#: Single-object cases are cheap: more rounds make their medians robust to load spikes.
ROUNDS_ONE = {"sobel": 41, "knn": 21, "ransac": 11}
STAGES = ("backproject", "surface", "support", "flatness", "cup_plane", "tilt", "footprint", "select")
OBJECT_PX = 14000  # box size target: the masks come out at ~15k pixels
#: The table's normal (facing the camera) in the synthetic scenes; the cup travels against it.
DOWN = -(rotation_matrix((1, 0, 0), math.radians(5.0)) @ np.array([0.0, 0.0, -1.0]))


def _stage_sums(r) -> dict:
    acc = defaultdict(float)
    for o in getattr(r, "objects", ()):
        for k, v in o.timings_ms.items():
            acc[k] += v
    if hasattr(r, "timings_ms"):
        acc["approach"] = r.timings_ms.get("approach", 0.0)
    return dict(acc)


def run_rounds(benchmark, fn, rounds):
    """pedantic() with a warm-up; returns ``(last result, per-round stage sums)``.

    Only the stage times of each round are kept, not the results themselves:
    keeping every FrameResult alive (each holds a full-frame score map) would
    make every round allocate fresh pages and time the page faults.
    """
    stages = []
    last = []

    def target():
        r = fn()
        stages.append(_stage_sums(r))
        last[:] = [r]
        return None

    benchmark.pedantic(target, rounds=rounds, warmup_rounds=1, iterations=1)
    return last[0], (stages[1:] if len(stages) > 1 else stages)


def stage_medians(per_round) -> dict:
    """Median over rounds of the per-stage times summed over the objects."""
    keys = sorted({k for d in per_round for k in d})
    return {k: float(np.median([d.get(k, 0.0) for d in per_round])) for k in keys}


@pytest.mark.parametrize("n_objects", [1, 8])
@pytest.mark.parametrize("size", RESOLUTIONS, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("method", METHODS)
def test_frame_approach_given(benchmark, method, size, n_objects):
    frame = box_scene(size[0], size[1], n_objects, OBJECT_PX)
    last, stages = run_rounds(
        benchmark, lambda: gs.score_frame(frame, method=method, approach=DOWN, rng=0),
        (ROUNDS_ONE if n_objects == 1 else ROUNDS)[method])
    assert all(o.grasp is not None for o in last.objects)
    record(f"frame/{method}/{size[0]}x{size[1]}/{n_objects}obj/approach_given", benchmark,
           mask_px=mask_pixels(frame), stages_ms=stage_medians(stages))


@pytest.mark.parametrize("n_objects", [1, 8])
@pytest.mark.parametrize("size", RESOLUTIONS, ids=lambda s: f"{s[0]}x{s[1]}")
def test_frame_sobel_approach_estimated(benchmark, size, n_objects):
    """The whole score_frame, support plane fitted on the frame (the 40 ms target)."""
    frame = box_scene(size[0], size[1], n_objects, OBJECT_PX)
    r, stages = run_rounds(benchmark, lambda: gs.score_frame(frame, method="sobel", rng=0),
                           ROUNDS["sobel"])
    assert r.approach_source == "support_plane"
    assert float(np.degrees(np.arccos(np.clip(r.approach @ DOWN, -1, 1)))) < 1.0
    record(f"frame/sobel/{size[0]}x{size[1]}/{n_objects}obj/approach_estimated", benchmark,
           mask_px=mask_pixels(frame), stages_ms=stage_medians(stages))


def _real_params():
    files = [p for p in realdata_files()]
    if not files:
        return [pytest.param(None, marks=pytest.mark.skip(reason=REALDATA_REASON), id="none")]
    return [pytest.param(p, id=p.stem) for p in files]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("path", _real_params())
def test_real_frame(benchmark, path, method):
    frame = real_frame(path.name)
    if frame.masks is None or frame.n_objects == 0:
        pytest.skip(f"{path.name} has no instance masks")
    rounds = {"sobel": 7, "knn": 5, "ransac": 3}[method]
    _, stages = run_rounds(benchmark, lambda: gs.score_frame(frame, method=method, rng=0),
                           rounds)
    record(f"real/{method}/{path.stem}", benchmark, mask_px=mask_pixels(frame),
           size=f"{frame.shape[1]}x{frame.shape[0]}", stages_ms=stage_medians(stages))


@pytest.fixture(scope="module")
def reference():
    """m2t2_real_00 reduced to its ~15.7k-pixel object, and the frame's support-plane approach."""
    try:
        frame = real_frame(REFERENCE_FRAME)
    except FileNotFoundError:
        pytest.skip(REALDATA_REASON)
    a, _, _ = estimate_approach(frame, exclude=frame.masks, rng=0)
    mask = frame.masks[REFERENCE_OBJECT]
    return frame, mask, a


IMPLS = [("sobel", "ours"), ("sobel", "paper_style"), ("knn", "ours"), ("knn", "ours_k_exact"),
         ("knn", "ours_window"), ("knn", "paper_style"), ("ransac", "ours"),
         ("ransac", "ours_stride2"), ("ransac", "paper_style")]


def _impl_params(impl):
    """``ours``: the defaults. The k-neighbour KNN cases (``ours_k_exact``, ``ours_window``)
    run the paper preset (neighbourhood "k", k = 30) with the exact or the window search;
    ``paper_style`` takes its constants from the paper preset too."""
    if impl == "ours_k_exact":
        return params_from_mapping({"knn_search": "exact"}, preset("paper"))
    if impl == "ours_window":
        return params_from_mapping({"knn_search": "window"}, preset("paper"))
    if impl == "ours_stride2":
        return params_from_mapping({"ransac_stride": 2}, gs.ScoringParams())
    if impl == "paper_style":
        return preset("paper")
    return gs.ScoringParams()


@pytest.mark.parametrize("method, impl", IMPLS, ids=[f"{m}-{i}" for m, i in IMPLS])
def test_reference_object(benchmark, reference, method, impl):
    """The issue's comparison: one object, full scoring, geosuction vs the paper-style scorer."""
    frame, mask, a = reference
    one = frame.with_masks(mask[None])
    params = _impl_params(impl)
    if impl == "paper_style":
        rounds = {"sobel": 7, "knn": 5, "ransac": 3}[method]
        (uv, point), _ = run_rounds(
            benchmark, lambda: score_object_paper_style(frame, mask, method, params, a, rng=0),
            rounds)
        record(f"reference/{method}/{impl}", benchmark, mask_px=int((mask & frame.valid).sum()),
               pixel_uv=list(uv))
        return
    last, stages = run_rounds(
        benchmark, lambda: gs.score_frame(one, params, method=method, approach=a, rng=0),
        ROUNDS_ONE[method])
    g = last.grasps[0]
    assert g is not None
    record(f"reference/{method}/{impl}", benchmark, mask_px=int((mask & frame.valid).sum()),
           pixel_uv=list(g.pixel_uv), stages_ms=stage_medians(stages))


def test_stage_table():
    """Not a benchmark: formats the stage breakdown gathered above for the summary."""
    from _registry import NOTES

    rows = [(k, v) for k, v in RESULTS.items()
            if (k.startswith("frame/") and "/1280x720/1obj/approach_given" in k)
            or (k.startswith("reference/") and k.endswith("/ours"))]
    if not rows or all(v["median_ms"] is None for _, v in rows):
        pytest.skip("no timings (benchmarks disabled or not run)")
    NOTES.append("Stage breakdown, medians of the rounds (ms, summed over objects):")
    NOTES.append("  " + f"{'case':44s}" + "".join(f"{s:>12s}" for s in STAGES))
    for k, v in rows:
        st = v.get("stages_ms", {})
        NOTES.append("  " + f"{k:44s}" + "".join(f"{st.get(s, float('nan')):12.2f}"
                                                   for s in STAGES))
