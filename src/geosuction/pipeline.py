"""Compose the stages: frame -> masks -> clouds -> method -> tilt -> footprint -> select -> pose.

The pipeline knows no method by name: it looks the method up in
:data:`geosuction.methods.METHODS` and hands it the object's metric scales,
already converted to pixels (:class:`~geosuction.methods.base.ObjectContext`).

>>> import geosuction as gs
>>> result = gs.score_frame(gs.read_frame("frame.npz"), method="ransac")  # doctest: +SKIP
>>> [g.point_m for g in result.grasps if g is not None]  # doctest: +SKIP
"""

from __future__ import annotations

import contextvars
import os
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import cv2
import numpy as np

from . import grid, kernels, stages
from .approach import check_approach, check_support_approach
from .frame import Frame, check_masks
from .methods import METHODS
from .params import ScoringParams
from .result import FrameResult, ObjectResult
from .scene import Plane, estimate_approach, segment_frame
from .stages import object_context
from .workspace import Workspace

__all__ = [
    "METHODS",
    "estimate_approach",
    "frame_seed",
    "object_context",
    "object_rng",
    "score_frame",
    "score_object",
]


def _ms(t: float) -> float:
    return (time.perf_counter() - t) * 1e3


def object_rng(base: np.random.SeedSequence, key: tuple[int, ...]) -> np.random.Generator:
    """An object's own random stream: the frame's seed and a key from the object itself.

    Keyed by the mask's bounding box and pixel count, not by its position in
    the list, so an object scores the same alone and among others, in any order.
    """
    return np.random.default_rng(np.random.SeedSequence(base.entropy, spawn_key=tuple(key)))


def frame_seed(frame: Frame) -> int:
    """The seed ``rng=None`` stands for: a checksum of the frame's depth and masks.

    The same frame gives the same result by default; pass ``rng`` to draw
    other random streams.
    """
    seed = zlib.crc32(np.ascontiguousarray(frame.depth_m).tobytes())
    if frame.masks is not None:
        seed = zlib.crc32(np.packbits(frame.masks, axis=None).tobytes(), seed)
    return int(seed)


def _seed_sequence(rng: Any, frame: Frame | None = None) -> np.random.SeedSequence:
    if rng is None and frame is not None:
        return np.random.SeedSequence(frame_seed(frame))
    if isinstance(rng, np.random.SeedSequence):
        return rng
    if isinstance(rng, np.random.Generator):
        return np.random.SeedSequence(int(rng.integers(0, 2**63)))
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)
                       and rng >= 0):
        return np.random.SeedSequence(None if rng is None else int(rng))
    raise ValueError(f"rng must be None, a non-negative int, a SeedSequence or a Generator, "
                     f"got {rng!r}")


def _score_one(frame: Frame, mask: np.ndarray, approach: np.ndarray, params: ScoringParams,
               method: str, *, index: int, label: str | None, rng: Any,
               others: np.ndarray | None, plane: Plane | None,
               box: tuple[int, int, int, int] | None, unseen: float | None = None
               ) -> tuple[ObjectResult, tuple[int, int, np.ndarray, np.ndarray] | None]:
    """One object through :data:`geosuction.stages.STAGES`: its result and its score-map patch.

    The patch is ``(r0, c0, ok, smooth)``: the footprint-averaged scores of the
    crop's scored pixels, for the caller to write (None when no score exists).
    ``unseen``: the share of an offline segment's extent without depth
    (:func:`geosuction.scene.unseen_fractions`), None for a given mask.
    """
    t0 = time.perf_counter()
    st = stages.start(frame, mask, approach, params, method, np.random.default_rng(rng),
                      box=box, others=others, plane=plane, unseen=unseen)
    reason = stages.run(st)
    st.timings["total"] = _ms(t0)
    patch = None
    if reason is None:
        assert st.ok is not None and st.smooth is not None
        patch = (st.crop[0], st.crop[2], st.ok, st.smooth)
        reason = "; ".join(st.notes) if st.notes else None
    result = ObjectResult(index, label, st.grasps[0] if st.grasps else None, reason,
                          tuple(st.grasps), st.n_pixels, st.n_valid, st.timings, st.diagnostics)
    return result, patch


