"""Export grasps in SuctionNet-1Billion's result layout, so peers can score them with its toolkit.

SuctionNet's evaluation (``suctionnetAPI``, ``SuctionNetEval.eval_scene``)
reads one file per view::

    <dump_dir>/<split>/scene_%04d/<camera>/suction/%04d.npz

loaded by ``SuctionGroup().from_npy``, which takes the array under the npz key
``arr_0`` (what ``np.savez(path, array)`` writes). The array is float32
``(N, 7)``, one suction per row: ``[score, direction (3), translation (3)]``
(an optional 8th column, object id, is not used by the evaluation).

- ``translation`` is the suction point in the **camera frame, metres**.
- ``direction`` is a unit vector in the camera frame. SuctionNet places the
  gripper body along **+direction** from the point (its collision check keeps
  scene points with positive coordinate along it) and its analytic baseline
  uses surface normals oriented toward the camera; so the default here,
  ``direction="outward"``, writes **minus** geosuction's ``grasp.approach``
  (which points the way the cup travels, into the surface).
  ``direction="approach"`` writes ``grasp.approach`` itself.
- ``score`` is geosuction's footprint-averaged score in [0, 1].

Rows are every ranked candidate of every object (best first per object), so
top-k metrics see more than one grasp per object.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

__all__ = ["DIRECTIONS", "export_suctionnet", "suction_array", "suctionnet_path", "write_suctionnet_view"]

DIRECTIONS = ("outward", "approach")


def suction_array(result, *, direction: str = "outward", candidates: bool = True) -> np.ndarray:
    """(N, 7) float32 ``[score, direction(3), point(3)]`` of a :class:`geosuction.FrameResult`.

    Parameters
    ----------
    result : geosuction.FrameResult
    direction : {"outward", "approach"}
        ``"outward"`` = ``-grasp.approach`` (SuctionNet's convention, default).
    candidates : bool
        All ranked candidates (default) or only each object's selected grasp.
    """
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    sign = -1.0 if direction == "outward" else 1.0
    rows = []
    for obj in result.objects:
        grasps = list(obj.candidates) if candidates and obj.candidates else (
            [obj.grasp] if obj.grasp is not None else [])
        for g in grasps:
            a = np.asarray(g.approach, dtype=np.float64)
            a = sign * a / np.linalg.norm(a)
            rows.append([float(g.score), *a.tolist(), *np.asarray(g.point_m, dtype=np.float64).tolist()])
    return np.asarray(rows, dtype=np.float32).reshape(-1, 7)


def suctionnet_path(dump_dir: str | os.PathLike, scene_id: int, view_id: int, *,
                    camera: str = "realsense", split: str = "test_seen") -> Path:
    """``<dump_dir>/<split>/scene_%04d/<camera>/suction/%04d.npz``."""
    for name, value in (("scene_id", scene_id), ("view_id", view_id)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    if not camera or "/" in camera:
        raise ValueError(f"camera must be a plain name such as 'realsense', got {camera!r}")
    if not split or "/" in split:
        raise ValueError(f"split must be a plain name such as 'test_seen', got {split!r}")
    return Path(dump_dir) / split / f"scene_{int(scene_id):04d}" / camera / "suction" / f"{int(view_id):04d}.npz"


def write_suctionnet_view(dump_dir: str | os.PathLike, scene_id: int, view_id: int, array: np.ndarray, *,
                          camera: str = "realsense", split: str = "test_seen") -> Path:
    """Write one view's ``(N, 7)`` array atomically (key ``arr_0``); creates the folders."""
    from ..io import write_bytes

    arr = np.asarray(array, dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] not in (7, 8):
        raise ValueError(f"array must have shape (N, 7) or (N, 8), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("array must be finite")
    path = suctionnet_path(dump_dir, scene_id, view_id, camera=camera, split=split)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, arr)
    return write_bytes(path, buf.getvalue())


def export_suctionnet(frames, out: str | os.PathLike, *, method: str = "sobel", scene_id: int = 0,
                      first_view: int = 0, camera: str = "realsense", split: str = "test_seen",
                      direction: str = "outward", candidates: bool = True, on_view=None) -> list[dict]:
    """Score saved frames and write them as consecutive views of one SuctionNet scene.

    Parameters
    ----------
    frames : sequence of paths
        ``.npz`` frames (:func:`geosuction.read_frame`); frame ``k`` becomes view ``first_view + k``.
    out : path
        The dump directory.
    method : {"knn", "sobel", "ransac"}
        Scored with the default parameters and ``rng=0``.
    direction, candidates : see :func:`suction_array`
    on_view : callable(dict), optional
        Called after each view is written (for progress lines).

    Returns
    -------
    list of dict, one per view: ``frame``, ``view``, ``rows``, ``path``, ``objects``, ``grasps``.
    Raises ``ValueError`` (naming the file) on a bad frame, after the views before it were written.
    """
    from ..io import read_frame
    from ..pipeline import score_frame

    summary = []
    for k, path in enumerate(frames):
        result = score_frame(read_frame(path), method=method, rng=0)
        arr = suction_array(result, direction=direction, candidates=candidates)
        view = first_view + k
        p = write_suctionnet_view(out, scene_id, view, arr, camera=camera, split=split)
        summary.append({"frame": str(path), "view": view, "rows": int(arr.shape[0]), "path": str(p),
                        "objects": len(result.objects), "grasps": result.n_grasps})
        if on_view is not None:
            on_view(summary[-1])
    return summary
