"""Moved to :mod:`geosuction.perception`; this re-export keeps the 0.1 import path working.

Nothing in the package imports it any more. New code:
``from geosuction.perception import detect_frame, Detection, ...``.
"""

# The shim re-exports every public name of the package, so the two lists cannot drift.
from .perception import *
from .perception import __all__  # noqa: F401
