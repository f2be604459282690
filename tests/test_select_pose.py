"""Selection against brute force, ranked candidates, the grasp pose and its ROS form."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from geosuction.pose import (
    approach_frame,
    grasp_pose,
    quaternion_to_rotation,
    ros_pose_to_matrix,
    rotation_to_quaternion,
    to_ros_pose,
)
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


# ---------------------------------------------------------------- ROS poses

def _canonical(q):
    """A quaternion with w >= 0 (q and -q are the same rotation)."""
    q = np.asarray(q, dtype=np.float64)
    return -q if q[3] < 0 else q


@settings(max_examples=80, deadline=None)
@given(arrays(np.float64, (4,), elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_rotation_to_quaternion_matches_scipy(q):
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(q).as_matrix()
    mine = rotation_to_quaternion(R)
    assert np.linalg.norm(mine) == pytest.approx(1.0, abs=1e-12) and mine[3] >= 0
    np.testing.assert_allclose(mine, _canonical(Rotation.from_matrix(R).as_quat()), atol=1e-9)
    np.testing.assert_allclose(quaternion_to_rotation(mine), R, atol=1e-9)


def test_rotation_to_quaternion_half_turns_and_bad_input():
    from scipy.spatial.transform import Rotation

    # The trace is -1 for every half turn: the branches that do not divide by w.
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0.3, -0.5, 0.8]):
        r = Rotation.from_rotvec(np.pi * np.asarray(axis, float) / np.linalg.norm(axis))
        q = rotation_to_quaternion(r.as_matrix())
        assert abs(float(np.dot(q, r.as_quat()))) == pytest.approx(1.0, abs=1e-9)
    with pytest.raises(ValueError, match="shape"):
        rotation_to_quaternion(np.eye(4))
    with pytest.raises(ValueError, match="proper rotation"):
        rotation_to_quaternion(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError, match="zero norm"):
        quaternion_to_rotation([0, 0, 0, 0])


def _grasp_with_base():
    from scipy.spatial.transform import Rotation

    from geosuction.result import Grasp

    a = np.array([0.2, -0.3, 0.93])
    T = grasp_pose(np.array([0.05, -0.02, 0.71]), a)
    cam2base = np.eye(4)
    cam2base[:3, :3] = Rotation.from_euler("xyz", [180, 4, 30], degrees=True).as_matrix()
    cam2base[:3, 3] = [0.4, -0.1, 0.9]
    return Grasp(pixel_uv=(10, 20), point_m=T[:3, 3], normal=-a / np.linalg.norm(a),
                 approach=T[:3, 2], grasp2cam=T, score=0.9, flatness=0.95, tilt_deg=3.0,
                 method="sobel", grasp2base=cam2base @ T)


def test_to_ros_pose_round_trips_both_frames_and_names_them():
    g = _grasp_with_base()
    ros = to_ros_pose(g, camera_frame="camera_color_optical_frame", base_frame="base_link")
    assert ros["camera"]["header"]["frame_id"] == "camera_color_optical_frame"
    assert ros["base"]["header"]["frame_id"] == "base_link"
    p = ros["camera"]["pose"]["position"]
    assert (p["x"], p["y"], p["z"]) == pytest.approx(tuple(g.point_m))  # metres, the contact point
    for key, T in (("camera", g.grasp2cam), ("base", g.grasp2base)):
        o = ros[key]["pose"]["orientation"]
        assert o["x"] ** 2 + o["y"] ** 2 + o["z"] ** 2 + o["w"] ** 2 == pytest.approx(1.0)
        np.testing.assert_allclose(ros_pose_to_matrix(ros[key]), T, atol=1e-12)
        np.testing.assert_allclose(ros_pose_to_matrix(ros[key]["pose"]), T, atol=1e-12)
    no_base = dataclasses.replace(g, grasp2base=None)
    assert to_ros_pose(no_base)["base"] is None
    assert to_ros_pose(no_base)["camera"]["header"]["frame_id"] == "camera"


def test_ros_pose_in_the_json_result_matches_its_matrices(box_top_scene):
    import json

    from scipy.spatial.transform import Rotation

    import geosuction as gs

    cam2base = np.eye(4)
    cam2base[:3, :3] = Rotation.from_euler("zyx", [90, 0, 180], degrees=True).as_matrix()
    cam2base[:3, 3] = [0.5, 0.0, 1.2]
    frame = box_top_scene.replace(cam2base=cam2base)
    doc = json.loads(json.dumps(gs.score_frame(frame, rng=0).to_dict()))
    grasps = [c for o in doc["objects"] for c in o["candidates"]]
    assert grasps, "the box top gives at least one grasp"
    for g in grasps:
        for key, matrix in (("camera", g["grasp2cam"]), ("base", g["grasp2base"])):
            pose = g["ros_pose"][key]
            T = np.asarray(matrix)
            np.testing.assert_allclose(ros_pose_to_matrix(pose), T, atol=2e-6)
            o = pose["pose"]["orientation"]
            q = [o["x"], o["y"], o["z"], o["w"]]
            np.testing.assert_allclose(
                _canonical(q), _canonical(Rotation.from_matrix(T[:3, :3]).as_quat()), atol=2e-6)
        assert g["ros_pose"]["base"]["header"]["frame_id"] == "base"
