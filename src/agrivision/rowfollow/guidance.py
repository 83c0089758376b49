"""Heading deviation and lateral offset of the robot from a crop-row class mask (seed 1 Sec. III-C).

The pipeline, for one ``(H, W)`` uint8 mask (0 background, 1 crop, 2 lane) of any resolution
with the camera model scaled to that resolution (:meth:`PinholeCamera.scaled`):

1. **Active crop row.** Connected components of the crop class; the row the robot drives over
   is the component covering most pixels of a bottom-centre window of the image (the camera
   sits at the robot's front centre above the row), by default the bottom 25 % of the rows
   and the central 30 % of the columns. When no component reaches that window, the fallback is
   the component whose centroid in its own bottom-most image row lies closest to the image
   centre column. Components smaller than ``min_blob_fraction`` of the image are ignored.
2. **Midline pixels.** For each image row of that blob, the midpoint between its leftmost and
   rightmost pixel, ``u = (u_left + u_right) / 2``. Rows can be skipped when their run is
   shorter than ``min_run_px``, when the blob touches the left or right image border in that
   row (the run is cut off, so its midpoint is biased; ``skip_border_rows``), or when the
   blob fills less than ``min_row_fill`` of the run (a row crossing a hole or a branch).
3. **Ground projection** with :func:`agrivision.geometry.pixel_to_ground` (base roll / pitch
   relative to the ground may be given); pixels at or above the horizon or with a ray longer
   than ``max_range_m`` drop out. By default (``midline_space="ground"``) the two run ends are
   projected and their ground midpoint is the midline point: a line crossing a straight
   strip cuts it in a chord whose midpoint lies on the strip's centre line, so this is exact
   for any attitude. ``"image"`` projects the image midpoint as the paper words it; that is
   the same without roll (the image-row-to-ground map is then affine) and biased with roll.
4. **Robust line fit** in the ground frame (Huber by default; ``"ransac"``, ``"theil-sen"``,
   ``"lstsq"`` by name, all from :mod:`agrivision.geometry.lines`).
5. **Row model** (beyond the paper, ``row_model="parabola"``): on a curved row the straight fit
   is a chord of the arc seen ahead, so its offset and heading at the base are biased: for
   the seed 1 RealSense at 640x480 and a row ``t = c s^2`` bending with a 90 m radius
   (``c = 1 / 180 m``) the line is 6.5 cm and 2.6 deg off (tests/rows/test_guidance.py).
   The parabola model fits ``t = c0 + c1 s + c2 s^2`` (Huber, :func:`fit_polynomial_huber`) in
   the frame of the fitted line through the base origin (``s`` along it, ``t`` along its left
   normal) and reads the row at ``s = 0``: offset ``-c0 / sqrt(1 + c1^2)``, direction
   ``d + c1 n``, curvature ``2 c2 / (1 + c1^2)^1.5`` (> 0 when the row bends left).

Frames and signs (REP 103 ground frame: x forward, y left, origin under the base origin, the
base's yaw): with the fitted row line through ``p0`` with unit direction ``d`` pointing
forward (``d_x > 0``) and its left normal ``n = (-d_y, d_x)``:

* ``heading_deviation_rad = -atan2(d_y, d_x)``: > 0 when the robot's heading is
  counter-clockwise from the row direction (the row appears rotated clockwise in the robot
  frame);
* ``lateral_offset_m = -(p0 . n)``: the signed distance of the base origin from the row centre
  line along the row's left normal, > 0 when the robot is *left* of the centre line.

Both match the simulator's truth (:mod:`agrivision.sim.trajectory`).

Unusable masks (no crop pixels, blob too small, too few midline points, all points above the
horizon / out of range, a failed fit) give an estimate with ``ok=False``, NaN angles and a
``reason`` — never an exception. A mask of the wrong dtype, shape or with classes outside
``[0, num_classes)`` is a caller error and raises :class:`~agrivision.errors.DataFormatError`.

:class:`GuidanceEstimator` caches the per-pixel ground table of a fixed camera / mount
(:func:`agrivision.geometry.ground_lookup`) so a frame costs one table look-up;
:func:`estimate_guidance` is the one-off convenience wrapper. :class:`RowKalmanFilter` is an
optional constant-velocity filter over frames (off by default, so results stay comparable
with the paper's per-frame estimates).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.classes import CROP, NUM_CROP_ROW_CLASSES
from agrivision.config import FitMethod, GuidanceConfig, RowFilterConfig
from agrivision.errors import DataFormatError, GeometryError, SyncError
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.ground import (
    GroundLookup,
    base_attitude_from_plane,
    ground_lookup,
    pixel_to_ground,
)
from agrivision.geometry.lines import (
    Line2D,
    fit_line_huber,
    fit_line_lstsq,
    fit_line_ransac,
    fit_line_theil_sen,
    fit_polynomial_huber,
    heading_offset_from_line,
)
from agrivision.geometry.planes import estimate_ground_plane
from agrivision.geometry.transforms import Mount

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

FIT_METHODS: tuple[str, ...] = ("huber", "ransac", "theil-sen", "lstsq")

#: Largest base roll / pitch against the ground ahead that :func:`attitude_from_depth` accepts
#: (the simulated hills tilt it by up to ~8 deg; steeper planes are bed sides or canopy).
MAX_GROUND_TILT_RAD = math.radians(15.0)
CROP_CLASS = CROP
NUM_CLASSES = NUM_CROP_ROW_CLASSES

__all__ = ["GuidanceConfig", "GuidanceEstimate", "GuidanceEstimator", "RowFilterConfig",
           "RowKalmanFilter", "estimate_guidance", "FitMethod"]


# ---------------------------------------------------------------------------- configuration
# ---------------------------------------------------------------------------- result
@dataclass(frozen=True)
class GuidanceEstimate:
    """Heading deviation and lateral offset of the robot relative to the active crop row.

    Attributes:
        heading_deviation_rad: robot yaw minus row direction (rad), > 0 counter-clockwise;
            NaN when ``ok`` is False.
        lateral_offset_m: signed distance of the base origin from the row centre line (m),
            > 0 when the robot is left of it; NaN when ``ok`` is False.
        ok: True when the estimate is usable.
        n_points: midline points used in the fit (0 when none).
        inlier_ratio: fraction of those points within ``inlier_threshold_m`` of the line
            (RANSAC: its inliers); NaN without a fit.
        residual_rms_m: RMS orthogonal distance of all fitted points from the line (m); NaN
            without a fit.
        reason: ``"ok"``, or why there is no estimate (or, after :class:`RowKalmanFilter`,
            that the value is a prediction).
        line: the fitted row line in the ground frame (None without a fit).
        curvature_per_m: row curvature at the base (1/m, > 0 bending left); 0 for the line
            model, NaN without an estimate.
    """

    heading_deviation_rad: float
    lateral_offset_m: float
    ok: bool
    n_points: int
    inlier_ratio: float
    residual_rms_m: float
    reason: str
    line: Line2D | None = None
    curvature_per_m: float = 0.0

    @classmethod
    def failed(cls, reason: str, n_points: int = 0, inlier_ratio: float = math.nan,
               residual_rms_m: float = math.nan, line: Line2D | None = None) -> GuidanceEstimate:
        """An estimate with ``ok=False``, NaN angle and offset, and ``reason``."""
        return cls(math.nan, math.nan, False, n_points, inlier_ratio, residual_rms_m, reason, line,
                   math.nan)


# ---------------------------------------------------------------------------- steps on arrays
def check_mask(mask: object, height: int, width: int, num_classes: int = NUM_CLASSES) -> NDArray[np.uint8]:
    """Validate a class mask for guidance.

    Args:
        mask: expected ``(height, width)`` uint8 with values in ``[0, num_classes)``.

    Raises:
        DataFormatError: wrong type, dtype, shape or class values (the message lists them).
    """
    if not isinstance(mask, np.ndarray):
        raise DataFormatError(f"mask: expected a numpy array, got {type(mask).__name__}")
    if mask.dtype != np.uint8:
        raise DataFormatError(f"mask: expected dtype uint8, got {mask.dtype}")
    if mask.shape != (height, width):
        raise DataFormatError(
            f"mask: expected shape ({height}, {width}) to match the camera ({width}x{height} px; "
            f"scale it with PinholeCamera.scaled), got {mask.shape}")
    if mask.size and int(mask.max()) >= num_classes:
        found = np.unique(mask)
        bad = found[found >= num_classes]
        raise DataFormatError(
            f"mask: class values {bad.tolist()} are outside [0, {num_classes}) "
            f"(values found: {found.tolist()})")
    return mask


def bottom_centre_window(height: int, width: int, rows_fraction: float,
                         cols_fraction: float) -> tuple[slice, slice]:
    """``(rows, cols)`` slices of the bottom ``rows_fraction`` and central ``cols_fraction``.

    At least one row and one column; the column window is centred on ``(width - 1) / 2``.
    """
    n_rows = max(1, math.ceil(rows_fraction * height))
    n_cols = max(1, math.ceil(cols_fraction * width))
    c0 = (width - n_cols) // 2
    return slice(height - n_rows, height), slice(c0, c0 + n_cols)


def select_active_row(mask: NDArray[np.uint8], config: GuidanceConfig) -> tuple[NDArray[np.bool_] | None, str]:
    """Boolean ``(H, W)`` mask of the crop component the robot drives over.

    Returns:
        The component's pixels (None when there is none) and ``"ok"`` or the reason.
    """
    height, width = mask.shape
    crop = (mask == config.crop_class).view(np.uint8)
    n_labels, labels, stats, _ = cv2.connectedComponentsWithStats(
        crop, connectivity=config.connectivity, ltype=cv2.CV_32S)
    if n_labels <= 1:
        return None, "no crop pixels in the mask"
    areas = stats[:, cv2.CC_STAT_AREA].astype(np.int64)
    areas[0] = 0  # label 0 is the non-crop background
    min_area = max(1, math.ceil(config.min_blob_fraction * height * width))
    large = areas >= min_area
    if not np.any(large):
        return None, (f"crop blob too small: largest has {int(areas.max())} px, "
                      f"expected >= {min_area} px (min_blob_fraction)")
    rows, cols = bottom_centre_window(height, width, config.window_rows_fraction,
                                      config.window_cols_fraction)
    cover = np.bincount(labels[rows, cols].ravel(), minlength=n_labels)
    cover[~large] = 0
    if cover.max() > 0:
        k = int(np.argmax(cover))
    else:
        k = _closest_bottom_component(labels, stats, np.flatnonzero(large), width)
    return labels == k, "ok"


def _closest_bottom_component(labels: NDArray[np.int32], stats: NDArray[np.int32],
                              candidates: IntArray, width: int) -> int:
    """The candidate whose centroid in its bottom-most image row is closest to the centre column."""
    centre = (width - 1) / 2
    bottom = stats[candidates, cv2.CC_STAT_TOP] + stats[candidates, cv2.CC_STAT_HEIGHT] - 1
    distances = [abs(float(np.flatnonzero(labels[b] == k).mean()) - centre)
                 for k, b in zip(candidates, bottom, strict=True)]
    return int(candidates[int(np.argmin(distances))])


def row_runs(blob: NDArray[np.bool_], min_run_px: int = 2, skip_border_rows: bool = True,
             min_row_fill: float = 0.0) -> tuple[IntArray, IntArray, IntArray]:
    """Per image row of a blob, its leftmost and rightmost pixel (the run), filtered.

    Args:
        blob: ``(H, W)`` bool.
        min_run_px: skip rows whose run ``u_right - u_left + 1`` is shorter (px).
        skip_border_rows: skip rows where the blob touches column 0 or ``W - 1`` (the run is
            cut off by the image border, so its midpoint is biased).
        min_row_fill: skip rows where the blob covers less than this fraction of the run.

    Returns:
        ``(N,)`` row indices ``v``, leftmost columns and rightmost columns.
    """
    width = blob.shape[1]
    row_has: NDArray[np.bool_] = np.asarray(blob.any(axis=1))
    present = np.flatnonzero(row_has)
    if present.size == 0:
        empty = np.empty(0, dtype=np.intp)
        return empty, empty, empty
    top, bottom = int(present[0]), int(present[-1]) + 1
    sub = blob[top:bottom]  # vectorised over rows: argmax finds the first True per row
    left = sub.argmax(axis=1)
    right = width - 1 - sub[:, ::-1].argmax(axis=1)
    run = right - left + 1
    keep = row_has[top:bottom] & (run >= min_run_px)
    if skip_border_rows:
        keep &= (left > 0) & (right < width - 1)
    if min_row_fill > 0:
        keep &= sub.sum(axis=1) >= min_row_fill * run
    rows = np.flatnonzero(keep)
    return (rows + top).astype(np.intp), left[rows].astype(np.intp), right[rows].astype(np.intp)


#: Accepted runs whose median width the next run is compared with ('tracked').
_TRACK_MEMORY = 5


def tracked_runs(crop: NDArray[np.bool_], blob: NDArray[np.bool_], max_widening: float = 0.5,
                 min_run_px: int = 2, skip_border_rows: bool = True) -> tuple[IntArray, IntArray, IntArray]:
    """The active row followed from the bottom up: per image row, the crop run overlapping the
    run accepted below it (ours; step 1-2 of the module docstring for ``active_row="tracked"``).

    A CNN trained without a background class paints crop and lane beyond the labelled rows, and
    near the horizon the active row's component merges with them: the component's leftmost and
    rightmost pixels are then other rows'. Following the run instead, each image row keeps only
    the contiguous crop run that overlaps the run below most; it stops where no run overlaps or
    where the run is wider than ``(1 + max_widening)`` times the median of the last accepted
    runs plus 2 px (the lanes beside it ended: rows merge).

    Args:
        crop: ``(H, W)`` bool crop pixels of the mask.
        blob: ``(H, W)`` bool active component (:func:`select_active_row`): where to start, its
            bottom-most row's run nearest the image centre.
        max_widening, min_run_px, skip_border_rows: as above and in :func:`row_runs` (a run
            cut by the image border is followed but not returned).

    Returns:
        ``(N,)`` row indices ``v``, leftmost and rightmost columns, bottom row first.
    """
    height, width = crop.shape
    present = np.flatnonzero(blob.any(axis=1))
    empty = np.empty(0, dtype=np.intp)
    if present.size == 0:
        return empty, empty, empty
    rows_out: list[int] = []
    lefts: list[int] = []
    rights: list[int] = []
    widths: list[int] = []
    previous: tuple[int, int] | None = None
    for v in range(int(present[-1]), -1, -1):
        line = crop[v]
        edges = np.flatnonzero(np.diff(np.concatenate([[False], line, [False]]).view(np.int8)))
        starts, ends = edges[0::2], edges[1::2] - 1  # inclusive run ends
        if starts.size == 0:
            break
        if previous is None:
            in_blob = np.array([blob[v, a: b + 1].any() for a, b in zip(starts, ends, strict=True)])
            if not in_blob.any():
                break
            centre = (width - 1) / 2
            mids = np.where(in_blob, (starts + ends) / 2, np.inf)
            k = int(np.argmin(np.abs(mids - centre)))
        else:
            overlap = np.minimum(ends, previous[1]) - np.maximum(starts, previous[0]) + 1
            if overlap.max() <= 0:
                break
            k = int(np.argmax(overlap))
        left, right = int(starts[k]), int(ends[k])
        run = right - left + 1
        if widths and run > (1 + max_widening) * float(np.median(widths[-_TRACK_MEMORY:])) + 2:
            break
        widths.append(run)
        previous = (left, right)
        if run < min_run_px or (skip_border_rows and (left == 0 or right == width - 1)):
            continue
        rows_out.append(v)
        lefts.append(left)
        rights.append(right)
    return (np.asarray(rows_out, dtype=np.intp), np.asarray(lefts, dtype=np.intp),
            np.asarray(rights, dtype=np.intp))


def midline_pixels(blob: NDArray[np.bool_], min_run_px: int = 2, skip_border_rows: bool = True,
                   min_row_fill: float = 0.0) -> FloatArray:
    """Midline of a blob: per image row, the midpoint of its leftmost and rightmost pixel.

    Arguments as :func:`row_runs`.

    Returns:
        ``(N, 2)`` pixels ``(u, v)``; ``u`` is an integer or half-integer.
    """
    v, left, right = row_runs(blob, min_run_px, skip_border_rows, min_row_fill)
    return np.stack([(left + right) / 2.0, v.astype(np.float64)], axis=1)


def active_row_runs(mask: NDArray[np.uint8], config: GuidanceConfig
                    ) -> tuple[IntArray, IntArray, IntArray, str]:
    """Steps 1-2 of the module docstring on a checked ``(H, W)`` class mask: the active crop
    row (:func:`select_active_row`) and its runs (``config.active_row``: :func:`row_runs` of
    the component or :func:`tracked_runs`).

    Returns:
        ``(N,)`` image rows ``v``, leftmost and rightmost columns, and ``"ok"``; empty arrays
        and the reason when there is no active row or no usable run.
    """
    empty = np.empty(0, dtype=np.intp)
    blob, reason = select_active_row(mask, config)
    if blob is None:
        return empty, empty, empty, reason
    if config.active_row == "tracked":
        v, left, right = tracked_runs(mask == config.crop_class, blob, config.track_max_widening,
                                      config.min_run_px, config.skip_border_rows)
    else:
        v, left, right = row_runs(blob, config.min_run_px, config.skip_border_rows, config.min_row_fill)
    if v.size == 0:
        return empty, empty, empty, "no usable midline rows in the active crop blob"
    return v, left, right, "ok"


def active_row_image_line(mask: NDArray[np.uint8], config: GuidanceConfig, v_from: float = 0.0,
                          min_points: int | None = None) -> Line2D | None:
    """The active crop row of a class mask as a straight image line, for cameras without a
    calibration (ours; CRDLD, the maize ROI photos).

    Steps 1-2 of the module docstring (:func:`active_row_runs`), then the total-least-squares
    line (:func:`~agrivision.geometry.lines.fit_line_lstsq`) through the run midpoints
    ``((u_left + u_right) / 2, v)`` of the image rows ``v >= v_from``.

    Args:
        mask: ``(H, W)`` uint8 class mask (0 background, 1 crop, 2 lane).
        config: which row and runs (crop class, window, ``active_row``, run filters).
        v_from: topmost image row (px) of the fit.
        min_points: fewer midline pixels give no line (default ``config.min_points``).

    Returns:
        The line in ``(u, v)`` pixels, or None (no active row, too few midline pixels).

    Raises:
        DataFormatError: wrong dtype, shape or class values.
    """
    shape = np.shape(mask)
    if len(shape) != 2:
        raise DataFormatError(f"mask: expected an (H, W) class mask, got shape {shape}")
    check_mask(mask, shape[0], shape[1], config.num_classes)
    v, left, right, _ = active_row_runs(mask, config)
    keep = v >= v_from
    needed = config.min_points if min_points is None else min_points
    if int(keep.sum()) < max(2, needed):
        return None
    pixels = np.stack([(left[keep] + right[keep]) / 2.0, v[keep].astype(np.float64)], axis=1)
    try:
        return fit_line_lstsq(pixels)
    except GeometryError:
        return None


def fit_row_line(points: FloatArray, config: GuidanceConfig) -> tuple[Line2D, float, float]:
    """Fit the row line to ``(N, 2)`` ground points with ``config.fit_method``.

    Returns:
        The line, the inlier ratio and the RMS orthogonal residual (m).

    Raises:
        GeometryError: degenerate points (the caller turns it into ``ok=False``).
    """
    method = config.fit_method
    inliers = None
    if method == "huber":
        line = fit_line_huber(points, delta=config.huber_delta_m,
                              max_iterations=config.huber_max_iterations,
                              tolerance=config.huber_tolerance)
    elif method == "ransac":
        line, inliers = fit_line_ransac(points, threshold=config.inlier_threshold_m,
                                        iterations=config.ransac_iterations, rng=config.ransac_seed)
    elif method == "theil-sen":
        line = fit_line_theil_sen(points)
    elif method == "lstsq":
        line = fit_line_lstsq(points)
    else:  # pydantic's Literal keeps this out; a model_construct() could still get here
        raise GeometryError(f"fit_method: expected one of {FIT_METHODS}, got {method!r}")
    residual = line.signed_distance(points)
    if inliers is None:
        inliers = np.abs(residual) <= config.inlier_threshold_m
    return line, float(inliers.mean()), float(np.sqrt(np.mean(residual ** 2)))


def guidance_from_line(line: Line2D) -> tuple[float, float]:
    """``(heading_deviation_rad, lateral_offset_m)`` of the robot from a ground-frame row line
    (:func:`agrivision.geometry.lines.heading_offset_from_line`; signs: module docstring)."""
    heading, offset = heading_offset_from_line(line.r, line.theta)
    return float(heading), float(offset)


def estimate_from_points(points: FloatArray, config: GuidanceConfig) -> GuidanceEstimate:
    """Fit and check ``(N, 2)`` finite ground-frame midline points; never raises for bad data."""
    n = len(points)
    if n < config.min_points:
        return GuidanceEstimate.failed(
            f"{n} valid midline points, expected >= {config.min_points} (min_points)", n)
    try:
        line, inlier_ratio, rms = fit_row_line(points, config)
    except GeometryError as err:
        return GuidanceEstimate.failed(f"line fit failed: {err}", n)
    along = points @ line.direction
    span = float(along.max() - along.min())
    if span < config.min_span_m:
        return GuidanceEstimate.failed(
            f"midline points span {span:.2f} m along the row, expected >= {config.min_span_m} m "
            "(min_span_m)", n, inlier_ratio, rms, line)
    if inlier_ratio < config.min_inlier_ratio:
        return GuidanceEstimate.failed(
            f"inlier ratio {inlier_ratio:.2f} below {config.min_inlier_ratio} (min_inlier_ratio)",
            n, inlier_ratio, rms, line)
    curvature = 0.0
    if config.row_model == "parabola":
        try:
            heading, offset, curvature = guidance_from_parabola(points, line, config.huber_delta_m)
        except GeometryError as err:
            return GuidanceEstimate.failed(f"parabola fit failed: {err}", n, inlier_ratio, rms, line)
    else:
        heading, offset = guidance_from_line(line)
    limit = config.max_heading_deviation_deg
    if limit is not None and abs(math.degrees(heading)) > limit:
        return GuidanceEstimate.failed(
            f"heading deviation {math.degrees(heading):.1f} deg beyond +-{limit} deg "
            "(max_heading_deviation_deg): another row?", n, inlier_ratio, rms, line)
    if config.max_lateral_offset_m is not None and abs(offset) > config.max_lateral_offset_m:
        return GuidanceEstimate.failed(
            f"lateral offset {100 * offset:.1f} cm beyond +-{100 * config.max_lateral_offset_m:.1f} cm "
            "(max_lateral_offset_m): another row?", n, inlier_ratio, rms, line)
    return GuidanceEstimate(heading, offset, True, n, inlier_ratio, rms, "ok", line, curvature)


def guidance_from_parabola(points: FloatArray, line: Line2D,
                           delta_m: float) -> tuple[float, float, float]:
    """``(heading_deviation_rad, lateral_offset_m, curvature_per_m)`` of a quadratic row model.

    ``points`` (N, 2) are expressed in the frame of ``line`` taken through the base origin
    (``s = p . d`` forward, ``t = p . n`` left), ``t = c0 + c1 s + c2 s^2`` is fitted with
    Huber weights (``delta_m``) and read at ``s = 0`` (step 5 of the module docstring).
    """
    d = line.direction if line.direction[0] >= 0 else -line.direction
    n = np.array([-d[1], d[0]])
    c0, c1, c2 = fit_polynomial_huber(points @ d, points @ n, 2, delta=delta_m)
    tangent = d + c1 * n
    norm = math.sqrt(1.0 + c1 * c1)
    return (float(-math.atan2(tangent[1], tangent[0])), float(-c0 / norm),
            float(2.0 * c2 / norm ** 3))


def attitude_from_depth(depth: NDArray[np.floating], camera: PinholeCamera, mount: Mount,
                        rng: np.random.Generator | int | None = 0,
                        threshold_m: float = 0.02,
                        max_tilt_rad: float = MAX_GROUND_TILT_RAD) -> tuple[float, float] | None:
    """Base roll and pitch (rad) relative to the ground plane seen in a depth image.

    On rolling terrain the ground 1-5 m ahead is tilted against the ground under the wheels,
    and an IMU cannot see that; the depth camera can. The dominant plane of the depth points
    (:func:`agrivision.geometry.planes.estimate_ground_plane`, RANSAC) is moved into the base
    frame and :func:`agrivision.geometry.base_attitude_from_plane` gives the attitude, to be
    passed to :meth:`GuidanceEstimator.estimate`. The plane's height is not used: on raised
    beds RANSAC may find the lane floor or the bed tops, which are parallel but 0.15 m apart.

    Args:
        depth: ``(H, W)`` depth (m along the optical axis; 0 / NaN = no return) of ``camera``.
        camera, mount: the depth camera and its mount on the base.
        rng: RANSAC sampling seed or generator.
        threshold_m: RANSAC inlier distance (m).
        max_tilt_rad: a plane tilted more than this against the base is not taken for the
            ground.

    Returns:
        ``(roll, pitch)``, or None when no plane is found (too few returns, no dominant plane,
        a plane tilted beyond ``max_tilt_rad``).
    """
    try:
        plane = estimate_ground_plane(camera.depth_to_points(depth), rng=rng, threshold_m=threshold_m)
        base_from_optical = mount.base_from_optical
        normal = base_from_optical.rotation @ plane.normal
        roll, pitch, _ = base_attitude_from_plane(
            normal, plane.offset + float(normal @ base_from_optical.translation))
    except GeometryError:
        return None
    if max(abs(roll), abs(pitch)) > max_tilt_rad:  # a bed side or a canopy, not the ground
        return None
    return roll, pitch


# ---------------------------------------------------------------------------- estimators
#: ``project(v, left, right) -> (M, 2)`` finite ground points of the midline of the given runs.
_Projector = Callable[[IntArray, IntArray, IntArray], FloatArray]


def _estimate(mask: NDArray[np.uint8], height: int, width: int, config: GuidanceConfig,
              project: _Projector) -> GuidanceEstimate:
    """Steps 1-4 of the module docstring with a given ground projection of the midline."""
    check_mask(mask, height, width, config.num_classes)
    v, left, right, reason = active_row_runs(mask, config)
    if v.size == 0:
        return GuidanceEstimate.failed(reason)
    points = project(v, left, right)
    if len(points) == 0:
        return GuidanceEstimate.failed(
            f"all {v.size} midline pixels lie above the horizon or beyond max_range_m")
    return estimate_from_points(points, config)


def _pixels(u: FloatArray | IntArray, v: IntArray) -> FloatArray:
    return np.stack([np.asarray(u, dtype=np.float64), v.astype(np.float64)], axis=1)


def _direct_projector(camera: PinholeCamera, mount: Mount, roll: float, pitch: float,
                      config: GuidanceConfig) -> _Projector:
    """Midline ground points through :func:`pixel_to_ground` (any attitude, no table)."""

    def project(v: IntArray, left: IntArray, right: IntArray) -> FloatArray:
        def ground(u: FloatArray | IntArray) -> tuple[FloatArray, NDArray[np.bool_]]:
            pts, ok = pixel_to_ground(camera, mount, _pixels(u, v), roll, pitch,
                                      config.base_height_m - config.plane_height_m,
                                      config.max_range_m)
            return pts[:, :2], ok

        if config.midline_space == "image":
            xy, valid = ground((left + right) / 2.0)
        else:
            xy_l, ok_l = ground(left)
            xy_r, ok_r = ground(right)
            xy, valid = 0.5 * (xy_l + xy_r), ok_l & ok_r
        return xy[valid]

    return project


class GuidanceEstimator:
    """Guidance for a fixed camera and mount, with the per-pixel ground table cached.

    Args:
        camera: intrinsics at the mask resolution (``PinholeCamera.scaled`` for CNN outputs).
        mount: camera pose on the base.
        config: parameters.
        roll, pitch: base attitude (rad) relative to the ground the table is built for; frames
            with another attitude are projected with :func:`pixel_to_ground` instead.

    With ``midline_space="ground"`` a midline point is the mean of the table entries of the
    run's two end pixels (exact). With ``"image"`` a half-integer midline pixel takes the mean
    of its two neighbours' entries: along an image row of an undistorted camera without roll
    the ground mapping is affine, so this equals projecting the midpoint itself.
    """

    def __init__(self, camera: PinholeCamera, mount: Mount, config: GuidanceConfig | None = None,
                 roll: float = 0.0, pitch: float = 0.0) -> None:
        self.camera = camera
        self.mount = mount
        self.config = config if config is not None else GuidanceConfig()
        self.roll = float(roll)
        self.pitch = float(pitch)
        height = self.config.base_height_m - self.config.plane_height_m
        self.lookup: GroundLookup = ground_lookup(camera, mount, self.roll, self.pitch, height,
                                                  self.config.max_range_m)

    def estimate(self, mask: NDArray[np.uint8], roll: float | None = None,
                 pitch: float | None = None) -> GuidanceEstimate:
        """Heading deviation and lateral offset from one ``(H, W)`` uint8 class mask.

        Signs: module docstring.

        Args:
            mask: class mask at the camera's resolution.
            roll, pitch: base attitude for this frame (rad); None uses the table's.

        Returns:
            The estimate; ``ok=False`` with NaNs and a ``reason`` when the mask is unusable.

        Raises:
            DataFormatError: wrong dtype, shape or class values (not for unusable content).
        """
        roll = self.roll if roll is None else float(roll)
        pitch = self.pitch if pitch is None else float(pitch)
        project: _Projector
        if roll == self.roll and pitch == self.pitch:
            project = self._lookup_points
        else:
            project = _direct_projector(self.camera, self.mount, roll, pitch, self.config)
        return _estimate(mask, self.camera.height, self.camera.width, self.config, project)

    __call__ = estimate

    def _lookup_points(self, v: IntArray, left: IntArray, right: IntArray) -> FloatArray:
        if self.config.midline_space == "image":
            twice = left + right  # 2 u_mid: the two pixels either side of a half-integer midpoint
            left, right = twice // 2, twice - twice // 2
        xy, ok = self.lookup.xy, self.lookup.valid
        mid = 0.5 * (xy[v, left] + xy[v, right])
        return mid[ok[v, left] & ok[v, right]]


def estimate_guidance(mask: NDArray[np.uint8], camera: PinholeCamera, mount: Mount,
                      config: GuidanceConfig | None = None, roll: float = 0.0,
                      pitch: float = 0.0) -> GuidanceEstimate:
    """Heading deviation and lateral offset of the robot from one class mask (seed 1 Sec. III-C).

    One-off version of :class:`GuidanceEstimator` (no table: only the midline pixels are
    projected, with :func:`~agrivision.geometry.pixel_to_ground`). Steps and signs: module
    docstring — heading deviation > 0 when the robot is turned counter-clockwise from the
    row, lateral offset > 0 when the robot is left of the row centre line.

    Args:
        mask: ``(H, W)`` uint8 class mask (0 background, 1 crop, 2 lane).
        camera: intrinsics at the mask's resolution (``H x W``).
        mount: camera pose on the base.
        config: parameters (defaults: :class:`GuidanceConfig`).
        roll, pitch: base attitude relative to the ground plane (rad).

    Returns:
        The estimate; ``ok=False`` with NaNs and a ``reason`` when the mask is unusable.

    Raises:
        DataFormatError: wrong dtype, shape or class values.
    """
    cfg = config if config is not None else GuidanceConfig()
    return _estimate(mask, camera.height, camera.width, cfg,
                     _direct_projector(camera, mount, roll, pitch, cfg))


# ---------------------------------------------------------------------------- temporal filter
class RowKalmanFilter:
    """Constant-velocity Kalman filter on (lateral offset, heading deviation).

    Two independent [value, rate] states. :meth:`update` predicts over ``dt`` and, when the
    estimate is ``ok``, corrects with it. Frames with ``ok=False`` are predicted only: the
    output is the prediction, ``ok=True``, with ``reason`` ``"predicted: <why>"`` — until
    ``max_coast_s`` has passed without a measurement, when the filter resets and passes the
    failed estimate through. Before the first usable measurement, estimates pass unchanged.

    Args:
        config: noise parameters (:class:`RowFilterConfig`; its ``enabled`` flag is for the
            caller, the filter itself always filters).
    """

    def __init__(self, config: RowFilterConfig | None = None) -> None:
        self.config = config if config is not None else RowFilterConfig()
        c = self.config
        # index 0: lateral offset (m), 1: heading deviation (rad)
        self._accel_var = np.array([c.offset_accel_noise_m_s2,
                                    math.radians(c.heading_accel_noise_deg_s2)]) ** 2
        self._meas_var = np.array([c.offset_measurement_std_m,
                                   math.radians(c.heading_measurement_std_deg)]) ** 2
        self._rate_var = np.array([c.initial_offset_rate_std_m_s,
                                   math.radians(c.initial_heading_rate_std_deg_s)]) ** 2
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next usable estimate initialises it."""
        self.state: FloatArray | None = None  # (2, 2): [quantity, (value, rate)]
        self.covariance: FloatArray | None = None  # (2, 2, 2)
        self._coast_s = 0.0

    @property
    def initialised(self) -> bool:
        return self.state is not None

    def _predict(self, dt: float) -> None:
        assert self.state is not None and self.covariance is not None
        f = np.array([[1.0, dt], [0.0, 1.0]])
        q = np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        self.state = self.state @ f.T
        self.covariance = f @ self.covariance @ f.T + self._accel_var[:, None, None] * q

    def update(self, estimate: GuidanceEstimate, dt: float) -> GuidanceEstimate:
        """Filter one frame.

        Args:
            estimate: this frame's per-frame estimate.
            dt: time since the previous frame (s), > 0 (ignored for the first estimate).

        Returns:
            The filtered estimate (diagnostics copied from ``estimate``).

        Raises:
            SyncError: ``dt`` is not a positive finite number once the filter runs.
        """
        if not self.initialised:
            if estimate.ok:
                z = np.array([estimate.lateral_offset_m, estimate.heading_deviation_rad])
                self.state = np.stack([z, np.zeros(2)], axis=1)
                self.covariance = np.zeros((2, 2, 2))
                self.covariance[:, 0, 0] = self._meas_var
                self.covariance[:, 1, 1] = self._rate_var
            return estimate
        if not (math.isfinite(dt) and dt > 0):
            raise SyncError(f"dt: expected a positive time step (s), got {dt}")
        self._predict(dt)
        assert self.state is not None and self.covariance is not None
        if not estimate.ok:
            self._coast_s += dt
            if self._coast_s > self.config.max_coast_s:
                self.reset()
                return replace(estimate, reason=f"{estimate.reason}; filter reset after coasting "
                                                f"> {self.config.max_coast_s} s")
            return replace(estimate, heading_deviation_rad=float(self.state[1, 0]),
                           lateral_offset_m=float(self.state[0, 0]), ok=True,
                           reason=f"predicted: {estimate.reason}")
        self._coast_s = 0.0
        z = np.array([estimate.lateral_offset_m, estimate.heading_deviation_rad])
        p = self.covariance
        innovation = z - self.state[:, 0]
        s = p[:, 0, 0] + self._meas_var
        gain = p[:, :, 0] / s[:, None]  # (2, 2): [quantity, state index]
        self.state = self.state + gain * innovation[:, None]
        self.covariance = p - gain[:, :, None] * p[:, None, 0, :]
        return replace(estimate, heading_deviation_rad=float(self.state[1, 0]),
                       lateral_offset_m=float(self.state[0, 0]))
