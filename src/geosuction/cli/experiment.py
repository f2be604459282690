"""``geosuction experiment consistency|grasp|clutter`` and ``geosuction export``.

Thin commands: parse, call one library function, print. Tables go to stdout
(``--json`` for machine output), the progress bar and diagnostics to stderr.
Exit codes: 0 done, 1 ran but produced nothing (export: no grasp in any
frame), 2 bad input or a missing extra (one line on stderr).
"""

from __future__ import annotations

import csv
import io
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

__all__ = ["experiment", "export"]

_METHODS = ("knn", "sobel", "ransac")


def _fail(message: str) -> None:
    click.echo(f"error: {message}", err=True)
    sys.exit(2)


def _flatten(d: dict, prefix: str = "") -> dict:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            if set(v) >= {"k", "n", "rate", "ci95"}:
                out[f"{key}_k"], out[f"{key}_n"], out[f"{key}_rate"] = v["k"], v["n"], v["rate"]
                ci = v["ci95"] or [None, None]
                out[f"{key}_ci_low"], out[f"{key}_ci_high"] = ci
            else:
                out.update(_flatten(v, f"{key}_"))
        elif isinstance(v, (list, tuple)):
            continue  # long arrays stay in the JSON
        else:
            out[key] = v
    return out


def _csv_bytes(rows: list[dict]) -> bytes:
    flat = [_flatten(r) for r in rows]
    fields: list[str] = []
    for r in flat:
        fields += [k for k in r if k not in fields]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(flat)
    return buf.getvalue().encode()


def _write_outputs(result, out: Path, table: str) -> list[Path]:
    from ..evaluate.plots import plot_result
    from ..io import write_bytes, write_json

    out.mkdir(parents=True, exist_ok=True)
    stem = f"{result.name}_{result.meta['detection']}"
    paths = [
        write_bytes(out / f"{stem}.csv", _csv_bytes(result.rows)),
        write_bytes(out / f"{stem}_records.csv", _csv_bytes(result.records)),
        write_json(out / f"{stem}.json", _json_ready(result.to_dict())),
        write_bytes(out / f"{stem}.txt", (table + "\n").encode()),
        plot_result(result, out / f"{stem}.png"),
    ]
    return paths


def _json_ready(obj: Any) -> Any:
    """Replace NaN/inf by None and numpy scalars by Python ones, recursively."""
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


