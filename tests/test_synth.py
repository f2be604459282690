"""geosuction.synth: carton meshes, the D455-like camera model, scenes and the example file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from geosuction import read_frame
from geosuction.synth import cartons
from geosuction.synth import mesh as meshmod
from geosuction.synth.camera import (
    DepthNoiseModel,
    apply_depth_noise,
    axial_sigma_m,
    d435_intrinsics,
    d455_intrinsics,
)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "data" / "cartons_848x480.npz"


def _edge_counts(tris: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return counts


# ---------------------------------------------------------------- meshes (numpy only)


def test_box_grid_is_watertight_and_outward():
    v, t = meshmod.box_grid((0.1, 0.06, 0.2), 0.01)
    assert np.all(_edge_counts(t) == 2)
    m = meshmod.Mesh(v, t, np.zeros_like(v))
    vol, c = m.volume_and_centroid()
    assert vol == pytest.approx(0.1 * 0.06 * 0.2, rel=1e-9)
    np.testing.assert_allclose(c, [0, 0, 0.1], atol=1e-12)


@pytest.mark.parametrize("level", [1, 2, 3])
def test_make_carton_is_deterministic_per_seed(level):
    a, sa = cartons.make_carton(level, rng=123)
    b, sb = cartons.make_carton(level, rng=123)
    c, _ = cartons.make_carton(level, rng=124)
    assert sa == sb
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)


def test_level1_carton_has_its_nominal_size_and_volume():
    m, spec = cartons.make_carton(1, kind="brick", volume_ml=1000, rng=0)
    ext = m.vertices.max(0) - m.vertices.min(0)
    np.testing.assert_allclose(ext, spec.size_m, atol=1e-9)
    vol, _ = m.volume_and_centroid()
    assert vol * 1e6 == pytest.approx(95 * 64 * 195 / 1000, rel=1e-6)
    assert np.all(_edge_counts(m.triangles) == 2)
    assert 0.025 <= spec.mass_kg - spec.liquid_kg <= 0.04


def _deviation_from_box_mm(level: int, seed: int) -> float:
    """RMS distance (mm) of a deformed carton's vertices from the undeformed ones."""
    rng = np.random.default_rng(seed)
    m1, _ = cartons.make_carton(1, kind="brick", volume_ml=1000, rng=np.random.default_rng(seed))
    m, _ = cartons.make_carton(level, kind="brick", volume_ml=1000, rng=rng)
    return float(1e3 * np.sqrt(np.mean(np.sum((m.vertices - m1.vertices) ** 2, axis=1))))


def test_deformation_grows_with_level():
    dev2 = np.median([_deviation_from_box_mm(2, s) for s in range(5)])
    dev3 = np.median([_deviation_from_box_mm(3, s) for s in range(5)])
    assert 0.5 < dev2 < dev3
    assert dev3 > 8.0  # heavily crushed: centimetre-scale changes


def test_level3_carton_is_flattened():
    vols = []
    for s in range(5):
        m, _spec = cartons.make_carton(3, kind="brick", volume_ml=1000, rng=s)
        vols.append(m.volume_and_centroid()[0])
    assert np.median(vols) < 0.9 * 95 * 64 * 195e-9


@pytest.mark.parametrize("kind", cartons.DISTRACTOR_KINDS)
def test_distractors_are_valid_and_outward(kind):
    m, spec = cartons.make_distractor(kind, rng=3)
    assert spec.kind == kind and not spec.is_carton and spec.level == 0
    assert m.vertices.shape[1] == 3 and np.isfinite(m.vertices).all()
    if m.closed:
        assert m.volume_and_centroid()[0] > 0  # outward orientation
    else:  # film: a height field with normals up
        assert np.mean(m.triangle_normals[:, 2]) > 0.5


