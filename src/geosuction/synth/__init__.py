"""Synthetic deformed cartons on a conveyor, rendered like a RealSense D455 (extra ``sim``).

Rendering and ray casting use Open3D's ``RaycastingScene``; ``open3d`` is
imported only when something is rendered, and a missing install raises
``ImportError("... pip install 'geosuction[sim]'")``.

>>> from geosuction import synth  # doctest: +SKIP
>>> scene = synth.compose_scene(4, 1, rng=7)  # doctest: +SKIP
>>> frame, truth = synth.render_scene(scene, rng=7)  # doctest: +SKIP
"""

from .camera import DepthNoiseModel, apply_depth_noise, axial_sigma_m, d455_intrinsics, shade_rgb
from .cartons import (
    CARTON_SIZES,
    LEVELS,
    CartonSpec,
    make_carton,
    make_distractor,
    rest_on_conveyor,
)
from .mesh import Mesh
from .raycast import MeshRaycaster, require_open3d
from .scene import (
    CleanRender,
    Scene,
    SceneObject,
    camera_pose,
    compose_scene,
    noisy_frame,
    render_clean,
    render_scene,
    single_carton_scene,
)

__all__ = [
    "CARTON_SIZES",
    "LEVELS",
    "CartonSpec",
    "CleanRender",
    "DepthNoiseModel",
    "Mesh",
    "MeshRaycaster",
    "Scene",
    "SceneObject",
    "apply_depth_noise",
    "axial_sigma_m",
    "camera_pose",
    "compose_scene",
    "d455_intrinsics",
    "make_carton",
    "make_distractor",
    "noisy_frame",
    "render_clean",
    "render_scene",
    "require_open3d",
    "rest_on_conveyor",
    "shade_rgb",
    "single_carton_scene",
]