class _Bar:
    """A click progress bar on stderr, opened on the first report (when the total is known)."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled = label, enabled
        self.bar = None
        self.done = 0

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            self.bar = click.progressbar(length=max(total, 1), label=self.label, file=sys.stderr,
                                         show_eta=True, show_pos=True)
            self.bar.__enter__()
        if done > self.done:
            self.bar.update(done - self.done)
            self.done = done

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


def _run(name: str, runner: Callable, kwargs: dict, out: Path | None, as_json: bool, progress: bool) -> None:
    from ..evaluate.experiments import format_table

    bar = _Bar(name, progress)
    try:
        result = runner(**kwargs, progress=bar)
    except ValueError as exc:
        bar.close()
        _fail(str(exc).splitlines()[0])
    except ImportError as exc:
        bar.close()
        _fail(str(exc).splitlines()[0])
    finally:
        bar.close()
    table = format_table(result)
    if as_json:
        click.echo(json.dumps(_json_ready({"name": result.name, "meta": result.meta, "rows": result.rows}),
                              indent=2))
    else:
        click.echo(table)
    click.echo(f"{name}: {result.meta['runtime_s']} s", err=True)
    if out is not None:
        for p in _write_outputs(result, out, table):
            click.echo(f"wrote {p}", err=True)


_common = [
    click.option("--scale", type=click.FloatRange(min=0.0, min_open=True, max=1.0), default=1.0,
                 show_default=True, help="Fraction of the paper's size (e.g. 0.05 for a quick run)."),
    click.option("--detection", type=click.Choice(["gt", "offline"]), default="gt", show_default=True,
                 help="Ground-truth masks, or the offline depth segmenter."),
    click.option("--seed", type=int, default=0, show_default=True, help="Everything is a function of it."),
    click.option("--resolution", type=click.Choice(["848x480", "1280x720"]), default="848x480",
                 show_default=True, help="Camera resolution (D455 depth modes)."),
    click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=None,
                 help="Directory for <name>_<detection>.csv/.json/.txt/.png and _records.csv."),
    click.option("--param", "param", multiple=True, metavar="KEY=VALUE",
                 help="Override a scoring parameter (repeatable), e.g. sigma_tol=0.2 or cup_diameter_mm=20."),
    click.option("--json", "as_json", is_flag=True, help="Print JSON (meta and rows) instead of the table."),
    click.option("--progress/--no-progress", default=True, show_default=True, help="Progress bar on stderr."),
]


def _with_common(f):
    for opt in reversed(_common):
        f = opt(f)
    return f


_judge = [
    click.option("--lip-compliance-mm", type=click.FloatRange(min=0.0, min_open=True), default=None,
                 help="Seal model: largest lip deviation from a plane (default 1.0 mm)."),
    click.option("--cup-tilt-deg", type=click.FloatRange(min=0.0, min_open=True, max=90.0), default=None,
                 help="Seal model: largest tilt of the surface from the approach (default 25)."),
    click.option("--vacuum-kpa", type=click.FloatRange(min=0.0, min_open=True, max=101.0), default=None,
                 help="Wrench model: vacuum at the cup below atmospheric (default 60 kPa)."),
]


def _with_judge(f):
    for opt in reversed(_judge):
        f = opt(f)
    return f


def _scoring_params(pairs: tuple[str, ...]):
    """ScoringParams from KEY=VALUE pairs (None when there are none); bad input exits 2."""
    if not pairs:
        return None
    from ..params import params_from_mapping

    values: dict = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            _fail(f"--param must be KEY=VALUE, got {pair!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        values[key.strip()] = value
    try:
        return params_from_mapping(values)
    except ValueError as exc:
        _fail(str(exc).splitlines()[0])


def _res(text: str) -> tuple[int, int]:
    w, h = text.split("x")
    return int(w), int(h)


def _judge_params(lip_compliance_mm, cup_tilt_deg, vacuum_kpa) -> dict:
    """SealParams / VacuumParams from the CLI's user units (None keeps the defaults)."""
    import math

    from ..evaluate.seal import SealParams
    from ..evaluate.wrench import VacuumParams

    seal: dict = {}
    if lip_compliance_mm is not None:
        seal["max_ring_deviation_m"] = lip_compliance_mm * 1e-3
    if cup_tilt_deg is not None:
        seal["max_tilt_rad"] = math.radians(cup_tilt_deg)
    out: dict = {}
    if seal:
        out["seal"] = SealParams(**seal)
    if vacuum_kpa is not None:
        out["vacuum"] = VacuumParams(vacuum_kpa=vacuum_kpa)
    return out


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def experiment() -> None:
    """Run the paper's experiments on synthetic scenes (needs the 'sim' extra).

    Each prints a table shaped like the paper's (Tables I-III) with the paper's
    own robot numbers beside it. The synthetic numbers come from a seal and
    wrench model on clean meshes, not from a robot: see docs/evaluation.md.
    """


@experiment.command("consistency")
@click.option("--method", "methods", type=click.Choice(_METHODS), multiple=True,
              help="Scoring method (repeat; default all three).")
@click.option("--frames", type=click.IntRange(min=2), default=15, show_default=True,
              help="Noisy frames per trial.")
@_with_common
def consistency_cmd(methods, frames, scale, detection, seed, resolution, out, param, as_json,
                    progress) -> None:
    """Table I: spread of the selected point over repeated noisy frames, and scoring time."""
    from ..evaluate.experiments import run_consistency

    _run("consistency", run_consistency,
         dict(scale=scale, methods=methods or _METHODS, detection=detection, frames=frames, seed=seed,
              resolution=_res(resolution), params=_scoring_params(param)),
         out, as_json, progress)


