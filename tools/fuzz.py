"""Random-frame fuzzing of the scorer: ``python -m tools.fuzz --frames 10000``.

Run from the root of a source checkout (``tools/`` is beside the package and
not installed; 0.1.0 shipped it as ``python -m geosuction.fuzz``).

Each frame ``i`` is drawn from its own stream ``SeedSequence([seed, i])``, so a
failure is reproduced alone with ``--start i --frames 1``. A frame is an
analytic scene (support plane and boxes, spheres, cylinders at any scale)
rendered to depth with random, sometimes odd, intrinsics, then corrupted
(NaN/inf/zero/negative depth, tiny and huge values, stray near pixels,
quantisation, stripes) and given masks that may be empty, one pixel, the
whole image, overlapping, noise or absent (offline segmentation), with random
valid parameters and sometimes a hostile approach vector.

A run is *refused* when building the frame or scoring it raises ``ValueError``
or ``TypeError`` (misuse, reported in words): that is an accepted outcome. It
*fails* on any other exception (``MemoryError``, ``IndexError``, ...) and on
any broken invariant of a result:

- every candidate's score and flatness in [0, 1], finite;
- its pixel inside the image, inside its object's mask, on valid depth;
- its normal a unit vector facing the camera (``n . p <= 0``);
- ``grasp2cam`` a proper rigid transform (rotation in SO(3)) at ``point_m``;
- ``json.dumps(result.to_dict(), allow_nan=False)`` succeeds;
- one object result per mask, and a reason whenever there is no grasp.

Exit status: 0 when no run failed, 1 otherwise (each failure printed with the
frame index, the method and what broke).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import signal
import sys
import threading
import time
import traceback
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from geosuction.frame import Frame, Intrinsics
from geosuction.params import ScoringParams, preset
from geosuction.pipeline import METHODS, score_frame

from .analytic import Box, Cylinder, Plane, Sphere, render, rotation_matrix

__all__ = ["random_frame", "check_result", "run", "main", "FuzzCase", "FuzzReport"]

#: Exceptions that are an accepted answer to hostile input.
REFUSALS = (ValueError, TypeError)


@dataclass
class FuzzCase:
    """One generated input: the frame (or the error building it) and how to score it."""

    index: int
    frame: Frame | None
    params: ScoringParams | None
    approach: np.ndarray | None
    tags: list[str]
    build_error: BaseException | None = None
    #: not ValueError/TypeError (a warning included) while building the Frame: a failure
    build_crash: str | None = None


@dataclass
class FuzzReport:
    frames: int = 0
    runs: int = 0
    refused: int = 0
    grasps: int = 0
    failures: list[str] = field(default_factory=list)
    #: failure signature (exception and place, or the broken invariant) -> count
    kinds: dict[str, int] = field(default_factory=dict)
    tags: dict[str, int] = field(default_factory=dict)
    slowest_s: float = 0.0
    slowest: str = ""
    seconds: float = 0.0


# ---------------------------------------------------------------- generation


def _intrinsics(rng: np.random.Generator, tags: list[str]) -> Intrinsics:
    mode = rng.choice(["normal"] * 9 + ["tiny", "thin", "wide", "large"])
    tags.append(f"size:{mode}")
    if mode == "tiny":
        h, w = int(rng.integers(1, 9)), int(rng.integers(1, 9))
    elif mode == "thin":
        h, w = (1, int(rng.integers(2, 200))) if rng.random() < 0.5 else (int(rng.integers(2, 200)), 1)
    elif mode == "wide":
        h, w = int(rng.integers(8, 24)), int(rng.integers(150, 400))
    elif mode == "large":
        h, w = int(rng.integers(160, 241)), int(rng.integers(200, 321))
    else:
        h, w = int(rng.integers(40, 121)), int(rng.integers(50, 161))
    f = w * float(rng.uniform(0.6, 2.0))
    fx = fy = f
    cx, cy = (w - 1) / 2, (h - 1) / 2
    odd = rng.choice(["none"] * 10 + ["aspect", "tiny_f", "huge_f", "corner_pp", "frac"])
    if odd != "none":
        tags.append(f"K:{odd}")
    if odd == "aspect":
        fy = fx * float(rng.choice([0.1, 0.5, 2.0, 10.0]))
    elif odd == "tiny_f":
        fx = fy = float(rng.choice([1e-3, 0.5, 2.0]))
    elif odd == "huge_f":
        fx = fy = float(rng.choice([1e4, 1e6, 1e9]))
    elif odd == "corner_pp":
        cx, cy = float(rng.choice([-0.5, w + 0.5])), float(rng.choice([-0.5, h + 0.5]))
    elif odd == "frac":
        cx, cy = float(rng.uniform(-0.5, w + 0.5)), float(rng.uniform(-0.5, h + 0.5))
    return Intrinsics(fx, fy, cx, cy, w, h)


def _scene(rng: np.random.Generator, K: Intrinsics, tags: list[str]) -> list:
    scale = rng.choice(["desk", "desk", "desk", "desk", "mm", "far", "cm"])
    tags.append(f"scale:{scale}")
    z0 = {"desk": rng.uniform(0.3, 1.6), "mm": rng.uniform(0.004, 0.03),
          "cm": rng.uniform(0.03, 0.15), "far": rng.uniform(4.0, 18.0)}[scale]
    z0 = float(z0)
    tilt = float(rng.uniform(0, np.radians(70)))
    axis = rng.normal(size=3)
    axis[2] = 0
    if np.linalg.norm(axis) < 1e-6:
        axis = np.array([1.0, 0, 0])
    n = rotation_matrix(axis, tilt) @ np.array([0.0, 0.0, -1.0])
    prims: list = [Plane(tuple(n), float(-n @ np.array([0, 0, z0])))]
    half_w = z0 * K.width / (2 * K.fx) if K.fx > 0 else z0
    half_h = z0 * K.height / (2 * K.fy) if K.fy > 0 else z0
    for _ in range(int(rng.integers(0, 6))):
        kind = rng.choice(["box", "sphere", "cylinder"])
        size = float(z0 * rng.uniform(0.02, 0.4))
        c = np.array([rng.uniform(-half_w, half_w), rng.uniform(-half_h, half_h),
                      z0 - rng.uniform(0.3, 1.5) * size])
        if c[2] <= 0:
            c[2] = z0 * 0.5
        R = rotation_matrix(rng.normal(size=3) + 1e-3, float(rng.uniform(0, np.pi)))
        if kind == "box":
            prims.append(Box(tuple(c), tuple(rng.uniform(0.5, 1.5, 3) * size), R))
        elif kind == "sphere":
            prims.append(Sphere(tuple(c), size / 2))
        else:
            prims.append(Cylinder(tuple(c), size / 2, size * float(rng.uniform(0.5, 2)), R))
    return prims


def _corrupt(depth: np.ndarray, rng: np.random.Generator, tags: list[str]) -> np.ndarray:
    d = depth.astype(np.float32).copy()
    if rng.random() < 0.5:
        d += rng.normal(0, float(rng.choice([0.0005, 0.001, 0.003])), d.shape).astype(np.float32) * (d > 0)
    kinds = ["nan", "inf", "zero", "negative", "stray_near", "stray_far", "quantise", "stripes",
             "tiny_values", "huge_values", "all_nan", "all_zero", "all_negative", "constant",
             "denormal", "float16", "checker", "neg_inf", "max_float"]
    n = int(rng.choice([0, 0, 0, 1, 1, 2, 3]))
    for kind in rng.choice(kinds, size=n, replace=False) if n else []:
        tags.append(f"depth:{kind}")
        p = float(rng.uniform(0.001, 0.6))
        sel = rng.random(d.shape) < p
        if kind == "nan":
            d[sel] = np.nan
        elif kind == "inf":
            d[sel] = np.inf
        elif kind == "neg_inf":
            d[sel] = -np.inf
        elif kind == "zero":
            d[sel] = 0
        elif kind == "negative":
            d[sel] = -rng.uniform(0.001, 5.0, int(sel.sum()))
        elif kind == "stray_near":
            few = rng.random(d.shape) < float(rng.choice([1e-4, 1e-3, 1e-2]))
            d[few] = rng.uniform(1e-4, 0.05, int(few.sum()))
        elif kind == "stray_far":
            few = rng.random(d.shape) < 0.01
            d[few] = rng.uniform(5, 60, int(few.sum()))
        elif kind == "quantise":
            q = float(rng.choice([0.001, 0.002, 0.01]))
            d = (np.round(d / q) * q).astype(np.float32)
        elif kind == "stripes":
            d[:, :: int(rng.integers(2, 9))] = 0
        elif kind == "tiny_values":
            d[sel] = float(rng.choice([1e-30, 1e-12, 1e-6]))
        elif kind == "huge_values":
            d[sel] = float(rng.choice([1e3, 1e10, 1e30]))
        elif kind == "max_float":
            d[sel] = np.finfo(np.float32).max
        elif kind == "denormal":
            d[sel] = np.float32(1e-44)
        elif kind == "all_nan":
            d[:] = np.nan
        elif kind == "all_zero":
            d[:] = 0
        elif kind == "all_negative":
            d[:] = -np.abs(d) - 0.1
        elif kind == "constant":
            d[:] = float(rng.uniform(0.01, 3))
        elif kind == "float16":
            d = d.astype(np.float16).astype(np.float32)
        elif kind == "checker":
            d[(np.indices(d.shape).sum(0) % 2) == 0] = np.nan
    return d


def _masks(ids: np.ndarray, depth: np.ndarray, n_prims: int, rng: np.random.Generator,
           tags: list[str]) -> np.ndarray | None:
    h, w = ids.shape
    base = (np.stack([ids == i for i in range(1, n_prims)]) if n_prims > 1
            else np.zeros((0, h, w), bool))
    kind = rng.choice(["rendered"] * 6 + ["none", "empty", "full", "pixel", "overlap", "noise",
                                           "line", "on_invalid", "many", "uint8", "border"])
    tags.append(f"masks:{kind}")
    if kind == "none":
        return None
    if kind == "empty":
        return np.zeros((int(rng.integers(0, 4)), h, w), bool)
    if kind == "full":
        return np.ones((1, h, w), bool)
    if kind == "pixel":
        m = np.zeros((1, h, w), bool)
        m[0, int(rng.integers(h)), int(rng.integers(w))] = True
        return m
    if kind == "overlap":
        if base.shape[0] == 0:
            return np.ones((2, h, w), bool)
        extra = base.any(axis=0, keepdims=True)
        return np.concatenate([base, extra, base[:1]])
    if kind == "noise":
        return rng.random((int(rng.integers(1, 4)), h, w)) < float(rng.uniform(0.05, 0.9))
    if kind == "line":
        m = np.zeros((2, h, w), bool)
        m[0, h // 2, :] = True
        m[1, :, w // 2] = True
        return m
    if kind == "on_invalid":
        return ~(np.isfinite(depth) & (depth > 0))[None]
    if kind == "many":
        m = np.zeros((int(rng.integers(10, 30)), h, w), bool)
        for k in range(m.shape[0]):
            r, c = int(rng.integers(h)), int(rng.integers(w))
            m[k, r : r + int(rng.integers(1, 12)), c : c + int(rng.integers(1, 12))] = True
        return m
    if kind == "uint8":
        return base.astype(np.uint8)
    if kind == "border":
        m = np.zeros((1, h, w), bool)
        m[0, 0, :] = m[0, -1, :] = m[0, :, 0] = m[0, :, -1] = True
        return m
    return base


def _params(rng: np.random.Generator, tags: list[str]) -> ScoringParams | None:
    kind = rng.choice(["default"] * 6 + ["paper", "random", "extreme"])
    tags.append(f"params:{kind}")
    if kind == "default":
        return None
    if kind == "paper":
        return preset("paper")
    if kind == "random":
        return ScoringParams(
            cup_diameter_m=float(rng.uniform(0.005, 0.1)),
            max_tilt_rad=float(rng.uniform(0.05, math.pi / 2)),
            window_scale=float(rng.uniform(0.3, 3.0)),
            s_min=float(rng.uniform(0, 1)),
            n_candidates=int(rng.integers(1, 20)),
            mask_margin_px=float(rng.uniform(0, 10)),
        )
    # extreme but inside the documented bounds
    return ScoringParams(
        cup_diameter_m=float(rng.choice([0.002, 0.2])),
        window_scale=float(rng.choice([0.1, 10.0])),
        max_tilt_rad=float(rng.choice([0.0, math.pi / 2])),
        mask_margin_px=float(rng.choice([0.0, 50.0])),
        min_object_pixels=3,
    )


def _approach(rng: np.random.Generator, tags: list[str]) -> np.ndarray | None:
    kind = rng.choice(["none"] * 8 + ["random", "optical", "at_camera", "zero", "nan", "huge"])
    if kind != "none":
        tags.append(f"approach:{kind}")
    return {"none": None, "random": rng.normal(size=3), "optical": np.array([0, 0, 1.0]),
            "at_camera": np.array([0, 0, -1.0]), "zero": np.zeros(3),
            "nan": np.array([np.nan, 0, 1]), "huge": np.array([1e300, 1e300, 1e300])}[kind]


def random_frame(seed: int, index: int) -> FuzzCase:
    """The ``index``-th fuzz case of run ``seed`` (deterministic)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    tags: list[str] = []
    try:
        with np.errstate(all="ignore"):
            K = _intrinsics(rng, tags)
            prims = _scene(rng, K, tags)
            depth, ids = render(prims, K)
            depth = _corrupt(depth, rng, tags)
            masks = _masks(ids, depth, len(prims), rng, tags)
        rgb = rng.integers(0, 256, depth.shape + (3,), dtype=np.uint8)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            frame = Frame(rgb=rgb, depth_m=depth, intrinsics=K, masks=masks)
        params = _params(rng, tags)
        approach = _approach(rng, tags)
    except REFUSALS as exc:
        return FuzzCase(index, None, None, None, tags, build_error=exc)
    except Exception as exc:  # Intrinsics/Frame/ScoringParams crashed or warned
        here = traceback.extract_tb(exc.__traceback__)[-1]
        where = f"{here.filename.rsplit('/', 1)[-1]}:{here.lineno}"
        return FuzzCase(index, None, None, None, tags,
                        build_crash=f"{type(exc).__name__} at {where}: {str(exc)[:160]}")
    return FuzzCase(index, frame, params, approach, tags)


