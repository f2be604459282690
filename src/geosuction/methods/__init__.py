"""The scoring methods, one module each, registered in one place.

A method is a :class:`~geosuction.methods.base.Method`: a name, a frozen
parameter dataclass, ``estimate`` (normals and a raw flatness statistic for
one object) and ``flatness`` (the statistic to f in [0, 1]). The pipeline
knows no method by name; it looks it up here. Adding a method is one module
plus one line below (see ``docs/methods.md``).
"""

from __future__ import annotations

from . import knn, ransac, sobel
from .base import Method, ObjectContext, SurfaceEstimate

__all__ = ["METHODS", "Method", "ObjectContext", "SurfaceEstimate", "register"]

#: name -> Method, in the order they are listed by the CLI.
METHODS: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add a method to :data:`METHODS` (its name must be new); returns it."""
    if not isinstance(method, Method):
        raise TypeError(f"register takes a Method, got {type(method).__name__}")
    if method.name in METHODS:
        raise ValueError(f"a method named {method.name!r} is already registered")
    METHODS[method.name] = method
    return method


register(knn.METHOD)
register(sobel.METHOD)
register(ransac.METHOD)
