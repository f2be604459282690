"""Render the small synthetic carton scene that the README's first command scores.

What it makes
-------------
``examples/data/cartons_848x480.npz``: one 848x480 frame of a synthetic
RealSense-D455-like camera looking down at a conveyor belt from about 0.65 m,
with four aseptic cartons (deformation levels 1, 2, 3 and 2) and one
distractor (a crumpled film wrapper or a bottle or a cup), placed apart so that
the offline segmenter can separate them too.

The file follows the project's frame schema (``rgb``, ``depth`` in metres with
0 = invalid, ``K``, ``masks`` of the four cartons with ``labels`` "carton",
``cam2base`` = camera pose over the belt, ``meta``) plus ground truth that
``geosuction.read_frame`` ignores: ``gt_instance`` (H, W) int16 object index
per pixel (-1 belt), ``gt_kinds``, ``gt_levels``, ``gt_mass_kg``,
``gt_com_cam_m`` (centres of mass in the camera frame) and ``gt_mask_object``.

The scene is a pure function of ``--seed``: the same seed gives the same file
(up to zlib's compression of the same bytes). Needs the ``sim`` extra::

    pip install 'geosuction[sim]'
    python examples/make_example_scene.py            # writes examples/data/cartons_848x480.npz
    geosuction score examples/data/cartons_848x480.npz
"""

from __future__ import annotations

import argparse
from pathlib import Path

from geosuction import write_frame
from geosuction.synth import compose_scene, d455_intrinsics, render_scene

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "data" / "cartons_848x480.npz"


def make(seed: int = 3) -> tuple:
    """The example frame and its ground-truth arrays for ``seed``."""
    scene = compose_scene(
        4, 1, levels=(1, 2, 3, 2), intrinsics=d455_intrinsics(848, 480),
        camera_height_m=0.65, max_overlap=0.0, spread=0.8, rng=seed,
    )
    frame, truth = render_scene(scene, rng=seed)
    extra = {
        "gt_instance": truth["instance"],
        "gt_kinds": truth["kinds"],
        "gt_levels": truth["levels"],
        "gt_mass_kg": truth["mass_kg"],
        "gt_com_cam_m": truth["com_cam_m"],
        "gt_mask_object": truth["mask_object"],
    }
    return frame, extra


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=3, help="scene seed (default 3)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .npz")
    args = parser.parse_args()
    frame, extra = make(args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_frame(args.out, frame, extra=extra)
    kinds = ", ".join(f"{k}(L{lv})" if lv else k for k, lv in zip(extra["gt_kinds"], extra["gt_levels"]))
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB): {kinds}; "
          f"{frame.n_objects} carton masks, {100 * frame.valid.mean():.1f}% valid depth")


if __name__ == "__main__":
    main()
