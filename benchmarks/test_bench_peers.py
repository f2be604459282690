"""Peers in the same run: Open3D's KNN normals and plane segmentation on the same data.

Skipped with a reason when open3d (extra ``bench`` or ``sim``) is missing.
"""

from __future__ import annotations

import numpy as np
import pytest
from _registry import record
from _scenes import REALDATA_REASON, REFERENCE_FRAME, REFERENCE_OBJECT, box_scene, real_frame

import geosuction as gs
from geosuction.methods.knn import normals_knn
from geosuction.params import preset
from geosuction.scene import estimate_approach

o3d = pytest.importorskip("open3d", reason="open3d missing: pip install 'geosuction[bench]'")

ROUNDS = 9


def object_cloud(frame, mask, margin=10):
    """The object's organized crop (as score_frame processes it) and its valid pixels."""
    rows, cols = np.nonzero(mask)
    r0, c0 = max(rows.min() - margin, 0), max(cols.min() - margin, 0)
    r1, c1 = rows.max() + margin + 1, cols.max() + margin + 1
    K = frame.intrinsics.crop(r0, c0, r1 - r0, c1 - c0)
    points, valid = gs.depth_to_points(frame.depth_m[r0:r1, c0:c1], K)
    return points, valid & mask[r0:r1, c0:c1]


def _clouds():
    params = [pytest.param("synthetic", id="synthetic")]
    params.append(pytest.param("real", id="real"))
    return params


def _get_cloud(kind):
    if kind == "synthetic":
        frame = box_scene(1280, 720, 1, 14000)
        return object_cloud(frame, frame.masks[0])
    try:
        frame = real_frame(REFERENCE_FRAME)
    except FileNotFoundError:
        pytest.skip(REALDATA_REASON)
    return object_cloud(frame, frame.masks[REFERENCE_OBJECT])


@pytest.mark.parametrize("impl", ["ours", "ours_window", "open3d"])
@pytest.mark.parametrize("kind", _clouds())
def test_knn_normals(benchmark, kind, impl):
    """k=30 KNN normals of the same points; Open3D's time excludes building its PointCloud.

    geosuction runs the paper preset's KNN (neighbourhood "k", k = 30), the one
    that matches Open3D's ``KDTreeSearchParamKNN(30)``.
    """
    kp = preset("paper").for_method("knn")
    assert kp.neighbourhood == "k" and kp.k == 30
    points, valid = _get_cloud(kind)
    xyz = points[valid].astype(np.float64)
    if impl == "open3d":
        def setup():
            pc = o3d.geometry.PointCloud()
            pc.points = o3d.utility.Vector3dVector(xyz)
            return (pc,), {}

        def run(pc):
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
            return pc

        benchmark.pedantic(run, setup=setup, rounds=ROUNDS, warmup_rounds=1)
        pc = run(setup()[0][0])
        n = np.asarray(pc.normals)
        ours, _ = normals_knn(points, valid, k=kp.k, center=kp.center)
        agree = float(np.median(np.abs(np.einsum("ij,ij->i", n, ours[valid]))))
        record(f"peer/knn_normals/{kind}/{impl}", benchmark, n_points=int(len(xyz)),
               median_abs_dot_with_geosuction=agree)
        assert agree > 0.999
        return
    search = "window" if impl == "ours_window" else "exact"
    benchmark.pedantic(normals_knn, args=(points, valid),
                       kwargs=dict(k=kp.k, center=kp.center, search=search,
                                   window_radius_px=kp.window_radius_px),
                       rounds=ROUNDS, warmup_rounds=1)
    record(f"peer/knn_normals/{kind}/{impl}", benchmark, n_points=int(len(xyz)))


def _plane_frames():
    return [pytest.param("synthetic", id="synthetic"), pytest.param("real", id="real")]


def _plane_frame(kind):
    if kind == "synthetic":
        return box_scene(1280, 720, 8, 14000)
    try:
        return real_frame(REFERENCE_FRAME)
    except FileNotFoundError:
        pytest.skip(REALDATA_REASON)


def _grid_cloud(frame, max_points=20000):
    """The non-object points on the same grid geosuction's estimate_approach samples."""
    h, w = frame.shape
    step = max(1, int(np.ceil(np.sqrt(h * w / max_points))))
    points, valid = gs.depth_to_points(frame.depth_m, frame.intrinsics)
    keep = valid & ~frame.masks.any(axis=0)
    return points[::step, ::step][keep[::step, ::step]].astype(np.float64), \
        points[keep].astype(np.float64)


