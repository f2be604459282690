"""``geosuction evaluate FRAME...``: the scorer's picks on real frames, judged independently.

Each frame with instance masks is scored with every requested method and
parameter set; every pick is judged by :mod:`geosuction.evaluate.realframes`
(a seal check that shares no code with the scorer, on the frame's reference
depth when it carries one: ``depth_ref``, or ClearGrasp's ``depth_opaque_ref``),
beside a grid search for a passing point on the object and a random-pixel
baseline. Tables on stdout (per preset and method: picks passing, confident
picks against fallbacks, confident picks off the surface, a reliability table
of pass rate by score; or JSON with ``--json``), progress and notes on stderr.

Exit codes: 0 it ran (whatever the pass rates), 2 bad input (one line on stderr
naming the file; the other frames are still evaluated).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from ..io import read_frame, write_json, write_png
from ..params import PRESETS, ScoringParams, preset
from ._common import (background_depth, check_outputs, fail, load_params, method_choice,
                      method_list, workspace_from_options, workspace_options)


def _param_sets(which: str, config: str | None) -> dict[str, ScoringParams]:
    """Each preset asked for, with the ``--config`` file's parameters (a scoring file or a
    cell file's ``[scoring]`` table) over it."""
    names = list(PRESETS) if which == "both" else [which]
    return {name: load_params(preset(name), config) for name in names}


@click.command()
@click.argument("frames", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--method", type=method_choice(with_all=True), default="all",
              show_default=True, help="Scoring method; 'all' runs every registered one.")
@click.option("--preset", "which", type=click.Choice(list(PRESETS) + ["both"]), default="both",
              show_default=True, help="Scoring parameter set(s).")
@click.option("--config", type=click.Path(dir_okay=False),
              help="TOML file with scoring parameters (or a cell file's [scoring] table), "
                   "applied over each preset.")
@click.option("--json", "as_json", is_flag=True, help="Print the rows and tables as JSON instead.")
@click.option("--out", type=click.Path(dir_okay=False),
              help="Also write rows and tables to this JSON file.")
@click.option("--overlay-failures", "overlay_dir", type=click.Path(file_okay=False),
              help="Write one PNG per failed pick into this directory.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the scorer and of the random-pixel baseline.")
@click.option("--no-masks", is_flag=True,
              help="Score each frame without its masks (offline segmentation) and judge the "
                   "grasps against them: objects with a grasp inside, passing, grasps per "
                   "object, confident grasps on the support or background.")
@click.option("--background", "background_path", type=click.Path(dir_okay=False),
              help="With --no-masks: a frame .npz of the empty scene from the same camera, "
                   "segmented against (it replaces each frame's own).")
@workspace_options
def evaluate(frames, method, which, config, as_json, out, overlay_dir, seed, no_masks,
             background_path, ws_roi, ws_depth, ws_box, ws_frame):
    """Judge every pick on real frames with the independent seal check.

    Exit codes: 0 it ran, 2 bad input.
    """
    try:
        param_sets = _param_sets(which, config)
        check_outputs({"--out": out, "--overlay-failures":
                       None if overlay_dir is None else f"{overlay_dir}/" if overlay_dir else ""},
                      list(frames), default_names={"--overlay-failures": ""})
    except ValueError as exc:
        fail("evaluate", exc)
    methods = list(method_list(method))
    if no_masks:
        try:
            workspace = workspace_from_options(config, ws_roi, ws_depth, ws_box, ws_frame)
            background = background_depth(background_path)
        except ValueError as exc:
            fail("evaluate", exc)
        _no_masks(frames, methods, param_sets, seed, workspace, background, as_json, out)
    elif any(v is not None for v in (ws_roi, ws_depth, ws_box, ws_frame, background_path)):
        fail("evaluate", "--roi, --depth-range, --workspace-box and --background need "
                         "--no-masks")
    total, bad = _evaluate_each(frames, methods, param_sets, seed, overlay_dir)
    _report(total, param_sets, seed, as_json, out)
    sys.exit(2 if bad else 0)


