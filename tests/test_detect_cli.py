"""`geosuction detect` (and `score --prompt`) through click's CliRunner."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from geosuction.cli import cli
from geosuction.io import read_frame, write_frame

from .test_grabcut import iou, make_scene


@pytest.fixture
def scene(tmp_path):
    frame, gt, boxes = make_scene(seed=4)
    path = tmp_path / "scene.npz"
    write_frame(path, frame)
    return path, frame, gt, boxes


@pytest.fixture
def offline_env(monkeypatch):
    """No key, no endpoint: anything that tried the network would fail."""
    for var in ("GEMINI_API_KEY", "GOOGLE_API_KEY", "GOOGLE_GEMINI_BASE_URL"):
        monkeypatch.delenv(var, raising=False)


try:
    import google.genai  # noqa: F401

    NO_KEY_MESSAGE = "no Gemini API key: set GEMINI_API_KEY"
except ImportError:  # without the vlm extra the adapter says what to install
    NO_KEY_MESSAGE = "pip install 'geosuction[vlm]'"


def run(args, env=None):
    return CliRunner().invoke(cli, args, env=env, catch_exceptions=False)


def test_plane_grabcut_offline(scene, tmp_path, offline_env):
    path, frame, gt, _ = scene
    out, png = tmp_path / "masks.npz", tmp_path / "overlay.png"
    res = run(
        [
            "detect",
            str(path),
            "--detector",
            "plane",
            "--segmenter",
            "grabcut",
            "--out",
            str(out),
            "--overlay",
            str(png),
            "--json",
        ]
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["detector"] == "plane" and summary["segmenter"] == "grabcut"
    assert summary["n_objects"] == 2
    written = read_frame(out)
    assert written.masks.shape == (2,) + frame.shape and written.labels == ("object", "object")
    for g in gt:
        assert max(iou(m, g) for m in written.masks) > 0.9
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(summary["timings_ms"]) == {"detector", "segmentation"}


def test_default_is_plane_and_table_output(scene, tmp_path, offline_env):
    path, *_ = scene
    res = run(["detect", str(path), "--out", str(tmp_path / "m.npz")])
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines()[0].split()[:2] == ["obj", "label"]
    assert len(res.stdout.splitlines()) == 3
    assert "via plane + plane" in res.stderr


def test_bad_inputs_exit_2_with_one_line(scene, tmp_path, offline_env):
    path, *_ = scene
    cases = [
        (
            ["detect", str(tmp_path / "nope.npz"), "--out", str(tmp_path / "o.npz")],
            "no such frame file",
        ),
        (
            [
                "detect",
                str(path),
                "--detector",
                "plane",
                "--base-url",
                "http://127.0.0.1:1",
                "--out",
                str(tmp_path / "o.npz"),
            ],
            "--base-url do(es) not apply to --detector plane",
        ),
        (
            ["detect", str(path), "--prompt", "cartons", "--out", str(tmp_path / "o.npz")],
            NO_KEY_MESSAGE,
        ),
        (
            [
                "detect",
                str(path),
                "--prompt-file",
                str(tmp_path / "missing.txt"),
                "--out",
                str(tmp_path / "o.npz"),
            ],
            "no such prompt file",
        ),
        (
            ["detect", str(path), "--out", str(tmp_path / "no_dir" / "o.npz")],
            "output directory does not exist",
        ),
    ]
    for args, message in cases:
        res = run(args)
        assert res.exit_code == 2, (args, res.output)
        assert message in res.stderr and "Traceback" not in res.output
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not (tmp_path / "o.npz").exists()


@pytest.fixture
def gemini_env(monkeypatch):
    pytest.importorskip(
        "google.genai", reason="google-genai not installed: pip install 'geosuction[vlm]'"
    )
    from .test_vlm import GeminiServer

    for var in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    monkeypatch.setenv("GEMINI_API_KEY", "cli-test-key")
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    srv = GeminiServer()
    monkeypatch.setenv("GOOGLE_GEMINI_BASE_URL", srv.url)
    yield srv
    srv.close()


def gemini_reply(frame, boxes, labels):
    from .test_vlm import reply

    h, w = frame.shape
    entries = [
        {
            "label": lab,
            "box_2d": [
                round(y0 / h * 1000),
                round(x0 / w * 1000),
                round(y1 / h * 1000),
                round(x1 / w * 1000),
            ],
        }
        for lab, (x0, y0, x1, y1) in zip(labels, boxes)
    ]
    return 200, reply("```json\n" + json.dumps(entries) + "\n```"), 0.0


def test_detect_with_gemini_over_loopback(scene, tmp_path, gemini_env):
    path, frame, gt, boxes = scene
    gemini_env.script.append(gemini_reply(frame, boxes[1:], ["milk carton"]))
    prompt_file = tmp_path / "prompt.txt"
    prompt_file.write_text("Find {prompt} and answer with box_2d JSON.")
    out = tmp_path / "m.npz"
    res = run(
        [
            "detect",
            str(path),
            "--prompt",
            "milk cartons only",
            "--prompt-file",
            str(prompt_file),
            "--segmenter",
            "grabcut",
            "--out",
            str(out),
            "--json",
            "--timeout",
            "10",
        ]
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert [o["label"] for o in summary["objects"]] == ["milk carton"]
    written = read_frame(out)
    assert written.labels == ("milk carton",)
    assert iou(written.masks[0], gt[1]) > 0.9
    (req,) = gemini_env.requests
    texts = [p.get("text", "") for p in req["json"]["contents"][0]["parts"]]
    assert "Find milk cartons only and answer with box_2d JSON." in texts


def test_detect_nothing_found_exits_1_and_still_writes(scene, tmp_path, gemini_env):
    path, frame, *_ = scene
    gemini_env.script.append(gemini_reply(frame, [], []))
    out = tmp_path / "m.npz"
    res = run(["detect", str(path), "--prompt", "plastic wrappings", "--out", str(out)])
    assert res.exit_code == 1, res.output
    assert read_frame(out).masks.shape == (0,) + frame.shape


def test_detect_service_error_exits_2(scene, tmp_path, gemini_env):
    from .test_vlm import error

    path, *_ = scene
    gemini_env.script.append((401, error(401, "UNAUTHENTICATED"), 0.0))
    res = run(["detect", str(path), "--prompt", "cartons", "--out", str(tmp_path / "m.npz")])
    assert res.exit_code == 2 and "HTTP 401" in res.stderr and "cli-test-key" not in res.output


def test_score_with_prompt_grasps_exactly_the_boxes_sent(scene, gemini_env):
    """geosuction score FRAME --prompt TEXT: Gemini (loopback) -> masks -> one grasp per box."""
    path, frame, gt, boxes = scene
    # the server names only the red block (index 0); the blue one must not be scored
    gemini_env.script.append(gemini_reply(frame, boxes[:1], ["crushed carton"]))
    res = run(
        [
            "score",
            str(path),
            "--prompt",
            "heavily deformed only",
            "--segmenter",
            "grabcut",
            "--json",
        ]
    )
    assert res.exit_code == 0, res.output
    (record,) = [json.loads(line) for line in res.stdout.splitlines() if line.strip()]
    objects = record["objects"]
    assert len(objects) == 1 and objects[0]["label"] == "crushed carton"
    grasp = objects[0]["grasp"]
    assert grasp is not None
    u, v = grasp["pixel_uv"]
    assert gt[0][v, u] and not gt[1][v, u]  # on the block the server boxed
    x0, y0, x1, y1 = boxes[0]
    assert x0 <= u < x1 and y0 <= v < y1
    assert {"detect.detector", "detect.segmentation"} <= set(record["timings_ms"])
    assert len(gemini_env.requests) == 1


def test_help_says_where_the_api_key_comes_from():
    res = run(["detect", "--help"])
    assert res.exit_code == 0
    text = " ".join(res.stdout.split())
    assert "GEMINI_API_KEY, else GOOGLE_API_KEY" in text
    assert "GOOGLE_GEMINI_BASE_URL" in text and "need no key" in text
    assert "Exit codes: 0 objects found, 1 none found" in text
