"""Throughput of :func:`geosuction.batch.score_frames`: frames per second on many cores.

What is measured (issue 12, item 5), Sobel, every frame read from its ``.npz``:

* **frames/s** for 1, 2 and N (= ``os.cpu_count()``, deduplicated) workers on a
  local process pool, and on a Dask ``LocalCluster`` of 2 single-threaded worker
  processes (``executor=client.get_executor()``), on the real frames with masks
  of ``../shared/realdata`` (skipped when absent) and on 16 seeded synthetic
  848x480 frames (4 boxes each). 1 worker scores in this process. The pools
  are *warm*: a ``ProcessPoolExecutor`` made once per session and passed as
  ``executor=`` (what a long run sees); the start-up of the pool that
  ``score_frames(workers=2)`` makes for itself is measured on its own.
* **per-frame overhead** of the pool and of Dask, on trivial frames (160x120,
  one mask of ~60 px): worker-seconds per frame not spent scoring,
  ``workers * wall / frames - serial_per_frame``, where ``serial_per_frame`` is
  the same frames scored by ``score_frames(workers=1)`` in this process.
* **CPU per frame** (this process plus the pool's / Dask's workers) and the
  cores the shared machine actually gave each batch (CPU / wall), so that a
  speed-up lost to other processes can be told from one lost to overhead.
* every parallel run is checked **identical to the serial run** (results
  without their timings): the only assertion here; nothing timing-based is
  asserted, the machine is shared.

Every case runs single-threaded per worker (``frame_workers=1``, one OpenCV
thread in this process, in the pool's processes and on the Dask workers) so
that 1 worker is 1 core. The speed-up 1 -> 2 workers (goal >= 1.8x) and the
overhead (goal < 5 ms per frame) go to each benchmark's ``extra_info`` and to a
summary printed at the end of the run. With ``--benchmark-disable`` (CI smoke)
every case runs once on 4 synthetic, 2 real and 8 trivial frames.
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import math
import multiprocessing
import os
import time
from pathlib import Path

import numpy as np
import pytest

from geosuction import Intrinsics, write_frame
from tools.analytic import Box, Plane, make_frame, rotation_matrix
from geosuction.batch import score_frames

METHOD = "sobel"
SEED = 0
N_CPU = os.cpu_count() or 1
#: 1, 2 and N workers; N = 2 on a 2-core machine is run once.
WORKERS = sorted({1, 2, N_CPU})
ROUNDS = 3
N_SYNTHETIC, N_SYNTHETIC_SMOKE = 16, 4
N_REAL_SMOKE = 2
N_TRIVIAL, N_TRIVIAL_SMOKE = 64, 8
K_848 = Intrinsics(427.3, 427.3, 423.5, 239.5, 848, 480)
K_TINY = Intrinsics(150.0, 150.0, 79.5, 59.5, 160, 120)
TABLE_Z_M = 0.70

#: case name -> numbers for the summary (and the speed-up / overhead derivations)
RESULTS: dict[str, dict] = {}
_SERIAL: dict[str, tuple[dict, float, float]] = {}


def _disabled(config) -> bool:
    return bool(config.getoption("benchmark_disable", False))


# ----------------------------------------------------------------------------- frames

def _synthetic_frame(seed: int):
    """A 5-degree tilted table at 0.7 m with 4 boxes of ~6-12k px, seeded."""
    rng = np.random.default_rng(seed)
    n = rotation_matrix((1, 0, 0), math.radians(5.0)) @ np.array([0.0, 0.0, -1.0])
    prims = [Plane(tuple(n), TABLE_Z_M)]
    for i in range(4):
        h = rng.uniform(0.02, 0.06)
        z = TABLE_Z_M - h / 2
        u = (0.25 + 0.5 * (i % 2)) * K_848.width + rng.uniform(-40, 40)
        v = (0.3 + 0.4 * (i // 2)) * K_848.height + rng.uniform(-20, 20)
        side = rng.uniform(0.08, 0.12)
        R = rotation_matrix((0, 0, 1), rng.uniform(0, math.pi / 2)) @ rotation_matrix(
            (1, 0, 0), math.radians(rng.uniform(0, 12)))
        centre = ((u - K_848.cx) / K_848.fx * z, (v - K_848.cy) / K_848.fy * z, z)
        prims.append(Box(centre, (side, side / rng.uniform(1.0, 1.6), h), R))
    return make_frame(prims, K_848, noise_m=0.0005, rng=seed)


def _trivial_frame(seed: int):
    """160x120, a plane and one small box: one mask of ~60 px (the scoring is ~ms)."""
    prims = [Plane((0.0, 0.0, -1.0), 0.6),
             Box((0.002 * (seed % 5), 0.0, 0.59), (0.02, 0.02, 0.02))]
    return make_frame(prims, K_TINY, noise_m=0.0005, rng=seed)


@pytest.fixture(scope="session")
def synthetic_paths(tmp_path_factory, request) -> list[Path]:
    n = N_SYNTHETIC_SMOKE if _disabled(request.config) else N_SYNTHETIC
    d = tmp_path_factory.mktemp("throughput_synthetic")
    return [write_frame(d / f"synthetic_{k:02d}.npz", _synthetic_frame(k)) for k in range(n)]


@pytest.fixture(scope="session")
def trivial_paths(tmp_path_factory, request) -> list[Path]:
    n = N_TRIVIAL_SMOKE if _disabled(request.config) else N_TRIVIAL
    d = tmp_path_factory.mktemp("throughput_trivial")
    return [write_frame(d / f"trivial_{k:03d}.npz", _trivial_frame(k)) for k in range(n)]


def _realdata_dir() -> Path | None:
    env = os.environ.get("GEOSUCTION_REALDATA")
    here = Path(__file__).resolve().parent.parent
    for d in ([Path(env)] if env else []) + [here.parent / "shared" / "realdata",
                                             here.parent.parent / "shared" / "realdata"]:
        if d.is_dir() and any(d.glob("*.npz")):
            return d
    return None


@pytest.fixture(scope="session")
def real_paths(request) -> list[Path]:
    d = _realdata_dir()
    if d is None:
        pytest.skip("no real frames: set GEOSUCTION_REALDATA or place ../shared/realdata "
                    "beside the checkout")
    paths = []
    for p in sorted(d.glob("*.npz")):
        with np.load(p) as z:
            if "masks" in z.files and z["masks"].shape[0] > 0:
                paths.append(p)
    if not paths:
        pytest.skip(f"no real frame with masks in {d}")
    if _disabled(request.config):  # the two smallest: a quick smoke run
        paths = sorted(paths, key=lambda p: p.stat().st_size)[:N_REAL_SMOKE]
    return paths


@pytest.fixture(scope="session")
def datasets(request):
    """data name -> paths (the real frames are looked up, and skipped, only when asked)."""
    def get(name: str) -> list[Path]:
        return request.getfixturevalue(f"{name}_paths")
    return get


# ----------------------------------------------------------------------------- executors

@pytest.fixture(scope="session", autouse=True)
def _one_thread_here():
    """One OpenCV (and BLAS) thread in this process, as in the pool's workers."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        from threadpoolctl import threadpool_limits
        limits = threadpool_limits(1)
    except ImportError:  # pragma: no cover - the bench extra installs it
        limits = None
    yield
    cv2.setNumThreads(before)
    if limits is not None:
        limits.restore_original_limits()


