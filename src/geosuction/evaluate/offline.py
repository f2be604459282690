"""Offline segmentation judged on real frames: the masks are removed, the picks checked.

``geosuction evaluate --no-masks FRAME...`` runs this. Each frame that carries
ground-truth instance masks is scored *without* them (so
:func:`geosuction.scene.segment_objects` finds the objects, inside the
workspace when one is given), and every returned grasp is matched against the
ground truth:

- **grasp inside**: a ground-truth object has a grasp inside it when the pixel
  of some returned grasp lies in its mask; the best-scoring such grasp is its
  pick.
- **passes**: that pick passes the independent seal check of
  :mod:`geosuction.evaluate.realframes` (:func:`~.realframes.check_grasp`, the
  scorer's cup) on the ground-truth mask.
- **grasps vs objects**: the number of grasps returned against the number of
  ground-truth objects (one per object is the aim).
- **confident on background**: confident grasps (not a fallback) whose pixel
  lies outside every ground-truth mask, or whose point lies within
  ``support_tol_m`` (8 mm) of the support plane. The support plane is fitted
  here, independently of the scorer, by a plain RANSAC on the valid pixels
  outside every ground-truth mask, among the planes that have the objects before
  them (:func:`ground_plane`).

Objects with fewer valid pixels than the real-frame judge needs are left out,
as ``geosuction evaluate`` leaves them out.
"""

from __future__ import annotations

import dataclasses
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..frame import Frame
from ..params import ScoringParams
from ..pipeline import score_frame
from .realframes import MIN_VALID_PIXELS, SealCheck, _back_project, check_grasp, frame_sensor

__all__ = ["OfflineFrame", "OfflineObject", "evaluate_offline", "format_offline",
           "ground_plane", "summarise_offline"]

#: A confident grasp this close to the support plane (metres) counts as on the support.
SUPPORT_TOL_M = 0.008


@dataclass(frozen=True)
class OfflineObject:
    """One ground-truth object of a frame scored without masks."""

    frame: str
    sensor: str
    object: int
    n_valid: int
    grasp_inside: bool
    passed: bool
    reason: str | None
    score: float | None
    fallback: bool | None


@dataclass(frozen=True)
class OfflineFrame:
    """One frame scored without masks: what came back and where it lies."""

    frame: str
    sensor: str
    n_gt: int
    n_segments: int
    n_grasps: int
    n_confident: int
    confident_outside_gt: int
    confident_on_support: int
    confident_background: int
    seconds: float
    objects: tuple[OfflineObject, ...]


