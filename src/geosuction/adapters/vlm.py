"""Prompt-driven detection with Gemini Robotics-ER through the google-genai client.

Extra: ``pip install 'geosuction[vlm]'`` (google-genai).

The RGB image and a prompt go to ``models.generate_content``; the model answers
with a JSON list of ``{"label": ..., "box_2d": [ymin, xmin, ymax, xmax]}``
normalised to 0-1000, which :func:`parse_boxes` turns into pixel boxes of the
original image, dropping (and counting) whatever is unusable.

Configuration:

- API key: ``GEMINI_API_KEY`` (or ``GOOGLE_API_KEY``), or ``api_key=``. It is
  passed to the client and never logged, printed or written anywhere.
- Endpoint: google-genai's own ``GOOGLE_GEMINI_BASE_URL`` environment variable
  is honoured (proxies, local gateways); ``base_url=`` overrides it.
- Model: :data:`DEFAULT_MODEL` unless ``model=`` says otherwise.
- Retries: google-genai's own (``types.HttpRetryOptions`` on each request:
  HTTP 408/429/5xx, timeouts, refused connections; exponential backoff with
  jitter). geosuction only counts the attempts (see :func:`make_client`).

The call is four steps, each usable alone: :func:`build_request` (encode the
image, prompt, config), :func:`send_request` (the call, retried by the SDK, its
errors mapped to :class:`GeminiError`), :func:`parse_boxes` (reply text to
validated pixel boxes) and :func:`detect_boxes`, which runs them in turn.

Tests pass a real ``google.genai.Client`` pointed at a loopback server; any
object with ``.models.generate_content(model=, contents=, config=)`` works as
``client``.
"""

from __future__ import annotations

import contextvars
import json
import logging
import os
import re
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import require

with require("geosuction.adapters.vlm", "google-genai", "vlm"):
    from google import genai
    from google.genai import errors as genai_errors
    from google.genai import types as genai_types

if not hasattr(genai_types, "HttpRetryOptions"):  # pragma: no cover - SDKs before mid-2025
    raise ImportError(
        "geosuction.adapters.vlm needs a google-genai with HttpRetryOptions (tested with 3.9): "
        "pip install -U 'geosuction[vlm]'"
    )

from ..frame import check_rgb
from ..perception.boxes import BoxDetections, DetectionError

__all__ = [
    "DEFAULT_MODEL",
    "DEFAULT_TARGET",
    "PROMPT_TEMPLATE",
    "GeminiError",
    "GeminiAuthError",
    "GeminiTimeoutError",
    "GeminiRequest",
    "REDACTED",
    "RETRY_CODES",
    "build_prompt",
    "build_request",
    "detect_boxes",
    "make_client",
    "parse_boxes",
    "redact",
    "send_request",
]

logger = logging.getLogger(__name__)

#: Gemini Robotics-ER model id. The paper used ``gemini-robotics-er-1.6-preview``,
#: retired on 31 August 2026; the Gemini API docs name ER 2 as its replacement.
DEFAULT_MODEL = "gemini-robotics-er-2-preview"

#: What the default prompt looks for when the user gives no text.
DEFAULT_TARGET = "all aseptic beverage cartons, including crushed, folded and deformed ones"

#: The default prompt; ``{target}`` is replaced by the user's free text.
PROMPT_TEMPLATE = """\
You are the perception stage of a robotic waste-sorting cell. The image shows \
objects on a conveyor belt or table, seen from above.

Target objects: {target}.

Aseptic beverage cartons (Tetra Pak-style milk, juice and drink cartons) are \
often crushed, folded, flattened, torn or partly hidden; a deformed carton is \
still a carton. Plastic bottles, cans, plastic wrappings, bags and trays are not \
cartons.

Detect every object in the image that matches the target description, and \
nothing else. Return only a JSON list, with no other text, where each entry is \
{"label": "<short description>", "box_2d": [ymin, xmin, ymax, xmax]} with \
integer coordinates normalised to 0-1000. Return [] when nothing matches."""

#: Accepted ``thinking_level`` values (case-insensitive).
THINKING_LEVELS = ("MINIMAL", "LOW", "MEDIUM", "HIGH")

#: HTTP codes google-genai retries for us (its own default list, stated here so the
#: policy does not change with an SDK upgrade).
RETRY_CODES = (408, 429, 500, 502, 503, 504, 529)


