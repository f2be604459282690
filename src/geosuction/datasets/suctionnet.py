"""SuctionNet-1Billion result files that its evaluator reads and scores fairly.

What ``suctionnetAPI`` (graspnet/suctionnetAPI) does with a dump, and what this
module writes for it:

- **Files.** ``SuctionNetEval.eval_scene(scene_id, split, dump_folder)`` reads,
  for ``ann_id in range(256)``, ``<dump>/<split>/scene_%04d/<camera>/suction/%04d.npz``
  through ``SuctionGroup.from_npy``, i.e. ``np.load(path)['arr_0']`` (what
  ``np.savez(path, array)`` writes). Every one of the 256 views must exist.
  ``parallel_eval_scenes`` picks the split folder from the scene id: 100-129
  ``test_seen``, 130-159 ``test_similar``, 160 and above ``test_novel``, below
  100 ``train`` (:func:`split_for_scene`). The camera is ``kinect`` or
  ``realsense`` (``SuctionNet.__init__`` asserts it).
- **Rows.** float32 ``(N, 7)``: ``[score, direction (3), point (3)]``, camera
  frame, metres; ``Suction.direction`` is columns 1-3 and
  ``Suction.translation`` columns 4-6 (the README lists point before direction;
  the code, which is what runs, reads direction first).
- **Direction sign.** Out of the surface, towards the gripper:
  ``eval_utils.get_smoothness_score`` rotates the object into a frame whose z is
  the direction and fails a suction when object points lie more than 5 mm
  along +z inside the cup; ``collision_detection`` puts the gripper body along
  +direction (1-10 cm). So the direction is ``-grasp.approach`` (geosuction's
  approach points the way the cup travels, into the surface), per grasp.
  A direction exactly along the camera z axis makes both functions divide by
  zero (their second axis is ``(d_y, -d_x, 0)`` normalised), so such a
  direction is tilted by 1e-5 rad.
- **NMS and top-k.** ``eval_utils.eval_suction`` first calls
  ``suction_group.nms(0.02, 181/180*pi)``: suctions within 2 cm of a better one
  are dropped whatever their direction. It then assigns each suction to the
  object with the nearest model point, keeps each object's best 10, and ranks
  the whole view by score for the top-1..50 accuracy. Rows written here are
  already more than 2 cm apart (a greedy NMS in score order, so the
  evaluator's NMS drops nothing), dense over each object (its ranked
  candidates, spread over the whole cup-supported region), and in each
  object the selected grasp comes first: a later row's score is capped just
  below the row before it, so the evaluator's per-object order is ours.
- **Empty views.** A view file with no row breaks ``eval_scene``: every
  object's list is empty, the "remove empty" step leaves nothing and
  ``np.concatenate`` raises. A view with no grasp gets one score-0 row at the
  valid depth pixel nearest the centre of its largest mask (or of the image),
  pointing at the camera; the summary marks it ``placeholder``.
- **Cup.** The evaluator's seal and collision models use a 10 mm radius
  (``eval_utils.radius = 0.01``): a 20 mm cup. :func:`suctionnet_params`
  scores with that cup and the surface normal as approach.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..cloud import depth_to_points
from ..frame import Frame
from ..params import ScoringParams
from .base import format_ids
from .graspnet import CAMERAS, N_SCENES, N_VIEWS

__all__ = ["CAMERAS", "N_VIEWS", "SPLITS", "DIRECTIONS", "NMS_DISTANCE_M", "CUP_DIAMETER_M",
           "DENSE_CANDIDATES", "split_for_scene", "suctionnet_path", "suctionnet_params",
           "suction_array", "placeholder_row", "write_suctionnet_view", "export_suctionnet",
           "check_dump"]

#: The evaluator's split folders and their scene ids.
SPLITS = {"train": range(0, 100), "test_seen": range(100, 130), "test_similar": range(130, 160),
          "test_novel": range(160, 190)}
DIRECTIONS = ("outward", "approach")
#: ``eval_suction``'s NMS distance.
NMS_DISTANCE_M = 0.02
#: The evaluator's cup (radius 0.01 m in ``get_smoothness_score`` and ``collision_detection``).
CUP_DIAMETER_M = 0.02
#: Candidates scored per object for the dense export (before the 2 cm NMS).
DENSE_CANDIDATES = 100
#: A direction with less than this in x and y is tilted (the evaluator divides by it).
_MIN_XY = 1e-6
_TILT = 1e-5


def split_for_scene(scene_id: int) -> str:
    """The folder ``SuctionNetEval.parallel_eval_scenes`` reads scene ``scene_id`` from."""
    if isinstance(scene_id, bool) or not isinstance(scene_id, (int, np.integer)) \
            or not 0 <= scene_id < N_SCENES:
        raise ValueError(f"scene_id must be an integer in 0-{N_SCENES - 1}, got {scene_id!r}")
    for name, ids in SPLITS.items():
        if scene_id in ids:
            return name
    raise AssertionError("unreachable")  # the ranges cover 0-189


def _check_view(scene_id, view_id, camera, split) -> str:
    derived = split_for_scene(scene_id)
    if isinstance(view_id, bool) or not isinstance(view_id, (int, np.integer)) \
            or not 0 <= view_id < N_VIEWS:
        raise ValueError(f"view_id must be an integer in 0-{N_VIEWS - 1} (the evaluator reads "
                         f"views 0-255), got {view_id!r}")
    if camera not in CAMERAS:
        raise ValueError(f"camera must be one of {CAMERAS} (the evaluator's), got {camera!r}")
    if split is not None and split != derived:
        raise ValueError(f"split {split!r} does not hold scene {scene_id}: the evaluator reads it "
                         f"from {derived!r}")
    return derived


def suctionnet_path(dump_dir: str | os.PathLike, scene_id: int, view_id: int, *,
                    camera: str = "realsense", split: str | None = None) -> Path:
    """``<dump_dir>/<split>/scene_%04d/<camera>/suction/%04d.npz``.

    ``split`` defaults to the scene's (:func:`split_for_scene`); a different one,
    a scene outside 0-189, a view outside 0-255 or a camera other than
    ``kinect``/``realsense`` raises ``ValueError``.
    """
    split = _check_view(scene_id, view_id, camera, split)
    return (Path(dump_dir) / split / f"scene_{int(scene_id):04d}" / camera / "suction"
            / f"{int(view_id):04d}.npz")


def suctionnet_params(base: ScoringParams | None = None) -> ScoringParams:
    """``base`` (default ``ScoringParams()``) with the benchmark's 20 mm cup, the
    surface normal as approach and :data:`DENSE_CANDIDATES` candidates per object."""
    base = ScoringParams() if base is None else base
    return base.replace(cup_diameter_m=CUP_DIAMETER_M, approach="normal",
                        n_candidates=max(base.n_candidates, DENSE_CANDIDATES))


def _directions(vectors: np.ndarray) -> np.ndarray:
    """Unit rows, none exactly along the camera z axis (float64)."""
    d = np.asarray(vectors, dtype=np.float64).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    axial = np.hypot(d[:, 0], d[:, 1]) < _MIN_XY
    d[axial, 0] = _TILT
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _nms_order(points: np.ndarray, order: np.ndarray, distance_m: float) -> np.ndarray:
    """Indices of ``order`` kept by a greedy NMS (none within ``distance_m`` of an earlier one)."""
    pts = points[order].astype(np.float64)
    alive = np.ones(len(order), dtype=bool)
    keep = []
    r2 = float(distance_m) ** 2
    i = 0
    while i < len(order):
        keep.append(i)
        d2 = ((pts - pts[i]) ** 2).sum(axis=1)
        alive &= d2 > r2
        rest = np.flatnonzero(alive[i + 1:])
        if rest.size == 0:
            break
        i = i + 1 + int(rest[0])
    return order[np.asarray(keep, dtype=np.intp)]


def suction_array(result, *, direction: str = "outward", candidates: bool = True,
                  nms_m: float = NMS_DISTANCE_M) -> np.ndarray:
    """``(N, 7)`` float32 rows ``[score, direction (3), point (3)]`` of a FrameResult.

    Parameters
    ----------
    result : geosuction.FrameResult
    direction : {"outward", "approach"}
        ``"outward"``: ``-grasp.approach``, out of the surface (the evaluator's
        convention, default); ``"approach"``: ``grasp.approach``.
    candidates : bool
        Every ranked candidate of every object (default) or only the selected grasps.
    nms_m : float
        Rows are more than this far apart (metres; 0 keeps every row).

    Returns
    -------
    (N, 7) float32, best score first; N is 0 when no object has a grasp.
    Within an object the selected grasp comes first and each later row's score
    is capped just below the one before (so ranking by score keeps our order);
    alternatives that score 0 are left out (no proposal, only a false positive).
    """
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    if not (np.isfinite(nms_m) and nms_m >= 0):
        raise ValueError(f"nms_m must be a non-negative distance in metres, got {nms_m!r}")
    sign = -1.0 if direction == "outward" else 1.0
    scores, dirs, points = [], [], []
    for obj in result.objects:
        grasps = list(obj.candidates) if candidates and obj.candidates else (
            [obj.grasp] if obj.grasp is not None else [])
        prev = np.float32(np.inf)
        for k, g in enumerate(grasps):
            if k > 0 and not g.score > 0.0:
                continue  # an alternative that scores 0 is no proposal, only a false positive
            s = np.float32(min(max(float(g.score), 0.0), 1.0))
            if s >= prev:
                s = max(np.nextafter(prev, np.float32(-np.inf)), np.float32(0.0))
            prev = s
            scores.append(s)
            dirs.append(sign * np.asarray(g.approach, dtype=np.float64))
            points.append(np.asarray(g.point_m, dtype=np.float64))
    if not scores:
        return np.zeros((0, 7), dtype=np.float32)
    arr = np.concatenate([np.asarray(scores, dtype=np.float32)[:, None],
                          _directions(np.asarray(dirs)).astype(np.float32),
                          np.asarray(points, dtype=np.float32)], axis=1)
    order = np.argsort(-arr[:, 0], kind="stable")
    if nms_m > 0:
        order = _nms_order(arr[:, 4:7], order, nms_m)
    return arr[order]


def placeholder_row(frame: Frame, masks: np.ndarray | None = None) -> np.ndarray | None:
    """One score-0 row for a view with no grasp, or None when the frame has no valid depth.

    The point is the valid depth pixel nearest the centroid of the largest of
    ``masks`` (N, H, W) bool (or of the image); the direction points from it
    to the camera.
    """
    valid = frame.valid
    rows, cols = np.nonzero(valid)
    if rows.size == 0:
        return None
    h, w = frame.shape
    target = ((h - 1) / 2.0, (w - 1) / 2.0)
    if masks is not None and len(masks):
        areas = masks.reshape(len(masks), -1).sum(axis=1)
        if areas.max() > 0:
            mr, mc = np.nonzero(masks[int(np.argmax(areas))])
            target = (float(mr.mean()), float(mc.mean()))
    i = int(np.argmin((rows - target[0]) ** 2 + (cols - target[1]) ** 2))
    r, c = int(rows[i]), int(cols[i])
    pts, _ = depth_to_points(frame.depth_m[r:r + 1, c:c + 1], frame.intrinsics.crop(r, c, 1, 1))
    p = pts[0, 0].astype(np.float64)
    d = _directions(-p)[0]
    return np.concatenate([[0.0], d, p]).astype(np.float32)[None, :]


def write_suctionnet_view(dump_dir: str | os.PathLike, scene_id: int, view_id: int,
                          array: np.ndarray, *, camera: str = "realsense",
                          split: str | None = None) -> Path:
    """Write one view's rows atomically under key ``arr_0``; creates the folders.

    ``array`` must be finite float ``(N, 7)`` (or ``(N, 8)`` with an object id)
    with N >= 1 (the evaluator fails on an empty view) and unit directions.
    """
    from ..io import write_bytes

    arr = np.asarray(array, dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] not in (7, 8):
        raise ValueError(f"array must have shape (N, 7) or (N, 8), got {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError("array has no row: the evaluator's eval_scene fails on an empty view "
                         "(write a placeholder row, see placeholder_row)")
    if not np.all(np.isfinite(arr)):
        raise ValueError("array must be finite")
    norms = np.linalg.norm(arr[:, 1:4].astype(np.float64), axis=1)
    if np.abs(norms - 1.0).max() > 1e-4:
        raise ValueError(f"directions (columns 1-3) must be unit vectors, got norms "
                         f"{norms.min():.4g}-{norms.max():.4g}")
    path = suctionnet_path(dump_dir, scene_id, view_id, camera=camera, split=split)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, arr)
    return write_bytes(path, buf.getvalue())


def _as_source(frames):
    """A Source, or a list of ``(frame_id, Frame)`` pairs, from what export_suctionnet accepts."""
    from .npz import npz_source

    if isinstance(frames, (str, os.PathLike)):
        return npz_source(frames)
    if hasattr(frames, "items") and hasattr(frames, "kind"):
        return frames
    frames = list(frames)
    if frames and isinstance(frames[0], tuple):
        return [(str(fid), frame) for fid, frame in frames]
    return npz_source(frames) if frames else []


def _frames(src):
    """``(index, frame_id, Frame or None, error or None)``, lazily, a bad frame as an error."""
    if isinstance(src, list):
        for k, (fid, frame) in enumerate(src):
            yield k, fid, frame, None
        return
    if src.ids is None:
        for k, (fid, frame) in enumerate(src.items()):
            yield k, fid, frame, None
        return
    for k, fid in enumerate(src.ids):
        try:
            yield k, fid, src.load(fid), None
        except ValueError as exc:
            yield k, fid, None, str(exc).splitlines()[0]


def _where(frame: Frame, k: int, scene_id, first_view, camera) -> tuple[int, str, int]:
    """(scene, camera, view): a GraspNet frame's own, else the given scene, consecutive views."""
    meta = frame.meta
    if meta.get("dataset") == "graspnet":
        s, c, v = int(meta["scene_id"]), str(meta["camera"]), int(meta["view"])
        if scene_id is not None and scene_id != s:
            raise ValueError(f"frame is scene {s}, not scene_id={scene_id}")
        if camera is not None and camera != c:
            raise ValueError(f"frame is from the {c!r} camera, not {camera!r}")
        return s, c, v
    if scene_id is None:
        raise ValueError("frame is not from a GraspNet scene: give scene_id (and first_view)")
    return int(scene_id), camera or "realsense", int(first_view) + k