def ground_plane(frame: Frame, exclude: np.ndarray, *, tol_m: float = 0.005,
                 n_hypotheses: int = 300, rng: Any = 0, behind_m: float = 0.01,
                 max_behind: float = 0.05) -> tuple[np.ndarray, float] | None:
    """The dominant plane of the valid pixels outside ``exclude`` that has the excluded
    objects before it: plain RANSAC + least squares.

    The support is under the objects: a plane with more than ``max_behind`` of the
    ``exclude`` pixels more than ``behind_m`` behind it (on the side away from the
    camera) is none. On two held-out shelf views the largest plane outside the masks
    runs through the shelf's front frame with 80 % of the objects' pixels behind it;
    on every other judged frame the share is at most 0.9 %.

    Independent of :mod:`geosuction.scene` on purpose (the judge shares no
    code with the scorer).

    Parameters
    ----------
    frame : Frame
    exclude : (H, W) bool
        Pixels that are not support (the ground-truth objects).
    tol_m : float
        Inlier distance, metres.
    n_hypotheses : int
    rng : seed or Generator
    behind_m, max_behind : float
        Metres; the share of the ``exclude`` pixels a support may have behind it.

    Returns
    -------
    ``(normal (3,) float64 unit, offset_m)`` with ``normal . p + offset_m = 0``,
    or None when fewer than 100 pixels are left or no hypothesis has the objects before it.
    """
    rng = np.random.default_rng(rng)
    cloud, valid = _back_project(frame.depth_m, frame.intrinsics)
    p = _sample_points(cloud, valid & ~exclude, rng)
    if p is None:
        return None
    tri = p[rng.integers(0, p.shape[0], size=(n_hypotheses, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-12
    n = n[good] / norm[good, None]
    d = -np.einsum("hi,hi->h", n, tri[good, 0])
    counts = (np.abs(p @ n.T + d) < tol_m).sum(axis=0)
    objects = _sample_points(cloud, valid & exclude, rng, max_points=5000)
    if objects is not None:
        # Signed so that the camera (the origin, at height d) is on the positive side.
        side = np.where(d < 0, -1.0, 1.0)
        behind = ((objects @ n.T + d) * side < -behind_m).mean(axis=0)
        counts = np.where(behind <= max_behind, counts, -1)
    best = int(np.argmax(counts))
    if counts[best] < 0:
        return None
    inl = np.abs(p @ n[best] + d[best]) < tol_m
    centre = p[inl].mean(axis=0)
    normal = np.linalg.svd(p[inl] - centre, full_matrices=False)[2][2]
    return normal, float(-normal @ centre)


def _sample_points(cloud: np.ndarray, ok: np.ndarray, rng: np.random.Generator,
                   max_points: int = 20000) -> np.ndarray | None:
    """(N, 3) points of ``cloud`` ((H, W, 3)) at up to ``max_points`` random pixels of
    ``ok`` ((H, W) bool), or None when it has fewer than 100."""
    rows, cols = np.nonzero(ok)
    if rows.size < 100:
        return None
    if rows.size > max_points:
        pick = rng.choice(rows.size, max_points, replace=False)
        rows, cols = rows[pick], cols[pick]
    points: np.ndarray = cloud[rows, cols]
    return points


def _on_support(frame: Frame, union: np.ndarray, confident: list[Any], tol_m: float,
                rng: int) -> list[Any] | None:
    """The ``confident`` grasps within ``tol_m`` of the support plane (:func:`ground_plane`
    outside the objects ``union``), or None when the frame has no such plane."""
    plane = ground_plane(frame, union, rng=rng)
    if plane is None:
        return None
    return [g for g in confident
            if abs(float(np.asarray(g.point_m) @ plane[0] + plane[1])) <= tol_m]


def _stem(name: str) -> str:
    return name.rsplit("/", 1)[-1].removesuffix(".npz")


def evaluate_offline(
    frames: Sequence[tuple[str, Frame]],
    *,
    method: str = "sobel",
    params: ScoringParams | None = None,
    workspace: Any = None,
    rng: int = 0,
    support_tol_m: float = SUPPORT_TOL_M,
) -> tuple[list[OfflineFrame], list[str]]:
    """Score each masked frame without its masks and judge the grasps (module docstring).

    Parameters
    ----------
    frames : sequence of (name, Frame)
        Frames without instance masks are skipped with a note.
    method : str
        Scoring method.
    params : ScoringParams, optional
        Default ``ScoringParams()``.
    workspace : geosuction.workspace.Workspace, optional
        Passed to :func:`geosuction.score_frame`.
    rng : int
        Seed of the scorer and of the plane fit.
    support_tol_m : float
        A confident grasp this close to the support plane is on the support.

    Returns
    -------
    ``(frames, notes)``: one :class:`OfflineFrame` per judged frame, and notes (frames
    skipped, and each scored frame's own: what the segmentation found, a background
    ignored and why).
    """
    params = ScoringParams() if params is None else params
    check = SealCheck.for_params(params)
    out: list[OfflineFrame] = []
    notes: list[str] = []
    for name, frame in frames:
        name = _stem(name)
        gt = frame.masks
        if gt is None or gt.shape[0] == 0:
            notes.append(f"{name}: skipped, no ground-truth instance masks")
            continue
        t = time.perf_counter()
        bare = dataclasses.replace(frame, masks=None, labels=None)
        res = score_frame(bare, params, method=method, rng=rng, workspace=workspace)
        seconds = time.perf_counter() - t
        notes.extend(f"{name}: {note}" for note in res.notes)
        valid = np.isfinite(frame.depth_m) & (frame.depth_m > 0)
        n_valid = (gt & valid[None]).sum(axis=(1, 2))
        keep = [k for k in range(gt.shape[0]) if n_valid[k] >= MIN_VALID_PIXELS]
        union = np.asarray(gt.any(axis=0), dtype=bool)
        grasps = [o.grasp for o in res.objects if o.grasp is not None]
        confident = [g for g in grasps if not g.fallback]
        outside = [g for g in confident if not union[g.pixel_uv[1], g.pixel_uv[0]]]
        on_support = _on_support(frame, union, confident, support_tol_m, rng)
        if on_support is None:
            notes.append(f"{name}: no support plane with the objects before it: no grasp "
                         "counted as on the support")
            on_support = []
        background = {id(g) for g in outside} | {id(g) for g in on_support}
        objects = []
        sensor = frame_sensor(frame, name)
        for k in keep:
            inside = [g for g in grasps if gt[k, g.pixel_uv[1], g.pixel_uv[0]]]
            if not inside:
                objects.append(OfflineObject(name, sensor, k, int(n_valid[k]), False, False,
                                             "no grasp inside", None, None))
                continue
            g = max(inside, key=lambda g: g.score)
            pick = check_grasp(frame, gt[k], np.asarray(g.point_m), np.asarray(g.approach),
                               check=check)
            objects.append(OfflineObject(name, sensor, k, int(n_valid[k]), True,
                                         bool(pick.passed), pick.reason, float(g.score),
                                         bool(g.fallback)))
        out.append(OfflineFrame(name, sensor, len(keep), len(res.objects), len(grasps),
                                len(confident), len(outside), len(on_support), len(background),
                                seconds, tuple(objects)))
    return out, notes


def _set_name(name: str) -> str:
    head, _, tail = name.rpartition("_")
    return head if head and tail.isdigit() else name


def summarise_offline(frames: Sequence[OfflineFrame]) -> list[dict[str, Any]]:
    """Per frame set (the name without its trailing ``_<n>``) and in total: the four figures.

    Returns
    -------
    list of dict, one per set and a last one with ``"set": "all"``; keys
    ``frames, objects, inside, passed, grasps, confident, background,
    outside_gt, on_support, seconds``.
    """
    groups: dict[str, list[OfflineFrame]] = defaultdict(list)
    for f in frames:
        groups[_set_name(f.frame)].append(f)
    table = []
    for key, fs in [*groups.items(), ("all", list(frames))]:
        objs = [o for f in fs for o in f.objects]
        table.append({
            "set": key, "frames": len(fs), "objects": len(objs),
            "inside": sum(o.grasp_inside for o in objs),
            "passed": sum(o.passed for o in objs),
            "grasps": sum(f.n_grasps for f in fs),
            "confident": sum(f.n_confident for f in fs),
            "background": sum(f.confident_background for f in fs),
            "outside_gt": sum(f.confident_outside_gt for f in fs),
            "on_support": sum(f.confident_on_support for f in fs),
            "seconds": round(sum(f.seconds for f in fs), 2),
        })
    return table


def format_offline(table: Sequence[dict[str, Any]]) -> str:
    """A text table of :func:`summarise_offline` (targets: inside >= 90 %, passed >= 85 %,
    background 0)."""
    head = (f"{'frame set':28s} {'frames':>6s} {'objects':>7s} {'inside':>12s} "
            f"{'passed':>12s} {'grasps':>6s} {'confident':>9s} {'background':>10s} "
            f"{'off-mask':>8s} {'on-support':>10s}")
    lines = ["without masks (offline segmentation), ground-truth objects judged", head]
    for row in table:
        n = max(row["objects"], 1)
        lines.append(
            f"{row['set']:28s} {row['frames']:6d} {row['objects']:7d} "
            f"{row['inside']:4d} ({100 * row['inside'] / n:3.0f}%) "
            f"{row['passed']:4d} ({100 * row['passed'] / n:3.0f}%) "
            f"{row['grasps']:6d} {row['confident']:9d} {row['background']:10d} "
            f"{row['outside_gt']:8d} {row['on_support']:10d}")
    lines.append("inside: a returned grasp lies in the object's mask; passed: its best such "
                 "grasp passes the seal check; background: confident grasps outside every "
                 f"mask (off-mask) or within {SUPPORT_TOL_M * 1000:.0f} mm of the support "
                 "plane (on-support); targets: inside >= 90%, passed >= 85%, background 0")
    return "\n".join(lines)
