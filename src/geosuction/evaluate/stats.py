"""Statistics of the paper's tables: Wilson intervals, point spread, recall and retrieval.

Definitions (the paper, Sec. IV):

- **Wilson score interval** for k successes in n trials at confidence 1 - alpha,
  ``z = Phi^-1(1 - alpha / 2)``:
  ``(p + z^2/2n -/+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``.
- **Consistency** (Table I): per trial (one carton pose, repeated noisy
  frames), the 3-D standard deviation of the selected point,
  ``sqrt(var_x + var_y + var_z)`` (population variances, i.e. the RMS distance
  to the mean point), averaged over trials; the per-trial maximum deviation is
  the largest distance of a selected point from that trial's mean.
- **Detection recall** = detected / present, **conditional grasp success** =
  grasped / detected, **end-to-end retrieval** = grasped / present (Table III).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Rate",
    "clutter_rates",
    "consistency",
    "plane_noise_rms",
    "point_spread",
    "rate",
    "wilson_interval",
]


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval ``(low, high)`` of a binomial proportion (scipy's ``binomtest``).

    A thin wrapper of ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``
    that validates its input and returns NaNs for ``n == 0``.

    Parameters
    ----------
    successes : int, 0 <= successes <= n
    n : int, >= 0
    confidence : float in (0, 1)

    Returns
    -------
    (float, float)
        ``(nan, nan)`` when ``n == 0``.

    Examples
    --------
    >>> [round(x, 3) for x in wilson_interval(26, 30)]
    [0.703, 0.947]
    """
    from scipy.stats import binomtest

    if isinstance(successes, bool) or isinstance(n, bool):
        raise ValueError("successes and n must be integers, not bool")
    if int(successes) != successes or int(n) != n:
        raise ValueError(f"successes and n must be integers, got {successes!r}, {n!r}")
    k, n = int(successes), int(n)
    if n < 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= successes <= n, got successes={k}, n={n}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if n == 0:
        return float("nan"), float("nan")
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


@dataclass(frozen=True)
class Rate:
    """k of n, the rate and its Wilson 95 % interval."""

    k: int
    n: int
    low: float
    high: float

    @property
    def value(self) -> float:
        return self.k / self.n if self.n else float("nan")

    def __str__(self) -> str:
        if not self.n:
            return f"{self.k}/{self.n} (-)"
        return f"{self.k}/{self.n} ({_dot(self.value)}) [{_dot(self.low)}, {_dot(self.high)}]"

    def to_dict(self) -> dict:
        return {"k": self.k, "n": self.n,
                "rate": None if not self.n else round(self.value, 6),
                "ci95": None if not self.n else [round(self.low, 6), round(self.high, 6)]}


def _dot(x: float) -> str:
    """0.87 -> '.87', 1.0 -> '1.00' (the paper's table style)."""
    s = f"{x:.2f}"
    return s.removeprefix("0")


def rate(k: int, n: int, confidence: float = 0.95) -> Rate:
    """A :class:`Rate` with its Wilson interval."""
    lo, hi = wilson_interval(k, n, confidence)
    return Rate(int(k), int(n), lo, hi)


def point_spread(points_m: np.ndarray) -> tuple[float, float]:
    """3-D standard deviation and maximum deviation of repeated selected points.

    Parameters
    ----------
    points_m : (F, 3) float, metres
        The selected point of each frame of one trial (rows with NaN are ignored).

    Returns
    -------
    sd_m : float
        ``sqrt(var_x + var_y + var_z)`` (population variances), metres.
    max_dev_m : float
        Largest distance from the mean point, metres. Both NaN for fewer than 2 points.
    """
    p = np.asarray(points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_m must have shape (F, 3), got {p.shape}")
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 2:
        return float("nan"), float("nan")
    d = p - p.mean(axis=0)
    return float(np.sqrt((d ** 2).sum(axis=1).mean())), float(np.linalg.norm(d, axis=1).max())


def consistency(trials: list[np.ndarray]) -> dict:
    """Table I's consistency over trials: mean SD and the largest per-trial max deviation.

    Parameters
    ----------
    trials : list of (F, 3) float arrays, metres

    Returns
    -------
    dict with ``n`` (trials with at least 2 points), ``sd_mean_m``, ``sd_median_m``, ``max_dev_m``.
    """
    spreads = [point_spread(t) for t in trials]
    ok = [s for s in spreads if np.isfinite(s[0])]
    if not ok:
        return {"n": 0, "sd_mean_m": float("nan"), "sd_median_m": float("nan"), "max_dev_m": float("nan")}
    sd = np.array([s[0] for s in ok])
    return {"n": len(ok), "sd_mean_m": float(sd.mean()), "sd_median_m": float(np.median(sd)),
            "max_dev_m": float(max(s[1] for s in ok))}


def clutter_rates(present: int, detected: int, grasped: int) -> dict[str, Rate]:
    """Table III's three rates (each with its Wilson 95 % interval)."""
    if not 0 <= grasped <= detected <= present:
        raise ValueError(f"need 0 <= grasped <= detected <= present, got {grasped}, {detected}, {present}")
    return {
        "detection_recall": rate(detected, present),
        "conditional_success": rate(grasped, detected),
        "retrieval": rate(grasped, present),
    }


def plane_noise_rms(frame, *, window_px: int = 11, band_m: float = 0.008, rng=0) -> dict:
    """Local depth noise on a frame's support plane (belt or table), to compare sensors.

    The dominant plane is fitted with :func:`geosuction.scene.fit_support_plane`;
    its inlier pixels (within ``band_m``, outside any instance mask) are split
    into ``window_px`` square windows, and the RMS of the point-to-plane
    distance about each full window's mean is taken: the median over windows
    measures the high-frequency (pixel-to-pixel) noise, insensitive to a slight
    warp of the plane.

    Parameters
    ----------
    frame : geosuction.Frame
    window_px : int, odd, >= 3
    band_m : float, metres
    rng : seed for the plane fit

    Returns
    -------
    dict with ``rms_m`` (float, metres), ``depth_m`` (median depth of the plane
    pixels, metres) and ``n_px`` (pixels in full windows); ``rms_m`` is NaN when no
    plane or no full window is found.
    """
    import cv2

    from ..cloud import depth_to_points
    from ..scene import fit_support_plane

    if window_px < 3 or window_px % 2 == 0:
        raise ValueError(f"window_px must be an odd integer >= 3, got {window_px!r}")
    points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
    plane = fit_support_plane(points[valid], rng=rng) if valid.any() else None
    if plane is None:
        return {"rms_m": float("nan"), "depth_m": float("nan"), "n_px": 0}
    d = plane.distance(points)
    m = (np.abs(d) < band_m) & valid
    if frame.masks is not None and len(frame.masks):
        m &= ~frame.masks.any(axis=0)
    k = (int(window_px), int(window_px))
    mf = m.astype(np.float32)
    dd = np.where(m, d, 0).astype(np.float32)
    cnt = cv2.boxFilter(mf, -1, k, normalize=False)
    s1 = cv2.boxFilter(dd, -1, k, normalize=False)
    s2 = cv2.boxFilter(dd * dd, -1, k, normalize=False)
    full = (cnt >= window_px * window_px - 0.5) & m
    if not full.any():
        return {"rms_m": float("nan"), "depth_m": float("nan"), "n_px": 0}
    var = s2 / np.maximum(cnt, 1) - (s1 / np.maximum(cnt, 1)) ** 2
    return {"rms_m": float(np.median(np.sqrt(np.maximum(var[full], 0)))),
            "depth_m": float(np.median(frame.depth_m[m])), "n_px": int(full.sum())}
