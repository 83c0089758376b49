"""Configuration: one pydantic model per stage, nested in :class:`AgrivisionConfig`.

Defaults come from the papers (the section is named beside each) or from the public robot
data in ``../shared/datasets`` where the paper leaves a value open. Units are SI with the
unit in the field name; angles that people type are in degrees (``*_deg``) and converted to
radians by the code that uses them. Unknown keys are errors, so a typo in a YAML file is
reported instead of silently ignored.

``agrivision config dump`` writes these defaults; every run writes its resolved config
beside its outputs (:func:`write_resolved_config`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from agrivision.classes import CROP, CROP_ROW_CLASSES, GREENHOUSE_CLASSES
from agrivision.errors import ConfigError
from agrivision.io.atomic import write_text_atomic


class StageConfig(BaseModel):
    """Base of all stage configs: immutable, no unknown keys, finite numbers only, and no
    booleans where numbers are expected (YAML's ``yes`` would otherwise pass as 1.0)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        annotation = cls.model_fields[info.field_name].annotation if info.field_name else None
        if _holds_bool(value) and annotation is not None and _numeric(annotation):
            raise ValueError("expected a number, got a boolean")
        return value


def _holds_bool(value: Any) -> bool:
    if isinstance(value, list | tuple):
        return any(isinstance(v, bool) for v in value)
    return isinstance(value, bool)


def _numeric(annotation: Any) -> bool:
    """Whether a field type is a number (or an optional number, or a tuple of numbers) and not
    a boolean."""
    import typing

    if annotation is bool:
        return False
    if annotation in (int, float):
        return True
    args = [a for a in typing.get_args(annotation) if a is not type(None) and a is not Ellipsis]
    return bool(args) and all(_numeric(a) for a in args)


class MountConfig(StageConfig):
    """Camera pose on the robot base (REP 103 base frame).

    Defaults: the Thorvald strawberry robot of seed 1 (autolabel SOURCE.md: 0.96 m high,
    3.3 cm right of the centre line); seed 1 Sec. IV-A gives the 22.5 deg downward tilt (the
    autolabel demo uses 22.15 deg for the recorded frames).
    """

    height_m: float = Field(0.96, gt=0.0, description="camera height above the base origin")
    forward_m: float = Field(0.0, description="camera position ahead of the base origin")
    lateral_m: float = Field(-0.033, description="camera position left (+) of the base origin")
    tilt_down_deg: float = Field(22.5, ge=-90.0, le=90.0, description="pitch below horizontal")
    roll_deg: float = Field(0.0, ge=-90.0, le=90.0)
    yaw_deg: float = Field(0.0, ge=-180.0, le=180.0)

    def to_mount(self) -> Any:
        """The :class:`agrivision.geometry.Mount` this config describes."""
        from agrivision.geometry import Mount

        return Mount(xyz=(self.forward_m, self.lateral_m, self.height_m),
                     roll=math.radians(self.roll_deg), pitch=math.radians(self.tilt_down_deg),
                     yaw=math.radians(self.yaw_deg))


class CameraConfig(StageConfig):
    """Image size and frame rate of the row camera (seed 1 Sec. IV-A: 640x480 at 6 fps).

    ``calibration`` (a camera_info YAML or OpenCV XML) overrides the field of view.
    """

    width_px: int = Field(640, gt=0)
    height_px: int = Field(480, gt=0)
    vertical_fov_deg: float = Field(42.787, gt=0.0, lt=180.0,
                                    description="autolabel realsense_model.xml: 0.7468 rad")
    fps: float = Field(6.0, gt=0.0)
    calibration: Path | None = None


class GnssConfig(StageConfig):
    """Dual-antenna RTK GNSS (seed 1 Sec. IV-A: 10 Hz, 1.5 cm horizontal, 3 cm vertical,
    0.3 deg heading)."""

    rate_hz: float = Field(10.0, gt=0.0)
    horizontal_sigma_m: float = Field(0.015, ge=0.0)
    vertical_sigma_m: float = Field(0.03, ge=0.0)
    heading_sigma_deg: float = Field(0.3, ge=0.0)
    lever_arm_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="primary antenna position in the base frame (robot-specific)"
    )
    antenna_yaw_deg: float = Field(
        0.0, description="baseline direction primary->secondary in the base frame (CCW from x)"
    )
    smoothing_window_s: float = Field(
        0.0, ge=0.0, description="local linear smoothing of fixes and headings for label poses "
        "(0 = raw fixes as seed 1; ours)"
    )
    fusion: Literal["none", "kalman", "rts"] = Field(
        "none", description="fuse fixes, heading and wheel odometry: 'kalman' forward filter (online), "
        "'rts' Rauch-Tung-Striebel smoother (offline labelling); 'none' = raw or smoothed fixes (ours)")
    fusion_accel_sigma: float = Field(0.5, gt=0.0, description="fusion: white acceleration of the "
                                      "constant-velocity model (m/s^2)")
    fusion_yaw_accel_sigma: float = Field(0.5, gt=0.0, description="fusion: white angular acceleration "
                                          "of the heading model (rad/s^2)")
    odometry_speed_sigma: float = Field(0.01, gt=0.0, description="fusion: wheel-odometry velocity noise "
                                        "(m/s)")
    odometry_yaw_rate_sigma_deg: float = Field(1.0, gt=0.0, description="fusion: wheel-odometry yaw-rate "
                                               "noise (deg/s)")
    outlier_gate: float = Field(16.3, gt=0.0, description="fusion: squared Mahalanobis distance of an "
                                "innovation beyond which a fix / heading is rejected (chi2 3 dof 99.9 %)")


class SyncConfig(StageConfig):
    """The frame source's one matching rule (:mod:`agrivision.sources.frames`): poses, odometry and
    attitude are interpolated (linear / slerp, never extrapolated) across gaps up to ``max_gap_s``;
    images of other roles (depth, NIR, the stereo partner) are the nearest within
    ``max_image_offset_s``."""

    max_gap_s: float = Field(0.5, gt=0.0, description="largest pose gap bridged by interpolation")
    max_image_offset_s: float = Field(
        0.02, ge=0.0, description="largest stamp offset of a partner image (s; ours: below half a frame "
                                  "at 30 fps)")


class TopicsConfig(StageConfig):
    """Bag topics by role (defaults: the simulator's, RealSense / ROS names)."""

    rgb: str = Field("/camera/color/image_raw", description="colour image")
    nir: str = Field("/camera/nir/image_raw", description="near-infrared image")
    depth: str = Field("/camera/depth/image_raw", description="depth (32FC1 m / 16UC1 mm / compressedDepth)")
    right: str = Field("/camera/right/image_raw", description="right image of a stereo pair")
    mask: str = Field("/labels/mask", description="class masks (mono8)")
    camera_info: str = Field("/camera/color/camera_info", description="CameraInfo of the colour camera")
    right_camera_info: str = Field("/camera/right/camera_info",
                                   description="CameraInfo of the right stereo camera (baseline in P)")
    odometry: str = Field("/odom", description="wheel odometry (Odometry)")
    pose: str | None = Field(None, description="a robot pose topic (Odometry / PoseStamped), if any")
    gnss: str = Field("/gnss/fix", description="NavSatFix of the primary antenna")
    heading: str = Field("/gnss/heading", description="dual-antenna heading (Imu orientation)")
    imu: str = Field("/imu/data", description="IMU with world orientation (roll / pitch)")


