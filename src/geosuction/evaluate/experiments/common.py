"""What the three experiments share: the result type, argument checks, seeds, the camera, progress."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "DETECTIONS",
    "ExperimentResult",
    "Progress",
    "check_common",
    "method_key",
    "intrinsics_for",
    "params_meta",
    "preset_params",
    "progress_counter",
    "scaled",
    "scoring_sets",
    "seeded",
    "sets_meta",
    "single_set",
    "tick",
]

DETECTIONS = ("gt", "offline")

#: ``progress(done, total)``, called as work completes.
Progress = Callable[[int, int], None]


@dataclass(frozen=True, eq=False)
class ExperimentResult:
    """What an experiment produced.

    Attributes
    ----------
    name : str
        ``"consistency"``, ``"grasp"`` or ``"clutter"``.
    rows : list of dict
        The table (one dict per row, simulated and paper values side by side).
    records : list of dict
        Raw per-trial / per-attempt / per-carton data.
    meta : dict
        Arguments, runtime, sizes, notes (what was skipped and why).
    """

    name: str
    rows: list[dict]
    records: list[dict]
    meta: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name, "meta": self.meta, "rows": self.rows, "records": self.records}


def check_common(scale: float, methods, detection: str) -> tuple[str, ...]:
    """Validate the arguments every runner takes; returns ``methods`` as a tuple
    (None: every registered method, :data:`geosuction.methods.METHODS`)."""
    from ...methods import METHODS

    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and 0 < scale <= 1):
        raise ValueError(f"scale must be in (0, 1], got {scale!r}")
    methods = tuple(METHODS) if methods is None else tuple(methods)
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise ValueError(f"methods must be a non-empty subset of the registered methods "
                         f"{tuple(METHODS)}, got {methods}")
    if detection not in DETECTIONS:
        raise ValueError(f"detection must be one of {DETECTIONS}, got {detection!r}")
    return methods


def method_key(method: str) -> int:
    """A method's seed key: its place in the registry (knn 0, sobel 1, ransac 2, then any
    registered later), so a run of one method sees the frames a full run gives it."""
    from ...methods import METHODS

    return list(METHODS).index(method)


def scaled(n: int, scale: float) -> int:
    """``n`` scaled by ``scale``, rounded, at least 1."""
    return max(1, int(round(n * scale)))


def seeded(seed: int, *keys: int) -> np.random.Generator:
    """An independent random stream for ``seed`` and a tuple of integer keys."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *[int(k) for k in keys]])


def intrinsics_for(resolution, make=None):
    """Intrinsics for ``resolution = (width, height)`` (default: the D455 model).

    ``make(width, height)`` builds them (e.g. :func:`geosuction.synth.d435_intrinsics`).
    """
    if make is None:
        from ...synth.camera import d455_intrinsics as make

    try:
        w, h = (int(x) for x in resolution)
    except (TypeError, ValueError):
        raise ValueError(f"resolution must be (width, height), got {resolution!r}") from None
    if w < 64 or h < 48:
        raise ValueError(f"resolution must be at least 64x48, got {w}x{h}")
    return make(w, h)


def params_meta(params, base=None) -> dict:
    """The scoring parameters used, and those that differ from ``base`` (default ``ScoringParams()``)."""
    from ...params import ScoringParams

    used = (params or ScoringParams()).to_dict()
    default = (base or ScoringParams()).to_dict()
    return {"scoring_params": used,
            "scoring_overrides": {k: v for k, v in used.items() if default.get(k) != v}}


def tick(progress: Progress | None, done: int, total: int) -> None:
    if progress is not None:
        progress(done, total)


def progress_counter(progress: Progress | None, total: int) -> Callable[[], None]:
    """Report ``0`` of ``total`` now; the function returned reports one more unit done per call."""
    done = 0

    def step() -> None:
        nonlocal done
        done += 1
        tick(progress, done, total)

    tick(progress, 0, total)
    return step


def preset_params(presets="default", overrides=None) -> dict:
    """Named scoring parameter sets: ``{name: geosuction.params.preset(name) + overrides}``.

    Parameters
    ----------
    presets : str or sequence of str
        ``"default"``, ``"paper"``, ``"both"`` (= paper, default) or a sequence of preset names.
    overrides : mapping, optional
        ``KEY=VALUE`` changes applied to every set (any ``ScoringParams`` field,
        or its ``*_mm`` / ``*_deg`` spelling), as :func:`geosuction.params_from_mapping` takes them.

    Returns
    -------
    dict of str -> ScoringParams, in the order given
    """
    from ...params import PRESETS, params_from_mapping, preset

    names = ("paper", "default") if presets == "both" else (presets,) if isinstance(presets, str) else tuple(presets)
    bad = [n for n in names if n not in PRESETS]
    if bad or not names or len(set(names)) != len(names):
        raise ValueError(f"presets must be 'both' or distinct names from {PRESETS}, got {presets!r}")
    return {n: params_from_mapping(dict(overrides or {}), base=preset(n)) for n in names}


def scoring_sets(params) -> dict:
    """``params`` as ``{label: ScoringParams}``: None and a bare ``ScoringParams`` are labelled ``"default"``."""
    from ...params import ScoringParams

    if params is None:
        return {"default": ScoringParams()}
    if isinstance(params, ScoringParams):
        return {"default": params}
    sets = dict(params)
    if not sets or not all(isinstance(k, str) and isinstance(v, ScoringParams) for k, v in sets.items()):
        raise ValueError("params must be a ScoringParams or a non-empty mapping of names to ScoringParams")
    return sets


def sets_meta(sets: dict) -> dict:
    """Per set: the parameters used and those that differ from the preset of that name (or the defaults)."""
    from ...params import PRESETS, preset

    out = {}
    for label, p in sets.items():
        out[label] = params_meta(p, preset(label) if label in PRESETS else None)
    return out


def single_set(params) -> tuple[str, object, dict]:
    """``(label, ScoringParams, meta)`` for a runner that scores with one parameter set.

    ``params``: None, a ``ScoringParams`` (labelled ``"default"``) or a
    one-entry mapping ``{preset name: ScoringParams}`` (e.g. ``preset_params("paper")``).
    """
    sets = scoring_sets(params)
    if len(sets) != 1:
        raise ValueError(f"this experiment scores with one parameter set, got {len(sets)}: {list(sets)}")
    (label, p), = sets.items()
    return label, p, {"presets": [label], **sets_meta(sets)[label]}
