"""The greenhouse mapping runner (Matsuzaki et al. 2018): an RGB-D recording in, a labelled
voxel map refined by traversal out.

Per frame: the depth (registered to the colour image) is checked and down-sampled
(``semantic_map.pixel_stride``, depth range), every kept pixel gets the map classes' weights from
a :class:`Labeller` (a trained segmentation network's argmax or softmax, Sec. IV-C / VI, or label
masks named like the frames), and the pixels are back-projected into the camera frame. The camera
pose comes either from the frame source (a pose topic, TF or a trajectory file, with the camera's
mount on the base from the bag's static TF) or from :class:`~agrivision.mapping.slam.RgbdSlam`
(feature odometry chained frame to frame, wheel odometry where vision is lost, loop closures and
Open3D's pose graph: RTAB-Map's role in the paper). With given poses each frame is integrated at
once; with SLAM the labelled points wait (in the camera frame) for the optimised poses.
:meth:`MapRunner.finish` integrates what waits (eq. 1) and refines the voxels the robot's cuboid
passed through (eq. 2, Table I). ``agrivision map`` and ``agrivision experiment semantic-map``
both run this runner.

Real RGB-D folders (:func:`agrivision.sources.frames.rgbd_folder_roles`: ``color/`` or ``rgb/``
beside ``depth/``, e.g. slambook's ``joinMap``, RTAB-Map's ``data/rgbd``) are sources too, with a
given camera model and a trajectory file (one without stamps poses image k with pose k). They have
no labels: :class:`SingleClassLabeller` gives every pixel one class, so the map is a plain voxel
occupancy map.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.errors import AgrivisionError, CalibrationError, ConfigError, DataFormatError
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.transforms import SE3
from agrivision.io.bags import BagReader, TfMessage
from agrivision.io.masks import DEPTH_PNG_SCALE_M, read_mask_png
from agrivision.mapping.traversal import traversed_voxels
from agrivision.mapping.voxels import KeyArray, LabelVoxelMap
from agrivision.sources.frames import (
    Frame,
    FrameSource,
    PoseSpec,
    SkippedFrame,
    frame_source,
    rgbd_folder_roles,
)

#: Image roles of an RGB-D recording: colour (primary) and registered depth.
RGBD_ROLES = ("rgb", "depth")
#: Every this many integrated points is kept for the labelled point cloud output.
CLOUD_EVERY = 8


class Labeller(Protocol):
    """Labels of a frame's colour image.

    Attributes:
        names: the name of each label id (index).
    """

    names: tuple[str, ...]

    def __call__(self, frame: Frame) -> NDArray[np.generic]:
        """``(H, W)`` uint8 label ids, or ``(L, H, W)`` float32 probabilities per label id, at
        the colour image's size."""
        ...


@dataclass
class SegmenterLabeller:
    """A trained segmentation network (:func:`agrivision.learn.segmenter.load_segmenter`):
    its argmax labels, or with ``soft`` its softmax probabilities, resized to the image."""

    segmenter: object
    soft: bool = False
    names: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        names = getattr(self.segmenter, "class_names", None)
        if names is None:
            raise ConfigError(f"segmenter {getattr(self.segmenter, 'name', '')}: its class names are unknown "
                              "(use a torch checkpoint trained with train.class_names)")
        if self.soft and getattr(self.segmenter, "probabilities", None) is None:
            raise ConfigError(f"--soft: segmenter {getattr(self.segmenter, 'name', '')} gives labels only "
                              "(ONNX); use its torch checkpoint")
        self.names = tuple(names)

    def __call__(self, frame: Frame) -> NDArray[np.generic]:
        rgb = frame.image("rgb")
        h, w = rgb.shape[:2]
        if self.soft:
            probs = self.segmenter.probabilities(rgb[None])[0]  # type: ignore[attr-defined]
            return np.stack([cv2.resize(p, (w, h), interpolation=cv2.INTER_LINEAR) for p in probs])
        mask = self.segmenter(rgb[None])[0]  # type: ignore[operator]
        return cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST)


