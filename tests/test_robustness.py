"""Bad inputs a real cell produces: the reader raises one-line ValueErrors, the
scorer never crashes and never picks an invalid pixel."""

import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from geosuction import METHODS, Intrinsics, read_frame, score_frame, write_frame
from tools.analytic import Box, Cylinder, Plane, make_frame, rotation_matrix

K = Intrinsics(250.0, 250.0, 63.5, 47.5, 128, 96)
SCENE = [Plane((0, 0, -1.0), 0.6), Box((-0.03, 0, 0.57), (0.05, 0.05, 0.06)),
         Cylinder((0.04, 0.0, 0.58), 0.02, 0.08, rotation_matrix((1, 0, 0), np.pi / 2))]


def corrupt(frame, kind, rng):
    d = frame.depth_m.copy()
    if kind == "holes":
        d[rng.random(d.shape) < 0.4] = 0
    elif kind == "nan_inf":
        d[rng.random(d.shape) < 0.2] = np.nan
        d[rng.random(d.shape) < 0.1] = np.inf
        d[rng.random(d.shape) < 0.1] = -1
    elif kind == "flying":
        edge = rng.random(d.shape) < 0.05
        d[edge] = rng.uniform(0.1, 5.0, edge.sum())
    elif kind == "all_invalid":
        d[:] = np.nan
    elif kind == "quantised":
        d = np.round(d / 0.002) * 0.002
    elif kind == "stripe":
        d[:, ::7] = 0
    return frame.replace(depth_m=d.astype(np.float32))


KINDS = ["holes", "nan_inf", "flying", "all_invalid", "quantised", "stripe"]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(KINDS), st.sampled_from(sorted(METHODS)), st.integers(0, 2**16))
def test_corrupted_depth_never_crashes_and_never_picks_invalid(kind, method, seed):
    rng = np.random.default_rng(seed)
    frame = corrupt(make_frame(SCENE, K, noise_m=0.001, rng=seed), kind, rng)
    res = score_frame(frame, method=method, rng=seed)
    assert len(res.objects) == frame.n_objects
    for obj, mask in zip(res.objects, res.masks):
        if obj.grasp is None:
            assert obj.reason
            continue
        for c in obj.candidates:
            u, v = c.pixel_uv
            assert mask[v, u] and frame.valid[v, u]
            assert np.all(np.isfinite(c.grasp2cam)) and 0 <= c.score <= 1


@pytest.mark.parametrize("masks", [
    np.zeros((0, 96, 128), bool),   # no objects
    np.zeros((2, 96, 128), bool),   # empty masks
    np.ones((1, 96, 128), bool),    # a mask over everything, the belt included
])
def test_degenerate_masks(masks):
    frame = make_frame(SCENE, K).with_masks(masks)
    res = score_frame(frame, rng=0)
    assert len(res.objects) == masks.shape[0]
    for o, m in zip(res.objects, masks):
        if not m.any():  # nothing to score: no grasp, and the reason says why
            assert o.grasp is None and "valid depth pixels" in o.reason
        else:  # the all-covering mask: a grasp on it, on valid depth
            u, v = o.grasp.pixel_uv
            assert m[v, u] and frame.valid[v, u]


def test_overlapping_masks_are_scored_independently():
    frame = make_frame(SCENE, K)
    m = frame.masks.copy()
    m[0] |= m[1]  # object 0's mask swallows object 1
    res = score_frame(frame.with_masks(m), rng=0)
    assert res.n_grasps == 2


@settings(max_examples=40, deadline=None)
@given(st.dictionaries(
    st.sampled_from(["rgb", "depth", "K", "masks", "labels", "cam2base", "depth_raw",
                     "depth_scale", "timestamp_s", "meta"]),
    st.sampled_from(["scalar", "vec", "img", "img3", "str", "bool_img", "nan"]),
))
def test_reader_raises_only_valueerror_on_garbage(tmp_path_factory, spec):
    shapes = {"scalar": np.float64(3.0), "vec": np.arange(3.0), "img": np.ones((8, 9), np.float32),
              "img3": np.ones((8, 9, 3), np.uint8), "str": np.asarray("x"),
              "bool_img": np.ones((1, 8, 9), bool), "nan": np.full((3, 3), np.nan)}
    path = tmp_path_factory.mktemp("g") / "g.npz"
    np.savez(path, **{k: shapes[v] for k, v in spec.items()})
    try:
        read_frame(path)
    except ValueError as exc:
        assert "\n" not in str(exc)


def test_truncated_file_is_a_valueerror(tmp_path):
    good = write_frame(tmp_path / "ok.npz", make_frame(SCENE, K))
    data = good.read_bytes()
    bad = tmp_path / "cut.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="cut.npz"):
        read_frame(bad)
    # A zip whose member is not an array
    zbad = tmp_path / "z.npz"
    with zipfile.ZipFile(zbad, "w") as z:
        z.writestr("rgb.npy", b"garbage")
    with pytest.raises(ValueError, match="z.npz"):
        read_frame(zbad)


def test_inputs_are_never_modified():
    frame = make_frame(SCENE, K, noise_m=0.001, rng=0)
    depth, masks = frame.depth_m.copy(), frame.masks.copy()
    for m in METHODS:
        score_frame(frame, method=m, rng=0)
    np.testing.assert_array_equal(frame.depth_m, depth)
    np.testing.assert_array_equal(frame.masks, masks)


def test_a_bare_npy_is_refused(tmp_path):
    p = tmp_path / "arr.npz"
    with open(p, "wb") as fh:
        np.save(fh, np.zeros(3))
    with pytest.raises(ValueError, match="arr.npz: a single .npy array"):
        read_frame(p)
