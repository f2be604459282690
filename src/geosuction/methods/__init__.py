"""The scoring methods, one module each, registered in one place.

A method is a :class:`~geosuction.methods.base.Method`: a name, a frozen
parameter dataclass, ``estimate`` (normals and a raw flatness statistic for
one object) and ``flatness`` (the statistic to f in [0, 1]). The pipeline
knows no method by name; it looks it up here. Adding a method is one module
plus one line below (see ``docs/methods.md``), or, from outside the package,
one :func:`register` call: every command's ``--method`` choice, every
validator and every experiment table reads :data:`METHODS` (and
:func:`label` for the name a table prints), so nothing else changes.
"""

from __future__ import annotations

from . import knn, ransac, sobel
from .base import Method, ObjectContext, SurfaceEstimate

__all__ = ["METHODS", "Method", "ObjectContext", "SurfaceEstimate", "label", "register",
           "unregister"]

#: name -> Method, in the order they are listed by the CLI.
METHODS: dict[str, Method] = {}
#: name -> the name tables print ("KNN"); a method registered without one prints its name.
LABELS: dict[str, str] = {}


def register(method: Method, *, label: str | None = None) -> Method:
    """Add a method to :data:`METHODS` (its name must be new, a word of letters, digits
    and ``_``, and not ``all``); ``label`` is what tables print (default: the name).
    Returns the method."""
    if not isinstance(method, Method):
        raise TypeError(f"register takes a Method, got {type(method).__name__}")
    name = method.name
    if not (isinstance(name, str) and name.isidentifier() and name != "all"):
        raise ValueError(f"a method name must be a word (letters, digits, _) other than "
                         f"'all', got {name!r}")
    if name in METHODS:
        raise ValueError(f"a method named {name!r} is already registered")
    METHODS[name] = method
    LABELS[name] = label or name
    return method


def unregister(name: str) -> Method:
    """Remove a method registered with :func:`register` and return it (tests, plugins)."""
    if name not in METHODS:
        raise ValueError(f"no method named {name!r} is registered; known: {', '.join(METHODS)}")
    LABELS.pop(name, None)
    return METHODS.pop(name)


def label(name: str) -> str:
    """The name tables print for method ``name`` ("KNN", "Sobel", "RANSAC", ...)."""
    return LABELS.get(name, name)


register(knn.METHOD, label="KNN")
register(sobel.METHOD, label="Sobel")
register(ransac.METHOD, label="RANSAC")
