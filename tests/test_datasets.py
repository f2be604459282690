"""geosuction.datasets: GraspNet scenes, npz folders and recordings as lazy sources.

The GraspNet scene is written in the dataset's exact layout (tests/graspnet_layout.py:
OpenCV PNGs, scipy.io .mat, the pose .npy files) and read back.
"""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest

from geosuction import write_frame
from geosuction.datasets import Source, format_ids, open_source, parse_ids, read_graspnet_frame
from geosuction.datasets.graspnet import graspnet_source

from .graspnet_layout import BOXES, K, cam2table, render_view, write_scene


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("graspnet")
    write_scene(root, 100, views=(0, 1, 2))
    write_scene(root, 130, views=(0, 1), factor_depth=4000.0)
    write_scene(root, 100, camera="kinect", views=(0,))
    return root / "scenes"


def test_read_graspnet_frame_gives_back_what_was_written(scenes):
    frame = read_graspnet_frame(scenes, 100, "realsense", 1)
    truth, ids = render_view(1)
    assert frame.shape == (K.height, K.width)
    np.testing.assert_array_equal(frame.rgb, truth.rgb)  # BGR on disk, RGB in the frame
    good = truth.depth_m > 0
    assert np.abs(frame.depth_m[good] - truth.depth_m[good]).max() <= 0.0005 + 1e-6  # 1 mm units
    np.testing.assert_allclose(frame.intrinsics.K, K.K)
    # one mask per label value, labelled with the GraspNet object id (value - 1)
    assert frame.labels == tuple(f"{b[0] - 1:03d}" for b in BOXES)
    assert frame.meta["object_ids"] == [4, 11]
    for k in range(len(BOXES)):
        np.testing.assert_array_equal(frame.masks[k], ids == k + 1)
    # the table frame as base: cam0_wrt_table @ camera_poses[view]
    np.testing.assert_allclose(frame.cam2base, cam2table(1), atol=1e-6)
    assert (frame.meta["scene_id"], frame.meta["camera"], frame.meta["view"]) == (100, "realsense", 1)


def test_factor_depth_comes_from_the_meta_file_not_an_assumed_millimetre(scenes):
    frame = read_graspnet_frame(scenes, 130, "realsense", 0)
    truth, _ = render_view(0)
    good = truth.depth_m > 0
    assert frame.meta["factor_depth"] == 4000.0
    assert np.abs(frame.depth_m[good] - truth.depth_m[good]).max() <= 0.000125 + 1e-6


