"""Camera intrinsics and the RGB-D frame: the data every stage starts from.

Conventions (see ``docs/conventions.md``): OpenCV camera frame (x right, y down,
z forward), images indexed ``[row, col]``, pixel ``(u, v) = (col, row)``,
depth in metres along the optical axis, invalid depth is ``NaN``, ``inf`` or
``<= 0``, colour in **RGB** order.

Frames come from an ``.npz`` (:func:`geosuction.read_frame`), from arrays in the
layouts other libraries hand out (:meth:`Frame.from_arrays`: OpenCV BGR,
gqcnn's (H, W, 1) depth and 0/255 masks, ROS's 16UC1 millimetres and flat
``CameraInfo.k``), from Open3D (:meth:`Frame.from_open3d`) or from ROS
messages (:func:`geosuction.interop.ros.frame_from_ros`).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "IMAGE_ENCODINGS",
    "MAX_LABELS",
    "MAX_PLAUSIBLE_DEPTH_M",
    "Frame",
    "Intrinsics",
    "check_depth",
    "check_depth_scale",
    "check_masks",
    "check_rgb",
    "check_transform",
    "shade_depth",
]

#: A median valid depth above this many metres is taken as millimetres stored as metres.
MAX_PLAUSIBLE_DEPTH_M = 20.0

#: An integer label image with more distinct non-zero labels than this is refused
#: (it is more likely a depth or a class image than instance masks).
MAX_LABELS = 256

#: Image encodings :meth:`Frame.from_arrays` understands (ROS ``sensor_msgs/Image``
#: names and plain ones): encoding -> (channels, channel order).
IMAGE_ENCODINGS: dict[str, tuple[int, str]] = {
    "rgb8": (3, "rgb"), "rgb16": (3, "rgb"), "rgb": (3, "rgb"),
    "bgr8": (3, "bgr"), "bgr16": (3, "bgr"), "bgr": (3, "bgr"),
    "rgba8": (4, "rgb"), "rgba16": (4, "rgb"), "rgba": (4, "rgb"),
    "bgra8": (4, "bgr"), "bgra16": (4, "bgr"), "bgra": (4, "bgr"),
    "mono8": (1, "mono"), "mono16": (1, "mono"), "8uc1": (1, "mono"),
    "mono": (1, "mono"), "grey": (1, "mono"), "gray": (1, "mono"), "l": (1, "mono"),
}

UInt8Array = npt.NDArray[np.uint8]
Float32Array = npt.NDArray[np.float32]
Float64Array = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def _real(value: Any, name: str) -> float:
    """``value`` as a Python float; ``TypeError`` naming ``name`` for a non-number.

    Accepts Python and numpy numbers (``np.float32(0.5)``) and 0-d numeric
    arrays; refuses ``bool`` (``True`` is not a length).
    """
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    return float(value)


def check_depth_scale(depth_scale: Any = None, depth_units_per_m: Any = None) -> float | None:
    """Metres per depth unit from geosuction's ``depth_scale`` or Open3D's spelling.

    ``depth_scale`` is **metres per unit** (0.001 for millimetres). Open3D's and
    GraspNet's ``depth_scale`` is the inverse, **units per metre** (1000 for
    millimetres): give that as ``depth_units_per_m``. At most one may be given;
    None when neither is.

    Raises
    ------
    TypeError
        Not a real number.
    ValueError
        Not finite and positive; both given; or a ``depth_scale`` above 1 (no
        sensor has units coarser than a metre), whose message names the inversion.
    """
    if depth_scale is not None and depth_units_per_m is not None:
        raise ValueError("give depth_scale (metres per unit) or depth_units_per_m "
                         "(Open3D's depth_scale, units per metre), not both")
    if depth_units_per_m is not None:
        per_m = _real(depth_units_per_m, "depth_units_per_m")
        if not (math.isfinite(per_m) and per_m > 0):
            raise ValueError(f"depth_units_per_m must be a positive number of units per metre, "
                             f"got {per_m}")
        return 1.0 / per_m
    if depth_scale is None:
        return None
    scale = _real(depth_scale, "depth_scale")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"depth_scale must be a positive number of metres per unit, got {scale}")
    if scale > 1.0:
        raise ValueError(
            f"depth_scale is metres per depth unit (0.001 for millimetres), got {scale:g}: "
            "that looks like Open3D's or GraspNet's depth_scale, which is units per metre "
            f"(the inverse); pass depth_scale={1.0 / scale:g} or depth_units_per_m={scale:g}")
    return scale


def _whole(value: Any, name: str) -> int:
    """``value`` as a Python int: ``TypeError`` for a non-number, ``ValueError``
    for ``2.5`` or ``inf``. ``640.0`` and ``np.int64(640)`` are accepted."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if isinstance(value, numbers.Integral):
        return int(value)
    f = float(value)
    if not math.isfinite(f) or f != round(f):
        raise ValueError(f"{name} must be a whole number of pixels, got {value}")
    return int(f)


