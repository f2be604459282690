"""Deprecated: the SuctionNet-1Billion export moved to :mod:`geosuction.datasets.suctionnet`
(0.2); this name is removed in 0.4. Each access warns (``DeprecationWarning``) naming the
new home."""

from __future__ import annotations

import warnings
from typing import Any

_MOVED = ("DIRECTIONS", "export_suctionnet", "suction_array", "suctionnet_path",
          "write_suctionnet_view")
__all__: list[str] = []


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        warnings.warn(f"geosuction.evaluate.export is deprecated; use "
                      f"geosuction.datasets.suctionnet.{name}", DeprecationWarning, stacklevel=2)
        from ..datasets import suctionnet

        return getattr(suctionnet, name)
    raise AttributeError(f"module 'geosuction.evaluate.export' has no attribute {name!r} "
                         "(it moved to geosuction.datasets.suctionnet)")
