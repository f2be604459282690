"""The compiled kernels give the reference (numpy/OpenCV) results; numba stays optional."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import geosuction as gs
from geosuction import Intrinsics, kernels
from geosuction.cloud import depth_to_points
from geosuction.footprint import disk_kernel
from geosuction.moments import local_planes

from .conftest import REALDATA_REASON, realdata_files

numba = pytest.importorskip("numba", reason="numba is not installed: only the reference path runs")


@pytest.fixture
def reference(monkeypatch):
    """A context in which the kernels fall back to the reference implementations."""
    def use_reference():
        monkeypatch.setenv(kernels.ENV, "numpy")
        assert kernels.backend() == "numpy"

    def use_compiled():  # every call compiled, whatever its size
        monkeypatch.setenv(kernels.ENV, "numba")
        assert kernels.backend() == "numba", kernels.failure()
    return use_reference, use_compiled


def _rough_cloud(seed: int, h: int = 60, w: int = 80):
    rng = np.random.default_rng(seed)
    K = Intrinsics(600.0, 600.0, w / 2 - 0.5, h / 2 - 0.5, w, h)
    yy, xx = np.mgrid[0:h, 0:w]
    depth = (0.6 + 0.0004 * xx + 0.01 * np.sin(yy / 7.0) + 0.0005 * rng.standard_normal((h, w)))
    depth = depth.astype(np.float32)
    depth[rng.random((h, w)) < 0.05] = np.nan  # holes inside every window
    depth[20:30, 50:60] = 0.0  # a missing block
    points, valid = depth_to_points(depth, K)
    return points, valid, rng


@pytest.mark.parametrize("radius_px", [1.5, 2.5, 6.3, 11.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_disk_planes_equal_the_filtered_moments(reference, radius_px, seed):
    use_reference, use_compiled = reference
    points, valid, rng = _rough_cloud(seed)
    where = valid & (rng.random(valid.shape) < 0.7)
    disk = disk_kernel(radius_px)
    for min_count in (6, 0.95 * disk.sum()):  # >= 6 points: a unique plane
        use_reference()
        n0, r0, _, ok0 = local_planes(points, valid, disk, where=where, min_count=min_count)
        use_compiled()
        n1, r1, c1, ok1 = local_planes(points, valid, disk, where=where, min_count=min_count)
        assert ok1.any() or not ok0.any()
        np.testing.assert_array_equal(ok0, ok1)
        np.testing.assert_allclose(n1[ok1], n0[ok0], atol=2e-5)  # same sign: both face the camera
        np.testing.assert_allclose(r1[ok1], r0[ok0], rtol=1e-4, atol=1e-9)
        assert np.all(np.isinf(r1[~ok1])) and not n1[~ok1].any()
        # The counts at the solved pixels are those of the disk.
        r, c = np.argwhere(where)[len(np.argwhere(where)) // 2]
        R = disk.shape[0] // 2
        vp = np.pad(valid, R)
        assert c1[r, c] == (vp[r : r + 2 * R + 1, c : c + 2 * R + 1] & (disk > 0)).sum()


def test_a_kernel_that_is_not_row_convex_takes_the_reference_path(reference):
    use_reference, use_compiled = reference
    points, valid, _ = _rough_cloud(2)
    ring = disk_kernel(5.0)
    ring[3:-3, 3:-3] = 0.0  # rows with two runs
    use_reference()
    _, r0, _, ok0 = local_planes(points, valid, ring)
    use_compiled()
    _, r1, _, ok1 = local_planes(points, valid, ring)
    np.testing.assert_array_equal(ok0, ok1)
    np.testing.assert_array_equal(r0, r1)  # the same code ran


@pytest.mark.parametrize("method", ["sobel", "knn", "ransac"])
def test_score_frame_gives_the_reference_grasps(reference, method, box_top_scene):
    use_reference, use_compiled = reference
    use_reference()
    ref = gs.score_frame(box_top_scene, method=method, rng=0)
    use_compiled()
    got = gs.score_frame(box_top_scene, method=method, rng=0)
    for a, b in zip(ref.objects, got.objects):
        assert (a.grasp is None) == (b.grasp is None)
        assert a.grasp.pixel_uv == b.grasp.pixel_uv
        assert b.grasp.score == pytest.approx(a.grasp.score, abs=1e-5)
        np.testing.assert_allclose(b.grasp.approach, a.grasp.approach, atol=1e-5)


def _same_pick_or_a_tie(a, b, map_a, map_b, tol=1e-5):
    """Whether two backends' grasps of one object agree on what is defined.

    The same pixel; or, when the pixels differ, a tie to rounding: each
    backend's score map gives the other's pick the score of its own (within
    ``tol``), with the same fallback flag. Which of two pixels whose scores
    differ by float rounding wins is not defined (it depends on the order of
    the sums, which differs between the backends and between machines).
    """
    if a.pixel_uv == b.pixel_uv:
        return True
    if a.fallback != b.fallback:
        return False
    (ua, va), (ub, vb) = a.pixel_uv, b.pixel_uv
    return (abs(float(map_a[vb, ub]) - a.score) <= tol
            and abs(float(map_b[va, ua]) - b.score) <= tol)


@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
@pytest.mark.parametrize("preset", ["default", "paper"])
@pytest.mark.parametrize("method", ["sobel", "knn", "ransac"])
def test_real_frames_give_the_reference_grasps(reference, method, preset):
    """Every real frame, every object: the same pick, score to 1e-4, both backends.

    "The same pick" is what is defined: the same pixel, or a tie to rounding
    (see :func:`_same_pick_or_a_tie`; issue 22, defect 16: m2t2_real_01
    object 1 under the paper preset, two pixels of score 4.47e-4, picked one
    way here and the other on another machine).
    """
    from geosuction.params import ScoringParams

    params = ScoringParams() if preset == "default" else ScoringParams.paper()
    use_reference, use_compiled = reference
    moved = []
    for path in realdata_files():
        frame = gs.read_frame(path)
        use_reference()
        ref = gs.score_frame(frame, params, method=method, rng=0, workers=1)
        use_compiled()
        got = gs.score_frame(frame, params, method=method, rng=0, workers=1)
        for a, b in zip(ref.objects, got.objects):
            if (a.grasp is None) != (b.grasp is None):
                moved.append((path.stem, a.index, "grasp vs none"))
            elif a.grasp is None:
                continue
            elif abs(a.grasp.score - b.grasp.score) > 1e-4 or not _same_pick_or_a_tie(
                    a.grasp, b.grasp, ref.score_map, got.score_map):
                moved.append((path.stem, a.index, a.grasp.pixel_uv, b.grasp.pixel_uv,
                              a.grasp.score, b.grasp.score))
    assert not moved


def test_a_tie_is_accepted_and_a_real_difference_is_not():
    """The real-frame check's rule on made-up grasps: a tie passes, a better pixel does not."""
    from types import SimpleNamespace as G

    m = np.zeros((4, 4), dtype=np.float32)
    m[1, 2] = m[3, 0] = np.float32(4.47e-4)
    a = G(pixel_uv=(2, 1), score=float(m[1, 2]), fallback=True)
    b = G(pixel_uv=(0, 3), score=float(m[3, 0]), fallback=True)
    assert _same_pick_or_a_tie(a, b, m, m)
    m2 = m.copy()
    m2[3, 0] = 0.5  # the other backend's pick is much better under this map: not a tie
    assert not _same_pick_or_a_tie(a, G(pixel_uv=(0, 3), score=0.5, fallback=True), m2, m2)
    assert not _same_pick_or_a_tie(a, G(pixel_uv=(0, 3), score=a.score, fallback=False), m, m)


