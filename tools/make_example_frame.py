"""Make the small analytic example frame shipped in ``examples/data/``.

A conveyor plane 0.70 m below a top-down 848x480 camera (D455-like
intrinsics) carrying three boxes (one tilted 25 degrees), a tilted slab, a
lying cylinder and a sphere, with 0.5 mm Gaussian depth noise and one
instance mask per object. Deterministic (seed 7).

    python -m tools.make_example_frame               # from the checkout root; writes examples/data/boxes_on_plane.npz
    geosuction score examples/data/boxes_on_plane.npz --overlay boxes.png
"""

from pathlib import Path

import numpy as np

from geosuction import Intrinsics, write_frame
from tools.analytic import Box, Cylinder, Plane, Sphere, make_frame, rotation_matrix

OUT = Path(__file__).resolve().parents[1] / "examples" / "data" / "boxes_on_plane.npz"


def main() -> None:
    K = Intrinsics(fx=428.0, fy=428.0, cx=424.0, cy=240.0, width=848, height=480)
    belt_z = 0.70
    prims = [
        Plane((0.0, 0.0, -1.0), belt_z),  # the conveyor: z = 0.70 m
        Box((-0.15, -0.06, belt_z - 0.04), (0.09, 0.06, 0.08)),
        Box((0.02, -0.07, belt_z - 0.03), (0.07, 0.05, 0.06),
            rotation_matrix((0, 1, 0), np.radians(25))),
        Box((0.16, 0.05, belt_z - 0.005), (0.12, 0.08, 0.01),
            rotation_matrix((1, 0, 0), np.radians(12))),
        Cylinder((-0.08, 0.09, belt_z - 0.035), 0.035, 0.16, rotation_matrix((0, 1, 0), np.pi / 2)),
        Sphere((0.09, -0.02 + 0.11, belt_z - 0.03), 0.03),
        Box((0.20, -0.10, belt_z - 0.05), (0.05, 0.05, 0.10)),
    ]
    labels = ["box", "tilted box", "slab", "cylinder", "sphere", "tall box"]
    frame = make_frame(prims, K, noise_m=0.0005, rng=7, labels=labels)
    frame = frame.replace(meta={"source": "examples/make_example_frame.py", "seed": 7})
    OUT.parent.mkdir(parents=True, exist_ok=True)
    write_frame(OUT, frame)
    print(f"wrote {OUT} ({OUT.stat().st_size / 1e3:.0f} kB, {frame.n_objects} objects)")


if __name__ == "__main__":
    main()
