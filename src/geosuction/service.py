"""The service layer: whole jobs on files, as the CLI runs them, for any program to call.

The library below this module is pure (arrays and frames in, results out) and
:mod:`geosuction.io` is the only part that touches disk. A *service* is one job
a user runs from end to end: read the input files, run the library on each,
write the outputs atomically (through :mod:`geosuction.io`: a reader never sees
a half-written file) and return one report per input. The click commands in
:mod:`geosuction.cli` parse options, call one service and format its reports;
tests and other programs (a cell controller, a notebook) call the same
functions and get the same behaviour without going through a shell.

Conventions every service here follows:

- One report per input file, in input order. A problem with one file (it cannot
  be read, its detector call failed, its output cannot be written) is recorded
  in that file's report as a one-line ``error`` and the other files still run.
- Misuse that would fail every file the same way (an unknown detector, a
  missing prompt file, mismatched argument lengths, a missing extra) raises
  before any file is touched: ``ValueError``, or ``ImportError`` naming the
  ``pip install``.
- Seeds: an integer ``rng`` seeds each file on its own, so a file's result does
  not depend on which other files are in the batch (and equals a run on that
  file alone).
- No printing, no exit codes: those belong to the CLI.

Services: :func:`score_files` (``geosuction score``) and :func:`detect_files`
(``geosuction detect``).

Output safety (:func:`score_files`): before any frame is read, every output
path is checked: it may not be an input file, two outputs may not share a path,
a path ending in ``/`` (or naming an existing directory) is a directory, and
missing parent directories are created; a path that cannot be used raises
``ValueError`` then, never after the scoring. Files are written atomically
(a temporary file beside the target, renamed over it) with the permissions a
new file gets under the umask (0644 typically), not ``mkstemp``'s 0600.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from .batch import _one_line
from .io import check_output_paths, read_frame, write_bytes, write_frame, write_png

__all__ = ["DetectReport", "ScoreReport", "detect_files", "expand_inputs", "score_files",
           "STREAM_SUFFIXES", "DEFAULT_RESULTS_NAME"]

logger = logging.getLogger(__name__)

#: ``--out`` suffixes written as JSON lines, one per frame and method, as frames finish.
STREAM_SUFFIXES = (".jsonl", ".ndjson")
#: The results file written into an ``out`` that is a directory.
DEFAULT_RESULTS_NAME = "results.jsonl"
#: The frame id of a frame read from standard input.
STDIN_ID = "-"


@dataclass(frozen=True, eq=False)
class DetectReport:
    """What :func:`detect_files` did with one frame file.

    Attributes
    ----------
    path : Path
        The input frame file.
    out : Path
        Where the frame with masks and labels was (or was to be) written.
    overlay : Path or None
        The overlay PNG, when one was asked for.
    detection : Detection or None
        The perception result (None when the file failed before detection ended).
    error : str or None
        One line saying what went wrong with this file; None on success.
    """

    path: Path
    out: Path
    overlay: Path | None
    detection: Any = None
    error: str | None = None

    @property
    def n_objects(self) -> int:
        """Number of masks written (0 when nothing matched or the file failed)."""
        return 0 if self.detection is None else int(self.detection.masks.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary: the detection's (no masks) plus the file names, or the error."""
        summary = {} if self.detection is None else self.detection.to_dict()
        summary["frame"] = str(self.path)
        summary["out"] = str(self.out)
        if self.overlay is not None:
            summary["overlay"] = str(self.overlay)
        if self.error is not None:
            summary["error"] = self.error
        return summary


def _check_detect_outputs(out: Path, overlay: Path | None) -> None:
    """The checks of :func:`geosuction.io.check_output_paths` before the detector runs (a
    failed write would otherwise waste a paid VLM call); the output may be the input."""
    check_output_paths({"out": out, "overlay": overlay}, create_dirs=False)


