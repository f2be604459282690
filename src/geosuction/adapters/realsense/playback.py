"""Playing ``.db3`` (and older ``.bag``) recordings back as frames, without a device."""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ...frame import Frame
from .common import (
    CaptureSettings,
    RealSenseError,
    _aligner,
    _check_recording_path,
    _depth_scale,
    _filters,
    _rs,
    frameset_to_frame,
)

__all__ = ["DRAIN_S", "iter_recording"]

logger = logging.getLogger(__name__)

#: Seconds a playback closed early keeps reading to its end before it is stopped.
DRAIN_S = 10.0



def iter_recording(
    path: str | Path,
    *,
    settings: CaptureSettings | None = None,
    max_frames: int | None = None,
    cam2base: np.ndarray | None = None,
    timeout_ms: int = 2000,
    max_retries: int = 2,
) -> Iterator[Frame]:
    """Play a ``.db3`` (or older ``.bag``) recording back as frames, no device needed.

    Playback runs as fast as the consumer reads (not in real time). A frame is
    yielded for each depth/colour pair whose timestamps agree to within half a
    frame interval; the pipeline's repeats of one stream while the other
    advances are skipped.

    librealsense 2.59's playback occasionally starts late and loses the
    opening frames (a race inside the library, seen here in about 1 start in
    30). A probe pass (no conversion; repeated until it delivers as many
    pairs as the ``.db3`` index records) finds the recording's first pair; a
    pass that starts later is restarted (up to ``max_retries`` times) before
    it yields anything. Frames that still could not be played are reported
    with a logged warning. A playback closed early keeps reading to the end
    of the file (at most ``DRAIN_S`` seconds) before it is stopped.

    Parameters
    ----------
    path : str or Path
        The recording.
    settings : CaptureSettings, optional
        Only the spatial and hole-filling switches are used here; the temporal
        filter needs a live stream and is refused (``ValueError``).
    max_frames : int, optional
        Stop after this many frames.
    cam2base : (4, 4) float64, optional
        Camera pose stored in every frame.
    timeout_ms : int
        The end of the file is taken as no frame arriving within this time.

    Yields
    ------
    Frame
        Depth aligned to colour, metres from the recorded depth scale.
    """
    path = _check_recording_path(path, for_writing=False)
    settings = CaptureSettings() if settings is None else settings
    if settings.temporal:
        raise ValueError("the temporal filter needs a live stream; in playback use averaging")
    expected = _recorded_pairs(path)
    # librealsense 2.59 sometimes starts a playback late (the first frames never
    # arrive). A late start only ever skips frames, so a probe pass that delivers
    # every recorded pair knows the recording's first pair; a pass that starts
    # later than that is restarted before it yields anything.
    first = _first_pair(path, timeout_ms, expected, max_retries)
    n = 0
    for attempt in range(max_retries + 1):
        started = False
        with contextlib.closing(_play_once(path, settings, cam2base, timeout_ms)) as pairs:
            for depth_ts, _colour_ts, frame in pairs:
                if not started:
                    if first is not None and depth_ts > first[0] + 1e-6 and attempt < max_retries:
                        logger.info("%s: playback started late; playing it again", path.name)
                        break
                    started = True
                frame.meta["source"] = f"{path}#{n}"
                yield frame
                n += 1
                if max_frames is not None and n >= max_frames:
                    return
        if started:
            break
    if expected is not None and n < expected and max_frames is None:
        logger.warning("%s: %d of %d recorded frames could not be played back", path.name,
                       expected - n, expected)


def _first_pair(path: Path, timeout_ms: int, expected: int | None,
                retries: int) -> tuple[float, float] | None:
    """Timestamps (ms) of the recording's first depth/colour pair, from probe passes.

    Each probe plays the whole file without converting frames; a probe that
    delivers all ``expected`` pairs (or any probe, when the count is unknown)
    is trusted, else the earliest first pair seen is used.
    """
    seen = []
    for _ in range(retries + 1):
        pairs = list(_play_once(path, None, None, timeout_ms, convert=False))
        if pairs:
            seen.append(pairs[0])
            if expected is None or len(pairs) >= expected:
                return pairs[0]
    return min(seen, default=None)


