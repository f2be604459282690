"""Live capture from a connected RealSense camera: find the device, check the mode, grab frames."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ...frame import Frame
from .common import (
    CaptureSettings,
    RealSenseError,
    _aligner,
    _depth_scale,
    _filters,
    _rs,
    average_frames,
    frameset_to_frame,
)

__all__ = ["D455_MODES", "USB2_MODES", "capture_frame", "capture_frames", "check_device",
           "list_devices"]

#: (width, height, fps) depth+colour modes a D455/D455f streams at on USB 3.
D455_MODES = ((848, 480, 30), (1280, 720, 30), (640, 480, 30), (848, 480, 15), (1280, 720, 15),
              (640, 480, 15))

#: Modes that fit a USB 2 link for depth + colour together (conservative).
USB2_MODES = ((640, 480, 15), (640, 480, 6), (424, 240, 30), (480, 270, 30))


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
