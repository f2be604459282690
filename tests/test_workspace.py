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


def _two_boxes_file(tmp_path):
    from geosuction.io import write_frame

    prims = [Plane((0, 0, -1.0), 0.7), Box((-0.1, 0.0, 0.66), (0.06, 0.06, 0.08)),
             Box((0.1, 0.0, 0.66), (0.06, 0.06, 0.08))]
    f = make_frame(prims, K, noise_m=0.0003, rng=0)
    bare = tmp_path / "bare.npz"
    write_frame(bare, Frame(rgb=f.rgb, depth_m=f.depth_m, intrinsics=K))
    masked = tmp_path / "masked.npz"
    write_frame(masked, f)
    return bare, masked


def test_cli_score_and_detect_take_the_workspace(tmp_path):
    import json

    from click.testing import CliRunner

    from geosuction.cli import cli

    bare, _ = _two_boxes_file(tmp_path)
    run = CliRunner().invoke
    every = run(cli, ["score", str(bare), "--json", "--jobs", "1"])
    assert every.exit_code == 0, every.output
    assert json.loads(every.stdout.splitlines()[0])["n_objects"] == 2
    left = run(cli, ["score", str(bare), "--json", "--jobs", "1", "--roi", "0,0,120,180"])
    assert left.exit_code == 0, left.output
    assert json.loads(left.stdout.splitlines()[0])["n_objects"] == 1
    near = run(cli, ["score", str(bare), "--json", "--jobs", "1", "--depth-range", "100,500"])
    assert near.exit_code != 0 or json.loads(near.stdout.splitlines()[0])["n_objects"] == 0
    box = run(cli, ["detect", str(bare), "--json", "--out", str(tmp_path / "det.npz"),
                    "--workspace-box", "0,-300,300,300,300,800"])
    assert box.exit_code == 0, box.output
    assert json.loads(box.stdout)["n_objects"] == 1
    bad = run(cli, ["score", str(bare), "--roi", "1,2,3"])
    assert bad.exit_code == 2 and "--roi must be 4 comma-separated numbers" in bad.stderr


def test_cli_evaluate_no_masks_judges_the_offline_grasps(tmp_path):
    import json

    from click.testing import CliRunner

    from geosuction.cli import cli

    _, masked = _two_boxes_file(tmp_path)
    res = CliRunner().invoke(cli, ["evaluate", "--no-masks", "--method", "sobel", "--preset",
                                    "default", "--json", str(masked)])
    assert res.exit_code == 0, res.output
    table = json.loads(res.stdout)["no_masks"][0]["table"][-1]
    assert table["set"] == "all" and table["objects"] == 2
    assert table["inside"] == 2 and table["grasps"] == 2 and table["background"] == 0


def test_cell_file_workspace_table():
    from geosuction.cell.config import cell_config_from_mapping

    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, 1.0)
    cell = {"camera": {"cam2base": T.tolist()},
            "io": {"seal_check": "none", "acknowledge_unverified_picks": True},
            "workspace": {"roi_px": [10, 10, 200, 170], "depth_range_m": [0.3, 0.9],
                          "look_min_m": [0.3, -0.2, 1.2], "look_max_m": [0.7, 0.2, 1.6]}}
    ws = cell_config_from_mapping(cell).look_workspace()
    assert ws.roi_px == (10, 10, 200, 170) and ws.depth_range_m == (0.3, 0.9)
    assert ws.box_frame == "base" and np.allclose(np.asarray(ws.cam2base), T)
    points, valid = _points(0.5)
    inside = ws.mask(points, valid)  # the cell's cam2base, the frame needs none
    assert inside.any() and not inside.all()
    x = points[..., 0] + 0.5
    expect = Workspace(roi_px=(10, 10, 200, 170)).mask(points, valid) & (x >= 0.3) & (x <= 0.7)
    expect &= (points[..., 1] >= -0.2) & (points[..., 1] <= 0.2)
    np.testing.assert_array_equal(inside, expect)
    cell["workspace"]["depth_range_m"] = [0.9, 0.3]
    with pytest.raises(ValueError, match=r"\[workspace\] depth_range_m must be"):
        cell_config_from_mapping(cell)
    assert cell_config_from_mapping({"io": cell["io"]}).look_workspace() is None
