"""The SuctionNet-1Billion export moved to :mod:`geosuction.datasets.suctionnet`; re-exported here."""

from ..datasets.suctionnet import (  # noqa: F401
    DIRECTIONS,
    export_suctionnet,
    suction_array,
    suctionnet_path,
    write_suctionnet_view,
)

__all__ = ["DIRECTIONS", "export_suctionnet", "suction_array", "suctionnet_path", "write_suctionnet_view"]
