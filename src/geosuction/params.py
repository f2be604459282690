"""Scoring parameters: one frozen dataclass of the shared stages, one per method.

The reasoning behind every default is in ``docs/methods.md``. Values in user
units (millimetres, degrees) are converted only at the boundary:
:func:`params_from_mapping` accepts ``*_mm`` and ``*_deg`` spellings of any
``*_m`` and ``*_rad`` field, which is what the TOML config and the CLI use.

Two named sets (:func:`preset`): ``"default"``, the metric-scale,
noise-aware scorer, and ``"paper"``, the paper's rules (pixel neighbourhoods,
the fixed approach, the centroid-nearest rule, 90 % support), so every table
can show both side by side.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .methods import METHODS
from .methods.base import bounded, check_fields, positive

__all__ = ["ScoringParams", "params_from_mapping", "FLATNESS_NORMS", "PRESETS", "preset",
           "APPROACH_POLICIES", "SELECTION_RULES", "SUPPORT_RULES", "VISIBILITY_MODELS"]

#: Flatness normalisations for the normal-window methods: the paper's absolute
#: rule, or the ARC / SuctionNet rule ``1 - sigma / max(sigma)`` (comparison only).
FLATNESS_NORMS = ("absolute", "object_max")
#: How each grasp's approach is chosen (see :mod:`geosuction.approach`).
APPROACH_POLICIES = ("support", "normal", "cone")
#: How the grasp is picked among the scored pixels (see :mod:`geosuction.select`).
SELECTION_RULES = ("centroid", "balanced", "best")
#: What counts as the cup resting on the object (see :mod:`geosuction.footprint`).
SUPPORT_RULES = ("cup", "fraction", "none")
#: Whether depth that cannot be the object's surface is unmeasured (see :mod:`geosuction.stages`).
VISIBILITY_MODELS = ("model", "none")
#: Named parameter sets.
PRESETS = ("default", "paper")

_DEG = math.pi / 180.0
_RIGHT = math.pi / 2  # 90 degrees, radians


@dataclass(frozen=True)
class ScoringParams:
    """Every parameter of the scoring stages.

    Attributes
    ----------
    cup_diameter_m : float
        Suction cup lip diameter (the paper's cup: 15 mm); 2 mm to 200 mm.
    max_tilt_rad : float
        theta_max, the cup's maximum tilt between surface normal and approach.
    tilt_band_rad : float
        beta, half-width of the linear transition band around theta_max.
    approach : {"support", "normal", "cone"}
        ``"support"``: every grasp approaches along the support normal (the
        paper: the conveyor normal). ``"normal"``: along the surface normal at
        the cup's scale (SuctionNet, Dex-Net). ``"cone"``: the surface normal
        limited to a cone of ``cone_rad`` around the support normal.
    cone_rad : float
        Half-angle of that cone (90 degrees: any approach from the support's
        open side, so a shelf's vertical faces are reachable; measured on the
        real frames, docs/methods.md).
    selection : {"centroid", "balanced", "best"}
        ``"centroid"``: the paper's rule (nearest the centroid among points
        above ``s_min``). ``"balanced"``: nearest the centroid among points
        within ``balance`` of the object's best score (and above ``s_min``).
        ``"best"``: the maximum.
    balance : float
        For ``"balanced"``: candidates score at least ``balance * max``.
    s_min : float
        Sealing threshold on the footprint-averaged score.
    support : {"cup", "fraction", "none"}
        ``"cup"``: the whole cup disk lies on the mask eroded by
        ``mask_margin_px`` and at least ``min_valid_fraction`` of it has
        depth. ``"fraction"``: ``min_support_fraction`` of the disk is valid
        object away from depth jumps above ``step_tol_m`` (the earlier rule).
        ``"none"``: the paper.
    mask_margin_px : float
        Mask error the cup must clear (box-prompted masks are 1-4 px off).
    min_valid_fraction : float
        Fraction of the cup disk that must have valid depth ("cup" support).
    min_support_fraction, step_tol_m : float
        The "fraction" support rule.
    fill_holes : bool
        Depth holes inside a mask count as object for the support (they are
        not mask boundary); they never receive a score.
    plane_tol_m : float
        Geometric support ("cup" support): the RMS distance of the cup disk's
        points from their least-squares plane, above the sensor's floor, at
        which the support term reaches 0 (it multiplies the averaged score).
        A step, a fold or a rim under the lip raises it whatever the normals
        say; 2.4 mm RMS is the lip's 2 mm compliance at the 90th percentile.
    max_view_rad : float
        ("cup" support or a per-grasp approach) Candidates whose cup-disk
        plane is seen more obliquely than this (angle between its normal and
        the line of sight) are not eligible: no depth sensor measures a
        surface seen nearly edge-on, and the cup's footprint there is a
        sliver of pixels.
    noise : {"estimate", "none"}
        ``"estimate"``: each method's flatness statistic on the flat support
        surface beside the object (else the object's flattest fifth) is its
        noise floor; ``"none"``: no floor (the paper).
    window_scale : float
        Side of the normal-spread window as a multiple of the cup diameter.
    flatness_norm : {"absolute", "object_max"}
    n_candidates : int
        Ranked candidates per object (the selected grasp first).
    min_object_pixels : int
        Objects with fewer valid masked pixels are reported and skipped.
    visibility : {"model", "none"}
        ``"model"``: depth that cannot be the object's surface is unmeasured
        (:func:`geosuction.stages.visibility`): mask pixels on or behind the
        support (the sensor sees through a transparent object), pixels at
        depth discontinuities (flying pixels), holes. The methods see only the
        measured surface; a cup over unmeasured depth scores lower; an object
        whose depth mostly shows the support gets no confident grasp.
        ``"none"``: every valid depth pixel of the mask is the object (the paper).
    gap_bridge_m : float
        Widest gap between depth samples that the lip bridges: a mask pixel
        without depth counts as measured when a sample of the object's
        surface lies within this distance (grid-sparse depth projected from
        another camera measures the surface; a wider hole does not).
    max_unmeasured_fraction : float
        Share of the cup disk that may be unmeasured in a confident grasp:
        the score is capped by ``1 - (1 - s_min) * u / max_unmeasured_fraction``
        for an unmeasured share ``u``, so beyond it the grasp falls below ``s_min``.
    max_see_through_fraction : float
        An object whose valid depth lies on or behind the support for more
        than this share gets no confident grasp ("depth shows the surface
        behind this object"); so does an offline segment more than this share
        of whose extent gives no depth (:func:`geosuction.scene.unseen_fractions`).
    verify : {"seal", "none"}
        ``"seal"``: a confident pick is held to the cup's physics on its own
        lip disk before it is returned (:func:`geosuction.stages.seal_check`):
        the plane through the disk's measured points must leave a 95th
        percentile residual, the sensor's floor removed, of at most
        ``seal_residual_per_diameter`` times the cup diameter, and lie within
        ``seal_tilt_rad`` of the approach; a pick that fails is demoted below
        ``s_min`` with its neighbours and the rule picks again.
        ``"none"``: no check (the paper).
    verify_attempts : int
        Picks checked per object before the rule's last pick is kept as it is.
    seal_residual_per_diameter : float
        The lip's compliance: 0.1 D (1.5 mm for the 15 mm cup) of out-of-plane
        deviation at the 95th percentile.
    seal_tilt_rad : float
        Largest angle between the disk's plane normal and the approach that
        the bellows follow (30 degrees).
    min_cup_radius_px : float
        The scoring grid (:mod:`geosuction.grid`): :func:`~geosuction.score_frame`
        scores a frame on every k-th pixel of every k-th row, k the largest
        integer that leaves the cup at least this many pixels of radius on
        every object (10: about 300 samples under the cup; the real frames'
        sensors give 5-15 px, a 12 MP camera 22 px at 0.8 m). Every rule is
        metric, so only the cost changes with the grid. 0: every pixel (the
        paper preset).
    method_params : mapping of method name to its parameter dataclass
        Per-method parameters; a method not named uses its defaults
        (:meth:`for_method`).
    """

    # The numbers' rules stand with them (methods.base.positive / bounded; check_fields
    # checks them), in the user's units where they differ from SI.
    cup_diameter_m: float = positive(0.015, lo=0.002, hi=0.2,
                                     what="a suction cup between 2 mm and 200 mm")
    max_tilt_rad: float = bounded(20.0 * _DEG, hi=_RIGHT, what="[0, 90] degrees")
    tilt_band_rad: float = positive(10.0 * _DEG, hi=_RIGHT / 2, what="(0, 45] degrees")
    approach: str = "cone"
    cone_rad: float = bounded(90.0 * _DEG, hi=_RIGHT, what="[0, 90] degrees")
    selection: str = "balanced"
    balance: float = bounded(0.9, hi=1.0)
    s_min: float = bounded(0.5, hi=1.0)
    support: str = "cup"
    mask_margin_px: float = bounded(3.0, hi=50.0, what="[0, 50] pixels")
    min_valid_fraction: float = bounded(0.6, hi=1.0)
    min_support_fraction: float = bounded(0.9, hi=1.0)
    step_tol_m: float = positive(0.004, hi=0.1, what="(0, 100] mm")
    fill_holes: bool = True
    plane_tol_m: float = positive(0.0024, hi=0.1, what="(0, 100] mm")
    max_view_rad: float = bounded(75.0 * _DEG, hi=_RIGHT, what="[0, 90] degrees")
    noise: str = "estimate"
    window_scale: float = positive(1.0, lo=0.1, hi=10.0)
    flatness_norm: str = "absolute"
    n_candidates: int = 5
    min_object_pixels: int = 50
    visibility: str = "model"
    gap_bridge_m: float = positive(0.0015, hi=0.05, what="(0, 50] mm")
    max_unmeasured_fraction: float = positive(0.05, hi=1.0)
    max_see_through_fraction: float = positive(0.5, hi=1.0)
    verify: str = "seal"
    verify_attempts: int = 8
    seal_residual_per_diameter: float = positive(0.1, hi=1.0)
    seal_tilt_rad: float = positive(30.0 * _DEG, hi=_RIGHT, what="(0, 90] degrees")
    min_cup_radius_px: float = bounded(10.0, hi=1000.0, what="[0, 1000] pixels")
    method_params: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_fields(
            self,
            choices={"approach": APPROACH_POLICIES, "selection": SELECTION_RULES,
                     "support": SUPPORT_RULES, "noise": ("estimate", "none"),
                     "visibility": VISIBILITY_MODELS, "verify": ("seal", "none"),
                     "flatness_norm": FLATNESS_NORMS},
            ints={"n_candidates": 1, "min_object_pixels": 3, "verify_attempts": 0},
            bools=("fill_holes",),
        )
        if self.verify_attempts > 100:
            raise ValueError(f"ScoringParams.verify_attempts must be <= 100, got "
                             f"{self.verify_attempts}")
        if self.n_candidates > 1000:
            raise ValueError(f"ScoringParams.n_candidates must be <= 1000, got {self.n_candidates}")
        if not isinstance(self.method_params, Mapping):
            raise TypeError("ScoringParams.method_params must be a mapping of method name "
                            f"to parameters, got {type(self.method_params).__name__}")
        for name, mp in self.method_params.items():
            if name not in METHODS:
                raise ValueError(f"method_params: unknown method {name!r}; "
                                 f"known: {', '.join(METHODS)}")
            if not isinstance(mp, METHODS[name].params_type):
                raise TypeError(f"method_params[{name!r}] must be a "
                                f"{METHODS[name].params_type.__name__}, got {type(mp).__name__}")
        object.__setattr__(self, "method_params", dict(self.method_params))

    @property
    def cup_radius_m(self) -> float:
        """Half the cup diameter, metres."""
        return 0.5 * self.cup_diameter_m

    def for_method(self, name: str) -> Any:
        """The parameters of method ``name`` (its defaults unless set)."""
        if name not in METHODS:
            raise ValueError(f"method must be one of {sorted(METHODS)}, got {name!r}")
        mp = self.method_params.get(name)
        return METHODS[name].params_type() if mp is None else mp

    @classmethod
    def paper(cls) -> ScoringParams:
        """The paper's rules, for side-by-side tables (see ``docs/methods.md``).

        Pixel-scale neighbourhoods (k = 30 nearest neighbours, one-pixel Sobel,
        the tolerances tuned for them), the fixed support-normal approach, the
        centroid-nearest rule, no noise floor, and 90 % of the cup disk on the
        object away from 4 mm depth jumps (0.1's support rule beyond the paper;
        ``support="none"`` is the paper to the letter).
        """
        return cls(
            approach="support", selection="centroid", support="fraction", mask_margin_px=0.0,
            fill_holes=False, noise="none", visibility="none", verify="none", min_cup_radius_px=0.0,
            method_params={name: m.params_type.paper() if hasattr(m.params_type, "paper")
                           else m.params_type() for name, m in METHODS.items()},
        )

    def replace(self, **changes: Any) -> ScoringParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (SI units), JSON-serialisable; every method's parameters."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name != "method_params"}
        out["methods"] = {name: dataclasses.asdict(self.for_method(name)) for name in METHODS}
        return out


def preset(name: str) -> ScoringParams:
    """The named parameter set: ``"default"`` or ``"paper"``."""
    if name == "default":
        return ScoringParams()
    if name == "paper":
        return ScoringParams.paper()
    raise ValueError(f"preset must be one of {PRESETS}, got {name!r}")


_FIELDS = {f.name: f for f in dataclasses.fields(ScoringParams) if f.name != "method_params"}
#: Flat spellings kept from 0.1 for per-method fields: deprecated (a ``DeprecationWarning``
#: names the ``<method>_<field>`` key that replaces each).
_ALIASES = {
    "sigma_tol": ("knn", "sigma_tol"),
    "sigma_tol_sobel": ("sobel", "sigma_tol"),
    "seal_tol_m": ("ransac", "seal_tol_m"),
    "inlier_tol_m": ("ransac", "inlier_tol_m"),
    "edge_penalty": ("ransac", "edge_penalty"),
}


def _to_si(key: str, value: Any, known: Any) -> tuple[str, Any] | None:
    """``(si_key, value)`` when ``key`` or its ``*_mm``/``*_deg`` spelling is in ``known``."""
    if key in known:
        return key, value
    for suffix, si_suffix, scale in (("_mm", "_m", 1e-3), ("_deg", "_rad", _DEG)):
        if key.endswith(suffix) and key[: -len(suffix)] + si_suffix in known:
            if isinstance(value, (bool, np.bool_)) or not isinstance(
                    value, (int, float, np.integer, np.floating)):
                raise ValueError(f"must be a number, got {value!r}")
            return key[: -len(suffix)] + si_suffix, float(value) * scale
    return None


def _coerce(ftype: Any, value: Any) -> Any:
    if ftype in ("int", int) and isinstance(value, (float, np.floating)) and float(value).is_integer():
        return int(value)
    if ftype in ("int", int) and isinstance(value, np.integer):
        return int(value)
    if ftype in ("float", float) and isinstance(value, (int, np.integer, np.floating)) \
            and not isinstance(value, (bool, np.bool_)):
        return float(value)
    return value


def _method_key(key: str) -> tuple[str, str] | None:
    """``(method, field)`` for ``knn_k``-style keys and the deprecated 0.1 aliases."""
    for alias, (method, name) in _ALIASES.items():
        if _to_si(key, 0.0, {alias}) is not None:
            new = f"{method}_{key}" if name == alias else f"{method}_{name}"
            warnings.warn(f"scoring parameter {key!r} is deprecated; use {new!r}",
                          DeprecationWarning, stacklevel=4)
            return method, key if name == alias else name
    for name in METHODS:
        if key.startswith(name + "_"):
            return name, key[len(name) + 1 :]
    return None


def params_from_mapping(
    values: Mapping[str, Any], base: ScoringParams | None = None
) -> ScoringParams:
    """Build parameters from a mapping, e.g. a parsed TOML table.

    Keys are field names, or their ``*_mm`` / ``*_deg`` spellings; per-method
    fields are ``<method>_<field>`` (``knn_k``, ``ransac_seal_tol_mm``) or a
    nested table (``{"knn": {"k": 30}}``); ``preset = "paper"`` starts from
    that preset instead of ``base``. An unknown key raises ``ValueError``
    naming it; so does a key given twice.

    Examples
    --------
    >>> params_from_mapping({"cup_diameter_mm": 30, "max_tilt_deg": 25}).cup_diameter_m
    0.03
    >>> params_from_mapping({"knn_k": 20, "preset": "paper"}).for_method("knn").k
    20
    """
    if not isinstance(values, Mapping):
        raise TypeError(f"scoring parameters must be a mapping, got {type(values).__name__}")
    values = dict(values)
    if "preset" in values:
        name = values.pop("preset")
        if not isinstance(name, str) or name not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {name!r}")
        base = preset(name)
    base = ScoringParams() if base is None else base
    shared: dict[str, Any] = {}
    per_method: dict[str, dict[str, Any]] = {}
    labels: dict[tuple[str, str], str] = {}  # (method or "", field) -> the key as given

    def put(target: dict[str, Any], name: str, value: Any, key: str, method: str = "") -> None:
        if name in target:
            raise ValueError(f"scoring parameter {name!r} given twice (as {key!r})")
        target[name] = value
        labels[method, name] = key

    for key, value in values.items():
        key = str(key)
        if key in METHODS and isinstance(value, Mapping):
            for sub, v in value.items():
                _put_method(per_method, key, str(sub), v, f"{key}.{sub}", put)
            continue
        try:
            hit = _to_si(key, value, _FIELDS)
            if hit is not None:
                name, v = hit
                put(shared, name, _coerce(_FIELDS[name].type, v), key)
                continue
            mk = _method_key(key)
        except ValueError as exc:
            raise ValueError(f"scoring parameter {key!r}: {exc}") from None
        if mk is not None:
            _put_method(per_method, mk[0], mk[1], value, key, put)
            continue
        known = sorted(_FIELDS) + [f"{m}_<field>" for m in METHODS]
        raise ValueError(
            f"unknown scoring parameter {key!r}; known: {', '.join(known)} "
            "(any *_m may be given as *_mm, any *_rad as *_deg)"
        )
    return _apply(base, shared, per_method, labels)


def _apply(base: ScoringParams, shared: dict[str, Any], per_method: dict[str, dict[str, Any]],
           labels: dict[tuple[str, str], str]) -> ScoringParams:
    """``base`` with the changes; a value the dataclasses refuse (wrong type or range) raises
    ``ValueError`` naming the key as the user gave it."""
    for name, value in shared.items():  # one at a time first, so the message names the key
        try:
            base.replace(**{name: value})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"scoring parameter {labels['', name]!r}: {exc}") from None
    mps = dict(base.method_params)
    for method, changes in per_method.items():
        current = base.for_method(method)
        for name, value in changes.items():
            try:
                current = dataclasses.replace(current, **{name: value})
            except (TypeError, ValueError) as exc:
                raise ValueError(f"scoring parameter {labels[method, name]!r}: {exc}") from None
        mps[method] = current
    if per_method:
        shared["method_params"] = mps
    return base.replace(**shared) if shared else base


def _put_method(per_method: dict[str, dict[str, Any]], method: str, key: str, value: Any,
                label: str, put: Any) -> None:
    ptype = METHODS[method].params_type
    fields = {f.name: f for f in dataclasses.fields(ptype)}
    try:
        hit = _to_si(key, value, fields)
    except ValueError as exc:
        raise ValueError(f"scoring parameter {label!r}: {exc}") from None
    if hit is None:
        raise ValueError(f"unknown parameter {label!r} of method {method!r}; "
                         f"known: {', '.join(sorted(fields))}")
    name, v = hit
    put(per_method.setdefault(method, {}), name, _coerce(fields[name].type, v), label, method)
