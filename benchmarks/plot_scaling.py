"""Plot the scaling sweep and print the summary tables from a benchmark JSON.

Usage::

    python benchmarks/plot_scaling.py BENCHMARK.json [OUT.png]

Reads the file written by ``pytest benchmarks/ --benchmark-json=BENCHMARK.json``
and draws time versus masked pixels per method (log-log, with the fitted
linear model), then prints the issue-20 goal table, the machine record and
the summary in Markdown for ``docs/performance.md``. Needs matplotlib.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def load(path: Path) -> dict:
    data = json.loads(path.read_text())
    if "geosuction" not in data:
        raise SystemExit(f"{path}: no 'geosuction' section (not written by benchmarks/conftest.py)")
    return data


def plot(data: dict, out: Path) -> None:
    """Two panels: end to end on synthetic frames (all sizes and object counts) and the
    one-box sweep with the approach given, time versus masked pixels, log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    results = data["geosuction"]["results"]
    fig, (ax_e, ax_s) = plt.subplots(1, 2, figsize=(12, 4.8), dpi=120)
    colours = {"sobel": "tab:blue", "knn": "tab:orange", "ransac": "tab:green"}
    markers = {"848x480": "s", "1280x720": "o", "4000x3000": "^"}
    for method, colour in colours.items():
        pts = []
        for k, v in results.items():
            parts = k.split("/")
            if k.startswith(f"e2e/synthetic/{method}/") and v.get("median_ms") is not None:
                pts.append((v["mask_px"], v["median_ms"], parts[3]))
        pts.sort()
        for size, mk in markers.items():  # 1, 8, 32 boxes of one resolution joined
            sel = [(x, y) for x, y, s_ in pts if s_ == size]
            if sel:
                ax_e.loglog(*zip(*sel), "-" + mk, color=colour, alpha=0.8, ms=6,
                            label=method if size == "1280x720" else None)
        pts = sorted((v["mask_px"], v["median_ms"]) for k, v in results.items()
                     if k.startswith(f"scaling/{method}/") and v.get("median_ms") is not None)
        if not pts:
            continue
        x, y = np.array(pts, dtype=float).T
        ax_s.loglog(x, y, "o-", color=colour, label=method)
        lin = results.get(f"linearity/{method}")
        if lin:
            xs = np.geomspace(x.min(), x.max(), 50)
            ax_s.loglog(xs, lin["intercept_ms"] + lin["slope_us_per_px"] * 1e-3 * xs, ":",
                        color=colour, alpha=0.7,
                        label=f"{method} fit: {lin['slope_us_per_px']:.2f} us/px, "
                              f"R$^2$={lin['r2']:.3f}")
    for size, mk in markers.items():
        ax_e.loglog([], [], mk, color="grey", label=size)
    targets = data["geosuction"].get("targets", {})
    if "12mp_sobel_ms" in targets:
        ax_e.axhline(targets["12mp_sobel_ms"], color="tab:blue", ls="--", lw=0.8)
        ax_e.axhline(targets["12mp_any_ms"], color="grey", ls="--", lw=0.8)
        ax_e.text(ax_e.get_xlim()[0] * 1.1, targets["12mp_sobel_ms"] * 1.08,
                  "12 MP targets: Sobel 0.5 s, any method 5 s", fontsize=7)
    ax_e.set_xlabel("masked pixels (1, 8, 32 boxes of one resolution joined)")
    ax_e.set_ylabel("read_frame + score_frame median (ms)")
    ax_e.set_title("end to end, support plane estimated", fontsize=10)
    ax_s.set_xlabel("masked pixels (one box, 1280x720 frame)")
    ax_s.set_ylabel("score_frame median (ms)")
    ax_s.set_title("one box, approach given", fontsize=10)
    machine = data.get("machine_info", {}).get("geosuction", {})
    load_avg = machine.get("load_average_at_start")
    end = data["geosuction"].get("load_average_at_end")
    fig.suptitle("geosuction time vs masked pixels"
                 + (f" (load average {load_avg[0]:.1f} at start, {end[0]:.1f} at end, "
                    f"{machine.get('logical_cpus')} CPUs)" if load_avg and end else ""),
                 fontsize=10)
    for ax in (ax_e, ax_s):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp)
    tmp.replace(out)
    print(f"wrote {out}")


def markdown(data: dict) -> str:
    g = data["geosuction"]
    m = data.get("machine_info", {})
    mi = m.get("geosuction", {})
    libs = mi.get("libraries", {})
    pools = libs.get("threadpools")
    blas = ", ".join(f"{p.get('internal_api')} {p.get('version')} ({p.get('architecture')}, "
                     f"{p.get('num_threads')} threads)" for p in pools) if isinstance(pools, list) \
        else str(pools)
    lines = [
        f"- CPU: {mi.get('cpu_model')} ({mi.get('logical_cpus')} logical CPUs), "
        f"Python {libs.get('python')}, {m.get('system', '')} {m.get('release', '')}",
        f"- numpy {libs.get('numpy')}, scipy {libs.get('scipy')}, opencv {libs.get('cv2')}, "
        f"open3d {libs.get('open3d')}, pytest-benchmark {libs.get('pytest_benchmark')}",
        f"- BLAS: {blas}; env {mi.get('env')}",
        f"- load average at start {mi.get('load_average_at_start')}, at end "
        f"{g.get('load_average_at_end')} (a shared 2-core machine)",
        f"- run: {data.get('datetime')}, commit {data.get('commit_info', {}).get('id', '?')[:10]}"
        f"{' (dirty)' if data.get('commit_info', {}).get('dirty') else ''}",
        "",
        "```",
        *g["summary"],
        "```",
    ]
    return "\n".join(lines)


def issue20_markdown(data: dict) -> str:
    """The issue-20 goal table of the run as Markdown (from ``"geosuction"`` -> ``"issue20"``)."""
    rows = data["geosuction"].get("issue20")
    if not rows:
        return "(no issue-20 rows in this JSON: written before benchmarks/conftest.py had them)"
    out = ["| goal (issue 20) | measured | value | goal | verdict | peer, same run |",
           "|---|---|---|---|---|---|"]
    last = None
    for r in rows:
        head = r["row"] if r["row"] != last else ""
        last = r["row"]
        verdict = r["verdict"] if r["verdict"] == "MET" else f"**{r['verdict']}**"
        out.append(f"| {head} | {r['measure']} | {r['shown']} | {r['goal']} | {verdict} | "
                   f"{r['peer']} |")
    return "\n".join(out)


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    src = Path(argv[1])
    out = Path(argv[2]) if len(argv) > 2 else Path("docs/figures/performance/scaling.png")
    data = load(src)
    plot(data, out)
    print(issue20_markdown(data))
    print()
    print(markdown(data))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
