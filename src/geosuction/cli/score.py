"""``geosuction score FRAME...``: one suction grasp per object, as a table or JSON.

Parses the options, calls :func:`geosuction.service.score_files` (which reads,
scores on a local pool or a Dask cluster, and writes) and formats its reports.
Exit codes (``geosuction.cli`` documents them for every command): 0 a
confident grasp for at least one object, 1 no grasp, 2 bad input (one line on
stderr per bad file; the other files are still scored), 3 only fallback
grasps, 130 interrupted.
"""

from __future__ import annotations

import inspect
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

import click
import numpy as np

from ..batch import count_frames
from ..params import PRESETS, ScoringParams, preset
from ..pipeline import score_frame
from ..result import FrameResult
from . import EXIT, Progress, _common, verbosity_options
from ._table import ResultTable

#: CLI option -> parameter key in user units (converted by params_from_mapping)
OVERRIDES = {
    "cup_diameter_mm": ("--cup-diameter-mm", float, "Suction cup diameter (mm)."),
    "max_tilt_deg": ("--max-tilt-deg", float, "theta_max: the cup's maximum tilt (degrees)."),
    "tilt_band_deg": ("--tilt-band-deg", float, "beta: half-width of the tilt band (degrees)."),
    "knn_sigma_tol": ("--sigma-tol", float, "Normal spread at which KNN flatness is 0."),
    "sobel_sigma_tol": ("--sigma-tol-sobel", float, "Normal spread at which Sobel flatness is 0."),
    "flatness_norm": ("--flatness-norm", click.Choice(["absolute", "object_max"]),
                      "absolute (paper) or object_max (ARC convention)."),
    "window_scale": ("--window-scale", float, "Normal window side / cup diameter."),
    "ransac_seal_tol_mm": ("--seal-tol-mm", float,
                           "tau_seal: RMS at which RANSAC flatness is 0 (mm)."),
    "ransac_inlier_tol_mm": ("--inlier-tol-mm", float, "d_thr: RANSAC inlier distance (mm)."),
    "ransac_hypotheses": ("--ransac-hypotheses", int, "Plane hypotheses per point."),
    "ransac_stride": ("--ransac-stride", int, "Evaluate RANSAC on every n-th pixel."),
    "knn_k": ("--knn-k", int, "Neighbours for KNN normals."),
    "s_min": ("--s-min", float, "Sealing threshold on the averaged score."),
    "min_support_fraction": ("--min-support", float,
                             "Fraction of the cup disk that must lie on the object."),
    "n_candidates": ("--candidates", int, "Ranked candidates per object."),
}


def load_params(config: str | None, overrides: dict[str, Any], preset_name: str = "default",
                params_kv: tuple[str, ...] = ()) -> ScoringParams:
    """Parameters: the preset, then an optional TOML file (a scoring file, or a cell file's
    ``[scoring]`` table), then ``--param KEY=VALUE`` and the named overrides (the keys of
    :data:`OVERRIDES`), in user units."""
    named = {k: (OVERRIDES[k][0] if k in OVERRIDES else k, v) for k, v in overrides.items()}
    return _common.load_params(preset(preset_name), config, params_kv, named)