# ---------------------------------------------------------------- invariants


def _so3_problem(T: np.ndarray) -> str | None:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return "grasp2cam is not a finite 4x4"
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or abs(np.linalg.det(R) - 1) > 1e-5:
        return "grasp2cam rotation is not in SO(3)"
    if not np.allclose(T[3], [0, 0, 0, 1]):
        return "grasp2cam last row is not [0, 0, 0, 1]"
    return None


def check_result(frame: Frame, result: Any) -> list[str]:
    """Every broken invariant of ``result`` (scored from ``frame``), as sentences."""
    problems: list[str] = []
    try:
        json.dumps(result.to_dict(), allow_nan=False)
    except (ValueError, TypeError) as exc:
        problems.append(f"result is not strict JSON: {exc}")
    masks = result.masks
    n_masks = 0 if masks is None else masks.shape[0]
    if len(result.objects) != n_masks:
        problems.append(f"{len(result.objects)} object results for {n_masks} masks")
    valid = frame.valid
    h, w = frame.shape
    if result.score_map is not None:
        sm = result.score_map[np.isfinite(result.score_map)]
        if sm.size and (sm.min() < 0 or sm.max() > 1):
            problems.append(f"score_map outside [0, 1]: [{sm.min()}, {sm.max()}]")
    for k, obj in enumerate(result.objects):
        if obj.grasp is None and not obj.reason:
            problems.append(f"object {k}: no grasp and no reason")
        if obj.grasp is not None and (not obj.candidates or obj.candidates[0] is not obj.grasp):
            problems.append(f"object {k}: the grasp is not the first candidate")
        for j, g in enumerate(obj.candidates):
            where = f"object {k} candidate {j}"
            if not (math.isfinite(g.score) and 0.0 <= g.score <= 1.0):
                problems.append(f"{where}: score {g.score} outside [0, 1]")
            if not (math.isfinite(g.flatness) and 0.0 <= g.flatness <= 1.0):
                problems.append(f"{where}: flatness {g.flatness} outside [0, 1]")
            if not (math.isfinite(g.tilt_deg) and -1e-6 <= g.tilt_deg <= 90 + 1e-6):
                problems.append(f"{where}: tilt {g.tilt_deg} deg outside [0, 90]")
            u, v = int(g.pixel_uv[0]), int(g.pixel_uv[1])
            if not (0 <= u < w and 0 <= v < h):
                problems.append(f"{where}: pixel {(u, v)} outside the {w}x{h} image")
                continue
            if masks is not None and k < n_masks and not masks[k][v, u]:
                problems.append(f"{where}: pixel {(u, v)} outside its mask")
            if not valid[v, u]:
                problems.append(f"{where}: pixel {(u, v)} has invalid depth {frame.depth_m[v, u]}")
            p = np.asarray(g.point_m, dtype=np.float64)
            nrm = np.asarray(g.normal, dtype=np.float64)
            if not (np.all(np.isfinite(p)) and np.all(np.isfinite(nrm))):
                problems.append(f"{where}: non-finite point or normal")
                continue
            if abs(np.linalg.norm(nrm) - 1) > 1e-4:
                problems.append(f"{where}: normal not unit (|n| = {np.linalg.norm(nrm)})")
            if float(nrm @ p) > 1e-6 * max(1.0, float(np.linalg.norm(p))):
                problems.append(f"{where}: normal {nrm.round(4).tolist()} faces away from the camera")
            so3 = _so3_problem(g.grasp2cam)
            if so3:
                problems.append(f"{where}: {so3}")
            elif not np.allclose(np.asarray(g.grasp2cam)[:3, 3], p, atol=1e-6):
                problems.append(f"{where}: grasp2cam origin is not point_m")
    return problems


