"""Time versus masked pixels (1k..200k, one box in a 1280x720 frame), per method.

The last test fits ``t = a + b * pixels`` per method (least squares on
relative errors) and reports how far the cost is from linear (the per-pixel cost at the largest size relative to the
fitted slope, and R^2); ``benchmarks/plot_scaling.py`` draws the curves from
the benchmark JSON.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _registry import RESULTS, record
from _scenes import box_scene

import geosuction as gs
from tools.analytic import rotation_matrix

METHODS = ["sobel", "knn", "ransac"]
SIZES = [1000, 3000, 10000, 30000, 100000, 200000]
ROUNDS = {"sobel": 9, "knn": 5, "ransac": 3}
DOWN = -(rotation_matrix((1, 0, 0), math.radians(5.0)) @ np.array([0.0, 0.0, -1.0]))


@pytest.mark.parametrize("target_px", SIZES)
@pytest.mark.parametrize("method", METHODS)
def test_scaling(benchmark, method, target_px):
    frame = box_scene(1280, 720, 1, target_px)
    n_px = int((frame.masks[0] & frame.valid).sum())
    benchmark.pedantic(gs.score_frame, args=(frame,),
                       kwargs=dict(method=method, approach=DOWN, rng=0),
                       rounds=ROUNDS[method], warmup_rounds=1)
    record(f"scaling/{method}/{target_px}", benchmark, mask_px=n_px, method=method)


def test_linearity():
    """Summarise the sweep (no timing of its own)."""
    done = False
    for method in METHODS:
        pts = [(v["mask_px"], v["median_ms"]) for k, v in RESULTS.items()
               if k.startswith(f"scaling/{method}/") and v["median_ms"] is not None]
        if len(pts) < 3:
            continue
        done = True
        x, y = np.array(pts, dtype=float).T
        # Least squares on relative errors (weights 1/t): every size counts alike.
        b, a = np.polyfit(x, y, 1, w=1.0 / y)
        r2 = 1 - np.sum((y - (a + b * x)) ** 2) / np.sum((y - y.mean()) ** 2)
        i = int(np.argmax(x))
        j = int(np.argmin(np.abs(x - 10000)))
        per_px_big = (y[i] - a) / x[i] * 1e3
        text = (f"t = {a:.2f} ms + {b * 1e3:.3f} us/px; R^2 = {r2:.4f}; "
                f"{x[i]:.0f} px: {y[i]:.1f} ms, {x[j]:.0f} px: {y[j]:.1f} ms "
                f"(per-pixel cost ratio {(y[i] / x[i]) / (y[j] / x[j]):.2f})")
        record(f"linearity/{method}", None, intercept_ms=float(a), slope_us_per_px=float(b * 1e3),
               r2=float(r2), per_px_us_at_max=float(per_px_big), text=text)
    if not done:
        pytest.skip("no timings (benchmarks disabled or not run)")
