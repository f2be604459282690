"""Benchmark plumbing: machine/library record, result registry, end-of-run table.

Every benchmark calls :func:`record` after it ran; the terminal summary prints
the end-to-end medians, every target of issue 11 with its measured value and
verdict, and the peer / baseline ratios, and the
same summary is stored in the ``--benchmark-json`` file under ``"geosuction"``.
"""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))

from _registry import NOTES, RESULTS  # noqa: E402

#: The targets of issue 11 (milliseconds, ratios, megabytes).
TARGETS = {
    "real00_ms": {"sobel": 15.0, "knn": 60.0, "ransac": 200.0},  # m2t2_real_00, 12 objects
    "paper_ratio": {"sobel": 30.0, "knn": 10.0, "ransac": 30.0},  # at least, reference object
    "knn_vs_open3d": 0.5,  # default KNN normals / Open3D estimate_normals, at most
    "read_720p_ms": 5.0,
    "support_plane_ms": 1.0,
    "12mp_sobel_ms": 500.0,
    "12mp_any_ms": 5000.0,
    "peak_memory_mb": 400.0,
    "workers_speedup": 1.7,  # workers=2 over workers=1, 8 objects, at least
}
#: The synthetic frame the 12 MP time targets are judged on.
TARGET_12MP_OBJECTS = 8

def _library_versions() -> dict:
    out = {"python": sys.version.split()[0]}
    for name in ("numpy", "scipy", "cv2", "open3d", "geosuction", "pytest_benchmark",
                 "threadpoolctl"):
        try:
            mod = __import__(name)
            out[name] = getattr(mod, "__version__", "?")
        except ImportError:
            out[name] = None
    try:
        import threadpoolctl

        out["threadpools"] = threadpoolctl.threadpool_info()
    except ImportError:
        out["threadpools"] = "threadpoolctl not installed"
    return out


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


_LOAD_AT_START: list = []


def pytest_sessionstart(session):
    _LOAD_AT_START[:] = list(os.getloadavg())


def pytest_benchmark_update_machine_info(config, machine_info):
    import numpy  # noqa: F401  (so threadpoolctl sees its BLAS)
    import scipy.spatial  # noqa: F401

    machine_info["geosuction"] = {
        "cpu_model": _cpu_model(),
        "logical_cpus": os.cpu_count(),
        "load_average_at_start": _LOAD_AT_START or None,
        "env": {k: os.environ.get(k) for k in
                ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OMP_NUM_THREADS",
                 "OPENBLAS_NUM_THREADS")},
        "libraries": _library_versions(),
    }


def pytest_benchmark_update_json(config, benchmarks, output_json):
    output_json["geosuction"] = {"results": RESULTS, "notes": NOTES, "targets": TARGETS,
                                 "summary": summary_lines(),
                                 "load_average_at_end": os.getloadavg()}


def _get(name: str, key: str = "median_ms"):
    r = RESULTS.get(name)
    return None if r is None else r.get(key)


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def _fmt(x, unit=""):
    if x is None:
        return "-"
    return f"{x:.2f}{unit}" if abs(x) < 100 else f"{x:.0f}{unit}"


def _cell(name: str) -> str:
    """``median (fastest)`` of a result, ms."""
    med, best = _get(name), _get(name, "min_ms")
    if med is None:
        return "-"
    return f"{_fmt(med)} ({_fmt(best)})"


METHODS = ("sobel", "knn", "ransac")


