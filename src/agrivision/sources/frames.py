"""One frame source: a rosbag, a simulator episode or a folder of images, as :class:`Frame`\\ s.

In the style of kiss-icp's dataloaders, a :class:`FrameSource` knows where the data are and
nothing of any algorithm. Each :class:`Frame` holds

* the images by role (``rgb``, ``nir``, ``depth``, ``right`` for the stereo partner, ``mask``,
  ...) and the camera model of each role;
* the robot pose at the image stamp from the configured pose source (a pose topic, dual-antenna
  GNSS, the TF tree, or a trajectory file), the wheel-odometry pose and the odometry *motion since the
  previous yielded frame*, and the base attitude (roll, pitch) from an IMU.

**One matching rule.** Every reading is matched to the primary image's stamp the same way:
poses, odometry and attitude are interpolated (:func:`agrivision.io.sync.pose_at`: within
``max_gap_s``, never extrapolated); images of the other roles are the nearest within
``max_image_offset_s``. A frame that cannot be completed is not yielded: it is listed in
:attr:`FrameSource.skipped` as a :class:`SkippedFrame` with the reason. Messages that cannot be
decoded (a NaN fix, a corrupt image) are listed in :attr:`FrameSource.dropped`, as are the GNSS
fixes the GNSS track could not use.

**Stamp-less trajectories.** A trajectory file whose lines hold no timestamp (slambook's
``pose.txt``: ``tx ty tz qx qy qz qw``) poses by index instead: pose ``k`` (0-based, in file
order) belongs to the ``k``-th primary image (:attr:`Frame.index`: a folder's images in natural
file order, a bag's in bag order); an image beyond the last pose is skipped with the reason, and
poses beyond the last image are listed as dropped.

**RGB-D folders.** :func:`rgbd_folder_roles` recognises a folder holding a colour sub-folder
(``color/`` or ``rgb/``) and a ``depth/`` sub-folder of 16-bit depth images (PNG or PGM,
``depth_scale_m`` metres per count: millimetres by default), matched by file stem (slambook's
``joinMap``, RTAB-Map's ``data/rgbd``); such a folder has no CameraInfo: its camera model is
given (``cameras``).

**One pass, bounded memory.** The low-rate topics (poses, odometry, GNSS, IMU: kilobytes per
minute) are read first, because a smoothed GNSS track and interpolation need both neighbours of
every stamp; the images then stream once in bag order, with at most ``max_buffer`` images per
role held while their partners arrive.
"""

from __future__ import annotations

import os
import re
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agrivision.config import SyncConfig, TopicsConfig
from agrivision.errors import AgrivisionError, BagError, DataFormatError, SyncError, TopicNotFoundError
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.geodesy import LocalENU
from agrivision.geometry.transforms import SE3, matrix_to_rpy
from agrivision.io.bags import (
    COMPRESSED_IMAGE,
    IMAGE,
    NAVSATFIX,
    BagReader,
    CameraInfoMsg,
    GnssFix,
    ImageMsg,
    ImuSample,
    TfMessage,
)
from agrivision.io.detect import BAG_SUFFIXES
from agrivision.io.episode import BAG_DIR
from agrivision.io.masks import DEPTH_PNG_SCALE_M, read_depth_png, read_gray, read_image, read_mask_png
from agrivision.io.runs import MANIFEST_NAME, is_complete_run
from agrivision.io.sync import DEFAULT_MAX_GAP_S, Trajectory, pose_at_ns, query_status
from agrivision.io.trajectories import POSE_COLUMNS, read_trajectory
from agrivision.sources.pose_fusion import FusionNoise
from agrivision.sources.poses import (
    TimeSource,
    gnss_base_track,
    imu_orientation_track,
    read_pose_topic,
    tf_track,
)

