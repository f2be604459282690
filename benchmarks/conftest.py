"""Benchmark plumbing: machine/library record, result registry, end-of-run table.

Every benchmark calls :func:`record` after it ran; the terminal summary prints
the medians, the targets of issue 3 and the peer / baseline ratios, and the
same summary is stored in the ``--benchmark-json`` file under ``"geosuction"``.
"""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _registry import NOTES, RESULTS  # noqa: E402

#: The targets of issue 3 (milliseconds, ratios, megabytes).
TARGETS = {
    "sobel_1obj_720p_ms": 5.0,
    "knn_1obj_720p_ms": 16.0,
    "ransac_1obj_720p_ms": 60.0,
    "knn_normals_vs_open3d": 1.0,
    "sobel_8obj_720p_ms": 40.0,
    "peak_memory_mb": 400.0,
}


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


def _get(name: str):
    r = RESULTS.get(name)
    return None if r is None else r.get("median_ms")


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def _fmt(x, unit=""):
    return "-" if x is None else (f"{x:.2f}{unit}" if x < 100 else f"{x:.0f}{unit}")


def summary_lines() -> list[str]:
    lines = []
    if not RESULTS:
        return ["(no benchmark results recorded)"]
    disabled = all(r.get("median_ms") is None for r in RESULTS.values())
    if disabled:
        lines.append("benchmarks were disabled (--benchmark-disable): smoke run, no timings")
    lines.append("Per-frame medians (ms), synthetic boxes on a table, approach given:")
    lines.append(f"  {'case':34s} {'sobel':>9s} {'knn':>9s} {'ransac':>9s}")
    for res in ("848x480", "1280x720"):
        for n in (1, 8):
            row = [_get(f"frame/{m}/{res}/{n}obj/approach_given") for m in ("sobel", "knn",
                                                                              "ransac")]
            lines.append(f"  {res + f' {n} object(s)':34s} " + " ".join(f"{_fmt(v):>9s}"
                                                                      for v in row))
    lines.append("")
    lines.append("Targets (issue 3):")

    def target(label, value, limit, unit="ms", lower_is_better=True, best=None):
        if value is None:
            lines.append(f"  {label:52s} {'-':>10s}  (target <= {limit}{unit}; not measured)")
            return
        ok = value <= limit if lower_is_better else value >= limit
        lines.append(f"  {label:52s} {_fmt(value):>10s}{unit:3s} target <= {limit}{unit}  "
                     f"{'MET' if ok else f'MISSED by {value / limit:.1f}x'}"
                     + ("" if best is None else f"  (min {_fmt(best)}{unit})"))

    def _min(name):
        r = RESULTS.get(name)
        return None if r is None else r.get("min_ms")

    for m in ("sobel", "knn", "ransac"):
        key = f"frame/{m}/1280x720/1obj/approach_given"
        target(f"{m}, 1 object ~15k px, 1280x720 (synthetic)", _get(key),
               TARGETS[f"{m}_1obj_720p_ms"], best=_min(key))
        key = f"reference/{m}/ours"
        target(f"{m}, m2t2_real_00 object 1 (15.7k px, real)", _get(key),
               TARGETS[f"{m}_1obj_720p_ms"], best=_min(key))
    target("knn window (approximation), m2t2_real_00 obj 1", _get("reference/knn/ours_window"),
           TARGETS["knn_1obj_720p_ms"], best=_min("reference/knn/ours_window"))
    target("ransac stride 2 (approximation), m2t2_real_00 obj 1",
           _get("reference/ransac/ours_stride2"), TARGETS["ransac_1obj_720p_ms"],
           best=_min("reference/ransac/ours_stride2"))
    key = "frame/sobel/1280x720/8obj/approach_estimated"
    target("sobel, 8 objects, 1280x720, approach estimated", _get(key),
           TARGETS["sobel_8obj_720p_ms"], best=_min(key))
    for label, key in (("KNN normals / Open3D estimate_normals (synthetic)", "synthetic"),
                       ("KNN normals / Open3D estimate_normals (m2t2 obj 1)", "real")):
        r = _ratio(_get(f"peer/knn_normals/{key}/ours"), _get(f"peer/knn_normals/{key}/open3d"))
        target(label, r, TARGETS["knn_normals_vs_open3d"], unit="x")
    for label, key in (("KNN 'window' normals / Open3D (synthetic)", "synthetic"),
                       ("KNN 'window' normals / Open3D (m2t2 obj 1)", "real")):
        r = _ratio(_get(f"peer/knn_normals/{key}/ours_window"),
                   _get(f"peer/knn_normals/{key}/open3d"))
        target(label, r, TARGETS["knn_normals_vs_open3d"], unit="x")
    mem = [(k, v) for k, v in RESULTS.items() if k.startswith("memory/")]
    for k, v in mem:
        target(f"peak additional memory {k[len('memory/'):]} (RSS)", v.get("rss_peak_mb"),
               TARGETS["peak_memory_mb"], unit="MB")
        lines[-1] += f"  [tracemalloc peak {v.get('tracemalloc_peak_mb', float('nan')):.1f} MB]"
    lines.append("")
    lines.append("Speed-up over the paper-style baseline (same object, same run):")
    for m in ("sobel", "knn", "ransac"):
        base, ours = _get(f"reference/{m}/paper_style"), _get(f"reference/{m}/ours")
        r = _ratio(base, ours)
        lines.append(f"  {m:7s} paper-style {_fmt(base, ' ms'):>10s}  geosuction "
                     f"{_fmt(ours, ' ms'):>9s}  ratio {_fmt(r, 'x'):>8s}  "
                     f"(issue asks ~{ {'sobel': 30, 'knn': 10, 'ransac': 30}[m]}x)")
    lines.append("")
    lines.append("Support plane:")
    ours = _get("peer/support_plane/ours")
    for k in ("open3d_same_grid", "open3d_full_cloud"):
        o = _get(f"peer/support_plane/{k}")
        lines.append(f"  geosuction {_fmt(ours, ' ms')} vs Open3D segment_plane ({k}) "
                     f"{_fmt(o, ' ms')}: ratio {_fmt(_ratio(ours, o), 'x')}")
    lin = [(k, v) for k, v in RESULTS.items() if k.startswith("linearity/")]
    if lin:
        lines.append("")
        lines.append("Scaling (time vs masked pixels, 1k..200k, 1280x720):")
        for k, v in lin:
            lines.append(f"  {k[len('linearity/'):]:7s} {v['text']}")
    if NOTES:
        lines.append("")
        lines.extend(NOTES)
    return lines


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    terminalreporter.section("geosuction performance summary")
    for line in summary_lines():
        terminalreporter.write_line(line)