def score_object(
    frame: Frame,
    mask: np.ndarray,
    approach: np.ndarray,
    params: ScoringParams,
    method: str,
    *,
    index: int = 0,
    label: str | None = None,
    rng: Any = None,
    score_map: np.ndarray | None = None,
    others: np.ndarray | None = None,
    plane: Plane | None = None,
) -> ObjectResult:
    """Score one instance mask of ``frame``; only its bounding box (plus a margin) is processed.

    The stages are :data:`geosuction.stages.STAGES`, each a function of one
    :class:`~geosuction.stages.ObjectState`.

    Parameters
    ----------
    frame : Frame
    mask : (H, W) bool
    approach : (3,) float
        The support approach (normalised here if it is not unit).
    params : ScoringParams
    method : str
        A key of :data:`METHODS`.
    index : int
        The object's index in the frame (reported).
    label : str, optional
        The object's label (reported).
    rng : seed, SeedSequence or Generator, optional
        This object's random stream (see :func:`object_rng`); ``None`` seeds
        it from the frame and the mask, so the same input gives the same result.
    score_map : (H, W) float32, optional
        Receives the footprint-averaged scores of the object's pixels.
    others : (H, W) bool, optional
        Pixels of any object (the union of the frame's masks): never support.
    plane : Plane, optional
        The support plane: background within 5 mm of it gives the noise floor.
    """
    if not isinstance(frame, Frame):
        raise TypeError(f"frame must be a geosuction.Frame, got {type(frame).__name__}")
    _check_method(method)
    if not isinstance(params, ScoringParams):
        raise TypeError(f"params must be a ScoringParams, got {type(params).__name__}")
    a_s = check_approach(approach)
    h, w = frame.shape
    mask = np.asarray(mask)
    if mask.shape != (h, w):
        raise ValueError(f"mask has shape {mask.shape} but the frame is {h}x{w}")
    mask = np.ascontiguousarray(check_masks(mask[None], (h, w), name="mask")[0])
    if rng is None:
        rng = zlib.crc32(np.packbits(mask, axis=None).tobytes(), frame_seed(frame))
    result, patch = _score_one(frame, mask, a_s, params, method, index=index, label=label,
                               rng=rng, others=others, plane=plane, box=None)
    if score_map is not None and patch is not None:
        _write_patch(score_map, patch)
    return result


def _check_method(method: Any) -> None:
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")


def _write_patch(score_map: np.ndarray, patch: tuple[int, int, np.ndarray, np.ndarray]) -> None:
    r0, c0, ok, smooth = patch
    view = score_map[r0 : r0 + ok.shape[0], c0 : c0 + ok.shape[1]]
    view[ok] = smooth[ok]


