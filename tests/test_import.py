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