class FieldModelConfig(StageConfig):
    """Virtual field model of seed 1 Sec. III-A (values of Sec. IV / autolabel SOURCE.md)."""

    lane_spacing_m: float = Field(1.25, gt=0.0, description="crop-row centre to centre, w")
    crop_width_m: float = Field(0.60, gt=0.0, description="crop-row width w_c (0.48 duty cycle)")
    extent_m: float = Field(5.0, gt=0.0, description="model length ahead of the robot, e")
    fit_window_m: float = Field(6.0, gt=0.0,
                                description="centre-line length used for the local linear fit "
                                "(not given in seed 1; ours)")
    fit_neighbour_rows: int = Field(0, ge=0, le=10, description="rows on each side whose survey points "
                                    "join the local fit (parallel rows at the row map's spacing; ours, "
                                    "0 = the nearest row alone as seed 1)")
    ground: Literal["plane", "survey"] = Field(
        "plane", description="where labels are laid: 'plane' through the robot (seed 1), 'survey' the "
        "ground interpolated from the row survey's heights (ours; the plane where it has none)")
    crop_rows: int = Field(3, ge=1, description="crop rows labelled (the 3 middle rows)")
    lanes: int = Field(2, ge=0, description="lanes labelled (the 2 middle lanes)")


FitMethod = Literal["huber", "ransac", "theil-sen", "lstsq"]


class RowFilterConfig(StageConfig):
    """Constant-velocity Kalman filter over (lateral offset, heading deviation); our choice.

    Each quantity is a [value, rate] state driven by white-noise acceleration: with spectral
    density ``q = sigma_a^2`` the process noise over ``dt`` is
    ``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``. Off by default: seed 1 reports per-frame estimates.

    Defaults (our choice): on a 6 fps sequence with 2 cm / 1 deg measurement noise they halve
    the noise variance (x0.47 offset, x0.42 heading) and lag a 0.15 m, 8 s-period slalom by
    about 5 mm / 0.4 deg; larger ``*_accel_noise_*`` follow faster and smooth less.
    """

    enabled: bool = Field(False, description="apply the filter (the caller builds RowKalmanFilter)")
    offset_accel_noise_m_s2: float = Field(
        0.1, gt=0.0, description="sigma_a of the lateral offset (m/s^2 per sqrt(Hz))")
    heading_accel_noise_deg_s2: float = Field(
        5.0, gt=0.0, description="sigma_a of the heading deviation (deg/s^2 per sqrt(Hz))")
    offset_measurement_std_m: float = Field(0.02, gt=0.0, description="per-frame offset noise")
    heading_measurement_std_deg: float = Field(1.0, gt=0.0, description="per-frame heading noise")
    initial_offset_rate_std_m_s: float = Field(0.5, gt=0.0, description="prior std of d(offset)/dt")
    initial_heading_rate_std_deg_s: float = Field(30.0, gt=0.0,
                                                  description="prior std of d(heading)/dt")
    max_coast_s: float = Field(1.0, ge=0.0,
                               description="predict without measurements at most this long, then reset")


class GuidanceConfig(StageConfig):
    """Parameters of :func:`agrivision.rowfollow.guidance.estimate_guidance` (seed 1 Sec. III-C;
    the paper gives no values, so every default is our choice, checked on simulated masks at
    640x480 and 176x320)."""

    crop_class: int = Field(CROP, ge=0, description="class id of crop pixels in the mask")
    num_classes: int = Field(len(CROP_ROW_CLASSES), ge=1,
                             description="valid mask values are 0 .. num_classes-1")
    window_rows_fraction: float = Field(
        0.25, gt=0.0, le=1.0, description="bottom fraction of image rows in the active-row window")
    window_cols_fraction: float = Field(
        0.30, gt=0.0, le=1.0, description="central fraction of image columns in the active-row window")
    connectivity: Literal[4, 8] = Field(
        4, description="pixel connectivity of crop components (4 keeps rows that touch diagonally "
                       "near the horizon apart)")
    min_blob_fraction: float = Field(
        0.002, ge=0.0, lt=1.0, description="crop components smaller than this fraction of the image "
                                           "are ignored")
    active_row: Literal["component", "tracked"] = Field(
        "component", description="'component': the whole connected crop blob over the bottom-centre window "
        "(the paper); 'tracked': its run followed row by row from the bottom up, each run the crop "
        "run overlapping the one below, stopping where it widens (the lanes beside it end: the row "
        "merges with others, as a CNN's masks do near the horizon; ours)")
    track_max_widening: float = Field(
        0.5, gt=0.0, description="'tracked': stop where a run is wider than (1 + this) times the median "
                                 "of the last runs (+ 2 px)")
    max_heading_deviation_deg: float | None = Field(
        None, gt=0.0, description="reject estimates turned further from the robot's heading (a wrong "
                                  "row); None: no check")
    max_lateral_offset_m: float | None = Field(
        None, gt=0.0, description="reject estimates further off the row (another row; e.g. half the "
                                  "lane spacing); None: no check")
    min_run_px: int = Field(2, ge=1, description="skip image rows whose blob run is shorter (px)")
    skip_border_rows: bool = Field(
        True, description="skip image rows where the blob touches the left / right image border")
    min_row_fill: float = Field(
        0.0, ge=0.0, le=1.0, description="skip rows where the blob fills less than this fraction of "
                                         "the run between its leftmost and rightmost pixel")
    midline_space: Literal["ground", "image"] = Field(
        "ground", description="'ground': midline point = mean of the ground points of a row's run "
                              "ends (exact with roll); 'image': project the image midpoint (the "
                              "paper's wording; biased by ~0.5 cm per 3 deg of roll)")
    max_range_m: float | None = Field(
        12.0, gt=0.0, description="drop midline pixels whose camera ray to the ground is longer (m); "
                                  "far pixels carry decimetres of quantisation error")
    base_height_m: float = Field(0.0, description="base origin above the ground plane (m)")
    plane_height_m: float = Field(
        0.0, description="height above the ground of the plane the mask's crop edges lie in (m): 0 "
                         "for footprint masks (seed 1's labels); a segmenter of visible leaves sees "
                         "the canopy edge higher up, and projecting it onto the ground scales "
                         "lateral offsets by camera height / (camera height - plane height)")
    min_points: int = Field(10, ge=2, description="fewer valid midline points: no estimate")
    min_span_m: float = Field(0.5, ge=0.0,
                              description="midline points must span this far along the row (m)")
    fit_method: FitMethod = Field("huber", description="robust line fit in the ground frame")
    row_model: Literal["line", "parabola"] = Field(
        "line", description="'line': heading and offset of the straight fit (the paper); 'parabola': "
                            "a robust quadratic in the fitted line's frame, read at the base origin "
                            "(no chord bias on curved rows; also gives the curvature)")
    huber_delta_m: float = Field(0.03, gt=0.0, description="Huber loss: quadratic up to this residual")
    huber_max_iterations: int = Field(30, ge=1)
    huber_tolerance: float = Field(1e-7, gt=0.0, description="stop when r (m) and theta (rad) move less")
    inlier_threshold_m: float = Field(
        0.05, gt=0.0, description="RANSAC inlier distance; also the inlier_ratio threshold of every fit")
    ransac_iterations: int = Field(200, ge=1)
    ransac_seed: int = Field(0, description="seed of RANSAC's sampling (same seed, same result)")
    min_inlier_ratio: float = Field(0.5, ge=0.0, le=1.0,
                                    description="fewer inliers than this fraction: no estimate")
    filter: RowFilterConfig = Field(default_factory=RowFilterConfig)



