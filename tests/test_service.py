"""The service layer: detect_files on real files (rendered scenes with known masks)."""

from __future__ import annotations

import numpy as np
import pytest

from geosuction.io import read_frame, write_frame
from geosuction.perception import detect_frame
from geosuction.service import DetectReport, detect_files

from .test_grabcut import iou, make_scene


@pytest.fixture
def frames(tmp_path):
    """Two scene files with different noise (seeds 1 and 4), and their truths."""
    paths, truths = [], []
    for seed in (1, 4):
        frame, gt, _ = make_scene(seed=seed)
        paths.append(write_frame(tmp_path / f"scene{seed}.npz", frame))
        truths.append(gt)
    return paths, truths


def test_detect_files_writes_each_frame_with_its_masks(frames, tmp_path):
    paths, truths = frames
    outs = [tmp_path / "a_masks.npz", tmp_path / "b_masks.npz"]
    pngs = [tmp_path / "a.png", None]
    reports = detect_files(paths, outs, overlays=pngs, detector="plane", segmenter="grabcut", rng=0)
    assert [r.path for r in reports] == paths and all(isinstance(r, DetectReport) for r in reports)
    for report, out, gt in zip(reports, outs, truths):
        assert report.error is None and report.n_objects == 2
        written = read_frame(out)
        assert written.labels == ("object", "object")
        assert all(max(iou(m, g) for m in written.masks) > 0.9 for g in gt)
        np.testing.assert_array_equal(written.masks, report.detection.masks)
    assert pngs[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "overlay" in reports[0].to_dict() and "overlay" not in reports[1].to_dict()
    assert reports[1].to_dict()["out"] == str(outs[1])


def test_a_seed_gives_each_file_the_result_it_has_alone(frames, tmp_path):
    paths, _ = frames
    both = detect_files(paths, [tmp_path / "x.npz", tmp_path / "y.npz"], segmenter="grabcut", rng=7)
    (alone,) = detect_files(paths[1:], [tmp_path / "z.npz"], segmenter="grabcut", rng=7)
    np.testing.assert_array_equal(both[1].detection.masks, alone.detection.masks)
    direct = detect_frame(read_frame(paths[1]), segmenter="grabcut", rng=7)
    np.testing.assert_array_equal(alone.detection.masks, direct.masks)


def test_one_bad_file_does_not_stop_the_others(frames, tmp_path):
    paths, _ = frames
    missing = tmp_path / "nope.npz"
    outs = [tmp_path / "1.npz", tmp_path / "2.npz", tmp_path / "no_dir" / "3.npz"]
    reports = detect_files([missing, paths[0], paths[1]], outs)
    assert "no such frame file" in reports[0].error and reports[0].detection is None
    assert reports[1].error is None and outs[1].exists()
    # the output directory is checked before the detector runs
    assert reports[2].error.startswith("out: output directory does not exist")
    assert reports[2].detection is None and reports[2].n_objects == 0
    assert not outs[0].exists() and not outs[2].parent.exists()
    assert reports[0].to_dict() == {"frame": str(missing), "out": str(outs[0]),
                                    "error": reports[0].error}


def test_output_may_replace_its_input(frames):
    paths, _ = frames
    assert read_frame(paths[0]).masks is None
    (report,) = detect_files(paths[:1], paths[:1], rng=0)
    assert report.error is None and read_frame(paths[0]).masks.shape[0] == 2


def test_misuse_raises_before_any_file_is_written(frames, tmp_path):
    paths, _ = frames
    out = tmp_path / "o.npz"
    with pytest.raises(ValueError, match=r"2 frame\(s\) but 1 out path\(s\)"):
        detect_files(paths, [out])
    with pytest.raises(ValueError, match="detector must be one of"):
        detect_files(paths[:1], [out], detector="yolo")
    with pytest.raises(ValueError, match="segmenter must be one of"):
        detect_files(paths[:1], [out], segmenter="watershed")
    with pytest.raises(ValueError, match="no such prompt file"):
        detect_files(paths[:1], [out], prompt_file=tmp_path / "missing.txt")
    assert not out.exists()


def test_a_failed_detector_call_is_that_files_error(frames, tmp_path, monkeypatch):
    pytest.importorskip(
        "google.genai", reason="google-genai not installed: pip install 'geosuction[vlm]'"
    )
    from geosuction.adapters import vlm

    from .test_vlm import GeminiServer, error, reply

    for var in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    srv = GeminiServer()
    try:
        srv.script += [(403, error(403, "PERMISSION_DENIED"), 0.0), (200, reply("[]"), 0.0)]
        paths, _ = frames
        outs = [tmp_path / "a.npz", tmp_path / "b.npz"]
        client = vlm.make_client(api_key="k", base_url=srv.url)
        reports = detect_files(paths, outs, prompt="cartons", client=client)
    finally:
        srv.close()
    assert "HTTP 403" in reports[0].error and not outs[0].exists()
    assert reports[1].error is None and reports[1].n_objects == 0
    assert read_frame(outs[1]).masks.shape == (0,) + read_frame(paths[1]).shape
    assert len(srv.requests) == 2
