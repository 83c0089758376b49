"""Read and write ROS bags (rosbag1 ``.bag``, rosbag2 MCAP or SQLite3) without a ROS install.

Built on the ``rosbags`` library. ROS messages never leave this module: the reader decodes
them into the plain dataclasses below, and the writer builds them from numpy arrays.

Supported message types (read and write):

==================================  =========================================================
``sensor_msgs/msg/Image``           :class:`ImageMsg` (see the encodings below)
``sensor_msgs/msg/CompressedImage`` :class:`ImageMsg` (PNG / JPEG, and depth in the
                                    ``compressedDepth png`` layout; its RVL codec is not read)
``sensor_msgs/msg/CameraInfo``      :class:`CameraInfoMsg` (a :class:`PinholeCamera`)
``sensor_msgs/msg/NavSatFix``       :class:`GnssFix`
``sensor_msgs/msg/Imu``             :class:`ImuSample`
``nav_msgs/msg/Odometry``           :class:`PoseSample` (with twist)
``geometry_msgs/msg/PoseStamped``   :class:`PoseSample`
``geometry_msgs/msg/PoseWithCovarianceStamped``  :class:`PoseSample` (read only)
==================================  =========================================================

Image arrays follow the project conventions:

* colour encodings (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, Bayer, YUV) become
  ``(H, W, 3) uint8`` in RGB order (alpha dropped); 16-bit colour becomes ``(H, W, 3) uint16``
  RGB;
* ``mono8`` / ``8UC1`` -> ``(H, W) uint8``; ``mono16`` -> ``(H, W) uint16``;
* ``32FC1`` -> ``(H, W) float32`` depth in metres (0 or NaN = no return);
* ``16UC1`` -> ``(H, W) uint16`` kept as stored: by the ROS depth-image convention (REP 118)
  the unit is **millimetres** (0 = no return); divide by 1000 for metres.

Times: every record carries ``timestamp_ns`` (the message header stamp, ns since the epoch),
``receive_ns`` (the time the recorder stored it, the bag's own timestamp) and the header's
``frame_id``. Messages are yielded in bag (receive) time order.

Other raw encodings (``8UC3``, ``16SC1``, ...) are returned as stored, ``(H, W[, C])``.

Validation at read time: a NavSatFix with a NaN latitude, longitude or altitude (ROS uses
NaN for "no fix") and a pose with a non-finite position or orientation are rejected with
:class:`DataFormatError`, so downstream code never sees NaN; a CameraInfo without a valid
camera matrix (e.g. an uncalibrated driver's ``K = 0``) raises :class:`CalibrationError`.
Pass ``skip_invalid=True`` to skip such messages instead (they are listed in
:attr:`BagReader.invalid`).
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import (
    AgrivisionError,
    BagError,
    CalibrationError,
    DataFormatError,
    GeometryError,
    TopicNotFoundError,
)
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.transforms import SE3

FloatArray = NDArray[np.float64]
BagFormat = Literal["mcap", "sqlite3", "rosbag1"]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"

#: Message types this module decodes.
SUPPORTED_MSGTYPES: tuple[str, ...] = (
    IMAGE, COMPRESSED_IMAGE, CAMERA_INFO, NAVSATFIX, IMU, ODOMETRY, POSE_STAMPED,
    POSE_COV_STAMPED, TF_MESSAGE, MARKER_ARRAY, POINT_CLOUD2,
)
#: visualization_msgs/Marker types and actions used here.
MARKER_CYLINDER, MARKER_LINE_STRIP, MARKER_LINE_LIST, MARKER_TEXT = 3, 4, 5, 9
MARKER_ADD, MARKER_DELETEALL = 0, 3
#: sensor_msgs/PointField datatypes by numpy dtype (and back).
_POINT_FIELD_TYPES = {np.dtype(np.int8): 1, np.dtype(np.uint8): 2, np.dtype(np.int16): 3,
                      np.dtype(np.uint16): 4, np.dtype(np.int32): 5, np.dtype(np.uint32): 6,
                      np.dtype(np.float32): 7, np.dtype(np.float64): 8}
#: Message types that :class:`PoseSample` is decoded from.
POSE_MSGTYPES: tuple[str, ...] = (ODOMETRY, POSE_STAMPED, POSE_COV_STAMPED)

# NavSatFix.position_covariance_type values.
COVARIANCE_TYPE_UNKNOWN = 0
COVARIANCE_TYPE_KNOWN = 3


# ====================================================================== value types
@dataclass(frozen=True, eq=False)
class MessageRecord:
    """Fields common to every decoded message.

    Attributes:
        topic: topic name, e.g. ``/camera/image_raw``.
        timestamp_ns: header stamp (ns since the Unix epoch).
        receive_ns: time the message was recorded into the bag (ns since the epoch).
        frame_id: header ``frame_id``.
    """

    topic: str
    timestamp_ns: int
    receive_ns: int
    frame_id: str

    @property
    def timestamp_s(self) -> float:
        """Header stamp in seconds since the epoch (float64: ~0.2 us resolution today)."""
        return self.timestamp_ns * 1e-9


@dataclass(frozen=True, eq=False)
class ImageMsg(MessageRecord):
    """A decoded ``Image`` or ``CompressedImage``.

    Attributes:
        image: the pixels, see the module docstring for shapes, dtypes and units.
        encoding: the ROS encoding of the stored data (``rgb8``, ``bgr8``, ``mono16``,
            ``32FC1``, ...); for compressed images the encoding of the decoded pixels.
        compressed_format: the ``format`` field of a CompressedImage, None for raw images.
    """

    image: NDArray[Any]
    encoding: str
    compressed_format: str | None = None

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    def depth_metres(self) -> NDArray[np.float32]:
        """The image as ``(H, W)`` float32 depth in metres, NaN where there is no return:
        ``32FC1`` as stored (0 -> NaN), ``16UC1`` / ``mono16`` millimetres (REP 118) / 1000.

        Raises:
            BagError: any other encoding.
        """
        if self.encoding == "32FC1":
            depth = self.image.astype(np.float32, copy=True)
        elif self.encoding in ("16UC1", "mono16"):
            depth = self.image.astype(np.float32) / np.float32(1000.0)
        else:
            raise BagError(f"{self.topic}: encoding '{self.encoding}' is no depth image "
                           "(expected 32FC1 m or 16UC1 mm)")
        depth[~(depth > 0)] = np.nan  # 0 (and NaN) mean no return; the comparison keeps NaN out
        return depth


@dataclass(frozen=True, eq=False)
class CameraInfoMsg(MessageRecord):
    """A decoded ``CameraInfo``.

    Attributes:
        camera: intrinsics and plumb-bob distortion (``K``, ``D``, width, height).
        stereo_baseline_m: ``-P[0, 3] / P[0, 0]`` (m): the baseline of the right camera of a
            rectified stereo pair, 0 for a left or monocular camera.
    """

    camera: PinholeCamera
    stereo_baseline_m: float = 0.0


@dataclass(frozen=True, eq=False)
class GnssFix(MessageRecord):
    """A decoded ``NavSatFix``.

    Attributes:
        lat: WGS84 latitude (degrees, > 0 north), finite.
        lon: WGS84 longitude (degrees, > 0 east), finite.
        alt: altitude above the WGS84 ellipsoid (m), finite.
        status: ``NavSatStatus.status``: -1 no fix, 0 fix, 1 SBAS, 2 GBAS (RTK).
        service: ``NavSatStatus.service`` bit mask (1 GPS, 2 GLONASS, 4 COMPASS, 8 GALILEO).
        covariance: ``(3, 3)`` position covariance (m^2) in the ENU frame at the fix.
        covariance_type: 0 unknown, 1 approximated, 2 diagonal known, 3 known.
    """

    lat: float
    lon: float
    alt: float
    status: int
    service: int
    covariance: FloatArray
    covariance_type: int


@dataclass(frozen=True, eq=False)
class ImuSample(MessageRecord):
    """A decoded ``Imu``.

    A field the driver marked as not provided (covariance element 0 = -1, the ROS
    convention) is None.

    Attributes:
        quat_xyzw: ``(4,)`` orientation ``(x, y, z, w)`` or None.
        angular_velocity: ``(3,)`` rad/s or None.
        linear_acceleration: ``(3,)`` m/s^2 or None.
        orientation_covariance: ``(3, 3)`` (rad^2; all zero = unknown).
        angular_velocity_covariance: ``(3, 3)`` ((rad/s)^2).
        linear_acceleration_covariance: ``(3, 3)`` ((m/s^2)^2).
    """

    quat_xyzw: FloatArray | None
    angular_velocity: FloatArray | None
    linear_acceleration: FloatArray | None
    orientation_covariance: FloatArray
    angular_velocity_covariance: FloatArray
    linear_acceleration_covariance: FloatArray


@dataclass(frozen=True, eq=False)
class PoseSample(MessageRecord):
    """A decoded ``Odometry``, ``PoseStamped`` or ``PoseWithCovarianceStamped``.

    The pose is ``T_frame_child``: the child frame (usually ``base_link``) expressed in the
    header frame (``odom`` / ``map``).

    Attributes:
        position: ``(3,)`` metres.
        quat_xyzw: ``(4,)`` orientation ``(x, y, z, w)``.
        child_frame_id: Odometry ``child_frame_id``; empty for PoseStamped.
        linear: ``(3,)`` twist linear velocity (m/s, in the child frame) or None.
        angular: ``(3,)`` twist angular velocity (rad/s, in the child frame) or None.
        covariance: ``(6, 6)`` pose covariance (x, y, z, rotx, roty, rotz) or None.
        msgtype: the ROS message type it was decoded from.
    """

    position: FloatArray
    quat_xyzw: FloatArray
    child_frame_id: str = ""
    linear: FloatArray | None = None
    angular: FloatArray | None = None
    covariance: FloatArray | None = None
    msgtype: str = POSE_STAMPED

    @property
    def se3(self) -> SE3:
        """The pose as an :class:`SE3` (child frame into header frame)."""
        return SE3.from_quat(self.position, self.quat_xyzw)


@dataclass(frozen=True, eq=False)
class TransformSample:
    """One ``geometry_msgs/TransformStamped`` of a TF message: ``T_parent_child``.

    Attributes:
        timestamp_ns: the transform's header stamp.
        parent: header ``frame_id``; child: ``child_frame_id``.
        position: ``(3,)`` translation (m); quat_xyzw: ``(4,)`` rotation ``(x, y, z, w)``.
    """

    timestamp_ns: int
    parent: str
    child: str
    position: FloatArray
    quat_xyzw: FloatArray


@dataclass(frozen=True, eq=False)
class TfMessage(MessageRecord):
    """A decoded ``tf2_msgs/TFMessage`` (``/tf`` or ``/tf_static``): its transforms. The
    record's stamp is the first transform's."""

    transforms: tuple[TransformSample, ...] = ()


@dataclass(frozen=True, eq=False)
class Marker:
    """One ``visualization_msgs/Marker`` (what agrivision writes of it).

    Attributes:
        ns, id: the marker's namespace and id (a viewer replaces a marker of the same pair).
        type: :data:`MARKER_LINE_LIST`, :data:`MARKER_LINE_STRIP`, :data:`MARKER_CYLINDER`, ...
        points: ``(N, 3)`` points (m, header frame) of a line marker; ``(0, 3)`` else.
        position: ``(3,)`` the marker's pose position (m).
        scale: ``(3,)`` size (m; a line marker's width is ``scale[0]``).
        rgba: ``(4,)`` colour in [0, 1].
        text: a text marker's text.
    """

    ns: str
    id: int
    type: int
    points: FloatArray
    position: FloatArray
    scale: FloatArray
    rgba: FloatArray
    text: str = ""


@dataclass(frozen=True, eq=False)
class MarkerArrayMsg(MessageRecord):
    """A decoded ``visualization_msgs/MarkerArray``; its stamp and frame are its first marker's
    (a frame with nothing to show holds one DELETEALL marker, left out of :attr:`markers`)."""

    markers: tuple[Marker, ...] = ()


@dataclass(frozen=True, eq=False)
class PointCloudMsg(MessageRecord):
    """A decoded ``sensor_msgs/PointCloud2``: one structured array, a field per named channel
    (``x``, ``y``, ``z`` and e.g. ``label``)."""

    points: NDArray[Any]


Record = (ImageMsg | CameraInfoMsg | GnssFix | ImuSample | PoseSample | TfMessage | MarkerArrayMsg
          | PointCloudMsg)


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag.

    Attributes:
        name: topic name.
        msgtype: ROS message type, e.g. ``sensor_msgs/msg/Image``.
        count: number of messages.
        frequency_hz: mean rate ``(count - 1) / (last - first receive time)``; None when the
            topic has fewer than two messages or they share one timestamp.
    """

    name: str
    msgtype: str
    count: int
    frequency_hz: float | None


@dataclass(frozen=True)
class InvalidMessage:
    """A message skipped by ``skip_invalid=True``: topic, header stamp (ns) and why."""

    topic: str
    timestamp_ns: int
    reason: str


@dataclass(frozen=True)
class BagInfo:
    """Summary of a bag, as ``ros2 bag info`` prints it.

    Attributes:
        path: the bag file (rosbag1) or directory (rosbag2).
        storage: ``rosbag1``, ``mcap`` or ``sqlite3``.
        start_ns, end_ns: receive times of the first and last message (ns); 0 when empty.
        duration_s: ``(end_ns - start_ns) / 1e9``.
        message_count: total number of messages.
        size_bytes: size on disk.
        topics: the topics, sorted by name.
    """

    path: Path
    storage: str
    start_ns: int
    end_ns: int
    duration_s: float
    message_count: int
    size_bytes: int
    topics: tuple[TopicInfo, ...]

    def topic(self, name: str) -> TopicInfo:
        """The :class:`TopicInfo` of ``name``; raises :class:`TopicNotFoundError`."""
        for info in self.topics:
            if info.name == name:
                return info
        raise _topic_not_found(name, self.path, [t.name for t in self.topics])


# ====================================================================== helpers
def _topic_not_found(topic: str, path: Path, available: Iterable[str]) -> TopicNotFoundError:
    names = sorted(available)
    listing = ", ".join(names) if names else "none"
    return TopicNotFoundError(f"{path}: topic '{topic}' not found; available topics: {listing}")


def _stamp_to_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _vec3(v: Any) -> FloatArray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def _quat(q: Any) -> FloatArray:
    return np.array([q.x, q.y, q.z, q.w], dtype=np.float64)


def _cov(values: Any, n: int) -> FloatArray:
    return np.asarray(values, dtype=np.float64).reshape(n, n).copy()


def _field(msg: Any, lower: str) -> Any:
    """A CameraInfo matrix field: ROS 2 spells it ``k``, ROS 1 ``K``."""
    return getattr(msg, lower) if hasattr(msg, lower) else getattr(msg, lower.upper())


# ====================================================================== image codecs
_COLOR_TO_RGB = {
    "rgb8": None,
    "bgr8": cv2.COLOR_BGR2RGB,
    "rgba8": cv2.COLOR_RGBA2RGB,
    "bgra8": cv2.COLOR_BGRA2RGB,
    "rgb16": None,
    "bgr16": cv2.COLOR_BGR2RGB,
    "rgba16": cv2.COLOR_RGBA2RGB,
    "bgra16": cv2.COLOR_BGRA2RGB,
}
_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4,
             "rgb16": 3, "bgr16": 3, "rgba16": 4, "bgra16": 4}
