"""`import geosuction` stays light: no optional package, no adapter, no work at import."""

import subprocess
import sys

HEAVY = ["open3d", "torch", "transformers", "google.genai", "pyrealsense2", "rtde_control",
         "rtde_receive", "rtde_io", "matplotlib", "geosuction.adapters.vlm",
         "geosuction.adapters.sam2", "geosuction.adapters.local_detector",
         "geosuction.adapters.realsense", "geosuction.adapters.ur", "geosuction.synth",
         "geosuction.evaluate", "geosuction.detection", "geosuction.cli"]


def test_import_geosuction_imports_no_optional_package():
    code = (
        "import sys, geosuction, json; "
        f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_cli_score_imports_no_optional_package():
    code = (
        "import sys, json; from geosuction.cli import score; "
        f"print(json.dumps([m for m in {HEAVY[:-1]!r} if m in sys.modules]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_public_api_is_curated():
    import geosuction as gs

    for name in gs.__all__:
        assert hasattr(gs, name), name
    assert callable(gs.score_frame) and set(gs.METHODS) == {"knn", "sobel", "ransac"}
