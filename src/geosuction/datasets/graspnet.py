"""GraspNet-1Billion / SuctionNet-1Billion scenes as frames.

The two benchmarks share one scene folder (``graspnetAPI.GraspNet`` and
``suctionnetAPI.SuctionNet`` build the same paths)::

    scenes/scene_%04d/<camera>/rgb/%04d.png        colour, 8-bit (OpenCV reads it as BGR)
                              depth/%04d.png      uint16 depth, raw units
                              label/%04d.png      instance label image: 0 background,
                                                  value v > 0 is GraspNet object v - 1
                              meta/%04d.mat       'intrinsic_matrix' (3, 3), 'factor_depth'
                                                  (raw units per metre), 'cls_indexes', 'poses'
                              camK.npy            (3, 3), the same intrinsics for every view
                              camera_poses.npy    (256, 4, 4): view k's camera in view 0's camera
                              cam0_wrt_table.npy  (4, 4): view 0's camera in the table frame

with ``<camera>`` one of ``kinect`` and ``realsense``, views ``0000``-``0255``
and scenes 0-189. Depth in metres is ``raw / factor_depth`` (0 is no depth).
The table frame serves as the "base": ``cam2base = cam0_wrt_table @
camera_poses[view]`` (what ``GraspNet.loadScenePointCloud(align=True)`` and
``SuctionNetEval.get_model_poses`` compose). The label value ``v`` names object
``v - 1`` (``models/%03d``), as graspnet-baseline's loader aligns them; each
distinct non-zero value becomes one instance mask, labelled ``"%03d" % (v - 1)``.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

import cv2
import numpy as np

from ..frame import Frame, Intrinsics
from .base import Source, format_ids, parse_ids

__all__ = ["CAMERAS", "N_SCENES", "N_VIEWS", "find_scenes_root", "frame_id", "parse_frame_id",
           "read_graspnet_frame", "graspnet_source"]

#: The cameras of the dataset (folder names).
CAMERAS = ("kinect", "realsense")
#: Scenes 0-189 (train 0-99, test 100-189).
N_SCENES = 190
#: Views 0-255 per scene and camera.
N_VIEWS = 256
#: A camera pose whose rotation is this far from orthonormal is rejected, not repaired.
MAX_POSE_DEVIATION = 1e-3

_SCENE_DIR = re.compile(r"^scene_(\d{4})$")
_FRAME_ID = re.compile(r"^scene_(\d{4})/([a-z0-9]+)/(\d{4})$")


def find_scenes_root(path: str | Path) -> Path | None:
    """The ``scenes`` folder at or under ``path`` (the dataset root or ``scenes`` itself)."""
    p = Path(path)
    for cand in (p, p / "scenes"):
        if cand.is_dir() and any(_SCENE_DIR.match(c.name) and c.is_dir() for c in cand.iterdir()):
            return cand
    return None


def frame_id(scene_id: int, camera: str, view: int) -> str:
    """``"scene_0100/realsense/0003"``."""
    return f"scene_{int(scene_id):04d}/{camera}/{int(view):04d}"


def parse_frame_id(text: str) -> tuple[int, str, int]:
    """``"scene_0100/realsense/0003"`` -> ``(100, "realsense", 3)``."""
    m = _FRAME_ID.match(text)
    if m is None:
        raise ValueError(f"not a GraspNet frame id (scene_NNNN/camera/NNNN): {text!r}")
    return int(m.group(1)), m.group(2), int(m.group(3))


def _check_camera(camera: str) -> str:
    if camera not in CAMERAS:
        raise ValueError(f"camera must be one of {CAMERAS} (the dataset's folders), got {camera!r}")
    return camera


def _image(path: Path, flags: int, what: str) -> np.ndarray:
    if not path.is_file():
        raise ValueError(f"{path}: no such {what} image")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise ValueError(f"{path}: not a readable {what} image")
    return img


def _meta(path: Path, cam_dir: Path) -> tuple[np.ndarray, float]:
    """``(K (3, 3) float64, factor_depth)`` from ``meta/NNNN.mat`` (K from camK.npy if absent)."""
    import scipy.io

    if not path.is_file():
        raise ValueError(f"{path}: no such meta file (it holds factor_depth, the depth units)")
    try:
        meta = scipy.io.loadmat(str(path), variable_names=["intrinsic_matrix", "factor_depth"])
    except (ValueError, OSError, TypeError) as exc:  # scipy's errors for a corrupt .mat
        raise ValueError(f"{path}: not a readable .mat file ({str(exc).splitlines()[0]})") from None
    if "factor_depth" not in meta:
        raise ValueError(f"{path}: no 'factor_depth' (raw depth units per metre)")
    factor = np.asarray(meta["factor_depth"], dtype=np.float64).reshape(-1)
    if factor.size != 1 or not np.isfinite(factor[0]) or factor[0] <= 0:
        raise ValueError(f"{path}: 'factor_depth' must be one positive number, "
                         f"got {factor.tolist()}")
    if "intrinsic_matrix" in meta:
        K = np.asarray(meta["intrinsic_matrix"], dtype=np.float64)
    else:
        camk = cam_dir / "camK.npy"
        if not camk.is_file():
            raise ValueError(f"{path}: no 'intrinsic_matrix' and no {camk.name}")
        K = np.asarray(np.load(camk, allow_pickle=False), dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{path}: intrinsic_matrix must be (3, 3), got {K.shape}")
    return K, float(factor[0])


def _cam2base(cam_dir: Path, view: int) -> np.ndarray | None:
    """``cam0_wrt_table @ camera_poses[view]``, or None when either file is absent."""
    poses_path, align_path = cam_dir / "camera_poses.npy", cam_dir / "cam0_wrt_table.npy"
    if not (poses_path.is_file() and align_path.is_file()):
        return None
    try:
        poses = np.asarray(np.load(poses_path, allow_pickle=False), dtype=np.float64)
        align = np.asarray(np.load(align_path, allow_pickle=False), dtype=np.float64)
    except (ValueError, OSError) as exc:
        raise ValueError(f"{cam_dir}: cannot read the camera poses ({exc})") from None
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or view >= poses.shape[0]:
        raise ValueError(f"{poses_path}: must be (views, 4, 4) with view {view}, got {poses.shape}")
    if align.shape != (4, 4):
        raise ValueError(f"{align_path}: must be (4, 4), got {align.shape}")
    T = align @ poses[view]
    # The poses are stored as float32: re-orthonormalise a rotation that is off by rounding only.
    R = T[:3, :3]
    u, _, vt = np.linalg.svd(R)
    Rn = u @ vt
    if np.linalg.det(Rn) < 0 or np.abs(R - Rn).max() > MAX_POSE_DEVIATION:
        raise ValueError(f"{cam_dir}: camera pose of view {view} is not a rotation")
    T[:3, :3] = Rn
    return T


def read_graspnet_frame(scenes_root: str | Path, scene_id: int, camera: str, view: int) -> Frame:
    """Read one view of one scene as a :class:`~geosuction.frame.Frame`.

    Parameters
    ----------
    scenes_root : path
        The ``scenes`` folder.
    scene_id : int
        0-189.
    camera : {"kinect", "realsense"}
    view : int
        0-255.

    Returns
    -------
    Frame
        ``rgb`` (H, W, 3) uint8 RGB; ``depth_m`` (H, W) float32 metres
        (``raw / factor_depth``, 0 invalid); ``intrinsics`` from the view's
        ``intrinsic_matrix``; one mask per object in the label image, labelled
        with its GraspNet object id (``"%03d"``); ``cam2base`` the camera in the
        table frame (None without the pose files); ``meta`` with ``dataset``,
        ``scene_id``, ``camera``, ``view``, ``object_ids``, ``factor_depth``.

    Raises ``ValueError`` naming the file for a missing or unreadable file or a
    mismatch of sizes.
    """
    _check_camera(camera)
    cam_dir = Path(scenes_root) / f"scene_{int(scene_id):04d}" / camera
    name = f"{int(view):04d}"
    bgr = _image(cam_dir / "rgb" / f"{name}.png", cv2.IMREAD_COLOR, "rgb")
    raw = _image(cam_dir / "depth" / f"{name}.png", cv2.IMREAD_UNCHANGED, "depth")
    label = _image(cam_dir / "label" / f"{name}.png", cv2.IMREAD_UNCHANGED, "label")
    depth_path = cam_dir / "depth" / f"{name}.png"
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise ValueError(f"{depth_path}: depth must be a 16-bit single-channel PNG, "
                         f"got {raw.dtype} {raw.shape}")
    if label.ndim != 2 or label.dtype.kind != "u":
        raise ValueError(f"{cam_dir / 'label' / (name + '.png')}: label must be a single-channel "
                         f"integer PNG, got {label.dtype} {label.shape}")
    if bgr.shape[:2] != raw.shape or label.shape != raw.shape:
        raise ValueError(f"{cam_dir}: view {name}: rgb {bgr.shape[:2]}, depth {raw.shape} and "
                         f"label {label.shape} differ in size")
    K, factor = _meta(cam_dir / "meta" / f"{name}.mat", cam_dir)
    h, w = raw.shape
    try:
        intrinsics = Intrinsics.from_K(K, width=w, height=h)
    except ValueError as exc:
        raise ValueError(f"{cam_dir / 'meta' / (name + '.mat')}: {exc}") from None
    values = np.unique(label)
    values = values[values > 0]
    masks = label[None, :, :] == values[:, None, None]
    object_ids = [int(v) - 1 for v in values]
    meta = {"source": str(depth_path), "dataset": "graspnet", "scene_id": int(scene_id),
            "camera": camera, "view": int(view), "object_ids": object_ids,
            "factor_depth": factor}
    try:
        return Frame(
            rgb=np.ascontiguousarray(bgr[..., ::-1]),
            depth_m=raw.astype(np.float32) / np.float32(factor),
            intrinsics=intrinsics,
            masks=masks,
            labels=tuple(f"{i:03d}" for i in object_ids),
            cam2base=_cam2base(cam_dir, int(view)),
            meta=meta,
        )
    except ValueError as exc:
        raise ValueError(f"{depth_path}: {exc}") from None


def _load(frame_id_: str, *, root: str) -> Frame:
    scene_id, camera, view = parse_frame_id(frame_id_)
    return read_graspnet_frame(root, scene_id, camera, view)


def _views_on_disk(cam_dir: Path) -> list[int]:
    out = []
    depth_dir = cam_dir / "depth"
    if depth_dir.is_dir():
        for p in depth_dir.iterdir():
            if (p.suffix == ".png" and p.stem.isdigit() and len(p.stem) == 4
                    and int(p.stem) < N_VIEWS):
                out.append(int(p.stem))
    return sorted(out)


def graspnet_source(path: str | Path, *, scenes=None, camera: str = "realsense",
                    views=None) -> Source:
    """The views of some scenes, for one camera, as a lazy :class:`Source`.

    Parameters
    ----------
    path : path
        The dataset root or its ``scenes`` folder.
    scenes : "100-129", int or ints, optional
        Scene ids (0-189); default every ``scene_NNNN`` folder with ``camera``.
        A selected scene without its folder raises ``ValueError``.
    camera : {"kinect", "realsense"}
    views : "0-255", int or ints, optional
        Default: the views whose depth image is on disk (each scene's own).
        Given explicitly, a view whose files are missing is a bad frame
        (reported when it is read).

    Frame ids are ``"scene_%04d/<camera>/%04d"``; :meth:`Source.load` reads one.
    """
    _check_camera(camera)
    root = find_scenes_root(path)
    if root is None:
        raise ValueError(f"{path}: no GraspNet scenes here (expected scene_NNNN folders in it "
                         "or in its 'scenes' folder)")
    on_disk = sorted(int(m.group(1)) for c in root.iterdir()
                     if (m := _SCENE_DIR.match(c.name)) and (c / camera).is_dir())
    if scenes is None:
        scene_ids = tuple(s for s in on_disk if s < N_SCENES)
        if not scene_ids:
            raise ValueError(f"{root}: no scene has a {camera!r} folder")
    else:
        scene_ids = parse_ids(scenes, "scenes", lo=0, hi=N_SCENES - 1)
        missing = sorted(set(scene_ids) - set(on_disk))
        if missing:
            raise ValueError(f"{root}: scenes {format_ids(missing)} have no "
                             f"scene_NNNN/{camera} folder")
    view_ids = None if views is None else parse_ids(views, "views", lo=0, hi=N_VIEWS - 1)
    ids = []
    for s in scene_ids:
        vs = _views_on_disk(root / f"scene_{s:04d}" / camera) if view_ids is None else view_ids
        ids.extend(frame_id(s, camera, v) for v in vs)
    query = f"scenes={format_ids(scene_ids)}&camera={camera}"
    if view_ids is not None:
        query += f"&views={format_ids(view_ids)}"
    return Source(uri=f"graspnet:{root}?{query}", kind="graspnet", ids=tuple(ids),
                  loader=functools.partial(_load, root=str(root)),
                  info={"root": str(root), "scenes": scene_ids, "camera": camera,
                        "views": view_ids})
