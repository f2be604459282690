"""The one-shot path as a user meets it (issue 20, items 1 and 3).

* ``geosuction score FRAME --json`` as a whole process, warm numba cache,
  with each setting of ``GEOSUCTION_KERNELS`` in the same run: ``auto`` (the
  default: the kernels only for a frame big enough to repay loading them),
  ``numpy`` (the references) and ``numba`` (always compiled);
* the same with a cold cache (an empty ``NUMBA_CACHE_DIR``): ``auto``, and,
  with timings on, ``numba`` (one compile);
* every real frame, ``auto`` beside ``numpy``, rounds interleaved;
* the library call: the first ``score_frame`` of a fresh process beside the
  second and third, per setting, with the ``kernels`` stage of the first.

A process case is a new interpreter per round (hyperfine-style, one warm-up
round). With ``--benchmark-disable`` (CI's smoke run) every case runs once
and the slow ones (cold compile, every frame) run on one frame or skip.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _registry import RESULTS, record
from _scenes import REALDATA_REASON, REFERENCE_FRAME, realdata_files

MODES = ["auto", "numpy", "numba"]
ROUNDS = 5


def _disabled(config) -> bool:
    return bool(config.getoption("benchmark_disable", False))


def _reference() -> Path:
    path = [p for p in realdata_files() if p.name == REFERENCE_FRAME]
    if not path:
        pytest.skip(REALDATA_REASON)
    return path[0]


def _env(mode: str, cache_dir: Path | None = None) -> dict:
    env = dict(os.environ, GEOSUCTION_KERNELS=mode)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    return env


def _score_process(path: Path, env: dict, method: str = "sobel") -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-m", "geosuction", "score", str(path), "--method",
                          method, "--json"], capture_output=True, text=True, env=env,
                         timeout=900, check=False)
    assert out.returncode in (0, 1, 3), out.stderr[-2000:]
    assert out.stdout.lstrip().startswith(("{", "["))
    return out


@pytest.mark.parametrize("mode", MODES)
def test_cli_warm_cache(benchmark, mode):
    """``geosuction score m2t2_real_00.npz --json``, the numba cache warm (the warm-up round fills it)."""
    path = _reference()
    env = _env(mode)
    benchmark.pedantic(lambda: _score_process(path, env), rounds=ROUNDS, warmup_rounds=1,
                       iterations=1)
    record(f"oneshot/cli/warm/{mode}", benchmark)


def test_cli_warm_interleaved(request):
    """The warm-cache command with ``auto``, ``numpy`` and ``numba`` in interleaved rounds.

    ``test_cli_warm_cache`` times each setting in its own benchmark, one after the
    other, so a load change on this shared machine lands on one setting only; here
    every round runs the three back to back (after one warm-up round each), so the
    ratio ``auto / numpy`` (issue 20: "never slower") compares like with like.
    """
    path = _reference()
    smoke = _disabled(request.config)
    rounds = 1 if smoke else 2 * ROUNDS + 1
    times: dict[str, list[float]] = {m: [] for m in MODES}
    for m in MODES:
        _score_process(path, _env(m))  # warm-up: the numba cache, the page cache
    for _ in range(rounds):
        for m, seen in times.items():
            t = time.perf_counter()
            _score_process(path, _env(m))
            seen.append((time.perf_counter() - t) * 1e3)
    med = {m: float(np.median(v)) for m, v in times.items()}
    record("oneshot/cli/warm_interleaved", None, rounds=rounds,
           **{f"{m}_ms": v for m, v in med.items()}, ratio=med["auto"] / med["numpy"])
    RESULTS["oneshot/cli/warm_interleaved"]["median_ms"] = None if smoke else med["auto"]


@pytest.mark.parametrize("mode", ["auto", "numba"])
def test_cli_cold_cache(benchmark, request, tmp_path, mode):
    """The same with an empty numba cache in every round: the first run after an install."""
    if mode == "numba" and _disabled(request.config):
        pytest.skip("a cold compile takes 10-60 s: timed runs only")
    path = _reference()
    dirs = [tmp_path / f"cache{i}" for i in range(100)]
    used = iter(dirs)
    rounds = 1 if mode == "numba" else 3
    benchmark.pedantic(lambda: _score_process(path, _env(mode, next(used))), rounds=rounds,
                       warmup_rounds=0, iterations=1)
    # What the first run left in its empty cache: numba's index/data files of every kernel it
    # compiled (none: the run compiled nothing).
    written = sorted({f.name.split(".")[1].rsplit("-", 1)[0]
                      for f in dirs[0].rglob("*.nbi")}) if dirs[0].exists() else []
    record(f"oneshot/cli/cold/{mode}", benchmark, compiled=written,
           cache_files=sum(1 for f in dirs[0].rglob("*") if f.is_file())
           if dirs[0].exists() else 0)


def test_cli_every_real_frame(request):
    """Every real frame: ``auto`` against ``numpy`` as whole processes, rounds interleaved."""
    files = realdata_files()
    if not files:
        pytest.skip(REALDATA_REASON)
    smoke = _disabled(request.config)
    if smoke:
        files = files[:1]
    rounds = 1 if smoke else 3
    for path in files:
        times: dict[str, list[float]] = {"auto": [], "numpy": []}
        for _ in range(rounds):
            for mode, seen in times.items():
                t = time.perf_counter()
                _score_process(path, _env(mode))
                seen.append((time.perf_counter() - t) * 1e3)
        auto, ref = float(np.median(times["auto"])), float(np.median(times["numpy"]))
        record(f"oneshot/cli/frame/{path.stem}", None, auto_ms=auto, numpy_ms=ref,
               ratio=auto / ref)
        RESULTS[f"oneshot/cli/frame/{path.stem}"]["median_ms"] = None if smoke else auto


_FIRST_CALLS = """
import json, sys, time
t0 = time.perf_counter()
import geosuction as gs
frame = gs.read_frame(sys.argv[1], rgb=False)
t_read = time.perf_counter()
out = {"import_read_ms": (t_read - t0) * 1e3, "calls_ms": [], "kernels_ms": []}
for _ in range(3):
    t = time.perf_counter()
    r = gs.score_frame(frame, method=sys.argv[2], rng=0)
    out["calls_ms"].append((time.perf_counter() - t) * 1e3)
    out["kernels_ms"].append(next((v for k, v in r.timings_ms.items()
                                   if k.startswith("kernels")), None))