_GENERIC_DEPTH = {"8U": np.uint8, "8S": np.int8, "16U": np.uint16, "16S": np.int16,
                  "32S": np.int32, "32F": np.float32, "64F": np.float64}


def _layout(encoding: str) -> tuple[np.dtype[Any], int]:
    """dtype and channel count of a raw ROS image encoding."""
    enc = encoding.lower()
    if enc in _CHANNELS:
        return np.dtype(np.uint16 if enc.endswith("16") else np.uint8), _CHANNELS[enc]
    if enc in ("mono8",) or (enc.startswith("bayer_") and enc.endswith("8")):
        return np.dtype(np.uint8), 1
    if enc == "mono16" or (enc.startswith("bayer_") and enc.endswith("16")):
        return np.dtype(np.uint16), 1
    if enc in ("uyvy", "yuv422", "yuyv", "yuv422_yuy2"):
        return np.dtype(np.uint8), 2
    upper = encoding.upper()
    for depth, dtype in _GENERIC_DEPTH.items():
        if upper.startswith(depth + "C"):
            try:
                return np.dtype(dtype), int(upper[len(depth) + 1:] or 1)
            except ValueError:
                break
    raise ValueError(f"unsupported image encoding '{encoding}'")


def _bytes(data: Any) -> NDArray[np.uint8]:
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8).reshape(-1)


def decode_image(msg: Any, source: str = "image") -> tuple[NDArray[Any], str]:
    """Decode a ``sensor_msgs/Image`` message into a numpy array.

    Handles row padding (``step``) and byte order. See the module docstring for the output
    layout.

    Args:
        msg: a rosbags Image message (``height``, ``width``, ``encoding``, ``is_bigendian``,
            ``step``, ``data``).
        source: name used in error messages (topic and time).

    Returns:
        The image array and the stored encoding.

    Raises:
        BagError: unsupported encoding or a data size that does not match the header.
    """
    enc = str(msg.encoding)
    try:
        dtype, nchan = _layout(enc)
    except ValueError as err:
        raise BagError(f"{source}: {err}") from err
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = w * nchan * dtype.itemsize
    data = _bytes(msg.data)
    if step < row_bytes or data.size < step * h:
        raise BagError(
            f"{source}: {enc} image {w}x{h} needs {row_bytes} bytes per row and "
            f"{row_bytes * h} bytes, got step {step} and {data.size} bytes"
        )
    rows = data[: step * h].reshape(h, step)[:, :row_bytes]
    stored = dtype.newbyteorder(">") if msg.is_bigendian else dtype.newbyteorder("<")
    arr = np.ascontiguousarray(rows).view(stored)
    arr = arr.reshape((h, w) if nchan == 1 else (h, w, nchan)).astype(dtype.newbyteorder("="))
    low = enc.lower()
    if low in _COLOR_TO_RGB:
        code = _COLOR_TO_RGB[low]
        if code is not None:
            arr = cv2.cvtColor(arr, code)
    elif low.startswith("bayer_") or nchan == 2:
        from rosbags.image.image import convert_color  # defers cv2 colour tables

        target = "rgb16" if dtype.itemsize == 2 else "rgb8"
        try:
            arr = convert_color(arr, low, target)
        except Exception as err:  # rosbags.image errors
            raise BagError(f"{source}: cannot convert {enc} to {target}: {err}") from err
    return np.ascontiguousarray(arr), enc


