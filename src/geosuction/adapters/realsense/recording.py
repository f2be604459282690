"""Writing recordings: a live session to ``.db3`` (:func:`record`), or Frames through a
software device (:func:`write_recording`)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ...frame import Frame
from .common import CaptureSettings, _check_recording_path, _rs
from .live import _start_live, _wait

__all__ = ["record", "write_recording"]

def record(
    path: str | Path,
    seconds: float,
    settings: CaptureSettings | None = None,
    *,
    context: Any = None,
    clock: Callable[[], float] = time.monotonic,
    progress: Callable[[float], None] | None = None,
) -> Path:
    """Record a live session of ``seconds`` to a rosbag2 ``.db3`` file.

    The file appears only when the recording finished (written beside it
    first, then renamed). Returns the path.
    """
    from ...io import atomic_path

    path = _check_recording_path(path, for_writing=True)
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be positive, got {seconds}")
    settings = CaptureSettings() if settings is None else settings
    with atomic_path(path, suffix=".db3") as tmp:
        tmp.unlink()  # librealsense creates the file itself
        pipeline = _start_live(settings, context, record_to=str(tmp))
        try:
            start = clock()
            while (elapsed := clock() - start) < seconds:
                _wait(pipeline, settings.timeout_ms)
                if progress is not None:
                    progress(min(elapsed / seconds, 1.0))
        finally:
            pipeline.stop()
            del pipeline  # the recorder closes its file when released
    return path


def _software_stream(rs: Any, kind: Any, uid: int, fmt: Any, bpp: int, K: Any, h: int, w: int,
                     fps: int) -> Any:
    """A ``rs.video_stream`` of the frame grid with pinhole intrinsics ``K`` (no distortion)."""
    intr = rs.intrinsics()
    intr.width, intr.height = w, h
    intr.fx, intr.fy, intr.ppx, intr.ppy = K.fx, K.fy, K.cx, K.cy
    intr.model = rs.distortion.none
    intr.coeffs = [0.0] * 5
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, 0, uid
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = w, h, fps, bpp, fmt
    vs.intrinsics = intr
    return vs


def _depth_units(frame: Frame, k: int, depth_scale_m: float) -> np.ndarray:
    """(H, W) uint16 depth in units of ``depth_scale_m`` (0 = invalid); ``ValueError`` on overflow."""
    depth = frame.depth_m
    ok = np.isfinite(depth) & (depth > 0)
    units = np.where(ok, np.rint(np.where(ok, depth, 0.0) / depth_scale_m), 0)
    if units.max(initial=0) > 65535:
        raise ValueError(
            f"frame {k}: depth {float(depth[ok].max()):.2f} m does not fit uint16 "
            f"at {depth_scale_m} m per unit"
        )
    return np.ascontiguousarray(units.astype(np.uint16))


def _push(rs: Any, sensor: Any, prof: Any, pixels: np.ndarray, bpp: int, stamp_ms: float, k: int,
          depth_scale_m: float) -> None:
    """Hand one image to a software sensor (the recorder attached to its device writes it)."""
    vf = rs.software_video_frame()
    vf.pixels = pixels
    vf.bpp = bpp
    vf.stride = pixels.shape[1] * bpp
    vf.timestamp = float(stamp_ms)
    vf.domain = rs.timestamp_domain.system_time
    vf.frame_number = k
    vf.profile = prof.as_video_stream_profile()
    if bpp == 2:
        vf.depth_units = float(depth_scale_m)
    sensor.on_video_frame(vf)


def _open_software_device(rs: Any, tmp: Path, K: Any, h: int, w: int, fps: int,
                          depth_scale_m: float, serial: str) -> tuple[Any, ...]:
    """A started depth + colour software device recorded to ``tmp``.

    Returns ``(depth sensor, colour sensor, depth profile, colour profile,
    recorder)``; colour and depth share the grid and ``K`` (identity extrinsics).
    """
    device = rs.software_device()
    device.register_info(rs.camera_info.name, "geosuction software device")
    device.register_info(rs.camera_info.serial_number, serial)
    dsensor = device.add_sensor("Depth")
    csensor = device.add_sensor("Color")
    dprof = dsensor.add_video_stream(
        _software_stream(rs, rs.stream.depth, 0, rs.format.z16, 2, K, h, w, fps), True)
    cprof = csensor.add_video_stream(
        _software_stream(rs, rs.stream.color, 1, rs.format.rgb8, 3, K, h, w, fps), True)
    dsensor.add_read_only_option(rs.option.depth_units, float(depth_scale_m))
    ext = rs.extrinsics()
    ext.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    ext.translation = [0.0, 0.0, 0.0]
    dprof.register_extrinsics_to(cprof, ext)
    recorder = rs.recorder(str(tmp), device)
    dsensor.open(dprof)
    csensor.open(cprof)
    dsensor.start(lambda f: None)
    csensor.start(lambda f: None)
    return dsensor, csensor, dprof, cprof, recorder


def write_recording(
    path: str | Path,
    frames: Iterable[Frame],
    *,
    depth_scale_m: float = 0.001,
    fps: int = 30,
    serial: str = "geosuction-synthetic",
) -> Path:
    """Write frames to a rosbag2 ``.db3`` recording through a software device.

    Depth is quantised to ``depth_scale_m`` units (uint16, so at most
    65535 units: 65.5 m at 1 mm); invalid depth becomes 0. Colour and depth
    share the frame's grid and intrinsics (identity extrinsics). Timestamps
    come from ``frame.timestamp_s`` (strictly increasing, else ``ValueError``)
    or, when absent, from ``fps``.
    Written atomically; returns the path.
    """
    rs = _rs()
    from ...io import atomic_path

    path = _check_recording_path(path, for_writing=True)
    if not (np.isfinite(depth_scale_m) and depth_scale_m > 0):
        raise ValueError(f"depth_scale_m must be positive, got {depth_scale_m}")
    frames = iter(frames)
    try:
        first = next(frames)
    except StopIteration:
        raise ValueError("frames is empty: nothing to record") from None
    K = first.intrinsics
    h, w = first.shape
    with atomic_path(path, suffix=".db3") as tmp:
        tmp.unlink()
        dsensor, csensor, dprof, cprof, recorder = _open_software_device(
            rs, tmp, K, h, w, fps, depth_scale_m, serial)
        last_ms = -math.inf
        try:
            for k, frame in enumerate(_chain(first, frames)):
                if frame.shape != (h, w) or frame.intrinsics != K:
                    raise ValueError(f"frame {k} differs in size or intrinsics from frame 0")
                units = _depth_units(frame, k, depth_scale_m)
                stamp_ms = (frame.timestamp_s * 1000.0 if frame.timestamp_s is not None
                            else k * 1000.0 / fps)
                if stamp_ms <= last_ms:
                    raise ValueError(
                        f"frame {k}: timestamp_s {stamp_ms / 1000.0} is not after the previous "
                        "frame's; playback pairs frames by time (clear timestamp_s to use fps)"
                    )
                last_ms = stamp_ms
                _push(rs, dsensor, dprof, units, 2, stamp_ms, k, depth_scale_m)
                _push(rs, csensor, cprof, np.ascontiguousarray(frame.rgb), 3, stamp_ms, k,
                      depth_scale_m)
        finally:
            for sensor in (dsensor, csensor):
                sensor.stop()
                sensor.close()
            recorder.pause()
            del recorder
    return path


def _chain(first: Frame, rest: Iterator[Frame]) -> Iterator[Frame]:
    yield first
    yield from rest
