"""What a distribution ships: py.typed, LICENSE, version agreement, citation, changelog,
and a wheel built from the tree that carries them (a file missing from the wheel would not
show in an editable install)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

import geosuction

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_version_agrees_everywhere():
    version = PYPROJECT["project"]["version"]
    assert geosuction.__version__ == version
    cff = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    assert re.search(rf"^version: {re.escape(version)}$", cff, re.MULTILINE)


def test_licence_file_matches_the_declared_licence():
    assert PYPROJECT["project"]["license"] == "BSD-3-Clause"
    assert "LICENSE" in PYPROJECT["project"]["license-files"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License")
    assert "Neither the name of the copyright holder" in text


def test_py_typed_is_shipped_as_package_data():
    assert (Path(geosuction.__file__).parent / "py.typed").is_file()
    assert "py.typed" in PYPROJECT["tool"]["setuptools"]["package-data"]["geosuction"]


def test_citation_cites_the_software_and_the_paper():
    cff = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    assert re.search(r"^cff-version: 1\.2\.0$", cff, re.MULTILINE)
    assert re.search(r"^type: software$", cff, re.MULTILINE)
    assert re.search(r"^license: BSD-3-Clause$", cff, re.MULTILINE)
    pref = cff[cff.index("preferred-citation:"):]
    assert "type: conference-paper" in pref
    assert "Training-free Suction Grasp Detection for Deformed Aseptic Cartons" in pref
    assert 'family-names: "Maletić"' in pref and 'family-names: "Vasiljević"' in pref
    assert "ICCAS" in pref
    yaml = pytest.importorskip("yaml")
    data = yaml.safe_load(cff)
    assert data["preferred-citation"]["authors"][1]["family-names"] == "Vasiljević"


def test_changelog_follows_keep_a_changelog():
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    heads = re.findall(r"^## \[([^\]]+)\]", text, re.MULTILINE)
    assert heads[:2] == ["Unreleased", PYPROJECT["project"]["version"]]
    assert "keepachangelog.com" in text
    for name in heads:
        assert re.search(rf"^\[{re.escape(name)}\]: \S+", text, re.MULTILINE), f"no link for [{name}]"


@pytest.mark.slow
def test_the_wheel_carries_py_typed_licence_and_every_subpackage(tmp_path):
    # Build from a copy: setuptools leaves build/ behind, and a stale build/lib in the
    # checkout would leak deleted modules into later wheels.
    tree = tmp_path / "tree"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    shutil.copytree(ROOT / "src", tree / "src", ignore=ignore)
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, tree / name)
    dist = tmp_path / "dist"
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(tree)],
        capture_output=True, text=True, check=False,
    )
    if out.returncode != 0 and "Could not find a version" in out.stderr:
        pytest.skip("no build backend reachable for pip's isolated build")
    assert out.returncode == 0, out.stderr[-2000:]
    (wheel,) = dist.glob("geosuction-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "geosuction/py.typed" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    src = ROOT / "src"
    packages = {p.parent.relative_to(src).as_posix() for p in src.glob("geosuction/**/__init__.py")}
    for pkg in packages:
        assert f"{pkg}/__init__.py" in names, pkg
    assert "geosuction/interop/ros.py" in names and "geosuction/interop/open3d.py" in names
    # harnesses live beside the package (tools/), not in what users install (issue 21)
    assert not {"geosuction/fuzz.py", "geosuction/analytic.py"} & names
    assert not any(n.startswith(("tools/", "tests/", "benchmarks/")) for n in names)
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(meta).decode()
    assert "License-Expression: BSD-3-Clause" in text
    assert "Provides-Extra: docs" in text