class ControlConfig(StageConfig):
    """Gains and limits of the row-following steering law (:mod:`agrivision.rowfollow.control`;
    all values ours; Bakken et al. drive at 0.5 m/s, Sec. IV-A)."""

    speed_mps: float = Field(0.5, gt=0.0, description="forward speed v (seed 1: 0.5 m/s)")
    heading_gain_per_s: float = Field(1.5, gt=0.0, description="k_psi: yaw rate per rad of delta")
    cross_track_gain_per_s: float = Field(0.5, ge=0.0, description="k_e: Stanley cross-track gain")
    softening_speed_mps: float = Field(0.1, ge=0.0, description="v_soft: keeps the cross-track "
                                                                "term finite at low speed")
    max_yaw_rate_rad_s: float = Field(0.5, gt=0.0, description="|omega| saturation")
    on_lost: Literal["hold", "straight"] = Field(
        "hold", description="without a usable estimate: hold the last command or go straight")
    max_hold_frames: int = Field(6, ge=0, description="SteeringController: lost frames in a row "
                                                      "that hold the last command (1 s at 6 fps); "
                                                      "then straight")



#: Halmetschlager et al. vegetation stages (agrivision.croplines.vegetation).
VegetationMethod = Literal["nird", "nir", "exg", "ndvi"]
VegetationReduce = Literal["max", "mean"]
VegetationThreshold = Literal["adaptive", "otsu", "li"]
#: Robust min-max normalisation: the percentiles of the valid pixels mapped to 0 and 1, and the
#: smallest range (input units, NIR in [0, 1]) stretched to [0, 1], so that an image with less
#: contrast (bare soil) is not inflated into "vegetation".
LOW_PERCENTILE, HIGH_PERCENTILE = 1.0, 99.0
MIN_CONTRAST = 0.1


class VegetationConfig(StageConfig):
    """Parameters of :class:`agrivision.croplines.vegetation.VegetationPipeline` (Halmetschlager et
    al. 2014 Sec. 2.1 / 2.2). The paper gives no values; every default is our choice, checked on
    the simulated fields of its Table 1 (camera 0.8 m high, 45 deg down)."""

    method: VegetationMethod = Field(
        "nird", description="pixel values: 'nird' (NIR x height), 'nir', 'exg', 'ndvi'")
    ground: Literal["auto", "depth", "mount"] = Field(
        "auto", description="the ground plane the grid lies on: 'depth' (the RANSAC plane of the depth "
                            "image), 'mount' (the configured mount over flat ground, no depth needed), "
                            "'auto': depth for nird (which needs it for the height), else the mount")
    low_percentile: float = Field(LOW_PERCENTILE, ge=0.0, le=100.0,
                                  description="robust min-max: value mapped to 0")
    high_percentile: float = Field(HIGH_PERCENTILE, ge=0.0, le=100.0,
                                   description="robust min-max: value mapped to 1")
    min_contrast: float = Field(MIN_CONTRAST, gt=0.0,
                                description="robust min-max never stretches a smaller range "
                                            "(index units; NIR scaled to [0, 1])")
    plane_threshold_m: float = Field(0.02, gt=0.0, description="RANSAC ground-plane inlier distance")
    plane_iterations: int = Field(200, ge=1, description="RANSAC ground-plane hypotheses")
    plane_max_points: int = Field(5000, ge=3, description="points that score each RANSAC hypothesis, and "
                                                          "that a tracked plane is refitted to (evenly spread)")
    plane_min_inlier_ratio: float = Field(0.2, ge=0.0, le=1.0,
                                          description="smaller share of ground points: no plane")
    plane_stride: int = Field(
        4, ge=1, description="fit the ground plane to every n-th pixel's point in each direction (ours; "
                             "1: all 307k points of a 640x480 frame, as the paper)")
    pixel_stride: int = Field(
        2, ge=1, description="segment every n-th pixel in each direction (ours, for speed: 2 keeps a "
                             "quarter of a 640x480 frame, about 4 mm on the near ground and 1 cm across "
                             "at the grid's far end; 1: every pixel, as the paper)")
    plane_hold_deg: float = Field(
        0.05, ge=0.0, description="tracking: a refined plane within this angle and plane_hold_m of the "
                                  "tracked one is not adopted, so the per-pixel ground table is reused")
    plane_hold_m: float = Field(0.001, ge=0.0, description="tracking: offset tolerance of plane_hold_deg")
    plane_tracking: bool = Field(
        True, description="keep the last frame's ground plane while it still holds the ground (ours; "
                          "False: a fresh RANSAC fit every frame, as the paper)")
    plane_track_ratio: float = Field(
        0.9, gt=0.0, le=1.0, description="tracking: refit (RANSAC) when the tracked plane's inlier share "
                                         "falls below this fraction of its share at the last fit")
    height_scale_m: float = Field(0.10, gt=0.0,
                                  description="NIRD: plants taller than this count fully")
    grid_x_min_m: float = Field(0.3, description="grid: nearest forward distance from the camera foot")
    grid_x_max_m: float = Field(2.5, description="grid: farthest forward distance")
    grid_y_min_m: float = Field(-1.0, description="grid: rightmost lateral position (left > 0)")
    grid_y_max_m: float = Field(1.0, description="grid: leftmost lateral position")
    grid_cell_m: float = Field(0.01, gt=0.0, description="grid: metres per cell (1 cm)")
    reduce: VegetationReduce = Field("max", description="cell value from its pixels: 'max' or 'mean'")
    fill_radius_cells: int = Field(1, ge=0, description="fill unseen cells from neighbours this close")
    threshold: VegetationThreshold = Field("adaptive", description="binarisation: 'adaptive' or 'otsu'")
    block_size_m: float = Field(0.25, gt=0.0, description="adaptive threshold neighbourhood (m)")
    threshold_offset: float = Field(0.05, description="adaptive: margin above the local mean")
    close_radius_cells: int = Field(3, ge=0, description="close gaps between leaf fragments up to "
                                                        "twice this many cells before thinning")
    skeleton: bool = Field(True, description="thin the binary grid (False: every vegetation cell)")
    seed: int = Field(0, description="RANSAC sampling seed (same seed, same result)")

    @model_validator(mode="after")
    def _ranges(self) -> VegetationConfig:
        if self.low_percentile >= self.high_percentile:
            raise ValueError("low_percentile must be below high_percentile")
        if self.method == "nird" and self.ground == "mount":
            raise ValueError("ground: method 'nird' needs the depth image (ground 'depth' or 'auto')")
        if self.grid_x_max_m <= self.grid_x_min_m or self.grid_y_max_m <= self.grid_y_min_m:
            raise ValueError("grid: expected grid_x_max_m > grid_x_min_m and grid_y_max_m > grid_y_min_m")
        return self


class RansacConfig(StageConfig):
    """Parameters of :func:`agrivision.croplines.ransac.detect_rows_ransac` (Halmetschlager et al.
    2014 Sec. 2.2 gives no values; all ours, for skeleton points of a 1 cm ground grid with rows
    0.2 .. 1.5 m apart)."""

    threshold_m: float = Field(0.03, gt=0.0, description="RANSAC inlier distance (m)")
    iterations: int = Field(200, ge=1, description="point pairs tried per line")
    min_inliers: int = Field(20, ge=2, description="a line needs this many inliers")
    max_lines: int = Field(12, ge=1, description="at most this many lines are searched")
    max_points: int | None = Field(
        400, ge=2, description="score each line's hypotheses on at most this many random skeleton points "
                               "(ours, for speed: a 640x480 frame has about 1700; None: all)")
    angle_tol_deg: float = Field(3.0, gt=0.0, lt=90.0,
                                 description="lines of a bundle differ by at most this orientation")
    max_offset_m: float | None = Field(
        None, gt=0.0, description="lines of a bundle lie at most this far from its seed line "
                                  "(None: no limit)")
    merge_r_tol_m: float = Field(
        0.2, gt=0.0, description="lines of a bundle closer than this are one row (m): the skeleton of a "
                                 "16 cm wide row carries several parallel lines a few cm apart; 0.2 = "
                                 "the particle filter's eps_max_m, the smallest row spacing it allows")
    min_line_fraction: float = Field(
        0.25, ge=0.0, le=1.0, description="lines with fewer inliers than this fraction of the "
                                          "bundle's strongest line are dropped before d is estimated")


