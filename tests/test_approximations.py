"""The speed options against the exact mode, on the real frames.

* ``knn_search="exact"`` (default of the k-neighbour search, the paper preset's
  KNN) must give the k-d tree's neighbourhoods:
  its normals equal brute-force cKDTree + eigh normals (up to ties).
* ``knn_search="window"`` (approximation): every selected grasp within 5 mm of
  the exact mode's on dense depth (measured on the 54 masked objects of the
  dense frames of ../shared/realdata: median 0.0 mm, max 4.5 mm); not on
  grid-sparse depth (``apc2016_shelf_*``: up to 424 mm, a strict xfail).
* ``ransac_stride=2`` (approximation): RANSAC is random, so it is held to the
  exact mode's own seed-to-seed spread. Measured: median 2.5 mm, 69% of the
  objects within 5 mm (exact mode, seed 0 vs seed 1: median 1.4 mm, 80%);
  the rest jump to another region of near-equal score (most of these
  objects have no point above s_min, so the global maximum is taken). It is
  *not* within a few mm everywhere; see docs/performance.md.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import geosuction as gs
from geosuction.methods.knn import normals_knn
from geosuction.params import params_from_mapping, preset

from .conftest import REALDATA_REASON, SUMMARY, realdata_files

pytestmark = pytest.mark.realdata

FILES = realdata_files()
skip_no_data = pytest.mark.skipif(not FILES, reason=REALDATA_REASON)


def _frames():
    for path in FILES:
        frame = gs.read_frame(path)
        if frame.masks is not None and frame.n_objects:
            yield path.stem, frame


def _distances_mm(a: gs.FrameResult, b: gs.FrameResult) -> list[float]:
    out = []
    for oa, ob in zip(a.objects, b.objects):
        if oa.grasp is not None and ob.grasp is not None:
            out.append(float(np.linalg.norm(oa.grasp.point_m - ob.grasp.point_m)) * 1e3)
    return out


@skip_no_data
def test_exact_knn_equals_kdtree_on_real_objects():
    checked = compared = 0
    for name, frame in _frames():
        for mask in frame.masks[:3]:
            obj = mask & frame.valid
            if obj.sum() < 500:
                continue
            rows, cols = np.nonzero(obj)
            r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
            K = frame.intrinsics.crop(r0, c0, r1 - r0, c1 - c0)
            points, _ = gs.depth_to_points(frame.depth_m[r0:r1, c0:c1], K)
            valid = obj[r0:r1, c0:c1]
            normals, ok = normals_knn(points, valid, k=30, search="exact")
            pts = points[valid].astype(np.float64)
            dist, idx = cKDTree(pts).query(pts, k=31)
            nb = pts[idx[:, :30]]
            nb = nb - nb.mean(axis=1, keepdims=True)
            ref = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))[1][:, :, 0]
            dots = np.abs(np.einsum("ij,ij->i", normals[valid], ref))
            assert ok[valid].all()
            # Where the 30th and 31st distances (nearly) tie, the neighbourhood is
            # ambiguous (quantised depth, float32 coordinates); elsewhere: identical.
            tie = np.isclose(dist[:, 29], dist[:, 30], rtol=1e-4)
            assert (dots[~tie] > 0.9999).all(), name
            checked += 1
            compared += int((~tie).sum())
    assert checked >= 5
    assert compared >= 50000  # the check is not vacuous


def _grid_sparse(frame) -> bool:
    """Depth on a grid of samples projected from another camera (``apc2016_shelf_*``):
    under half of the pixels valid inside the region the masks cover."""
    region = frame.masks.any(axis=0)
    return bool(np.count_nonzero(region & frame.valid) < 0.5 * np.count_nonzero(region))


def _window_distances(sparse: bool) -> np.ndarray:
    exact = preset("paper")  # the k-nearest-neighbour search is the paper preset's
    window = params_from_mapping({"knn_search": "window"}, exact)
    d = []
    for _, frame in _frames():
        if _grid_sparse(frame) == sparse:
            d += _distances_mm(gs.score_frame(frame, exact, method="knn", rng=0),
                               gs.score_frame(frame, window, method="knn", rng=0))
    return np.array(d)


@skip_no_data
def test_knn_window_search_stays_within_5mm():
    d = _window_distances(sparse=False)
    SUMMARY.append(f"knn_search='window' vs 'exact' (dense depth): {d.size} objects, median "
                   f"{np.median(d):.1f} mm, max {d.max():.1f} mm")
    assert d.size >= 40
    assert d.max() <= 5.0


@skip_no_data
@pytest.mark.xfail(strict=True, reason="on grid-sparse depth (apc2016_shelf_*) the window's "
                   "k neighbours differ from the k-d tree's, and the paper preset's centroid "
                   "rule then takes another region scoring near s_min: picks up to 424 mm apart "
                   "(docs/performance.md); use knn_search='exact' there")
def test_knn_window_search_on_grid_sparse_depth():
    d = _window_distances(sparse=True)
    if d.size == 0:
        pytest.skip("no grid-sparse frame in the real data")
    assert d.max() <= 5.0


@skip_no_data
def test_ransac_stride2_within_the_exact_modes_own_spread():
    exact = gs.ScoringParams()
    strided = params_from_mapping({"ransac_stride": 2}, exact)
    approx, spread = [], []
    for _, frame in _frames():
        ref = gs.score_frame(frame, exact, method="ransac", rng=0)
        approx += _distances_mm(ref, gs.score_frame(frame, strided, method="ransac", rng=0))
        spread += _distances_mm(ref, gs.score_frame(frame, exact, method="ransac", rng=1))
    a, s = np.array(approx), np.array(spread)
    SUMMARY.append(
        f"ransac_stride=2 vs stride 1: {a.size} objects, median {np.median(a):.1f} mm, "
        f"{np.mean(a <= 5):.0%} within 5 mm (stride 1 seed 0 vs 1: median "
        f"{np.median(s):.1f} mm, {np.mean(s <= 5):.0%} within 5 mm)")
    assert a.size >= 40
    assert np.median(a) <= 3.0
    # Not far outside what the exact mode itself does from one seed to the next
    # (both fractions move by ~0.1 with any change of the approach or the seed).
    assert np.mean(a <= 5.0) >= np.mean(s <= 5.0) - 0.2