def test_import_does_not_import_numba():
    code = ("import sys, geosuction, geosuction.pipeline, geosuction.moments; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_bad_backend_name_is_refused(monkeypatch):
    monkeypatch.setenv(kernels.ENV, "fortran")
    with pytest.raises(ValueError, match="GEOSUCTION_KERNELS must be 'auto', 'numba' or 'numpy'"):
        kernels.backend()


def test_without_numba_the_reference_path_runs(tmp_path):
    """numba unimportable (a platform without its wheel): scoring still works, on numpy."""
    code = ("import sys; sys.modules['numba'] = None\n"
            "import geosuction as gs\n"
            "from geosuction import kernels\n"
            "from tools.analytic import Box, Plane, make_frame\n"
            "f = make_frame([Plane((0, 0, -1.0), 0.6), Box((0.0, 0.0, 0.57), (0.10, 0.08, 0.06))],\n"
            "               gs.Intrinsics(200.0, 200.0, 79.5, 59.5, 160, 120))\n"
            "r = gs.score_frame(f, method='sobel', rng=0)\n"
            "print(kernels.backend(), r.objects[0].grasp is not None, kernels.failure() is not None)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["numpy", "True", "True"]


@pytest.mark.parametrize("policy", ["normal", "cone"])
def test_approach_field_equals_the_reference(reference, policy):
    use_reference, use_compiled = reference
    from geosuction.approach import approach_field

    rng = np.random.default_rng(4)
    n = rng.standard_normal((2000, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n[n[:, 2] > 0] *= -1  # facing the camera
    n[:50] = 0.0  # no normal: the support approach
    a_s = np.array([0.1, 0.3, 0.95])
    a_s /= np.linalg.norm(a_s)
    n[50] = a_s  # exactly opposite the support approach
    use_reference()
    ref = approach_field(n.reshape(40, 50, 3), a_s, policy, cone_rad=np.radians(35))
    use_compiled()
    got = approach_field(n.reshape(40, 50, 3), a_s, policy, cone_rad=np.radians(35))
    assert got.shape == ref.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, ref, atol=1e-6)


@pytest.mark.parametrize("radius_px", [0.5, 3.2, 7.9])
def test_footprint_average_equals_the_reference(reference, radius_px):
    use_reference, use_compiled = reference
    from geosuction.footprint import footprint_average

    rng = np.random.default_rng(5)
    score = rng.random((70, 90)).astype(np.float32)
    score[rng.random(score.shape) < 0.3] = 1.0  # ties at the top
    valid = rng.random(score.shape) < 0.8
    where = rng.random(score.shape) < 0.5
    use_reference()
    avg0, cov0 = footprint_average(score, valid, radius_px)
    use_compiled()
    avg1, cov1 = footprint_average(score, valid, radius_px, where=where)
    np.testing.assert_allclose(avg1[where], avg0[where], atol=2e-6)
    np.testing.assert_allclose(cov1[where], cov0[where], atol=2e-6)
    assert not avg1[~where].any()
    ones = footprint_average(np.ones_like(score), valid, radius_px, where=where)[0]
    assert np.all(ones[where & (cov1 > 0)] == 1.0)  # exact counts: a flat 1 stays 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_support_plane_fit_equals_the_reference(reference, seed):
    use_reference, use_compiled = reference
    from geosuction.scene import fit_support_plane

    rng = np.random.default_rng(seed)
    n = np.array([0.05, -0.6, -0.8])
    n /= np.linalg.norm(n)
    xy = rng.uniform(-0.4, 0.4, (30000, 2))
    z = (0.9 - n[0] * xy[:, 0] - n[1] * xy[:, 1]) / -n[2] * -1.0
    pts = np.column_stack([xy, np.abs(z)]) + 0.002 * rng.standard_normal((30000, 3))
    pts[:8000, 2] -= rng.uniform(0.03, 0.2, 8000)  # objects above the table
    use_reference()
    ref = fit_support_plane(pts, rng=seed)
    use_compiled()
    got = fit_support_plane(pts, rng=seed)
    assert ref is not None and got is not None
    np.testing.assert_allclose(got.normal, ref.normal, atol=1e-9)
    assert got.offset_m == pytest.approx(ref.offset_m, abs=1e-9)
    assert got.inlier_fraction == pytest.approx(ref.inlier_fraction, abs=1e-12)
    assert got.rms_m == pytest.approx(ref.rms_m, rel=1e-9)
    assert got.n_points == ref.n_points
    # No dominant plane: both refuse.
    noise = rng.uniform(-1, 1, (5000, 3)) + [0, 0, 2]
    use_reference()
    assert fit_support_plane(noise, rng=seed) is None
    use_compiled()
    assert fit_support_plane(noise, rng=seed) is None


@pytest.mark.parametrize("side", [3, 7, 15])
def test_square_window_planes_equal_the_box_filtered_moments(reference, side):
    """Square windows (KNN's metric PCA) go to a summed-area table: O(1) in the side."""
    use_reference, use_compiled = reference
    points, valid, rng = _rough_cloud(3)
    where = valid & (rng.random(valid.shape) < 0.6)
    use_reference()
    n0, r0, c0, ok0 = local_planes(points, valid, side, where=where)
    use_compiled()
    n1, r1, c1, ok1 = local_planes(points, valid, side, where=where)
    np.testing.assert_array_equal(ok0, ok1)
    np.testing.assert_allclose(n1[ok1], n0[ok0], atol=2e-5)
    np.testing.assert_allclose(r1[ok1], r0[ok0], rtol=1e-4, atol=1e-9)
    np.testing.assert_array_equal(c1[where], c0[where])  # exact counts


def test_a_numba_that_fails_warns_once_and_the_reference_runs():
    """Installed but broken (a compile error, an incompatible LLVM): one RuntimeWarning naming
    the failure, then the numpy reference, and scoring still works."""
    code = ("import warnings\n"
            "import geosuction.kernels._numba as nb\n"
            "def broken(name):\n"
            "    raise RuntimeError('LLVM says no\\nsecond line')\n"
            "nb.load = broken\n"
            "import geosuction as gs\n"
            "from geosuction import kernels\n"
            "from tools.analytic import Box, Plane, make_frame\n"
            "with warnings.catch_warnings(record=True) as seen:\n"
            "    warnings.simplefilter('always')\n"
            "    first, second = kernels.backend(), kernels.backend()\n"
            "f = make_frame([Plane((0, 0, -1.0), 0.6), Box((0.0, 0.0, 0.57), (0.10, 0.08, 0.06))],\n"
            "               gs.Intrinsics(200.0, 200.0, 79.5, 59.5, 160, 120))\n"
            "r = gs.score_frame(f, method='sobel', rng=0)\n"
            "print(first, second, len(seen), seen[0].category.__name__, r.objects[0].grasp is not None)\n"
            "print(seen[0].message)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    first_line, message = out.stdout.splitlines()[:2]
    assert first_line.split() == ["numpy", "numpy", "1", "RuntimeWarning", "True"]
    assert "RuntimeError: LLVM says no" in message and "numpy reference" in message
    assert "second line" not in message


def test_a_cold_cache_is_announced_before_the_compile(tmp_path, monkeypatch):
    """The first use compiles for seconds: a warning says so before it starts."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not kernels._cache_is_warm()
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "_numba.disk_planes_at-1.py311.nbi").write_bytes(b"")
    assert kernels._cache_is_warm()
    code = ("import logging, geosuction.kernels as k\n"
            "logging.basicConfig(level=logging.WARNING, format='%(name)s: %(message)s')\n"
            "k._cache_is_warm = lambda name='*': False\n"
            "print(k.backend())\n")
    import os

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}  # the warm cache
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=env)
    assert out.stdout.strip() == "numba"
    assert "geosuction.kernels: compiling geosuction's numba kernel cone_approaches: once" in out.stderr


def test_the_choice_follows_the_setting_and_the_size(monkeypatch):
    """One decision: the setting first, then (auto) the work against the break-even size."""
    monkeypatch.delenv(kernels.ENV, raising=False)
    sobel = ("sobel_normals", "spread_at")
    need = kernels.break_even_px(sobel)
    small, big = kernels.choose(1000, sobel), kernels.choose(need, sobel)
    assert (small.backend, big.backend) == ("numpy", "numba")
    assert f"1000 object pixels < {need}" in small.reason and "cost more" in small.reason
    # RANSAC's kernel saves the most per pixel: it pays from a smaller frame.
    assert kernels.break_even_px(("ransac_planes",)) < need < kernels.break_even_px()
    assert kernels.choose().backend == "numba"  # unsized (outside score_frame)
    monkeypatch.setenv(kernels.ENV, "numpy")
    assert kernels.choose(10**9) == kernels.Choice("numpy", "GEOSUCTION_KERNELS=numpy")
    monkeypatch.setenv(kernels.ENV, "numba")
    assert kernels.choose(1).backend == "numba"


def test_a_small_session_loads_nothing_compiled():
    """A frame too small to repay loading runs the references: numba is never imported."""
    code = ("import sys, numpy as np\n"
            "from geosuction import kernels\n"
            "from geosuction.footprint import footprint_average\n"
            "from geosuction.moments import local_planes\n"
            "t = {}\n"
            "with kernels.session(work_px=5000, timings=t) as c:\n"
            "    pts = np.random.default_rng(0).random((40, 50, 3), dtype=np.float32) + [0, 0, 1]\n"
            "    ok = np.ones((40, 50), bool)\n"
            "    local_planes(pts, ok, 5)\n"
            "    footprint_average(pts[..., 0], ok, 3.0)\n"
            "print(c.backend, 'numba' in sys.modules, t['kernels[numpy]'] < 50)\n")
    env = {k: v for k, v in __import__("os").environ.items() if k != kernels.ENV}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=env)
    assert out.stdout.split() == ["numpy", "False", "True"]


def test_a_call_loads_only_the_kernels_it_uses():
    """Per-kernel loading: a footprint average loads disk_average and nothing else."""
    code = ("import numpy as np\n"
            "from geosuction import kernels\n"
            "from geosuction.footprint import footprint_average\n"
            "footprint_average(np.zeros((30, 30), np.float32), np.ones((30, 30), bool), 3.0)\n"
            "print(' '.join(sorted(kernels.load_seconds())))\n")
    env = dict(__import__("os").environ, **{kernels.ENV: "numba"})
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=env)
    assert out.stdout.split() == ["disk_average", "import"]


def test_a_session_books_the_loading_and_threads_in_its_context_see_it(monkeypatch):
    import contextvars
    from concurrent.futures import ThreadPoolExecutor

    monkeypatch.setenv(kernels.ENV, "numba")
    timings = {}
    with kernels.session(work_px=10, also=("spread_at",), timings=timings) as choice:
        assert choice.backend == "numba"
        with ThreadPoolExecutor(2) as pool:
            seen = pool.submit(contextvars.copy_context().run, kernels.backend).result()
    assert seen == "numba" and timings["kernels[numba]"] >= 0.0
    assert {"spread_at", *kernels.FRAME_KERNELS} <= set(kernels.load_seconds())
    monkeypatch.setenv(kernels.ENV, "auto")
    with kernels.session(work_px=10) as choice, ThreadPoolExecutor(1) as pool:
        assert pool.submit(contextvars.copy_context().run, kernels.backend).result() == "numpy"


def _both(reference, fn):
    use_reference, use_compiled = reference
    use_reference()
    ref = fn()
    use_compiled()
    return ref, fn()


def test_sobel_normals_and_spread_equal_the_reference(reference):
    from geosuction.methods.base import normal_spread
    from geosuction.methods.sobel import normals_sobel

    points, valid, rng = _rough_cloud(6)
    (n0, ok0), (n1, ok1) = _both(reference, lambda: normals_sobel(points, valid, 3))
    np.testing.assert_array_equal(ok0, ok1)
    assert ok0.sum() > 1000
    np.testing.assert_allclose(n1[ok1], n0[ok0], atol=2e-5)
    where = rng.random(valid.shape) < 0.5
    s0, s1 = _both(reference, lambda: normal_spread(n0, ok0, 7, min_fraction=0.5, where=where))
    np.testing.assert_array_equal(np.isinf(s0), np.isinf(s1))
    fin = np.isfinite(s0)
    assert fin.sum() > 300
    np.testing.assert_allclose(s1[fin], s0[fin], atol=2e-5)


def test_ransac_planes_equal_the_reference(reference):
    """The same random draws, the same winning plane: normals and RMS to rounding."""
    from geosuction.methods.ransac import local_ransac

    points, valid, _ = _rough_cloud(7, 40, 50)
    for eval_points in (0, 12):
        r0, r1 = _both(reference, lambda e=eval_points: local_ransac(
            points, valid, radius_m=0.01, window_radius_px=6.0, inlier_tol_m=0.002,
            n_hypotheses=16, eval_points=e, rng=3))
        np.testing.assert_array_equal(r0[2], r1[2])
        assert r0[2].sum() > 500
        np.testing.assert_allclose(r1[0][r1[2]], r0[0][r0[2]], atol=1e-5)
        np.testing.assert_allclose(r1[1][r1[2]], r0[1][r0[2]], rtol=1e-4, atol=1e-7)


def _method_and_cup_normals(rng: np.random.Generator, h: int, w: int, spread: float
                            ) -> tuple[np.ndarray, np.ndarray]:
    """(h, w, 3) float32 unit normals facing the camera, and cup normals ``spread`` off them."""
    method = rng.standard_normal((h, w, 3)).astype(np.float32)
    method /= np.linalg.norm(method, axis=-1, keepdims=True)
    method[method[..., 2] > 0] *= -1
    cup = method + np.float32(spread) * rng.standard_normal((h, w, 3)).astype(np.float32)
    cup /= np.linalg.norm(cup, axis=-1, keepdims=True)
    return method, cup


@pytest.mark.parametrize("policy", ["support", "normal", "cone"])
def test_tilt_scores_equal_the_reference(reference, policy):
    rng = np.random.default_rng(8)
    h, w = 30, 40
    method, cup = _method_and_cup_normals(rng, h, w, 0.1)
    eligible = rng.random((h, w)) < 0.5
    cup[~eligible] = 0.0
    ok = rng.random((h, w)) < 0.8
    flat = rng.random((h, w)).astype(np.float32)
    a_s = np.array([0.05, -0.1, 0.99]) / np.linalg.norm([0.05, -0.1, 0.99])

    def run():
        return kernels.tilt_scores(method, flat, ok, a_s, policy=policy, cone_rad=0.6,
                                   max_tilt_rad=0.5, tilt_band_rad=0.1, cup_normals=cup,
                                   eligible=eligible)
    (a0, t0, s0), (a1, t1, s1) = _both(reference, run)
    np.testing.assert_allclose(a1, a0, atol=1e-6)
    # theta = arccos(|n . a|) in float32: near 0 a last-bit difference of the dot product
    # is ~3e-6 rad (seen with numba 0.59 / numpy 1.24, the dependency floors), and the
    # score's band (beta = 0.1 rad) turns that into 5x as much.
    np.testing.assert_allclose(t1, t0, atol=2e-5)
    np.testing.assert_allclose(s1, s0, atol=1e-4)
    assert s0[ok].std() > 0.05 and not s0[~ok].any()


def test_coverage_of_another_support_equals_the_reference(reference):
    """The paper preset's fraction support (coverage of another mask) runs compiled too."""
    from geosuction.footprint import cup_support, footprint_average

    rng = np.random.default_rng(9)
    score = rng.random((50, 60)).astype(np.float32)
    valid = rng.random(score.shape) < 0.8
    support = rng.random(score.shape) < 0.6
    (v0, c0), (v1, c1) = _both(reference, lambda: footprint_average(score, valid, 4.2,
                                                                  support=support))
    np.testing.assert_allclose(v1, v0, atol=2e-6)
    np.testing.assert_allclose(c1, c0, atol=2e-6)
    region = np.zeros(score.shape, bool)
    region[5:45, 8:55] = True
    (e0, _), (e1, _) = _both(reference, lambda: cup_support(
        region, valid & region, 3.5, margin_px=1.0, min_valid_fraction=0.75))
    np.testing.assert_array_equal(e0, e1)
    assert e0.any() and not e0.all()


def test_window_sums_equal_the_reference(reference):
    """The moment sums the plane kernels hand to LAPACK for a degenerate window."""
    points, valid, rng = _rough_cloud(10)
    lo, hi = kernels.row_spans(disk_kernel(4.5))
    rows = rng.integers(0, 60, 50).astype(np.int64)
    cols = rng.integers(0, 80, 50).astype(np.int64)
    origin = points[valid].astype(np.float64).mean(axis=0)
    use_reference, use_compiled = reference
    use_reference()
    c0, s0 = kernels._impl("window_sums_at")(points, valid, origin, lo, hi, rows, cols)
    use_compiled()
    c1, s1 = kernels._impl("window_sums_at")(points, valid, origin, lo, hi, rows, cols)
    np.testing.assert_array_equal(c0, c1)
    np.testing.assert_allclose(s1, s0, rtol=1e-9, atol=1e-12)


def test_both_backends_have_every_kernel_with_one_signature():
    import inspect

    from geosuction.kernels import _numba, _numpy

    assert set(_numba.KERNELS) == set(kernels.KERNEL_NAMES)
    for name in kernels.KERNEL_NAMES:
        a = list(inspect.signature(getattr(_numba, name)).parameters)
        b = list(inspect.signature(getattr(_numpy, name)).parameters)
        assert a == b, name


@pytest.mark.parametrize("kernel", [5, "disk"])
def test_a_window_of_copies_of_one_point_has_no_plane(reference, kernel):
    """Copies of one point (a filled gap) have a covariance of rounding noise: no plane, in both
    backends (the closed form would return an arbitrary normal, differently in each)."""
    points, valid, _ = _rough_cloud(11)
    points = points.copy()
    points[10:30, 10:30] = points[20, 20]  # 400 pixels, one point
    valid = valid.copy()
    valid[10:30, 10:30] = True
    k = disk_kernel(3.0) if kernel == "disk" else kernel
    use_reference, use_compiled = reference
    for use in (use_reference, use_compiled):
        use()
        _, _, _, ok = local_planes(points, valid, k)
        assert not ok[14:26, 14:26].any()
        assert ok[40:55, 10:30].sum() > 100  # the rough surface still has planes


# The reference path's whole-image formulations (the code before it finished its sums only at
# the pixels it reads): the reference must give their results byte for byte.

def _grouped_moments(points, valid, kernel, origin):
    """Count, mean (h, w, 3), cov (6, h, w) from channel-last 4-channel filter2D stacks."""
    import cv2
    h, w = valid.shape
    groups = [np.empty((h, w, 4)), np.empty((h, w, 4)), np.empty((h, w, 2))]
    layer = [g[..., i] for g in groups for i in range(g.shape[2])]
    np.copyto(layer[0], valid)
    for i in range(3):
        np.subtract(points[..., i], origin[i], out=layer[1 + i], dtype=np.float64)
        layer[1 + i][~valid] = 0.0
    pairs = ((1, 1), (1, 2), (1, 3), (2, 2), (2, 3), (3, 3))
    for j, (a, b) in enumerate(pairs):
        np.multiply(layer[a], layer[b], out=layer[4 + j])
    out = []
    for g in groups:
        if isinstance(kernel, int):
            res = cv2.boxFilter(g, cv2.CV_64F, (kernel, kernel), normalize=False,
                                borderType=cv2.BORDER_CONSTANT)
        else:
            res = cv2.filter2D(g, cv2.CV_64F, kernel, borderType=cv2.BORDER_CONSTANT)
        out.extend(res[..., i] for i in range(res.shape[2]))
    inv = 1.0 / np.maximum(out[0], 1.0)
    m = [out[1] * inv, out[2] * inv, out[3] * inv]
    cov = np.stack([out[4 + j] * inv - m[a - 1] * m[b - 1] for j, (a, b) in enumerate(pairs)])
    return out[0], np.stack([m[i] + origin[i] for i in range(3)], -1), cov


def _whole_image_planes(points, valid, where, kernel, min_count, origin):
    from geosuction.kernels import _numpy
    count, mean, cov = _grouped_moments(points, valid, kernel, origin)
    h, w = valid.shape
    normals = np.zeros((h, w, 3), np.float32)
    rms = np.full((h, w), np.inf, np.float32)
    ok = np.zeros((h, w), bool)
    solve = where & (count >= min_count) & (cov[0] + cov[3] + cov[5] > _numpy.MIN_SPREAD_M2)
    n, lam = _numpy.smallest_eigenvectors(*(c[solve] for c in cov), return_eigenvalue=True)
    n = n * np.where(np.einsum("ij,ij->i", n, mean[solve]) > 0, -1.0, 1.0)[:, None]
    good = np.all(np.isfinite(n), axis=1)
    rr, cc = np.nonzero(solve)
    normals[rr[good], cc[good]] = n[good]
    rms[rr[good], cc[good]] = np.sqrt(lam[good])
    ok[rr[good], cc[good]] = True
    return normals, rms, ok, count.astype(np.float32)


def _assert_bytes_equal(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape
    assert a.tobytes() == b.tobytes(), f"{np.count_nonzero(a != b)} of {a.size} differ"


_GAP_ROW = np.zeros((9, 9), np.float32)  # a window with an empty row and a short one
_GAP_ROW[[0, 1, 2, 3, 5, 6, 7], 1:8] = 1.0
_GAP_ROW[8, 4] = 1.0


@pytest.mark.parametrize("kernel", [3, 7, "disk1.5", "disk6.3", "disk11", "gap"])
@pytest.mark.parametrize("shape", [(60, 80), (270, 300)])  # one DFT tile, several tiles
def test_reference_planes_equal_the_whole_image_moments_byte_for_byte(kernel, shape):
    """Per-layer filters (OpenCV filters channels independently) and the covariance taken only
    at the candidates give the whole-image result exactly, at the borders and with holes."""
    from geosuction.kernels import _numpy
    points, valid, rng = _rough_cloud(12, *shape)
    where = valid & (rng.random(shape) < 0.6)
    where[0, :] = where[-1, :] = where[:, 0] = where[:, -1] = True  # border windows too
    if isinstance(kernel, str):
        kernel = _GAP_ROW if kernel == "gap" else disk_kernel(float(kernel[4:]))
    origin = points[valid].astype(np.float64).mean(axis=0)
    area = kernel * kernel if isinstance(kernel, int) else float(kernel.sum())
    for min_count in (6.0, 0.9 * area):
        n1, r1, ok1, deg, c1 = _numpy.window_planes(points, valid, where, kernel, min_count,
                                                    origin)
        n0, r0, ok0, c0 = _whole_image_planes(points, valid, where, kernel, min_count, origin)
        assert ok0.sum() > 100 and not deg.any()
        for a, b in ((n0, n1), (r0, r1), (ok0, ok1), (c0, c1)):
            _assert_bytes_equal(a, b)
    count, mean, cov = _numpy.window_moments(points, valid, kernel, origin=origin)
    for a, b in zip(_grouped_moments(points, valid, kernel, origin), (count, mean, cov)):
        _assert_bytes_equal(a, b)


def test_reference_planes_of_an_empty_mask_are_empty():
    from geosuction.kernels import _numpy
    points, valid, _ = _rough_cloud(13)
    none = np.zeros(valid.shape, bool)
    n, r, ok, _, c = _numpy.window_planes(points, none, valid, disk_kernel(3.0), 6.0,
                                          np.zeros(3))
    assert not ok.any() and not n.any() and np.isinf(r).all() and not c.any()
    n, r, ok, _, c = _numpy.window_planes(points, valid, none, disk_kernel(3.0), 6.0,
                                          np.zeros(3))
    assert not ok.any() and c.max() == disk_kernel(3.0).sum()


def _whole_image_sobel(points, valid, b):
    import cv2
    size = 2 * b + 1
    h, w = valid.shape
    pts = np.where(valid[..., None], points, 0.0).astype(np.float32)
    box = lambda img: cv2.boxFilter(img, cv2.CV_32F, (size, size), normalize=False,
                                    borderType=cv2.BORDER_CONSTANT)
    count = box(valid.astype(np.float32))
    good = count >= 0.5 * size * size
    mean = box(pts) / np.maximum(count, 1.0)[..., None]

    def shift(a, dr, dc):
        out = np.zeros_like(a)
        out[max(-dr, 0):h + min(-dr, 0), max(-dc, 0):w + min(-dc, 0)] = \
            a[max(dr, 0):h + min(dr, 0), max(dc, 0):w + min(dc, 0)]
        return out
    tu = shift(mean, 0, b) - shift(mean, 0, -b)
    tv = shift(mean, b, 0) - shift(mean, -b, 0)
    ok = valid & shift(good, 0, b) & shift(good, 0, -b) & shift(good, b, 0) & shift(good, -b, 0)
    n = np.cross(tu, tv).astype(np.float32)
    norm = np.sqrt(np.einsum("...i,...i->...", n, n))
    ok &= norm > np.float32(1e-12)
    n /= np.where(ok, norm, 1.0)[..., None]
    n[~ok] = 0.0
    sign = np.where(np.einsum("...i,...i->...", n, points) > 0, -1.0, 1.0).astype(np.float32)
    return n * sign[..., None], ok


@pytest.mark.parametrize("b", [1, 3, 40])  # 40: wider than half the crop, no normal at all
def test_reference_sobel_normals_equal_the_whole_image_pass_byte_for_byte(b):
    from geosuction.kernels import _numpy
    points, valid, _ = _rough_cloud(14)
    n1, ok1 = _numpy.sobel_normals(points, valid, b)
    n0, ok0 = _whole_image_sobel(points, valid, b)
    assert ok0.any() == (b < 30)
    _assert_bytes_equal(ok0, ok1)
    _assert_bytes_equal(n0 + 0.0, n1 + 0.0)  # (+ 0.0: a zero's sign is no difference)


def _whole_image_spread(normals, valid, where, size, min_count):
    import cv2
    box = lambda img: cv2.boxFilter(img, cv2.CV_32F, (size, size), normalize=False,
                                    borderType=cv2.BORDER_CONSTANT)
    m = valid.astype(np.float32)
    nm = normals * m[..., None]
    count = box(m)
    inv = (np.float32(1.0) / np.maximum(count, np.float32(1.0)))[..., None]
    s1, s2 = box(nm) * inv, box(nm * nm) * inv
    sd = np.sqrt(np.maximum(s2 - s1 * s1, np.float32(0.0)))
    sigma = (sd[..., 0] + sd[..., 1] + sd[..., 2]) * np.float32(1.0 / 3.0)
    sigma[~(valid & (count >= min_count) & where)] = np.inf
    return sigma


def test_reference_spread_equals_the_whole_image_pass_byte_for_byte():
    from geosuction.kernels import _numpy
    points, valid, rng = _rough_cloud(15)
    normals, ok = _numpy.sobel_normals(points, valid, 2)
    where = rng.random(valid.shape) < 0.5
    for size, min_count in ((5, 10.0), (9, 60.0)):
        _assert_bytes_equal(_whole_image_spread(normals, ok, where, size, min_count),
                            _numpy.spread_at(normals, ok, where, size, min_count))


def _whole_image_tilt(ok, eligible, solved, method, cup, flat, support, policy, cos_c, sin_c,
                      lo, span):
    from geosuction.kernels import _numpy
    a_field = np.empty(method.shape, np.float32)
    a_field[...] = support
    if policy != 0:
        a_field[solved] = _numpy.cone_approaches(cup[solved], support, cos_c, sin_c, policy == 1)
    tn = method[ok]
    tn[eligible[ok]] = cup[eligible & ok]
    cos = np.abs(np.einsum("...i,...i->...", tn, a_field[ok]))
    theta = np.zeros(ok.shape, np.float32)
    theta[ok] = np.arccos(np.clip(cos, 0.0, 1.0)).astype(np.float32)
    g = (1.0 - np.clip((theta[ok] - lo) / span, 0.0, 1.0)).astype(np.float32)
    s = np.zeros(ok.shape, np.float32)
    s[ok] = (flat[ok] * g).astype(np.float32)
    return a_field, theta, s


@pytest.mark.parametrize("policy", [0, 1, 2])
@pytest.mark.parametrize("masks", ["same", "different"])
def test_reference_tilt_scores_equal_the_whole_image_pass_byte_for_byte(policy, masks):
    from geosuction.kernels import _numpy
    rng = np.random.default_rng(16)
    h, w = 30, 40
    method, cup = _method_and_cup_normals(rng, h, w, 0.3)
    cup[0, :3] = 0.0  # no cup normal: the support approach
    ok = rng.random((h, w)) < 0.8
    eligible = ok if masks == "same" else ok & (rng.random((h, w)) < 0.5)
    solved = ok if masks == "same" else eligible
    flat = rng.random((h, w)).astype(np.float32)
    support = np.array([0.05, -0.1, 0.99], np.float32)
    support /= np.linalg.norm(support)
    args = (ok, eligible, solved, method, cup, flat, support, policy, float(np.cos(0.4)),
            float(np.sin(0.4)), np.float32(0.4), np.float32(0.2))
    for a, b in zip(_whole_image_tilt(*args), _numpy.tilt_scores(*args)):
        _assert_bytes_equal(a, b)


@pytest.mark.parametrize("support", ["valid", "other"])
def test_reference_disk_average_equals_the_three_channel_filter_byte_for_byte(support):
    """A coverage of the valid pixels reuses their filtered plane: the same bytes."""
    import cv2

    from geosuction.kernels import _numpy
    rng = np.random.default_rng(17)
    score = rng.random((70, 90)).astype(np.float32)
    valid = rng.random(score.shape) < 0.8
    sup = valid if support == "valid" else rng.random(score.shape) < 0.6
    for radius in (4.2, 7.5):  # filter2D's direct path (11 x 11) and its DFT (15 x 15)
        k = disk_kernel(radius)
        lo, hi = kernels.row_spans(k)
        m = valid.astype(np.float32)
        out = cv2.filter2D(cv2.merge([score * m, m, sup.astype(np.float32)]), cv2.CV_32F, k,
                           borderType=cv2.BORDER_CONSTANT)
        avg0 = np.zeros(score.shape, np.float32)
        np.divide(out[..., 0], out[..., 1], out=avg0, where=out[..., 1] > 1e-6)
        cover0 = np.clip(out[..., 2] * np.float32(1.0 / k.sum()), 0.0, 1.0)
        avg1, cover1 = _numpy.disk_average(score, valid, sup, valid, lo, hi,
                                           np.float32(k.sum()))
        _assert_bytes_equal(np.clip(avg0, 0.0, 1.0), avg1)
        _assert_bytes_equal(cover0, cover1)


# The compiled disk kernels as they were before they summed one image row at a time (per pixel,
# window rows inner), kept to show the row loops give the same bytes. They reuse the module's
# helpers (prefix sums, solve, store), which did not change.

from geosuction.kernels import _numba as nb  # numba is there: importorskip above


@numba.njit(inline="always")
def _row_span(r, c, d, reach, col_lo, col_hi, h, w):
    """Window row ``d`` around ``(r, c)``: its image row and column span clipped to the image
    (``hi < lo`` when either lies outside), as the kernels clip it."""
    rr = r + d - reach
    if rr < 0 or rr >= h:
        return rr, 0, -1
    return rr, max(c + col_lo[d], 0), min(c + col_hi[d], w - 1)


def _disk_planes_per_pixel(points, valid, where, col_lo, col_hi, min_count, origin):
    h, w = valid.shape
    ox, oy, oz = origin[0], origin[1], origin[2]
    prefix = nb._row_prefix(points, valid, ox, oy, oz)
    normals, rms, ok, degenerate, count = nb._plane_outputs(h, w)
    reach = col_lo.shape[0] // 2
    size = 0
    for d in range(col_lo.shape[0]):
        size += max(col_hi[d] - col_lo[d] + 1, 0)
    precheck = min_count > 0.5 * size
    for r0 in range(h):
        for c0 in range(w):
            if not where[r0, c0]:
                continue
            if precheck:
                s0 = 0.0
                for dr in range(col_lo.shape[0]):
                    rr, lo, hi = _row_span(r0, c0, dr, reach, col_lo, col_hi, h, w)
                    if hi < lo:
                        continue
                    s0 += prefix[rr, hi + 1, 0] - prefix[rr, lo, 0]
                if s0 < min_count:
                    count[r0, c0] = s0
                    continue
            s = np.zeros(10)
            for dr in range(col_lo.shape[0]):
                rr, lo, hi = _row_span(r0, c0, dr, reach, col_lo, col_hi, h, w)
                if hi < lo:
                    continue
                for k in range(10):
                    s[k] += prefix[rr, hi + 1, k] - prefix[rr, lo, k]
            count[r0, c0] = s[0]
            status, x, y, z, r = nb._solve_window(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7],
                                                  s[8], s[9], ox, oy, oz, min_count)
            nb._store(status, x, y, z, r, r0, c0, normals, rms, ok, degenerate)
    return normals, rms, ok, degenerate, count


def _disk_average_per_pixel(score, valid, support, where, col_lo, col_hi, size):
    h, w = valid.shape
    prefix = nb._score_prefix(score, valid, support)
    num, den, sup = prefix[..., 0], prefix[..., 1], prefix[..., 2]
    out = np.zeros((h, w), dtype=np.float32)
    cover = np.zeros((h, w), dtype=np.float32)
    reach = col_lo.shape[0] // 2
    for r in range(h):
        for c in range(w):
            if not where[r, c]:
                continue
            sn = sd = ss = 0.0
            for d in range(col_lo.shape[0]):
                rr, lo, hi = _row_span(r, c, d, reach, col_lo, col_hi, h, w)
                if hi < lo:
                    continue
                sn += num[rr, hi + 1] - num[rr, lo]
                sd += den[rr, hi + 1] - den[rr, lo]
                ss += sup[rr, hi + 1] - sup[rr, lo]
            if sd > 0.5:
                v = np.float32(sn) / np.float32(sd)
                out[r, c] = min(max(v, np.float32(0.0)), np.float32(1.0))
            cover[r, c] = min(np.float32(ss) / size, np.float32(1.0))
    return out, cover


@pytest.fixture(scope="module")
def per_pixel_kernels():
    """The per-pixel loops compiled (not cached) for the kernels' signatures, and the kernels."""
    old = {name: numba.njit(nb.KERNELS[name], nogil=True)(fn) for name, fn in (
        ("disk_planes_at", _disk_planes_per_pixel), ("disk_average", _disk_average_per_pixel))}
    new = {name: nb.load(name)[0] for name in old}
    return old, new


def _windows():
    """Row spans of disks (small, the cup's, wider than the image), a gap row, a square and a
    lopsided window (runs of one pixel and runs off the centre: clipped to one column)."""
    from geosuction.kernels import row_spans
    lopsided = np.zeros((7, 7))
    for d, (a, b) in enumerate([(0, 0), (3, 3), (3, 6), (5, 6), (0, 2), (0, 3), (6, 6)]):
        lopsided[d, a:b + 1] = 1.0
    shapes = [disk_kernel(r) for r in (1.5, 4.2, 11.0, 30.0)] + [_GAP_ROW, np.ones((5, 5)),
                                                                  lopsided]
    return [row_spans(k) for k in shapes]


def _where_masks(valid, rng):
    h, w = valid.shape
    border = np.zeros((h, w), bool)
    border[[0, 0, -1, -1], [0, -1, 0, -1]] = True  # the corners
    border[h // 2, np.clip([0, 1, w - 2, w - 1], 0, w - 1)] = True  # a span of the whole width
    rows = valid.copy()
    rows[::3] = False  # rows without candidates between rows with
    return {"dense": valid & (rng.random((h, w)) < 0.9), "sparse": rng.random((h, w)) < 0.03,
            "all": np.ones((h, w), bool), "border": border, "rows": rows,
            "none": np.zeros((h, w), bool)}


@pytest.mark.parametrize("seed,shape", [(0, (60, 80)), (1, (37, 53)), (2, (7, 12)), (3, (1, 40)),
                                        (4, (30, 1))])
def test_disk_planes_by_rows_give_the_per_pixel_bytes(per_pixel_kernels, seed, shape):
    """Every output (NaN, inf and -0.0 included) of the row loops is the per-pixel loop's, at the
    borders, with empty window rows, sparse or dense candidates, and the count precheck."""
    old, new = per_pixel_kernels
    points, valid, rng = _rough_cloud(seed, *shape)
    points = points.copy()
    if shape[0] > 20 and shape[1] > 50:
        points[2:14, 30:44] = points[8, 36]  # copies of one point: windows without spread
        valid[2:14, 30:44] = True
    origin = points[valid].astype(np.float64).mean(axis=0)
    checked = 0
    for lo, hi in _windows():
        size = float(np.maximum(hi - lo + 1, 0).sum())
        for where in _where_masks(valid, rng).values():
            for min_count in (0.0, 6.0, 0.5 * size + 1, 0.95 * size, 10 * size):
                args = (points, valid, where, lo, hi, min_count, origin)
                for a, b in zip(old["disk_planes_at"](*args), new["disk_planes_at"](*args)):
                    _assert_bytes_equal(a, b)
                checked += 1
    assert checked == 7 * 6 * 5


def test_disk_planes_by_rows_give_the_per_pixel_bytes_on_real_frames(per_pixel_kernels):
    """The same on every object of the real frames, with the cup plane's windows and floors."""
    from geosuction.kernels import row_spans
    old, new = per_pixel_kernels
    files = realdata_files()
    if not files:
        pytest.skip(REALDATA_REASON)
    for path in files[:3]:
        frame = gs.read_frame(path)
        points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
        origin = points[valid].astype(np.float64).mean(axis=0)
        lo, hi = row_spans(disk_kernel(9.0))
        size = float(np.maximum(hi - lo + 1, 0).sum())
        for mask in ([] if frame.masks is None else frame.masks[:6]):
            rr, cc = np.nonzero(mask)
            box = np.s_[max(rr.min() - 12, 0):rr.max() + 13, max(cc.min() - 12, 0):cc.max() + 13]
            args0 = (np.ascontiguousarray(points[box]), np.ascontiguousarray(valid[box]),
                     np.ascontiguousarray(mask[box] & valid[box]), lo, hi)
            for min_count in (6.0, 0.95 * size):
                args = (*args0, min_count, origin)
                for a, b in zip(old["disk_planes_at"](*args), new["disk_planes_at"](*args)):
                    _assert_bytes_equal(a, b)


@pytest.mark.parametrize("seed,shape", [(0, (60, 80)), (1, (9, 31)), (2, (1, 25)), (3, (20, 1))])
def test_disk_average_by_rows_gives_the_per_pixel_bytes(per_pixel_kernels, seed, shape):
    """The footprint average and coverage of the row loops are the per-pixel loop's bytes; with
    scores that are NaN or inf at valid pixels, NaN at the same pixels."""
    old, new = per_pixel_kernels
    rng = np.random.default_rng(seed)
    finite = rng.random(shape).astype(np.float32)
    broken = finite.copy()
    broken.flat[rng.integers(0, finite.size, 3)] = np.nan
    broken.flat[rng.integers(0, finite.size, 2)] = np.inf
    valid = rng.random(shape) < 0.8
    support = rng.random(shape) < 0.6
    for lo, hi in _windows():
        size = np.float32(np.maximum(hi - lo + 1, 0).sum())
        for where in _where_masks(valid, rng).values():
            for score in (finite, broken):
                args = (score, valid, support, where, lo, hi, size)
                out0, cover0 = old["disk_average"](*args)
                out1, cover1 = new["disk_average"](*args)
                _assert_bytes_equal(cover0, cover1)
                if score is finite:
                    _assert_bytes_equal(out0, out1)
                    continue
                # LLVM keeps no NaN's sign bit (inf - inf may come out either way)
                nan = np.isnan(out0)
                np.testing.assert_array_equal(np.isnan(out1), nan)
                _assert_bytes_equal(np.where(nan, 0, out0), np.where(nan, 0, out1))