@pytest.fixture(scope="session")
def pools(trivial_paths):
    """Warm local process pools, one per worker count > 1, made once (forkserver)."""
    import cv2

    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    out = {}
    try:
        for w in WORKERS:
            if w > 1:
                out[w] = cf.ProcessPoolExecutor(max_workers=w, mp_context=ctx,
                                                initializer=functools.partial(
                                                    cv2.setNumThreads, 1))
                list(score_frames(trivial_paths[:2 * w], method=METHOD, executor=out[w],
                                  workers=w, frame_workers=1))  # start and import
        yield out
    finally:
        for pool in out.values():
            pool.shutdown(wait=True, cancel_futures=True)


@pytest.fixture(scope="session")
def dask_client(trivial_paths):
    distributed = pytest.importorskip("distributed", reason="dask[distributed] not installed "
                                      "(pip install 'geosuction[dask]')")
    import cv2

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster, \
            distributed.Client(cluster) as client:
        client.wait_for_workers(2)
        client.run(cv2.setNumThreads, 1)
        list(score_frames(trivial_paths[:4], method=METHOD, executor=client.get_executor(),
                          workers=2, frame_workers=1))  # import geosuction on both workers
        yield client


def _runner(name: str, request):
    """``name`` -> (workers, executor or None): ``pool<w>`` (warm pool), ``dask2``."""
    if name == "dask2":
        return 2, request.getfixturevalue("dask_client").get_executor()
    w = int(name[len("pool"):])
    return w, (request.getfixturevalue("pools")[w] if w > 1 else None)