#: Default largest offset (s) between the primary image and an image of another role (the config's).
DEFAULT_MAX_IMAGE_OFFSET_S: float = SyncConfig.model_fields["max_image_offset_s"].default
#: Images held per role while waiting for their partners (bounds memory on broken topics).
DEFAULT_MAX_BUFFER = 32
#: A numeric file stem above this many seconds is a Unix stamp, not a frame number.
MIN_STAMPED_NAME_S = 1e6
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm")
#: Colour sub-folders of an RGB-D folder (first found wins), and its depth sub-folder.
RGBD_COLOUR_FOLDERS = ("color", "rgb")
RGBD_DEPTH_FOLDER = "depth"
#: How a folder image of each role is read (other roles: 8-bit RGB): class masks as uint8 ids,
#: NIR as one band, depth as 16-bit millimetres (to float32 metres, NaN = no return).
FOLDER_READERS: dict[str, Callable[[Path], NDArray[Any]]] = {
    "mask": read_mask_png, "nir": read_gray, "depth": read_depth_png}


@dataclass(frozen=True, eq=False)
class Frame:
    """One moment of a recording: images by role and what is known about the robot then.

    Attributes:
        index: index of the primary image in the source (all images counted, 0-based).
        stamp_ns: primary image stamp (ns since the Unix epoch).
        name: file stem of a folder image, else ``f"{index:06d}"``.
        images: role -> pixels (``(H, W, 3) uint8`` RGB, ``(H, W)`` mono / mask, ``(H, W)
            float32`` depth in metres with NaN / 0 = no return).
        cameras: role -> camera model (CameraInfo or a calibration given to the source).
        pose: ``T_frame_base`` from the pose source at ``stamp_ns`` (None without one).
        pose_frame_id: the frame of ``pose`` (``odom``, ``map``, ``enu``, ...).
        odometry: wheel-odometry pose at ``stamp_ns`` (None without an odometry topic).
        motion: ``T_previous_current`` by odometry since the previous *yielded* frame (None for
            the first frame or without odometry).
        attitude: base ``(roll, pitch)`` (rad) from the IMU's world orientation, or None.
        encodings: role -> ROS image encoding (bags only).
    """

    index: int
    stamp_ns: int
    name: str
    images: Mapping[str, NDArray[Any]]
    cameras: Mapping[str, PinholeCamera] = field(default_factory=dict)
    pose: SE3 | None = None
    pose_frame_id: str = ""
    odometry: SE3 | None = None
    motion: SE3 | None = None
    attitude: tuple[float, float] | None = None
    encodings: Mapping[str, str] = field(default_factory=dict)

    @property
    def stamp_s(self) -> float:
        """Stamp in seconds since the epoch."""
        return self.stamp_ns * 1e-9

    def image(self, role: str) -> NDArray[Any]:
        """The image of ``role``; raises :class:`DataFormatError` naming the roles present."""
        if role not in self.images:
            raise DataFormatError(f"frame {self.name}: no '{role}' image (has {sorted(self.images)})")
        return self.images[role]

    def camera(self, role: str) -> PinholeCamera | None:
        """The camera model of ``role`` or None."""
        return self.cameras.get(role)


@dataclass(frozen=True)
class SkippedFrame:
    """A primary image that was not yielded (or a frame a runner could not use), and why."""

    index: int
    stamp_ns: int | None
    name: str
    reason: str


@dataclass(frozen=True)
class DroppedReading:
    """A message or file that was not used (invalid, or unusable for its track)."""

    source: str
    stamp_ns: int | None
    reason: str


@dataclass(frozen=True)
class _Images:
    """The images of one moment, before the pose and motion are attached."""

    index: int
    stamp_ns: int
    name: str
    images: dict[str, NDArray[Any]]
    cameras: dict[str, PinholeCamera]
    encodings: dict[str, str]


