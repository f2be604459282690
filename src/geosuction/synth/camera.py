"""RealSense-like cameras (D455, and a D435 for the field suite): intrinsics, a depth noise model, RGB.

Constants and their sources (D455 unless stated):

- Field of view 87 x 58 degrees (depth, Intel RealSense D455 datasheet); the
  focal length follows from the horizontal FOV and the width, so 848x480 gives
  fx = fy ~ 447 px and 1280x720 ~ 674 px.
- Baseline 95 mm (D455 datasheet).
- Axial noise: Intel's depth-RMS-error formula for D400 stereo,
  ``sigma_z = z^2 * subpixel / (f_px * baseline)`` with a subpixel RMS of
  0.08 px (Intel's white paper "Tuning depth cameras for best performance"
  quotes 0.05-0.1 for well-textured scenes with the projector on). At 0.7 m and
  848 px wide this is about 0.9 mm. Half of it is spatially correlated (a
  Gaussian of ~2 px, like the stereo matcher's window), half white.
- Quantisation: the default depth unit of 1 mm (``depth_units = 0.001``).
- Range: invalid nearer than 0.4 m (D455 MinZ at 848x480 is ~0.4-0.5 m) or
  farther than 6 m.
- Flying pixels: at depth jumps of more than 1 cm, a pixel on the edge takes a
  depth between foreground and background with probability 0.5 (assumption).
- Stereo occlusion shadow: background pixels that the right imager cannot see
  (the band left of a foreground object, as D400 depth is referenced to the left
  imager) are invalid; computed from the disparity ``f * b / z``.
- Grazing angles: surfaces seen at more than 75 degrees incidence lose depth,
  certainly beyond 85 (assumption in line with D400 behaviour on steep faces).
- Dark (albedo < 0.08) and specular or transparent (PET, film) surfaces lose
  depth in blobs covering about 35 % of them (assumption).

See-through and specular surfaces (:class:`MaterialModel`, used for scene
objects whose ``material`` is ``"transparent"`` or ``"specular"``; every other
object keeps the dropout blobs above). The fractions are measured on the real
ClearGrasp pair in ``shared/realdata`` (``cleargrasp_d435_080_transparent``
against its ``depth_opaque_ref``, D435 at 1280x720, f 921 px, bottles at
0.47-0.55 m; the table plane fitted by RANSAC on the reference away from the
masks, 3 mm inliers, 2.4 mm p95 residual). Over the 123 112 pixels of the four
bottle masks, a pixel counts as on the bottle within 10 mm of the reference
and on the table within 10 mm of the table plane along its ray:

============================ ========== ================================
pixels of a bottle mask      all four   per bottle (lying; 3 standing)
============================ ========== ================================
no depth (holes)             0.49       0.29; 0.55-0.65
the table behind the bottle  0.39       0.69; 0.20-0.27
the bottle's own surface     0.06       0.02; 0.05-0.10
between the two (mixed)      0.06       0.00; 0.05-0.13
============================ ========== ================================

Holes and see-through patches are large (row runs: median 25 px,
length-weighted mean 76 px, i.e. ~13 mm on the bottle at 0.5 m; a
Gaussian-blurred field of sigma 9 px = 5 mm thresholded at the same fraction
gives the same median run); surface returns are specks (median run 8 px,
~2 mm). The table beside the bottles has 0.5 % holes. The outermost ring of
the mask (1.5 px at 1280x720) is no band of flying pixels on this capture:
0.49 holes, 0.13 the bottle's surface, 0.34 the table, 0.04 mixed; the
sensor's flying pixels then mix the rim's surface returns with the table
behind. Of the mixed pixels, half lie within 10 % of the way from the
bottle's front to the table and most of the rest 60-90 % of the way; the
model draws the mix uniformly (a simplification). The bottles' specular
highlights (RGB > 245, 1.1 % of the masks) have no depth on 71 % of their
pixels (against 49 % over the masks): the specular model drops that
fraction of the pixels whose normal lies within 8 degrees of the
half-vector between the camera and the scene's light (an assumption: a
Blinn-Phong lobe of exponent ~100 falls to half there), and adds 2 mm of
noise (an assumption) on the rest of that lobe and on a halo out to 16 degrees.

The D435 of the field suite (:meth:`DepthNoiseModel.d435`,
:func:`d435_intrinsics`): depth aligned to the colour stream, as real
recordings usually are (69.4 degree colour HFOV: f ~ 924 px at 1280x720; the
real D435 frames in ``shared/realdata`` have f = 913-921 px), a 50 mm
baseline and MinZ 0.28 m at 1280x720 (D435 datasheet), the same subpixel
figure and 1 mm depth unit. At 0.45 m its axial noise is ~0.35 mm, so the
1 mm quantisation staircase dominates, as on real close-range D435 frames.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..frame import Intrinsics
from ..methods.base import bounded, check_fields, positive

__all__ = [
    "D435_BASELINE_M",
    "D435_COLOR_HFOV_DEG",
    "D455_BASELINE_M",
    "D455_HFOV_DEG",
    "DepthNoiseModel",
    "MaterialModel",
    "apply_depth_noise",
    "axial_sigma_m",
    "d435_intrinsics",
    "d455_intrinsics",
    "hfov_intrinsics",
    "see_through_depth",
    "shade_rgb",
    "specular_depth",
]

D455_HFOV_DEG = 87.0
D455_BASELINE_M = 0.095
D435_COLOR_HFOV_DEG = 69.4
D435_BASELINE_M = 0.050


def hfov_intrinsics(width: int, height: int, hfov_deg: float) -> Intrinsics:
    """Pinhole intrinsics with square pixels, the principal point at the centre, from the horizontal FOV."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    f = (width / 2) / np.tan(np.radians(hfov_deg / 2))
    return Intrinsics(float(f), float(f), (width - 1) / 2, (height - 1) / 2, int(width), int(height))