def decode_compressed_image(msg: Any, source: str = "image") -> tuple[NDArray[Any], str]:
    """Decode a ``sensor_msgs/CompressedImage`` (PNG or JPEG) into a numpy array.

    Colour images become RGB ``(H, W, 3)``; 8- and 16-bit grey images stay ``(H, W)``;
    ``compressedDepth`` data are decoded by :func:`decode_compressed_depth`.

    Returns:
        The image array and its encoding (``rgb8``, ``mono8``, ``mono16``, ``32FC1``, ...).

    Raises:
        BagError: bytes OpenCV cannot decode, or compressedDepth data it refuses.
    """
    fmt = str(msg.format)
    if "compresseddepth" in fmt.lower():
        return decode_compressed_depth(fmt, _bytes(msg.data), source)
    buf = _bytes(msg.data)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise BagError(f"{source}: cannot decode CompressedImage data (format '{fmt}')")
    # image_transport writes "<original>; <codec> compressed <packed encoding>"; OpenCV decodes
    # colour as BGR unless the data were packed as RGB.
    packed_rgb = fmt.strip().lower().endswith("compressed rgb8")
    bits = 16 if img.dtype == np.uint16 else 8
    if img.ndim == 2:
        return img, f"mono{bits}"
    if img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2RGB if packed_rgb else cv2.COLOR_BGRA2RGB)
    elif not packed_rgb:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img), f"rgb{bits}"


# compressed_depth_image_transport: the data start with a 12-byte ConfigHeader (int32 format,
# 0 = inverse depth; float32 quantisation parameters A, B), then a 16-bit PNG. 32FC1 depth z is
# stored as q = A / z + B (0 = no return), so z = A / (q - B); 16UC1 depth (mm) is stored as is.
COMPRESSED_DEPTH_HEADER = np.dtype([("format", "<i4"), ("quant_a", "<f4"), ("quant_b", "<f4")])
#: The transport's defaults: depths at or beyond depth_max (m) are dropped; with
#: depth_quantization z0, A = z0 (z0 + 1) and B = 1 - A / depth_max, so one step of q spans
#: z^2 / A metres at depth z (0.1 mm at 1 m, 1 cm at 10 m) and depths nearer than
#: A / (65535 - B) (0.152 m) do not fit the 16 bits (stored here as no return).
COMPRESSED_DEPTH_MAX_M = 10.0
COMPRESSED_DEPTH_QUANTIZATION = 100.0


def decode_compressed_depth(fmt: str, data: NDArray[np.uint8], source: str = "image"
                            ) -> tuple[NDArray[Any], str]:
    """Decode ``compressedDepth`` data: ``32FC1`` -> ``(H, W)`` float32 metres (NaN = no
    return), ``16UC1`` -> ``(H, W)`` uint16 millimetres (0 = no return).

    Raises:
        BagError: the RVL codec, another encoding, a short header or an undecodable PNG.
    """
    encoding = fmt.split(";")[0].strip()
    codec = fmt.lower().split("compresseddepth")[-1].strip() or "png"  # older transports: no codec
    if codec != "png":
        raise BagError(f"{source}: compressedDepth codec '{codec}' is not supported (expected png)")
    if encoding not in ("32FC1", "16UC1"):
        raise BagError(f"{source}: compressedDepth encoding '{encoding}' unknown; expected 32FC1 or 16UC1")
    size = COMPRESSED_DEPTH_HEADER.itemsize
    png = cv2.imdecode(data[size:], cv2.IMREAD_UNCHANGED) if data.size > size else None
    if png is None or png.dtype != np.uint16 or png.ndim != 2:
        raise BagError(f"{source}: cannot decode compressedDepth data (format '{fmt}', {data.size} bytes)")
    if encoding == "16UC1":
        return np.ascontiguousarray(png), encoding
    header = np.frombuffer(data[:size].tobytes(), COMPRESSED_DEPTH_HEADER)[0]
    q = png.astype(np.float32)
    with np.errstate(divide="ignore"):
        depth = np.where(png > 0, np.float32(header["quant_a"]) / (q - np.float32(header["quant_b"])),
                         np.float32(np.nan))
    return depth.astype(np.float32), encoding


def encode_compressed_depth(depth: ArrayLike, depth_max_m: float = COMPRESSED_DEPTH_MAX_M,
                            quantization: float = COMPRESSED_DEPTH_QUANTIZATION,
                            source: str = "depth") -> tuple[str, NDArray[np.uint8]]:
    """Encode ``(H, W)`` float32 metres (``32FC1``, NaN / 0 = no return) or uint16 millimetres
    (``16UC1``) as image_transport's ``compressedDepth png``; returns ``(format, data)``.

    As in the transport, float depths at or beyond ``depth_max_m`` and millimetre depths
    beyond it become "no return".
    """
    arr = np.asarray(depth)
    if arr.ndim != 2 or arr.dtype not in (np.float32, np.uint16):
        raise BagError(f"{source}: compressedDepth expects (H, W) float32 m or uint16 mm, "
                       f"got shape {arr.shape} dtype {arr.dtype}")
    if not (depth_max_m > 0 and quantization > 0):
        raise BagError(f"{source}: compressedDepth depth_max_m and quantization must be > 0, "
                       f"got {depth_max_m}, {quantization}")
    header = np.zeros((), COMPRESSED_DEPTH_HEADER)
    if arr.dtype == np.uint16:
        encoding = "16UC1"
        stored = np.where(arr > np.uint16(depth_max_m * 1000.0), np.uint16(0), arr)
    else:
        encoding = "32FC1"
        a = np.float32(quantization * (quantization + 1.0))
        b = np.float32(1.0 - a / np.float32(depth_max_m))
        with np.errstate(divide="ignore", invalid="ignore"):
            q = a / arr + b
            valid = np.isfinite(arr) & (arr > 0) & (arr < depth_max_m) & (q < 65536)
            q = np.where(valid, q, 0.0)
        stored = q.astype(np.uint16)  # truncation, like the C++ float-to-ushort conversion
        header["quant_a"], header["quant_b"] = a, b
    ok, png = cv2.imencode(".png", stored)
    if not ok:
        raise BagError(f"{source}: OpenCV could not encode the depth image as PNG")
    data = np.concatenate([np.frombuffer(header.tobytes(), np.uint8), np.asarray(png, np.uint8).reshape(-1)])
    return f"{encoding}; compressedDepth png", data


def _infer_encoding(image: NDArray[Any]) -> str:
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        return "rgb8"
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint16:
        return "rgb16"
    if image.ndim == 2 and image.dtype == np.uint8:
        return "mono8"
    if image.ndim == 2 and image.dtype == np.uint16:
        return "mono16"
    if image.ndim == 2 and image.dtype == np.float32:
        return "32FC1"
    raise BagError(
        f"image: cannot infer a ROS encoding for shape {image.shape} dtype {image.dtype}; "
        "expected (H, W, 3) uint8 RGB, (H, W) uint8 / uint16 or (H, W) float32 depth (m), "
        "or pass encoding="
    )


