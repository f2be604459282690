"""Seeded analytic scenes for the benchmarks (public API only).

Boxes and slabs on a slightly tilted table, ray-cast by
:func:`geosuction.analytic.make_frame` with Gaussian axial depth noise, seen
by a RealSense-D455-like camera at 1280x720 or 848x480. Object sizes are
chosen so that each box's mask has about ``target_px`` pixels; the actual
counts are reported by the benchmarks.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path

import numpy as np

from geosuction import Frame, Intrinsics, read_frame
from geosuction.analytic import Box, Plane, make_frame, rotation_matrix

#: (width, height) -> focal length in pixels (D455-like, ~87 deg horizontal FOV).
FOCAL_PX = {(1280, 720): 645.0, (848, 480): 427.3}
RESOLUTIONS = [(848, 480), (1280, 720)]
TABLE_Z_M = 0.70
NOISE_M = 0.0005


def camera(width: int, height: int) -> Intrinsics:
    f = FOCAL_PX[(width, height)]
    return Intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def _table() -> Plane:
    n = rotation_matrix((1, 0, 0), math.radians(5.0)) @ np.array([0.0, 0.0, -1.0])
    return Plane(tuple(n), TABLE_Z_M)


@functools.lru_cache(maxsize=32)
def box_scene(width: int, height: int, n_objects: int, target_px: int, seed: int = 0) -> Frame:
    """``n_objects`` boxes of about ``target_px`` mask pixels each, seeded layout.

    Boxes sit in the cells of a grid over the central part of the image,
    with random yaw (0-90 deg), tilt (0-12 deg), aspect (1-1.6) and height
    (2-6 cm).
    """
    rng = np.random.default_rng(seed)
    K = camera(width, height)
    f = K.fx
    cols = int(math.ceil(math.sqrt(n_objects * width / height)))
    rows = int(math.ceil(n_objects / cols))
    prims = [_table()]
    for i in range(n_objects):
        height_m = rng.uniform(0.02, 0.06)
        z_top = TABLE_Z_M - height_m
        aspect = rng.uniform(1.0, 1.6)
        sx = math.sqrt(target_px * aspect) * z_top / f
        sy = sx / aspect
        r, c = divmod(i, cols)
        u = (c + 0.5) / cols * width * 0.8 + 0.1 * width
        v = (r + 0.5) / rows * height * 0.8 + 0.1 * height
        zc = TABLE_Z_M - height_m / 2
        centre = ((u - K.cx) / f * zc, (v - K.cy) / f * zc, zc)
        R = rotation_matrix((0, 0, 1), rng.uniform(0, math.pi / 2)) @ rotation_matrix(
            (1, 0, 0), math.radians(rng.uniform(0, 12)))
        prims.append(Box(centre, (sx, sy, height_m), R))
    return make_frame(prims, K, noise_m=NOISE_M, rng=seed)


def realdata_dir() -> Path | None:
    """``$GEOSUCTION_REALDATA`` or ``../shared/realdata`` beside the checkout."""
    root = Path(__file__).resolve().parents[1]
    env = os.environ.get("GEOSUCTION_REALDATA")
    candidates = ([Path(env)] if env else []) + [root.parent / "shared" / "realdata",
                                                  root.parent.parent / "shared" / "realdata"]
    for c in candidates:
        if c.is_dir() and any(c.glob("*.npz")):
            return c
    return None


def realdata_files() -> list[Path]:
    d = realdata_dir()
    return sorted(d.glob("*.npz")) if d else []


REALDATA_REASON = ("no real frames: set GEOSUCTION_REALDATA or place ../shared/realdata "
                   "beside the checkout")

#: The issue's reference object: the ~15,700-pixel object of m2t2_real_00.
REFERENCE_FRAME = "m2t2_real_00.npz"
REFERENCE_OBJECT = 1


@functools.lru_cache(maxsize=32)
def real_frame(name: str) -> Frame:
    d = realdata_dir()
    if d is None or not (d / name).is_file():
        raise FileNotFoundError(name)
    return read_frame(d / name)


def mask_pixels(frame: Frame) -> list[int]:
    """Valid masked pixels of each object."""
    return [int((m & frame.valid).sum()) for m in frame.masks]
