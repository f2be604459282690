"""The robot cell: its configuration (TOML), the arm's limits and the UR pose math.

An edge module beside the adapters (``import geosuction`` does not import
it); it needs only numpy, scipy and the standard library and imports no
adapter, so :mod:`geosuction.adapters.ur` and the hardware CLI both build on
it.

- :mod:`.config`: :class:`CellConfig`, :class:`Conveyor`, :func:`load_cell_config`;
- :mod:`.limits`: the arm's published limits (:data:`UR10E`);
- :mod:`.poses`: UR pose <-> (4, 4) transform, rotations by scipy.
"""

from .config import CellConfig, Conveyor, cell_config_from_mapping, load_cell_config
from .limits import UR10E, ArmLimits
from .poses import check_pose, matrix_to_pose, matrix_to_rotvec, pose_to_matrix, rotvec_to_matrix

__all__ = [
    "UR10E",
    "ArmLimits",
    "CellConfig",
    "Conveyor",
    "cell_config_from_mapping",
    "check_pose",
    "load_cell_config",
    "matrix_to_pose",
    "matrix_to_rotvec",
    "pose_to_matrix",
    "rotvec_to_matrix",
]