def encode_image(image: ArrayLike,
                 encoding: str | None = None) -> tuple[NDArray[np.uint8], str, int]:
    """Pack an array for a ``sensor_msgs/Image``: the inverse of :func:`decode_image`.

    Args:
        image: ``(H, W, 3)`` RGB (uint8 / uint16), ``(H, W)`` mono uint8 / uint16, or
            ``(H, W)`` float32 depth (m). Colour input is always RGB, also for ``bgr8``.
        encoding: target encoding; None infers ``rgb8`` / ``rgb16`` / ``mono8`` / ``mono16``
            / ``32FC1`` from shape and dtype. ``bgr8`` / ``bgr16`` swap the channels so that
            reading returns the same RGB array; ``16UC1`` is depth in millimetres.

    Returns:
        ``(data, encoding, step)`` with ``data`` the row-major little/native-endian bytes.
    """
    arr = np.asarray(image)
    enc = _infer_encoding(arr) if encoding is None else encoding
    try:
        dtype, nchan = _layout(enc)
    except ValueError as err:
        raise BagError(f"image: {err}") from err
    low = enc.lower()
    if low.startswith("bayer_") or nchan == 2:
        raise BagError(f"image: writing encoding '{enc}' is not supported")
    if low in _COLOR_TO_RGB:
        if arr.ndim != 3 or arr.shape[2] != 3:
            raise BagError(f"image: encoding '{enc}' expects (H, W, 3) RGB, got shape {arr.shape}")
        if low.startswith("bgr"):
            arr = arr[..., ::-1]
        if nchan == 4:
            alpha = np.full(arr.shape[:2] + (1,), np.iinfo(dtype).max, dtype=arr.dtype)
            arr = np.concatenate([arr, alpha], axis=2)
    expected = arr.shape[:2] if nchan == 1 else arr.shape[:2] + (nchan,)
    if arr.ndim not in (2, 3) or arr.shape != expected:
        raise BagError(f"image: encoding '{enc}' expects {nchan} channel(s), got shape {arr.shape}")
    if arr.dtype != dtype:
        raise BagError(f"image: encoding '{enc}' expects dtype {dtype}, got {arr.dtype}")
    arr = np.ascontiguousarray(arr)
    step = arr.shape[1] * nchan * dtype.itemsize
    return arr.view(np.uint8).reshape(-1).copy(), enc, step


# ====================================================================== message decoding
def _decode_image(msg: Any, base: dict[str, Any], source: str) -> ImageMsg:
    image, enc = decode_image(msg, source)
    return ImageMsg(**base, image=image, encoding=enc)


def _decode_compressed(msg: Any, base: dict[str, Any], source: str) -> ImageMsg:
    image, enc = decode_compressed_image(msg, source)
    return ImageMsg(**base, image=image, encoding=enc, compressed_format=str(msg.format))


def _decode_camera_info(msg: Any, base: dict[str, Any], source: str) -> CameraInfoMsg:
    data = {
        "width": int(msg.width), "height": int(msg.height),
        "k": np.asarray(_field(msg, "k"), dtype=np.float64).tolist(),
        "d": np.asarray(_field(msg, "d"), dtype=np.float64).tolist(),
        "distortion_model": str(msg.distortion_model),
    }
    try:
        # Raises CalibrationError naming ``source`` for K = 0, unknown distortion models, ...
        camera = PinholeCamera.from_camera_info_dict(data, source=source)
    except (GeometryError, ValueError) as err:
        raise CalibrationError(f"{source}: invalid CameraInfo ({err})") from err
    P = np.asarray(_field(msg, "p"), dtype=np.float64).reshape(-1)
    baseline = float(-P[3] / P[0]) if P.size == 12 and P[0] > 0 else 0.0
    return CameraInfoMsg(**base, camera=camera, stereo_baseline_m=baseline)


def _decode_navsatfix(msg: Any, base: dict[str, Any], source: str) -> GnssFix:
    lat, lon, alt = float(msg.latitude), float(msg.longitude), float(msg.altitude)
    for name, value in (("latitude", lat), ("longitude", lon), ("altitude", alt)):
        if not math.isfinite(value):
            raise DataFormatError(
                f"{source}: NavSatFix {name} is {value}; expected a finite value "
                "(NaN means no fix)"
            )
    return GnssFix(
        **base, lat=lat, lon=lon, alt=alt, status=int(msg.status.status),
        service=int(msg.status.service), covariance=_cov(msg.position_covariance, 3),
        covariance_type=int(msg.position_covariance_type),
    )


def _provided(cov: FloatArray) -> bool:
    return not cov[0, 0] == -1.0


def _decode_imu(msg: Any, base: dict[str, Any], source: str) -> ImuSample:
    ocov = _cov(msg.orientation_covariance, 3)
    gcov = _cov(msg.angular_velocity_covariance, 3)
    acov = _cov(msg.linear_acceleration_covariance, 3)
    return ImuSample(
        **base,
        quat_xyzw=_quat(msg.orientation) if _provided(ocov) else None,
        angular_velocity=_vec3(msg.angular_velocity) if _provided(gcov) else None,
        linear_acceleration=_vec3(msg.linear_acceleration) if _provided(acov) else None,
        orientation_covariance=ocov, angular_velocity_covariance=gcov,
        linear_acceleration_covariance=acov,
    )


def _checked_pose(pose: Any, source: str) -> tuple[FloatArray, FloatArray]:
    position, quat = _vec3(pose.position), _quat(pose.orientation)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat))):
        raise DataFormatError(
            f"{source}: pose has non-finite values (position {position.tolist()}, "
            f"orientation {quat.tolist()}); expected finite numbers"
        )
    return position, quat


def _decode_odometry(msg: Any, base: dict[str, Any], source: str) -> PoseSample:
    position, quat = _checked_pose(msg.pose.pose, source)
    return PoseSample(
        **base, position=position, quat_xyzw=quat, child_frame_id=str(msg.child_frame_id),
        linear=_vec3(msg.twist.twist.linear), angular=_vec3(msg.twist.twist.angular),
        covariance=_cov(msg.pose.covariance, 6), msgtype=ODOMETRY,
    )


def _decode_pose_stamped(msg: Any, base: dict[str, Any], source: str) -> PoseSample:
    position, quat = _checked_pose(msg.pose, source)
    return PoseSample(**base, position=position, quat_xyzw=quat, msgtype=POSE_STAMPED)


def _decode_pose_cov(msg: Any, base: dict[str, Any], source: str) -> PoseSample:
    position, quat = _checked_pose(msg.pose.pose, source)
    return PoseSample(**base, position=position, quat_xyzw=quat,
                      covariance=_cov(msg.pose.covariance, 6), msgtype=POSE_COV_STAMPED)


def _decode_tf(msg: Any, base: dict[str, Any], source: str) -> TfMessage:
    transforms = []
    for t in msg.transforms:
        position = _vec3(t.transform.translation)
        quat = _quat(t.transform.rotation)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat))):
            raise DataFormatError(f"{source}: transform {t.header.frame_id} -> {t.child_frame_id}: "
                                  "expected a finite translation and rotation")
        transforms.append(TransformSample(_stamp_to_ns(t.header.stamp), str(t.header.frame_id),
                                          str(t.child_frame_id), position, quat))
    return TfMessage(**base, transforms=tuple(transforms))


def _decode_markers(msg: Any, base: dict[str, Any], source: str) -> MarkerArrayMsg:
    markers = []
    for m in msg.markers:
        if int(m.action) == MARKER_DELETEALL:
            continue
        points = np.array([[p.x, p.y, p.z] for p in m.points], dtype=np.float64).reshape(-1, 3)
        colour = m.color
        markers.append(Marker(str(m.ns), int(m.id), int(m.type), points, _vec3(m.pose.position),
                              _vec3(m.scale), np.array([colour.r, colour.g, colour.b, colour.a], np.float64),
                              str(m.text)))
    return MarkerArrayMsg(**base, markers=tuple(markers))


def _decode_point_cloud(msg: Any, base: dict[str, Any], source: str) -> PointCloudMsg:
    by_code = {code: dtype for dtype, code in _POINT_FIELD_TYPES.items()}
    try:
        dtype = np.dtype({"names": [str(f.name) for f in msg.fields],
                          "formats": [by_code[int(f.datatype)].newbyteorder(">" if msg.is_bigendian else "<")
                                      for f in msg.fields],
                          "offsets": [int(f.offset) for f in msg.fields], "itemsize": int(msg.point_step)})
        points = np.frombuffer(_bytes(msg.data).tobytes(), dtype=dtype, count=int(msg.width) * int(msg.height))
    except (KeyError, ValueError, TypeError) as err:
        raise DataFormatError(f"{source}: PointCloud2 fields and data do not agree ({err})") from err
    return PointCloudMsg(**base, points=points)


_DECODERS: dict[str, Callable[[Any, dict[str, Any], str], Any]] = {
    IMAGE: _decode_image,
    COMPRESSED_IMAGE: _decode_compressed,
    CAMERA_INFO: _decode_camera_info,
    NAVSATFIX: _decode_navsatfix,
    IMU: _decode_imu,
    ODOMETRY: _decode_odometry,
    POSE_STAMPED: _decode_pose_stamped,
    POSE_COV_STAMPED: _decode_pose_cov,
    TF_MESSAGE: _decode_tf,
    MARKER_ARRAY: _decode_markers,
    POINT_CLOUD2: _decode_point_cloud,
}