# The detection keywords repeat detect_frame's: they are this service's public options,
# forwarded unchanged to every file's detect_frame call.
def detect_files(
    paths: Sequence[str | os.PathLike],
    outs: Sequence[str | os.PathLike],
    *,
    overlays: Sequence[str | os.PathLike | None] | None = None,
    prompt: str | None = None, prompt_file: str | os.PathLike | None = None,
    detector: str | None = None, segmenter: str | None = None,
    detector_options: dict | None = None, segmenter_options: dict | None = None,
    client: Any = None, segmenter_model: Any = None,
    rng: int | np.random.SeedSequence | np.random.Generator | None = None,
    background: np.ndarray | None = None,
) -> list[DetectReport]:
    """Detect the prompted objects in frame files and write each frame with its masks.

    For each file: read the frame (:func:`geosuction.io.read_frame`), detect and
    segment (:func:`geosuction.perception.detect_frame`), write the frame with
    ``masks`` and ``labels`` to its ``out`` path (also when nothing matched: zero
    masks) and, if asked, the overlay PNG. Writes are atomic.

    Parameters
    ----------
    paths : sequence of path
        Frame ``.npz`` files.
    outs : sequence of path
        One output ``.npz`` per input (may equal the input: the write is atomic).
    overlays : sequence of path or None, optional
        One PNG path (or None) per input: masks, boxes and labels drawn over the RGB.
    prompt, prompt_file, detector, segmenter, detector_options, segmenter_options, \
client, segmenter_model
        As for :func:`geosuction.perception.detect_frame`. The prompt file is read
        once up front; a client or model object is shared by all files.
    rng : int, SeedSequence, Generator or None
        An int or SeedSequence starts every file from the same seed (a file's
        masks do not depend on the other files); a Generator is drawn from in
        file order; None gives every file fresh entropy.
    background : (H, W) float32, metres, optional
        The empty scene's depth from the same camera, for the plane detector
        (:func:`geosuction.scene.segment_objects`, "against an empty scene"); it replaces a
        frame's own ``depth_background_m`` while detecting and is not written to ``out``. A
        frame of another size fails with an error in its report.

    Returns
    -------
    list of DetectReport
        One per input, in order; ``error`` set for a file that failed.

    Raises
    ------
    ValueError
        Misuse common to every file: lengths differ, unknown detector or
        segmenter, missing or empty prompt file.
    ImportError
        The chosen adapter's extra is not installed (names the pip command).

    Examples
    --------
    >>> reports = detect_files(["a.npz"], ["a_masks.npz"], detector="plane")  # doctest: +SKIP
    >>> reports[0].n_objects, reports[0].error  # doctest: +SKIP
    (2, None)
    """
    # Imported when a detect job runs, so that ``import geosuction.service`` (which
    # the scoring service shares) does not load the perception edge.
    from .perception import check_names, read_prompt_file

    paths, outs, overlays = _detect_targets(paths, outs, overlays)
    check_names(detector, segmenter)
    if prompt_file is not None:
        read_prompt_file(prompt_file)
    options = {"prompt": prompt, "prompt_file": prompt_file, "detector": detector,
               "segmenter": segmenter, "detector_options": detector_options,
               "segmenter_options": segmenter_options, "client": client,
               "segmenter_model": segmenter_model}
    if background is not None:
        background = np.asarray(background, dtype=np.float32)
    return [_detect_file(path, out, overlay, options, rng, background)
            for path, out, overlay in zip(paths, outs, overlays)]


def _detect_targets(
    paths: Sequence[str | os.PathLike],
    outs: Sequence[str | os.PathLike],
    overlays: Sequence[str | os.PathLike | None] | None,
) -> tuple[list[Path], list[Path], list[Path | None]]:
    """The inputs, outputs and overlays of :func:`detect_files` as paths (no overlays:
    None for each input); ``ValueError`` when their lengths differ."""
    paths = [Path(p) for p in paths]
    outs = [Path(p) for p in outs]
    overlays = [None] * len(paths) if overlays is None else [
        None if p is None else Path(p) for p in overlays
    ]
    if not (len(outs) == len(overlays) == len(paths)):
        raise ValueError(
            f"{len(paths)} frame(s) but {len(outs)} out path(s) and {len(overlays)} overlay(s)"
        )
    return paths, outs, overlays


