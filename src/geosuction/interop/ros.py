"""ROS 2 ``sensor_msgs/Image`` + ``CameraInfo`` to a :class:`~geosuction.Frame`, without ROS.

The messages may be ``rclpy`` or ``rosbags`` message objects or plain dicts
with the same fields (``rosidl_runtime_py.message_to_ordereddict`` gives
those): ``height``, ``width``, ``encoding``, ``is_bigendian``, ``step``,
``data`` for an image; ``height``, ``width``, ``k`` (row-major 3x3, nine
numbers; ROS 1's ``K`` too), ``d`` for the camera info; ``header.stamp``
(``sec`` + ``nanosec``, or ROS 1's ``secs`` + ``nsecs``) and
``header.frame_id`` for both. ``data`` may be ``bytes``, a ``bytearray``,
an ``array.array`` (rclpy), a numpy array (rosbags) or a list of ints.

>>> import numpy as np
>>> depth = np.full((2, 3), 500, "<u2")
>>> msg = {"height": 2, "width": 3, "encoding": "16UC1", "is_bigendian": 0,
...        "step": 6, "data": depth.tobytes()}
>>> info = {"height": 2, "width": 3, "k": [300, 0, 1, 0, 300, 0.5, 0, 0, 1]}
>>> frame = frame_from_ros(None, msg, info)
>>> float(frame.depth_m[0, 0]), frame.has_rgb
(0.5, False)
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from ..frame import Frame

__all__ = ["COLOR_ENCODINGS", "DEPTH_ENCODINGS", "frame_from_ros", "image_from_ros"]

logger = logging.getLogger(__name__)

#: Depth encodings: name -> (numpy dtype, metres per unit). 16UC1 is millimetres
#: (REP 118; RealSense and Kinect drivers), 32FC1 metres.
DEPTH_ENCODINGS: dict[str, tuple[str, float]] = {
    "16uc1": ("u2", 0.001),
    "mono16": ("u2", 0.001),
    "32fc1": ("f4", 1.0),
    "64fc1": ("f8", 1.0),
}

#: Colour encodings: name -> (numpy dtype, channels).
COLOR_ENCODINGS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4),
    "mono8": ("u1", 1), "8uc1": ("u1", 1), "8uc3": ("u1", 3), "8uc4": ("u1", 4),
    "rgb16": ("u2", 3), "bgr16": ("u2", 3), "rgba16": ("u2", 4), "bgra16": ("u2", 4),
    "mono16": ("u2", 1),
}

# OpenCV's 8UC3/8UC4 carry no channel order; cv_bridge treats them as BGR(A).
_ORDER_OF = {"8uc1": "mono8", "8uc3": "bgr8", "8uc4": "bgra8"}


def _get(msg: Any, name: str, what: str, *alternatives: str) -> Any:
    """Field ``name`` (or one of ``alternatives``) of a dict or message object."""
    for key in (name, *alternatives):
        if isinstance(msg, Mapping):
            if key in msg:
                return msg[key]
        elif hasattr(msg, key):
            return getattr(msg, key)
    raise ValueError(f"{what} has no field {name!r} (is it a sensor_msgs message?)")


def _count(msg: Any, name: str, what: str) -> int:
    value = _get(msg, name, what)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{what}.{name} must be an integer, got {type(value).__name__}")
    if int(value) <= 0:
        raise ValueError(f"{what}.{name} must be positive, got {value}")
    return int(value)


def _buffer(data: Any, what: str) -> npt.NDArray[np.uint8]:
    """The message's ``data`` as a flat uint8 array (no copy for buffers)."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    if isinstance(data, np.ndarray):
        if data.dtype == np.uint8:
            return data.reshape(-1)
        if data.dtype.kind in "iu" and data.size and (data.min() < 0 or data.max() > 255):
            raise ValueError(f"{what}.data holds values outside 0..255")
        return data.astype(np.uint8).reshape(-1)
    if hasattr(data, "tobytes") and hasattr(data, "typecode"):  # array.array from rclpy
        return np.frombuffer(data.tobytes(), dtype=np.uint8)
    if isinstance(data, Sequence):
        arr = np.asarray(data)
        if arr.ndim != 1 or arr.dtype.kind not in "iu" or (
            arr.size and (arr.min() < 0 or arr.max() > 255)
        ):
            raise ValueError(f"{what}.data must be bytes or a list of 0..255 ints")
        return arr.astype(np.uint8)
    raise TypeError(f"{what}.data must be bytes, an array or a list of ints, got "
                    f"{type(data).__name__}")


