"""Frame sources (GraspNet / SuctionNet scenes, folders of ``.npz``, RealSense
recordings) and the SuctionNet-1Billion export. See ``docs/datasets.md``.

Every source is a lazy :class:`Source` of ``(frame_id, Frame)`` pairs:

>>> from geosuction.datasets import open_source  # doctest: +SKIP
>>> uri = "graspnet:/data/graspnet/scenes?scenes=100-129&camera=realsense"
>>> src = open_source(uri)  # doctest: +SKIP
>>> for frame_id, frame in src:  # doctest: +SKIP
...     print(frame_id, frame.n_objects, frame.labels)

Importing this package reads nothing and imports no optional extra (a
recording's adapter is imported when the recording is played).
"""

from .base import Source, format_ids, parse_ids
from .graspnet import CAMERAS, N_SCENES, N_VIEWS, graspnet_source, read_graspnet_frame
from .npz import npz_source
from .recording import recording_source
from .sources import open_source
from .suctionnet import (
    check_dump,
    export_suctionnet,
    split_for_scene,
    suction_array,
    suctionnet_params,
    suctionnet_path,
    write_suctionnet_view,
)

__all__ = [
    "Source", "open_source", "graspnet_source", "read_graspnet_frame", "npz_source",
    "recording_source", "parse_ids", "format_ids", "CAMERAS", "N_SCENES", "N_VIEWS",
    "export_suctionnet", "suction_array", "suctionnet_path", "write_suctionnet_view",
    "split_for_scene", "suctionnet_params", "check_dump",
]