def summary_lines() -> list[str]:
    lines: list[str] = []
    if not RESULTS:
        return ["(no benchmark results recorded)"]
    if all(r.get("median_ms") is None for r in RESULTS.values()):
        lines.append("benchmarks were disabled (--benchmark-disable): smoke run, no timings")
    load = os.getloadavg()
    lines.append(f"load average at start {_LOAD_AT_START and [round(x, 2) for x in _LOAD_AT_START]}"
                 f", now {[round(x, 2) for x in load]} on {os.cpu_count()} logical CPUs")
    lines.append("")
    lines.append("End to end on the real frames: read_frame + score_frame (support plane "
                 "estimated, default workers), median (fastest) ms:")
    lines.append(f"  {'frame':34s} {'obj':>4s} {'px':>7s} " + "".join(f"{m:>18s}" for m in METHODS))
    stems = sorted({k.split("/")[3] for k in RESULTS if k.startswith("e2e/real/")
                    and k.count("/") == 3})
    for stem in stems:
        info = next((RESULTS[f"e2e/real/{m}/{stem}"] for m in METHODS
                     if f"e2e/real/{m}/{stem}" in RESULTS), {})
        lines.append(f"  {stem:34s} {info.get('n_objects', 0):4d} {info.get('mask_px', 0):7d} "
                     + "".join(f"{_cell(f'e2e/real/{m}/{stem}'):>18s}" for m in METHODS))
    lines.append("")
    lines.append("End to end on synthetic boxes (read_frame + score_frame, plane estimated), "
                 "median (fastest) ms:")
    lines.append(f"  {'frame':24s} {'px':>8s} " + "".join(f"{m:>18s}" for m in METHODS))
    for k in sorted({"/".join(k.split("/")[3:5]) for k in RESULTS
                     if k.startswith("e2e/synthetic/")},
                    key=lambda s: (int(s.split("x")[0]), int(s.split("/")[1][:-3]))):
        size, n = k.split("/")
        names = [f"e2e/synthetic/{m}/{size}/{n}" for m in METHODS]
        px = next((RESULTS[x].get("mask_px") for x in names if x in RESULTS), 0)
        lines.append(f"  {size + ' ' + n:24s} {px:8d} " + "".join(f"{_cell(x):>18s}"
                                                                 for x in names))
    lines.append("")
    lines.append("Targets (issue 11), medians; verdict against the target:")

    def target(label, value, limit, unit="ms", at_least=False, best=None, note=""):
        if value is None:
            lines.append(f"  {label:58s} {'-':>9s}      target {'>=' if at_least else '<='} "
                         f"{_fmt(limit)}{unit}: not measured{note}")
            return
        ok = value >= limit if at_least else value <= limit
        verdict = "MET" if ok else (f"MISSED by {limit / value:.1f}x" if at_least
                                    else f"MISSED by {value / limit:.1f}x")
        lines.append(f"  {label:58s} {_fmt(value):>9s}{unit:4s} target "
                     f"{'>=' if at_least else '<='} {_fmt(limit)}{unit}  {verdict}"
                     + ("" if best is None else f"  (fastest {_fmt(best)}{unit})") + note)

    for m in METHODS:
        key = f"e2e/real/{m}/m2t2_real_00"
        target(f"{m}: m2t2_real_00 (12 objects) end to end", _get(key),
               TARGETS["real00_ms"][m], best=_get(key, "min_ms"))
        key1 = key + "/workers1"
        target(f"{m}: m2t2_real_00 end to end, workers=1", _get(key1),
               TARGETS["real00_ms"][m], best=_get(key1, "min_ms"))
    for m in METHODS:
        r = _ratio(_get(f"e2e/reference/{m}/paper_style"), _get(f"e2e/reference/{m}/ours"))
        target(f"{m}: paper-style / geosuction, reference object e2e", r,
               TARGETS["paper_ratio"][m], unit="x", at_least=True)
    r = _ratio(_get("peer/knn_default/real/ours_metric"), _get("peer/knn_default/real/open3d_radius"))
    target("default KNN normals / Open3D estimate_normals (same ball)", r,
           TARGETS["knn_vs_open3d"], unit="x")
    r = _ratio(_get("peer/knn_normals/real/ours"), _get("peer/knn_normals/real/open3d"))
    target("paper-preset k=30 KNN normals / Open3D KNN(30)", r, TARGETS["knn_vs_open3d"], unit="x")
    reads = {k: v for k, v in RESULTS.items() if k.startswith("read_frame_720p")}
    for k, v in sorted(reads.items()):
        target(f"{k} (test_bench_io)", v.get("median_ms"), TARGETS["read_720p_ms"],
               best=v.get("min_ms"))
    st = (RESULTS.get("e2e/real/sobel/m2t2_real_00") or {}).get("stages_ms", {})
    target("read_frame inside the e2e rounds, m2t2_real_00", st.get("read"),
           TARGETS["read_720p_ms"])
    target("support plane: estimate_approach, m2t2_real_00", _get("peer/support_plane/ours"),
           TARGETS["support_plane_ms"], best=_get("peer/support_plane/ours", "min_ms"))
    target("support plane: estimate_approach, 8 boxes 720p",
           _get("peer/support_plane/synthetic/ours"), TARGETS["support_plane_ms"],
           best=_get("peer/support_plane/synthetic/ours", "min_ms"))
    n = TARGET_12MP_OBJECTS
    for m in METHODS:
        key = f"e2e/synthetic/{m}/4000x3000/{n}obj"
        px = (RESULTS.get(key) or {}).get("mask_px")
        target(f"{m}: 12 MP, {n} boxes ({px} px) end to end", _get(key),
               TARGETS["12mp_sobel_ms"] if m == "sobel" else TARGETS["12mp_any_ms"],
               best=_get(key, "min_ms"))
    for k, v in sorted((k, v) for k, v in RESULTS.items() if k.startswith("memory/")):
        target(f"peak extra memory {k[len('memory/'):]} (RSS)", v.get("rss_peak_mb"),
               TARGETS["peak_memory_mb"], unit="MB")
    for m in METHODS:
        w = RESULTS.get(f"workers/{m}") or {}
        target(f"{m}: workers=2 speed-up over 1, 8 boxes 720p", w.get("speedup"),
               TARGETS["workers_speedup"], unit="x", at_least=True,
               note=("" if "speedup" not in w else
                     f"  [identical {w['identical']}; fastest rounds {w['speedup_of_minima']:.2f}x;"
                     f" CPU/wall {w['cpu_over_wall_workers2']:.2f}; GIL-free control "
                     f"{w.get('control_speedup', float('nan')):.2f}x, CPU/wall "
                     f"{w.get('control_cpu_over_wall', float('nan')):.2f}]"))
    for m in METHODS:
        lin = RESULTS.get(f"linearity/{m}")
        if lin:
            lines.append(f"  {m}: cost linear in masked pixels (approach given): {lin['text']}")
    lines.append("")
    lines.append("Whole process (hyperfine-style repeated subprocess runs), median (fastest) ms:")
    for k in ("process/python_bare", "process/import_geosuction"):
        lines.append(f"  {k[len('process/'):]:40s} {_cell(k):>18s}")
    imp = _get("process/import_geosuction")
    bare = _get("process/python_bare")
    if imp is not None and bare is not None:
        lines.append(f"  {'import geosuction alone (difference)':40s} {_fmt(imp - bare):>11s}")
    for m in METHODS:
        k = f"process/cli_score/{m}"
        lines.append(f"  {'geosuction score m2t2_real_00 --json, ' + m:40s} {_cell(k):>18s}")
    lines.append("")
    lines.append("One-shot path (issue 20; test_bench_oneshot.py), medians; verdict against the target:")
    floor = _get("oneshot/import_floor")
    warm = {m: _get(f"oneshot/cli/warm/{m}") for m in ("auto", "numpy", "numba")}
    for m in ("auto", "numpy", "numba"):
        lines.append(f"  {'score m2t2_real_00 --json, warm cache, GEOSUCTION_KERNELS=' + m:58s} "
                     f"{_cell(f'oneshot/cli/warm/{m}'):>18s}")
    for m in ("auto", "numba"):
        lines.append(f"  {'the same, empty numba cache, ' + m:58s} "
                     f"{_cell(f'oneshot/cli/cold/{m}'):>18s}")
    label = 'python -c "import numpy, scipy, cv2, click" (the floor)'
    lines.append(f"  {label:58s} {_cell('oneshot/import_floor'):>18s}")
    target("score, warm cache: default (auto) / numpy backend", _ratio(warm["auto"], warm["numpy"]),
           1.0, unit="x")
    target("score, empty cache: default (auto) / numpy backend (warm)",
           _ratio(_get("oneshot/cli/cold/auto"), warm["numpy"]), 1.0, unit="x")
    target("score, warm cache, default: / 2x the import floor",
           _ratio(warm["auto"], None if floor is None else 2.0 * floor), 1.0, unit="x")
    frames = {k: v for k, v in RESULTS.items() if k.startswith("oneshot/cli/frame/")}
    if frames:
        worst = max(frames.items(), key=lambda kv: kv[1]["ratio"])
        slower = sum(v["ratio"] > 1.0 for v in frames.values())
        target(f"score, every real frame ({len(frames)}): worst auto / numpy",
               None if worst[1].get("median_ms") is None else worst[1]["ratio"], 1.0, unit="x",
               note=f"  [{worst[0].split('/')[-1]}; {slower} frame(s) above 1.0]")
    for k in sorted(k for k in RESULTS if k.startswith("oneshot/first_call/")):
        v = RESULTS[k]
        _, _, method, mode = k.split("/")
        target(f"{method}, {mode}: first score_frame / later calls",
               None if v.get("median_ms") is None else v["ratio"], 1.5, unit="x",
               note=(f"  [first {v['first_ms']:.0f} ms, later {v['later_ms']:.0f} ms, "
                     f"kernels stage {v['kernels_stage_ms']}]"))
    lines.append("")
    comp = RESULTS.get("kernels/compile") or {}
    lines.append("Compiled kernels (geosuction.kernels, numba "
                 f"{comp.get('numba', '?')}): first use with an empty cache "
                 f"{_fmt(comp.get('compile_s'), ' s')} (compile), later processes "
                 f"{_fmt(comp.get('cached_load_s'), ' s')} (import numba + load the cache)")
    for m in METHODS:
        a_, b_ = _get(f"e2e/backend/{m}/numba"), _get(f"e2e/backend/{m}/numpy")
        same = None
        if f"e2e/backend/{m}/numba" in RESULTS and f"e2e/backend/{m}/numpy" in RESULTS:
            same = (RESULTS[f"e2e/backend/{m}/numba"].get("picks")
                    == RESULTS[f"e2e/backend/{m}/numpy"].get("picks"))
        lines.append(f"  {m:7s} m2t2_real_00 e2e: numba {_fmt(a_, ' ms'):>10s}  numpy reference "
                     f"{_fmt(b_, ' ms'):>10s}  speed-up {_fmt(_ratio(b_, a_), 'x')}"
                     f"  same picks: {same}")
    lines.append("")
    lines.append("Peers in the same run (median ms):")
    for m in METHODS:
        base, ours = _get(f"e2e/reference/{m}/paper_style"), _get(f"e2e/reference/{m}/ours")
        lines.append(f"  {m:7s} reference object e2e: paper-style {_fmt(base, ' ms'):>10s}  "
                     f"geosuction {_fmt(ours, ' ms'):>9s}  ratio {_fmt(_ratio(base, ours), 'x')}")
        base, ours = _get(f"reference/{m}/paper_style"), _get(f"reference/{m}/ours")
        if base is not None or ours is not None:
            lines.append(f"  {m:7s} reference object, approach given: paper-style "
                         f"{_fmt(base, ' ms'):>10s}  geosuction {_fmt(ours, ' ms'):>9s}  "
                         f"ratio {_fmt(_ratio(base, ours), 'x')}")
    for label, a_, b_ in (("default KNN normals (metric window) vs Open3D radius",
                           "peer/knn_default/real/ours_metric", "peer/knn_default/real/open3d_radius"),
                          ("k=30 KNN normals (exact) vs Open3D KNN(30), real",
                           "peer/knn_normals/real/ours", "peer/knn_normals/real/open3d"),
                          ("support plane vs Open3D segment_plane (same grid)",
                           "peer/support_plane/ours", "peer/support_plane/open3d_same_grid"),
                          ("support plane vs Open3D segment_plane (full cloud)",
                           "peer/support_plane/ours", "peer/support_plane/open3d_full_cloud")):
        lines.append(f"  {label:54s} {_fmt(_get(a_), ' ms'):>10s} vs {_fmt(_get(b_), ' ms'):>10s}"
                     f"  ratio {_fmt(_ratio(_get(a_), _get(b_)), 'x')}")
    st = {m: (RESULTS.get(f"e2e/real/{m}/m2t2_real_00/workers1") or {}).get("stages_ms", {})
          for m in METHODS}
    if any(st.values()):
        lines.append("")
        lines.append("Stage breakdown, m2t2_real_00, workers=1, medians (ms, summed over the "
                     "12 objects):")
        stages = ("read", "frame_approach", "backproject", "surface", "support", "flatness",
                  "cup_plane", "tilt", "footprint", "select", "frame_total")
        lines.append("  " + f"{'method':8s}" + "".join(f"{s_[:11]:>12s}" for s_ in stages))
        for m in METHODS:
            lines.append("  " + f"{m:8s}" + "".join(f"{st[m].get(s_, float('nan')):12.2f}"
                                                    for s_ in stages))
    lines.append("")
    lines.append("Approach given, one frame in memory (the issue-3 micro-benchmarks), median ms:")
    lines.append(f"  {'case':34s} {'sobel':>9s} {'knn':>9s} {'ransac':>9s}")
    for res in ("848x480", "1280x720"):
        for n_ in (1, 8):
            row = [_get(f"frame/{m}/{res}/{n_}obj/approach_given") for m in METHODS]
            lines.append(f"  {res + f' {n_} object(s)':34s} " + " ".join(f"{_fmt(v):>9s}"
                                                                       for v in row))
    if NOTES:
        lines.append("")
        lines.extend(NOTES)
    return lines


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    terminalreporter.section("geosuction performance summary")
    for line in summary_lines():
        terminalreporter.write_line(line)