def _decode(msg: Any, what: str, dtype: str, channels: int) -> npt.NDArray[Any]:
    """(H, W) or (H, W, C) array of ``msg.data`` honouring ``step`` and ``is_bigendian``."""
    height = _count(msg, "height", what)
    width = _count(msg, "width", what)
    step = _count(msg, "step", what)
    big = bool(_get(msg, "is_bigendian", what)) if _has(msg, "is_bigendian") else False
    dt = np.dtype(dtype).newbyteorder(">" if big else "<")
    row_bytes = width * channels * dt.itemsize
    if step < row_bytes:
        raise ValueError(
            f"{what}.step is {step} bytes but a row of {width} pixels needs {row_bytes}"
        )
    buf = _buffer(_get(msg, "data", what), what)
    if buf.size < step * height:
        raise ValueError(
            f"{what}.data has {buf.size} bytes, {height} rows of step {step} need {step * height}"
        )
    rows = buf[: step * height].reshape(height, step)[:, :row_bytes]
    arr = np.ascontiguousarray(rows).view(dt).reshape(height, width, channels)
    out: npt.NDArray[Any] = arr.astype(dt.newbyteorder("="), copy=False)
    return out[..., 0] if channels == 1 else out


def _has(msg: Any, name: str) -> bool:
    return (name in msg) if isinstance(msg, Mapping) else hasattr(msg, name)


def _encoding(msg: Any, what: str) -> str:
    enc = _get(msg, "encoding", what)
    if not isinstance(enc, str):
        raise TypeError(f"{what}.encoding must be a str, got {type(enc).__name__}")
    return enc.strip().lower()


def image_from_ros(image_msg: Any) -> tuple[npt.NDArray[Any], str]:
    """The pixels of a colour ``sensor_msgs/Image`` and the encoding to read them with.

    Returns
    -------
    (H, W) or (H, W, C) uint8/uint16 array and a :data:`geosuction.frame.IMAGE_ENCODINGS`
    name (``"rgb8"``, ``"bgr8"``, ``"mono8"``, ...), ready for
    :meth:`~geosuction.Frame.from_arrays`.
    """
    enc = _encoding(image_msg, "image_msg")
    if enc not in COLOR_ENCODINGS:
        raise ValueError(
            f"image_msg.encoding {enc!r} is not supported; use one of "
            f"{', '.join(sorted(COLOR_ENCODINGS))}"
        )
    dtype, channels = COLOR_ENCODINGS[enc]
    return _decode(image_msg, "image_msg", dtype, channels), _ORDER_OF.get(enc, enc)


def _depth_from_ros(depth_msg: Any) -> tuple[npt.NDArray[Any], float]:
    enc = _encoding(depth_msg, "depth_msg")
    if enc not in DEPTH_ENCODINGS:
        raise ValueError(
            f"depth_msg.encoding {enc!r} is not a depth encoding; use 16UC1 (millimetres) "
            "or 32FC1 (metres)"
        )
    dtype, scale = DEPTH_ENCODINGS[enc]
    return _decode(depth_msg, "depth_msg", dtype, 1), scale


def _stamp_s(msg: Any) -> float | None:
    header = _get(msg, "header", "msg") if _has(msg, "header") else None
    if header is None or not _has(header, "stamp"):
        return None
    stamp = _get(header, "stamp", "header")
    if _has(stamp, "sec"):
        sec, nsec = _get(stamp, "sec", "stamp"), _get(stamp, "nanosec", "stamp", "nsec")
    elif _has(stamp, "secs"):
        sec, nsec = _get(stamp, "secs", "stamp"), _get(stamp, "nsecs", "stamp")
    else:
        return None
    t = float(sec) + 1e-9 * float(nsec)
    return t if t > 0 and math.isfinite(t) else None


def _frame_id(msg: Any) -> str | None:
    header = _get(msg, "header", "msg") if _has(msg, "header") else None
    if header is None or not _has(header, "frame_id"):
        return None
    return str(_get(header, "frame_id", "header"))