def _parse_vector(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    try:
        values = [float(x) for x in text.replace(" ", "").split(",")]
    except ValueError:
        raise ValueError(f"--approach must be three comma-separated numbers, got {text!r}") from None
    if len(values) != 3:
        raise ValueError(f"--approach must be three comma-separated numbers, got {text!r}")
    from ..approach import check_support_approach

    return check_support_approach(np.array(values), "--approach")


def _table_rows(name: str, result: FrameResult, table: ResultTable | None = None) -> list[str]:
    """The table rows of one result (``table`` sizes the frame column; default: ``name``)."""
    return (table or ResultTable([name])).rows(name, result)


#: The header of a table whose frame names fit the default width.
HEADER = ResultTable().header()


def _add_override_options(func):
    for key, (flag, typ, help_text) in reversed(list(OVERRIDES.items())):
        func = click.option(flag, key, type=typ, default=None, help=help_text)(func)
    return func


def _workers_supported() -> bool:
    """True when the pipeline can score the objects of one frame in parallel."""
    return "workers" in inspect.signature(score_frame).parameters


def _maybe_workers_option(func):
    if _workers_supported():
        return click.option("--workers", "frame_workers", type=click.IntRange(min=1),
                            default=None,
                            help="Objects scored in parallel within each frame "
                                 "(threads; see --jobs for frames).")(func)
    return click.option("--workers", "frame_workers", hidden=True, default=None,
                        expose_value=True, type=click.IntRange(min=1))(func)


def _fail(message: Any) -> NoReturn:
    _common.fail("score", message, EXIT["bad_input"])


def _dask_executor(address: str):
    """A Dask client on ``address`` and its concurrent.futures executor."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise ImportError("--scheduler needs Dask: pip install 'geosuction[dask]'") from None
    from ..batch import check_scheduler_address  # tls:// without a TLS configuration: one line

    check_scheduler_address(address)
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {address}: "
                         f"{_common.one_line(exc)}") from None
    return client, client.get_executor(pure=False)


HELP = """Score saved frames: one suction grasp per object, as a table or JSON lines.

\b
FRAMES are .npz frame files, directories (their .npz, .db3 and .bag files),
globs ('frames/**/*.npz', quoted), RealSense recordings (.db3/.bag: every
frame; extra [realsense]) or - (one .npz read from standard input).
Frames are scored on --jobs local processes, or on a Dask cluster with
--scheduler (extra [dask]; each worker reads its frames from shared storage).

\b
--out results.jsonl (or a directory, or - for stdout) streams one JSON line
per frame and method as frames finish; --resume skips the frames already in
it. Any other --out name gets one JSON document, written at the end.
Outputs never overwrite an input, never share a path, and their directories
are created before scoring starts.

\b
Credentials: --prompt with the Gemini detector reads the API key from the
environment (GEMINI_API_KEY, else GOOGLE_API_KEY); nothing else needs one.
A TLS --scheduler takes its certificates from Dask's configuration.

\b
Exit codes: 0 a confident grasp for at least one object, 1 no grasp,
2 bad input (one line on stderr per bad file; the others are still scored),
3 grasps, but only below-threshold fallbacks, 130 interrupted, 141 stdout
closed by its reader (| head) without --out; with --out the run finishes,
the file is complete, and the code is the whole run's.
"""


@click.command(help=HELP)
@click.argument("frames", nargs=-1, required=True)
@click.option("--method", type=_common.method_choice(with_all=True), default="sobel",
              show_default=True, help="Flatness method; 'all' runs every registered one.")
@click.option("--json", "as_json", is_flag=True, help="JSON lines on stdout, one per frame and method.")
@click.option("--out", help="Also write the results here: .jsonl streams (a directory gets "
                            "results.jsonl; - is stdout), any other name one JSON document.")
@click.option("--resume", is_flag=True, help="Skip frames already in the --out .jsonl file.")
@click.option("--overlay",
              help="Heatmap PNG (several frames/methods: suffixed _<frame>_<method>; a "
                   "directory with a trailing /: <frame>_<method>.png inside).")
@click.option("--contact-sheet", "contact_sheet", type=click.Path(dir_okay=False),
              help="One PNG with every overlay of the run as a captioned tile (with or "
                   "without --overlay).")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=None,
              help="Frames scored in parallel, local processes [default: all cores].")
@click.option("--scheduler", metavar="ADDRESS",
              help="Run on a Dask cluster, e.g. tcp://HOST:8786 (extra [dask]).")
@click.option("--no-progress", is_flag=True, help="No progress bar (it is off when stderr "
                                                   "is not a terminal).")
@click.option("--config", type=click.Path(dir_okay=False),
              help="TOML file: scoring parameters, or a cell file (its [scoring] table).")
@click.option("--preset", "preset_name", type=click.Choice(PRESETS), default="default",
              show_default=True, help="Parameter set: the robust defaults or the paper's rules.")
@click.option("--param", "params_kv", multiple=True, metavar="KEY=VALUE",
              help="A scoring parameter (docs/methods.md), e.g. approach=normal, knn_k=20; "
                   "repeatable.")
@click.option("--approach", help="Support approach x,y,z in the camera frame (default: minus "
                                 "the support-plane normal).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed for the RANSAC stages (each frame: this and its file name).")
@click.option("--profile", is_flag=True, help="Print per-stage times (ms) on stderr.")
@click.option("--prompt", help="Detect objects from this text first (see 'geosuction detect'; "
                               "Gemini key from $GEMINI_API_KEY or $GOOGLE_API_KEY).")
@click.option("--prompt-file", type=click.Path(dir_okay=False), help="A full custom detection prompt.")
@click.option("--detector", type=_common.RegistryChoice(_common.detectors), default=None,
              help="Detector: gemini (default with a prompt), local, or plane (offline).")
@click.option("--segmenter", type=_common.RegistryChoice(_common.segmenters), default=None,
              help="Box-to-mask segmenter for detected boxes (default grabcut).")
@click.option("--background", "background_path", type=click.Path(dir_okay=False),
              help="A frame .npz of the empty scene from the same camera: frames without "
                   "masks are segmented against its depth.")
@_common.workspace_options
@_maybe_workers_option
@verbosity_options
@_add_override_options
def score(frames, method, as_json, out, resume, overlay, contact_sheet, jobs, scheduler,
          no_progress, config,
          preset_name, params_kv, approach, seed, profile, prompt, prompt_file, detector,
          segmenter, background_path, frame_workers, ws_roi, ws_depth, ws_box, ws_frame,
          **overrides):
    from ..service import expand_inputs, score_files

    try:
        params = load_params(config, overrides, preset_name, params_kv)
        approach_vec = _parse_vector(approach)
        workspace = _common.workspace_from_options(config, ws_roi, ws_depth, ws_box, ws_frame)
        background = _common.background_depth(background_path)
    except ValueError as exc:
        _fail(str(exc))
    if out == "-":
        if resume:
            _fail("--resume needs --out FILE.jsonl, not -")
        as_json, out = True, None
    detect = _detect_request(prompt, prompt_file, detector, segmenter, seed)
    client = executor = sheet = None
    try:
        pairs = expand_inputs(list(frames))
        if contact_sheet is not None:
            sheet = _contact_sheet(contact_sheet, pairs, out, overlay)
            overlay = sheet.overlay_target
        if scheduler is not None:
            client, executor = _dask_executor(scheduler)
        reports = score_files(pairs, params, methods=list(_common.method_list(method)),
                              approach=approach_vec, rng=seed, detect=detect, jobs=jobs,
                              executor=executor, frame_workers=frame_workers, out=out,
                              overlay=overlay, resume=resume, workspace=workspace,
                              background=background)
    except (ValueError, ImportError) as exc:
        _close(client, sheet)
        _fail(exc)
    _report_run(reports, pairs, out, sheet, client, as_json=as_json, profile=profile,
                no_progress=no_progress)


def _detect_request(prompt, prompt_file, detector, segmenter, seed) -> dict | None:
    """What ``score_files(detect=)`` takes, or None when no detection option was given."""
    if prompt is None and prompt_file is None and detector is None:
        return None
    return {"prompt": prompt, "prompt_file": prompt_file, "detector": detector,
            "segmenter": segmenter, "rng": seed}


def _close(client, sheet) -> None:
    if client is not None:
        client.close()
    if sheet is not None:
        sheet.close()


def _report_run(reports, pairs, out, sheet, client, *, as_json: bool, profile: bool,
                no_progress: bool) -> NoReturn:
    """Print the reports as they come and exit with the run's code (130 on Ctrl-C, 141 when
    stdout closed and no --out needs the rest)."""
    total = count_frames(pairs)
    quiet = logging.getLogger("geosuction").getEffectiveLevel() >= logging.ERROR
    progress = Progress(total, enabled=(not no_progress and not quiet and total != 1
                                        and _isatty(sys.stderr)))
    tally = {"bad": 0, "confident": 0, "grasps": 0, "scored": 0}
    stdout = _Stdout(keep_going=out is not None, out=out)
    try:
        _report_all(reports, progress, tally, as_json=as_json, profile=profile, echo=stdout.echo,
                    table=_table_for(pairs), sheet=sheet)
        if sheet is not None:
            _write_sheet(sheet, tally)
    except _StdoutClosed:
        sys.exit(EXIT["stdout_closed"])
    except KeyboardInterrupt:
        progress.close()
        kept = f"; the finished ones are in {out}" if out else ""
        click.echo(f"geosuction score: interrupted after {tally['scored']} frame(s){kept}", err=True)
        sys.exit(EXIT["interrupted"])
    finally:
        progress.close()
        reports.close()  # a run cut short still writes its --out document now
        _close(client, sheet)
    sys.exit(_exit_code(tally))


def _exit_code(tally: dict) -> int:
    if tally["bad"]:
        return EXIT["bad_input"]
    if tally["confident"]:
        return EXIT["ok"]
    return EXIT["fallback_only"] if tally["grasps"] else EXIT["nothing"]


class _StdoutClosed(Exception):
    """Standard output was closed by its reader and no --out file needs the rest of the run."""


class _Stdout:
    """Results to stdout until its reader goes away (``| head``); then, with ``--out``,
    the run goes on (the file gets every frame) and nothing more is printed; without
    one, the run stops (exit 141, as a shell reports SIGPIPE)."""

    def __init__(self, *, keep_going: bool, out: str | None) -> None:
        self.keep_going, self.out, self.closed = keep_going, out, False

    def echo(self, text: str) -> None:
        if self.closed:
            return
        try:
            click.echo(text)
        except BrokenPipeError:
            self.closed = True
            _silence_stdout()
            if not self.keep_going:
                click.echo("geosuction score: standard output closed; stopped", err=True)
                raise _StdoutClosed from None
            click.echo(f"geosuction score: standard output closed; scoring goes on, every "
                       f"result is written to {self.out}", err=True)


def _silence_stdout() -> None:
    """Point file descriptor 1 at /dev/null, so no later write or the interpreter's final
    flush meets the closed pipe again (which would print a traceback and exit 120)."""
    try:
        fd = sys.stdout.fileno()
        devnull = os.open(os.devnull, os.O_WRONLY)
    except (OSError, ValueError, AttributeError):  # not a real file (CliRunner)
        return
    os.dup2(devnull, fd)
    os.close(devnull)


def _table_for(pairs) -> ResultTable:
    """A table whose frame column fits every frame name of the run (a recording's frames
    get ``#<k>``: five digits are allowed for)."""
    from ..batch import RECORDING_SUFFIXES, frame_name

    names = []
    for fid, item in pairs:
        name = frame_name(fid)
        if isinstance(item, Path) and item.suffix.lower() in RECORDING_SUFFIXES:
            name += "#00000"
        names.append(name)
    return ResultTable(names)


def _write_sheet(sheet, tally: dict) -> None:
    """Write the contact sheet; a failure is one line on stderr and exit 2."""
    try:
        written = sheet.write()
    except (OSError, ValueError) as exc:
        tally["bad"] += 1
        click.echo(f"geosuction score: cannot write the contact sheet {sheet.path}: {exc}",
                   err=True)
        return
    if written is None:
        click.echo(f"geosuction score: no overlay to put on the contact sheet {sheet.path}",
                   err=True)


def _contact_sheet(path: str, pairs, out: str | None, overlay: str | None):
    """The :class:`~geosuction.cli._sheet.ContactSheet` for ``path``, after the checks
    every output gets: not an input, not ``--out``, its directory creatable."""
    from ._sheet import ContactSheet

    target = Path(path)
    if target.is_dir() or path.endswith(("/", os.sep)):
        raise ValueError(f"--contact-sheet {path} is a directory: give a .png file name")
    for _, item in pairs:
        if isinstance(item, Path) and item.exists() and target.exists() \
                and os.path.samefile(item, target):
            raise ValueError(f"refusing to write the contact sheet {path} over the input {item}")
    for other, what in ((out, "--out"), (overlay, "--overlay")):
        if other and Path(other).absolute() == target.absolute():
            raise ValueError(f"--contact-sheet and {what} are the same file: give different paths")
    try:
        target.absolute().parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create the contact sheet directory {target.parent}: "
                         f"{exc.strerror or exc}") from None
    return ContactSheet(target, overlay)


