"""The automatic-labelling runner (Bakken et al. 2021 Sec. III-A): frames in, label masks out.

Each frame arrives posed by the frame source from dual-antenna RTK GNSS (the base track in the
row map's ENU frame, lever arm removed) and, with ``attitude="imu"``, with the IMU's roll and
pitch. The field model is placed on the local row of the row map and projected into the image.
Frames that cannot be labelled (no row within reach, a camera of another size) are listed in
:attr:`LabelRunner.skipped`; the batch goes on. ``agrivision label`` and the Table I / II
experiments run this runner.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.errors import AgrivisionError, CalibrationError, ConfigError
from agrivision.geometry import Mount, rpy_to_matrix
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.transforms import SE3, matrix_to_rpy
from agrivision.io.rowmap import RowMap
from agrivision.rowfollow.fieldmodel import FieldModel, fit_local_row
from agrivision.rowfollow.labels import LabelProjector
from agrivision.rowfollow.terrain import SurveyedSurface
from agrivision.sources.frames import Frame, FrameSource, PoseSpec, SkippedFrame, frame_source
from agrivision.sources.pose_fusion import FusionNoise

Attitude = Literal["none", "imu"]


@dataclass
class FrameLabel:
    """The label of one image and the pose it was projected with.

    Attributes:
        index: image index in the source (0-based, all images counted).
        stamp_ns: image stamp.
        name: frame name (``NNNNNN`` for bags, the file stem for folders).
        mask: ``(H, W)`` uint8 labels.
        image: the image (RGB) for overlays.
        lateral_offset_m, heading_deviation_rad: robot relative to the local row (the label
            pose; 0 without GNSS).
        roll_rad, pitch_rad: base attitude over the imaged ground used for the projection.
        source: ``"gnss"`` or ``"none"`` (perfect alignment assumed).
        row_id: the row the model was placed on (-1 without GNSS).
        base_xy, base_yaw: the base pose (map frame) the labels were projected from (NaN
            without GNSS).
    """

    index: int
    stamp_ns: int
    name: str
    mask: NDArray[np.uint8]
    image: NDArray[np.uint8]
    lateral_offset_m: float
    heading_deviation_rad: float
    roll_rad: float
    pitch_rad: float
    source: str
    row_id: int
    base_xy: tuple[float, float] = (float("nan"), float("nan"))
    base_yaw: float = float("nan")


def gnss_pose_spec(config: AgrivisionConfig, rowmap: RowMap) -> PoseSpec:
    """The frame source's GNSS pose for labelling on ``rowmap`` (topics and GNSS set-up from the
    configuration)."""
    if rowmap.origin is None:
        raise ConfigError("row map has no WGS84 origin: GNSS fixes cannot be placed on it")
    gnss = config.gnss
    return PoseSpec(gnss_topic=config.topics.gnss, heading_topic=config.topics.heading,
                    origin=rowmap.origin, lever_arm_m=gnss.lever_arm_m,
                    antenna_yaw_rad=float(np.radians(gnss.antenna_yaw_deg)),
                    smoothing_window_s=gnss.smoothing_window_s,
                    fusion=FusionNoise.from_config(gnss, config.sync.max_gap_s),
                    fusion_odometry_topic=config.topics.odometry)


@dataclass
class LabelRunner:
    """Iterate :meth:`run` over posed frames for :class:`FrameLabel`.

    Args:
        config: mount, field model and GNSS lever arm are used.
        rowmap: the surveyed rows (None only with ``use_gnss=False``).
        use_gnss: False: assume perfect alignment with the row (the paper's ablation).
        attitude: ``"imu"``: project with the IMU roll / pitch relative to the surveyed ground.
    """

    config: AgrivisionConfig
    rowmap: RowMap | None
    use_gnss: bool = True
    attitude: Attitude = "none"
    skipped: list[SkippedFrame] = field(default_factory=list)

    #: The image role read.
    roles: tuple[str, ...] = ("rgb",)

    def __post_init__(self) -> None:
        if self.use_gnss and self.rowmap is None:
            raise ConfigError("labels with GNSS need a row map (--rowmap)")
        if self.attitude not in ("none", "imu"):
            raise ConfigError(f"attitude: expected 'none' or 'imu', got '{self.attitude}'")
        #: The surveyed ground the labels are laid on (``field_model.ground = "survey"`` and a
        #: survey with heights), else None: the plane through the robot.
        self.surface: SurveyedSurface | None = None
        if self.config.field_model.ground == "survey" and self.rowmap is not None:
            self.surface = SurveyedSurface.from_rowmap(self.rowmap)

    def _mount(self) -> Mount:
        return self.config.mount.to_mount()

    def source(self, path: str | os.PathLike[str], camera: PinholeCamera | None = None) -> FrameSource:
        """The frame source this runner reads: RGB images with their CameraInfo (or ``camera``),
        posed by GNSS on the row map, with the IMU attitude for ``attitude="imu"``."""
        pose = gnss_pose_spec(self.config, self.rowmap) if self.use_gnss and self.rowmap else None
        return frame_source(path, self.roles, self.config.topics, self.config.sync,
                            cameras={"rgb": camera} if camera is not None else None,
                            camera_info_roles=self.roles, pose=pose, imu=self.attitude == "imu")

    def label(self, path: str | os.PathLike[str], camera: PinholeCamera | None = None) -> list[FrameLabel]:
        """Every label of a bag / episode / folder (:meth:`source` then :meth:`run`)."""
        return list(self.run(self.source(path, camera)))

    def run(self, frames: Iterable[Frame]) -> Iterator[FrameLabel]:
        """Labels per frame; frames that cannot be labelled go to :attr:`skipped`."""
        self.skipped = []
        projector: LabelProjector | None = None
        for frame in frames:
            try:
                camera = frame.camera("rgb")
                if camera is None:
                    raise CalibrationError("labels need a camera: a CameraInfo topic or a calibration file")
                image = frame.image("rgb")
                camera.check_image(image, f"frame {frame.name}")
                if projector is None or projector.camera != camera:
                    projector = LabelProjector(camera, self._mount(), self._model(None))
                yield self._label(frame, image, projector)
            except AgrivisionError as err:
                self.skipped.append(SkippedFrame(frame.index, frame.stamp_ns, frame.name,
                                                 " ".join(str(err).split())))

    def _model(self, crop_width_m: float | None) -> FieldModel:
        fm = self.config.field_model
        spacing = (self.rowmap.lane_spacing_m if self.rowmap and self.rowmap.lane_spacing_m
                   else fm.lane_spacing_m)
        return FieldModel(spacing, crop_width_m or fm.crop_width_m, fm.extent_m, fm.crop_rows, fm.lanes)

    def _label(self, frame: Frame, image: NDArray[np.uint8], projector: LabelProjector) -> FrameLabel:
        if not self.use_gnss:
            mask = projector.project()
            return FrameLabel(frame.index, frame.stamp_ns, frame.name, mask, image, 0.0, 0.0, 0.0, 0.0,
                              "none", -1)
        pose: SE3 | None = frame.pose
        if pose is None:
            raise ConfigError("labels with GNSS need posed frames (a GNSS pose source)")
        xy = pose.translation[:2].copy()
        yaw = float(pose.rpy[2])
        world_attitude = frame.attitude
        if self.attitude == "imu":
            if world_attitude is None:
                raise ConfigError("attitude 'imu' needs frames with an IMU attitude (an IMU topic)")
            # The track removed the lever arm with the yaw alone; with the IMU's roll and pitch
            # the antenna's true offset is R(roll, pitch, yaw) @ arm.
            arm = np.asarray(self.config.gnss.lever_arm_m, dtype=np.float64)
            xy = xy + (rpy_to_matrix(0.0, 0.0, yaw) @ arm - rpy_to_matrix(*world_attitude, yaw) @ arm)[:2]
        assert self.rowmap is not None
        fm = self.config.field_model
        local = fit_local_row(self.rowmap, xy, yaw, fm.fit_window_m, neighbour_rows=fm.fit_neighbour_rows)
        offset, deviation = local.robot_pose(xy, yaw)
        roll = pitch = 0.0
        projector.model = self._model(local.crop_width_m)
        surface = self.surface
        if surface is not None:
            mask = projector.project_on_surface(self._world_from_base(surface, xy, yaw, world_attitude),
                                                local, surface)
        else:
            if self.attitude == "imu" and world_attitude is not None:
                roll, pitch = self._relative_attitude(world_attitude, xy, yaw, local.direction)
            mask = projector.project(offset, deviation, roll, pitch)
        return FrameLabel(frame.index, frame.stamp_ns, frame.name, mask, image, offset, deviation, roll,
                          pitch, "gnss", local.row_id, (float(xy[0]), float(xy[1])), yaw)

    def _world_from_base(self, surface: SurveyedSurface, xy: NDArray[np.float64], yaw: float,
                         world_attitude: tuple[float, float] | None) -> SE3:
        """The base on the surveyed ground at ``xy``: roll and pitch from the IMU when the runner
        uses it, else from the surface's slope under the robot (the wheels follow the ground)."""
        z = float(surface.height(xy[:1], xy[1:2])[0])
        if self.attitude == "imu" and world_attitude is not None:
            roll, pitch = world_attitude
        else:
            gx, gy = surface.gradient(float(xy[0]), float(xy[1]))
            c, s = np.cos(yaw), np.sin(yaw)
            # Ground rising ahead lifts the nose (negative pitch); rising to the left lifts the
            # left wheels (positive roll).
            pitch = -float(np.arctan(gx * c + gy * s))
            roll = float(np.arctan(-gx * s + gy * c))
        return SE3.from_rpy((float(xy[0]), float(xy[1]), z), roll, pitch, yaw)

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
