"""``--out-bag``: a command's results as ROS 2 messages in an MCAP rosbag2 beside its input
images, stamped like them, for Foxglove (or ``ros2 bag play`` into RViz). The topics are listed
in docs/formats.md; the messages are standard types (``sensor_msgs/Image`` masks,
``visualization_msgs/MarkerArray`` crop lines and stalks, ``geometry_msgs/PoseStamped`` heading
and lateral offset).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from agrivision.errors import ConfigError
from agrivision.io.bags import BagWriter, Marker
from agrivision.sources.frames import Frame

#: Results of each command under ``/agrivision/<command>/...``.
RESULT_NAMESPACE = "/agrivision"
#: Frame of the heading / lateral-offset pose: base_link in the row line's frame (x along the row).
ROW_FRAME = "row"
BASE_FRAME, CAMERA_FRAME, CAMERA_OPTICAL_FRAME = "base_link", "camera", "camera_optical"
#: Colours (RGBA in [0, 1]) and widths (m) of the markers.
ROW_LINE_RGBA, ROW_LINE_WIDTH_M = (1.0, 0.0, 1.0, 1.0), 0.02
STALK_RGBA, STALK_MARKER_HEIGHT_M = (1.0, 0.85, 0.0, 0.9), 0.1
TEXT_RGBA, TEXT_HEIGHT_M = (1.0, 1.0, 1.0, 1.0), 0.03


def topic(command: str, name: str) -> str:
    """``/agrivision/<command>/<name>``."""
    return f"{RESULT_NAMESPACE}/{command}/{name}"


class ResultBag:
    """The ``--out-bag`` of one command (a no-op when ``path`` is None).

    Use :meth:`frames` around the frame source so each input image is kept until its result is
    written (:meth:`input`), then :meth:`mask`, :meth:`row_pose`, :meth:`markers`. Written
    atomically: the bag appears at ``path`` when the command finishes, not at all when it fails.

    Args:
        path: the bag folder to create (must not exist), or None.
        image_role: the frame role of the input image copied into the bag.
        image_topic: its topic in the bag (the input's own topic name).
    """

    def __init__(self, path: Path | None, image_role: str, image_topic: str) -> None:
        if path is not None and path.exists():
            raise ConfigError(f"--out-bag {path}: already exists; expected a new bag folder")
        self.path = path
        self.image_role = image_role
        self.image_topic = image_topic
        self._writer: BagWriter | None = BagWriter(path, format="mcap") if path is not None else None
        self._frames: dict[int, Frame] = {}

    def __enter__(self) -> ResultBag:
        if self._writer is not None:
            self._writer.__enter__()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._writer is not None:
            self._writer.__exit__(exc_type, exc, tb)

    def frames(self, source: Iterable[Frame]) -> Iterator[Frame]:
        """``source``'s frames, each kept until :meth:`input` takes its image."""
        for frame in source:
            if self._writer is not None:
                self._frames[frame.index] = frame
            yield frame

    def input(self, index: int, stamp_ns: int) -> None:
        """Copy frame ``index``'s input image into the bag (and forget the frame and any earlier
        one: those were skipped)."""
        if self._writer is None:
            return
        frame = self._frames.get(index)
        for old in [k for k in self._frames if k <= index]:
            del self._frames[old]
        if frame is not None:
            self._writer.write_image(self.image_topic, stamp_ns, frame.image(self.image_role),
                                     frame_id=CAMERA_FRAME)

    def mask(self, name: str, stamp_ns: int, mask: np.ndarray, command: str) -> None:
        """A class mask as a ``mono8`` ``sensor_msgs/Image`` on ``/agrivision/<command>/<name>``."""
        if self._writer is not None:
            self._writer.write_image(topic(command, name), stamp_ns, np.asarray(mask, np.uint8),
                                     frame_id=CAMERA_FRAME, encoding="mono8")

    def row_pose(self, command: str, stamp_ns: int, heading_deviation_rad: float,
                 lateral_offset_m: float) -> None:
        """Heading deviation and lateral offset as a ``geometry_msgs/PoseStamped``: base_link
        in the row line's frame (y = lateral offset, yaw = heading deviation). A frame without
        an estimate (NaN) gets no pose: readers and viewers refuse non-finite poses."""
        finite = math.isfinite(heading_deviation_rad) and math.isfinite(lateral_offset_m)
        if self._writer is None or not finite:
            return
        half = heading_deviation_rad / 2
        self._writer.write_pose(topic(command, "row_pose"), stamp_ns, (0.0, lateral_offset_m, 0.0),
                                (0.0, 0.0, math.sin(half), math.cos(half)), frame_id=ROW_FRAME)

    def markers(self, command: str, name: str, stamp_ns: int, markers: Sequence[Marker], frame_id: str) -> None:
        if self._writer is not None:
            self._writer.write_markers(topic(command, name), stamp_ns, markers, frame_id)


def line_markers(segments: Sequence[np.ndarray], ns: str = "crop_lines") -> list[Marker]:
    """One LINE_LIST marker of ``(2, 2)`` ground segments (m, base_link, z = 0)."""
    from agrivision.io.bags import MARKER_LINE_LIST

    if not segments:
        return []
    points = np.concatenate([np.column_stack([s, np.zeros(2)]) for s in segments])
    return [Marker(ns, 0, MARKER_LINE_LIST, points, np.zeros(3), np.array([ROW_LINE_WIDTH_M, 0, 0]),
                   np.array(ROW_LINE_RGBA))]


def stalk_markers(views: Iterable[Any]) -> list[Marker]:
    """A CYLINDER per measured stalk view at its 12 in point (the odometry frame, or the camera's
    optical frame without odometry), its width as the diameter, and the width in mm as a TEXT
    marker beside it."""
    from agrivision.io.bags import MARKER_CYLINDER, MARKER_TEXT

    out: list[Marker] = []
    for k, view in enumerate(views):
        position = np.asarray(view.position, np.float64)
        width = float(view.width_m)
        if not (np.all(np.isfinite(position)) and math.isfinite(width)):
            continue
        out.append(Marker("stalks", k, MARKER_CYLINDER, np.zeros((0, 3)), position,
                          np.array([width, width, STALK_MARKER_HEIGHT_M]), np.array(STALK_RGBA)))
        out.append(Marker("stalk_widths", k, MARKER_TEXT, np.zeros((0, 3)),
                          position + np.array([0.0, 0.0, STALK_MARKER_HEIGHT_M]),
                          np.array([0.0, 0.0, TEXT_HEIGHT_M]), np.array(TEXT_RGBA), f"{1000 * width:.1f} mm"))
    return out


__all__ = ["ResultBag", "topic", "line_markers", "stalk_markers", "RESULT_NAMESPACE", "ROW_FRAME", "BASE_FRAME"]
