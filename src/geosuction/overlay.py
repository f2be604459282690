"""Overlay image: per-object score heatmap over the RGB, mask outlines, grasps."""

from __future__ import annotations

import cv2
import numpy as np

from .frame import Frame
from .result import FrameResult

__all__ = ["draw_overlay"]

GREEN = (40, 220, 40)
ORANGE = (255, 150, 0)
RED = (230, 40, 40)
WHITE = (255, 255, 255)


def draw_overlay(frame: Frame, result: FrameResult, *, alpha: float = 0.6) -> np.ndarray:
    """Render ``result`` over ``frame.rgb``.

    Footprint-averaged scores inside the scored masks are drawn with the
    *turbo* colour map (blue 0 to red 1) blended with the RGB; mask outlines in
    white; each object's selected grasp as a green disk of the cup's size with
    its index, a fallback grasp in red; other ranked candidates as orange dots.

    Returns
    -------
    (H, W, 3) uint8 RGB image.
    """
    out = frame.rgb.copy()
    smap = result.score_map
    if smap is not None:
        scored = np.isfinite(smap)
        if scored.any():
            s8 = np.clip(np.nan_to_num(smap) * 255.0, 0, 255).astype(np.uint8)
            heat = cv2.applyColorMap(s8, cv2.COLORMAP_TURBO)[..., ::-1]
            blend = (alpha * heat + (1 - alpha) * out).astype(np.uint8)
            out[scored] = blend[scored]
    masks = result.masks if result.masks is not None else frame.masks
    if masks is not None and masks.shape[0] == len(result.objects):
        for m in masks:
            contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL,
                                           cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(out, contours, -1, WHITE, 1, lineType=cv2.LINE_AA)
    f_px = frame.intrinsics.f_px
    cup_r = 0.5 * float(result.params.get("cup_diameter_m", 0.015))
    for obj in result.objects:
        for cand in obj.candidates[1:]:
            cv2.circle(out, tuple(int(x) for x in cand.pixel_uv), 3, ORANGE, -1, cv2.LINE_AA)
        g = obj.grasp
        if g is None:
            continue
        u, v = (int(x) for x in g.pixel_uv)
        r_px = max(3, int(round(cup_r * f_px / max(float(g.point_m[2]), 1e-3))))
        color = RED if g.fallback else GREEN
        cv2.circle(out, (u, v), r_px, color, 2, cv2.LINE_AA)
        cv2.drawMarker(out, (u, v), color, cv2.MARKER_CROSS, 2 * r_px, 1, cv2.LINE_AA)
        cv2.putText(out, str(obj.index), (u + r_px + 2, v - r_px), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, WHITE, 2, cv2.LINE_AA)
        cv2.putText(out, str(obj.index), (u + r_px + 2, v - r_px), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, color, 1, cv2.LINE_AA)
    return out
