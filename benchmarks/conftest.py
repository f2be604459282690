"""Benchmark plumbing: machine/library record, result registry, end-of-run table.

Every benchmark calls :func:`record` after it ran; the terminal summary prints
the issue-20 goal table (:func:`issue20_rows`: every row of that issue's table
with value, goal, verdict and the same-run peer), the end-to-end medians,
every target of issue 11 with its measured value and verdict, and the peer /
baseline ratios. The same summary, and the issue-20 rows as data
(``"issue20"``), are stored in the ``--benchmark-json`` file under
``"geosuction"``.
"""

from __future__ import annotations

import math
import os
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _registry import NOTES, RESULTS  # noqa: E402

# A whole process is timed as an installed package runs: from its bytecode cache.
# Some machines (this project's VM among them) set PYTHONDONTWRITEBYTECODE=1, which
# makes every timed subprocess compile geosuction's modules from source again
# (0.3-0.5 s a process: cProfile's `compile` under `import geosuction.cli.score`),
# while numpy, scipy and cv2 (the import floor) load their pip-installed .pyc files.
# The first (warm-up) round writes the cache.
if os.environ.pop("PYTHONDONTWRITEBYTECODE", None) is not None:
    sys.dont_write_bytecode = False
    NOTES.append("PYTHONDONTWRITEBYTECODE was set: unset for this run, so subprocesses "
                 "import geosuction from its bytecode cache as an installed package does")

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

