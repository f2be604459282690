"""detect_frame: detectors x segmenters on a rendered scene with known masks."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from geosuction.perception import BoxDetections, Detection, detect_frame, draw_detections

from .test_grabcut import iou, make_scene


def norm_boxes(boxes, shape):
    """Pixel xyxy -> Gemini's [ymin, xmin, ymax, xmax] in 0-1000 (rounded)."""
    h, w = shape
    return [
        [round(y0 / h * 1000), round(x0 / w * 1000), round(y1 / h * 1000), round(x1 / w * 1000)]
        for x0, y0, x1, y1 in boxes
    ]


def matched_iou(masks, gt):
    """Best IoU of each ground-truth mask over the detected masks."""
    return [max((iou(m, g) for m in masks), default=0.0) for g in gt]


def test_plane_detector_is_the_default_without_a_prompt():
    frame, gt, _ = make_scene()
    rgb0 = frame.rgb.copy()
    det = detect_frame(frame, rng=0)
    assert isinstance(det, Detection)
    assert det.detector == "plane" and det.segmenter == "plane"
    assert det.frame.masks.shape[0] == 2 and det.frame.labels == ("object", "object")
    assert min(matched_iou(det.masks, gt)) > 0.9
    for m, (x0, y0, x1, y1) in zip(det.masks, det.boxes_xyxy):
        rows, cols = np.nonzero(m)
        assert (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1) == (x0, y0, x1, y1)
    assert set(det.timings_ms) == {"detector", "segmentation"}
    assert det.frame.meta["detection"]["detector"] == "plane"
    assert frame.masks is None and np.array_equal(frame.rgb, rgb0)  # input untouched


def test_plane_detector_with_grabcut_and_an_ignored_prompt():
    frame, gt, _ = make_scene(seed=2)
    det = detect_frame(
        frame, prompt="milk cartons only", detector="plane", segmenter="grabcut", rng=0
    )
    assert det.segmenter == "grabcut"
    assert min(matched_iou(det.masks, gt)) > 0.9
    assert any("prompt is ignored" in n for n in det.notes)
    assert det.timings_ms["segmentation"] > 0


def test_bad_arguments(tmp_path):
    frame, _, _ = make_scene()
    with pytest.raises(ValueError, match="detector must be one of"):
        detect_frame(frame, detector="yolo")
    with pytest.raises(ValueError, match="segmenter must be one of"):
        detect_frame(frame, segmenter="watershed")
    with pytest.raises(ValueError, match="no such prompt file"):
        detect_frame(frame, prompt_file=tmp_path / "missing.txt")
    (tmp_path / "empty.txt").write_text("  \n")
    with pytest.raises(ValueError, match="is empty"):
        detect_frame(frame, prompt_file=tmp_path / "empty.txt")
    with pytest.raises(ValueError, match="frame must be a geosuction.Frame"):
        detect_frame(frame.rgb)
    with pytest.raises(ValueError, match="labels has 1 entries but there are 2 boxes"):
        BoxDetections(np.zeros((2, 4)), ("a",))


@pytest.fixture
def gemini(monkeypatch):
    pytest.importorskip(
        "google.genai", reason="google-genai not installed: pip install 'geosuction[vlm]'"
    )
    from geosuction.adapters import vlm

    from .test_vlm import GeminiServer

    for var in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    srv = GeminiServer()
    srv.client = vlm.make_client(api_key="k", base_url=srv.url)
    yield srv
    srv.close()


def test_gemini_boxes_become_grabcut_masks(gemini):
    from .test_vlm import reply

    frame, gt, boxes = make_scene(seed=4)
    entries = [{"label": "red carton", "box_2d": b} for b in norm_boxes(boxes[:1], frame.shape)]
    entries += [
        {"label": "blue carton", "box_2d": norm_boxes(boxes[1:], frame.shape)[0]},
        {"label": "broken", "box_2d": [1, 2, 3]},
    ]
    gemini.script.append((200, reply(json.dumps(entries)), 0.0))
    det = detect_frame(frame, prompt="cartons", client=gemini.client, rng=0)
    assert det.detector == "gemini" and det.segmenter == "grabcut"
    assert det.labels == ("red carton", "blue carton")
    assert iou(det.masks[0], gt[0]) > 0.9 and iou(det.masks[1], gt[1]) > 0.9
    assert any("dropped 1 of 3 boxes: 1 malformed" in n for n in det.notes)
    assert det.frame.meta["detection"]["model"] == "gemini-robotics-er-2-preview"
    assert len(gemini.requests) == 1


def test_gemini_nothing_found_gives_zero_masks(gemini):
    from .test_vlm import reply

    frame, _, _ = make_scene()
    gemini.script.append((200, reply("[]"), 0.0))
    det = detect_frame(frame, prompt="plastic wrappings", client=gemini.client)
    assert det.frame.masks.shape == (0,) + frame.shape and det.labels == ()
    assert det.boxes_xyxy.shape == (0, 4)