def d455_intrinsics(width: int = 848, height: int = 480) -> Intrinsics:
    """Pinhole intrinsics of a D455 depth stream at ``width x height`` (87 deg HFOV, square pixels).

    >>> d455_intrinsics().fx  # doctest: +ELLIPSIS
    446.8...
    """
    return hfov_intrinsics(width, height, D455_HFOV_DEG)


def d435_intrinsics(width: int = 1280, height: int = 720) -> Intrinsics:
    """A D435's depth aligned to its colour stream (69.4 deg HFOV): f ~ 924 px at 1280x720.

    >>> round(d435_intrinsics().fx)
    924
    """
    return hfov_intrinsics(width, height, D435_COLOR_HFOV_DEG)


@dataclass(frozen=True)
class MaterialModel:
    """How the depth sensor measures transparent and specular objects (measured numbers: module docstring).

    A transparent object's pixels are split, per object and with spatially
    smooth random fields, into exact fractions: holes (``hole_fraction``), the
    object's own front surface (``front_fraction``), a depth mixed uniformly
    between that surface and the one behind (``mixed_fraction``), and the rest:
    the surface behind the object (the support, or what lies under it). The
    ring of the silhouette within ``rim_px_1280`` pixels (scaled to the image
    width from 1280, at least 1 px) of the mask's edge gets its own fractions
    (``rim_*``). A specular object loses depth on ``specular_hole_prob`` of
    the pixels whose surface normal lies within ``specular_lobe_deg`` of the
    half-vector between the camera and the light, and gets
    ``specular_noise_m`` of extra noise on the rest of them and out to
    ``specular_halo_deg``.

    ``MaterialModel.off()`` measures both as opaque surfaces (the ideal sensor).

    Attributes
    ----------
    see_through : bool
        False: transparent objects are measured as opaque ones.
    hole_fraction, front_fraction, mixed_fraction : float in [0, 1], summing to at most 1
        Of a transparent object's pixels inside the rim.
    rim_px_1280 : float, pixels at an image width of 1280 px
    rim_hole_fraction, rim_front_fraction, rim_mixed_fraction : float in [0, 1], summing to at most 1
    blob_m : float, metres
        Smoothing scale (Gaussian sigma, on the object) of the holes' random field.
    front_blob_m : float, metres
        Smoothing scale of the field that places surface returns and mixed pixels.
    specular_lobe_deg, specular_halo_deg : float, degrees
        A lobe of 0 turns the specular model off.
    specular_hole_prob : float in [0, 1]
    specular_noise_m : float, metres (RMS)
    """

    see_through: bool = True
    hole_fraction: float = bounded(0.49, hi=1.0)
    front_fraction: float = bounded(0.06, hi=1.0)
    mixed_fraction: float = bounded(0.06, hi=1.0)
    rim_px_1280: float = bounded(1.5)
    rim_hole_fraction: float = bounded(0.49, hi=1.0)
    rim_front_fraction: float = bounded(0.13, hi=1.0)
    rim_mixed_fraction: float = bounded(0.04, hi=1.0)
    blob_m: float = positive(0.005)
    front_blob_m: float = positive(0.002)
    specular_lobe_deg: float = bounded(8.0, hi=90.0)
    specular_halo_deg: float = bounded(16.0, hi=90.0)
    specular_hole_prob: float = bounded(0.7, hi=1.0)
    specular_noise_m: float = bounded(0.002)

    def __post_init__(self) -> None:
        check_fields(self, bools=("see_through",))
        for prefix in ("", "rim_"):
            parts = [getattr(self, f"{prefix}{k}_fraction") for k in ("hole", "front", "mixed")]
            if sum(parts) > 1 + 1e-9:
                raise ValueError(f"{prefix}hole/front/mixed fractions must sum to at most 1, got {parts}")
        if self.specular_lobe_deg > self.specular_halo_deg:
            raise ValueError("specular angles must satisfy specular_lobe_deg <= specular_halo_deg, "
                             f"got {self.specular_lobe_deg}, {self.specular_halo_deg}")

    @classmethod
    def off(cls) -> MaterialModel:
        """Transparent and specular objects measured as opaque ones."""
        return cls(see_through=False, specular_lobe_deg=0.0, specular_halo_deg=0.0)

    @property
    def specular(self) -> bool:
        """Whether the specular model is on."""
        return self.specular_lobe_deg > 0