def export_suctionnet(frames, out: str | os.PathLike, *, params: ScoringParams | None = None,
                      method: str = "sobel", scene_id: int | None = None, first_view: int = 0,
                      camera: str | None = None, split: str | None = None,
                      direction: str = "outward", candidates: bool = True,
                      nms_m: float = NMS_DISTANCE_M, rng: Any = 0,
                      on_view: Callable[[dict], None] | None = None) -> list[dict]:
    """Score frames and write one SuctionNet view file per frame.

    Parameters
    ----------
    frames : Source, path/glob, paths, or (frame_id, Frame) pairs
        GraspNet frames (:func:`geosuction.datasets.open_source`) go to their own
        scene, camera and view. Other frames become views ``first_view``,
        ``first_view + 1``, ... (by position in the source, so a skipped frame
        leaves its view out) of scene ``scene_id``.
    out : path
        The dump directory.
    params : ScoringParams, optional
        Default :func:`suctionnet_params` (20 mm cup, normal approach, dense candidates).
    method : str
        A registered method (:data:`geosuction.methods.METHODS`).
    scene_id, first_view, camera, split :
        Where non-GraspNet frames go (``camera`` default ``realsense``); for
        GraspNet frames a value that disagrees with the frame is an error for it.
        ``split`` defaults to the scene's and must agree with it.
    direction, candidates, nms_m : see :func:`suction_array`
    rng : seed
        Seeds every frame on its own (a view's rows do not depend on the others).
    on_view : callable(dict), optional
        Called after each frame (for progress lines).

    Returns
    -------
    list of dict, one per frame: ``frame``, ``scene``, ``camera``, ``view``,
    ``split``, ``path``, ``rows``, ``objects``, ``grasps``, ``placeholder``, and
    ``error`` (one line) for a frame that was skipped. Misuse that would fail
    every frame (bad ``direction``, ``split``, ``method``, a non-GraspNet
    source without ``scene_id``) raises ``ValueError`` before any is read.
    """
    from ..pipeline import METHODS, score_frame

    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {tuple(SPLITS)}, got {split!r}")
    if camera is not None and camera not in CAMERAS:
        raise ValueError(f"camera must be one of {CAMERAS} (the evaluator's), got {camera!r}")
    src = _as_source(frames)
    if scene_id is not None:
        _check_view(scene_id, first_view, camera or "realsense", split)
    elif getattr(src, "kind", "graspnet") != "graspnet":
        raise ValueError(f"{src.uri}: frames that are not GraspNet views need scene_id (0-189)")
    params = suctionnet_params() if params is None else params
    summary: list[dict] = []
    for k, fid, frame, error in _frames(src):
        entry: dict[str, Any] = {"frame": fid}
        try:
            if error is not None:
                raise ValueError(error)
            s, c, v = _where(frame, k, scene_id, first_view, camera)
            entry.update(scene=s, camera=c, view=v, split=_check_view(s, v, c, split))
            result = score_frame(frame, params, method=method, rng=rng)
            arr = suction_array(result, direction=direction, candidates=candidates, nms_m=nms_m)
            placeholder = arr.shape[0] == 0
            if placeholder:
                arr = placeholder_row(frame, result.masks)
                if arr is None:
                    raise ValueError("no valid depth pixel for even a placeholder row")
            path = write_suctionnet_view(out, s, v, arr, camera=c, split=split)
            entry.update(path=str(path), rows=int(arr.shape[0]), objects=len(result.objects),
                         grasps=result.n_grasps, placeholder=placeholder)
        except ValueError as exc:
            entry["error"] = str(exc).splitlines()[0]
        summary.append(entry)
        if on_view is not None:
            on_view(entry)
    return summary


