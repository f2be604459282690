"""The methods' normals on analytic planes (exact up to sign, facing the camera,
mask-restricted), the box-moment planes against brute force, and the registry."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geosuction import Intrinsics, depth_to_points
from tools.analytic import Plane, render, rotation_matrix
from geosuction.cloud import orient_to_camera
from geosuction.methods.knn import normals_knn, normals_pca_window
from geosuction.methods.sobel import normals_sobel, normals_sobel_pixel
from geosuction.moments import local_planes, window_moments

METHODS = {
    "knn": lambda p, v: normals_knn(p, v, k=30),
    "knn_metric": lambda p, v: normals_pca_window(p, v, 3),
    "sobel": normals_sobel_pixel,
    "sobel_metric": lambda p, v: normals_sobel(p, v, 2),
}
#: Pixels from the border that a method's neighbourhood needs.
REACH = {"knn": 2, "knn_metric": 3, "sobel": 2, "sobel_metric": 5}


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
    r = REACH[method]
    assert ok[r:-r, r:-r].all()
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
    normals, ok = normals_sobel_pixel(points, valid)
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
    for method in ("knn_metric", "sobel", "sobel_metric"):
        n, ok = METHODS[method](points, few)
        assert not ok.any()


def test_box_moment_planes_equal_a_brute_force_fit():
    rng = np.random.default_rng(3)
    K = Intrinsics(300.0, 300.0, 15.5, 11.5, 32, 24)
    depth = (0.5 + 0.02 * rng.random((24, 32))).astype(np.float32)  # rough: no plane
    points, valid = depth_to_points(depth, K)
    valid[5:9, 5:9] = False
    normals, rms, count, ok = local_planes(points, valid, 5, min_count=3)
    for r, c in [(10, 10), (12, 20), (3, 3), (7, 10)]:
        win = valid[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3]
        p = points[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3][win].astype(np.float64)
        if not valid[r, c]:
            assert not ok[r, c]
            continue
        _, sv, vt = np.linalg.svd(p - p.mean(axis=0), full_matrices=False)
        assert abs(normals[r, c] @ vt[2]) == pytest.approx(1.0, abs=1e-5)
        assert count[r, c] == p.shape[0]  # defined where solved (here: every valid pixel)
        assert rms[r, c] == pytest.approx(sv[2] / np.sqrt(p.shape[0]), rel=1e-3)
        assert normals[r, c] @ p.mean(axis=0) < 0  # faces the camera
    cnt, mean, cov = window_moments(points, valid, np.ones((3, 3), np.float32))
    p = points[9:12, 9:12].reshape(-1, 3).astype(np.float64)
    np.testing.assert_allclose(mean[10, 10], p.mean(axis=0), atol=1e-7)
    np.testing.assert_allclose(cov[0, 10, 10], p[:, 0].var(), rtol=1e-5, atol=1e-12)


def test_metric_neighbourhoods_see_the_surface_not_the_quantisation():
    """A D435 at 0.5 m (f = 921 px) sees a 40 degree face in 1 mm depth steps: one-pixel
    neighbourhoods see the staircase, a 3.75 mm neighbourhood sees the plane."""
    K = Intrinsics(921.0, 921.0, 79.5, 59.5, 160, 120)
    n = rotation_matrix((1, 0, 0), np.radians(40)) @ np.array([0.0, 0.0, -1.0])
    depth, _ = render([Plane(tuple(n), 0.5)], K)
    depth = (np.round(depth * 1000.0) / 1000.0).astype(np.float32)
    points, valid = depth_to_points(depth, K)
    half = 0.00375 * 921.0 / 0.5  # about 7 px
    errors = {}
    for name, (normals, ok) in {
        "pixel": normals_sobel_pixel(points, valid),
        "knn30": normals_knn(points, valid, k=30),
        "sobel_metric": normals_sobel(points, valid, int(round(half))),
        "knn_metric": normals_pca_window(points, valid, half),
    }.items():
        inner = ok.copy()
        inner[:20], inner[-20:], inner[:, :20], inner[:, -20:] = False, False, False, False
        errors[name] = np.degrees(np.arccos(np.clip(np.abs(normals[inner] @ n), 0, 1)))
    assert np.percentile(errors["pixel"], 90) > 10
    assert np.percentile(errors["knn30"], 90) > 4
    assert np.percentile(errors["sobel_metric"], 90) < 3
    assert np.percentile(errors["knn_metric"], 90) < 3


def test_a_fourth_method_is_one_definition_and_one_registration(box_top_scene):
    """The example of docs/methods.md: a method scoring every pixel flat, along the optical axis.

    (On the box top: a mask on the support plane itself is the support seen
    through, never an object, whatever the method.)
    """
    from dataclasses import dataclass

    import geosuction as gs
    from geosuction.methods import METHODS, Method, SurfaceEstimate, register

    @dataclass(frozen=True)
    class FlatParams:
        pass

    def estimate(points, valid, *, ctx, params, rng=None, query=None):
        normals = np.zeros(points.shape, np.float32)
        normals[..., 2] = -1.0
        return SurfaceEstimate(normals, np.zeros(valid.shape, np.float32), valid.copy())

    def flatness(statistic, floor, *, ctx, params, norm="absolute"):
        return np.ones(statistic.shape, np.float32)

    register(Method("flat", FlatParams, estimate, flatness))
    try:
        result = gs.score_frame(box_top_scene, method="flat", rng=0)
        g = result.objects[0].grasp
        assert g is not None and g.score == pytest.approx(1.0) and g.method == "flat"
        with pytest.raises(ValueError, match="already registered"):
            register(Method("flat", FlatParams, estimate, flatness))
    finally:
        del METHODS["flat"]


def test_exact_knn_certificate_on_a_non_planar_scene():
    """The window search's certificate, checked against a k-d tree away from planes:
    a noisy sphere on a tilted plane with a step (curvature, edges, depth jumps)."""
    from scipy.spatial import cKDTree

    from tools.analytic import Box, Sphere

    K = Intrinsics(500.0, 500.0, 63.5, 47.5, 128, 96)
    n = rotation_matrix((1, 0, 0), np.radians(25)) @ np.array([0.0, 0.0, -1.0])
    depth, _ = render([Plane(tuple(n), 0.6), Sphere((0.0, 0.0, 0.52), 0.04),
                       Box((0.05, 0.03, 0.55), (0.03, 0.03, 0.04))], K)
    depth = depth + np.random.default_rng(2).normal(0, 0.0008, depth.shape).astype(np.float32)
    points, valid = depth_to_points(depth, K)
    normals, ok = normals_knn(points, valid, k=30, search="exact")
    pts = points[valid].astype(np.float64)
    dist, idx = cKDTree(pts).query(pts, k=31)
    nb = pts[idx[:, :30]]
    nb = nb - nb.mean(axis=1, keepdims=True)
    ref = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))[1][:, :, 0]
    dots = np.abs(np.einsum("ij,ij->i", normals[valid], ref))
    tie = np.isclose(dist[:, 29], dist[:, 30], rtol=1e-4)
    assert ok[valid].all()
    assert (~tie).sum() > 10000  # not vacuous
    assert (dots[~tie] > 0.9999).all()
    # The window-only search is an approximation: somewhere on this scene it differs.
    approx, _ = normals_knn(points, valid, k=30, search="window", window_radius_px=2.0)
    assert (np.abs(np.einsum("ij,ij->i", approx[valid], ref)) < 0.999).any()


def test_field_rules_declared_with_the_field_are_checked_in_field_order():
    import dataclasses
    import math

    from geosuction import ScoringParams
    from geosuction.methods.base import bounded, check_fields, positive

    @dataclasses.dataclass(frozen=True)
    class P:
        r_m: float = positive(0.01, hi=0.1, what="(0, 100] mm")
        f: float = bounded(0.5, hi=1.0)
        n: int = 3

        def __post_init__(self) -> None:
            check_fields(self, ints={"n": 1})

    assert P().r_m == 0.01 and P(r_m=np.float32(0.05)).r_m == pytest.approx(0.05)
    assert type(P(f=np.float64(0.25)).f) is float  # numpy scalars stored as Python numbers
    for kw, exc, msg in [({"r_m": 0.0}, ValueError, "P.r_m must be a positive finite number"),
                         ({"r_m": 0.2}, ValueError, r"P.r_m must be in \(0, 100\] mm, got 0.2"),
                         ({"f": math.nan}, ValueError, "P.f must be finite, got nan"),
                         ({"f": -0.5}, ValueError, r"P.f must be in \[0, 1\], got -0.5"),
                         ({"f": True}, TypeError, "P.f must be a number, got True"),
                         ({"r_m": 2.0, "f": 2.0}, ValueError, "P.r_m"),  # field order
                         ({"n": 0}, ValueError, "P.n must be >= 1")]:
        with pytest.raises(exc, match=msg):
            P(**kw)
    # ScoringParams keeps its messages in the user's units.
    for kw, msg in [({"cup_diameter_m": 0.3}, "a suction cup between 2 mm and 200 mm"),
                    ({"cup_diameter_m": -1.0}, "cup_diameter_m must be a positive finite number"),
                    ({"max_tilt_rad": 2.0}, r"max_tilt_rad must be in \[0, 90\] degrees"),
                    ({"step_tol_m": 0.2}, r"step_tol_m must be in \(0, 100\] mm"),
                    ({"window_scale": 0.05}, r"window_scale must be in \[0.1, 10\]"),
                    ({"s_min": math.inf}, "s_min must be finite")]:
        with pytest.raises(ValueError, match=msg):
            ScoringParams(**kw)
