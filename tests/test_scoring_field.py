"""What broke on real sensors, each as a scene that fails without the fix.

Oblique flat faces at close range with 1 mm quantisation, holes in a mask,
a stray near pixel, objects scored alone and among others, a dilated mask,
the approach policies, the per-object random streams and the paper preset.
"""

from __future__ import annotations

import numpy as np
import pytest

from geosuction import Intrinsics, ScoringParams, score_frame
from tools.analytic import Box, Plane, make_frame, rotation_matrix
from geosuction.params import params_from_mapping, preset
from geosuction.pipeline import object_context, score_object
from geosuction.pose import approach_frame

D435 = Intrinsics(921.0, 921.0, 319.5, 179.5, 640, 360)  # a 1280x720 D435 crop's focal length
ALL = ("knn", "sobel", "ransac")


def quantised(frame, step_m=0.001):
    depth = np.round(frame.depth_m / step_m) * step_m
    return frame.replace(depth_m=depth.astype(np.float32))


def oblique_box(tilt_deg, *, z=0.45, noise=0.0, rng=0):
    """A 60x40x30 mm box on a table, the camera tilted ``tilt_deg`` from the table normal."""
    R = rotation_matrix((1, 0, 0), np.radians(tilt_deg))
    table_n = R @ np.array([0.0, 0.0, -1.0])
    centre = R @ np.array([0.0, 0.0, 0.03])
    top = np.array([0.0, 0.0, z]) - centre * 0.0
    prims = [Plane(tuple(table_n), float(z + 0.015)), Box(tuple(top), (0.06, 0.04, 0.03), R)]
    return make_frame(prims, D435, noise_m=noise, rng=rng), table_n


@pytest.mark.parametrize("method", ALL)
@pytest.mark.parametrize("tilt", [0.0, 35.0, 50.0])
def test_an_oblique_flat_face_at_close_range_scores_high(method, tilt):
    frame, table_n = oblique_box(tilt)
    frame = quantised(frame)
    res = score_frame(frame, method=method, rng=0)
    g = res.objects[0].grasp
    assert g is not None and not g.fallback, res.objects[0].reason
    assert g.score > 0.8
    # The pick is on the top face (its normal is the table's) and its approach is
    # minus that normal (within the cone).
    assert abs(g.normal @ table_n) > np.cos(np.radians(5))
    assert g.approach @ -table_n > np.cos(np.radians(5))


@pytest.mark.parametrize("method", ALL)
def test_the_paper_preset_loses_the_quantised_oblique_face(method):
    """The same scene under the paper's rules (pixel neighbourhoods): no point reaches s_min."""
    frame, _ = oblique_box(50.0)
    frame = quantised(frame)
    res = score_frame(frame, preset("paper"), method=method, rng=0)
    g = res.objects[0].grasp
    assert g is None or g.fallback or g.score < 0.8


def test_a_hole_in_the_depth_is_not_an_edge():
    frame, _ = oblique_box(0.0)
    depth = frame.depth_m.copy()
    mask = frame.masks[0]
    rows, cols = np.nonzero(mask)
    r, c = int(rows.mean()), int(cols.mean())
    depth[r - 2 : r + 3, c - 2 : c + 3] = 0.0  # a 5x5 hole at the centre of the top
    holed = frame.replace(depth_m=depth)
    res = score_frame(holed, method="sobel", rng=0)
    g = res.objects[0].grasp
    assert g is not None and not g.fallback
    # Central pick (within a cup diameter of the hole): the hole did not push the pick
    # to the rim as a boundary would.
    u, v = g.pixel_uv
    assert np.hypot(u - c, v - r) < 0.015 * 921.0 / 0.45
    # Taken as boundary (the paper preset's rule), no pixel near the hole has support.
    diag = res.objects[0].diagnostics
    assert diag["cup_radius_px"] > 5


def test_a_stray_near_pixel_does_not_size_any_window():
    frame, _ = oblique_box(0.0)
    mask = frame.masks[0]
    depth = frame.depth_m[mask].copy()
    params = ScoringParams()
    before = object_context(depth, D435.f_px, params)
    depth[0] = 0.0085  # one pixel at 8.5 mm, closer than the cup radius
    after = object_context(depth, D435.f_px, params)
    assert after == before
    # The whole frame still scores with RANSAC, without a huge window.
    d = frame.depth_m.copy()
    rows, cols = np.nonzero(mask)
    d[rows[0], cols[0]] = 0.0085
    res = score_frame(frame.replace(depth_m=d), method="ransac", rng=0)
    assert res.objects[0].grasp is not None


