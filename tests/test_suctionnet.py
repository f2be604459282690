"""The SuctionNet-1Billion export, read back the way suctionnetAPI's evaluator reads it.

The evaluator's reading path (suctionnetAPI/suctionnet_eval.py and utils/eval_utils.py),
reproduced here without using any geosuction code to read it:

- ``SuctionNetEval.parallel_eval_scenes``: split folder from the scene id;
- ``eval_scene``: for ann_id in range(256) ``SuctionGroup().from_npy(path)``, i.e.
  ``np.load(path)['arr_0']``; an empty view makes its ``np.concatenate`` fail;
- ``Suction.direction`` = columns 1-3, ``translation`` = columns 4-6;
- ``eval_suction``: NMS at 2 cm (any direction), each suction to the object with the
  nearest point, each object's best 10, then the view ranked by score;
- ``get_smoothness_score`` / ``collision_detection``: the direction points out of the
  surface (the gripper body lies along +direction), and its second axis
  ``(d_y, -d_x, 0)`` must not vanish.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from geosuction import FrameResult, Grasp, ObjectResult, score_frame, write_frame
from geosuction.cli import cli
from geosuction.cloud import depth_to_points
from geosuction.datasets import open_source, read_graspnet_frame
from geosuction.datasets.suctionnet import (
    check_dump,
    export_suctionnet,
    suction_array,
    suctionnet_params,
    suctionnet_path,
    write_suctionnet_view,
)

from .graspnet_layout import BOXES, cam2table, render_view, write_scene


def evaluator_split(scene_id: int) -> str:
    """parallel_eval_scenes, as written there."""
    if 100 <= scene_id < 130:
        return "test_seen"
    if 130 <= scene_id < 160:
        return "test_similar"
    if scene_id >= 160:
        return "test_novel"
    return "train"


def evaluator_read(dump, scene_id, camera, ann_id):
    path = dump / evaluator_split(scene_id) / f"scene_{scene_id:04d}" / camera / "suction" / f"{ann_id:04d}.npz"
    arr = np.load(str(path))["arr_0"]
    return arr, arr[:, 0], arr[:, 1:4], arr[:, 4:7]


def greedy_nms(points, scores, dist):
    order = np.argsort(-scores, kind="stable")
    kept = []
    for i in order:
        if all(np.linalg.norm(points[i] - points[j]) >= dist for j in kept):
            kept.append(i)
    return kept


def face_normal(point_cam, cam2tab):
    """The outward normal (camera frame) of the analytic box face under a point."""
    p = cam2tab[:3, :3] @ point_cam + cam2tab[:3, 3]
    best = None
    for _, c, s, Rb in BOXES:
        local = Rb.T @ (p - np.array(c))
        half = 0.5 * np.array(s)
        if np.all(np.abs(local) <= half + 0.004):
            gap = np.abs(np.abs(local) - half)
            axis = int(np.argmin(gap))
            n = np.zeros(3)
            n[axis] = np.sign(local[axis])
            cand = (gap[axis], cam2tab[:3, :3].T @ (Rb @ n))
            best = cand if best is None or cand[0] < best[0] else best
    return None if best is None else best[1]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("sn")
    scenes = write_scene(root, 100, views=(0, 1, 2))
    write_scene(root, 130, views=(0,))
    write_scene(root, 160, views=(0, 1), empty_views=(1,))
    dump = root / "dump"
    res = CliRunner().invoke(cli, ["export", f"graspnet:{scenes}", "--scenes", "100,130,160",
                                   "--camera", "realsense", "--out", str(dump), "--json"])
    return scenes, dump, res


def test_export_runs_a_split_end_to_end(exported):
    scenes, dump, res = exported
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert [v["frame"] for v in out["views"]] == [
        "scene_0100/realsense/0000", "scene_0100/realsense/0001", "scene_0100/realsense/0002",
        "scene_0130/realsense/0000", "scene_0160/realsense/0000", "scene_0160/realsense/0001"]
    # the benchmark's cup (eval_utils radius = 0.01) and the surface normal as approach
    assert out["params"]["cup_diameter_m"] == pytest.approx(0.02)
    assert out["params"]["approach"] == "normal"
    # the completeness check names what eval_scene would still miss (views 3-255 here)
    assert any("test_seen/scene_0100/realsense: views 3-255 missing" in p for p in out["check"])


@pytest.mark.parametrize("scene_id, views", [(100, (0, 1, 2)), (130, (0,)), (160, (0,))])
def test_the_evaluators_reading_path_accepts_every_view(exported, scene_id, views):
    scenes, dump, _ = exported
    for v in views:
        arr, scores, dirs, trans = evaluator_read(dump, scene_id, "realsense", v)
        assert arr.dtype == np.float32 and arr.ndim == 2 and arr.shape[1] == 7 and len(arr) >= 1
        assert np.all(np.isfinite(arr)) and np.all((scores >= 0) & (scores <= 1))
        np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-5)
        # pointing out of the surface: towards the camera side of every point ...
        assert np.all(np.einsum("ij,ij->i", dirs, trans) < 0)
        # ... along each grasp's own face normal, not one vector for the frame
        T = cam2table(v)
        angles = []
        for d, p in zip(dirs, trans):
            n = face_normal(p.astype(np.float64), T)
            assert n is not None, f"row at {p} is on no box"
            angles.append(np.degrees(np.arccos(np.clip(d @ n, -1, 1))))
        assert max(angles) < 12.0, angles
        assert np.ptp(dirs, axis=0).max() > 0.2  # the tilted box's rows point elsewhere
        # the evaluator's 2 cm NMS keeps every row: they are already further apart
        gaps = np.linalg.norm(trans[:, None] - trans[None], axis=-1)[np.triu_indices(len(trans), 1)]
        assert gaps.size == 0 or gaps.min() > 0.02
        assert len(greedy_nms(trans.astype(np.float64), scores, 0.02)) == len(arr)
        # no 2-cm file for another split
        for other in ("train", "test_seen", "test_similar", "test_novel"):
            if other != evaluator_split(scene_id):
                assert not (dump / other / f"scene_{scene_id:04d}").exists()


def test_dense_per_object_and_ours_first(exported):
    scenes, dump, _ = exported
    frame = read_graspnet_frame(scenes, 100, "realsense", 0)
    result = score_frame(frame, suctionnet_params(), method="sobel", rng=0)
    arr, scores, dirs, trans = evaluator_read(dump, 100, "realsense", 0)
    # eval_suction: each suction goes to the object with the nearest point
    pts, valid = depth_to_points(frame.depth_m, frame.intrinsics)
    clouds = [pts[m & valid].astype(np.float64) for m in frame.masks]
    owner = np.array([int(np.argmin([np.min(np.linalg.norm(c - p, axis=1)) for c in clouds]))
                      for p in trans.astype(np.float64)])
    for k, obj in enumerate(result.objects):
        assert obj.grasp is not None
        mine = np.flatnonzero(owner == k)
        assert len(mine) >= 3, "a dense set, not one grasp per object"
        # the evaluator ranks by score: its best for this object is our selected grasp
        best = mine[np.argmax(scores[mine])]
        np.testing.assert_allclose(trans[best], obj.grasp.point_m, atol=1e-6)
        # and its top 10 follow our candidate order
        top = mine[np.argsort(-scores[mine], kind="stable")][:10]
        ranks = [next(i for i, c in enumerate(obj.candidates)
                      if np.allclose(c.point_m, trans[j], atol=1e-6)) for j in top]
        assert ranks == sorted(ranks) and ranks[0] == 0


def test_a_view_with_no_object_gets_one_placeholder_row(exported):
    scenes, dump, res = exported
    arr, scores, dirs, trans = evaluator_read(dump, 160, "realsense", 1)
    assert arr.shape == (1, 7) and scores[0] == 0.0
    np.testing.assert_allclose(dirs[0], -trans[0] / np.linalg.norm(trans[0]), atol=1e-4)
    view = json.loads(res.stdout)["views"][-1]
    assert view["placeholder"] is True and view["objects"] == 0
    # what a (0, 7) file would do to eval_scene: every object's list empty, then concatenate
    suction_list = [x for x in [np.array([[]]), np.array([[]])] if len(x[0]) != 0]
    with pytest.raises(ValueError):
        np.concatenate(suction_list)
    with pytest.raises(ValueError, match="fails on an empty view"):
        write_suctionnet_view(dump, 160, 2, np.zeros((0, 7), np.float32))


def test_bad_frames_are_skipped_and_reported(tmp_path):
    scenes = write_scene(tmp_path, 100, views=(0, 1, 2))
    (scenes / "scene_0100/realsense/depth/0001.png").write_bytes(b"broken")
    dump = tmp_path / "dump"
    res = CliRunner().invoke(cli, ["export", f"graspnet:{scenes}", "--out", str(dump)])
    assert res.exit_code == 2
    assert "scene_0100/realsense/0001" in res.stderr and "not a readable depth image" in res.stderr
    assert suctionnet_path(dump, 100, 0).is_file() and suctionnet_path(dump, 100, 2).is_file()
    assert not suctionnet_path(dump, 100, 1).exists()
    problems = check_dump(dump, [100], "realsense")
    assert problems and "views 1,3-255 missing" in problems[0]


@pytest.mark.parametrize("args, cup_m", [([], 0.02), (["--cup-diameter-mm", "30"], 0.03)])
def test_cup_from_the_option(tmp_path, args, cup_m):
    scenes = write_scene(tmp_path, 100, views=(0,))
    res = CliRunner().invoke(cli, ["export", str(scenes), "--out", str(tmp_path / "d"), "--json",
                                   "--no-check", *args])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["params"]["cup_diameter_m"] == pytest.approx(cup_m)


def test_cup_and_approach_from_a_config_file(tmp_path):
    scenes = write_scene(tmp_path, 100, views=(0,))
    cfg = tmp_path / "cell.toml"
    cfg.write_text("[scoring]\ncup_diameter_mm = 25\napproach = \"cone\"\n")
    res = CliRunner().invoke(cli, ["export", str(scenes), "--out", str(tmp_path / "d"), "--json",
                                   "--config", str(cfg)])
    assert res.exit_code == 0, res.output
    params = json.loads(res.stdout)["params"]
    assert params["cup_diameter_m"] == pytest.approx(0.025) and params["approach"] == "cone"
    bad = tmp_path / "bad.toml"
    bad.write_text("cup_diamter_mm = 25\n")
    res = CliRunner().invoke(cli, ["export", str(scenes), "--out", str(tmp_path / "d"),
                                   "--config", str(bad)])
    assert res.exit_code == 2 and "unknown scoring parameter 'cup_diamter_mm'" in res.stderr


def test_npz_frames_become_consecutive_views_of_a_scene(tmp_path):
    paths = [write_frame(tmp_path / f"f{v}.npz", render_view(v)[0]) for v in (0, 1)]
    dump = tmp_path / "dump"
    res = CliRunner().invoke(cli, ["export", *map(str, paths), "--scene-id", "131",
                                   "--first-view", "5", "--out", str(dump), "--no-check"])
    assert res.exit_code == 0, res.output
    for v in (5, 6):
        arr, *_ = evaluator_read(dump, 131, "realsense", v)
        assert len(arr) >= 2
    res = CliRunner().invoke(cli, ["export", str(paths[0]), "--out", str(dump)])
    assert res.exit_code == 2 and "need scene_id" in res.stderr
    with pytest.raises(ValueError, match="need scene_id"):
        export_suctionnet(paths, dump)


@pytest.mark.parametrize("kwargs, match", [
    (dict(scene_id=100, view_id=256), "view_id must be an integer in 0-255"),
    (dict(scene_id=190, view_id=0), "scene_id must be an integer in 0-189"),
    (dict(scene_id=100, view_id=0, camera="kinect2"), "camera must be one of"),
    (dict(scene_id=130, view_id=0, split="test_seen"), "the evaluator reads it from 'test_similar'"),
])
def test_views_cameras_and_splits_are_validated(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        suctionnet_path(tmp_path, **kwargs)


def test_cli_refuses_a_split_that_does_not_hold_the_scene(tmp_path):
    scenes = write_scene(tmp_path, 130, views=(0,))
    res = CliRunner().invoke(cli, ["export", str(scenes), "--split", "test_seen",
                                   "--out", str(tmp_path / "d")])
    assert res.exit_code == 2 and "from 'test_similar'" in res.stderr
    assert not (tmp_path / "d" / "test_seen").exists()


def _grasp(point, approach, score):
    return Grasp(pixel_uv=(0, 0), point_m=np.asarray(point, float), normal=-np.asarray(approach, float),
                 approach=np.asarray(approach, float), grasp2cam=np.eye(4), score=score,
                 flatness=1.0, tilt_deg=0.0, method="sobel")


def _result(*objects):
    objs = tuple(ObjectResult(index=i, label=None, grasp=c[0], reason=None, candidates=tuple(c))
                 for i, c in enumerate(objects))
    return FrameResult(method="sobel", objects=objs, approach=np.array([0.0, 0.0, 1.0]),
                       approach_source="given", params={})


def test_selected_grasp_outranks_its_own_alternatives():
    # the selection rule picked a grasp below its alternatives' scores
    result = _result([_grasp((0, 0, 0.5), (0, 0.1, 1), 0.5), _grasp((0.05, 0, 0.5), (0, 0.1, 1), 0.9),
                      _grasp((0.10, 0, 0.5), (0, 0.1, 1), 0.7)],
                     [_grasp((0.3, 0, 0.6), (0.1, 0, 1), 0.8)])
    arr = suction_array(result)
    obj0 = arr[arr[:, 4] < 0.2]
    np.testing.assert_allclose(obj0[:, 4], [0.0, 0.05, 0.10], atol=1e-7)  # our order by score
    assert obj0[0, 0] == np.float32(0.5) and np.all(np.diff(obj0[:, 0]) < 0)
    assert arr[0, 0] == np.float32(0.8)  # other objects keep their own scores
    # outward = -approach
    np.testing.assert_allclose(obj0[0, 1:4], -np.array([0, 0.1, 1]) / np.linalg.norm([0, 0.1, 1]),
                               atol=1e-6)


def test_a_direction_along_the_optical_axis_stays_usable_by_the_evaluator():
    arr = suction_array(_result([_grasp((0, 0, 0.5), (0, 0, 1), 0.9)]))
    d = arr[0, 1:4].astype(np.float64)
    new_y = np.array([d[1], -d[0], 0.0])  # get_smoothness_score's second axis
    assert np.linalg.norm(new_y) > 0 and np.all(np.isfinite(new_y / np.linalg.norm(new_y)))
    assert d[2] < -0.999999


def test_nms_drops_rows_within_2_cm_of_a_better_one_across_objects():
    result = _result([_grasp((0, 0, 0.5), (0, 0.1, 1), 0.9), _grasp((0.015, 0, 0.5), (0, 0.1, 1), 0.8)],
                     [_grasp((0.01, 0.01, 0.5), (0.1, 0, 1), 0.95)])
    arr = suction_array(result)
    assert len(arr) == 1 and arr[0, 0] == np.float32(0.95)
    assert len(suction_array(result, nms_m=0.0)) == 3


def test_old_import_path_still_works():
    import geosuction.datasets.suctionnet as new
    import geosuction.evaluate.export as old
    from geosuction.evaluate import export_suctionnet as from_package

    with pytest.warns(DeprecationWarning, match="use geosuction.datasets.suctionnet.export_suc"):
        assert old.export_suctionnet is new.export_suctionnet is from_package
    with pytest.warns(DeprecationWarning, match="geosuction.evaluate.export is deprecated"):
        assert old.suction_array is new.suction_array


def test_export_accepts_a_source_and_seeds_each_view_on_its_own(tmp_path):
    scenes = write_scene(tmp_path, 100, views=(0, 1))
    src = open_source(scenes)
    both = export_suctionnet(src, tmp_path / "a")
    alone = export_suctionnet(open_source(scenes, views="1"), tmp_path / "b")
    a = np.load(both[1]["path"])["arr_0"]
    b = np.load(alone[0]["path"])["arr_0"]
    np.testing.assert_array_equal(a, b)
