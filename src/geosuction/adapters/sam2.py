"""Boxes to instance masks with SAM2: one image encoding per frame, the best of three masks per box.

Extra: ``pip install 'geosuction[sam2]'`` (torch, transformers, pillow). Meta's ``sam2``
package works too (install it yourself; ``backend="sam2"``).

A *predictor* is any object with the interface of Meta's
``sam2.sam2_image_predictor.SAM2ImagePredictor``:

- ``set_image(rgb)`` with an (H, W, 3) uint8 RGB image (encodes it once);
- ``predict(box=(N, 4) xyxy pixels, multimask_output=True)`` returning
  ``(masks, iou_predictions, low_res_logits)`` with masks ``(N, 3, H, W)`` and
  scores ``(N, 3)`` (for a single box also ``(3, H, W)`` and ``(3,)``).

:class:`TransformersSam2Predictor` provides that interface over
``transformers.Sam2Model`` with its own pre- and post-processing (the
transformers SAM2 image processor needs torchvision, which this package does
not require). :func:`boxes_to_masks` takes any predictor, so tests pass a
predictor built on a tiny randomly initialised ``Sam2Model``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import require

with require("geosuction.adapters.sam2", "torch, transformers and pillow", "sam2"):
    import PIL  # noqa: F401
    import torch
    import torch.nn.functional as F
    import transformers  # noqa: F401

from ..frame import check_rgb
from ..perception.boxes import check_boxes
from ._hf import default_device, loading

__all__ = [
    "DEFAULT_MODEL",
    "Sam2Masks",
    "TransformersSam2Predictor",
    "boxes_to_masks",
    "load_predictor",
]

logger = logging.getLogger(__name__)

#: SAM 2.1 Hiera-tiny in transformers format (must be in the local Hugging Face
#: cache or a local directory: nothing is downloaded unless ``local_files_only=False``).
DEFAULT_MODEL = "facebook/sam2.1-hiera-tiny"

_IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
_IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


@dataclass(frozen=True, eq=False)
class Sam2Masks:
    """SAM2's answer for one frame.

    Attributes
    ----------
    masks : (N, H, W) bool
        One mask per box: the multimask output with the highest predicted IoU.
    iou_pred : (N,) float64
        That mask's predicted IoU.
    chosen : (N,) int
        Which of the multimask outputs was chosen.
    notes : tuple of str
        Boxes whose best mask was empty.
    timings_ms : dict
        ``encode`` (once per frame), ``decode`` (all boxes), ``total``.
    """

    masks: np.ndarray
    iou_pred: np.ndarray
    chosen: np.ndarray
    notes: tuple[str, ...] = ()
    timings_ms: dict = field(default_factory=dict)


class TransformersSam2Predictor:
    """The ``SAM2ImagePredictor`` interface over ``transformers.Sam2Model``.

    Parameters
    ----------
    model : transformers.Sam2Model
        Loaded (``Sam2Model.from_pretrained``) or built from a config.
    device : str or torch.device, optional
        Defaults to the model's device.
    mask_threshold : float
        Logit threshold for the binary masks.

    Notes
    -----
    Pre-processing follows transformers' ``Sam2ImageProcessor``: the image is
    resized (not padded) to the model's square input size, scaled to [0, 1]
    and normalised with the ImageNet mean and std; boxes are scaled by the
    same factors. Masks are the low-resolution logits resized bilinearly to the
    image size and thresholded.
    """

    def __init__(self, model: Any, *, device: Any = None, mask_threshold: float = 0.0) -> None:
        self.model = model.eval()
        self.device = (
            torch.device(device) if device is not None else next(model.parameters()).device
        )
        if device is not None:
            self.model.to(self.device)
        self.mask_threshold = float(mask_threshold)
        self.input_size = int(model.config.prompt_encoder_config.image_size)
        self._embeddings: Any = None
        self._orig_hw: tuple[int, int] | None = None
        self.n_encodings = 0

    def _preprocess(self, rgb: np.ndarray) -> torch.Tensor:
        from PIL import Image

        s = self.input_size
        # PIL's bilinear filter widens with the scale factor, like torchvision's
        # antialiased resize in Sam2ImageProcessor (measured: mean |difference| of the
        # normalised pixels 0.0007 for 1280x720 -> 1024x1024).
        resized = Image.fromarray(rgb).resize((s, s), Image.BILINEAR)
        img = np.asarray(resized, dtype=np.float32) / 255.0
        img = (img - _IMAGENET_MEAN) / _IMAGENET_STD
        return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None].to(self.device)

    def set_image(self, image: np.ndarray) -> None:
        """Encode one (H, W, 3) uint8 RGB image; later ``predict`` calls reuse it."""
        rgb = check_rgb(image, "image")
        with torch.inference_mode():
            pixel_values = self._preprocess(rgb)
            self._embeddings = self.model.get_image_embeddings(pixel_values)
        self._orig_hw = (rgb.shape[0], rgb.shape[1])
        self.n_encodings += 1

    def predict(
        self,
        point_coords: Any = None,
        point_labels: Any = None,
        box: Any = None,
        mask_input: Any = None,
        multimask_output: bool = True,
        return_logits: bool = False,
        normalize_coords: bool = True,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Masks for box prompts, shaped like ``SAM2ImagePredictor.predict``.

        Only ``box`` prompts are supported (points and mask inputs raise).

        Returns
        -------
        masks : (N, C, H, W) float32 0/1 (logits with ``return_logits``); (C, H, W) for one (4,) box
        iou_predictions : (N, C) float32; (C,) for one box
        low_res_logits : (N, C, h, w) float32; (C, h, w) for one box
        """
        if self._embeddings is None or self._orig_hw is None:
            raise RuntimeError("call set_image(image) before predict(...)")
        if point_coords is not None or point_labels is not None or mask_input is not None:
            raise ValueError("TransformersSam2Predictor supports box prompts only")
        if box is None:
            raise ValueError("box is required")
        boxes = np.asarray(box, dtype=np.float32)
        single = boxes.ndim == 1
        boxes = boxes.reshape(-1, 4)
        h, w = self._orig_hw
        s = self.input_size
        scaled = boxes.copy()
        if normalize_coords:
            scaled[:, [0, 2]] *= s / w
            scaled[:, [1, 3]] *= s / h
        with torch.inference_mode():
            out = self.model(
                image_embeddings=self._embeddings,
                input_boxes=torch.from_numpy(scaled)[None].to(self.device),
                multimask_output=multimask_output,
            )
            low = out.pred_masks[0].float()  # (N, C, h, w)
            full = F.interpolate(low, (h, w), mode="bilinear", align_corners=False)
            iou = out.iou_scores[0].float()
        logits = full.cpu().numpy()
        masks = logits if return_logits else (logits > self.mask_threshold).astype(np.float32)
        iou_np = iou.cpu().numpy().astype(np.float32)
        low_np = low.cpu().numpy()
        if single:
            return masks[0], iou_np[0], low_np[0]
        return masks, iou_np, low_np