class GeminiError(DetectionError):
    """The Gemini request failed (HTTP error, unreachable endpoint, retries exhausted)."""


class GeminiAuthError(GeminiError):
    """No API key, or the API refused it (HTTP 401/403)."""


class GeminiTimeoutError(GeminiError):
    """No reply within the request timeout."""


def build_prompt(text: str | None = None, *, template: str | None = None) -> str:
    """The prompt sent with the image.

    Parameters
    ----------
    text : str, optional
        The user's free text naming the targets ("milk cartons only"); it
        replaces ``{target}`` in the template. None or blank uses
        :data:`DEFAULT_TARGET`.
    template : str, optional
        A full custom prompt (``--prompt-file``). A ``{target}`` or
        ``{prompt}`` in it is replaced by ``text``; without a placeholder the
        template is used as it is and ``text`` must be None.
    """
    target = DEFAULT_TARGET if text is None or not text.strip() else text.strip()
    if template is None:
        return PROMPT_TEMPLATE.replace("{target}", target)
    if not template.strip():
        raise ValueError("prompt file is empty")
    if "{target}" in template or "{prompt}" in template:
        return template.replace("{target}", target).replace("{prompt}", target)
    if text is not None and text.strip():
        raise ValueError(
            "both a prompt and a prompt file were given, but the prompt file has no "
            "{prompt} placeholder to put the prompt in"
        )
    return template


def _api_key(api_key: str | None) -> str:
    key = api_key or os.environ.get("GEMINI_API_KEY") or os.environ.get("GOOGLE_API_KEY")
    if not key:
        raise GeminiAuthError(
            "no Gemini API key: set GEMINI_API_KEY (or pass api_key=), or use "
            "--detector local|plane, which need none"
        )
    return key


#: What a secret is replaced by in every string that leaves :func:`detect_boxes`.
REDACTED = "[redacted]"


def _secrets(client: Any = None, api_key: str | None = None) -> tuple[str, ...]:
    """The API keys this call may hold: the argument, the environment's, the client's."""
    found = {api_key, os.environ.get("GEMINI_API_KEY"), os.environ.get("GOOGLE_API_KEY"),
             getattr(getattr(client, "_api_client", None), "api_key", None)}
    # longest first, so a key that contains another is replaced whole
    return tuple(sorted((k for k in found if isinstance(k, str) and len(k) >= 4),
                        key=len, reverse=True))


def redact(text: str, secrets: tuple[str, ...]) -> str:
    """``text`` with every occurrence of each secret replaced by :data:`REDACTED`.

    The Gemini adapter passes every string that leaves it through this (error
    messages, which quote the server; the model's reply, labels and notes), so
    a server or a model that echoes the API key cannot put it on stdout,
    stderr, a results file or a ``masks.npz``.
    """
    for secret in secrets:
        text = text.replace(secret, REDACTED)
    return text


#: The HTTP requests (and their status codes) of the current :func:`detect_boxes`
#: call, filled by the httpx event hooks that :func:`make_client` installs.
_ATTEMPTS: contextvars.ContextVar[list | None] = contextvars.ContextVar(
    "geosuction_gemini_attempts", default=None
)


def _on_request(request: Any) -> None:
    log = _ATTEMPTS.get()
    if log is not None:
        log.append(None)  # sent; the status arrives with the response, if any


def _on_response(response: Any) -> None:
    log = _ATTEMPTS.get()
    if log:
        log[-1] = int(response.status_code)


def make_client(*, api_key: str | None = None, base_url: str | None = None) -> Any:
    """A ``google.genai.Client`` for the Gemini API.

    Parameters
    ----------
    api_key : str, optional
        Defaults to ``GEMINI_API_KEY`` (then ``GOOGLE_API_KEY``); raises
        :class:`GeminiAuthError` when there is none.
    base_url : str, optional
        Endpoint override. When None the client uses google-genai's own
        ``GOOGLE_GEMINI_BASE_URL`` if set, else Google's endpoint.

    Notes
    -----
    google-genai retries by itself (:func:`detect_boxes` sets its
    ``HttpRetryOptions``) but reports retries only through its own logger at
    INFO, which a library must not configure. This client therefore carries two
    httpx event hooks (public httpx API, passed through google-genai's
    ``client_args``) that record each request and its status while a
    :func:`detect_boxes` call runs, so the call can say how many attempts it took
    and why (``meta["attempts"]``, the notes). A client built otherwise works
    the same, without those counts.
    """
    key = _api_key(api_key)
    hooks = {"event_hooks": {"request": [_on_request], "response": [_on_response]}}
    http_options = genai_types.HttpOptions(base_url=base_url, client_args=hooks)
    return genai.Client(api_key=key, http_options=http_options)