@pytest.mark.parametrize("impl", ["ours", "open3d_same_grid", "open3d_full_cloud"])
@pytest.mark.parametrize("kind", _plane_frames())
def test_support_plane(benchmark, kind, impl):
    """Support-plane fit on one frame: geosuction (grid back-projection + RANSAC, 256
    hypotheses, 1 cm) vs Open3D segment_plane with the same threshold and iterations."""
    frame = _plane_frame(kind)
    if impl == "ours":
        benchmark.pedantic(estimate_approach, args=(frame,),
                           kwargs=dict(exclude=frame.masks, rng=0), rounds=ROUNDS,
                           warmup_rounds=1)
        a, source, plane = estimate_approach(frame, exclude=frame.masks, rng=0)
        assert source == "support_plane"
        record(f"peer/support_plane/{kind}/{impl}", benchmark,
               normal=[float(x) for x in plane.normal])
        if kind == "real":
            record(f"peer/support_plane/{impl}", benchmark)
        return
    grid, full = _grid_cloud(frame)
    xyz = grid if impl == "open3d_same_grid" else full

    def setup():
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(xyz)
        return (pc,), {}

    def run(pc):
        return pc.segment_plane(distance_threshold=0.01, ransac_n=3, num_iterations=256)

    benchmark.pedantic(run, setup=setup, rounds=ROUNDS if impl.endswith("grid") else 5,
                       warmup_rounds=1)
    model, _ = run(setup()[0][0])
    ours = estimate_approach(frame, exclude=frame.masks, rng=0)[2].normal
    n = np.asarray(model[:3]) / np.linalg.norm(model[:3])
    angle = float(np.degrees(np.arccos(min(1.0, abs(n @ ours)))))
    record(f"peer/support_plane/{kind}/{impl}", benchmark, n_points=int(len(xyz)),
           angle_to_geosuction_deg=angle)
    if kind == "real":
        record(f"peer/support_plane/{impl}", benchmark)
    assert angle < 2.0


@pytest.mark.parametrize("impl", ["ours_metric", "open3d_radius"])
def test_default_knn_normals(benchmark, impl):
    """The default KNN normals (a metric square window: half-side radius_scale x cup
    radius, box-filtered moments) against Open3D ``estimate_normals`` with the same
    metric neighbourhood (a ball of that radius) on the reference object's points."""
    from geosuction.methods.knn import normals_pca_window
    from geosuction.pipeline import object_context

    try:
        frame = real_frame(REFERENCE_FRAME)
    except FileNotFoundError:
        pytest.skip(REALDATA_REASON)
    params = gs.ScoringParams()
    kp = params.for_method("knn")
    assert kp.neighbourhood == "metric"
    points, valid = object_cloud(frame, frame.masks[REFERENCE_OBJECT])
    ctx = object_context(points[..., 2][valid], frame.intrinsics.f_px, params)
    radius_m = kp.radius_scale * ctx.cup_radius_m
    half = ctx.metric_px(radius_m, min_px=1.0)
    if impl == "ours_metric":
        benchmark.pedantic(normals_pca_window, args=(points, valid, half), rounds=ROUNDS * 3,
                           warmup_rounds=1)
        record("peer/knn_default/real/ours_metric", benchmark, half_side_px=float(half),
               radius_m=float(radius_m), n_points=int(valid.sum()))
        return
    xyz = points[valid].astype(np.float64)

    def setup():
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(xyz)
        return (pc,), {}

    def run(pc):
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamRadius(radius_m))
        return pc

    benchmark.pedantic(run, setup=setup, rounds=ROUNDS, warmup_rounds=1)
    n = np.asarray(run(setup()[0][0]).normals)
    ours, ok = normals_pca_window(points, valid, half)
    agree = float(np.median(np.abs(np.einsum("ij,ij->i", n, ours[valid]))))
    record("peer/knn_default/real/open3d_radius", benchmark, radius_m=float(radius_m),
           n_points=int(len(xyz)), median_abs_dot_with_geosuction=agree)
    assert agree > 0.8  # a square pixel window vs a 3-D ball: same scale, not the same set
