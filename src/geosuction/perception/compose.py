"""Prompt-driven perception: a detector gives boxes, a segmenter turns them into masks.

This module composes the perception stage of the paper (Section 3.1):

======================= ============================================ ==========================
detector                what it does                                 needs
======================= ============================================ ==========================
``"gemini"``            Gemini Robotics-ER boxes from the prompt     extra ``vlm``, an API key
``"local"``             OWLv2 / Grounding DINO boxes from the prompt extra ``detect``, weights
``"plane"``             the core's offline segmentation (no prompt)  nothing
======================= ============================================ ==========================

======================= ============================================ ==========================
segmenter               what it does                                 needs
======================= ============================================ ==========================
``"grabcut"``           GrabCut on RGB + support-plane depth         nothing (core)
``"sam2"``              SAM2, best of the multimask outputs per box  extra ``sam2``, weights
``None`` (default)      the plane detector's own masks; otherwise
                        ``"grabcut"``
======================= ============================================ ==========================

Adapters are loaded by name only when chosen (``importlib``, like plugins), so
``import geosuction.perception`` pulls in no optional package and the static
import graph of this layer holds none. Missing extras raise ``ImportError``
naming the ``pip install`` to run. A new detector or segmenter is one function
with the registry's signature plus one line in :data:`DETECTORS` or
:data:`SEGMENTERS`.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..frame import Frame
from .boxes import BoxDetections, mask_boxes
from .grabcut import boxes_to_masks_report

__all__ = [
    "Detection",
    "DETECTORS",
    "SEGMENTERS",
    "check_names",
    "detect_frame",
    "read_prompt_file",
]


@dataclass(frozen=True, eq=False)
class Detection:
    """The perception result for one frame.

    Attributes
    ----------
    frame : Frame
        The input frame with ``masks`` (N, H, W) bool and ``labels`` set (N may
        be 0: nothing matched the prompt), and ``meta["detection"]`` recording
        detector, segmenter, model, prompt, boxes and notes.
    boxes_xyxy : (N, 4) float64, pixels
        One box per mask, ``[x0, y0, x1, y1]``.
    labels : tuple of str
    scores : (N,) float64 or None
    timings_ms : dict
        ``{"detector": ms, "segmentation": ms}``: the detector call (for Gemini
        the whole request with retries) and the box-to-mask stage.
    notes : tuple of str
        Warnings from every stage (dropped boxes and why, fallbacks).
    detector, segmenter : str
        What ran (``segmenter`` is ``"plane"`` when the plane detector's own
        masks were kept).
    """

    frame: Frame
    boxes_xyxy: np.ndarray
    labels: tuple[str, ...]
    scores: np.ndarray | None
    timings_ms: dict
    notes: tuple[str, ...]
    detector: str
    segmenter: str

    @property
    def masks(self) -> np.ndarray:
        """(N, H, W) bool instance masks (the frame's)."""
        return self.frame.masks  # type: ignore[return-value]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no masks)."""
        masks = self.masks
        return {
            "detector": self.detector,
            "segmenter": self.segmenter,
            "n_objects": int(masks.shape[0]),
            "objects": [
                {
                    "index": i,
                    "label": self.labels[i],
                    "box_xyxy": np.round(self.boxes_xyxy[i], 2).tolist(),
                    "score": None if self.scores is None else round(float(self.scores[i]), 4),
                    "n_pixels": int(masks[i].sum()),
                }
                for i in range(masks.shape[0])
            ],
            "timings_ms": {k: round(float(v), 3) for k, v in self.timings_ms.items()},
            "notes": list(self.notes),
        }


def read_prompt_file(path: str | Path) -> str:
    """The text of a prompt file (UTF-8); ``ValueError`` naming it when missing or empty."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no such prompt file: {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"prompt file {p}: cannot read it as UTF-8 text ({exc})") from None
    if not text.strip():
        raise ValueError(f"prompt file {p} is empty")
    return text


def _adapter(name: str) -> Any:
    """``geosuction.adapters.<name>``, imported now (its ImportError names the extra)."""
    return importlib.import_module(f"geosuction.adapters.{name}")


# Every detector has the registry's signature (see DETECTORS), hence the repeated parameters.
def _detect_gemini(
    frame: Frame, prompt: str | None, template: str | None, client: Any, options: dict,
    rng: np.random.Generator,
) -> BoxDetections:
    vlm = _adapter("vlm")
    return vlm.detect_boxes(frame.rgb, prompt, prompt_template=template, client=client, **options)


def _detect_local(
    frame: Frame, prompt: str | None, template: str | None, client: Any, options: dict,
    rng: np.random.Generator,
) -> BoxDetections:
    local = _adapter("local_detector")
    queries = local.queries_from_prompt(prompt, template)
    return local.detect_boxes(frame.rgb, queries, detector=client, **options)


def _detect_plane(
    frame: Frame, prompt: str | None, template: str | None, client: Any, options: dict,
    rng: np.random.Generator,
) -> BoxDetections:
    from ..params import ScoringParams
    from ..scene import segment_frame

    t = time.perf_counter()
    masks, plane, unseen, segment_notes = segment_frame(frame, rng=rng, **options)
    notes = [f"plane detector: {note}" for note in segment_notes]
    # A segment most of whose extent gives no depth (a clear bottle's cap) is no object it
    # can vouch for: the masks it hands on are scored as given, without the scorer's
    # visibility rule for offline segments (docs/methods.md, "The visibility model").
    limit = ScoringParams().max_see_through_fraction
    hidden = unseen > limit
    if hidden.any():
        notes.append(
            f"plane detector: skipped {int(hidden.sum())} segment(s) most of whose extent "
            f"gives no depth (unseen share {', '.join(f'{u:.2f}' for u in unseen[hidden])} "
            f"> {limit:g}: transparent?)"
        )
        masks = masks[~hidden]
    if prompt is not None or template is not None:
        notes.append(
            "plane detector: the prompt is ignored "
            "(it segments every object above the support plane)"
        )
    if plane is None:
        notes.append("plane detector: no support plane found")
    return BoxDetections(
        boxes_xyxy=mask_boxes(masks),
        labels=("object",) * masks.shape[0],
        notes=tuple(notes),
        timings_ms={"total": 1000.0 * (time.perf_counter() - t)},
        meta={"detector": "plane", "masks": masks},
    )


def _segment_grabcut(
    frame: Frame, boxes: np.ndarray, model: Any, options: dict, rng: np.random.Generator
) -> tuple[np.ndarray, tuple[str, ...]]:
    return boxes_to_masks_report(frame, boxes, rng=rng, **options)


def _segment_sam2(
    frame: Frame, boxes: np.ndarray, model: Any, options: dict, rng: np.random.Generator
) -> tuple[np.ndarray, tuple[str, ...]]:
    sam2 = _adapter("sam2")
    result = sam2.boxes_to_masks(frame.rgb, boxes, predictor=model, **options)
    return result.masks, result.notes


#: name -> function(frame, prompt, template, client, options, rng) -> BoxDetections
DETECTORS: dict[str, Callable[..., BoxDetections]] = {
    "gemini": _detect_gemini,
    "local": _detect_local,
    "plane": _detect_plane,
}

#: name -> function(frame, boxes, model, options, rng) -> (masks, notes)
SEGMENTERS: dict[str, Callable[..., tuple[np.ndarray, tuple[str, ...]]]] = {
    "grabcut": _segment_grabcut,
    "sam2": _segment_sam2,
}


def check_names(detector: str | None, segmenter: str | None) -> None:
    """``ValueError`` naming the choices for a detector or segmenter name not registered
    (``None`` means the default and passes)."""
    if detector is not None and detector not in DETECTORS:
        raise ValueError(f"detector must be one of {sorted(DETECTORS)}, got {detector!r}")
    if segmenter is not None and segmenter not in SEGMENTERS:
        raise ValueError(f"segmenter must be one of {sorted(SEGMENTERS)}, got {segmenter!r}")


def _choose(
    prompt: str | None, template: str | None, detector: str | None, segmenter: str | None
) -> str:
    """The detector to run (the default follows the prompt); ``ValueError`` for unknown names."""
    has_prompt = (prompt is not None and prompt.strip() != "") or template is not None
    if detector is None:
        detector = "gemini" if has_prompt else "plane"
    check_names(detector, segmenter)
    return detector


def _segment(
    frame: Frame,
    found: BoxDetections,
    detector: str,
    segmenter: str | None,
    model: Any,
    options: dict,
    rng: np.random.Generator,
) -> tuple[np.ndarray, str, tuple[str, ...]]:
    """Masks for the detector's boxes: its own masks (plane, no segmenter named) or a segmenter's.

    Returns ``(masks (N, H, W) bool, segmenter used, notes)``.
    """
    h, w = frame.shape
    own_masks = found.meta.get("masks")
    if segmenter is None and own_masks is not None:
        return np.asarray(own_masks, dtype=bool).reshape(-1, h, w), "plane", ()
    used = segmenter or "grabcut"
    boxes = found.boxes_xyxy
    if boxes.shape[0] and not (
        np.all(boxes[:, :2] >= 0) and np.all(boxes[:, 2] <= w) and np.all(boxes[:, 3] <= h)
    ):
        raise ValueError(f"detector {detector!r} returned boxes outside the {w}x{h} image")
    masks, notes = SEGMENTERS[used](frame, boxes, model, options, rng)
    return np.asarray(masks, dtype=bool).reshape(-1, h, w), used, tuple(notes)


def _detection(
    frame: Frame,
    found: BoxDetections,
    masks: np.ndarray,
    used: str,
    seg_notes: tuple[str, ...],
    *,
    detector: str,
    prompt: str | None,
    prompt_file: str | Path | None,
    timings_ms: dict[str, float],
) -> Detection:
    """The :class:`Detection` of :func:`detect_frame`: the frame with ``masks`` (N, H, W)
    bool and the detector's labels, its ``meta["detection"]`` record, and the notes of
    the detector then the segmenter ``used``."""
    notes = (*found.notes, *seg_notes)
    meta = dict(frame.meta)
    meta["detection"] = {
        "detector": detector,
        "segmenter": used,
        "prompt": prompt,
        "prompt_file": None if prompt_file is None else str(prompt_file),
        "model": found.meta.get("model"),
        "boxes_xyxy": np.round(found.boxes_xyxy, 3).tolist(),
        "labels": list(found.labels),
        "notes": list(notes),
        "detector_timings_ms": {k: round(float(v), 3) for k, v in found.timings_ms.items()},
    }
    return Detection(
        frame=frame.replace(masks=masks, labels=found.labels, meta=meta),
        boxes_xyxy=found.boxes_xyxy,
        labels=found.labels,
        scores=found.scores,
        timings_ms=timings_ms,
        notes=notes,
        detector=detector,
        segmenter=used,
    )


def detect_frame(
    frame: Frame,
    *,
    prompt: str | None = None,
    prompt_file: str | Path | None = None,
    detector: str | None = None,
    segmenter: str | None = None,
    detector_options: dict | None = None,
    segmenter_options: dict | None = None,
    client: Any = None,
    segmenter_model: Any = None,
    rng: int | np.random.Generator | None = None,
) -> Detection:
    """Detect the objects a prompt names and segment each into an instance mask.

    Parameters
    ----------
    frame : Frame
        The RGB-D frame; any masks it has are replaced (the input is not modified).
    prompt : str, optional
        Free text naming the targets ("milk cartons only"). For ``"gemini"`` it
        goes into the default Robotics-ER prompt; for ``"local"`` it is split
        into text queries at commas, semicolons and new lines.
    prompt_file : path, optional
        A full custom prompt (Gemini) or one query per line (local). A
        ``{prompt}`` placeholder in it takes ``prompt``.
    detector : {"gemini", "local", "plane"}, optional
        Default ``"gemini"`` when a prompt or prompt file is given, else ``"plane"``.
    segmenter : {"grabcut", "sam2"}, optional
        Default: the plane detector keeps its own masks; boxes from other
        detectors go to ``"grabcut"``. Naming one always runs it on the boxes.
    detector_options, segmenter_options : dict, optional
        Keyword arguments for the adapter (``model``, ``timeout_s``,
        ``thinking_budget``, ``max_side_px``, ``base_url`` for Gemini; see
        ``docs/adapters.md``).
    client : object, optional
        The detector's client: a ``google.genai.Client`` for ``"gemini"``, a
        loaded detector (:class:`geosuction.adapters.local_detector.LocalDetector`)
        for ``"local"``. Built from the options when None.
    segmenter_model : object, optional
        A loaded SAM2 predictor for ``"sam2"``.
    rng : seed or Generator
        For the plane fits and GrabCut.

    Returns
    -------
    Detection

    Raises
    ------
    ValueError
        Bad arguments, unreadable prompt file.
    ImportError
        The chosen adapter's extra is not installed (names the pip command).
    DetectionError
        The detector service failed (see :mod:`geosuction.adapters.vlm`).
    """
    if not isinstance(frame, Frame):
        raise ValueError(f"frame must be a geosuction.Frame, got {type(frame).__name__}")
    if prompt is not None and not isinstance(prompt, str):
        raise ValueError(f"prompt must be a str, got {type(prompt).__name__}")
    template = read_prompt_file(prompt_file) if prompt_file is not None else None
    detector = _choose(prompt, template, detector, segmenter)
    rng = np.random.default_rng(rng)

    t0 = time.perf_counter()
    found = DETECTORS[detector](frame, prompt, template, client, dict(detector_options or {}), rng)
    t1 = time.perf_counter()
    masks, used, seg_notes = _segment(
        frame, found, detector, segmenter, segmenter_model, dict(segmenter_options or {}), rng
    )
    t2 = time.perf_counter()
    timings_ms = {"detector": 1000.0 * (t1 - t0), "segmentation": 1000.0 * (t2 - t1)}
    return _detection(
        frame, found, masks, used, seg_notes,
        detector=detector, prompt=prompt, prompt_file=prompt_file, timings_ms=timings_ms,
    )