@dataclass(frozen=True)
class PoseSpec:
    """Where the frame pose comes from (at most one of these).

    Attributes:
        topic: an Odometry / PoseStamped / PoseWithCovarianceStamped topic.
        gnss_topic, heading_topic: NavSatFix fixes and the dual-antenna heading (Imu); need
            ``origin`` (the row map's local ENU frame).
        trajectory_file: a TUM / CSV trajectory (:func:`agrivision.io.trajectories.read_trajectory`).
        tf_frames: ``(parent, child)`` of the TF tree, e.g. ``("map", "base_link")``, read from
            ``tf_topics`` (:func:`agrivision.sources.poses.tf_track`).
        lever_arm_m, antenna_yaw_rad, smoothing_window_s, fusion: the GNSS track's parameters
            (:func:`agrivision.sources.poses.gnss_base_track`).
        fusion_odometry_topic: wheel odometry fused into the GNSS track (when ``fusion`` is
            set and the bag has the topic; without it fixes and headings are fused alone).
    """

    topic: str | None = None
    gnss_topic: str | None = None
    heading_topic: str | None = None
    origin: LocalENU | None = None
    trajectory_file: Path | None = None
    tf_frames: tuple[str, str] | None = None
    tf_topics: tuple[str, ...] = ("/tf", "/tf_static")
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    antenna_yaw_rad: float = 0.0
    smoothing_window_s: float = 0.0
    fusion: FusionNoise | None = None
    fusion_odometry_topic: str | None = None

    def __post_init__(self) -> None:
        given = [self.topic is not None, self.gnss_topic is not None, self.trajectory_file is not None,
                 self.tf_frames is not None]
        if sum(given) > 1:
            raise SyncError("pose: expected one pose source (a pose topic, GNSS, TF or a trajectory file)")
        if self.gnss_topic is not None and (self.heading_topic is None or self.origin is None):
            raise SyncError("pose: GNSS poses need a heading topic and the map's WGS84 origin")

    @property
    def kind(self) -> str:
        if self.topic is not None:
            return f"pose topic '{self.topic}'"
        if self.gnss_topic is not None:
            return f"GNSS '{self.gnss_topic}'"
        if self.trajectory_file is not None:
            return f"trajectory {self.trajectory_file}"
        if self.tf_frames is not None:
            return f"TF '{self.tf_frames[0]}' -> '{self.tf_frames[1]}'"
        return "none"


def source_kind(path: str | os.PathLike[str]) -> str:
    """``"bag"`` (rosbag1 file, rosbag2 folder or file), ``"episode"`` (a drive folder holding
    ``bag/``) or ``"folder"`` (images); raises :class:`DataFormatError` otherwise."""
    p = Path(path)
    if not p.exists():
        raise DataFormatError(f"{p}: path does not exist")
    if p.is_file():
        if p.suffix.lower() in BAG_SUFFIXES:
            return "bag"
        raise DataFormatError(f"{p}: expected a rosbag (.bag, .mcap, .db3), an episode or an image folder")
    if (p / "metadata.yaml").is_file() or any(c.suffix in BAG_SUFFIXES for c in p.iterdir()):
        return "bag"
    if (p / BAG_DIR).is_dir():
        return "episode"
    return "folder"


