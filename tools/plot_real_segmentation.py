"""Draw the offline segmentation of real frames against their ground-truth masks.

Each frame is segmented without its masks as the scorer segments it
(:func:`geosuction.scene.segment_frame`: the frame's ``cam2base`` and background depth
when it has them, the rims trimmed; seed 0) and drawn as one tile: the RGB,
darkened where the sensor gave no depth; each segment filled in its own colour
(outlined in red when most of it lies off every ground-truth mask); the ground-truth
masks outlined in yellow. A frame without masks shows its segments only. The tiles
go into one PNG, ``--columns`` to a row, each ``--tile-width`` pixels wide.

    python -m tools.plot_real_segmentation ../shared/realdata/apc2016_shelf_*.npz \\
        --out docs/img/segmentation_real_shelf.png          # from the checkout root

Progress goes to stderr, one line per frame (its segments, and how many of its
ground-truth objects have a segment mostly on them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from geosuction import depth_to_points, read_frame
from geosuction.io import write_png
from geosuction.scene import segment_frame

TILE_W = 480
YELLOW = (255, 230, 0)
RED = (255, 40, 40)


def tile(path: Path, width: int = TILE_W) -> tuple[np.ndarray, str]:
    """One frame's tile (uint8 RGB, ``width`` wide) and its progress line."""
    frame = read_frame(path)
    _, valid = depth_to_points(frame.depth_m, frame.intrinsics)
    masks, _, _, _ = segment_frame(frame, rng=0)  # as the scorer gets them
    img = frame.rgb.copy()
    img[~valid] = (img[~valid] * 0.35).astype(np.uint8)
    colours = np.random.default_rng(3).integers(70, 256, (max(len(masks), 1), 3))
    truth = frame.masks if frame.masks is not None else np.zeros((0, *valid.shape), bool)
    union = truth.any(axis=0) if len(truth) else np.zeros(valid.shape, bool)
    off = []
    for i, m in enumerate(masks):
        img[m] = (0.45 * img[m] + 0.55 * colours[i]).astype(np.uint8)
        off.append(len(truth) > 0 and (m & union).sum() <= 0.5 * m.sum())
    scale = width / img.shape[1]
    img = cv2.resize(img, (width, round(img.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    small = [cv2.resize(m.astype(np.uint8), img.shape[1::-1], interpolation=cv2.INTER_NEAREST)
             for m in masks]
    for m, is_off in zip(small, off):
        if is_off:
            contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, contours, -1, RED, 2)
    for t in truth:
        t8 = cv2.resize(t.astype(np.uint8), img.shape[1::-1], interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(t8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, contours, -1, YELLOW, 1)
    found = sum(any((m & t).sum() > 0.5 * m.sum() for m in masks) for t in truth)
    label = f"{path.stem}: {len(masks)} segments" + (
        f", {found}/{len(truth)} objects found, {sum(off)} off" if len(truth) else "")
    cv2.rectangle(img, (0, 0), (width, 18), (0, 0, 0), -1)
    cv2.putText(img, label, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42 * min(1.0, width / TILE_W),
                (255, 255, 255), 1,
                cv2.LINE_AA)
    return img, label


def grid(tiles: list[np.ndarray], columns: int) -> np.ndarray:
    """The tiles in rows of ``columns``, padded black to one height per row."""
    h = max(t.shape[0] for t in tiles)
    padded = [np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    while len(padded) % columns:
        padded.append(np.zeros_like(padded[0]))
    rows = [np.hstack(padded[i:i + columns]) for i in range(0, len(padded), columns)]
    return np.vstack(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("frames", nargs="+", type=Path, help="frame .npz files")
    parser.add_argument("--out", required=True, type=Path, help="the PNG to write")
    parser.add_argument("--columns", type=int, default=3, help="tiles per row (default 3)")
    parser.add_argument("--tile-width", type=int, default=TILE_W,
                        help=f"each tile's width in pixels (default {TILE_W})")
    args = parser.parse_args(argv)
    if args.columns < 1:
        parser.error("--columns must be at least 1")
    if args.tile_width < 64:
        parser.error("--tile-width must be at least 64")
    tiles = []
    for i, path in enumerate(args.frames, 1):
        try:
            img, label = tile(path, args.tile_width)
        except (ValueError, OSError) as exc:
            print(f"[{i}/{len(args.frames)}] skipped {path}: {exc}", file=sys.stderr)
            continue
        tiles.append(img)
        print(f"[{i}/{len(args.frames)}] {label}", file=sys.stderr)
    if not tiles:
        print("no frame could be drawn", file=sys.stderr)
        return 2
    write_png(args.out, grid(tiles, args.columns))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