def score_frame(
    frame: Frame,
    params: ScoringParams | None = None,
    *,
    method: str = "sobel",
    approach: np.ndarray | None = None,
    rng: Any = None,
    workers: int | None = None,
    workspace: Workspace | None = None,
) -> FrameResult:
    """Score every object of a frame and pick one suction grasp per object.

    Parameters
    ----------
    frame : Frame
        Its masks are scored one by one (never merged); a frame without masks
        is segmented first with :func:`geosuction.scene.segment_objects`.
    params : ScoringParams, optional
        Default: ``ScoringParams()`` (``geosuction.params.preset("paper")``
        for the paper's rules).
    method : str
        A key of :data:`METHODS` (``"knn"``, ``"sobel"``, ``"ransac"``).
    approach : (3,) float, optional
        The support approach (the way the cup travels), camera frame; a
        non-unit vector is normalised. Default: minus the normal of the
        support plane fitted on non-object pixels, else the optical axis.
    rng : None, int, SeedSequence or Generator
        Seeds every random stage; each object gets its own stream
        (:func:`object_rng`). ``None`` seeds from the frame itself
        (:func:`frame_seed`): the same frame always gives the same result.
    workers : int, optional
        Threads scoring the objects in parallel (numpy and OpenCV release the
        GIL in their kernels). Default: every core this process may use;
        ``1`` scores them one after the other. The result does not depend on
        it: each object has its own random stream and the score map is
        written in object order.
    workspace : Workspace, optional
        Where the offline segmentation looks (a frame without masks only):
        :class:`geosuction.workspace.Workspace`.

    Returns
    -------
    FrameResult
    """
    params = _checked_inputs(frame, params, method, workspace)
    seq = _seed_sequence(rng, frame)
    scene_rng = np.random.default_rng(seq.spawn(1)[0])
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    notes: list[str] = []
    k, scored = _scoring_grid(frame, params, timings, notes)
    # One backend for the whole frame, chosen from its size (kernels.choose).
    work_px = (int(np.count_nonzero(scored.masks)) if scored.masks is not None
               else int(scored.depth_m.size))
    with kernels.session(work_px, also=METHODS[method].kernels, timings=timings):
        masks, labels, plane, mask_source, unseen = _frame_masks(
            scored, grid.subsample_workspace(workspace, k), scene_rng, timings, notes)
        t = time.perf_counter()
        a, source, plane = _support_approach(scored, params, approach, masks, plane, scene_rng,
                                             notes)
        timings["approach"] = _ms(t)
        others: np.ndarray | None = np.asarray(masks.any(axis=0)) if masks.shape[0] > 1 else None
        done = _score_objects(scored, masks, labels, a, params, method, seq, others, plane,
                              _worker_count(workers, masks.shape[0]), unseen)
    masks, objects = _on_frame_pixels(frame, k, masks, [obj for obj, _ in done])
    timings["objects"] = sum(o.timings_ms.get("total", 0.0) for o in objects)
    timings["total"] = _ms(t0)
    return FrameResult(
        method=method,
        objects=tuple(objects),
        approach=a,
        approach_source=source,
        params=params.to_dict(),
        timings_ms=timings,
        source=frame.meta.get("source"),
        mask_source=mask_source,
        score_map=grid.upsample(_score_map(scored.shape, done), k, frame.shape),
        masks=masks,
        notes=tuple(notes),
    )


def _on_frame_pixels(frame: Frame, k: int, masks: np.ndarray, objects: list[ObjectResult]
                     ) -> tuple[np.ndarray, list[ObjectResult]]:
    """The masks and results of grid step ``k`` on the frame's pixels (as they are for 1)."""
    if k == 1:
        return masks, objects
    masks = frame.masks if frame.masks is not None else grid.upsample(masks, k, frame.shape,
                                                                       axis=1)
    return masks, [grid.to_frame_grid(obj, k, masks[i], frame.depth_m)
                   for i, obj in enumerate(objects)]


def _scoring_grid(frame: Frame, params: ScoringParams, timings: dict[str, float],
                  notes: list[str]) -> tuple[int, Frame]:
    """The grid step (:func:`geosuction.grid.grid_step`) and the frame on that grid."""
    t = time.perf_counter()
    k, radius = grid.grid_step(frame, params)
    if k == 1 or radius is None:
        return 1, frame
    scored = grid.subsample(frame, k)
    timings["grid"] = _ms(t)
    nth = {2: "2nd", 3: "3rd"}.get(k, f"{k}th")
    notes.append(f"scored on every {nth} pixel of every {nth} row: the cup covers at least "
                 f"{radius:.1f} px of radius on every object, {radius / k:.1f} on that grid "
                 f"(min_cup_radius_px={params.min_cup_radius_px:g})")
    return k, scored


def _score_map(shape: tuple[int, int], done: list[tuple[ObjectResult, Any]]) -> np.ndarray:
    """(H, W) float32: every object's patch written in object order, NaN elsewhere."""
    score_map = np.full(shape, np.nan, dtype=np.float32)
    for _, patch in done:  # in object order, whatever the threads' order
        if patch is not None:
            _write_patch(score_map, patch)
    return score_map


