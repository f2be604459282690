"""Offline, keyless open-vocabulary detection (OWLv2 or Grounding DINO via transformers).

Extra: ``pip install 'geosuction[detect]'`` (torch, transformers, pillow).

The same prompt that drives Gemini becomes a list of text queries
(:func:`queries_from_prompt`). OWLv2 scores every predicted box against every
query; Grounding DINO gets the queries as one caption ("a milk carton. a
bottle.") and labels each box with the phrase it matched. Boxes above
``threshold`` survive class-agnostic non-maximum suppression and come back in
the pixels of the original image. Which model runs follows from the loaded
model's ``config.model_type`` (``"owlv2"`` or ``"grounding-dino"``), CPU or GPU.

Weights are never downloaded unless asked: :func:`load_detector` reads a local
directory or the local Hugging Face cache (``local_files_only=True``). Tests
build a :class:`LocalDetector` from tiny randomly initialised OWLv2 and Grounding
DINO models with in-memory tokenizers, and run the real processors' pre- and
post-processing.
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import require

with require("geosuction.adapters.local_detector", "torch, transformers and pillow", "detect"):
    import PIL  # noqa: F401  (the PIL image processor backend)
    import torch
    import transformers  # noqa: F401

from ..frame import check_rgb
from ..perception.boxes import BoxDetections
from ._hf import default_device, loading

__all__ = [
    "DEFAULT_MODEL",
    "DEFAULT_QUERIES",
    "LocalDetector",
    "detect_boxes",
    "load_detector",
    "nms_xyxy",
    "queries_from_prompt",
]

logger = logging.getLogger(__name__)

#: OWLv2 base, ensemble checkpoint (must be local: a directory or the HF cache).
#: ``IDEA-Research/grounding-dino-tiny`` selects Grounding DINO.
DEFAULT_MODEL = "google/owlv2-base-patch16-ensemble"

#: ``config.model_type`` values this adapter runs.
MODEL_TYPES = ("owlv2", "grounding-dino")

#: Queries used when no prompt is given: aseptic cartons in their usual states.
DEFAULT_QUERIES = (
    "an aseptic beverage carton",
    "a crushed drink carton",
    "a milk carton",
    "a juice carton",
)


def queries_from_prompt(prompt: str | None, template: str | None = None) -> tuple[str, ...]:
    """Text queries from a prompt: split at commas, semicolons and new lines.

    ``template`` (a prompt file) holds one query per line; a ``{prompt}`` line
    is replaced by the prompt's queries. Lines starting with ``#`` are comments.
    """

    def split(text: str) -> list[str]:
        return [q.strip() for q in re.split(r"[,;\n]", text) if q.strip()]

    if template is not None:
        out: list[str] = []
        for line in template.splitlines():
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            if line in ("{prompt}", "{target}"):
                out.extend(split(prompt or "") or DEFAULT_QUERIES)
            else:
                out.append(line)
        if not out:
            raise ValueError("prompt file holds no queries")
        if (
            prompt
            and prompt.strip()
            and not any(line.strip() in ("{prompt}", "{target}") for line in template.splitlines())
        ):
            raise ValueError(
                "both a prompt and a prompt file were given, but the prompt file has no "
                "{prompt} line to put the prompt in"
            )
        return tuple(out)
    if prompt is None or not prompt.strip():
        return DEFAULT_QUERIES
    return tuple(split(prompt))


@dataclass(frozen=True, eq=False)
class LocalDetector:
    """A loaded open-vocabulary detector.

    Attributes
    ----------
    model : transformers.Owlv2ForObjectDetection or GroundingDinoForObjectDetection
    processor : the matching transformers processor
    device : torch.device
    name : str
        Model id or path, for provenance.
    """

    model: Any
    processor: Any
    device: Any
    name: str = "owlv2"


def load_detector(
    model: str = DEFAULT_MODEL, *, device: str | None = None, local_files_only: bool = True
) -> LocalDetector:
    """Load OWLv2 or Grounding DINO weights and processor from a directory or the HF cache.

    ``local_files_only=False`` allows a download from the Hugging Face hub.
    """
    from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor

    device = default_device(device)
    with loading("detector", model, local_files_only):
        net = AutoModelForZeroShotObjectDetection.from_pretrained(
            model, local_files_only=local_files_only
        )
        proc = AutoProcessor.from_pretrained(model, local_files_only=local_files_only)
    if net.config.model_type not in MODEL_TYPES:
        raise ValueError(
            f"model {model!r} is a {net.config.model_type!r}; supported: {', '.join(MODEL_TYPES)}"
        )
    dev = torch.device(device)
    return LocalDetector(model=net.eval().to(dev), processor=proc, device=dev, name=model)


def nms_xyxy(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices kept by greedy class-agnostic non-maximum suppression, best first.

    ``boxes`` (N, 4) xyxy, ``scores`` (N,). The loop runs over kept boxes, each
    step vectorised over the rest.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    area = np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(boxes[:, 3] - boxes[:, 1], 0, None)
    keep: list[int] = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        x0 = np.maximum(boxes[i, 0], boxes[rest, 0])
        y0 = np.maximum(boxes[i, 1], boxes[rest, 1])
        x1 = np.minimum(boxes[i, 2], boxes[rest, 2])
        y1 = np.minimum(boxes[i, 3], boxes[rest, 3])
        inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
        iou = inter / np.maximum(area[i] + area[rest] - inter, 1e-12)
        order = rest[iou <= iou_threshold]
    return np.asarray(keep, dtype=int)


def _caption(queries: tuple[str, ...]) -> str:
    """Grounding DINO's caption: lower-case phrases each ended by a period."""
    return " ".join(q.strip().lower().rstrip(".") + "." for q in queries)


