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

The D435 of the field suite (:meth:`DepthNoiseModel.d435`,
:func:`d435_intrinsics`): depth aligned to the colour stream, as real
recordings usually are (69.4 degree colour HFOV: f ~ 924 px at 1280x720; the
real D435 frames in ``shared/realdata`` have f = 913-921 px), a 50 mm
baseline and MinZ 0.28 m at 1280x720 (D435 datasheet), the same subpixel
figure and 1 mm depth unit. At 0.45 m its axial noise is ~0.35 mm, so the
1 mm quantisation staircase dominates, as on real close-range D435 frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..frame import Intrinsics

__all__ = [
    "D435_BASELINE_M",
    "D435_COLOR_HFOV_DEG",
    "D455_BASELINE_M",
    "D455_HFOV_DEG",
    "DepthNoiseModel",
    "apply_depth_noise",
    "axial_sigma_m",
    "d435_intrinsics",
    "d455_intrinsics",
    "hfov_intrinsics",
    "shade_rgb",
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
class DepthNoiseModel:
    """Parameters of the depth sensor model (see the module docstring for sources).

    ``DepthNoiseModel.clean()`` disables everything (ideal depth);
    ``DepthNoiseModel.d435()`` is the field suite's D435.
    """

    name: str = "D455"
    baseline_m: float = D455_BASELINE_M
    subpixel_px: float = 0.08
    correlated_fraction: float = 0.5
    correlation_px: float = 2.0
    depth_unit_m: float = 0.001
    min_depth_m: float = 0.4
    max_depth_m: float = 6.0
    edge_jump_m: float = 0.01
    flying_prob: float = 0.5
    stereo_shadow: bool = True
    grazing_start_deg: float = 75.0
    grazing_end_deg: float = 85.0
    dark_albedo: float = 0.08
    dropout_fraction: float = 0.35

    @classmethod
    def clean(cls) -> DepthNoiseModel:
        """No noise, no holes, no quantisation (ideal depth of the visible surface)."""
        return cls(subpixel_px=0.0, depth_unit_m=0.0, flying_prob=0.0, stereo_shadow=False,
                   grazing_start_deg=90.0, grazing_end_deg=90.0, dark_albedo=0.0,
                   dropout_fraction=0.0, name="clean")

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
    f = intrinsics.f_px
    if model.stereo_shadow:
        invalid |= _stereo_shadow(zf, hit, f * model.baseline_m) & hit
    out = _flying_pixels(zf, hit, model, rng) if model.flying_prob > 0 else zf.copy()
    if model.subpixel_px > 0:
        out = _axial_noise(out, f, model, rng)
    # Holes at grazing incidence.
    if model.grazing_start_deg < 90:
        ang = np.degrees(np.arccos(np.clip(np.abs(incidence_cos), 0, 1)))
        span = max(model.grazing_end_deg - model.grazing_start_deg, 1e-6)
        p = np.clip((ang - model.grazing_start_deg) / span, 0, 1)
        invalid |= rng.random((h, w)) < p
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