class ParticleFilterConfig(StageConfig):
    """Parameters of :class:`agrivision.croplines.particle.CascadedParticleFilter` (Halmetschlager et
    al. 2014 Sec. 2.3 gives only ``eps_max = 0.15 .. 0.25`` m; all other defaults are ours)."""

    particles_line: int = Field(300, ge=10, description="particles of filter 1 (r, theta)")
    particles_spacing: int = Field(300, ge=10, description="particles of filter 2 (d)")
    eps_max_m: float = Field(0.2, gt=0.0, description="row spacing constraint d > eps_max (paper "
                                                      "0.15 .. 0.25 m)")
    d_max_m: float = Field(1.5, gt=0.0, description="largest row spacing considered (m)")
    r_init_halfwidth_m: float = Field(1.0, gt=0.0,
                                      description="initial r uniform in [-w, w] (m)")
    theta_init_halfwidth_deg: float = Field(
        30.0, gt=0.0, le=45.0, description="initial theta uniform in 90 deg +- this (rows along x)")
    r_noise_m: float = Field(0.01, ge=0.0, description="prediction noise of r per update (1 sigma)")
    theta_noise_deg: float = Field(1.0, ge=0.0,
                                   description="prediction noise of theta per update (1 sigma)")
    d_noise_m: float = Field(0.005, ge=0.0, description="prediction noise of d per update (1 sigma)")
    spacing_half_lines: int = Field(2, ge=1, description="filter 2: K0 before d is known (then K0 = "
                                                          "the lines of d_hat that fit)")
    max_spacing_half_lines: int = Field(8, ge=1, description="upper bound of filter 2's K0")
    spacing_prior_m: float | None = Field(
        None, gt=0.0, description="filter 2 (ours): the nominal row spacing from the row map or the drill "
                                  "(m); d is drawn around it and its weights are multiplied by a Gaussian "
                                  "prior, so a missing row cannot make twice the spacing win (None: no prior)")
    spacing_prior_std_fraction: float = Field(
        0.1, gt=0.0, description="spread (1 sigma) of the spacing prior as a fraction of spacing_prior_m")
    reference_fraction: float = Field(
        0.9, gt=0.0, le=1.0, description="filter 2's reference row: filter 1's estimate when it scores "
                                         "at least this fraction of the best particle's w1 (else the "
                                         "best particle); rows of d_hat steps scoring this fraction of "
                                         "the best count as rows")
    spacing_lock_ratio: float = Field(
        0.05, gt=0.0, description="filter 1 uses filter 2's d once its spread d_std / d is below this "
                                  "(until then: single lines)")
    max_pattern_lines: int = Field(40, ge=1, description="filter 1 pattern: at most this many lines")
    line_width_m: float = Field(
        0.05, ge=0.0, description="plant / soil cells are counted in a strip this wide (along y) "
                                  "around each pattern line (0: the line's cells only)")
    min_counted_fraction: float = Field(
        0.25, ge=0.0, le=1.0, description="filter 1 hypotheses with fewer counted (plant + soil) "
                                          "cells than this fraction of one full-length line get w1 = 0")
    row_stride: int = Field(2, ge=1, description="sample the pattern lines on every n-th grid row (2: every "
                                                 "2 cm along the rows, about 2.5x faster than 1; Table 1 "
                                                 "traces of three fields moved by at most 1 frame in 60)")
    mode_gate_r_m: float = Field(0.1, gt=0.0, description="filter 1 estimate without d: particles "
                                                         "within this of the best (m)")
    mode_gate_d_fraction: float = Field(0.15, gt=0.0, lt=1.0,
                                        description="filter 2 estimate: particles within this "
                                                    "fraction of the best d")
    reseed_fraction: float = Field(0.05, ge=0.0, le=1.0,
                                   description="particles re-drawn every update (deprivation guard)")
    reseed_fraction_low_ess: float = Field(0.2, ge=0.0, le=1.0,
                                           description="re-drawn fraction when the ESS is low")
    low_ess_ratio: float = Field(0.1, ge=0.0, le=1.0,
                                 description="ESS below this fraction of the particles is low")
    proposal_fraction: float = Field(
        0.5, ge=0.0, le=1.0, description="share of each filter's particles drawn around the frame's RANSAC "
                                         "line bundle when one is given (ours, method 'pf'; 'pf-paper' gives "
                                         "none)")
    unlocked_extra_updates: int = Field(
        5, ge=0, description="while d is not locked, weigh the same frame again up to this many times "
                             "(ours: the filter converges on the first frames of a drive; 0: one update "
                             "per frame, as the paper)")
    proposal_while_locked: bool = Field(
        False, description="draw around RANSAC bundles on every frame (True) or, as by default, only until "
                           "the pattern is locked (d known and tight) and again whenever the track is being "
                           "lost (low effective sample size): RANSAC seeds and re-seeds the filter, and "
                           "a wrong bundle through stray plants cannot turn a held track")
    proposal_r_std_m: float = Field(
        0.03, ge=0.0, description="spread of r around a RANSAC proposal (1 sigma; wide enough to cover a "
                                  "bundle's typical error of a few cm, the weights then pick)")
    proposal_theta_std_deg: float = Field(1.0, ge=0.0,
                                          description="spread of theta around a RANSAC proposal (1 sigma)")
    proposal_d_std_m: float = Field(0.005, ge=0.0, description="spread of d around a RANSAC proposal (1 sigma)")
    seed: int = Field(0, description="random seed (same seed, same estimates)")

    @model_validator(mode="after")
    def _check_spacing_range(self) -> ParticleFilterConfig:
        if not self.d_max_m > self.eps_max_m:
            raise ValueError(f"d_max_m ({self.d_max_m}) must exceed eps_max_m ({self.eps_max_m})")
        return self


#: Seed 1 segmentation networks (built by agrivision.learn.models.build_model) and classes.
SEGMENTATION_MODELS: tuple[str, ...] = ("segnet-resnet50", "lraspp-mobilenetv3", "tiny-unet")
#: Learning rates when ``TrainConfig.lr`` is None (torch's / Keras's defaults).
DEFAULT_LEARNING_RATE: dict[str, float] = {"adadelta": 1.0, "adam": 1e-3}


