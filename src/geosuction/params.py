"""Scoring parameters: one frozen dataclass, SI units in the names.

The reasoning behind every default is in ``docs/methods.md``. Values in user
units (millimetres, degrees) are converted only at the boundary:
:func:`params_from_mapping` accepts ``*_mm`` and ``*_deg`` spellings of any
``*_m`` and ``*_rad`` field, which is what the TOML config and the CLI use.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

__all__ = ["ScoringParams", "params_from_mapping", "FLATNESS_NORMS", "PRESETS", "preset"]

#: Flatness normalisations for the normal-window methods: the paper's absolute
#: rule ``clip(1 - sigma / sigma_tol, 0, 1)``, or the ARC / SuctionNet rule
#: ``1 - sigma / max(sigma)`` over the object (for comparison only).
FLATNESS_NORMS = ("absolute", "object_max")


@dataclass(frozen=True)
class ScoringParams:
    """Every parameter of the scoring stages.

    Attributes
    ----------
    cup_diameter_m : float
        Suction cup lip diameter (the paper's cup: 15 mm).
    max_tilt_rad : float
        theta_max, the cup's maximum tilt between surface normal and approach.
    tilt_band_rad : float
        beta, half-width of the linear transition band around theta_max.
    sigma_tol : float
        Mean per-channel standard deviation of unit normals (dimensionless)
        at which a window counts as unsealable, for KNN normals.
    sigma_tol_sobel : float
        The same for Sobel normals, whose one-pixel derivatives carry a higher
        noise floor (see docs/methods.md for the measured floors).
    flatness_norm : str
        ``"absolute"`` (default, the paper) or ``"object_max"`` (ARC convention).
    window_scale : float
        Side of the square normal-consistency window as a multiple of the cup
        diameter in pixels (KNN, Sobel).
    seal_tol_m : float
        tau_seal, inlier RMS deviation at which RANSAC flatness reaches 0.
    inlier_tol_m : float
        d_thr, RANSAC point-to-plane inlier distance.
    ransac_hypotheses : int
        Plane hypotheses (random point triplets) per point.
    ransac_eval_points : int
        Neighbours per point used to count inliers of every hypothesis; 0 uses
        the whole cup sphere (exact, slower). The winning plane's RMS is always
        computed on the whole sphere.
    ransac_stride : int
        Evaluate local RANSAC on every ``stride``-th pixel and fill the rest from
        the nearest evaluated pixel (1 = every pixel, exact).
    edge_penalty : bool
        Linear penalty for points within one cup radius of the mask boundary
        (the paper applies it in the RANSAC method).
    knn_k : int
        Neighbours for KNN-PCA normals.
    knn_center : str
        ``"mean"`` (Hoppe / Open3D: covariance about the neighbourhood mean) or
        ``"point"`` (the paper's equation: about the query point).
    knn_search : str
        ``"exact"`` (default): the k nearest 3-D neighbours (an image-window
        search whose answer is used only where it is provably exact, a k-d
        tree elsewhere). ``"window"``: the k nearest among the pixels of an
        image disk of ``knn_window_radius_px`` around each pixel, an
        approximation (about 2x faster; see ``docs/performance.md`` for its
        effect on the selected grasps).
    knn_window_radius_px : float
        Radius in pixels of that image disk (both searches; for ``"exact"``
        it only changes the speed).
    s_min : float
        Sealing threshold on the footprint-averaged score.
    min_support_fraction : float
        Fraction of the cup disk that must be valid pixels of the object, away
        from depth steps, for a point to be a candidate (0 disables: the
        paper's behaviour).
    step_tol_m : float
        A depth jump between neighbouring pixels above this breaks the seal;
        pixels beside such a step do not count as cup support.
    n_candidates : int
        Length of the ranked candidate list per object (with the selected grasp).
    min_object_pixels : int
        Objects with fewer valid masked pixels are reported and skipped.
    """

    cup_diameter_m: float = 0.015
    max_tilt_rad: float = math.radians(20.0)
    tilt_band_rad: float = math.radians(10.0)
    sigma_tol: float = 0.35
    sigma_tol_sobel: float = 0.6
    flatness_norm: str = "absolute"
    window_scale: float = 1.0
    seal_tol_m: float = 0.002
    inlier_tol_m: float = 0.003
    ransac_hypotheses: int = 50
    ransac_eval_points: int = 48
    ransac_stride: int = 1
    edge_penalty: bool = True
    knn_k: int = 30
    knn_center: str = "mean"
    knn_search: str = "exact"
    knn_window_radius_px: float = 4.5
    s_min: float = 0.5
    min_support_fraction: float = 0.9
    step_tol_m: float = 0.004
    n_candidates: int = 5
    min_object_pixels: int = 50

    def __post_init__(self) -> None:
        positive = (
            "cup_diameter_m", "tilt_band_rad", "sigma_tol", "sigma_tol_sobel", "window_scale",
            "seal_tol_m", "inlier_tol_m", "step_tol_m",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not 0 <= self.max_tilt_rad <= math.pi / 2:
            raise ValueError(f"max_tilt_rad must be in [0, pi/2], got {self.max_tilt_rad!r}")
        if not 0 <= self.s_min <= 1:
            raise ValueError(f"s_min must be in [0, 1], got {self.s_min!r}")
        if not 0 <= self.min_support_fraction <= 1:
            raise ValueError(
                f"min_support_fraction must be in [0, 1], got {self.min_support_fraction!r}"
            )
        for name, low in (
            ("knn_k", 3), ("ransac_hypotheses", 1), ("ransac_eval_points", 0),
            ("ransac_stride", 1), ("n_candidates", 1), ("min_object_pixels", 3),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if self.flatness_norm not in FLATNESS_NORMS:
            raise ValueError(
                f"flatness_norm must be one of {FLATNESS_NORMS}, got {self.flatness_norm!r}"
            )
        if self.knn_center not in ("mean", "point"):
            raise ValueError(f"knn_center must be 'mean' or 'point', got {self.knn_center!r}")
        if self.knn_search not in ("exact", "window"):
            raise ValueError(f"knn_search must be 'exact' or 'window', got {self.knn_search!r}")
        r = self.knn_window_radius_px
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 1.0 <= r <= 50.0:
            raise ValueError(f"knn_window_radius_px must be a number in [1, 50], got {r!r}")
        if not isinstance(self.edge_penalty, bool):
            raise ValueError(f"edge_penalty must be true or false, got {self.edge_penalty!r}")

    @property
    def cup_radius_m(self) -> float:
        """Half the cup diameter, metres."""
        return 0.5 * self.cup_diameter_m

    @classmethod
    def paper(cls) -> ScoringParams:
        """The paper's rules (for side-by-side tables); see ``docs/methods.md``."""
        return cls()

    def replace(self, **changes: Any) -> ScoringParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (SI units), JSON-serialisable."""
        return dataclasses.asdict(self)


_FIELDS = {f.name: f for f in dataclasses.fields(ScoringParams)}


def _canonical(key: str, value: Any) -> tuple[str, Any]:
    """Map a user-unit key (``*_mm``, ``*_deg``) to its SI field and value."""
    if key in _FIELDS:
        return key, value
    for suffix, si_suffix, scale in (("_mm", "_m", 1e-3), ("_deg", "_rad", math.pi / 180.0)):
        if key.endswith(suffix):
            si = key[: -len(suffix)] + si_suffix
            if si in _FIELDS:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(f"{key} must be a number, got {value!r}")
                return si, float(value) * scale
    raise ValueError(
        f"unknown scoring parameter {key!r}; known: {', '.join(sorted(_FIELDS))} "
        "(any *_m may be given as *_mm, any *_rad as *_deg)"
    )


def params_from_mapping(
    values: Mapping[str, Any], base: ScoringParams | None = None
) -> ScoringParams:
    """Build parameters from a mapping, e.g. a parsed TOML table.

    Keys are field names, or their ``*_mm`` / ``*_deg`` spellings. An unknown
    key raises ``ValueError`` naming it; so does a key given twice in two units.

    Examples
    --------
    >>> params_from_mapping({"cup_diameter_mm": 30, "max_tilt_deg": 25}).cup_diameter_m
    0.03
    """
    base = ScoringParams() if base is None else base
    changes: dict[str, Any] = {}
    for key, value in values.items():
        field, converted = _canonical(str(key), value)
        if field in changes:
            raise ValueError(f"scoring parameter {field!r} given twice (as {key!r})")
        ftype = _FIELDS[field].type
        if ftype == "int" and isinstance(converted, float) and converted.is_integer():
            converted = int(converted)
        if ftype == "float" and isinstance(converted, int) and not isinstance(converted, bool):
            converted = float(converted)
        changes[field] = converted
    return base.replace(**changes)


#: Named parameter sets: ``"default"`` (the robust defaults) and ``"paper"``.
PRESETS = ("default", "paper")


def preset(name: str) -> ScoringParams:
    """The named parameter set (``"default"`` or ``"paper"``)."""
    if name == "default":
        return ScoringParams()
    if name == "paper":
        return ScoringParams.paper()
    raise ValueError(f"preset must be one of {PRESETS}, got {name!r}")
