"""Frame.from_arrays: the layouts users hold (OpenCV, gqcnn, ROS arrays), depth-only
frames, and the Frame/Intrinsics API's type and value checks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import geosuction as gs
from geosuction import Frame, Intrinsics

from .conftest import assert_same_grasp
from geosuction.frame import shade_depth
from geosuction.overlay import draw_overlay

K = Intrinsics(fx=200.0, fy=200.0, cx=79.5, cy=59.5, width=160, height=120)


@pytest.fixture(scope="module")
def scene(box_top_scene) -> Frame:
    return box_top_scene


@pytest.fixture(scope="module")
def reference(box_top_reference):
    return box_top_reference


def _same_grasp(a, b, tol_px=2):
    assert_same_grasp(a, b, tol_px)


# --- depth ---------------------------------------------------------------------------------

def test_float_metres_and_h_w_1_depth_give_the_same_frame(scene):
    a = Frame.from_arrays(scene.rgb, scene.depth_m, scene.intrinsics.K, scene.masks)
    b = Frame.from_arrays(scene.rgb, scene.depth_m[..., None].astype(np.float64), scene.intrinsics.K,
                          scene.masks)
    np.testing.assert_array_equal(a.depth_m, scene.depth_m)
    np.testing.assert_array_equal(b.depth_m, scene.depth_m)
    assert a.depth_m.dtype == np.float32 and a.intrinsics == scene.intrinsics


def test_uint16_millimetres_need_a_scale(scene):
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    with pytest.raises(ValueError, match=r"depth is uint16 .*pass depth_scale.*0\.001"):
        Frame.from_arrays(depth=mm, K=K)
    f = Frame.from_arrays(depth=mm, K=K, depth_scale=0.001)
    np.testing.assert_allclose(f.depth_m, scene.depth_m, atol=6e-4)
    assert f.depth_m.dtype == np.float32


def test_float_millimetres_are_refused_and_a_scale_fixes_them(scene):
    with pytest.raises(ValueError, match="looks like millimetres stored as metres"):
        Frame.from_arrays(depth=scene.depth_m * 1000, K=K)
    f = Frame.from_arrays(depth=scene.depth_m * 1000, K=K, depth_scale=np.float32(0.001))
    np.testing.assert_allclose(f.depth_m, scene.depth_m, rtol=1e-6)


@pytest.mark.parametrize("scale, exc, match", [
    (0.0, ValueError, "depth_scale must be a positive"),
    (-1e-3, ValueError, "depth_scale must be a positive"),
    (float("nan"), ValueError, "depth_scale must be a positive"),
    ("0.001", TypeError, "depth_scale must be a real number"),
    (True, TypeError, "depth_scale must be a real number"),
])
def test_bad_depth_scale(scale, exc, match):
    with pytest.raises(exc, match=match):
        Frame.from_arrays(depth=np.ones((120, 160), np.uint16), K=K, depth_scale=scale)


@pytest.mark.parametrize("depth, exc, match", [
    (np.ones((120, 160, 2)), ValueError, r"depth must have shape \(H, W\) or \(H, W, 1\)"),
    (np.ones(160), ValueError, r"depth must have shape"),
    (np.ones((120, 160), bool), ValueError, "got bool"),
    ("depth.png", TypeError, "depth must be an array"),
    (np.full((120, 160), "x"), TypeError, "depth must be an array of numbers"),
])
def test_bad_depth(depth, exc, match):
    with pytest.raises(exc, match=match):
        Frame.from_arrays(depth=depth, K=K)


def test_depth_and_K_are_required():
    with pytest.raises(TypeError, match="needs depth"):
        Frame.from_arrays(K=K)
    with pytest.raises(TypeError, match="needs K"):
        Frame.from_arrays(depth=np.ones((120, 160)))


# --- intrinsics ----------------------------------------------------------------------------

@pytest.mark.parametrize("form", ["3x3", "flat9", "fxfycxcy", "intrinsics", "list"])
def test_K_forms_agree(scene, form):
    Km = scene.intrinsics.K
    value = {"3x3": Km, "flat9": Km.ravel(), "fxfycxcy": (200.0, 200.0, 79.5, 59.5),
             "intrinsics": scene.intrinsics, "list": Km.ravel().tolist()}[form]
    assert Frame.from_arrays(depth=scene.depth_m, K=value).intrinsics == scene.intrinsics


@pytest.mark.parametrize("value, match", [
    (np.eye(2), r"K must be a \(3, 3\) matrix, a flat 9-list"),
    ([1, 2, 3], r"got shape \(3,\)"),
    ([200, 0, 500, 0, 200, 59.5, 0, 0, 1], "principal point .* lies outside the 160x120 image"),
    ([0, 0, 79.5, 0, 200, 59.5, 0, 0, 1], "focal length must be positive"),
    ([200, 3, 79.5, 0, 200, 59.5, 0, 0, 1], "skew"),
    (Intrinsics(200.0, 200.0, 79.5, 59.5, 320, 240), "intrinsics are for 320x240"),
])
def test_bad_K_is_named(value, match):
    with pytest.raises(ValueError, match=match):
        Frame.from_arrays(depth=np.ones((120, 160), np.float32), K=value)


def test_K_of_the_wrong_type():
    with pytest.raises(TypeError, match="K must be an array"):
        Frame.from_arrays(depth=np.ones((120, 160), np.float32), K="fx=200")


# --- images --------------------------------------------------------------------------------

def test_bgr_flag_and_encodings_flip_to_rgb(scene):
    bgr = np.ascontiguousarray(scene.rgb[..., ::-1])
    bgra = cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA)
    rgba = cv2.cvtColor(scene.rgb, cv2.COLOR_RGB2RGBA)
    for kwargs, image in [({"bgr": True}, bgr), ({"encoding": "bgr8"}, bgr),
                          ({"encoding": "BGRA8"}, bgra), ({"bgr": True}, bgra),
                          ({}, rgba), ({"encoding": "rgba8"}, rgba), ({"encoding": "rgb8"}, scene.rgb),
                          ({}, scene.rgb)]:
        f = Frame.from_arrays(image, scene.depth_m, K, **kwargs)
        np.testing.assert_array_equal(f.rgb, scene.rgb, err_msg=str(kwargs))
        assert f.has_rgb
    np.testing.assert_array_equal(bgr, scene.rgb[..., ::-1])  # the input was not touched


def test_grey_images(scene):
    grey = cv2.cvtColor(scene.rgb, cv2.COLOR_RGB2GRAY)
    for image, kwargs in [(grey, {}), (grey[..., None], {}), (grey, {"encoding": "mono8"}),
                          (grey.astype(np.uint16) * 257, {"encoding": "mono16"}),
                          (grey.astype(np.float32) / 255.0, {})]:
        f = Frame.from_arrays(image, scene.depth_m, K, **kwargs)
        assert f.rgb.shape == (120, 160, 3)
        for c in range(3):
            np.testing.assert_array_equal(f.rgb[..., c], grey)


@pytest.mark.parametrize("image, kwargs, match", [
    (np.zeros((120, 160, 3), np.uint8), {"encoding": "bgra8"}, "3 channel.*'bgra8' has 4"),
    (np.zeros((120, 160, 3), np.uint8), {"encoding": "yuv422"}, "encoding 'yuv422' is not supported"),
    (np.zeros((120, 160, 3), np.uint8), {"encoding": "rgb8", "bgr": True}, "contradicts"),
    (np.zeros((120, 160, 2), np.uint8), {}, r"rgb must have shape \(H, W\), \(H, W, 1\)"),
    (np.zeros((60, 80, 3), np.uint8), {}, "rgb is 60x80 but depth is 120x160"),
    (np.full((120, 160, 3), 2.0, np.float32), {}, r"float dtype must hold intensities in \[0, 1\]"),
    (np.zeros((120, 160, 3), np.int32), {}, "rgb must be uint8, uint16 or float"),
])
def test_bad_images_are_named(image, kwargs, match):
    with pytest.raises(ValueError, match=match):
        Frame.from_arrays(image, np.ones((120, 160), np.float32), K, **kwargs)


def test_bgr_must_be_a_bool():
    with pytest.raises(TypeError, match="bgr must be a bool"):
        Frame.from_arrays(np.zeros((120, 160, 3), np.uint8), np.ones((120, 160)), K, bgr="yes")


# --- masks ---------------------------------------------------------------------------------

def test_mask_layouts_agree(scene):
    m = scene.masks[0]
    forms = {
        "bool": scene.masks,
        "0/1 uint8": scene.masks.astype(np.uint8),
        "0/255 uint8 (N,H,W)": scene.masks.astype(np.uint8) * 255,
        "gqcnn 0/255 (H,W)": m.astype(np.uint8) * 255,
        "gqcnn 0/255 (H,W,1)": (m.astype(np.uint8) * 255)[..., None],
        "bool (H,W)": m,
        "label image": m.astype(np.int32) * 7,
        "float 0/1": scene.masks.astype(np.float32),
    }
    for name, masks in forms.items():
        f = Frame.from_arrays(scene.rgb, scene.depth_m, K, masks)
        assert f.masks.dtype == np.bool_ and f.masks.shape == (1, 120, 160), name
        np.testing.assert_array_equal(f.masks[0], m, err_msg=name)


def test_label_image_gives_one_mask_per_label_in_order():
    labels = np.zeros((120, 160), np.uint16)
    labels[10:20, 10:20] = 5
    labels[50:60, 50:60] = 2
    labels[90:100, 90:100] = 300
    f = Frame.from_arrays(depth=np.full((120, 160), 0.5), K=K, masks=labels)
    assert f.n_objects == 3 and f.meta["mask_ids"] == [2, 5, 300]
    assert f.masks[0, 55, 55] and f.masks[1, 15, 15] and f.masks[2, 95, 95]
    assert not f.masks[:, 0, 0].any()
    empty = Frame.from_arrays(depth=np.full((120, 160), 0.5), K=K, masks=np.zeros((120, 160), int))
    assert empty.n_objects == 0


@pytest.mark.parametrize("masks, match", [
    (np.zeros((1, 60, 80), bool), "masks have size 60x80 but the depth is 120x160"),
    (np.zeros((60, 80), np.uint8), "label image.* is 60x80"),
    (np.full((2, 120, 160), 3, np.uint8), r"masks must be bool, 0/1 or 0/255.*values in \[3, 3\]"),
    (np.full((120, 160), -1, np.int32), "negative labels"),
    (np.arange(120 * 160).reshape(120, 160), "distinct labels, more than 256"),
    (np.full((120, 160), 0.5), "whole-number labels"),
])
def test_bad_masks_are_named(masks, match):
    with pytest.raises(ValueError, match=match):
        Frame.from_arrays(depth=np.full((120, 160), 0.5), K=K, masks=masks)


# --- depth-only frames ---------------------------------------------------------------------

def test_depth_only_frame_renders_the_depth(scene):
    f = Frame.from_arrays(depth=scene.depth_m, K=K, masks=scene.masks)
    assert not f.has_rgb and f.meta["rgb_source"] == "depth"
    assert f.rgb.shape == (120, 160, 3) and f.rgb.dtype == np.uint8
    np.testing.assert_array_equal(f.rgb, shade_depth(scene.depth_m, K))
    top = f.rgb[60, 80, 0]
    floor = f.rgb[5, 5, 0]
    assert top > floor > 0  # near is bright
    same = Frame(None, scene.depth_m, K)  # the plain constructor takes None too
    np.testing.assert_array_equal(same.rgb, f.rgb)


def test_depth_only_frame_scores_like_the_colour_frame(scene, reference):
    f = Frame.from_arrays(depth=scene.depth_m, K=K, masks=scene.masks)
    _same_grasp(gs.score_frame(f, method="sobel", rng=0), reference, tol_px=0)


def test_depth_only_overlay_shades_the_depth(scene, reference):
    f = Frame.from_arrays(depth=scene.depth_m, K=K, masks=scene.masks)
    img = draw_overlay(f, reference, legend=False, caption="")  # no strips, no colour bar
    assert img.shape == (120, 160, 3)
    outside = ~scene.masks[0]
    # the support is a grey shading of the depth: neither black nor the colour frame's RGB
    # (but for the grasp's label box beside the ring)
    assert np.mean(img[outside][:, 0] == img[outside][:, 1]) > 0.9
    assert img[outside].mean() > 40


def test_shade_depth_marks_invalid_pixels_black_and_slopes_darker():
    d = np.full((40, 40), 0.5, np.float32)
    d[:, 20:] = 0.5 + 0.004 * np.arange(20)  # a 45-degree-ish ramp at f=200 px
    d[0, 0] = np.nan
    d[1, 1] = 0
    g = shade_depth(d, Intrinsics(200.0, 200.0, 19.5, 19.5, 40, 40))[..., 0]
    assert g[0, 0] == 0 and g[1, 1] == 0
    assert g[20, 5] > g[20, 30]


def test_replace_rerenders_a_depth_only_frame_and_a_new_rgb_makes_a_colour_frame(scene):
    f = Frame.from_arrays(depth=scene.depth_m, K=K)
    g = f.replace(depth_m=scene.depth_m + 0.1)
    assert not g.has_rgb
    np.testing.assert_array_equal(g.rgb, shade_depth(scene.depth_m + 0.1, K))
    h = f.replace(rgb=scene.rgb)
    assert h.has_rgb and "rgb_source" not in h.meta
    assert f.with_masks(scene.masks).has_rgb is False


# --- every layout scores through the public API ------------------------------------------------

def test_foreign_layouts_score_like_the_npz_frame(scene, reference):
    mm = np.rint(scene.depth_m * 1000).astype(np.uint16)
    opencv = Frame.from_arrays(np.ascontiguousarray(scene.rgb[..., ::-1]), scene.depth_m,
                               scene.intrinsics.K, scene.masks, bgr=True)
    gqcnn = Frame.from_arrays(depth=scene.depth_m[..., None], K=scene.intrinsics.K,
                              masks=scene.masks[0].astype(np.uint8) * 255)
    ros = Frame.from_arrays(cv2.cvtColor(scene.rgb, cv2.COLOR_RGB2BGRA), mm,
                            scene.intrinsics.K.ravel().tolist(), scene.masks,
                            depth_scale=0.001, encoding="bgra8")
    _same_grasp(gs.score_frame(opencv, method="sobel", rng=0), reference, tol_px=0)
    _same_grasp(gs.score_frame(gqcnn, method="sobel", rng=0), reference, tol_px=0)
    _same_grasp(gs.score_frame(ros, method="sobel", rng=0), reference, tol_px=3)


# --- Frame / Intrinsics API validation ----------------------------------------------------------

def test_frame_type_errors_name_the_argument(scene):
    with pytest.raises(TypeError, match="intrinsics must be a geosuction.Intrinsics, got NoneType"):
        Frame(scene.rgb, scene.depth_m, None)
    with pytest.raises(TypeError, match="intrinsics must be a geosuction.Intrinsics, got ndarray"):
        Frame(scene.rgb, scene.depth_m, K.K)
    with pytest.raises(TypeError, match="depth_m must be an array, got NoneType"):
        Frame(scene.rgb, None, K)
    with pytest.raises(TypeError, match="rgb must be an array, got str"):
        Frame("rgb.png", scene.depth_m, K)
    with pytest.raises(TypeError, match="meta must be a dict"):
        Frame(scene.rgb, scene.depth_m, K, meta=["x"])
    with pytest.raises(TypeError, match="labels must be a sequence of str, got str"):
        Frame(scene.rgb, scene.depth_m, K, masks=scene.masks, labels="carton")
    with pytest.raises(TypeError, match="timestamp_s must be a real number"):
        Frame(scene.rgb, scene.depth_m, K, timestamp_s="now")
    with pytest.raises(TypeError, match="cam2base must be an array"):
        Frame(scene.rgb, scene.depth_m, K, cam2base="identity")


def test_frame_accepts_numpy_scalars(scene):
    f = Frame(scene.rgb, scene.depth_m, K, timestamp_s=np.float32(1.5))
    assert f.timestamp_s == 1.5 and type(f.timestamp_s) is float


@pytest.mark.parametrize("kwargs, exc, match", [
    ({"width": 2.5}, ValueError, "width must be a whole number of pixels, got 2.5"),
    ({"width": float("inf")}, ValueError, "width must be a whole number of pixels, got inf"),
    ({"height": float("nan")}, ValueError, "height must be a whole number"),
    ({"width": 0}, ValueError, "image size must be positive"),
    ({"width": "640"}, TypeError, "width must be an integer, got str"),
    ({"width": True}, TypeError, "width must be an integer, got bool"),
    ({"width": None}, TypeError, "width must be an integer, got NoneType"),
    ({"fx": None}, TypeError, "fx must be a real number, got NoneType"),
    ({"fx": "500"}, TypeError, "fx must be a real number, got str"),
    ({"fx": float("inf")}, ValueError, "fx must be finite"),
    ({"fy": -1.0}, ValueError, "focal length must be positive"),
    ({"cx": [1.0]}, TypeError, "cx must be a real number, got list"),
])
def test_intrinsics_validation(kwargs, exc, match):
    args = {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        Intrinsics(**args)


def test_intrinsics_accept_numpy_scalars_and_store_python_numbers():
    k = Intrinsics(np.float32(500), np.float64(500), np.int64(320), 240.0,
                   np.int64(640), np.float32(480.0))
    assert (k.fx, k.cx, k.width, k.height) == (500.0, 320.0, 640, 480)
    assert type(k.fx) is float and type(k.width) is int and type(k.height) is int
    assert Intrinsics.from_K(k.K, np.int32(640), 480.0) == k
