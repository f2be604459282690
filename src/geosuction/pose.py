"""Grasp pose from a contact point and the approach direction, and as a ROS pose."""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from .approach import check_approach

__all__ = [
    "BASE_FRAME_ID",
    "CAMERA_FRAME_ID",
    "approach_frame",
    "grasp_pose",
    "matrix_to_ros_pose",
    "quaternion_to_rotation",
    "ros_pose_to_matrix",
    "rotation_to_quaternion",
    "to_ros_pose",
]


def approach_frame(approach: Any, x_hint: Any = (1.0, 0.0, 0.0)) -> np.ndarray:
    """(3, 3) rotation whose columns are the grasp axes in the parent frame.

    z is the unit approach (the way the cup travels; a non-unit vector is
    normalised); x is ``x_hint`` (default the camera x-axis) made orthogonal to
    z, or the camera y-axis (then x-axis) when the hint is (nearly) parallel to
    z or zero; y = z x x, so the frame is right-handed.
    """
    z = check_approach(approach)
    z0, z1, z2 = float(z[0]), float(z[1]), float(z[2])
    # The hint, else the camera y and x axes: one of them is far from parallel to z.
    # Scalar arithmetic: three-vectors cost more in numpy calls than in flops.
    for hint in (x_hint, (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)):
        h0, h1, h2 = (float(v) for v in np.asarray(hint, dtype=np.float64).reshape(3))
        dot = h0 * z0 + h1 * z1 + h2 * z2
        x0, x1, x2 = h0 - dot * z0, h1 - dot * z1, h2 - dot * z2
        nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        nh = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
        if math.isfinite(nx) and nx > 1e-3 * max(nh, 1e-12):
            break
    x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
    y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    return np.array([[x0, y0, z0], [x1, y1, z1], [x2, y2, z2]])


def grasp_pose(point_m: Any, approach: Any) -> np.ndarray:
    """(4, 4) float64 grasp pose (``grasp2cam`` when inputs are in the camera frame).

    Origin at ``point_m``; rotation from :func:`approach_frame`.
    """
    T = np.eye(4)
    T[:3, :3] = approach_frame(approach)
    T[:3, 3] = np.asarray(point_m, dtype=np.float64)
    return T


#: Default frame names of :func:`to_ros_pose` (``header.frame_id``): the camera's
#: optical frame and the robot base. Pass the names your TF tree uses.
CAMERA_FRAME_ID = "camera"
BASE_FRAME_ID = "base"


class _HasGraspPose(Protocol):
    @property
    def grasp2cam(self) -> np.ndarray: ...

    @property
    def grasp2base(self) -> np.ndarray | None: ...


