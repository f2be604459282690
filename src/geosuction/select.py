"""Grasp selection: the rule that picks one point per object, and ranked candidates.

Rules (``ScoringParams.selection``):

* ``"centroid"``: the paper's eq. 8, nearest the centroid (orthogonally to
  the support approach) among points scoring at least ``s_min``. It keeps the
  lift torque low, but its pick sits on the rim of the sealable region,
  where the score has only just cleared ``s_min``.
* ``"balanced"``: the same nearest-centroid choice among the points within
  ``balance`` of the object's best score: a pick well inside the sealable
  region, and still the most central of those.
* ``"best"``: the maximum score.

Each falls back to the global maximum, flagged, when no point reaches ``s_min``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["orthogonal_offset", "select_point", "select_by_rule", "rank_candidates"]


def orthogonal_offset(points: np.ndarray, centroid: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """``|| (p - c) - ((p - c) . a) a ||`` for (N, 3) points: distance to the centroid
    measured orthogonally to the unit approach ``a`` (metres)."""
    a = np.asarray(approach, dtype=np.float64)
    d = np.asarray(points, dtype=np.float64) - np.asarray(centroid, dtype=np.float64)
    along = np.einsum("ij,j->i", d, a)  # not a BLAS gemv: no thread start-up
    out: np.ndarray = np.linalg.norm(d - along[:, None] * a[None, :], axis=1)
    return out


def select_point(
    points: np.ndarray,
    score: np.ndarray,
    centroid: np.ndarray,
    approach: np.ndarray,
    *,
    s_min: float,
) -> tuple[int, bool]:
    """The paper's selection rule.

    Among points with ``score >= s_min`` the one with the smallest orthogonal
    offset from the centroid; if none clears ``s_min``, the global maximum.

    Parameters
    ----------
    points : (N, 3) float, metres
        Candidate contact points (N >= 1).
    score : (N,) float
        Footprint-averaged scores.
    centroid : (3,) float
        Object centroid.
    approach : (3,) float, unit
    s_min : float

    Returns
    -------
    index : int
        Into ``points``.
    fallback : bool
        True when no point cleared ``s_min``.
    """
    score = np.asarray(score)
    if score.size == 0:
        raise ValueError("select_point needs at least one candidate point")
    above = np.flatnonzero(score >= s_min)
    if above.size == 0:
        return int(np.argmax(score)), True
    off = orthogonal_offset(points[above], centroid, approach)
    return int(above[np.argmin(off)]), False


def select_by_rule(
    points: np.ndarray, score: np.ndarray, centroid: np.ndarray, axis: np.ndarray, *,
    rule: str, s_min: float, balance: float = 0.9,
) -> tuple[int, bool]:
    """One candidate index by ``rule`` (see the module docstring) and the fallback flag.

    ``points`` (N, 3) metres, ``score`` (N,), ``centroid`` (3,), ``axis`` the
    unit direction the centroid distance is measured orthogonally to (the
    support approach: gravity's axis on a conveyor).
    """
    score = np.asarray(score)
    if score.size == 0:
        raise ValueError("select_by_rule needs at least one candidate point")
    if rule == "centroid":
        return select_point(points, score, centroid, axis, s_min=s_min)
    best = int(np.argmax(score))
    if score[best] < s_min:
        return best, True
    if rule == "best":
        return best, False
    if rule != "balanced":
        raise ValueError(f"rule must be 'centroid', 'balanced' or 'best', got {rule!r}")
    return select_point(points, score, centroid, axis,
                        s_min=max(float(s_min), float(balance) * float(score[best])))


def rank_candidates(
    points: np.ndarray, score: np.ndarray, first: int, *, radius_m: float, n: int
) -> list[int]:
    """Up to ``n`` candidate indices: ``first``, then the best-scoring points,
    each at least ``radius_m`` (3-D) from every one already chosen (greedy NMS)."""
    pts = np.asarray(points, dtype=np.float64)
    cols = [np.ascontiguousarray(pts[:, i]) for i in range(3)]  # contiguous x, y, z
    left = np.asarray(score, dtype=np.float64).copy()  # -inf once suppressed
    chosen = [int(first)]
    r2 = float(radius_m) ** 2
    while len(chosen) < n:
        last = pts[chosen[-1]]
        d2 = (cols[0] - last[0]) ** 2
        d2 += (cols[1] - last[1]) ** 2
        d2 += (cols[2] - last[2]) ** 2
        left[d2 < r2] = -np.inf
        best = int(np.argmax(left))  # first maximum: the stable best-first order
        if left[best] == -np.inf:
            break
        chosen.append(best)
    return chosen