def load_predictor(
    model: str = DEFAULT_MODEL,
    *,
    backend: str = "transformers",
    device: str | None = None,
    local_files_only: bool = True,
) -> Any:
    """Load a SAM2 predictor.

    Parameters
    ----------
    model : str
        For ``"transformers"``: a model id in the local Hugging Face cache or a
        directory holding ``config.json`` and weights (``Sam2Model`` format).
        For ``"sam2"``: a model id for ``SAM2ImagePredictor.from_pretrained``.
    backend : {"transformers", "sam2"}
    device : str, optional
        ``"cpu"``, ``"cuda"``, ...; default CUDA when available.
    local_files_only : bool
        True (default) never touches the network; set False to allow a download.
    """
    device = default_device(device)
    if backend == "transformers":
        from transformers import Sam2Model

        with loading("SAM2", model, local_files_only):
            net = Sam2Model.from_pretrained(model, local_files_only=local_files_only)
        return TransformersSam2Predictor(net, device=device)
    if backend == "sam2":
        try:
            from sam2.sam2_image_predictor import SAM2ImagePredictor
        except ImportError as exc:
            raise ImportError(
                "backend='sam2' needs Meta's sam2 package (pip install sam2)"
            ) from exc
        return SAM2ImagePredictor.from_pretrained(model, device=device)
    raise ValueError(f"backend must be 'transformers' or 'sam2', got {backend!r}")


def boxes_to_masks(
    rgb: np.ndarray,
    boxes_xyxy: Any,
    *,
    predictor: Any = None,
    model: str = DEFAULT_MODEL,
    backend: str = "transformers",
    device: str | None = None,
) -> Sam2Masks:
    """One SAM2 mask per box; the image is encoded once for all boxes.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    boxes_xyxy : (N, 4) float, pixels
        ``[x0, y0, x1, y1]`` inside the image.
    predictor : SAM2ImagePredictor-like, optional
        Loaded with :func:`load_predictor` (``model``, ``backend``, ``device``) when None.

    Returns
    -------
    Sam2Masks
        For each box, the multimask output with the highest predicted IoU.
    """
    t0 = time.perf_counter()
    rgb = check_rgb(rgb)
    h, w = rgb.shape[:2]
    boxes = check_boxes(boxes_xyxy, (h, w))
    n = boxes.shape[0]
    if n == 0:
        return Sam2Masks(
            np.zeros((0, h, w), bool),
            np.zeros(0),
            np.zeros(0, int),
            (),
            {"encode": 0.0, "decode": 0.0, "total": 0.0},
        )
    if predictor is None:
        predictor = load_predictor(model, backend=backend, device=device)
    predictor.set_image(rgb)
    t1 = time.perf_counter()
    masks, scores, _ = predictor.predict(box=boxes.astype(np.float32), multimask_output=True)
    t2 = time.perf_counter()
    masks = np.asarray(masks)
    scores = np.asarray(scores, dtype=np.float64)
    if masks.ndim == 3:  # one box: (C, H, W)
        masks, scores = masks[None], scores.reshape(1, -1)
    if masks.shape[0] != n or masks.shape[2:] != (h, w) or scores.shape != masks.shape[:2]:
        raise ValueError(
            f"predictor returned masks {masks.shape} and scores {scores.shape} for {n} boxes "
            f"on a {w}x{h} image; expected (N, C, H, W) and (N, C)"
        )
    chosen = np.argmax(scores, axis=1)
    best = masks[np.arange(n), chosen] > 0
    notes = tuple(
        f"sam2: box {i} gave an empty mask"
        for i in np.flatnonzero(~best.reshape(n, -1).any(axis=1))
    )
    for note in notes:
        logger.warning(note)
    t3 = time.perf_counter()
    return Sam2Masks(
        masks=best,
        iou_pred=scores[np.arange(n), chosen],
        chosen=chosen.astype(int),
        notes=notes,
        timings_ms={"encode": 1e3 * (t1 - t0), "decode": 1e3 * (t2 - t1), "total": 1e3 * (t3 - t0)},
    )