def _recorded_pairs(path: Path) -> int | None:
    """min(depth frames, colour frames) recorded in a rosbag2 ``.db3`` (None if unknown)."""
    if path.suffix != ".db3":
        return None
    import sqlite3

    try:
        with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as db:
            rows = db.execute(
                "SELECT t.name, COUNT(m.id) FROM topics t JOIN messages m ON m.topic_id = t.id "
                "WHERE t.name LIKE '%/image/data%' GROUP BY t.name"
            ).fetchall()
    except sqlite3.Error:
        return None
    depth = sum(c for name, c in rows if "/Depth_" in name)
    colour = sum(c for name, c in rows if "/Color_" in name)
    return min(depth, colour) if depth and colour else None


def _start_playback(path: Path) -> tuple[Any, Any, Any]:
    """Start a non-real-time playback of ``path``: ``(pipeline, profile, playback device)``."""
    rs = _rs()
    config = rs.config()
    config.enable_device_from_file(str(path), repeat_playback=False)
    pipeline = rs.pipeline()
    try:
        # Resolve first so playback is switched out of real time before the first
        # frame is read (setting it after start() loses the opening frames).
        config.resolve(rs.pipeline_wrapper(pipeline)).get_device().as_playback().set_real_time(
            False
        )
        profile = pipeline.start(config)
    except RuntimeError as exc:
        raise RealSenseError(f"cannot play {path.name}: {exc}") from None
    return pipeline, profile, profile.get_device().as_playback()


def _next_frameset(pipeline: Any, playback: Any, timeout_ms: int) -> Any:
    """The next frameset, or None at the end of the file (or after ``timeout_ms`` without one)."""
    rs = _rs()
    waited = 0
    while waited < timeout_ms:
        ok, frameset = pipeline.try_wait_for_frames(100)
        if ok:
            return frameset
        if playback.current_status() == rs.playback_status.stopped:
            return None  # end of the file
        waited += 100
    return None


def _play_once(
    path: Path, settings: CaptureSettings | None, cam2base: np.ndarray | None, timeout_ms: int,
    *, convert: bool = True,
) -> Iterator[Any]:
    """Yield ``(depth_ts_ms, colour_ts_ms, Frame)`` per matched pair (no Frame if not convert)."""
    rs = _rs()
    pipeline, profile, playback = _start_playback(path)
    try:
        streams = {s.stream_type(): s for s in profile.get_streams()}
        missing = [n for n, s in (("depth", rs.stream.depth), ("colour", rs.stream.color))
                   if s not in streams]
        if missing:
            raise RealSenseError(f"{path.name} has no {' or '.join(missing)} stream")
        tol_ms = 500.0 / max(streams[rs.stream.color].fps(), streams[rs.stream.depth].fps(), 1)
        scale = _depth_scale(pipeline)
        last = (-math.inf, -math.inf)
        while True:
            frameset = _next_frameset(pipeline, playback, timeout_ms)
            if frameset is None:
                break
            d, c = frameset.get_depth_frame(), frameset.get_color_frame()
            if not d or not c:
                continue
            t_d, t_c = float(d.get_timestamp()), float(c.get_timestamp())
            del d, c
            if abs(t_d - t_c) > tol_ms or t_d <= last[0] or t_c <= last[1]:
                continue
            last = (t_d, t_c)
            if not convert:
                del frameset
                yield t_d, t_c
                continue
            # Fresh processing blocks per frame: a block keeps its last input alive,
            # and a held frame stalls non-real-time playback.
            frame = frameset_to_frame(frameset, align=_aligner(profile), depth_scale_m=scale,
                                      filters=_filters(settings), cam2base=cam2base,
                                      source=str(path))
            del frameset
            yield t_d, t_c, frame
    finally:
        # Play to the end before stopping (for at most DRAIN_S): stopping a
        # playback mid-file crashed librealsense 2.59 here once, under load.
        deadline = time.monotonic() + DRAIN_S
        while (time.monotonic() < deadline
               and _next_frameset(pipeline, playback, timeout_ms) is not None):
            pass
        pipeline.stop()