# ----------------------------------------------------------------------------- helpers

def _strip(report) -> list[dict]:
    """A report's results without wall-clock timings, for comparison."""
    assert report.error is None, (report.frame_id, report.error)
    out = []
    for r in report.results:
        d = r.to_dict()
        d.pop("timings_ms")
        for o in d["objects"]:
            o.pop("timings_ms")
        out.append(d)
    return out


def _batch(paths, workers, executor):
    return list(score_frames(paths, method=METHOD, workers=workers, executor=executor,
                             rng=SEED, frame_workers=1))


def _serial(name: str, paths) -> tuple[dict, float, float]:
    """The serial run's stripped results, its wall and CPU time per frame (s), once per data."""
    if name not in _SERIAL:
        t0, c0 = time.perf_counter(), time.process_time()
        reports = _batch(paths, 1, None)
        _SERIAL[name] = ({r.frame_id: _strip(r) for r in reports},
                         (time.perf_counter() - t0) / len(paths),
                         (time.process_time() - c0) / len(paths))
    return _SERIAL[name]


def _cpu_s(runner: str, executor) -> float:
    """CPU seconds used so far by this process and the runner's workers (user + system).

    What the batch cost in CPU, whatever share of the cores the shared machine gave it:
    pool workers from ``/proc/<pid>/stat``, Dask workers through ``client.run``.
    """
    total = time.process_time()
    if runner.startswith("pool") and executor is not None:
        tick = os.sysconf("SC_CLK_TCK")
        for pid in list(executor._processes or {}):  # the pool's worker pids (stdlib private)
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    elif runner == "dask2":
        total += sum(executor._client.run(time.process_time).values())  # dask's executor
    return total


def _median_s(benchmark) -> float | None:
    if getattr(benchmark, "disabled", False) or getattr(benchmark, "stats", None) is None:
        return None
    return float(benchmark.stats.stats.median)


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


# ----------------------------------------------------------------------------- benchmarks

RUNNERS = [f"pool{w}" for w in WORKERS] + ["dask2"]
CASES = [(data, runner) for data in ("synthetic", "real") for runner in RUNNERS]


