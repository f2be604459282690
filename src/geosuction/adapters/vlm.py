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

Tests pass a real ``google.genai.Client`` pointed at a loopback server; any
object with ``.models.generate_content(model=, contents=, config=)`` works as
``client``.
"""

from __future__ import annotations

import json
import logging
import os
import re
import time
from typing import Any, Callable

import numpy as np

try:
    from google import genai
    from google.genai import errors as genai_errors
    from google.genai import types as genai_types
except ImportError as _exc:  # pragma: no cover - exercised in a subprocess test
    raise ImportError(
        "geosuction.adapters.vlm needs google-genai: pip install 'geosuction[vlm]'"
    ) from _exc

from ..frame import check_rgb
from ..perception.boxes import BoxDetections, DetectionError

__all__ = [
    "DEFAULT_MODEL",
    "DEFAULT_TARGET",
    "PROMPT_TEMPLATE",
    "GeminiError",
    "GeminiAuthError",
    "GeminiTimeoutError",
    "build_prompt",
    "make_client",
    "parse_boxes",
    "detect_boxes",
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

#: HTTP codes that are retried with exponential backoff.
RETRY_CODES = frozenset({408, 429, 500, 502, 503, 504, 529})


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
    """
    key = _api_key(api_key)
    http_options = genai_types.HttpOptions(base_url=base_url) if base_url else None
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
    h, w = shape
    notes: list[str] = []
    empty = np.zeros((0, 4), dtype=np.float64)
    if text is None or not text.strip():
        return empty, (), ("gemini: empty reply: no boxes",)
    entries = _extract_list(text)
    if entries is None:
        snippet = " ".join(text.split())[:80]
        return (
            empty,
            (),
            (f"gemini: reply holds no JSON list: no boxes (reply starts {snippet!r})",),
        )
    boxes: list[list[float]] = []
    labels: list[str] = []
    dropped = {"malformed": 0, "non-integer": 0, "empty": 0}
    swapped = clamped = unlabelled = 0
    for entry in entries:
        box = entry.get("box_2d") if isinstance(entry, dict) else None
        if not isinstance(box, (list, tuple)) or len(box) != 4:
            dropped["malformed"] += 1
            continue
        values = [_integer(v) for v in box]
        if any(v is None for v in values):
            dropped["non-integer"] += 1
            continue
        y0, x0, y1, x1 = values  # type: ignore[misc]
        if y0 > y1 or x0 > x1:
            swapped += 1
            y0, y1 = min(y0, y1), max(y0, y1)
            x0, x1 = min(x0, x1), max(x0, x1)
        raw = (y0, x0, y1, x1)
        y0, x0, y1, x1 = (min(1000.0, max(0.0, v)) for v in raw)
        if (y0, x0, y1, x1) != raw:
            clamped += 1
        px = [x0 / 1000.0 * w, y0 / 1000.0 * h, x1 / 1000.0 * w, y1 / 1000.0 * h]
        if px[2] - px[0] < 1.0 or px[3] - px[1] < 1.0:
            dropped["empty"] += 1
            continue
        label = entry.get("label")
        if not isinstance(label, str) or not label.strip():
            unlabelled += 1
            label = "object"
        boxes.append(px)
        labels.append(" ".join(label.split()))
    n_dropped = sum(dropped.values())
    if n_dropped:
        why = {
            "malformed": "malformed (not an object with a 4-value box_2d)",
            "non-integer": "non-integer coordinates",
            "empty": "empty (under one pixel after clamping)",
        }
        parts = [f"{n} {why[k]}" for k, n in dropped.items() if n]
        notes.append(f"gemini: dropped {n_dropped} of {len(entries)} boxes: " + ", ".join(parts))
    if swapped:
        notes.append(f"gemini: {swapped} box(es) had min and max swapped; reordered")
    if clamped:
        notes.append(f"gemini: {clamped} box(es) reached outside 0-1000; clamped to the image")
    if unlabelled:
        notes.append(f"gemini: {unlabelled} box(es) without a label; labelled 'object'")
    arr = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return arr, tuple(labels), tuple(notes)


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


def _is_timeout(exc: BaseException) -> bool:
    return isinstance(exc, TimeoutError) or any(
        "Timeout" in cls.__name__ for cls in type(exc).__mro__
    )


def _is_connect_error(exc: BaseException) -> bool:
    return isinstance(exc, ConnectionError) or any(
        cls.__name__ in ("ConnectError", "RemoteProtocolError") for cls in type(exc).__mro__
    )