def test_rest_on_conveyor_puts_the_lowest_point_on_the_belt():
    m, spec = cartons.make_carton(2, rng=5)
    moved, T = cartons.rest_on_conveyor(m, spec, rng=5)
    assert moved.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("axis, angle, x_to", [
    ([0, 0, 1.0], np.pi / 2, [0, 1.0, 0]),     # x -> y about z
    ([0, 0, 5.0], -np.pi / 2, [0, -1.0, 0]),   # the axis is normalised; negative angles turn back
    ([1.0, 1.0, 1.0], 2 * np.pi / 3, [0, 1.0, 0]),  # 120 deg about the diagonal cycles x -> y -> z
    ([0, 1.0, 0], np.pi, [-1.0, 0, 0]),
])
def test_rotation_about_known_rotations(axis, angle, x_to):
    R = meshmod.rotation_about(axis, angle)
    np.testing.assert_allclose(R @ [1.0, 0, 0], x_to, atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    k = np.asarray(axis) / np.linalg.norm(axis)
    np.testing.assert_allclose(R @ k, k, atol=1e-12)  # the axis is fixed
    batch = meshmod.rotation_about(axis, np.array([[0.0, angle], [angle, 0.0]]))
    assert batch.shape == (2, 2, 3, 3)
    np.testing.assert_allclose(batch[0, 1], R, atol=1e-12)
    np.testing.assert_allclose(batch[0, 0], np.eye(3), atol=1e-12)


def test_bad_arguments_raise_value_errors():
    with pytest.raises(ValueError, match="level"):
        cartons.make_carton(4)
    with pytest.raises(ValueError, match="kind"):
        cartons.make_carton(1, kind="can")
    with pytest.raises(ValueError, match="volume_ml"):
        cartons.make_carton(1, kind="gable", volume_ml=200)
    with pytest.raises(ValueError, match="distractor kind"):
        cartons.make_distractor("tyre")


# ---------------------------------------------------------------- sensor model (numpy only)


def test_d455_intrinsics_follow_the_field_of_view():
    k = d455_intrinsics(848, 480)
    assert 2 * np.degrees(np.arctan(424 / k.fx)) == pytest.approx(87.0)
    assert (k.width, k.height) == (848, 480)
    assert d455_intrinsics(1280, 720).fx == pytest.approx(k.fx * 1280 / 848)


def test_d435_intrinsics_and_noise_model():
    from geosuction.synth.camera import d435_intrinsics

    k = d435_intrinsics()
    assert (k.width, k.height) == (1280, 720)
    assert 2 * np.degrees(np.arctan(640 / k.fx)) == pytest.approx(69.4)
    assert 910 < k.fx < 930  # the real aligned D435 frames have f = 913-921 px
    m = DepthNoiseModel.d435()
    assert (m.name, m.baseline_m, m.min_depth_m, m.depth_unit_m) == ("D435", 0.05, 0.28, 0.001)
    # at 0.45 m the axial noise is below the 1 mm quantisation step
    assert float(axial_sigma_m(0.45, k.f_px, m)) == pytest.approx(0.45 ** 2 * 0.08 / (k.fx * 0.05))
    assert float(axial_sigma_m(0.45, k.f_px, m)) < 0.0005


def test_axial_noise_matches_the_stereo_formula_and_quantisation():
    K = d455_intrinsics(320, 240)
    z = np.full((240, 320), 0.8, np.float32)
    model = DepthNoiseModel(stereo_shadow=False, flying_prob=0.0)
    out = apply_depth_noise(z, np.ones_like(z), np.zeros(z.shape, bool), K, model, rng=0)
    expected = float(axial_sigma_m(0.8, K.f_px, model))
    # quantisation to 1 mm adds ~0.29 mm (uniform) in quadrature
    measured = float(out.std())
    assert measured == pytest.approx(np.hypot(expected, 0.001 / np.sqrt(12)), rel=0.15)
    np.testing.assert_allclose(out / 0.001, np.round(out / 0.001), atol=1e-3)
    noise_far = apply_depth_noise(z * 1.5, np.ones_like(z), np.zeros(z.shape, bool), K, model, rng=0).std()
    assert noise_far > 1.8 * measured  # grows ~ with z^2


def test_clean_model_leaves_depth_untouched():
    K = d455_intrinsics(64, 48)
    z = np.linspace(0.5, 0.9, 64 * 48, dtype=np.float32).reshape(48, 64)
    out = apply_depth_noise(z, np.ones_like(z), np.ones(z.shape, bool), K, DepthNoiseModel.clean(), rng=0)
    np.testing.assert_array_equal(out, z)


def test_holes_at_grazing_angles_and_on_specular_surfaces():
    K = d455_intrinsics(200, 100)
    z = np.full((100, 200), 0.7, np.float32)
    cos = np.ones_like(z)
    cos[:, :50] = np.cos(np.radians(88))  # grazing
    drop = np.zeros(z.shape, bool)
    drop[:, 100:] = True  # specular half
    out = apply_depth_noise(z, cos, drop, K, DepthNoiseModel(stereo_shadow=False), rng=1)
    assert (out[:, :50] == 0).mean() > 0.99
    assert 0.2 < (out[:, 100:] == 0).mean() < 0.5
    assert (out[:, 50:100] == 0).mean() < 0.01


def test_stereo_shadow_lies_left_of_a_raised_object():
    K = d455_intrinsics(200, 100)
    z = np.full((100, 200), 0.8, np.float32)
    z[30:70, 100:140] = 0.6  # a box 20 cm high
    model = DepthNoiseModel(subpixel_px=0.0, depth_unit_m=0.0, flying_prob=0.0)
    out = apply_depth_noise(z, np.ones_like(z), np.zeros(z.shape, bool), K, model, rng=0)
    width = K.fx * model.baseline_m * (1 / 0.6 - 1 / 0.8)
    left = out[30:70, 100 - int(width) + 1:100]
    right = out[30:70, 141:150]
    assert np.all(left == 0) and np.all(right > 0)
    assert np.all(out[30:70, 100:140] == pytest.approx(0.6))


# ---------------------------------------------------------------- rendering (Open3D)


@pytest.fixture(scope="module")
def o3d():
    return pytest.importorskip("open3d")


def test_importing_geosuction_or_synth_does_not_import_open3d():
    code = ("import sys, geosuction, geosuction.synth, geosuction.evaluate; "
            "print(any(m.split('.')[0] in ('open3d', 'matplotlib') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_missing_open3d_raises_a_helpful_import_error():
    # Without the sim extra the import itself fails politely (geosuction.synth._require).
    code = ("import sys; sys.modules['open3d'] = None\n"
            "try:\n    from geosuction.synth import render_scene, compose_scene\n"
            "    render_scene(compose_scene(1, rng=0))\n"
            "except ImportError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pip install 'geosuction[sim]'" in out.stdout


def test_render_flat_carton_gives_the_analytic_depth(o3d):
    from geosuction.synth import Scene, SceneObject, camera_pose, render_clean

    m, spec = cartons.make_carton(1, kind="brick", volume_ml=1000, rng=0)
    R = meshmod.rotation_about([1.0, 0, 0], np.pi / 2)  # lying on a large face: 64 mm high
    T = np.eye(4)
    T[:3, :3] = R
    m = m.transformed(T)
    T2 = np.eye(4)
    lo, hi = m.vertices.min(0), m.vertices.max(0)
    T2[:3, 3] = [-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]]
    m = m.transformed(T2)
    K = d455_intrinsics(424, 240)
    scene = Scene((SceneObject(m, spec, m.volume_and_centroid()[1]),), camera_pose(0.7), K)
    clean = render_clean(scene)
    centre = clean.depth_m[115:125, 207:217]
    np.testing.assert_allclose(centre, 0.7 - 0.064, atol=1e-5)
    assert np.all(clean.index[115:125, 207:217] == 1)
    assert clean.index[5, 5] == 0  # the belt
    np.testing.assert_allclose(clean.depth_m[5, 5], 0.7, atol=1e-5)


def test_scene_render_is_deterministic_and_valid(o3d):
    from geosuction.synth import compose_scene, render_scene

    s1 = compose_scene(3, 2, rng=11)
    s2 = compose_scene(3, 2, rng=11)
    f1, t1 = render_scene(s1, rng=5)
    f2, _t2 = render_scene(s2, rng=5)
    np.testing.assert_array_equal(f1.depth_m, f2.depth_m)
    np.testing.assert_array_equal(f1.rgb, f2.rgb)
    f3, _ = render_scene(compose_scene(3, 2, rng=12), rng=5)
    assert not np.array_equal(f1.depth_m, f3.depth_m)
    assert f1.rgb.dtype == np.uint8 and f1.depth_m.dtype == np.float32
    assert f1.masks.dtype == bool and f1.masks.shape[1:] == f1.shape
    assert f1.labels == ("carton",) * f1.n_objects
    assert 0.8 < f1.valid.mean() < 1.0  # noise model leaves holes, but few
    for mask, j in zip(f1.masks, t1["mask_object"]):
        assert t1["is_carton"][j]
        np.testing.assert_array_equal(mask, t1["instance"] == j)
    # the ground-truth centres of mass project into their objects' masks
    K = f1.intrinsics
    for mask, j in zip(f1.masks, t1["mask_object"]):
        c = t1["com_cam_m"][j]
        u, v = K.fx * c[0] / c[2] + K.cx, K.fy * c[1] / c[2] + K.cy
        ys, xs = np.nonzero(mask)
        assert xs.min() - 5 <= u <= xs.max() + 5 and ys.min() - 5 <= v <= ys.max() + 5
    np.testing.assert_allclose(f1.cam2base, s1.cam2world)


def test_valid_depth_is_close_to_the_clean_depth(o3d):
    from geosuction.synth import compose_scene, render_scene

    f, t = render_scene(compose_scene(2, 1, rng=2), rng=2)
    ok = f.valid & (t["depth_clean"] > 0)
    err = np.abs(f.depth_m[ok] - t["depth_clean"][ok])
    assert np.median(err) < 0.002  # millimetre-level noise
    assert np.mean(err > 0.01) < 0.02  # flying pixels are rare


def test_compose_scene_respects_counts_and_validates(o3d):
    from geosuction.synth import compose_scene

    s = compose_scene(6, 3, levels=(1, 1, 2, 2, 3, 3), rng=1)
    placed = sorted(int(o.spec.level) for o in s.objects if o.is_carton)
    n_distractors = sum(not o.is_carton for o in s.objects)
    assert len(placed) + n_distractors + s.meta["n_skipped_no_room"] == 9
    remaining = [1, 1, 2, 2, 3, 3]
    for lv in placed:
        remaining.remove(lv)  # the placed levels are among the requested ones
    with pytest.raises(ValueError, match="levels"):
        compose_scene(2, levels=(1,), rng=0)
    with pytest.raises(ValueError, match="n_cartons"):
        compose_scene(-1, rng=0)


def test_example_file_is_small_valid_and_reproducible(o3d):
    assert EXAMPLE.is_file(), "examples/data/cartons_848x480.npz is committed"
    assert EXAMPLE.stat().st_size < 1.5e6
    frame = read_frame(EXAMPLE)
    assert frame.shape == (480, 848) and frame.n_objects == 4
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import make_example_scene
    finally:
        sys.path.pop(0)
    again, extra = make_example_scene.make()
    # Same seed, same scene. Allow for float-level differences of another
    # Open3D/Embree build: a depth may round to the next millimetre, a mask
    # edge pixel may flip; nothing more.
    differ = np.abs(again.depth_m - frame.depth_m) > 0.0015
    assert differ.mean() < 1e-3
    assert (again.masks != frame.masks).sum() <= 20
    with np.load(EXAMPLE) as data:
        assert (data["gt_instance"] != extra["gt_instance"]).sum() <= 20
        assert list(data["gt_levels"][data["gt_mask_object"]]) == [1, 2, 3, 2]
        np.testing.assert_allclose(data["gt_mass_kg"], extra["gt_mass_kg"])


# ---------------------------------------------------------------- mask errors (numpy only)


def _blob_mask(shape=(60, 80)):
    m = np.zeros(shape, bool)
    m[20:40, 25:55] = True
    m[15:20, 35:45] = True  # a bump, so the mask is not a plain rectangle
    return m


@pytest.mark.parametrize("px", [1, 2, 3, 4])
def test_dilate_and_erode_move_the_boundary_by_px(px):
    from scipy.ndimage import distance_transform_edt

    from geosuction.synth.mask_errors import dilate_mask, erode_mask

    truth = _blob_mask()
    before = truth.copy()
    out_dist = distance_transform_edt(~truth)  # distance of each outside pixel to the mask
    in_dist = distance_transform_edt(truth)  # distance of each inside pixel to the outside
    grown = dilate_mask(truth, px)
    assert np.all(grown >= truth) and grown.sum() > truth.sum()  # dilated contains the truth
    np.testing.assert_array_equal(grown, out_dist <= px)  # exactly the pixels within px
    shrunk = erode_mask(truth, px)
    assert np.all(shrunk <= truth) and shrunk.sum() < truth.sum()  # eroded inside the truth
    np.testing.assert_array_equal(shrunk, in_dist > px)  # exactly those farther than px from outside
    np.testing.assert_array_equal(truth, before)  # the input is not modified


@pytest.mark.parametrize("shift", [(3, -2), (-4, 0), (0, 1), (2, 2)])
def test_jitter_shifts_by_the_stated_pixels(shift):
    from geosuction.synth.mask_errors import jitter_mask

    truth = _blob_mask()
    du, dv = shift
    out = jitter_mask(truth, shift)
    rows, cols = np.nonzero(truth)
    expected = np.zeros_like(truth)
    expected[rows + dv, cols + du] = True  # the blob is well inside the image
    np.testing.assert_array_equal(out, expected)
    r2, c2 = np.nonzero(out)
    assert (c2.mean() - cols.mean(), r2.mean() - rows.mean()) == pytest.approx((du, dv))
    edge = jitter_mask(truth, (60, 0))  # shifted past the right border: empty
    assert not edge.any()


def test_bleed_adds_only_the_neighbour_near_the_mask():
    from geosuction.synth.mask_errors import bleed_mask, random_mask_error

    truth = _blob_mask()
    instance = np.full(truth.shape, -1)
    instance[truth] = 0
    instance[20:40, 55:75] = 1  # a neighbour touching the right side
    instance[45:55, 25:55] = 2  # another 5 px below
    out = bleed_mask(truth, instance == 1, 6)
    added = out & ~truth
    assert np.all(out >= truth) and added.any()
    assert np.all(instance[added] == 1)
    cols = np.nonzero(added)[1]
    assert cols.min() == 55 and cols.max() == 60  # within 6 px of the mask's right edge (col 54)
    # the drawn error picks the neighbour with the most pixels within reach
    for seed in range(40):
        m, info = random_mask_error(truth, instance, 0, kinds=("bleed",), rng=seed)
        assert info["kind"] == "bleed" and 3 <= info["px"] <= 10 and info["neighbour"] in (1, 2)
        assert set(np.unique(instance[m & ~truth])) <= {info["neighbour"]}
        assert info["added_px"] == int((m & ~truth).sum()) and info["removed_px"] == 0


def test_random_mask_error_draws_every_kind_with_its_stated_size():
    from geosuction.synth.mask_errors import MASK_ERRORS, random_mask_error

    truth = _blob_mask()
    instance = np.where(truth, 0, -1)
    seen = set()
    for seed in range(60):
        m, info = random_mask_error(truth, instance, 0, rng=seed)
        seen.add(info["kind"])
        if info["kind"] in ("dilate", "erode", "jitter"):
            assert 1 <= info["px"] <= 4
        if info["kind"] == "jitter":
            du, dv = info["shift_uv_px"]
            assert abs(np.hypot(du, dv) - info["px"]) <= np.sqrt(0.5) + 1e-9  # rounded to whole pixels
        if info["kind"] == "none":
            np.testing.assert_array_equal(m, truth)
        if info["kind"] == "bleed":  # no neighbour here: nothing bleeds
            assert info["neighbour"] == -1 and info["added_px"] == 0
    assert seen == set(MASK_ERRORS)
    a, _ = random_mask_error(truth, instance, 0, rng=7)
    b, _ = random_mask_error(truth, instance, 0, rng=7)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="kinds"):
        random_mask_error(truth, instance, 0, kinds=("blur",))
    with pytest.raises(ValueError, match="bool"):
        random_mask_error(truth.astype(np.uint8), instance, 0)


# ---------------------------------------------------------------- the field suite's scenes (Open3D)


def test_look_at_pose_puts_the_target_on_the_optical_axis():
    from geosuction.synth import look_at_pose

    target = np.array([0.1, -0.05, 0.04])
    for tilt_deg, azimuth in ((0.0, 0.0), (35.0, 1.0), (50.0, 4.0)):
        T = look_at_pose(target, 0.45, np.radians(tilt_deg), azimuth)
        z = T[:3, 2]
        assert np.degrees(np.arccos(-z[2])) == pytest.approx(tilt_deg, abs=1e-9)
        np.testing.assert_allclose(T[:3, 3] + 0.45 * z, target, atol=1e-12)
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)