@dataclass(frozen=True)
class DepthNoiseModel:
    """Parameters of the depth sensor model (see the module docstring for sources).

    ``DepthNoiseModel.clean()`` disables everything (ideal depth);
    ``DepthNoiseModel.d435()`` is the field suite's D435. ``materials`` says
    how objects marked transparent or specular are measured (:class:`MaterialModel`).
    """

    name: str = "D455"
    baseline_m: float = positive(D455_BASELINE_M)
    subpixel_px: float = bounded(0.08)
    correlated_fraction: float = bounded(0.5, hi=1.0)
    correlation_px: float = positive(2.0)
    depth_unit_m: float = bounded(0.001)
    min_depth_m: float = bounded(0.4)
    max_depth_m: float = positive(6.0)
    edge_jump_m: float = positive(0.01)
    flying_prob: float = bounded(0.5, hi=1.0)
    stereo_shadow: bool = True
    grazing_start_deg: float = bounded(75.0, hi=90.0)
    grazing_end_deg: float = bounded(85.0, hi=90.0)
    dark_albedo: float = bounded(0.08, hi=1.0)
    dropout_fraction: float = bounded(0.35, hi=1.0)
    materials: MaterialModel = dataclasses.field(default_factory=MaterialModel)

    def __post_init__(self) -> None:
        check_fields(self, bools=("stereo_shadow",))
        if not self.min_depth_m < self.max_depth_m:
            raise ValueError(f"DepthNoiseModel.min_depth_m must be below max_depth_m, got "
                             f"{self.min_depth_m} and {self.max_depth_m}")
        if self.grazing_start_deg > self.grazing_end_deg:
            raise ValueError(f"DepthNoiseModel.grazing_start_deg must be <= grazing_end_deg, got "
                             f"{self.grazing_start_deg} and {self.grazing_end_deg}")
        if not isinstance(self.materials, MaterialModel):
            raise TypeError(f"DepthNoiseModel.materials must be a MaterialModel, got "
                            f"{type(self.materials).__name__}")

    @classmethod
    def clean(cls) -> DepthNoiseModel:
        """No noise, no holes, no quantisation (ideal depth of the first surface, transparent or not)."""
        return cls(subpixel_px=0.0, depth_unit_m=0.0, flying_prob=0.0, stereo_shadow=False,
                   grazing_start_deg=90.0, grazing_end_deg=90.0, dark_albedo=0.0,
                   dropout_fraction=0.0, name="clean", materials=MaterialModel.off())

    @classmethod
    def d435(cls) -> DepthNoiseModel:
        """A RealSense D435: 50 mm baseline, MinZ 0.28 m at 1280x720, otherwise as the D455 model."""
        return cls(name="D435", baseline_m=D435_BASELINE_M, min_depth_m=0.28)


def axial_sigma_m(depth_m: np.ndarray, f_px: float, model: DepthNoiseModel) -> np.ndarray:
    """Axial depth noise (RMS, metres) at ``depth_m``: ``z^2 * subpixel / (f * baseline)``."""
    z = np.asarray(depth_m, dtype=np.float64)
    return z * z * model.subpixel_px / (f_px * model.baseline_m)


