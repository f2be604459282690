"""The closed loop: capture, detect, score, pick each object, re-capture when the scene changed."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ...cell import CellConfig
from .execution import PickOutcome, pick_object
from .failsafe import Link, abort

__all__ = ["run_cell", "scene_changed"]

logger = logging.getLogger(__name__)


def scene_changed(
    depth_before_m: np.ndarray,
    depth_after_m: np.ndarray,
    ignore: np.ndarray | None = None,
    *,
    tol_m: float = 0.01,
    min_fraction: float = 0.005,
) -> bool:
    """Whether the depth moved by more than ``tol_m`` on more than ``min_fraction`` of pixels.

    ``depth_*_m`` are (H, W) float metres; ``ignore`` (H, W) bool excludes
    pixels (the picked object's mask). Pixels without depth in either image
    are not compared; different shapes or nothing to compare count as changed.
    """
    a = np.asarray(depth_before_m, dtype=np.float32)
    b = np.asarray(depth_after_m, dtype=np.float32)
    if a.shape != b.shape:
        return True
    both = np.isfinite(a) & np.isfinite(b) & (a > 0) & (b > 0)
    if ignore is not None:
        both &= ~np.asarray(ignore, dtype=bool)
    n = int(both.sum())
    if n == 0:
        return True
    moved = int((np.abs(a - b)[both] > tol_m).sum())
    return moved > min_fraction * n


def _cycle(frame: Any, cycle: int, capture: Callable[[], Any], score: Callable[[Any], Any],
           pick: Callable[[Any, Any], PickOutcome], outcomes: list[PickOutcome],
           log: Callable[[str], None]) -> tuple[Any, bool]:
    """One detection cycle on a detected ``frame``: (next frame, whether anything was left)."""
    result = score(frame)
    todo = [o for o in result.objects if o.grasp is not None]
    for o in result.objects:
        if o.grasp is None:
            log(f"cycle {cycle}: object {o.index} skipped: {o.reason}")
    if not todo:
        log(f"cycle {cycle}: nothing to pick")
        return frame, False
    after = frame
    for obj in todo:
        outcome = pick(obj, frame)
        outcomes.append(outcome)
        log(f"cycle {cycle}: object {obj.index}: {outcome.status}"
            + (f" ({outcome.reason})" if outcome.reason else ""))
        after = capture()
        mask = frame.masks[obj.index] if frame.masks is not None else None
        if scene_changed(frame.depth_m, after.depth_m, mask):
            return after, True  # detect and score again from the new view
    return after, True


def run_cell(
    capture: Callable[[], Any],
    detect: Callable[[Any], Any],
    score: Callable[[Any], Any],
    control: Any,
    receive: Any,
    io: Any,
    config: CellConfig,
    *,
    max_cycles: int = 10,
    clock: Callable[[], float] | None = None,
    sleep: Callable[[float], None] = time.sleep,
    log: Callable[[str], None] = logger.info,
) -> list[PickOutcome]:
    """Closed loop: capture, detect, score, pick each object, re-capture when the scene changed.

    ``capture() -> Frame`` (with ``cam2base``, which the loop trusts: the
    capture function computes it from the cell), ``detect(frame) -> Frame``
    with masks, ``score(frame) -> FrameResult``. After each pick a new frame
    is captured; when the depth outside the picked object changed
    (:func:`scene_changed`) the remaining objects are detected and scored
    again from it. Stops when a fresh capture finds nothing to pick or after
    ``max_cycles`` detection cycles.

    The loop runs inside one ``try`` as a pick does: whatever interrupts it
    (a camera or detector error, Ctrl-C) first stops the arm and switches the
    vacuum off, then propagates with the report as a note; an aborted pick's
    :class:`RobotError` propagates as it is.
    """
    link = Link(control, receive, io, config, sleep, where="closed loop")

    def pick(obj: Any, frame: Any) -> PickOutcome:
        return pick_object(obj, control, receive, io, config, cam2base=frame.cam2base,
                           timestamp_s=frame.timestamp_s, clock=clock, sleep=sleep)

    outcomes: list[PickOutcome] = []
    try:
        link.doing = "capturing"
        frame = capture()
        for cycle in range(max_cycles):
            link.doing = f"detecting and scoring (cycle {cycle})"
            frame, more = _cycle(detect(frame), cycle, capture, score, pick, outcomes, log)
            if not more:
                break
    except BaseException as exc:
        abort(link, exc, convert=False)
    return outcomes
