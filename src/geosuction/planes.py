"""0.1 import path of the support-plane fit; it now lives in :mod:`geosuction.scene`."""

from .scene import Plane, fit_support_plane

__all__ = ["Plane", "fit_support_plane"]
