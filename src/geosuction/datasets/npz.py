"""A folder (or glob, or list) of frame ``.npz`` files as a lazy :class:`Source`."""

from __future__ import annotations

import glob as _glob
import os
from collections.abc import Iterable
from pathlib import Path

from ..io import read_frame
from .base import Source

__all__ = ["GLOB_CHARS", "npz_source"]

#: A path with one of these is a glob pattern.
GLOB_CHARS = "*?["


def _load(frame_id: str):
    return read_frame(frame_id)


def npz_source(paths: str | os.PathLike | Iterable[str | os.PathLike]) -> Source:
    """Frames read one at a time with :func:`geosuction.read_frame`.

    Parameters
    ----------
    paths : path, glob or iterable of paths
        A directory (its ``*.npz``, sorted by name; not recursive), a glob
        pattern (``"frames/**/*.npz"``, sorted), one ``.npz`` file, or a list of
        files (kept in the given order).

    Frame ids are the file paths as given (a directory's files joined to it).
    Raises ``ValueError`` when nothing matches; a missing listed file is a bad
    frame (reported when it is read).
    """
    if isinstance(paths, (str, os.PathLike)):
        text = os.fspath(paths)
        p = Path(text)
        if p.is_dir():
            files = sorted(str(f) for f in p.glob("*.npz"))
            if not files:
                raise ValueError(f"{p}: no .npz frames in this directory")
        elif any(ch in text for ch in GLOB_CHARS):
            files = sorted(_glob.glob(text, recursive=True))
            if not files:
                raise ValueError(f"no files match {text!r}")
        else:
            files = [text]
        uri = text
    else:
        files = [os.fspath(f) for f in paths]
        if not files:
            raise ValueError("no frame files given")
        uri = files[0] if len(files) == 1 else f"{files[0]} (+{len(files) - 1} more)"
    return Source(uri=uri, kind="npz", ids=tuple(files), loader=_load, info={"paths": tuple(files)})
