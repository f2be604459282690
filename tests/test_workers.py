"""score_frame(..., workers=N): objects scored on threads give exactly the serial result."""

import numpy as np
import pytest

from geosuction import METHODS, Intrinsics, read_frame, score_frame
from tools.analytic import Box, Plane, make_frame, rotation_matrix

from .conftest import realdata_files

K = Intrinsics(500.0, 500.0, 159.5, 119.5, 320, 240)


def boxes_frame(overlap: bool = False):
    """Six boxes on a table; with ``overlap`` two of the masks share a band of pixels."""
    prims = [Plane((0, 0, -1.0), 0.7)]
    for i in range(6):
        r, c = divmod(i, 3)
        R = rotation_matrix((0, 0, 1), 0.3 * i) @ rotation_matrix((1, 0, 0), 0.05 * i)
        prims.append(Box(((c - 1) * 0.11, (r - 0.5) * 0.11, 0.67), (0.07, 0.05, 0.03 + 0.005 * i),
                         R))
    frame = make_frame(prims, K, noise_m=0.0005, rng=3)
    if overlap:
        masks = frame.masks.copy()
        masks[1] |= np.roll(masks[0], 12, axis=1)  # object 1 also claims part of object 0
        frame = frame.with_masks(masks)
    return frame


def assert_same(a, b):
    assert len(a.objects) == len(b.objects)
    for x, y in zip(a.objects, b.objects):
        assert x.reason == y.reason and x.diagnostics == y.diagnostics
        assert [(c.pixel_uv, c.score) for c in x.candidates] == \
               [(c.pixel_uv, c.score) for c in y.candidates]
        if x.grasp is not None:
            np.testing.assert_array_equal(x.grasp.grasp2cam, y.grasp.grasp2cam)
    np.testing.assert_array_equal(a.score_map, b.score_map)  # NaN == NaN here
    np.testing.assert_array_equal(a.approach, b.approach)


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize("overlap", [False, True], ids=["disjoint", "overlapping"])
def test_workers_give_the_serial_result(method, overlap):
    frame = boxes_frame(overlap)
    serial = score_frame(frame, method=method, rng=7, workers=1)
    assert sum(o.grasp is not None for o in serial.objects) >= 5
    for workers in (2, 3, None):
        assert_same(serial, score_frame(frame, method=method, rng=7, workers=workers))


def test_more_workers_than_objects_and_no_objects():
    frame = boxes_frame()
    one = frame.with_masks(frame.masks[:1])
    assert_same(score_frame(one, rng=0, workers=1), score_frame(one, rng=0, workers=8))
    empty = frame.with_masks(np.zeros((0,) + frame.shape, bool))
    assert score_frame(empty, rng=0, workers=4).objects == ()


@pytest.mark.parametrize("workers", [0, -1, 1.5, "2", True])
def test_bad_workers_are_refused(workers):
    with pytest.raises(ValueError, match="workers must be None or a positive integer"):
        score_frame(boxes_frame(), workers=workers)


@pytest.mark.skipif(not realdata_files(), reason="no real frames (../shared/realdata)")
@pytest.mark.parametrize("method", sorted(METHODS))
def test_workers_on_the_12_object_real_frame(method):
    path = [p for p in realdata_files() if p.name == "m2t2_real_00.npz"]
    if not path:
        pytest.skip("m2t2_real_00.npz is not among the real frames")
    frame = read_frame(path[0])
    assert_same(score_frame(frame, method=method, rng=0, workers=1),
                score_frame(frame, method=method, rng=0, workers=2))
