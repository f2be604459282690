"""Score terms: the tilt band, masked flatness, RMS flatness, the edge penalty."""

import math

import numpy as np
import pytest

from geosuction.footprint import disk_kernel, footprint_average
from geosuction.terms import (
    edge_penalty,
    flatness_from_rms,
    flatness_from_sigma,
    normal_window_sigma,
    tilt_angle,
    tilt_feasibility,
)


@pytest.mark.parametrize(
    "theta_deg, expected",
    [(0.0, 1.0), (10.0, 1.0), (15.0, 0.75), (20.0, 0.5), (25.0, 0.25), (30.0, 0.0), (60.0, 0.0)],
)
def test_tilt_band_follows_the_formula(theta_deg, expected):
    g = tilt_feasibility(np.radians([theta_deg]), math.radians(20), math.radians(10))
    assert g[0] == pytest.approx(expected, abs=1e-6)


def test_tilt_angle_ignores_normal_sign():
    a = np.array([0.0, 0.0, 1.0])
    n = np.array([[0.0, np.sin(0.3), -np.cos(0.3)], [0.0, -np.sin(0.3), np.cos(0.3)]])
    np.testing.assert_allclose(tilt_angle(n, a), [0.3, 0.3], atol=1e-6)


def test_window_sigma_is_zero_on_constant_normals_and_masked():
    n = np.zeros((20, 20, 3), np.float32)
    n[..., 2] = 1
    valid = np.zeros((20, 20), bool)
    valid[5:15, 5:15] = True
    # Outside the mask, normals are garbage: they must not count.
    n[~valid] = [1.0, 0.0, 0.0]
    sigma = normal_window_sigma(n, valid, 5)
    assert np.all(sigma[valid] < 1e-6)
    assert np.all(np.isinf(sigma[~valid]))


def test_window_sigma_of_a_fold_matches_hand_computation():
    # Half the window (0,0,1), half (1,0,0): per-channel std 0.5, 0, 0.5 -> mean 1/3.
    n = np.zeros((9, 10, 3), np.float32)
    n[:, :5] = [0, 0, 1]
    n[:, 5:] = [1, 0, 0]
    sigma = normal_window_sigma(n, np.ones((9, 10), bool), 9)
    # window at column 4 or 5 with side 9 covers columns 0..8 / 1..9: 5/4 split
    p = 5 / 9
    expected = 2 * math.sqrt(p * (1 - p)) / 3
    assert sigma[4, 4] == pytest.approx(expected, rel=1e-4)


def test_flatness_rules():
    sigma = np.array([0.0, 0.1, 0.2, 0.4, np.inf], np.float32)
    np.testing.assert_allclose(flatness_from_sigma(sigma, 0.2), [1, 0.5, 0, 0, 0], atol=1e-6)
    # ARC convention: relative to the largest finite sigma.
    np.testing.assert_allclose(flatness_from_sigma(sigma, 0.2, norm="object_max"),
                               [1, 0.75, 0.5, 0, 0], atol=1e-6)
    with pytest.raises(ValueError, match="norm must be"):
        flatness_from_sigma(sigma, 0.2, norm="max")
    np.testing.assert_allclose(flatness_from_rms(np.array([0, 0.001, 0.003, np.inf]), 0.002),
                               [1, 0.5, 0, 0], atol=1e-6)


def test_edge_penalty_is_linear_in_metric_distance():
    valid = np.zeros((41, 41), bool)
    valid[:, 10:] = True  # boundary at column 9.5, and the image border
    depth = np.full((41, 41), 1.0)
    f_px = 1000.0  # 1 px = 1 mm at 1 m
    e = edge_penalty(valid, depth, f_px, radius_m=0.005)
    assert e[20, 10] == pytest.approx(0.2, abs=1e-3)   # 1 px from the boundary
    assert e[20, 12] == pytest.approx(0.6, abs=1e-3)
    assert e[20, 20] == 1.0
    assert e[20, 5] == 0.0


def test_footprint_average_is_masked_and_reports_coverage():
    score = np.zeros((30, 30), np.float32)
    valid = np.zeros((30, 30), bool)
    valid[:, :15] = True
    score[valid] = 0.8
    avg, cov = footprint_average(score, valid, 4.0)
    # Near the boundary the average only sees valid pixels: still 0.8.
    assert avg[15, 14] == pytest.approx(0.8, abs=1e-5)
    assert cov[15, 14] < 0.7 and cov[15, 5] == pytest.approx(1.0)
    assert disk_kernel(4.0).sum() == cov[15, 5] * disk_kernel(4.0).sum()