def detect_boxes(
    rgb: np.ndarray,
    prompt: str | None = None,
    *,
    prompt_template: str | None = None,
    client: Any = None,
    model: str = DEFAULT_MODEL,
    api_key: str | None = None,
    base_url: str | None = None,
    max_side_px: int | None = 1024,
    image_format: str = "jpeg",
    thinking_level: str | None = "low",
    thinking_budget: int | None = None,
    temperature: float | None = 0.5,
    timeout_s: float = 60.0,
    retries: int = 3,
    backoff_s: float = 1.0,
    max_backoff_s: float = 30.0,
    sleep: Callable[[float], None] = time.sleep,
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
        Per-request timeout; a request that runs past it raises
        :class:`GeminiTimeoutError` (not retried).
    retries : int
        Extra attempts after HTTP 408/429/5xx or a refused connection, waiting
        ``backoff_s * 2**k`` seconds (at most ``max_backoff_s``) before retry ``k + 1``.
    sleep : callable
        Used for the backoff waits (tests pass a recorder).

    Returns
    -------
    BoxDetections
        Pixel boxes of the full image, labels, notes (repairs, drops, retries),
        ``timings_ms`` (``encode``, ``request``: all attempts and waits,
        ``parse``, ``total``) and ``meta`` (model, attempts, upload size).

    Raises
    ------
    GeminiAuthError
        No key, or HTTP 401/403.
    GeminiTimeoutError
        No reply within ``timeout_s``.
    GeminiError
        Any other HTTP error, or retries exhausted.
    """
    t_start = time.perf_counter()
    rgb = check_rgb(rgb)
    if image_format not in ("jpeg", "png"):
        raise ValueError(f"image_format must be 'jpeg' or 'png', got {image_format!r}")
    if max_side_px is not None and max_side_px < 16:
        raise ValueError(f"max_side_px must be >= 16 or None, got {max_side_px}")
    if not (np.isfinite(timeout_s) and timeout_s > 0):
        raise ValueError(f"timeout_s must be a positive number of seconds, got {timeout_s}")
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    if thinking_budget is not None and thinking_budget < -1:
        raise ValueError(f"thinking_budget must be >= -1 or None, got {thinking_budget}")
    if thinking_level is not None and thinking_budget is not None:
        raise ValueError("give thinking_level or thinking_budget, not both")
    if thinking_level is not None and thinking_level.upper() not in THINKING_LEVELS:
        raise ValueError(
            f"thinking_level must be one of {sorted(x.lower() for x in THINKING_LEVELS)}, "
            f"got {thinking_level!r}"
        )
    text_prompt = build_prompt(prompt, template=prompt_template)
    if client is None:
        client = make_client(api_key=api_key, base_url=base_url)

    data, mime, up_shape = _encode_image(rgb, max_side_px, image_format)
    t_encoded = time.perf_counter()
    config = genai_types.GenerateContentConfig(
        temperature=temperature,
        thinking_config=(
            genai_types.ThinkingConfig(
                thinking_level=thinking_level.upper() if thinking_level is not None else None,
                thinking_budget=thinking_budget,
            )
            if thinking_level is not None or thinking_budget is not None
            else None
        ),
        http_options=genai_types.HttpOptions(timeout=max(1, int(round(timeout_s * 1000)))),
    )
    contents = [genai_types.Part.from_bytes(data=data, mime_type=mime), text_prompt]
    notes: list[str] = []
    attempts = 0
    response = None
    while True:
        attempts += 1
        try:
            response = client.models.generate_content(model=model, contents=contents, config=config)
            break
        except genai_errors.APIError as exc:
            code = int(getattr(exc, "code", 0) or 0)
            status = getattr(exc, "status", None) or ""
            message = " ".join(str(getattr(exc, "message", "") or "").split())[:200]
            if code in (401, 403):
                raise GeminiAuthError(
                    f"Gemini API refused the request (HTTP {code} {status}): check that "
                    f"GEMINI_API_KEY is valid and may use model {model!r}"
                ) from None
            if code in RETRY_CODES and attempts <= retries:
                wait = min(max_backoff_s, backoff_s * 2 ** (attempts - 1))
                notes.append(f"gemini: HTTP {code} on attempt {attempts}; retried after {wait:g} s")
                logger.warning(notes[-1])
                sleep(wait)
                continue
            if code in RETRY_CODES:
                raise GeminiError(
                    f"Gemini API failed after {attempts} attempt(s): "
                    f"HTTP {code} {status} {message}".rstrip()
                ) from None
            raise GeminiError(
                f"Gemini API error: HTTP {code} {status} {message}".rstrip()
            ) from None
        except Exception as exc:  # transport errors of the client's HTTP library
            if _is_timeout(exc):
                raise GeminiTimeoutError(
                    f"no reply from Gemini model {model!r} within {timeout_s:g} s"
                ) from None
            if _is_connect_error(exc) and attempts <= retries:
                wait = min(max_backoff_s, backoff_s * 2 ** (attempts - 1))
                notes.append(
                    f"gemini: connection failed on attempt {attempts}; retried after {wait:g} s"
                )
                logger.warning(notes[-1])
                sleep(wait)
                continue
            if _is_connect_error(exc):
                raise GeminiError(
                    f"cannot reach the Gemini endpoint after {attempts} attempt(s): "
                    f"{type(exc).__name__}"
                ) from None
            raise
    t_replied = time.perf_counter()
    text, reason = _reply_text(response)
    boxes, labels, parse_notes = parse_boxes(text, rgb.shape[:2])
    if text is None and reason:
        parse_notes = tuple(f"{n} ({reason})" for n in parse_notes)
    notes.extend(parse_notes)
    for note in parse_notes:
        logger.warning(note)
    t_end = time.perf_counter()
    timings = {
        "encode": 1000.0 * (t_encoded - t_start),
        "request": 1000.0 * (t_replied - t_encoded),
        "parse": 1000.0 * (t_end - t_replied),
        "total": 1000.0 * (t_end - t_start),
    }
    logger.info(
        "gemini: %s on %dx%d (uploaded %dx%d) -> %d boxes in %.0f ms, %d attempt(s)",
        model,
        rgb.shape[1],
        rgb.shape[0],
        up_shape[1],
        up_shape[0],
        len(labels),
        timings["total"],
        attempts,
    )
    return BoxDetections(
        boxes_xyxy=boxes,
        labels=labels,
        scores=None,
        notes=tuple(notes),
        timings_ms=timings,
        meta={
            "detector": "gemini",
            "model": model,
            "attempts": attempts,
            "upload_size": [int(up_shape[1]), int(up_shape[0])],
            "upload_bytes": len(data),
            "prompt": text_prompt,
            "reply": text,
        },
    )