@dataclass
class MaskFolderLabeller:
    """Label masks named like the frames (``<frame name>.png``, e.g. a simulated episode's
    ``ground_truth/class``), their ids named by ``names``."""

    folder: Path
    names: tuple[str, ...]

    def __call__(self, frame: Frame) -> NDArray[np.generic]:
        return read_mask_png(Path(self.folder) / f"{frame.name}.png")


@dataclass
class SingleClassLabeller:
    """Every pixel is class ``name`` (frames without labels, e.g. real RGB-D data): the map is a
    voxel occupancy map with one class (``semantic_map.classes`` must be ``(name,)``)."""

    name: str
    names: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        if not self.name.strip():
            raise ConfigError("--single-class: expected a class name, got ''")
        self.names = (self.name,)

    def __call__(self, frame: Frame) -> NDArray[np.generic]:
        return np.zeros(frame.image("rgb").shape[:2], np.uint8)


@dataclass(frozen=True)
class MapFrame:
    """One frame that entered the map.

    Attributes:
        camera_pose: ``T_map_camera`` (None until :meth:`MapRunner.finish` when SLAM poses it).
        points: labelled points of the frame (after down-sampling and the depth range).
        odometry_lost: SLAM found no visual motion for the frame (wheel odometry or the constant
            velocity guess bridged it).
    """

    index: int
    stamp_ns: int
    name: str
    camera_pose: SE3 | None
    points: int
    odometry_lost: bool = False


@dataclass
class SemanticMap:
    """What :meth:`MapRunner.finish` returns.

    Attributes:
        voxels: the label histograms (eq. 1).
        before, after: ``(K, C)`` class probabilities before / after the traversal update (eq. 2).
        traversed: ``(K,)`` True for the map voxels inside the robot cuboid along the drive.
        traversed_keys: every voxel key the cuboid passed through (mapped or not).
        camera_poses, base_poses: ``T_map_camera`` / ``T_map_base`` per mapped frame.
        stamps_ns: the mapped frames' stamps.
        cloud_points, cloud_labels: every :data:`CLOUD_EVERY`-th integrated point (map frame)
            and its most probable class index.
        slam: with SLAM poses, its ``keyframes``, ``loop_closures`` and ``lost`` frames.
    """

    voxels: LabelVoxelMap
    before: NDArray[np.float64]
    after: NDArray[np.float64]
    traversed: NDArray[np.bool_]
    traversed_keys: KeyArray
    camera_poses: list[SE3]
    base_poses: list[SE3]
    stamps_ns: list[int]
    cloud_points: NDArray[np.float32]
    cloud_labels: NDArray[np.int16]
    slam: dict[str, int] = field(default_factory=dict)