class TrainConfig(StageConfig):
    """Training setup of :func:`agrivision.learn.train.train`; defaults follow seed 1 Sec. III-B
    where it speaks.

    Paper: ResNet50-SegNet, input 360x640, output 176x320, 3 classes, cross-entropy ignoring
    class 0, Adadelta, early stopping on the lowest validation loss. Our choices where it is
    silent: epochs, batch size, patience, seed, augmentation on.
    """

    model: str = Field("segnet-resnet50", description=f"one of {', '.join(SEGMENTATION_MODELS)}")
    num_classes: int = Field(len(CROP_ROW_CLASSES), ge=2, description="classes (seed 1: 3)")
    input_size: tuple[int, int] = Field((360, 640), description="model input (H, W) (paper)")
    output_size: tuple[int, int] = Field((176, 320), description="model output (H, W) (paper)")
    optimizer: Literal["adadelta", "adam"] = Field("adadelta", description="paper: adadelta")
    lr: float | None = Field(None, gt=0.0, description="None: 1.0 (adadelta) / 1e-3 (adam)")
    weight_decay: float = Field(0.0, ge=0.0, description="our choice: none")
    epochs: int = Field(30, ge=1, description="maximum epochs (our choice)")
    batch_size: int = Field(4, ge=1, description="our choice")
    patience: int = Field(5, ge=1, description="epochs without a lower val loss before stopping"
                                               " (our choice)")
    seed: int = Field(0, description="seed for init, shuffling and augmentation")
    pretrained: bool = Field(False, description="ImageNet backbone weights (needs a download)")
    augmentation: Literal["basic", "strong"] = Field(
        "basic", description="training augmentation (our choice): basic = colour jitter (+-0.2) and "
                             "horizontal flips; strong (sim-to-real) = flips, scale-crop (zoom "
                             "1-1.35), rotation (+-4 deg), colour jitter (+-0.35), white balance, "
                             "gamma, small hue shift, blur, noise, JPEG re-encoding, soft shadows")
    class_names: tuple[str, ...] | None = Field(
        None, description="name of each class id (length num_classes); None: the crop-row classes "
                          "(background, crop, lane)")
    image_size: tuple[int, int] | None = Field(
        None, description="(H, W) of the camera images trained on (they are resized to input_size); "
                          "segmenting other sizes is refused unless asked to resample. None: any")

    @field_validator("model")
    @classmethod
    def _known_model(cls, value: str) -> str:
        if value not in SEGMENTATION_MODELS:
            raise ValueError(f"unknown model {value!r}; choose one of {', '.join(SEGMENTATION_MODELS)}")
        return value

    @field_validator("input_size", "output_size", "image_size")
    @classmethod
    def _positive_size(cls, value: tuple[int, int] | None) -> tuple[int, int] | None:
        if value is not None and min(value) < 1:
            raise ValueError(f"expected (H, W) >= 1, got {value}")
        return value

    @model_validator(mode="after")
    def _one_name_per_class(self) -> TrainConfig:
        if self.class_names is not None and len(self.class_names) != self.num_classes:
            raise ValueError(f"class_names: expected {self.num_classes} names (num_classes), "
                             f"got {len(self.class_names)}")
        return self

    @property
    def learning_rate(self) -> float:
        """``lr``, or the optimizer's default when ``lr`` is None."""
        return self.lr if self.lr is not None else DEFAULT_LEARNING_RATE[self.optimizer]


class StereoConfig(StageConfig):
    """OpenCV semi-global block matching (:func:`agrivision.stalks.stereo.disparity_sgbm`; Baweja et al. 2017
    Sec. 3.1 uses OpenCV's SGBM and gives no parameters: these are ours / OpenCV's advice)."""

    min_disparity_px: int = Field(0, description="smallest disparity searched (px)")
    num_disparities: int = Field(128, ge=16, description="disparity search range (px, a multiple of 16)")
    block_size: int = Field(5, ge=1, description="matched block side (px, odd)")
    p1_per_pixel: int = Field(8, ge=0, description="P1 = this x channels x block_size^2 (OpenCV's advice)")
    p2_per_pixel: int = Field(32, ge=0, description="P2 = this x channels x block_size^2 (> P1)")
    uniqueness_ratio: int = Field(10, ge=0, le=100, description="best cost must beat the second by this %")
    speckle_window_size: int = Field(100, ge=0, description="speckle filter region (px; 0 = off)")
    speckle_range_px: int = Field(2, ge=0, description="disparity variation within a speckle region (px)")
    disp12_max_diff_px: int = Field(1, description="left-right check tolerance (px; < 0 = off)")
    mode: Literal["sgbm", "hh", "sgbm_3way"] = Field("sgbm_3way", description="OpenCV StereoSGBM mode")

    @field_validator("num_disparities")
    @classmethod
    def _multiple_of_16(cls, value: int) -> int:
        if value % 16:
            raise ValueError(f"expected a multiple of 16, got {value}")
        return value

    @field_validator("block_size")
    @classmethod
    def _odd(cls, value: int) -> int:
        if value % 2 == 0:
            raise ValueError(f"expected an odd block size, got {value}")
        return value

    @model_validator(mode="after")
    def _p2_above_p1(self) -> StereoConfig:
        if self.p2_per_pixel <= self.p1_per_pixel:
            raise ValueError(f"p2_per_pixel ({self.p2_per_pixel}) must exceed "
                             f"p1_per_pixel ({self.p1_per_pixel})")
        return self


class StalkWidthConfig(StageConfig):
    """Stalk width from a stalk mask and depth (:func:`agrivision.stalks.width.stalk_width`;
    Baweja et al. 2017 Sec. 3.4: ellipses on the mask's blobs, minor axes trimmed to the mask, segments
    steeper than 30 deg rejected, metric length from the disparity, the largest kept)."""

    max_slope_deg: float = Field(30.0, gt=0.0, lt=90.0,
                                 description="width segments steeper than this (from the image "
                                             "horizontal, stalks upright) are rejected (paper: 30)")
    min_blob_px: int = Field(20, ge=5, description="blobs smaller than this (px) get no ellipse")
    trim_step_px: float = Field(0.25, gt=0.0, le=1.0,
                                description="step (px) of the walk along a minor axis to the mask edge")
    depth_quantile: float = Field(0.5, ge=0.0, le=1.0,
                                  description="depth of a segment: this quantile of the valid "
                                              "depths under it (0.5: the median, robust to edge pixels)")


#: Stalk detectors of :mod:`agrivision.stalks.detector` (torchvision Faster R-CNN backbones).
STALK_DETECTORS: tuple[str, ...] = ("fasterrcnn-mobilenetv3-fpn", "fasterrcnn-resnet50-fpn")
#: Per-snip / whole-image stalk segmenters of :mod:`agrivision.stalks.snips` (torchvision FCN).
STALK_SEGMENTERS: tuple[str, ...] = ("fcn-resnet18", "fcn-resnet50")


