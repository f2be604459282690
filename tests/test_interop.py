"""Interop: frames from Open3D objects (built with Open3D itself) and from ROS 2
sensor_msgs dicts in exactly their field layout; results to Open3D geometry."""

from __future__ import annotations

import array
import logging
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

import geosuction as gs
from geosuction import Frame, Intrinsics

from .conftest import assert_same_grasp
from geosuction.interop.ros import frame_from_ros, image_from_ros

K = Intrinsics(fx=200.0, fy=200.0, cx=79.5, cy=59.5, width=160, height=120)


@pytest.fixture(scope="module")
def scene(box_top_scene) -> Frame:
    return box_top_scene


@pytest.fixture(scope="module")
def reference(box_top_reference):
    return box_top_reference


def _close_grasp(result, reference, tol_px=3):
    assert_same_grasp(result, reference, tol_px)


def test_interop_package_imports_neither_open3d_nor_ros():
    code = ("import sys, geosuction, geosuction.interop, geosuction.interop.ros; "
            "print(sorted(m for m in ('open3d', 'rclpy', 'rosbags', 'sensor_msgs') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# --- ROS 2 ----------------------------------------------------------------------------------

def _image_msg(arr, encoding, *, pad=0, big=False, stamp=(1700000000, 250000000)):
    """A sensor_msgs/msg/Image as rosidl_runtime_py.message_to_ordereddict gives it."""
    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    dt = arr.dtype.newbyteorder(">" if big else "<")
    rows = arr.astype(dt).reshape(h, -1).view(np.uint8)
    if pad:
        rows = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1)
    return {
        "header": {"stamp": {"sec": stamp[0], "nanosec": stamp[1]}, "frame_id": "camera_color_optical_frame"},
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": int(big),
        "step": rows.shape[1],
        "data": rows.tobytes(),
    }


