"""Input checks shared by the evaluation's parameter dataclasses (seal, wrench, real frames)."""

from __future__ import annotations

import math
from collections.abc import Iterable

__all__ = ["check_positive_fields"]


def check_positive_fields(obj: object, names: Iterable[str], owner: str = "") -> None:
    """``ValueError`` naming the first field of ``names`` on ``obj`` that is not a finite
    number > 0 (``owner``, e.g. ``"SealCheck."``, is put before the name)."""
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{owner}{name} must be a positive number, got {value!r}")
