"""tools.build_heldout on small stand-in clones laid out as the four repositories are."""

import json
import pickle

import cv2
import numpy as np
import pytest
from tools.build_heldout import main

from geosuction import read_frame

H, W = 12, 16


def _png(path, img):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def _gqcnn(root):
    for name, fx in (("primesense", 525.0), ("phoxi", 552.5)):
        p = root / f"data/calib/{name}/{name}.intr"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps({"_fx": fx, "_fy": fx, "_cx": 7.5, "_cy": 5.5}))
    seg = np.zeros((H, W), np.uint8)
    seg[2:5, 2:6] = 255  # two blobs: two masks
    seg[7:11, 9:14] = 255
    for sub, ids, scale in (("single_object/primesense", range(5, 10), 1),
                            ("clutter/primesense", range(2, 5), 1),
                            ("clutter/phoxi/fcgqcnn", range(5), 2)):
        base = root / "data/examples" / sub
        for i in ids:
            _png(base / f"color_{i}.png", np.full((H * scale, W * scale, 3), 90, np.uint8))
            _png(base / f"segmask_{i}.png", seg)
            np.save(base / f"depth_{i}.npy", np.full((H, W, 1), 0.7, np.float32))


def _m2t2(root):
    for i in ("02", "03"):
        base = root / "sample_data/real_world" / i
        seg = np.zeros((H, W), np.uint8)
        seg[:, :3] = 2  # the table: not an object
        seg[3:6, 4:8] = 101
        seg[6:9, 9:12] = 103
        _png(base / "seg.png", seg)
        _png(base / "rgb.png", np.full((H, W, 3), 40, np.uint8))
        depth = np.full((H, W), 1.1, np.float32)
        depth[0, 0] = np.nan  # not finite: no depth
        np.save(base / "depth.npy", depth)
        pose = np.eye(4)
        pose[:3, 3] = (0.1, 0.2, 0.9)
        with open(base / "meta_data.pkl", "wb") as fh:
            pickle.dump({"intrinsics": np.array([[900.0, 0, 7.5], [0, 900.0, 5.5], [0, 0, 1]]),
                         "camera_pose": pose}, fh)


def _apc(root):
    base = root / "data/sample/scene-0000"
    lines = ["# Color camera intrinsic matrix", "615.2 0 7.5", "0 615.2 5.5", "0 0 1", ""]
    for i in range(15):
        lines += [f"# Camera-to-world extrinsic matrix (camera pose) for frame-{i:06d}",
                  "1 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 0 1", ""]
    base.mkdir(parents=True, exist_ok=True)
    (base / "cam.info.txt").write_text("\n".join(lines))
    d = 5500  # 0.55 m in 1/10000 m, stored rotated left by 3 bits
    stored = ((d << 3) | (d >> 13)) & 0xFFFF
    for i in range(5, 15):
        _png(base / f"frame-{i:06d}.color.png", np.full((H, W, 3), 60, np.uint8))
        _png(base / f"frame-{i:06d}.depth.png", np.full((H, W), stored, np.uint16))
        segm = np.zeros((H, W), np.uint8)
        segm[2:6, 2:6] = 6
        segm[6:10, 8:12] = 18
        _png(base / f"segm/frame-{i:06d}.segm.png", segm)


def _uoc(root):
    base = root / "data/demo"
    base.mkdir(parents=True, exist_ok=True)
    (base / "camera_params.json").write_text(json.dumps(
        {"img_width": W, "img_height": H, "fx": 612.9, "fy": 613.2, "x_offset": 7.5,
         "y_offset": 5.5}))
    for i in range(9):
        _png(base / f"{i:06d}-color.png", np.full((H, W, 3), 70, np.uint8))
        _png(base / f"{i:06d}-depth.png", np.full((H, W), 876, np.uint16))  # mm


def test_unseen_object_clustering_demo_frames_have_depth_in_metres_and_no_masks(tmp_path):
    _uoc(tmp_path / "uoc")
    out = tmp_path / "out"
    assert main(["--uoc", str(tmp_path / "uoc"), "--out", str(out)]) == 0
    assert len(list(out.glob("held_uoc_demo_*.npz"))) == 9
    f = read_frame(out / "held_uoc_demo_8.npz")
    np.testing.assert_allclose(f.depth_m, 0.876, atol=1e-6)
    assert f.masks is None and f.intrinsics.fx == pytest.approx(612.9)
    _png(tmp_path / "uoc/data/demo/000003-depth.png", np.full((H, W), 9, np.uint8))
    with pytest.raises(SystemExit, match="000003-depth.png is not a 16-bit PNG"):
        main(["--uoc", str(tmp_path / "uoc"), "--out", str(tmp_path / "out2")])


def test_builds_every_held_out_frame_as_the_real_frame_set_lays_them_out(tmp_path, capsys):
    _gqcnn(tmp_path / "gqcnn")
    _m2t2(tmp_path / "m2t2")
    _apc(tmp_path / "apc")
    out = tmp_path / "out"
    assert main(["--gqcnn", str(tmp_path / "gqcnn"), "--m2t2", str(tmp_path / "m2t2"),
                 "--apc", str(tmp_path / "apc"), "--out", str(out)]) == 0
    names = sorted(p.stem for p in out.glob("*.npz"))
    assert len(names) == 5 + 3 + 5 + 2 + 10
    assert len(capsys.readouterr().err.strip().splitlines()) == len(names)  # one per frame
    f = read_frame(out / "held_gqcnn_phoxi_fcgqcnn_3.npz")
    assert f.rgb.shape == (H, W, 3) and f.masks.shape == (2, H, W)  # colour halved
    assert f.intrinsics.fx == 552.5
    f = read_frame(out / "held_m2t2_real_03.npz")
    assert f.masks.shape[0] == 2 and not f.masks[:, :, :3].any()  # the table is no object
    assert f.depth_m[0, 0] == 0 and f.depth_m[1, 1] == pytest.approx(1.1)
    assert f.cam2base is None  # the pose is an extra key, as in the real-frame set
    np.testing.assert_allclose(np.load(out / "held_m2t2_real_03.npz")["camera_pose"][:3, 3],
                               (0.1, 0.2, 0.9))
    f = read_frame(out / "held_apc2016_shelf_14.npz")
    np.testing.assert_allclose(f.depth_m, 0.55, atol=1e-6)  # the bit rotation undone
    assert f.masks.shape == (2, H, W)


def test_a_missing_file_is_named_and_nothing_else_is_asked_for(tmp_path):
    _m2t2(tmp_path / "m2t2")
    (tmp_path / "m2t2/sample_data/real_world/03/seg.png").unlink()
    with pytest.raises(SystemExit, match="missing .*03/seg.png"):
        main(["--m2t2", str(tmp_path / "m2t2"), "--out", str(tmp_path / "out")])
    assert (tmp_path / "out/held_m2t2_real_02.npz").exists()
    assert not (tmp_path / "out/held_m2t2_real_03.npz").exists()  # nothing half-written
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "out")])  # no repository given