def _query_for_phrase(phrase: str, queries: tuple[str, ...]) -> str:
    """The first query containing the phrase Grounding DINO matched (else the phrase)."""
    p = " ".join(phrase.replace("[SEP]", " ").replace("[CLS]", " ").replace(".", " ").split())
    if not p:
        return "object"
    for q in queries:
        if p in q.lower() or q.lower().rstrip(".") in p:
            return q
    return p


def _check_queries(queries: Any) -> tuple[str, ...]:
    if queries is None:
        queries = DEFAULT_QUERIES
    if isinstance(queries, str):
        queries = (queries,)
    queries = tuple(str(q) for q in queries)
    if not queries or not all(q.strip() for q in queries):
        raise ValueError(f"queries must be non-empty strings, got {queries!r}")
    return queries


def _run_model(
    detector: LocalDetector,
    kind: str,
    rgb: np.ndarray,
    queries: tuple[str, ...],
    threshold: float,
    text_threshold: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
    """The model's raw detections above ``threshold``, in pixels of ``rgb``.

    Returns boxes (N, 4) float64 (not yet clipped), scores (N,), labels (N,)
    object array of str, and the ``preprocess`` / ``model`` / ``postprocess`` times.
    """
    from PIL import Image

    t0 = time.perf_counter()
    h, w = rgb.shape[:2]
    image = Image.fromarray(rgb)
    if kind == "owlv2":
        inputs = detector.processor(text=[list(queries)], images=image, return_tensors="pt")
    else:
        inputs = detector.processor(images=image, text=_caption(queries), return_tensors="pt")
    inputs = {k: (v.to(detector.device) if hasattr(v, "to") else v) for k, v in inputs.items()}
    t1 = time.perf_counter()
    with torch.inference_mode():
        outputs = detector.model(**inputs)
    t2 = time.perf_counter()
    if kind == "owlv2":
        # OWLv2 pads the image to a square at the bottom and right before resizing,
        # so its normalised boxes are relative to that square.
        side = max(h, w)
        result = detector.processor.post_process_grounded_object_detection(
            outputs, threshold=threshold, target_sizes=[(side, side)], text_labels=[list(queries)]
        )[0]
        label_idx = result["labels"].detach().cpu().numpy().astype(int).reshape(-1)
        labels = np.asarray([queries[i] for i in label_idx], dtype=object)
    else:
        result = detector.processor.post_process_grounded_object_detection(
            outputs,
            inputs["input_ids"],
            threshold=threshold,
            text_threshold=text_threshold,
            target_sizes=[(h, w)],
        )[0]
        labels = np.asarray(
            [_query_for_phrase(p, queries) for p in result["text_labels"]], dtype=object
        )
    boxes = result["boxes"].detach().cpu().numpy().astype(np.float64).reshape(-1, 4)
    scores = result["scores"].detach().cpu().numpy().astype(np.float64).reshape(-1)
    t3 = time.perf_counter()
    times = {
        "preprocess": 1e3 * (t1 - t0), "model": 1e3 * (t2 - t1), "postprocess": 1e3 * (t3 - t2)
    }
    return boxes, scores, labels, times


def _select(
    boxes: np.ndarray,
    scores: np.ndarray,
    labels: np.ndarray,
    shape: tuple[int, int],
    *,
    min_box_px: float,
    nms_iou: float,
    max_boxes: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """Clip to the image, drop boxes under ``min_box_px``, NMS, keep the ``max_boxes`` best.

    Returns the kept boxes, scores, labels and notes on what was dropped.
    """
    h, w = shape
    n_raw = boxes.shape[0]
    boxes = boxes.copy()
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, w)
    boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, h)
    ok = ((boxes[:, 2] - boxes[:, 0]) >= min_box_px) & ((boxes[:, 3] - boxes[:, 1]) >= min_box_px)
    notes: list[str] = []
    if (~ok).any():
        notes.append(
            f"local: dropped {int((~ok).sum())} of {n_raw} boxes above threshold: under "
            f"{min_box_px:g} px after clipping to the image (e.g. in OWLv2's padding)"
        )
    boxes, scores, labels = boxes[ok], scores[ok], labels[ok]
    keep = nms_xyxy(boxes, scores, nms_iou)
    if keep.size > max_boxes:
        notes.append(f"local: kept the {max_boxes} best of {keep.size} boxes after NMS")
        keep = keep[:max_boxes]
    return boxes[keep], scores[keep], labels[keep], notes


