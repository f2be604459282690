"""The command line against a hostile user (issue 22 defects 1, 2, 3, 14) and one registry
per choice and one cell file for every command (issue 21).

Each case exits 2 with one line on stderr naming the file or the option and what is
wrong, or (defect 14) keeps its file output complete and says what happened in the
exit code. docs/reliability.md lists them with the bound each one hits.
"""

from __future__ import annotations

import json
import math
import os
import stat
import subprocess
import sys
import threading
from dataclasses import dataclass

import pytest

from geosuction import Intrinsics
from geosuction.methods import METHODS, Method, register, unregister
from geosuction.methods.base import check_fields, positive, spread_estimate, spread_flatness
from geosuction.methods.knn import normals_pca_window

from .conftest import ROOT, run_cli

K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)
EXAMPLE = ROOT / "examples" / "data" / "boxes_on_plane.npz"
CELL = ROOT / "examples" / "cell.toml"
SCORING = ROOT / "examples" / "scoring.toml"


run = run_cli


def one_line_exit_2(r, *needles):
    """Exit 2, exactly one line on stderr, containing every needle, no traceback."""
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


# --------------------------------------------------------------------------- defect 1: devices, FIFOs


def _node(tmp_path, name="n"):
    path = tmp_path / name
    try:
        os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 3))  # a /dev/null twin
    except PermissionError:
        pytest.skip("mknod needs root")
    return path


@pytest.mark.parametrize("option", ["--out", "--overlay"])
def test_a_device_node_is_refused_as_an_output(frame_path, tmp_path, option):
    node = _node(tmp_path)
    r = run("score", frame_path, option, node)
    one_line_exit_2(r, option, str(node), "not a regular file")
    assert stat.S_ISCHR(node.stat().st_mode)  # still the device, not replaced by a file


def test_a_fifo_is_refused_as_an_output_without_hanging(frame_path, tmp_path):
    fifo = tmp_path / "f.jsonl"
    os.mkfifo(fifo)
    r = run("score", frame_path, "--out", fifo)
    one_line_exit_2(r, "--out", "not a regular file")
    assert stat.S_ISFIFO(fifo.stat().st_mode)


def _in_thread(fn, timeout_s=60.0):
    """Run ``fn`` in a thread; fail (and unblock it) if it waits longer than ``timeout_s``."""
    box = {}
    t = threading.Thread(target=lambda: box.setdefault("r", fn()), daemon=True)
    t.start()
    t.join(timeout_s)
    return t, box


@pytest.mark.parametrize("command", ["score", "pick"])
def test_a_fifo_given_as_config_is_refused_not_waited_on(frame_path, tmp_path, command):
    fifo = tmp_path / "cell.toml"
    os.mkfifo(fifo)
    args = ["score", frame_path] if command == "score" else ["pick", frame_path, "--dry-run"]
    t, box = _in_thread(lambda: run(*args, "--config", fifo))
    if t.is_alive():  # the command blocked opening the FIFO: free it, then fail
        with open(fifo, "w"):
            pass
        t.join(10)
        pytest.fail(f"{command} --config FIFO blocked")
    one_line_exit_2(box["r"], str(fifo), "FIFO")


@pytest.mark.parametrize("command, extra", [
    ("detect", ["--out"]), ("evaluate", ["--out"]),
])
def test_other_commands_use_the_same_output_check(frame_path, tmp_path, command, extra):
    fifo = tmp_path / "o.npz"
    os.mkfifo(fifo)
    r = run(command, frame_path, *extra, fifo)
    if command == "detect":  # the check runs per file, before the detector; exit 2, one line
        assert r.exit_code == 2 and "not a regular file" in r.stderr
    else:
        one_line_exit_2(r, "--out", "not a regular file")


# --------------------------------------------------------------------------- defect 2: --out ''


@pytest.mark.parametrize("option", ["--out", "--overlay"])
def test_an_empty_output_name_is_refused(frame_path, tmp_path, monkeypatch, option):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results.jsonl").write_text("precious\n")
    r = run("score", frame_path, option, "")
    one_line_exit_2(r, option, "empty")
    assert (tmp_path / "results.jsonl").read_text() == "precious\n"