class FrameSource:
    """Frames of a rosbag, an episode or an image folder (module docstring).

    Args:
        path: the bag, episode folder or image folder. For a folder, ``roles`` maps each role to
            a sub-folder (``"."`` = the folder itself); images of the other roles are matched
            to the primary one by file stem.
        roles: role -> image topic (bags) or sub-folder (folders); the first is the primary.
        camera_info: role -> CameraInfo topic (bags).
        cameras: role -> camera model, overriding CameraInfo (e.g. a calibration file).
        pose: where the frame pose comes from (:class:`PoseSpec`).
        odometry_topic: wheel odometry (pose topic) for :attr:`Frame.motion`.
        imu_topic: an Imu topic with orientation for :attr:`Frame.attitude`.
        max_gap_s: largest gap between the two readings around a stamp that is interpolated.
        max_image_offset_s: largest offset of a partner image from the primary image.
        fps: folder images without stamped names are ``index / fps`` seconds apart.
        depth_scale_m: metres per count of a folder's 16-bit ``depth`` images (0.001: millimetres;
            TUM RGB-D: 0.0002).
        time_source: match by ``header`` stamps or bag ``receive`` times.
        max_buffer: images held per role while waiting for partners.

    Raises:
        TopicNotFoundError, BagError: a topic is missing or of the wrong type (at once).
        DataFormatError: the path is none of the supported kinds.
        SyncError: bad sync parameters, or a pose source without usable readings.
    """

    def __init__(self, path: str | os.PathLike[str], roles: Mapping[str, str], *,
                 camera_info: Mapping[str, str] | None = None,
                 cameras: Mapping[str, PinholeCamera] | None = None,
                 pose: PoseSpec | None = None, odometry_topic: str | None = None,
                 imu_topic: str | None = None, max_gap_s: float = DEFAULT_MAX_GAP_S,
                 max_image_offset_s: float = DEFAULT_MAX_IMAGE_OFFSET_S, fps: float = 6.0,
                 time_source: TimeSource = "header", max_buffer: int = DEFAULT_MAX_BUFFER,
                 depth_scale_m: float = DEPTH_PNG_SCALE_M) -> None:
        if not roles:
            raise DataFormatError("frame source: expected at least one image role")
        if not max_gap_s >= 0 or not max_image_offset_s >= 0:
            raise SyncError(f"max_gap_s / max_image_offset_s: expected >= 0 s, got {max_gap_s}, "
                            f"{max_image_offset_s}")
        if time_source not in ("header", "receive"):
            raise SyncError(f"time_source: expected 'header' or 'receive', got '{time_source}'")
        if not fps > 0 or max_buffer < 1:
            raise SyncError(f"fps / max_buffer: expected > 0 and >= 1, got {fps}, {max_buffer}")
        if not (np.isfinite(depth_scale_m) and depth_scale_m > 0):
            raise SyncError(f"depth_scale_m: expected metres per depth count > 0, got {depth_scale_m}")
        if (Path(path) / MANIFEST_NAME).is_file() and not is_complete_run(path):
            raise DataFormatError(f"{path}: the episode or run is incomplete (its writer was interrupted); "
                                  "write it again with --overwrite")
        self.kind = source_kind(path)
        self.path = Path(path) / BAG_DIR if self.kind == "episode" else Path(path)
        self.roles = dict(roles)
        self.primary = next(iter(self.roles))
        self.camera_info = dict(camera_info or {})
        self.cameras = dict(cameras or {})
        self.pose_spec = pose or PoseSpec()
        self.odometry_topic = odometry_topic
        self.imu_topic = imu_topic
        self.max_gap_s = float(max_gap_s)
        self.max_image_offset_s = float(max_image_offset_s)
        self.fps = float(fps)
        self.time_source: TimeSource = time_source
        self.max_buffer = max_buffer
        self.depth_scale_m = float(depth_scale_m)
        self.skipped: list[SkippedFrame] = []
        self.dropped: list[DroppedReading] = []
        self.yielded = 0
        self.trajectory: Trajectory | None = None
        self.odometry: Trajectory | None = None
        self.attitude: Trajectory | None = None
        self._load_dropped: list[DroppedReading] = []
        #: The trajectory file has no stamps: pose k is the k-th primary image's (module docstring).
        self.pose_by_index = (self.pose_spec.trajectory_file is not None
                              and not _has_stamps(self.pose_spec.trajectory_file))
        if self.kind == "folder":
            self._check_folder()
            if self.pose_spec.trajectory_file is not None:
                self.trajectory = read_trajectory(self.pose_spec.trajectory_file)
                extra = len(self.trajectory) - len(self._folder_files(self.primary))
                if self.pose_by_index and extra > 0:
                    self._load_dropped.append(DroppedReading(
                        str(self.pose_spec.trajectory_file), None,
                        f"{extra} poses without stamps beyond the {len(self.trajectory) - extra} images "
                        "matched no image (pose k is image k)"))
            elif self.pose_spec.kind != "none":
                raise SyncError(f"{self.path}: an image folder takes poses from a trajectory file only")
        else:
            self._load_tracks()

    # ------------------------------------------------------------------ loading
    def _load_tracks(self) -> None:
        """Check topics and read the low-rate tracks (poses, odometry, GNSS, IMU)."""
        spec = self.pose_spec
        with BagReader(self.path, skip_invalid=True) as bag:
            for role, topic in self.roles.items():
                if (kind := bag.msgtype(topic)) not in (IMAGE, COMPRESSED_IMAGE):
                    raise BagError(f"{bag.path}: topic '{topic}' ({role}) is {kind}; expected {IMAGE} "
                                   f"or {COMPRESSED_IMAGE}")
            for role, topic in self.camera_info.items():
                if role not in self.cameras:
                    bag.read_camera_info(topic)  # fails at once on a missing / wrong topic
            if spec.topic is not None:
                self.trajectory = read_pose_topic(bag, spec.topic, time_source=self.time_source)
            elif spec.gnss_topic is not None:
                assert spec.heading_topic is not None and spec.origin is not None
                if (kind := bag.msgtype(spec.gnss_topic)) != NAVSATFIX:
                    raise BagError(f"{bag.path}: topic '{spec.gnss_topic}' is {kind}; expected {NAVSATFIX}")
                fixes = sorted((m for m in bag.messages(spec.gnss_topic) if isinstance(m, GnssFix)),
                               key=self._stamp)
                heads = sorted((m for m in bag.messages(spec.heading_topic) if isinstance(m, ImuSample)),
                               key=self._stamp)
                wheels = None
                if spec.fusion is not None and spec.fusion_odometry_topic in bag.topic_names:
                    wheels = read_pose_topic(bag, spec.fusion_odometry_topic, time_source=self.time_source)
                self.trajectory, dropped = gnss_base_track(
                    fixes, heads, spec.origin, spec.lever_arm_m, self.max_gap_s, spec.antenna_yaw_rad,
                    spec.smoothing_window_s, spec.fusion, wheels)
                self._load_dropped += [DroppedReading(spec.gnss_topic, t, why) for t, why in dropped]
            elif spec.trajectory_file is not None:
                self.trajectory = read_trajectory(spec.trajectory_file)
            elif spec.tf_frames is not None:
                present = [t for t in spec.tf_topics if t in bag.topic_names]
                if not present:
                    raise TopicNotFoundError(f"{bag.path}: no TF topic ({', '.join(spec.tf_topics)}) "
                                             "in the bag")
                messages = [m for m in bag.messages(present) if isinstance(m, TfMessage)]
                self.trajectory = tf_track(messages, *spec.tf_frames, self.max_gap_s)
            if self.odometry_topic is not None:
                self.odometry = read_pose_topic(bag, self.odometry_topic, time_source=self.time_source)
            if self.imu_topic is not None:
                imu = [m for m in bag.messages(self.imu_topic) if isinstance(m, ImuSample)]
                self.attitude = imu_orientation_track(imu)
            self._load_dropped += [DroppedReading(i.topic, i.timestamp_ns, i.reason) for i in bag.invalid]

    def _check_folder(self) -> None:
        for role, sub in self.roles.items():
            folder = self.path / sub
            if not folder.is_dir():
                raise DataFormatError(f"{folder}: expected a folder of {role} images")
        if not self._folder_files(self.primary):
            raise DataFormatError(f"{self.path / self.roles[self.primary]}: no images "
                                  f"({', '.join(IMAGE_SUFFIXES)})")

    def _folder_files(self, role: str) -> dict[str, Path]:
        folder = self.path / self.roles[role]
        return {p.stem: p for p in sorted(folder.iterdir(), key=_natural_key)
                if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES}

    def _stamp(self, rec: Any) -> int:
        return int(rec.timestamp_ns if self.time_source == "header" else rec.receive_ns)

    # ------------------------------------------------------------------ iteration
    def __iter__(self) -> Iterator[Frame]:
        self.skipped = []
        self.dropped = list(self._load_dropped)
        self.yielded = 0
        self._previous_odometry: SE3 | None = None
        parts = self._folder_parts() if self.kind == "folder" else self._bag_parts()
        for part in parts:
            if isinstance(part, SkippedFrame):  # an image whose partners could not be read
                self.skipped.append(part)
                continue
            try:
                frame = self._complete(part)
            except SyncError as err:
                self.skipped.append(SkippedFrame(part.index, part.stamp_ns, part.name,
                                                 " ".join(str(err).split())))
                continue
            self.yielded += 1
            yield frame

    def _complete(self, part: _Images) -> Frame:
        """Attach pose, odometry, motion and attitude by the one matching rule."""
        index, stamp, name, images, cameras, encodings = (part.index, part.stamp_ns, part.name, part.images,
                                                          part.cameras, part.encodings)
        for role, image in images.items():
            camera = cameras.get(role)
            if camera is not None and image.shape[:2] != (camera.height, camera.width):
                raise SyncError(f"{role} image is {image.shape[1]}x{image.shape[0]} px but its camera "
                                f"model is {camera.width}x{camera.height} px")
        pose: SE3 | None
        if self.pose_by_index and self.trajectory is not None:
            pose = self._pose_at_index(self.trajectory, index)
        else:
            pose = self._interpolate(self.trajectory, stamp, self.pose_spec.kind)
        odometry = self._interpolate(self.odometry, stamp, f"odometry '{self.odometry_topic}'")
        attitude = None
        if self.attitude is not None:
            orientation = self._interpolate(self.attitude, stamp, f"IMU '{self.imu_topic}'")
            assert orientation is not None
            roll, pitch, _ = matrix_to_rpy(orientation.rotation)
            attitude = (float(roll), float(pitch))
        motion = None
        if odometry is not None and self._previous_odometry is not None:
            motion = self._previous_odometry.inverse() @ odometry
        self._previous_odometry = odometry
        return Frame(index, stamp, name, images, cameras, pose,
                     self.trajectory.frame_id if self.trajectory is not None else "", odometry, motion,
                     attitude, encodings)

    def _pose_at_index(self, track: Trajectory, index: int) -> SE3:
        """Pose ``index`` of a trajectory without stamps (pose k is the k-th primary image's)."""
        if index >= len(track):
            raise SyncError(f"no pose from {self.pose_spec.kind}: it has {len(track)} poses without stamps "
                            f"(pose k is image k) and this is image {index + 1}")
        return SE3.from_quat(track.positions[index], track.quats_xyzw[index])

    def _interpolate(self, track: Trajectory | None, stamp: int, what: str) -> SE3 | None:
        if track is None:
            return None
        pos, quat, ok = pose_at_ns(track, [stamp], self.max_gap_s)
        if not ok[0]:
            _, reasons = query_status(track, track.to_seconds([stamp]), self.max_gap_s)
            raise SyncError(f"no pose from {what}: {reasons[0]}")
        return SE3.from_quat(pos[0], quat[0])

    # ------------------------------------------------------------------ folders
    def _folder_parts(self) -> Iterator[_Images | SkippedFrame]:
        files = {role: self._folder_files(role) for role in self.roles}
        for index, (name, path) in enumerate(files[self.primary].items()):
            stamp = _stamp_from_name(name, index, self.fps)
            images: dict[str, NDArray[Any]] = {}
            try:
                for role in self.roles:
                    if name not in files[role]:
                        raise DataFormatError(f"no {role} image named {name}.* in "
                                              f"{self.path / self.roles[role]}")
                    p = files[role][name] if role != self.primary else path
                    images[role] = (read_depth_png(p, self.depth_scale_m) if role == "depth"
                                    else FOLDER_READERS.get(role, read_image)(p))
            except AgrivisionError as err:
                yield SkippedFrame(index, stamp, name, " ".join(str(err).split()))
                continue
            yield _Images(index, stamp, name, images, dict(self.cameras), {})

    # ------------------------------------------------------------------ bags
    def _bag_parts(self) -> Iterator[_Images | SkippedFrame]:
        role_of = {topic: role for role, topic in self.roles.items()}
        info_role = {topic: role for role, topic in self.camera_info.items() if role not in self.cameras}
        cameras: dict[str, PinholeCamera] = dict(self.cameras)
        with BagReader(self.path, skip_invalid=True) as bag:
            for topic, role in info_role.items():  # images before any CameraInfo get the first
                cameras[role] = bag.read_camera_info(topic).camera
            pending: deque[tuple[int, ImageMsg]] = deque()
            partners: dict[str, deque[ImageMsg]] = {r: deque() for r in self.roles if r != self.primary}
            index = 0
            for rec in bag.messages(list(role_of) + list(info_role)):
                if isinstance(rec, CameraInfoMsg):
                    cameras[info_role[rec.topic]] = rec.camera
                    continue
                assert isinstance(rec, ImageMsg)
                role = role_of[rec.topic]
                if role == self.primary:
                    pending.append((index, rec))
                    index += 1
                else:
                    partners[role].append(rec)
                    if len(partners[role]) > self.max_buffer:
                        partners[role].popleft()
                while pending and (self._decided(pending[0][1], partners) or len(pending) > self.max_buffer):
                    k, primary = pending.popleft()
                    yield self._assemble(k, primary, partners, cameras)
            while pending:
                k, primary = pending.popleft()
                yield self._assemble(k, primary, partners, cameras)
            # Undecodable images never became frames: list them.
            self.dropped += [DroppedReading(i.topic, i.timestamp_ns, i.reason) for i in bag.invalid
                             if i.topic in role_of]

    def _decided(self, primary: ImageMsg, partners: dict[str, deque[ImageMsg]]) -> bool:
        """Every partner role has an exact match or an image past the matching window."""
        t = self._stamp(primary)
        limit = t + self.max_image_offset_s * 1e9
        return all(any(self._stamp(m) == t or self._stamp(m) > limit for m in buf)
                   for buf in partners.values())

    def _assemble(self, index: int, primary: ImageMsg, partners: dict[str, deque[ImageMsg]],
                  cameras: dict[str, PinholeCamera]) -> _Images | SkippedFrame:
        stamp = self._stamp(primary)
        name = f"{index:06d}"
        images: dict[str, NDArray[Any]] = {self.primary: primary.image}
        encodings = {self.primary: primary.encoding}
        for role, buf in partners.items():
            best = min(buf, key=lambda m: abs(self._stamp(m) - stamp), default=None)
            if best is None or abs(self._stamp(best) - stamp) > self.max_image_offset_s * 1e9:
                return SkippedFrame(index, stamp, name, f"no {role} image within {self.max_image_offset_s} "
                                                        f"s of the {self.primary} image")
            try:
                images[role] = best.depth_metres() if role == "depth" else best.image
            except AgrivisionError as err:
                return SkippedFrame(index, stamp, name, " ".join(str(err).split()))
            encodings[role] = best.encoding
            while buf and self._stamp(buf[0]) < stamp - self.max_image_offset_s * 1e9:
                buf.popleft()
        return _Images(index, stamp, name, images, {r: c for r, c in cameras.items() if r in self.roles},
                       encodings)