#: The goal column of issue 20's table (ratios are peers in the same run; ms / s absolute).
ISSUE20 = {
    "cli_over_numpy": 1.0,  # whole process, default backend / numpy backend, at most
    "cli_over_floor": 2.0,  # whole process / `python -c "import numpy, scipy, cv2, click"`
    "first_over_second": 1.5,  # first score_frame of a process / the later ones, at most
    "compile_s": 5.0,  # first run after install: compile, at most (or none)
    "reference_ratio": {"sobel": 30.0, "knn": 10.0, "ransac": 30.0},  # paper-style / ours
    "frame_ratio": {"sobel": 100.0, "knn": 20.0, "ransac": 45.0},  # 12-object frame
    "frame_ms": {"sobel": 15.0, "knn": 60.0, "ransac": 200.0},  # the same, absolute
    "12mp_s": {"sobel": 0.5, "knn": 5.0, "ransac": 5.0},  # 12 MP, 8 boxes
    "workers_vs_control": 0.95,  # (2-worker speed-up) / (GIL-free control's), at least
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
                                 "issue20": issue20_rows(), "issue20_goals": ISSUE20,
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


def _verdict(value, limit, at_least=False) -> str:
    if value is None:
        return "not measured"
    ok = value >= limit if at_least else value <= limit
    if ok:
        return "MET"
    return f"MISSED by {limit / value:.2f}x" if at_least else f"MISSED by {value / limit:.2f}x"


def _num(x, unit) -> str:
    if x is None:
        return "-"
    if unit == "s":
        return f"{x:.2f} s"
    if unit == "x":
        return f"{x:.2f}x"
    return f"{x:.1f} ms" if abs(x) < 100 else f"{x:.0f} ms"


def issue20_rows() -> list[dict]:
    """Every row of issue 20's table: measured value, goal, verdict, peer in the same run.

    Each entry: ``row`` (the issue's measure), ``measure`` (what was timed), ``value``
    and ``unit``, ``goal`` (text), ``limit`` and ``at_least``, ``verdict`` ("MET",
    "MISSED by N x", "not measured") and ``peer`` (the same-run figure a ratio is
    taken against, text). Values are medians; None when not run or timings disabled.
    """
    g = ISSUE20
    rows: list[dict] = []

    def add(row, measure, value, unit, limit, at_least=False, peer="", goal=None, shown=None):
        if unit == "":  # a yes/no row
            verdict = "not measured" if value is None else ("MET" if value else "MISSED")
            shown = shown or ("-" if value is None else ("yes" if value else "no"))
        else:
            verdict = _verdict(value, limit, at_least)
        rows.append({"row": row, "measure": measure, "value": value, "unit": unit,
                     "limit": limit, "at_least": at_least,
                     "goal": goal or f"{'>=' if at_least else '<='} {_num(limit, unit)}",
                     "verdict": verdict, "peer": peer,
                     "shown": shown or _num(value, unit)})

    # 1. the whole process
    row = "1. whole-process `geosuction score m2t2_real_00.npz --json`"
    warm = {m: _get(f"oneshot/cli/warm/{m}") for m in ("auto", "numpy", "numba")}
    floor = _get("oneshot/import_floor")
    add(row, "warm cache, default (auto) / numpy backend", _ratio(warm["auto"], warm["numpy"]),
        "x", g["cli_over_numpy"], goal="<= 1.00x (never slower)",
        peer=f"auto {_num(warm['auto'], 'ms')}, numpy {_num(warm['numpy'], 'ms')}")
    il = RESULTS.get("oneshot/cli/warm_interleaved") or {}
    il_timed = il.get("median_ms") is not None
    add(row, "warm cache, rounds interleaved: default / numpy backend",
        il.get("ratio") if il_timed else None, "x", g["cli_over_numpy"],
        goal="<= 1.00x (never slower)",
        peer=(f"auto {_num(il['auto_ms'], 'ms')}, numpy {_num(il['numpy_ms'], 'ms')}, numba "
              f"{_num(il['numba_ms'], 'ms')}; {il['rounds']} rounds") if il_timed else "")
    cold = _get("oneshot/cli/cold/auto")
    add(row, "empty numba cache, default / numpy backend (warm)", _ratio(cold, warm["numpy"]),
        "x", g["cli_over_numpy"], goal="<= 1.00x (never slower)",
        peer=f"auto cold {_num(cold, 'ms')}, numpy {_num(warm['numpy'], 'ms')}")
    frames = {k: v for k, v in RESULTS.items() if k.startswith("oneshot/cli/frame/")}
    if frames:
        worst_k, worst = max(frames.items(), key=lambda kv: kv[1]["ratio"])
        timed = worst.get("median_ms") is not None
        add(row, f"every real frame ({len(frames)}), worst default / numpy",
            worst["ratio"] if timed else None, "x", g["cli_over_numpy"],
            goal="<= 1.00x (never slower)",
            peer=(f"{worst_k.split('/')[-1]}: auto {_num(worst['auto_ms'], 'ms')}, numpy "
                  f"{_num(worst['numpy_ms'], 'ms')}; {sum(v['ratio'] > 1 for v in frames.values())}"
                  f" of {len(frames)} above 1.00x") if timed else "")
        ratios = [v["ratio"] for v in frames.values()]
        add(row, f"every real frame ({len(frames)}), geometric mean default / numpy",
            float(math.exp(sum(math.log(x) for x in ratios) / len(ratios))) if timed else None,
            "x", g["cli_over_numpy"], goal="<= 1.00x (never slower)",
            peer=(f"per frame {min(ratios):.2f}-{max(ratios):.2f}x, 3 interleaved rounds each"
                  if timed else ""))
    else:
        add(row, "every real frame, worst default / numpy", None, "x", g["cli_over_numpy"])
    add(row, "warm cache, default / the import floor", _ratio(warm["auto"], floor), "x",
        g["cli_over_floor"], peer=f"floor `import numpy, scipy, cv2, click` {_num(floor, 'ms')}")

    # 2. the first call in a process
    row = "2. first `score_frame` in a fresh process"
    for method in ("sobel", "ransac"):
        for mode in ("auto", "numba"):
            v = RESULTS.get(f"oneshot/first_call/{method}/{mode}") or {}
            timed = v.get("median_ms") is not None
            add(row, f"{method}, {mode}{' (default)' if mode == 'auto' else ''}: first / later",
                v.get("ratio") if timed else None, "x", g["first_over_second"],
                peer=(f"first {_num(v['first_ms'], 'ms')}, later {_num(v['later_ms'], 'ms')}; "
                      "kernels stage of the first call "
                      + "/".join(f"{x:.0f}" for x in v.get("kernels_stage_ms") or [] if x is not None)
                      + " ms") if timed else "")
    for mode in ("auto", "numba"):
        p = RESULTS.get(f"oneshot/profile/{mode}")
        named = None if p is None else float(bool(p.get("stages")))
        add(row, f"`--profile` names the loading as its own stage ({mode})", named, "",
            1.0, at_least=True, goal="a kernels[...] stage",
            peer="" if p is None else ", ".join(f"{s_}={ms:.0f} ms" for s_, ms in
                                                 zip(p["stages"], p["loading_ms"])) or
            "no kernels stage in the line")

    # 3. the first run after install
    row = "3. first run after install: compile"
    c = RESULTS.get("oneshot/cli/cold/auto") or {}
    compiled = c.get("compiled")
    extra = None
    if cold is not None and warm["auto"] is not None:
        extra = (cold - warm["auto"]) / 1e3
    none = compiled is not None and not compiled
    add(row, "default command, empty cache: compile (extra over warm)", 0.0 if none else extra,
        "s", g["compile_s"], goal="<= 5 s, or none", shown="none" if none else None,
        peer=("" if compiled is None else
              ("compiled none" if none else f"compiled {', '.join(compiled)}")
              + ("" if extra is None else f"; cold - warm = {extra:+.2f} s")))
    comp = RESULTS.get("kernels/compile") or {}
    add(row, "every kernel (GEOSUCTION_KERNELS=numba, a frame over the break-even)",
        comp.get("compile_s"), "s", g["compile_s"], goal="<= 5 s, or none",
        peer=("" if not comp else f"later processes load them in "
              f"{comp.get('cached_load_s', float('nan')):.2f} s (numba {comp.get('numba')})"))
    cn = _get("oneshot/cli/cold/numba")
    add(row, "`score --json`, GEOSUCTION_KERNELS=numba, empty cache: cold - warm",
        None if cn is None or warm["numba"] is None else (cn - warm["numba"]) / 1e3, "s",
        g["compile_s"], goal="<= 5 s, or none",
        peer=f"cold {_num(cn, 'ms')}, warm {_num(warm['numba'], 'ms')}")

    # 4. one real object against the authors' scorers
    row = "4. one real object (m2t2_real_00 object 1) end to end vs the paper-style scorer"
    for m in METHODS:
        base, ours = _get(f"e2e/reference/{m}/paper_style"), _get(f"e2e/reference/{m}/ours")
        px = (RESULTS.get(f"e2e/reference/{m}/ours") or {}).get("mask_px")
        add(row, f"{m}: paper-style / geosuction" + (f" ({px} px)" if px else ""),
            _ratio(base, ours), "x",
            g["reference_ratio"][m], at_least=True,
            peer=f"paper-style {_num(base, 'ms')}, geosuction {_num(ours, 'ms')}")

    # 5. the whole 12-object frame against the authors' scorers
    row = ("5. whole 12-object m2t2_real_00 end to end vs the paper-style scorer (the default "
           "kernels setting, and the compiled kernels forced)")
    for m in METHODS:
        base = _get(f"e2e/real/{m}/m2t2_real_00/paper_style")
        ours = _get(f"e2e/real/{m}/m2t2_real_00")
        add(row, f"{m}: paper-style / geosuction (default workers)", _ratio(base, ours), "x",
            g["frame_ratio"][m], at_least=True,
            peer=f"paper-style {_num(base, 'ms')}, geosuction {_num(ours, 'ms')}")
        add(row, f"{m}: geosuction, absolute", ours, "ms", g["frame_ms"][m],
            peer=f"workers=1 {_num(_get(f'e2e/real/{m}/m2t2_real_00/workers1'), 'ms')}")
        nb = _get(f"e2e/backend/{m}/numba")
        add(row, f"{m}: paper-style / geosuction, GEOSUCTION_KERNELS=numba", _ratio(base, nb),
            "x", g["frame_ratio"][m], at_least=True,
            peer=f"geosuction numba {_num(nb, 'ms')}, numpy backend "
                 f"{_num(_get(f'e2e/backend/{m}/numpy'), 'ms')}")

    # 6. 12 MP
    row = (f"6. 12 MP frame ({TARGET_12MP_OBJECTS} boxes), read + score end to end: "
           "Sobel < 0.5 s, every method < 5 s")
    for m in METHODS:
        key = f"e2e/synthetic/{m}/4000x3000/{TARGET_12MP_OBJECTS}obj"
        px = (RESULTS.get(key) or {}).get("mask_px")
        sec = None if _get(key) is None else _get(key) / 1e3
        add(row, m + (f" ({px} px)" if px else ""), sec, "s", g["12mp_s"][m],
            peer=f"fastest round {_num(_get(key, 'min_ms'), 'ms')}")

    # 7. workers
    row = "7. workers=2 / workers=1 on the 8-box 720p frame vs the GIL-free control"
    for m in METHODS:
        w = RESULTS.get(f"workers/{m}") or {}
        sp, ctl = w.get("speedup"), w.get("control_speedup")
        add(row, f"{m}: speed-up / control's speed-up", _ratio(sp, ctl), "x",
            g["workers_vs_control"], at_least=True, goal=">= 0.95x (within 5 %)",
            peer="" if sp is None else (f"speed-up {sp:.2f}x, control {ctl:.2f}x, CPU/wall "
                                        f"{w['cpu_over_wall_workers2']:.2f}, identical "
                                        f"{w['identical']}"))
    return rows


def issue20_lines() -> list[str]:
    """The issue-20 goal table as printed at the end of the run."""
    out = ["Issue 20 goal table (medians of this run; peers measured in the same run):"]
    row = None
    for r in issue20_rows():
        if r["row"] != row:
            row = r["row"]
            out.append(f"  {row}")
        out.append(f"    {r['measure']:68s} {r['shown']:>9s}  goal {r['goal']:26s} "
                   f"{r['verdict']:16s}" + (f"  [{r['peer']}]" if r["peer"] else ""))
    return out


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
    lines.extend(issue20_lines())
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