def _camera_info(intr: Intrinsics):
    """A sensor_msgs/msg/CameraInfo dict (ROS 2 field names)."""
    return {
        "header": {"stamp": {"sec": 1700000000, "nanosec": 250000000}, "frame_id": "camera_color_optical_frame"},
        "height": intr.height,
        "width": intr.width,
        "distortion_model": "plumb_bob",
        "d": [0.0, 0.0, 0.0, 0.0, 0.0],
        "k": intr.K.ravel().tolist(),
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def test_ros_16uc1_bgr8_frame_scores_like_the_original(scene, reference):
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    f = frame_from_ros(_image_msg(scene.rgb[..., ::-1], "bgr8"), _image_msg(mm, "16UC1"),
                       _camera_info(K), masks=scene.masks)
    np.testing.assert_array_equal(f.rgb, scene.rgb)
    np.testing.assert_allclose(f.depth_m, mm * 0.001, rtol=1e-6)
    assert f.intrinsics == K
    assert f.timestamp_s == pytest.approx(1700000000.25)
    assert f.meta["frame_id"] == "camera_color_optical_frame"
    assert f.meta["depth_encoding"] == "16uc1" and f.meta["image_encoding"] == "bgr8"
    _close_grasp(gs.score_frame(f, method="sobel", rng=0), reference)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_ros_colour_encodings_with_row_padding(scene, encoding):
    rgb = scene.rgb
    if encoding == "mono8":
        arr = rgb[..., 1]
    else:
        arr = rgb[..., ::-1] if encoding.startswith("bgr") else rgb
        if encoding.endswith("a8"):
            arr = np.concatenate([arr, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    depth = _image_msg(scene.depth_m, "32FC1", pad=8)
    f = frame_from_ros(_image_msg(arr, encoding, pad=4), depth, _camera_info(K))
    if encoding == "mono8":
        np.testing.assert_array_equal(f.rgb[..., 0], rgb[..., 1])
    else:
        np.testing.assert_array_equal(f.rgb, rgb)
    np.testing.assert_array_equal(f.depth_m, scene.depth_m)


def test_ros_message_objects_big_endian_and_array_data(scene):
    """rclpy gives objects with array.array data; rosbags numpy arrays; ROS 1 capital K."""
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    d = _image_msg(mm, "16UC1", big=True)
    d["header"] = SimpleNamespace(stamp=SimpleNamespace(sec=5, nanosec=0), frame_id="cam")
    d["data"] = array.array("B", d["data"])
    depth_obj = SimpleNamespace(**d)
    img = _image_msg(scene.rgb, "rgb8")
    img["data"] = np.frombuffer(img["data"], np.uint8)
    info = _camera_info(K)
    info["K"] = info.pop("k")
    f = frame_from_ros(SimpleNamespace(**img), depth_obj, SimpleNamespace(**info))
    np.testing.assert_allclose(f.depth_m, mm * 0.001, rtol=1e-6)
    np.testing.assert_array_equal(f.rgb, scene.rgb)
    assert f.timestamp_s == 5.0 and f.meta["frame_id"] == "cam"


def test_ros_depth_only_with_a_gqcnn_mask(scene, reference):
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    f = frame_from_ros(None, _image_msg(mm, "16UC1"), _camera_info(K),
                       masks=scene.masks[0].astype(np.uint8) * 255)
    assert not f.has_rgb and f.n_objects == 1
    _close_grasp(gs.score_frame(f, method="sobel", rng=0), reference)


def test_ros_list_data_as_message_to_ordereddict_gives_it():
    depth = np.full((4, 6), 0.75, np.float32)
    msg = _image_msg(depth, "32FC1")
    msg["data"] = list(msg["data"])
    info = _camera_info(Intrinsics(100.0, 100.0, 2.5, 1.5, 6, 4))
    f = frame_from_ros(None, msg, info)
    assert f.shape == (4, 6) and float(f.depth_m[2, 3]) == 0.75


def test_ros_distortion_is_warned_and_kept(caplog):
    info = _camera_info(Intrinsics(100.0, 100.0, 2.5, 1.5, 6, 4))
    info["d"] = [0.1, -0.05, 0.0, 0.0, 0.0]
    with caplog.at_level(logging.WARNING, logger="geosuction.interop.ros"):
        f = frame_from_ros(None, _image_msg(np.full((4, 6), 500, np.uint16), "16UC1"), info)
    assert "non-zero distortion" in caplog.text
    assert f.meta["distortion"][0] == pytest.approx(0.1)


@pytest.mark.parametrize("change, exc, match", [
    (lambda d, i: d.update(encoding="rgb8"), ValueError, "'rgb8' is not a depth encoding"),
    (lambda d, i: d.update(step=4), ValueError, "step is 4 bytes but a row of 6 pixels needs 12"),
    (lambda d, i: d.update(data=d["data"][:-2]), ValueError, "data has 46 bytes"),
    (lambda d, i: d.update(height=0), ValueError, "height must be positive"),
    (lambda d, i: d.update(width="6"), TypeError, "width must be an integer"),
    (lambda d, i: d.pop("encoding"), ValueError, "depth_msg has no field 'encoding'"),
    (lambda d, i: d.update(data=3.5), TypeError, "data must be bytes"),
    (lambda d, i: d.update(data=[300] * 48), ValueError, "list of 0..255 ints"),
    (lambda d, i: i.update(width=8), ValueError, "camera_info is for 8x4 but the depth image is 6x4"),
    (lambda d, i: i.update(k=[1, 2, 3]), ValueError, r"K must be a \(3, 3\) matrix"),
    (lambda d, i: i.pop("k"), ValueError, "camera_info has no field 'k'"),
])
def test_ros_bad_messages_are_named(change, exc, match):
    d = _image_msg(np.full((4, 6), 500, np.uint16), "16UC1")
    info = _camera_info(Intrinsics(100.0, 100.0, 2.5, 1.5, 6, 4))
    change(d, info)
    with pytest.raises(exc, match=match):
        frame_from_ros(None, d, info)


def test_ros_image_size_and_encoding_checks():
    d = _image_msg(np.full((4, 6), 500, np.uint16), "16UC1")
    info = _camera_info(Intrinsics(100.0, 100.0, 2.5, 1.5, 6, 4))
    with pytest.raises(ValueError, match="image_msg is 3x2 but depth_msg is 6x4"):
        frame_from_ros(_image_msg(np.zeros((2, 3, 3), np.uint8), "rgb8"), d, info)
    with pytest.raises(ValueError, match="'yuv422' is not supported"):
        frame_from_ros(_image_msg(np.zeros((4, 6, 2), np.uint8), "yuv422"), d, info)
    with pytest.raises(TypeError, match="needs depth_msg"):
        frame_from_ros(None, None, info)
    arr, enc = image_from_ros(_image_msg(np.zeros((4, 6, 3), np.uint8), "8UC3"))
    assert enc == "bgr8" and arr.shape == (4, 6, 3)


# --- Open3D ---------------------------------------------------------------------------------

try:
    import open3d as o3d
except ImportError:  # the ROS tests above still run without the 'sim' extra
    o3d = None

needs_open3d = pytest.mark.skipif(o3d is None, reason="Open3D is in the 'sim' extra")


def _o3d_intrinsic(intr: Intrinsics):
    return o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)


def _rgbd(scene, **kwargs):
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(scene.rgb)), o3d.geometry.Image(mm), **kwargs)