# ---------------------------------------------------------------- the run


class _RunTimeout(BaseException):
    """Raised by SIGALRM in a run that exceeds ``slow_s`` (not an Exception: never refused)."""


@contextlib.contextmanager
def _deadline(seconds: float):
    """Interrupt the block after ``seconds`` (POSIX main thread only; else no limit).

    The alarm fires between bytecodes, so a single long C call finishes first."""
    if not hasattr(signal, "setitimer") or threading.current_thread() is not threading.main_thread():
        yield
        return

    def fire(signum, frame):
        raise _RunTimeout()

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _signature(text: str) -> str:
    """A failure's kind: numbers, arrays and the object/candidate index blanked out."""
    text = re.sub(r"^object \d+ candidate \d+: |^object \d+: ", "", text)
    text = re.sub(r"\[[^\]]*\]|\([^)]*\)", "(..)", text)
    return re.sub(r"-?\d+(\.\d+)?(e[-+]?\d+)?", "#", text)


def _fail(report: FuzzReport, detail: str, kind: str, max_failures: int) -> None:
    report.kinds[kind] = report.kinds.get(kind, 0) + 1
    if len(report.failures) < max_failures:
        report.failures.append(detail)


def _score(case: FuzzCase, method: str, seed: int) -> Any:
    return score_frame(case.frame, case.params, method=method, approach=case.approach,
                       rng=np.random.SeedSequence([seed, case.index]))


