"""``geosuction detect FRAME --prompt TEXT --out FRAME_WITH_MASKS.npz``: boxes, then masks.

Parses the options, calls :func:`geosuction.service.detect_files` and formats
its report. Exit codes: 0 at least one object detected and written, 1 ran but
nothing matched (the frame is still written, with zero masks), 2 bad input, a
missing extra, or a detector service that failed (one line on stderr).
"""

from __future__ import annotations

import json
import logging
import sys
from typing import NoReturn

import click

from . import _common, verbosity_options
from ._common import RegistryChoice, detectors, fail, segmenters

logger = logging.getLogger(__name__)

#: Flags that only the Gemini detector reads (flag -> option name of the adapter).
GEMINI_FLAGS = {
    "--base-url": "base_url",
    "--timeout": "timeout_s",
    "--thinking-level": "thinking_level",
    "--thinking-budget": "thinking_budget",
    "--max-side": "max_side_px",
}

HELP = """Detect the objects a prompt names and write a frame with one mask per object.

\b
Detectors: gemini (the default with a prompt; extra [vlm], an API key and the
network), local (OWLv2 / Grounding DINO on local weights; extra [detect]) and
plane (offline, no prompt, the default without one).

\b
Gemini API key: read from the environment, GEMINI_API_KEY, else GOOGLE_API_KEY.
There is no key option (a key on the command line leaks into shell history and
the process list); the key is never printed, logged or written. The endpoint is
$GOOGLE_GEMINI_BASE_URL if set, else Google's (--base-url overrides both).
--detector local and --detector plane need no key.

\b
Exit codes: 0 objects found, 1 none found (the frame is still written, with
zero masks), 2 bad input, a missing extra or a failed detector; the same
meanings for every command ('geosuction --help').
"""


def _fail(message: BaseException | str) -> NoReturn:
    fail("detect", message)


def _detector_options(chosen: str, flags: dict, model, device, threshold) -> dict:
    """The adapter options the flags give; exits 2 naming flags that do not apply."""
    misplaced = [f for f, v in flags.items() if v is not None and chosen != "gemini"]
    if threshold is not None and chosen != "local":
        misplaced.append("--threshold")
    if model is not None and chosen == "plane":
        misplaced.append("--model")
    if misplaced:
        _fail(f"{', '.join(misplaced)} do(es) not apply to --detector {chosen}")
    if chosen == "gemini":
        options = {GEMINI_FLAGS[f]: v for f, v in flags.items()} | {"model": model}
    elif chosen == "local":
        options = {"model": model, "device": device, "threshold": threshold}
    else:
        options = {}
    return {k: v for k, v in options.items() if v is not None}


def _plane_only(chosen: str, options: dict, workspace_args: tuple, background_path):
    """The plane detector's own options: the workspace (put into ``options``) and the
    background depth (returned, or None); exits 2 when given to another detector."""
    try:
        workspace = _common.workspace_from_options(None, *workspace_args)
        background = _common.background_depth(background_path)
    except ValueError as exc:
        _fail(exc)
    if workspace is not None:
        if chosen != "plane":
            _fail("--roi, --depth-range and --workspace-box apply to --detector plane only")
        options["workspace"] = workspace
    if background is not None and chosen != "plane":
        _fail("--background applies to --detector plane only")
    return background


def _echo_table(summary: dict, detection, out: str) -> None:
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


@click.command(help=HELP)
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
    type=RegistryChoice(detectors),
    default=None,
    help="Default: gemini with a prompt (key from $GEMINI_API_KEY or $GOOGLE_API_KEY), "
    "else plane (offline, ignores prompts).",
)
@click.option(
    "--segmenter",
    type=RegistryChoice(segmenters),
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
@click.option(
    "--timeout", "timeout_s", type=float, help="Gemini timeout per attempt (s; default 60)."
)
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
@click.option("--background", "background_path", type=click.Path(dir_okay=False),
              help="A frame .npz of the empty scene from the same camera: the plane detector "
                   "segments against its depth.")
@_common.workspace_options
@verbosity_options
def detect(frame_path, prompt, prompt_file, detector, segmenter, out, overlay, model, sam2_model,
           device, base_url, timeout_s, thinking_level, thinking_budget, max_side_px, threshold,
           seed, as_json, background_path, ws_roi, ws_depth, ws_box, ws_frame):
    from ..perception import DetectionError
    from ..service import detect_files

    chosen = detector or ("gemini" if (prompt or prompt_file) else "plane")
    flags = dict(zip(GEMINI_FLAGS, (base_url, timeout_s, thinking_level, thinking_budget,
                                    max_side_px)))
    options = _detector_options(chosen, flags, model, device, threshold)
    background = _plane_only(chosen, options, (ws_roi, ws_depth, ws_box, ws_frame),
                             background_path)
    if sam2_model is not None and segmenter != "sam2":
        _fail("--sam2-model needs --segmenter sam2")
    seg_options = {}
    if segmenter == "sam2":
        seg_options = {k: v for k, v in {"model": sam2_model, "device": device}.items() if v}
    try:
        (report,) = detect_files([frame_path], [out], overlays=[overlay], prompt=prompt,
                                 prompt_file=prompt_file, detector=chosen, segmenter=segmenter,
                                 detector_options=options, segmenter_options=seg_options, rng=seed,
                                 background=background)
    except (ValueError, ImportError, DetectionError) as exc:
        _fail(exc)
    if report.detection is not None:
        for note in report.detection.notes:
            logger.warning("%s: %s", frame_path, note)
    if report.error is not None:
        _fail(report.error)
    summary = report.to_dict()
    if as_json:
        click.echo(json.dumps(summary))
    else:
        _echo_table(summary, report.detection, out)
    sys.exit(0 if report.n_objects > 0 else 1)
