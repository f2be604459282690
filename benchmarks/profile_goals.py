"""Profiles behind the issue-20 goals that a benchmark run misses (docs/performance.md).

Usage::

    python benchmarks/profile_goals.py [OUT_DIR]

Prints, for the commit checked out:

* ``geosuction score FRAME --json --profile`` as a whole process, wall time
  and its stage line, on ``m2t2_real_00`` (each method, the default kernels)
  and on the 12 MP frame of 8 synthetic boxes the benchmarks time (Sobel and
  RANSAC; the frame is written to ``OUT_DIR``, a temporary directory by default);
* the import cost of that process: ``python -X importtime`` summed by top-level
  package (self time, ms);
* a cProfile of ``score_frame(m2t2_real_00, method, workers=1)`` (three calls
  after a warm-up), the functions with the most own time, per method.

Nothing here is asserted; it is the evidence for "what bounds a missed goal".
"""

from __future__ import annotations

import cProfile
import io
import os
import pstats
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]

from _scenes import REFERENCE_FRAME, box_scene_fast, realdata_files, scene_object_px

import geosuction as gs


def _cli(path: Path, method: str, env: dict | None = None) -> tuple[float, str]:
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "geosuction", "score", str(path), "--method",
                          method, "--json", "--profile"], capture_output=True, text=True,
                         env=env, check=False, timeout=1800)
    wall = time.perf_counter() - t
    line = next((ln for ln in out.stderr.splitlines() if "total=" in ln), out.stderr[-300:])
    return wall, line


def _importtime(path: Path) -> list[tuple[str, float]]:
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "geosuction", "score",
                          str(path), "--json"], capture_output=True, text=True, check=False,
                         timeout=600)
    per: dict[str, float] = defaultdict(float)
    for ln in out.stderr.splitlines():
        if not ln.startswith("import time:") or "self [us]" in ln:
            continue
        self_us, _, name = ln[len("import time:"):].split("|", 2)
        per[name.strip().split(".")[0]] += int(self_us) / 1e3
    return sorted(per.items(), key=lambda kv: -kv[1])


def _cprofile(frame, method: str, top: int = 12) -> str:
    gs.score_frame(frame, method=method, rng=0, workers=1)  # warm-up
    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.enable()
    for _ in range(3):
        gs.score_frame(frame, method=method, rng=0, workers=1)
    prof.disable()
    per_call_ms = (time.perf_counter() - t) / 3 * 1e3
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    body = [ln for ln in buf.getvalue().splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(body) if ln.lstrip().startswith("ncalls"))
    head = (f"  score_frame(m2t2_real_00, {method!r}, workers=1) under cProfile: "
            f"{per_call_ms:.0f} ms a call")
    return "\n".join([head] + ["  " + ln for ln in body[start:]])


def main(argv: list[str]) -> int:
    out_dir = Path(argv[1]) if len(argv) > 1 else Path(tempfile.mkdtemp(prefix="gs_profile_"))
    out_dir.mkdir(parents=True, exist_ok=True)
    ref = [p for p in realdata_files() if p.name == REFERENCE_FRAME]
    print(f"load average {[round(x, 2) for x in os.getloadavg()]}, {os.cpu_count()} CPUs")
    big = out_dir / "boxes_4000x3000_8.npz"
    if not big.exists():
        gs.write_frame(big, box_scene_fast(4000, 3000, 8, scene_object_px(4000, 3000, 8)))
    print("\n== geosuction score FRAME --json --profile (whole process, default kernels)")
    for path, methods in (([ref[0]], ("sobel", "knn", "ransac")) if ref else ([], ()),
                          ([big], ("sobel", "ransac"))):
        for p in path:
            for m in methods:
                wall, line = _cli(p, m)
                print(f"  {p.name} {m}: {wall:.2f} s wall\n    {line}")
    if ref:
        print("\n== python -X importtime -m geosuction score m2t2_real_00.npz --json: "
              "self time by top-level package (ms)")
        items = _importtime(ref[0])
        print("  " + ", ".join(f"{k} {v:.0f}" for k, v in items[:12])
              + f"; all {sum(v for _, v in items):.0f}")
        frame = gs.read_frame(ref[0], rgb=False)
        for m in ("sobel", "knn", "ransac"):
            print(f"\n== cProfile, {m}")
            print(_cprofile(frame, m))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