def _detect_file(
    path: Path,
    out: Path,
    overlay: Path | None,
    options: dict[str, Any],
    rng: int | np.random.SeedSequence | np.random.Generator | None,
    background: np.ndarray | None = None,
) -> DetectReport:
    """One file of :func:`detect_files`: check its outputs, read it, ``detect_frame`` it
    with ``options`` (its keywords but ``rng``) and ``background``, write the frame (with
    its own background, if any) and the overlay; an error of this file goes into its
    report."""
    from .perception import DetectionError, detect_frame, draw_detections

    detection = None
    try:
        _check_detect_outputs(out, overlay)
        frame = read_frame(path)
        own = frame.depth_background_m
        if background is not None:
            frame = frame.replace(depth_background_m=background)
        detection = detect_frame(
            frame, **options,
            rng=rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng),
        )
        written = detection.frame
        if background is not None:
            written = written.replace(depth_background_m=own)
        write_frame(out, written)
        if overlay is not None:
            write_png(overlay, draw_detections(detection.frame.rgb, detection))
    except (ValueError, OSError, DetectionError) as exc:
        return DetectReport(path, out, overlay, detection, _one_line(exc))
    return DetectReport(path, out, overlay, detection)


# --------------------------------------------------------------------------- score_files


@dataclass(frozen=True, eq=False)
class ScoreReport:
    """What :func:`score_files` did with one frame.

    Attributes
    ----------
    frame_id : str
        The frame's id (:mod:`geosuction.batch`): its path, ``<recording>#<k>``, or ``-``.
    records : tuple of dict
        The JSON records, one per method (``FrameResult.to_dict()`` plus ``frame``
        and ``frame_id``), as written to ``out``; for a resumed frame, as read back.
    results : tuple of FrameResult
        The results themselves (no full-frame maps); empty for a resumed frame.
    overlays : tuple of Path
        The overlay PNGs written for this frame.
    notes : tuple of str
        Frame-level notes (ignored keys, detection notes); already logged.
    error : str or None
        One line saying what went wrong with this frame.
    resumed : bool
        The frame was already in the results file (``resume=True``) and was not scored again.
    """

    frame_id: str
    records: tuple[dict, ...] = ()
    results: tuple[Any, ...] = ()
    overlays: tuple[Path, ...] = ()
    notes: tuple[str, ...] = ()
    error: str | None = None
    resumed: bool = False

    @property
    def name(self) -> str:
        """The display name (file stem, ``run#3`` for a recording frame)."""
        from .batch import frame_name

        return frame_name(self.frame_id)

    @property
    def n_grasps(self) -> int:
        """Grasps over every method's record (fallbacks included)."""
        return sum(int(r.get("n_grasps", 0)) for r in self.records)

    @property
    def n_confident(self) -> int:
        """Grasps that cleared the sealing threshold (not fallbacks), over every method."""
        return sum(1 for r in self.records for o in r.get("objects", ())
                   if o.get("grasp") is not None and not o["grasp"].get("fallback", False))


@dataclass(frozen=True)
class _Detect:
    """The detection step run on each frame before scoring (picklable: it runs in the workers)."""

    prompt: str | None = None
    prompt_file: str | None = None
    detector: str | None = None
    segmenter: str | None = None
    rng: int | None = 0

    def __call__(self, frame):
        from .perception import DetectionError, detect_frame

        try:
            detection = detect_frame(frame, prompt=self.prompt, prompt_file=self.prompt_file,
                                     detector=self.detector, segmenter=self.segmenter,
                                     rng=self.rng)
        except (ValueError, ImportError, RuntimeError, TimeoutError, DetectionError) as exc:
            raise ValueError(f"detection failed: {_one_line(exc)}") from None
        timings = {f"detect.{k}": v for k, v in detection.timings_ms.items()}
        return detection.frame, tuple(detection.notes), timings


def _read_stdin_frame(stream=None):
    """A frame ``.npz`` from standard input (spooled to a temporary file, then read_frame)."""
    stream = sys.stdin.buffer if stream is None else stream
    data = stream.read()
    if not data:
        return ValueError("no frame on standard input (expected .npz bytes)")
    with tempfile.TemporaryDirectory(prefix="geosuction-stdin-") as tmp:
        path = Path(tmp) / "stdin.npz"
        path.write_bytes(data)
        try:
            frame = read_frame(path)
        except ValueError as exc:
            return ValueError(str(exc).replace("stdin.npz", "standard input", 1))
    return frame.replace(meta={**frame.meta, "source": STDIN_ID})