def test_only_stray_pixels_is_a_reason_not_a_crash():
    frame, _ = oblique_box(0.0)
    d = np.where(frame.masks[0], np.float32(0.004), frame.depth_m)
    res = score_frame(frame.replace(depth_m=d), method="ransac", rng=0)
    assert res.objects[0].grasp is None and "cannot size the cup" in res.objects[0].reason


def two_boxes():
    prims = [Plane((0, 0, -1.0), 0.5), Box((-0.05, 0.0, 0.47), (0.05, 0.04, 0.03)),
             Box((0.05, 0.0, 0.47), (0.05, 0.04, 0.03))]
    return make_frame(prims, D435, noise_m=0.0005, rng=1)


@pytest.mark.parametrize("method", ALL)
def test_an_object_scores_the_same_alone_and_among_others(method):
    frame = two_boxes()
    both = score_frame(frame, method=method, rng=7)
    alone = score_frame(frame.with_masks(frame.masks[1:]), method=method, rng=7)
    swapped = score_frame(frame.with_masks(frame.masks[::-1]), method=method, rng=7)
    g_both, g_alone, g_swap = both.grasps[1], alone.grasps[0], swapped.grasps[0]
    assert g_both.pixel_uv == g_alone.pixel_uv == g_swap.pixel_uv
    assert g_both.score == pytest.approx(g_alone.score, abs=1e-6)


@pytest.mark.parametrize("method", ALL)
@pytest.mark.parametrize("px", [3])
def test_a_dilated_mask_still_puts_the_cup_on_the_object(method, px):
    import cv2

    frame = two_boxes()
    truth = frame.masks[0]
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    dilated = cv2.dilate(truth.astype(np.uint8), kernel).astype(bool)
    res = score_frame(frame.with_masks(dilated[None]), method=method, rng=0)
    g = res.grasps[0]
    u, v = g.pixel_uv
    z = frame.depth_m[v, u]
    r = 0.0075 * D435.f_px / z
    yy, xx = np.mgrid[: truth.shape[0], : truth.shape[1]]
    disk = (xx - u) ** 2 + (yy - v) ** 2 <= r * r
    assert truth[disk].all()


def test_approach_policies():
    frame, table_n = oblique_box(40.0)
    a_support = -table_n
    for policy, cone in (("support", 0.0), ("normal", 0.0), ("cone", 60.0)):
        p = params_from_mapping({"approach": policy, "cone_deg": cone})
        g = score_frame(frame, p, method="sobel", rng=0).grasps[0]
        assert abs(np.linalg.norm(g.approach) - 1) < 1e-9
        assert g.approach @ a_support > np.cos(np.radians(2))  # the top: all agree
        np.testing.assert_allclose(g.grasp2cam[:3, 2], g.approach, atol=1e-9)
    # A face tilted 45 degrees from the support: the cone of 30 leans 30 degrees, no more.
    R = rotation_matrix((1, 0, 0), np.radians(45))
    frame = make_frame([Plane((0, 0, -1.0), 0.6), Box((0.0, 0.0, 0.5), (0.08, 0.08, 0.02), R)],
                       D435, rng=0)
    support = np.array([0.0, 0.0, 1.0])
    face_n = R @ np.array([0.0, 0.0, -1.0])
    g_cone = score_frame(frame, params_from_mapping({"approach": "cone", "cone_deg": 30}),
                         method="sobel", approach=support, rng=0).grasps[0]
    g_normal = score_frame(frame, params_from_mapping({"approach": "normal"}), method="sobel",
                           approach=support, rng=0).grasps[0]
    assert np.degrees(np.arccos(g_cone.approach @ support)) == pytest.approx(30.0, abs=0.5)
    assert g_normal.approach @ -face_n > np.cos(np.radians(1))


def test_score_object_normalises_a_non_unit_approach():
    frame, table_n = oblique_box(0.0)
    a = score_object(frame, frame.masks[0], -table_n * 5.0, ScoringParams(), "sobel", rng=0)
    b = score_object(frame, frame.masks[0], -table_n, ScoringParams(), "sobel", rng=0)
    assert a.grasp.pixel_uv == b.grasp.pixel_uv
    with pytest.raises(ValueError, match="approach must be a finite non-zero"):
        score_object(frame, frame.masks[0], [0, 0, 0], ScoringParams(), "sobel")
    with pytest.raises(ValueError, match="mask has shape"):
        score_object(frame, frame.masks[0][:-1], -table_n, ScoringParams(), "sobel")


