"""Shared fixtures: the real-data directory and small analytic scenes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from tools.analytic import Box, Plane, make_frame

from geosuction import Intrinsics

ROOT = Path(__file__).resolve().parents[1]
#: The small camera of the CLI tests' box frame (160x120, f = 300 px).
CLI_K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)


def run_cli(*args):
    """``geosuction ARGS...`` through click's runner (arguments stringified)."""
    from click.testing import CliRunner

    from geosuction.cli import cli

    return CliRunner().invoke(cli, list(map(str, args)))


@pytest.fixture
def frame_path(tmp_path):
    """An 8 x 6 cm box top 3 cm above a plane at 0.6 m, written to ``box.npz``."""
    from geosuction import write_frame

    f = make_frame([Plane((0, 0, -1.0), 0.6), Box((0, 0, 0.57), (0.08, 0.06, 0.06))], CLI_K)
    return write_frame(tmp_path / "box.npz", f)


def realdata_dir() -> Path | None:
    """``$GEOSUCTION_REALDATA`` or ``../shared/realdata`` beside the checkout."""
    env = os.environ.get("GEOSUCTION_REALDATA")
    candidates = [Path(env)] if env else []
    candidates += [ROOT.parent / "shared" / "realdata", ROOT.parent.parent / "shared" / "realdata"]
    for c in candidates:
        if c.is_dir() and any(c.glob("*.npz")):
            return c
    return None


def realdata_files() -> list[Path]:
    d = realdata_dir()
    return sorted(d.glob("*.npz")) if d else []


REALDATA_REASON = "no real frames: set GEOSUCTION_REALDATA or place ../shared/realdata beside the checkout"


def read_real_frame(stem: str):
    """The real frame ``<stem>.npz`` read with :func:`geosuction.read_frame`; the test is
    skipped when it is not among the real frames (the set grows and may be absent)."""
    from geosuction import read_frame

    files = {p.stem: p for p in realdata_files()}
    if stem not in files:
        pytest.skip(f"{stem} is not among the real frames")
    return read_frame(files[stem])


@pytest.fixture
def intrinsics() -> Intrinsics:
    """A small 160x120 camera (focal 200 px)."""
    return Intrinsics(fx=200.0, fy=200.0, cx=79.5, cy=59.5, width=160, height=120)


@pytest.fixture
def plane_frame(intrinsics):
    """A fronto-parallel plane at 0.5 m, one mask over a central square."""
    frame = make_frame([Plane((0, 0, -1), 0.5)], intrinsics, object_ids=[])
    mask = np.zeros(frame.shape, bool)
    mask[30:90, 40:120] = True
    return frame.with_masks(mask[None])


@pytest.fixture(scope="session")
def box_top_scene():
    """160x120, f = 200 px: a 0.1 x 0.08 m box top 0.06 m above a plane at 0.6 m, one mask."""
    return make_frame([Plane((0, 0, -1.0), 0.6), Box((0.0, 0.0, 0.57), (0.10, 0.08, 0.06))],
                      Intrinsics(fx=200.0, fy=200.0, cx=79.5, cy=59.5, width=160, height=120))


@pytest.fixture(scope="session")
def box_top_reference(box_top_scene):
    """The box top scored with Sobel, seed 0: what every other input layout must give."""
    import geosuction as gs

    return gs.score_frame(box_top_scene, method="sobel", rng=0)


def assert_same_grasp(result, reference, tol_px: int) -> None:
    """The first object's grasp is within ``tol_px`` pixels and 0.05 in score of the reference."""
    g, r = result.objects[0].grasp, reference.objects[0].grasp
    assert g is not None and r is not None
    assert np.abs(np.subtract(g.pixel_uv, r.pixel_uv)).max() <= tol_px
    assert abs(g.score - r.score) < 0.05


#: Lines tests want shown at the end of the run (e.g. real-data pass rates).
SUMMARY: list[str] = []


def pytest_terminal_summary(terminalreporter):
    if SUMMARY:
        terminalreporter.section("geosuction real-data report")
        for line in SUMMARY:
            terminalreporter.write_line(line)