def expand_inputs(sources: Any, *, stdin=None) -> list[tuple[str, Any]]:
    """The ``(frame_id, item)`` pairs of CLI-style inputs: paths, directories, globs,
    recordings, ``(id, frame)`` pairs, and ``-`` (one frame read from standard input)."""
    from .batch import expand_sources

    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]
    pairs: list[tuple[str, Any]] = []
    for s in sources:
        if isinstance(s, str) and s == STDIN_ID:
            pairs.append((STDIN_ID, _read_stdin_frame(stdin)))
        elif isinstance(s, str) and s.startswith("graspnet:"):
            from .datasets import open_source  # a dataset URI; raises ValueError up front

            pairs.extend(expand_sources([open_source(s)]))
        else:
            pairs.extend(expand_sources([s]))
    return pairs


def _is_dir_target(text: str | os.PathLike) -> bool:
    s = os.fspath(text)
    return s.endswith(("/", os.sep)) or Path(s).is_dir()


def _key(path: Path) -> Path:
    return Path(os.path.realpath(path))


class _OverlayPlan:
    """Where each (frame, method) overlay goes: one file, a directory, or suffixed names."""

    def __init__(self, overlay: str | os.PathLike, single: bool):
        self.directory = Path(overlay) if _is_dir_target(overlay) else None
        self.base = None if self.directory is not None else Path(overlay)
        self.single = single and self.base is not None

    def target(self, name: str, method: str) -> Path:
        if self.directory is not None:
            return self.directory / f"{name}_{method}.png"
        p = self.base
        if self.single:
            return p
        return p.with_name(f"{p.stem}_{name}_{method}{p.suffix or '.png'}")

    @property
    def parent(self) -> Path:
        return self.directory if self.directory is not None else self.base.parent


