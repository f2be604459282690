"""``geosuction capture | pick | run``: the RealSense camera and the UR robot.

- ``capture --out frame.npz [--frames N] [--average K] [--serial S]`` writes
  frames from a live camera (or ``--from-recording run.db3``);
  ``capture --record run.db3 --seconds T`` records a session.
- ``pick FRAME --robot HOST [--dry-run] [--config cell.toml]`` scores the
  frame and picks each object with the UR (``--dry-run`` prints the full plan,
  poses in the base frame and IO changes, without connecting).
- ``run --robot HOST --camera SERIAL --prompt TEXT --config cell.toml`` is the
  closed loop: capture, detect, score, pick each object, re-capture when the
  scene changed.

Each command parses its options, calls one service
(:mod:`geosuction.adapters.realsense.service`,
:mod:`geosuction.adapters.ur.service`) and formats what it returns.

Exit codes: 0 success (a frame written, a plan, or a pick made: ``picked``,
or ``unverified`` on a cell without a seal sensor), 1 ran but nothing to pick
/ nothing picked / the robot stopped / interrupted (the arm is stopped and the
vacuum switched off first; the message says so), 2 bad input, a missing extra,
no camera or no robot connection (one line on stderr).
"""

from __future__ import annotations

import json
import sys

import click
import numpy as np

from ._common import RegistryChoice, check_outputs, detectors, fail, method_choice, segmenters

_fail = fail


def _interrupted(command: str, exc: KeyboardInterrupt) -> None:
    notes = "; ".join(getattr(exc, "__notes__", [])) or "nothing was moving"
    _fail(command, f"interrupted: {notes}", code=1)


def _settings(serial, width, height, fps, average, spatial, temporal, hole_filling):
    from ..adapters.realsense import CaptureSettings

    return CaptureSettings(width=width, height=height, fps=fps, serial=serial, n_average=average,
                           spatial=spatial, temporal=temporal, hole_filling=hole_filling)


