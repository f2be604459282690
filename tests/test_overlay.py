"""The overlay and the contact sheet: sizes kept, legend drawn, text that grows with the image."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from geosuction import Frame, Intrinsics
from geosuction.overlay import (
    GREEN,
    GREY,
    RED,
    contact_sheet,
    default_caption,
    draw_overlay,
    overlay_style,
    preset_name,
    short_reason,
)
from geosuction.params import ScoringParams
from geosuction.pose import grasp_pose
from geosuction.result import FrameResult, Grasp, ObjectResult

BG = 128  # the uniform grey background of the synthetic frames

SIZES = [(240, 320), (386, 516), (720, 1280), (3000, 4000)]


def _grasp(u, v, z, score, *, fallback=False):
    p = np.array([0.0, 0.0, z])
    return Grasp(pixel_uv=(u, v), point_m=p, normal=np.array([0, 0, -1.0]),
                 approach=np.array([0, 0, 1.0]), grasp2cam=grasp_pose(p, [0, 0, 1.0]),
                 score=score, flatness=score, tilt_deg=0.0, method="sobel", fallback=fallback)


def scene(h, w, params=None):
    """A grey frame with three square objects in the middle band: a pick, a fallback and
    one without a grasp; the score map covers the first two."""
    intr = Intrinsics(fx=1.2 * w, fy=1.2 * w, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w, height=h)
    rgb = np.full((h, w, 3), BG, np.uint8)
    depth = np.full((h, w), 0.6, np.float32)
    side = max(8, w // 8)
    masks = np.zeros((3, h, w), bool)
    centres = [(w // 5, h // 2), (w // 2, h // 2), (4 * w // 5, h // 2)]
    for m, (u, v) in zip(masks, centres):
        m[v - side // 2:v + side // 2, u - side // 2:u + side // 2] = True
    frame = Frame(rgb, depth, intr, masks, meta={"source": "/data/bin_frame_07.npz"})
    smap = np.full((h, w), np.nan, np.float32)
    smap[masks[0]] = 0.9
    smap[masks[1]] = 0.2
    (u0, v0), (u1, v1), _ = centres
    objects = (
        ObjectResult(0, "carton", _grasp(u0, v0, 0.6, 0.9),
                     None, (_grasp(u0, v0, 0.6, 0.9), _grasp(u0 + side // 4, v0, 0.6, 0.8))),
        ObjectResult(1, "carton", _grasp(u1, v1, 0.6, 0.2, fallback=True),
                     "no point reached s_min=0.5; global maximum used"),
        ObjectResult(2, "bottle", None,
                     "only 12 valid depth pixels in the mask (min_object_pixels=50)"),
    )
    result = FrameResult("sobel", objects, np.array([0, 0, 1.0]), "given",
                         (params or ScoringParams()).to_dict(), source="/data/bin_frame_07.npz",
                         score_map=smap, masks=masks)
    return frame, result


def _near(img, colour, tol=40):
    return np.all(np.abs(img.astype(int) - np.array(colour)) <= tol, axis=-1)


def _strip_height(img, from_top=True):
    """Rows at the top (or bottom) whose background was darkened by a strip."""
    rows = img[:, :4].astype(int).mean(axis=(1, 2))  # the left edge: background or strip
    rows = rows if from_top else rows[::-1]
    dark = rows < BG - 20
    return int(np.argmin(dark)) if not dark.all() else len(rows)


@pytest.mark.parametrize("h, w", SIZES)
def test_overlay_keeps_the_size_and_the_input(h, w):
    frame, result = scene(h, w)
    before = frame.rgb.copy()
    out = draw_overlay(frame, result)
    assert out.shape == (h, w, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(frame.rgb, before)


@pytest.mark.parametrize("h, w", SIZES)
def test_caption_and_legend_strips_with_the_colour_scale(h, w):
    frame, result = scene(h, w)
    out = draw_overlay(frame, result)
    top, bottom = _strip_height(out, True), _strip_height(out, False)
    st = overlay_style(out.shape)
    # The objects are in the middle band: caption on top, legend at the bottom.
    assert top >= st.line_h_px and bottom >= st.line_h_px
    legend = out[h - bottom:]
    # The turbo bar's ends (dark blue for 0, dark red for 1) are in the legend strip.
    assert _near(legend, (48, 18, 59), 30).any() and _near(legend, (122, 4, 3), 30).any()
    # Its symbols: a green ring, a red ring, a grey cross.
    assert _near(legend, GREEN).any() and _near(legend, RED).any() and _near(legend, GREY, 20).any()
    # Without the legend and the caption, those rows stay the background.
    bare = draw_overlay(frame, result, legend=False, caption="")
    assert _strip_height(bare, True) == 0 and _strip_height(bare, False) == 0


def test_sizes_grow_with_the_resolution_and_stay_legible_when_small():
    styles = [overlay_style((h, w)) for h, w in SIZES]
    for small, big in itertools.pairwise(styles):
        assert big.font_scale >= small.font_scale and big.line_h_px >= small.line_h_px
        assert big.line_px >= small.line_px and big.ring_min_px >= small.ring_min_px
    assert styles[-1].font_scale > 2.5 * styles[2].font_scale > styles[0].font_scale
    assert styles[0].line_h_px >= 12  # about 9 px capitals at 320x240
    # The drawn caption strip (one line) grows with the image too.
    heights = [_strip_height(draw_overlay(*scene(h, w), caption="frame"), True) for h, w in SIZES]
    assert heights == sorted(heights) and heights[-1] > 4 * heights[0]


@pytest.mark.parametrize("h, w", [(240, 320), (720, 1280)])
def test_each_object_is_labelled_in_its_colour(h, w):
    frame, result = scene(h, w)
    out = draw_overlay(frame, result, legend=False, caption="")
    band = out[h // 4: 3 * h // 4]  # the objects' band, away from the strips
    assert _near(band, GREEN).sum() > 20  # ring and "0 0.90"
    assert _near(band, RED).sum() > 20  # ring and "1 0.20 < s_min"
    inside = out[frame.masks[2]]
    assert _near(inside, GREY, 20).any()  # the no-grasp cross inside its mask
    # Removing the fallback removes the red.
    calm = FrameResult(**{**result.__dict__, "objects": result.objects[:1]})
    assert _near(draw_overlay(frame, calm, legend=False, caption="")[h // 4: 3 * h // 4],
                 RED).sum() == 0


def test_the_caption_names_frame_method_preset_and_counts():
    _frame, result = scene(240, 320)
    text = default_caption(result, "bin_frame_07")
    assert "bin_frame_07" in text and "sobel" in text and "preset default" in text
    assert "3 objects: 1 pick, 1 fallback, 1 no grasp" in text
    assert preset_name(ScoringParams.paper().to_dict()) == "paper"
    assert preset_name(ScoringParams(s_min=0.7).to_dict()) == "default+changes"


def test_short_reasons():
    assert short_reason(None) == ""
    assert short_reason("no point reached s_min=0.5; global maximum used") == "< s_min"
    assert short_reason("only 12 valid depth pixels in the mask (min_object_pixels=50)") \
        == "12 depth px"
    assert short_reason("no pixel has 90% of the cup disk on the object; support requirement "
                        "relaxed; no point reached s_min=0.5; global maximum used") \
        == "cup overhangs, < s_min"
    odd = short_reason("a brand-new reason nobody mapped, with a long tail of words: details")
    assert len(odd) <= 28 and odd.startswith("a brand-new reason")


def test_contact_sheet_layout_and_captions():
    images = [draw_overlay(*scene(h, w)) for h, w in [(240, 320), (386, 516), (720, 1280)]]
    images += images[:2]
    sheet = contact_sheet(images, [f"frame_{i} | sobel | 1 pick" for i in range(5)],
                          tile_width_px=200, columns=3)
    gap = max(4, 200 // 60)
    assert sheet.shape[1] == 3 * 200 + 4 * gap and sheet.dtype == np.uint8
    # Two rows of tiles: the first column's tiles start at the gap, the background between.
    col = sheet[:, gap + 100].astype(int).sum(axis=1)
    assert (col != 3 * 24).sum() > 2 * 150  # two tiles (and their captions) in that column
    # A caption under every tile: white text on the sheet's background.
    white = _near(sheet, (255, 255, 255), 60)
    assert white[:, gap:gap + 200].any() and white[:, 2 * gap + 400:3 * gap + 600].any()
    with pytest.raises(ValueError, match="caption"):
        contact_sheet(images, ["one"])
    with pytest.raises(ValueError, match="at least one image"):
        contact_sheet([], [])