def test_field_scenes_are_oblique_close_range_views_within_the_stated_ranges(o3d):
    """Geometry, not meta: the optical axis against the support normal, and a ray cast along it."""
    from geosuction.synth import MeshRaycaster, field_scene
    from geosuction.synth.field import DISTANCE_M, TILT_DEG

    tilts, supports, on_target = [], set(), 0
    n = 24
    for seed in range(n):
        scene = field_scene(1 + seed % 3, rng=seed)
        K = scene.intrinsics
        assert (K.width, K.height) == (1280, 720) and scene.noise.name == "D435"
        R, origin = scene.cam2world[:3, :3], scene.cam2world[:3, 3]
        axis = R[:, 2]
        tilt = np.degrees(np.arccos(np.clip(-axis[2], -1, 1)))  # support normal is world +z
        assert TILT_DEG[0] <= tilt <= TILT_DEG[1]
        tilts.append(tilt)
        hit = MeshRaycaster(scene.meshes()).cast(origin[None], axis[None])
        t, index = float(hit["t_hit"][0]), int(hit["index"][0])
        if index == 1:  # the principal ray meets the target (object 0 is mesh 1)
            on_target += 1
            assert DISTANCE_M[0] - 1e-6 <= t <= DISTANCE_M[1] + 1e-6
        else:  # a neighbour in front of the target: nearer than the target
            assert t <= DISTANCE_M[1] + 1e-6
        # every vertex of the target projects inside the image, in front of the camera
        w2c = np.linalg.inv(scene.cam2world)
        p = scene.objects[0].mesh.vertices @ w2c[:3, :3].T + w2c[:3, 3]
        u, v = K.fx * p[:, 0] / p[:, 2] + K.cx, K.fy * p[:, 1] / p[:, 2] + K.cy
        if scene.meta["in_view"]:
            assert p[:, 2].min() > 0 and u.min() >= 0 and u.max() <= K.width - 1 and v.max() <= K.height - 1
        supports.add(scene.meta["support"])
        assert scene.meta["n_neighbours"] <= 3
    assert on_target >= 0.75 * n
    assert min(tilts) < 15 and max(tilts) > 35  # the range is really covered
    assert supports == {"conveyor", "tabletop"}
    with pytest.raises(ValueError, match="support"):
        field_scene(1, support="floor", rng=0)


