"""The perception edge: prompt -> boxes -> (N, H, W) instance masks, before scoring.

Layering (enforced by the import-linter contracts in ``pyproject.toml``)::

    cli  >  service  >  perception.compose, perception.draw
                     >  adapters.vlm | adapters.local_detector | adapters.sam2
                     >  perception.grabcut  >  perception.boxes  >  pipeline and the core

- :mod:`~geosuction.perception.boxes`: the vocabulary every detector and
  segmenter speaks (:class:`BoxDetections`, :func:`check_boxes`,
  :class:`DetectionError`). The adapters import it, nothing above.
- :mod:`~geosuction.perception.grabcut`: the segmenter that needs no extra.
- :mod:`~geosuction.perception.compose`: :func:`detect_frame` and the
  ``DETECTORS`` / ``SEGMENTERS`` registries; adapters are loaded by name when chosen.
- :mod:`~geosuction.perception.draw`: the detection overlay.

The core (``frame`` ... ``pipeline``) never imports this package, and this
package never imports an optional extra: only the adapters do, when chosen.
"""

from .boxes import BoxDetections, DetectionError, check_boxes, mask_boxes
from .compose import (
    DETECTORS,
    SEGMENTERS,
    Detection,
    check_names,
    detect_frame,
    read_prompt_file,
)
from .draw import draw_detections
from .grabcut import boxes_to_masks, boxes_to_masks_report

__all__ = [
    "BoxDetections",
    "DETECTORS",
    "Detection",
    "DetectionError",
    "SEGMENTERS",
    "boxes_to_masks",
    "boxes_to_masks_report",
    "check_boxes",
    "check_names",
    "detect_frame",
    "draw_detections",
    "mask_boxes",
    "read_prompt_file",
]
