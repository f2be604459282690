"""Seeded analytic scenes for the benchmarks (public API only).

Boxes and slabs on a slightly tilted table, ray-cast by
:func:`tools.analytic.make_frame` with Gaussian axial depth noise, seen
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
from tools.analytic import Box, Plane, make_frame, rotation_matrix

#: (width, height) -> focal length in pixels (D455-like, ~87 deg horizontal FOV; the
#: 12 MP camera has the same field of view, so the same scene is ~10x the pixels).
FOCAL_PX = {(1280, 720): 645.0, (848, 480): 427.3, (4000, 3000): 645.0 * 4000 / 1280}
RESOLUTIONS = [(848, 480), (1280, 720)]
#: The end-to-end sizes of issue 11.
E2E_RESOLUTIONS = [(848, 480), (1280, 720), (4000, 3000)]
E2E_OBJECTS = [1, 8, 32]
TABLE_Z_M = 0.70
NOISE_M = 0.0005


def camera(width: int, height: int) -> Intrinsics:
    f = FOCAL_PX[(width, height)]
    return Intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def _table() -> Plane:
    n = rotation_matrix((1, 0, 0), math.radians(5.0)) @ np.array([0.0, 0.0, -1.0])
    return Plane(tuple(n), TABLE_Z_M)


def _boxes(K: Intrinsics, n_objects: int, target_px: int, rng: np.random.Generator) -> list[Box]:
    """The boxes of :func:`box_scene`: one per cell of a grid over the central image,
    drawn from ``rng`` in a fixed order (both renderers get the same boxes)."""
    width, height, f = K.width, K.height, K.fx
    cols = int(math.ceil(math.sqrt(n_objects * width / height)))
    rows = int(math.ceil(n_objects / cols))
    boxes = []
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
        boxes.append(Box(centre, (sx, sy, height_m), R))
    return boxes


@functools.lru_cache(maxsize=32)
def box_scene(width: int, height: int, n_objects: int, target_px: int, seed: int = 0) -> Frame:
    """``n_objects`` boxes of about ``target_px`` mask pixels each, seeded layout.

    Boxes sit in the cells of a grid over the central part of the image,
    with random yaw (0-90 deg), tilt (0-12 deg), aspect (1-1.6) and height
    (2-6 cm).
    """
    K = camera(width, height)
    prims = [_table()] + _boxes(K, n_objects, target_px, np.random.default_rng(seed))
    return make_frame(prims, K, noise_m=NOISE_M, rng=seed)


def scene_object_px(width: int, height: int, n_objects: int, base_px: int = 14000) -> int:
    """Mask pixels per box: a box of ~``base_px`` pixels at 1280x720 seen by the same-FOV
    camera at this resolution, shrunk so that ``n_objects`` boxes stay apart."""
    scale = (FOCAL_PX[(width, height)] / FOCAL_PX[(1280, 720)]) ** 2
    cell = 0.64 * width * height / n_objects
    return int(min(base_px * scale, 0.35 * cell))


@functools.lru_cache(maxsize=16)
def box_scene_fast(width: int, height: int, n_objects: int, target_px: int,
                   seed: int = 0) -> Frame:
    """:func:`box_scene`, ray-cast only inside each box's projected bounding box.

    The same primitives and the same per-ray intersections as ``box_scene``
    (``analytic.Box.intersect`` on the rays of the box's image rectangle), so
    12 MP scenes render in seconds instead of a minute.
    """
    from tools.analytic import rays

    rng = np.random.default_rng(seed)
    K = camera(width, height)
    f = K.fx
    d = rays(K)
    table = _table()
    depth = table.intersect(d)
    ids = np.where(np.isfinite(depth), 0, -1).astype(np.int32)
    for i, box in enumerate(_boxes(K, n_objects, target_px, rng)):
        centre, R = box.center, box.R
        corners = np.array([[a, b, e] for a in (-0.5, 0.5) for b in (-0.5, 0.5)
                            for e in (-0.5, 0.5)]) * np.array(box.size) @ R.T + np.array(centre)
        uu = corners[:, 0] / corners[:, 2] * f + K.cx
        vv = corners[:, 1] / corners[:, 2] * f + K.cy
        c0, c1 = max(int(uu.min()) - 2, 0), min(int(uu.max()) + 3, width)
        r0, r1 = max(int(vv.min()) - 2, 0), min(int(vv.max()) + 3, height)
        t = box.intersect(d[r0:r1, c0:c1])
        sub_d, sub_i = depth[r0:r1, c0:c1], ids[r0:r1, c0:c1]
        closer = t < sub_d
        sub_d[closer] = t[closer]
        sub_i[closer] = i + 1
    del d
    hit = np.isfinite(depth)
    depth = np.where(hit, depth, 0.0).astype(np.float32)
    noise = rng.normal(0.0, NOISE_M, depth.shape).astype(np.float32)
    depth += np.where(hit, noise, np.float32(0.0))
    del noise
    masks = np.stack([ids == i + 1 for i in range(n_objects)])
    grey = (np.clip(1.2 - (depth - 0.6) * 2.0, 0.2, 1.0) * 200).astype(np.uint8)
    rgb = np.repeat(grey[..., None], 3, axis=2)
    return Frame(rgb, depth, K, masks=masks)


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
