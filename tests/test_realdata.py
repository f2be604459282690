"""Every real frame scores for every method; grasps land in their masks and pass an
independent sealability check (not the scorer's own terms)."""

from __future__ import annotations

import numpy as np
import pytest

from geosuction import METHODS, depth_to_points, read_frame, score_frame

from .conftest import REALDATA_REASON, SUMMARY, realdata_files

pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON),
]

CUP_RADIUS_M = 0.0075
MIN_DISK_ON_OBJECT = 0.95  # of the cup disk's pixels: valid depth, inside the mask
MAX_P90_RESIDUAL_M = 0.002  # 90th percentile distance to the disk's least-squares plane
MIN_VALID_PIXELS = 200


def sealable(points, valid, mask, uv, f_px) -> bool:
    """Independent check: the cup disk at pixel ``uv`` lies on the object and is planar."""
    u, v = uv
    z = points[v, u, 2]
    if not valid[v, u] or z <= 0:
        return False
    r_px = CUP_RADIUS_M * f_px / z
    h, w = mask.shape
    R = int(np.ceil(r_px))
    r0, r1, c0, c1 = v - R, v + R + 1, u - R, u + R + 1
    if r0 < 0 or c0 < 0 or r1 > h or c1 > w:
        return False
    yy, xx = np.mgrid[-R : R + 1, -R : R + 1]
    disk = xx**2 + yy**2 <= r_px**2
    on = (valid & mask)[r0:r1, c0:c1] & disk
    if on.sum() < MIN_DISK_ON_OBJECT * disk.sum():
        return False
    p = points[r0:r1, c0:c1][on].astype(np.float64)
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    resid = np.abs((p - c) @ vt[2])
    return bool(np.percentile(resid, 90) <= MAX_P90_RESIDUAL_M)


_FRAMES: dict = {}


def load(path):
    if path not in _FRAMES:
        frame = read_frame(path)
        points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
        _FRAMES[path] = (frame, points, valid)
    return _FRAMES[path]


_RESULTS: dict[str, list[bool]] = {m: [] for m in METHODS}


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize("path", realdata_files(), ids=lambda p: p.stem)
def test_real_frame_scores_and_grasps_stay_in_their_masks(path, method):
    frame, points, valid = load(path)
    res = score_frame(frame, method=method, rng=0)
    masks = res.masks
    assert len(res.objects) == masks.shape[0]
    for obj, mask in zip(res.objects, masks):
        n_valid = int((mask & valid).sum())
        if n_valid < MIN_VALID_PIXELS:
            continue
        g = obj.grasp
        assert g is not None, f"object {obj.index}: {obj.reason}"
        u, v = g.pixel_uv
        assert mask[v, u] and valid[v, u]
        assert 0.0 <= g.score <= 1.0
        np.testing.assert_allclose(g.point_m, points[v, u], atol=1e-6)
        _RESULTS[method].append(sealable(points, valid, mask, (u, v), frame.intrinsics.f_px))


def test_sealability_check_rejects_most_random_pixels():
    rng = np.random.default_rng(0)
    passed = total = 0
    for path in realdata_files():
        frame, points, valid = load(path)
        masks = frame.masks if frame.masks is not None else score_frame(frame, rng=0).masks
        for mask in masks:
            rows, cols = np.nonzero(mask & valid)
            if rows.size < MIN_VALID_PIXELS:
                continue
            for i in rng.choice(rows.size, 20):
                passed += sealable(points, valid, mask, (cols[i], rows[i]), frame.intrinsics.f_px)
                total += 1
    rate = passed / total
    SUMMARY.append(f"random in-mask pixels passing the independent seal check: "
                   f"{passed}/{total} = {rate:.1%}")
    assert rate < 0.5
    _RESULTS["random"] = [rate]


def test_report_pass_rates_per_method():
    """Runs after the scoring tests (file order): selected grasps beat random pixels."""
    random_rate = _RESULTS.get("random", [None])[0]
    for method in sorted(METHODS):
        r = _RESULTS[method]
        if not r:
            pytest.skip("scoring tests did not run")
        rate = float(np.mean(r))
        SUMMARY.append(f"{method:>6}: grasps passing the independent seal check "
                       f"{sum(r)}/{len(r)} = {rate:.1%}")
        if random_rate is not None:
            assert rate > random_rate, (method, rate, random_rate)
