"""`import geosuction` stays light: no optional package, no adapter, no work at import."""

import json
import subprocess
import sys

HEAVY = ["open3d", "torch", "transformers", "google.genai", "pyrealsense2", "rtde_control",
         "rtde_receive", "rtde_io", "matplotlib", "geosuction.adapters.vlm",
         "geosuction.adapters.sam2", "geosuction.adapters.local_detector",
         "geosuction.adapters.realsense", "geosuction.adapters.ur", "geosuction.synth",
         "geosuction.evaluate", "geosuction.detection", "geosuction.perception",
         "geosuction.cell", "geosuction.cli"]


def _loaded_after(statement: str, modules: list[str]) -> list[str]:
    """Which of ``modules`` a fresh interpreter has loaded after ``statement``."""
    code = f"import sys, json; {statement}; print(json.dumps([m for m in {modules!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_import_geosuction_imports_no_optional_package():
    assert _loaded_after("import geosuction", HEAVY) == []


def test_cli_score_imports_no_optional_package():
    assert _loaded_after("from geosuction.cli import score", HEAVY[:-1]) == []


def test_public_api_is_curated():
    import geosuction as gs

    for name in gs.__all__:
        assert hasattr(gs, name), name
    assert callable(gs.score_frame) and set(gs.METHODS) == {"knn", "sobel", "ransac"}


def test_import_linter_contracts_hold():
    import shutil
    from pathlib import Path

    import pytest

    exe = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))
    if not Path(exe).exists():
        pytest.skip("import-linter is not installed (extra 'test')")
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([exe], cwd=root, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-2000:]
    assert "0 broken" in out.stdout


# ---------------------------------------------------------------- extras and harnesses (issue 21 item 5)

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
NO_OPEN3D = "import sys; sys.modules['open3d'] = None\n"


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)


def test_synth_without_open3d_is_a_polite_importerror():
    out = _run(NO_OPEN3D + "import geosuction.synth")
    assert out.returncode == 1
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError:") and "pip install 'geosuction[sim]'" in last, out.stderr


def test_evaluate_experiments_need_sim_but_the_real_frame_judge_does_not():
    code = NO_OPEN3D + (
        "import geosuction.evaluate as ev\n"
        "from geosuction.evaluate.realframes import evaluate_frames, check_grasp\n"
        "print('judge', callable(evaluate_frames), callable(ev.evaluate_seal))\n"
        "for stmt in ('ev.run_grasp', 'import geosuction.evaluate.experiments'):\n"
        "    try:\n"
        "        exec(stmt)\n"
        "    except ImportError as e:\n"
        "        print('refused', \"pip install 'geosuction[sim]'\" in str(e))\n"
    )
    out = _run(code)
    assert out.stdout.split("\n")[:3] == ["judge True True", "refused True", "refused True"], (
        out.stdout + out.stderr)


def test_geosuction_evaluate_runs_without_the_sim_extra():
    """The core ``geosuction evaluate`` command reads only the real-frame judge."""
    frame = ROOT / "examples" / "data" / "boxes_on_plane.npz"
    code = NO_OPEN3D + (
        "from geosuction.cli import cli\n"
        f"cli(['evaluate', {str(frame)!r}, '--method', 'sobel', '--preset', 'default', '--json'],"
        " standalone_mode=False)\n"
    )
    out = _run(code)  # open3d unimportable: any import of it would raise
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout)["summary"]["methods"][0]["objects"] == 6


def test_harnesses_are_not_in_the_package():
    import importlib.util

    for name in ("geosuction.fuzz", "geosuction.analytic"):
        assert importlib.util.find_spec(name) is None, name
    src = ROOT / "src" / "geosuction"
    assert not (src / "fuzz.py").exists() and not (src / "analytic.py").exists()
    import ast

    for path in src.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level
                     else [])
            assert not any(n == "tools" or n.startswith("tools.") for n in names), path


def test_the_fuzzer_runs_from_the_checkout():
    out = subprocess.run([sys.executable, "-m", "tools.fuzz", "--frames", "1", "--method", "sobel",
                          "--quiet", "--seed", "7"], capture_output=True, text=True, cwd=ROOT,
                         timeout=300)
    assert out.returncode in (0, 1), out.stderr[-2000:]
    assert out.stdout.splitlines()[-1].startswith("fuzz: seed 7, frames 0..0, methods sobel: 1 runs")
    usage = subprocess.run([sys.executable, "-m", "tools.fuzz", "--help"], capture_output=True,
                           text=True, cwd=ROOT, timeout=120)
    assert usage.returncode == 0 and usage.stdout.startswith("usage: python -m tools.fuzz")