@dataclass
class MapRunner:
    """Iterate :meth:`run` over RGB-D frames, then call :meth:`finish`.

    Args:
        config: semantic_map, slam, odometry, topics and sync are used.
        labeller: per-pixel labels (:class:`SegmenterLabeller`, :class:`MaskFolderLabeller`).
        estimate_poses: pose the frames by RGB-D SLAM (else they need a pose source).
        initial_pose: with SLAM, ``T_map_base`` of the first frame (a robot's known start, e.g. its
            dock); None: the map frame is the first frame's base frame.
    """

    config: AgrivisionConfig
    labeller: Labeller
    estimate_poses: bool = False
    initial_pose: SE3 | None = None
    skipped: list[SkippedFrame] = field(default_factory=list)
    base_from_camera: SE3 = field(default_factory=lambda: SE3(np.eye(3), np.zeros(3)))

    def __post_init__(self) -> None:
        cfg = self.config.semantic_map
        missing = [c for c in cfg.classes if c not in self.labeller.names]
        if missing:
            raise ConfigError(f"labels name {list(self.labeller.names)}; the map's classes {list(cfg.classes)} "
                              f"need {missing} too (semantic_map.classes / the segmenter's class names)")
        # label id -> map class index (-1: not mapped)
        self._label_to_class = np.array([cfg.classes.index(n) if n in cfg.classes else -1
                                         for n in self.labeller.names], np.int64)
        self.voxels = LabelVoxelMap(cfg.voxel_size_m, cfg.classes)

    # ------------------------------------------------------------------ source
    def source(self, path: str | os.PathLike[str], poses: str | os.PathLike[str] | None = None,
               camera: PinholeCamera | None = None, depth_scale_m: float = DEPTH_PNG_SCALE_M) -> FrameSource:
        """Colour and depth images with the colour CameraInfo (or ``camera``); poses from ``poses``
        (a TUM / CSV / slambook trajectory file: one without stamps poses the k-th image with the
        k-th pose), else the configured pose topic, unless SLAM estimates them (wheel odometry,
        when the bag has it, bridges frames vision cannot pose).

        ``path`` may be a bag, an episode, an RGB-D folder (``color/`` or ``rgb/`` and ``depth/``
        matched by stem; depth ``depth_scale_m`` metres per count) or a folder of colour images
        with a ``depth/`` sub-folder; a folder needs ``camera`` (it has no CameraInfo).
        """
        cfg = self.config
        if poses is not None and self.estimate_poses:
            raise ConfigError("--poses and --odometry: give one source of poses")
        spec = (PoseSpec(trajectory_file=Path(poses)) if poses is not None
                else PoseSpec(topic=cfg.topics.pose) if cfg.topics.pose and not self.estimate_poses
                else None)
        if spec is None and not self.estimate_poses:
            raise ConfigError(f"{path}: no poses: give a trajectory file (--poses), a pose topic (topics.pose) "
                              "or estimate them (--odometry)")
        is_bag = _is_bag(path)
        if not is_bag and camera is None:
            raise ConfigError(f"{path}: an image folder has no CameraInfo; give the colour camera with "
                              "--camera FILE (ROS camera_info YAML or OpenCV FileStorage)")
        cameras = {"rgb": camera} if camera is not None else None
        odometry = False
        if is_bag and self.estimate_poses:
            with BagReader(_bag_path(path)) as bag:
                odometry = cfg.topics.odometry in bag.topic_names
        roles = None if is_bag else rgbd_folder_roles(path)
        if roles is not None:
            source = FrameSource(path, roles, cameras=cameras, pose=spec, max_gap_s=cfg.sync.max_gap_s,
                                 max_image_offset_s=cfg.sync.max_image_offset_s, depth_scale_m=depth_scale_m)
        else:
            source = frame_source(path, RGBD_ROLES, cfg.topics, cfg.sync, cameras=cameras,
                                  camera_info_roles=("rgb",) if is_bag else (), pose=spec, odometry=odometry,
                                  depth_scale_m=depth_scale_m)
        self.base_from_camera = self._mount(source)
        return source

    def _mount(self, source: FrameSource) -> SE3:
        """``T_base_camera``: the bag's static TF from ``semantic_map.base_frame`` to
        ``camera_frame``, else ``camera_mount``, else identity (the poses are the camera's)."""
        cfg = self.config.semantic_map
        if source.kind != "folder":
            with BagReader(source.path) as bag:
                present = [t for t in ("/tf_static", "/tf") if t in bag.topic_names]
                messages = [m for m in bag.messages(present) if isinstance(m, TfMessage)] if present else []
            for msg in messages:  # a direct static edge, either way round
                for t in msg.transforms:
                    if (t.parent, t.child) == (cfg.base_frame, cfg.camera_frame):
                        return SE3.from_quat(t.position, t.quat_xyzw)
                    if (t.parent, t.child) == (cfg.camera_frame, cfg.base_frame):
                        return SE3.from_quat(t.position, t.quat_xyzw).inverse()
        if cfg.camera_mount is not None:
            return cfg.camera_mount.to_mount().base_from_optical
        return SE3(np.eye(3), np.zeros(3))

    # ------------------------------------------------------------------ frames
    def run(self, frames: Iterable[Frame]) -> Iterator[MapFrame]:
        """One :class:`MapFrame` per frame that entered (or waits for) the map; unusable frames
        (depth of another size, no valid depth, no pose) go to :attr:`skipped`."""
        self.skipped = []
        self._waiting: list[tuple[int, NDArray[np.float32], NDArray[np.float32]]] = []
        self._camera_poses: list[SE3 | None] = []
        self._stamps: list[int] = []
        self._cloud: list[tuple[NDArray[np.float32], NDArray[np.int16]]] = []
        self._slam = None
        if self.estimate_poses:
            from agrivision.mapping.slam import RgbdSlam

            self._slam = RgbdSlam(self.config.slam, self.config.odometry)
        for frame in frames:
            try:
                yield self._add(frame)
            except AgrivisionError as err:
                reason = " ".join(str(err).split())
                self.skipped.append(SkippedFrame(frame.index, frame.stamp_ns, frame.name, reason))

    def _add(self, frame: Frame) -> MapFrame:
        rgb, depth = frame.image("rgb"), np.asarray(frame.image("depth"), dtype=np.float32)
        camera = frame.camera("rgb")
        if camera is None:
            raise CalibrationError("no camera model for the colour images (CameraInfo)")
        if depth.shape != rgb.shape[:2]:
            raise DataFormatError(f"depth {depth.shape[1]}x{depth.shape[0]} px is not the size of the colour "
                                  f"image {rgb.shape[1]}x{rgb.shape[0]} (expected depth registered to colour)")
        camera.check_image(rgb, "rgb")
        points, weights = self.labelled_points(frame, camera, depth)
        lost = False
        if self._slam is not None:
            hint = None
            if frame.motion is not None:  # wheel odometry, base frame -> camera frame
                hint = self.base_from_camera.inverse() @ frame.motion @ self.base_from_camera
            pose = self._slam.add(rgb, np.nan_to_num(depth, nan=0.0), camera, frame.stamp_ns, motion_hint=hint)
            lost = pose is None
            self._waiting.append((len(self._camera_poses), points, weights.astype(np.float16)))
            camera_pose = None
        else:
            if frame.pose is None:
                raise DataFormatError("no pose at this stamp")
            camera_pose = frame.pose @ self.base_from_camera
            self._integrate(camera_pose, points, weights)
        self._camera_poses.append(camera_pose)
        self._stamps.append(frame.stamp_ns)
        return MapFrame(frame.index, frame.stamp_ns, frame.name, camera_pose, len(points), lost)

    def labelled_points(self, frame: Frame, camera: PinholeCamera, depth: NDArray[np.float32]
                        ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``(N, 3)`` camera-frame points of the frame's kept pixels and their ``(N, C)`` map-class
        weights (one-hot counts, or probabilities with ``soft_labels``)."""
        cfg = self.config.semantic_map
        s = cfg.pixel_stride
        z = depth[::s, ::s]
        keep = np.isfinite(z) & (z > max(cfg.min_depth_m, 0.0)) & (z <= cfg.max_depth_m)
        if not keep.any():
            raise DataFormatError(f"no valid depth in {cfg.min_depth_m}..{cfg.max_depth_m} m")
        labels = np.asarray(self.labeller(frame))
        h, w = depth.shape
        n_labels = len(self.labeller.names)
        c = len(cfg.classes)
        if labels.ndim == 3:
            if labels.shape != (n_labels, h, w):
                raise DataFormatError(f"label probabilities {labels.shape}: expected ({n_labels}, {h}, {w})")
            probs = labels[:, ::s, ::s][:, keep].T  # (N, L)
            mapped = self._label_to_class >= 0
            weights = np.zeros((len(probs), c), np.float32)
            np.add.at(weights.T, self._label_to_class[mapped], probs[:, mapped].T)
            total = weights.sum(axis=1, keepdims=True)
            good = total[:, 0] > 1e-6  # pixels the network calls background go nowhere
            weights = weights[good] / total[good]
        else:
            if labels.shape != (h, w):
                raise DataFormatError(f"label mask {labels.shape[1]}x{labels.shape[0]} px: expected {w}x{h}")
            ids = labels[::s, ::s][keep].astype(np.int64)
            if ids.size and ids.max() >= n_labels:
                raise DataFormatError(f"label id {ids.max()}: expected ids 0..{n_labels - 1} "
                                      f"({', '.join(self.labeller.names)})")
            cls = self._label_to_class[ids]
            good = cls >= 0
            weights = np.zeros((int(good.sum()), c), np.float32)
            weights[np.arange(len(weights)), cls[good]] = 1.0
        uv = camera.pixel_grid()[::s, ::s][keep][good]
        points = camera.unproject(uv, z[keep][good]).astype(np.float32)
        return points, weights

    def _integrate(self, camera_pose: SE3, points: NDArray[np.float32], weights: NDArray[np.floating]) -> None:
        world = camera_pose.apply(points.astype(np.float64))
        self.voxels.integrate(world, probabilities=weights.astype(np.float64))
        self._cloud.append((world[::CLOUD_EVERY].astype(np.float32),
                            weights[::CLOUD_EVERY].argmax(axis=1).astype(np.int16)))

    # ------------------------------------------------------------------ end
    def finish(self) -> SemanticMap:
        """Integrate the frames that waited for SLAM poses, then refine by traversal (eq. 2)."""
        if not self._camera_poses:
            raise DataFormatError("no frame entered the map")
        if self._slam is not None:
            # SLAM's world is the first camera: anchored at the first base pose through the mount.
            anchor = (self.initial_pose or SE3(np.eye(3), np.zeros(3))) @ self.base_from_camera
            optimised = [anchor @ pose for pose in self._slam.finish()]
            for k, pose in enumerate(optimised):
                self._camera_poses[k] = pose
            for k, points, weights in self._waiting:
                self._integrate(optimised[k], points, weights)
            self._waiting = []
        cfg = self.config.semantic_map
        camera_poses = [p for p in self._camera_poses if p is not None]
        camera_from_base = self.base_from_camera.inverse()
        base_poses = [p @ camera_from_base for p in camera_poses]
        before = self.voxels.probabilities(cfg.prior_count)
        keys = traversed_voxels(base_poses, cfg.robot_size_m, cfg.voxel_size_m, cfg.floor_clearance_m)
        after, hit = self.voxels.refine(keys, cfg.traversable_likelihood, cfg.prior_count)
        points = (np.concatenate([p for p, _ in self._cloud]) if self._cloud else np.zeros((0, 3), np.float32))
        labels = (np.concatenate([lab for _, lab in self._cloud]) if self._cloud else np.zeros(0, np.int16))
        slam = ({"keyframes": self._slam.keyframes, "loop_closures": self._slam.loop_closures,
                 "lost": self._slam.lost} if self._slam is not None else {})
        return SemanticMap(self.voxels, before, after, hit, keys, camera_poses, base_poses, list(self._stamps),
                           points, labels, slam)


def _is_bag(path: str | os.PathLike[str]) -> bool:
    from agrivision.sources.frames import source_kind

    return source_kind(path) != "folder"


def _bag_path(path: str | os.PathLike[str]) -> Path:
    from agrivision.io.episode import BAG_DIR
    from agrivision.sources.frames import source_kind

    return Path(path) / BAG_DIR if source_kind(path) == "episode" else Path(path)


__all__ = ["CLOUD_EVERY", "Labeller", "MapFrame", "MapRunner", "MaskFolderLabeller", "RGBD_ROLES",
           "SegmenterLabeller", "SemanticMap", "SingleClassLabeller"]
