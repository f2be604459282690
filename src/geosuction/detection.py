"""Deprecated: moved to :mod:`geosuction.perception` (0.2); this name is removed in 0.4.

Every public name of :mod:`geosuction.perception` is still reachable here, and
each access warns (``DeprecationWarning``) naming its new home::

    from geosuction.perception import detect_frame, Detection   # new code
"""

from __future__ import annotations

import warnings
from typing import Any

from . import perception as _new

__all__: list[str] = []  # nothing is exported on purpose: star imports get nothing old


def __getattr__(name: str) -> Any:
    if name in _new.__all__:
        warnings.warn(f"geosuction.detection is deprecated; use geosuction.perception.{name}",
                      DeprecationWarning, stacklevel=2)
        return getattr(_new, name)
    raise AttributeError(f"module 'geosuction.detection' has no attribute {name!r} "
                         "(it moved to geosuction.perception)")
