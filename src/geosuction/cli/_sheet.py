"""``geosuction score --contact-sheet PNG``: every overlay of a run as a tile on one page.

The overlays are rendered as for ``--overlay`` (in the workers); each is read
back as it arrives, shrunk to a tile and dropped, so a run holds only the
tiles. Without ``--overlay`` they go to a temporary directory that is removed
at the end.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["MAX_TILES", "TILE_WIDTH_PX", "ContactSheet"]

logger = logging.getLogger(__name__)

#: Tile width on the sheet (pixels) and the most tiles one sheet holds.
TILE_WIDTH_PX = 400
MAX_TILES = 400


def _counts(result: Any) -> str:
    picks = sum(1 for o in result.objects if o.grasp is not None and not o.grasp.fallback)
    falls = sum(1 for o in result.objects if o.grasp is not None and o.grasp.fallback)
    none = sum(1 for o in result.objects if o.grasp is None)
    parts = [f"{picks}/{len(result.objects)} picks"]
    if falls:
        parts.append(f"{falls} fallback{'s' * (falls != 1)}")
    if none:
        parts.append(f"{none} no grasp")
    return ", ".join(parts)


class ContactSheet:
    """Collects one tile per (frame, method) overlay and writes the sheet.

    Parameters
    ----------
    path : path
        The sheet PNG (written atomically by :meth:`write`).
    overlay : str or None
        The user's ``--overlay`` target; None: a temporary directory is used
        (:attr:`overlay_target`) and removed by :meth:`close`.
    """

    def __init__(self, path: str | Path, overlay: str | None) -> None:
        self.path = Path(path)
        self._tmp = None if overlay is not None else tempfile.mkdtemp(prefix="geosuction-sheet-")
        self.overlay_target = overlay if self._tmp is None else self._tmp + "/"
        self.tiles: list[np.ndarray] = []
        self.captions: list[str] = []
        self.preset = "default"
        self.s_min = 0.5
        self.dropped = 0

    def add(self, report: Any) -> None:
        """The tiles of one :class:`~geosuction.service.ScoreReport` (its overlays in
        result order; a failed overlay write leaves that result out)."""
        import cv2

        from ..overlay import preset_name, shrink_to_width

        by_method = {p.stem.rsplit("_", 1)[-1]: p for p in report.overlays}
        for res in report.results:
            png = by_method.get(res.method)
            if png is None and len(report.overlays) == len(report.results) == 1:
                png = report.overlays[0]  # a single frame: the --overlay path as given
            if png is None:
                continue
            if len(self.tiles) >= MAX_TILES:
                self.dropped += 1
            else:
                bgr = cv2.imread(str(png), cv2.IMREAD_COLOR)
                if bgr is not None:
                    self.tiles.append(np.ascontiguousarray(
                        shrink_to_width(bgr, TILE_WIDTH_PX)[..., ::-1]))
                    self.captions.append(f"{report.name} | {res.method} | {_counts(res)}")
                    self.preset = preset_name(res.params)
                    self.s_min = float(res.params.get("s_min", self.s_min))
            if self._tmp is not None:
                Path(png).unlink(missing_ok=True)

    def write(self) -> Path | None:
        """Write the sheet (None when no overlay arrived)."""
        from ..io import write_png
        from ..overlay import contact_sheet

        if not self.tiles:
            return None
        if self.dropped:
            logger.warning("%s: the contact sheet shows the first %d overlays (%d more left out)",
                           self.path, MAX_TILES, self.dropped)
        n = len(self.tiles)
        title = (f"geosuction score: {n} overlay{'s' * (n != 1)}  |  preset {self.preset}")
        sheet = contact_sheet(self.tiles, self.captions, tile_width_px=TILE_WIDTH_PX,
                              title=title, s_min=self.s_min)
        return write_png(self.path, sheet)

    def close(self) -> None:
        """Remove the temporary overlay directory (if one was made)."""
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
