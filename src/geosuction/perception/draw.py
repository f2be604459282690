"""Detections drawn over the image: masks, boxes and labels (for ``--overlay``)."""

from __future__ import annotations

import cv2
import numpy as np

from ..frame import check_rgb
from .compose import Detection

__all__ = ["draw_detections"]

#: Distinct RGB colours for instances (cycled).
_PALETTE = np.array(
    [
        (230, 25, 75),
        (60, 180, 75),
        (255, 225, 25),
        (0, 130, 200),
        (245, 130, 48),
        (145, 30, 180),
        (70, 240, 240),
        (240, 50, 230),
        (210, 245, 60),
        (250, 190, 212),
    ],
    dtype=np.uint8,
)


def draw_detections(rgb: np.ndarray, detection: Detection, *, alpha: float = 0.45) -> np.ndarray:
    """Masks, boxes and labels drawn over the image.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    detection : Detection
    alpha : float
        Mask opacity.

    Returns
    -------
    (H, W, 3) uint8, a new image (``rgb`` is not modified).
    """
    rgb = check_rgb(rgb)
    masks = detection.masks
    if masks.shape[1:] != rgb.shape[:2]:
        raise ValueError(
            f"rgb is {rgb.shape[1]}x{rgb.shape[0]} but the masks are "
            f"{masks.shape[2]}x{masks.shape[1]}"
        )
    out = rgb.astype(np.float32)
    for i, m in enumerate(masks):
        colour = _PALETTE[i % len(_PALETTE)].astype(np.float32)
        out[m] = (1 - alpha) * out[m] + alpha * colour
    img = np.ascontiguousarray(np.clip(out, 0, 255).astype(np.uint8))
    h, w = img.shape[:2]
    thick = max(1, int(round(min(h, w) / 300)))
    scale = max(0.35, min(h, w) / 900)
    for i, box in enumerate(detection.boxes_xyxy):
        colour = tuple(int(c) for c in _PALETTE[i % len(_PALETTE)])
        x0, y0, x1, y1 = (int(round(v)) for v in box)
        cv2.rectangle(img, (x0, y0), (max(x0, x1 - 1), max(y0, y1 - 1)), colour, thick)
        label = f"{i}: {detection.labels[i]}"
        if detection.scores is not None:
            label += f" {detection.scores[i]:.2f}"
        (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        ty = y0 - 3 if y0 - th - base - 3 >= 0 else min(h - 1, y0 + th + 3)
        tx = max(0, min(x0, w - tw - 3))  # keep the label inside the image
        cv2.rectangle(img, (tx, ty - th - 2), (min(w - 1, tx + tw + 2), ty + base - 1), colour, -1)
        cv2.putText(
            img, label, (tx + 1, ty - 1), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA
        )
    return img