def test_gemini_errors_propagate_as_detection_errors(gemini):
    from geosuction.perception import DetectionError

    from .test_vlm import error

    frame, _, _ = make_scene()
    gemini.script.append((403, error(403, "PERMISSION_DENIED"), 0.0))
    with pytest.raises(DetectionError, match="HTTP 403"):
        detect_frame(frame, prompt="cartons", client=gemini.client)


def test_draw_detections(tmp_path):
    frame, gt, _ = make_scene()
    det = detect_frame(frame, rng=0)
    img = draw_detections(frame.rgb, det)
    assert img.shape == frame.rgb.shape and img.dtype == np.uint8
    inside = det.masks[0]
    assert np.abs(img[inside].astype(int) - frame.rgb[inside]).mean() > 10
    far = np.zeros(frame.shape, bool)
    far[-10:, :20] = True  # bottom-left corner: no box, no mask
    np.testing.assert_array_equal(img[far], frame.rgb[far])
    with pytest.raises(ValueError, match="masks are"):
        draw_detections(frame.rgb[:10], det)


def test_missing_extras_name_their_pip_commands():
    code = (
        "import sys\n"
        "sys.modules['torch'] = None; sys.modules['google.genai'] = None\n"
        "from geosuction.perception import detect_frame\n"
        "from tools.analytic import make_frame, Plane\n"
        "from geosuction import Intrinsics\n"
        "K = Intrinsics(100., 100., 31.5, 23.5, 64, 48)\n"
        "f = make_frame([Plane((0, 0, -1), 0.5)], K, object_ids=[])\n"
        "for det, seg in (('gemini', None), ('local', None), ('plane', 'sam2')):\n"
        "    try:\n"
        "        detect_frame(f, prompt='x', detector=det, segmenter=seg, client=object())\n"
        "    except ImportError as e:\n"
        "        print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    for extra in ("vlm", "detect", "sam2"):
        assert f"pip install 'geosuction[{extra}]'" in out.stdout, out.stdout + out.stderr


def test_old_import_path_re_exports_the_perception_objects_and_warns():
    import geosuction.detection as old
    import geosuction.perception as new

    for name in new.__all__:
        with pytest.warns(DeprecationWarning, match=f"use geosuction.perception.{name}"):
            assert getattr(old, name) is getattr(new, name), name


def test_mask_boxes_against_hand_built_masks():
    from geosuction.perception import mask_boxes

    masks = np.zeros((3, 6, 8), bool)
    masks[0, 2, 3] = True  # one pixel at row 2, column 3
    masks[1, 1:5, 0:8] = True  # full width
    masks[2, 5, 7] = masks[2, 0, 0] = True  # two opposite corners
    np.testing.assert_array_equal(
        mask_boxes(masks), [[3, 2, 4, 3], [0, 1, 8, 5], [0, 0, 8, 6]]
    )
    assert mask_boxes(np.zeros((0, 6, 8), bool)).shape == (0, 4)
    masks[1] = False
    with pytest.raises(ValueError, match=r"masks\[1\] is empty"):
        mask_boxes(masks)


def test_detection_module_imports_no_optional_package():
    code = (
        "import sys, geosuction, geosuction.perception, geosuction.detection\n"
        "bad = [m for m in ('torch', 'transformers', 'google.genai', 'geosuction.adapters.vlm',\n"
        "       'geosuction.adapters.sam2', 'geosuction.adapters.local_detector')\n"
        "       if m in sys.modules]\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


@pytest.mark.torch
def test_sam2_segmenter_with_a_predictor_object():
    pytest.importorskip("torch", reason="torch not installed")
    pytest.importorskip("transformers", reason="transformers not installed")
    from .test_sam2 import FakeSAM2ImagePredictor

    frame, gt, _ = make_scene()
    fake = FakeSAM2ImagePredictor(favour=[0, 0])
    det = detect_frame(frame, detector="plane", segmenter="sam2", segmenter_model=fake, rng=0)
    assert det.segmenter == "sam2" and fake.images == 1
    # the fake's first output is the whole box, and the boxes are the plane masks' boxes
    assert min(matched_iou(det.masks, gt)) > 0.95


@pytest.mark.torch
def test_local_detector_through_detect_frame():
    pytest.importorskip("torch", reason="torch not installed")
    pytest.importorskip("transformers", reason="transformers not installed")
    from .test_local_detector import tiny_owlv2

    frame, _, _ = make_scene()
    det = detect_frame(
        frame,
        prompt="milk cartons, juice cartons",
        detector="local",
        client=tiny_owlv2(),
        detector_options={"threshold": 0.0},
        rng=0,
    )
    assert det.detector == "local" and det.masks.shape[0] == det.boxes_xyxy.shape[0] >= 1
    assert set(det.labels) <= {"milk cartons", "juice cartons"}
    assert det.scores is not None
