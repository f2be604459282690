"""Score a frame from Python and print each object's grasp and its retries.

Loads the shipped synthetic carton scene (or the ``.npz`` given on the command
line), scores it with all three methods, prints the grasp per object and the
ranked alternatives a robot would try after a failed pick, and writes one
overlay PNG per method next to this script.

    python examples/score_frame.py [frame.npz]
"""

import sys
from pathlib import Path

import numpy as np

import geosuction as gs
from geosuction.overlay import draw_overlay

HERE = Path(__file__).parent


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "data" / "cartons_848x480.npz"
    frame = gs.read_frame(path)
    params = gs.ScoringParams()  # 15 mm cup, see docs/methods.md for every default
    for method in sorted(gs.METHODS):
        result = gs.score_frame(frame, params, method=method, rng=0)
        print(f"{method}: approach {np.round(result.approach, 3)} ({result.approach_source}), "
              f"{result.timings_ms['total']:.1f} ms")
        for obj in result.objects:
            if obj.grasp is None:
                print(f"  object {obj.index}: no grasp ({obj.reason})")
                continue
            g = obj.grasp
            retries = ", ".join(f"{c.score:.2f}@{c.pixel_uv}" for c in obj.candidates[1:])
            print(f"  object {obj.index} ({obj.label}): pixel {g.pixel_uv} "
                  f"point {np.round(g.point_m * 1e3, 1)} mm score {g.score:.2f}"
                  f"{' (fallback)' if g.fallback else ''}; retries: {retries or '-'}")
        out = HERE / f"overlay_{path.stem}_{method}.png"
        gs.write_png(out, draw_overlay(frame, result))
        print(f"  wrote {out}")


if __name__ == "__main__":
    main()
