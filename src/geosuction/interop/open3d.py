"""Open3D geometry of a result: a point cloud coloured by score and a cup mesh at each grasp.

Needs the ``sim`` extra (``pip install 'geosuction[sim]'``); Open3D is
imported when this module is, never by ``import geosuction``. Frames *from*
Open3D (``RGBDImage``, organisable ``PointCloud``) need no import:
:meth:`geosuction.Frame.from_open3d`, re-exported here as
:func:`frame_from_open3d`.

>>> import open3d as o3d                                     # doctest: +SKIP
>>> from geosuction.interop.open3d import to_open3d          # doctest: +SKIP
>>> o3d.visualization.draw_geometries(to_open3d(result, frame))  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..cloud import depth_to_points
from ..frame import Frame
from ..result import FrameResult, Grasp

try:
    import open3d as o3d
except ImportError as exc:  # pragma: no cover - exercised without the extra
    raise ImportError(
        "geosuction.interop.open3d needs Open3D: pip install 'geosuction[sim]'"
    ) from exc

__all__ = ["cup_mesh", "frame_from_open3d", "score_cloud", "to_open3d"]

#: :meth:`geosuction.Frame.from_open3d` under a functional name.
frame_from_open3d = Frame.from_open3d

#: Cup colours (RGB in [0, 1]): a selected grasp, a fallback, a candidate.
GRASP_COLOR = (0.16, 0.86, 0.16)
FALLBACK_COLOR = (0.9, 0.16, 0.16)
CANDIDATE_COLOR = (1.0, 0.59, 0.0)


def score_cloud(
    result: FrameResult, frame: Frame, *, context_dim: float = 0.6
) -> o3d.geometry.PointCloud:
    """The frame's valid pixels as a point cloud, scored pixels coloured by score.

    Parameters
    ----------
    result : FrameResult
        Its ``score_map`` ((H, W), NaN outside the scored masks) colours the
        points with OpenCV's *turbo* map (blue 0 to red 1), as the overlay does.
    frame : Frame
        The frame that was scored; gives the points (camera frame, metres)
        and the colour of the unscored points (its RGB times ``context_dim``).

    Returns
    -------
    open3d.geometry.PointCloud
        One point per valid pixel, in row-major pixel order.
    """
    if not isinstance(result, FrameResult):
        raise TypeError(f"result must be a FrameResult, got {type(result).__name__}")
    if not isinstance(frame, Frame):
        raise TypeError(f"frame must be a Frame, got {type(frame).__name__}")
    points, valid = depth_to_points(frame.depth_m, frame.intrinsics)
    colors = frame.rgb.astype(np.float64) * (float(context_dim) / 255.0)
    smap = result.score_map
    if smap is not None:
        if smap.shape != frame.shape:
            raise ValueError(
                f"result.score_map is {smap.shape[1]}x{smap.shape[0]} but the frame is "
                f"{frame.shape[1]}x{frame.shape[0]}: score this frame"
            )
        scored = np.isfinite(smap)
        s8 = np.clip(np.nan_to_num(smap) * 255.0, 0, 255).astype(np.uint8)
        heat = cv2.applyColorMap(s8, cv2.COLORMAP_TURBO)[..., ::-1].astype(np.float64) / 255.0
        colors[scored] = heat[scored]
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points[valid].astype(np.float64))
    cloud.colors = o3d.utility.Vector3dVector(colors[valid])
    return cloud


def cup_mesh(
    grasp: Grasp,
    cup_diameter_m: float,
    *,
    height_m: float = 0.005,
    color: tuple[float, float, float] | None = None,
    resolution: int = 32,
) -> o3d.geometry.TriangleMesh:
    """The suction cup at ``grasp`` as a cylinder (a disk when ``height_m`` is small).

    The cylinder's axis is the grasp's approach (its z-axis); its far face lies
    on the contact point and it stands ``height_m`` out of the surface, towards
    the camera, so it stays visible over the cloud.

    Parameters
    ----------
    grasp : Grasp
    cup_diameter_m : float, metres
    height_m : float, metres
    color : (r, g, b) in [0, 1], optional
        Default: green, red for a fallback grasp.
    """
    if not isinstance(grasp, Grasp):
        raise TypeError(f"grasp must be a Grasp, got {type(grasp).__name__}")
    d = float(cup_diameter_m)
    h = float(height_m)
    if not (np.isfinite(d) and d > 0):
        raise ValueError(f"cup_diameter_m must be a positive number of metres, got {cup_diameter_m}")
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"height_m must be a positive number of metres, got {height_m}")
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=0.5 * d, height=h,
                                                     resolution=int(resolution))
    lift = np.eye(4)
    lift[2, 3] = -0.5 * h  # the cylinder is centred on its axis; z points into the object
    mesh.transform(np.asarray(grasp.grasp2cam, dtype=np.float64) @ lift)
    mesh.compute_vertex_normals()
    rgb = color if color is not None else (FALLBACK_COLOR if grasp.fallback else GRASP_COLOR)
    mesh.paint_uniform_color(np.asarray(rgb, dtype=np.float64))
    return mesh


def to_open3d(
    result: FrameResult,
    frame: Frame,
    *,
    candidates: bool = False,
    cup_height_m: float = 0.005,
) -> list[Any]:
    """Open3D geometry of a scored frame, ready for ``draw_geometries``.

    Parameters
    ----------
    result : FrameResult
        What :func:`geosuction.score_frame` returned for ``frame``.
    frame : Frame
    candidates : bool
        Also draw every ranked alternative (orange, half height).
    cup_height_m : float, metres
        Height of each cup cylinder.

    Returns
    -------
    list
        ``[cloud, cup, cup, ...]``: the :func:`score_cloud`, then one
        :func:`cup_mesh` per object with a grasp (in object order), then the
        candidates when asked. Camera frame (OpenCV axes), metres.
    """
    geoms: list[Any] = [score_cloud(result, frame)]
    cup_d = float(result.params.get("cup_diameter_m", 0.015))
    for obj in result.objects:
        if obj.grasp is not None:
            geoms.append(cup_mesh(obj.grasp, cup_d, height_m=cup_height_m))
    if candidates:
        for obj in result.objects:
            for cand in obj.candidates[1:]:
                geoms.append(cup_mesh(cand, cup_d, height_m=0.5 * cup_height_m,
                                      color=CANDIDATE_COLOR))
    return geoms