def run(frames: int, methods: list[str], *, seed: int = 0, start: int = 0,
        progress: Callable[[str], None] | None = None, max_failures: int = 50,
        slow_s: float = 60.0) -> FuzzReport:
    """Fuzz ``frames`` frames (indices ``start..start+frames-1``) with each of ``methods``."""
    report = FuzzReport()
    t0 = time.perf_counter()
    last = 0.0
    for i in range(start, start + frames):
        case = random_frame(seed, i)
        report.frames += 1
        for tag in case.tags:
            report.tags[tag] = report.tags.get(tag, 0) + 1
        if case.build_crash is not None:
            _fail(report, f"frame {i} building the Frame: {case.build_crash} tags={case.tags}",
                  f"Frame(): {case.build_crash.split(':')[0]}", max_failures)
            continue
        if case.frame is None:
            report.refused += len(methods)
            report.runs += len(methods)
            continue
        for method in methods:
            report.runs += 1
            t = time.perf_counter()
            try:
                with warnings.catch_warnings(), _deadline(slow_s):
                    warnings.simplefilter("error")  # as under pytest: a warning is a failure
                    res = _score(case, method, seed)
            except REFUSALS:
                report.refused += 1
                continue
            except _RunTimeout:
                _fail(report, f"frame {i} {method}: interrupted after {slow_s} s tags={case.tags}",
                      f"{method}: slower than {slow_s} s", max_failures)
                continue
            except Exception as exc:  # a crash: exactly what the fuzz looks for
                tb = traceback.extract_tb(exc.__traceback__)
                here = next((f for f in reversed(tb) if "geosuction" in f.filename), tb[-1])
                where = f"{here.filename.rsplit('/', 1)[-1]}:{here.lineno}"
                _fail(report, f"frame {i} {method}: {type(exc).__name__}: {str(exc)[:160]} "
                      f"(at {where}) tags={case.tags}",
                      f"{method}: {type(exc).__name__} at {where}", max_failures)
                continue
            finally:
                dt = time.perf_counter() - t
                if dt > report.slowest_s:
                    report.slowest_s, report.slowest = dt, f"frame {i} {method} {case.tags}"
            if dt > slow_s:
                _fail(report, f"frame {i} {method}: took {dt:.1f} s (> {slow_s} s)",
                      f"{method}: slower than {slow_s} s", max_failures)
            report.grasps += res.n_grasps
            for problem in check_result(case.frame, res):
                _fail(report, f"frame {i} {method}: {problem} tags={case.tags}",
                      f"{method}: {_signature(problem)}", max_failures)
        now = time.perf_counter()
        if progress is not None and (now - last > 2.0 or i == start + frames - 1):
            last = now
            progress(f"fuzz: {i - start + 1}/{frames} frames, {report.runs} runs, "
                     f"{report.refused} refused, {sum(report.kinds.values())} failures, "
                     f"{(i - start + 1) / (now - t0):.1f} frames/s")
    report.seconds = time.perf_counter() - t0
    return report