@pytest.mark.parametrize(("data", "runner"), CASES, ids=[f"{d}-{r}" for d, r in CASES])
def test_throughput(benchmark, request, datasets, data, runner):
    """Frames per second of ``score_frames`` on a batch, median of rounds."""
    paths = datasets(data)
    workers, executor = _runner(runner, request)
    serial, _, _ = _serial(data, paths)
    load_before = _load()
    c0 = _cpu_s(runner, executor)
    reports = benchmark.pedantic(_batch, args=(paths, workers, executor), rounds=ROUNDS,
                                 iterations=1, warmup_rounds=0)
    cpu_s = _cpu_s(runner, executor) - c0
    assert [r.frame_id for r in reports] == list(serial)
    assert {r.frame_id: _strip(r) for r in reports} == serial  # identical to the serial run

    med = _median_s(benchmark)
    info = {"data": data, "runner": runner, "workers": workers, "frames": len(paths),
            "method": METHOD, "load_before": load_before, "load_after": _load(),
            "identical_to_serial": True}
    if med is not None:
        info["frames_per_s"] = len(paths) / med
        info["ms_per_frame"] = 1e3 * med / len(paths)
        base = RESULTS.get(f"{data}/pool1", {}).get("median_s")
        if runner == "pool1":
            base = med
        if base is not None:
            info["speedup_vs_1"] = base / med
            # worker-seconds per frame beyond the serial scoring (the speed-up deficit)
            info["overhead_ms_per_frame"] = 1e3 * (workers * med - base) / len(paths)
        # CPU (this process + workers) per frame, and the cores the machine gave the batch
        total_s = float(benchmark.stats.stats.total)
        info["cpu_ms_per_frame"] = 1e3 * cpu_s / (ROUNDS * len(paths))
        info["cores_used"] = cpu_s / total_s
        base_cpu = RESULTS.get(f"{data}/pool1", {}).get("cpu_ms_per_frame")
        if runner == "pool1":
            base_cpu = info["cpu_ms_per_frame"]
        if base_cpu is not None:
            info["cpu_overhead_ms_per_frame"] = info["cpu_ms_per_frame"] - base_cpu
    RESULTS[f"{data}/{runner}"] = dict(info, median_s=med)
    benchmark.extra_info.update(info)


OVERHEAD_RUNNERS = [r for r in RUNNERS if r != "pool1"]


@pytest.mark.parametrize("runner", OVERHEAD_RUNNERS)
def test_overhead_per_frame(benchmark, request, trivial_paths, runner):
    """Trivial frames: the pool's / Dask's cost per frame, beside the serial cost."""
    workers, executor = _runner(runner, request)
    serial, serial_s, serial_cpu_s = _serial("trivial", trivial_paths)
    if not getattr(benchmark, "disabled", False):  # a steadier serial reference: median of 3
        times, cpus = [], []
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            _batch(trivial_paths, 1, None)
            times.append((time.perf_counter() - t0) / len(trivial_paths))
            cpus.append((time.process_time() - c0) / len(trivial_paths))
        serial_s, serial_cpu_s = float(np.median(times)), float(np.median(cpus))
    load_before = _load()
    rounds = ROUNDS + 2
    c0 = _cpu_s(runner, executor)
    reports = benchmark.pedantic(_batch, args=(trivial_paths, workers, executor),
                                 rounds=rounds, iterations=1, warmup_rounds=0)
    cpu_s = _cpu_s(runner, executor) - c0
    assert {r.frame_id: _strip(r) for r in reports} == serial
    med = _median_s(benchmark)
    info = {"runner": runner, "workers": workers, "frames": len(trivial_paths),
            "serial_ms_per_frame": 1e3 * serial_s, "load_before": load_before,
            "load_after": _load(), "identical_to_serial": True}
    if med is not None:
        info["wall_ms_per_frame"] = 1e3 * med / len(trivial_paths)
        info["overhead_ms_per_frame"] = 1e3 * (workers * med / len(trivial_paths) - serial_s)
        info["overhead_goal_ms"] = 5.0
        info["serial_cpu_ms_per_frame"] = 1e3 * serial_cpu_s
        info["cpu_ms_per_frame"] = 1e3 * cpu_s / (rounds * len(trivial_paths))
        info["cpu_overhead_ms_per_frame"] = info["cpu_ms_per_frame"] - 1e3 * serial_cpu_s
    RESULTS[f"trivial/{runner}"] = dict(info, median_s=med)
    benchmark.extra_info.update(info)


