"""What ``geosuction pick`` and ``geosuction run`` call: read or capture, score, plan, pick.

Each command makes one call here and formats what it returns; everything a
pick needs (the camera pose the cell trusts, the approach the cell fixes,
the connection, the TCP offset) is decided here, so other programs get the
same behaviour from Python.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ...cell import CellConfig
from ...frame import Frame
from ...result import FrameResult, ObjectResult
from ..realsense.common import RECORDING_SUFFIXES
from .execution import PickOutcome, move_to, pick_object, prepare_robot
from .loop import run_cell
from .planning import PickPlan, plan_object

__all__ = ["DRY_RUN_DEFAULTS", "PickReport", "pick", "read_any_frame", "run", "score_for_cell"]

#: The cell a dry run without ``--config`` plans with: the built-in defaults, no seal
#: sensor (acknowledged: nothing moves), and the frame's own cam2base (there is no other).
DRY_RUN_DEFAULTS = {"seal_check": "none", "acknowledge_unverified_picks": True,
                    "trust_frame_cam2base": True}


@dataclass(frozen=True, eq=False)
class PickReport:
    """What :func:`pick` did: the scored frame, the camera pose used, plans or outcomes."""

    frame: Frame
    cam2base: np.ndarray
    result: FrameResult
    plans: list[list[PickPlan]] | None = None
    outcomes: list[PickOutcome] = field(default_factory=list)

    @property
    def n_executable(self) -> int:
        """Executable plans of a dry run (0 when nothing could be picked)."""
        return sum(p.ok for obj_plans in self.plans or [] for p in obj_plans)


def read_any_frame(path: str | Path) -> Frame:
    """A frame from an ``.npz`` file, or the first frame of a ``.db3``/``.bag`` recording."""
    from ...io import read_frame

    p = Path(path)
    if p.suffix.lower() in RECORDING_SUFFIXES:
        from .. import realsense

        for frame in realsense.iter_recording(p, max_frames=1):
            return frame
        raise ValueError(f"{p.name} holds no frames")
    return read_frame(p)


def score_for_cell(frame: Frame, cell: CellConfig, cam2base: np.ndarray, *, method: str,
                   params: Any = None, seed: int | None = 0) -> FrameResult:
    """Score ``frame`` posed at ``cam2base``, with the cell's fixed approach when it has one."""
    from ...pipeline import score_frame

    approach = None
    if cell.approach_base is not None:
        approach = cam2base[:3, :3].T @ cell.approach_base
    return score_frame(frame.replace(cam2base=cam2base), params, method=method, approach=approach,
                       rng=seed)


def _ur() -> Any:
    """The package (so ``geosuction.adapters.ur.connect`` can be swapped, e.g. in tests)."""
    from .. import ur

    return ur


def pick(
    frame_path: str | Path,
    cell: CellConfig,
    *,
    host: str | None = None,
    dry_run: bool = False,
    method: str = "sobel",
    params: Any = None,
    seed: int | None = 0,
    on_outcome: Callable[[PickOutcome], None] | None = None,
    on_skip: Callable[[ObjectResult], None] | None = None,
    clock: Callable[[], float] = time.time,
) -> PickReport:
    """Score a frame and pick each object with the robot at ``host`` (or only plan: ``dry_run``).

    The camera pose is :meth:`CellConfig.choose_cam2base` of the frame's
    (the cell's calibration unless the cell trusts frames). ``on_outcome`` is
    called after each pick, ``on_skip`` for each object without a grasp.
    ``ValueError`` for bad input; :class:`RobotError` when the robot stopped
    (its ``outcome`` is the aborted pick); ``ImportError`` without the extra.
    """
    frame = read_any_frame(frame_path)
    cam2base = cell.choose_cam2base(frame.cam2base)
    result = score_for_cell(frame, cell, cam2base, method=method, params=params, seed=seed)
    if dry_run:
        plans = [plan_object(o, cell, cam2base=cam2base, timestamp_s=frame.timestamp_s)
                 for o in result.objects]
        return PickReport(frame, cam2base, result, plans=plans)
    if host is None:
        raise ValueError("moving the robot needs a robot address")
    control, receive, io = _ur().connect(host)
    prepare_robot(control, cell)
    outcomes: list[PickOutcome] = []
    for obj in result.objects:
        if obj.grasp is None:
            if on_skip is not None:
                on_skip(obj)
            continue
        outcome = pick_object(obj, control, receive, io, cell, cam2base=cam2base,
                              timestamp_s=frame.timestamp_s, clock=clock)
        outcomes.append(outcome)
        if on_outcome is not None:
            on_outcome(outcome)
    return PickReport(frame, cam2base, result, outcomes=outcomes)


def _camera(camera: str, settings: Any) -> Callable[[np.ndarray], Frame]:
    """``capture(cam2base) -> Frame`` for a camera serial or a replayed recording."""
    from .. import realsense

    if Path(camera).suffix.lower() not in RECORDING_SUFFIXES:
        settings = replace(settings, serial=camera)
        return lambda cam2base: realsense.capture_frame(settings, cam2base=cam2base)
    settings = replace(settings, serial=None)
    replay = realsense.iter_recording(camera, settings=settings)

    def next_frame(cam2base: np.ndarray) -> Frame:
        try:
            frame = next(replay)
        except StopIteration:
            raise realsense.RealSenseError("the recording has no more frames") from None
        return frame.replace(cam2base=cam2base, timestamp_s=time.time())

    return next_frame


def run(
    host: str,
    camera: str,
    cell: CellConfig,
    *,
    settings: Any,
    prompt: str | None = None,
    prompt_file: str | Path | None = None,
    detector: str | None = None,
    segmenter: str | None = None,
    method: str = "sobel",
    params: Any = None,
    seed: int | None = 0,
    max_cycles: int = 10,
    log: Callable[[str], None] = print,
) -> list[PickOutcome]:
    """The closed loop of :func:`~geosuction.adapters.ur.run_cell` on a camera and a robot.

    ``camera`` is a serial number, or a ``.db3``/``.bag`` recording replayed
    as the camera (frame by frame, stamped with the current time). Each
    capture moves to the cell's capture pose first and takes ``cam2base``
    from the cell's calibration and, eye-in-hand, the TCP pose read from the
    robot. ``settings``: a :class:`~geosuction.adapters.realsense.CaptureSettings`
    (its serial is taken from ``camera``).
    """
    from ...perception import detect_frame

    capture_frame = _camera(camera, settings)
    control, receive, io = _ur().connect(host)
    prepare_robot(control, cell)

    def capture_now() -> Frame:
        if cell.capture_pose is not None:
            move_to(control, receive, io, cell, cell.capture_pose, "capture")
        tcp = receive.getActualTCPPose() if cell.mount == "eye_in_hand" else None
        return capture_frame(cell.camera_to_base(tcp))

    def detect(frame: Frame) -> Frame:
        detection = detect_frame(frame, prompt=prompt, prompt_file=prompt_file, detector=detector,
                                 segmenter=segmenter, rng=seed)
        for note in detection.notes:
            log(note)
        return detection.frame

    def score(frame: Frame) -> FrameResult:
        return score_for_cell(frame, cell, frame.cam2base, method=method, params=params, seed=seed)

    return run_cell(capture_now, detect, score, control, receive, io, cell,
                    max_cycles=max_cycles, clock=time.time, log=log)
