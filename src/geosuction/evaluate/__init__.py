"""Judging grasps without a robot: seal and wrench models, statistics, the paper's experiments.

``seal``, ``wrench``, ``stats`` and ``export`` need only numpy and scipy (the
seal model ray-casts through a caster object you pass in); the experiment
runners render scenes with :mod:`geosuction.synth` (extra ``sim``, Open3D) and
``plots`` uses matplotlib. Nothing heavy is imported here.
"""

from .experiments import (
    EXPERIMENTS,
    ExperimentResult,
    detect,
    format_table,
    judge_grasp,
    run_clutter,
    run_consistency,
    run_grasp,
)
from .export import suction_array, suctionnet_path, write_suctionnet_view
from .seal import SealParams, SealResult, evaluate_seal
from .stats import Rate, clutter_rates, consistency, point_spread, rate, wilson_interval
from .wrench import VacuumParams, WrenchResult, check_hold

__all__ = [
    "EXPERIMENTS",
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
    "format_table",
    "judge_grasp",
    "point_spread",
    "rate",
    "run_clutter",
    "run_consistency",
    "run_grasp",
    "suction_array",
    "suctionnet_path",
    "wilson_interval",
    "write_suctionnet_view",
]
