"""What the CLI prints and draws: the score table's columns, --contact-sheet, --version's
help, detect's warnings."""

from __future__ import annotations

import itertools
import re

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from tools.analytic import Box, Plane, make_frame

from geosuction import Intrinsics, write_frame
from geosuction.cli import VERSION_OF, cli, versions
from geosuction.cli._table import MAX_NAME, ResultTable, ellipsize

from .test_overlay import scene

K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)
LONG = "a_rather_long_frame_name_from_some_dataset_dump_0001"


def run(*args):
    return CliRunner().invoke(cli, list(map(str, args)))


def _check_columns(table: ResultTable, lines: list[str]) -> None:
    """Every column of every line sits in its span, with spaces between the spans."""
    spans = table.spans
    for line in lines:
        for (a, b), (c, _) in itertools.pairwise(spans):
            assert line[b:c].strip() == "", (line, b, c)  # the separator is blank


def test_table_columns_stay_aligned_with_long_frame_names():
    _, result = scene(240, 320)
    table = ResultTable(["a", LONG])
    header = table.header()
    lines = [header] + table.rows("a", result) + table.rows(LONG, result)
    _check_columns(table, lines)
    spans = table.spans
    # Each cell is where its header is: the score column holds the scores.
    score_col = spans[6]
    assert header[slice(*score_col)].strip() == "score (0-1)"
    scores = [line[slice(*score_col)].strip() for line in lines[1:]]
    assert scores == ["0.90", "0.20", "-"] * 2
    # The long name is shortened to the cap, keeping its start and end.
    assert lines[-1].startswith(ellipsize(LONG, min(MAX_NAME, len(LONG))))
    assert len(ellipsize(LONG, 20)) == 20 and ellipsize(LONG, 20).endswith("_0001")
    assert "fallback (< s_min)" in lines[2] and "no grasp: only 12 valid" in lines[3]


def test_every_numeric_header_names_its_unit():
    header = ResultTable(["x"]).header()
    for name in ("pixel u,v (px)", "point x,y,z (mm)", "score (0-1)", "flat (0-1)",
                 "tilt (deg)"):
        assert name in header


@pytest.fixture
def two_frames(tmp_path):
    f = make_frame([Plane((0, 0, -1.0), 0.6), Box((0, 0, 0.57), (0.08, 0.06, 0.06))], K)
    d = tmp_path / "frames"
    d.mkdir()
    write_frame(d / "a.npz", f)
    write_frame(d / f"{LONG}.npz", f)
    return d


def test_cli_table_aligned_across_frames(two_frames):
    r = run("score", two_frames, "--jobs", "1")
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    header = lines[0]
    end = header.index("score (0-1)") + len("score (0-1)")
    rows = lines[1:]
    assert len(rows) == 2 and any(row.startswith("a ") for row in rows)
    for row in rows:
        assert re.fullmatch(r"\d\.\d\d", row[end - 4:end]), row  # the score ends where its header
        assert row[end:end + 2] == "  "


def test_contact_sheet_of_a_directory(two_frames, tmp_path):
    sheet = tmp_path / "out" / "sheet.png"
    r = run("score", two_frames, "--jobs", "1", "--contact-sheet", sheet)
    assert r.exit_code == 0, r.output
    img = cv2.imread(str(sheet))
    assert img is not None and img.shape[1] > 2 * 400  # two tiles side by side
    assert not list(tmp_path.glob("frames/*.png"))  # no overlay left beside the frames
    # With --overlay too, the overlays stay and the sheet is made from them.
    r = run("score", two_frames, "--jobs", "1", "--overlay", f"{tmp_path / 'ov'}/",
            "--contact-sheet", sheet)
    assert r.exit_code == 0, r.output
    assert len(list((tmp_path / "ov").glob("*.png"))) == 2


def test_contact_sheet_output_checks(two_frames, tmp_path):
    r = run("score", two_frames / "a.npz", "--contact-sheet", two_frames / "a.npz")
    assert r.exit_code == 2 and "over the input" in r.stderr
    r = run("score", two_frames, "--contact-sheet", tmp_path / "x.png", "--out", tmp_path / "x.png")
    assert r.exit_code == 2 and "same file" in r.stderr
    r = run("score", two_frames, "--contact-sheet", f"{tmp_path}/")
    assert r.exit_code == 2 and "is a directory" in r.stderr


def test_version_help_names_every_library_it_prints():
    r = run("--help")
    help_text = " ".join(r.stdout.split())
    printed = run("--version").stdout.strip().splitlines()
    assert len(printed) == 2 + len(VERSION_OF) == len(versions())  # geosuction, python, the rest
    for dist in VERSION_OF:
        shown = "OpenCV" if dist == "opencv-python-headless" else dist
        assert shown in help_text, dist


def test_detect_prints_a_grabcut_note_once(tmp_path):
    f = make_frame([Plane((0, 0, -1.0), 0.6), Box((0, 0, 0.57), (0.08, 0.06, 0.06))], K)
    path = write_frame(tmp_path / "black.npz", f.replace(rgb=np.zeros_like(f.rgb)))
    r = run("detect", path, "--detector", "plane", "--segmenter", "grabcut",
            "--out", tmp_path / "masks.npz")
    assert r.exit_code == 0, r.output
    assert r.stderr.count("gave an empty mask") == 1, r.stderr
