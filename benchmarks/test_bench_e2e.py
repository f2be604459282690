"""End to end, as a user runs it (issue 11): ``read_frame`` + ``score_frame`` with the
support plane estimated, the CLI as a whole process, and the worker threads.

Frames are read as ``geosuction score`` reads them when it draws no overlay:
``read_frame(path, rgb=False)`` (the colour is not decompressed; scoring never
reads it). ``test_bench_io.py`` times the read with and without the colour.

* every real frame of ``../shared/realdata`` per method (default workers, and
  ``workers=1`` on the 12-object ``m2t2_real_00``);
* synthetic 848x480 / 1280x720 / 4000x3000 frames with 1, 8 and 32 boxes
  (:func:`_scenes.box_scene_fast`: the same scene seen by a same-FOV camera,
  so a box is ~10x the pixels at 12 MP), written to ``.npz`` once and read
  in every round;
* the issue's reference object (``m2t2_real_00`` object 1) as a one-object
  frame: geosuction against the paper-style scorer, each with the read and
  the support-plane estimate;
* ``geosuction score FRAME --json`` as a whole process (hyperfine-style:
  one warm-up run, then repeated runs), beside ``python -c pass`` and
  ``python -c "import geosuction"`` in the same run;
* ``workers=1`` against ``workers=2`` on an 8-object frame, rounds
  interleaved so that both see the same load, with an identical-result check.

Public API only; seeded; medians of rounds.
"""

from __future__ import annotations

import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2

import numpy as np
import pytest
from _registry import RESULTS, record
from _scenes import (
    E2E_OBJECTS,
    E2E_RESOLUTIONS,
    REALDATA_REASON,
    REFERENCE_FRAME,
    REFERENCE_OBJECT,
    box_scene_fast,
    realdata_files,
    scene_object_px,
)
from paper_style import score_object_paper_style

import geosuction as gs
from geosuction.params import preset
from geosuction.scene import estimate_approach

METHODS = ["sobel", "knn", "ransac"]
ROUNDS_REAL = {"sobel": 9, "knn": 7, "ransac": 3}
ROUNDS_SYN = {"sobel": 7, "knn": 5, "ransac": 3}
ROUNDS_12MP = {"sobel": 3, "knn": 1, "ransac": 1}
CLI_ROUNDS = 7


def _disabled(config) -> bool:
    return bool(config.getoption("benchmark_disable", False))


def _stage_sums(result) -> dict:
    acc: dict[str, float] = {}
    for o in result.objects:
        for k, v in o.timings_ms.items():
            acc[k] = acc.get(k, 0.0) + v
    for k in ("approach", "total"):
        acc[f"frame_{k}"] = result.timings_ms.get(k, 0.0)
    return acc


def run_e2e(benchmark, path, method, rounds, *, workers=None, warmup=1):
    """Time ``read_frame(path)`` + ``score_frame(...)``; returns the last result and the
    median read time and per-stage sums (ms) over the timed rounds."""
    reads, stages, last = [], [], []

    def target():
        t = time.perf_counter()
        frame = gs.read_frame(path, rgb=False)  # as `geosuction score` reads with no overlay
        reads.append((time.perf_counter() - t) * 1e3)
        r = gs.score_frame(frame, method=method, rng=0, workers=workers)
        stages.append(_stage_sums(r))
        last[:] = [r]

    benchmark.pedantic(target, rounds=rounds, warmup_rounds=warmup, iterations=1)
    timed = slice(warmup, None) if len(reads) > warmup else slice(None)
    keys = sorted({k for d in stages for k in d})
    med = {k: float(np.median([d.get(k, 0.0) for d in stages[timed]])) for k in keys}
    med["read"] = float(np.median(reads[timed]))
    return last[0], med


# -- synthetic frames ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("e2e_frames")


_WRITTEN: dict = {}


def synthetic_path(directory: Path, width: int, height: int, n: int) -> tuple[Path, list[int]]:
    key = (width, height, n)
    if key not in _WRITTEN:
        frame = box_scene_fast(width, height, n, scene_object_px(width, height, n))
        path = gs.write_frame(directory / f"boxes_{width}x{height}_{n}.npz", frame)
        _WRITTEN[key] = (path, [int(m.sum()) for m in frame.masks])
        box_scene_fast.cache_clear()  # a 12 MP frame with 32 masks is ~0.5 GB
    return _WRITTEN[key]