def _blobs(shape: tuple[int, int], fraction: float, scale_px: float, rng: np.random.Generator) -> np.ndarray:
    """A random (H, W) bool map of smooth blobs covering about ``fraction`` of the image."""
    import cv2

    if fraction <= 0:
        return np.zeros(shape, bool)
    field = rng.normal(size=shape).astype(np.float32)
    field = cv2.GaussianBlur(field, (0, 0), scale_px)
    return field > np.quantile(field, 1 - fraction)


def apply_depth_noise(
    depth_m: np.ndarray,
    incidence_cos: np.ndarray,
    dropout: np.ndarray,
    intrinsics: Intrinsics,
    model: DepthNoiseModel | None = None,
    *,
    exempt: np.ndarray | None = None,
    rng=None,
) -> np.ndarray:
    """Turn a clean rendered depth into a D455-like measurement.

    Parameters
    ----------
    depth_m : (H, W) float32, metres
        Clean depth along the optical axis; inf or NaN where nothing was hit.
    incidence_cos : (H, W) float32
        ``|cos|`` of the angle between the viewing ray and the surface normal.
    dropout : (H, W) bool
        Pixels on dark, specular or transparent surfaces (prone to holes).
    intrinsics : Intrinsics
    model : DepthNoiseModel, optional
    exempt : (H, W) bool, optional
        Pixels whose holes and mixed depths are modelled already, from
        fractions measured on real frames after everything the sensor does
        (transparent objects, :func:`see_through_depth`): no occlusion
        shadow, flying pixels or grazing holes there; axial noise,
        quantisation and the range limits still apply. The random draws are
        the same with or without it.
    rng : seed or Generator, optional

    Returns
    -------
    (H, W) float32, metres; 0 marks invalid pixels (as the RealSense SDK does).
    """
    model = model or DepthNoiseModel()
    rng = np.random.default_rng(rng)
    z = np.asarray(depth_m, dtype=np.float32)
    h, w = z.shape
    hit = np.isfinite(z) & (z > 0)
    zf = np.where(hit, z, np.float32(0)).astype(np.float32)
    invalid = ~hit
    free = hit if exempt is None else hit & ~np.asarray(exempt, dtype=bool)
    f = intrinsics.f_px
    if model.stereo_shadow:
        invalid |= _stereo_shadow(zf, hit, f * model.baseline_m) & free
    out = _flying_pixels(zf, hit, model, rng) if model.flying_prob > 0 else zf.copy()
    if exempt is not None:
        out = np.where(free, out, zf)
    if model.subpixel_px > 0:
        out = _axial_noise(out, f, model, rng)
    # Holes at grazing incidence.
    if model.grazing_start_deg < 90:
        ang = np.degrees(np.arccos(np.clip(np.abs(incidence_cos), 0, 1)))
        span = max(model.grazing_end_deg - model.grazing_start_deg, 1e-6)
        p = np.clip((ang - model.grazing_start_deg) / span, 0, 1)
        invalid |= (rng.random((h, w)) < p) & (free | ~hit)
    # Holes on dark / specular / transparent surfaces.
    if model.dropout_fraction > 0 and np.any(dropout):
        invalid |= dropout & _blobs((h, w), model.dropout_fraction, 3.0, rng)
    if model.depth_unit_m > 0:
        out = np.round(out / model.depth_unit_m) * model.depth_unit_m
    invalid |= (out < model.min_depth_m) | (out > model.max_depth_m)
    return np.where(invalid, np.float32(0), out).astype(np.float32)


def _stereo_shadow(zf: np.ndarray, hit: np.ndarray, f_times_b: float) -> np.ndarray:
    """(H, W) bool: left-imager pixels the right imager cannot see.

    Pixel u is hidden when a pixel u + k has a disparity larger by at least k
    (D400 depth is referenced to the left imager; disparity ``f b / z``).
    """
    disp = np.where(hit, f_times_b / np.maximum(zf, 1e-6), 0.0).astype(np.float32)
    kmax = int(min(np.ceil(np.nanmax(disp) - np.nanmin(disp[hit]) if hit.any() else 0), 64))
    shadow = np.zeros_like(hit)
    for k in range(1, kmax + 1):
        shadow[:, :-k] |= (disp[:, k:] - disp[:, :-k]) >= k
    return shadow


