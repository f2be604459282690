"""Score terms: the tilt band, masked normal spread, the flatness rules, the edge penalty,
the footprint."""

import math

import numpy as np
import pytest

from geosuction.footprint import cup_support, disk_kernel, fill_small_holes, footprint_average
from geosuction.methods import ObjectContext
from geosuction.methods.base import normal_spread, spread_flatness
from geosuction.methods.ransac import RansacParams
from geosuction.methods.ransac import flatness as ransac_flatness
from geosuction.terms import edge_penalty, tilt_angle, tilt_feasibility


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
    sigma = normal_spread(n, valid, 5)
    assert np.all(sigma[valid] < 1e-6)
    assert np.all(np.isinf(sigma[~valid]))


def test_window_sigma_of_a_fold_matches_hand_computation():
    # Half the window (0,0,1), half (1,0,0): per-channel std 0.5, 0, 0.5 -> mean 1/3.
    n = np.zeros((9, 10, 3), np.float32)
    n[:, :5] = [0, 0, 1]
    n[:, 5:] = [1, 0, 0]
    sigma = normal_spread(n, np.ones((9, 10), bool), 9)
    # window at column 4 or 5 with side 9 covers columns 0..8 / 1..9: 5/4 split
    p = 5 / 9
    expected = 2 * math.sqrt(p * (1 - p)) / 3
    assert sigma[4, 4] == pytest.approx(expected, rel=1e-4)


def test_flatness_rules():
    sigma = np.array([0.0, 0.1, 0.2, 0.4, np.inf], np.float32)
    np.testing.assert_allclose(spread_flatness(sigma, 0.0, 0.2), [1, 0.5, 0, 0, 0], atol=1e-6)
    # A floor shifts the rule: the spread a flat surface shows on this sensor costs nothing.
    np.testing.assert_allclose(spread_flatness(sigma, 0.1, 0.2), [1, 1, 0.5, 0, 0], atol=1e-6)
    # ARC convention: relative to the largest finite sigma.
    np.testing.assert_allclose(spread_flatness(sigma, 0.0, 0.2, norm="object_max"),
                               [1, 0.75, 0.5, 0, 0], atol=1e-6)
    with pytest.raises(ValueError, match="norm must be"):
        spread_flatness(sigma, 0.0, 0.2, norm="max")


def test_ransac_flatness_takes_the_floor_out_in_quadrature():
    ctx = ObjectContext(500.0, 0.5, 0.0075, 7.5, 8.0, 15)
    rms = np.array([0.0, 0.001, 0.003, np.inf], np.float32)
    p = RansacParams(seal_tol_m=0.002)
    np.testing.assert_allclose(ransac_flatness(rms, 0.0, ctx=ctx, params=p), [1, 0.5, 0, 0],
                               atol=1e-6)
    # floor 0.6 mm: an RMS of 1 mm leaves sqrt(1 - 0.36) = 0.8 mm -> f = 0.6
    np.testing.assert_allclose(ransac_flatness(rms, 0.0006, ctx=ctx, params=p)[1], 0.6,
                               atol=1e-5)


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
    # At the boundary column the disk has 4 of its 9 columns (offsets 1..4) off the mask.
    k = disk_kernel(4.0)
    assert cov[15, 14] == pytest.approx(k[:, :5].sum() / k.sum(), abs=1e-6)


def test_disk_kernel_is_the_pixels_within_the_radius():
    # Counted by hand: radius 1 is the centre and its 4 neighbours; radius 1.5 adds the corners.
    assert disk_kernel(1.0).sum() == 5 and disk_kernel(1.5).sum() == 9
    assert disk_kernel(0.2).sum() == 1
    k = disk_kernel(4.0)
    yy, xx = np.mgrid[-4:5, -4:5]
    np.testing.assert_array_equal(k > 0, xx**2 + yy**2 <= 16)


def test_cup_support_needs_the_whole_disk_inside_with_margin():
    region = np.zeros((40, 40), bool)
    region[5:35, 5:35] = True
    valid = region.copy()
    eligible, clearance = cup_support(region, valid, 4.0, margin_px=2.0, min_valid_fraction=0.6)
    # Row 20: the nearest off-object pixels are columns 4 and 35, so the clearance
    # is min(c - 4, 35 - c) - 4 and must exceed the 2 px margin: c in 11..28.
    cols = np.flatnonzero(eligible[20])
    assert cols.min() == 11 and cols.max() == 28
    assert clearance[20, 20] == pytest.approx(min(20 - 4, 35 - 20) - 4.0)


def test_a_small_depth_hole_inside_the_mask_is_not_boundary():
    mask = np.zeros((40, 40), bool)
    mask[5:35, 5:35] = True
    valid = mask.copy()
    valid[19:22, 19:22] = False  # a 9-pixel depth hole in the middle
    # Taken as boundary (no hole filling) the centre has no clearance ...
    e_raw, _ = cup_support(valid, valid, 4.0, margin_px=1.0, min_valid_fraction=0.6)
    assert not e_raw[18, 18]
    # ... on the mask it has: the hole is object without depth.
    e_mask, _ = cup_support(mask, valid, 4.0, margin_px=1.0, min_valid_fraction=0.6)
    assert e_mask[18, 18]
    # A hole in the mask itself, smaller than the cup, is filled.
    holed = mask.copy()
    holed[20, 20] = False
    assert fill_small_holes(holed, 50)[20, 20] and not fill_small_holes(holed, 0)[20, 20]


def test_fill_small_holes_matches_scipys_hole_definition():
    """Holes are 4-connected non-mask components off the border, as binary_fill_holes has them."""
    import cv2
    from scipy import ndimage

    rng = np.random.default_rng(0)
    for _ in range(200):
        h, w = rng.integers(1, 50, 2)
        mask = rng.random((h, w)) < rng.uniform(0.2, 0.9)
        holes = ndimage.binary_fill_holes(mask) & ~mask
        _, labels, stats, _ = cv2.connectedComponentsWithStats(holes.view(np.uint8), connectivity=4)
        for area in (0, 3, 1e9):
            small = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] <= area) + 1
            expected = mask | (np.isin(labels, small) & holes)
            np.testing.assert_array_equal(fill_small_holes(mask, area), expected)
