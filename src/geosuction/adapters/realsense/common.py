"""What every RealSense module shares: the lazy pyrealsense2 import, the error, the settings,
and the conversion of a librealsense frameset into a :class:`~geosuction.frame.Frame`."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...frame import Frame, Intrinsics
from ...io import RECORDING_SUFFIXES
from .. import require

__all__ = [
    "RECORDING_SUFFIXES",
    "CaptureSettings",
    "RealSenseError",
    "average_frames",
    "frameset_to_frame",
]


class RealSenseError(RuntimeError):
    """A camera or recording problem, with a message saying what to do."""


def _rs() -> Any:
    with require("geosuction.adapters.realsense", "pyrealsense2", "realsense",
                 " (Linux also needs libusb-1.0-0)"):
        import pyrealsense2 as rs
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