class StalkDetectorConfig(StageConfig):
    """Faster R-CNN stalk detector (Baweja et al. 2017 Sec. 3.2: Faster R-CNN, VGG-16 backbone,
    images rotated by 90 deg so the upright stalks lie along the anchors' long side, NMS 0.2,
    2000 proposals). The backbones are torchvision's kept models (ResNet50-FPN nearest to VGG-16
    in accuracy, MobileNetV3-FPN for speed); anchors, input scale and training are ours."""

    model: str = Field("fasterrcnn-mobilenetv3-fpn", description=f"one of {', '.join(STALK_DETECTORS)}")
    rotate: bool = Field(True, description="rotate images by 90 deg before detection (paper)")
    min_size: int = Field(360, ge=32, description="shorter side of the network input (px; ours)")
    max_size: int = Field(480, ge=32, description="longer side of the network input (px; ours)")
    anchor_sizes: tuple[int, ...] = Field(
        (32, 64, 128, 256, 512), description="anchor sizes (px at the network input), mapped onto the FPN "
                                             "levels by agrivision.stalks.detector.anchor_sizes_per_level")
    aspect_ratios: tuple[float, ...] = Field(
        (0.125, 0.25, 0.5), description="anchor height / width in the rotated image (stalks lie long)")
    nms_iou: float = Field(0.2, gt=0.0, le=1.0, description="NMS IoU of the final boxes (paper: 0.2)")
    proposals: int = Field(2000, ge=1, description="RPN proposals kept after NMS at test time (paper: 2000)")
    score_threshold: float = Field(0.5, ge=0.0, le=1.0, description="detections below this score are dropped")
    max_detections: int = Field(100, ge=1, description="detections per image at most")
    box_rois_per_image: int = Field(
        128, ge=1, description="proposals sampled per training image for the box head (ours: py-faster-rcnn's "
                               "default 128; torchvision's 512 costs about 4x the box head's time on a CPU)")
    rpn_anchors_per_image: int = Field(
        256, ge=1, description="anchors sampled per training image for the RPN losses (Ren et al. 2015: 256; "
                               "fewer weigh the few positive anchors of thin stalks more)")
    rpn_positive_iou: float = Field(
        0.7, ge=0.3, le=1.0, description="IoU with a true box from which an anchor is an RPN positive (Ren et "
                                         "al. 2015: 0.7; the best anchor of each true box is one anyway; not "
                                         "below torchvision's negative IoU 0.3)")
    epochs: int = Field(12, ge=1, description="training epochs (ours)")
    batch_size: int = Field(2, ge=1, description="images per step (ours)")
    lr: float = Field(0.01, gt=0.0, description="SGD learning rate (ours)")
    momentum: float = Field(0.9, ge=0.0, lt=1.0, description="SGD momentum (torchvision's detection recipe)")
    weight_decay: float = Field(1e-4, ge=0.0, description="SGD weight decay (torchvision's detection recipe)")
    warmup_iterations: int = Field(
        100, ge=0, description="iterations of linear learning-rate warm-up before the cosine decay (ours)")
    flip_prob: float = Field(0.5, ge=0.0, le=1.0,
                             description="probability of a horizontal flip of a training image (ours)")
    colour_jitter: float = Field(
        0.2, ge=0.0, lt=1.0, description="largest relative change of brightness, contrast and saturation "
                                         "in training (ours; 0: none)")
    seed: int = Field(0, description="seed for init, shuffling and augmentation")
    pretrained: bool = Field(False, description="ImageNet backbone weights (needs a download)")

    @field_validator("model")
    @classmethod
    def _known_detector(cls, value: str) -> str:
        if value not in STALK_DETECTORS:
            raise ValueError(f"unknown detector {value!r}; choose one of {', '.join(STALK_DETECTORS)}")
        return value

    @model_validator(mode="after")
    def _sizes(self) -> StalkDetectorConfig:
        if self.max_size < self.min_size:
            raise ValueError(f"max_size ({self.max_size}) must be >= min_size ({self.min_size})")
        if not self.anchor_sizes or not self.aspect_ratios or min(self.anchor_sizes) < 1 or \
                min(self.aspect_ratios) <= 0:
            raise ValueError("anchor_sizes and aspect_ratios: expected positive values")
        return self


class StalkSegmenterConfig(StageConfig):
    """Binary stalk / background FCN on detected snips (Baweja et al. 2017 Sec. 3.3: an FCN on
    each detected box, trained on about 100 labelled snips); or, for the paper's comparison, on
    whole images. Backbone, snip size and training are ours."""

    model: str = Field("fcn-resnet18", description=f"one of {', '.join(STALK_SEGMENTERS)}")
    snip_size: tuple[int, int] = Field((128, 64), description="network input (H, W) of one snip (px)")
    image_size: tuple[int, int] = Field((240, 320), description="network input (H, W) of a whole image (px)")
    pad_px: int = Field(6, ge=0, description="margin added around a box before cutting its snip (px)")
    min_snip_px: int = Field(4, ge=1, description="snips narrower or shorter than this are skipped (px)")
    epochs: int = Field(20, ge=1, description="training epochs (ours)")
    batch_size: int = Field(8, ge=1, description="snips per step (ours)")
    lr: float = Field(1e-3, gt=0.0, description="Adam learning rate (ours)")
    lr_schedule: Literal["cosine", "constant"] = Field(
        "cosine", description="Adam learning rate over the iterations: a cosine decay to 0 (the last "
                              "weights are settled) or constant (ours)")
    class_balanced: bool = Field(
        False, description="weight the cross-entropy by the inverse class frequencies of the training "
                           "masks (thin stalks cover little of a whole image; ours)")
    flip_prob: float = Field(0.5, ge=0.0, le=1.0,
                             description="probability of a horizontal flip of a training snip (ours)")
    colour_jitter: float = Field(
        0.2, ge=0.0, lt=1.0, description="largest relative change of brightness, contrast and saturation "
                                         "in training (ours; 0: none)")
    scale_jitter: float = Field(
        0.1, ge=0.0, lt=0.5, description="training snips are zoomed about their centre by a factor in "
                                         "1 +- this (box size jitter; ours; 0: none)")
    inference_batch: int = Field(32, ge=1, description="snips per network call at inference")
    seed: int = Field(0, description="seed for init, shuffling and augmentation")
    pretrained: bool = Field(False, description="ImageNet backbone weights (needs a download)")

    @field_validator("model")
    @classmethod
    def _known_segmenter(cls, value: str) -> str:
        if value not in STALK_SEGMENTERS:
            raise ValueError(f"unknown stalk segmenter {value!r}; choose one of {', '.join(STALK_SEGMENTERS)}")
        return value

    @field_validator("snip_size", "image_size")
    @classmethod
    def _positive(cls, value: tuple[int, int]) -> tuple[int, int]:
        if min(value) < 8:
            raise ValueError(f"expected (H, W) >= 8 px, got {value}")
        return value


class StalkCountConfig(StageConfig):
    """Measuring and counting stalks along a row (Baweja et al. 2017 Sec. 3.4 / 4.1; the merge
    across views is the paper's future work, ours). Heights are above the ground plane found in
    each stereo frame."""

    measure_height_m: float = Field(0.3048, gt=0.0, description="width measured this high (m; paper: 12 in)")
    band_half_m: float = Field(0.05, gt=0.0, description="half height of the measuring band (m; ours)")
    merge_radius_m: float = Field(0.03, gt=0.0, description="views of one stalk lie within this along the "
                                                             "row (odometry x, m; ours)")
    row_half_width_m: float = Field(0.15, gt=0.0, description="views placed farther from the row's line "
                                                               "are left out of the count (m; a leaf's depth)")
    alley_gap_m: float = Field(0.8, gt=0.0, description="a gap this long between stalks starts a new range (m)")
    min_depth_m: float = Field(0.55, gt=0.0, description="nearest depth searched by SGBM (m; the left "
                                                          "image border of f B / min_depth px gets none)")
    max_depth_m: float = Field(1.3, gt=0.0, description="farthest depth searched by SGBM (m)")
    merge_across_m: float = Field(0.3, gt=0.0, description="views of one stalk lie within this across the "
                                                            "row (m; depth is less precise than the column)")
    stereo_scale: float = Field(0.5, gt=0.0, le=1.0, description="SGBM runs on images scaled by this (speed)")
    ground_prior_m: float = Field(0.15, gt=0.0, description="ground points are sought within this of the "
                                                             "ground the camera mount predicts (m)")
    ground_inlier_m: float = Field(0.02, gt=0.0, description="RANSAC inlier distance of the ground plane (m)")
    ground_iterations: int = Field(200, ge=10, description="RANSAC iterations of the ground plane")
    max_width_mm: float = Field(60.0, gt=0.0, description="wider measurements are rejected (mm)")
    baseline_m: float | None = Field(None, gt=0.0, description="stereo baseline (m); None: from the right "
                                                               "CameraInfo's P (needed for image folders)")
    mount_xyz_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.7), description="stereo camera position in the base frame (m; the simulator's)")
    mount_rpy_deg: tuple[float, float, float] = Field(
        (0.0, 33.0, 90.0), description="camera body roll, pitch (down > 0), yaw (left = 90) to the base "
                                       "(deg; the simulator's side-looking camera)")

    @model_validator(mode="after")
    def _depths(self) -> StalkCountConfig:
        if self.max_depth_m <= self.min_depth_m:
            raise ValueError(f"max_depth_m ({self.max_depth_m}) must exceed min_depth_m ({self.min_depth_m})")
        return self


