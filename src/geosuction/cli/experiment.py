"""``geosuction experiment consistency|grasp|clutter``: the paper's experiments, simulated.

Thin commands: parse (user units to SI, ``KEY=VALUE`` in TOML value syntax, as
every command reads ``--param``), call one library function
(:mod:`geosuction.evaluate`), format. Tables go to stdout (``--json`` for
machine output), the progress bar and diagnostics to stderr. Methods are the
registered ones (:data:`geosuction.methods.METHODS`). Exit codes: 0 done,
2 bad input or a missing extra (one line on stderr).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

import click

from ._common import check_outputs, fail, method_choice, param_mapping

__all__ = ["experiment"]


def _fail(message: BaseException | str) -> NoReturn:
    fail("experiment", message)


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
    """Run one experiment, print its table (or JSON), write its files; bad input exits 2."""
    from ..evaluate import format_table, write_outputs
    from ..evaluate.report import json_ready

    bar = _Bar(name, progress)
    try:
        if out is not None:
            out = check_outputs({"--out": f"{out}/" if str(out) else ""},
                                default_names={"--out": ""})["--out"]
        result = runner(**kwargs, progress=bar)
    except (ValueError, ImportError) as exc:
        bar.close()
        _fail(exc)
    finally:
        bar.close()
    table = format_table(result)
    if as_json:
        click.echo(json.dumps(json_ready({"name": result.name, "meta": result.meta, "rows": result.rows}),
                              indent=2))
    else:
        click.echo(table)
    click.echo(f"{name}: {result.meta['runtime_s']} s", err=True)
    if out is not None:
        for p in write_outputs(result, out, table):
            click.echo(f"wrote {p}", err=True)


def _scoring(preset: str, pairs: tuple[str, ...]) -> dict:
    """``{preset: ScoringParams}`` from ``--preset`` and ``--param``; a bad one exits 2."""
    from ..evaluate import preset_params

    try:
        overrides = param_mapping(pairs)
    except ValueError as exc:
        _fail(exc)
    for key, value in overrides.items():  # each alone first, so the message names it
        try:
            preset_params(preset, {key: value})
        except (TypeError, ValueError) as exc:
            _fail(f"--param {key}={value}: {exc}")
    try:
        return preset_params(preset, overrides)
    except (TypeError, ValueError) as exc:
        _fail(exc)


def _judge(lip_compliance_mm, cup_tilt_deg, vacuum_kpa) -> dict:
    """SealParams / VacuumParams from the CLI's user units (None keeps the defaults)."""
    from ..evaluate import SealParams, VacuumParams

    seal: dict = {}
    if lip_compliance_mm is not None:
        seal["max_ring_deviation_m"] = lip_compliance_mm * 1e-3
    if cup_tilt_deg is not None:
        seal["max_tilt_rad"] = math.radians(cup_tilt_deg)
    out: dict = {"seal": SealParams(**seal)} if seal else {}
    if vacuum_kpa is not None:
        out["vacuum"] = VacuumParams(vacuum_kpa=vacuum_kpa)
    return out


def _res(text: str | None) -> tuple[int, int] | None:
    return None if text is None else tuple(int(x) for x in text.split("x"))


def _options(*opts):
    def apply(f):
        for opt in reversed(opts):
            f = opt(f)
        return f
    return apply


_common = _options(
    click.option("--scale", type=click.FloatRange(min=0.0, min_open=True, max=1.0), default=1.0,
                 show_default=True, help="Fraction of the paper's size (e.g. 0.05 for a quick run)."),
    click.option("--detection", type=click.Choice(["gt", "offline"]), default="gt", show_default=True,
                 help="Ground-truth masks, or the offline depth segmenter."),
    click.option("--seed", type=int, default=0, show_default=True, help="Everything is a function of it."),
    click.option("--out", "out", type=click.Path(file_okay=False), default=None,
                 help="Directory for <stem>.csv/.json/.txt/.png and _records.csv."),
    click.option("--param", "param", multiple=True, metavar="KEY=VALUE",
                 help="Override a scoring parameter (repeatable), e.g. cup_diameter_mm=20."),
    click.option("--json", "as_json", is_flag=True, help="Print JSON (meta and rows) instead of the table."),
    click.option("--progress/--no-progress", default=True, show_default=True, help="Progress bar on stderr."),
)
_resolution = click.option("--resolution", type=click.Choice(["848x480", "1280x720"]), default="848x480",
                           show_default=True, help="Camera resolution (D455 depth modes).")