def test_field_frame_is_quantised_d435_depth_with_neighbours(o3d):
    from geosuction.synth import field_scene, noisy_frame, render_clean

    scene = field_scene(2, support="tabletop", rng=3)
    frame, truth = noisy_frame(scene, render_clean(scene), carton_masks=False, rng=3)
    assert frame.shape == (720, 1280) and frame.meta["camera"] == "synthetic D435"
    d = frame.depth_m[frame.depth_m > 0]
    np.testing.assert_allclose(d / 0.001, np.round(d / 0.001), atol=1e-3)  # 1 mm steps
    assert d.min() >= 0.28
    assert len(scene.objects) >= 2 and truth["visible_px"][0] >= 100


# ------------------------------------------- see-through and specular objects (issue 18)


#: 4-connected erosion: the ring of pixels with a 4-neighbour outside (the model's 1 px rim).
CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


def _disk_case(shape=(120, 160), radius=40):
    """A transparent disk 0.40 m away in front of a plane at 0.50 m (pure numpy, no render)."""
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    sil = (xx - shape[1] / 2) ** 2 + (yy - shape[0] / 2) ** 2 <= radius ** 2
    front = np.where(sil, 0.40, 0.50).astype(np.float32)
    behind = np.full(shape, 0.50, np.float32)
    return front, behind, np.where(sil, 3, -1), sil


