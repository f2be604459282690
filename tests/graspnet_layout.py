"""Write a tiny GraspNet-1Billion scene folder, in the dataset's exact layout, for the tests.

A table (z = 0 of the table frame) with two boxes, seen by a camera that moves
between views; rendered with tools.analytic and written the way the
dataset stores it: ``rgb/%04d.png`` (8-bit, BGR on disk as OpenCV writes it),
``depth/%04d.png`` (uint16, ``factor_depth`` units per metre), ``label/%04d.png``
(uint8, 0 background, value v = object v - 1), ``meta/%04d.mat``
(``intrinsic_matrix``, ``factor_depth``, ``cls_indexes``, ``poses``), ``camK.npy``,
``camera_poses.npy`` (view k's camera in view 0's) and ``cam0_wrt_table.npy``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import scipy.io

from geosuction import Intrinsics
from tools.analytic import Box, Plane, make_frame, rotation_matrix

K = Intrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)
#: Boxes in the table frame: (label value, centre, size, box2table rotation). The first stands
#: on the table (top face at z = 0.06 m); the second is tilted 25 degrees about the table's y
#: axis, so its top face has another normal.
BOXES = ((5, (0.05, 0.0, 0.03), (0.10, 0.08, 0.06), np.eye(3)),
         (12, (-0.08, 0.03, 0.03), (0.06, 0.06, 0.04), rotation_matrix((0, 1, 0), np.radians(25))))


def cam2table(view: int) -> np.ndarray:
    """(4, 4): the camera of ``view`` looking at the table centre from about 0.55 m."""
    p = np.array([0.0, -0.12 + 0.06 * view, 0.55])
    z = -p / np.linalg.norm(p)
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = p
    return T


def render_view(view: int, *, empty: bool = False):
    """(Frame, ids) of one view: ids 0 table, 1.. the boxes (none when ``empty``)."""
    t2c = np.linalg.inv(cam2table(view))
    R, t = t2c[:3, :3], t2c[:3, 3]
    n = R @ np.array([0.0, 0.0, 1.0])
    prims = [Plane(tuple(n), float(-n @ t))]
    if not empty:
        prims += [Box(tuple(R @ np.array(c) + t), s, R @ Rb) for _, c, s, Rb in BOXES]
    frame = make_frame(prims, K)
    from tools.analytic import render

    _, ids = render(prims, K)
    return frame, ids


def write_scene(root: Path, scene_id: int, *, camera: str = "realsense", views=(0, 1, 2),
                factor_depth: float = 1000.0, empty_views=()) -> Path:
    """Write ``root/scenes/scene_%04d/<camera>/...``; returns the ``scenes`` folder."""
    cam_dir = Path(root) / "scenes" / f"scene_{scene_id:04d}" / camera
    for sub in ("rgb", "depth", "label", "meta"):
        (cam_dir / sub).mkdir(parents=True, exist_ok=True)
    for v in views:
        frame, ids = render_view(v, empty=v in empty_views)
        name = f"{v:04d}"
        assert cv2.imwrite(str(cam_dir / "rgb" / f"{name}.png"), frame.rgb[..., ::-1])
        raw = np.round(frame.depth_m.astype(np.float64) * factor_depth).astype(np.uint16)
        assert cv2.imwrite(str(cam_dir / "depth" / f"{name}.png"), raw)
        label = np.zeros(ids.shape, np.uint8)
        for k, (value, *_rest) in enumerate(BOXES):
            label[ids == k + 1] = value
        assert cv2.imwrite(str(cam_dir / "label" / f"{name}.png"), label)
        scipy.io.savemat(str(cam_dir / "meta" / f"{name}.mat"), {
            "intrinsic_matrix": K.K, "factor_depth": np.array([[factor_depth]]),
            "cls_indexes": np.array([[b[0] for b in BOXES]], dtype=np.float64),
            "poses": np.zeros((3, 4, len(BOXES))),
        })
    np.save(cam_dir / "camK.npy", K.K)
    cam0 = cam2table(0)
    poses = np.stack([np.linalg.inv(cam0) @ cam2table(v) for v in range(max(views) + 1)])
    np.save(cam_dir / "camera_poses.npy", poses.astype(np.float32))
    np.save(cam_dir / "cam0_wrt_table.npy", cam0.astype(np.float32))
    return Path(root) / "scenes"
