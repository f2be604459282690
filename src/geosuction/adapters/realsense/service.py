"""What ``geosuction capture`` calls: frames or a recording from a camera (or a recording)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...frame import Frame
from .common import CaptureSettings
from .live import capture_frames
from .playback import iter_recording
from .recording import record

__all__ = ["CaptureResult", "capture", "frames_from_recording", "numbered"]


@dataclass(frozen=True, eq=False)
class CaptureResult:
    """What a capture wrote: ``frames`` as ``(path, frame)`` pairs, or the ``recording`` path."""

    frames: list[tuple[Path, Frame]] = field(default_factory=list)
    recording: Path | None = None


def numbered(out: Path, k: int, n: int) -> Path:
    """``out`` itself for one frame, else ``out_000.npz``, ``out_001.npz``, ..."""
    return out if n == 1 else out.with_name(f"{out.stem}_{k:03d}{out.suffix or '.npz'}")


def frames_from_recording(path: str | Path, n_frames: int, settings: CaptureSettings,
                          cam2base: Any = None) -> list[Frame]:
    """The first ``n_frames`` frames of a recording, each the average of ``settings.n_average``."""
    from .common import average_frames

    frames: list[Frame] = []
    group: list[Frame] = []
    for frame in iter_recording(path, settings=settings, cam2base=cam2base):
        group.append(frame)
        if len(group) == settings.n_average:
            frames.append(group[0] if len(group) == 1 else average_frames(group))
            group = []
            if len(frames) == n_frames:
                break
    if len(frames) < n_frames:
        raise ValueError(
            f"{Path(path).name} holds {len(frames)} frame(s) of {settings.n_average} averaged, "
            f"fewer than --frames {n_frames}"
        )
    return frames


def capture(
    settings: CaptureSettings,
    *,
    out: str | Path | None = None,
    n_frames: int = 1,
    record_to: str | Path | None = None,
    seconds: float | None = None,
    from_recording: str | Path | None = None,
    cell: Any = None,
    progress: Callable[[float], None] | None = None,
) -> CaptureResult:
    """Write ``n_frames`` frames to ``out`` (.npz), or record ``seconds`` to ``record_to`` (.db3).

    Frames come from the live camera ``settings`` selects, or from
    ``from_recording``. With ``cell`` (a :class:`~geosuction.cell.CellConfig`)
    each frame stores the cell's camera pose (``cell.camera_to_base()``: for
    eye-in-hand, at the configured capture pose; this does not talk to the
    robot). ``ValueError`` for contradictory arguments, ``RealSenseError``
    for camera problems.
    """
    from ...io import write_frame

    if (out is None) == (record_to is None):
        raise ValueError("give exactly one of --out FRAME.npz or --record RUN.db3")
    cam2base = None if cell is None else cell.camera_to_base()
    if n_frames < 1:
        raise ValueError(f"--frames must be >= 1, got {n_frames}")
    if record_to is not None:
        if seconds is None:
            raise ValueError("--record needs --seconds")
        if from_recording:
            raise ValueError("--record takes a live camera, not --from-recording")
        return CaptureResult(recording=record(record_to, seconds, settings, progress=progress))
    if from_recording:
        frames = frames_from_recording(from_recording, n_frames, settings, cam2base)
    else:
        frames = capture_frames(n_frames, settings, cam2base=cam2base)
    out = Path(out)
    written = [(write_frame(numbered(out, k, len(frames)), f), f) for k, f in enumerate(frames)]
    return CaptureResult(frames=written)
