"""Result types: a grasp per object, the objects of a frame. All JSON-serialisable."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .pose import to_ros_pose

__all__ = ["Grasp", "ObjectResult", "FrameResult"]


def _list(a: np.ndarray | None, ndigits: int = 6) -> list[Any] | None:
    if a is None:
        return None
    out: list[Any] = np.round(np.asarray(a, dtype=np.float64), ndigits).tolist()
    return out


def _round_pose(pose: dict[str, Any], ndigits: int = 9) -> dict[str, Any]:
    """A PoseStamped-shaped dict with its numbers rounded (nanometres, 1e-9 in the quaternion)."""
    p = pose["pose"]
    return {"header": dict(pose["header"]),
            "pose": {part: {k: round(float(v), ndigits) for k, v in p[part].items()}
                     for part in ("position", "orientation")}}


@dataclass(frozen=True, eq=False)
class Grasp:
    """One suction grasp.

    Attributes
    ----------
    pixel_uv : (int, int)
        Contact pixel, (column, row).
    point_m : (3,) float64, metres
        Contact point in the camera frame.
    normal : (3,) float64
        Unit surface normal there, facing the camera.
    approach : (3,) float64
        Unit approach direction (the way the cup travels, into the surface).
    grasp2cam : (4, 4) float64
        Cup pose in the camera frame: origin at the contact point, z-axis along
        ``approach`` (see ``docs/conventions.md`` for x and y).
    grasp2base : (4, 4) float64 or None
        The same pose in the robot base frame when the frame has ``cam2base``.
    score : float
        Footprint-averaged suction score in [0, 1].
    flatness, tilt_deg : float
        Flatness term f and the surface tilt theta (degrees) at the contact pixel.
    method : str
        The scoring method that produced it.
    fallback : bool
        True when no point cleared ``s_min`` and this is the global maximum.
    """

    pixel_uv: tuple[int, int]
    point_m: np.ndarray
    normal: np.ndarray
    approach: np.ndarray
    grasp2cam: np.ndarray
    score: float
    flatness: float
    tilt_deg: float
    method: str
    fallback: bool = False
    grasp2base: np.ndarray | None = None

    def ros_pose(self, *, camera_frame: str = "camera",
                 base_frame: str = "base") -> dict[str, dict[str, Any] | None]:
        """This pose as ROS ``PoseStamped``-shaped dicts (:func:`geosuction.pose.to_ros_pose`):
        ``{"camera": ..., "base": ... or None}``, metres and a unit quaternion (x, y, z, w)."""
        return to_ros_pose(self, camera_frame=camera_frame, base_frame=base_frame)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (metres, degrees); ``ros_pose`` is :meth:`ros_pose` rounded."""
        ros = {k: None if v is None else _round_pose(v) for k, v in self.ros_pose().items()}
        return {
            "pixel_uv": [int(self.pixel_uv[0]), int(self.pixel_uv[1])],
            "point_m": _list(self.point_m),
            "normal": _list(self.normal),
            "approach": _list(self.approach),
            "grasp2cam": _list(self.grasp2cam),
            "grasp2base": _list(self.grasp2base),
            "score": round(float(self.score), 6),
            "flatness": round(float(self.flatness), 6),
            "tilt_deg": round(float(self.tilt_deg), 4),
            "method": self.method,
            "fallback": bool(self.fallback),
            "ros_pose": ros,
        }


@dataclass(frozen=True, eq=False)
class ObjectResult:
    """What scoring one instance mask gave.

    ``grasp`` is None when the object could not be scored; ``reason`` then says
    why (too few valid pixels, no surface estimate, ...). ``candidates`` is the
    ranked list (best first, the selected grasp included) for retries.
    ``diagnostics`` holds the object's scales and noise floor (``depth_m``,
    ``cup_radius_px``, ``noise_floor``, ``noise_floor_source``).
    """

    index: int
    label: str | None
    grasp: Grasp | None
    reason: str | None
    candidates: tuple[Grasp, ...] = ()
    n_pixels: int = 0
    n_valid: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "label": self.label,
            "grasp": None if self.grasp is None else self.grasp.to_dict(),
            "reason": self.reason,
            "candidates": [c.to_dict() for c in self.candidates],
            "n_pixels": self.n_pixels,
            "n_valid": self.n_valid,
            "timings_ms": {k: round(v, 4) for k, v in self.timings_ms.items()},
            "diagnostics": {k: (round(v, 6) if isinstance(v, float) else v)
                            for k, v in self.diagnostics.items()},
        }


@dataclass(frozen=True, eq=False)
class FrameResult:
    """The grasps of one frame for one method.

    ``score_map`` is an (H, W) float32 image of footprint-averaged scores, NaN
    outside the scored masks; ``masks`` (N, H, W) bool are the masks that were
    scored (the frame's, or the offline segmenter's). Neither goes to JSON.
    """

    method: str
    objects: tuple[ObjectResult, ...]
    approach: np.ndarray
    approach_source: str
    params: dict[str, Any]
    timings_ms: dict[str, float] = field(default_factory=dict)
    source: str | None = None
    mask_source: str = "frame"
    score_map: np.ndarray | None = None
    masks: np.ndarray | None = None
    notes: tuple[str, ...] = ()

    @property
    def grasps(self) -> list[Grasp | None]:
        """One entry per object: its grasp or None."""
        return [o.grasp for o in self.objects]

    @property
    def n_grasps(self) -> int:
        return sum(o.grasp is not None for o in self.objects)

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "method": self.method,
            "mask_source": self.mask_source,
            "approach": _list(self.approach),
            "approach_source": self.approach_source,
            "n_objects": len(self.objects),
            "n_grasps": self.n_grasps,
            "objects": [o.to_dict() for o in self.objects],
            "params": self.params,
            "timings_ms": {k: round(v, 4) for k, v in self.timings_ms.items()},
            "notes": list(self.notes),
        }