class OdometryConfig(StageConfig):
    """RGB-D feature odometry (:func:`agrivision.mapping.odometry.rgbd_odometry`; seed 2 uses
    RTAB-Map and gives no parameters: ours)."""

    features: int = Field(2000, ge=10, description="ORB features per image")
    reprojection_px: float = Field(3.0, gt=0.0, description="PnP RANSAC inlier threshold (px)")
    ransac_iterations: int = Field(500, ge=10, description="PnP RANSAC iterations")
    min_inliers: int = Field(30, ge=4, description="fewer PnP inliers: the pair is lost")
    min_inlier_ratio: float = Field(
        0.25, ge=0.0, le=1.0, description="a smaller share of the matches as inliers: lost (chosen on the "
                                          "slambook pairs: the wrong pose had 13 %, the right ones >= 50 %)")
    max_depth_m: float = Field(10.0, gt=0.0, description="features with farther depth are not used (m)")
    depth_edge_px: int = Field(0, ge=0, description="features within this many pixels of a depth edge are "
                                                    "not used (0: keep all; a corner on an occluding edge "
                                                    "has no single depth)")
    depth_edge_ratio: float = Field(0.05, gt=0.0, description="a depth edge: the depth in that window varies "
                                                              "by more than this share of the feature's depth")
    refine: bool = Field(False, description="refine with Open3D's dense RGB-D odometry")
    depth_residuals: bool = Field(False, description="refine the PnP pose with the source frame's depth too "
                                                     "(3-D residuals; pins translation when the camera turns)")
    reprojection_sigma_px: float = Field(1.0, gt=0.0, description="reprojection noise of that refinement (px)")
    depth_noise: float = Field(0.0015, gt=0.0, description="its depth noise: sigma = depth_noise * z^2 (m; "
                                                           "Kinect v1 about 1.5 mm at 1 m)")
    seed: int = Field(0, ge=0, description="seed of OpenCV's RANSAC")


class SlamConfig(StageConfig):
    """RGB-D SLAM with a pose graph (:class:`agrivision.mapping.slam.RgbdSlam`; seed 2 uses
    RTAB-Map and gives no parameters: ours). Features and RANSAC come from ``odometry``."""

    keyframe_every: int = Field(5, ge=1, description="a new keyframe at least every this many frames")
    keyframe_distance_m: float = Field(0.1, gt=0.0, description="or once the camera moved this far from "
                                                                 "its keyframe (m)")
    keyframe_angle_deg: float = Field(10.0, gt=0.0, description="or turned this far from it (deg)")
    keyframe_min_inliers: int = Field(
        60, ge=0, description="or when fewer PnP inliers than this tie the frame to its keyframe")
    loop_radius_m: float = Field(0.5, ge=0.0, description="loop-closure candidates: earlier keyframes "
                                                          "within this distance of the estimate (m)")
    loop_max_angle_deg: float = Field(30.0, gt=0.0, description="and whose view direction differs by "
                                                                "at most this (deg)")
    loop_min_gap: int = Field(10, ge=1, description="and at least this many keyframes back")
    loop_max_candidates: int = Field(3, ge=0, description="nearest candidates verified per keyframe "
                                                          "(0 = no loop closure)")
    loop_min_inliers: int = Field(60, ge=4, description="PnP inliers a loop closure needs (stricter than "
                                                        "odometry's min_inliers)")
    information_scale: float = Field(
        1.0, gt=0.0, description="factor on the edges' information matrices ([-p_x | I]^T [-p_x | I] summed "
                                 "over the inliers' 3-D points, Open3D's convention)")
    lost_information: float = Field(
        1.0, gt=0.0, description="information (identity times this) of an edge from the motion hint or "
                                 "the constant-velocity guess when visual odometry is lost")
    max_correspondence_m: float = Field(
        0.05, gt=0.0, description="Open3D global optimisation max_correspondence_distance (m): scales "
                                  "the line process that down-weights bad loop closures")
    edge_prune_threshold: float = Field(0.25, ge=0.0, le=1.0,
                                        description="loop closures with a lower line-process weight are pruned")
    preference_loop_closure: float = Field(1.0, ge=0.0, description="weight of loop closures against odometry")
    motion_hint_edges: bool = Field(
        True, description="add the motion hints (wheel odometry) between consecutive keyframes to the pose "
                          "graph, and search loop-closure candidates along them (RTAB-Map fuses odometry too)")
    hint_translation_sigma_m: float = Field(0.01, gt=0.0,
                                            description="translation noise of a motion-hint edge (m)")
    hint_rotation_sigma_deg: float = Field(0.5, gt=0.0,
                                           description="rotation noise of a motion-hint edge (deg)")
    use_dense_refine: bool = Field(False, description="refine each frame-to-keyframe motion with Open3D's "
                                                      "dense RGB-D odometry (keeps the keyframe's images)")


#: Greenhouse object classes of seed 2 (SegNet's outputs reduced to these three, Sec. IV-C).


class SemanticMapConfig(StageConfig):
    """Voxel label histograms and their refinement by traversal (seed 2 Sec. IV-D/E).

    Paper: 0.2 m voxels, label frequencies normalised per voxel (eq. 1), traversed voxels =
    those inside the robot cuboid at each map node, Bayes update with Table I's likelihoods
    (eq. 2). Ours: the robot's size (the paper gives none), and ``prior_count`` (0 = the
    paper; > 0 adds that many pseudo-observations of every class, the remedy its Sec. VI
    asks for against histograms with zeros that no evidence can move).
    """

    voxel_size_m: float = Field(0.2, gt=0.0, description="voxel edge (m) (paper: 0.2)")
    classes: tuple[str, ...] = Field(GREENHOUSE_CLASSES, min_length=1, description="object classes")
    traversable_likelihood: tuple[float, ...] = Field(
        (0.05, 0.6, 0.05), description="P(traversed | class) per class (paper Table I)")
    robot_size_m: tuple[float, float, float] = Field(
        (0.6, 0.5, 0.8), description="robot cuboid length, width, height (m; ours)")
    prior_count: float = Field(0.0, ge=0.0, description="pseudo-counts per class (0 = paper's eq. 1)")
    floor_clearance_m: float = Field(
        0.0, ge=0.0, description="the cuboid starts this high above the base (0 = paper: the floor "
                                 "voxels count as traversed)")
    label_names: tuple[str, ...] = Field(
        ("background", *GREENHOUSE_CLASSES), min_length=1,
        description="name of each label id of the masks / segmenter outputs (id = index); labels whose "
                    "name is not one of `classes` do not enter the map")
    pixel_stride: int = Field(2, ge=1, description="every this many pixels (in u and v) enter the map "
                                                   "(per-frame down-sampling)")
    min_depth_m: float = Field(0.3, ge=0.0, description="nearer depth is ignored (m)")
    max_depth_m: float = Field(4.5, gt=0.0, description="farther depth is ignored (m; Kinect v2: 4.5)")
    soft_labels: bool = Field(False, description="sum the segmenter's per-class probabilities into the "
                                                 "voxels (the paper's Sec. VI remedy) instead of counting "
                                                 "its argmax labels")
    base_frame: str = Field("base_link", description="frame of the robot poses (TF and trajectories)")
    camera_frame: str = Field("camera_color_optical_frame",
                              description="optical frame of the colour camera: its mount on the base is "
                                          "read from the bag's /tf_static, else camera_mount is used")
    camera_mount: MountConfig | None = Field(
        None, description="camera on the base when the bag has no static TF (None there: the poses "
                          "are the camera's own, as TUM / 7-Scenes give them)")

    @model_validator(mode="after")
    def _one_likelihood_per_class(self) -> SemanticMapConfig:
        if len(self.traversable_likelihood) != len(self.classes):
            raise ValueError(f"traversable_likelihood: expected {len(self.classes)} values (one per class), "
                             f"got {len(self.traversable_likelihood)}")
        if any(not 0.0 < p <= 1.0 for p in self.traversable_likelihood):
            raise ValueError("traversable_likelihood: expected probabilities in (0, 1]")
        if min(self.robot_size_m) <= 0:
            raise ValueError(f"robot_size_m: expected positive sizes, got {self.robot_size_m}")
        return self