def _synthetic_cases():
    """Every method x size x object count, except 32 boxes at 12 MP for KNN and RANSAC
    (3 M masked pixels: minutes per round on this machine; Sobel runs it)."""
    out = []
    for method in METHODS:
        for size in E2E_RESOLUTIONS:
            for n in E2E_OBJECTS:
                if size[0] * size[1] > 4e6 and n > 8 and method != "sobel":
                    continue
                out.append(pytest.param(method, size, n, id=f"{method}-{size[0]}x{size[1]}-{n}"))
    return out


@pytest.mark.parametrize("method, size, n_objects", _synthetic_cases())
def test_e2e_synthetic(benchmark, synthetic_dir, method, size, n_objects):
    path, mask_px = synthetic_path(synthetic_dir, size[0], size[1], n_objects)
    big = size[0] * size[1] > 4e6
    rounds = (ROUNDS_12MP if big else ROUNDS_SYN)[method]
    r, med = run_e2e(benchmark, path, method, rounds, warmup=0 if big else 1)
    assert r.approach_source == "support_plane"
    assert sum(o.grasp is not None for o in r.objects) >= 0.9 * n_objects
    record(f"e2e/synthetic/{method}/{size[0]}x{size[1]}/{n_objects}obj", benchmark,
           mask_px=int(sum(mask_px)), n_objects=n_objects, stages_ms=med,
           file_mb=round(path.stat().st_size / 2**20, 1))


# -- real frames --------------------------------------------------------------------------

def _real_params():
    files = realdata_files()
    if not files:
        return [pytest.param(None, marks=pytest.mark.skip(reason=REALDATA_REASON), id="none")]
    return [pytest.param(p, id=p.stem) for p in files]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("path", _real_params())
def test_e2e_real(benchmark, path, method):
    r, med = run_e2e(benchmark, path, method, ROUNDS_REAL[method])
    if not r.objects:
        pytest.skip(f"{path.name}: no objects")
    record(f"e2e/real/{method}/{path.stem}", benchmark, n_objects=len(r.objects),
           mask_px=int(sum(o.n_valid for o in r.objects)), stages_ms=med,
           approach_source=r.approach_source)


@pytest.mark.parametrize("method", METHODS)
def test_e2e_real_one_worker(benchmark, method):
    """The 12-object reference frame on one thread (the serial number beside the default)."""
    path = [p for p in realdata_files() if p.name == REFERENCE_FRAME]
    if not path:
        pytest.skip(REALDATA_REASON)
    _, med = run_e2e(benchmark, path[0], method, ROUNDS_REAL[method], workers=1)
    record(f"e2e/real/{method}/{path[0].stem}/workers1", benchmark, stages_ms=med)


# -- the reference object against the paper-style scorer ---------------------------------

@pytest.fixture(scope="module")
def reference_one(tmp_path_factory):
    path = [p for p in realdata_files() if p.name == REFERENCE_FRAME]
    if not path:
        pytest.skip(REALDATA_REASON)
    frame = gs.read_frame(path[0])
    mask = frame.masks[REFERENCE_OBJECT]
    out = tmp_path_factory.mktemp("reference") / "m2t2_real_00_object1.npz"
    gs.write_frame(out, frame.with_masks(mask[None]))
    return out


@pytest.mark.parametrize("impl", ["ours", "paper_style"])
@pytest.mark.parametrize("method", METHODS)
def test_reference_object_e2e(benchmark, reference_one, method, impl):
    """One ~16k-pixel real object, read from disk, support plane estimated, scored."""
    if impl == "ours":
        r, med = run_e2e(benchmark, reference_one, method,
                         {"sobel": 41, "knn": 21, "ransac": 9}[method])
        assert r.grasps[0] is not None
        record(f"e2e/reference/{method}/ours", benchmark, stages_ms=med,
               mask_px=int(r.objects[0].n_valid))
        return
    params = preset("paper")

    def paper():
        frame = gs.read_frame(reference_one, rgb=False)  # the same read as ours
        a, _, _ = estimate_approach(frame, exclude=frame.masks, rng=0)
        return score_object_paper_style(frame, frame.masks[0], method, params, a, rng=0)

    benchmark.pedantic(paper, rounds={"sobel": 7, "knn": 5, "ransac": 3}[method],
                       warmup_rounds=1, iterations=1)
    record(f"e2e/reference/{method}/paper_style", benchmark)