@experiment.command("grasp")
@click.option("--method", "methods", type=click.Choice(_METHODS), multiple=True,
              help="Scoring method (repeat; default all three).")
@_with_judge
@_with_common
def grasp_cmd(methods, scale, detection, seed, resolution, out, param, as_json, progress, lip_compliance_mm,
              cup_tilt_deg, vacuum_kpa) -> None:
    """Table II: single-object grasp success per method and deformation level."""
    from ..evaluate.experiments import run_grasp

    kwargs = {"scale": scale, "methods": methods or _METHODS, "detection": detection, "seed": seed,
              "resolution": _res(resolution), "params": _scoring_params(param),
              **_judge_params(lip_compliance_mm, cup_tilt_deg, vacuum_kpa)}
    _run("grasp", run_grasp, kwargs, out, as_json, progress)


@experiment.command("clutter")
@click.option("--method", type=click.Choice(_METHODS), default="sobel", show_default=True,
              help="Scoring method (the paper's final system uses Sobel).")
@_with_judge
@_with_common
def clutter_cmd(method, scale, detection, seed, resolution, out, param, as_json, progress, lip_compliance_mm,
                cup_tilt_deg, vacuum_kpa) -> None:
    """Table III: detection recall, conditional grasp success and retrieval in clutter."""
    from ..evaluate.experiments import run_clutter

    kwargs = {"scale": scale, "method": method, "detection": detection, "seed": seed,
              "resolution": _res(resolution), "params": _scoring_params(param),
              **_judge_params(lip_compliance_mm, cup_tilt_deg, vacuum_kpa)}
    _run("clutter", run_clutter, kwargs, out, as_json, progress)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("frames", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="SuctionNet dump directory.")
@click.option("--method", type=click.Choice(_METHODS), default="sobel", show_default=True)
@click.option("--scene-id", type=click.IntRange(min=0), default=0, show_default=True,
              help="Scene number; frames become views 0, 1, ... (or from --first-view).")
@click.option("--first-view", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--camera", default="realsense", show_default=True, help="SuctionNet camera folder name.")
@click.option("--split", default="test_seen", show_default=True, help="SuctionNet split folder name.")
@click.option("--direction", type=click.Choice(["outward", "approach"]), default="outward", show_default=True,
              help="outward = -approach (SuctionNet's convention), or the approach itself.")
@click.option("--selected-only", is_flag=True, help="Only each object's selected grasp, not all candidates.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary.")
def export(frames, out, method, scene_id, first_view, camera, split, direction, selected_only, as_json) -> None:
    """Score FRAMES and write SuctionNet-1Billion result files (N x 7 per view).

    Layout: OUT/SPLIT/scene_%04d/CAMERA/suction/%04d.npz, key arr_0, rows
    [score, direction(3), point(3)] in the camera frame, metres.
    """
    from ..evaluate.export import suction_array, write_suctionnet_view
    from ..io import read_frame
    from ..pipeline import score_frame

    summary = []
    try:
        for k, path in enumerate(frames):
            frame = read_frame(path)
            result = score_frame(frame, method=method, rng=0)
            arr = suction_array(result, direction=direction, candidates=not selected_only)
            view = first_view + k
            p = write_suctionnet_view(out, scene_id, view, arr, camera=camera, split=split)
            summary.append({"frame": str(path), "view": view, "rows": int(arr.shape[0]), "path": str(p),
                            "objects": len(result.objects), "grasps": result.n_grasps})
            click.echo(f"{path}: {arr.shape[0]} suctions -> {p}", err=True)
    except ValueError as exc:
        _fail(str(exc).splitlines()[0])
    if as_json:
        click.echo(json.dumps({"out": str(out), "views": summary}, indent=2))
    else:
        for s in summary:
            click.echo(f"view {s['view']:04d}  {s['rows']:4d} rows  {s['grasps']}/{s['objects']} objects  {s['path']}")
    if not any(s["rows"] for s in summary):
        click.echo("no grasp in any frame", err=True)
        sys.exit(1)
