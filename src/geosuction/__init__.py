"""geosuction: training-free suction grasp detection on RGB-D frames.

>>> import geosuction as gs
>>> result = gs.score_frame(gs.read_frame("frame.npz"))  # doctest: +SKIP
>>> result.grasps  # doctest: +SKIP
"""

from .cloud import depth_to_points, radius_to_pixels
from .frame import Frame, Intrinsics
from .io import read_frame, write_frame, write_json, write_png
from .params import ScoringParams, params_from_mapping
from .pipeline import METHODS, score_frame
from .result import FrameResult, Grasp, ObjectResult
from .workspace import Workspace

__version__ = "0.1.0"

__all__ = [
    "Frame",
    "METHODS",
    "FrameResult",
    "Grasp",
    "Intrinsics",
    "ObjectResult",
    "ScoringParams",
    "Workspace",
    "__version__",
    "depth_to_points",
    "params_from_mapping",
    "radius_to_pixels",
    "read_frame",
    "score_frame",
    "write_frame",
    "write_json",
    "write_png",
]