print(json.dumps(out))
"""


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("method", ["sobel", "ransac"])
def test_first_call_in_a_process(request, mode, method):
    """The first ``score_frame`` of a fresh process beside the second and third (m2t2_real_00)."""
    path = _reference()
    processes = 1 if _disabled(request.config) else 3
    firsts, seconds, kernels_ms = [], [], []
    for _ in range(processes):
        out = subprocess.run([sys.executable, "-c", _FIRST_CALLS, str(path), method],
                             capture_output=True, text=True, env=_env(mode), timeout=900,
                             check=False)
        assert out.returncode == 0, out.stderr[-2000:]
        res = json.loads(out.stdout.strip().splitlines()[-1])
        firsts.append(res["calls_ms"][0])
        seconds.append(float(np.median(res["calls_ms"][1:])))
        kernels_ms.append(res["kernels_ms"][0])
    first, later = float(np.median(firsts)), float(np.median(seconds))
    record(f"oneshot/first_call/{method}/{mode}", None, first_ms=first, later_ms=later,
           ratio=first / later, kernels_stage_ms=kernels_ms)
    RESULTS[f"oneshot/first_call/{method}/{mode}"]["median_ms"] = (
        None if _disabled(request.config) else first)


_STAGE = re.compile(r"\b(kernels\[\w+\])=([0-9.]+)ms")


@pytest.mark.parametrize("mode", ["auto", "numba"])
def test_profile_names_loading(mode):
    """``geosuction score m2t2_real_00.npz --profile``: the kernel loading as its own stage.

    Issue 20 wants ``--profile`` to name loading as a stage rather than book it to
    another: the stage line (stderr) is parsed for ``kernels[<backend>]=<ms>ms``, with
    the default (``auto``) and with ``numba`` (where something is loaded). Recorded, not
    asserted: the summary gives the verdict.
    """
    path = _reference()
    out = subprocess.run([sys.executable, "-m", "geosuction", "score", str(path), "--json",
                          "--profile"], capture_output=True, text=True, env=_env(mode),
                         timeout=900, check=False)
    assert out.returncode in (0, 1, 3), out.stderr[-2000:]
    found = _STAGE.findall(out.stderr)
    record(f"oneshot/profile/{mode}", None, stages=[name for name, _ in found],
           loading_ms=[float(ms) for _, ms in found],
           profile_line=next((ln for ln in out.stderr.splitlines() if "total=" in ln), None))


def test_import_floor(benchmark):
    """``python -c "import numpy, scipy, cv2, click"``: the floor a one-shot command cannot beat."""
    code = "import numpy, scipy, cv2, click"
    benchmark.pedantic(lambda: subprocess.run([sys.executable, "-c", code], check=True),
                       rounds=ROUNDS, warmup_rounds=1, iterations=1)
    record("oneshot/import_floor", benchmark)