class CostMapConfig(StageConfig):
    """2-D traversability cost map from the semantic voxel map, and the planner on it
    (:mod:`agrivision.mapping.costmap`, :mod:`agrivision.mapping.planning`).

    Seed 2 builds its map for path planning through plant-covered aisles but gives no cost map:
    every value here is ours. Class roles are class names of ``semantic_map.classes``: in the
    robot's height band a voxel is lethal unless a plant class is its most probable class
    (then it costs ``plant_min_cost + (1 - plant_min_cost) (1 - P(plant))``); a floor-class
    voxel below ``clearance_m`` marks its column as free floor.
    """

    resolution_m: float = Field(0.2, gt=0.0, description="cell edge (m); the voxel size of semantic_map "
                                                         "(0.2 m), so that a voxel column is one cell")
    lethal_classes: tuple[str, ...] = Field(("building",), description="structure: lethal in the "
                                                                       "height band")
    floor_classes: tuple[str, ...] = Field(("pavement",), description="floor: free below clearance_m")
    plant_classes: tuple[str, ...] = Field(("tree",), description="vegetation the robot may push "
                                                                  "through: costed, not lethal")
    plant_min_cost: float = Field(0.1, gt=0.0, lt=1.0,
                                  description="cost of a plant cell with P(plant) = 1 (costs are in (0, 1))")
    plant_cost_weight: float = Field(4.0, ge=0.0, description="planner cell cost = 1 + weight * cost "
                                                              "(1 = free floor)")
    clearance_m: float = Field(0.2, ge=0.0, description="voxel centres lower than this above the floor "
                                                        "are floor bumps, not obstacles (one voxel)")
    robot_height_m: float = Field(0.8, gt=0.0, description="voxel centres higher than this above the floor "
                                                           "are overhead (semantic_map.robot_size_m)")
    unknown_is_lethal: bool = Field(True, description="the planner never enters unobserved cells "
                                                      "(False: it treats them as free floor)")
    inflation_m: float = Field(0.25, ge=0.0, description="lethal cells grow by this radius, centre to "
                                                         "centre (half the robot width, 0.5 m)")

    @model_validator(mode="after")
    def _disjoint_roles(self) -> CostMapConfig:
        roles = (*self.lethal_classes, *self.floor_classes, *self.plant_classes)
        if len(set(roles)) != len(roles):
            raise ValueError(f"lethal_classes, floor_classes, plant_classes: a class has two roles {roles}")
        if self.clearance_m >= self.robot_height_m:
            raise ValueError(f"clearance_m {self.clearance_m}: expected below robot_height_m "
                             f"{self.robot_height_m}")
        return self


class AgrivisionConfig(StageConfig):
    """Root configuration: one section per stage."""

    camera: CameraConfig = CameraConfig()
    mount: MountConfig = MountConfig()
    gnss: GnssConfig = GnssConfig()
    sync: SyncConfig = SyncConfig()
    topics: TopicsConfig = TopicsConfig()
    field_model: FieldModelConfig = FieldModelConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    control: ControlConfig = ControlConfig()
    vegetation: VegetationConfig = VegetationConfig()
    ransac: RansacConfig = RansacConfig()
    particle_filter: ParticleFilterConfig = ParticleFilterConfig()
    train: TrainConfig = TrainConfig()
    stereo: StereoConfig = StereoConfig()
    stalk_width: StalkWidthConfig = StalkWidthConfig()
    stalk_detector: StalkDetectorConfig = StalkDetectorConfig()
    stalk_segmenter: StalkSegmenterConfig = StalkSegmenterConfig()
    stalk_count: StalkCountConfig = StalkCountConfig()
    semantic_map: SemanticMapConfig = SemanticMapConfig()
    cost_map: CostMapConfig = CostMapConfig()
    odometry: OdometryConfig = OdometryConfig()
    slam: SlamConfig = SlamConfig()


def load_config(path: str | os.PathLike[str] | None = None,
                overrides: dict[str, Any] | None = None) -> AgrivisionConfig:
    """Load a YAML config (missing sections and keys keep their defaults).

    Args:
        path: YAML file; ``None`` gives the defaults.
        overrides: nested mapping applied on top of the file (e.g. from CLI options).

    Raises:
        ConfigError: the file is missing or malformed, or a value is invalid; the message
            names the file and the dotted key, and says what was expected.
    """
    data: dict[str, Any] = {}
    source = "config"
    if path is not None:
        p = Path(path)
        source = str(p)
        try:
            loaded = yaml.safe_load(p.read_text(encoding="utf-8"))
        except FileNotFoundError as err:
            raise ConfigError(f"{p}: config file not found") from err
        except IsADirectoryError as err:
            raise ConfigError(f"{p}: is a folder; expected a YAML config file") from err
        except OSError as err:
            raise ConfigError(f"{p}: cannot read the config file ({err.strerror})") from err
        except (yaml.YAMLError, UnicodeDecodeError) as err:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise ConfigError(f"{p}: malformed YAML ({first})") from err
        if loaded is not None and not isinstance(loaded, dict):
            raise ConfigError(f"{p}: expected a mapping of sections at the top level")
        data = loaded or {}
    if overrides:
        if path is not None:  # the file must be valid on its own: an option does not hide its errors
            _validate(data, source)
        data = _deep_merge(data, overrides)
        source = f"{source} + options" if path is not None else "options"
    return _validate(data, source)


def _validate(data: dict[str, Any], source: str) -> AgrivisionConfig:
    try:
        return AgrivisionConfig.model_validate(data)
    except ValidationError as err:
        problem = err.errors()[0]
        key = ".".join(str(part) for part in problem["loc"])
        raise ConfigError(f"{source}: {key}: {problem['msg']} (got {problem.get('input')!r})") from err


def dump_config(config: BaseModel) -> str:
    """YAML text of a config (paths as strings, tuples as lists)."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)


def write_resolved_config(out_dir: str | os.PathLike[str], config: BaseModel,
                          name: str = "config.yaml") -> Path:
    """Write the config a run actually used beside its results; returns the file path."""
    path = Path(out_dir) / name
    write_text_atomic(path, dump_config(config))
    return path


def _deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out