@needs_open3d
def test_pinhole_camera_intrinsic_is_accepted_by_from_arrays(scene):
    f = Frame.from_arrays(scene.rgb, scene.depth_m, _o3d_intrinsic(K))
    assert f.intrinsics == K
    # the plain constructor says where the Open3D intrinsic goes instead of failing on 'cx' later
    with pytest.raises(TypeError, match="got PinholeCameraIntrinsic .*Frame.from_arrays"):
        Frame(scene.rgb, scene.depth_m, _o3d_intrinsic(K))
    with pytest.raises(ValueError, match="PinholeCameraIntrinsic\\) is for 320x240"):
        Frame.from_arrays(scene.rgb, scene.depth_m,
                          o3d.camera.PinholeCameraIntrinsic(320, 240, 200, 200, 159.5, 119.5))


@needs_open3d
def test_rgbd_image_with_colour(scene, reference):
    f = Frame.from_open3d(_rgbd(scene, convert_rgb_to_intensity=False), _o3d_intrinsic(K),
                          masks=scene.masks)
    np.testing.assert_array_equal(f.rgb, scene.rgb)
    np.testing.assert_allclose(f.depth_m, np.rint(scene.depth_m * 1000) / 1000, rtol=1e-6)
    _close_grasp(gs.score_frame(f, method="sobel", rng=0), reference)


@needs_open3d
def test_rgbd_image_with_the_default_intensity(scene, reference):
    rgbd = _rgbd(scene)  # convert_rgb_to_intensity=True: a float32 grey image in [0, 1]
    assert np.asarray(rgbd.color).dtype == np.float32
    f = Frame.from_open3d(rgbd, K, masks=scene.masks)
    assert f.has_rgb and f.rgb.shape == (120, 160, 3)
    np.testing.assert_array_equal(f.rgb[..., 0], f.rgb[..., 2])
    _close_grasp(gs.score_frame(f, method="sobel", rng=0), reference)


@needs_open3d
def test_rgbd_depth_trunc_marks_far_pixels_invalid(scene):
    f = Frame.from_open3d(_rgbd(scene, depth_trunc=0.59), _o3d_intrinsic(K))
    assert f.valid.sum() == (scene.depth_m <= 0.59).sum()
    assert 0 < f.valid.sum() < f.valid.size


@pytest.mark.parametrize("valid_only", [True, False])
@needs_open3d
def test_point_cloud_from_rgbd_is_organised_back(scene, reference, valid_only):
    rgbd = _rgbd(scene, convert_rgb_to_intensity=False)
    pcd = o3d.geometry.PointCloud.create_from_rgbd_image(
        rgbd, _o3d_intrinsic(K), project_valid_depth_only=valid_only)
    f = Frame.from_open3d(pcd, _o3d_intrinsic(K), masks=scene.masks)
    np.testing.assert_allclose(f.depth_m, np.asarray(rgbd.depth), rtol=1e-6)
    np.testing.assert_array_equal(f.rgb, scene.rgb)
    _close_grasp(gs.score_frame(f, method="sobel", rng=0), reference)


@needs_open3d
def test_point_cloud_with_holes_and_no_colours(scene):
    depth = scene.depth_m.copy()
    depth[:10] = 0  # holes: Open3D drops these points
    img = o3d.geometry.Image(depth)
    pcd = o3d.geometry.PointCloud.create_from_depth_image(img, _o3d_intrinsic(K), depth_scale=1.0)
    f = Frame.from_open3d(pcd, K)
    assert not f.has_rgb
    assert not f.valid[:10].any() and f.valid[10:].all()
    np.testing.assert_allclose(f.depth_m[10:], depth[10:], rtol=1e-6)


