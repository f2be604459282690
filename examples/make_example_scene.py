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

The scene is a pure function of ``--seed``, and so is the file: the same seed
writes the same bytes (the zip members carry a fixed date, and the float
poses and ground truth are rounded to 1e-12, so last-bit differences between
numpy builds or a refactored but equivalent formula do not change them).
``--check`` regenerates in memory and says which members differ from the file
on disk (exit 1) instead of writing. Needs the ``sim`` extra::

    pip install 'geosuction[sim]'
    python examples/make_example_scene.py            # writes examples/data/cartons_848x480.npz
    python examples/make_example_scene.py --check    # is the shipped file what this code makes?
    geosuction score examples/data/cartons_848x480.npz
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from geosuction import write_frame
from geosuction.synth import compose_scene, d455_intrinsics, render_scene

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "data" / "cartons_848x480.npz"

#: Decimals kept in the float poses and ground truth (metres, kilograms): far below
#: any physical meaning, far above float64's last bit.
DECIMALS = 12


def _stable(a):
    """Float arrays rounded to :data:`DECIMALS` (others unchanged): the same bytes from
    every numpy build that computes the same values to within a few ulps."""
    a = np.asarray(a)
    return np.round(a, DECIMALS) + 0.0 if a.dtype.kind == "f" else a  # + 0.0: no -0.0


def make(seed: int = 3) -> tuple:
    """The example frame and its ground-truth arrays for ``seed``."""
    scene = compose_scene(
        4, 1, levels=(1, 2, 3, 2), intrinsics=d455_intrinsics(848, 480),
        camera_height_m=0.65, max_overlap=0.0, spread=0.8, rng=seed,
    )
    frame, truth = render_scene(scene, rng=seed)
    if frame.cam2base is not None:
        frame = frame.replace(cam2base=_stable(frame.cam2base))
    extra = {
        "gt_instance": truth["instance"],
        "gt_kinds": truth["kinds"],
        "gt_levels": truth["levels"],
        "gt_mass_kg": _stable(truth["mass_kg"]),
        "gt_com_cam_m": _stable(truth["com_cam_m"]),
        "gt_mask_object": truth["mask_object"],
    }
    return frame, extra


def check(out: Path, seed: int) -> int:
    """0 when ``out`` holds exactly what :func:`make` writes for ``seed``, else 1 (the
    differing members and their largest difference are printed)."""
    frame, extra = make(seed)
    with tempfile.TemporaryDirectory() as tmp:
        fresh = write_frame(Path(tmp) / out.name, frame, extra=extra)
        if out.is_file() and fresh.read_bytes() == out.read_bytes():
            print(f"{out}: identical to a fresh render (seed {seed})")
            return 0
        if not out.is_file():
            print(f"{out}: missing")
            return 1
        with np.load(fresh) as a, np.load(out) as b:
            for key in sorted(set(a.files) | set(b.files)):
                if key not in a.files or key not in b.files:
                    print(f"  {key}: only in {'the file' if key in b.files else 'the render'}")
                elif a[key].shape != b[key].shape or a[key].dtype != b[key].dtype:
                    print(f"  {key}: {b[key].dtype}{b[key].shape} on disk, "
                          f"{a[key].dtype}{a[key].shape} rendered")
                elif not np.array_equal(a[key], b[key]):
                    diff = (np.abs(a[key].astype(float) - b[key].astype(float)).max()
                            if a[key].dtype.kind in "fiub" else "-")
                    print(f"  {key}: differs (largest difference {diff})")
    print(f"{out}: differs from a fresh render (seed {seed})")
    return 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=3, help="scene seed (default 3)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .npz")
    parser.add_argument("--check", action="store_true",
                        help="compare with --out instead of writing it (exit 1 if it differs)")
    args = parser.parse_args()
    if args.check:
        sys.exit(check(args.out, args.seed))
    frame, extra = make(args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_frame(args.out, frame, extra=extra)
    kinds = ", ".join(f"{k}(L{lv})" if lv else k for k, lv in zip(extra["gt_kinds"], extra["gt_levels"]))
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB): {kinds}; "
          f"{frame.n_objects} carton masks, {100 * frame.valid.mean():.1f}% valid depth")


if __name__ == "__main__":
    main()
