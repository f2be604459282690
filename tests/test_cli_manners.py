"""The CLI's manners: stdin/stdout, logging verbosity, progress, completion, exit codes,
credentials in --help, --version. Each behaviour through CliRunner and one real subprocess."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from geosuction import Intrinsics, write_frame
from tools.analytic import Box, Plane, make_frame
from geosuction.cli import cli

from .conftest import ROOT

CARTONS = ROOT / "examples" / "data" / "cartons_848x480.npz"  # has ignored gt_* keys
K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)


@pytest.fixture
def frame_path(tmp_path):
    f = make_frame([Plane((0, 0, -1.0), 0.6), Box((0, 0, 0.57), (0.08, 0.06, 0.06))], K)
    return write_frame(tmp_path / "box.npz", f)


@pytest.fixture
def nomask_path(tmp_path):
    f = make_frame([Plane((0, 0, -1.0), 0.6), Box((0, 0, 0.57), (0.08, 0.06, 0.06))], K)
    return write_frame(tmp_path / "nomask.npz", f.replace(masks=None))


def run(*args, **kwargs):
    return CliRunner().invoke(cli, list(map(str, args)), **kwargs)


def sub(*args, stdin=None, env=None):
    """``python -m geosuction ARGS`` in a real process (stdin/stdout are pipes, not a tty)."""
    return subprocess.run([sys.executable, "-m", "geosuction", *map(str, args)], input=stdin,
                          capture_output=True, env={**os.environ, **(env or {})}, timeout=300)


# --------------------------------------------------------------------------- stdin, stdout


def test_dash_reads_a_frame_from_stdin(frame_path):
    r = run("score", "-", "--json", input=frame_path.read_bytes())
    assert r.exit_code == 0, r.output
    rec = json.loads(r.stdout)
    assert rec["frame"] == "stdin" and rec["frame_id"] == "-" and rec["n_grasps"] == 1
    p = sub("score", "-", "--json", stdin=frame_path.read_bytes())
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["source"] == "-"


def test_stdin_that_is_not_a_frame_is_bad_input():
    r = run("score", "-", input=b"not an npz")
    assert r.exit_code == 2 and "standard input" in r.stderr and "Traceback" not in r.output
    p = sub("score", "-", stdin=b"")
    assert p.returncode == 2 and b"no frame on standard input" in p.stderr


def test_out_dash_writes_json_lines_to_stdout(frame_path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run("score", frame_path, "--method", "all", "--out", "-")
    assert r.exit_code == 0, r.output
    assert [json.loads(x)["method"] for x in r.stdout.splitlines()] == ["knn", "ransac", "sobel"]
    assert not (tmp_path / "-").exists()
    p = sub("score", frame_path, "--out", "-")
    assert p.returncode == 0 and json.loads(p.stdout)["n_grasps"] == 1


# --------------------------------------------------------------------------- logging


def test_ignored_keys_are_info_not_noise():
    r = run("score", CARTONS)
    assert r.exit_code == 0 and "ignored keys" not in r.stderr
    r = run("score", CARTONS, "-v")
    assert "cartons_848x480: ignored keys gt_com_cam_m" in r.stderr
    r = run("-v", "score", CARTONS)  # before the subcommand too
    assert "ignored keys" in r.stderr
    p = sub("-v", "score", CARTONS)
    assert p.returncode == 0 and b"ignored keys gt_" in p.stderr
    assert b"ignored keys" not in sub("score", CARTONS).stderr


def test_quiet_hides_warnings_but_not_errors(nomask_path, tmp_path):
    r = run("score", nomask_path)
    assert "offline segmentation found" in r.stderr
    r = run("score", nomask_path, "-q")
    assert r.exit_code == 0 and r.stderr == ""
    r = run("-q", "score", nomask_path, tmp_path / "missing.npz")
    assert r.exit_code == 2 and r.stderr.strip().splitlines() == [
        f"geosuction score: skipped {tmp_path / 'missing.npz'}: no such frame file: "
        f"{tmp_path / 'missing.npz'}"]
    p = sub("score", nomask_path, "--quiet")
    assert p.returncode == 0 and p.stderr == b""


def test_library_logging_is_left_as_it_was():
    import logging

    log = logging.getLogger("geosuction")
    before = (log.level, list(log.handlers))
    run("-vv", "score", CARTONS)
    assert (log.level, list(log.handlers)) == before


# --------------------------------------------------------------------------- progress


def test_progress_bar_counts_frames_on_a_terminal_only(frame_path, tmp_path, monkeypatch):
    import geosuction.cli.score as score_cli

    second = write_frame(tmp_path / "two.npz", make_frame(
        [Plane((0, 0, -1.0), 0.6), Box((0.01, 0, 0.57), (0.06, 0.06, 0.06))], K))
    r = run("score", frame_path, second, "--jobs", 1)
    assert "frames/s" not in r.stderr  # not a terminal
    monkeypatch.setattr(score_cli, "_isatty", lambda stream: True)
    r = run("score", frame_path, second, "--jobs", 1)
    assert r.exit_code == 0
    assert "scoring 2/2 frames" in r.stderr and "frames/s" in r.stderr
    for flag in ("--no-progress", "-q"):
        assert "frames/s" not in run("score", frame_path, second, "--jobs", 1, flag).stderr
    p = sub("score", frame_path, second, "--jobs", 1)
    assert p.returncode == 0 and b"frames/s" not in p.stderr


def test_progress_line_shows_throughput_and_eta():
    from geosuction.cli import Progress

    bar = Progress(10, enabled=False)
    bar._t0 -= 2.0
    for _ in range(4):
        bar.advance()
    line = bar.line()
    assert line.startswith("scoring 4/10 frames  2.0") and "ETA 0:00:03" in line
    assert "ETA" not in Progress(None, enabled=False).line()


# --------------------------------------------------------------------------- completion


def test_shell_completion_is_documented_and_works():
    readme = (ROOT / "README.md").read_text()
    for shell in ("bash", "zsh", "fish"):
        assert f"_GEOSUCTION_COMPLETE={shell}_source geosuction" in readme
    p = sub(env={"_GEOSUCTION_COMPLETE": "bash_source"})
    assert p.returncode == 0 and b"_geosuction_completion" in p.stdout
    p = sub(env={"_GEOSUCTION_COMPLETE": "bash_complete", "COMP_WORDS": "geosuction sc",
                 "COMP_CWORD": "1"})
    assert p.returncode == 0 and b"plain,score" in p.stdout.splitlines()
    p = sub(env={"_GEOSUCTION_COMPLETE": "bash_complete",
                 "COMP_WORDS": "geosuction score x --meth", "COMP_CWORD": "3"})
    assert b"plain,--method" in p.stdout.splitlines()


# --------------------------------------------------------------------------- exit codes, help


def test_exit_codes_are_documented_the_same_everywhere():
    from geosuction import cli as cli_module

    readme = " ".join((ROOT / "README.md").read_text().split())
    for text in (cli_module.__doc__, run("--help").stdout, run("score", "--help").stdout, readme):
        flat = " ".join(text.split())
        assert "fallback" in flat and "130" in flat and "141" in flat
        assert all(f"{code}" in flat for code in (0, 1, 2, 3))
    assert cli_module.EXIT == {"ok": 0, "nothing": 1, "bad_input": 2, "fallback_only": 3,
                               "interrupted": 130, "stdout_closed": 141}


def test_usage_errors_exit_two_in_a_real_process(frame_path):
    p = sub("score", frame_path, "--seed", "-1")
    assert p.returncode == 2 and b"--seed" in p.stderr and b"Traceback" not in p.stderr
    p = sub("score", frame_path, "--jobs", "0")
    assert p.returncode == 2


def test_every_help_says_where_credentials_come_from():
    for args in (["--help"], ["score", "--help"], ["detect", "--help"]):
        text = " ".join(run(*args).stdout.split())
        assert "GEMINI_API_KEY" in text and "GOOGLE_API_KEY" in text, args
    text = " ".join(run("score", "--help").stdout.split())
    assert "Dask's configuration" in text
    p = sub("score", "--help")
    assert p.returncode == 0 and b"GEMINI_API_KEY" in p.stdout


def test_version_names_the_core_dependencies():
    from importlib.metadata import version

    import scipy

    r = run("--version")
    assert r.exit_code == 0
    lines = r.stdout.splitlines()
    assert lines[0] == "geosuction 0.1.0"
    text = r.stdout
    assert f"numpy {np.__version__}" in text and f"scipy {scipy.__version__}" in text
    assert f"click {version('click')}" in text
    assert f"opencv-python-headless {version('opencv-python-headless')}" in text
    assert f"numba {version('numba')}" in text and f"zlib-ng {version('zlib-ng')}" in text
    p = sub("--version")
    assert p.returncode == 0 and b"numpy " in p.stdout and b"opencv-python-headless " in p.stdout