def _camera_info_meta(camera_info: Any, depth_msg: Any,
                      shape: tuple[int, ...]) -> tuple[Any, dict[str, Any]]:
    """``camera_info``'s ``k`` checked against the depth's (H, W) ``shape``, and the frame's
    ``meta``: source, depth encoding, ``frame_id``, a non-zero distortion (logged)."""
    info_h = _count(camera_info, "height", "camera_info")
    info_w = _count(camera_info, "width", "camera_info")
    if (info_h, info_w) != shape:
        raise ValueError(
            f"camera_info is for {info_w}x{info_h} but the depth image is "
            f"{shape[1]}x{shape[0]}"
        )
    k = _get(camera_info, "k", "camera_info", "K")
    meta: dict[str, Any] = {"source": "ros", "depth_encoding": _encoding(depth_msg, "depth_msg")}
    frame_id = _frame_id(depth_msg)
    if frame_id:
        meta["frame_id"] = frame_id
    if _has(camera_info, "d") or _has(camera_info, "D"):
        d = np.asarray(_get(camera_info, "d", "camera_info", "D"), dtype=np.float64).ravel()
        if d.size and np.any(np.abs(d) > 1e-12):
            logger.warning("camera_info has non-zero distortion %s: geosuction assumes "
                           "rectified images", d.tolist())
            meta["distortion"] = d.tolist()
    return k, meta


def _image_for_depth(image_msg: Any, shape: tuple[int, ...],
                     meta: dict[str, Any]) -> tuple[npt.NDArray[Any] | None, str | None]:
    """The colour image and its channel order (None, None without one), on the depth's
    (H, W) ``shape``; its encoding recorded in ``meta``."""
    if image_msg is None:
        return None, None
    rgb, encoding = image_from_ros(image_msg)
    meta["image_encoding"] = _encoding(image_msg, "image_msg")
    if rgb.shape[:2] != shape:
        raise ValueError(
            f"image_msg is {rgb.shape[1]}x{rgb.shape[0]} but depth_msg is "
            f"{shape[1]}x{shape[0]}: use depth aligned to colour"
        )
    return rgb, encoding


def frame_from_ros(
    image_msg: Any,
    depth_msg: Any,
    camera_info: Any,
    masks: Any = None,
    *,
    labels: Sequence[str] | None = None,
    cam2base: Any = None,
    depth_scale: float | None = None,
    depth_units_per_m: float | None = None,
) -> Frame:
    """A :class:`~geosuction.Frame` from ROS 2 ``sensor_msgs`` messages.

    Parameters
    ----------
    image_msg : sensor_msgs/Image or dict, or None
        The colour image registered to the depth (e.g. the RealSense
        ``aligned_depth_to_color`` pair's colour): rgb8, bgr8, rgba8, bgra8,
        mono8, mono16, rgb16, ...; ``None`` for a depth-only frame.
    depth_msg : sensor_msgs/Image or dict
        16UC1 (millimetres) or 32FC1 (metres); 0 and NaN are invalid.
    camera_info : sensor_msgs/CameraInfo or dict
        Of the depth grid: ``k`` (nine numbers, row-major), ``height``,
        ``width``. A non-zero distortion ``d`` is logged as a warning (the
        images should be rectified) and kept in ``meta``.
    masks : array, optional
        Any layout :meth:`~geosuction.Frame.from_arrays` takes.
    labels, cam2base
        As for :class:`~geosuction.Frame`.
    depth_scale : float, optional
        Metres per unit, overriding the encoding's (16UC1: 0.001).
    depth_units_per_m : float, optional
        The same as units per metre (Open3D's ``depth_scale``: 1000 for
        millimetres), instead of ``depth_scale``.

    Returns
    -------
    Frame
        ``timestamp_s`` from the depth header's stamp, ``meta`` with the
        ``frame_id`` and encodings (pass ``meta["frame_id"]`` as
        :func:`geosuction.pose.to_ros_pose`'s ``camera_frame`` to publish grasps
        in the camera's TF frame).
    """
    if depth_msg is None:
        raise TypeError("frame_from_ros() needs depth_msg (a sensor_msgs/Image)")
    if camera_info is None:
        raise TypeError("frame_from_ros() needs camera_info (a sensor_msgs/CameraInfo)")
    depth, scale = _depth_from_ros(depth_msg)
    k, meta = _camera_info_meta(camera_info, depth_msg, depth.shape)
    rgb, encoding = _image_for_depth(image_msg, depth.shape, meta)
    return Frame.from_arrays(
        rgb,
        depth,
        k,
        masks,
        depth_scale=scale if depth_scale is None and depth_units_per_m is None else depth_scale,
        depth_units_per_m=depth_units_per_m,
        encoding=encoding,
        labels=labels,
        cam2base=cam2base,
        timestamp_s=_stamp_s(depth_msg),
        meta=meta,
    )