@needs_open3d
def test_point_clouds_that_cannot_be_organised_are_refused(scene):
    pcd = o3d.geometry.PointCloud.create_from_rgbd_image(_rgbd(scene), _o3d_intrinsic(K))
    flipped = o3d.geometry.PointCloud(pcd)
    flipped.transform([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]])
    with pytest.raises(ValueError, match="cannot be organised.*flipped for display"):
        Frame.from_open3d(flipped, K)
    down = pcd.voxel_down_sample(0.005)
    with pytest.raises(ValueError, match="cannot be organised.*do not lie on a pixel ray"):
        Frame.from_open3d(down, K)
    with pytest.raises(ValueError, match="the point cloud is empty"):
        Frame.from_open3d(o3d.geometry.PointCloud(), K)


@needs_open3d
def test_from_open3d_type_errors(scene):
    pcd = o3d.geometry.PointCloud.create_from_rgbd_image(_rgbd(scene), _o3d_intrinsic(K))
    with pytest.raises(TypeError, match="intrinsic must carry the image size"):
        Frame.from_open3d(pcd, K.K)
    with pytest.raises(TypeError, match="must be an open3d.geometry.RGBDImage or PointCloud"):
        Frame.from_open3d(np.zeros((3, 3)), K)


@needs_open3d
def test_tensor_rgbd_image(scene):
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    rgbd = o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(np.ascontiguousarray(scene.rgb)),
                                    o3d.t.geometry.Image(mm))
    with pytest.raises(ValueError, match="depth is uint16 .*pass depth_scale"):
        Frame.from_open3d(rgbd, K)  # the tensor API keeps the raw depth units
    f = Frame.from_open3d(rgbd, K, depth_scale=1e-3)
    np.testing.assert_array_equal(f.rgb, scene.rgb)
    np.testing.assert_allclose(f.depth_m, mm * 1e-3, rtol=1e-6)
    # Open3D's own spelling: its depth_scale is units per metre
    g = Frame.from_open3d(rgbd, K, depth_units_per_m=1000.0)
    np.testing.assert_allclose(g.depth_m, f.depth_m, rtol=1e-6)


@needs_open3d
def test_to_open3d_cloud_coloured_by_score_and_a_cup_at_each_grasp(scene, reference):
    from geosuction.interop.open3d import cup_mesh, frame_from_open3d, score_cloud, to_open3d

    assert frame_from_open3d == Frame.from_open3d
    geoms = to_open3d(reference, scene)
    cloud, cups = geoms[0], geoms[1:]
    assert isinstance(cloud, o3d.geometry.PointCloud)
    assert len(cloud.points) == int(scene.valid.sum())
    assert len(cups) == reference.n_grasps == 1
    # scored pixels carry the turbo colour, the support the dimmed RGB
    smap = reference.score_map[scene.valid]
    colors = np.asarray(cloud.colors)
    scored = np.isfinite(smap)
    np.testing.assert_allclose(colors[~scored], scene.rgb[scene.valid][~scored] * 0.6 / 255)
    assert not np.allclose(colors[scored], scene.rgb[scene.valid][scored] * 0.6 / 255)
    # the cup: a cylinder of the cup's diameter on the contact point, along the approach
    g = reference.objects[0].grasp
    cup = cups[0]
    assert isinstance(cup, o3d.geometry.TriangleMesh)
    v = np.asarray(cup.vertices)
    local = (v - g.point_m) @ g.grasp2cam[:3, :3]  # vertices in the grasp frame
    d = reference.params["cup_diameter_m"]
    assert np.hypot(local[:, 0], local[:, 1]).max() == pytest.approx(d / 2, rel=1e-6)
    assert local[:, 2].max() == pytest.approx(0.0, abs=1e-9)
    assert local[:, 2].min() == pytest.approx(-0.005, rel=1e-6)
    assert np.allclose(np.asarray(cup.vertex_colors), [0.16, 0.86, 0.16])
    with_cands = to_open3d(reference, scene, candidates=True)
    assert len(with_cands) == 2 + len(reference.objects[0].candidates) - 1
    assert len(score_cloud(reference, scene).points) == len(cloud.points)
    with pytest.raises(ValueError, match="cup_diameter_m must be a positive"):
        cup_mesh(g, 0.0)
    with pytest.raises(TypeError, match="result must be a FrameResult"):
        score_cloud(scene, scene)