def _evaluate_each(frames, methods, param_sets, seed, overlay_dir):
    """Every frame read and evaluated in turn (a progress bar on a terminal); the summed
    :class:`~geosuction.evaluate.realframes.Evaluation` and the number of frames skipped."""
    from ..evaluate.realframes import Evaluation

    total = Evaluation((), (), ())
    bad = 0
    bar = None
    if sys.stderr.isatty():
        bar = click.progressbar(length=len(frames), label="evaluating", file=sys.stderr)
        bar.__enter__()
    try:
        for path in frames:
            ev = _evaluate_one(path, methods, param_sets, seed, overlay_dir, bar)
            if ev is None:
                bad += 1
            else:
                total = total + ev
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
    return total, bad


def _evaluate_one(path, methods, param_sets, seed, overlay_dir, bar):
    """One frame's evaluation, its failed picks drawn into ``overlay_dir``; None (and a note
    on stderr) when the frame is bad input."""
    from ..evaluate.realframes import evaluate_frames

    try:
        frame = read_frame(path)
        ev = evaluate_frames([frame], methods, param_sets, rng=seed)
    except ValueError as exc:
        click.echo(f"\ngeosuction evaluate: skipped {path}: {exc}" if bar else
                   f"geosuction evaluate: skipped {path}: {exc}", err=True)
        return None
    if overlay_dir:
        _write_failures(frame, ev, param_sets, overlay_dir)
    return ev


def _write_failures(frame, ev, param_sets, overlay_dir) -> None:
    """One PNG per failed pick of ``ev`` into ``overlay_dir``."""
    from ..evaluate.realframes import SealCheck, failure_overlay

    for row in ev.rows:
        if row.pick_passed:
            continue
        check = SealCheck.for_params(param_sets[row.preset])
        name = f"{row.frame}_{row.method}_{row.preset}_obj{row.object}.png"
        image = failure_overlay(frame, row, check=check)
        write_png(Path(overlay_dir) / name, image)


def _report(total, param_sets, seed, as_json, out) -> None:
    """The notes on stderr, the tables (or JSON) on stdout, the record into ``out``."""
    from ..evaluate.realframes import format_summary, summarise

    for note in total.notes:
        click.echo(f"note: {note}", err=True)
    summary = summarise(total)
    record = {"summary": summary, **total.to_dict(),
              "params": {k: p.to_dict() for k, p in param_sets.items()}, "seed": seed}
    if as_json:
        click.echo(json.dumps(record))
    else:
        click.echo(format_summary(summary))
        click.echo(f"\n{total.seconds:.1f} s for {summary['counts']['frames_evaluated']} frames")
    if out:
        write_json(out, record)


def _with_background(frame, background):
    """``frame`` with ``--background``'s depth as its empty scene; ``ValueError`` naming
    the option when their grids differ."""
    try:
        return frame.replace(depth_background_m=background)
    except ValueError as exc:
        raise ValueError(f"--background: {exc}") from None


def _no_masks(frames, methods, param_sets, seed, workspace, background, as_json, out) -> None:
    """``--no-masks``: :mod:`geosuction.evaluate.offline` per method and preset, each frame
    with ``background`` (a depth, or None: its own) as its empty scene; exits."""
    from ..evaluate.offline import evaluate_offline, format_offline, summarise_offline

    loaded, bad = [], 0
    for path in frames:
        try:
            frame = read_frame(path)
            if background is not None:
                frame = _with_background(frame, background)
            loaded.append((path, frame))
        except ValueError as exc:
            bad += 1
            click.echo(f"geosuction evaluate: skipped {path}: {exc}", err=True)
    record: dict = {"no_masks": [], "seed": seed,
                    "workspace": None if workspace is None else workspace.to_dict()}
    notes: list[str] = []
    for pname, params in param_sets.items():
        for m in methods:
            rows, notes = evaluate_offline(loaded, method=m, params=params, workspace=workspace,
                                           rng=seed)
            table = summarise_offline(rows)
            record["no_masks"].append({
                "method": m, "preset": pname, "table": table,
                "frames": [{**{k: v for k, v in r.__dict__.items() if k != "objects"},
                            "objects": [o.__dict__ for o in r.objects]} for r in rows]})
            if not as_json:
                click.echo(f"\n{m} / {pname}")
                click.echo(format_offline(table))
    for note in notes:
        click.echo(f"note: {note}", err=True)
    if as_json:
        click.echo(json.dumps(record))
    if out:
        write_json(out, record)
    sys.exit(2 if bad else 0)