# ====================================================================== reader
def _resolve_bag_path(path: str | os.PathLike[str]) -> Path:
    """The bag a path names: a ``.bag`` file, a rosbag2 directory, or a storage file in one."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: bag not found (expected a rosbag1 .bag file or a rosbag2 directory)")
    if p.is_file() and p.suffix in (".mcap", ".db3") and (p.parent / "metadata.yaml").is_file():
        return p.parent
    if p.is_file() and p.name == "metadata.yaml":
        return p.parent
    return p


def _storage_of(path: Path) -> str:
    if path.is_file():
        return {".bag": "rosbag1", ".mcap": "mcap", ".db3": "sqlite3"}.get(path.suffix, "unknown")
    meta = path / "metadata.yaml"
    if meta.is_file():
        try:
            import yaml

            data = yaml.safe_load(meta.read_text(encoding="utf-8"))
            storage = data["rosbag2_bagfile_information"]["storage_identifier"]
            return str(storage)
        except Exception:  # noqa: BLE001 -- the reader reports a broken metadata file
            pass
    for suffix, name in ((".mcap", "mcap"), (".db3", "sqlite3")):
        if any(path.glob(f"*{suffix}")):
            return name
    return "unknown"


def _bag_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    return sorted(p for p in path.iterdir() if p.is_file())


def _suspect_files(path: Path) -> list[Path]:
    """The files of a rosbag2 directory that most likely broke opening it.

    ``metadata.yaml`` when it is missing or not YAML, else the storage files it lists.
    """
    import yaml

    meta = path / "metadata.yaml"
    try:
        data = yaml.safe_load(meta.read_text(encoding="utf-8"))
        names = data["rosbag2_bagfile_information"]["relative_file_paths"]
        files = [path / Path(str(n)).name for n in names]
    except Exception:  # noqa: BLE001 -- any failure here means metadata.yaml is the culprit
        return [meta]
    return files or [meta]


def _size_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in _bag_files(path))


class BagReader:
    """Read a rosbag1 ``.bag`` file or a rosbag2 directory (MCAP or SQLite3).

    Use as a context manager::

        with BagReader("drive.bag") as bag:
            for rec in bag.messages(["/camera/image_raw", "/gps/fix"]):
                ...

    Args:
        path: a ``.bag`` file, a rosbag2 directory, or a ``.mcap`` / ``.db3`` file inside one
            (its directory is opened; a bare ``.mcap`` file without ``metadata.yaml`` is read
            directly).
        skip_invalid: default for :meth:`messages`: skip invalid messages (NaN GNSS fix,
            non-finite pose) instead of raising :class:`DataFormatError`.

    Raises:
        BagError: the path does not exist or the bag cannot be opened (corrupt or not a bag).
    """

    def __init__(self, path: str | os.PathLike[str], *, skip_invalid: bool = False) -> None:
        self.path = _resolve_bag_path(path)
        self.storage = _storage_of(self.path)
        self.skip_invalid = skip_invalid
        #: Messages skipped as invalid so far (see ``skip_invalid``).
        self.invalid: list[InvalidMessage] = []
        self._reader: Any = None
        self._topics: list[TopicInfo] | None = None

    # -------------------------------------------------------------- open / close
    def open(self) -> None:
        """Open the bag (called by ``with``)."""
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        is_ros1 = self.path.is_file() and self.path.suffix == ".bag"
        store = get_typestore(Stores.ROS1_NOETIC if is_ros1 else Stores.ROS2_HUMBLE)
        try:
            reader = AnyReader([self.path], default_typestore=store)
            reader.open()
        except Exception as err:  # rosbags raises many types on corrupt input
            raise BagError(self._open_error(err)) from err
        self._reader = reader

    def _open_error(self, err: Exception) -> str:
        detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        if self.path.is_dir():
            culprit = ", ".join(str(p) for p in _suspect_files(self.path))
            return (f"{culprit}: cannot open rosbag2 directory {self.path} ({detail}); "
                    "expected a valid metadata.yaml and the .mcap / .db3 files it lists")
        return f"{self.path}: cannot open bag file ({detail}); expected a readable rosbag"

    def close(self) -> None:
        """Close the bag."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()

    def __enter__(self) -> BagReader:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def _r(self) -> Any:
        if self._reader is None:
            raise BagError(f"{self.path}: bag is not open; use 'with BagReader(path) as bag:'")
        return self._reader

    # -------------------------------------------------------------- metadata
    @property
    def message_count(self) -> int:
        """Total number of messages in the bag."""
        return int(self._r.message_count)

    @property
    def start_ns(self) -> int:
        """Receive time of the first message (ns since the epoch); 0 for an empty bag."""
        return int(self._r.start_time) if self.message_count else 0

    @property
    def end_ns(self) -> int:
        """Receive time of the last message (ns since the epoch); 0 for an empty bag."""
        if not self.message_count:
            return 0
        # rosbags reports an exclusive end: the last receive time + 1 ns.
        return int(self._r.end_time) - 1

    @property
    def duration_s(self) -> float:
        """``(end_ns - start_ns) / 1e9`` seconds."""
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def topic_names(self) -> list[str]:
        """Sorted topic names (cheap: no pass over the data)."""
        return sorted(self._r.topics)

    def msgtype(self, topic: str) -> str:
        """Message type of ``topic``; raises :class:`TopicNotFoundError`."""
        topics = self._r.topics
        if topic not in topics:
            raise _topic_not_found(topic, self.path, topics)
        return str(topics[topic].msgtype)

    @property
    def topics(self) -> list[TopicInfo]:
        """The topics, sorted by name, with counts and mean rates.

        The rates take one pass over the bag's message timestamps (payloads are not decoded);
        the result is cached.
        """
        if self._topics is None:
            first: dict[str, int] = {}
            last: dict[str, int] = {}
            for conn, t, _raw in self._raw_messages(()):
                first.setdefault(conn.topic, t)
                last[conn.topic] = t
            infos = []
            for name, info in sorted(self._r.topics.items()):
                count = int(info.msgcount)
                span = last.get(name, 0) - first.get(name, 0)
                rate = (count - 1) / (span * 1e-9) if count >= 2 and span > 0 else None
                infos.append(TopicInfo(name, str(info.msgtype), count, rate))
            self._topics = infos
        return list(self._topics)

    def info(self) -> BagInfo:
        """A :class:`BagInfo` summary."""
        return BagInfo(
            path=self.path, storage=self.storage, start_ns=self.start_ns, end_ns=self.end_ns,
            duration_s=self.duration_s, message_count=self.message_count,
            size_bytes=_size_bytes(self.path), topics=tuple(self.topics),
        )

    # -------------------------------------------------------------- messages
    def _connections(self, topics: Sequence[str] | None) -> list[Any]:
        reader = self._r
        available = reader.topics
        if topics is None:
            return [c for c in reader.connections if c.msgtype in _DECODERS]
        for topic in topics:
            if topic not in available:
                raise _topic_not_found(topic, self.path, available)
            msgtype = available[topic].msgtype
            if msgtype not in _DECODERS:
                raise BagError(
                    f"{self.path}: topic '{topic}' has unsupported message type '{msgtype}'; "
                    f"supported: {', '.join(SUPPORTED_MSGTYPES)}"
                )
        wanted = set(topics)
        return [c for c in reader.connections if c.topic in wanted]

    def _raw_messages(self, connections: Sequence[Any],
                      start_ns: int | None = None,
                      stop_ns: int | None = None) -> Iterator[tuple[Any, int, bytes]]:
        it = self._r.messages(connections=connections, start=start_ns, stop=stop_ns)
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except Exception as err:  # corrupt chunk, truncated file, ...
                files = [self.path] if self.path.is_file() else _suspect_files(self.path)
                raise BagError(
                    f"{', '.join(str(f) for f in files)}: cannot read the messages of bag "
                    f"{self.path} ({err}); the file is corrupt or truncated"
                ) from err
            yield item

    def messages(self, topics: str | Sequence[str] | None = None, *,
                 skip_invalid: bool | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[Record]:
        """Decoded messages in bag (receive) time order.

        Args:
            topics: topic name(s) to read; None reads every topic of a supported type
                (others, e.g. ``/tf``, are left out).
            skip_invalid: skip invalid messages and list them in :attr:`invalid` instead of
                raising; None uses the reader's default.
            start_ns, stop_ns: only messages received in ``[start_ns, stop_ns)``.

        Yields:
            :class:`ImageMsg`, :class:`CameraInfoMsg`, :class:`GnssFix`, :class:`ImuSample`
            or :class:`PoseSample` records.

        Raises:
            TopicNotFoundError: a requested topic is not in the bag.
            BagError: a requested topic has an unsupported type, or the data are corrupt.
            DataFormatError: an invalid message (NaN latitude, ...) when not skipping.
            CalibrationError: a CameraInfo with an invalid camera matrix (when not skipping).
        """
        if isinstance(topics, str):
            topics = [topics]
        skip = self.skip_invalid if skip_invalid is None else skip_invalid
        conns = self._connections(topics)
        if not conns:
            return
        for conn, receive_ns, raw in self._raw_messages(conns, start_ns, stop_ns):
            source = f"{self.path}: topic '{conn.topic}' at {receive_ns} ns"
            try:
                msg = self._r.deserialize(raw, conn.msgtype)
            except Exception as err:
                raise BagError(f"{source}: cannot deserialize {conn.msgtype} ({err})") from err
            # A TFMessage or MarkerArray has no header of its own: its first element's stamps it.
            items = getattr(msg, "transforms", None) or getattr(msg, "markers", None)
            header = msg.header if hasattr(msg, "header") else (items[0].header if items else None)
            stamp_ns = int(receive_ns) if header is None else _stamp_to_ns(header.stamp)
            source = f"{self.path}: topic '{conn.topic}' at header stamp {stamp_ns} ns"
            base = {"topic": conn.topic, "timestamp_ns": stamp_ns, "receive_ns": int(receive_ns),
                    "frame_id": "" if header is None else str(header.frame_id)}
            try:
                record = _DECODERS[conn.msgtype](msg, base, source)
            except (DataFormatError, CalibrationError) as err:
                # An uncalibrated CameraInfo (K = 0) is skippable like a NaN fix; a broken bag
                # is not.
                if isinstance(err, BagError) or not skip:
                    raise
                self.invalid.append(InvalidMessage(conn.topic, stamp_ns, str(err)))
                continue
            yield record

    def read_camera_info(self, topic: str) -> CameraInfoMsg:
        """The first CameraInfo on ``topic``.

        Raises:
            TopicNotFoundError: ``topic`` is not in the bag.
            BagError: ``topic`` is not a CameraInfo topic or has no messages.
        """
        msgtype = self.msgtype(topic)
        if msgtype != CAMERA_INFO:
            raise BagError(f"{self.path}: topic '{topic}' is {msgtype}, expected {CAMERA_INFO}")
        for rec in self.messages([topic]):
            assert isinstance(rec, CameraInfoMsg)
            return rec
        raise BagError(f"{self.path}: topic '{topic}' has no CameraInfo messages")


def bag_info(path: str | os.PathLike[str]) -> BagInfo:
    """Summarise a bag: storage, times, counts and per-topic rates.

    Raises:
        BagError: the path does not exist or is not a readable bag.
    """
    with BagReader(path) as bag:
        return bag.info()


def _format_time(ns: int) -> str:
    dt = datetime.fromtimestamp(ns // 1_000_000_000, tz=UTC)
    frac = ns % 1_000_000_000
    return f"{dt:%b %d %Y %H:%M:%S}.{frac:09d} ({ns // 1_000_000_000}.{frac:09d})"


def _format_size(n: int) -> str:
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} B"  # pragma: no cover


def format_bag_info(info: BagInfo) -> str:
    """Text summary laid out like ``ros2 bag info`` (times in UTC)."""
    rows = [
        ("Files", str(info.path)),
        ("Bag size", _format_size(info.size_bytes)),
        ("Storage id", info.storage),
        ("Duration", f"{info.duration_s:.9f}s"),
        ("Start", _format_time(info.start_ns)),
        ("End", _format_time(info.end_ns)),
        ("Messages", str(info.message_count)),
    ]
    lines = [f"{name + ':':<19}{value}" for name, value in rows]
    width = max((len(t.name) for t in info.topics), default=0)
    type_width = max((len(t.msgtype) for t in info.topics), default=0)
    for i, t in enumerate(info.topics):
        lead = f"{'Topic information:':<19}" if i == 0 else " " * 19
        rate = f"{t.frequency_hz:.2f} Hz" if t.frequency_hz is not None else "-"
        lines.append(f"{lead}Topic: {t.name:<{width}} | Type: {t.msgtype:<{type_width}} | "
                     f"Count: {t.count} | Rate: {rate}")
    if not info.topics:
        lines.append(f"{'Topic information:':<19}")
    return "\n".join(lines)


# ====================================================================== writer
class _MessageFactory:
    """Builds rosbags message objects for one type store (ROS 1 Noetic or ROS 2 Humble)."""

    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if TF_MESSAGE not in self.store.types:  # the Noetic store ships without tf2_msgs
            from rosbags.typesys import get_types_from_msg

            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_MESSAGE))
        self.t = self.store.types
        self._seq: dict[str, int] = {}

    def serialize(self, msg: Any, msgtype: str) -> memoryview | bytes:
        if self.ros1:
            return self.store.serialize_ros1(msg, msgtype)
        return self.store.serialize_cdr(msg, msgtype)

    def header(self, topic: str, stamp_ns: int, frame_id: str) -> Any:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        stamp = self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        if self.ros1:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return self.t["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def vector3(self, v: ArrayLike) -> Any:
        x, y, z = (float(c) for c in np.asarray(v, dtype=np.float64).reshape(3))
        return self.t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def point(self, v: ArrayLike) -> Any:
        x, y, z = (float(c) for c in np.asarray(v, dtype=np.float64).reshape(3))
        return self.t["geometry_msgs/msg/Point"](x=x, y=y, z=z)

    def quaternion(self, q: ArrayLike) -> Any:
        x, y, z, w = (float(c) for c in np.asarray(q, dtype=np.float64).reshape(4))
        return self.t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)

    def pose(self, position: ArrayLike, quat: ArrayLike) -> Any:
        return self.t["geometry_msgs/msg/Pose"](position=self.point(position),
                                                orientation=self.quaternion(quat))


