"""Optional adapters at the edges: one module per extra.

Nothing here is imported by ``import geosuction``. Each module raises an
``ImportError`` naming the extra to install when its dependency is missing
(:func:`require` words that message, the same for every adapter).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["require"]


@contextmanager
def require(adapter: str, needs: str, extra: str, hint: str = "") -> Iterator[None]:
    """Turn an ``ImportError`` in the block into one naming the extra to install.

    >>> with require("geosuction.adapters.vlm", "google-genai", "vlm"):  # doctest: +SKIP
    ...     from google import genai

    raises ``ImportError("geosuction.adapters.vlm needs google-genai: pip install
    'geosuction[vlm]'")`` (the original error chained) when google-genai is missing.
    ``hint`` is appended to the message as is (e.g. a system package).
    """
    try:
        yield
    except ImportError as exc:
        raise ImportError(
            f"{adapter} needs {needs}: pip install 'geosuction[{extra}]'{hint}"
        ) from exc
