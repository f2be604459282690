"""Carton detections of a synthetic frame, from its ground truth.

``"gt"`` gives every carton with at least :data:`MIN_VISIBLE_PX` visible pixels
its visible ground-truth mask (a perfect detector and segmenter); ``"offline"``
runs :func:`geosuction.scene.segment_objects` on the noisy depth and counts a
segment as the detection of the object it overlaps with IoU >= :data:`MATCH_IOU`
(segments of distractors are ignored, as if a classifier had rejected them).
"""

from __future__ import annotations

import numpy as np

__all__ = ["MATCH_IOU", "MIN_VISIBLE_PX", "detect", "match_segments"]

MIN_VISIBLE_PX = 100
MATCH_IOU = 0.5


def match_segments(masks, instance: np.ndarray, n_objects: int) -> tuple[list[tuple[int, int]], dict]:
    """One-to-one matching of segments to ground-truth objects by IoU, greedy, best first.

    Parameters
    ----------
    masks : (S, H, W) bool
        Segments.
    instance : (H, W) int
        Object index per pixel, -1 for none.
    n_objects : int

    Returns
    -------
    pairs : list of (segment index, object index), IoU >= :data:`MATCH_IOU`
    info : dict
        ``false_positives`` (segments matching no object with enough IoU) and
        ``overlaps`` (S, n_objects) int, the pixel counts of each segment on each object.
    """
    inst_flat = instance.ravel()
    areas = np.bincount(inst_flat[inst_flat >= 0], minlength=n_objects)[:n_objects]
    candidates, fp = [], 0
    overlaps = np.zeros((len(masks), n_objects), np.int64)
    for s, m in enumerate(masks):
        ids = inst_flat[m.ravel()]
        inter = np.bincount(ids[ids >= 0], minlength=n_objects)[:n_objects]
        overlaps[s] = inter
        union = areas + m.sum() - inter
        iou = np.divide(inter, union, out=np.zeros(n_objects), where=union > 0)
        j = int(np.argmax(iou)) if n_objects else -1
        if j < 0 or iou[j] < MATCH_IOU:
            fp += 1
            continue
        candidates.append((float(iou[j]), s, j))
    candidates.sort(reverse=True)
    used_s, used_o, pairs = set(), set(), []
    for _iou, s, j in candidates:
        if s not in used_s and j not in used_o:
            used_s.add(s)
            used_o.add(j)
            pairs.append((s, j))
    return pairs, {"false_positives": fp, "overlaps": overlaps}


def detect(frame, truth: dict, detection: str, *, rng=None) -> tuple[list[tuple[np.ndarray, int]], dict]:
    """Carton detections of one frame.

    Parameters
    ----------
    frame : geosuction.Frame
    truth : dict
        From :func:`geosuction.synth.noisy_frame`: ``instance`` (H, W) int,
        ``is_carton`` (N,) bool, ``visible_px`` (N,) int.
    detection : {"gt", "offline"}
    rng : seed or Generator, for the offline segmenter's plane fit

    Returns
    -------
    detections : list of (mask (H, W) bool, object index), by object index
    info : dict
        ``n_segments``, ``false_positives`` (segments matching no object),
        ``distractor_segments`` (ignored), ``merged`` (segments overlapping 2+ cartons).
    """
    instance = truth["instance"]
    is_carton = np.asarray(truth["is_carton"], bool)
    visible = truth["visible_px"]
    if detection == "gt":
        dets = [(instance == i, int(i)) for i in np.flatnonzero(is_carton) if visible[i] >= MIN_VISIBLE_PX]
        return dets, {"n_segments": len(dets), "false_positives": 0, "distractor_segments": 0, "merged": 0}
    from ...cloud import depth_to_points
    from ...scene import segment_objects

    points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
    masks, _plane = segment_objects(points, valid, rng=rng)
    pairs, info = match_segments(masks, instance, len(is_carton))
    sizes = np.array([m.sum() for m in masks])
    merged = int(((info["overlaps"][:, is_carton] > 0.2 * sizes[:, None]).sum(axis=1) >= 2).sum()) \
        if len(masks) else 0
    dets = sorted(((masks[s], j) for s, j in pairs if is_carton[j]), key=lambda d: d[1])
    return dets, {"n_segments": len(masks), "false_positives": info["false_positives"],
                  "distractor_segments": sum(not is_carton[j] for _s, j in pairs), "merged": merged}
