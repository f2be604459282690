"""Gemini adapter: the real google-genai client against a loopback generateContent server."""

from __future__ import annotations

import base64
import json
import logging
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

pytest.importorskip(
    "google.genai", reason="google-genai not installed: pip install 'geosuction[vlm]'"
)

from geosuction.adapters import vlm  # noqa: E402

KEY = "test-key-0123456789-never-logged"
MAX_REQUESTS = 20  # per server; bounded request loop


def reply(text, finish="STOP"):
    """A generateContent REST response whose one candidate says ``text``."""
    return {
        "candidates": [
            {"content": {"role": "model", "parts": [{"text": text}]}, "finishReason": finish}
        ],
        "usageMetadata": {"promptTokenCount": 10, "candidatesTokenCount": 5},
    }


def error(code, status, message="test error"):
    return {"error": {"code": code, "message": message, "status": status}}


class GeminiServer:
    """A loopback HTTP server answering POST .../models/{model}:generateContent from a script.

    ``script`` is a list of ``(status, json_body, delay_s)``; each request takes
    the next entry (an exhausted script answers 500). Binds 127.0.0.1 only and
    answers at most ``MAX_REQUESTS`` requests.
    """

    def __init__(self):
        self.script: list[tuple[int, dict, float]] = []
        self.requests: list[dict] = []
        self.stop = threading.Event()
        self.lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def do_POST(self):  # noqa: N802
                n = int(self.headers.get("Content-Length", "0"))
                body = self.rfile.read(n) if n else b""
                with server.lock:
                    server.requests.append(
                        {
                            "path": self.path,
                            "headers": dict(self.headers),
                            "json": json.loads(body or b"{}"),
                            "t": time.monotonic(),
                        }
                    )
                    count = len(server.requests)
                    if count > MAX_REQUESTS:
                        status, payload, delay = (
                            503,
                            error(503, "UNAVAILABLE", "request budget"),
                            0.0,
                        )
                    elif server.script:
                        status, payload, delay = server.script.pop(0)
                    else:
                        status, payload, delay = (
                            500,
                            error(500, "INTERNAL", "script exhausted"),
                            0.0,
                        )
                if not self.path.endswith(":generateContent"):
                    status, payload, delay = 404, error(404, "NOT_FOUND", self.path), 0.0
                if delay:
                    server.stop.wait(delay)
                out = json.dumps(payload).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(out)))
                    self.end_headers()
                    self.wfile.write(out)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout test)

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.httpd.block_on_close = False
        self.httpd.timeout = 5
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )
        self.thread.start()

    def close(self):
        self.stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


@pytest.fixture
def server(monkeypatch):
    for var in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    monkeypatch.delenv("GOOGLE_GEMINI_BASE_URL", raising=False)
    srv = GeminiServer()
    yield srv
    srv.close()


@pytest.fixture
def client(server):
    return vlm.make_client(api_key=KEY, base_url=server.url)


@pytest.fixture
def rgb():
    rng = np.random.default_rng(0)
    return rng.integers(0, 255, (300, 400, 3), dtype=np.uint8)


def b64(data: str) -> bytes:
    """The SDK sends URL-safe base64; accept either alphabet, padded or not."""
    data = data.replace("+", "-").replace("/", "_")
    return base64.urlsafe_b64decode(data + "=" * (-len(data) % 4))


def gaps(server):
    """Seconds between consecutive requests the server received."""
    t = [r["t"] for r in server.requests]
    return [b - a for a, b in zip(t, t[1:])]


