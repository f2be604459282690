"""The paper's three experiments on synthetic scenes, judged by the seal and wrench models.

One module per experiment, and the pieces they share:

================ ===================================================================
``consistency``  Table I: spread of the selected point over repeated noisy frames
``grasp``        Table II: single-object grasp success (suites ``paper`` and ``field``)
``clutter``      Table III: recall, conditional success and retrieval in clutter
``detections``   carton detections from the ground truth (``gt``) or the offline segmenter
``judging``      scoring the masks, and the seal-then-lift verdict on the clean mesh
``tables``       the text tables; ``paper``: the paper's own numbers
``common``       the result type, argument checks, seeds, parameter sets
================ ===================================================================

Every runner is a pure function of its arguments (``seed`` included) and
returns an :class:`ExperimentResult` whose ``rows`` are the table, beside the
paper's own numbers (``PAPER_TABLE_*``).
"""

from ... import synth as _synth  # noqa: F401  (the sim extra's gate: ImportError without open3d)
from .clutter import clutter_plan, run_clutter
from .common import ExperimentResult, preset_params
from .consistency import run_consistency
from .detections import MATCH_IOU, MIN_VISIBLE_PX, detect
from .grasp import SUITES, run_grasp
from .judging import judge_grasp
from .paper import PAPER_CLUTTER_COUNTS, PAPER_TABLE_I, PAPER_TABLE_II, PAPER_TABLE_III
from .tables import format_table

#: experiment name -> runner
EXPERIMENTS = {"consistency": run_consistency, "grasp": run_grasp, "clutter": run_clutter}

__all__ = [
    "EXPERIMENTS",
    "MATCH_IOU",
    "MIN_VISIBLE_PX",
    "PAPER_CLUTTER_COUNTS",
    "PAPER_TABLE_I",
    "PAPER_TABLE_II",
    "PAPER_TABLE_III",
    "SUITES",
    "ExperimentResult",
    "clutter_plan",
    "detect",
    "format_table",
    "judge_grasp",
    "preset_params",
    "run_clutter",
    "run_consistency",
    "run_grasp",
]
