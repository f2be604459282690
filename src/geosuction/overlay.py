"""Overlay image: per-object score heatmap over the RGB, mask outlines, grasps, a legend.

:func:`draw_overlay` renders one result so that it reads at a glance at any
resolution (320x240 to 12 MP): fonts, rings and line widths follow the image
size (:func:`overlay_style`), every object carries its index and score (and a
short reason for a fallback or a missing grasp), a caption names the frame,
the method and the preset, and a legend explains the colour scale and the
symbols. :func:`contact_sheet` tiles many overlays into one picture.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from .frame import Frame
from .result import FrameResult, ObjectResult

__all__ = [
    "OverlayStyle",
    "contact_sheet",
    "default_caption",
    "draw_overlay",
    "overlay_style",
    "preset_name",
    "short_reason",
    "shrink_to_width",
]

GREEN = (40, 220, 40)
ORANGE = (255, 150, 0)
RED = (255, 60, 60)
GREY = (200, 200, 200)
WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_Rect = tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive)


@dataclass(frozen=True)
class OverlayStyle:
    """Sizes of everything :func:`draw_overlay` draws, for one image size (pixels).

    Attributes
    ----------
    font_scale : float
        OpenCV Hershey font scale (cap height about 21 px per unit).
    text_px : int
        Thickness of text strokes.
    line_px : int
        Width of rings and markers.
    outline_px : int
        Width of mask outlines.
    ring_min_px : int
        Smallest ring radius: a cup a few pixels across is drawn this large.
    dot_px : int
        Radius of a candidate dot.
    pad_px : int
        Padding inside label boxes and strips.
    line_h_px : int
        Height of one line of text, padding included.
    """

    font_scale: float
    text_px: int
    line_px: int
    outline_px: int
    ring_min_px: int
    dot_px: int
    pad_px: int
    line_h_px: int


def overlay_style(shape: tuple[int, ...]) -> OverlayStyle:
    """The :class:`OverlayStyle` for an image of ``shape`` ``(H, W, ...)``.

    Everything scales with the shorter side, with floors that keep a 320x240
    image legible (text at least about 9 px high, rings at least 6 px in radius).
    """
    h, w = int(shape[0]), int(shape[1])
    if h < 1 or w < 1:
        raise ValueError(f"image must be at least 1x1, got {w}x{h}")
    short = min(h, w)
    font_scale = max(0.4, short / 1000.0)
    text_px = max(1, round(font_scale * 1.4))
    (_, th), base = cv2.getTextSize("Ag", _FONT, font_scale, text_px)
    pad = max(2, round(3 * font_scale))
    return OverlayStyle(
        font_scale=font_scale,
        text_px=text_px,
        line_px=max(2, round(short / 250)),
        outline_px=max(1, round(short / 500)),
        ring_min_px=max(6, round(short / 60)),
        dot_px=max(2, round(short / 200)),
        pad_px=pad,
        line_h_px=th + base + 2 * pad,
    )


# ---------------------------------------------------------------- words

#: (pattern, short text) for the reasons the pipeline gives; the first match wins, and
#: an empty text drops the part (what was done instead, said by the ring's colour).
_SHORT = (
    (re.compile(r"no point reached s_min"), "< s_min"),
    (re.compile(r"global maximum used|most interior pixels are used|requirement relaxed"), ""),
    (re.compile(r"only (\d+) valid depth pixels"), r"\1 depth px"),
    (re.compile(r"no pixel has the whole cup on the object"), "cup overhangs"),
    (re.compile(r"no pixel has \S+ of the cup disk"), "cup overhangs"),
    (re.compile(r"cannot size the cup"), "cannot size cup"),
    (re.compile(r"the cup would span"), "cup too big in px"),
    (re.compile(r"no surface estimate"), "no surface"),
    (re.compile(r"no cup-scale plane"), "no cup-size plane"),
)


def short_reason(reason: str | None, *, max_chars: int = 28) -> str:
    """A few words for an object's ``reason`` (the overlay's label; the JSON keeps it whole).

    Each ``;``-separated part maps to a fixed phrase (``"< s_min"``,
    ``"cup overhangs"``, ``"120 depth px"``, ...) or is dropped (``"global
    maximum used"``: the red ring says it); an unknown part is cut at its first
    ``:`` / ``(`` and to ``max_chars``. Empty for None.
    """
    if not reason:
        return ""
    shorts: list[str] = []
    for part in (p.strip() for p in reason.split(";")):
        if not part:
            continue
        for pattern, text in _SHORT:
            m = pattern.search(part)
            if m:
                s = m.expand(text)
                break
        else:
            s = re.split(r"[:(]", part, maxsplit=1)[0].strip() or part
            if len(s) > max_chars:
                s = s[: max_chars - 3].rstrip() + "..."
        if s and s not in shorts:
            shorts.append(s)
    return ", ".join(shorts)


def preset_name(params: dict[str, Any]) -> str:
    """The preset a result's ``params`` dict equals (``"default"``, ``"paper"``), else the
    nearest one with ``"+changes"`` (``"default+changes"``: some parameter was set)."""
    from .params import PRESETS, preset

    best, best_diff = PRESETS[0], math.inf
    for name in PRESETS:
        ref = preset(name).to_dict()
        diff = sum(1 for k in set(ref) | set(params) if ref.get(k) != params.get(k))
        if diff == 0:
            return name
        if diff < best_diff:
            best, best_diff = name, diff
    return f"{best}+changes"


def _frame_name(frame: Frame, result: FrameResult) -> str:
    source = result.source or frame.meta.get("source")
    if not source:
        return "frame"
    return os.path.splitext(os.path.basename(str(source)))[0] or str(source)


def default_caption(result: FrameResult, name: str = "frame") -> str:
    """``"<name>  sobel  preset default  5 objects: 3 picks, 1 fallback, 1 no grasp"``."""
    picks = sum(1 for o in result.objects if o.grasp is not None and not o.grasp.fallback)
    falls = sum(1 for o in result.objects if o.grasp is not None and o.grasp.fallback)
    none = sum(1 for o in result.objects if o.grasp is None)
    n = len(result.objects)
    counts = [f"{picks} pick{'s' * (picks != 1)}"]
    if falls:
        counts.append(f"{falls} fallback{'s' * (falls != 1)}")
    if none:
        counts.append(f"{none} no grasp")
    return (f"{name}  |  {result.method}  |  preset {preset_name(result.params)}  |  "
            f"{n} object{'s' * (n != 1)}: {', '.join(counts)}")


# ---------------------------------------------------------------- drawing helpers

def _text_size(text: str, st: OverlayStyle) -> tuple[int, int, int]:
    (tw, th), base = cv2.getTextSize(text, _FONT, st.font_scale, st.text_px)
    return tw, th, base


def _darken(img: np.ndarray, rect: _Rect, alpha: float = 0.65) -> None:
    """Blend ``rect`` of ``img`` towards black, in place (a backdrop for text)."""
    x0, y0, x1, y1 = rect
    h, w = img.shape[:2]
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    if x1 > x0 and y1 > y0:
        view = img[y0:y1, x0:x1]
        view[...] = (view.astype(np.float32) * (1.0 - alpha)).astype(np.uint8)


def _put(img: np.ndarray, text: str, x: int, y_top: int, colour: tuple[int, int, int],
         st: OverlayStyle) -> None:
    """Text with its box's top-left at ``(x, y_top)`` (the box is ``line_h_px`` high)."""
    _, th, _ = _text_size(text, st)
    cv2.putText(img, text, (x + st.pad_px, y_top + st.pad_px + th), _FONT, st.font_scale,
                colour, st.text_px, cv2.LINE_AA)


def _wrap(segments: Sequence[str], width_px: int, st: OverlayStyle, sep: str = "  ") -> list[str]:
    """Greedy line breaking of ``segments`` (then words) to ``width_px`` of text."""
    words: list[str] = []
    for seg in segments:  # a segment too wide on its own is broken at its spaces
        if _text_size(seg, st)[0] <= width_px:
            words.append(seg)
        else:
            words.extend(seg.split(" "))
    lines: list[str] = []
    for word in words:
        if lines and _text_size(lines[-1] + sep + word, st)[0] <= width_px:
            lines[-1] += sep + word
        else:
            lines.append(word)
    return lines


def _overlaps(a: _Rect, b: _Rect) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


_Label = tuple[_Rect, str, tuple[int, int, int], "tuple[int, int, int, int] | None"]


def _place_label(texts: Sequence[str], colour: tuple[int, int, int], u: int,
                 v: int, r: int, st: OverlayStyle, taken: list[_Rect], free: _Rect) -> _Label:
    """A boxed label beside a marker at ``(u, v)`` of radius ``r``.

    ``texts`` are the label from the fullest to the shortest (index and score,
    then the index alone). Tried in turn for each: right, left, above, below,
    then right and left shifted up and down by whole label heights; the first
    spot inside ``free`` that covers no label, ring or strip already in
    ``taken`` wins. When none is free the shortest text goes to its first
    spot. A label not beside its marker gets a leader line to it. Returns the
    box, text, colour and leader line (or None) for :func:`_draw_labels`.
    """
    for text in texts:
        placed = _try_label(text, colour, u, v, r, st, taken, free, force=False)
        if placed is not None:
            return placed
    forced = _try_label(texts[-1], colour, u, v, r, st, taken, free, force=True)
    if forced is None:  # force=True places at the first spot: not reached
        raise RuntimeError("label placement failed")
    return forced


def _try_label(text: str, colour: tuple[int, int, int], u: int, v: int, r: int,
               st: OverlayStyle, taken: list[_Rect], free: _Rect, *,
               force: bool) -> _Label | None:
    tw, _, _ = _text_size(text, st)
    bw, bh = tw + 2 * st.pad_px, st.line_h_px
    gap = st.line_px + 1
    right, left = u + r + gap, u - r - gap - bw
    mid = v - bh // 2
    spots = [(right, mid), (left, mid), (u - bw // 2, v - r - gap - bh), (u - bw // 2, v + r + gap)]
    for k in (1, 2, 3, 4):
        for dy in (-k * bh, k * bh):
            spots += [(right, mid + dy), (left, mid + dy)]
    fx0, fy0, fx1, fy1 = free
    chosen = None
    for x, y in spots:
        x = min(max(x, fx0), max(fx0, fx1 - bw))
        y = min(max(y, fy0), max(fy0, fy1 - bh))
        rect = (x, y, x + bw, y + bh)
        if not any(_overlaps(rect, t) for t in taken):
            chosen = rect
            break
        if chosen is None and force:
            chosen = rect  # everything is taken: the first spot, overlapping
    if chosen is None:
        return None
    taken.append(chosen)
    # the label's nearest point to the marker: a leader line when it is not beside it
    nx, ny = min(max(u, chosen[0]), chosen[2]), min(max(v, chosen[1]), chosen[3])
    leader = None
    if math.hypot(nx - u, ny - v) > r + 2 * gap + 1:
        leader = (u, v, chosen[0] if chosen[0] >= u else chosen[2], (chosen[1] + chosen[3]) // 2)
    return chosen, text, colour, leader


def _draw_labels(img: np.ndarray, labels: Sequence[_Label], st: OverlayStyle) -> None:
    """Leader lines first, then the boxes and their text (no line crosses a label)."""
    w = max(1, st.line_px // 2)
    for _, _, colour, leader in labels:
        if leader is not None:
            cv2.line(img, leader[:2], leader[2:], BLACK, w + 2, cv2.LINE_AA)
            cv2.line(img, leader[:2], leader[2:], colour, w, cv2.LINE_AA)
    for rect, text, colour, _ in labels:
        _darken(img, rect, 0.7)
        _put(img, text, rect[0], rect[1], colour, st)


def _ring(img: np.ndarray, centre: tuple[int, int], r: int, colour: tuple[int, int, int],
          st: OverlayStyle) -> None:
    """A ring with a dark halo (visible on bright and dark backgrounds) and a centre cross."""
    cv2.circle(img, centre, r, BLACK, st.line_px + 2, cv2.LINE_AA)
    cv2.circle(img, centre, r, colour, st.line_px, cv2.LINE_AA)
    arm = max(2, r // 2)
    cv2.drawMarker(img, centre, colour, cv2.MARKER_CROSS, 2 * arm, max(1, st.line_px // 2),
                   cv2.LINE_AA)


def _cross(img: np.ndarray, centre: tuple[int, int], r: int, colour: tuple[int, int, int],
           st: OverlayStyle) -> None:
    cv2.drawMarker(img, centre, BLACK, cv2.MARKER_TILTED_CROSS, 2 * r, st.line_px + 2,
                   cv2.LINE_AA)
    cv2.drawMarker(img, centre, colour, cv2.MARKER_TILTED_CROSS, 2 * r, st.line_px, cv2.LINE_AA)


def _dot(img: np.ndarray, centre: tuple[int, int], st: OverlayStyle) -> None:
    cv2.circle(img, centre, st.dot_px + 1, BLACK, -1, cv2.LINE_AA)
    cv2.circle(img, centre, st.dot_px, ORANGE, -1, cv2.LINE_AA)


def _turbo(values: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB turbo colours of ``values`` in [0, 1]."""
    s8 = np.clip(np.nan_to_num(values) * 255.0, 0, 255).astype(np.uint8)
    flat = cv2.applyColorMap(s8.reshape(-1, 1), cv2.COLORMAP_TURBO)[:, 0, ::-1]
    return flat.reshape(*s8.shape, 3)


def _legend_items(s_min: float, compact: bool = False) -> list[tuple[str, str]]:
    if compact:
        return [("bar", "score"), ("tick", f"s_min {s_min:g}"), ("ring", "pick"),
                ("fallback", "fallback"), ("dot", "next"), ("cross", "no grasp"),
                ("mask", "mask")]
    return [("bar", "score 0-1"), ("tick", f"tick = s_min {s_min:g}"), ("ring", "pick (cup size)"),
            ("fallback", "fallback < s_min"), ("dot", "next best"),
            ("cross", "no grasp"), ("mask", "mask")]


_LegendRows = list[list[tuple[str, str, int, int]]]


def _legend_rows(w: int, st: OverlayStyle, s_min: float) -> _LegendRows:
    """The legend's items laid out in rows of at most ``w`` pixels (short words if the
    long ones need three rows)."""
    glyph = max(st.line_h_px - 2 * st.pad_px, 8)
    bar_w = 5 * glyph
    for compact in (False, True):  # the short words when the long ones need three rows
        items = []
        for kind, text in _legend_items(s_min, compact):
            tw, _, _ = _text_size(text, st)
            gw = bar_w if kind == "bar" else (0 if kind == "tick" else glyph)
            items.append((kind, text, gw, gw + (st.pad_px if gw else 0) + tw + 2 * st.pad_px))
        rows: list[list[tuple[str, str, int, int]]] = [[]]
        used = st.pad_px
        for item in items:
            if rows[-1] and used + item[3] + 2 * st.pad_px > w:
                rows.append([])
                used = st.pad_px
            rows[-1].append(item)
            used += item[3] + 2 * st.pad_px
        if len(rows) <= 2:
            break
    return rows


def _legend_height(rows: _LegendRows, st: OverlayStyle) -> int:
    return len(rows) * st.line_h_px + st.pad_px


def _draw_legend(img: np.ndarray, st: OverlayStyle, s_min: float, top: int | None = None,
                 rows: _LegendRows | None = None) -> _Rect:
    """The legend as a strip from row ``top`` (default: along the bottom edge)."""
    h, w = img.shape[:2]
    glyph = max(st.line_h_px - 2 * st.pad_px, 8)
    bar_w = 5 * glyph
    rows = _legend_rows(w, st, s_min) if rows is None else rows
    height = _legend_height(rows, st)
    top = max(0, h - height) if top is None else top
    rect = (0, top, w, min(h, top + height))
    _darken(img, rect)
    for r, row in enumerate(rows):
        x = st.pad_px
        y = top + st.pad_px // 2 + r * st.line_h_px
        cy = y + st.line_h_px // 2
        for kind, text, gw, total in row:
            gx = x + st.pad_px
            if kind == "bar":
                bar = _turbo(np.linspace(0.0, 1.0, bar_w))[None].repeat(glyph // 2 + 2, axis=0)
                by = cy - bar.shape[0] // 2
                y0, y1 = max(by, 0), min(by + bar.shape[0], h)
                x1 = min(gx + bar_w, w)
                if y1 > y0 and x1 > gx:
                    img[y0:y1, gx:x1] = bar[y0 - by:y1 - by, : x1 - gx]
                # the s_min tick drawn on the bar (the next item names it)
                tx = gx + round(s_min * (bar_w - 1))
                cv2.line(img, (tx, by - 2), (tx, by + bar.shape[0] + 1), WHITE,
                         max(1, st.line_px // 2))
            elif kind == "ring":
                _ring(img, (gx + glyph // 2, cy), max(3, glyph // 2 - st.line_px), GREEN, st)
            elif kind == "fallback":
                _ring(img, (gx + glyph // 2, cy), max(3, glyph // 2 - st.line_px), RED, st)
            elif kind == "dot":
                _dot(img, (gx + glyph // 2, cy), st)
            elif kind == "cross":
                _cross(img, (gx + glyph // 2, cy), max(3, glyph // 2 - 1), GREY, st)
            elif kind == "mask":
                cv2.line(img, (gx, cy), (gx + glyph, cy), WHITE, max(1, st.outline_px),
                         cv2.LINE_AA)
            tx0 = gx + gw + (st.pad_px if gw else 0) - st.pad_px
            _put(img, text, tx0, y, WHITE, st)
            x += total + 2 * st.pad_px
    return rect


def _caption_lines(text: str, w: int, st: OverlayStyle) -> list[str]:
    """The caption wrapped to ``w`` pixels at its ``|`` separators."""
    return _wrap([s.strip() for s in text.split("|")], w - 4 * st.pad_px, st, sep="  |  ")


def _draw_caption(img: np.ndarray, lines: Sequence[str], st: OverlayStyle, top: int) -> _Rect:
    """The caption lines as a strip from row ``top``."""
    w = img.shape[1]
    rect = (0, top, w, top + len(lines) * st.line_h_px + st.pad_px)
    _darken(img, rect)
    for i, line in enumerate(lines):
        _put(img, line, st.pad_px, top + st.pad_px // 2 + i * st.line_h_px, WHITE, st)
    return rect


def _strip_tops(h: int, cap_h: int, leg_h: int, busy: np.ndarray) -> tuple[int, int]:
    """Rows where the caption and the legend strips start: caption on top and legend at
    the bottom, both on top, or both at the bottom, whichever covers the least of
    ``busy`` (H,) float (how much of each image row is scored objects and grasps)."""
    both = cap_h + leg_h
    options = [(0, h - leg_h), (0, cap_h), (h - both, h - leg_h)]
    cum = np.concatenate([[0.0], np.cumsum(busy)])

    def covered(top: int, height: int) -> float:
        a, b = max(0, top), min(h, top + height)
        return float(cum[b] - cum[a]) if b > a else 0.0

    costs = [covered(c, cap_h) + covered(g, leg_h) for c, g in options]
    best = min(range(len(options)), key=lambda i: (costs[i] - 1e-9 * (i == 0), i))
    return options[best]


def _skip_anchor(mask: np.ndarray) -> tuple[int, int] | None:
    """A pixel inside ``mask`` (H, W) bool, far from its edge: where 'no grasp' is marked."""
    if not mask.any():
        return None
    dist = cv2.distanceTransform(np.pad(mask, 1).view(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
    r, c = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return int(c), int(r)


def _object_label(obj: ObjectResult) -> tuple[list[str], tuple[int, int, int]]:
    """The label texts of an object, fullest first, and their colour."""
    g = obj.grasp
    i = obj.index
    if g is None:
        why = short_reason(obj.reason)
        return ([f"{i} no grasp: {why}", f"{i} {why}", f"{i}"] if why else [f"{i} no grasp", f"{i}"],
                GREY)
    if g.fallback:
        why = short_reason(obj.reason) or "< s_min"
        return [f"{i} {g.score:.2f} {why}", f"{i} {g.score:.2f}", f"{i}"], RED
    return [f"{i} {g.score:.2f}", f"{i}"], GREEN


def _draw_heat(out: np.ndarray, smap: np.ndarray | None, alpha: float) -> None:
    """Blend the *turbo* colours of the finite scores of ``smap`` (H, W) float into
    ``out`` (H, W, 3) uint8 in place, with opacity ``alpha``."""
    if smap is not None:
        scored = np.isfinite(smap)
        if scored.any():
            heat = _turbo(smap[scored])
            out[scored] = (alpha * heat + (1 - alpha) * out[scored]).astype(np.uint8)


def _draw_outlines(out: np.ndarray, masks: np.ndarray | None, st: OverlayStyle) -> None:
    """Draw each mask's outer outline (white on black) of ``masks`` (N, H, W) into ``out``."""
    if masks is not None:
        for m in masks:
            contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL,
                                           cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(out, contours, -1, BLACK, st.outline_px + 1, cv2.LINE_AA)
            cv2.drawContours(out, contours, -1, WHITE, st.outline_px, cv2.LINE_AA)


def _busy_rows(result: FrameResult, smap: np.ndarray | None, masks: np.ndarray | None,
               st: OverlayStyle, shape: tuple[int, int]) -> np.ndarray:
    """(H,) float: how much of each image row the scored pixels (or masks, without a
    score map) and the grasp rings occupy, for :func:`_strip_tops`."""
    h, w = shape
    busy = np.zeros(h)
    if smap is not None:
        busy += np.count_nonzero(np.isfinite(smap), axis=1)
    elif masks is not None:
        busy += np.count_nonzero(masks.any(axis=0), axis=1)
    for obj in result.objects:
        if obj.grasp is not None:
            v0 = int(obj.grasp.pixel_uv[1])
            busy[max(0, v0 - st.ring_min_px):v0 + st.ring_min_px + 1] += 0.25 * w
    return busy


def _draw_markers(
    out: np.ndarray, frame: Frame, result: FrameResult, masks: np.ndarray | None,
    st: OverlayStyle,
) -> list[tuple[list[str], tuple[int, int, int], int, int, int]]:
    """Draw the ranked candidates' dots, then each object's ring (its grasp, the cup's
    size at its depth) or grey cross (no grasp, inside its mask) into ``out``.

    Returns one ``(texts, colour, u, v, r)`` per marked object: its label texts
    (fullest first), their colour and the marker's centre and radius, pixels.
    """
    f_px = frame.intrinsics.f_px
    cup_r = 0.5 * float(result.params.get("cup_diameter_m", 0.015))
    labels: list[tuple[list[str], tuple[int, int, int], int, int, int]] = []
    for obj in result.objects:
        for cand in obj.candidates[1:]:
            _dot(out, (int(cand.pixel_uv[0]), int(cand.pixel_uv[1])), st)
    for i, obj in enumerate(result.objects):
        g = obj.grasp
        text, colour = _object_label(obj)
        if g is None:
            anchor = None if masks is None else _skip_anchor(masks[i])
            if anchor is None:
                continue
            r = st.ring_min_px
            _cross(out, anchor, r, GREY, st)
            labels.append((text, colour, anchor[0], anchor[1], r))
            continue
        u, v = (int(x) for x in g.pixel_uv)
        r_px = round(cup_r * f_px / max(float(g.point_m[2]), 1e-3))
        r = max(st.ring_min_px, r_px)
        _ring(out, (u, v), r, colour, st)
        labels.append((text, colour, u, v, r))
    return labels


# ---------------------------------------------------------------- public

def draw_overlay(frame: Frame, result: FrameResult, *, alpha: float = 0.6,
                 caption: str | None = None, legend: bool = True) -> np.ndarray:
    """Render ``result`` over ``frame.rgb``, legible at any resolution.

    Footprint-averaged scores inside the scored masks are drawn with the
    *turbo* colour map (blue 0 to red 1) blended with the RGB; mask outlines in
    white. Each object's selected grasp is a green ring of the cup's size (at
    least :attr:`OverlayStyle.ring_min_px`) labelled with its index and score;
    a fallback (no point reached ``s_min``) is a red ring labelled with the
    reason; an object without a grasp gets a grey cross inside its mask and
    the reason; other ranked candidates are orange dots. A caption strip along
    the top names the frame, method, preset and counts; a legend strip along
    the bottom explains the colours and symbols. Sizes come from
    :func:`overlay_style`.

    Parameters
    ----------
    frame : Frame
        The frame that was scored (its ``rgb`` is the background).
    result : FrameResult
        With ``score_map`` for the heat map (``keep_maps=True`` in batch runs);
        without it only the markers are drawn.
    alpha : float
        Heat map opacity in [0, 1].
    caption : str, optional
        The caption text (``|`` separates parts that may wrap onto lines);
        default :func:`default_caption` with the frame's file name. ``""``: none.
    legend : bool
        Draw the legend strip.

    Returns
    -------
    (H, W, 3) uint8 RGB image, the frame's size (``frame.rgb`` is not modified).
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    out = np.ascontiguousarray(frame.rgb.copy())
    h, w = out.shape[:2]
    st = overlay_style(out.shape)
    smap = result.score_map
    _draw_heat(out, smap, alpha)
    masks = result.masks if result.masks is not None else frame.masks
    if masks is not None and masks.shape[0] != len(result.objects):
        masks = None
    _draw_outlines(out, masks, st)
    taken: list[_Rect] = []
    if caption is None:
        caption = default_caption(result, _frame_name(frame, result))
    s_min = float(result.params.get("s_min", 0.5))
    lines = _caption_lines(caption, w, st) if caption else []
    rows = _legend_rows(w, st, s_min) if legend else []
    cap_h = len(lines) * st.line_h_px + st.pad_px if lines else 0
    leg_h = _legend_height(rows, st) if rows else 0
    # Which rows the objects and grasps occupy: the strips go where they cover least.
    busy = _busy_rows(result, smap, masks, st, (h, w))
    cap_top, leg_top = _strip_tops(h, cap_h, leg_h, busy)
    if lines:
        taken.append(_draw_caption(out, lines, st, cap_top))
    if rows:
        taken.append(_draw_legend(out, st, s_min, leg_top, rows))
    free = (0, 0, w, h)
    labels = _draw_markers(out, frame, result, masks, st)
    for _, _, u, v, r in labels:  # labels keep off every ring
        taken.append((u - r - st.line_px, v - r - st.line_px, u + r + st.line_px + 1,
                      v + r + st.line_px + 1))
    # Rings first, then labels (a label may cover another object's heat, never a ring's centre).
    _draw_labels(out, [_place_label(texts, colour, u, v, r, st, taken, free)
                       for texts, colour, u, v, r in labels], st)
    return out


def shrink_to_width(image: np.ndarray, width_px: int) -> np.ndarray:
    """``image`` (H, W, 3) uint8 scaled to ``width_px`` wide (area filter), aspect kept;
    returned as is when it is not wider."""
    h, w = image.shape[:2]
    if w <= width_px:
        return image
    new_h = max(1, round(h * width_px / w))
    return cv2.resize(image, (int(width_px), new_h), interpolation=cv2.INTER_AREA)


def contact_sheet(images: Sequence[np.ndarray], captions: Sequence[str], *,
                  tile_width_px: int = 400, columns: int | None = None,
                  title: str | None = None, s_min: float = 0.5) -> np.ndarray:
    """Many overlays on one page: one tile per image with its caption under it.

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 RGB
        Typically :func:`draw_overlay` outputs (any sizes; each is scaled to
        ``tile_width_px`` wide, its aspect kept, and centred in a tile as tall
        as the tallest).
    captions : sequence of str
        One per image, drawn under its tile at a size legible on the sheet
        (wrapped at ``|``), e.g. ``"m2t2_real_00 | sobel | 9 picks, 3 fallbacks"``.
    tile_width_px : int
        Width of a tile (pixels).
    columns : int, optional
        Tiles per row; default about the square root of the count (at most 6).
    title : str, optional
        A line above the tiles; the sheet also ends with the overlay legend.
    s_min : float
        The threshold the legend's colour bar marks.

    Returns
    -------
    (H, W, 3) uint8 RGB.
    """
    if len(images) != len(captions):
        raise ValueError(f"{len(images)} image(s) but {len(captions)} caption(s)")
    if not images:
        raise ValueError("contact_sheet needs at least one image")
    if tile_width_px < 32:
        raise ValueError(f"tile_width_px must be at least 32, got {tile_width_px}")
    cols = columns if columns is not None else min(6, math.ceil(math.sqrt(len(images))))
    if cols < 1:
        raise ValueError(f"columns must be positive, got {columns}")
    cols = min(cols, len(images))
    tiles = []
    for img in images:
        a = np.asarray(img)
        if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
            raise ValueError(f"images must be (H, W, 3) uint8, got {a.shape} {a.dtype}")
        h, w = a.shape[:2]
        scale = tile_width_px / w
        tiles.append(cv2.resize(a, (tile_width_px, max(1, round(h * scale))),
                                interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR))
    tile_h = max(t.shape[0] for t in tiles)
    gap = max(4, tile_width_px // 60)
    sheet_w = cols * tile_width_px + (cols + 1) * gap
    rows = math.ceil(len(tiles) / cols)
    # Captions at the size a 480-pixel-high image would use: legible whatever the tile.
    st = overlay_style((max(480, tile_width_px), max(480, tile_width_px)))
    st = OverlayStyle(**{**st.__dict__, "font_scale": 0.45, "text_px": 1})
    st = OverlayStyle(**{**st.__dict__, "line_h_px": _text_size("Ag", st)[1]
                         + _text_size("Ag", st)[2] + 2 * st.pad_px})
    wrapped = [_wrap([s.strip() for s in c.split("|")], tile_width_px - 2 * st.pad_px, st,
                     sep="  |  ") for c in captions]
    cap_h = max(len(w) for w in wrapped) * st.line_h_px
    title_lines = _wrap([title], sheet_w - 2 * gap, st) if title else []
    title_h = len(title_lines) * st.line_h_px
    legend_rows = _legend_rows(sheet_w, st, s_min)
    legend_h = _legend_height(legend_rows, st)
    cell_h = tile_h + cap_h
    sheet_h = title_h + rows * cell_h + (rows + 1) * gap + legend_h
    sheet = np.full((sheet_h, sheet_w, 3), 24, np.uint8)
    for i, line in enumerate(title_lines):
        _put(sheet, line, gap, i * st.line_h_px, WHITE, st)
    for k, (tile, lines) in enumerate(zip(tiles, wrapped)):
        r, c = divmod(k, cols)
        x = gap + c * (tile_width_px + gap)
        y = title_h + gap + r * (cell_h + gap)
        off = (tile_h - tile.shape[0]) // 2
        sheet[y + off:y + off + tile.shape[0], x:x + tile_width_px] = tile
        for i, line in enumerate(lines):
            _put(sheet, line, x, y + tile_h + i * st.line_h_px, WHITE, st)
    # The legend strip along the bottom, at the caption size.
    strip = np.zeros((legend_h, sheet_w, 3), np.uint8)
    _draw_legend(strip, st, s_min, 0, legend_rows)
    sheet[sheet_h - legend_h:] = strip
    return sheet
