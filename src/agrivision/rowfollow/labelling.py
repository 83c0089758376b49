"""Offline runner of seed 1's automatic labelling over a recorded drive.

Reads images, CameraInfo, GNSS fixes and headings (and optionally an IMU) from a bag, poses
each image by interpolation, places the field model on the local row of the row map and
projects it. Frames that cannot be labelled (no pose within the sync limit, no row within
reach) are skipped and listed with the reason; the batch goes on.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.errors import AgrivisionError, CalibrationError, SyncError
from agrivision.geometry import Mount, PinholeCamera, rpy_to_matrix
from agrivision.geometry.transforms import matrix_to_rpy, quat_to_matrix
from agrivision.io.bags import BagReader, GnssFix, ImuSample
from agrivision.io.frames import iter_frames
from agrivision.io.rowmap import RowMap
from agrivision.io.sync import Trajectory, pose_at_ns
from agrivision.rowfollow.fieldmodel import FieldModel, fit_local_row
from agrivision.rowfollow.labels import LabelProjector
from agrivision.sources.poses import gnss_base_track, imu_attitude_track

Attitude = Literal["none", "imu"]


@dataclass(frozen=True)
class LabelTopics:
    """Bag topics read by the labeller (defaults: the simulator's / RealSense names)."""

    image: str = "/camera/color/image_raw"
    camera_info: str | None = "/camera/color/camera_info"
    gnss: str = "/gnss/fix"
    heading: str = "/gnss/heading"
    imu: str = "/imu/data"


@dataclass
class FrameLabel:
    """The label of one image and the pose it was projected with.

    Attributes:
        index: image index in the bag (0-based, all images counted).
        stamp_ns: image stamp.
        mask: ``(H, W)`` uint8 labels.
        image: the image (RGB) for overlays.
        lateral_offset_m, heading_deviation_rad: robot relative to the local row (the label
            pose; 0 without GNSS).
        roll_rad, pitch_rad: base attitude over the imaged ground used for the projection.
        source: ``"gnss"`` or ``"none"`` (perfect alignment assumed).
        row_id: the row the model was placed on (-1 without GNSS).
    """

    index: int
    stamp_ns: int
    mask: NDArray[np.uint8]
    image: NDArray[np.uint8]
    lateral_offset_m: float
    heading_deviation_rad: float
    roll_rad: float
    pitch_rad: float
    source: str
    row_id: int


@dataclass
class LabelRun:
    """Iterate it for :class:`FrameLabel`; ``skipped`` lists ``(index, stamp_ns, reason)``."""

    bag: Path
    rowmap: RowMap | None
    config: AgrivisionConfig
    topics: LabelTopics = LabelTopics()
    use_gnss: bool = True
    attitude: Attitude = "none"
    camera: PinholeCamera | None = None
    skipped: list[tuple[int, int, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.use_gnss and self.rowmap is None:
            raise AgrivisionError("labels with GNSS need a row map (--rowmap)")
        if self.attitude not in ("none", "imu"):
            raise AgrivisionError(f"attitude: expected 'none' or 'imu', got '{self.attitude}'")
        if self.camera is None and self.topics.camera_info is None:
            raise CalibrationError("labels need a camera: a CameraInfo topic or a calibration file")

    def _mount(self) -> Mount:
        return self.config.mount.to_mount()

    def __iter__(self) -> Iterator[FrameLabel]:
        self.skipped.clear()
        cfg = self.config
        gap = cfg.sync.max_gap_s
        track = attitude = None
        if self.use_gnss:
            assert self.rowmap is not None
            with BagReader(self.bag) as bag:
                fixes = [m for m in bag.messages(self.topics.gnss) if isinstance(m, GnssFix)]
                heads = [m for m in bag.messages(self.topics.heading) if isinstance(m, ImuSample)]
                imu = ([m for m in bag.messages(self.topics.imu) if isinstance(m, ImuSample)]
                       if self.attitude == "imu" else [])
            if self.rowmap.origin is None:
                raise AgrivisionError("row map has no WGS84 origin: GNSS fixes cannot be placed on it")
            track, dropped = gnss_base_track(fixes, heads, self.rowmap.origin, cfg.gnss.lever_arm_m,
                                             gap, np.radians(cfg.gnss.antenna_yaw_deg),
                                             cfg.gnss.smoothing_window_s)
            if self.attitude == "imu":
                attitude = imu_attitude_track(imu)
        frames = iter_frames(self.bag, self.topics.image,
                             camera_info_topic=None if self.camera else self.topics.camera_info)
        projector: LabelProjector | None = None
        for index, frame in enumerate(frames):
            camera = self.camera or frame.camera
            assert camera is not None
            camera.check_image(frame.image, f"{self.bag}: topic '{self.topics.image}'")
            if projector is None or projector.camera != camera:
                projector = LabelProjector(camera, self._mount(), self._model(None))
            try:
                label = self._label(index, frame.timestamp_ns, frame.image, projector, track, attitude, gap)
            except (SyncError, AgrivisionError) as err:
                self.skipped.append((index, frame.timestamp_ns, " ".join(str(err).split())))
                continue
            yield label

    def _model(self, crop_width_m: float | None) -> FieldModel:
        fm = self.config.field_model
        spacing = (self.rowmap.lane_spacing_m if self.rowmap and self.rowmap.lane_spacing_m
                   else fm.lane_spacing_m)
        return FieldModel(spacing, crop_width_m or fm.crop_width_m, fm.extent_m, fm.crop_rows, fm.lanes)

    def _label(self, index: int, stamp: int, image: NDArray[np.uint8], projector: LabelProjector,
               track: Trajectory | None,
               attitude: tuple[NDArray[np.int64], NDArray[np.float64]] | None,
               gap: float) -> FrameLabel:
        if track is None:
            mask = projector.project()
            return FrameLabel(index, stamp, mask, image, 0.0, 0.0, 0.0, 0.0, "none", -1)
        pos, quat, ok = pose_at_ns(track, [stamp], gap)
        if not ok[0]:
            raise SyncError(f"no GNSS pose within {gap} s of the image (gap or outside the drive)")
        xy = pos[0, :2]
        yaw = float(matrix_to_rpy(quat_to_matrix(quat[0]))[2])
        world_attitude = None
        if attitude is not None:
            world_attitude = self._imu_attitude(attitude, stamp, gap)
            # The track removed the lever arm with the yaw alone; with the IMU's roll and pitch
            # the antenna's true offset is R(roll, pitch, yaw) @ arm.
            arm = np.asarray(self.config.gnss.lever_arm_m, dtype=np.float64)
            xy = xy + (rpy_to_matrix(0.0, 0.0, yaw) @ arm - rpy_to_matrix(*world_attitude, yaw) @ arm)[:2]
        assert self.rowmap is not None
        local = fit_local_row(self.rowmap, xy, yaw, self.config.field_model.fit_window_m)
        offset, deviation = local.robot_pose(xy, yaw)
        roll = pitch = 0.0
        if world_attitude is not None:
            roll, pitch = self._relative_attitude(world_attitude, xy, yaw, local.direction)
        projector.model = self._model(local.crop_width_m)
        mask = projector.project(offset, deviation, roll, pitch)
        return FrameLabel(index, stamp, mask, image, offset, deviation, roll, pitch, "gnss", local.row_id)

    @staticmethod
    def _imu_attitude(attitude: tuple[NDArray[np.int64], NDArray[np.float64]], stamp: int,
                      gap: float) -> tuple[float, float]:
        """World roll and pitch (rad) of the base at ``stamp``, interpolated from the IMU."""
        t, rp = attitude
        i = int(np.searchsorted(t, stamp))
        exact = i < len(t) and t[i] == stamp
        if not exact and (i == 0 or i == len(t) or t[i] - t[i - 1] > gap * 1e9):
            raise SyncError(f"no IMU attitude within {gap} s on both sides of the image")
        return float(np.interp(stamp, t, rp[:, 0])), float(np.interp(stamp, t, rp[:, 1]))

    def _relative_attitude(self, world_attitude: tuple[float, float], xy: NDArray[np.float64],
                           yaw: float, row_dir: NDArray[np.float64]) -> tuple[float, float]:
        """Base roll / pitch over the ground ahead: the IMU attitude relative to the plane fitted
        to the surveyed row points in the model's footprint (flat survey -> the IMU angles)."""
        normal = self._ground_normal(xy, row_dir)
        R_wb = rpy_to_matrix(world_attitude[0], world_attitude[1], yaw)
        x_p = R_wb[:, 0] - (R_wb[:, 0] @ normal) * normal
        x_p /= np.linalg.norm(x_p)
        R_wp = np.stack([x_p, np.cross(normal, x_p), normal], axis=1)
        roll, pitch, _ = matrix_to_rpy(R_wp.T @ R_wb)
        return float(roll), float(pitch)

    def _ground_normal(self, xy: NDArray[np.float64], row_dir: NDArray[np.float64]) -> NDArray[np.float64]:
        assert self.rowmap is not None
        fm = self.config.field_model
        pts = np.concatenate([r.points for r in self.rowmap.rows])
        rel = pts[:, :2] - xy
        along = rel @ row_dir
        across = rel @ np.array([-row_dir[1], row_dir[0]])
        near = (along >= 0) & (along <= fm.extent_m) & (np.abs(across) <= fm.lane_spacing_m * 1.5)
        if near.sum() < 3:
            return np.array([0.0, 0.0, 1.0])
        p = pts[near]
        A = np.column_stack([np.ones(len(p)), p[:, 0], p[:, 1]])
        (_, gx, gy), *_ = np.linalg.lstsq(A, p[:, 2], rcond=None)
        n = np.array([-gx, -gy, 1.0])
        return n / np.linalg.norm(n)