def _flying_pixels(zf: np.ndarray, hit: np.ndarray, model: DepthNoiseModel, rng) -> np.ndarray:
    """Depth with edge pixels (jumps > ``edge_jump_m``) mixed between foreground and background."""
    import cv2

    h, w = zf.shape
    kernel = np.ones((3, 3), np.uint8)
    zmax = cv2.dilate(np.where(hit, zf, np.float32(0)), kernel)
    zmin = -cv2.dilate(np.where(hit, -zf, np.float32(-1e3)), kernel)
    edge = hit & ((zmax - zmin) > model.edge_jump_m)
    fly = edge & (rng.random((h, w)) < model.flying_prob)
    mix = rng.random((h, w)).astype(np.float32)
    return np.where(fly, zmin + mix * (zmax - zmin), zf)


def _axial_noise(depth: np.ndarray, f_px: float, model: DepthNoiseModel, rng) -> np.ndarray:
    """Depth plus axial noise of RMS :func:`axial_sigma_m`, a ``correlated_fraction`` of it smooth."""
    import cv2

    h, w = depth.shape
    sigma = axial_sigma_m(depth, f_px, model).astype(np.float32)
    white = rng.normal(size=(h, w)).astype(np.float32)
    corr = cv2.GaussianBlur(rng.normal(size=(h, w)).astype(np.float32), (0, 0), model.correlation_px)
    corr /= max(float(corr.std()), 1e-6)
    a = np.sqrt(model.correlated_fraction)
    b = np.sqrt(1 - model.correlated_fraction)
    return depth + sigma * (a * corr + b * white)


def shade_rgb(
    albedo: np.ndarray,
    incidence_cos: np.ndarray,
    specular: np.ndarray,
    *,
    hit: np.ndarray,
    rng=None,
    noise_std: float = 1.5,
) -> np.ndarray:
    """A Lambert-shaded colour image with a light near the camera.

    Parameters
    ----------
    albedo : (H, W, 3) float32 in [0, 1], linear RGB
    incidence_cos : (H, W) float32, ``|cos|`` of the view/normal angle (the light is at the camera)
    specular : (H, W) bool, shiny pixels that get a highlight term
    hit : (H, W) bool, pixels that see a surface (others are black)
    rng : seed or Generator
    noise_std : float, sensor noise in 8-bit grey levels

    Returns
    -------
    (H, W, 3) uint8, sRGB-ish (gamma 2.2)
    """
    rng = np.random.default_rng(rng)
    c = np.clip(incidence_cos, 0, 1)[..., None]
    lin = albedo * (0.35 + 0.65 * c) + np.where(specular[..., None], 0.5 * c ** 40, 0.0)
    img = 255.0 * np.clip(lin, 0, 1) ** (1 / 2.2)
    img = img + rng.normal(0, noise_std, img.shape)
    img[~hit] = 0
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _smooth_field(shape: tuple[int, int], sigma_px: float, rng: np.random.Generator) -> np.ndarray:
    """A (H, W) float32 Gaussian random field smoothed with ``sigma_px`` (at least 0.5 px)."""
    import cv2

    white = rng.normal(size=shape).astype(np.float32)
    return cv2.GaussianBlur(white, (0, 0), max(float(sigma_px), 0.5))


def _split(region: np.ndarray, first: np.ndarray, second: np.ndarray,
           fractions: tuple[float, float, float]) -> tuple[np.ndarray, ...]:
    """Flat indices of ``region`` split into exact fractions (a, b, c, rest) by ranking two fields.

    The top ``a`` of ``first`` is the first part; of the remaining pixels, the
    top ``b`` (of the region's size) of ``second`` the second and the next
    ``c`` the third, so the third borders the second.
    """
    idx = np.flatnonzero(region)
    n = idx.size
    na, nb, nc = (round(x * n) for x in fractions)
    order = np.argsort(-first.ravel()[idx], kind="stable")
    a, rest = idx[order[:na]], idx[order[na:]]
    order = np.argsort(-second.ravel()[rest], kind="stable")
    rest = rest[order]
    return a, rest[:nb], rest[nb:nb + nc], rest[nb + nc:]


