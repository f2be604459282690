"""Synthetic deformed cartons on a conveyor or a table, rendered like a RealSense D455 or D435 (extra ``sim``).

The paper's conditions (:func:`compose_scene`, :func:`single_carton_scene`: a
D455 looking down at a belt) and the field suite's (:func:`field_scene`:
oblique, close-range D435 views of tabletops and belts, and
:mod:`~geosuction.synth.mask_errors` for realistic mask errors), and
see-through or specular targets (:func:`material_scene`, :func:`material_suite`;
objects marked ``SceneObject(..., material="transparent")`` or ``"specular"``,
measured as :class:`MaterialModel` says).

Rendering and ray casting use Open3D's ``RaycastingScene``. The package is
importable only with the ``sim`` extra: without ``open3d`` installed,
``import geosuction.synth`` raises ``ImportError("... pip install
'geosuction[sim]'")``. ``open3d`` itself is still imported only when something
is rendered (the import checks that it is installed, not that it loads).

>>> from geosuction import synth  # doctest: +SKIP
>>> scene = synth.compose_scene(4, 1, rng=7)  # doctest: +SKIP
>>> frame, truth = synth.render_scene(scene, rng=7)  # doctest: +SKIP
"""

from . import _require  # noqa: F401  (first: without the sim extra this raises ImportError)
from .camera import (
    DepthNoiseModel,
    MaterialModel,
    apply_depth_noise,
    axial_sigma_m,
    d435_intrinsics,
    d455_intrinsics,
    shade_rgb,
)
from .cartons import (
    CARTON_SIZES,
    LEVELS,
    CartonSpec,
    make_carton,
    make_distractor,
    rest_on_conveyor,
)
from .field import field_scene, material_scene, material_suite
from .mask_errors import MASK_ERRORS, bleed_mask, dilate_mask, erode_mask, jitter_mask, random_mask_error
from .mesh import Mesh
from .raycast import MeshRaycaster, require_open3d
from .scene import (
    MATERIALS,
    CleanRender,
    Scene,
    SceneObject,
    camera_pose,
    compose_scene,
    look_at_pose,
    noisy_frame,
    render_clean,
    render_scene,
    single_carton_scene,
)

__all__ = [
    "CARTON_SIZES",
    "LEVELS",
    "CartonSpec",
    "MASK_ERRORS",
    "MATERIALS",
    "CleanRender",
    "DepthNoiseModel",
    "MaterialModel",
    "Mesh",
    "MeshRaycaster",
    "Scene",
    "SceneObject",
    "apply_depth_noise",
    "axial_sigma_m",
    "bleed_mask",
    "camera_pose",
    "compose_scene",
    "d435_intrinsics",
    "d455_intrinsics",
    "dilate_mask",
    "erode_mask",
    "field_scene",
    "jitter_mask",
    "look_at_pose",
    "make_carton",
    "make_distractor",
    "material_scene",
    "material_suite",
    "noisy_frame",
    "random_mask_error",
    "render_clean",
    "render_scene",
    "require_open3d",
    "rest_on_conveyor",
    "shade_rgb",
    "single_carton_scene",
]
