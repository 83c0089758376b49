"""The StalkNet runner (Baweja et al. 2017): stereo frames in, measured and counted stalks out.

Per frame (:func:`agrivision.stalks.measure.measure_frame`): SGBM depth, the ground plane,
Faster R-CNN boxes, a stalk mask per box over the band at 12 in, the width (Algorithm 1) and the
stalk's position in the odometry frame. After the drive (:meth:`StalkRunner.summarise`): views
merged into stalks and stalks grouped into ranges (:mod:`agrivision.stalks.count`).

Masks come from a :class:`~agrivision.stalks.measure.Masker`: :class:`SnipMasker` (the paper's
per-snip FCN), :class:`ImageMasker` (its comparison: one FCN on the whole image), or the
experiment's exact renderer masks. ``agrivision stalks measure`` and ``agrivision experiment
stalknet`` both run this runner.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.errors import AgrivisionError, CalibrationError
from agrivision.geometry.transforms import SE3, Mount
from agrivision.io.bags import BagReader
from agrivision.sources.frames import Frame, FrameSource, SkippedFrame, frame_source
from agrivision.stalks.count import MergedStalk, RangeCount, merge_views, split_ranges
from agrivision.stalks.measure import Detections, Detector, FrameStalks, Masker, measure_frame, mount_ground

#: Image roles of a stereo recording: the left (colour) image is the primary.
STEREO_ROLES = ("rgb", "right")


class SnipSegmenter(Protocol):
    """A per-snip or whole-image stalk segmenter (:mod:`agrivision.stalks.snips`)."""

    def __call__(self, snips: Sequence[NDArray[np.uint8]]) -> list[NDArray[np.uint8]]: ...

    def probabilities(self, snips: Sequence[NDArray[np.uint8]]) -> list[NDArray[np.float32]]: ...


@dataclass
class SnipMasker:
    """The paper's Sec. 3.3: the FCN on each snip (regions narrower or shorter than
    ``min_snip_px`` get no mask)."""

    segmenter: SnipSegmenter
    min_snip_px: int = 4

    def __call__(self, image: NDArray[np.uint8], regions: Sequence[tuple[int, int, int, int]],
                 boxes: NDArray[np.float32], frame_index: int) -> list[NDArray[np.uint8] | str]:
        snips = [image[v0:v1, u0:u1] for u0, v0, u1, v1 in regions]
        usable = [k for k, s in enumerate(snips) if min(s.shape[:2]) >= self.min_snip_px]
        masks = self.segmenter([snips[k] for k in usable]) if usable else []
        out: list[NDArray[np.uint8] | str] = [
            f"snip {s.shape[1]}x{s.shape[0]} px is below min_snip_px {self.min_snip_px}" for s in snips]
        for k, mask in zip(usable, masks, strict=True):
            out[k] = mask
        return out


@dataclass
class ImageMasker:
    """The paper's comparison (Sec. 4.3): one FCN on the whole image, its mask cut per region."""

    segmenter: SnipSegmenter
    threshold: float = 0.5

    def __call__(self, image: NDArray[np.uint8], regions: Sequence[tuple[int, int, int, int]],
                 boxes: NDArray[np.float32], frame_index: int) -> list[NDArray[np.uint8] | str]:
        stalk = self.segmenter.probabilities([image])[0] > self.threshold  # a tie is background (argmax)
        return [stalk[v0:v1, u0:u1].astype(np.uint8) for u0, v0, u1, v1 in regions]


