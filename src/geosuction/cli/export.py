"""``geosuction export SOURCE... --out DIR``: SuctionNet-1Billion result files.

SOURCE is a GraspNet scene URI or folder (``graspnet:/data/scenes?scenes=100-129``,
with ``--scenes``/``--camera``/``--views``), or ``.npz`` frames (files, a
directory, a glob) that become consecutive views of ``--scene-id``. The
evaluator's layout, rows and rules: :mod:`geosuction.datasets.suctionnet`.

Output: a line per view on stderr as it is written, a summary on stdout (a
table, or JSON with ``--json``), then the evaluator's completeness check
(every scene needs views 0-255) as warnings on stderr. Exit codes: 0 done, 1
no grasp in any frame, 2 bad input or a frame that could not be read (it is
skipped and named on stderr; the other frames are still exported).
"""

from __future__ import annotations

import json
import sys

import click

from ._common import check_outputs, fail, method_choice

__all__ = ["export"]


def _params(preset_name: str, config: str | None, cup_diameter_mm: float | None,
            pairs: tuple[str, ...]):
    """The export's parameters: the preset with the benchmark's cup and the normal approach
    (:func:`suctionnet_params`), then the TOML file ([scoring] or top level), then
    ``--param`` and ``--cup-diameter-mm`` (user units)."""
    from ..datasets.suctionnet import suctionnet_params
    from ..params import preset
    from ._common import load_params

    return load_params(suctionnet_params(preset(preset_name)), config, pairs,
                       {"cup_diameter_mm": ("--cup-diameter-mm", cup_diameter_mm)})


def _source(args: tuple[str, ...], scenes, camera, views):
    from ..datasets import npz_source, open_source

    sources = [open_source(a, scenes=scenes, camera=camera, views=views) for a in args]
    if len(sources) == 1:
        return sources[0]
    if any(s.kind != "npz" for s in sources):
        raise ValueError("give one GraspNet source or recording at a time (or only .npz frames)")
    return npz_source([fid for s in sources for fid in s.ids])


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("sources", nargs=-1, required=True)
@click.option("--out", "out", required=True, type=click.Path(file_okay=False),
              help="SuctionNet dump directory (OUT/SPLIT/scene_%04d/CAMERA/suction/%04d.npz).")
@click.option("--scenes", default=None, help="GraspNet scene ids, e.g. 100-129 or 100,105 "
                                              "[default: every scene in the folder].")
@click.option("--camera", type=click.Choice(["kinect", "realsense"]), default=None,
              help="GraspNet camera folder [default: realsense].")
@click.option("--views", default=None, help="GraspNet views, e.g. 0-255 [default: those on disk].")
@click.option("--method", type=method_choice(), default="sobel", show_default=True,
              help="Scoring method (any registered one).")
@click.option("--cup-diameter-mm", type=click.FloatRange(min=2.0, max=200.0), default=None,
              help="Suction cup diameter [default: 20, the benchmark's cup].")
@click.option("--config", type=click.Path(dir_okay=False), default=None,
              help="TOML file: scoring parameters, or a cell file (its [scoring] table).")
@click.option("--preset", "preset_name", type=click.Choice(["default", "paper"]), default="default",
              show_default=True, help="Scoring preset under the export's cup and approach.")
@click.option("--param", "pairs", multiple=True, metavar="KEY=VALUE",
              help="Override a scoring parameter (repeatable), e.g. approach=cone.")
@click.option("--scene-id", type=click.IntRange(0, 189), default=None,
              help=".npz frames: the scene they are views of (required for them).")
@click.option("--first-view", type=click.IntRange(0, 255), default=0, show_default=True,
              help=".npz frames: the view number of the first frame.")
@click.option("--split", type=click.Choice(["train", "test_seen", "test_similar", "test_novel"]),
              default=None, help="Must agree with the scene id [default: the scene's split].")
@click.option("--direction", type=click.Choice(["outward", "approach"]), default="outward",
              show_default=True, help="outward = -approach, out of the surface (the evaluator's).")
@click.option("--selected-only", is_flag=True, help="Only each object's selected grasp.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seeds every frame on its own.")
@click.option("--check/--no-check", default=True, show_default=True,
              help="After exporting, check every exported scene as the evaluator reads it.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary.")
def export(sources, out, scenes, camera, views, method, cup_diameter_mm, config, preset_name, pairs,
           scene_id, first_view, split, direction, selected_only, seed, check, as_json) -> None:
    """Score SOURCES and write SuctionNet-1Billion result files (N x 7 per view).

    \b
    geosuction export graspnet:/data/graspnet/scenes --scenes 100-129 --camera realsense --out dump/
    geosuction export frames/*.npz --scene-id 100 --out dump/
    """
    from ..datasets.suctionnet import export_suctionnet

    try:
        out = check_outputs({"--out": f"{out}/" if out else ""}, default_names={"--out": ""})["--out"]
        params = _params(preset_name, config, cup_diameter_mm, pairs)
        source = _source(sources, scenes, camera, views)
        summary = export_suctionnet(source, out, params=params, method=method, scene_id=scene_id,
                                    first_view=first_view, camera=camera, split=split,
                                    direction=direction, candidates=not selected_only, rng=seed,
                                    on_view=_report_view)
    except ValueError as exc:
        fail("export", exc)
    done = [s for s in summary if "error" not in s]
    problems = _check(out, done) if check else []
    if as_json:
        click.echo(json.dumps({"out": str(out), "params": params.to_dict(), "views": summary,
                               "check": problems}, indent=2))
    else:
        for s in summary:
            click.echo(_view_line(s))
    for p in problems:
        click.echo(f"warning: the evaluator will fail: {p}", err=True)
    click.echo(f"exported {len(done)} of {len(summary)} frames to {out} "
               f"(cup {params.cup_diameter_m * 1e3:g} mm, approach {params.approach}, {method})",
               err=True)
    if len(done) < len(summary):
        sys.exit(2)
    if not any(s["grasps"] for s in done):
        click.echo("no grasp in any frame", err=True)
        sys.exit(1)


def _report_view(view: dict) -> None:
    """One line on stderr per view as it is written (or skipped)."""
    if "error" in view:
        click.echo(f"geosuction export: {view['frame']}: {view['error']} (skipped)", err=True)
    else:
        extra = " (placeholder: no grasp)" if view["placeholder"] else ""
        click.echo(f"{view['frame']}: {view['rows']} suctions -> {view['path']}{extra}", err=True)


def _view_line(s: dict) -> str:
    if "error" in s:
        return f"{s['frame']}  skipped: {s['error']}"
    return (f"{s['split']}/scene_{s['scene']:04d}/{s['camera']} view {s['view']:04d}  "
            f"{s['rows']:4d} rows  {s['grasps']}/{s['objects']} objects"
            f"{'  placeholder' if s['placeholder'] else ''}")


def _check(out, done: list[dict]) -> list[str]:
    """The evaluator's completeness check on every exported scene."""
    from ..datasets.suctionnet import check_dump

    touched: dict[str, set] = {}
    for s in done:
        touched.setdefault(s["camera"], set()).add(s["scene"])
    return [p for cam, scene_ids in touched.items() for p in check_dump(out, scene_ids, cam)]
