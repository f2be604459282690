"""Intel RealSense capture and recordings as :class:`~geosuction.frame.Frame` s.

Needs the ``realsense`` extra (``pip install 'geosuction[realsense]'``, which
brings ``pyrealsense2``; on Linux the system also needs ``libusb-1.0-0``).

Three entry points, all returning core types:

- :func:`capture_frame` grabs one frame (optionally the average of N) from a
  live camera or from any started ``pyrealsense2.pipeline`` you pass in;
- :func:`record` writes a live session to a rosbag2 ``.db3`` file
  (librealsense 2.59 writes ``.db3`` only; it still *reads* ROS1 ``.bag``);
- :func:`iter_recording` plays a ``.db3`` or ``.bag`` back, frame by frame,
  without a device; :func:`write_recording` turns Frames into a ``.db3`` through
  a ``pyrealsense2.software_device`` (synthetic recordings, tests, demos).

Every frame has depth aligned to the colour grid, depth in metres from the
device's own depth scale (never an assumed 1 mm) and the pinhole intrinsics of
the colour stream as reported by the device. The colour stream's distortion
model and coefficients are kept in ``frame.meta["distortion"]``; the core uses
the pinhole part only (D455 colour distortion is small).

>>> from geosuction.adapters.realsense import iter_recording  # doctest: +SKIP
>>> for frame in iter_recording("run.db3"):  # doctest: +SKIP
...     print(frame.timestamp_s, frame.shape)
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..frame import Frame, Intrinsics

__all__ = [
    "D455_MODES",
    "CaptureSettings",
    "RealSenseError",
    "average_frames",
    "capture_frame",
    "capture_frames",
    "check_device",
    "frameset_to_frame",
    "iter_recording",
    "list_devices",
    "record",
    "write_recording",
]

logger = logging.getLogger(__name__)

#: (width, height, fps) depth+colour modes a D455/D455f streams at on USB 3.
D455_MODES = ((848, 480, 30), (1280, 720, 30), (640, 480, 30), (848, 480, 15), (1280, 720, 15),
              (640, 480, 15))
#: Modes that fit a USB 2 link for depth + colour together (conservative).
USB2_MODES = ((640, 480, 15), (640, 480, 6), (424, 240, 30), (480, 270, 30))

RECORDING_SUFFIXES = (".db3", ".bag")
#: Seconds a playback closed early keeps reading to its end before it is stopped.
DRAIN_S = 10.0


class RealSenseError(RuntimeError):
    """A camera or recording problem, with a message saying what to do."""


def _rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "geosuction.adapters.realsense needs pyrealsense2: "
            "pip install 'geosuction[realsense]' (Linux also needs libusb-1.0-0)"
        ) from exc
    return rs


@dataclass(frozen=True)
class CaptureSettings:
    """How to stream from a RealSense camera.

    Parameters
    ----------
    width, height, fps : int
        Colour and depth mode; the D455 default is 848x480 at 30 fps (1280x720
        at 30 fps also works on USB 3).
    serial : str, optional
        Pick this camera; None takes the only one connected (an error when
        several are).
    spatial, temporal, hole_filling : bool
        librealsense post-processing filters, applied to depth before it is
        aligned to colour (the order Intel recommends).
    n_average : int
        Frames averaged per captured frame (per-pixel mean of valid depths; a
        pixel is valid when at least half of the frames saw it); >= 1.
    warmup_frames : int
        Frames dropped after starting so auto exposure settles.
    timeout_ms : int
        How long to wait for one frameset.
    """

    width: int = 848
    height: int = 480
    fps: int = 30
    serial: str | None = None
    spatial: bool = False
    temporal: bool = False
    hole_filling: bool = False
    n_average: int = 1
    warmup_frames: int = 15
    timeout_ms: int = 5000

    def __post_init__(self) -> None:
        for name in ("width", "height", "fps", "n_average", "timeout_ms"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not isinstance(self.warmup_frames, (int, np.integer)) or self.warmup_frames < 0:
            raise ValueError(f"warmup_frames must be >= 0, got {self.warmup_frames!r}")


# ----------------------------------------------------------------------------- devices


def list_devices(context: Any = None) -> list[dict[str, str]]:
    """Connected RealSense devices as dicts (name, serial, usb, firmware)."""
    rs = _rs()
    context = rs.context() if context is None else context
    out = []
    for dev in context.query_devices():
        out.append({
            "name": _info(dev, rs.camera_info.name),
            "serial": _info(dev, rs.camera_info.serial_number),
            "usb": _info(dev, rs.camera_info.usb_type_descriptor),
            "firmware": _info(dev, rs.camera_info.firmware_version),
        })
    return out


def _info(dev: Any, key: Any) -> str:
    try:
        if dev.supports(key):
            return str(dev.get_info(key))
    except RuntimeError:
        pass
    return ""


def check_device(settings: CaptureSettings, context: Any = None) -> dict[str, str]:
    """Find the camera ``settings`` asks for, or raise :class:`RealSenseError` saying why.

    Checks, in order: a device is connected; the serial matches one (or there
    is exactly one when no serial is given); the requested mode is one the
    link can carry (USB 2 carries far less than USB 3) and one the sensors
    offer. Returns the chosen device's info dict.
    """
    rs = _rs()
    context = rs.context() if context is None else context
    devices = list(context.query_devices())
    if not devices:
        raise RealSenseError(
            "no RealSense device found: check the cable (USB 3), that no other program "
            "holds the camera, and the udev rules (librealsense's 99-realsense-libusb.rules)"
        )
    infos = [(d, _info(d, rs.camera_info.serial_number)) for d in devices]
    if settings.serial is not None:
        chosen = [d for d, s in infos if s == settings.serial]
        if not chosen:
            raise RealSenseError(
                f"no RealSense device with serial {settings.serial}; connected: "
                + ", ".join(s or "?" for _, s in infos)
            )
        dev = chosen[0]
    else:
        if len(devices) > 1:
            raise RealSenseError(
                "several RealSense devices connected ("
                + ", ".join(s or "?" for _, s in infos)
                + "): choose one with --serial"
            )
        dev = devices[0]
    info = {
        "name": _info(dev, rs.camera_info.name),
        "serial": _info(dev, rs.camera_info.serial_number),
        "usb": _info(dev, rs.camera_info.usb_type_descriptor),
    }
    mode = (settings.width, settings.height, settings.fps)
    usb = info["usb"]
    if usb.startswith("2") and mode not in USB2_MODES:
        raise RealSenseError(
            f"camera {info['serial']} is on USB {usb}, which lacks the bandwidth for "
            f"{settings.width}x{settings.height} at {settings.fps} fps depth + colour: plug "
            "it into a USB 3 port with a USB 3 cable, or use 640x480 at 15 fps"
        )
    supported = _supported_modes(dev)
    for stream in ("depth", "color"):
        if supported.get(stream) and mode not in supported[stream]:
            offered = sorted(supported[stream], key=lambda m: (-m[0] * m[1], -m[2]))[:8]
            raise RealSenseError(
                f"camera {info['serial']} does not offer {stream} at {settings.width}x"
                f"{settings.height} {settings.fps} fps; it offers e.g. "
                + ", ".join(f"{w}x{h}@{f}" for w, h, f in offered)
            )
    return info


def _supported_modes(dev: Any) -> dict[str, set[tuple[int, int, int]]]:
    rs = _rs()
    wanted = {rs.stream.depth: ("depth", rs.format.z16), rs.stream.color: ("color", rs.format.rgb8)}
    modes: dict[str, set[tuple[int, int, int]]] = {}
    for sensor in dev.query_sensors():
        for profile in sensor.get_stream_profiles():
            key = wanted.get(profile.stream_type())
            if key is None or profile.format() != key[1] or not profile.is_video_stream_profile():
                continue
            vp = profile.as_video_stream_profile()
            modes.setdefault(key[0], set()).add((vp.width(), vp.height(), profile.fps()))
    return modes


# ----------------------------------------------------------------------------- conversion


def _filters(settings: CaptureSettings) -> list[Any]:
    rs = _rs()
    blocks = []
    if settings.spatial:
        blocks.append(rs.spatial_filter())
    if settings.temporal:
        blocks.append(rs.temporal_filter())
    if settings.hole_filling:
        blocks.append(rs.hole_filling_filter())
    return blocks


def _colour_to_rgb(colour_frame: Any) -> np.ndarray:
    import cv2

    rs = _rs()
    fmt = colour_frame.profile.format()
    data = np.asanyarray(colour_frame.get_data())
    if fmt == rs.format.rgb8:
        return np.array(data, dtype=np.uint8, copy=True)
    if fmt == rs.format.bgr8:
        return np.ascontiguousarray(data[..., ::-1])
    if fmt == rs.format.rgba8:
        return np.ascontiguousarray(data[..., :3])
    if fmt == rs.format.bgra8:
        return np.ascontiguousarray(data[..., 2::-1])
    if fmt == rs.format.yuyv:
        h, w = colour_frame.get_height(), colour_frame.get_width()
        return cv2.cvtColor(np.asarray(data, np.uint8).reshape(h, w, 2), cv2.COLOR_YUV2RGB_YUYV)
    if fmt == rs.format.y8:
        return np.repeat(np.asarray(data, np.uint8)[..., None], 3, axis=2)
    raise RealSenseError(f"colour format {fmt} is not supported (use rgb8, bgr8, rgba8, yuyv)")


def frameset_to_frame(
    frameset: Any,
    *,
    align: Any,
    depth_scale_m: float,
    filters: Iterable[Any] = (),
    source: str = "realsense",
    cam2base: np.ndarray | None = None,
) -> Frame:
    """Turn one ``pyrealsense2.composite_frame`` into a :class:`Frame`.

    Parameters
    ----------
    frameset : pyrealsense2.composite_frame
        Holding a z16 depth frame and a colour frame.
    align : pyrealsense2.align
        ``rs.align(rs.stream.color)``, reused across frames.
    depth_scale_m : float
        Metres per depth unit, from the device (``depth_sensor.get_depth_scale()``).
    filters : iterable of pyrealsense2 filters
        Applied to the frameset (its depth) before alignment.

    Returns
    -------
    Frame
        ``rgb`` (H, W, 3) uint8 and ``depth_m`` (H, W) float32 metres on the
        colour grid (0 = no depth), colour intrinsics, ``timestamp_s`` from the
        frame's timestamp (milliseconds in librealsense), provenance in ``meta``.
    """
    for block in filters:
        frameset = block.process(frameset).as_frameset()
    aligned = align.process(frameset)
    depth = aligned.get_depth_frame()
    colour = aligned.get_color_frame()
    if not depth or not colour:
        raise RealSenseError("frameset lacks a depth or a colour frame")
    raw = np.asanyarray(depth.get_data())
    depth_m = raw.astype(np.float32) * np.float32(depth_scale_m)
    rgb = _colour_to_rgb(colour)
    ci = colour.profile.as_video_stream_profile().get_intrinsics()
    intrinsics = Intrinsics(
        fx=float(ci.fx), fy=float(ci.fy), cx=float(ci.ppx), cy=float(ci.ppy),
        width=int(ci.width), height=int(ci.height),
    )
    meta = {
        "source": source,
        "depth_scale_m": float(depth_scale_m),
        "distortion": {"model": str(ci.model), "coeffs": [float(c) for c in ci.coeffs]},
        "frame_number": {"depth": int(depth.get_frame_number()),
                         "color": int(colour.get_frame_number())},
        "timestamp_domain": str(colour.get_frame_timestamp_domain()),
    }
    return Frame(
        rgb=rgb, depth_m=depth_m, intrinsics=intrinsics, cam2base=cam2base,
        timestamp_s=float(colour.get_timestamp()) / 1000.0, meta=meta,
    )


def average_frames(frames: list[Frame]) -> Frame:
    """Per-pixel mean of the valid depths of several frames of one grid.

    A pixel is valid when at least half of the frames (rounded up) have a
    depth there; elsewhere it is 0. Colour and metadata come from the last
    frame; ``meta["n_averaged"]`` records the count.
    """
    if not frames:
        raise ValueError("frames is empty")
    shape = frames[0].shape
    for f in frames:
        if f.shape != shape:
            raise ValueError(f"frames differ in size: {f.shape} vs {shape}")
    depths = np.stack([f.depth_m for f in frames])
    ok = np.isfinite(depths) & (depths > 0)
    count = ok.sum(axis=0)
    total = np.where(ok, depths, 0.0).sum(axis=0, dtype=np.float64)
    need = math.ceil(len(frames) / 2)
    mean = np.where(count >= need, total / np.maximum(count, 1), 0.0).astype(np.float32)
    last = frames[-1]
    return last.replace(depth_m=mean, meta={**last.meta, "n_averaged": len(frames)})


# ----------------------------------------------------------------------------- live


def _start_live(settings: CaptureSettings, context: Any, record_to: str | None = None) -> Any:
    rs = _rs()
    context = rs.context() if context is None else context
    info = check_device(settings, context)
    config = rs.config()
    config.enable_device(info["serial"])
    config.enable_stream(rs.stream.depth, settings.width, settings.height, rs.format.z16,
                         settings.fps)
    config.enable_stream(rs.stream.color, settings.width, settings.height, rs.format.rgb8,
                         settings.fps)
    if record_to is not None:
        config.enable_record_to_file(record_to)
    pipeline = rs.pipeline(context)
    try:
        pipeline.start(config)
    except RuntimeError as exc:
        raise RealSenseError(f"could not start camera {info['serial']}: {exc}") from None
    return pipeline


class _Registered:
    """Stand-in for ``rs.align`` when depth already lies on the colour grid."""

    def process(self, frameset: Any) -> Any:
        return frameset


def _aligner(profile: Any) -> Any:
    """``rs.align(color)``, or a pass-through when depth is already registered to colour.

    A recording of registered frames (same intrinsics, identity extrinsics)
    needs no alignment, and ``rs.align`` would punch rounding holes into it.
    """
    rs = _rs()
    try:
        dprof = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        cprof = profile.get_stream(rs.stream.color).as_video_stream_profile()
        di, ci = dprof.get_intrinsics(), cprof.get_intrinsics()
        ext = dprof.get_extrinsics_to(cprof)
    except RuntimeError:
        return rs.align(rs.stream.color)
    same_grid = (di.width, di.height) == (ci.width, ci.height) and np.allclose(
        [di.fx, di.fy, di.ppx, di.ppy], [ci.fx, ci.fy, ci.ppx, ci.ppy], atol=1e-6
    )
    identity = np.allclose(np.reshape(ext.rotation, 9), np.eye(3).ravel(), atol=1e-9) and (
        np.allclose(ext.translation, 0.0, atol=1e-9)
    )
    if same_grid and identity and str(di.model) == str(ci.model) and np.allclose(
        di.coeffs, ci.coeffs
    ):
        return _Registered()
    return rs.align(rs.stream.color)


def _depth_scale(pipeline: Any) -> float:
    device = pipeline.get_active_profile().get_device()
    try:
        return float(device.first_depth_sensor().get_depth_scale())
    except RuntimeError as exc:
        raise RealSenseError(f"device reports no depth scale: {exc}") from None


def capture_frames(
    n_frames: int = 1,
    settings: CaptureSettings | None = None,
    *,
    pipeline: Any = None,
    context: Any = None,
    cam2base: np.ndarray | None = None,
) -> list[Frame]:
    """Capture ``n_frames`` consecutive frames (each averaged per ``settings.n_average``).

    Parameters
    ----------
    n_frames : int
        How many frames to return.
    settings : CaptureSettings, optional
        Mode, filters, averaging; defaults to 848x480 at 30 fps.
    pipeline : pyrealsense2.pipeline, optional
        An already started pipeline (live or playback) to read from; it is left
        running. Without it a live pipeline is started on the camera
        ``settings`` selects (through ``context``) and stopped afterwards.
    context : pyrealsense2.context, optional
        Where to look for devices (default: a new context).
    cam2base : (4, 4) float64, optional
        Camera pose stored in every frame.

    Raises
    ------
    RealSenseError
        No device, wrong serial, USB 2 bandwidth, unsupported mode, timeout.
    """
    settings = CaptureSettings() if settings is None else settings
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    own = pipeline is None
    if own:
        pipeline = _start_live(settings, context)
    try:
        scale = _depth_scale(pipeline)
        profile = pipeline.get_active_profile()
        # The temporal filter keeps history across frames; the other blocks are made
        # fresh per frame, since a block holds on to its last input frame.
        temporal = _rs().temporal_filter() if settings.temporal else None
        stateless = replace(settings, temporal=False)
        for _ in range(settings.warmup_frames if own else 0):
            _wait(pipeline, settings.timeout_ms)
        out = []
        for _ in range(n_frames):
            group = []
            for _ in range(settings.n_average):
                blocks = _filters(stateless)
                if temporal is not None:
                    blocks.insert(1 if settings.spatial else 0, temporal)
                group.append(frameset_to_frame(
                    _wait(pipeline, settings.timeout_ms), align=_aligner(profile),
                    depth_scale_m=scale, filters=blocks, cam2base=cam2base,
                    source=f"realsense:{settings.serial or 'live'}"))
            out.append(group[0] if len(group) == 1 else average_frames(group))
        return out
    finally:
        if own:
            pipeline.stop()


def capture_frame(
    settings: CaptureSettings | None = None,
    *,
    pipeline: Any = None,
    context: Any = None,
    cam2base: np.ndarray | None = None,
) -> Frame:
    """Capture one frame; see :func:`capture_frames` for the arguments."""
    return capture_frames(1, settings, pipeline=pipeline, context=context, cam2base=cam2base)[0]


def _wait(pipeline: Any, timeout_ms: int) -> Any:
    ok, frameset = pipeline.try_wait_for_frames(timeout_ms)
    if not ok:
        raise RealSenseError(f"no frames from the camera within {timeout_ms} ms")
    return frameset


def _check_recording_path(path: str | Path, *, for_writing: bool) -> Path:
    path = Path(path)
    if for_writing:
        if path.suffix != ".db3":
            raise ValueError(
                f"recording path must end in .db3 (librealsense 2.59 writes rosbag2 only), "
                f"got {path.name}"
            )
    else:
        if path.suffix not in RECORDING_SUFFIXES:
            raise ValueError(f"recording must be a .db3 or .bag file, got {path.name}")
        if not path.is_file():
            raise ValueError(f"recording not found: {path}")
    return path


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
    from ..io import atomic_path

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


# ----------------------------------------------------------------------------- playback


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


def _play_once(
    path: Path, settings: CaptureSettings | None, cam2base: np.ndarray | None, timeout_ms: int,
    *, convert: bool = True,
) -> Iterator[Any]:
    """Yield ``(depth_ts_ms, colour_ts_ms, Frame)`` per matched pair (no Frame if not convert)."""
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
    playback = profile.get_device().as_playback()

    def next_frameset() -> Any:
        waited = 0
        while waited < timeout_ms:
            ok, frameset = pipeline.try_wait_for_frames(100)
            if ok:
                return frameset
            if playback.current_status() == rs.playback_status.stopped:
                return None  # end of the file
            waited += 100
        return None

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
            frameset = next_frameset()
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
        while time.monotonic() < deadline and next_frameset() is not None:
            pass
        pipeline.stop()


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
    from ..io import atomic_path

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

    def stream(kind: Any, uid: int, fmt: Any, bpp: int) -> Any:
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

    with atomic_path(path, suffix=".db3") as tmp:
        tmp.unlink()
        device = rs.software_device()
        device.register_info(rs.camera_info.name, "geosuction software device")
        device.register_info(rs.camera_info.serial_number, serial)
        dsensor = device.add_sensor("Depth")
        csensor = device.add_sensor("Color")
        dprof = dsensor.add_video_stream(stream(rs.stream.depth, 0, rs.format.z16, 2), True)
        cprof = csensor.add_video_stream(stream(rs.stream.color, 1, rs.format.rgb8, 3), True)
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
        last_ms = -math.inf
        try:
            for k, frame in enumerate(_chain(first, frames)):
                if frame.shape != (h, w) or frame.intrinsics != K:
                    raise ValueError(f"frame {k} differs in size or intrinsics from frame 0")
                depth = frame.depth_m
                ok = np.isfinite(depth) & (depth > 0)
                units = np.where(ok, np.rint(np.where(ok, depth, 0.0) / depth_scale_m), 0)
                if units.max(initial=0) > 65535:
                    raise ValueError(
                        f"frame {k}: depth {float(depth[ok].max()):.2f} m does not fit uint16 "
                        f"at {depth_scale_m} m per unit"
                    )
                stamp_ms = (frame.timestamp_s * 1000.0 if frame.timestamp_s is not None
                            else k * 1000.0 / fps)
                if stamp_ms <= last_ms:
                    raise ValueError(
                        f"frame {k}: timestamp_s {stamp_ms / 1000.0} is not after the previous "
                        "frame's; playback pairs frames by time (clear timestamp_s to use fps)"
                    )
                last_ms = stamp_ms
                for sensor, prof, pixels, bpp in (
                    (dsensor, dprof, np.ascontiguousarray(units.astype(np.uint16)), 2),
                    (csensor, cprof, np.ascontiguousarray(frame.rgb), 3),
                ):
                    vf = rs.software_video_frame()
                    vf.pixels = pixels
                    vf.bpp = bpp
                    vf.stride = w * bpp
                    vf.timestamp = float(stamp_ms)
                    vf.domain = rs.timestamp_domain.system_time
                    vf.frame_number = k
                    vf.profile = prof.as_video_stream_profile()
                    if bpp == 2:
                        vf.depth_units = float(depth_scale_m)
                    sensor.on_video_frame(vf)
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
