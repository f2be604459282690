"""Where to look: a pixel region, a depth range and a 3D box, for offline segmentation.

A :class:`Workspace` narrows the pixels :func:`geosuction.scene.segment_objects`
considers: the support plane is searched and the objects are cut out only
inside it. Each part is optional; together they intersect.

- ``roi_px``: ``(u0, v0, u1, v1)`` pixel rectangle, columns ``u0 <= u < u1``,
  rows ``v0 <= v < v1`` (clipped to the image).
- ``depth_range_m``: ``(near, far)``, metres along the optical axis.
- ``box_min_m``, ``box_max_m``: an axis-aligned box, metres, in the camera
  frame (``box_frame="camera"``) or in the robot base frame
  (``box_frame="base"``, which needs the frame's ``cam2base``).

Example
-------
>>> ws = Workspace(roi_px=(100, 50, 540, 430), depth_range_m=(0.4, 0.9))
>>> ws.is_empty
False
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .frame import check_transform

__all__ = ["BOX_FRAMES", "Workspace"]

#: Frames a workspace box may be given in.
BOX_FRAMES = ("camera", "base")


def _floats(value: Any, n: int, name: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {n} numbers, got {value!r}") from None
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be {n} finite numbers, got {value!r}")
    return out


@dataclass(frozen=True)
class Workspace:
    """A region of interest for offline segmentation (module docstring).

    Attributes
    ----------
    roi_px : (u0, v0, u1, v1) int, optional
        Pixel rectangle, end exclusive.
    depth_range_m : (near, far) float, optional
        Depth along the optical axis, metres, ``0 <= near < far``.
    box_min_m, box_max_m : (3,) float, optional
        Box corners, metres; both or neither.
    box_frame : {"camera", "base"}
        Frame of the box.
    cam2base : (4, 4) float, optional
        The camera pose for a base-frame box (a fixed camera's calibration,
        e.g. from the cell file); when omitted, :meth:`mask` takes the
        frame's.
    """

    roi_px: tuple[int, int, int, int] | None = None
    depth_range_m: tuple[float, float] | None = None
    box_min_m: tuple[float, float, float] | None = None
    box_max_m: tuple[float, float, float] | None = None
    box_frame: str = "camera"
    cam2base: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if self.roi_px is not None:
            roi = _floats(self.roi_px, 4, "roi_px")
            if not all(v == int(v) for v in roi):
                raise ValueError(f"roi_px must be integer pixels, got {self.roi_px!r}")
            u0, v0, u1, v1 = (int(v) for v in roi)
            if u0 < 0 or v0 < 0 or u1 <= u0 or v1 <= v0:
                raise ValueError(
                    f"roi_px must be (u0, v0, u1, v1) with 0 <= u0 < u1 and 0 <= v0 < v1, "
                    f"got {self.roi_px!r}")
            object.__setattr__(self, "roi_px", (u0, v0, u1, v1))
        if self.depth_range_m is not None:
            near, far = _floats(self.depth_range_m, 2, "depth_range_m")
            if not 0 <= near < far:
                raise ValueError(f"depth_range_m must be (near, far) with 0 <= near < far, "
                                 f"got {self.depth_range_m!r}")
            object.__setattr__(self, "depth_range_m", (near, far))
        if (self.box_min_m is None) != (self.box_max_m is None):
            raise ValueError("box_min_m and box_max_m must be given together")
        if self.box_min_m is not None:
            lo = _floats(self.box_min_m, 3, "box_min_m")
            hi = _floats(self.box_max_m, 3, "box_max_m")
            if not all(a < b for a, b in zip(lo, hi)):
                raise ValueError(f"box_min_m {list(lo)} must be below box_max_m {list(hi)} "
                                 "on every axis")
            object.__setattr__(self, "box_min_m", lo)
            object.__setattr__(self, "box_max_m", hi)
        if self.box_frame not in BOX_FRAMES:
            raise ValueError(f"box_frame must be one of {BOX_FRAMES}, got {self.box_frame!r}")
        if self.cam2base is not None:
            T = check_transform(np.asarray(self.cam2base, dtype=np.float64), "cam2base")
            object.__setattr__(self, "cam2base", tuple(tuple(float(v) for v in r) for r in T))

    @property
    def is_empty(self) -> bool:
        """True when no part is set (the whole image)."""
        return self.roi_px is None and self.depth_range_m is None and self.box_min_m is None

    def mask(self, points: np.ndarray, valid: np.ndarray, *,
             cam2base: np.ndarray | None = None) -> np.ndarray:
        """The valid pixels inside the workspace.

        Parameters
        ----------
        points : (H, W, 3) float32, metres, camera frame
        valid : (H, W) bool
        cam2base : (4, 4) float64, optional
            The frame's camera pose, for a base-frame box when the workspace
            carries none of its own.

        Returns
        -------
        (H, W) bool, ``valid`` restricted to the workspace.
        """
        inside = np.asarray(valid, dtype=bool).copy()
        if self.roi_px is not None:
            u0, v0, u1, v1 = self.roi_px
            roi = np.zeros_like(inside)
            roi[v0:v1, u0:u1] = True
            inside &= roi
        z = points[..., 2]
        if self.depth_range_m is not None:
            near, far = self.depth_range_m
            with np.errstate(invalid="ignore"):
                inside &= (z >= near) & (z <= far)
        if self.box_min_m is not None and self.box_max_m is not None:
            p = points.astype(np.float64)
            if self.box_frame == "base":
                if self.cam2base is not None:
                    cam2base = np.asarray(self.cam2base)
                if cam2base is None:
                    raise ValueError("the workspace box is in the base frame but the frame "
                                     "has no cam2base (give the box in the camera frame, or "
                                     "a frame or cell with cam2base)")
                T = np.asarray(cam2base, dtype=np.float64)
                p = p @ T[:3, :3].T + T[:3, 3]
            lo = np.asarray(self.box_min_m)
            hi = np.asarray(self.box_max_m)
            with np.errstate(invalid="ignore"):
                inside &= np.all((p >= lo) & (p <= hi), axis=-1)
        return inside

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: lists, metres, pixels."""
        return {"roi_px": None if self.roi_px is None else list(self.roi_px),
                "depth_range_m": None if self.depth_range_m is None else list(self.depth_range_m),
                "box_min_m": None if self.box_min_m is None else list(self.box_min_m),
                "box_max_m": None if self.box_max_m is None else list(self.box_max_m),
                "box_frame": self.box_frame}

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any]) -> Workspace:
        """From a config table: ``roi_px``, ``depth_range_m`` or ``depth_range_mm``,
        ``box_min_m``/``box_max_m`` or their ``_mm`` spellings, ``box_frame``.

        An unknown key raises ``ValueError`` naming it.
        """
        known = {"roi_px", "depth_range_m", "depth_range_mm", "box_min_m", "box_max_m",
                 "box_min_mm", "box_max_mm", "box_frame"}
        unknown = sorted(set(table) - known)
        if unknown:
            raise ValueError(f"unknown workspace key(s) {', '.join(unknown)} "
                             f"(known: {', '.join(sorted(known))})")
        kw: dict[str, Any] = {}
        for name in ("depth_range", "box_min", "box_max"):
            if f"{name}_m" in table and f"{name}_mm" in table:
                raise ValueError(f"give {name}_m or {name}_mm, not both")
            if f"{name}_mm" in table:
                n = 2 if name == "depth_range" else 3
                kw[f"{name}_m"] = tuple(v / 1000.0
                                        for v in _floats(table[f"{name}_mm"], n, f"{name}_mm"))
            elif f"{name}_m" in table:
                kw[f"{name}_m"] = table[f"{name}_m"]
        if "roi_px" in table:
            kw["roi_px"] = table["roi_px"]
        if "box_frame" in table:
            kw["box_frame"] = table["box_frame"]
        return cls(**kw)