def _encode_image(
    rgb: np.ndarray, max_side_px: int | None, image_format: str
) -> tuple[bytes, str, tuple[int, int]]:
    import cv2

    h, w = rgb.shape[:2]
    img = rgb
    if max_side_px is not None and max(h, w) > max_side_px:
        scale = max_side_px / max(h, w)
        size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
        img = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    bgr = np.ascontiguousarray(img[..., ::-1])
    if image_format == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
        mime = "image/jpeg"
    else:
        ok, buf = cv2.imencode(".png", bgr)
        mime = "image/png"
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise ValueError("could not encode the image for upload")
    return buf.tobytes(), mime, (img.shape[0], img.shape[1])


def _extract_list(text: str) -> list | None:
    """The first JSON list in ``text`` (inside a code fence if there is one)."""
    fenced = [m.group(1) for m in re.finditer(r"```[A-Za-z]*\s*(.*?)```", text, re.S)]
    decoder = json.JSONDecoder()
    for chunk in [*fenced, text]:
        tries = 0
        for match in re.finditer(r"[\[{]", chunk):
            tries += 1
            if tries > 200:
                break
            try:
                obj, _ = decoder.raw_decode(chunk, match.start())
            except json.JSONDecodeError:
                continue
            if isinstance(obj, list):
                return obj
            if isinstance(obj, dict):
                if "box_2d" in obj:
                    return [obj]
                for value in obj.values():
                    if isinstance(value, list):
                        return value
    return None


