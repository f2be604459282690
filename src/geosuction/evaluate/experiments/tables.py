"""Text tables shaped like the paper's, with the paper's own numbers beside the simulated ones."""

from __future__ import annotations

import math

from ...methods import label as _label
from ..stats import Rate
from .common import ExperimentResult

__all__ = ["format_table"]


def _fmt_rate(d: dict | None, ci: bool = True) -> str:
    if d is None:  # no number (the paper did not run this method)
        return "-"
    if not d["n"]:
        return f"{d['k']}/{d['n']} (-)"
    text = str(Rate(d["k"], d["n"], d["ci95"][0], d["ci95"][1]))
    return text if ci else text.split(" [")[0]


def _grid(header: list[str], body: list[list[str]]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *body)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    out = [line, "-" * len(line)]
    out += ["  ".join(str(c).ljust(w) for c, w in zip(row, widths)) for row in body]
    return "\n".join(out)


def _num(x, fmt="{:.1f}") -> str:
    return "-" if x is None else fmt.format(x)


def _overrides(over: dict) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in over.items())


def _paper_time(r: dict) -> str:
    if r["paper_time_ms_mean"] is None:
        return "-"
    return f"{r['paper_time_ms_mean']} +/- {r['paper_time_ms_sd']}"


def _head(result: ExperimentResult) -> str:
    m = result.meta
    suite = f"suite={m['suite']}, " if "suite" in m else ""
    head = (f"{result.name} (synthetic, {suite}detection={m.get('detection')}, scale={m.get('scale')}, "
            f"seed={m.get('seed')})")
    if result.name == "clutter":
        head += f", method={m.get('method')}"
    if m.get("presets", ["default"]) != ["default"]:
        head += f", presets={','.join(m['presets'])}"
    if m.get("scoring_overrides"):
        head += "\nscoring overrides: " + _overrides(m["scoring_overrides"])
    for label, sm in m.get("scoring", {}).items():
        if sm.get("scoring_overrides"):
            head += f"\nscoring overrides ({label}): " + _overrides(sm["scoring_overrides"])
    if "seal_params" in m:
        sp, vp = m["seal_params"], m["vacuum_params"]
        head += (f"\njudge: lip compliance {1e3 * sp['max_ring_deviation_m']:.2g} mm, cup tilt "
                 f"{math.degrees(sp['max_tilt_rad']):.3g} deg, vacuum {vp['vacuum_kpa']:.3g} kPa "
                 f"(hold force {vp['vacuum_kpa'] * 1e3 * math.pi * (vp['cup_diameter_m'] / 2) ** 2:.3g} N)")
    return head


def _consistency(result: ExperimentResult) -> str:
    header = ["Lvl", "Method", "N", "SD (mm)", "max dev (mm)", "Time (ms)", "sealed",
              "| paper N", "SD (mm)", "Time (ms)"]
    body = [[str(r["level"]), r["method"], str(r["n"]), _num(r["sd_mm"]), _num(r["max_dev_mm"]),
             f"{_num(r['time_ms_mean'], '{:.0f}')} +/- {_num(r['time_ms_sd'], '{:.0f}')}",
             _fmt_rate(r["sealed"], ci=False), f"| {_num(r['paper_n'], '{}')}", _num(r["paper_sd_mm"]),
             _paper_time(r)] for r in result.rows]
    return "Table I: consistency (mean 3-D SD of the selected point) and scoring time\n" + _grid(header, body)


def _grasp(result: ExperimentResult) -> str:
    m = result.meta
    methods, labels = m["methods"], m["presets"]
    header = ["Lvl", "source"] + [_label(x) for x in methods]
    body = []
    for r in result.rows:
        first = str(r["level"])
        for label in labels:
            body.append([first, f"sim:{label}"] + [_fmt_rate(r["sim"][label][x]) for x in methods])
            first = ""
        if "robot" in r:
            body.append(["", "robot"] + [_fmt_rate(r["robot"].get(x)) for x in methods])
    text = ("Table II: single-object grasp success, successes/attempts (rate) [Wilson 95% CI]\n"
            "sim:<preset> = this simulator scored with geosuction.params.preset(<preset>)"
            + ("; robot = the paper's UR10e" if m.get("suite", "paper") == "paper" else "") + "\n")
    text += _grid(header, body)
    last = result.rows[-1]
    lines = []
    for label in labels:
        for x in methods:
            fails = last["failures"][label][x]
            if fails:
                lines.append(f"  {x}:{label}: " + ", ".join(f"{k} {v}" for k, v in fails.items()))
    if lines:
        text += "\nfailures (all levels):\n" + "\n".join(lines)
    text += "\nfallbacks (no point reached s_min), all levels: " + "; ".join(
        f"{label}: " + ", ".join(f"{x} {last['fallbacks'][label][x]}" for x in methods) for label in labels)
    if m.get("breakdown"):
        text += "\n\n" + _breakdown(m["breakdown"], methods, labels)
    return text


def _breakdown(rows: list[dict], methods, labels) -> str:
    header = ["condition", "bin"] + [f"{_label(x)}:{label}" for label in labels for x in methods]
    body, last = [], None
    for r in rows:
        body.append([r["condition"] if r["condition"] != last else "", r["bin"]]
                    + [_fmt_rate(r["sim"][label][x], ci=False) for label in labels for x in methods])
        last = r["condition"]
    return "Field conditions (all levels pooled): successes/attempts (rate)\n" + _grid(header, body)


def _clutter(result: ExperimentResult) -> str:
    header = ["Cartons", "source", "Sc.", "Det. recall", "Grasp/Det.", "E2E"]
    body = []
    for r in result.rows:
        label = r["group"] if r["group"] != "all" else f"all ({r['cartons']})"
        body.append([label, "sim", str(r["scenes"]), _fmt_rate(r["detection_recall"]),
                     _fmt_rate(r["conditional_success"]), _fmt_rate(r["retrieval"])])
        body.append(["", "paper", str(r["paper_scenes"]), f"{r['paper_recall_pct']}%",
                     f"{r['paper_conditional_pct']}%", f"{r['paper_retrieval_pct']}%"])
    text = "Table III: cluttered scenes\n" + _grid(header, body)
    if result.meta.get("failures"):
        text += "\nnot retrieved: " + ", ".join(f"{k} {v}" for k, v in result.meta["failures"].items())
    return text


_FORMATS = {"consistency": _consistency, "grasp": _grasp, "clutter": _clutter}


def format_table(result: ExperimentResult) -> str:
    """The result as a text table shaped like the paper's, the paper's numbers beside it."""
    if result.name not in _FORMATS:
        raise ValueError(f"unknown experiment {result.name!r}")
    return _head(result) + "\n" + _FORMATS[result.name](result)