#: The whole-frame paper-style rounds: its RANSAC is a per-point Python loop, ~10-20 s on
#: the 92k px of m2t2_real_00 here, so one round after no warm-up.
ROUNDS_PAPER_FRAME = {"sobel": (3, 1), "knn": (3, 1), "ransac": (1, 0)}
#: With --benchmark-disable (CI smoke) the whole-frame paper-style scorer runs this many
#: objects only: the code path without the minute of RANSAC loops.
SMOKE_PAPER_OBJECTS = 1


@pytest.mark.parametrize("method", METHODS)
def test_real00_paper_style_e2e(benchmark, request, method):
    """The whole 12-object ``m2t2_real_00`` scored the paper-style way, end to end.

    One read (``rgb=False``, as ours), one support-plane estimate for the frame, then
    :func:`paper_style.score_object_paper_style` per mask in a loop: what a user of
    the authors' scorers pays for the frame that ``e2e/real/<method>/m2t2_real_00``
    times for geosuction (the issue-20 row "whole 12-object real 720p frame").
    """
    path = [p for p in realdata_files() if p.name == REFERENCE_FRAME]
    if not path:
        pytest.skip(REALDATA_REASON)
    params = preset("paper")
    limit = SMOKE_PAPER_OBJECTS if _disabled(request.config) else None
    picks: list = []
    n_masks: list = []

    def paper():
        frame = gs.read_frame(path[0], rgb=False)
        a, _, _ = estimate_approach(frame, exclude=frame.masks, rng=0)
        picks[:] = [score_object_paper_style(frame, m, method, params, a, rng=0)[0]
                    for m in frame.masks[:limit]]
        n_masks[:] = [len(frame.masks)]

    rounds, warmup = ROUNDS_PAPER_FRAME[method]
    benchmark.pedantic(paper, rounds=rounds, warmup_rounds=warmup, iterations=1)
    assert len(picks) == min(limit or n_masks[0], n_masks[0]) > 0
    record(f"e2e/real/{method}/m2t2_real_00/paper_style", benchmark, n_objects=len(picks),
           frame_objects=n_masks[0])


# -- the CLI as a whole process -----------------------------------------------------------

def _process(args):
    def run():
        out = subprocess.run(args, capture_output=True, text=True, timeout=300)
        assert out.returncode in (0, 1), out.stderr[-2000:]
        return out
    return run


def test_process_python_bare(benchmark):
    benchmark.pedantic(_process([sys.executable, "-c", "pass"]), rounds=CLI_ROUNDS,
                       warmup_rounds=1, iterations=1)
    record("process/python_bare", benchmark)


def test_process_import_geosuction(benchmark):
    benchmark.pedantic(_process([sys.executable, "-c", "import geosuction"]),
                       rounds=CLI_ROUNDS, warmup_rounds=1, iterations=1)
    record("process/import_geosuction", benchmark)


@pytest.mark.parametrize("method", METHODS)
def test_process_cli_score(benchmark, method):
    """``geosuction score m2t2_real_00.npz --method M --json``: import + read + score + JSON."""
    path = [p for p in realdata_files() if p.name == REFERENCE_FRAME]
    if not path:
        pytest.skip(REALDATA_REASON)
    out = benchmark.pedantic(
        _process([sys.executable, "-m", "geosuction", "score", str(path[0]), "--method",
                  method, "--json"]),
        rounds=CLI_ROUNDS if method != "ransac" else 3, warmup_rounds=1, iterations=1)
    assert out.stdout.lstrip().startswith(("{", "["))
    record(f"process/cli_score/{method}", benchmark)


# -- worker threads ------------------------------------------------------------------------

def _same(a, b) -> bool:
    return (all((x.grasp is None) == (y.grasp is None) and
                [(c.pixel_uv, c.score) for c in x.candidates] ==
                [(c.pixel_uv, c.score) for c in y.candidates]
                for x, y in zip(a.objects, b.objects))
            and np.array_equal(a.score_map, b.score_map, equal_nan=True))


