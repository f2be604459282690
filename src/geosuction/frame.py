"""Camera intrinsics and the RGB-D frame: the data every stage starts from.

Conventions (see ``docs/conventions.md``): OpenCV camera frame (x right, y down,
z forward), images indexed ``[row, col]``, pixel ``(u, v) = (col, row)``,
depth in metres along the optical axis, invalid depth is ``NaN``, ``inf`` or
``<= 0``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "Intrinsics",
    "Frame",
    "check_depth",
    "check_rgb",
    "check_masks",
    "check_transform",
    "MAX_PLAUSIBLE_DEPTH_M",
]

#: A median valid depth above this many metres is taken as millimetres stored as metres.
MAX_PLAUSIBLE_DEPTH_M = 20.0


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one image grid.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels, > 0.
    cx, cy : float
        Principal point in pixels (column, row).
    width, height : int
        Image size in pixels; never guessed from the principal point.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"intrinsics: {name} must be finite, got {value}")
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
        bad last row or a skew term (not supported).
        """
        K = np.asarray(K, dtype=np.float64)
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
            width=int(width),
            height=int(height),
        )

    @property
    def K(self) -> np.ndarray:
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


def check_rgb(rgb: Any, name: str = "rgb") -> np.ndarray:
    """Return ``rgb`` as (H, W, 3) uint8 or raise ``ValueError`` naming it."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8, got {rgb.dtype}")
    if rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ValueError(f"{name} is empty: shape {rgb.shape}")
    return rgb


def check_depth(depth: Any, name: str = "depth") -> np.ndarray:
    """Return depth as (H, W) float32 metres; invalid pixels stay NaN/inf/<=0.

    Raises ``ValueError`` naming ``name`` for a wrong shape or dtype and for a
    depth that looks like millimetres stored as metres.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W), got {depth.shape}")
    if depth.shape[0] == 0 or depth.shape[1] == 0:
        raise ValueError(f"{name} is empty: shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(
            f"{name} must be float metres, got {depth.dtype} "
            "(store integer depth as depth_raw with depth_scale)"
        )
    depth = depth.astype(np.float32, copy=False)
    good = np.isfinite(depth) & (depth > 0)
    if good.any():
        median = float(np.median(depth[good]))
        if median > MAX_PLAUSIBLE_DEPTH_M:
            raise ValueError(
                f"{name} looks like millimetres stored as metres (median {median:.1f}); "
                "store metres, or integer depth_raw with depth_scale"
            )
    return depth


def check_masks(masks: Any, shape: tuple[int, int], name: str = "masks") -> np.ndarray:
    """Return (N, H, W) bool masks matching ``shape`` or raise ``ValueError``."""
    masks = np.asarray(masks)
    if masks.ndim != 3:
        raise ValueError(f"{name} must have shape (N, H, W), got {masks.shape}")
    if masks.shape[1:] != tuple(shape):
        raise ValueError(
            f"{name} have size {masks.shape[1]}x{masks.shape[2]} but the depth is "
            f"{shape[0]}x{shape[1]}"
        )
    if masks.dtype != np.bool_:
        if np.issubdtype(masks.dtype, np.integer) and masks.size and masks.max() <= 1 and masks.min() >= 0:
            masks = masks.astype(bool)
        elif np.issubdtype(masks.dtype, np.integer) and masks.size == 0:
            masks = masks.astype(bool)
        else:
            raise ValueError(f"{name} must be bool (or 0/1 integers), got {masks.dtype}")
    return masks


def check_transform(T: Any, name: str) -> np.ndarray:
    """Return a (4, 4) float64 rigid transform or raise ``ValueError`` naming it."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be finite")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: rotation part is not a proper rotation matrix")
    return T


@dataclass(frozen=True, eq=False)
class Frame:
    """One registered RGB-D frame.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
        Colour image registered to the depth grid.
    depth_m : (H, W) float32, metres
        Depth along the optical axis; NaN, inf and <= 0 mark invalid pixels.
    intrinsics : Intrinsics
        Pinhole intrinsics of the depth grid; its size must match ``depth_m``.
    masks : (N, H, W) bool, optional
        Instance masks, one per object; never merged.
    labels : tuple of str, optional
        One label per mask.
    cam2base : (4, 4) float64, optional
        Camera pose in the robot base frame.
    timestamp_s : float, optional
        Capture time in seconds (any epoch; used by conveyor tracking).
    meta : dict
        Free-form provenance (source, ignored file keys, ...).
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: Intrinsics
    masks: np.ndarray | None = None
    labels: tuple[str, ...] | None = None
    cam2base: np.ndarray | None = None
    timestamp_s: float | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        rgb = check_rgb(self.rgb)
        depth = check_depth(self.depth_m, "depth_m")
        if rgb.shape[:2] != depth.shape:
            raise ValueError(
                f"rgb is {rgb.shape[0]}x{rgb.shape[1]} but depth is "
                f"{depth.shape[0]}x{depth.shape[1]}: they must be registered to one grid"
            )
        K = self.intrinsics
        if (K.height, K.width) != depth.shape:
            raise ValueError(
                f"intrinsics are for {K.width}x{K.height} but the depth is "
                f"{depth.shape[1]}x{depth.shape[0]}"
            )
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth_m", depth)
        if self.masks is not None:
            masks = check_masks(self.masks, depth.shape)
            object.__setattr__(self, "masks", masks)
            if self.labels is not None:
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
            ts = float(self.timestamp_s)
            if not np.isfinite(ts):
                raise ValueError(f"timestamp_s must be finite, got {self.timestamp_s}")
            object.__setattr__(self, "timestamp_s", ts)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the image grid."""
        return self.depth_m.shape  # type: ignore[return-value]

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: pixels with a finite, positive depth."""
        return np.isfinite(self.depth_m) & (self.depth_m > 0)

    @property
    def n_objects(self) -> int:
        """Number of instance masks (0 when there are none)."""
        return 0 if self.masks is None else int(self.masks.shape[0])

    def with_masks(self, masks: Any, labels: Any = None) -> Frame:
        """A copy of this frame with other instance masks (and labels)."""
        return dataclasses.replace(
            self, masks=masks, labels=None if labels is None else tuple(labels)
        )

    def replace(self, **changes: Any) -> Frame:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