def test_the_same_box_lands_on_the_same_table_point_in_every_view(scenes):
    src = open_source(f"graspnet:{scenes}?scenes=100&camera=realsense")
    tops = []
    for _, frame in src:
        pts = frame.depth_m[frame.masks[0]]
        assert pts.size
        v, u = np.nonzero(frame.masks[0])
        z = frame.depth_m[v, u]
        p = np.stack([(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z, np.ones_like(z)])
        tops.append((frame.cam2base @ p)[2].max())
    np.testing.assert_allclose(tops, 0.06, atol=0.004)  # box 0's top face, table frame


def test_uri_selects_scenes_camera_and_views(scenes):
    src = open_source(f"graspnet:{scenes}?scenes=100&camera=realsense")
    assert src.kind == "graspnet"
    assert src.ids == ("scene_0100/realsense/0000", "scene_0100/realsense/0001",
                       "scene_0100/realsense/0002")
    assert len(src) == 3
    both = open_source(f"graspnet:{scenes.parent}", scenes="100,130")  # dataset root, default realsense
    assert [i[:10] for i in both.ids] == ["scene_0100"] * 3 + ["scene_0130"] * 2
    kin = open_source(str(scenes), camera="kinect")  # a directory of scenes, no URI scheme
    assert kin.ids == ("scene_0100/kinect/0000",)
    one = open_source(f"graspnet:{scenes}/scene_0130?views=1")
    assert one.ids == ("scene_0130/realsense/0001",)


@pytest.mark.parametrize("uri, match", [
    ("graspnet:{s}?camera=kinect2", "camera must be one of"),
    ("graspnet:{s}?scenes=190", "scenes must be in 0-189"),
    ("graspnet:{s}?views=256", "views must be in 0-255"),
    ("graspnet:{s}?scenes=101", "scenes 101 have no scene_NNNN/realsense folder"),
    ("graspnet:{s}?scene=100", "unknown option 'scene'"),
    ("graspnet:{s}?scenes=129-100", "runs backwards"),
    ("graspnet:{s}/nowhere", "no GraspNet scenes here"),
])
def test_bad_uris_raise_one_line_naming_the_problem(scenes, uri, match):
    with pytest.raises(ValueError, match=match):
        open_source(uri.format(s=scenes))


def test_uri_and_option_must_agree(scenes):
    with pytest.raises(ValueError, match="camera given twice"):
        open_source(f"graspnet:{scenes}?camera=realsense", camera="kinect")
    assert open_source(f"graspnet:{scenes}?camera=realsense", camera="realsense").ids


def test_iteration_is_lazy_and_bad_frames_are_reported_and_skipped(tmp_path):
    scenes = write_scene(tmp_path, 100, views=(0, 1, 2))
    src = open_source(f"graspnet:{scenes}")
    it = iter(src)
    first_id, _ = next(it)
    assert first_id.endswith("0000")
    (scenes / "scene_0100/realsense/depth/0001.png").write_bytes(b"not a png")  # after the first read
    with pytest.raises(ValueError, match="0001.png: not a readable depth image"):
        next(it)
    seen, errors = [], []
    for fid, _frame in src.items(on_error=lambda fid, exc: errors.append((fid, str(exc)))):
        seen.append(fid)
    assert seen == ["scene_0100/realsense/0000", "scene_0100/realsense/0002"]
    assert errors[0][0] == "scene_0100/realsense/0001"


@pytest.mark.parametrize("damage, match", [
    (lambda d: cv2.imwrite(str(d / "depth/0000.png"), np.zeros((240, 320), np.uint8)), "16-bit"),
    (lambda d: (d / "meta/0000.mat").unlink(), "no such meta file"),
    (lambda d: cv2.imwrite(str(d / "label/0000.png"), np.zeros((10, 10), np.uint8)), "differ in size"),
    (lambda d: (d / "rgb/0000.png").unlink(), "no such rgb image"),
])
def test_damaged_views_name_the_file(tmp_path, damage, match):
    scenes = write_scene(tmp_path, 100, views=(0,))
    damage(scenes / "scene_0100/realsense")
    with pytest.raises(ValueError, match=match):
        read_graspnet_frame(scenes, 100, "realsense", 0)


def test_a_source_pickles_and_loads_one_frame_by_id(scenes):
    src = graspnet_source(scenes, scenes=[100], views="1-2")
    clone = pickle.loads(pickle.dumps(src))
    a, b = src.load("scene_0100/realsense/0002"), clone.load("scene_0100/realsense/0002")
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    with pytest.raises(ValueError, match="no frame"):
        src.load("scene_0100/realsense/0000")  # not selected


def test_npz_folder_glob_and_file(tmp_path):
    paths = []
    for v in (0, 1):
        frame, _ = render_view(v)
        paths.append(write_frame(tmp_path / f"f{v}.npz", frame))
    (tmp_path / "notes.txt").write_text("not a frame")
    by_dir = open_source(tmp_path)
    assert by_dir.kind == "npz" and by_dir.ids == tuple(str(p) for p in paths)
    assert open_source(str(tmp_path / "f*.npz")).ids == by_dir.ids
    one = open_source(paths[1])
    assert one.ids == (str(paths[1]),)
    fid, frame = next(iter(one))
    assert frame.n_objects == 2
    with pytest.raises(ValueError, match="no such frame file"):
        open_source(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="apply only to GraspNet"):
        open_source(tmp_path, scenes="100")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no .npz frames"):
        open_source(tmp_path / "empty")


def test_recording_source_plays_lazily_through_the_adapter(tmp_path, monkeypatch):
    import geosuction.adapters.realsense as rs

    played = []

    def fake_iter_recording(path, **options):
        for k in range(3):
            played.append(k)
            frame, _ = render_view(k)
            frame.meta["source"] = f"{path}#{k}"
            yield frame

    monkeypatch.setattr(rs, "iter_recording", fake_iter_recording)
    rec = tmp_path / "run.db3"
    rec.write_bytes(b"")
    src = open_source(rec)
    assert src.kind == "recording" and src.ids is None and src.n_frames is None
    assert played == []  # nothing played when opened
    it = iter(src)
    fid, _ = next(it)
    assert fid == f"{rec}#0" and played == [0]  # one frame at a time
    assert [f for f, _ in it] == [f"{rec}#1", f"{rec}#2"]
    with pytest.raises(TypeError, match="known only once it has been played"):
        len(src)
    with pytest.raises(ValueError, match="played in order"):
        src.load(f"{rec}#0")


def test_parse_and_format_ids():
    assert parse_ids("100-102,105", "scenes", lo=0, hi=189) == (100, 101, 102, 105)
    assert parse_ids(7, "views", lo=0, hi=255) == (7,)
    assert format_ids([0, 1, 2, 5, 7, 8]) == "0-2,5,7-8"
    with pytest.raises(ValueError, match="scenes must be integers or ranges"):
        parse_ids("100..129", "scenes", lo=0, hi=189)
    with pytest.raises(ValueError, match="views must be in 0-255"):
        parse_ids([3, 300], "views", lo=0, hi=255)


def test_open_source_returns_a_source_as_is(scenes):
    src = open_source(scenes)
    assert isinstance(src, Source) and open_source(src) is src


def test_importing_datasets_reads_nothing_and_imports_no_extra():
    import subprocess
    import sys

    code = ("import sys, geosuction.datasets, geosuction.evaluate.export; "
            "bad = [m for m in ('pyrealsense2', 'open3d', 'torch', 'geosuction.adapters.realsense', "
            "'geosuction.cli') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
