"""Peak additional memory of one score_frame call, per method, on two 720p frames and a
12 MP frame with 8 boxes (the budget: 400 MB, asserted).

Two measures:

* ``rss_peak_mb``: in a fresh subprocess, after the imports, reading the
  frame and a warm-up call on a small frame, the peak resident set during the
  call (``VmHWM``, reset through ``/proc/self/clear_refs``) minus the resident
  set before it. This counts every allocator (numpy, OpenCV, the k-d tree).
* ``tracemalloc_peak_mb``: the peak of Python-tracked allocations (numpy
  arrays included) during the same call, in this process.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tracemalloc

import pytest
from _registry import record
from conftest import TARGETS
from _scenes import (REALDATA_REASON, REFERENCE_FRAME, box_scene, box_scene_fast, realdata_dir,
                     scene_object_px)

import geosuction as gs

METHODS = ["sobel", "knn", "ransac"]

_CHILD = r"""
import gc, json, resource, sys
import geosuction as gs
from tools.analytic import Box, Plane, make_frame


def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0  # kB -> MB
    raise KeyError(key)


small = make_frame([Plane((0, 0, -1), 0.7), Box((0, 0, 0.68), (0.05, 0.05, 0.04))],
                   gs.Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120), noise_m=0.0005, rng=0)
frame = gs.read_frame(sys.argv[1])
method = sys.argv[2]
gs.score_frame(small, method=method, rng=0)
gc.collect()
base = status("VmRSS")
try:  # reset the peak-RSS high-water mark (Linux >= 4.0)
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")
    how = "VmHWM after clear_refs"
except OSError:
    how = "ru_maxrss (not reset: a lower bound)"
gs.score_frame(frame, method=method, rng=0)
peak = status("VmHWM")
print(json.dumps({"rss_peak_mb": peak - base, "baseline_mb": base, "how": how}))
"""


def _frames():
    return [pytest.param("synthetic_8obj", id="synthetic_8obj"),
            pytest.param("m2t2_real_00", id="m2t2_real_00"),
            pytest.param("12mp_8obj", id="12mp_8obj")]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("which", _frames())
def test_peak_memory(tmp_path, which, method):
    if which == "synthetic_8obj":
        frame = box_scene(1280, 720, 8, 14000)
        path = tmp_path / "frame.npz"
        gs.write_frame(path, frame)
    elif which == "12mp_8obj":
        frame = box_scene_fast(4000, 3000, 8, scene_object_px(4000, 3000, 8))
        path = tmp_path / "frame.npz"
        gs.write_frame(path, frame)
    else:
        d = realdata_dir()
        if d is None or not (d / REFERENCE_FRAME).is_file():
            pytest.skip(REALDATA_REASON)
        path = d / REFERENCE_FRAME
        frame = gs.read_frame(path)
    out = subprocess.run([sys.executable, "-c", _CHILD, str(path), method], check=True,
                         capture_output=True, text=True, timeout=900)
    child = json.loads(out.stdout.strip().splitlines()[-1])
    peak = float("nan")
    if which != "12mp_8obj":  # tracemalloc slows a 12 MP frame to minutes
        gs.score_frame(frame, method=method, rng=0)  # warm-up in this process
        tracemalloc.start()
        try:
            gs.score_frame(frame, method=method, rng=0)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    record(f"memory/{method}/{which}", None, rss_peak_mb=child["rss_peak_mb"],
           tracemalloc_peak_mb=peak / 2**20, child_baseline_mb=child["baseline_mb"],
           how=child["how"])
    assert 0 <= child["rss_peak_mb"] <= TARGETS["peak_memory_mb"], child