@pytest.mark.parametrize("method", METHODS)
def test_workers_speedup(request, method):
    """workers=1 and workers=2 on the 8-object 1280x720 frame, rounds interleaved.

    Not a pytest-benchmark case: the two are timed alternately so that both
    see the same load; the CPU time of the process is recorded beside the wall
    time (CPU / wall near 2 means both threads ran; near 1 that only one core
    was free or the GIL serialised them). A GIL-free control (``cv2.filter2D``
    on one thread, then on two) runs in the same loop and tells the two apart.
    """
    frame = box_scene_fast(1280, 720, 8, scene_object_px(1280, 720, 8))
    serial = gs.score_frame(frame, method=method, rng=0, workers=1)
    threaded = gs.score_frame(frame, method=method, rng=0, workers=2)
    identical = _same(serial, threaded)
    assert identical
    rounds = 1 if _disabled(request.config) else {"sobel": 15, "knn": 11, "ransac": 5}[method]
    wall = {1: [], 2: [], "c1": [], "c2": []}
    cpu = {1: [], 2: [], "c1": [], "c2": []}
    # The control: a GIL-free OpenCV kernel on one and on two threads, interleaved with
    # the scoring rounds: how much of a second core this process could get at all.
    img = np.random.default_rng(0).random((1000, 1000), dtype=np.float32)
    ker = np.ones((9, 9), np.float32)

    def control(_=None):
        for _ in range(4):
            cv2.filter2D(img, -1, ker)

    runs = {1: lambda: gs.score_frame(frame, method=method, rng=0, workers=1),
            2: lambda: gs.score_frame(frame, method=method, rng=0, workers=2),
            "c1": lambda: (control(), control()),
            "c2": lambda: list(pool.map(control, range(2)))}
    with ThreadPoolExecutor(max_workers=2) as pool:
        for _ in range(rounds):
            for w, fn in runs.items():
                t, c = time.perf_counter(), time.process_time()
                fn()
                wall[w].append((time.perf_counter() - t) * 1e3)
                cpu[w].append((time.process_time() - c) * 1e3)
    if _disabled(request.config):
        record(f"workers/{method}", None, identical=identical)
        return
    m1, m2 = float(np.median(wall[1])), float(np.median(wall[2]))
    record(f"workers/{method}", None, identical=identical, rounds=rounds,
           workers1_ms=m1, workers2_ms=m2, speedup=m1 / m2,
           workers1_min_ms=float(min(wall[1])), workers2_min_ms=float(min(wall[2])),
           speedup_of_minima=float(min(wall[1]) / min(wall[2])),
           cpu_over_wall_workers2=float(np.median(np.array(cpu[2]) / np.array(wall[2]))),
           control_speedup=float(np.median(wall["c1"]) / np.median(wall["c2"])),
           control_cpu_over_wall=float(np.median(np.array(cpu["c2"]) / np.array(wall["c2"]))),
           mask_px=int(frame.masks.sum()))
    RESULTS[f"workers/{method}"]["median_ms"] = m2


# -- the compiled kernels against their numpy reference -----------------------------------

@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("method", METHODS)
def test_kernel_backends_e2e(benchmark, monkeypatch, method, backend):
    """m2t2_real_00 end to end with the compiled kernels and with their numpy reference:
    what the numba dependency buys (docs/performance.md, 'Dependencies by measurement')."""
    from geosuction import kernels

    path = [p for p in realdata_files() if p.name == REFERENCE_FRAME]
    if not path:
        pytest.skip(REALDATA_REASON)
    monkeypatch.setenv(kernels.ENV, backend)
    assert kernels.backend() == backend, kernels.failure()
    r, med = run_e2e(benchmark, path[0], method, ROUNDS_REAL[method])
    record(f"e2e/backend/{method}/{backend}", benchmark, stages_ms=med,
           picks=[None if o.grasp is None else list(o.grasp.pixel_uv) for o in r.objects])


def test_kernel_compile_time(tmp_path):
    """First use in a process with an empty numba cache (compile) and with the cache warm
    (load): what a first run and every later process pay for the compiled kernels."""
    code = ("import time; t = time.perf_counter(); from geosuction import kernels\n"
            "with kernels.session(also=kernels.KERNEL_NAMES) as c:\n"
            "    assert c.backend == 'numba', kernels.failure()\n"
            "print(time.perf_counter() - t)")
    env = dict(__import__("os").environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"),
               GEOSUCTION_KERNELS="numba")  # every kernel: the whole compile
    times = []
    for _ in range(3):  # compile, then two loads from the cache just written
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env=env, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        times.append(float(out.stdout.strip().splitlines()[-1]))
    import numba

    record("kernels/compile", None, compile_s=times[0], cached_load_s=min(times[1:]),
           numba=numba.__version__)