def _write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`geosuction.io.write_bytes`: the
    umask's permissions for a new file, an existing file's mode kept)."""
    write_bytes(path, data)


def score_files(
    sources: Any, params: Any = None, *, methods: Sequence[str] = ("sobel",),
    approach: np.ndarray | None = None, rng: int | None = 0, detect: dict | None = None,
    jobs: int | None = None, executor: Any = None, frame_workers: int | None = None,
    out: str | os.PathLike | None = None, overlay: str | os.PathLike | None = None,
    resume: bool = False, workspace: Any = None, ordered: bool = True,
    background: np.ndarray | None = None,
) -> Iterator[ScoreReport]:
    """Score frame files, write the results as they come, and yield one report per frame.

    Parameters
    ----------
    sources : paths, ``-``, or ``(frame_id, frame | path)`` pairs
        Frame files, directories, globs, recordings (:mod:`geosuction.batch`), or
        the pairs :func:`expand_inputs` returns.
    params : ScoringParams, optional
    methods : sequence of str
        Keys of :data:`geosuction.METHODS`; each frame is read once for all of them.
    approach : (3,) float, optional
        A fixed support approach for every frame.
    rng : int or None
        Seeds each frame from ``rng`` and its file name (:func:`geosuction.batch.frame_seed`).
    detect : dict, optional
        Detect and segment each frame first: keys ``prompt``, ``prompt_file``,
        ``detector``, ``segmenter`` (as for :func:`geosuction.perception.detect_frame`).
    jobs : int, optional
        Local worker processes (default: every core; 1 or a single frame file: in
        this process).
    executor : concurrent.futures.Executor, optional
        Run on it instead (a Dask cluster: ``Client(...).get_executor()``).
    frame_workers : int, optional
        ``score_frame(..., workers=)`` within each frame, when the pipeline has it.
    out : path, optional
        ``*.jsonl`` / ``*.ndjson`` (or a directory: ``<dir>/results.jsonl``): one JSON
        line per frame and method, appended and flushed as each frame finishes, so
        an interrupted run keeps every finished frame. Any other name: one JSON
        document ``{"frames": [...]}`` written atomically at the end (also when
        the run is interrupted by an exception or Ctrl-C).
    overlay : path, optional
        Heatmap PNGs: the path itself for one frame file and one method, else
        ``<stem>_<frame>_<method>.png`` beside it; a directory (trailing ``/``)
        gets ``<frame>_<method>.png``.
    resume : bool
        Keep ``out`` (a JSONL file) and skip every frame whose methods are all in it.
    ordered : bool
        Reports in input order (default) or as frames finish.
    workspace : geosuction.workspace.Workspace, optional
        Where the offline segmentation looks (frames without masks).
    background : (H, W) float32, metres, optional
        The empty scene's depth from the same camera, set as every frame's
        ``depth_background_m`` (frames without masks are segmented against it); a frame
        of another size is that frame's error.

    Returns
    -------
    iterator of ScoreReport
        One per frame, resumed frames included. Writing happens as it is consumed.

    Raises
    ------
    ValueError
        Before any frame is scored: an output over an input file, two outputs on
        one path, an output directory that cannot be created, ``resume`` without a
        JSONL ``out``, an unknown method, bad ``jobs``.
    """
    from .batch import _check_methods

    methods = _check_methods(tuple(methods))
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise ValueError(f"jobs must be a positive int, got {jobs!r}")
    pairs, inputs, file_names, single = _score_inputs(sources, methods)
    out_path, stream = _check_score_outputs(out, overlay, inputs, methods, file_names, pairs,
                                            single)
    done = _resume_state(resume, stream, out_path)
    plan = None if overlay is None else _OverlayPlan(overlay, single)
    prepare = _prepare_step(detect, background)
    input_keys = {_key(p) for p in inputs}
    return _score_run(pairs, params, methods, approach, rng, prepare, jobs, executor,
                      frame_workers, out_path, stream, plan, done, resume, ordered, input_keys,
                      workspace)


def _score_inputs(
    sources: Any, methods: tuple[str, ...]
) -> tuple[list[tuple[str, Any]], list[Path], list[tuple[str, Path]], bool]:
    """The inputs of :func:`score_files`: ``(frame_id, item)`` pairs, the input paths,
    the ``(frame_id, path)`` of the frame files (not recordings), and whether the run is
    a single frame file (or frame) with a single method (its overlay is the path itself)."""
    from .batch import RECORDING_SUFFIXES

    pairs = expand_inputs(sources)
    inputs = [p for _, p in pairs if isinstance(p, Path)]
    file_names = [(fid, p) for fid, p in pairs
                  if isinstance(p, Path) and p.suffix.lower() not in RECORDING_SUFFIXES]
    single = (len(pairs) == 1 and len(methods) == 1
              and not (isinstance(pairs[0][1], Path) and pairs[0][1].suffix.lower()
                       in RECORDING_SUFFIXES))
    return pairs, inputs, file_names, single


def _resume_state(resume: bool, stream: bool, out_path: Path | None) -> dict[str, dict[str, dict]]:
    """The records already in ``out_path`` for ``resume`` (``{}`` without it): ``ValueError``
    when ``out`` is not JSON lines or not our results file; never truncates it."""
    if resume and not stream:
        raise ValueError("resume needs a JSON-lines results file (--out results.jsonl)")
    done: dict[str, dict[str, dict]] = {}
    if resume:  # refuses a file that is not our results file; never truncates
        from .batch import prepare_resume

        done = prepare_resume(out_path)
    return done


@dataclass(frozen=True, eq=False)
class _Prepare:
    """The steps run on each frame before scoring (picklable): the background, then the
    detection."""

    background: np.ndarray | None = None
    detect: _Detect | None = None

    def __call__(self, frame):
        notes: tuple[str, ...] = ()
        timings: dict[str, float] = {}
        if self.background is not None:
            frame = frame.replace(depth_background_m=self.background)
        if self.detect is not None:
            frame, notes, timings = self.detect(frame)
        return frame, notes, timings


def _prepare_step(detect: dict | None, background: np.ndarray | None) -> _Prepare | None:
    """:func:`score_files`' per-frame step, or None when there is nothing to do."""
    step = _detect_step(detect)
    if step is None and background is None:
        return None
    return _Prepare(background=None if background is None
                    else np.asarray(background, dtype=np.float32), detect=step)


def _detect_step(detect: dict | None) -> _Detect | None:
    """The per-frame detection step of :func:`score_files` (None without ``detect``); its
    prompt file is read now, so a missing or empty one raises before any frame runs."""
    if not detect:
        return None
    from .perception import read_prompt_file

    if detect.get("prompt_file") is not None:
        read_prompt_file(detect["prompt_file"])
    return _Detect(**detect)


