"""``open_source(uri)``: one entry point for every kind of frame source."""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import parse_qs

from .base import Source
from .graspnet import find_scenes_root, graspnet_source
from .npz import GLOB_CHARS, npz_source
from .recording import RECORDING_SUFFIXES, recording_source

__all__ = ["GRASPNET_SCHEME", "open_source"]

#: URI prefix of GraspNet / SuctionNet scene folders.
GRASPNET_SCHEME = "graspnet:"
_QUERY_KEYS = ("scenes", "camera", "views")


def _graspnet(uri: str, given: dict) -> Source:
    rest = uri[len(GRASPNET_SCHEME):]
    path, _, query = rest.partition("?")
    if path.startswith("//"):
        path = path[2:]
    if not path:
        raise ValueError(f"{uri!r}: no path after 'graspnet:'")
    opts: dict = {}
    for key, values in parse_qs(query, keep_blank_values=True).items():
        if key not in _QUERY_KEYS:
            raise ValueError(f"{uri!r}: unknown option {key!r}; known: {', '.join(_QUERY_KEYS)}")
        if len(values) != 1 or not values[0]:
            raise ValueError(f"{uri!r}: option {key!r} needs one value")
        opts[key] = values[0]
    for key, value in given.items():
        if value is None:
            continue
        if key in opts and str(opts[key]) != str(value):
            raise ValueError(f"{uri!r}: {key} given twice ({opts[key]!r} in the URI, "
                             f"{value!r} as an option)")
        opts.setdefault(key, value)
    p = Path(path)
    if p.name.startswith("scene_") and p.name[6:].isdigit() and "scenes" not in opts:
        opts["scenes"] = int(p.name[6:])  # one scene's folder
        p = p.parent
    return graspnet_source(p, scenes=opts.get("scenes"), camera=opts.get("camera", "realsense"),
                           views=opts.get("views"))


def open_source(uri: str | os.PathLike | Source, *, scenes=None, camera: str | None = None,
                views=None) -> Source:
    """A lazy :class:`Source` for a URI, a path, a directory or a glob.

    Accepted forms:

    - ``graspnet:/data/graspnet/scenes?scenes=100-129&camera=realsense`` (also
      ``&views=0-255``; the dataset root or its ``scenes`` folder, or one
      ``scene_NNNN`` folder); ``camera`` defaults to ``realsense``;
    - a directory: its ``*.npz`` frames, or, when it has none but holds
      GraspNet ``scene_NNNN`` folders (itself or in ``scenes/``), those scenes;
    - a glob (``"frames/*.npz"``) or a single ``.npz`` file;
    - a RealSense recording, ``*.db3`` or ``*.bag`` (played when iterated).

    ``scenes``, ``camera`` and ``views`` apply to GraspNet sources only (a
    value also in the URI must agree). A :class:`Source` is returned as is.
    Raises ``ValueError`` (one line, naming the path) when nothing can be read.
    """
    if isinstance(uri, Source):
        return uri
    text = os.fspath(uri)
    given = {"scenes": scenes, "camera": camera, "views": views}
    if text.startswith(GRASPNET_SCHEME):
        return _graspnet(text, given)
    p = Path(text)
    is_graspnet = (p.is_dir() and not any(p.glob("*.npz")) and find_scenes_root(p) is not None)
    if is_graspnet:
        return _graspnet(GRASPNET_SCHEME + text, given)
    extra = [k for k, v in given.items() if v is not None]
    if extra:
        raise ValueError(f"{text}: {', '.join(extra)} apply only to GraspNet scenes "
                         f"('{GRASPNET_SCHEME}/path/scenes?scenes=100-129')")
    if p.suffix.lower() in RECORDING_SUFFIXES and not any(ch in text for ch in GLOB_CHARS):
        return recording_source(p)
    if not p.is_dir() and not any(ch in text for ch in GLOB_CHARS) and not p.is_file():
        raise ValueError(f"no such frame file, directory or recording: {text}")
    src = npz_source(text)
    recordings = [f for f in src.ids if Path(f).suffix.lower() in RECORDING_SUFFIXES]
    if recordings:
        raise ValueError(f"{text!r} matches recordings ({recordings[0]}, ...): open each recording "
                         "on its own")
    return src
