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


# ---------------------------------------------------------------- docs/architecture.md is true

#: Packages an optional extra brings: no module of a core layer imports one, anywhere in its code.
OPTIONAL = {"open3d", "torch", "transformers", "google", "PIL", "pyrealsense2", "rtde_control",
            "rtde_receive", "rtde_io", "matplotlib", "dask", "distributed"}


def _documented_layers() -> tuple[list[tuple[str, list[str]]], set[str]]:
    """The layers block of docs/architecture.md: ``[(layer, modules)]`` top to bottom, and the
    layers it marks core."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = text.split("```text\n# layers", 1)[1].split("```", 1)[0]
    layers, core = [], set()
    for line in block.splitlines()[1:]:
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        name, _, mods = line.partition(":")
        name = name.strip()
        if name.endswith("*"):
            name = name[:-1]
            core.add(name)
        layers.append((name, mods.split()))
    return layers, core


def _top_level_modules() -> set[str]:
    src = ROOT / "src" / "geosuction"
    return ({p.stem for p in src.glob("*.py")}
            | {p.parent.name for p in src.glob("*/__init__.py")})


def _imports() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """For each top-level module: the other top-level modules and the external top-level packages
    it imports anywhere (function-level imports included, as import-linter counts them)."""
    import ast

    src = ROOT / "src" / "geosuction"
    mods = _top_level_modules()
    inner: dict[str, set[str]] = {m: set() for m in mods}
    outer: dict[str, set[str]] = {m: set() for m in mods}
    for path in src.rglob("*.py"):
        parts = path.relative_to(src).parts
        me = parts[0].removesuffix(".py")
        package = list(parts[:-1])
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                for a in node.names:
                    first, _, rest = a.name.partition(".")
                    if first == "geosuction":
                        inner[me].add(rest.partition(".")[0] or "__init__")
                    else:
                        outer[me].add(first)
            elif isinstance(node, ast.ImportFrom):
                if node.level == 0:
                    first, _, rest = (node.module or "").partition(".")
                    if first != "geosuction":
                        outer[me].add(first)
                        continue
                    base = [rest.partition(".")[0]] if rest else []
                else:
                    base = package[:len(package) - (node.level - 1)]
                    base += (node.module or "").split(".") if node.module else []
                if base:
                    inner[me].add(base[0])
                else:  # from geosuction import X / from .. import X at the root
                    inner[me].update(a.name if a.name in mods else "__init__" for a in node.names)
    for m in mods:
        inner[m].discard(m)
    return inner, outer


def test_architecture_lists_every_top_level_module_once():
    layers, core = _documented_layers()
    listed = [m for _, mods in layers for m in mods]
    assert sorted(listed) == sorted(set(listed)), "a module is listed twice"
    assert set(listed) == _top_level_modules(), (
        f"not documented: {sorted(_top_level_modules() - set(listed))}; "
        f"documented but absent: {sorted(set(listed) - _top_level_modules())}")
    assert core and core <= {name for name, _ in layers}


def test_every_import_follows_the_documented_layers():
    """A module imports only modules of its own layer and of the layers below it (the rule
    docs/architecture.md states), and no core module imports an optional package."""
    layers, core = _documented_layers()
    rank = {m: i for i, (_, mods) in enumerate(layers) for m in mods}
    layer_of = {m: name for name, mods in layers for m in mods}
    inner, outer = _imports()
    upward = sorted(f"{a} ({layer_of[a]}) imports {b} ({layer_of[b]})"
                    for a, targets in inner.items() for b in targets if rank[b] < rank[a])
    assert not upward, upward
    heavy = sorted(f"{m} imports {sorted(outer[m] & OPTIONAL)}" for m in rank
                   if layer_of[m] in core and outer[m] & OPTIONAL)
    assert not heavy, heavy


#: Modules whose import costs a one-shot ``geosuction score`` 0.1-1 s (measured with
#: ``python -X importtime``) and which scoring a frame with masks never needs.
SLOW_IMPORTS = ["scipy.ndimage", "scipy.spatial", "scipy.special", "numpy.testing", "numba"]


def test_scoring_the_example_imports_nothing_slow_it_does_not_need(tmp_path):
    example = ROOT / "examples" / "data" / "cartons_848x480.npz"
    statement = ("from geosuction.cli import main; sys.argv = ['geosuction', 'score', "
                 f"{str(example)!r}, '--json', '--out', {str(tmp_path / 'r.json')!r}]\n"
                 "try:\n    main()\nexcept SystemExit:\n    pass\n")
    code = (f"import sys, json, os\nos.environ['GEOSUCTION_KERNELS'] = 'auto'\n{statement}"
            f"print(json.dumps([m for m in {SLOW_IMPORTS!r} if m in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert (tmp_path / "r.json").stat().st_size > 0
    assert json.loads(out.stdout.splitlines()[-1]) == []



def _function_lengths() -> list[tuple[str, str, int]]:
    """Every function and method under src/: (file, name, lines from ``def`` to its last line)."""
    import ast

    out = []
    for path in sorted((ROOT / "src" / "geosuction").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                assert node.end_lineno is not None
                out.append((str(path.relative_to(ROOT)), node.name,
                            node.end_lineno - node.lineno + 1))
    return out


def test_no_function_is_longer_than_80_lines_nor_a_cli_function_than_40():
    lengths = _function_lengths()
    assert len(lengths) > 500  # the walk found the package
    too_long = [(f, n, k) for f, n, k in lengths
                if k > (40 if "/cli/" in f.replace("\\", "/") else 80)]
    assert too_long == []
