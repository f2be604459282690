"""0.1 import path of offline segmentation; it now lives in :mod:`geosuction.scene`."""

from .scene import depth_edges, segment_objects, support_plane_from_points

__all__ = ["depth_edges", "segment_objects", "support_plane_from_points"]