def rgbd_folder_roles(path: str | os.PathLike[str]) -> dict[str, str] | None:
    """``{"rgb": "color" | "rgb", "depth": "depth"}`` for an RGB-D folder (a colour and a
    ``depth`` sub-folder, module docstring), else None (a bag, an episode, another folder)."""
    p = Path(path)
    if not p.is_dir() or source_kind(p) != "folder" or not (p / RGBD_DEPTH_FOLDER).is_dir():
        return None
    colour = next((c for c in RGBD_COLOUR_FOLDERS if (p / c).is_dir()), None)
    return None if colour is None else {"rgb": colour, "depth": RGBD_DEPTH_FOLDER}


def _has_stamps(path: str | os.PathLike[str]) -> bool:
    """Whether a trajectory file stamps its poses: a CSV always does; a TUM / slambook text file
    does unless its first pose line holds just the 7 pose numbers (``tx ty tz qx qy qz qw``).
    A file that cannot be read counts as stamped (its reader then names the problem)."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        return True
    try:
        with open(p, encoding="utf-8") as f:
            for raw in f:
                line = raw.strip()
                if line and not line.startswith("#"):
                    return len(line.split()) != POSE_COLUMNS
    except (OSError, UnicodeDecodeError):
        return True
    return True


def _natural_key(path: Path) -> tuple[Any, ...]:
    """``2.png`` before ``10.png``: digit runs compare as numbers."""
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name))


def _stamp_from_name(name: str, index: int, fps: float) -> int:
    """A stem that is a number of seconds (TUM RGB-D / slambook style) is the stamp; a frame
    number (``000123``) is ``number / fps`` (gaps in the numbering stay gaps); else
    ``index / fps``."""
    try:
        seconds = float(name)
    except ValueError:
        seconds = float("nan")
    if np.isfinite(seconds) and seconds > MIN_STAMPED_NAME_S:
        return int(round(seconds * 1e9))
    if name.isdigit():
        return int(round(int(name) / fps * 1e9))
    return int(round(index / fps * 1e9))


def frame_source(path: str | os.PathLike[str], roles: Iterable[str], topics: TopicsConfig,
                 sync: SyncConfig, *, cameras: Mapping[str, PinholeCamera] | None = None,
                 camera_info_roles: Iterable[str] = (), pose: PoseSpec | None = None,
                 odometry: bool = False, imu: bool = False, fps: float = 6.0,
                 depth_scale_m: float = DEPTH_PNG_SCALE_M) -> FrameSource:
    """A :class:`FrameSource` whose roles, topics and matching rule come from the configuration.

    For a bag or an episode each role reads ``topics.<role>``; for a folder the first role is the
    folder itself and the others sub-folders named like the role. ``camera_info_roles`` read the
    configured CameraInfo topic (``topics.right_camera_info`` for the ``right`` role; unless
    ``cameras`` gives that role's model). ``depth_scale_m``: metres per count of a folder's depth
    images.
    """
    roles = list(roles)
    cameras = dict(cameras or {})
    if source_kind(path) == "folder":
        mapping = {role: "." if k == 0 else role for k, role in enumerate(roles)}
        return FrameSource(path, mapping, cameras=cameras, pose=pose, max_gap_s=sync.max_gap_s,
                           max_image_offset_s=sync.max_image_offset_s, fps=fps, depth_scale_m=depth_scale_m)
    return FrameSource(path, {role: getattr(topics, role) for role in roles},
                       camera_info={r: topics.right_camera_info if r == "right" else topics.camera_info
                                    for r in camera_info_roles if r not in cameras},
                       cameras=cameras, pose=pose, odometry_topic=topics.odometry if odometry else None,
                       imu_topic=topics.imu if imu else None, max_gap_s=sync.max_gap_s,
                       max_image_offset_s=sync.max_image_offset_s, fps=fps)


__all__ = ["DEFAULT_MAX_IMAGE_OFFSET_S", "frame_source", "DroppedReading", "Frame", "FrameSource", "PoseSpec",
           "RGBD_COLOUR_FOLDERS", "RGBD_DEPTH_FOLDER", "SkippedFrame", "rgbd_folder_roles", "source_kind"]