def test_material_model_and_scene_object_validate():
    from geosuction.synth.camera import MaterialModel
    from geosuction.synth.scene import SceneObject

    with pytest.raises(ValueError, match="hole/front/mixed fractions"):
        MaterialModel(hole_fraction=0.7, front_fraction=0.4)
    with pytest.raises(ValueError, match="rim_hole/front/mixed fractions must sum to at most 1"):
        MaterialModel(rim_hole_fraction=0.6, rim_front_fraction=0.6)
    with pytest.raises(ValueError, match=r"MaterialModel.rim_mixed_fraction must be in \[0, 1\], got -0.1"):
        MaterialModel(rim_mixed_fraction=-0.1)
    with pytest.raises(ValueError, match="specular angles"):
        MaterialModel(specular_lobe_deg=20.0, specular_halo_deg=10.0)
    with pytest.raises(ValueError, match=r"MaterialModel.specular_halo_deg must be in \[0, 90\]"):
        MaterialModel(specular_halo_deg=95.0)
    with pytest.raises(ValueError, match="MaterialModel.blob_m must be a positive finite number"):
        MaterialModel(blob_m=0.0)
    with pytest.raises(TypeError, match="MaterialModel.see_through must be true or false"):
        MaterialModel(see_through="yes")
    m, spec = cartons.make_distractor("bottle", rng=0)
    with pytest.raises(ValueError, match="material must be one of"):
        SceneObject(m, spec, np.zeros(3), material="glass")
    assert DepthNoiseModel().materials == MaterialModel()
    assert not DepthNoiseModel.clean().materials.see_through