def _integer(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if not np.isfinite(value) or float(value) != round(float(value)):
        return None
    return float(value)


def _entry_box(entry: Any, shape: tuple[int, int]) -> tuple[list[float] | None, str, set[str]]:
    """One reply entry as a pixel box ``[x0, y0, x1, y1]``.

    Returns ``(box or None, why it was dropped or "", repairs)`` where the
    repairs are a subset of ``{"swapped", "clamped", "unlabelled"}``.
    """
    h, w = shape
    box = entry.get("box_2d") if isinstance(entry, dict) else None
    if not isinstance(box, (list, tuple)) or len(box) != 4:
        return None, "malformed", set()
    values = [_integer(v) for v in box]
    if any(v is None for v in values):
        return None, "non-integer", set()
    repairs = set()
    y0, x0, y1, x1 = values  # type: ignore[misc]
    if y0 > y1 or x0 > x1:
        repairs.add("swapped")
        y0, y1 = min(y0, y1), max(y0, y1)
        x0, x1 = min(x0, x1), max(x0, x1)
    raw = (y0, x0, y1, x1)
    y0, x0, y1, x1 = (min(1000.0, max(0.0, v)) for v in raw)
    if (y0, x0, y1, x1) != raw:
        repairs.add("clamped")
    px = [x0 / 1000.0 * w, y0 / 1000.0 * h, x1 / 1000.0 * w, y1 / 1000.0 * h]
    if px[2] - px[0] < 1.0 or px[3] - px[1] < 1.0:
        return None, "empty", repairs
    label = entry.get("label")
    if not isinstance(label, str) or not label.strip():
        repairs.add("unlabelled")
    return px, "", repairs


#: Why an entry was dropped, as the notes say it.
_DROPPED = {
    "malformed": "malformed (not an object with a 4-value box_2d)",
    "non-integer": "non-integer coordinates",
    "empty": "empty (under one pixel after clamping)",
}

#: What was repaired in the kept entries, as the notes say it.
_REPAIRED = {
    "swapped": "box(es) had min and max swapped; reordered",
    "clamped": "box(es) reached outside 0-1000; clamped to the image",
    "unlabelled": "box(es) without a label; labelled 'object'",
}


def parse_boxes(
    text: str | None, shape: tuple[int, int]
) -> tuple[np.ndarray, tuple[str, ...], tuple[str, ...]]:
    """Parse a Robotics-ER reply into pixel boxes.

    Parameters
    ----------
    text : str or None
        The model's reply: a JSON list of ``{"label", "box_2d": [ymin, xmin,
        ymax, xmax]}`` (0-1000), possibly in a code fence or among other text.
    shape : (H, W)
        Size of the original image, whatever size was uploaded.

    Returns
    -------
    boxes_xyxy : (N, 4) float64, pixels
        ``[x0, y0, x1, y1]`` inside the image, each at least one pixel wide and tall.
    labels : tuple of str
    notes : tuple of str
        What was repaired (min/max swapped, values clamped to 0-1000, missing
        labels) and what was dropped, with counts and reasons.
    """
    empty = np.zeros((0, 4), dtype=np.float64)
    if text is None or not text.strip():
        return empty, (), ("gemini: empty reply: no boxes",)
    entries = _extract_list(text)
    if entries is None:
        snippet = " ".join(text.split())[:80]
        note = f"gemini: reply holds no JSON list: no boxes (reply starts {snippet!r})"
        return empty, (), (note,)
    boxes: list[list[float]] = []
    labels: list[str] = []
    dropped: Counter[str] = Counter()
    repaired: Counter[str] = Counter()
    for entry in entries:
        px, why, repairs = _entry_box(entry, shape)
        repaired.update(repairs)
        if px is None:
            dropped[why] += 1
            continue
        boxes.append(px)
        labels.append(" ".join(entry["label"].split()) if "unlabelled" not in repairs else "object")
    notes = []
    if dropped:
        parts = [f"{dropped[k]} {why}" for k, why in _DROPPED.items() if dropped[k]]
        notes.append(
            f"gemini: dropped {dropped.total()} of {len(entries)} boxes: " + ", ".join(parts)
        )
    notes += [f"gemini: {repaired[k]} {what}" for k, what in _REPAIRED.items() if repaired[k]]
    return np.asarray(boxes, dtype=np.float64).reshape(-1, 4), tuple(labels), tuple(notes)


def _reply_text(response: Any) -> tuple[str | None, str]:
    """Concatenated non-thought text parts, and a finish/block reason for notes."""
    reason = ""
    candidates = getattr(response, "candidates", None) or []
    if not candidates:
        feedback = getattr(response, "prompt_feedback", None)
        block = getattr(feedback, "block_reason", None) if feedback is not None else None
        return None, f"no candidates (block reason {block})" if block else "no candidates"
    cand = candidates[0]
    finish = getattr(cand, "finish_reason", None)
    if finish is not None:
        reason = f"finish reason {getattr(finish, 'value', finish)}"
    content = getattr(cand, "content", None)
    parts = getattr(content, "parts", None) or []
    texts = [p.text for p in parts if getattr(p, "text", None) and not getattr(p, "thought", False)]
    return ("".join(texts) if texts else None), reason


def _parse_reply(
    response: Any, shape: tuple[int, int]
) -> tuple[np.ndarray, tuple[str, ...], tuple[str, ...], str | None]:
    """Boxes, labels and notes from a ``generate_content`` response (see :func:`parse_boxes`),
    and the reply text. A reply without text names the finish or block reason in its note."""
    text, reason = _reply_text(response)
    boxes, labels, notes = parse_boxes(text, shape)
    if text is None and reason:
        notes = tuple(f"{n} ({reason})" for n in notes)
    return boxes, labels, notes, text


def _is_timeout(exc: BaseException) -> bool:
    """httpx's or httpx2's timeouts (google-genai uses either), or the builtin one."""
    return isinstance(exc, TimeoutError) or any(
        "Timeout" in cls.__name__ for cls in type(exc).__mro__
    )


def _is_connect_error(exc: BaseException) -> bool:
    return isinstance(exc, ConnectionError) or any(
        cls.__name__ in ("ConnectError", "RemoteProtocolError") for cls in type(exc).__mro__
    )


def _check_options(
    *,
    image_format: str,
    max_side_px: int | None,
    timeout_s: float,
    retries: int,
    backoff_s: float,
    max_backoff_s: float,
    jitter_s: float,
    thinking_level: str | None,
    thinking_budget: int | None,
) -> None:
    """``ValueError`` naming the first bad option of :func:`detect_boxes`."""
    if image_format not in ("jpeg", "png"):
        raise ValueError(f"image_format must be 'jpeg' or 'png', got {image_format!r}")
    if max_side_px is not None and max_side_px < 16:
        raise ValueError(f"max_side_px must be >= 16 or None, got {max_side_px}")
    if not (np.isfinite(timeout_s) and timeout_s > 0):
        raise ValueError(f"timeout_s must be a positive number of seconds, got {timeout_s}")
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    for name, value in (("backoff_s", backoff_s), ("max_backoff_s", max_backoff_s),
                        ("jitter_s", jitter_s)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a non-negative number of seconds, got {value}")
    if thinking_budget is not None and thinking_budget < -1:
        raise ValueError(f"thinking_budget must be >= -1 or None, got {thinking_budget}")
    if thinking_level is not None and thinking_budget is not None:
        raise ValueError("give thinking_level or thinking_budget, not both")
    if thinking_level is not None and thinking_level.upper() not in THINKING_LEVELS:
        raise ValueError(
            f"thinking_level must be one of {sorted(x.lower() for x in THINKING_LEVELS)}, "
            f"got {thinking_level!r}"
        )


@dataclass(frozen=True, eq=False)
class GeminiRequest:
    """One ``generate_content`` request, ready to send (see :func:`build_request`).

    Attributes
    ----------
    contents : list
        The image part and the prompt text.
    config : google.genai.types.GenerateContentConfig
        Sampling, thinking, the per-attempt timeout and the retry policy.
    prompt : str
        The prompt text sent.
    upload_shape : (H, W)
        Size of the uploaded (possibly downscaled) image, pixels.
    upload_bytes : int
        Size of the encoded image.
    """

    contents: list
    config: Any
    prompt: str
    upload_shape: tuple[int, int]
    upload_bytes: int


def build_request(
    rgb: np.ndarray,
    prompt: str | None = None,
    *,
    prompt_template: str | None = None,
    max_side_px: int | None = 1024,
    image_format: str = "jpeg",
    thinking_level: str | None = "low",
    thinking_budget: int | None = None,
    temperature: float | None = 0.5,
    timeout_s: float = 60.0,
    retries: int = 3,
    backoff_s: float = 1.0,
    max_backoff_s: float = 30.0,
    jitter_s: float = 1.0,
) -> GeminiRequest:
    """Encode the image and build the prompt and config of one request.

    The parameters are those of :func:`detect_boxes`, checked here (a
    ``ValueError`` names the first bad one). Retries are google-genai's own:
    ``HttpRetryOptions(attempts=retries + 1, initial_delay=backoff_s,
    max_delay=max_backoff_s, exp_base=2, jitter=jitter_s,
    http_status_codes=RETRY_CODES)`` on this request.
    """
    _check_options(
        image_format=image_format, max_side_px=max_side_px, timeout_s=timeout_s,
        retries=retries, backoff_s=backoff_s, max_backoff_s=max_backoff_s, jitter_s=jitter_s,
        thinking_level=thinking_level, thinking_budget=thinking_budget,
    )
    text_prompt = build_prompt(prompt, template=prompt_template)
    data, mime, up_shape = _encode_image(rgb, max_side_px, image_format)
    thinking = None
    if thinking_level is not None or thinking_budget is not None:
        thinking = genai_types.ThinkingConfig(
            thinking_level=thinking_level.upper() if thinking_level is not None else None,
            thinking_budget=thinking_budget,
        )
    retry = genai_types.HttpRetryOptions(
        attempts=retries + 1,
        initial_delay=backoff_s,
        max_delay=max_backoff_s,
        exp_base=2.0,
        jitter=jitter_s,
        http_status_codes=list(RETRY_CODES),
    )
    config = genai_types.GenerateContentConfig(
        temperature=temperature,
        thinking_config=thinking,
        http_options=genai_types.HttpOptions(
            timeout=max(1, int(round(timeout_s * 1000))), retry_options=retry
        ),
    )
    return GeminiRequest(
        contents=[genai_types.Part.from_bytes(data=data, mime_type=mime), text_prompt],
        config=config,
        prompt=text_prompt,
        upload_shape=up_shape,
        upload_bytes=len(data),
    )


def _gemini_error(
    exc: Exception, model: str, timeout_s: float, attempts: list
) -> GeminiError | None:
    """The :class:`GeminiError` for what the client raised; None when it is none of ours."""
    after = f" after {len(attempts)} attempt(s)" if attempts else ""
    if isinstance(exc, genai_errors.APIError):
        code = int(getattr(exc, "code", 0) or 0)
        status = getattr(exc, "status", None) or ""
        message = " ".join(str(getattr(exc, "message", "") or "").split())[:200]
        if code in (401, 403):
            return GeminiAuthError(
                f"Gemini API refused the request (HTTP {code} {status}): check that "
                f"GEMINI_API_KEY is valid and may use model {model!r}"
            )
        if code in RETRY_CODES:
            return GeminiError(f"Gemini API failed{after}: HTTP {code} {status} {message}".rstrip())
        return GeminiError(f"Gemini API error: HTTP {code} {status} {message}".rstrip())
    if _is_timeout(exc):
        each = f" (each of {len(attempts)} attempts)" if len(attempts) > 1 else ""
        return GeminiTimeoutError(
            f"no reply from Gemini model {model!r} within {timeout_s:g} s{each}"
        )
    if _is_connect_error(exc):
        return GeminiError(f"cannot reach the Gemini endpoint{after}: {type(exc).__name__}")
    return None


def _retry_notes(attempts: list) -> tuple[str, ...]:
    """One note per attempt that google-genai retried (every attempt but the last)."""
    notes = []
    for k, status in enumerate(attempts[:-1], start=1):
        why = f"HTTP {status}" if status is not None else "no response (timeout or connection)"
        notes.append(f"gemini: {why} on attempt {k}; retried by google-genai")
    return tuple(notes)


def send_request(
    client: Any, model: str, request: GeminiRequest, *, timeout_s: float
) -> tuple[Any, list]:
    """Send one request (google-genai retries it as its config says).

    Returns
    -------
    response : google.genai.types.GenerateContentResponse
    attempts : list of int or None
        One entry per HTTP request sent: its status, or None when no response
        came. Empty when ``client`` was not built by :func:`make_client`.

    Raises
    ------
    GeminiAuthError, GeminiTimeoutError, GeminiError
        As :func:`detect_boxes` documents; retry notes go to the log.
    """
    attempts: list = []
    token = _ATTEMPTS.set(attempts)
    try:
        response = client.models.generate_content(
            model=model, contents=request.contents, config=request.config
        )
    except Exception as exc:  # the client's API errors and its HTTP library's transport errors
        secrets = _secrets(client)
        error = _gemini_error(exc, model, timeout_s, attempts)
        if error is None:
            text = str(exc)
            if any(k in text for k in secrets):  # not ours, but it quotes the key: never raise it
                first = redact(text, secrets).splitlines()[0]
                raise GeminiError(f"Gemini client failed: {type(exc).__name__}: {first}") from None
            raise
        for note in _retry_notes(attempts):
            logger.warning(note)
        raise type(error)(redact(str(error), secrets)) from None
    finally:
        _ATTEMPTS.reset(token)
    return response, attempts


def _detections(
    response: Any,
    attempts: list,
    request: GeminiRequest,
    shape: tuple[int, int],
    *,
    secrets: tuple[str, ...],
    model: str,
    retries: int,
    t_start: float,
    t_encoded: float,
) -> BoxDetections:
    """The :class:`BoxDetections` of :func:`detect_boxes` from the reply of ``request``.

    Parses the reply for an image of ``shape`` (H, W) pixels, redacts ``secrets``
    from labels, notes, reply and prompt (a reply that echoes the key leaves
    without it), logs the notes, and times ``parse`` and ``total`` from the
    ``perf_counter`` stamps ``t_start`` (before encoding) and ``t_encoded``
    (before sending).
    """
    t_replied = time.perf_counter()
    boxes, labels, parse_notes, text = _parse_reply(response, shape)
    labels = tuple(redact(label, secrets) for label in labels)
    notes = tuple(redact(n, secrets) for n in (*_retry_notes(attempts), *parse_notes))
    text = None if text is None else redact(text, secrets)
    for note in notes:
        logger.warning(note)
    t_end = time.perf_counter()
    timings = {
        "encode": 1000.0 * (t_encoded - t_start),
        "request": 1000.0 * (t_replied - t_encoded),
        "parse": 1000.0 * (t_end - t_replied),
        "total": 1000.0 * (t_end - t_start),
    }
    logger.info(
        "gemini: %s on %dx%d (uploaded %dx%d) -> %d boxes in %.0f ms, %s attempt(s)",
        model, shape[1], shape[0], request.upload_shape[1], request.upload_shape[0],
        len(labels), timings["total"], len(attempts) or "?",
    )
    return BoxDetections(
        boxes_xyxy=boxes,
        labels=labels,
        scores=None,
        notes=notes,
        timings_ms=timings,
        meta={
            "detector": "gemini",
            "model": model,
            "attempts": len(attempts) or None,
            "max_attempts": retries + 1,
            "upload_size": [int(request.upload_shape[1]), int(request.upload_shape[0])],
            "upload_bytes": request.upload_bytes,
            "prompt": redact(request.prompt, secrets),
            "reply": text,
        },
    )


# The request options below repeat build_request's on purpose: they are this public
# function's keywords (shown by help(), checked by type checkers, documented here), not
# an opaque **options; build_request checks them.
def detect_boxes(
    rgb: np.ndarray, prompt: str | None = None, *, prompt_template: str | None = None,
    client: Any = None, model: str = DEFAULT_MODEL, api_key: str | None = None,
    base_url: str | None = None, max_side_px: int | None = 1024, image_format: str = "jpeg",
    thinking_level: str | None = "low", thinking_budget: int | None = None,
    temperature: float | None = 0.5, timeout_s: float = 60.0, retries: int = 3,
    backoff_s: float = 1.0, max_backoff_s: float = 30.0, jitter_s: float = 1.0,
) -> BoxDetections:
    """Ask Gemini Robotics-ER for boxes of the objects a prompt names.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
        The colour image.
    prompt : str, optional
        Free text naming the targets, put into :data:`PROMPT_TEMPLATE`.
    prompt_template : str, optional
        A full custom prompt (see :func:`build_prompt`).
    client : google.genai.Client, optional
        Built with :func:`make_client` (``api_key``, ``base_url``) when None.
    model : str
        Model id.
    max_side_px : int or None
        Downscale so the longer side has at most this many pixels before upload
        (the boxes are normalised, so they map back to the full image). None
        uploads the full image.
    image_format : {"jpeg", "png"}
    thinking_level : {"minimal", "low", "medium", "high"} or None
        How much the model thinks before answering. The Robotics-ER 2 docs
        recommend a low level for spatial tasks such as detection (lower latency).
    thinking_budget : int or None
        Thinking tokens instead (0: none; the control of older models such as ER
        1.5/1.6). Give at most one of the two; both None keep the model's default.
    temperature : float or None
    timeout_s : float, seconds
        Timeout of each attempt; an attempt that runs past it is retried like a
        5xx, and :class:`GeminiTimeoutError` is raised when the last one does.
    retries : int
        Extra attempts, made by google-genai itself (``HttpRetryOptions``), after
        HTTP 408/429/5xx (:data:`RETRY_CODES`), a timeout or a refused
        connection. Before retry ``k + 1`` it waits ``backoff_s * 2**k`` seconds
        plus up to ``jitter_s`` at random, at most ``max_backoff_s`` in all.
        The worst case is ``(retries + 1) * timeout_s`` plus the waits.

    Returns
    -------
    BoxDetections
        Pixel boxes of the full image, labels, notes (repairs, drops, retries),
        ``timings_ms`` (``encode``, ``request``: all attempts and waits,
        ``parse``, ``total``) and ``meta`` (model, attempts, upload size).
        ``meta["attempts"]`` is None for a client not built by :func:`make_client`.

    Raises
    ------
    GeminiAuthError
        No key, or HTTP 401/403 (not retried).
    GeminiTimeoutError
        No reply within ``timeout_s`` on the last attempt.
    GeminiError
        Any other HTTP error (other 4xx are not retried), or retries exhausted.

    Notes
    -----
    The API key (``api_key``, ``GEMINI_API_KEY``, ``GOOGLE_API_KEY`` and the
    client's own) is redacted (:func:`redact`) from every string this returns
    or raises: the server's error text, the model's reply, labels and notes.
    """
    t_start = time.perf_counter()
    rgb = check_rgb(rgb)
    request = build_request(
        rgb, prompt, prompt_template=prompt_template, max_side_px=max_side_px,
        image_format=image_format, thinking_level=thinking_level, thinking_budget=thinking_budget,
        temperature=temperature, timeout_s=timeout_s, retries=retries, backoff_s=backoff_s,
        max_backoff_s=max_backoff_s, jitter_s=jitter_s)
    client = make_client(api_key=api_key, base_url=base_url) if client is None else client
    t_encoded = time.perf_counter()
    response, attempts = send_request(client, model, request, timeout_s=timeout_s)
    return _detections(
        response, attempts, request, rgb.shape[:2], secrets=_secrets(client, api_key),
        model=model, retries=retries, t_start=t_start, t_encoded=t_encoded)
