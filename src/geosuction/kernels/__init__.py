"""Compiled kernels, used where a benchmark shows they pay (docs/performance.md).

The kernels are numba functions compiled on first use (cached on disk, so a
later process pays only the load); each has a numpy/OpenCV reference that
gives the same result to rounding and is used when numba is not installed or
``GEOSUCTION_KERNELS=numpy`` is set. ``import geosuction`` never imports
numba: the first call of a kernel does.

>>> from geosuction import kernels
>>> kernels.backend() in ("numba", "numpy")
True
"""

from __future__ import annotations

import logging
import os
import threading
import time
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = ["ENV", "backend", "compile_seconds", "compiled", "failure"]

#: Environment variable choosing the backend: ``numba`` (default when numba
#: imports) or ``numpy`` (the reference implementations).
ENV = "GEOSUCTION_KERNELS"

logger = logging.getLogger(__name__)
_lock = threading.Lock()
_module: ModuleType | None = None
_failed: str | None = None
_compile_s: float | None = None


def backend() -> str:
    """``"numba"`` when the compiled kernels are used, else ``"numpy"``."""
    return "numba" if compiled() is not None else "numpy"


def compiled() -> Any:
    """The compiled-kernel module, or None (numba missing, broken, or ``GEOSUCTION_KERNELS=numpy``)."""
    global _module, _failed, _compile_s
    choice = os.environ.get(ENV, "numba").strip().lower()
    if choice not in ("numba", "numpy"):
        raise ValueError(f"{ENV} must be 'numba' or 'numpy', got {choice!r}")
    if choice == "numpy":
        return None
    if _module is not None or _failed is not None:
        return _module
    with _lock:
        if _module is None and _failed is None:
            t = time.perf_counter()
            if not _cache_is_warm():
                logger.warning("compiling geosuction's numba kernels: once, about 10-20 s; "
                               "later runs load them from the cache")
            try:
                from . import _numba

                _numba.warm_up()
            except ImportError as exc:  # not installed: the reference path, silently
                _failed = f"{type(exc).__name__}: {exc}"
            except Exception as exc:  # noqa: BLE001 - installed but broken: say so, once
                _failed = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                warnings.warn(f"geosuction.kernels: the numba kernels failed to load ({_failed}); "
                              "using the numpy reference implementations", RuntimeWarning,
                              stacklevel=2)
            else:
                _module = _numba
                _compile_s = time.perf_counter() - t
    return _module


def _cache_is_warm() -> bool:
    """Whether numba's cache of the kernels is there (beside the module, or in NUMBA_CACHE_DIR)."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    # numba caches in NUMBA_CACHE_DIR when it is set, else beside the module (or,
    # where that is not writable, in a user cache this check does not look at).
    places = [Path(env)] if env else [Path(__file__).with_name("__pycache__")]
    for place in places:
        try:
            if next(place.rglob("_numba.*.nbi"), None) is not None:
                return True
        except OSError:
            continue
    return False


def compile_seconds() -> float | None:
    """Seconds the first :func:`compiled` call took (import, compile or cache load), or None."""
    compiled()
    return _compile_s


def failure() -> str | None:
    """Why the compiled kernels are not used (None when they are, or when not asked for)."""
    compiled()
    return _failed
