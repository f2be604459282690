"""The table ``geosuction score`` prints: fixed columns, a unit in every numeric header.

The frame column is as wide as the longest frame name of the run (known before
scoring starts), up to :data:`MAX_NAME`; a longer name keeps its start and end
around ``...``. Every other column has a fixed width, so the rows of a run stay
aligned however its frames finish.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from ..overlay import short_reason
from ..result import FrameResult

__all__ = ["MAX_NAME", "ResultTable", "ellipsize"]

#: The widest frame column (characters).
MAX_NAME = 40

#: (header, width or None = from the data, alignment)
_COLUMNS = (
    ("frame", None, "<"),
    ("obj", 3, ">"),
    ("label", 12, "<"),
    ("method", 6, "<"),
    ("pixel u,v (px)", 10, ">"),
    ("point x,y,z (mm)", 22, ">"),
    ("score (0-1)", 11, ">"),
    ("flat (0-1)", 10, ">"),
    ("tilt (deg)", 10, ">"),
)
_SEP = "  "


def ellipsize(text: str, width: int) -> str:
    """``text`` cut to ``width`` characters, keeping its start and end around ``...``."""
    if len(text) <= width:
        return text
    if width <= 3:
        return text[:width]
    keep = width - 3
    head = (keep + 1) // 2
    return text[:head] + "..." + text[len(text) - (keep - head):]


@dataclass
class ResultTable:
    """Header and rows for results, with the frame column sized from ``names``.

    Parameters
    ----------
    names : iterable of str
        The display names of every frame the run will print (a recording's frames
        are ``<name>#<k>``: pass the longest such name).
    """

    names: Iterable[str] = ()

    def __post_init__(self) -> None:
        longest = max((len(n) for n in self.names), default=0)
        self.name_width = max(len("frame"), min(MAX_NAME, longest))
        self.widths = [self.name_width if w is None else max(w, len(h))
                       for h, w, _ in _COLUMNS]

    @property
    def spans(self) -> list[tuple[int, int]]:
        """``(start, end)`` character positions of each column (the note follows the last)."""
        out, pos = [], 0
        for w in self.widths:
            out.append((pos, pos + w))
            pos += w + len(_SEP)
        return out

    def _line(self, cells: list[str], note: str) -> str:
        parts = []
        for text, width, (_, _, align) in zip(cells, self.widths, _COLUMNS):
            text = ellipsize(text, width)
            parts.append(f"{text:<{width}}" if align == "<" else f"{text:>{width}}")
        return (_SEP.join(parts) + _SEP + note).rstrip()

    def header(self) -> str:
        """The header line: every numeric column names its unit."""
        return self._line([h for h, _, _ in _COLUMNS], "note")

    def rows(self, name: str, result: FrameResult) -> list[str]:
        """One line per object of ``result`` (frame ``name``)."""
        lines = []
        for o in result.objects:
            head = [name, str(o.index), o.label or "-", result.method]
            g = o.grasp
            if g is None:
                lines.append(self._line(head + ["-"] * 5, f"no grasp: {o.reason}"))
                continue
            x, y, z = (1e3 * g.point_m).tolist()
            lines.append(self._line(
                head + [f"{g.pixel_uv[0]},{g.pixel_uv[1]}", f"{x:.1f},{y:.1f},{z:.1f}",
                        f"{g.score:.2f}", f"{g.flatness:.2f}", f"{g.tilt_deg:.1f}"],
                f"fallback ({short_reason(o.reason) or '< s_min'})" if g.fallback else ""))
        return lines