# ---------------------------------------------------------------- depth_scale: metres per unit


def test_an_open3d_depth_scale_is_named_as_the_inverse(scene):
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    # 1000 is Open3D's / GraspNet's depth_scale (units per metre), ours is metres per unit
    with pytest.raises(ValueError, match=r"depth_scale is metres per depth unit .*got 1000: .*"
                                         r"Open3D's or GraspNet's depth_scale, which is units per "
                                         r"metre \(the inverse\); pass depth_scale=0.001 or "
                                         r"depth_units_per_m=1000"):
        Frame.from_arrays(depth=mm, K=K, depth_scale=1000)
    f = Frame.from_arrays(depth=mm, K=K, depth_units_per_m=1000)
    np.testing.assert_allclose(f.depth_m, mm * 1e-3, rtol=1e-6)
    with pytest.raises(ValueError, match="not both"):
        Frame.from_arrays(depth=mm, K=K, depth_scale=0.001, depth_units_per_m=1000)
    with pytest.raises(ValueError, match="depth_units_per_m must be a positive"):
        Frame.from_arrays(depth=mm, K=K, depth_units_per_m=0)
    with pytest.raises(ValueError, match="or depth_units_per_m"):
        Frame.from_arrays(depth=mm, K=K)  # no scale: both spellings are offered


def test_ros_depth_units_per_m_overrides_the_encoding(scene):
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    msg = _image_msg(mm, "16UC1")
    f = frame_from_ros(None, msg, _camera_info(K), depth_units_per_m=2000)  # half-millimetres
    np.testing.assert_allclose(f.depth_m, mm / 2000, rtol=1e-6)


def test_npz_depth_raw_with_either_scale_key(scene, tmp_path):
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    base = {"rgb": scene.rgb, "depth_raw": mm, "K": K.K}
    np.savez(tmp_path / "o3d.npz", **base, depth_units_per_m=np.float64(1000))
    f = gs.read_frame(tmp_path / "o3d.npz")
    np.testing.assert_allclose(f.depth_m, mm * 1e-3, rtol=1e-6)
    assert "ignored_keys" not in f.meta
    np.savez(tmp_path / "inverted.npz", **base, depth_scale=np.float64(1000))
    with pytest.raises(ValueError, match="units per metre .*depth_units_per_m=1000"):
        gs.read_frame(tmp_path / "inverted.npz")
    np.savez(tmp_path / "none.npz", **base)
    with pytest.raises(ValueError, match="depth_raw needs 'depth_scale' .* or 'depth_units_per_m'"):
        gs.read_frame(tmp_path / "none.npz")
    np.savez(tmp_path / "both.npz", **base, depth_scale=np.float64(0.001),
             depth_units_per_m=np.float64(1000))
    with pytest.raises(ValueError, match="not both"):
        gs.read_frame(tmp_path / "both.npz")


# ---------------------------------------------------------------- grasps as ROS poses


def test_grasp_pose_round_trips_through_ros_message_objects(scene, reference):
    from geosuction.pose import ros_pose_to_matrix

    g = next(o.grasp for o in reference.objects if o.grasp is not None)
    d = g.ros_pose(camera_frame="camera_color_optical_frame")["camera"]
    # the shape rclpy / rosbags messages have: attributes instead of keys
    msg = SimpleNamespace(header=SimpleNamespace(frame_id=d["header"]["frame_id"]),
                          pose=SimpleNamespace(
                              position=SimpleNamespace(**d["pose"]["position"]),
                              orientation=SimpleNamespace(**d["pose"]["orientation"])))
    np.testing.assert_allclose(ros_pose_to_matrix(msg), g.grasp2cam, atol=1e-12)
    assert msg.header.frame_id == "camera_color_optical_frame"
    with pytest.raises(ValueError, match="no field 'orientation'"):
        ros_pose_to_matrix({"position": {"x": 0, "y": 0, "z": 0}})