@dataclass
class StalkRunner:
    """Iterate :meth:`run` over stereo frames for :class:`FrameStalks`.

    Args:
        config: stereo, stalk_width, stalk_count, stalk_segmenter (pad) and topics are used.
        detector: image -> boxes (:func:`agrivision.stalks.detector.load_detector`).
        masker: masks of the measuring bands.
    """

    config: AgrivisionConfig
    detector: Detector
    masker: Masker
    skipped: list[SkippedFrame] = field(default_factory=list)
    baseline_m: float | None = None
    camera_x_m: list[float] = field(default_factory=list)

    @property
    def mount(self) -> Mount:
        c = self.config.stalk_count
        roll, pitch, yaw = (math.radians(a) for a in c.mount_rpy_deg)
        return Mount(xyz=c.mount_xyz_m, roll=roll, pitch=pitch, yaw=yaw)

    def source(self, path: str | os.PathLike[str]) -> FrameSource:
        """Left and right images with their CameraInfo and wheel odometry; the baseline from the
        right CameraInfo (``P[0, 3] = -fx B``) unless ``stalk_count.baseline_m`` gives it."""
        source = frame_source(path, STEREO_ROLES, self.config.topics, self.config.sync,
                              camera_info_roles=STEREO_ROLES if source_is_bag(path) else (),
                              odometry=source_is_bag(path))
        self.baseline_m = self.config.stalk_count.baseline_m
        if self.baseline_m is None:
            if not source_is_bag(path):
                raise CalibrationError(f"{path}: an image folder has no CameraInfo; give the stereo "
                                       "baseline as stalk_count.baseline_m")
            with BagReader(source.path) as bag:
                info = bag.read_camera_info(self.config.topics.right_camera_info)
            if not info.stereo_baseline_m > 0:
                raise CalibrationError(f"{source.path}: right CameraInfo "
                                       f"'{self.config.topics.right_camera_info}' has no stereo baseline "
                                       f"(P[0,3] = {-info.stereo_baseline_m * info.camera.fx}"
                                       "; expected -fx * baseline < 0)")
            self.baseline_m = info.stereo_baseline_m
        return source

    def run(self, frames: Iterable[Frame]) -> Iterator[FrameStalks]:
        """Measured stalks per usable frame; unusable frames go to :attr:`skipped`."""
        for _, result in self.run_frames(frames):
            yield result

    def run_frames(self, frames: Iterable[Frame]) -> Iterator[tuple[Frame, FrameStalks]]:
        """:meth:`run`, with each result's input frame (for overlays: a result keeps no image)."""
        self.skipped, self.camera_x_m = [], []
        if self.baseline_m is None:
            self.baseline_m = self.config.stalk_count.baseline_m
        base_from_optical = self.mount.base_from_optical
        for frame in frames:
            try:
                result, odom_from_optical = self._measure(frame, base_from_optical)
            except AgrivisionError as err:
                self.skipped.append(SkippedFrame(frame.index, frame.stamp_ns, frame.name,
                                                 " ".join(str(err).split())))
                continue
            self.camera_x_m.append(float(odom_from_optical.translation[0]) if odom_from_optical is not None
                                   else float("nan"))
            yield frame, result

    def _measure(self, frame: Frame, base_from_optical: SE3) -> tuple[FrameStalks, SE3 | None]:
        camera = frame.camera("rgb")
        if camera is None:
            raise CalibrationError("no camera model for the left (rgb) images")
        if self.baseline_m is None:
            raise CalibrationError("no stereo baseline (call source() or set stalk_count.baseline_m)")
        odom_from_optical = frame.odometry @ base_from_optical if frame.odometry is not None else None
        c = self.config
        result = measure_frame(frame.image("rgb"), frame.image("right"), camera, self.baseline_m,
                               self.detect(frame), self.masker, c.stalk_count, c.stalk_width, c.stereo,
                               c.stalk_segmenter.pad_px, odom_from_optical, mount_ground(base_from_optical),
                               frame.index, frame.name, frame.stamp_ns)
        return result, odom_from_optical

    def detect(self, frame: Frame) -> Detections:
        """The stalk boxes of a frame's left image (a subclass may take them from elsewhere)."""
        return self.detector(frame.image("rgb"))

    def summarise(self, frames: Sequence[FrameStalks]) -> tuple[list[MergedStalk], list[RangeCount]]:
        """Merge the views of ``frames`` (the results of :meth:`run`, in order) into stalks and
        group them into ranges."""
        c = self.config.stalk_count
        merged = merge_views(frames, c.merge_radius_m, c.merge_across_m, c.row_half_width_m)
        ranges = split_ranges(merged, c.alley_gap_m, frames, self.camera_x_m[:len(frames)])
        return merged, ranges


def source_is_bag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a bag or an episode (else an image folder)."""
    from agrivision.sources.frames import source_kind

    return source_kind(path) != "folder"


def stalk_rows(merged: Sequence[MergedStalk]) -> list[dict[str, Any]]:
    """Rows of the per-stalk table (units in the column names)."""
    return [{"range": s.range_index, "stalk_id": s.stalk_id, "x_m": f"{s.position[0]:.4f}",
             "y_m": f"{s.position[1]:.4f}", "width_12in_mm": f"{1000 * s.width_m:.2f}" if np.isfinite(s.width_m)
             else "", "views": len(s.views), "views_measured": int(s.widths_m.size),
             "confidence": f"{s.confidence:.3f}"} for s in merged]


def range_rows(ranges: Sequence[RangeCount]) -> list[dict[str, Any]]:
    """Rows of the per-range table (units in the column names)."""
    def fmt(value: float, digits: int) -> str:
        return f"{value:.{digits}f}" if np.isfinite(value) else ""

    return [{"range": r.range_index, "x_start_m": fmt(r.x_start_m, 3), "x_end_m": fmt(r.x_end_m, 3),
             "count": r.count, "count_per_m": fmt(r.count_per_m, 2),
             "image_count_per_m": fmt(r.image_count_per_m, 2),
             "mean_width_mm": fmt(1000 * r.mean_width_m, 2)} for r in ranges]


def view_rows(frames: Sequence[FrameStalks]) -> list[dict[str, Any]]:
    """Rows of the per-detection table: every box of every frame (pixels, m, mm)."""
    rows = []
    for f in frames:
        for v in f.views:
            rows.append({"frame": f.index, "stamp_ns": f.stamp_ns,
                         "u0": f"{v.box[0]:.1f}", "v0": f"{v.box[1]:.1f}",
                         "u1": f"{v.box[2]:.1f}", "v1": f"{v.box[3]:.1f}", "score": f"{v.score:.3f}",
                         "status": v.status,
                         "width_mm": f"{1000 * v.width_m:.2f}" if v.status == "measured" else "",
                         "depth_m": f"{v.depth_m:.3f}" if np.isfinite(v.depth_m) else "",
                         "x_m": f"{v.position[0]:.4f}" if np.isfinite(v.position[0]) else "",
                         "y_m": f"{v.position[1]:.4f}" if np.isfinite(v.position[1]) else ""})
    return rows


#: Columns of views.csv, stalks.csv and ranges.csv (``agrivision stalks measure``).
VIEW_COLUMNS = ("frame", "stamp_ns", "u0", "v0", "u1", "v1", "score", "status", "width_mm", "depth_m",
                "x_m", "y_m")
STALK_COLUMNS = ("range", "stalk_id", "x_m", "y_m", "width_12in_mm", "views", "views_measured", "confidence")
RANGE_COLUMNS = ("range", "x_start_m", "x_end_m", "count", "count_per_m", "image_count_per_m", "mean_width_mm")

__all__ = ["STEREO_ROLES", "SnipMasker", "ImageMasker", "StalkRunner", "view_rows", "stalk_rows", "range_rows",
           "VIEW_COLUMNS", "STALK_COLUMNS", "RANGE_COLUMNS", "source_is_bag"]