_methods = click.option("--method", "methods", type=method_choice(), multiple=True,
                        help="Scoring method (repeat; default every registered one).")
_judge_options = _options(
    click.option("--lip-compliance-mm", type=click.FloatRange(min=0.0, min_open=True), default=None,
                 help="Seal model: largest lip deviation from a plane (default 1.0 mm)."),
    click.option("--cup-tilt-deg", type=click.FloatRange(min=0.0, min_open=True, max=90.0), default=None,
                 help="Seal model: largest tilt of the surface from the approach (default 25)."),
    click.option("--vacuum-kpa", type=click.FloatRange(min=0.0, min_open=True, max=101.0), default=None,
                 help="Wrench model: vacuum at the cup below atmospheric (default 60 kPa)."),
)


def _preset(choices: tuple[str, ...]):
    return click.option("--preset", type=click.Choice(choices), default="default", show_default=True,
                        help="Scoring parameter preset (geosuction.params.preset); 'both' puts paper "
                             "and default side by side in one table." if "both" in choices else
                             "Scoring parameter preset (geosuction.params.preset).")


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def experiment() -> None:
    """Run the paper's experiments on synthetic scenes (needs the 'sim' extra).

    Each prints a table shaped like the paper's (Tables I-III) with the paper's
    own robot numbers beside it. The synthetic numbers come from a seal and
    wrench model on clean meshes, not from a robot: see docs/evaluation.md.
    """


@experiment.command("consistency")
@_methods
@click.option("--frames", type=click.IntRange(min=2), default=15, show_default=True,
              help="Noisy frames per trial.")
@_preset(("default", "paper"))
@_resolution
@_common
def consistency_cmd(methods, frames, preset, resolution, scale, detection, seed, out, param, as_json,
                    progress) -> None:
    """Table I: spread of the selected point over repeated noisy frames, and scoring time."""
    from ..evaluate import run_consistency

    _run("consistency", run_consistency,
         dict(scale=scale, methods=methods or None, detection=detection, frames=frames, seed=seed,
              resolution=_res(resolution), params=_scoring(preset, param)),
         out, as_json, progress)


@experiment.command("grasp")
@_methods
@click.option("--suite", type=click.Choice(["paper", "field"]), default="paper", show_default=True,
              help="paper: D455 straight down at a belt, 0.65-0.9 m, 848x480, true masks. field: D435 "
                   "at 1280x720, 0.3-0.6 m, tilted 0-50 deg, belt or tabletop with neighbours, masks "
                   "with realistic errors (docs/evaluation.md).")
@_preset(("default", "paper", "both"))
@click.option("--resolution", type=click.Choice(["848x480", "1280x720"]), default=None,
              help="Camera resolution [default: the suite's, 848x480 paper, 1280x720 field].")
@_judge_options
@_common
def grasp_cmd(methods, suite, preset, resolution, lip_compliance_mm, cup_tilt_deg, vacuum_kpa, scale, detection,
              seed, out, param, as_json, progress) -> None:
    """Table II: single-object grasp success per method and deformation level."""
    from ..evaluate import run_grasp

    _run("grasp", run_grasp,
         dict(scale=scale, methods=methods or None, detection=detection, seed=seed, suite=suite,
              resolution=_res(resolution), params=_scoring(preset, param),
              **_judge(lip_compliance_mm, cup_tilt_deg, vacuum_kpa)),
         out, as_json, progress)


@experiment.command("clutter")
@click.option("--method", type=method_choice(), default="sobel", show_default=True,
              help="Scoring method (the paper's final system uses Sobel).")
@_preset(("default", "paper"))
@_resolution
@_judge_options
@_common
def clutter_cmd(method, preset, resolution, lip_compliance_mm, cup_tilt_deg, vacuum_kpa, scale, detection, seed,
                out, param, as_json, progress) -> None:
    """Table III: detection recall, conditional grasp success and retrieval in clutter."""
    from ..evaluate import run_clutter

    _run("clutter", run_clutter,
         dict(scale=scale, method=method, detection=detection, seed=seed, resolution=_res(resolution),
              params=_scoring(preset, param), **_judge(lip_compliance_mm, cup_tilt_deg, vacuum_kpa)),
         out, as_json, progress)