def test_boxes_in_pixels_and_request_shape(server, client, rgb):
    server.script.append(
        (200, reply('[{"label": "milk carton", "box_2d": [100, 250, 500, 750]}]'), 0.0)
    )
    det = vlm.detect_boxes(rgb, "milk cartons only", client=client, max_side_px=200)
    # ymin=100 -> 30 px of 300 rows, xmin=250 -> 100 px of 400 columns
    np.testing.assert_allclose(det.boxes_xyxy, [[100.0, 30.0, 300.0, 150.0]])
    assert det.labels == ("milk carton",)
    assert det.notes == ()
    assert det.meta["attempts"] == 1 and det.meta["model"] == vlm.DEFAULT_MODEL
    assert set(det.timings_ms) >= {"encode", "request", "parse", "total"}
    (req,) = server.requests
    assert req["path"].endswith(f"models/{vlm.DEFAULT_MODEL}:generateContent")
    assert req["headers"].get("x-goog-api-key") == KEY
    parts = req["json"]["contents"][0]["parts"]
    inline = next(p for p in parts if "inlineData" in p or "inline_data" in p)
    inline = inline.get("inlineData") or inline.get("inline_data")
    assert inline.get("mimeType", inline.get("mime_type")) == "image/jpeg"
    img = cv2.imdecode(np.frombuffer(b64(inline["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[:2] == (150, 200)  # downscaled, aspect kept
    text = " ".join(p.get("text", "") for p in parts)
    assert "Target objects: milk cartons only." in text and "box_2d" in text
    gen = req["json"]["generationConfig"]
    thinking = gen.get("thinkingConfig") or gen.get("thinking_config")
    assert thinking and "LOW" in thinking.values()  # the default level


def test_fenced_reply_with_surrounding_text(server, client, rgb):
    text = (
        "Here are the cartons I found:\n```json\n"
        '[{"label": "crushed carton", "box_2d": [0, 0, 1000, 500]},\n'
        ' {"label": "juice carton", "box_2d": [500, 500, 1000, 1000]}]\n```\nHope this helps [1].'
    )
    server.script.append((200, reply(text), 0.0))
    det = vlm.detect_boxes(rgb, client=client)
    np.testing.assert_allclose(det.boxes_xyxy, [[0, 0, 200, 300], [200, 150, 400, 300]])
    assert det.labels == ("crushed carton", "juice carton")
    # default prompt when no text is given
    sent = " ".join(p.get("text", "") for p in server.requests[0]["json"]["contents"][0]["parts"])
    assert vlm.DEFAULT_TARGET in sent


def test_malformed_entries_dropped_and_counted(server, client, rgb):
    entries = [
        {"label": "ok", "box_2d": [100, 100, 200, 200]},
        {"label": "swapped", "box_2d": [600, 700, 400, 300]},
        {"label": "outside", "box_2d": [-50, 900, 300, 1200]},
        {"box_2d": [10, 10, 60, 60]},
        {"label": "no box"},
        {"label": "three", "box_2d": [1, 2, 3]},
        "just a string",
        {"label": "strings", "box_2d": ["a", 1, 2, 3]},
        {"label": "fraction", "box_2d": [10.5, 10, 20, 20]},
        {"label": "flat", "box_2d": [500, 100, 500, 900]},
    ]
    server.script.append((200, reply(json.dumps(entries)), 0.0))
    det = vlm.detect_boxes(rgb, client=client)
    assert det.labels == ("ok", "swapped", "outside", "object")
    np.testing.assert_allclose(det.boxes_xyxy[1], [120, 120, 280, 180])
    np.testing.assert_allclose(det.boxes_xyxy[2], [360, 0, 400, 90])
    notes = " | ".join(det.notes)
    assert "dropped 6 of 10 boxes: 3 malformed" in notes
    assert "2 non-integer coordinates" in notes and "1 empty" in notes
    assert "1 box(es) had min and max swapped" in notes
    assert "1 box(es) reached outside 0-1000" in notes
    assert "1 box(es) without a label" in notes
    # every box lies inside the image
    assert np.all(det.boxes_xyxy[:, [0, 2]] <= 400) and np.all(det.boxes_xyxy >= 0)


@pytest.mark.parametrize(
    "text", ["", "I could not find any cartons.", '[{"label": "x", "box_2d": [1, 2']
)
def test_unusable_reply_gives_no_boxes_and_a_note(server, client, rgb, text):
    server.script.append((200, reply(text), 0.0))
    det = vlm.detect_boxes(rgb, client=client)
    assert det.boxes_xyxy.shape == (0, 4) and det.labels == ()
    assert len(det.notes) == 1 and "no boxes" in det.notes[0]


def test_empty_list_is_zero_boxes_without_warning(server, client, rgb):
    server.script.append((200, reply("```json\n[]\n```"), 0.0))
    det = vlm.detect_boxes(rgb, client=client)
    assert det.boxes_xyxy.shape == (0, 4) and det.notes == ()


def test_429_then_200_retries_with_backoff(server, client, rgb):
    server.script += [
        (429, error(429, "RESOURCE_EXHAUSTED"), 0.0),
        (503, error(503, "UNAVAILABLE"), 0.0),
        (200, reply('[{"label": "c", "box_2d": [0, 0, 100, 100]}]'), 0.0),
    ]
    det = vlm.detect_boxes(rgb, client=client, retries=3, backoff_s=0.2, jitter_s=0.0)
    assert len(server.requests) == 3
    # google-genai's own backoff: 0.2 s, then 0.4 s (a loaded machine only adds time)
    g = gaps(server)
    assert g[0] >= 0.19 and g[1] >= 0.39 and max(g) < 2.0, g
    assert det.meta["attempts"] == 3 and det.meta["max_attempts"] == 4 and det.labels == ("c",)
    assert [n for n in det.notes if "attempt" in n] == [
        "gemini: HTTP 429 on attempt 1; retried by google-genai",
        "gemini: HTTP 503 on attempt 2; retried by google-genai",
    ]


def test_persistent_500_gives_up_after_retries(server, client, rgb):
    server.script += [(500, error(500, "INTERNAL"), 0.0)] * 5
    with pytest.raises(vlm.GeminiError, match=r"failed after 4 attempt\(s\): HTTP 500"):
        vlm.detect_boxes(
            rgb, client=client, retries=3, backoff_s=0.3, max_backoff_s=0.35, jitter_s=0.0
        )
    assert len(server.requests) == 4
    # 0.3 s, then 0.6 and 1.2 s capped at 0.35 s
    g = gaps(server)
    assert g[0] >= 0.29 and min(g[1:]) >= 0.34 and g[2] < 1.0, g


def test_no_retries_means_one_attempt(server, client, rgb):
    server.script += [(503, error(503, "UNAVAILABLE"), 0.0)] * 2
    with pytest.raises(vlm.GeminiError, match=r"failed after 1 attempt\(s\): HTTP 503"):
        vlm.detect_boxes(rgb, client=client, retries=0)
    assert len(server.requests) == 1


def test_other_4xx_is_not_retried(server, client, rgb):
    server.script.append((404, error(404, "NOT_FOUND", "model not found"), 0.0))
    with pytest.raises(vlm.GeminiError, match="HTTP 404 NOT_FOUND model not found"):
        vlm.detect_boxes(rgb, client=client)
    assert len(server.requests) == 1


def test_slow_reply_past_timeout(server, client, rgb):
    server.script.append((200, reply("[]"), 3.0))
    with pytest.raises(vlm.GeminiTimeoutError, match=r"within 0.3 s$"):
        vlm.detect_boxes(rgb, client=client, timeout_s=0.3, retries=0)
    assert len(server.requests) == 1


def test_timeout_is_per_attempt_and_retried(server, client, rgb):
    box = '[{"label": "c", "box_2d": [0, 0, 9, 9]}]'
    server.script += [(200, reply("[]"), 2.0), (200, reply(box), 0.0)]
    fast = dict(timeout_s=0.3, retries=1, backoff_s=0.0, jitter_s=0.0)
    det = vlm.detect_boxes(rgb, client=client, **fast)
    assert len(server.requests) == 2 and det.labels == ("c",)
    assert det.notes == (
        "gemini: no response (timeout or connection) on attempt 1; retried by google-genai",
    )
    server.script += [(200, reply("[]"), 2.0)] * 2
    with pytest.raises(vlm.GeminiTimeoutError, match=r"within 0.3 s \(each of 2 attempts\)"):
        vlm.detect_boxes(rgb, client=client, **fast)
    assert len(server.requests) == 4


@pytest.mark.parametrize("code, status", [(401, "UNAUTHENTICATED"), (403, "PERMISSION_DENIED")])
def test_auth_error_is_clear_not_retried_and_key_never_logged(
    server, client, rgb, caplog, code, status
):
    caplog.set_level(logging.DEBUG)
    server.script.append((code, error(code, status, "API key not valid"), 0.0))
    with pytest.raises(vlm.GeminiAuthError, match=f"HTTP {code}.*GEMINI_API_KEY") as info:
        vlm.detect_boxes(rgb, client=client)
    assert len(server.requests) == 1
    assert KEY not in str(info.value)
    assert all(KEY not in r.getMessage() for r in caplog.records)


def test_missing_key(monkeypatch, rgb):
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    with pytest.raises(vlm.GeminiAuthError, match="no Gemini API key: set GEMINI_API_KEY"):
        vlm.detect_boxes(rgb, "cartons")


def test_environment_base_url_and_key_are_honoured(server, monkeypatch, rgb, caplog):
    caplog.set_level(logging.DEBUG)
    monkeypatch.setenv("GOOGLE_GEMINI_BASE_URL", server.url)
    monkeypatch.setenv("GEMINI_API_KEY", KEY)
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    server.script.append((200, reply('[{"label": "c", "box_2d": [0, 0, 500, 500]}]'), 0.0))
    det = vlm.detect_boxes(rgb, model="gemini-robotics-er-test")
    assert det.labels == ("c",)
    (req,) = server.requests
    assert "models/gemini-robotics-er-test:generateContent" in req["path"]
    assert req["headers"].get("x-goog-api-key") == KEY
    assert all(KEY not in r.getMessage() for r in caplog.records)


def test_full_image_upload_png(server, client, rgb):
    server.script.append((200, reply("[]"), 0.0))
    vlm.detect_boxes(
        rgb,
        client=client,
        max_side_px=None,
        image_format="png",
        thinking_level=None,
        temperature=None,
    )
    parts = server.requests[0]["json"]["contents"][0]["parts"]
    inline = next(
        p.get("inlineData") or p.get("inline_data")
        for p in parts
        if "inlineData" in p or "inline_data" in p
    )
    img = cv2.imdecode(np.frombuffer(b64(inline["data"]), np.uint8), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(img[..., ::-1], rgb)  # lossless, full size, RGB order kept
    gen = server.requests[0]["json"].get("generationConfig", {})
    assert "thinkingConfig" not in gen and "thinking_config" not in gen


def test_build_prompt_and_templates():
    assert "Target objects: plastic wrappings." in vlm.build_prompt("plastic wrappings")
    assert vlm.DEFAULT_TARGET in vlm.build_prompt(None)
    assert (
        vlm.build_prompt("cans", template="Find {prompt}. JSON please.")
        == "Find cans. JSON please."
    )
    assert vlm.build_prompt(None, template="Find things.") == "Find things."
    with pytest.raises(ValueError, match="no \\{prompt\\} placeholder"):
        vlm.build_prompt("cans", template="Find things.")
    with pytest.raises(ValueError, match="prompt file is empty"):
        vlm.build_prompt(None, template="  \n")


def test_parse_boxes_object_wrapper_and_float_integers():
    boxes, labels, notes = vlm.parse_boxes(
        'Result: {"objects": [{"label": "a", "box_2d": [0.0, 0, 1000, 1000.0]}]}', (10, 20)
    )
    np.testing.assert_allclose(boxes, [[0, 0, 20, 10]])
    assert labels == ("a",) and notes == ()


def test_bad_arguments(client, rgb):
    with pytest.raises(ValueError, match="image_format"):
        vlm.detect_boxes(rgb, client=client, image_format="gif")
    with pytest.raises(ValueError, match="timeout_s"):
        vlm.detect_boxes(rgb, client=client, timeout_s=0)
    with pytest.raises(ValueError, match="jitter_s must be a non-negative"):
        vlm.detect_boxes(rgb, client=client, jitter_s=-1)
    with pytest.raises(ValueError, match="retries must be >= 0"):
        vlm.detect_boxes(rgb, client=client, retries=-1)
    with pytest.raises(ValueError, match="rgb must have shape"):
        vlm.detect_boxes(rgb[..., 0], client=client)


def test_missing_extra_names_the_pip_command():
    code = (
        "import sys; sys.modules['google.genai'] = None\n"
        "try:\n    import geosuction.adapters.vlm\n"
        "except ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "pip install 'geosuction[vlm]'" in out.stdout, out.stderr


def test_refused_connection_is_retried_then_reported(rgb, monkeypatch):
    import socket

    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    with socket.socket() as s:  # a port on loopback that nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    client = vlm.make_client(api_key=KEY, base_url=f"http://127.0.0.1:{port}")
    t0 = time.monotonic()
    with pytest.raises(vlm.GeminiError, match=r"cannot reach the Gemini endpoint after 3 attempt"):
        vlm.detect_boxes(rgb, client=client, retries=2, backoff_s=0.1, jitter_s=0.0)
    assert time.monotonic() - t0 >= 0.29  # waited 0.1 s, then 0.2 s


def test_any_client_object_with_generate_content(rgb):
    from types import SimpleNamespace

    calls = []

    def generate_content(model, contents, config):
        calls.append(model)
        part = SimpleNamespace(text='[{"label": "x", "box_2d": [0, 0, 500, 500]}]', thought=None)
        cand = SimpleNamespace(content=SimpleNamespace(parts=[part]), finish_reason="STOP")
        return SimpleNamespace(candidates=[cand])

    fake = SimpleNamespace(models=SimpleNamespace(generate_content=generate_content))
    det = vlm.detect_boxes(rgb, client=fake, model="m")
    assert calls == ["m"] and det.labels == ("x",)
    assert det.meta["attempts"] is None  # only a make_client client counts its requests
    np.testing.assert_allclose(det.boxes_xyxy, [[0, 0, 200, 150]])


def test_thinking_budget_instead_of_level(server, client, rgb):
    server.script.append((200, reply("[]"), 0.0))
    vlm.detect_boxes(rgb, client=client, thinking_level=None, thinking_budget=0)
    gen = server.requests[0]["json"]["generationConfig"]
    thinking = gen.get("thinkingConfig") or gen.get("thinking_config")
    assert thinking == {"thinking_budget": 0} or thinking == {"thinkingBudget": 0}
    with pytest.raises(ValueError, match="not both"):
        vlm.detect_boxes(rgb, client=client, thinking_level="low", thinking_budget=0)
    with pytest.raises(ValueError, match="thinking_level must be one of"):
        vlm.detect_boxes(rgb, client=client, thinking_level="turbo")
    assert len(server.requests) == 1


# ------------------------------------------------- the key never leaves the process (issue 22, 12)

LEAK = f"bad request for key {KEY}: try again"


@pytest.mark.parametrize("status, kind", [(400, "INVALID_ARGUMENT"), (404, "NOT_FOUND"),
                                          (500, "INTERNAL")])
def test_a_server_that_quotes_the_key_does_not_leak_it(server, client, rgb, status, kind, caplog):
    server.script.extend([(status, error(status, kind, LEAK), 0.0)] * 2)
    with caplog.at_level(logging.DEBUG, logger="geosuction"):
        with pytest.raises(vlm.GeminiError) as info:
            vlm.detect_boxes(rgb, "x", client=client, retries=1, backoff_s=0, jitter_s=0)
    msg = str(info.value)
    assert KEY not in msg and vlm.REDACTED in msg and f"HTTP {status}" in msg
    assert KEY not in caplog.text


def test_a_reply_that_echoes_the_key_does_not_leak_it(server, client, rgb, caplog):
    text = json.dumps([{"label": f"carton {KEY}", "box_2d": [100, 100, 500, 500]}]) + f" {KEY}"
    server.script.append((200, reply(text), 0.0))
    with caplog.at_level(logging.DEBUG, logger="geosuction"):
        det = vlm.detect_boxes(rgb, "x", client=client)
    assert det.labels == (f"carton {vlm.REDACTED}",)
    assert KEY not in json.dumps(det.meta) and KEY not in " ".join(det.notes)
    assert KEY not in caplog.text and vlm.REDACTED in det.meta["reply"]


def test_the_environment_key_is_redacted_for_any_client(server, monkeypatch, rgb):
    monkeypatch.setenv("GEMINI_API_KEY", "env-key-4242-4242")
    server.script.append((500, error(500, "INTERNAL", "saw env-key-4242-4242"), 0.0))
    client = vlm.make_client(base_url=server.url)
    with pytest.raises(vlm.GeminiError, match=r"saw \[redacted\]$"):
        vlm.detect_boxes(rgb, "x", client=client, retries=0)


def test_the_key_reaches_no_output_of_detect_or_score(server, monkeypatch, tmp_path):
    """``geosuction detect`` and ``score --prompt``: stdout, stderr, masks.npz and results."""
    from click.testing import CliRunner

    from geosuction.cli import cli
    from geosuction.io import read_frame, write_frame

    from .test_grabcut import make_scene

    monkeypatch.setenv("GEMINI_API_KEY", KEY)
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    monkeypatch.setenv("GOOGLE_GEMINI_BASE_URL", server.url)
    frame, _, boxes = make_scene(seed=4)
    path = write_frame(tmp_path / "scene.npz", frame)
    h, w = frame.shape
    x0, y0, x1, y1 = boxes[1]
    entries = [{"label": f"milk {KEY}", "box_2d": [round(y0 / h * 1000), round(x0 / w * 1000),
                                                   round(y1 / h * 1000), round(x1 / w * 1000)]}]
    server.script.append((200, reply("```json\n" + json.dumps(entries) + f"\n``` {KEY}"), 0.0))
    out = tmp_path / "m.npz"
    res = CliRunner().invoke(cli, ["detect", str(path), "--prompt", "milk", "--segmenter",
                                   "grabcut", "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    assert KEY not in res.stdout + res.stderr and vlm.REDACTED in res.stdout
    assert KEY.encode() not in out.read_bytes()  # the arrays, labels and meta of masks.npz
    written = read_frame(out)
    assert KEY not in json.dumps(written.meta, default=str)
    for status in (400, 404):  # (500 is retried: its redaction is tested on the API above)
        server.script.append((status, error(status, "X", LEAK), 0.0))
        res = CliRunner().invoke(cli, ["detect", str(path), "--prompt", "milk",
                                       "--out", str(tmp_path / f"e{status}.npz")])
        assert res.exit_code == 2 and KEY not in res.output, res.output
        results = tmp_path / f"r{status}.jsonl"
        server.script.append((status, error(status, "X", LEAK), 0.0))
        res = CliRunner().invoke(cli, ["score", str(path), "--prompt", "milk", "--out",
                                       str(results), "--jobs", "1"])
        assert KEY not in res.output and "Traceback" not in res.output, res.output
        assert KEY not in results.read_text() and vlm.REDACTED in results.read_text()
