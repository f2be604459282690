"""Judging grasps without a robot: seal and wrench models, statistics, the paper's experiments.

``seal``, ``wrench``, ``stats``, ``export`` and ``report`` need only numpy and
scipy (the seal model ray-casts through a caster object you pass in); the
experiments (:mod:`.experiments`, one module per experiment) render scenes
with :mod:`geosuction.synth` (extra ``sim``, Open3D) and ``plots`` uses
matplotlib; :mod:`.realframes` is the independent seal check on real frames
(``geosuction evaluate``). Nothing heavy is imported here.

What needs the ``sim`` extra and what does not: the real-frame judge
(:mod:`.realframes`, the core ``geosuction evaluate`` command) and the seal,
wrench, statistics, export and report modules are numpy/scipy only and import
with the core install. The experiments render with the simulator, so they are
importable only with ``pip install 'geosuction[sim]'``: their names here
(``run_grasp``, ``format_table``, ...) load :mod:`.experiments` on first use,
and without open3d that raises ``ImportError`` naming the extra (as
``import geosuction.synth`` and ``import geosuction.evaluate.experiments`` do).
"""

from typing import Any

from ..datasets.suctionnet import (
    export_suctionnet,
    suction_array,
    suctionnet_path,
    write_suctionnet_view,
)
from .report import write_outputs
from .seal import SealParams, SealResult, evaluate_seal
from .stats import Rate, clutter_rates, consistency, point_spread, rate, wilson_interval
from .wrench import VacuumParams, WrenchResult, check_hold

#: Names loaded from :mod:`.experiments` on first use (they need the ``sim`` extra).
_EXPERIMENT_NAMES = frozenset({
    "EXPERIMENTS", "SUITES", "ExperimentResult", "detect", "format_table", "judge_grasp",
    "preset_params", "run_clutter", "run_consistency", "run_grasp",
})


def __getattr__(name: str) -> Any:
    if name in _EXPERIMENT_NAMES:
        from . import experiments  # without the sim extra: ImportError naming it

        return getattr(experiments, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "EXPERIMENTS",
    "SUITES",
    "ExperimentResult",
    "Rate",
    "SealParams",
    "SealResult",
    "VacuumParams",
    "WrenchResult",
    "check_hold",
    "clutter_rates",
    "consistency",
    "detect",
    "evaluate_seal",
    "export_suctionnet",
    "format_table",
    "judge_grasp",
    "point_spread",
    "preset_params",
    "rate",
    "run_clutter",
    "run_consistency",
    "run_grasp",
    "suction_array",
    "suctionnet_path",
    "wilson_interval",
    "write_outputs",
    "write_suctionnet_view",
]