def _numeric_array(value: Any, name: str) -> npt.NDArray[Any]:
    """``np.asarray(value)`` for numeric or bool data; ``TypeError`` naming ``name`` otherwise."""
    if value is None or isinstance(value, (str, bytes, Mapping)):
        raise TypeError(f"{name} must be an array, got {type(value).__name__}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be an array of numbers ({exc})") from None
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{name} must be an array of numbers, got dtype {arr.dtype}")
    return arr


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one image grid.

    Python and numpy numbers are accepted and stored as ``float`` / ``int``;
    a wrong type raises ``TypeError``, a non-finite, non-positive or
    fractional size raises ``ValueError``, each naming the field.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels, > 0.
    cx, cy : float
        Principal point in pixels (column, row).
    width, height : int
        Image size in pixels, > 0; never guessed from the principal point.

    Examples
    --------
    >>> Intrinsics(600.0, 600.0, 319.5, 239.5, 640, 480).K[0]
    array([600. ,   0. , 319.5])
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = _real(getattr(self, name), f"intrinsics: {name}")
            if not math.isfinite(value):
                raise ValueError(f"intrinsics: {name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        for name in ("width", "height"):
            object.__setattr__(self, name, _whole(getattr(self, name), f"intrinsics: {name}"))
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(
                f"intrinsics: focal length must be positive, got fx={self.fx}, fy={self.fy}"
            )
        if self.width <= 0 or self.height <= 0:
            raise ValueError(
                f"intrinsics: image size must be positive, got {self.width}x{self.height}"
            )

    @classmethod
    def from_K(cls, K: Any, width: int, height: int) -> Intrinsics:
        """Build from a 3x3 matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.

        Raises ``ValueError`` naming ``K`` when it is not 3x3, not finite, has a
        bad last row or a skew term (not supported), and when the principal
        point lies outside the ``width`` x ``height`` image.
        """
        width = _whole(width, "width")
        height = _whole(height, "height")
        K = np.asarray(_numeric_array(K, "K"), dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must have shape (3, 3), got {K.shape}")
        if not np.all(np.isfinite(K)):
            raise ValueError("K must be finite")
        if not np.allclose(K[2], [0.0, 0.0, 1.0]) or abs(K[1, 0]) > 1e-9:
            raise ValueError(f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
        if abs(K[0, 1]) > 1e-6 * max(abs(K[0, 0]), 1.0):
            raise ValueError(f"K has a skew term K[0, 1]={K[0, 1]}: not supported")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(
                f"K: focal length must be positive, got fx={K[0, 0]}, fy={K[1, 1]}"
            )
        if not (-0.5 <= K[0, 2] <= width + 0.5 and -0.5 <= K[1, 2] <= height + 0.5):
            raise ValueError(
                f"K: principal point ({K[0, 2]}, {K[1, 2]}) lies outside the "
                f"{width}x{height} image"
            )
        return cls(
            fx=float(K[0, 0]),
            fy=float(K[1, 1]),
            cx=float(K[0, 2]),
            cy=float(K[1, 2]),
            width=width,
            height=height,
        )

    @property
    def K(self) -> Float64Array:
        """(3, 3) float64 camera matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @property
    def f_px(self) -> float:
        """Mean focal length in pixels, used to turn metric radii into pixels."""
        return 0.5 * (self.fx + self.fy)

    def crop(self, row0: int, col0: int, height: int, width: int) -> Intrinsics:
        """Intrinsics of the sub-image ``[row0:row0+height, col0:col0+width]``.

        The principal point of a crop may lie outside it; that is fine.
        """
        return Intrinsics(self.fx, self.fy, self.cx - col0, self.cy - row0, width, height)


def _intrinsics_from(K: Any, height: int, width: int, name: str = "K") -> Intrinsics:
    """Intrinsics of the ``height`` x ``width`` grid from any accepted form of ``K``.

    ``K`` is an :class:`Intrinsics`, an Open3D ``PinholeCameraIntrinsic`` (read
    by its ``intrinsic_matrix``, ``width`` and ``height``; Open3D is not
    imported), a (3, 3) matrix, a flat 9-list (ROS ``CameraInfo.k``, row-major)
    or ``(fx, fy, cx, cy)``.
    """
    if isinstance(K, Intrinsics):
        if (K.height, K.width) != (height, width):
            raise ValueError(
                f"{name}: intrinsics are for {K.width}x{K.height} but the depth is "
                f"{width}x{height}"
            )
        return K
    if hasattr(K, "intrinsic_matrix") and hasattr(K, "width") and hasattr(K, "height"):
        kw, kh = int(K.width), int(K.height)
        if (kh, kw) != (height, width):
            raise ValueError(
                f"{name} (Open3D PinholeCameraIntrinsic) is for {kw}x{kh} but the depth is "
                f"{width}x{height}"
            )
        return Intrinsics.from_K(np.asarray(K.intrinsic_matrix), width, height)
    arr = np.asarray(_numeric_array(K, name), dtype=np.float64)
    if arr.shape == (3, 3):
        return Intrinsics.from_K(arr, width, height)
    if arr.shape == (9,):
        return Intrinsics.from_K(arr.reshape(3, 3), width, height)
    if arr.shape == (4,):
        fx, fy, cx, cy = (float(x) for x in arr)
        return Intrinsics.from_K(
            [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], width, height
        )
    raise ValueError(
        f"{name} must be a (3, 3) matrix, a flat 9-list (ROS CameraInfo.k), (fx, fy, cx, cy), "
        f"an Intrinsics or an Open3D PinholeCameraIntrinsic; got shape {arr.shape}"
    )


def check_rgb(rgb: Any, name: str = "rgb") -> UInt8Array:
    """Return ``rgb`` as (H, W, 3) uint8 or raise naming it.

    ``TypeError`` for something that is not an array of numbers, ``ValueError``
    for a wrong shape or dtype. Other layouts (grey, BGR, BGRA, float) are
    converted by :meth:`Frame.from_arrays`.
    """
    rgb = _numeric_array(rgb, name)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8, got {rgb.dtype}")
    if rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ValueError(f"{name} is empty: shape {rgb.shape}")
    out: UInt8Array = rgb
    return out


def check_depth(depth: Any, name: str = "depth") -> Float32Array:
    """Return depth as (H, W) float32 metres; invalid pixels stay NaN/inf/<=0.

    Raises ``TypeError`` for something that is not an array of numbers and
    ``ValueError`` naming ``name`` for a wrong shape or dtype and for a depth
    that looks like millimetres stored as metres.
    """
    depth = _numeric_array(depth, name)
    if depth.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W), got {depth.shape}")
    if depth.shape[0] == 0 or depth.shape[1] == 0:
        raise ValueError(f"{name} is empty: shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(
            f"{name} must be float metres, got {depth.dtype} "
            "(integer depth needs a scale: Frame.from_arrays(depth=..., depth_scale=0.001), "
            "or depth_raw with depth_scale in an .npz)"
        )
    out: Float32Array = depth.astype(np.float32, copy=False)
    # The unit check reads a regular grid of about 60k pixels (a median is
    # robust; the whole image only when that grid has no valid depth).
    step = max(1, int(math.sqrt(out.size / 60000)))
    sample = out[::step, ::step]
    good = np.isfinite(sample) & (sample > 0)
    if not good.any() and step > 1:
        sample = out
        good = np.isfinite(sample) & (sample > 0)
    if good.any():
        median = float(np.median(sample[good].astype(np.float64)))  # float32 max + max overflows
        if median > MAX_PLAUSIBLE_DEPTH_M:
            raise ValueError(
                f"{name} looks like millimetres stored as metres (median {median:.1f}); "
                "store metres, or integer depth with depth_scale"
            )
    return out


def check_masks(masks: Any, shape: tuple[int, int], name: str = "masks") -> BoolArray:
    """Return (N, H, W) bool masks matching ``shape`` or raise naming ``name``.

    Accepts bool, and integers or floats that are all 0/1 or all 0/255 (the
    gqcnn and OpenCV convention). An (H, W) label image is converted by
    :meth:`Frame.from_arrays`.
    """
    masks = _numeric_array(masks, name)
    if masks.ndim != 3:
        raise ValueError(f"{name} must have shape (N, H, W), got {masks.shape}")
    if masks.shape[1:] != tuple(shape):
        raise ValueError(
            f"{name} have size {masks.shape[1]}x{masks.shape[2]} but the depth is "
            f"{shape[0]}x{shape[1]}"
        )
    if masks.dtype == np.bool_:
        same: BoolArray = masks
        return same
    if masks.size == 0:
        empty: BoolArray = masks.astype(bool)
        return empty
    lo, hi = masks.min(), masks.max()
    integer = np.issubdtype(masks.dtype, np.integer)
    if lo >= 0 and hi <= 1 and (integer or bool(np.all((masks == 0) | (masks == 1)))):
        out: BoolArray = masks != 0
        return out
    if lo >= 0 and hi == 255 and bool(np.all((masks == 0) | (masks == 255))):
        out255: BoolArray = masks != 0
        return out255
    raise ValueError(
        f"{name} must be bool, 0/1 or 0/255, got {masks.dtype} with values in "
        f"[{lo}, {hi}] (threshold them, or pass one (H, W) integer "
        "label image to Frame.from_arrays)"
    )


def check_transform(T: Any, name: str) -> Float64Array:
    """Return a (4, 4) float64 rigid transform or raise ``ValueError`` naming it."""
    T = np.asarray(_numeric_array(T, name), dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be finite")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: rotation part is not a proper rotation matrix")
    out: Float64Array = T
    return out


def shade_depth(depth_m: Any, intrinsics: Intrinsics | None = None) -> UInt8Array:
    """A grey (H, W, 3) uint8 rendering of a depth image, for depth-only frames.

    Brightness falls with depth (near is bright, over the 1st to 99th
    percentile of the valid depth) and is shaded by the surface slope seen
    from the camera, so planes, edges and dents read as they do in a photo.
    Invalid pixels are black. With ``intrinsics`` the slope is metric
    (``dz / dx`` with the pixel pitch ``z / f``); without, per pixel.

    Parameters
    ----------
    depth_m : (H, W) float, metres
    intrinsics : Intrinsics, optional

    Returns
    -------
    (H, W, 3) uint8, the three channels equal.
    """
    z = check_depth(depth_m, "depth_m").astype(np.float64)
    valid = np.isfinite(z) & (z > 0)
    grey = np.zeros(z.shape, dtype=np.float64)
    if valid.any():
        lo, hi = np.percentile(z[valid], [1.0, 99.0])
        t = np.clip((z - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
        ramp = 1.0 - 0.55 * t
        zf = np.where(valid, z, np.nan)
        dzdv, dzdu = np.gradient(zf) if min(z.shape) > 1 else (np.zeros_like(z),) * 2
        if intrinsics is not None:
            with np.errstate(invalid="ignore", divide="ignore"):
                dzdu = dzdu * intrinsics.fx / zf
                dzdv = dzdv * intrinsics.fy / zf
        slope2 = np.nan_to_num(dzdu, nan=0.0) ** 2 + np.nan_to_num(dzdv, nan=0.0) ** 2
        lambert = 1.0 / np.sqrt(1.0 + slope2)
        grey = np.where(valid, 255.0 * ramp * (0.3 + 0.7 * lambert), 0.0)
    g8 = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    out: UInt8Array = np.repeat(g8[..., None], 3, axis=2)
    return out


def _depth_from_any(depth: Any, depth_scale: Any, depth_units_per_m: Any = None) -> Float32Array:
    """(H, W) float32 metres from (H, W) / (H, W, 1) float metres or integer units."""
    d = _numeric_array(depth, "depth")
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise ValueError(f"depth must have shape (H, W) or (H, W, 1), got {d.shape}")
    scale = check_depth_scale(depth_scale, depth_units_per_m)
    if d.dtype == np.bool_:
        raise ValueError("depth must be float metres or integer sensor units, got bool")
    if np.issubdtype(d.dtype, np.integer):
        if scale is None:
            raise ValueError(
                f"depth is {d.dtype} (integer sensor units): pass depth_scale, the metres per "
                "unit (0.001 for millimetres, as RealSense, Kinect and ROS 16UC1 give), or "
                "depth_units_per_m (Open3D's depth_scale, e.g. 1000)"
            )
        return check_depth(d.astype(np.float32) * np.float32(scale), "depth*depth_scale")
    if scale is not None:
        return check_depth(d.astype(np.float32) * np.float32(scale), "depth*depth_scale")
    return check_depth(d, "depth")


def _image_layout(channels: int, bgr: bool, encoding: str | None) -> str:
    """The channel order (``rgb``, ``bgr``, ``mono``) of an image with ``channels`` channels."""
    if encoding is not None:
        if not isinstance(encoding, str):
            raise TypeError(f"encoding must be a str, got {type(encoding).__name__}")
        key = encoding.strip().lower()
        if key not in IMAGE_ENCODINGS:
            raise ValueError(
                f"encoding {encoding!r} is not supported; use one of "
                f"{', '.join(sorted(k for k in IMAGE_ENCODINGS if k[-1].isdigit()))}"
            )
        n, order = IMAGE_ENCODINGS[key]
        if n != channels:
            raise ValueError(
                f"rgb has {channels} channel(s) but encoding {encoding!r} has {n}"
            )
        if bgr and order == "rgb":
            raise ValueError(f"bgr=True contradicts encoding {encoding!r}")
        return order
    if channels == 1:
        return "mono"
    return "bgr" if bgr else "rgb"


def _rgb_from_any(
    image: Any, shape: tuple[int, int], *, bgr: bool, encoding: str | None
) -> UInt8Array:
    """(H, W, 3) uint8 RGB from grey, RGB, BGR, RGBA or BGRA, uint8/uint16/float [0, 1]."""
    if not isinstance(bgr, (bool, np.bool_)):
        raise TypeError(f"bgr must be a bool, got {type(bgr).__name__}")
    img = _numeric_array(image, "rgb")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 2:
        channels = 1
    elif img.ndim == 3 and img.shape[2] in (3, 4):
        channels = img.shape[2]
    else:
        raise ValueError(
            f"rgb must have shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got {img.shape}"
        )
    if img.shape[:2] != tuple(shape):
        raise ValueError(
            f"rgb is {img.shape[0]}x{img.shape[1]} but depth is {shape[0]}x{shape[1]}: "
            "they must be registered to one grid (align depth to colour first)"
        )
    order = _image_layout(channels, bool(bgr), encoding)
    if img.dtype == np.uint8:
        u8 = img
    elif img.dtype == np.uint16:
        u8 = ((img.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    elif np.issubdtype(img.dtype, np.floating):
        finite = np.isfinite(img)
        if not finite.all() or img.min() < -1e-6 or img.max() > 1.0 + 1e-6:
            raise ValueError(
                "rgb of float dtype must hold intensities in [0, 1] "
                "(as Open3D's RGBDImage gives), or pass uint8"
            )
        u8 = np.rint(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)
    else:
        raise ValueError(f"rgb must be uint8, uint16 or float in [0, 1], got {img.dtype}")
    if order == "mono":
        out = np.repeat(u8[..., None], 3, axis=2)
    elif order == "bgr":
        out = u8[..., 2::-1]
    else:
        out = u8[..., :3]
    rgb: UInt8Array = np.ascontiguousarray(out)
    return rgb


def _masks_from_any(
    masks: Any, shape: tuple[int, int]
) -> tuple[BoolArray, list[int] | None]:
    """(N, H, W) bool masks, and the label ids when ``masks`` was a label image."""
    m = _numeric_array(masks, "masks")
    if m.ndim == 3 and m.shape[2] == 1 and m.shape[:2] == tuple(shape):
        m = m[..., 0]
    if m.ndim != 2:
        return check_masks(m, shape), None
    if m.shape != tuple(shape):
        raise ValueError(
            f"masks (a label image) is {m.shape[0]}x{m.shape[1]} but the depth is "
            f"{shape[0]}x{shape[1]}"
        )
    if m.dtype == np.bool_:
        return m[None].copy(), None
    if np.issubdtype(m.dtype, np.floating) and not np.all(np.isfinite(m) & (m == np.rint(m))):
        raise ValueError("masks (a label image) must hold whole-number labels")
    ids = np.unique(m)
    if ids.size and ids.min() < 0:
        raise ValueError(f"masks (a label image) has negative labels (min {ids.min()})")
    ids = ids[ids != 0]
    if ids.size > MAX_LABELS:
        raise ValueError(
            f"masks (a label image) has {ids.size} distinct labels, more than {MAX_LABELS}: "
            "is it a depth or class image?"
        )
    out: BoolArray = m[None, :, :] == ids[:, None, None]
    return out, [int(i) for i in ids]


def _from_arrays_fields(
    rgb: Any, depth: Any, K: Any, masks: Any, depth_scale: float | None,
    depth_units_per_m: float | None, *, bgr: bool, encoding: str | None,
    meta: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """:meth:`Frame.from_arrays`'s inputs converted: the ``rgb`` (None: depth-only),
    ``depth_m``, ``intrinsics``, ``masks`` and ``meta`` (with ``mask_ids``) fields."""
    if depth is None:
        raise TypeError("Frame.from_arrays() needs depth")
    if K is None:
        raise TypeError("Frame.from_arrays() needs K (the camera intrinsics)")
    depth_m = _depth_from_any(depth, depth_scale, depth_units_per_m)
    shape = (int(depth_m.shape[0]), int(depth_m.shape[1]))
    intrinsics = _intrinsics_from(K, shape[0], shape[1])
    image = None if rgb is None else _rgb_from_any(rgb, shape, bgr=bgr, encoding=encoding)
    if meta is not None and not isinstance(meta, Mapping):
        raise TypeError(f"meta must be a dict, got {type(meta).__name__}")
    info: dict[str, Any] = dict(meta or {})
    mask_arr = None
    if masks is not None:
        mask_arr, ids = _masks_from_any(masks, shape)
        if ids is not None:
            info["mask_ids"] = ids
    return {"rgb": image, "depth_m": depth_m, "intrinsics": intrinsics, "masks": mask_arr,
            "meta": info}


def _organise_cloud(
    points: Float64Array, colors: Float64Array | None, K: Intrinsics
) -> tuple[Float32Array, UInt8Array | None]:
    """Depth and RGB on the grid of ``K`` from a cloud whose points sit on its pixel rays."""
    H, W = K.height, K.width
    n = points.shape[0]
    if n == 0:
        raise ValueError("the point cloud is empty")
    tol_px = 1e-3
    depth = np.full((H, W), np.nan, dtype=np.float32)
    rgb = None if colors is None else np.zeros((H, W, 3), dtype=np.uint8)
    finite = np.all(np.isfinite(points), axis=1)
    z = points[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = K.fx * points[:, 0] / z + K.cx
        v = K.fy * points[:, 1] / z + K.cy
    if n == H * W:  # Open3D's project_valid_depth_only=False: row-major, NaN for holes
        cols, rows = np.meshgrid(np.arange(W), np.arange(H))
        on_grid = finite & (z > 0)
        ok = (np.abs(u - cols.ravel()) < tol_px) & (np.abs(v - rows.ravel()) < tol_px)
        if on_grid.any() and bool(np.all(ok[on_grid])):
            depth.ravel()[on_grid] = z[on_grid]
            if rgb is not None and colors is not None:
                rgb.reshape(-1, 3)[on_grid] = _colors_u8(colors[on_grid])
            return depth, rgb
    keep = finite & (z > 0)
    ur, vr = np.rint(u[keep]), np.rint(v[keep])
    on_centre = (np.abs(u[keep] - ur) < tol_px) & (np.abs(v[keep] - vr) < tol_px)
    inside = (ur >= 0) & (ur < W) & (vr >= 0) & (vr < H)
    n_bad = int(np.count_nonzero(~keep)) + int(np.count_nonzero(~(on_centre & inside)))
    if n_bad:
        hint = (" (its points are behind the camera: was it flipped for display?)"
                if np.count_nonzero(finite & (z < 0)) > n // 2 else
                " (was it transformed, downsampled or cropped?)")
        raise ValueError(
            f"the point cloud cannot be organised on the {W}x{H} grid of the intrinsic: "
            f"{n_bad} of {n} points do not lie on a pixel ray{hint}; pass the RGBDImage "
            "it came from, or an organised (H*W-point) cloud"
        )
    flat = vr.astype(np.int64) * W + ur.astype(np.int64)
    if np.unique(flat).size != flat.size:
        raise ValueError("the point cloud cannot be organised: several points fall on one pixel")
    depth.ravel()[flat] = z[keep]
    if rgb is not None and colors is not None:
        rgb.reshape(-1, 3)[flat] = _colors_u8(colors[keep])
    return depth, rgb


def _colors_u8(colors: Float64Array) -> UInt8Array:
    out: UInt8Array = np.rint(np.clip(colors, 0.0, 1.0) * 255.0).astype(np.uint8)
    return out


def _open3d_array(image: Any) -> npt.NDArray[Any]:
    """A numpy array from a legacy ``open3d.geometry.Image`` or a tensor one."""
    if hasattr(image, "as_tensor"):
        return np.asarray(image.as_tensor().numpy())
    return np.asarray(image)


#: Serialises the first rendering of a depth-only frame read from several threads.
_SHADE_LOCK = threading.Lock()


@dataclass(frozen=True, eq=False)
class Frame:
    """One registered RGB-D frame.

    A wrong type raises ``TypeError`` naming the argument; a wrong shape,
    dtype or value ``ValueError``. :meth:`from_arrays`, :meth:`from_open3d`
    and :func:`geosuction.interop.ros.frame_from_ros` build frames from
    other layouts.

    Parameters
    ----------
    rgb : (H, W, 3) uint8, RGB order, or None
        Colour image registered to the depth grid. ``None`` makes a depth-only
        frame: ``rgb`` is then a grey :func:`shade_depth` rendering (so
        overlays shade the depth), made the first time it is read, and
        :attr:`has_rgb` is False. Other layouts
        (grey, BGR, BGRA, float): :meth:`from_arrays`.
    depth_m : (H, W) float32, metres
        Depth along the optical axis; NaN, inf and <= 0 mark invalid pixels.
    intrinsics : Intrinsics
        Pinhole intrinsics of the depth grid; its size must match ``depth_m``.
    masks : (N, H, W) bool, optional
        Instance masks, one per object; never merged. 0/1 and 0/255 integers
        are accepted.
    labels : tuple of str, optional
        One label per mask.
    cam2base : (4, 4) float64, optional
        Camera pose in the robot base frame.
    timestamp_s : float, optional
        Capture time in seconds (any epoch; used by conveyor tracking).
    meta : dict
        Free-form provenance (source, ignored file keys, ...); copied.
    depth_ref_m : (H, W) float32, metres, optional
        Reference depth of the same view: ground truth for the evaluation
        judge (``geosuction.evaluate.realframes``), e.g. ClearGrasp's capture
        with the transparent objects replaced by opaque copies; 0, NaN or inf
        where it was not measured. The scorer never reads it.
    depth_background_m : (H, W) float32, metres, optional
        Depth of the same view with nothing on the support (the empty tote or belt), 0, NaN
        or inf where it was not measured. Without masks the offline segmentation takes
        what lies nearer than it as the objects (:func:`geosuction.scene.segment_objects`).
    """

    rgb: UInt8Array
    depth_m: Float32Array
    intrinsics: Intrinsics
    masks: BoolArray | None = None
    labels: tuple[str, ...] | None = None
    cam2base: Float64Array | None = None
    timestamp_s: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    depth_ref_m: Float32Array | None = None
    depth_background_m: Float32Array | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.meta, Mapping):
            raise TypeError(f"meta must be a dict, got {type(self.meta).__name__}")
        meta = dict(self.meta)
        if not isinstance(self.intrinsics, Intrinsics):
            raise TypeError(
                f"intrinsics must be a geosuction.Intrinsics, got {type(self.intrinsics).__name__} "
                "(Frame.from_arrays also takes K as a 3x3, a flat 9-list, (fx, fy, cx, cy) or an "
                "Open3D PinholeCameraIntrinsic)"
            )
        depth = check_depth(self.depth_m, "depth_m")
        K = self.intrinsics
        if (K.height, K.width) != depth.shape:
            raise ValueError(
                f"intrinsics are for {K.width}x{K.height} but the depth is "
                f"{depth.shape[1]}x{depth.shape[0]}"
            )
        rgb = None
        if self.rgb is None:
            meta["rgb_source"] = "depth"
        else:
            rgb = check_rgb(self.rgb)
            if rgb.shape[:2] != depth.shape:
                raise ValueError(
                    f"rgb is {rgb.shape[0]}x{rgb.shape[1]} but depth is "
                    f"{depth.shape[0]}x{depth.shape[1]}: they must be registered to one grid"
                )
        if rgb is None:
            # Rendered on first use (__getattr__): scoring never reads it.
            object.__delattr__(self, "rgb")
        else:
            object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth_m", depth)
        object.__setattr__(self, "meta", meta)
        if self.masks is not None:
            masks = check_masks(self.masks, depth.shape)
            object.__setattr__(self, "masks", masks)
            if self.labels is not None:
                if isinstance(self.labels, str) or not isinstance(self.labels, Sequence):
                    raise TypeError(
                        f"labels must be a sequence of str, got {type(self.labels).__name__}"
                    )
                labels = tuple(str(x) for x in self.labels)
                if len(labels) != masks.shape[0]:
                    raise ValueError(
                        f"labels has {len(labels)} entries but there are {masks.shape[0]} masks"
                    )
                object.__setattr__(self, "labels", labels)
        elif self.labels is not None:
            raise ValueError("labels given without masks")
        if self.cam2base is not None:
            object.__setattr__(self, "cam2base", check_transform(self.cam2base, "cam2base"))
        if self.timestamp_s is not None:
            ts = _real(self.timestamp_s, "timestamp_s")
            if not math.isfinite(ts):
                raise ValueError(f"timestamp_s must be finite, got {self.timestamp_s}")
            object.__setattr__(self, "timestamp_s", ts)
        for name in ("depth_ref_m", "depth_background_m"):
            if getattr(self, name) is not None:
                ref = check_depth(getattr(self, name), name)
                if ref.shape != depth.shape:
                    raise ValueError(
                        f"{name} is {ref.shape[1]}x{ref.shape[0]} but the depth is "
                        f"{depth.shape[1]}x{depth.shape[0]}: they must share one grid"
                    )
                object.__setattr__(self, name, ref)

    @classmethod
    def from_arrays(
        cls,
        rgb: Any = None,
        depth: Any = None,
        K: Any = None,
        masks: Any = None,
        depth_scale: float | None = None,
        *,
        depth_units_per_m: float | None = None,
        bgr: bool = False,
        encoding: str | None = None,
        labels: Sequence[str] | None = None,
        cam2base: Any = None,
        timestamp_s: float | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> Frame:
        """A frame from arrays in the layouts other libraries hand out.

        Parameters
        ----------
        rgb : array, optional
            (H, W) or (H, W, 1) grey, (H, W, 3) colour or (H, W, 4) colour with
            alpha (dropped); uint8, uint16 (scaled to 8 bits) or float in
            [0, 1]. Three or four channels are taken as **RGB / RGBA** unless
            ``bgr=True`` or ``encoding`` says otherwise (OpenCV's ``imread``
            and ``VideoCapture`` give BGR). ``None``: a depth-only frame
            (``rgb`` becomes a :func:`shade_depth` rendering).
        depth : array
            (H, W) or (H, W, 1): float metres, or integer sensor units with
            ``depth_scale`` (uint16 millimetres need ``depth_scale=0.001``;
            without it they are refused). Invalid: NaN, inf, <= 0.
        K : array or intrinsics
            (3, 3), a flat 9-list (ROS ``CameraInfo.k``), ``(fx, fy, cx, cy)``,
            an :class:`Intrinsics` or an Open3D ``PinholeCameraIntrinsic``.
            The image size is the depth's.
        masks : array, optional
            (N, H, W) bool, 0/1 or 0/255 (one mask per object), or an (H, W)
            / (H, W, 1) integer label image (0 = background, one mask per
            other label in increasing order; the ids go to
            ``meta["mask_ids"]``). An (H, W) bool or 0/255 image is one mask.
        depth_scale : float, optional
            Metres per depth unit (0.001 for millimetres); multiplies float
            depth too. Not Open3D's ``depth_scale``, which is its inverse: a
            value above 1 is refused with a message saying so.
        depth_units_per_m : float, optional
            Open3D's and GraspNet's ``depth_scale`` (units per metre, e.g.
            1000 for millimetres), instead of ``depth_scale``.
        bgr : bool
            The colour image is BGR / BGRA (OpenCV order).
        encoding : str, optional
            A ROS ``sensor_msgs/Image`` encoding (``"rgb8"``, ``"bgr8"``,
            ``"rgba8"``, ``"bgra8"``, ``"mono8"``, ``"mono16"``, ...) or a
            plain ``"rgb"``, ``"bgr"``, ``"grey"``; checked against the
            channel count.
        labels, cam2base, timestamp_s, meta
            As for :class:`Frame`.

        Examples
        --------
        >>> import numpy as np
        >>> depth_mm = np.full((48, 64, 1), 500, np.uint16)          # gqcnn / ROS 16UC1
        >>> seg = np.zeros((48, 64), np.uint8); seg[10:30, 20:40] = 255
        >>> f = Frame.from_arrays(depth=depth_mm, depth_scale=0.001,
        ...                       K=[500, 0, 32, 0, 500, 24, 0, 0, 1], masks=seg)
        >>> f.shape, f.n_objects, f.has_rgb, float(f.depth_m[0, 0])
        ((48, 64), 1, False, 0.5)
        """
        fields = _from_arrays_fields(rgb, depth, K, masks, depth_scale, depth_units_per_m,
                                     bgr=bgr, encoding=encoding, meta=meta)
        return cls(**fields, labels=labels,  # type: ignore[arg-type]  # checked by Frame
                   cam2base=cam2base, timestamp_s=timestamp_s)

    @classmethod
    def from_open3d(
        cls,
        rgbd_or_pcd: Any,
        intrinsic: Any,
        *,
        depth_scale: float | None = None,
        depth_units_per_m: float | None = None,
        masks: Any = None,
        labels: Sequence[str] | None = None,
        cam2base: Any = None,
        timestamp_s: float | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> Frame:
        """A frame from an Open3D ``RGBDImage`` or an organisable ``PointCloud``.

        Open3D is not imported: the objects are read through their arrays, so
        this works with any Open3D (legacy or tensor geometry).

        Parameters
        ----------
        rgbd_or_pcd : open3d.geometry.RGBDImage or open3d.geometry.PointCloud
            An ``RGBDImage`` from ``create_from_color_and_depth`` (its depth is
            in metres after Open3D's ``depth_scale``, and ``depth_trunc``
            became 0 = invalid; a grey float image from the default
            ``convert_rgb_to_intensity=True`` becomes grey RGB), or a
            ``PointCloud`` whose points lie on the pixel rays of ``intrinsic``
            (``create_from_rgbd_image`` with no extrinsic, either
            ``project_valid_depth_only``); other clouds raise ``ValueError``.
        intrinsic : PinholeCameraIntrinsic, Intrinsics or K
            Any form :meth:`from_arrays` takes for ``K``; for a point cloud it
            must carry the image size (``PinholeCameraIntrinsic`` or
            :class:`Intrinsics`).
        depth_scale : float, optional
            Metres per depth unit, for a tensor ``open3d.t.geometry.RGBDImage``
            (it keeps the raw uint16 depth): 0.001 for millimetres.
        depth_units_per_m : float, optional
            The same in Open3D's own spelling: its ``depth_scale`` (units per
            metre, default 1000), instead of ``depth_scale``.
        masks, labels, cam2base, timestamp_s, meta
            As for :meth:`from_arrays`.
        """
        obj = rgbd_or_pcd.to_legacy() if hasattr(rgbd_or_pcd, "to_legacy") else rgbd_or_pcd
        extra = {"masks": masks, "labels": labels, "cam2base": cam2base,
                 "timestamp_s": timestamp_s, "meta": meta}
        if hasattr(obj, "depth") and hasattr(obj, "color"):
            depth = _open3d_array(obj.depth)
            color = _open3d_array(obj.color)
            rgb = color if color.size else None
            return cls.from_arrays(rgb, depth, intrinsic, depth_scale=depth_scale,
                                   depth_units_per_m=depth_units_per_m, **extra)
        if hasattr(obj, "points"):
            if isinstance(intrinsic, Intrinsics):
                K = intrinsic
            elif hasattr(intrinsic, "intrinsic_matrix"):
                K = _intrinsics_from(intrinsic, int(intrinsic.height), int(intrinsic.width),
                                     "intrinsic")
            else:
                raise TypeError(
                    "intrinsic must carry the image size for a point cloud: an Open3D "
                    f"PinholeCameraIntrinsic or a geosuction.Intrinsics, got {type(intrinsic).__name__}"
                )
            points = np.asarray(obj.points, dtype=np.float64).reshape(-1, 3)
            has_colors = bool(obj.has_colors()) if hasattr(obj, "has_colors") else False
            colors = np.asarray(obj.colors, dtype=np.float64).reshape(-1, 3) if has_colors else None
            depth, rgb8 = _organise_cloud(points, colors, K)
            return cls.from_arrays(rgb8, depth, K, **extra)
        raise TypeError(
            "rgbd_or_pcd must be an open3d.geometry.RGBDImage or PointCloud, got "
            f"{type(rgbd_or_pcd).__name__}"
        )

    def __getattr__(self, name: str) -> Any:
        # Reached only for an attribute that is not set: a depth-only frame's
        # rendering, made the first time it is read (then stored like a field).
        if name == "rgb" and "depth_m" in self.__dict__:
            with _SHADE_LOCK:
                if "rgb" not in self.__dict__:
                    object.__setattr__(self, "rgb", shade_depth(self.depth_m, self.intrinsics))
            return self.__dict__["rgb"]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _fields_unrendered(self, changes: dict[str, Any]) -> dict[str, Any]:
        """``changes`` for dataclasses.replace that keep an unrendered depth-only frame so."""
        if "rgb" not in self.__dict__ and "rgb" not in changes:
            changes["rgb"] = None
        return changes

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the image grid."""
        return (int(self.depth_m.shape[0]), int(self.depth_m.shape[1]))

    @property
    def has_rgb(self) -> bool:
        """False for a depth-only frame, whose ``rgb`` is a rendering of the depth."""
        return self.meta.get("rgb_source") != "depth"

    @property
    def valid(self) -> BoolArray:
        """(H, W) bool: pixels with a finite, positive depth."""
        out: BoolArray = np.isfinite(self.depth_m) & (self.depth_m > 0)
        return out

    @property
    def n_objects(self) -> int:
        """Number of instance masks (0 when there are none)."""
        return 0 if self.masks is None else int(self.masks.shape[0])

    def with_masks(self, masks: Any, labels: Any = None) -> Frame:
        """A copy of this frame with other instance masks (and labels)."""
        return dataclasses.replace(self, **self._fields_unrendered(
            {"masks": masks, "labels": None if labels is None else tuple(labels)}))

    def replace(self, **changes: Any) -> Frame:
        """A copy with some fields changed (validated again).

        A depth-only frame's rendering follows a new ``depth_m``; a new
        ``rgb`` makes it a colour frame.
        """
        if not self.has_rgb:
            if changes.get("rgb") is not None:
                meta = dict(changes.get("meta", self.meta))
                meta.pop("rgb_source", None)
                changes["meta"] = meta
            elif "depth_m" in changes or "intrinsics" in changes:
                changes["rgb"] = None
        return dataclasses.replace(self, **self._fields_unrendered(changes))
