"""The guidance runner (Bakken et al. 2021 Sec. III-C): class masks in, heading deviation and
lateral offset per frame out, optionally smoothed over frames by :class:`RowKalmanFilter`.

Masks come from a frame source (a folder of PNG masks, or a bag with a mask topic); the camera
is the full-size calibration scaled to each mask's size. ``agrivision guide`` runs this runner.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

from agrivision.config import AgrivisionConfig
from agrivision.errors import AgrivisionError, ConfigError
from agrivision.geometry.camera import PinholeCamera
from agrivision.rowfollow.guidance import GuidanceEstimate, GuidanceEstimator, RowKalmanFilter
from agrivision.sources.frames import Frame, FrameSource, SkippedFrame, frame_source


@dataclass(frozen=True)
class FrameGuidance:
    """The guidance of one frame."""

    index: int
    stamp_ns: int
    name: str
    estimate: GuidanceEstimate


@dataclass
class GuidanceRunner:
    """Iterate :meth:`run` over frames with a ``mask`` image for :class:`FrameGuidance`.

    Args:
        config: mount and guidance sections are used.
        camera: the full-size camera; scaled to each mask's size.
        use_filter: smooth over frames with the constant-velocity Kalman filter.
        fps: frame rate assumed for the first filter step and for unstamped masks.
    """

    config: AgrivisionConfig
    camera: PinholeCamera | None = None
    use_filter: bool = False
    fps: float = 6.0
    skipped: list[SkippedFrame] = field(default_factory=list)

    roles: tuple[str, ...] = ("mask",)

    def source(self, path: str | os.PathLike[str]) -> FrameSource:
        """Masks of a folder (stamped ``index / fps``) or of the mask topic of a bag."""
        return frame_source(path, self.roles, self.config.topics, self.config.sync, fps=self.fps)

    def run(self, frames: Iterable[Frame]) -> Iterator[FrameGuidance]:
        """Guidance per frame; masks of the wrong type or values go to :attr:`skipped`."""
        if self.camera is None:
            raise ConfigError("guide: a camera is needed (--camera FILE or --camera-info-topic)")
        self.skipped = []
        estimators: dict[tuple[int, int], GuidanceEstimator] = {}
        kalman = RowKalmanFilter(self.config.guidance.filter) if self.use_filter else None
        previous_ns: int | None = None
        for frame in frames:
            try:
                mask = frame.image("mask")
                h, w = mask.shape[:2]
                if (w, h) not in estimators:
                    estimators[(w, h)] = GuidanceEstimator(self.camera.scaled(w, h),
                                                           self.config.mount.to_mount(), self.config.guidance)
                estimate = estimators[(w, h)].estimate(mask)
            except AgrivisionError as err:
                self.skipped.append(SkippedFrame(frame.index, frame.stamp_ns, frame.name,
                                                 " ".join(str(err).split())))
                continue
            if kalman is not None:
                dt = None if previous_ns is None else (frame.stamp_ns - previous_ns) * 1e-9
                estimate = kalman.update(estimate, dt if dt is not None and dt > 0 else 1.0 / self.fps)
                previous_ns = frame.stamp_ns
            yield FrameGuidance(frame.index, frame.stamp_ns, frame.name, estimate)


__all__ = ["FrameGuidance", "GuidanceRunner"]
