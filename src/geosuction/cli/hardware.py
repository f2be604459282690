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

Exit codes: 0 success (a frame written, a plan or a pick made), 1 ran but
nothing to pick / nothing picked / the robot stopped, 2 bad input, a missing
extra, no camera or no robot connection (one line on stderr).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import click
import numpy as np

RECORDING_SUFFIXES = (".db3", ".bag")


def _fail(command: str, message: Any, code: int = 2) -> None:
    click.echo(f"geosuction {command}: {message}", err=True)
    sys.exit(code)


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


def _load_cell(path: str | None):
    from ..cell import CellConfig, load_cell_config

    return CellConfig() if path is None else load_cell_config(path)


def _numbered(out: Path, k: int, n: int) -> Path:
    return out if n == 1 else out.with_name(f"{out.stem}_{k:03d}{out.suffix or '.npz'}")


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
        from ..adapters import realsense
    except ImportError as exc:
        _fail("capture", exc)
    from ..io import write_frame

    if (out is None) == (record is None):
        _fail("capture", "give exactly one of --out FRAME.npz or --record RUN.db3")
    try:
        settings = _settings(serial, width, height, fps, average, spatial, temporal, hole_filling)
        cam2base = None
        if config is not None:
            cell = _load_cell(config)
            cam2base = cell.camera_to_base()
        if n_frames < 1:
            raise ValueError(f"--frames must be >= 1, got {n_frames}")
        if record is not None:
            if seconds is None:
                raise ValueError("--record needs --seconds")
            if from_recording:
                raise ValueError("--record takes a live camera, not --from-recording")
            with click.progressbar(length=1000, label="recording", file=sys.stderr) as bar:
                done = [0]

                def progress(fraction: float) -> None:
                    step = int(fraction * 1000) - done[0]
                    if step > 0:
                        bar.update(step)
                        done[0] += step

                path = realsense.record(record, seconds, settings, progress=progress)
            click.echo(str(path))
            return
        out_path = Path(out)
        if from_recording:
            frames = _frames_from_recording(realsense, from_recording, n_frames, settings,
                                            cam2base)
        else:
            frames = realsense.capture_frames(n_frames, settings, cam2base=cam2base)
        for k, frame in enumerate(frames):
            target = write_frame(_numbered(out_path, k, len(frames)), frame)
            valid = float(frame.valid.mean())
            click.echo(f"{target}\t{frame.shape[1]}x{frame.shape[0]}\tvalid depth {valid:.1%}")
    except (ValueError, RuntimeError, ImportError) as exc:  # RealSenseError is a RuntimeError
        _fail("capture", exc)


def _frames_from_recording(realsense, path, n_frames, settings, cam2base):
    frames = []
    group = []
    for frame in realsense.iter_recording(path, settings=settings, cam2base=cam2base):
        group.append(frame)
        if len(group) == settings.n_average:
            frames.append(group[0] if len(group) == 1 else realsense.average_frames(group))
            group = []
            if len(frames) == n_frames:
                break
    if len(frames) < n_frames:
        raise ValueError(
            f"{Path(path).name} holds {len(frames)} frame(s) of {settings.n_average} averaged, "
            f"fewer than --frames {n_frames}"
        )
    return frames


# ----------------------------------------------------------------------------- pick


def _read_any_frame(path: str):
    from ..io import read_frame

    p = Path(path)
    if p.suffix.lower() in RECORDING_SUFFIXES:
        from ..adapters import realsense

        for frame in realsense.iter_recording(p, max_frames=1):
            return frame
        raise ValueError(f"{p.name} holds no frames")
    return read_frame(p)


def _score(frame, cell, cam2base, method, seed, params):
    from ..pipeline import score_frame

    approach = None
    if cell.approach_base is not None:
        approach = cam2base[:3, :3].T @ cell.approach_base
    return score_frame(frame.replace(cam2base=cam2base), params, method=method, approach=approach,
                       rng=seed)


def _scoring_params(path: str | None):
    if path is None:
        return None
    from .score import load_params

    return load_params(path, {})


@click.command()
@click.argument("frame_path", metavar="FRAME", type=click.Path(dir_okay=False))
@click.option("--robot", "host", help="Robot controller address (not needed with --dry-run).")
@click.option("--dry-run", is_flag=True, help="Print the full plan; do not connect.")
@click.option("--config", type=click.Path(dir_okay=False),
              help="Cell config (TOML); required to move the robot.")
@click.option("--method", type=click.Choice(["knn", "ransac", "sobel"]), default="sobel",
              show_default=True)
@click.option("--params", "params_path", type=click.Path(dir_okay=False),
              help="Scoring parameters (TOML, as for 'geosuction score --config').")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="JSON on stdout.")