def rotation_to_quaternion(R: Any) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` of a (3, 3) rotation matrix (ROS's order).

    Shepperd's method: the largest of the four squared components is taken
    from the trace, the others from the off-diagonal sums, so the result is
    accurate for every rotation (180-degree turns included). The sign is
    chosen with ``w >= 0`` (a quaternion and its negative are the same turn).

    Parameters
    ----------
    R : (3, 3) float, a proper rotation (orthonormal, determinant +1)

    Returns
    -------
    (4,) float64, unit norm, scalar last (the order of ``geometry_msgs/Quaternion``
    and of ``scipy.spatial.transform.Rotation.as_quat``).

    Raises
    ------
    ValueError
        ``R`` is not (3, 3), not finite, or not a proper rotation (within 1e-6).

    Examples
    --------
    >>> rotation_to_quaternion(np.diag([1.0, -1.0, -1.0]))  # half a turn about x
    array([1., 0., 0., 0.])
    """
    m = np.asarray(R, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"R must have shape (3, 3), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("R has non-finite entries")
    if (not np.allclose(m @ m.T, np.eye(3), atol=1e-6)
            or not abs(float(np.linalg.det(m)) - 1.0) < 1e-6):
        raise ValueError("R is not a proper rotation (orthonormal with determinant +1)")
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m.tolist()
    trace = m00 + m11 + m22
    # 4 * (w^2, x^2, y^2, z^2) - 1 up to the common term: pick the largest, divide by it.
    cands = (trace, m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11)
    k = max(range(4), key=lambda i: cands[i])
    s = 2.0 * math.sqrt(max(1.0 + cands[k], 0.0))  # 4 * |component|
    if k == 0:
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif k == 1:
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif k == 2:
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    out = np.array(q, dtype=np.float64)
    out /= np.linalg.norm(out)
    return -out if out[3] < 0 else out


def quaternion_to_rotation(q: Any) -> np.ndarray:
    """(3, 3) float64 rotation of a quaternion ``(x, y, z, w)`` (normalised first).

    The inverse of :func:`rotation_to_quaternion`; raises ``ValueError`` for a
    quaternion that is not four finite numbers of non-zero norm.
    """
    v = np.asarray(q, dtype=np.float64).reshape(-1)
    if v.shape != (4,) or not np.all(np.isfinite(v)):
        raise ValueError(f"quaternion must be four finite numbers (x, y, z, w), got {q!r}")
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError("quaternion has zero norm")
    x, y, z, w = (v / n).tolist()
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_ros_pose(T: Any, frame_id: str) -> dict[str, Any]:
    """A (4, 4) pose as a ``geometry_msgs/PoseStamped``-shaped dict (no stamp).

    Parameters
    ----------
    T : (4, 4) float, metres
        A rigid transform ``A2B`` (its frame ``B`` is ``frame_id``).
    frame_id : str
        ``header.frame_id``: the frame the pose is expressed in.

    Returns
    -------
    dict
        ``{"header": {"frame_id": frame_id}, "pose": {"position": {"x", "y", "z"},
        "orientation": {"x", "y", "z", "w"}}}``: position in metres, a unit
        quaternion with ``w >= 0``. ``rosidl_runtime_py.set_message_fields``
        fills a ``PoseStamped`` from it; :func:`ros_pose_to_matrix` inverts it.
    """
    m = np.asarray(T, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"T must have shape (4, 4), got {m.shape}")
    if not np.all(np.isfinite(m[:3, 3])):
        raise ValueError("T has a non-finite translation")
    qx, qy, qz, qw = rotation_to_quaternion(m[:3, :3]).tolist()
    px, py, pz = m[:3, 3].tolist()
    return {
        "header": {"frame_id": str(frame_id)},
        "pose": {
            "position": {"x": px, "y": py, "z": pz},
            "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
        },
    }


def ros_pose_to_matrix(pose: Any) -> np.ndarray:
    """(4, 4) float64 transform of a ``PoseStamped`` / ``Pose`` dict (or message object).

    Accepts what :func:`matrix_to_ros_pose` returns, its ``"pose"`` part alone,
    or ``rclpy`` / ``rosbags`` messages with the same fields.
    """
    def field(obj: Any, name: str) -> Any:
        if isinstance(obj, dict):
            if name not in obj:
                raise ValueError(f"pose has no field {name!r}")
            return obj[name]
        if not hasattr(obj, name):
            raise ValueError(f"pose has no field {name!r}")
        return getattr(obj, name)

    p = field(pose, "pose") if (isinstance(pose, dict) and "pose" in pose) or (
        not isinstance(pose, dict) and hasattr(pose, "pose")) else pose
    pos, ori = field(p, "position"), field(p, "orientation")
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation([float(field(ori, k)) for k in "xyzw"])
    T[:3, 3] = [float(field(pos, k)) for k in "xyz"]
    return T


def to_ros_pose(grasp: _HasGraspPose, *, camera_frame: str = CAMERA_FRAME_ID,
                base_frame: str = BASE_FRAME_ID) -> dict[str, dict[str, Any] | None]:
    """A grasp's pose as ROS ``PoseStamped``-shaped dicts, in the camera and the base frame.

    Parameters
    ----------
    grasp : Grasp
        Anything with ``grasp2cam`` (4, 4) and ``grasp2base`` (4, 4) or None.
    camera_frame, base_frame : str
        The ``header.frame_id`` of each (your TF names, e.g.
        ``"camera_color_optical_frame"`` and ``"base_link"``). The camera frame
        is the optical frame (x right, y down, z forward; ``docs/conventions.md``).

    Returns
    -------
    dict
        ``{"camera": pose, "base": pose or None}``, each as
        :func:`matrix_to_ros_pose` gives it: position in metres, unit
        quaternion ``(x, y, z, w)`` of the cup frame (z along the approach).
        ``"base"`` is None when the frame had no ``cam2base``.

    Examples
    --------
    >>> import geosuction as gs                                        # doctest: +SKIP
    >>> g = gs.score_frame(gs.read_frame("frame.npz")).objects[0].grasp  # doctest: +SKIP
    >>> to_ros_pose(g, camera_frame="camera_color_optical_frame")["camera"]  # doctest: +SKIP
    {'header': {'frame_id': 'camera_color_optical_frame'}, 'pose': {'position': ...}}
    """
    base = grasp.grasp2base
    return {
        "camera": matrix_to_ros_pose(grasp.grasp2cam, camera_frame),
        "base": None if base is None else matrix_to_ros_pose(base, base_frame),
    }