def test_depth_noise_model_validates_its_fields():
    DepthNoiseModel.clean(), DepthNoiseModel.d435()  # the named models are valid
    with pytest.raises(ValueError, match="DepthNoiseModel.baseline_m must be a positive finite number"):
        DepthNoiseModel(baseline_m=0.0)
    with pytest.raises(ValueError, match=r"DepthNoiseModel.flying_prob must be in \[0, 1\], got 1.5"):
        DepthNoiseModel(flying_prob=1.5)
    with pytest.raises(ValueError, match="min_depth_m must be below max_depth_m"):
        DepthNoiseModel(min_depth_m=7.0)
    with pytest.raises(ValueError, match="grazing_start_deg must be <= grazing_end_deg"):
        DepthNoiseModel(grazing_start_deg=86.0)
    with pytest.raises(ValueError, match="DepthNoiseModel.max_depth_m must be a positive finite number"):
        DepthNoiseModel(max_depth_m=float("inf"))
    with pytest.raises(ValueError, match="DepthNoiseModel.subpixel_px must be finite, got nan"):
        DepthNoiseModel(subpixel_px=float("nan"))
    with pytest.raises(TypeError, match="DepthNoiseModel.subpixel_px must be a number"):
        DepthNoiseModel(subpixel_px="0.1")
    with pytest.raises(TypeError, match="materials must be a MaterialModel"):
        DepthNoiseModel(materials=None)
    assert DepthNoiseModel(depth_unit_m=np.float32(0.002)).depth_unit_m == pytest.approx(0.002)


def test_see_through_depth_splits_the_silhouette_into_the_stated_fractions():
    import cv2

    from geosuction.synth.camera import MaterialModel, see_through_depth

    front, behind, ids, sil = _disk_case()
    K = d455_intrinsics(160, 120)
    model = MaterialModel()
    out = see_through_depth(front, behind, ids, K, model, rng=4)
    np.testing.assert_array_equal(out[~sil], front[~sil])  # only the object changes
    rim = sil & ~cv2.erode(sil.astype(np.uint8), CROSS).astype(bool)  # 1 px ring at 160 wide
    inner = sil & ~rim
    for region, (h, f, m) in ((inner, (model.hole_fraction, model.front_fraction, model.mixed_fraction)),
                              (rim, (model.rim_hole_fraction, model.rim_front_fraction, model.rim_mixed_fraction))):
        d = out[region]
        n = d.size
        assert np.isinf(d).sum() == pytest.approx(h * n, abs=1)
        assert (d == np.float32(0.40)).sum() == pytest.approx(f * n, abs=1)
        assert ((d > 0.40) & (d < 0.50)).sum() == pytest.approx(m * n, abs=2)
        assert (d == np.float32(0.50)).sum() == pytest.approx((1 - h - f - m) * n, abs=2)
    np.testing.assert_array_equal(out, see_through_depth(front, behind, ids, K, model, rng=4))
    assert not np.array_equal(out, see_through_depth(front, behind, ids, K, model, rng=5))
    np.testing.assert_array_equal(see_through_depth(front, behind, ids, K, MaterialModel.off(), rng=4), front)
    # Nothing behind the object: what would be seen through it is a hole.
    out = see_through_depth(front, np.where(sil, np.inf, behind).astype(np.float32), ids, K, model, rng=4)
    assert np.isinf(out[sil]).mean() == pytest.approx(1 - model.front_fraction * inner.sum() / sil.sum()
                                                       - model.rim_front_fraction * rim.sum() / sil.sum(), abs=0.01)


