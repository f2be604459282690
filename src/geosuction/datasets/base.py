"""The :class:`Source`: a lazy, picklable collection of frames with an id each.

A source never reads a frame before it is asked for: iterating yields
``(frame_id, Frame)`` pairs one at a time, and a source whose ids are known up
front (a GraspNet split, a folder of ``.npz``) also loads a single frame by id
(:meth:`Source.load`), which is what a batch worker on another machine calls
with nothing but the pickled source and an id.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..frame import Frame

__all__ = ["Source", "parse_ids", "format_ids"]


@dataclass(frozen=True, eq=False)
class Source:
    """Frames from one place, read lazily.

    Attributes
    ----------
    uri : str
        What :func:`geosuction.datasets.open_source` was given (normalised).
    kind : {"graspnet", "npz", "recording"}
    ids : tuple of str or None
        Every frame id in order, known without reading a frame; None for a
        recording (its frames are only known by playing it).
    loader : callable(frame_id) -> Frame, optional
        Reads one frame; picklable (a module-level function or a
        ``functools.partial`` of one). Raises ``ValueError`` naming the file.
    player : callable() -> iterator of (frame_id, Frame), optional
        Plays the frames in order (recordings).
    info : mapping
        Provenance: ``root``, ``scenes``, ``camera``, ``views`` (graspnet), ``paths``.
    """

    uri: str
    kind: str
    ids: tuple[str, ...] | None
    loader: Callable[[str], Frame] | None = None
    player: Callable[[], Iterator[tuple[str, Frame]]] | None = None
    info: Mapping[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        if self.ids is None:
            raise TypeError(f"{self.uri}: the number of frames of a {self.kind} is known only "
                            "once it has been played")
        return len(self.ids)

    @property
    def n_frames(self) -> int | None:
        """Number of frames, or None when it is not known before playing."""
        return None if self.ids is None else len(self.ids)

    def __iter__(self) -> Iterator[tuple[str, Frame]]:
        return self.items()

    def items(self, on_error: Callable[[str, ValueError], None] | None = None
              ) -> Iterator[tuple[str, Frame]]:
        """Yield ``(frame_id, Frame)`` lazily, in order.

        A frame that cannot be read raises ``ValueError`` (naming the file), or,
        with ``on_error``, is reported as ``on_error(frame_id, exc)`` and
        skipped. A recording is played in one pass; a broken recording raises.
        """
        if self.ids is None:
            if self.player is None:
                raise ValueError(f"{self.uri}: source has neither ids nor a player")
            yield from self.player()
            return
        for frame_id in self.ids:
            try:
                frame = self.loader(frame_id)
            except ValueError as exc:
                if on_error is None:
                    raise
                on_error(frame_id, exc)
                continue
            yield frame_id, frame

    def load(self, frame_id: str) -> Frame:
        """Read the one frame ``frame_id`` (not for recordings: they play in order)."""
        if self.loader is None or self.ids is None:
            raise ValueError(f"{self.uri}: frames of a {self.kind} can only be played in order, "
                             "not loaded one by one")
        if frame_id not in self.ids:
            raise ValueError(f"{self.uri}: no frame {frame_id!r} in this source")
        return self.loader(frame_id)


_RANGE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


def parse_ids(text: str | int | Iterable[int], name: str, *, lo: int, hi: int) -> tuple[int, ...]:
    """Sorted unique integers from ``"100-129,140"`` (inclusive ranges), an int or ints.

    Every bound is checked before a range is expanded, so the work and memory
    are those of at most ``hi - lo + 1`` values whatever the text asks for
    (``"0-100000000"`` is refused at once, naming the range).

    Raises ``ValueError`` naming ``name`` for bad syntax, an empty selection or a
    value outside ``[lo, hi]``.
    """
    values: set[int] = set()

    def check(v: int, what: object) -> int:
        if not lo <= v <= hi:
            shown = repr(what) if isinstance(what, str) else str(what)
            raise ValueError(f"{name} must be in {lo}-{hi}, got {shown}")
        return v

    if isinstance(text, bool):
        raise ValueError(f"{name} must be integers or ranges like '100-129', got {text!r}")
    if isinstance(text, int):
        values.add(check(text, text))
    elif isinstance(text, str):
        for part in text.split(","):
            m = _RANGE.match(part)
            if m is None:
                shown = text if len(text) <= 80 else text[:77] + "..."
                raise ValueError(f"{name} must be integers or ranges like '100-129,140', "
                                 f"got {shown!r}")
            digits = (m.group(1), m.group(2) if m.group(2) is not None else m.group(1))
            if any(len(d) > 9 for d in digits):  # past any bound; int() of 10^4 digits is slow
                raise ValueError(f"{name} must be in {lo}-{hi}, got {part.strip()[:40]!r}")
            a, b = int(digits[0]), int(digits[1])
            if b < a:
                raise ValueError(f"{name}: range {part.strip()!r} runs backwards")
            check(a, part.strip() if a != b else a)
            check(b, part.strip())
            values.update(range(a, b + 1))
    else:
        for v in text:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"{name} must be integers, got {v!r}")
            values.add(check(int(v), v))
    if not values:
        raise ValueError(f"{name}: empty selection {text!r}")
    return tuple(sorted(values))


def format_ids(values: Iterable[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0-2,5"`` (the inverse of :func:`parse_ids`)."""
    vs = sorted(set(int(v) for v in values))
    parts: list[str] = []
    i = 0
    while i < len(vs):
        j = i
        while j + 1 < len(vs) and vs[j + 1] == vs[j] + 1:
            j += 1
        parts.append(str(vs[i]) if i == j else f"{vs[i]}-{vs[j]}")
        i = j + 1
    return ",".join(parts)