def _array(name: str, value: ArrayLike | None, shape: tuple[int, ...],
           default: float = 0.0) -> FloatArray:
    if value is None:
        return np.full(shape, default, dtype=np.float64)
    arr = np.asarray(value, dtype=np.float64)
    if arr.size != int(np.prod(shape)):
        raise BagError(
            f"{name}: expected {int(np.prod(shape))} values {shape}, got shape {arr.shape}"
        )
    return arr.reshape(shape)


_FORMAT_BY_SUFFIX: dict[str, BagFormat] = {".bag": "rosbag1"}


class BagWriter:
    """Write a new bag: rosbag2 (MCAP or SQLite3 directory) or a rosbag1 ``.bag`` file.

    Output is atomic: messages go to a temporary folder beside the target, which is renamed
    onto ``path`` when the ``with`` block ends without an exception; on an exception the
    partial output is removed. Topics are registered on their first write. An existing
    ``path`` is never overwritten.

    Args:
        path: target directory (rosbag2) or ``.bag`` file (rosbag1).
        format: ``mcap``, ``sqlite3`` or ``rosbag1``; None picks ``rosbag1`` for a ``.bag``
            path and ``mcap`` otherwise.

    Every ``write_*`` takes ``stamp_ns`` (header stamp, ns since the epoch, >= 0) and an
    optional keyword ``receive_ns`` (the bag's record time; defaults to ``stamp_ns``).

    Raises:
        BagError: ``path`` exists, an unknown format, a rosbag1 path without ``.bag``, or a
            topic written with two message types.
    """

    def __init__(self, path: str | os.PathLike[str], format: BagFormat | None = None) -> None:  # noqa: A002
        self.path = Path(path)
        fmt = format or _FORMAT_BY_SUFFIX.get(self.path.suffix, "mcap")
        if fmt not in ("mcap", "sqlite3", "rosbag1"):
            raise BagError(
                f"{self.path}: bag format '{fmt}' unknown; expected mcap, sqlite3 or rosbag1"
            )
        if fmt == "rosbag1" and self.path.suffix != ".bag":
            raise BagError(f"{self.path}: a rosbag1 file name must end in .bag")
        if fmt != "rosbag1" and self.path.suffix == ".bag":
            raise BagError(f"{self.path}: a .bag path is a rosbag1 file; use format='rosbag1' "
                           "or a directory name for rosbag2")
        if self.path.exists():
            raise BagError(f"{self.path}: already exists; refusing to overwrite a bag")
        self.format: BagFormat = fmt
        self._factory: _MessageFactory | None = None
        self._writer: Any = None
        self._tmpdir: Path | None = None
        self._connections: dict[str, tuple[Any, str]] = {}

    # -------------------------------------------------------------- open / close
    def open(self) -> None:
        """Start writing into a temporary location beside :attr:`path`."""
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmpdir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".partial",
                                             dir=self.path.parent))
        # The bag keeps its final name inside the temporary folder: rosbag2 names its storage
        # file after the directory.
        staged = self._tmpdir / self.path.name
        try:
            if self.format == "rosbag1":
                self._writer = Writer1(staged)
            else:
                plugin = StoragePlugin.MCAP if self.format == "mcap" else StoragePlugin.SQLITE3
                self._writer = Writer2(staged, version=Writer2.VERSION_LATEST,
                                       storage_plugin=plugin)
            self._writer.open()
        except Exception as err:
            self._discard()
            raise BagError(f"{self.path}: cannot create bag ({err})") from err
        self._factory = _MessageFactory(ros1=self.format == "rosbag1")

    def close(self) -> None:
        """Finish the bag and move it onto :attr:`path`."""
        if self._writer is None or self._tmpdir is None:
            return
        writer, self._writer = self._writer, None
        try:
            writer.close()
            staged = self._tmpdir / self.path.name
            if self.format == "mcap":  # rosbags leaves chunk CRCs at 0 ("not computed")
                from agrivision.io.mcap_crc import fill_chunk_crcs

                fill_chunk_crcs(staged)
            if self.path.exists():
                raise BagError(f"{self.path}: appeared while writing; refusing to overwrite it")
            os.rename(staged, self.path)
        except AgrivisionError:
            self._discard()
            raise
        except Exception as err:
            self._discard()
            raise BagError(f"{self.path}: cannot finish bag ({err})") from err
        self._discard()

    def abort(self) -> None:
        """Stop writing and remove the partial output."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.abort()
            except Exception:  # noqa: BLE001 -- the partial output is deleted anyway
                pass
        self._discard()

    def _discard(self) -> None:
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -------------------------------------------------------------- low level
    @property
    def _f(self) -> _MessageFactory:
        if self._factory is None or self._writer is None:
            raise BagError(f"{self.path}: writer is not open; use 'with BagWriter(path) as bag:'")
        return self._factory

    def _write(self, topic: str, msgtype: str, msg: Any, receive_ns: int) -> None:
        f = self._f
        if topic not in self._connections:
            try:
                conn = self._writer.add_connection(topic, msgtype, typestore=f.store)
            except Exception as err:
                raise BagError(f"{self.path}: cannot add topic '{topic}' ({err})") from err
            self._connections[topic] = (conn, msgtype)
        conn, known = self._connections[topic]
        if known != msgtype:
            raise BagError(f"{self.path}: topic '{topic}' is {known}, cannot write a {msgtype}")
        if receive_ns < 0:
            raise BagError(f"{self.path}: topic '{topic}': receive time {receive_ns} ns < 0")
        self._writer.write(conn, int(receive_ns), f.serialize(msg, msgtype))

    def _header(self, topic: str, stamp_ns: int, frame_id: str) -> Any:
        if int(stamp_ns) < 0:
            raise BagError(f"{self.path}: topic '{topic}': stamp {stamp_ns} ns < 0")
        return self._f.header(topic, stamp_ns, frame_id)

    # -------------------------------------------------------------- typed writers
    def write_image(self, topic: str, stamp_ns: int, array: ArrayLike,
                    encoding: str | None = None, frame_id: str = "camera", *,
                    receive_ns: int | None = None) -> None:
        """Write a ``sensor_msgs/Image``.

        Args:
            array: ``(H, W, 3)`` RGB uint8 (or uint16), ``(H, W)`` uint8 / uint16, or
                ``(H, W)`` float32 depth (m). Colour input is RGB whatever the encoding.
            encoding: None infers ``rgb8`` / ``rgb16`` / ``mono8`` / ``mono16`` / ``32FC1``;
                ``bgr8`` stores swapped channels; ``16UC1`` is depth in millimetres.
        """
        data, enc, step = encode_image(array, encoding)
        arr = np.asarray(array)
        f = self._f
        msg = f.t[IMAGE](
            header=self._header(topic, stamp_ns, frame_id), height=int(arr.shape[0]),
            width=int(arr.shape[1]), encoding=enc, is_bigendian=int(sys.byteorder == "big"),
            step=step, data=data,
        )
        self._write(topic, IMAGE, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_compressed_image(self, topic: str, stamp_ns: int, rgb_array: ArrayLike,
                               fmt: Literal["png", "jpeg"] = "png", frame_id: str = "camera",
                               *, jpeg_quality: int = 95, receive_ns: int | None = None) -> None:
        """Write a ``sensor_msgs/CompressedImage`` (image_transport ``compressed`` layout).

        Args:
            rgb_array: ``(H, W, 3)`` uint8 RGB, or ``(H, W)`` uint8 (PNG also uint16) grey.
            fmt: ``png`` (lossless) or ``jpeg`` (lossy, ``jpeg_quality`` 0-100).
        """
        arr = np.asarray(rgb_array)
        if fmt not in ("png", "jpeg"):
            raise BagError(f"{topic}: compressed format '{fmt}' unknown; expected png or jpeg")
        if arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8:
            encoded_src, label = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR), "rgb8; {} compressed bgr8"
        elif arr.ndim == 2 and arr.dtype == np.uint8:
            encoded_src, label = arr, "mono8; {} compressed mono8"
        elif arr.ndim == 2 and arr.dtype == np.uint16 and fmt == "png":
            encoded_src, label = arr, "mono16; {} compressed mono16"
        else:
            raise BagError(
                f"{topic}: cannot compress shape {arr.shape} dtype {arr.dtype} as {fmt}; "
                "expected (H, W, 3) uint8 RGB or (H, W) uint8 (uint16 for png)"
            )
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == "jpeg" else []
        ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", encoded_src, params)
        if not ok:
            raise BagError(f"{topic}: OpenCV could not encode the image as {fmt}")
        f = self._f
        msg = f.t[COMPRESSED_IMAGE](header=self._header(topic, stamp_ns, frame_id),
                                    format=label.format(fmt),
                                    data=np.asarray(buf, dtype=np.uint8).reshape(-1))
        self._write(topic, COMPRESSED_IMAGE, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_compressed_depth(self, topic: str, stamp_ns: int, depth: ArrayLike,
                               frame_id: str = "camera", *, depth_max_m: float = COMPRESSED_DEPTH_MAX_M,
                               quantization: float = COMPRESSED_DEPTH_QUANTIZATION,
                               receive_ns: int | None = None) -> None:
        """Write depth as a ``sensor_msgs/CompressedImage`` in image_transport's
        ``compressedDepth png`` layout (see :func:`encode_compressed_depth`)."""
        fmt, data = encode_compressed_depth(depth, depth_max_m, quantization, source=topic)
        msg = self._f.t[COMPRESSED_IMAGE](header=self._header(topic, stamp_ns, frame_id),
                                          format=fmt, data=data)
        self._write(topic, COMPRESSED_IMAGE, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_camera_info(self, topic: str, stamp_ns: int, camera: PinholeCamera,
                          frame_id: str = "camera", *, receive_ns: int | None = None,
                          stereo_baseline_m: float = 0.0) -> None:
        """Write a ``sensor_msgs/CameraInfo`` (plumb_bob, R = I, P = [K | t]).

        ``stereo_baseline_m`` > 0 marks the right camera of a rectified pair: ROS stores the
        baseline as ``P[0, 3] = -fx * B`` (0 for the left / a monocular camera).
        """
        f = self._f
        K = camera.K.reshape(-1)
        P = np.hstack([camera.K, np.zeros((3, 1))])
        P[0, 3] = -camera.fx * stereo_baseline_m
        P = P.reshape(-1)
        fields = {"d": np.asarray(camera.distortion, dtype=np.float64), "k": K,
                  "r": np.eye(3).reshape(-1), "p": P}
        if f.ros1:
            fields = {k.upper(): v for k, v in fields.items()}
        roi = f.t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                      width=0, do_rectify=False)
        msg = f.t[CAMERA_INFO](
            header=self._header(topic, stamp_ns, frame_id), height=camera.height,
            width=camera.width, distortion_model="plumb_bob", binning_x=0, binning_y=0,
            roi=roi, **fields,
        )
        self._write(topic, CAMERA_INFO, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_navsatfix(self, topic: str, stamp_ns: int, lat: float, lon: float, alt: float,
                        covariance: ArrayLike | None = None, status: int = 0,
                        frame_id: str = "gps", *, service: int = 1,
                        receive_ns: int | None = None) -> None:
        """Write a ``sensor_msgs/NavSatFix``.

        Args:
            lat, lon: WGS84 degrees; alt: metres above the ellipsoid. NaN is allowed here (to
                write test data), but the reader rejects it.
            covariance: ``(3, 3)`` ENU position covariance (m^2); None writes zeros with
                covariance type "unknown", otherwise the type is "known".
            status: -1 no fix, 0 fix, 1 SBAS, 2 GBAS.
            service: bit mask, 1 = GPS.
        """
        f = self._f
        cov = _array("covariance", covariance, (3, 3))
        status_msg = f.t["sensor_msgs/msg/NavSatStatus"](status=int(status), service=int(service))
        msg = f.t[NAVSATFIX](
            header=self._header(topic, stamp_ns, frame_id), status=status_msg,
            latitude=float(lat), longitude=float(lon), altitude=float(alt),
            position_covariance=cov.reshape(-1),
            position_covariance_type=(COVARIANCE_TYPE_UNKNOWN if covariance is None
                                      else COVARIANCE_TYPE_KNOWN),
        )
        self._write(topic, NAVSATFIX, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_imu(self, topic: str, stamp_ns: int, quat_xyzw: ArrayLike | None,
                  angular_velocity: ArrayLike | None = None,
                  linear_acceleration: ArrayLike | None = None,
                  orientation_covariance: ArrayLike | None = None, frame_id: str = "imu", *,
                  receive_ns: int | None = None) -> None:
        """Write a ``sensor_msgs/Imu``.

        A field given as None is marked "not provided" (covariance element 0 = -1, the ROS
        convention) and reads back as None.

        Args:
            quat_xyzw: ``(4,)`` orientation ``(x, y, z, w)`` or None.
            angular_velocity: ``(3,)`` rad/s or None.
            linear_acceleration: ``(3,)`` m/s^2 or None.
            orientation_covariance: ``(3, 3)`` rad^2; None writes zeros (unknown).
        """
        f = self._f
        not_given = np.zeros((3, 3))
        not_given[0, 0] = -1.0
        ocov = not_given if quat_xyzw is None else _array("orientation_covariance",
                                                          orientation_covariance, (3, 3))
        gcov = not_given if angular_velocity is None else np.zeros((3, 3))
        acov = not_given if linear_acceleration is None else np.zeros((3, 3))
        msg = f.t[IMU](
            header=self._header(topic, stamp_ns, frame_id),
            orientation=f.quaternion(_array("quat_xyzw", quat_xyzw, (4,), 0.0)
                                     if quat_xyzw is not None else (0.0, 0.0, 0.0, 1.0)),
            orientation_covariance=ocov.reshape(-1),
            angular_velocity=f.vector3(_array("angular_velocity", angular_velocity, (3,))),
            angular_velocity_covariance=gcov.reshape(-1),
            linear_acceleration=f.vector3(_array("linear_acceleration", linear_acceleration, (3,))),
            linear_acceleration_covariance=acov.reshape(-1),
        )
        self._write(topic, IMU, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_odometry(self, topic: str, stamp_ns: int, position: ArrayLike, quat: ArrayLike,
                       frame_id: str = "odom", child_frame_id: str = "base_link",
                       linear: ArrayLike | None = None, angular: ArrayLike | None = None, *,
                       covariance: ArrayLike | None = None,
                       receive_ns: int | None = None) -> None:
        """Write a ``nav_msgs/Odometry``: pose of ``child_frame_id`` in ``frame_id``.

        Args:
            position: ``(3,)`` m; quat: ``(4,)`` ``(x, y, z, w)``.
            linear, angular: twist in the child frame (m/s, rad/s); None writes zeros.
            covariance: ``(6, 6)`` pose covariance; None writes zeros.
        """
        f = self._f
        pose = f.t["geometry_msgs/msg/PoseWithCovariance"](
            pose=f.pose(_array("position", position, (3,)), _array("quat", quat, (4,))),
            covariance=_array("covariance", covariance, (6, 6)).reshape(-1),
        )
        twist = f.t["geometry_msgs/msg/TwistWithCovariance"](
            twist=f.t["geometry_msgs/msg/Twist"](
                linear=f.vector3(_array("linear", linear, (3,))),
                angular=f.vector3(_array("angular", angular, (3,))),
            ),
            covariance=np.zeros(36),
        )
        msg = f.t[ODOMETRY](header=self._header(topic, stamp_ns, frame_id),
                            child_frame_id=child_frame_id, pose=pose, twist=twist)
        self._write(topic, ODOMETRY, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_tf(self, topic: str, stamp_ns: int, parent: str, child: str, position: ArrayLike,
                 quat: ArrayLike, *, receive_ns: int | None = None) -> None:
        """Write a ``tf2_msgs/TFMessage`` with one transform ``T_parent_child`` (``/tf`` or
        ``/tf_static``)."""
        f = self._f
        transform = f.t["geometry_msgs/msg/Transform"](
            translation=f.vector3(_array("position", position, (3,))),
            rotation=f.quaternion(_array("quat", quat, (4,))))
        stamped = f.t["geometry_msgs/msg/TransformStamped"](
            header=self._header(topic, stamp_ns, parent), child_frame_id=child, transform=transform)
        msg = f.t[TF_MESSAGE](transforms=[stamped])
        self._write(topic, TF_MESSAGE, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_pose(self, topic: str, stamp_ns: int, position: ArrayLike, quat: ArrayLike,
                   frame_id: str = "map", *, receive_ns: int | None = None) -> None:
        """Write a ``geometry_msgs/PoseStamped`` (position m, quat ``(x, y, z, w)``)."""
        f = self._f
        msg = f.t[POSE_STAMPED](
            header=self._header(topic, stamp_ns, frame_id),
            pose=f.pose(_array("position", position, (3,)), _array("quat", quat, (4,))),
        )
        self._write(topic, POSE_STAMPED, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_markers(self, topic: str, stamp_ns: int, markers: Sequence[Marker], frame_id: str,
                      receive_ns: int | None = None) -> None:
        """Write a ``visualization_msgs/MarkerArray``: every marker stamped ``stamp_ns`` in
        ``frame_id``; an empty ``markers`` writes one DELETEALL marker, so each frame has its
        message (and a viewer clears the last frame's)."""
        f = self._f
        if f.ros1:
            raise BagError(f"{self.path}: markers are written to rosbag2 only (the ROS 2 Marker definition)")
        marker_t = f.t["visualization_msgs/msg/Marker"]
        colour_t = f.t["std_msgs/msg/ColorRGBA"]
        duration = f.t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
        out = []
        for m in markers or [Marker("", 0, MARKER_CYLINDER, np.zeros((0, 3)), np.zeros(3), np.ones(3),
                                    np.zeros(4))]:
            rgba = _array("rgba", m.rgba, (4,))
            out.append(marker_t(
                header=self._header(topic, stamp_ns, frame_id), ns=m.ns, id=int(m.id), type=int(m.type),
                action=MARKER_ADD if markers else MARKER_DELETEALL,
                pose=f.pose(_array("position", m.position, (3,)), (0.0, 0.0, 0.0, 1.0)),
                scale=f.vector3(_array("scale", m.scale, (3,))),
                color=colour_t(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3])),
                lifetime=duration, frame_locked=False,
                points=[f.point(p) for p in np.asarray(m.points, np.float64).reshape(-1, 3)],
                colors=[], texture_resource="",
                texture=f.t["sensor_msgs/msg/CompressedImage"](header=self._header(topic, stamp_ns, frame_id),
                                                               format="", data=np.zeros(0, np.uint8)),
                uv_coordinates=[], text=m.text, mesh_resource="",
                mesh_file=f.t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
                mesh_use_embedded_materials=False))
        msg = f.t[MARKER_ARRAY](markers=out)
        self._write(topic, MARKER_ARRAY, msg, stamp_ns if receive_ns is None else receive_ns)

    def write_point_cloud(self, topic: str, stamp_ns: int, points: ArrayLike, frame_id: str,
                          channels: dict[str, ArrayLike] | None = None, receive_ns: int | None = None) -> None:
        """Write a ``sensor_msgs/PointCloud2`` of ``(N, 3)`` points (float32 ``x, y, z``, m) and
        optional per-point ``channels`` (name -> ``(N,)`` array of a PointField type, e.g. a
        uint8 ``label``), unorganised (height 1), little-endian.

        Raises:
            DataFormatError: points not ``(N, 3)``, non-finite, or a channel of another length
                or an unsupported dtype.
        """
        xyz = np.asarray(points, dtype=np.float32)
        if xyz.ndim != 2 or xyz.shape[1] != 3 or not np.all(np.isfinite(xyz)):
            raise DataFormatError(f"point cloud on {topic}: expected finite (N, 3) points, got {xyz.shape}")
        names, columns = ["x", "y", "z"], [xyz[:, 0], xyz[:, 1], xyz[:, 2]]
        for name, values in (channels or {}).items():
            column = np.asarray(values)
            if column.shape != (len(xyz),) or column.dtype not in _POINT_FIELD_TYPES:
                raise DataFormatError(f"point cloud channel {name!r} on {topic}: expected ({len(xyz)},) of "
                                      f"a PointField type, got {column.shape} {column.dtype}")
            names.append(name)
            columns.append(column)
        dtype = np.dtype([(n, c.dtype.newbyteorder("<")) for n, c in zip(names, columns, strict=True)])
        table = np.empty(len(xyz), dtype=dtype)
        for n, c in zip(names, columns, strict=True):
            table[n] = c
        f = self._f
        field_t = f.t["sensor_msgs/msg/PointField"]
        fields = [field_t(name=n, offset=int(dtype.fields[n][1]), datatype=_POINT_FIELD_TYPES[c.dtype], count=1)
                  for n, c in zip(names, columns, strict=True)]
        msg = f.t[POINT_CLOUD2](header=self._header(topic, stamp_ns, frame_id), height=1, width=len(xyz),
                                fields=fields, is_bigendian=False, point_step=dtype.itemsize,
                                row_step=dtype.itemsize * len(xyz),
                                data=np.frombuffer(table.tobytes(), np.uint8), is_dense=True)
        self._write(topic, POINT_CLOUD2, msg, stamp_ns if receive_ns is None else receive_ns)


__all__ = [
    "SUPPORTED_MSGTYPES", "POSE_MSGTYPES", "BagFormat", "MessageRecord", "ImageMsg",
    "CameraInfoMsg", "GnssFix", "ImuSample", "PoseSample", "Record", "TopicInfo",
    "InvalidMessage", "BagInfo", "BagReader", "BagWriter", "bag_info", "format_bag_info",
    "decode_image", "decode_compressed_image", "encode_image", "decode_compressed_depth",
    "encode_compressed_depth", "Marker", "MarkerArrayMsg", "PointCloudMsg", "MARKER_ARRAY", "POINT_CLOUD2",
    "MARKER_CYLINDER", "MARKER_LINE_STRIP", "MARKER_LINE_LIST", "MARKER_TEXT",
]