def _bottle_on_a_table(material="transparent", *, tilt_deg=20.0, seed=3):
    from geosuction.synth.field import TABLE_ALBEDOS
    from geosuction.synth.scene import Scene, SceneObject, look_at_pose, support_square

    m, spec = cartons.make_distractor("bottle", rng=seed)
    m, _ = cartons.rest_on_conveyor(m, spec, rng=seed)
    obj = SceneObject(m, spec, m.volume_and_centroid()[1], material=material)
    K = d435_intrinsics(424, 240)
    cam = look_at_pose((0.0, 0.0, 0.02), 0.42, np.radians(tilt_deg), 0.3)
    return Scene((obj,), cam, K, seed, {}, support=support_square(albedo=TABLE_ALBEDOS[0]),
                 noise=DepthNoiseModel.d435())


def _world_points(frame, depth):
    from geosuction.cloud import depth_to_points

    pts, valid = depth_to_points(depth, frame.intrinsics)
    T = frame.cam2base
    return pts @ T[:3, :3].T + T[:3, 3], valid


def test_a_transparent_bottle_shows_the_table_through_it_and_keeps_its_true_surface(o3d):
    from dataclasses import replace

    from geosuction.synth.camera import MaterialModel
    from geosuction.synth.scene import render_scene

    scene = _bottle_on_a_table()
    frame, truth = render_scene(scene, rng=2)
    mask = frame.masks[0]
    assert frame.labels == ("bottle",) and np.array_equal(mask, truth["instance"] == 0)  # the true silhouette
    model = MaterialModel()
    n = mask.sum()
    assert n > 1500
    world, valid = _world_points(frame, frame.depth_m)
    z = frame.depth_m[mask]
    tol = 3 * float(axial_sigma_m(z[z > 0].max(), frame.intrinsics.f_px, scene.noise)) + 0.001
    on_table = valid[mask] & (np.abs(world[..., 2][mask]) < tol)
    through = 1 - model.hole_fraction - model.front_fraction - model.mixed_fraction
    assert on_table.mean() == pytest.approx(through, abs=0.04)  # rim fractions are close to these
    assert (z == 0).mean() == pytest.approx(model.hole_fraction, abs=0.02)
    # The reference depth is the bottle's surface: on its mesh, above the table.
    ref_world, ref_valid = _world_points(frame, frame.depth_ref_m)
    assert ref_valid[mask].all()
    ray = o3d.t.geometry.RaycastingScene()
    ray.add_triangles(o3d.t.geometry.TriangleMesh(o3d.core.Tensor(scene.objects[0].mesh.vertices.astype(np.float32)),
                                                  o3d.core.Tensor(scene.objects[0].mesh.triangles)))
    dist = ray.compute_distance(o3d.core.Tensor(ref_world[mask].astype(np.float32))).numpy()
    assert np.quantile(dist, 0.99) < 2e-4
    np.testing.assert_array_equal(truth["depth_ref"], frame.depth_ref_m)
    # Where the table is seen, the real surface is in front of it: a cup would meet the bottle first.
    gap = (frame.depth_m - frame.depth_ref_m)[mask][on_table]
    assert np.median(gap) > 0.02
    # The ideal sensor sees the bottle itself.
    clean_frame, _ = render_scene(scene, noise=replace(DepthNoiseModel.clean(), min_depth_m=0.1), rng=2)
    np.testing.assert_allclose(clean_frame.depth_m[mask], frame.depth_ref_m[mask], atol=1e-6)


def test_the_rim_of_a_transparent_object_is_mixed_or_invalid(o3d):
    import cv2

    from geosuction.synth.camera import MaterialModel
    from geosuction.synth.scene import render_scene

    scene = _bottle_on_a_table(tilt_deg=10.0, seed=5)
    frame, truth = render_scene(scene, rng=1)
    mask = frame.masks[0]
    rim = mask & ~cv2.erode(mask.astype(np.uint8), CROSS).astype(bool)
    d, ref, behind = frame.depth_m[rim], truth["depth_ref"][rim], truth["depth_behind"][rim]
    model = MaterialModel()
    assert (d == 0).mean() == pytest.approx(model.rim_hole_fraction, abs=0.03)
    tol = 0.003
    mixed = (d > ref + tol) & (d < behind - tol)
    assert mixed.sum() >= 5 and mixed.mean() >= 0.5 * model.rim_mixed_fraction
    assert ((d == 0) | mixed).mean() >= model.rim_hole_fraction + 0.5 * model.rim_mixed_fraction
    # The rest of the rim is mostly the table seen through the bottle's edge ...
    world, valid = _world_points(frame, frame.depth_m)
    on_table = valid[rim] & (np.abs(world[..., 2][rim]) < tol)
    rim_through = 1 - model.rim_hole_fraction - model.rim_front_fraction - model.rim_mixed_fraction
    assert on_table.mean() == pytest.approx(rim_through, abs=0.06)
    # ... which the rim of an opaque bottle of the same shape never shows (grazing holes and flying
    # pixels, but no table).
    f2, _ = render_scene(_bottle_on_a_table("opaque", tilt_deg=10.0, seed=5), rng=1)
    world2, valid2 = _world_points(f2, f2.depth_m)
    assert (valid2[rim] & (np.abs(world2[..., 2][rim]) < tol)).mean() < 0.05


