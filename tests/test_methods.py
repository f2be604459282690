"""Normals on analytic planes: exact up to sign, facing the camera, mask-restricted."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geosuction import depth_to_points
from geosuction.analytic import Plane, render, rotation_matrix
from geosuction.normals import normals_knn, normals_sobel, orient_to_camera

METHODS = {"knn": lambda p, v: normals_knn(p, v, k=30), "sobel": normals_sobel}


def tilted_plane(intrinsics, tilt_deg, azimuth_deg=0.0, z=0.5):
    axis = (np.cos(np.radians(azimuth_deg)), np.sin(np.radians(azimuth_deg)), 0.0)
    n = rotation_matrix(axis, np.radians(tilt_deg)) @ np.array([0.0, 0.0, -1.0])
    depth, _ = render([Plane(tuple(n), z)], intrinsics)
    points, valid = depth_to_points(depth, intrinsics)
    return points, valid, n


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize("tilt", [0.0, 15.0, 35.0, 60.0])
def test_plane_normals_are_exact_up_to_sign(intrinsics, method, tilt):
    points, valid, n_true = tilted_plane(intrinsics, tilt, azimuth_deg=30.0)
    normals, ok = METHODS[method](points, valid)
    assert ok[2:-2, 2:-2].all()
    dots = np.abs(normals[ok] @ n_true)
    assert dots.min() > 1 - 1e-4


@pytest.mark.parametrize("method", sorted(METHODS))
def test_normals_face_the_camera(intrinsics, method):
    points, valid, _ = tilted_plane(intrinsics, 40.0)
    normals, ok = METHODS[method](points, valid)
    assert (np.einsum("ij,ij->i", normals[ok], points[ok]) < 0).all()
    np.testing.assert_allclose(np.linalg.norm(normals[ok], axis=1), 1.0, atol=1e-5)


def test_sobel_filters_each_channel_separately(intrinsics):
    # A plane tilted about x: mixing channels (e.g. a 3-D smoothing filter)
    # would bias the normal; the analytic normal must come out.
    points, valid, n_true = tilted_plane(intrinsics, 50.0, azimuth_deg=0.0)
    normals, ok = normals_sobel(points, valid)
    np.testing.assert_allclose(np.abs(normals[ok] @ n_true), 1.0, atol=1e-5)


@pytest.mark.parametrize("method", sorted(METHODS))
def test_pixels_outside_valid_never_contribute(intrinsics, method):
    points, valid, n_true = tilted_plane(intrinsics, 20.0)
    mask = np.zeros_like(valid)
    mask[20:100, 20:80] = True
    # Garbage outside the mask must not change a single normal inside it.
    noisy = points.copy()
    noisy[~mask] = np.random.default_rng(0).normal(0, 1.0, noisy[~mask].shape)
    a, ok_a = METHODS[method](points, mask)
    b, ok_b = METHODS[method](noisy, mask)
    np.testing.assert_array_equal(ok_a, ok_b)
    np.testing.assert_allclose(a[ok_a], b[ok_b], atol=1e-6)
    assert not ok_a[~mask].any()


@settings(max_examples=15, deadline=None)
@given(st.floats(0, 70), st.floats(0, 360), st.sampled_from(sorted(METHODS)))
def test_rigid_rotation_rotates_normals(tilt, azimuth, method):
    from geosuction import Intrinsics

    K = Intrinsics(150.0, 150.0, 31.5, 23.5, 64, 48)
    points, valid, n_true = tilted_plane(K, tilt, azimuth)
    normals, ok = METHODS[method](points, valid)
    assert np.abs(normals[ok] @ n_true).min() > 1 - 1e-3


def test_orient_to_camera_flips_away_facing_normals():
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    p = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(orient_to_camera(n, p), [[0, 0, -1], [0, 0, -1]])


def test_knn_paper_centering_agrees_on_planes(intrinsics):
    points, valid, n_true = tilted_plane(intrinsics, 25.0)
    normals, ok = normals_knn(points, valid, k=20, center="point")
    assert np.abs(normals[ok] @ n_true).min() > 1 - 1e-4


def test_tiny_clouds_give_no_normals(intrinsics):
    points, valid, _ = tilted_plane(intrinsics, 0.0)
    few = np.zeros_like(valid)
    few[5, 5:7] = True
    n, ok = normals_knn(points, few)
    assert not ok.any()
    n, ok = normals_sobel(points, few)
    assert not ok.any()