def pick(frame_path, host, dry_run, config, method, params_path, seed, as_json):
    """Score FRAME and pick each object with a UR robot (or print the plan).

    The camera pose comes from the frame's cam2base, else from the cell
    config. Exit codes: 0 a plan (dry run) or a pick made, 1 nothing to pick or
    picked, or the robot stopped, 2 bad input, missing extra, no connection.
    """
    from ..adapters import ur

    if not dry_run and (host is None or config is None):
        _fail("pick", "moving the robot needs --robot HOST and --config cell.toml "
                      "(or use --dry-run)")
    if config is None:
        click.echo("geosuction pick: no --config: planning with the built-in defaults "
                   "(workspace +-1.3 m; no drop-off pose, so the vacuum would be released "
                   "after the lift; no capture pose)", err=True)
    try:
        cell = _load_cell(config)
        frame = _read_any_frame(frame_path)
        params = _scoring_params(params_path)
        if frame.cam2base is not None:
            cam2base = frame.cam2base
        else:
            try:
                cam2base = cell.camera_to_base()
            except ValueError:
                raise ValueError("no camera pose: the frame has no cam2base and the cell config "
                                 "has none (give --config with cam2base or a hand-eye "
                                 "calibration)") from None
        result = _score(frame, cell, cam2base, method, seed, params)
    except (ValueError, ImportError, RuntimeError) as exc:
        _fail("pick", exc)
    objects = result.objects
    if dry_run:
        plans = [ur.plan_object(o, cell, cam2base=cam2base, timestamp_s=frame.timestamp_s)
                 for o in objects]
        n_ok = sum(p.ok for obj_plans in plans for p in obj_plans)
        if as_json:
            click.echo(json.dumps({
                "frame": str(frame_path), "method": method,
                "cam2base": np.round(cam2base, 9).tolist(),
                "cell": cell.to_dict(),
                "objects": [{"index": o.index, "label": o.label, "reason": o.reason,
                             "plans": [p.to_dict() for p in obj_plans]}
                            for o, obj_plans in zip(objects, plans)],
            }))
        else:
            click.echo(ur.format_plans(objects, plans, cell))
        sys.exit(0 if n_ok else 1)
    try:
        control, receive, io = ur.connect(host)
        ur.prepare_robot(control, cell)
    except (ImportError, ur.RobotError) as exc:
        _fail("pick", exc)
    outcomes = []
    try:
        for o in objects:
            if o.grasp is None:
                click.echo(f"object {o.index}: skipped: {o.reason}", err=True)
                continue
            outcome = ur.pick_object(o, control, receive, io, cell, cam2base=cam2base,
                                     timestamp_s=frame.timestamp_s, clock=time.time)
            outcomes.append(outcome)
            _report(outcome, as_json)
    except ur.RobotError as exc:
        _fail("pick", exc, code=1)
    sys.exit(0 if any(o.status == "picked" for o in outcomes) else 1)


def _report(outcome, as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps(outcome.to_dict()))
    else:
        click.echo(f"object {outcome.object_index}: {outcome.status}"
                   + (f" ({outcome.reason})" if outcome.reason else ""))


# ----------------------------------------------------------------------------- run


@click.command()
@click.option("--robot", "host", required=True, help="Robot controller address.")
@click.option("--camera", required=True,
              help="Camera serial number, or a .db3/.bag recording to replay as the camera.")
@click.option("--prompt", help="Text naming the targets, e.g. 'aseptic cartons'.")
@click.option("--prompt-file", type=click.Path(dir_okay=False))
@click.option("--detector", type=click.Choice(["gemini", "local", "plane"]), default=None,
              help="Default: gemini with a prompt, else plane (offline).")
@click.option("--segmenter", type=click.Choice(["sam2", "grabcut"]), default=None)
@click.option("--config", required=True, type=click.Path(dir_okay=False), help="Cell config (TOML).")
@click.option("--method", type=click.Choice(["knn", "ransac", "sobel"]), default="sobel",
              show_default=True)
@click.option("--params", "params_path", type=click.Path(dir_okay=False),
              help="Scoring parameters (TOML).")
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
    one object picked, 1 nothing picked or the robot stopped, 2 bad input,
    missing extra, no camera or robot.
    """
    from ..adapters import ur

    try:
        from ..adapters import realsense
    except ImportError as exc:
        _fail("run", exc)
    try:
        cell = _load_cell(config)
        params = _scoring_params(params_path)
        settings = _settings(None if Path(camera).suffix in RECORDING_SUFFIXES else camera,
                             width, height, fps, average, spatial, temporal, hole_filling)
        replay = None
        if Path(camera).suffix.lower() in RECORDING_SUFFIXES:
            replay = realsense.iter_recording(camera, settings=settings)
        control, receive, io = ur.connect(host)
        ur.prepare_robot(control, cell)
    except (ValueError, ImportError, realsense.RealSenseError, ur.RobotError) as exc:
        _fail("run", exc)

    def capture_now():
        if cell.capture_pose is not None:
            ur.move_to(control, receive, io, cell, cell.capture_pose, "capture")
        tcp = receive.getActualTCPPose() if cell.mount == "eye_in_hand" else None
        cam2base = cell.camera_to_base(tcp)
        if replay is not None:
            try:
                frame = next(replay)
            except StopIteration:
                raise realsense.RealSenseError("the recording has no more frames") from None
            return frame.replace(cam2base=cam2base, timestamp_s=time.time())
        return realsense.capture_frame(settings, cam2base=cam2base)

    def detect(frame):
        from ..detection import detect_frame

        detection = detect_frame(frame, prompt=prompt, prompt_file=prompt_file, detector=detector,
                                 segmenter=segmenter, rng=seed)
        for note in detection.notes:
            click.echo(note, err=True)
        return detection.frame

    def score(frame):
        return _score(frame, cell, frame.cam2base, method, seed, params)

    try:
        outcomes = ur.run_cell(capture_now, detect, score, control, receive, io, cell,
                               max_cycles=max_cycles, clock=time.time,
                               log=lambda m: click.echo(m, err=True))
    except ur.RobotError as exc:
        _fail("run", exc, code=1)
    except ImportError as exc:  # a detector or segmenter extra
        _fail("run", exc)
    except (ValueError, RuntimeError, TimeoutError) as exc:  # camera, detector service
        _fail("run", exc, code=1)
    for outcome in outcomes:
        _report(outcome, as_json)
    sys.exit(0 if any(o.status == "picked" for o in outcomes) else 1)
