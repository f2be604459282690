"""``geosuction score FRAME...``: one suction grasp per object, as a table or JSON.

Exit codes: 0 at least one grasp, 1 no grasp on any frame, 2 bad input (one
line on stderr per bad file; the other files are still scored).
"""

from __future__ import annotations

import contextlib
import json
import sys
import tomllib
from pathlib import Path
from typing import Any, Iterator

import click
import numpy as np

from ..frame import Frame
from ..io import read_frame, write_json, write_png
from ..params import PRESETS, ScoringParams, params_from_mapping, preset
from ..pipeline import METHODS, score_frame
from ..result import FrameResult

RECORDING_SUFFIXES = (".db3", ".bag")

#: CLI option -> parameter key in user units (converted by params_from_mapping)
OVERRIDES = {
    "cup_diameter_mm": ("--cup-diameter-mm", float, "Suction cup diameter (mm)."),
    "max_tilt_deg": ("--max-tilt-deg", float, "theta_max: the cup's maximum tilt (degrees)."),
    "tilt_band_deg": ("--tilt-band-deg", float, "beta: half-width of the tilt band (degrees)."),
    "sigma_tol": ("--sigma-tol", float, "Normal spread at which KNN flatness is 0."),
    "sigma_tol_sobel": ("--sigma-tol-sobel", float, "Normal spread at which Sobel flatness is 0."),
    "flatness_norm": ("--flatness-norm", click.Choice(["absolute", "object_max"]),
                      "absolute (paper) or object_max (ARC convention)."),
    "window_scale": ("--window-scale", float, "Normal window side / cup diameter."),
    "seal_tol_mm": ("--seal-tol-mm", float, "tau_seal: RMS at which RANSAC flatness is 0 (mm)."),
    "inlier_tol_mm": ("--inlier-tol-mm", float, "d_thr: RANSAC inlier distance (mm)."),
    "ransac_hypotheses": ("--ransac-hypotheses", int, "Plane hypotheses per point."),
    "ransac_stride": ("--ransac-stride", int, "Evaluate RANSAC on every n-th pixel."),
    "knn_k": ("--knn-k", int, "Neighbours for KNN normals."),
    "s_min": ("--s-min", float, "Sealing threshold on the averaged score."),
    "min_support_fraction": ("--min-support", float,
                             "Fraction of the cup disk that must lie on the object."),
    "n_candidates": ("--candidates", int, "Ranked candidates per object."),
}


