"""Batch scoring: many frames on all cores or on a Dask cluster, small results as they finish.

>>> from geosuction.batch import score_frames
>>> for report in score_frames("frames/", method="sobel", workers=4):  # doctest: +SKIP
...     print(report.frame_id, [r.n_grasps for r in report.results], report.error)

The cluster path is the same call with any :class:`concurrent.futures.Executor`;
a Dask client gives one (``pip install 'geosuction[dask]'``)::

    from dask.distributed import Client
    client = Client("tcp://scheduler:8786")
    for report in score_frames("/shared/frames/*.npz", executor=client.get_executor()):
        ...

Sources
-------
``source`` is any of:

- a path (``str`` or :class:`os.PathLike`): a frame ``.npz``; a directory (its
  ``.npz``, ``.db3`` and ``.bag`` files, sorted, not recursive); a glob
  (``frames/**/*.npz``, sorted); or a RealSense recording (``.db3``/``.bag``,
  every frame, needs the ``realsense`` extra);
- an iterable of such paths, of ``(frame_id, Frame | path)`` pairs, or of
  :class:`geosuction.datasets.Source` objects (each task then loads its
  frame by id with the source's picklable loader), mixed freely.

Each task reads its own frame from its path, so on a cluster the workers need
the frames on shared storage under the same path; only the path and the small
result travel. A recording is played back in the calling process (playback is
sequential) and its frames are sent to the workers; so are ``Frame`` objects.

Frame ids and seeds
-------------------
A frame file's id is its path as given (normalised with :func:`os.path.normpath`);
the ``k``-th frame of a recording is ``"<path>#<k>"``. Every frame is scored
with its own seed, derived from ``rng`` and the last path component of its id
(:func:`frame_seed`): the same frame gives the same result serially, on a
local pool or on a cluster, alone or among others, wherever the shared
storage is mounted.

Results
-------
One :class:`FrameReport` per frame, holding one :class:`~geosuction.result.FrameResult`
per method. Without ``keep_maps`` the results carry no full-frame ``score_map``
or ``masks`` (a result then pickles to a few kB instead of megabytes); every
grasp, candidate, diagnostic and timing is kept. Results equal a serial run
bit for bit (tested for a 2-process pool and a 2-worker Dask ``LocalCluster``).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import functools
import glob
import json
import logging
import multiprocessing
import os
import stat
import zlib
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from .frame import Frame
from .io import RECORDING_SUFFIXES, read_frame
from .params import ScoringParams
from .pipeline import METHODS, score_frame
from .result import FrameResult

__all__ = [
    "FRAME_SUFFIXES",
    "RECORDING_SUFFIXES",
    "FrameReport",
    "check_scheduler_address",
    "count_frames",
    "default_workers",
    "expand_sources",
    "frame_name",
    "frame_seed",
    "iter_sources",
    "prepare_resume",
    "read_results",
    "score_frames",
]

logger = logging.getLogger(__name__)

FRAME_SUFFIXES = (".npz",)
#: Frames in flight per worker: enough to keep every worker busy, few enough to bound memory.
PENDING_PER_WORKER = 2
#: In-flight tasks on an executor we did not create (its size is unknown).
DEFAULT_EXTERNAL_PENDING = 128

#: What a task gets: a frame, a file to read, a loader of one frame, or the error found listing it.
Item = Frame | Path | BaseException | Callable[[], Frame]


@dataclass(frozen=True, eq=False)
class FrameReport:
    """What scoring one frame gave.

    Attributes
    ----------
    frame_id : str
        The frame's id (see the module docstring).
    results : tuple of FrameResult
        One per method, in the order asked (fewer when ``error`` stopped the frame).
    error : str or None
        One line saying why the frame (or its remaining methods) could not be
        scored: unreadable file, bad frame, failed detection.
    notes : tuple of str
        Frame-level notes: ignored ``.npz`` keys, detection notes. Each result
        has its own ``notes`` too.
    overlay_png : tuple of bytes
        PNG-encoded overlays, one per result, when asked for (else empty).
    """

    frame_id: str
    results: tuple[FrameResult, ...] = ()
    error: str | None = None
    notes: tuple[str, ...] = ()
    overlay_png: tuple[bytes, ...] = ()

    @property
    def name(self) -> str:
        """Short display name: the file stem (``run#3`` for a recording frame)."""
        return frame_name(self.frame_id)


def frame_name(frame_id: str) -> str:
    """A display name for ``frame_id``: ``"a/b/c.npz" -> "c"``, ``"run.db3#3" -> "run#3"``."""
    if frame_id == "-":
        return "stdin"
    path, sep, index = frame_id.rpartition("#")
    if sep and index.isdigit():
        return f"{Path(path).stem}#{index}"
    return Path(frame_id).stem or frame_id


def frame_seed(entropy: int, frame_id: str) -> np.random.SeedSequence:
    """The seed of one frame: ``entropy`` and a CRC-32 of the id's last path component.

    Only the last component counts, so the same file read from another mount
    point (a cluster worker) or through another relative path keeps its seed.
    """
    key = frame_id.replace(os.sep, "/").rsplit("/", 1)[-1]
    # surrogateescape: a file name that is not UTF-8 (decoded by Python with lone surrogates)
    # hashes its original bytes; a UTF-8 name gives the same bytes, so its seed is unchanged.
    return np.random.SeedSequence(entropy, spawn_key=(zlib.crc32(
        key.encode("utf-8", "surrogateescape")),))


#: The longest line a results file may hold (a frame of hundreds of objects with their
#: candidates is a few hundred kB); a longer line is not ours.
MAX_RESULTS_LINE_BYTES = 64 * 2**20


def _record_problem(rec: Any) -> str | None:
    """Why a parsed line is not a results record written by :func:`geosuction.service.score_files`."""
    if not isinstance(rec, dict):
        return f"a JSON {type(rec).__name__}, not an object"
    if not isinstance(rec.get("frame_id"), str):
        return "no string 'frame_id'"
    if "error" in rec:
        return None if isinstance(rec["error"], str) else "'error' is not a string"
    if not isinstance(rec.get("method"), str):
        return "no string 'method'"
    n = rec.get("n_grasps")
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        return f"'n_grasps' is {n!r}, not a count"
    objects = rec.get("objects")
    if not isinstance(objects, list) or not all(
            isinstance(o, dict) and (o.get("grasp") is None or isinstance(o["grasp"], dict))
            for o in objects):
        return "'objects' is not a list of object results"
    return None


def read_results(path: str | os.PathLike) -> tuple[dict[str, dict[str, dict]], bool]:
    """The records of a JSON-lines results file, checked to be ours, without changing the file.

    Parameters
    ----------
    path : str or os.PathLike
        A ``results.jsonl`` written by ``geosuction score --out`` (or
        :func:`geosuction.service.score_files`). A missing file has no records.

    Returns
    -------
    done : dict
        ``{frame_id: {method: record}}`` of the scored records (error lines are
        not done: those frames are scored again). A frame listed twice keeps its
        last record.
    needs_newline : bool
        The file's last line has no newline (a complete record is kept all the
        same); an append must write one first.

    Raises
    ------
    ValueError
        One line naming the file and the line: not a regular file, not UTF-8
        JSON lines, a line longer than :data:`MAX_RESULTS_LINE_BYTES`, or a line
        that is not one of our records (no ``frame_id``/``method``, an
        ``n_grasps`` that is not a count, ...). The one exception is a torn
        line from an interrupted write (a line starting ``{`` that is not
        valid JSON): it is skipped with a warning, and kept in the file.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        return {}, False
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{p}: not a regular file; refusing to resume into it")
    done: dict[str, dict[str, dict]] = {}
    torn, last = 0, b""
    with open(p, "rb") as fh:
        for number, line in enumerate(iter(lambda: fh.readline(MAX_RESULTS_LINE_BYTES + 1), b""), 1):
            last = line
            if len(line) > MAX_RESULTS_LINE_BYTES:
                raise ValueError(f"{p}: line {number} is longer than {MAX_RESULTS_LINE_BYTES} "
                                 f"bytes: not a geosuction results file; refusing to resume into it")
            if not line.strip():
                continue
            try:
                rec = json.loads(line.decode("utf-8"))
            except UnicodeDecodeError:
                raise ValueError(f"{p}: line {number} is not UTF-8 text: not a geosuction results "
                                 f"file; refusing to resume into it (use another --out)") from None
            except json.JSONDecodeError:
                if line.lstrip().startswith(b"{"):  # a write cut by a kill: skip it, keep it
                    torn += 1
                    continue
                raise ValueError(f"{p}: line {number} is not JSON: not a geosuction results file; "
                                 f"refusing to resume into it (use another --out)") from None
            problem = _record_problem(rec)
            if problem is not None:
                raise ValueError(f"{p}: line {number} is not a geosuction results record "
                                 f"({problem}); refusing to resume into it (use another --out)")
            if "error" not in rec:
                done.setdefault(rec["frame_id"], {})[rec["method"]] = rec
    if torn:
        logger.warning("%s: %d incomplete line(s) from an interrupted write skipped (kept in "
                       "the file)", p, torn)
    return done, bool(last) and not last.endswith(b"\n")


def prepare_resume(path: str | os.PathLike) -> dict[str, dict[str, dict]]:
    """Check a results file before a resumed run appends to it; its records, by frame and method.

    :func:`read_results`, then, when the last line has no newline, one newline
    appended (``O_APPEND``), so the next record starts a line of its own. The
    file is never truncated: every byte already there stays.

    Raises
    ------
    ValueError
        As :func:`read_results`: the file is not a results file of ours.
    """
    done, needs_newline = read_results(path)
    if needs_newline:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND)
        try:
            os.write(fd, b"\n")
        finally:
            os.close(fd)
    return done


#: Dask address schemes that encrypt, and so need a TLS configuration on the client.
_TLS_SCHEMES = ("tls", "wss")


def check_scheduler_address(address: str) -> str:
    """Check a Dask scheduler address before connecting; returns it.

    A ``tls://`` (or ``wss://``) address needs the client's TLS configuration
    (``distributed.comm.tls.ca-file`` and ``distributed.comm.tls.client.cert``
    / ``.key`` in Dask's configuration, e.g. ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``):
    without it Dask raises a ``TypeError`` deep inside its connect. An
    address with any other scheme, or none (``HOST:8786`` is ``tcp://``), is
    left to Dask. See docs/datasets.md for the trust model: a scheduler runs
    whatever code any client sends it.

    Raises
    ------
    ImportError
        Dask is not installed (``pip install 'geosuction[dask]'``).
    ValueError
        One line: an empty address, or an encrypted scheme without a TLS
        configuration.
    """
    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"the Dask scheduler address must be a non-empty string, got {address!r}")
    scheme = address.partition("://")[0].lower() if "://" in address else "tcp"
    if scheme in _TLS_SCHEMES:
        try:
            from distributed.security import Security
        except ImportError:
            raise ImportError("--scheduler needs Dask: pip install 'geosuction[dask]'") from None
        try:
            context = Security().get_connection_args("client").get("ssl_context")
        except (OSError, ValueError) as exc:  # ssl.SSLError is an OSError
            raise ValueError(f"{address}: Dask's TLS configuration cannot be loaded: "
                             f"{_one_line(exc)}") from None
        if context is None:
            raise ValueError(
                f"{address}: a {scheme}:// scheduler needs a TLS configuration (Dask's "
                "distributed.comm.tls.ca-file and .client.cert/.key, e.g. "
                "DASK_DISTRIBUTED__COMM__TLS__CA_FILE); none is set")
    return address


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _is_recording(path: Path) -> bool:
    return path.suffix.lower() in RECORDING_SUFFIXES


def _expand_path(text: str | os.PathLike) -> list[tuple[str, Item]]:
    p = Path(text)
    if p.is_dir():
        found = sorted(c for c in p.iterdir()
                       if c.is_file() and c.suffix.lower() in FRAME_SUFFIXES + RECORDING_SUFFIXES)
        if not found:
            return [(os.path.normpath(str(p)),
                     ValueError(f"no .npz, .db3 or .bag files in directory {p}"))]
        return [(os.path.normpath(str(c)), c) for c in found]
    if not p.exists() and glob.has_magic(str(text)):
        matches = sorted(glob.glob(str(text), recursive=True))
        matches = [m for m in matches if Path(m).is_file()]
        if not matches:
            return [(str(text), ValueError(f"no frame files match {str(text)!r}"))]
        return [(os.path.normpath(m), Path(m)) for m in matches]
    return [(os.path.normpath(str(p)), p)]


def expand_sources(source: Any) -> list[tuple[str, Item]]:
    """The ``(frame_id, item)`` pairs of a source, as a list; recordings not yet played.

    Directories and globs are listed here (cheap); a recording stays one
    ``Path`` item (:func:`iter_sources` plays it). A directory without frames
    or a glob that matches nothing becomes one item holding the ``ValueError``,
    so that it is reported like any bad file and the other sources still run.
    """
    return list(_expand(_elements(source)))


def _elements(source: Any) -> Iterator[Any]:
    """The elements of a source (a lone path is one element); TypeError for a non-source."""
    if isinstance(source, (str, os.PathLike)):
        return iter([source])
    if isinstance(source, Frame):
        raise TypeError("source is a single Frame: pass [(frame_id, frame)] "
                        "or call geosuction.score_frame")
    try:
        return iter(source)
    except TypeError:
        raise TypeError(f"source must be a path or an iterable of paths or (frame_id, frame) "
                        f"pairs, got {type(source).__name__}") from None


def _expand(elements: Iterator[Any]) -> Iterator[tuple[str, Item]]:
    for element in elements:
        if isinstance(element, (str, os.PathLike)):
            yield from _expand_path(element)
        elif _is_dataset(element):
            if element.ids is None:  # a recording-like source: played where it is iterated
                yield getattr(element, "uri", "source"), element
            else:  # each task loads its own frame by id (the pickled source is small)
                for frame_id in element.ids:
                    yield frame_id, functools.partial(element.load, frame_id)
        elif isinstance(element, tuple) and len(element) == 2 and isinstance(element[0], str):
            frame_id, item = element
            if isinstance(item, (str, os.PathLike)):
                item = Path(item)
            elif not isinstance(item, (Frame, BaseException)) and not callable(item):
                raise TypeError(f"{frame_id}: a source pair holds a Frame or a path, "
                                f"got {type(item).__name__}")
            yield frame_id, item
        else:
            raise TypeError("source elements must be paths or (frame_id: str, Frame | path) "
                            f"pairs, got {type(element).__name__}")


def _is_dataset(element: Any) -> bool:
    """A :class:`geosuction.datasets.Source` (duck-typed: ``ids``, ``load`` and iteration)."""
    return (hasattr(element, "ids") and callable(getattr(element, "load", None))
            and hasattr(element, "__iter__"))


def count_frames(pairs: Sequence[tuple[str, Item]]) -> int | None:
    """The number of frames expanded pairs hold; None when a recording is among them
    (its length is known only once played)."""
    lazy = any((isinstance(item, Path) and _is_recording(item)) or _is_dataset(item)
               for _, item in pairs)
    return None if lazy else len(pairs)


def _play(frame_id: str, path: Path) -> Iterator[tuple[str, Item]]:
    try:
        from .adapters import realsense  # needs the realsense extra

        for k, frame in enumerate(realsense.iter_recording(path)):
            yield f"{frame_id}#{k}", frame
    except (ValueError, ImportError, RuntimeError, OSError) as exc:
        yield frame_id, exc


def iter_sources(source: Any) -> Iterator[tuple[str, Item]]:
    """Lazily, every ``(frame_id, Frame | Path | error)`` of a source; recordings are played."""
    return _iter_pairs(_expand(_elements(source)))


def _iter_pairs(pairs: Iterable[tuple[str, Item]]) -> Iterator[tuple[str, Item]]:
    for frame_id, item in pairs:
        if isinstance(item, Path) and _is_recording(item):
            yield from _play(frame_id, item)
        elif _is_dataset(item):
            try:
                yield from item
            except (ValueError, ImportError, RuntimeError, OSError) as exc:
                yield frame_id, exc
        else:
            yield frame_id, item


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


def _small(result: FrameResult) -> FrameResult:
    return dataclasses.replace(result, score_map=None, masks=None)


def _score_one(frame_id: str, item: Item, *, params: ScoringParams, methods: tuple[str, ...],
               approach: np.ndarray | None, keep_maps: bool, overlay: bool, entropy: int,
               prepare: Callable | None, frame_workers: int | None,
               workspace: Any = None) -> FrameReport:
    """One task: read (or take) the frame, prepare it, score it with every method."""
    if isinstance(item, BaseException):
        return FrameReport(frame_id, error=_one_line(item))
    try:
        if isinstance(item, Frame):
            frame = item
        elif isinstance(item, Path):
            # The colour is decompressed only for what draws or detects on it.
            frame = read_frame(item, rgb=overlay or prepare is not None)
        else:  # a dataset source's loader for this id
            frame = item()
    except (ValueError, OSError, MemoryError) as exc:
        return FrameReport(frame_id, error=_one_line(exc))
    notes: list[str] = []
    if frame.meta.get("ignored_keys"):
        notes.append(f"ignored keys {', '.join(frame.meta['ignored_keys'])}")
    extra_timings: dict[str, float] = {}
    if prepare is not None:
        try:
            frame, more_notes, extra_timings = prepare(frame)
        except ValueError as exc:
            return FrameReport(frame_id, error=_one_line(exc), notes=tuple(notes))
        notes.extend(more_notes)
    kwargs: dict[str, Any] = {} if frame_workers is None else {"workers": frame_workers}
    if workspace is not None:
        kwargs["workspace"] = workspace
    results: list[FrameResult] = []
    pngs: list[bytes] = []
    for m in methods:
        try:
            res = score_frame(frame, params, method=m, approach=approach,
                              rng=frame_seed(entropy, frame_id), **kwargs)
        except (ValueError, MemoryError) as exc:
            return FrameReport(frame_id, tuple(results), f"{m}: {_one_line(exc)}", tuple(notes),
                               tuple(pngs))
        res.timings_ms.update(extra_timings)
        if overlay:
            pngs.append(_encode_overlay(frame, res))
        results.append(res if keep_maps else _small(res))
    return FrameReport(frame_id, tuple(results), None, tuple(notes), tuple(pngs))


def _encode_overlay(frame: Frame, result: FrameResult) -> bytes:
    import cv2

    from .overlay import draw_overlay

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(draw_overlay(frame, result)[..., ::-1]))
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise ValueError("could not encode the overlay PNG")
    return buf.tobytes()


def _pipeline_has_workers() -> bool:
    """True when ``score_frame`` takes ``workers=`` (objects of a frame in parallel threads)."""
    import inspect

    return "workers" in inspect.signature(score_frame).parameters


def _init_worker() -> None:
    """Local pool workers: Ctrl-C is the parent's to handle; one OpenCV thread per process."""
    import signal

    import cv2

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    cv2.setNumThreads(1)


def _mp_context() -> multiprocessing.context.BaseContext:
    # Not fork: the parent may hold threads (a Dask client, BLAS, OpenCV).
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _entropy(rng: Any) -> int:
    if isinstance(rng, np.random.SeedSequence):
        return int(rng.entropy)
    if isinstance(rng, np.random.Generator):
        return int(rng.integers(0, 2**63))
    if rng is None:
        return int(np.random.SeedSequence().entropy)
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool) and rng >= 0:
        return int(rng)
    raise ValueError(f"rng must be None, a non-negative int, a SeedSequence or a Generator, "
                     f"got {rng!r}")


def _check_methods(method: str | Sequence[str]) -> tuple[str, ...]:
    methods = (method,) if isinstance(method, str) else tuple(method)
    if not methods:
        raise ValueError("method: give at least one method")
    for m in methods:
        if not isinstance(m, str) or m not in METHODS:
            raise ValueError(f"method must be one of {sorted(METHODS)}, got {m!r}")
    return methods


def _check_run_options(
    params: ScoringParams | None,
    approach: np.ndarray | None,
    workers: int | None,
    executor: cf.Executor | None,
) -> tuple[ScoringParams, np.ndarray | None]:
    """The options of :func:`score_frames` checked in that order: ``(params, approach)``
    (``ScoringParams()`` for None, the approach as ``check_approach`` returns it);
    ``TypeError`` or ``ValueError`` naming the first bad one."""
    params = ScoringParams() if params is None else params
    if not isinstance(params, ScoringParams):
        raise TypeError(f"params must be a ScoringParams, got {type(params).__name__}")
    if approach is not None:
        from .approach import check_approach

        approach = check_approach(approach)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    if executor is not None and not isinstance(executor, cf.Executor):
        raise TypeError(f"executor must be a concurrent.futures.Executor, "
                        f"got {type(executor).__name__}")
    return params, approach


def score_frames(
    source: Any,
    params: ScoringParams | None = None,
    *,
    method: str | Sequence[str] = "sobel",
    workers: int | None = None,
    executor: cf.Executor | None = None,
    ordered: bool = True,
    keep_maps: bool = False,
    rng: Any = 0,
    approach: np.ndarray | None = None,
    overlay: bool = False,
    prepare: Callable[[Frame], tuple[Frame, Sequence[str], dict[str, float]]] | None = None,
    workspace: Any = None,
    frame_workers: int | None = None,
    max_pending: int | None = None,
) -> Iterator[FrameReport]:
    """Score every frame of ``source``; yield one small :class:`FrameReport` per frame.

    Parameters
    ----------
    source : path, or iterable of paths or ``(frame_id, Frame | path)`` pairs
        See the module docstring (files, directories, globs, recordings).
    params : ScoringParams, optional
        Default ``ScoringParams()``.
    method : str or sequence of str
        A key of :data:`geosuction.METHODS`, or several (each frame is read once).
    workers : int, optional
        Local processes (default: every core this process may use). ``1`` scores
        in this process. With ``executor``, only sizes the number of frames in flight.
    executor : concurrent.futures.Executor, optional
        Run the tasks there instead: a ``ProcessPoolExecutor`` you own, or a Dask
        cluster through ``dask.distributed.Client(...).get_executor()``. It is not
        shut down here.
    ordered : bool
        Yield in source order (default); False yields as frames finish.
    keep_maps : bool
        Keep each result's ``score_map`` and ``masks`` (megabytes per frame).
    rng : None, int, SeedSequence or Generator
        Seeds every frame through :func:`frame_seed`; None draws fresh entropy once
        for the whole batch.
    approach : (3,) float, optional
        A fixed support approach for every frame (see :func:`geosuction.score_frame`).
    overlay : bool
        Also render each result's overlay in the task (``FrameReport.overlay_png``).
    prepare : callable, optional
        A picklable ``frame -> (frame, notes, timings_ms)`` run before scoring (the
        service's detection step); a ``ValueError`` from it is the frame's error.
    workspace : geosuction.workspace.Workspace, optional
        Passed to ``score_frame(..., workspace=)``: where the offline
        segmentation looks.
    frame_workers : int, optional
        Passed to ``score_frame(..., workers=)`` (objects within a frame) when given;
        on a local pool of several processes it defaults to 1 (the processes
        already fill the cores).
    max_pending : int, optional
        Frames submitted but not yet yielded (default: 2 per worker, or 128 on
        an executor given here).

    Yields
    ------
    FrameReport
        A bad frame (unreadable, invalid, failed detection) is a report with
        ``error`` set; the others still run.

    Raises
    ------
    ValueError, TypeError
        Misuse common to every frame (unknown method, bad params, rng or
        approach, a source that is not one), before any frame is read.
    """
    methods = _check_methods(method)
    params, approach = _check_run_options(params, approach, workers, executor)
    entropy = _entropy(rng)
    pairs = _expand(_elements(source))  # lazy: a dataset reader is read as frames are submitted
    task = functools.partial(_score_one, params=params, methods=methods, approach=approach,
                             keep_maps=keep_maps, overlay=overlay, entropy=entropy,
                             prepare=prepare, frame_workers=frame_workers,
                             workspace=workspace)
    return _run(pairs, task, workers, executor, ordered, max_pending)


def _run(pairs, task, workers, executor, ordered, max_pending) -> Iterator[FrameReport]:
    items = _iter_pairs(pairs)
    if executor is not None:
        pending = max_pending or (PENDING_PER_WORKER * workers if workers
                                  else DEFAULT_EXTERNAL_PENDING)
        yield from _on_executor(executor, task, items, ordered, pending)
        return
    n = default_workers() if workers is None else workers
    if n == 1:
        for frame_id, item in items:
            yield task(frame_id, item)
        return
    if task.keywords["frame_workers"] is None and _pipeline_has_workers():
        # n processes already fill the cores: one thread per frame, no oversubscription
        task = functools.partial(task, frame_workers=1)
    pool = cf.ProcessPoolExecutor(max_workers=n, mp_context=_mp_context(),
                                  initializer=_init_worker)
    try:
        yield from _on_executor(pool, task, items, ordered, max_pending or PENDING_PER_WORKER * n)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _on_executor(executor: cf.Executor, task, items: Iterator, ordered: bool,
                 max_pending: int) -> Iterator[FrameReport]:
    """Keep at most ``max_pending`` frames submitted; yield in order or as they finish."""
    window: deque[cf.Future] = deque()
    try:
        exhausted = False
        while True:
            while not exhausted and len(window) < max_pending:
                nxt = next(items, None)
                if nxt is None:
                    exhausted = True
                    break
                window.append(executor.submit(task, *nxt))
            if not window:
                return
            if ordered:
                yield window.popleft().result()
            else:
                done, _ = cf.wait(window, return_when=cf.FIRST_COMPLETED)
                for fut in [f for f in window if f in done]:
                    window.remove(fut)
                    yield fut.result()
    finally:
        for fut in window:
            fut.cancel()
