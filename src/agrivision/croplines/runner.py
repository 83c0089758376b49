"""Offline runner of seed 4's crop-line detection over a recorded drive.

Per image: the vegetation pipeline (NIRD / NIR / ExG / NDVI) on the bag's NIR, depth or RGB
images, then RANSAC line bundles or the cascaded particle filter (predicted with the wheel
odometry between images). Frames that fail (a broken depth image, no ground plane) are
skipped and listed; frames without plants give "no rows" (RANSAC) or a coasted estimate (PF).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.croplines.particle import CascadedParticleFilter
from agrivision.croplines.ransac import detect_rows_ransac
from agrivision.croplines.vegetation import VegetationPipeline, VegetationResult
from agrivision.errors import AgrivisionError, CalibrationError
from agrivision.geometry import SE3, PinholeCamera
from agrivision.io.bags import BagReader, ImageMsg, PoseSample
from agrivision.io.frames import iter_frames

LineMethod = Literal["ransac", "pf"]


@dataclass(frozen=True)
class LineTopics:
    """Bag topics (defaults: the simulator's)."""

    nir: str = "/camera/nir/image_raw"
    depth: str = "/camera/depth/image_raw"
    rgb: str = "/camera/color/image_raw"
    camera_info: str = "/camera/color/camera_info"
    odom: str = "/odom"


@dataclass
class FrameLines:
    """Rows found in one frame: ``x cos(theta) + y sin(theta) = r + k d`` on the ground grid.

    ``found`` is False when RANSAC found no rows or the particle filter only coasted.
    """

    index: int
    stamp_ns: int
    r: float
    theta: float
    d: float
    heading_deviation_rad: float
    lateral_offset_m: float
    found: bool
    segmentation: VegetationResult


def odometry_steps(bag: Path, topic: str, stamps: NDArray[np.int64]) -> list[NDArray[np.float64] | None]:
    """``(dx, dy, dyaw)`` of the robot between consecutive image stamps (the pose at the later
    image in the frame of the earlier one), from the nearest odometry messages."""
    with BagReader(bag) as reader:
        odom = [m for m in reader.messages(topic) if isinstance(m, PoseSample)]
    if not odom:
        raise AgrivisionError(f"{bag}: no odometry on '{topic}'")
    t = np.array([m.timestamp_ns for m in odom])
    steps: list[NDArray[np.float64] | None] = [None]
    for a, b in zip(stamps[:-1], stamps[1:], strict=True):
        pa, pb = odom[int(np.argmin(np.abs(t - a)))].se3, odom[int(np.argmin(np.abs(t - b)))].se3
        rel = pa.inverse() @ pb
        steps.append(np.array([rel.translation[0], rel.translation[1], rel.rpy[2]]))
    return steps


@dataclass
class CropLineRun:
    """Iterate it for :class:`FrameLines`; ``skipped`` lists ``(index, stamp_ns, reason)``."""

    bag: Path
    config: AgrivisionConfig
    method: LineMethod = "pf"
    topics: LineTopics = LineTopics()
    camera: PinholeCamera | None = None
    skipped: list[tuple[int, int, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.method not in ("ransac", "pf"):
            raise AgrivisionError(f"method: expected 'ransac' or 'pf', got '{self.method}'")

    def __iter__(self) -> Iterator[FrameLines]:
        self.skipped.clear()
        seg_cfg = self.config.vegetation
        vegetation = VegetationPipeline(seg_cfg)
        main_topic = self.topics.rgb if seg_cfg.method == "exg" else self.topics.nir
        frames = list(iter_frames(self.bag, main_topic, camera_info_topic=None if self.camera
                                  else self.topics.camera_info))
        depth: list[ImageMsg] = []
        if seg_cfg.method == "nird":
            with BagReader(self.bag) as reader:
                depth = [m for m in reader.messages(self.topics.depth) if isinstance(m, ImageMsg)]
        pf = CascadedParticleFilter(self.config.particle_filter, vegetation.grid)
        steps = (odometry_steps(self.bag, self.topics.odom,
                                np.array([f.timestamp_ns for f in frames], dtype=np.int64))
                 if self.method == "pf" else [None] * len(frames))
        by_stamp = {m.timestamp_ns: m for m in depth}
        for k, frame in enumerate(frames):
            camera = self.camera or frame.camera
            try:
                if camera is None:
                    raise CalibrationError("no camera model (CameraInfo topic or calibration file)")
                inputs: dict[str, object] = {"camera": camera}
                if seg_cfg.method == "exg":
                    inputs["rgb"] = frame.image
                else:
                    inputs["nir"] = frame.image
                if seg_cfg.method == "nird":
                    if frame.timestamp_ns not in by_stamp:
                        raise AgrivisionError(f"no depth image stamped {frame.timestamp_ns} ns")
                    inputs["depth"] = by_stamp[frame.timestamp_ns].depth_metres()
                else:
                    inputs["ground_from_optical"] = self._flat_ground_pose()
                seg = vegetation.run(**inputs)  # type: ignore[arg-type]
            except AgrivisionError as err:
                self.skipped.append((k, frame.timestamp_ns, " ".join(str(err).split())))
                continue
            if self.method == "ransac":
                pattern = detect_rows_ransac(seg.points, self.config.ransac, rng=seg_cfg.seed + k)
                if pattern is None:
                    yield FrameLines(k, frame.timestamp_ns, np.nan, np.nan, np.nan, np.nan, np.nan, False, seg)
                    continue
                yield FrameLines(k, frame.timestamp_ns, pattern.r, pattern.theta, pattern.d,
                                 pattern.heading_deviation_rad, pattern.lateral_offset_m, True, seg)
            else:
                est = pf.update(seg.binary, seg.seen, steps[k])
                yield FrameLines(k, frame.timestamp_ns, est.r, est.theta, est.d, est.heading_deviation_rad,
                                 est.lateral_offset_m, est.valid and not est.coasted, seg)

    def _flat_ground_pose(self) -> SE3:
        """``T_ground_optical`` of the configured mount over flat ground (cameras without depth);
        the grid is then in the base's ground frame, with depth in the estimated plane's."""
        pose: SE3 = self.config.mount.to_mount().base_from_optical
        return pose
