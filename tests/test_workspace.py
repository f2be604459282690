"""Workspace: pixel ROI, depth range and 3D box (camera or base frame)."""

import numpy as np
import pytest

from geosuction import Intrinsics, depth_to_points, score_frame
from geosuction.frame import Frame
from geosuction.workspace import Workspace
from tools.analytic import Box, Plane, make_frame

K = Intrinsics(300.0, 300.0, 119.5, 89.5, 240, 180)


def _points(depth=0.5):
    d = np.full((K.height, K.width), depth, np.float32)
    return depth_to_points(d, K)


def test_roi_and_depth_range_intersect():
    points, valid = _points()
    m = Workspace(roi_px=(10, 20, 50, 40)).mask(points, valid)
    assert m.sum() == 40 * 20 and m[20:40, 10:50].all()
    assert not Workspace(depth_range_m=(0.6, 1.0)).mask(points, valid).any()
    assert Workspace(depth_range_m=(0.4, 0.6)).mask(points, valid).all()
    assert Workspace().is_empty and Workspace().mask(points, valid).all()


def test_box_in_the_base_frame_uses_cam2base():
    points, valid = _points()
    cam2base = np.eye(4)
    cam2base[:3, 3] = (1.0, 0.0, 0.0)  # the camera sits 1 m along base x
    ws = Workspace(box_min_m=(0.9, -1, 0), box_max_m=(1.0, 1, 1), box_frame="base")
    m = ws.mask(points, valid, cam2base=cam2base)
    x = points[..., 0] + 1.0
    np.testing.assert_array_equal(m, (x >= 0.9) & (x <= 1.0))
    with pytest.raises(ValueError, match="has no cam2base"):
        ws.mask(points, valid)


@pytest.mark.parametrize("kwargs, match", [
    ({"roi_px": (10, 10, 5, 20)}, "roi_px must be"),
    ({"roi_px": (0, 0, 1.5, 2)}, "integer pixels"),
    ({"depth_range_m": (1.0, 0.5)}, "depth_range_m must be"),
    ({"box_min_m": (0, 0, 0)}, "given together"),
    ({"box_min_m": (0, 0, 1), "box_max_m": (1, 1, 0.5)}, "must be below"),
    ({"box_frame": "world"}, "box_frame must be"),
])
def test_bad_workspace_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Workspace(**kwargs)


def test_from_mapping_takes_millimetres_and_refuses_typos():
    ws = Workspace.from_mapping({"depth_range_mm": [400, 900], "roi_px": [0, 0, 10, 10]})
    assert ws.depth_range_m == (0.4, 0.9) and ws.roi_px == (0, 0, 10, 10)
    with pytest.raises(ValueError, match="unknown workspace key"):
        Workspace.from_mapping({"depth_rnage_mm": [1, 2]})


def test_score_frame_looks_only_inside_the_workspace():
    prims = [Plane((0, 0, -1.0), 0.7), Box((-0.1, 0.0, 0.66), (0.06, 0.06, 0.08)),
             Box((0.1, 0.0, 0.66), (0.06, 0.06, 0.08))]
    f = make_frame(prims, K, noise_m=0.0003, rng=0)
    bare = Frame(rgb=f.rgb, depth_m=f.depth_m, intrinsics=K)
    assert len(score_frame(bare, rng=0, workers=1).objects) == 2
    res = score_frame(bare, rng=0, workers=1, workspace=Workspace(roi_px=(0, 0, 120, 180)))
    assert len(res.objects) == 1
    u, v = res.objects[0].grasp.pixel_uv
    assert f.masks[0][v, u]
    with pytest.raises(TypeError, match="workspace must be"):
        score_frame(bare, workspace=(0, 0, 10, 10))