def test_pool_startup(benchmark, trivial_paths):
    """``score_frames(workers=2)`` on one trivial frame: the pool it makes and shuts down."""
    serial, serial_s, _ = _serial("trivial", trivial_paths)
    reports = benchmark.pedantic(_batch, args=(trivial_paths[:1], 2, None), rounds=ROUNDS,
                                 iterations=1, warmup_rounds=0)
    assert [_strip(r) for r in reports] == [serial[reports[0].frame_id]]
    med = _median_s(benchmark)
    info = {"workers": 2, "frames": 1, "load": _load()}
    if med is not None:
        info["startup_ms"] = 1e3 * (med - serial_s)
    RESULTS["startup/pool2"] = dict(info, median_s=med)
    benchmark.extra_info.update(info)


# ----------------------------------------------------------------------------- summary

def summary_lines() -> list[str]:
    lines = [(f"geosuction throughput ({METHOD}, score_frames, {N_CPU} logical CPUs, "
              f"load now {_load()}):")]
    if all(r.get("median_s") is None for r in RESULTS.values()):
        return lines + [("  benchmarks disabled: smoke run, every parallel result identical "
                         "to the serial run, no timings")]
    lines.append(f"  {'data':10s} {'runner':8s} {'frames':>6s} {'frames/s':>9s} "
                 f"{'ms/frame':>9s} {'speed-up':>9s} {'overhead ms/frame':>18s} "
                 f"{'CPU ms/frame':>13s} {'cores got':>9s}  load")
    for key, r in RESULTS.items():
        if key.startswith(("synthetic/", "real/")) and r.get("median_s"):
            lines.append(f"  {r['data']:10s} {r['runner']:8s} {r['frames']:6d} "
                         f"{r['frames_per_s']:9.2f} {r['ms_per_frame']:9.1f} "
                         f"{r.get('speedup_vs_1', float('nan')):8.2f}x "
                         f"{r.get('overhead_ms_per_frame', float('nan')):18.1f} "
                         f"{r['cpu_ms_per_frame']:13.1f} {r['cores_used']:9.2f}  "
                         f"{r['load_before']}")
    for data in ("synthetic", "real"):
        r = RESULTS.get(f"{data}/pool2", {})
        if r.get("speedup_vs_1"):
            s = r["speedup_vs_1"]
            lines.append(f"  speed-up 1 -> 2 workers, {data}: {s:.2f}x (goal >= 1.8x: "
                         f"{'met' if s >= 1.8 else 'NOT met'})")
    for key, r in RESULTS.items():
        if key.startswith("trivial/") and r.get("median_s"):
            o = r["overhead_ms_per_frame"]
            lines.append(f"  overhead {r['runner']}: {o:.2f} ms/frame (wall "
                         f"{r['wall_ms_per_frame']:.2f}, serial {r['serial_ms_per_frame']:.2f} "
                         f"ms/frame; goal < 5 ms: {'met' if o < 5 else 'NOT met'}); CPU "
                         f"{r['cpu_ms_per_frame']:.2f} vs serial {r['serial_cpu_ms_per_frame']:.2f}"
                         f" ms/frame: {r['cpu_overhead_ms_per_frame']:.2f} ms/frame more")
    r = RESULTS.get("startup/pool2", {})
    if r.get("startup_ms") is not None:
        lines.append(f"  score_frames(workers=2) pool start-up and shutdown: "
                     f"{r['startup_ms']:.0f} ms per batch")
    return lines


class _Summary:
    def pytest_terminal_summary(self, terminalreporter):
        if RESULTS:
            terminalreporter.write_sep("-", "geosuction throughput")
            for line in summary_lines():
                terminalreporter.write_line(line)


@pytest.fixture(scope="session", autouse=True)
def _register_summary(request):
    pm = request.config.pluginmanager
    if not pm.has_plugin("geosuction-throughput-summary"):
        pm.register(_Summary(), "geosuction-throughput-summary")
    yield
