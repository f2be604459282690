"""Moved to :mod:`geosuction.perception`; this re-export keeps the old import path working.

``cli/score.py`` and ``cli/hardware.py`` still import from here. New code:
``from geosuction.perception import detect_frame, Detection, ...``.
"""

from .perception.boxes import BoxDetections, DetectionError
from .perception.compose import DETECTORS, SEGMENTERS, Detection, detect_frame, read_prompt_file
from .perception.draw import draw_detections

__all__ = [
    "BoxDetections",
    "DETECTORS",
    "Detection",
    "DetectionError",
    "SEGMENTERS",
    "detect_frame",
    "draw_detections",
    "read_prompt_file",
]