def _checked_inputs(frame: Any, params: Any, method: Any, workspace: Any) -> ScoringParams:
    """``params`` (the defaults for None) after checking every input of :func:`score_frame`."""
    if not isinstance(frame, Frame):
        raise TypeError(f"frame must be a geosuction.Frame, got {type(frame).__name__} "
                        "(read one with geosuction.read_frame)")
    _check_method(method)
    params = ScoringParams() if params is None else params
    if not isinstance(params, ScoringParams):
        raise TypeError(f"params must be a ScoringParams, got {type(params).__name__}")
    if workspace is not None and not isinstance(workspace, Workspace):
        raise TypeError(f"workspace must be a geosuction.Workspace, got "
                        f"{type(workspace).__name__}")
    return params


def _frame_masks(frame: Frame, workspace: Workspace | None, rng: np.random.Generator,
                 timings: dict[str, float], notes: list[str]
                 ) -> tuple[np.ndarray, Any, Plane | None, str, np.ndarray | None]:
    """The frame's masks and labels, or the offline segmenter's (and its support plane), and
    the share of each offline segment's extent without depth (``scene.unseen_fractions``;
    None for the frame's masks: a given mask holds its own holes, and the visibility model
    judges them)."""
    if frame.masks is not None:
        return frame.masks, frame.labels, None, "frame", None
    t = time.perf_counter()
    masks, plane, unseen, segment_notes = segment_frame(frame, rng=rng, workspace=workspace)
    notes.extend(segment_notes)
    timings["segment"] = _ms(t)
    notes.append(f"no masks in the frame: offline segmentation found {masks.shape[0]} objects")
    return masks, None, plane, "offline", unseen


def _support_approach(frame: Frame, params: ScoringParams, approach: Any, masks: np.ndarray,
                      plane: Plane | None, rng: np.random.Generator, notes: list[str]
                      ) -> tuple[np.ndarray, str, Plane | None]:
    """The support approach, where it came from, and the support plane (when one is found)."""
    exclude = masks if masks.shape[0] else None
    if approach is not None:
        if plane is None and (params.noise == "estimate" or params.visibility == "model"):
            _, _, plane = estimate_approach(frame, exclude=exclude, rng=rng)
        return check_support_approach(approach), "given", plane
    if plane is not None:
        return -plane.normal, "support_plane", plane
    a, source, plane = estimate_approach(frame, exclude=exclude, rng=rng)
    if plane is None:
        notes.append("no support plane found: approach is the camera's optical axis")
    return a, source, plane


def _worker_count(workers: Any, n_obj: int) -> int:
    if workers is None:
        try:
            workers = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):  # not Linux
            workers = os.cpu_count() or 1
    elif isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be None or a positive integer, got {workers!r}")
    return max(1, min(int(workers), n_obj))


def _score_objects(frame: Frame, masks: np.ndarray, labels: Any, a: np.ndarray,
                   params: ScoringParams, method: str, seq: np.random.SeedSequence,
                   others: np.ndarray | None, plane: Plane | None, workers: int,
                   unseen: np.ndarray | None = None) -> list[tuple[ObjectResult, Any]]:
    """Every mask through :func:`_score_one`, on ``workers`` threads; results in mask order
    (``unseen`` (N,): each offline segment's share without depth, or None)."""

    def one(i: int) -> tuple[ObjectResult, Any]:
        bc, br, bw, bh = cv2.boundingRect(np.ascontiguousarray(masks[i]).view(np.uint8))
        key = (br, bc, bh, bw, int(np.count_nonzero(masks[i, br : br + bh, bc : bc + bw])))
        return _score_one(
            frame, np.ascontiguousarray(masks[i]), a, params, method, index=i,
            label=None if labels is None else labels[i], rng=object_rng(seq, key),
            others=others, plane=plane, box=(bc, br, bw, bh),
            unseen=None if unseen is None else float(unseen[i]),
        )

    n_obj = masks.shape[0]
    if workers <= 1:
        return [one(i) for i in range(n_obj)]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        # Largest objects first, so no thread is left with a big one at the end; each
        # thread runs in a copy of this context, so it sees the frame's kernel session.
        order = sorted(range(n_obj), key=lambda i: -int(np.count_nonzero(masks[i])))
        futures = {i: pool.submit(contextvars.copy_context().run, one, i) for i in order}
        return [futures[i].result() for i in range(n_obj)]
