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

Services: :func:`detect_files` (``geosuction detect``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .io import read_frame, write_frame, write_png

__all__ = ["DetectReport", "detect_files"]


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


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


def _check_out_dir(path: Path) -> None:
    """The same check :func:`geosuction.io.atomic_path` makes, before the detector runs
    (a failed write would otherwise waste a paid VLM call)."""
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise ValueError(f"output directory does not exist: {directory}")


def detect_files(
    paths: Sequence[str | os.PathLike],
    outs: Sequence[str | os.PathLike],
    *,
    overlays: Sequence[str | os.PathLike | None] | None = None,
    prompt: str | None = None,
    prompt_file: str | os.PathLike | None = None,
    detector: str | None = None,
    segmenter: str | None = None,
    detector_options: dict | None = None,
    segmenter_options: dict | None = None,
    client: Any = None,
    segmenter_model: Any = None,
    rng: int | np.random.SeedSequence | np.random.Generator | None = None,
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
    from .perception import DETECTORS, SEGMENTERS, DetectionError, detect_frame, draw_detections
    from .perception import read_prompt_file

    paths = [Path(p) for p in paths]
    outs = [Path(p) for p in outs]
    overlays = [None] * len(paths) if overlays is None else [
        None if p is None else Path(p) for p in overlays
    ]
    if not (len(outs) == len(overlays) == len(paths)):
        raise ValueError(
            f"{len(paths)} frame(s) but {len(outs)} out path(s) and {len(overlays)} overlay(s)"
        )
    if detector is not None and detector not in DETECTORS:
        raise ValueError(f"detector must be one of {sorted(DETECTORS)}, got {detector!r}")
    if segmenter is not None and segmenter not in SEGMENTERS:
        raise ValueError(f"segmenter must be one of {sorted(SEGMENTERS)}, got {segmenter!r}")
    if prompt_file is not None:
        read_prompt_file(prompt_file)
    reports = []
    for path, out, overlay in zip(paths, outs, overlays):
        detection = None
        try:
            _check_out_dir(out)
            if overlay is not None:
                _check_out_dir(overlay)
            frame = read_frame(path)
            detection = detect_frame(
                frame,
                prompt=prompt,
                prompt_file=prompt_file,
                detector=detector,
                segmenter=segmenter,
                detector_options=detector_options,
                segmenter_options=segmenter_options,
                client=client,
                segmenter_model=segmenter_model,
                rng=rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng),
            )
            write_frame(out, detection.frame)
            if overlay is not None:
                write_png(overlay, draw_detections(detection.frame.rgb, detection))
        except (ValueError, OSError, DetectionError) as exc:
            reports.append(DetectReport(path, out, overlay, detection, _one_line(exc)))
            continue
        reports.append(DetectReport(path, out, overlay, detection))
    return reports