@pytest.mark.parametrize("args", [
    ["export", "EXAMPLE", "--scene-id", "100", "--out", ""],
    ["experiment", "consistency", "--out", ""],
    ["evaluate", "EXAMPLE", "--out", ""],
])
def test_an_empty_output_name_is_refused_by_every_command(args, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run(*[str(EXAMPLE) if a == "EXAMPLE" else a for a in args])
    one_line_exit_2(r, "--out", "empty")


# --------------------------------------------------------------------------- defect 3: parameter types


@pytest.mark.parametrize("param, needle", [
    ("cup_diameter_mm=abc", "must be a number, got 'abc'"),
    ("cup_diameter_mm=[1,2]", "must be a number, got [1, 2]"),
    ("cup_diameter_mm=true", "must be a number, got True"),
    ("knn_k=1.5", "KnnParams.k must be an integer, got 1.5"),
    ("s_min=true", "ScoringParams.s_min must be a number"),
    ("cup_diameter_mm=1979-05-27T07:32:00Z", "must be a number, got datetime"),
])
def test_a_wrong_param_type_is_one_line_naming_it(frame_path, param, needle):
    method = ["--method", "knn"] if param.startswith("knn") else []
    r = run("score", frame_path, *method, "--param", param)
    one_line_exit_2(r, f"--param {param}", needle)


@pytest.mark.parametrize("line, needle", [
    ('cup_diameter_mm = "big"', "must be a number, got 'big'"),
    ("cup_diameter_mm = [1, 2]", "must be a number, got [1, 2]"),
    ("cup_diameter_mm = 1979-05-27T07:32:00Z", "must be a number, got datetime"),
    ("s_min = true", "ScoringParams.s_min must be a number"),
    ("knn_k = 1.5", "KnnParams.k must be an integer, got 1.5"),
])
@pytest.mark.parametrize("command", ["score", "evaluate", "export"])
def test_a_wrong_type_in_the_config_file_is_one_line_naming_the_file(tmp_path, line, needle,
                                                                   command):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(line + "\n")
    args = {"score": ["score", EXAMPLE, "--method", "knn"],
            "evaluate": ["evaluate", EXAMPLE, "--method", "knn"],
            "export": ["export", EXAMPLE, "--scene-id", "100", "--out", tmp_path / "d"]}[command]
    r = run(*args, "--config", cfg)
    one_line_exit_2(r, str(cfg), needle)


def test_the_same_wrong_types_in_a_cell_files_scoring_table(tmp_path):
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CELL.read_text().replace("cup_diameter_mm = 15.0", 'cup_diameter_mm = "big"'))
    one_line_exit_2(run("score", EXAMPLE, "--config", cfg), str(cfg), "'big'")
    r = run("pick", EXAMPLE, "--dry-run", "--config", cfg)
    one_line_exit_2(r, str(cfg), "'big'")


def test_a_binary_config_names_the_file(tmp_path):
    cfg = tmp_path / "cell.toml"
    cfg.write_bytes(bytes(range(256)) * 4)
    one_line_exit_2(run("score", EXAMPLE, "--config", cfg), str(cfg), "not a text file")
    one_line_exit_2(run("pick", EXAMPLE, "--dry-run", "--config", cfg), str(cfg), "not a text file")


def test_experiment_param_reads_toml_values_like_every_command():
    r = run("experiment", "consistency", "--param", "cup_diameter_mm=abc")
    one_line_exit_2(r, "cup_diameter_mm", "must be a number, got 'abc'")
    r = run("experiment", "consistency", "--param", "knn_k=1.5")
    one_line_exit_2(r, "knn_k", "must be an integer")


def test_a_wrong_type_in_a_named_option_names_the_option(frame_path):
    r = run("score", frame_path, "--cup-diameter-mm", "1e9")
    one_line_exit_2(r, "--cup-diameter-mm", "between 2 mm and 200 mm")


# --------------------------------------------------------------------------- one cell file


def test_score_reads_the_cell_files_scoring_table():
    r = run("score", EXAMPLE, "--config", CELL, "--json")
    assert r.exit_code == 0, r.output
    rec = json.loads(r.stdout.splitlines()[0])
    assert rec["params"]["cup_diameter_m"] == pytest.approx(0.015)
    assert rec["params"]["max_tilt_rad"] == pytest.approx(math.radians(20.0))


def test_a_scoring_only_file_still_works():
    r = run("score", EXAMPLE, "--config", SCORING, "--json")
    assert r.exit_code == 0, r.output
    rec = json.loads(r.stdout.splitlines()[0])
    assert rec["params"]["cup_diameter_m"] == pytest.approx(0.020)
    assert rec["params"]["methods"]["knn"]["k"] == 30