def test_specular_holes_lie_where_the_normal_meets_the_half_vector(o3d):
    from dataclasses import replace

    from geosuction.synth.camera import MaterialModel
    from geosuction.synth.cartons import CartonSpec
    from geosuction.synth.scene import Scene, SceneObject, look_at_pose, render_scene

    top_m = 0.04
    v, t = meshmod.box_grid((0.095, 0.064, top_m), 0.003)
    box = meshmod.Mesh(v, t, np.full(v.shape, 0.7, np.float32))
    spec = CartonSpec("brick", 1, 1000.0, (0.095, 0.064, top_m), 0.03)
    cam = look_at_pose((0.0, 0.0, top_m), 0.45, 0.0)
    light = (0.16, 0.0, top_m + 0.45)  # mirror point on the top at x = 0.08 m
    K = d435_intrinsics(424, 240)
    model = replace(DepthNoiseModel.clean(), materials=MaterialModel())
    scene = Scene((SceneObject(box, spec, np.array([0, 0, top_m / 2]), material="specular"),), cam, K, 0, {},
                  noise=model, light_m=light)
    frame, _ = render_scene(scene, rng=0)
    world, _ = _world_points(frame, frame.depth_ref_m)
    # The top face, 4 mm in from its edges (interpolated normals round the edges over one 3 mm cell).
    top = (frame.masks[0] & (np.abs(world[..., 2] - top_m) < 1e-4) & (np.abs(world[..., 0]) < 0.0475 - 0.004)
           & (np.abs(world[..., 1]) < 0.032 - 0.004))
    # The predicted highlight, from geometry alone: the angle between the face normal (+z) and the
    # half-vector of the directions to the camera and to the light.
    p = world[top]
    to_cam = cam[:3, 3] - p
    to_light = np.asarray(light) - p
    half = to_cam / np.linalg.norm(to_cam, axis=1, keepdims=True) + to_light / np.linalg.norm(to_light, axis=1,
                                                                                                keepdims=True)
    angle = np.degrees(np.arccos(half[:, 2] / np.linalg.norm(half, axis=1)))
    hole = frame.depth_m[top] == 0
    inside, outside = angle < 7.5, angle > 8.5
    assert inside.sum() > 200 and outside.sum() > 200
    assert hole[inside].mean() == pytest.approx(model.materials.specular_hole_prob, abs=0.06)
    assert hole[outside].mean() == 0.0
    noisy = outside & (angle < 15.5)
    err = (frame.depth_m[top] - frame.depth_ref_m[top])
    assert np.std(err[noisy]) == pytest.approx(model.materials.specular_noise_m, rel=0.2)
    assert np.all(err[angle > 16.5] == 0)
    assert np.all(frame.rgb[top][inside] == 255)  # the colour image saturates there too


def test_material_scenes_are_seeded_and_hold_the_fractions_at_scale(o3d):
    from geosuction.synth.camera import MaterialModel
    from geosuction.synth.field import MATERIAL_CASES, TILT_DEG, material_scene, material_suite
    from geosuction.synth.scene import render_scene

    K = d435_intrinsics(320, 240)
    model = MaterialModel()
    cases = set()
    for k, scene in enumerate(material_suite(8, seed=11, intrinsics=K)):
        kind, material = scene.meta["target_kind"], scene.meta["target_material"]
        cases.add((kind, material))
        assert scene.objects[0].material == material and scene.objects[0].spec.kind in (kind, "brick", "gable")
        assert all(o.material == "opaque" for o in scene.objects[1:])
        assert TILT_DEG[0] <= scene.meta["camera_tilt_deg"] <= TILT_DEG[1]
        frame, truth = render_scene(scene, rng=k)
        again, _ = render_scene(material_scene(rng=np.random.default_rng([11, k]), intrinsics=K), rng=k)
        np.testing.assert_array_equal(frame.depth_m, again.depth_m)
        np.testing.assert_array_equal(frame.rgb, again.rgb)
        np.testing.assert_array_equal(frame.masks, again.masks)
        assert 0 in truth["mask_object"] and frame.depth_ref_m is not None
        mask = frame.masks[list(truth["mask_object"]).index(0)]
        if material != "transparent" or mask.sum() < 300:
            continue
        d, behind = frame.depth_m[mask], truth["depth_behind"][mask]
        tol = 3 * axial_sigma_m(behind, K.f_px, scene.noise) + 0.001
        seen_through = (d > 0) & (np.abs(d - behind) < tol)
        assert (d == 0).mean() == pytest.approx(model.hole_fraction, abs=0.03), (k, kind)
        through = 1 - model.hole_fraction - model.front_fraction - model.mixed_fraction
        assert seen_through.mean() == pytest.approx(through, abs=0.06), (k, kind)
    assert len(cases) >= 3 and cases <= set(MATERIAL_CASES)
    other, _ = render_scene(material_scene(rng=np.random.default_rng([12, 0]), intrinsics=K), rng=0)
    assert not np.array_equal(other.depth_m, frame.depth_m)
    with pytest.raises(ValueError, match="no material case"):
        material_scene("carton", "transparent", rng=0)
