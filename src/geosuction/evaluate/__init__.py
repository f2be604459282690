"""Judging grasps without a robot: seal and wrench models, statistics, the paper's experiments.

``seal``, ``wrench``, ``stats``, ``export`` and ``report`` need only numpy and
scipy (the seal model ray-casts through a caster object you pass in); the
experiments (:mod:`.experiments`, one module per experiment) render scenes
with :mod:`geosuction.synth` (extra ``sim``, Open3D) and ``plots`` uses
matplotlib; :mod:`.realframes` is the independent seal check on real frames
(``geosuction evaluate``). Nothing heavy is imported here.
"""

from .experiments import (
    EXPERIMENTS,
    SUITES,
    ExperimentResult,
    detect,
    format_table,
    judge_grasp,
    preset_params,
    run_clutter,
    run_consistency,
    run_grasp,
)
from .export import export_suctionnet, suction_array, suctionnet_path, write_suctionnet_view
from .report import write_outputs
from .seal import SealParams, SealResult, evaluate_seal
from .stats import Rate, clutter_rates, consistency, point_spread, rate, wilson_interval
from .wrench import VacuumParams, WrenchResult, check_hold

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