def check_dump(dump_dir: str | os.PathLike, scene_ids: Iterable[int], camera: str) -> list[str]:
    """What ``SuctionNetEval.eval_scene`` would trip on, one line per scene (empty: none).

    Reads the dump as the evaluator does: for each scene its split folder, for
    views 0-255 ``np.load(path)['arr_0']``; each must be float (N, 7) or (N, 8)
    with N >= 1, finite, with unit directions.
    """
    if camera not in CAMERAS:
        raise ValueError(f"camera must be one of {CAMERAS} (the evaluator's), got {camera!r}")
    problems = []
    for s in sorted(set(int(x) for x in scene_ids)):
        missing, bad = [], []
        for v in range(N_VIEWS):
            path = suctionnet_path(dump_dir, s, v, camera=camera)
            if not path.is_file():
                missing.append(v)
                continue
            try:
                with np.load(path) as data:
                    arr = data["arr_0"]
            except (ValueError, OSError, KeyError) as exc:
                bad.append(f"view {v}: {str(exc).splitlines()[0]}")
                continue
            if arr.ndim != 2 or arr.shape[1] not in (7, 8) or arr.shape[0] == 0:
                bad.append(f"view {v}: shape {arr.shape}")
            elif not np.all(np.isfinite(arr)) or np.abs(
                    np.linalg.norm(arr[:, 1:4].astype(np.float64), axis=1) - 1).max() > 1e-3:
                bad.append(f"view {v}: non-finite rows or non-unit directions")
        where = f"{split_for_scene(s)}/scene_{s:04d}/{camera}"
        if missing:
            problems.append(f"{where}: views {format_ids(missing)} missing "
                            f"(eval_scene reads all of 0-{N_VIEWS - 1})")
        problems.extend(f"{where}: {b}" for b in bad)
    return problems
