"""``geosuction detect FRAME --prompt TEXT --out FRAME_WITH_MASKS.npz``: boxes, then masks.

Exit codes: 0 at least one object detected and written, 1 ran but nothing
matched (the frame is still written, with zero masks), 2 bad input, a missing
extra, or a detector service that failed (one line on stderr).
"""

from __future__ import annotations

import json
import sys

import click

from ..io import read_frame, write_frame, write_png


def _fail(message: str) -> None:
    click.echo(f"geosuction detect: {message}", err=True)
    sys.exit(2)


@click.command()
@click.argument("frame_path", metavar="FRAME", type=click.Path(dir_okay=False))
@click.option("--prompt", help="Free text naming the targets, e.g. 'milk cartons only'.")
@click.option(
    "--prompt-file",
    type=click.Path(dir_okay=False),
    help="A full custom prompt (Gemini) or one query per line (local); "
    "a {prompt} placeholder takes --prompt.",
)
@click.option(
    "--detector",
    type=click.Choice(["gemini", "local", "plane"]),
    default=None,
    help="Default: gemini with a prompt, else plane (offline, ignores prompts).",
)
@click.option(
    "--segmenter",
    type=click.Choice(["sam2", "grabcut"]),
    default=None,
    help="Box-to-mask stage. Default: grabcut for boxes; the plane detector keeps its masks.",
)
@click.option(
    "--out",
    required=True,
    type=click.Path(dir_okay=False),
    help="Write the frame with masks and labels here (.npz).",
)
@click.option(
    "--overlay", type=click.Path(dir_okay=False), help="PNG with masks, boxes and labels."
)
@click.option("--model", help="Detector model id (Gemini) or local path / cached id (OWLv2).")
@click.option("--sam2-model", help="SAM2 model directory or cached id (--segmenter sam2).")
@click.option("--device", help="torch device for local models (cpu, cuda, ...).")
@click.option(
    "--base-url", help="Gemini endpoint (default: $GOOGLE_GEMINI_BASE_URL, else Google's)."
)
@click.option("--timeout", "timeout_s", type=float, help="Gemini request timeout (s).")
@click.option(
    "--thinking-level",
    type=click.Choice(["minimal", "low", "medium", "high"]),
    help="Gemini thinking level (default low: lower latency).",
)
@click.option(
    "--thinking-budget",
    type=int,
    help="Gemini thinking tokens instead of a level (0: none; ER 1.x models).",
)
@click.option(
    "--max-side",
    "max_side_px",
    type=int,
    help="Downscale the uploaded image to this many pixels on its longer side.",
)
@click.option("--threshold", type=float, help="Local detector score threshold.")
@click.option(
    "--seed", type=int, default=0, show_default=True, help="Seed for plane fits and GrabCut."
)
@click.option("--json", "as_json", is_flag=True, help="One JSON object on stdout.")
def detect(
    frame_path,
    prompt,
    prompt_file,
    detector,
    segmenter,
    out,
    overlay,
    model,
    sam2_model,
    device,
    base_url,
    timeout_s,
    thinking_level,
    thinking_budget,
    max_side_px,
    threshold,
    seed,
    as_json,
):
    """Detect the objects a prompt names and write a frame with one mask per object.

    Exit codes: 0 objects found, 1 none found, 2 bad input or a failed detector.
    """
    from ..detection import DetectionError, detect_frame, draw_detections

    try:
        frame = read_frame(frame_path)
    except ValueError as exc:
        _fail(str(exc))
    chosen = detector or ("gemini" if (prompt or prompt_file) else "plane")
    gemini_only = {
        "--base-url": base_url,
        "--timeout": timeout_s,
        "--thinking-level": thinking_level,
        "--thinking-budget": thinking_budget,
        "--max-side": max_side_px,
    }
    misplaced = [flag for flag, v in gemini_only.items() if v is not None and chosen != "gemini"]
    if threshold is not None and chosen != "local":
        misplaced.append("--threshold")
    if model is not None and chosen == "plane":
        misplaced.append("--model")
    if misplaced:
        _fail(f"{', '.join(misplaced)} do(es) not apply to --detector {chosen}")
    if (sam2_model is not None) and segmenter != "sam2":
        _fail("--sam2-model needs --segmenter sam2")
    options: dict = {}
    if chosen == "gemini":
        options = {
            "model": model,
            "base_url": base_url,
            "timeout_s": timeout_s,
            "thinking_level": thinking_level,
            "thinking_budget": thinking_budget,
            "max_side_px": max_side_px,
        }
    elif chosen == "local":
        options = {"model": model, "device": device, "threshold": threshold}
    options = {k: v for k, v in options.items() if v is not None}
    seg_options = {}
    if segmenter == "sam2":
        seg_options = {
            k: v for k, v in {"model": sam2_model, "device": device}.items() if v is not None
        }
    try:
        detection = detect_frame(
            frame,
            prompt=prompt,
            prompt_file=prompt_file,
            detector=chosen,
            segmenter=segmenter,
            detector_options=options,
            segmenter_options=seg_options,
            rng=seed,
        )
    except (ValueError, ImportError, DetectionError) as exc:
        _fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    for note in detection.notes:
        click.echo(f"{frame_path}: {note}", err=True)
    try:
        write_frame(out, detection.frame)
        if overlay:
            write_png(overlay, draw_detections(detection.frame.rgb, detection))
    except (ValueError, OSError) as exc:
        _fail(str(exc))
    summary = detection.to_dict()
    summary["frame"] = str(frame_path)
    summary["out"] = str(out)
    if overlay:
        summary["overlay"] = str(overlay)
    if as_json:
        click.echo(json.dumps(summary))
    else:
        t = detection.timings_ms
        click.echo(f"{'obj':>3} {'label':<28} {'box x0,y0,x1,y1 (px)':<26} {'pixels':>8}")
        for o in summary["objects"]:
            box = ",".join(f"{v:.0f}" for v in o["box_xyxy"])
            click.echo(f"{o['index']:>3} {o['label'][:28]:<28} {box:<26} {o['n_pixels']:>8}")
        click.echo(
            f"{summary['n_objects']} object(s) via {detection.detector} + {detection.segmenter}: "
            f"detector {t['detector']:.0f} ms, segmentation {t['segmentation']:.0f} ms -> {out}",
            err=True,
        )
    sys.exit(0 if summary["n_objects"] > 0 else 1)
