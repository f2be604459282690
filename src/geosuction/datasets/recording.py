"""A RealSense recording (``.db3`` / ``.bag``) as a lazy :class:`Source`.

Wraps :func:`geosuction.adapters.realsense.iter_recording`; nothing is imported
from the adapter (nor ``pyrealsense2``) and nothing is played until the source
is iterated. Needs the ``realsense`` extra then.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..frame import Frame
from ..io import RECORDING_SUFFIXES
from .base import Source

__all__ = ["RECORDING_SUFFIXES", "recording_source"]



def _play(path: str, options: dict[str, Any]) -> Iterator[tuple[str, Frame]]:
    from ..adapters import realsense  # needs the realsense extra; imported only when played

    for k, frame in enumerate(realsense.iter_recording(path, **options)):
        yield frame.meta.get("source") or f"{path}#{k}", frame


def recording_source(path: str | os.PathLike, **options: Any) -> Source:
    """The frames of one recording, played in order when iterated.

    Parameters
    ----------
    path : path
        A ``.db3`` or ``.bag`` file.
    **options
        Passed to ``iter_recording`` (``max_frames``, ``cam2base``, ``settings``, ...).

    Frame ids are ``"<path>#<k>"``. The number of frames is not known before
    playing (``Source.ids`` is None) and frames cannot be loaded one by one.
    """
    p = Path(path)
    if p.suffix.lower() not in RECORDING_SUFFIXES:
        raise ValueError(f"{p}: a recording must end in {' or '.join(RECORDING_SUFFIXES)}")
    if not p.is_file():
        raise ValueError(f"no such recording: {p}")
    return Source(uri=str(p), kind="recording", ids=None,
                  player=functools.partial(_play, str(p), dict(options)), info={"paths": (str(p),)})