def _camera_options(func):
    options = [
        click.option("--serial", help="Camera serial number (default: the only one connected)."),
        click.option("--width", type=int, default=848, show_default=True),
        click.option("--height", type=int, default=480, show_default=True),
        click.option("--fps", type=int, default=30, show_default=True),
        click.option("--average", type=int, default=1, show_default=True,
                     help="Average this many consecutive frames into each frame written."),
        click.option("--spatial", is_flag=True, help="librealsense spatial filter."),
        click.option("--temporal", is_flag=True, help="librealsense temporal filter."),
        click.option("--hole-filling", is_flag=True, help="librealsense hole-filling filter."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def _load_cell(path: str | None, *, dry_run_defaults: bool = False):
    from ..adapters.ur.service import DRY_RUN_DEFAULTS
    from ..cell import CellConfig, load_cell_config

    if path is not None:
        return load_cell_config(path)
    return CellConfig(**DRY_RUN_DEFAULTS) if dry_run_defaults else None


def _scoring_params(cell_path: str | None, path: str | None):
    """The cell file's ``[scoring]`` table, then the ``--params`` file, over the defaults
    (None when neither gives any: the service's defaults)."""
    from ..params import ScoringParams
    from ._common import config_table, load_params

    if path is None and not (cell_path and config_table(cell_path)):
        return None
    return load_params(load_params(ScoringParams(), cell_path), path)


# ----------------------------------------------------------------------------- capture


@click.command()
@click.option("--out", type=click.Path(dir_okay=False),
              help="Write the frame here (.npz); with --frames N > 1, out_000.npz, out_001.npz, ...")
@click.option("--frames", "n_frames", type=int, default=1, show_default=True,
              help="Number of frames to write.")
@click.option("--record", type=click.Path(dir_okay=False),
              help="Record a session to this rosbag2 file (.db3) instead.")
@click.option("--seconds", type=float, help="Recording length (with --record).")
@click.option("--from-recording", type=click.Path(dir_okay=False),
              help="Take the frames from a .db3/.bag recording instead of a live camera.")
@click.option("--config", type=click.Path(dir_okay=False),
              help="Cell config (TOML): stores the camera pose (cam2base) in each frame.")
@_camera_options
def capture(out, n_frames, record, seconds, from_recording, config, serial, width, height, fps,
            average, spatial, temporal, hole_filling):
    """Capture frames (or record a session) from a RealSense camera.

    Exit codes: 0 written, 2 bad input, missing extra or camera problem.
    """
    try:
        from ..adapters.realsense import service
    except ImportError as exc:
        _fail("capture", exc)
    try:
        check_outputs({"--out": out, "--record": record}, [from_recording])
        settings = _settings(serial, width, height, fps, average, spatial, temporal, hole_filling)
        with click.progressbar(length=1000, label="recording", file=sys.stderr,
                               hidden=record is None) as bar:
            done = [0]

            def progress(fraction: float) -> None:
                step = int(fraction * 1000) - done[0]
                if step > 0:
                    bar.update(step)
                    done[0] += step

            result = service.capture(settings, out=out, n_frames=n_frames, record_to=record,
                                     seconds=seconds, from_recording=from_recording,
                                     cell=_load_cell(config), progress=progress)
    except (ValueError, RuntimeError, ImportError) as exc:  # RealSenseError is a RuntimeError
        _fail("capture", exc)
    if result.recording is not None:
        click.echo(str(result.recording))
    for target, frame in result.frames:
        valid = float(frame.valid.mean())
        click.echo(f"{target}\t{frame.shape[1]}x{frame.shape[0]}\tvalid depth {valid:.1%}")


# ----------------------------------------------------------------------------- pick


def _report(outcome, as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps(outcome.to_dict()))
    else:
        click.echo(f"object {outcome.object_index}: {outcome.status}"
                   + (f" ({outcome.reason})" if outcome.reason else ""))


def _dry_run_output(report, cell, frame_path, method, as_json: bool) -> None:
    from ..adapters import ur

    objects = report.result.objects
    if as_json:
        click.echo(json.dumps({
            "frame": str(frame_path), "method": method,
            "cam2base": np.round(report.cam2base, 9).tolist(),
            "cell": cell.to_dict(),
            "objects": [{"index": o.index, "label": o.label, "reason": o.reason,
                         "plans": [p.to_dict() for p in obj_plans]}
                        for o, obj_plans in zip(objects, report.plans)],
        }))
    else:
        click.echo(ur.format_plans(objects, report.plans, cell))


@click.command()
@click.argument("frame_path", metavar="FRAME", type=click.Path(dir_okay=False))
@click.option("--robot", "host", help="Robot controller address (not needed with --dry-run).")
@click.option("--dry-run", is_flag=True, help="Print the full plan; do not connect.")
@click.option("--config", type=click.Path(dir_okay=False),
              help="Cell config (TOML); required to move the robot.")
@click.option("--method", type=method_choice(), default="sobel", show_default=True)
@click.option("--params", "params_path", type=click.Path(dir_okay=False),
              help="Scoring parameters (TOML, as for 'geosuction score --config'), applied "
                   "over the cell file's [scoring] table.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="JSON on stdout.")
def pick(frame_path, host, dry_run, config, method, params_path, seed, as_json):
    """Score FRAME and pick each object with a UR robot (or print the plan).

    The camera pose comes from the cell config's calibration; the frame's own
    cam2base is used only when the cell says trust_frame_cam2base = true (and
    by a dry run without --config). Exit codes: 0 a plan (dry run) or a pick
    made, 1 nothing to pick or picked, the robot stopped, or interrupted,
    2 bad input, missing extra, no connection.
    """
    from ..adapters import ur
    from ..adapters.ur import service

    if not dry_run and (host is None or config is None):
        _fail("pick", "moving the robot needs --robot HOST and --config cell.toml "
                      "(or use --dry-run)")
    if config is None:
        click.echo("geosuction pick: no --config: planning with the built-in defaults "
                   "(workspace +-1.3 m; the frame's own cam2base; no seal sensor; no drop-off "
                   "pose, so the vacuum would be released after the lift; no capture pose)",
                   err=True)
    try:
        cell = _load_cell(config, dry_run_defaults=True)
        report = service.pick(
            frame_path, cell, host=host, dry_run=dry_run, method=method,
            params=_scoring_params(config, params_path), seed=seed,
            on_outcome=lambda outcome: _report(outcome, as_json),
            on_skip=lambda o: click.echo(f"object {o.index}: skipped: {o.reason}", err=True))
    except ur.RobotError as exc:
        _fail("pick", exc, code=1 if exc.made_safe else 2)
    except KeyboardInterrupt as exc:
        _interrupted("pick", exc)
    except (ValueError, ImportError, RuntimeError) as exc:
        _fail("pick", exc)
    if dry_run:
        _dry_run_output(report, cell, frame_path, method, as_json)
        sys.exit(0 if report.n_executable else 1)
    sys.exit(0 if any(o.status in ("picked", "unverified") for o in report.outcomes) else 1)


# ----------------------------------------------------------------------------- run


@click.command()
@click.option("--robot", "host", required=True, help="Robot controller address.")
@click.option("--camera", required=True,
              help="Camera serial number, or a .db3/.bag recording to replay as the camera.")
@click.option("--prompt", help="Text naming the targets, e.g. 'aseptic cartons'.")
@click.option("--prompt-file", type=click.Path(dir_okay=False))
@click.option("--detector", type=RegistryChoice(detectors), default=None,
              help="Default: gemini with a prompt, else plane (offline).")
@click.option("--segmenter", type=RegistryChoice(segmenters), default=None)
@click.option("--config", required=True, type=click.Path(dir_okay=False), help="Cell config (TOML).")
@click.option("--method", type=method_choice(), default="sobel", show_default=True)
@click.option("--params", "params_path", type=click.Path(dir_okay=False),
              help="Scoring parameters (TOML), over the cell file's [scoring] table.")
@click.option("--max-cycles", type=int, default=10, show_default=True,
              help="Detection cycles before stopping.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="One JSON line per pick on stdout.")
@_camera_options
def run(host, camera, prompt, prompt_file, detector, segmenter, config, method, params_path,
        max_cycles, seed, as_json, serial, width, height, fps, average, spatial, temporal,
        hole_filling):
    """Closed loop: capture, detect (prompt), score, pick each object, repeat.

    After each pick a new frame is captured; when the scene changed outside
    the picked object, detection and scoring run again. Exit codes: 0 at least
    one object picked, 1 nothing picked, the robot stopped or interrupted,
    2 bad input, missing extra, no camera or robot.
    """
    from ..adapters import ur
    from ..adapters.ur import service

    try:
        from ..adapters import realsense
    except ImportError as exc:
        _fail("run", exc)
    try:
        cell = _load_cell(config)
        params = _scoring_params(config, params_path)
        settings = _settings(serial, width, height, fps, average, spatial, temporal, hole_filling)
        outcomes = service.run(host, camera, cell, settings=settings, prompt=prompt,
                               prompt_file=prompt_file, detector=detector, segmenter=segmenter,
                               method=method, params=params, seed=seed, max_cycles=max_cycles,
                               log=lambda m: click.echo(m, err=True))
    except ur.RobotError as exc:  # made safe: the robot stopped; else no connection
        _fail("run", exc, code=1 if exc.made_safe else 2)
    except KeyboardInterrupt as exc:
        _interrupted("run", exc)
    except (ValueError, ImportError, realsense.RealSenseError) as exc:
        setup = not getattr(exc, "__notes__", None)  # no note: failed before the loop ran
        _fail("run", exc, code=2 if setup or isinstance(exc, ImportError) else 1)
    except (RuntimeError, TimeoutError) as exc:  # camera or detector service, mid-run
        _fail("run", exc, code=1)
    for outcome in outcomes:
        _report(outcome, as_json)
    sys.exit(0 if any(o.status in ("picked", "unverified") for o in outcomes) else 1)