def _parse_param(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE read as TOML (numbers, true/false, "strings"; bare words too)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"--param must be KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key.strip(), parsed


def load_params(config: str | None, overrides: dict[str, Any], preset_name: str = "default",
                params_kv: tuple[str, ...] = ()) -> ScoringParams:
    """Parameters: the preset, then an optional TOML file (table ``[scoring]`` or top
    level), then ``--param KEY=VALUE`` and the named overrides, in user units."""
    params = preset(preset_name)
    if config:
        try:
            with open(config, "rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise ValueError(f"config file not found: {config}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{config}: invalid TOML ({exc})") from None
        table = data.get("scoring", data)
        if not isinstance(table, dict):
            raise ValueError(f"{config}: [scoring] must be a table")
        try:
            params = params_from_mapping(table, params)
        except ValueError as exc:
            raise ValueError(f"{config}: {exc}") from None
    given = dict(_parse_param(t) for t in params_kv)
    given.update({k: v for k, v in overrides.items() if v is not None})
    return params_from_mapping(given, params) if given else params


def iter_frames(path: str) -> Iterator[Frame]:
    """One frame for a ``.npz``; every frame of a RealSense recording."""
    p = Path(path)
    if p.suffix.lower() in RECORDING_SUFFIXES:
        from ..adapters import realsense  # needs the realsense extra

        yield from realsense.iter_recording(p)
        return
    yield read_frame(p)


def _parse_vector(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    try:
        values = [float(x) for x in text.replace(" ", "").split(",")]
    except ValueError:
        raise ValueError(f"--approach must be three comma-separated numbers, got {text!r}") from None
    if len(values) != 3:
        raise ValueError(f"--approach must be three comma-separated numbers, got {text!r}")
    return np.array(values)


def _table_rows(name: str, result: FrameResult) -> list[str]:
    rows = []
    for o in result.objects:
        label = o.label or "-"
        g = o.grasp
        if g is None:
            rows.append(f"{name:<24} {o.index:>3} {label:<12} {result.method:<6} {'-':>11} "
                        f"{'-':>22} {'-':>5} {'-':>5} {'-':>5}  no grasp: {o.reason}")
            continue
        x, y, z = (1e3 * g.point_m).tolist()
        flag = "fallback" if g.fallback else ""
        rows.append(
            f"{name:<24} {o.index:>3} {label:<12} {result.method:<6} "
            f"{g.pixel_uv[0]:>5},{g.pixel_uv[1]:<5} {x:>7.1f},{y:>6.1f},{z:>7.1f} "
            f"{g.score:>5.2f} {g.flatness:>5.2f} {g.tilt_deg:>5.1f}  {flag}"
        )
    return rows


HEADER = (f"{'frame':<24} {'obj':>3} {'label':<12} {'method':<6} {'pixel u,v':>11} "
          f"{'point x,y,z (mm)':>22} {'score':>5} {'flat':>5} {'tilt':>5}  note")


def _overlay_path(base: str, frame_name: str, method: str, single: bool) -> Path:
    p = Path(base)
    if single:
        return p
    return p.with_name(f"{p.stem}_{frame_name}_{method}{p.suffix or '.png'}")


def _add_override_options(func):
    for key, (flag, typ, help_text) in reversed(list(OVERRIDES.items())):
        func = click.option(flag, key, type=typ, default=None, help=help_text)(func)
    return func


@click.command()
@click.argument("frames", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--method", type=click.Choice(sorted(METHODS) + ["all"]), default="sobel",
              show_default=True, help="Flatness method; 'all' runs the three.")
@click.option("--json", "as_json", is_flag=True, help="JSON lines on stdout, one per frame and method.")
@click.option("--out", type=click.Path(dir_okay=False), help="Also write all results to this JSON file.")
@click.option("--overlay", type=click.Path(dir_okay=False),
              help="Heatmap PNG (several frames/methods: suffixed _<frame>_<method>).")
@click.option("--config", type=click.Path(dir_okay=False), help="TOML file with scoring parameters.")
@click.option("--preset", "preset_name", type=click.Choice(PRESETS), default="default",
              show_default=True, help="Parameter set: the robust defaults or the paper's rules.")
@click.option("--param", "params_kv", multiple=True, metavar="KEY=VALUE",
              help="A scoring parameter (docs/methods.md), e.g. approach=normal, knn_k=20; "
                   "repeatable.")
@click.option("--approach", help="Support approach x,y,z in the camera frame (default: minus "
                                 "the support-plane normal).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed for the RANSAC stages.")
@click.option("--profile", is_flag=True, help="Print per-stage times (ms) on stderr.")
@click.option("--prompt", help="Detect objects from this text first (see 'geosuction detect').")
@click.option("--prompt-file", type=click.Path(dir_okay=False), help="A full custom detection prompt.")
@click.option("--detector", type=click.Choice(["gemini", "local", "plane"]), default=None,
              help="Detector: gemini (default with a prompt), local, or plane (offline).")
@click.option("--segmenter", type=click.Choice(["sam2", "grabcut"]), default=None,
              help="Box-to-mask segmenter for detected boxes (default grabcut).")
@_add_override_options
def score(frames, method, as_json, out, overlay, config, preset_name, params_kv, approach, seed,
          profile, prompt, prompt_file, detector, segmenter, **overrides):
    """Score saved frames (.npz, or .db3/.bag recordings): one grasp per object.

    Exit codes: 0 a grasp for at least one object, 1 no grasp, 2 bad input.
    """
    try:
        params = load_params(config, overrides, preset_name, params_kv)
        approach_vec = _parse_vector(approach)
    except ValueError as exc:
        click.echo(f"geosuction score: {exc}", err=True)
        sys.exit(2)
    methods = sorted(METHODS) if method == "all" else [method]
    detect = prompt is not None or prompt_file is not None or detector is not None
    results: list[dict] = []
    bad = 0
    n_grasps = 0
    printed_header = False
    outputs = len(frames) * len(methods)

    def jobs():
        for path in frames:
            try:
                for k, frame in enumerate(iter_frames(path)):
                    name = Path(path).stem + (f"#{k}" if Path(path).suffix.lower() in RECORDING_SUFFIXES else "")
                    yield path, name, frame, None
            except (ValueError, ImportError, RuntimeError) as exc:
                yield path, Path(path).stem, None, exc

    show_bar = outputs > 1 or any(Path(p).suffix.lower() in RECORDING_SUFFIXES for p in frames)
    with contextlib.ExitStack() as stack:
        bar = jobs()
        if show_bar:
            bar = stack.enter_context(
                click.progressbar(bar, label="scoring", file=sys.stderr, length=len(frames)))
        for path, name, frame, error in bar:
            if error is not None:
                bad += 1
                click.echo(f"\ngeosuction score: skipped {path}: {error}", err=True)
                continue
            extra_timings: dict[str, float] = {}
            if frame.meta.get("ignored_keys"):
                click.echo(f"\n{name}: ignored keys {', '.join(frame.meta['ignored_keys'])}", err=True)
            if detect:
                try:
                    from ..detection import detect_frame

                    detection = detect_frame(frame, prompt=prompt, prompt_file=prompt_file,
                                             detector=detector, segmenter=segmenter, rng=seed)
                except (ValueError, ImportError, RuntimeError, TimeoutError) as exc:
                    bad += 1
                    click.echo(f"\ngeosuction score: detection failed on {path}: {exc}", err=True)
                    continue
                for note in detection.notes:
                    click.echo(f"\n{name}: {note}", err=True)
                frame = detection.frame
                extra_timings = {f"detect.{k}": v for k, v in detection.timings_ms.items()}
            for m in methods:
                try:
                    res = score_frame(frame, params, method=m, approach=approach_vec, rng=seed)
                except ValueError as exc:
                    bad += 1
                    click.echo(f"\ngeosuction score: {path}: {exc}", err=True)
                    break
                res.timings_ms.update(extra_timings)
                n_grasps += res.n_grasps
                record = res.to_dict()
                record["frame"] = name
                results.append(record)
                for note in res.notes:
                    click.echo(f"\n{name}: {note}", err=True)
                if profile:
                    stages = _stage_summary(res)
                    click.echo(f"\n{name} [{m}] " + "  ".join(f"{k}={v:.2f}ms" for k, v in stages.items()),
                               err=True)
                if overlay:
                    from ..overlay import draw_overlay

                    target = _overlay_path(overlay, name, m, outputs == 1 and not show_bar)
                    write_png(target, draw_overlay(frame, res))
                if as_json:
                    click.echo(json.dumps(record))
                else:
                    if not printed_header:
                        click.echo(HEADER)
                        printed_header = True
                    for row in _table_rows(name, res):
                        click.echo(row)
    if out:
        write_json(out, {"frames": results})
    if bad:
        sys.exit(2)
    sys.exit(0 if n_grasps > 0 else 1)


def _stage_summary(res: FrameResult) -> dict[str, float]:
    """Frame-level times plus per-stage sums over the objects (ms)."""
    stages: dict[str, float] = {}
    for k, v in res.timings_ms.items():
        if k not in ("objects",):
            stages[k] = v
    for o in res.objects:
        for k, v in o.timings_ms.items():
            if k != "total":
                stages[f"obj.{k}"] = stages.get(f"obj.{k}", 0.0) + v
    return stages
