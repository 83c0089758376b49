"""The crop-line runner (Halmetschlager et al.): frames in, crop lines per frame out.

Per frame: the vegetation pipeline (NIRD / NIR / ExG / NDVI) on the frame's images, then RANSAC
line bundles and / or the cascaded particle filter, predicted with the odometry motion since
the last frame the filter saw. A frame the pipeline cannot use (a depth image without returns,
no ground plane) is listed in :attr:`CropLineRunner.skipped`; its motion is carried over to the
next frame, so the filter's prediction spans every frame it missed. Frames without plants give
"no rows" (RANSAC) or a coasted estimate (particle filter).

``agrivision rows detect`` and the Table 1 experiment both run this runner.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig, ParticleFilterConfig
from agrivision.croplines.particle import CascadedParticleFilter
from agrivision.croplines.ransac import detect_rows_ransac
from agrivision.croplines.vegetation import VegetationPipeline, VegetationResult
from agrivision.errors import AgrivisionError, CalibrationError, ConfigError
from agrivision.geometry import SE3
from agrivision.geometry.camera import PinholeCamera
from agrivision.sources.frames import Frame, FrameSource, SkippedFrame, frame_source

#: ``ransac``: line bundles per frame (Sec. 2.2); ``pf``: the cascaded particle filter with each
#: frame's RANSAC bundle as a proposal (ours); ``pf-paper``: the paper's filter alone (Sec. 2.3).
LineMethod = Literal["ransac", "pf", "pf-paper"]
LINE_METHODS: tuple[str, ...] = ("ransac", "pf", "pf-paper")
#: Image roles each vegetation method reads (NDVI takes the red band from the RGB image).
METHOD_ROLES: dict[str, tuple[str, ...]] = {"nird": ("nir", "depth"), "nir": ("nir",), "exg": ("rgb",),
                                            "ndvi": ("nir", "rgb")}


@dataclass(frozen=True)
class LineEstimate:
    """Rows ``x cos(theta) + y sin(theta) = r + k d`` on the ground grid by one method.

    ``found`` is False when RANSAC found no rows or the particle filter only coasted; the
    particle filter's coasted estimate is still given (NaN before it saw plants).
    """

    r: float
    theta: float
    d: float
    heading_deviation_rad: float
    lateral_offset_m: float
    found: bool
    ms: float

    @classmethod
    def none(cls, ms: float) -> LineEstimate:
        nan = math.nan
        return cls(nan, nan, nan, nan, nan, False, ms)


@dataclass
class FrameLines:
    """Crop lines of one frame: per method, with the segmentation and the motion used."""

    index: int
    stamp_ns: int
    name: str
    lines: dict[str, LineEstimate]
    segmentation: VegetationResult
    odometry_step: NDArray[np.float64] | None

    @property
    def line(self) -> LineEstimate:
        """The estimate of the first method."""
        return next(iter(self.lines.values()))


@dataclass
class CropLineRunner:
    """Iterate :meth:`run` over frames for :class:`FrameLines`.

    Args:
        config: vegetation, ransac, particle_filter and mount sections are used.
        methods: ``"ransac"`` and / or ``"pf"`` (both share one segmentation per frame).
    """

    config: AgrivisionConfig
    methods: tuple[str, ...] = ("pf",)
    skipped: list[SkippedFrame] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.methods or any(m not in LINE_METHODS for m in self.methods):
            raise ConfigError(f"method: expected one of {', '.join(LINE_METHODS)}, got "
                              f"{', '.join(self.methods) or 'none'}")

    @property
    def uses_depth(self) -> bool:
        """Whether the ground plane comes from the depth image (``vegetation.ground``)."""
        veg = self.config.vegetation
        return veg.ground == "depth" or (veg.ground == "auto" and veg.method == "nird")

    @property
    def roles(self) -> tuple[str, ...]:
        """Image roles the configured vegetation method needs (the first is the primary)."""
        roles = METHOD_ROLES[self.config.vegetation.method]
        return roles + ("depth",) if self.uses_depth and "depth" not in roles else roles

    def source(self, path: str | os.PathLike[str], camera: PinholeCamera | None = None) -> FrameSource:
        """The frame source this runner reads: the vegetation method's images, the CameraInfo
        of the first (or ``camera``), and wheel odometry for the particle filter."""
        primary = self.roles[0]
        return frame_source(path, self.roles, self.config.topics, self.config.sync,
                            cameras={primary: camera} if camera is not None else None,
                            camera_info_roles=(primary,),
                            odometry=any(m.startswith("pf") for m in self.methods))

    def run(self, frames: Iterable[Frame]) -> Iterator[FrameLines]:
        """Crop lines per usable frame; unusable frames go to :attr:`skipped`."""
        self.skipped = []
        vegetation = VegetationPipeline(self.config.vegetation)
        filters = {m: CascadedParticleFilter(self._filter_config(m), vegetation.grid)
                   for m in self.methods if m.startswith("pf")}
        carried: SE3 | None = None  # odometry since the last frame the filter saw
        for frame in frames:
            if frame.motion is not None:
                carried = frame.motion if carried is None else carried @ frame.motion
            try:
                seg = vegetation.run(**self._inputs(frame))
            except AgrivisionError as err:
                self.skipped.append(SkippedFrame(frame.index, frame.stamp_ns, frame.name,
                                                 " ".join(str(err).split())))
                continue
            step = None if carried is None else np.array([carried.translation[0], carried.translation[1],
                                                          carried.rpy[2]])
            carried = None
            lines: dict[str, LineEstimate] = {}
            # The frame's RANSAC bundle (and its ms), shared by 'ransac' and the proposal of 'pf'
            # (found for 'pf' only on the frames its filter draws from it: seeding, re-seeding).
            pf_wants = "pf" in filters and filters["pf"].wants_proposal
            pattern, ransac_ms = (self._ransac(seg.points, frame.index)
                                  if "ransac" in self.methods or pf_wants else (None, 0.0))
            for method in self.methods:
                if method == "ransac":
                    lines[method] = LineEstimate.none(ransac_ms) if pattern is None else LineEstimate(
                        pattern.r, pattern.theta, pattern.d, pattern.heading_deviation_rad,
                        pattern.lateral_offset_m, True, ransac_ms)
                    continue
                proposal = None
                if method == "pf" and pf_wants and pattern is not None:
                    proposal = (pattern.r, pattern.theta, pattern.d)
                t0 = time.perf_counter()
                est = filters[method].update(seg.binary, seg.seen, step, proposal)
                lines[method] = LineEstimate(est.r, est.theta, est.d, est.heading_deviation_rad,
                                             est.lateral_offset_m, est.valid and not est.coasted,
                                             (ransac_ms if method == "pf" and pf_wants else 0.0)
                                             + 1000 * (time.perf_counter() - t0))
            yield FrameLines(frame.index, frame.stamp_ns, frame.name, lines, seg, step)

    def _filter_config(self, method: str) -> ParticleFilterConfig:
        """The configured filter for ``pf``; for ``pf-paper`` the same without our additions to the
        paper's filter (the spacing prior, the repeated updates of unlocked frames; RANSAC proposals
        are not given to it)."""
        cfg = self.config.particle_filter
        if method == "pf-paper":
            return cfg.model_copy(update={"spacing_prior_m": None, "unlocked_extra_updates": 0})
        return cfg

    def _ransac(self, points: NDArray[np.float64], index: int) -> tuple[Any, float]:
        t0 = time.perf_counter()
        found = detect_rows_ransac(points, self.config.ransac, rng=self.config.vegetation.seed + index)
        return found, 1000 * (time.perf_counter() - t0)

    def _inputs(self, frame: Frame) -> dict[str, Any]:
        primary = self.roles[0]
        camera = frame.camera(primary)
        if camera is None:
            raise CalibrationError(f"no camera model for the {primary} images (a CameraInfo topic or a "
                                   "calibration file)")
        inputs: dict[str, Any] = {"camera": camera}
        for role in self.roles:
            inputs[role] = frame.image(role)
        if not self.uses_depth:  # the configured mount over flat ground
            inputs["ground_from_optical"] = self.config.mount.to_mount().base_from_optical
        return inputs


__all__ = ["CropLineRunner", "FrameLines", "LineEstimate", "LINE_METHODS", "METHOD_ROLES", "LineMethod"]
