"""Bridges to the libraries users already hold: Open3D and ROS 2 messages.

- :mod:`geosuction.interop.ros` turns ``sensor_msgs/Image`` + ``CameraInfo``
  (as ``rosbags`` or ``rclpy`` give them, or plain dicts with their fields)
  into a :class:`~geosuction.Frame`. Numpy only: ROS is never imported.
- :mod:`geosuction.interop.open3d` draws a :class:`~geosuction.FrameResult` as
  Open3D geometry (a point cloud coloured by score, a cup mesh at each grasp).
  It needs the ``sim`` extra (``pip install 'geosuction[sim]'``) and imports
  Open3D only when it is itself imported; frames *from* Open3D need no import
  at all: :meth:`geosuction.Frame.from_open3d`.

Importing this package imports neither Open3D nor ROS.
"""

from __future__ import annotations

from .ros import frame_from_ros, image_from_ros

__all__ = ["frame_from_ros", "image_from_ros"]