def _check_score_outputs(out, overlay, inputs, methods, file_names, pairs, single
                         ) -> tuple[Path | None, bool]:
    """Every output path of a scoring run, checked by :func:`geosuction.io.check_output_paths`
    before any frame is read: ``(results path or None, whether it streams JSON lines)``."""
    from .batch import frame_name

    outputs: dict[str, Any] = {}
    if out is not None:
        outputs["--out"] = out
    if overlay is not None:
        if not os.fspath(overlay):
            raise ValueError("--overlay: empty output path")
        plan = _OverlayPlan(overlay, single)
        named = [(frame_name(pairs[0][0]), methods[0])] if single else \
            [(frame_name(fid), m) for fid, _ in file_names for m in methods]
        if not named:  # only recordings: their frames are named as they are read
            outputs["--overlay"] = os.fspath(plan.parent) + os.sep
        for name, m in named:
            outputs["--overlay" if single else f"--overlay ({name}, {m})"] = plan.target(name, m)
    final = check_output_paths(outputs, inputs, default_names={
        "--out": DEFAULT_RESULTS_NAME, "--overlay": "overlay.png"})
    if "--out" not in final:
        return None, False
    out_path = final["--out"]
    if os.fspath(out) == "-" or out_path == Path("-"):
        raise ValueError("--out -: standard output is the CLI's (score_files writes files)")
    return out_path, out_path.suffix.lower() in STREAM_SUFFIXES


def _open_stream(path: Path, *, append: bool):
    """The JSONL results file: created 0666 minus the umask; appended to, or truncated."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC)
    return os.fdopen(os.open(path, flags, 0o666), "w", encoding="utf-8")


def _finish(rep, plan, input_keys) -> ScoreReport:
    """Records, overlays and logged notes of one batch report."""
    records = []
    for res in rep.results:
        record = res.to_dict()
        record["frame"] = rep.name
        record["frame_id"] = rep.frame_id
        records.append(record)
    for note in rep.notes:
        level = logging.INFO if note.startswith("ignored keys") else logging.WARNING
        logger.log(level, "%s: %s", rep.name, note)
    seen: set[str] = set()
    for res in rep.results:
        for note in res.notes:
            if note not in seen:
                seen.add(note)
                logger.warning("%s: %s", rep.name, note)
    overlays: list[Path] = []
    error = rep.error
    if plan is not None:
        for res, png in zip(rep.results, rep.overlay_png):
            target = plan.target(rep.name, res.method)
            try:
                if _key(target) in input_keys:
                    raise ValueError(f"refusing to write the overlay {target} over an input")
                _write_atomic(target, png)
            except (OSError, ValueError) as exc:
                error = error or f"cannot write overlay {target}: {_one_line(exc)}"
                continue
            overlays.append(target)
    return ScoreReport(rep.frame_id, tuple(records), rep.results, tuple(overlays), rep.notes,
                       error)


def _score_run(pairs, params, methods, approach, rng, prepare, jobs, executor, frame_workers,
               out_path, stream, plan, done, resume, ordered, input_keys,
               workspace=None) -> Iterator[ScoreReport]:
    from .batch import count_frames, default_workers, iter_sources, score_frames

    resumed: list[ScoreReport] = []

    def todo():
        for fid, item in iter_sources(pairs):
            have = done.get(fid)
            if have is not None and all(m in have for m in methods):
                resumed.append(ScoreReport(fid, tuple(have[m] for m in methods), resumed=True))
                continue
            yield fid, item

    n_frames = count_frames(pairs)
    workers = jobs
    if executor is None and n_frames is not None:  # no more processes than frames
        workers = max(1, min(workers or default_workers(), n_frames))
    fh = None
    collected: list[dict] = []
    if stream:
        fh = _open_stream(out_path, append=resume)
    try:
        reports = score_frames(todo(), params, method=methods, workers=workers, executor=executor,
                               ordered=ordered, rng=rng, approach=approach,
                               overlay=plan is not None, prepare=prepare,
                               frame_workers=frame_workers, workspace=workspace)
        for rep in reports:
            while resumed:
                yield resumed.pop(0)
            report = _finish(rep, plan, input_keys)
            lines = list(report.records)
            if report.error is not None:
                lines.append({"frame_id": report.frame_id, "frame": report.name,
                              "error": report.error})
            if fh is not None:
                fh.write("".join(json.dumps(r, allow_nan=False) + "\n" for r in lines))
                fh.flush()
            elif out_path is not None:
                collected.extend(report.records)
            yield report
        while resumed:
            yield resumed.pop(0)
    finally:
        if fh is not None:
            fh.close()
        elif out_path is not None:
            _write_atomic(out_path, (json.dumps({"frames": collected}, indent=2, allow_nan=False)
                                     + "\n").encode())
