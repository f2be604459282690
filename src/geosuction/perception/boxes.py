"""The vocabulary of the perception edge: what a detector returns and a segmenter takes.

Every detector (Gemini, the local open-vocabulary models, the plane detector)
returns a :class:`BoxDetections`; every segmenter (GrabCut, SAM2) takes pixel
boxes checked by :func:`check_boxes`. Service failures raise
:class:`DetectionError`. Only numpy: the adapters import this module, so it
must stay below them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["BoxDetections", "DetectionError", "check_boxes", "mask_boxes"]


class DetectionError(RuntimeError):
    """A detector or segmenter could not run (service error, timeout, refused key)."""


@dataclass(frozen=True, eq=False)
class BoxDetections:
    """What a detector returns: boxes in the pixels of the image it was given.

    Attributes
    ----------
    boxes_xyxy : (N, 4) float64, pixels
        ``[x0, y0, x1, y1]``, ``x`` along columns, inside the image, non-empty.
    labels : tuple of str, one per box
    scores : (N,) float64 or None
        Detector confidences where the detector has them.
    notes : tuple of str
        Warnings: boxes dropped or repaired (with counts and reasons), retries.
    timings_ms : dict of str to float, milliseconds
        The detector's own stages (``total`` always present).
    meta : dict
        Provenance: detector, model, prompt, attempts, ...
    """

    boxes_xyxy: np.ndarray
    labels: tuple[str, ...]
    scores: np.ndarray | None = None
    notes: tuple[str, ...] = ()
    timings_ms: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        object.__setattr__(self, "boxes_xyxy", boxes)
        labels = tuple(str(x) for x in self.labels)
        if len(labels) != boxes.shape[0]:
            raise ValueError(
                f"labels has {len(labels)} entries but there are {boxes.shape[0]} boxes"
            )
        object.__setattr__(self, "labels", labels)
        if self.scores is not None:
            scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
            if scores.shape[0] != boxes.shape[0]:
                raise ValueError(
                    f"scores has {scores.shape[0]} entries but there are {boxes.shape[0]} boxes"
                )
            object.__setattr__(self, "scores", scores)


def check_boxes(boxes_xyxy: Any, shape: tuple[int, int], name: str = "boxes_xyxy") -> np.ndarray:
    """Return boxes as (N, 4) float64 ``[x0, y0, x1, y1]`` pixels or raise ``ValueError``.

    Parameters
    ----------
    boxes_xyxy : array-like, (N, 4)
        Pixel boxes, ``x`` along columns and ``y`` along rows, ``x0 < x1`` and
        ``y0 < y1``; the pixel with column ``u`` spans ``[u, u + 1)``.
    shape : (H, W)
        Image size; every box must overlap the image (parts outside are clipped).
    name : str
        Argument name used in the error message.
    """
    boxes = np.asarray(boxes_xyxy, dtype=np.float64)
    if boxes.ndim == 1 and boxes.size == 0:
        boxes = boxes.reshape(0, 4)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"{name} must have shape (N, 4), got {boxes.shape}")
    if not np.all(np.isfinite(boxes)):
        raise ValueError(f"{name} must be finite")
    bad = np.flatnonzero((boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1]))
    if bad.size:
        raise ValueError(
            f"{name}[{bad[0]}] = {boxes[bad[0]].tolist()} is empty: need x0 < x1 and y0 < y1"
        )
    h, w = shape
    outside = np.flatnonzero(
        (boxes[:, 2] <= 0) | (boxes[:, 3] <= 0) | (boxes[:, 0] >= w) | (boxes[:, 1] >= h)
    )
    if outside.size:
        raise ValueError(
            f"{name}[{outside[0]}] = {boxes[outside[0]].tolist()} lies outside the {w}x{h} image"
        )
    return boxes


def mask_boxes(masks: np.ndarray) -> np.ndarray:
    """The pixel bounding box of each mask.

    Parameters
    ----------
    masks : (N, H, W) bool
        Non-empty instance masks.

    Returns
    -------
    (N, 4) float64, pixels
        ``[x0, y0, x1, y1]`` with exclusive ends: the tightest box holding each mask.
    """
    masks = np.asarray(masks, dtype=bool)
    rows = masks.any(axis=2)  # (N, H)
    cols = masks.any(axis=1)  # (N, W)
    if masks.shape[0] and not (rows.any(axis=1).all()):
        empty = int(np.flatnonzero(~rows.any(axis=1))[0])
        raise ValueError(f"masks[{empty}] is empty: it has no bounding box")
    h, w = masks.shape[1:]
    r0 = rows.argmax(axis=1)
    r1 = h - rows[:, ::-1].argmax(axis=1)
    c0 = cols.argmax(axis=1)
    c1 = w - cols[:, ::-1].argmax(axis=1)
    return np.stack([c0, r0, c1, r1], axis=1).astype(np.float64).reshape(-1, 4)
