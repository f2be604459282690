"""Selection against brute force, ranked candidates, and the grasp pose."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from geosuction.pose import approach_frame, grasp_pose
from geosuction.select import orthogonal_offset, rank_candidates, select_by_rule, select_point


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, (12, 3), elements=st.floats(-1, 1)),
    arrays(np.float64, (12,), elements=st.floats(0, 1)),
    arrays(np.float64, (3,), elements=st.floats(-1, 1)).filter(lambda a: np.linalg.norm(a) > 0.1),
    st.floats(0, 1),
)
def test_selection_equals_brute_force(points, score, approach, s_min):
    a = approach / np.linalg.norm(approach)
    c = points.mean(axis=0)
    idx, fallback = select_point(points, score, c, a, s_min=s_min)
    above = [i for i in range(12) if score[i] >= s_min]
    if not above:
        assert fallback and score[idx] == score.max()
        return
    def offset(i):  # distance to the line through c along a, as |d x a| (not the code's form)
        return float(np.linalg.norm(np.cross(points[i] - c, a)))
    best = min(offset(i) for i in above)
    assert not fallback and score[idx] >= s_min
    assert offset(idx) == pytest.approx(best, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, (15, 3), elements=st.floats(-1, 1)),
    arrays(np.float64, (15,), elements=st.floats(0, 1)),
    st.floats(0, 1),
    st.floats(0.5, 1.0),
)
def test_balanced_and_best_rules_equal_brute_force(points, score, s_min, balance):
    a = np.array([0.0, 0.0, 1.0])
    c = np.zeros(3)
    best_i, fb = select_by_rule(points, score, c, a, rule="best", s_min=s_min)
    assert score[best_i] == score.max() and fb == (score.max() < s_min)
    idx, fb = select_by_rule(points, score, c, a, rule="balanced", s_min=s_min, balance=balance)
    if score.max() < s_min:
        assert fb and score[idx] == score.max()
        return
    # Brute force: the points within balance of the best (and above s_min), then
    # the smallest xy distance (the approach is z here).
    pool = [i for i in range(15) if score[i] >= max(s_min, balance * score.max())]
    xy = [float(np.hypot(*points[i, :2])) for i in pool]
    assert not fb and idx in pool
    assert np.hypot(*points[idx, :2]) == pytest.approx(min(xy), abs=1e-12)


def test_offset_ignores_the_approach_component():
    pts = np.array([[0.0, 0.0, 5.0], [0.1, 0.0, 0.0]])
    np.testing.assert_allclose(orthogonal_offset(pts, np.zeros(3), np.array([0, 0, 1.0])), [0, 0.1])


def test_rank_candidates_suppresses_neighbours():
    pts = np.array([[0, 0, 0], [0.001, 0, 0], [0.02, 0, 0], [0.05, 0, 0]], float)
    score = np.array([0.5, 0.9, 0.8, 0.7])
    order = rank_candidates(pts, score, 0, radius_m=0.0075, n=5)
    assert order == [0, 2, 3]  # 1 is within 7.5 mm of 0


def test_select_needs_points():
    with pytest.raises(ValueError, match="at least one candidate"):
        select_point(np.zeros((0, 3)), np.zeros(0), np.zeros(3), np.array([0, 0, 1.0]), s_min=0.5)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, (3,), elements=st.floats(-1, 1)).filter(lambda a: np.linalg.norm(a) > 0.05))
def test_approach_frame_is_a_rotation_with_z_along_approach(a):
    R = approach_frame(a)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], a / np.linalg.norm(a), atol=1e-12)


def test_grasp_pose_x_axis_follows_camera_x():
    T = grasp_pose(np.array([0.1, 0.2, 0.7]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(T[:3, :3], np.eye(3))
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 0.7])
    T = grasp_pose(np.zeros(3), np.array([1.0, 0.0, 0.0]))  # x hint parallel: use camera y
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0])
    with pytest.raises(ValueError, match="approach must be a finite non-zero"):
        grasp_pose(np.zeros(3), np.zeros(3))
