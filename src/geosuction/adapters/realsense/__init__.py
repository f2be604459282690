"""Intel RealSense capture and recordings as :class:`~geosuction.frame.Frame` s.

Needs the ``realsense`` extra (``pip install 'geosuction[realsense]'``, which
brings ``pyrealsense2``; on Linux the system also needs ``libusb-1.0-0``).
Importing this package does not import pyrealsense2; the first call that
needs it raises an ``ImportError`` naming the extra when it is missing.

One module per responsibility, all returning core types:

- :mod:`.live`: :func:`capture_frame` / :func:`capture_frames` grab frames
  (optionally the average of N) from a live camera or from any started
  ``pyrealsense2.pipeline`` you pass in; :func:`check_device` and
  :func:`list_devices` say which camera is there and what it can stream;
- :mod:`.recording`: :func:`record` writes a live session to a rosbag2
  ``.db3`` file (librealsense 2.59 writes ``.db3`` only; it still *reads*
  ROS1 ``.bag``); :func:`write_recording` turns Frames into a ``.db3``
  through a ``pyrealsense2.software_device`` (synthetic recordings, tests,
  demos);
- :mod:`.playback`: :func:`iter_recording` plays a ``.db3`` or ``.bag``
  back, frame by frame, without a device;
- :mod:`.common`: settings, errors and the frameset -> Frame conversion;
- :mod:`.service`: what ``geosuction capture`` calls (imported on its own).

Every frame has depth aligned to the colour grid, depth in metres from the
device's own depth scale (never an assumed 1 mm) and the pinhole intrinsics of
the colour stream as reported by the device. The colour stream's distortion
model and coefficients are kept in ``frame.meta["distortion"]``; the core uses
the pinhole part only (D455 colour distortion is small).

>>> from geosuction.adapters.realsense import iter_recording  # doctest: +SKIP
>>> for frame in iter_recording("run.db3"):  # doctest: +SKIP
...     print(frame.timestamp_s, frame.shape)
"""

from .common import (
    RECORDING_SUFFIXES,
    CaptureSettings,
    RealSenseError,
    average_frames,
    frameset_to_frame,
)
from .live import D455_MODES, USB2_MODES, capture_frame, capture_frames, check_device, list_devices
from .playback import DRAIN_S, iter_recording
from .recording import record, write_recording

__all__ = [
    "D455_MODES",
    "DRAIN_S",
    "RECORDING_SUFFIXES",
    "USB2_MODES",
    "CaptureSettings",
    "RealSenseError",
    "average_frames",
    "capture_frame",
    "capture_frames",
    "check_device",
    "frameset_to_frame",
    "iter_recording",
    "list_devices",
    "record",
    "write_recording",
]