def see_through_depth(
    front_m: np.ndarray,
    behind_m: np.ndarray,
    objects: np.ndarray,
    intrinsics: Intrinsics,
    model: MaterialModel | None = None,
    *,
    rng=None,
) -> np.ndarray:
    """What a stereo depth sensor measures on transparent objects, before its other noise.

    Each transparent object's silhouette is split as :class:`MaterialModel`
    says: holes, its own front surface, a mix of the two surfaces, and the
    surface behind it; the ring of the silhouette's edge has its own
    fractions. Fractions are exact per object (rounded to whole pixels).

    Parameters
    ----------
    front_m : (H, W) float32, metres
        Clean depth of the first surface along each ray; inf where nothing is hit.
    behind_m : (H, W) float32, metres
        Clean depth of the first non-transparent surface along each ray; inf where none.
    objects : (H, W) int
        The transparent object each pixel sees first (any id >= 0), -1 elsewhere.
    intrinsics : Intrinsics
    model : MaterialModel, optional
    rng : seed or Generator

    Returns
    -------
    (H, W) float32, metres: ``front_m`` with each transparent object's pixels
    replaced; inf marks a hole (no depth), as it marks a miss.
    """
    import cv2

    model = model or MaterialModel()
    rng = np.random.default_rng(rng)
    front = np.asarray(front_m, dtype=np.float32)
    behind = np.asarray(behind_m, dtype=np.float32)
    ids = np.asarray(objects)
    if front.shape != behind.shape or front.shape != ids.shape:
        raise ValueError(f"front_m, behind_m and objects must have one shape, got {front.shape}, "
                         f"{behind.shape}, {ids.shape}")
    out = front.copy()
    if not model.see_through:
        return out
    h, w = front.shape
    rim_px = max(1.0, model.rim_px_1280 * w / 1280.0)
    f = intrinsics.f_px
    flat = out.ravel()
    fr, bh = front.ravel(), behind.ravel()
    for oid in np.unique(ids[ids >= 0]):
        sil = (ids == oid) & np.isfinite(front)
        if not sil.any():
            continue
        z = float(np.median(front[sil]))
        holes_field = _smooth_field((h, w), model.blob_m * f / z, rng)
        front_field = _smooth_field((h, w), model.front_blob_m * f / z, rng)
        mix = rng.random((h, w), dtype=np.float32).ravel()
        dist = cv2.distanceTransform(np.pad(sil, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
        rim = sil & (dist <= rim_px)
        for region, fractions in (
            (sil & ~rim, (model.hole_fraction, model.front_fraction, model.mixed_fraction)),
            (rim, (model.rim_hole_fraction, model.rim_front_fraction, model.rim_mixed_fraction)),
        ):
            hole, surface, mixed, through = _split(region, holes_field, front_field, fractions)
            flat[hole] = np.inf
            flat[surface] = fr[surface]
            gap = bh[mixed] - fr[mixed]
            flat[mixed] = np.where(np.isfinite(gap), fr[mixed] + mix[mixed] * np.where(np.isfinite(gap), gap, 0),
                                   np.inf)  # nothing behind: a hole
            flat[through] = bh[through]
    return out


def specular_depth(
    depth_m: np.ndarray,
    highlight_deg: np.ndarray,
    model: MaterialModel | None = None,
    *,
    rng=None,
) -> np.ndarray:
    """Holes and noisy patches where a specular surface reflects the light into the camera.

    Parameters
    ----------
    depth_m : (H, W) float32, metres; inf where nothing is measured
    highlight_deg : (H, W) float32, degrees
        Angle between the surface normal and the half-vector of the directions
        to the camera and to the light; 180 on non-specular pixels.
    model : MaterialModel, optional
    rng : seed or Generator

    Returns
    -------
    (H, W) float32, metres: inf on ``specular_hole_prob`` of the pixels within
    ``specular_lobe_deg`` (independently per pixel), ``specular_noise_m`` of
    Gaussian noise added to the others within ``specular_halo_deg``.
    """
    model = model or MaterialModel()
    rng = np.random.default_rng(rng)
    z = np.asarray(depth_m, dtype=np.float32)
    ang = np.asarray(highlight_deg, dtype=np.float32)
    if z.shape != ang.shape:
        raise ValueError(f"depth_m and highlight_deg must have one shape, got {z.shape}, {ang.shape}")
    if not model.specular:
        return z.copy()
    noise = (model.specular_noise_m * rng.normal(size=z.shape)).astype(np.float32)
    holes = (ang <= model.specular_lobe_deg) & (rng.random(z.shape) < model.specular_hole_prob)
    out = np.where(ang <= model.specular_halo_deg, z + noise, z)
    out[holes] = np.inf
    return out.astype(np.float32)
