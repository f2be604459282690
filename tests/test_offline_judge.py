"""The judge of ``evaluate --no-masks``: its support plane is under the objects.

The judge counts a confident grasp within 8 mm of the support plane as a grasp on the
support. Its plane is a plain RANSAC outside the ground-truth masks, and the largest plane
there is not always what the objects stand on: a shelf's front frame, seen around the bin,
can hold more pixels than the bin's back wall, with the objects behind it.
"""

import numpy as np

from geosuction import Frame, Intrinsics
from geosuction.evaluate.offline import evaluate_offline, ground_plane

K = Intrinsics(300.0, 300.0, 119.5, 89.5, 240, 180)


def _framed_bin(frame_px: int = 50) -> tuple[Frame, np.ndarray]:
    """A wall 1.0 m away seen through a frame 0.5 m away (a band ``frame_px`` wide around
    the view: more pixels than the wall shows), two boxes 0.9 m away before the wall; the
    frame and the boxes' masks."""
    depth = np.full((K.height, K.width), 1.0, np.float32)
    band = np.zeros(depth.shape, bool)
    if frame_px:
        band[:] = True
        band[frame_px:-frame_px, frame_px:-frame_px] = False
    depth[band] = 0.5
    masks = np.zeros((2, *depth.shape), bool)
    masks[0, 70:110, 70:100] = True
    masks[1, 70:110, 130:170] = True
    depth[masks.any(axis=0)] = 0.9
    depth += np.random.default_rng(0).normal(0.0, 0.0003, depth.shape).astype(np.float32)
    rgb = np.zeros((*depth.shape, 3), np.uint8)
    return Frame(rgb, depth, K, masks=masks), band


def _depth_of(plane: tuple[np.ndarray, float]) -> float:
    """The depth at which a plane facing the camera crosses the optical axis."""
    normal, offset = plane
    return -offset / float(normal[2])


def test_the_support_is_the_wall_behind_the_objects_not_the_frame_before_them():
    frame, band = _framed_bin()
    assert band.sum() > (~band & ~frame.masks.any(axis=0)).sum()  # the frame is the larger
    plane = ground_plane(frame, frame.masks.any(axis=0), rng=0)
    assert plane is not None
    assert abs(_depth_of(plane) - 1.0) < 0.005
    # Without the objects' pixels to weigh, the largest plane wins: the frame.
    plane = ground_plane(frame, frame.masks.any(axis=0), rng=0, max_behind=1.0)
    assert plane is not None
    assert abs(_depth_of(plane) - 0.5) < 0.005


def test_no_plane_has_the_objects_before_it_no_support():
    frame, band = _framed_bin()
    # The wall is hidden: only the frame is left outside the masks, with the boxes behind it.
    depth = np.where(band | frame.masks.any(axis=0), frame.depth_m, 0.0).astype(np.float32)
    hidden = Frame(frame.rgb, depth, K, masks=frame.masks)
    assert ground_plane(hidden, hidden.masks.any(axis=0), rng=0) is None
    rows, notes = evaluate_offline([("hidden.npz", hidden)], rng=0)
    assert rows[0].confident_on_support == 0
    assert "hidden: no support plane with the objects before it: no grasp counted as on the support" in notes


def test_on_a_table_the_support_is_the_table():
    frame, band = _framed_bin(frame_px=0)
    plane = ground_plane(frame, frame.masks.any(axis=0), rng=0)
    assert plane is not None
    assert abs(_depth_of(plane) - 1.0) < 0.005