def _report_all(reports, progress: Progress, tally: dict, *, as_json: bool, profile: bool,
                echo=click.echo, table: ResultTable | None = None, sheet=None) -> None:
    """Format each report as it arrives: table rows or JSON lines, errors, profiles."""
    printed_header = False
    for rep in reports:
        if sheet is not None:
            sheet.add(rep)
        progress.advance(scored=not rep.resumed)
        tally["confident"] += rep.n_confident
        tally["grasps"] += rep.n_grasps
        if rep.resumed:
            continue
        tally["scored"] += 1
        if rep.error is not None:
            tally["bad"] += 1
            progress.clear()
            what = "skipped " if not rep.results else ""
            click.echo(f"geosuction score: {what}{rep.frame_id}: {rep.error}", err=True)
        for res, record in zip(rep.results, rep.records):
            progress.clear()
            if profile:
                stages = _stage_summary(res)
                click.echo(f"{rep.name} [{res.method}] "
                           + "  ".join(f"{k}={v:.2f}ms" for k, v in stages.items()), err=True)
            if as_json:
                echo(json.dumps(record))
            else:
                if not printed_header:
                    echo((table or ResultTable([rep.name])).header())
                    printed_header = True
                for row in _table_rows(rep.name, res, table):
                    echo(row)


def _stage_summary(res: FrameResult) -> dict[str, float]:
    """Frame-level times plus per-stage sums over the objects (ms)."""
    stages: dict[str, float] = {}
    for k, v in res.timings_ms.items():
        if k not in ("objects",):
            stages[k] = v
    for o in res.objects:
        for k, v in o.timings_ms.items():
            if k != "total":
                stages[f"obj.{k}"] = stages.get(f"obj.{k}", 0.0) + v
    return stages


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