def detect_boxes(
    rgb: np.ndarray, queries: Any = None, *, detector: LocalDetector | None = None,
    model: str = DEFAULT_MODEL, device: str | None = None, threshold: float = 0.2,
    text_threshold: float = 0.25, nms_iou: float = 0.5, max_boxes: int = 50,
    min_box_px: float = 2.0,
) -> BoxDetections:
    """Open-vocabulary boxes for text queries.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    queries : sequence of str, optional
        Text queries (see :func:`queries_from_prompt`); default :data:`DEFAULT_QUERIES`.
    detector : LocalDetector, optional
        Loaded with :func:`load_detector` (``model``, ``device``) when None.
    threshold : float
        Minimum sigmoid score of the best-matching query (OWLv2) or caption token
        (Grounding DINO's box threshold).
    text_threshold : float
        Grounding DINO only: caption tokens above this score form a box's phrase.
    nms_iou : float
        Class-agnostic NMS IoU threshold.
    max_boxes : int
        Keep at most this many boxes (highest scores).
    min_box_px : float
        Boxes narrower or shorter than this after clipping to the image are dropped.

    Returns
    -------
    BoxDetections
        Pixel boxes, labels (the best-matching query; for Grounding DINO the query
        containing the matched phrase, else the phrase), scores, notes and timings.
    """
    t0 = time.perf_counter()
    rgb = check_rgb(rgb)
    queries = _check_queries(queries)
    if not (0.0 <= threshold <= 1.0):
        raise ValueError(f"threshold must be in [0, 1], got {threshold}")
    if detector is None:
        detector = load_detector(model, device=device)
    kind = getattr(detector.model.config, "model_type", None)
    if kind not in MODEL_TYPES:
        raise ValueError(f"detector model is a {kind!r}; supported: {', '.join(MODEL_TYPES)}")
    raw_boxes, raw_scores, raw_labels, times = _run_model(
        detector, kind, rgb, queries, threshold, text_threshold
    )
    boxes, scores, labels, notes = _select(
        raw_boxes, raw_scores, raw_labels, rgb.shape[:2],
        min_box_px=min_box_px, nms_iou=nms_iou, max_boxes=max_boxes,
    )
    for note in notes:
        logger.warning(note)
    return BoxDetections(
        boxes_xyxy=boxes,
        labels=tuple(str(x) for x in labels),
        scores=scores,
        notes=tuple(notes),
        timings_ms={**times, "total": 1e3 * (time.perf_counter() - t0)},
        meta={
            "detector": "local",
            "model": detector.name,
            "model_type": kind,
            "queries": list(queries),
            "n_above_threshold": int(raw_boxes.shape[0]),
        },
    )