def _limit_memory(mb: int) -> None:
    if mb <= 0:
        return
    try:
        import resource
    except ImportError:  # not POSIX
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    want = mb * 1024 * 1024
    if hard != resource.RLIM_INFINITY:
        want = min(want, hard)
    resource.setrlimit(resource.RLIMIT_AS, (want, hard))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.fuzz", description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1000, help="frames per method (default 1000)")
    ap.add_argument("--method", default="all", help=f"one of {sorted(METHODS)} or 'all'")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=0, help="first frame index (to reproduce one)")
    ap.add_argument("--max-failures", type=int, default=50,
                    help="print at most this many failures in full (all are counted)")
    ap.add_argument("--slow-s", type=float, default=60.0,
                    help="a run slower than this many seconds is a failure")
    ap.add_argument("--memory-mb", type=int, default=2048,
                    help="address-space limit, so a runaway allocation is a MemoryError (0: none)")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    args = ap.parse_args(argv)
    if args.frames < 1 or args.start < 0 or args.seed < 0:
        ap.error("--frames must be >= 1, --start and --seed >= 0")
    methods = sorted(METHODS) if args.method == "all" else [args.method]
    if any(m not in METHODS for m in methods):
        ap.error(f"--method must be one of {sorted(METHODS)} or 'all', got {args.method!r}")
    _limit_memory(args.memory_mb)

    def progress(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    report = run(args.frames, methods, seed=args.seed, start=args.start,
                 progress=None if args.quiet else progress, max_failures=args.max_failures,
                 slow_s=args.slow_s)
    for f in report.failures:
        print(f"FAIL {f}")
    n_failed = sum(report.kinds.values())
    for kind, n in sorted(report.kinds.items(), key=lambda kv: -kv[1]):
        print(f"KIND {n:6d}  {kind}")
    print(f"fuzz: seed {args.seed}, frames {args.start}..{args.start + report.frames - 1}, "
          f"methods {','.join(methods)}: {report.runs} runs, {report.refused} refused "
          f"(ValueError/TypeError), {report.grasps} grasps checked, "
          f"{n_failed} failures in {len(report.kinds)} kinds; {report.seconds:.0f} s; slowest run "
          f"{report.slowest_s:.2f} s ({report.slowest})")
    return 1 if n_failed else 0


if __name__ == "__main__":
    sys.exit(main())