@pytest.mark.parametrize("hint", [(0.0, 0.0, 1.0), (0.0, 0.0, -3.0), (0.0, 0.0, 0.0)])
def test_approach_frame_with_a_hint_parallel_to_the_approach(hint):
    R = approach_frame(np.array([0.0, 0.0, 2.0]), hint)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0, 0, 1])


def test_the_paper_preset_is_the_paper():
    p = preset("paper")
    assert p.approach == "support" and p.selection == "centroid" and p.noise == "none"
    assert p.for_method("knn").neighbourhood == "k" and p.for_method("knn").k == 30
    assert p.for_method("sobel").baseline == "pixel"
    assert p.for_method("ransac").edge_penalty
    d = ScoringParams()
    assert d.approach == "cone" and d.for_method("knn").neighbourhood == "metric"


def test_parameters_from_a_mapping_with_method_tables():
    p = params_from_mapping({"knn": {"k": 12}, "ransac_seal_tol_mm": 2.5, "sobel_sigma_tol": 0.3,
                             "cone_deg": 45})
    assert p.for_method("knn").k == 12
    assert p.for_method("ransac").seal_tol_m == pytest.approx(0.0025)
    assert p.for_method("sobel").sigma_tol == 0.3
    assert p.cone_rad == pytest.approx(np.radians(45))
    with pytest.raises(ValueError, match="unknown parameter 'knn.kk'"):
        params_from_mapping({"knn": {"kk": 3}})
    with pytest.raises(ValueError, match="unknown scoring parameter 'cup_size'"):
        params_from_mapping({"cup_size": 3})
    with pytest.raises(ValueError, match="cup_diameter_m must be in"):
        params_from_mapping({"cup_diameter_mm": 1e9})
    with pytest.raises(TypeError, match="cup_diameter_m must be a number"):
        ScoringParams(cup_diameter_m=True)
    assert ScoringParams(cup_diameter_m=np.float32(0.02)).cup_diameter_m == pytest.approx(0.02)
    with pytest.raises(TypeError, match="must be a mapping"):
        params_from_mapping(None)


# ------------------------------------------------ see-through objects in the simulator (issue 18)


def _see_through_bottles(n, seed=18):
    """``n`` field-suite frames of a clear PET bottle (object 0, masked) among opaque neighbours, 424x240."""
    pytest.importorskip("open3d")
    from geosuction.synth.camera import d435_intrinsics
    from geosuction.synth.field import material_suite
    from geosuction.synth.scene import render_scene

    K = d435_intrinsics(424, 240)
    for k, scene in enumerate(material_suite(n, seed=seed, kind="bottle", material="transparent",
                                             intrinsics=K)):
        frame, _ = render_scene(scene, mask_objects=[0], rng=k)
        if len(frame.masks):
            yield k, frame


@pytest.mark.parametrize("method", ALL)
def test_a_see_through_bottle_gets_no_confident_pick_off_its_surface(method):
    """The depth shows the table through the bottle; a confident pick must lie on the bottle itself.

    Without the scorer's visibility model (before 35f5983) each method made
    confident picks 67-97 mm behind three or four of these four bottles, as on
    the real ClearGrasp pair.

    The judge is the frame's reference depth (the bottle's true front surface,
    ``Frame.depth_ref_m``), which the scorer never reads: a confident pick's
    reported point lies within 5 mm of it along its ray, or the pick is a
    fallback or no grasp at all.
    """
    bad = []
    for k, frame in _see_through_bottles(4):
        g = score_frame(frame, method=method, rng=0).objects[0].grasp
        if g is None or g.fallback:
            continue
        u, v = g.pixel_uv
        ref = float(frame.depth_ref_m[v, u])
        p = np.asarray(g.point_m, dtype=np.float64)
        behind_mm = 1e3 * np.linalg.norm(p) * (1 - ref / p[2])  # along the ray, + behind the surface
        if not abs(behind_mm) <= 5.0:
            bad.append(f"case {k}: score {g.score:.2f}, {behind_mm:.0f} mm behind the bottle")
    assert not bad, "; ".join(bad)