def test_pick_and_evaluate_read_the_same_scoring_table(tmp_path):
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CELL.read_text().replace("cup_diameter_mm = 15.0", "cup_diameter_mm = 25.0"))
    r = run("pick", EXAMPLE, "--dry-run", "--config", cfg, "--json")
    assert r.exit_code in (0, 1), r.output
    plan = json.loads(r.stdout.splitlines()[-1])
    assert plan["cell"]["vacuum_output"] == 0  # the cell part was read too
    r = run("evaluate", EXAMPLE, "--method", "sobel", "--preset", "default", "--config", cfg,
            "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["params"]["default"]["cup_diameter_m"] == pytest.approx(0.025)


def test_a_cell_file_with_a_broken_cell_is_refused_by_score_too(tmp_path):
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CELL.read_text().replace("seal_input = 0", "seal_input = 99"))
    one_line_exit_2(run("score", EXAMPLE, "--config", cfg), str(cfg), "seal_input = 99")


def test_stray_top_level_keys_beside_a_scoring_table_are_refused(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text("cup_diamter_mm = 20\n[scoring]\ns_min = 0.4\n")
    one_line_exit_2(run("score", EXAMPLE, "--config", cfg), str(cfg), "cup_diamter_mm")


# --------------------------------------------------------------------------- defect 14: closed stdout


def test_a_closed_stdout_keeps_the_out_file_complete(tmp_path):
    a = tmp_path / "a.npz"
    b = tmp_path / "b.npz"
    a.write_bytes(EXAMPLE.read_bytes())
    b.write_bytes(EXAMPLE.read_bytes())
    out = tmp_path / "all.json"
    env = {**os.environ, "GEOSUCTION_KERNELS": os.environ.get("GEOSUCTION_KERNELS", "numpy")}
    cmd = [sys.executable, "-m", "geosuction", "score", str(a), str(b), "--method", "all",
           "--out", str(out), "--jobs", "1"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                         cwd=tmp_path)
    first = [p.stdout.readline(), p.stdout.readline()]  # what `| head -2` reads
    p.stdout.close()
    err = p.stderr.read().decode()
    p.stderr.close()
    code = p.wait(timeout=300)
    assert all(first)
    frames = json.loads(out.read_text())["frames"]
    assert len(frames) == 2 * len(METHODS), err
    assert "Traceback" not in err and "Exception ignored" not in err
    # the run finished: its exit code is the run's (a confident grasp: 0), and stderr
    # says the rest went to the file (unless the whole table fit in the pipe first)
    assert code == 0, err
    if err:
        assert "standard output closed" in err and str(out) in err


def test_a_closed_stdout_without_out_stops_with_141(frame_path, monkeypatch):
    import click

    import geosuction.cli.score as score_cli

    printed = []

    def echo(message=None, *a, err=False, **k):
        if err:
            return click.utils.echo(message, *a, err=True, **k)
        if len(printed) >= 2:
            raise BrokenPipeError(32, "Broken pipe")
        printed.append(message)

    monkeypatch.setattr(score_cli.click, "echo", echo)
    r = run("score", frame_path, frame_path.parent / "box.npz", "--method", "all")
    assert r.exit_code == 141, r.output
    assert "standard output closed; stopped" in r.stderr and len(printed) == 2


def test_a_closed_stdout_with_out_finishes_the_run(frame_path, tmp_path, monkeypatch):
    import click

    import geosuction.cli.score as score_cli

    second = tmp_path / "second.npz"
    second.write_bytes(frame_path.read_bytes())

    def echo(message=None, *a, err=False, **k):
        if err:
            return click.utils.echo(message, *a, err=True, **k)
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(score_cli.click, "echo", echo)
    out = tmp_path / "all.json"
    r = run("score", frame_path, second, "--method", "all", "--out", out, "--jobs", "1")
    assert r.exit_code == 0, r.output
    assert len(json.loads(out.read_text())["frames"]) == 2 * len(METHODS)
    assert f"every result is written to {out}" in r.stderr


# --------------------------------------------------------------------------- a fourth method


@dataclass(frozen=True)
class PlaneFitParams:
    """A trivial plane-fit method: PCA planes over the cup window, their normals' spread."""

    sigma_tol: float = positive(0.3)

    def __post_init__(self) -> None:
        check_fields(self)


def _estimate(points, valid, *, ctx, params, rng=None, query=None):
    normals, ok = normals_pca_window(points, valid, max(ctx.window_px // 2, 1))
    return spread_estimate(normals, ok, ctx, query, 0.0)


def _flatness(statistic, floor, *, ctx, params, norm="absolute"):
    return spread_flatness(statistic, floor, params.sigma_tol, norm=norm)


@pytest.fixture
def planefit():
    method = register(Method(name="planefit", params_type=PlaneFitParams, estimate=_estimate,
                             flatness=_flatness, summary="test: a plane fit"), label="PlaneFit")
    try:
        yield method
    finally:
        unregister("planefit")
    assert "planefit" not in METHODS


def test_a_registered_method_is_a_choice_of_score(planefit, frame_path):
    r = run("score", frame_path, "--method", "planefit", "--json",
            "--param", "planefit_sigma_tol=0.4")
    assert r.exit_code == 0, r.output
    rec = json.loads(r.stdout)
    assert rec["method"] == "planefit" and rec["n_grasps"] >= 1
    assert rec["params"]["methods"]["planefit"] == {"sigma_tol": 0.4}
    r = run("score", frame_path, "--method", "all", "--json")
    assert sorted(json.loads(x)["method"] for x in r.stdout.splitlines()) == sorted(METHODS)
    one_line_exit_2(run("score", frame_path, "--method", "planefit", "--param",
                        "planefit_sigma_tol=abc"), "planefit_sigma_tol", "must be a number")


def test_a_registered_method_is_a_choice_of_evaluate_and_export(planefit, tmp_path):
    r = run("evaluate", EXAMPLE, "--method", "planefit", "--preset", "default", "--json")
    assert r.exit_code == 0, r.output
    rows = json.loads(r.stdout)["rows"]
    assert rows and {row["method"] for row in rows} == {"planefit"}
    r = run("export", EXAMPLE, "--scene-id", "100", "--method", "planefit", "--out",
            tmp_path / "dump", "--no-check")
    assert r.exit_code == 0, r.output
    assert list((tmp_path / "dump").rglob("0000.npz"))


def test_a_registered_method_runs_in_an_experiment(planefit):
    pytest.importorskip("open3d")
    r = run("experiment", "consistency", "--method", "planefit", "--method", "sobel", "--scale",
            "0.02", "--frames", "2", "--no-progress")
    assert r.exit_code == 0, r.output
    assert "planefit" in r.stdout and "sobel" in r.stdout
    rows = [line for line in r.stdout.splitlines() if " planefit " in f" {line} "]
    assert rows and all(line.rstrip().endswith("-") for line in rows)  # no paper numbers


def test_an_unregistered_method_is_gone_from_every_command(planefit, frame_path):
    unregister("planefit")
    try:
        r = run("score", frame_path, "--method", "planefit")
        assert r.exit_code == 2 and "planefit" in r.stderr
    finally:
        register(planefit, label="PlaneFit")


def test_the_method_lists_come_from_the_registry_only():
    """No literal list of the three method names outside methods/ (issue 21)."""
    import re

    pattern = re.compile(r"""[\(\[]\s*["'](knn|sobel|ransac)["']\s*,\s*["'](knn|sobel|ransac)["']""")
    src = ROOT / "src" / "geosuction"
    offenders = []
    for sub in ("cli", "evaluate/experiments", "service.py", "params.py", "batch.py"):
        for path in ([src / sub] if sub.endswith(".py") else sorted((src / sub).rglob("*.py"))):
            for k, line in enumerate(path.read_text().splitlines(), 1):
                if pattern.search(line) and "docstring" not in line:
                    offenders.append(f"{path.relative_to(src)}:{k}: {line.strip()}")
    assert offenders == []


def test_export_has_one_command():
    from geosuction.cli import experiment as experiment_cli

    assert not hasattr(experiment_cli, "export")


def test_one_fail_helper_in_the_cli():
    """The error line is printed in one place (_common.fail); a command's _fail delegates."""
    import re

    src = ROOT / "src" / "geosuction" / "cli"
    for p in src.glob("*.py"):
        text = p.read_text()
        for m in re.finditer(r"^def _?fail\(.*?(?=^\S)", text, flags=re.M | re.S):
            body = m.group(0)
            if p.name == "_common.py":
                assert "click.echo" in body
            else:
                assert "click.echo" not in body and "fail(" in body.split(":", 1)[1], p.name
    assert "def fail(" in (src / "_common.py").read_text()


def test_one_recording_suffix_list():
    hits = [p for p in (ROOT / "src").rglob("*.py")
            if "RECORDING_SUFFIXES = " in p.read_text()]
    assert [p.name for p in hits] == ["io.py"]

