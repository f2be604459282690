"""Offline segmentation against an empty-scene depth (``Frame.depth_background_m``)."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner
from tools.analytic import Box, Plane, make_frame, render

from geosuction import Frame, Intrinsics, depth_to_points, read_frame, score_frame, write_frame
from geosuction.cli import cli
from geosuction.scene import (MAX_BACKGROUND_BEHIND, background_behind, segment_frame,
                              segment_objects)

K = Intrinsics(300.0, 300.0, 119.5, 89.5, 240, 180)


def _tote() -> list:
    """A tote: floor at z = 0.7 m, four walls flaring outward by 20 degrees."""
    t = np.tan(np.radians(20.0))
    return [Plane((0, 0, -1.0), 0.7),
            Plane((1.0, 0.0, t), -(0.12 + 0.7 * t)), Plane((-1.0, 0.0, t), -(0.12 + 0.7 * t)),
            Plane((0.0, 1.0, t), -(0.09 + 0.7 * t)), Plane((0.0, -1.0, t), -(0.09 + 0.7 * t))]


def _full_tote() -> tuple[list, list]:
    """A tote whose floor is hidden: a slab of cartons fills it, a box lies on the slab."""
    contents = [Box((0.0, 0.0, 0.67), (0.30, 0.24, 0.06)),
                Box((0.02, 0.0, 0.615), (0.08, 0.06, 0.05))]
    return contents, _tote()


def _frames(shift_px: int = 0):
    contents, tote = _full_tote()
    frame = make_frame(contents + tote, K, object_ids=[0, 1], noise_m=0.0004, rng=3)
    empty = make_frame(tote, K, object_ids=[], noise_m=0.0004, rng=4).depth_m
    if shift_px:
        empty = np.roll(empty, shift_px, axis=1)
    _, ids = render(contents + tote, K)
    return frame, empty, ids


def test_a_full_tote_against_its_empty_depth_gives_every_carton_and_no_wall():
    frame, empty, ids = _frames()
    points, valid = depth_to_points(frame.depth_m, K)
    background, _ = depth_to_points(empty, K)
    assert background_behind(points, valid, background) < 0.001
    masks, plane = segment_objects(points, valid, background=background, rng=0)
    assert plane is not None and abs(plane.normal[2]) > 0.999  # the empty tote's floor
    assert masks.shape[0] == 2
    for truth in frame.masks:
        assert max((m & truth).sum() / (m | truth).sum() for m in masks) > 0.8
    assert not (masks.any(axis=0) & (ids >= 2)).any()  # nothing on the tote
    # Without it the slab's top is taken for the floor: the slab is lost.
    alone, _ = segment_objects(points, valid, rng=0)
    slab = frame.masks[0]
    assert all((m & slab).sum() / (m | slab).sum() < 0.5 for m in alone)


def test_an_empty_tote_put_back_two_pixels_off_gives_no_wall():
    frame, empty, ids = _frames(shift_px=2)
    points, valid = depth_to_points(frame.depth_m, K)
    background, _ = depth_to_points(empty, K)
    # Compared pixel for pixel, 6 % of the frame lies behind it and 110 wall pixels rise.
    assert background_behind(points, valid, background) < MAX_BACKGROUND_BEHIND
    masks, _ = segment_objects(points, valid, background=background, rng=0)
    assert masks.shape[0] == 2
    assert not (masks.any(axis=0) & (ids >= 2)).any()


def test_a_background_of_another_view_is_ignored_with_a_note():
    frame, empty, _ = _frames()
    # The tote moved 4 cm nearer: the floor and walls of the frame lie behind it.
    moved = np.where(empty > 0, empty - 0.04, 0).astype(np.float32)
    points, valid = depth_to_points(frame.depth_m, K)
    assert background_behind(points, valid, depth_to_points(moved, K)[0]) > MAX_BACKGROUND_BEHIND
    bare = dataclasses.replace(frame, masks=None, labels=None, depth_background_m=moved)
    result = score_frame(bare, rng=0)
    assert any(n.startswith("background depth ignored: ") for n in result.notes)
    used = score_frame(dataclasses.replace(bare, depth_background_m=empty), rng=0)
    assert any("against the background depth" in n for n in used.notes)
    assert len(used.objects) == 2


def test_a_background_without_depth_is_ignored_with_a_note():
    frame, empty, _ = _frames()
    bare = dataclasses.replace(frame, masks=None, labels=None)
    alone = score_frame(bare, rng=0)
    for bad in (np.zeros_like(empty), np.full_like(empty, np.nan),
                np.where(np.arange(empty.shape[1]) < 60, empty, 0).astype(np.float32)):
        result = score_frame(dataclasses.replace(bare, depth_background_m=bad), rng=0)
        ignored = [n for n in result.notes if n.startswith("background depth ignored: ")]
        assert len(ignored) == 1 and "(fewer than 50%)" in ignored[0]
        assert len(result.objects) == len(alone.objects)


def test_background_depth_round_trips_and_is_checked(tmp_path):
    frame, empty, _ = _frames()
    with_bg = dataclasses.replace(frame, depth_background_m=empty)
    path = tmp_path / "tote.npz"
    write_frame(path, with_bg)
    back = read_frame(path)
    np.testing.assert_array_equal(back.depth_background_m, empty)
    with pytest.raises(ValueError, match="depth_background_m is 10x10 but the depth is 240x180"):
        dataclasses.replace(frame, depth_background_m=np.ones((10, 10), np.float32))
    arrays = dict(np.load(path))
    arrays["depth_background"] = np.ones((5, 5), np.float32)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="depth_background must have the depth's shape"):
        read_frame(tmp_path / "bad.npz")
    assert isinstance(back, Frame)


def _tote_files(tmp_path, masks: bool = False):
    """Write ``tote.npz`` (the full tote; with its masks or without) and ``empty.npz`` (the
    empty tote's depth as a frame) and ``small.npz`` (a frame of another size)."""
    frame, empty, _ = _frames()
    tote = frame if masks else dataclasses.replace(frame, masks=None, labels=None)
    write_frame(tmp_path / "tote.npz", tote)
    write_frame(tmp_path / "empty.npz", dataclasses.replace(frame, depth_m=empty, masks=None,
                                                             labels=None))
    write_frame(tmp_path / "small.npz", Frame(rgb=None, depth_m=np.ones((10, 12), np.float32),
                                              intrinsics=Intrinsics(10.0, 10.0, 5.5, 4.5, 12, 10)))


def test_score_background_option_segments_every_frame_against_the_empty_scene(tmp_path):
    _tote_files(tmp_path)
    runner = CliRunner()
    alone = runner.invoke(cli, ["score", str(tmp_path / "tote.npz"), "--json", "-j", "1"])
    used = runner.invoke(cli, ["score", str(tmp_path / "tote.npz"), "--json", "-j", "1",
                               "--background", str(tmp_path / "empty.npz")])
    assert alone.exit_code == 0 and used.exit_code == 0, used.output
    n_alone = json.loads(alone.stdout.splitlines()[-1])["n_objects"]
    doc = json.loads(used.stdout.splitlines()[-1])
    assert (n_alone, doc["n_objects"]) == (1, 2)
    assert any("against the background depth" in n for n in doc["notes"])
    bad = runner.invoke(cli, ["score", str(tmp_path / "tote.npz"), "-j", "1",
                              "--background", str(tmp_path / "small.npz")])
    assert bad.exit_code == 2
    assert "depth_background_m is 12x10 but the depth is 240x180" in bad.stderr
    missing = runner.invoke(cli, ["score", str(tmp_path / "tote.npz"),
                                  "--background", str(tmp_path / "nope.npz")])
    assert missing.exit_code == 2
    assert missing.stderr.strip().splitlines()[-1].endswith(
        f"--background {tmp_path / 'nope.npz'}: no such frame file: {tmp_path / 'nope.npz'}")


def test_detect_background_option_gives_the_plane_detector_every_carton(tmp_path):
    _tote_files(tmp_path)
    runner = CliRunner()
    counts = []
    for extra in ([], ["--background", str(tmp_path / "empty.npz")]):
        out = tmp_path / f"masks{len(extra)}.npz"
        run = runner.invoke(cli, ["detect", str(tmp_path / "tote.npz"), "--out", str(out),
                                  "--json", *extra])
        assert run.exit_code == 0, run.output
        written = read_frame(out)
        assert written.depth_background_m is None  # the option's depth is not written
        counts.append(written.masks.shape[0])
    assert counts[1] == 2 and counts[0] < 2
    wrong = runner.invoke(cli, ["detect", str(tmp_path / "tote.npz"), "--out",
                                str(tmp_path / "x.npz"), "--detector", "local",
                                "--background", str(tmp_path / "empty.npz")])
    assert wrong.exit_code == 2
    assert wrong.stderr.strip().endswith("--background applies to --detector plane only")
    assert not (tmp_path / "x.npz").exists()
    size = runner.invoke(cli, ["detect", str(tmp_path / "tote.npz"), "--out",
                               str(tmp_path / "x.npz"), "--background", str(tmp_path / "small.npz")])
    assert size.exit_code == 2
    assert "depth_background_m is 12x10 but the depth is 240x180" in size.stderr
    assert not (tmp_path / "x.npz").exists()  # nothing half-written


def test_evaluate_no_masks_background_option_judges_frames_against_the_empty_scene(tmp_path):
    _tote_files(tmp_path, masks=True)  # the tote with its ground-truth masks
    runner = CliRunner()
    args = ["evaluate", "--no-masks", "--method", "sobel", "--preset", "default", "--json",
            str(tmp_path / "tote.npz")]
    tables = []
    for extra in ([], ["--background", str(tmp_path / "empty.npz")]):
        run = runner.invoke(cli, args + extra)
        assert run.exit_code == 0, run.output
        doc = json.loads(run.stdout.splitlines()[-1])
        tables.append(doc["no_masks"][0]["table"][-1])
    assert tables[0]["inside"] < 2 and tables[1]["inside"] == 2
    assert tables[1]["background"] == 0
    bad = runner.invoke(cli, args + ["--background", str(tmp_path / "small.npz")])
    assert bad.exit_code == 2
    assert (f"skipped {tmp_path / 'tote.npz'}: --background: depth_background_m is 12x10 "
            "but the depth is 240x180") in bad.stderr
    masked = runner.invoke(cli, ["evaluate", str(tmp_path / "tote.npz"),
                                 "--background", str(tmp_path / "empty.npz")])
    assert masked.exit_code == 2
    assert masked.stderr.strip().endswith("and --background need --no-masks")


def test_segment_frame_uses_the_frames_background_and_says_so():
    # The one entry the scorer and the plane detector share: the frame's own background
    # is used (or ignored with the reason), the unseen shares come one per mask.
    frame, empty, _ = _frames()
    bare = dataclasses.replace(frame, masks=None, labels=None)
    masks, plane, unseen, notes = segment_frame(
        dataclasses.replace(bare, depth_background_m=empty), rng=0)
    assert masks.shape[0] == 2 and unseen.shape == (2,) and plane is not None
    assert notes == ["offline segmentation against the background depth (the empty scene)"]
    alone, _, unseen_alone, none = segment_frame(bare, rng=0)
    assert none == [] and alone.shape[0] == unseen_alone.shape[0] == 1
    moved = np.where(empty > 0, empty - 0.04, 0).astype(np.float32)
    _, _, _, ignored = segment_frame(dataclasses.replace(bare, depth_background_m=moved), rng=0)
    assert len(ignored) == 1 and ignored[0].startswith("background depth ignored: ")
