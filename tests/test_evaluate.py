"""geosuction.evaluate: seal and wrench models, statistics, detection matching, SuctionNet export."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from geosuction.evaluate.stats import (
    clutter_rates,
    consistency,
    point_spread,
    rate,
    wilson_interval,
)
from geosuction.evaluate.wrench import VacuumParams, check_hold

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "data" / "cartons_848x480.npz"
DOWN = np.array([0.0, 0.0, -1.0])


# ---------------------------------------------------------------- statistics


@pytest.mark.parametrize(
    "k, n, lo, hi",
    [  # the paper's Tables II and III (rounded to 2 or 3 digits there)
        (30, 30, 0.886, 1.000), (26, 30, 0.703, 0.947), (27, 30, 0.744, 0.965),
        (23, 33, 0.527, 0.826), (25, 33, 0.590, 0.872), (26, 33, 0.622, 0.893),
        (79, 93, 0.763, 0.908), (82, 93, 0.801, 0.933),
        (146, 175, 0.772, 0.882), (127, 146, 0.806, 0.915), (127, 175, 0.655, 0.786),
    ],
)
def test_wilson_matches_the_papers_intervals(k, n, lo, hi):
    low, high = wilson_interval(k, n)
    assert low == pytest.approx(lo, abs=6e-4) and high == pytest.approx(hi, abs=6e-4)


def _wilson_by_roots(k: int, n: int, z: float) -> tuple[float, float]:
    """The Wilson interval as the two roots p of (k/n - p)^2 = z^2 p (1 - p) / n (numpy.roots)."""
    ph = k / n
    # (1 + z^2/n) p^2 - (2 ph + z^2/n) p + ph^2 = 0
    roots = np.sort(np.real(np.roots([1 + z * z / n, -(2 * ph + z * z / n), ph * ph])))
    return float(roots[0]), float(roots[1])


@pytest.mark.parametrize("k, n", [(1, 10), (5, 10), (9, 10), (26, 30), (127, 175), (3, 1000)])
def test_wilson_equals_the_roots_of_its_defining_quadratic(k, n):
    z95, z99 = 1.959963984540054, 2.5758293035489004  # standard normal quantiles (tables)
    assert wilson_interval(k, n) == pytest.approx(_wilson_by_roots(k, n, z95), abs=1e-12)
    assert wilson_interval(k, n, confidence=0.99) == pytest.approx(_wilson_by_roots(k, n, z99), abs=1e-12)


def test_wilson_hand_computed_values_and_edge_cases():
    # by hand: k = 0, n = 10: (0, z^2 / (n + z^2)); k = n = 10: (n / (n + z^2), 1); k = 5 of 10: .5 +- ...
    z2 = 1.959963984540054 ** 2
    assert wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)), abs=1e-12)
    assert wilson_interval(10, 10) == pytest.approx((10 / (10 + z2), 1.0), abs=1e-12)
    half = math.sqrt(z2) * math.sqrt(0.25 / 10 + z2 / 400) / (1 + z2 / 10)
    assert wilson_interval(5, 10) == pytest.approx((0.5 - half, 0.5 + half), abs=1e-12)
    assert wilson_interval(5, 10) == pytest.approx((0.236593, 0.763407), abs=1e-6)
    lo99, hi99 = wilson_interval(5, 10, confidence=0.99)
    lo95, hi95 = wilson_interval(5, 10)
    assert lo99 < lo95 < 0.5 < hi95 < hi99
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    with pytest.raises(ValueError, match="successes <= n"):
        wilson_interval(3, 2)
    with pytest.raises(ValueError, match="confidence"):
        wilson_interval(1, 2, confidence=1.5)
    with pytest.raises(ValueError, match="not bool"):
        wilson_interval(True, 2)


def test_rate_formats_like_the_paper():
    assert str(rate(26, 30)) == "26/30 (.87) [.70, .95]"
    assert str(rate(30, 30)) == "30/30 (1.00) [.89, 1.00]"


def test_point_spread_and_consistency():
    sd, mx = point_spread(np.array([[0.0, 0, 0], [0.002, 0, 0]]))
    assert sd == pytest.approx(0.001) and mx == pytest.approx(0.001)
    pts = np.random.default_rng(0).normal(scale=0.004, size=(20000, 3))
    sd, _ = point_spread(pts)
    assert sd == pytest.approx(0.004 * math.sqrt(3), rel=0.02)
    c = consistency([np.zeros((5, 3)), np.array([[0, 0, 0], [0, 0, 0.01]]), np.zeros((1, 3))])
    assert c["n"] == 2 and c["sd_mean_m"] == pytest.approx(0.0025) and c["max_dev_m"] == pytest.approx(0.005)
    with pytest.raises(ValueError, match=r"\(F, 3\)"):
        point_spread(np.zeros((4, 2)))


def test_clutter_rates_reproduce_table_iii():
    r = clutter_rates(175, 146, 127)
    assert r["detection_recall"].value == pytest.approx(0.834, abs=5e-4)
    assert r["conditional_success"].value == pytest.approx(0.870, abs=5e-4)
    assert r["retrieval"].value == pytest.approx(0.726, abs=5e-4)
    with pytest.raises(ValueError, match="grasped <= detected"):
        clutter_rates(10, 5, 6)


# ---------------------------------------------------------------- wrench


def test_hold_force_is_pressure_times_area():
    p = VacuumParams()
    assert p.hold_force_n == pytest.approx(60e3 * math.pi * 0.0075 ** 2)
    assert VacuumParams(vacuum_kpa=80).hold_force_n > p.hold_force_n
    with pytest.raises(ValueError, match="vacuum_kpa"):
        VacuumParams(vacuum_kpa=120)
    with pytest.raises(ValueError, match="VacuumParams.friction_coeff must be a positive finite number"):
        VacuumParams(friction_coeff=0.0)


def test_heavy_carton_far_off_centre_peels_but_holds_at_its_centre():
    com = np.array([0.0, 0.0, 0.03])
    heavy = 0.30  # a 1 l carton with ~270 ml left
    at_centre = check_hold(np.array([0.0, 0.0, 0.064]), DOWN, com, heavy)
    far = check_hold(np.array([0.07, 0.0, 0.064]), DOWN, com, heavy)
    assert at_centre.holds and at_centre.reason is None
    assert not far.holds and far.reason == "peel"
    assert far.offset_m == pytest.approx(0.07)
    empty_far = check_hold(np.array([0.07, 0.0, 0.064]), DOWN, com, 0.03)
    assert empty_far.holds  # an empty carton is light enough anywhere


def test_too_heavy_fails_on_weight_and_tilted_cup_on_shear():
    com = np.zeros(3)
    assert check_hold(com, DOWN, com, 1.2).reason == "weight"
    tilted = np.array([np.sin(np.radians(45)), 0, -np.cos(np.radians(45))])
    assert check_hold(com, tilted, com, 0.4).reason == "shear"
    assert check_hold(com, tilted, com, 0.05).holds
    with pytest.raises(ValueError, match="mass_kg"):
        check_hold(com, DOWN, com, 0.0)


# ---------------------------------------------------------------- seal (Open3D ray casts)


@pytest.fixture(scope="module")
def o3d():
    return pytest.importorskip("open3d")


def _belt():
    from geosuction.synth import Mesh

    s = 1.0
    v = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], float)
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), np.zeros((4, 3)), closed=False)


def _box(size=(0.2, 0.1, 0.05)):
    """A box on the belt, top face at z = size[2], x in +-0.1, y in +-0.05."""
    from geosuction.synth import Mesh
    from geosuction.synth.mesh import box_grid

    v, t = box_grid(size, 0.004)
    return Mesh(v, t, np.zeros_like(v))


def _caster(*meshes):
    from geosuction.synth import MeshRaycaster

    return MeshRaycaster([_belt(), *meshes])


def _seal(caster, point, approach=DOWN, **kw):
    from geosuction.evaluate.seal import evaluate_seal

    return evaluate_seal(caster, np.asarray(point, float), np.asarray(approach, float), target_index=1, **kw)


def test_seal_at_the_centre_of_a_flat_face(o3d):
    r = _seal(_caster(_box()), [0, 0, 0.05])
    assert r.sealed and r.reason is None
    assert r.max_deviation_m < 1e-6 and r.tilt_rad < 1e-6
    np.testing.assert_allclose(r.contact_m, [0, 0, 0.05], atol=1e-6)
    # the grasp point's depth does not matter, only the cup axis
    assert _seal(_caster(_box()), [0.01, 0.01, 0.058]).sealed


def test_no_seal_on_an_edge_or_a_corner(o3d):
    c = _caster(_box())
    assert _seal(c, [0.1 - 0.009, 0, 0.05]).sealed  # lip 1.5 mm inside the edge
    edge = _seal(c, [0.1 - 0.004, 0, 0.05])  # lip hangs over the edge
    assert not edge.sealed and edge.reason == "ring_off_object"
    corner = _seal(c, [0.1, 0.05, 0.05])
    assert not corner.sealed and corner.reason in ("ring_off_object", "ring_on_other_object")


def test_no_seal_across_a_sharp_fold_but_a_mild_crease_is_compliant(o3d):
    from geosuction.synth.cartons import _fold

    box = _box()
    point = np.array([0.0, 0.0, 0.05])

    def folded(angle_deg):
        v = _fold(box.vertices, point, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]),
                  np.radians(angle_deg), 0.001)
        return box.with_vertices(v)

    sharp = _seal(_caster(folded(50)), point)
    assert not sharp.sealed and sharp.reason in ("ring_deviation", "perimeter_strain", "tilt")
    mild = _seal(_caster(folded(4)), point)
    assert mild.sealed and mild.max_deviation_m > 1e-5


def test_no_seal_over_a_hole(o3d):
    box = _box()
    centre = box.vertices[box.triangles].mean(axis=1)
    top = np.isclose(centre[:, 2], 0.05)

    def holed(radius):
        d = np.linalg.norm(centre[:, :2] - [0.03, 0.0], axis=1)
        keep = ~(top & (d < radius))
        return type(box)(box.vertices, box.triangles[keep], box.colors, closed=False)

    small = _seal(_caster(holed(0.004)), [0.03, 0, 0.05])  # inside the lip: leaks
    assert not small.sealed and small.reason == "inner_leak"
    big = _seal(_caster(holed(0.012)), [0.03, 0, 0.05])  # the lip falls in
    assert not big.sealed and big.reason in ("back_face", "ring_deviation", "ring_off_object")


def test_tilt_tolerance(o3d):
    from geosuction.synth.mesh import rotation_about

    box = _box((0.2, 0.2, 0.05))
    for angle, ok in ((15, True), (40, False)):
        T = np.eye(4)
        T[:3, :3] = rotation_about([0, 1.0, 0], np.radians(angle))
        T[2, 3] = 0.2
        tilted = box.transformed(T)
        top = T[:3, :3] @ [0, 0, 0.05] + T[:3, 3]
        r = _seal(_caster(tilted), top)
        assert r.sealed is ok, (angle, r.reason)
        assert math.degrees(r.tilt_rad) == pytest.approx(angle, abs=0.5)
        if not ok:
            assert r.reason == "tilt"
        assert r.to_dict()["tilt_deg"] == pytest.approx(angle, abs=0.5)


@pytest.mark.parametrize("approach", [[0, 0, -1.0], [1.0, 0, 0], [0.3, -0.2, -0.9], [0.95, 0.1, 0.3]])
def test_ring_directions_are_an_evenly_spaced_unit_circle_around_the_approach(approach):
    from geosuction.evaluate.seal import ring_directions

    a = np.asarray(approach) / np.linalg.norm(approach)
    d = ring_directions(3.0 * np.asarray(approach), 32)  # any length of approach
    assert d.shape == (32, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(d @ a, 0.0, atol=1e-12)
    # consecutive samples 360/32 degrees apart, all turning the same way about the approach
    cos_step = np.einsum("ij,ij->i", d, np.roll(d, -1, axis=0))
    np.testing.assert_allclose(cos_step, math.cos(2 * math.pi / 32), atol=1e-12)
    turn = np.cross(d, np.roll(d, -1, axis=0)) @ a
    assert np.all(turn > 0) or np.all(turn < 0)
    np.testing.assert_allclose(d.sum(axis=0), 0.0, atol=1e-12)


def test_ring_on_another_object_is_not_the_target(o3d):
    r = _seal(_caster(_box()), [0.3, 0.3, 0.0])
    assert not r.sealed and r.reason == "ring_on_other_object" and r.object_index == 0


def test_seal_validates_its_input(o3d):
    from geosuction.evaluate.seal import SealParams

    with pytest.raises(ValueError, match="approach"):
        _seal(_caster(_box()), [0, 0, 0.05], approach=[0, 0, 0])
    with pytest.raises(ValueError, match="SealParams.n_ring must be >= 6, got 3"):
        SealParams(n_ring=3)
    with pytest.raises(TypeError, match="SealParams.n_inner must be an integer"):
        SealParams(n_inner=1.5)
    with pytest.raises(ValueError, match="SealParams.max_tilt_rad must be a positive finite number"):
        SealParams(max_tilt_rad=float("nan"))


def _scene_with_box(mass_kg: float):
    from geosuction.synth import Scene, SceneObject, camera_pose, d455_intrinsics
    from geosuction.synth.cartons import CartonSpec

    box = _box()
    spec = CartonSpec("brick", 1, 1000.0, (0.2, 0.1, 0.05), mass_kg)
    return Scene((SceneObject(box, spec, box.volume_and_centroid()[1]),), camera_pose(0.7),
                 d455_intrinsics(424, 240))


def _grasp_at(scene, point_world):
    from geosuction import Grasp
    from geosuction.pose import grasp_pose

    w2c = np.linalg.inv(scene.cam2world)
    p = w2c[:3, :3] @ point_world + w2c[:3, 3]
    a = w2c[:3, :3] @ DOWN
    return Grasp((0, 0), p, -a, a, grasp_pose(p, a), 0.9, 0.9, 0.0, "test")


def test_judge_reproduces_seal_formed_but_broke_during_lift(o3d):
    from geosuction.evaluate import judge_grasp
    from geosuction.synth import MeshRaycaster

    heavy = _scene_with_box(0.30)
    caster = MeshRaycaster(heavy.meshes())
    centre = judge_grasp(heavy, caster, _grasp_at(heavy, np.array([0.0, 0, 0.05])), 0)
    off = judge_grasp(heavy, caster, _grasp_at(heavy, np.array([0.08, 0, 0.05])), 0)
    assert centre["success"] and centre["seal"]["sealed"]
    assert not off["success"] and off["seal"]["sealed"] and off["failure"] == "lift:peel"
    assert off["offset_mm"] == pytest.approx(80, abs=0.5)
    light = _scene_with_box(0.03)
    assert judge_grasp(light, MeshRaycaster(light.meshes()), _grasp_at(light, np.array([0.08, 0, 0.05])), 0)["success"]
    edge = judge_grasp(light, caster, _grasp_at(light, np.array([0.099, 0, 0.05])), 0)
    assert edge["failure"] == "seal:ring_off_object"
    assert judge_grasp(light, caster, None, 0)["failure"] == "no_grasp"


def test_offline_detection_matches_the_example_cartons(o3d):
    from geosuction import read_frame
    from geosuction.evaluate import detect

    frame = read_frame(EXAMPLE)
    with np.load(EXAMPLE) as d:
        instance = d["gt_instance"]
        kinds = d["gt_kinds"]
    n = len(kinds)
    truth = {"instance": instance, "is_carton": np.isin(kinds, ["brick", "gable"]),
             "visible_px": np.bincount(instance[instance >= 0].ravel(), minlength=n)}
    gt, _info_gt = detect(frame, truth, "gt")
    assert [j for _m, j in gt] == list(np.flatnonzero(truth["is_carton"]))
    off, info = detect(frame, truth, "offline", rng=0)
    assert len(off) >= 3 and info["n_segments"] >= len(off)
    for m, j in off:
        inter = (m & (instance == j)).sum()
        assert inter / (m | (instance == j)).sum() >= 0.5


# ---------------------------------------------------------------- SuctionNet export


def test_plane_noise_of_a_synthetic_frame_matches_the_sensor_formula(o3d):
    from geosuction.evaluate.stats import plane_noise_rms
    from geosuction.synth import compose_scene, d455_intrinsics, render_scene
    from geosuction.synth.camera import DepthNoiseModel, axial_sigma_m

    scene = compose_scene(1, 0, intrinsics=d455_intrinsics(424, 240), camera_height_m=0.8, max_tilt_deg=0, rng=1)
    frame, _ = render_scene(scene, rng=1)
    out = plane_noise_rms(frame)
    expected = float(axial_sigma_m(out["depth_m"], frame.intrinsics.f_px, DepthNoiseModel()))
    # the local RMS sees the white half of the noise fully and the correlated half partly;
    # quantisation adds ~0.29 mm
    assert 0.6 * expected < out["rms_m"] < 1.3 * np.hypot(expected, 0.001 / np.sqrt(12))
    assert out["depth_m"] == pytest.approx(0.8, abs=0.01)
    with pytest.raises(ValueError, match="window_px"):
        plane_noise_rms(frame, window_px=4)


@pytest.mark.realdata
def test_real_d435_plane_noise_is_of_the_formulas_order():
    """The sensor model's constants against a real RealSense D435 frame (ClearGrasp)."""
    from geosuction import read_frame
    from geosuction.evaluate.stats import plane_noise_rms
    from geosuction.synth.camera import DepthNoiseModel, axial_sigma_m

    from .conftest import REALDATA_REASON, realdata_dir

    d = realdata_dir()
    path = None if d is None else d / "cleargrasp_d435_080_opaque.npz"
    if path is None or not path.is_file():
        pytest.skip(REALDATA_REASON)
    frame = read_frame(path)
    out = plane_noise_rms(frame)
    d435 = DepthNoiseModel(baseline_m=0.050)  # D435: 50 mm baseline, same subpixel figure
    expected = float(axial_sigma_m(out["depth_m"], frame.intrinsics.f_px, d435))
    assert 0.5 * expected < out["rms_m"] < 2.0 * expected
