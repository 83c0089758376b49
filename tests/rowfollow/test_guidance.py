"""Guidance from crop-row masks (seed 1 Sec. III-C) against masks of a known row pose.

The masks are built independently of the estimator: every pixel's ground point (from
``ground_lookup``) is classified against a row centre line with a known lateral offset ``d``
and heading deviation ``psi`` of the robot — the same construction as the label projection,
not the estimator's midline / fit code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from agrivision.errors import DataFormatError, SyncError
from agrivision.geometry import GroundLookup, Mount, PinholeCamera, ground_lookup
from agrivision.rowfollow.guidance import (
    GuidanceConfig,
    GuidanceEstimate,
    GuidanceEstimator,
    RowFilterConfig,
    RowKalmanFilter,
    bottom_centre_window,
    estimate_guidance,
    midline_pixels,
)

CAMERA = PinholeCamera(612.605, 612.605, 324.919, 238.484, 640, 480)  # autolabel RealSense
MOUNT = Mount.tilted(height=0.96, tilt_down=math.radians(22.5), lateral=0.0)
CROP_WIDTH_M = 0.6
LANE_SPACING_M = 1.25
SIZES = [(640, 480), (320, 176)]  # (W, H): camera resolution and the CNN output of seed 1

# Tolerances: the row edges are quantised to pixels (+-0.5 px per run end, mostly averaging
# out over the ~100-450 midline rows); measured errors are <= 0.015 deg and <= 1 mm on this
# grid, the goal for guidance on ground-truth masks is 0.5 deg and 1 cm.
HEADING_TOL_DEG = 0.1
OFFSET_TOL_M = 0.003


def row_mask(lookup: GroundLookup, offset_m: float, heading_rad: float,
             extent_m: float | None = None) -> np.ndarray:
    """Class mask of three crop rows (the middle one under the robot) and the two lanes between.

    The robot is ``offset_m`` left of the middle row's centre line and turned ``heading_rad``
    counter-clockwise from it, so in the ground frame the row direction is
    ``(cos psi, -sin psi)`` and its left normal ``n = (sin psi, cos psi)``; a ground point's
    signed distance left of the centre line is ``p . n + d``.
    """
    normal = np.array([math.sin(heading_rad), math.cos(heading_rad)])
    direction = np.array([math.cos(heading_rad), -math.sin(heading_rad)])
    xy = np.where(lookup.valid[..., None], lookup.xy, 0.0)
    s = xy @ normal + offset_m
    k = np.round(s / LANE_SPACING_M)
    crop = (np.abs(s - k * LANE_SPACING_M) <= CROP_WIDTH_M / 2) & (np.abs(k) <= 1)
    lane = ~crop & (np.abs(s) < LANE_SPACING_M - CROP_WIDTH_M / 2)
    mask = np.zeros(lookup.valid.shape, np.uint8)
    mask[crop] = 1
    mask[lane] = 2
    seen = lookup.valid.copy()
    if extent_m is not None:
        seen &= xy @ direction <= extent_m
    mask[~seen] = 0
    return mask


@pytest.fixture(scope="module")
def setups():
    out = {}
    for size in SIZES:
        camera = CAMERA.scaled(*size)
        out[size] = (camera, ground_lookup(camera, MOUNT), GuidanceEstimator(camera, MOUNT))
    return out


@pytest.mark.parametrize("size", SIZES)
def test_grid_of_offsets_and_headings(setups, size):
    camera, lookup, estimator = setups[size]
    for offset in np.linspace(-0.2, 0.2, 5):
        for heading_deg in np.linspace(-10.0, 10.0, 5):
            mask = row_mask(lookup, offset, math.radians(heading_deg))
            est = estimator.estimate(mask)
            assert est.ok, est.reason
            assert est.reason == "ok"
            assert math.degrees(est.heading_deviation_rad) == pytest.approx(heading_deg, abs=HEADING_TOL_DEG)
            assert est.lateral_offset_m == pytest.approx(offset, abs=OFFSET_TOL_M)
            assert est.inlier_ratio == 1.0 and est.residual_rms_m < 0.01
            assert est.n_points >= 50


@pytest.mark.parametrize("size", SIZES)
def test_wrapper_matches_cached_estimator(setups, size):
    camera, lookup, estimator = setups[size]
    mask = row_mask(lookup, 0.13, math.radians(-7.0))
    a, b = estimator.estimate(mask), estimate_guidance(mask, camera, MOUNT)
    assert a.n_points == b.n_points
    assert a.heading_deviation_rad == pytest.approx(b.heading_deviation_rad, abs=1e-9)
    assert a.lateral_offset_m == pytest.approx(b.lateral_offset_m, abs=1e-9)


@pytest.mark.parametrize("method", ["huber", "ransac", "theil-sen", "lstsq"])
@pytest.mark.parametrize("midline_space", ["ground", "image"])
def test_every_fit_method_and_midline_space(setups, method, midline_space):
    camera, lookup, _ = setups[(320, 176)]
    cfg = GuidanceConfig(fit_method=method, midline_space=midline_space)
    estimator = GuidanceEstimator(camera, MOUNT, cfg)
    for offset, heading_deg in [(0.18, -9.0), (-0.1, 4.0)]:
        mask = row_mask(lookup, offset, math.radians(heading_deg))
        for est in (estimator.estimate(mask), estimate_guidance(mask, camera, MOUNT, cfg)):
            assert est.ok, est.reason
            assert math.degrees(est.heading_deviation_rad) == pytest.approx(heading_deg, abs=HEADING_TOL_DEG)
            assert est.lateral_offset_m == pytest.approx(offset, abs=OFFSET_TOL_M)


def test_far_end_of_a_short_field_model(setups):
    # Label masks end at the model's extent; the end edge cuts the last runs obliquely.
    # Measured bias <= 0.05 deg / 1.5 mm at 5 m (<= 0.2 deg / 5.4 mm at 3 m).
    camera, lookup, estimator = setups[(320, 176)]
    mask = row_mask(lookup, -0.2, math.radians(10.0), extent_m=5.0)
    est = estimator.estimate(mask)
    assert est.ok
    assert math.degrees(est.heading_deviation_rad) == pytest.approx(10.0, abs=0.1)
    assert est.lateral_offset_m == pytest.approx(-0.2, abs=0.003)


# ---------------------------------------------------------------------------- signs
def _band_mask(camera: PinholeCamera, u_bottom: float, lean_px: float, half_width_px: float) -> np.ndarray:
    """A crop band drawn in pixels: centred at ``u_bottom`` on the bottom row, its centre moving
    ``lean_px`` to the right at the top row (independent of the ground construction)."""
    h, w = camera.height, camera.width
    v, u = np.mgrid[0:h, 0:w]
    centre = u_bottom + lean_px * (h - 1 - v) / (h - 1)
    return (np.abs(u - centre) <= half_width_px).astype(np.uint8)


def test_sign_robot_left_of_row_is_positive_offset():
    camera = CAMERA.scaled(320, 176)
    # The row appears right of the image centre: the robot is left of it.
    mask = _band_mask(camera, u_bottom=camera.cx + 30, lean_px=0.0, half_width_px=25)
    est = estimate_guidance(mask, camera, MOUNT)
    assert est.ok and est.lateral_offset_m > 0.02
    mirrored = estimate_guidance(mask[:, ::-1].copy(), camera, MOUNT)
    assert mirrored.ok and mirrored.lateral_offset_m < -0.02


def test_sign_robot_turned_ccw_is_positive_heading():
    camera = CAMERA.scaled(320, 176)
    # Robot turned counter-clockwise: the row runs off to the right ahead (rotated clockwise).
    mask = _band_mask(camera, u_bottom=camera.cx, lean_px=60.0, half_width_px=25)
    est = estimate_guidance(mask, camera, MOUNT)
    assert est.ok and est.heading_deviation_rad > math.radians(2.0)
    mirrored = estimate_guidance(mask[:, ::-1].copy(), camera, MOUNT)
    assert mirrored.ok and mirrored.heading_deviation_rad < -math.radians(2.0)


def test_sign_matches_construction(setups):
    _, lookup, estimator = setups[(320, 176)]
    left = estimator.estimate(row_mask(lookup, 0.15, 0.0))
    ccw = estimator.estimate(row_mask(lookup, 0.0, math.radians(6.0)))
    assert left.lateral_offset_m > 0 and abs(left.heading_deviation_rad) < math.radians(0.1)
    assert ccw.heading_deviation_rad > 0 and abs(ccw.lateral_offset_m) < 0.003


# ---------------------------------------------------------------------------- attitude
@pytest.mark.parametrize("size", SIZES)
def test_roll_and_pitch(size):
    camera = CAMERA.scaled(*size)
    roll, pitch = math.radians(-5.0), math.radians(2.0)
    lookup = ground_lookup(camera, MOUNT, roll, pitch)
    mask = row_mask(lookup, 0.2, math.radians(10.0))
    per_frame = GuidanceEstimator(camera, MOUNT).estimate(mask, roll=roll, pitch=pitch)
    cached = GuidanceEstimator(camera, MOUNT, roll=roll, pitch=pitch).estimate(mask)
    direct = estimate_guidance(mask, camera, MOUNT, roll=roll, pitch=pitch)
    for est in (per_frame, cached, direct):
        assert est.ok
        assert math.degrees(est.heading_deviation_rad) == pytest.approx(10.0, abs=HEADING_TOL_DEG)
        assert est.lateral_offset_m == pytest.approx(0.2, abs=OFFSET_TOL_M)
    # Ignoring the attitude (seed 1's first failure case) biases the estimate:
    # measured 0.77 deg and 1.25 cm here.
    ignored = estimate_guidance(mask, camera, MOUNT)
    assert abs(math.degrees(ignored.heading_deviation_rad) - 10.0) > 0.3
    assert abs(ignored.lateral_offset_m - 0.2) > 0.008
    # Projecting the image midpoint (the paper's wording) is biased by the roll: ~8 mm here.
    image = estimate_guidance(mask, camera, MOUNT, GuidanceConfig(midline_space="image"),
                              roll=roll, pitch=pitch)
    assert abs(image.lateral_offset_m - 0.2) > 0.004


# ---------------------------------------------------------------------------- active row
def test_fallback_when_no_blob_reaches_the_bottom_window(setups):
    camera, lookup, estimator = setups[(320, 176)]
    mask = row_mask(lookup, 0.1, math.radians(3.0))
    rows, _ = bottom_centre_window(camera.height, camera.width, 0.25, 0.30)
    mask[rows.start - 5:] = 0  # the near part is missing: every row starts above the window
    est = estimator.estimate(mask)
    assert est.ok, est.reason
    assert est.lateral_offset_m == pytest.approx(0.1, abs=0.01)  # the middle row, not a neighbour
    assert math.degrees(est.heading_deviation_rad) == pytest.approx(3.0, abs=0.3)


def test_active_row_ignores_brighter_neighbours(setups):
    # The neighbour rows together hold more crop pixels than the middle row; the window decides.
    _, lookup, estimator = setups[(640, 480)]
    est = estimator.estimate(row_mask(lookup, -0.2, math.radians(-10.0)))
    assert est.ok and est.lateral_offset_m == pytest.approx(-0.2, abs=OFFSET_TOL_M)


def test_window_geometry():
    rows, cols = bottom_centre_window(176, 320, 0.25, 0.30)
    assert (rows.start, rows.stop) == (132, 176)
    assert (cols.start, cols.stop) == (112, 208)  # 96 columns centred on 159.5
    rows, cols = bottom_centre_window(4, 4, 0.01, 0.01)
    assert (rows.stop - rows.start, cols.stop - cols.start) == (1, 1)


def test_midline_pixels_of_a_drawn_blob():
    blob = np.zeros((5, 8), bool)
    blob[1, 2:5] = True  # run 2..4 -> 3.0
    blob[2, 3:7] = True  # run 3..6 -> 4.5
    blob[3, 0:3] = True  # touches the left border: skipped by default
    blob[4, 5] = True  # run of 1 px: shorter than min_run_px = 2
    np.testing.assert_array_equal(midline_pixels(blob), [[3.0, 1.0], [4.5, 2.0]])
    np.testing.assert_array_equal(midline_pixels(blob, min_run_px=1, skip_border_rows=False),
                                  [[3.0, 1.0], [4.5, 2.0], [1.0, 3.0], [5.0, 4.0]])
    gappy = np.zeros((1, 8), bool)
    gappy[0, [1, 6]] = True
    assert midline_pixels(gappy).shape == (1, 2)
    assert midline_pixels(gappy, min_row_fill=0.5).shape == (0, 2)
    assert midline_pixels(np.zeros((3, 3), bool)).shape == (0, 2)


# ---------------------------------------------------------------------------- unusable masks
def _assert_failed(est: GuidanceEstimate, reason_part: str) -> None:
    assert not est.ok
    assert math.isnan(est.heading_deviation_rad) and math.isnan(est.lateral_offset_m)
    assert reason_part in est.reason


def test_unusable_masks_give_no_estimate(setups):
    camera, lookup, estimator = setups[(320, 176)]
    h, w = camera.height, camera.width
    _assert_failed(estimator.estimate(np.zeros((h, w), np.uint8)), "no crop pixels")
    lanes_only = row_mask(lookup, 0.0, 0.0)
    lanes_only[lanes_only == 1] = 0
    _assert_failed(estimator.estimate(lanes_only), "no crop pixels")
    tiny = np.zeros((h, w), np.uint8)
    tiny[150:153, 158:161] = 1
    _assert_failed(estimator.estimate(tiny), "too small")
    flat = np.zeros((h, w), np.uint8)
    flat[165:170, 100:220] = 1  # 600 px, but only 5 midline rows
    _assert_failed(estimator.estimate(flat), "midline points")
    wall = np.zeros((h, w), np.uint8)
    wall[100:, :] = 1  # touches both borders in every row
    _assert_failed(estimator.estimate(wall), "no usable midline rows")


def test_crop_only_above_the_horizon():
    camera = CAMERA.scaled(320, 176)
    level = Mount.tilted(height=0.96, tilt_down=math.radians(5.0))  # horizon inside the image
    lookup = ground_lookup(camera, level)
    sky_rows = np.flatnonzero(~lookup.valid.any(axis=1))
    assert sky_rows.size > 10
    mask = np.zeros((camera.height, camera.width), np.uint8)
    mask[sky_rows, 140:180] = 1
    _assert_failed(estimate_guidance(mask, camera, level), "above the horizon")
    _assert_failed(GuidanceEstimator(camera, level).estimate(mask), "above the horizon")


def test_low_inlier_ratio_is_no_estimate(setups):
    camera, lookup, _ = setups[(320, 176)]
    mask = row_mask(lookup, 0.0, 0.0)
    cfg = GuidanceConfig(inlier_threshold_m=1e-6, min_inlier_ratio=0.9)
    est = estimate_guidance(mask, camera, MOUNT, cfg)
    _assert_failed(est, "inlier ratio")
    assert est.n_points > 0 and est.line is not None


def test_bad_masks_raise():
    camera = CAMERA.scaled(320, 176)
    good = np.zeros((176, 320), np.uint8)
    with pytest.raises(DataFormatError, match="uint8"):
        estimate_guidance(good.astype(np.int32), camera, MOUNT)
    with pytest.raises(DataFormatError, match=r"shape \(176, 320\)"):
        estimate_guidance(np.zeros((480, 640), np.uint8), camera, MOUNT)
    bad = good.copy()
    bad[0, :2] = (3, 7)
    with pytest.raises(DataFormatError, match=r"\[3, 7\]"):
        GuidanceEstimator(camera, MOUNT).estimate(bad)
    with pytest.raises(DataFormatError, match="numpy array"):
        estimate_guidance(good.tolist(), camera, MOUNT)  # type: ignore[arg-type]


def test_config_is_strict():
    with pytest.raises(ValidationError):
        GuidanceConfig(fit_method="hough")  # type: ignore[arg-type]
    with pytest.raises(ValidationError):
        GuidanceConfig(window_rows=0.2)  # type: ignore[call-arg]
    cfg = GuidanceConfig()
    with pytest.raises(ValidationError):
        cfg.min_points = 3  # type: ignore[misc]
    assert cfg.filter.enabled is False


# ---------------------------------------------------------------------------- Kalman filter
def _measured(offset: float, heading: float) -> GuidanceEstimate:
    return GuidanceEstimate(heading, offset, True, 100, 1.0, 0.0, "ok")


def test_kalman_reduces_noise_on_a_constant_row():
    rng = np.random.default_rng(0)
    truth_offset, truth_heading = 0.1, math.radians(3.0)
    n, dt, burn_in = 300, 1 / 6, 30
    noisy_o = truth_offset + rng.normal(0, 0.02, n)
    noisy_h = truth_heading + rng.normal(0, math.radians(1.0), n)
    kf = RowKalmanFilter()
    out = [kf.update(_measured(o, h), dt) for o, h in zip(noisy_o, noisy_h, strict=True)]
    fo = np.array([e.lateral_offset_m for e in out])[burn_in:]
    fh = np.array([e.heading_deviation_rad for e in out])[burn_in:]
    assert np.var(fo - truth_offset) < 0.6 * np.var(noisy_o[burn_in:] - truth_offset)
    assert np.var(fh - truth_heading) < 0.6 * np.var(noisy_h[burn_in:] - truth_heading)
    assert abs(fo.mean() - truth_offset) < 0.005


def test_kalman_predicts_through_failed_frames_and_resets():
    cfg = RowFilterConfig(max_coast_s=0.5)
    kf = RowKalmanFilter(cfg)
    failed = GuidanceEstimate.failed("no crop pixels in the mask")
    assert kf.update(failed, 0.1) is failed  # nothing to predict from yet
    assert not kf.initialised
    dt = 0.1
    for _ in range(20):
        kf.update(_measured(0.05, 0.02), dt)
    coasting = kf.update(failed, dt)
    assert coasting.ok and coasting.reason.startswith("predicted")
    assert coasting.lateral_offset_m == pytest.approx(0.05, abs=0.005)
    assert coasting.heading_deviation_rad == pytest.approx(0.02, abs=0.005)
    for _ in range(3):
        assert kf.update(failed, dt).ok
    gone = kf.update(failed, 0.2)  # coasted 0.6 s > 0.5 s
    assert not gone.ok and "reset" in gone.reason and not kf.initialised
    kf.update(_measured(0.0, 0.0), 0.1)  # re-initialises
    with pytest.raises(SyncError, match="dt"):
        kf.update(_measured(0.0, 0.0), 0.0)


def test_kalman_follows_a_slalom():
    # A slalom of 0.15 m amplitude and 8 s period (heading up to 13 deg): the filter must track,
    # not just average. Measured lag with the defaults: 5 mm and 0.43 deg.
    t = np.arange(0, 20, 1 / 6)
    offset = 0.15 * np.sin(2 * np.pi * t / 8)
    heading = np.arctan(0.15 * 2 * np.pi / 4 * np.cos(2 * np.pi * t / 8))
    kf = RowKalmanFilter()
    out = [kf.update(_measured(o, h), 1 / 6) for o, h in zip(offset, heading, strict=True)]
    err_o = np.array([e.lateral_offset_m for e in out]) - offset
    err_h = np.array([e.heading_deviation_rad for e in out]) - heading
    assert np.abs(err_o[12:]).max() < 0.01
    assert np.abs(err_h[12:]).max() < math.radians(0.6)


def curved_row_mask(lookup: GroundLookup, offset_m: float, c_per_m: float) -> np.ndarray:
    """Crop / lane mask of a row bending as ``y = -offset + c x^2`` (curvature 2c at the base),
    its two neighbours and the lanes between (vertical distance: exact to 0.2 % at 5 m)."""
    xy = np.where(lookup.valid[..., None], lookup.xy, 0.0)
    s = xy[..., 1] - (-offset_m + c_per_m * xy[..., 0] ** 2)
    k = np.round(s / LANE_SPACING_M)
    crop = (np.abs(s - k * LANE_SPACING_M) <= CROP_WIDTH_M / 2) & (np.abs(k) <= 1)
    mask = np.where(crop, 1, np.where(np.abs(s) < LANE_SPACING_M - CROP_WIDTH_M / 2, 2, 0))
    return np.where(lookup.valid, mask, 0).astype(np.uint8)


@pytest.mark.parametrize("c_per_m", [0.0055, -0.0055])  # a 90 m radius, bending left / right
def test_parabola_model_removes_the_chord_bias_of_a_curved_row(setups, c_per_m):
    camera, lookup, line_estimator = setups[(640, 480)]
    mask = curved_row_mask(lookup, 0.05, c_per_m)
    line = line_estimator.estimate(mask)
    curve = GuidanceEstimator(camera, MOUNT, GuidanceConfig(row_model="parabola")).estimate(mask)
    assert line.ok and curve.ok
    # The straight fit is a chord of the arc seen 1-5 m ahead: centimetres off at the base.
    assert abs(line.lateral_offset_m - 0.05) > 0.02
    assert curve.lateral_offset_m == pytest.approx(0.05, abs=OFFSET_TOL_M)
    assert math.degrees(curve.heading_deviation_rad) == pytest.approx(0.0, abs=HEADING_TOL_DEG)
    assert curve.curvature_per_m == pytest.approx(2 * c_per_m, rel=0.1)
    assert line.curvature_per_m == 0.0
    straight = row_mask(lookup, 0.1, math.radians(5.0))  # on a straight row both agree
    est = GuidanceEstimator(camera, MOUNT, GuidanceConfig(row_model="parabola")).estimate(straight)
    assert est.lateral_offset_m == pytest.approx(0.1, abs=OFFSET_TOL_M)
    assert math.degrees(est.heading_deviation_rad) == pytest.approx(5.0, abs=HEADING_TOL_DEG)
    assert abs(est.curvature_per_m) < 1e-3


def test_plane_height_for_crop_edges_above_the_ground():
    # Crop edges on a plane 0.2 m up are seen like ground by a camera 0.2 m lower.
    camera = CAMERA.scaled(640, 480)
    plane = 0.2
    raised = ground_lookup(camera, Mount.tilted(height=0.96 - plane, tilt_down=math.radians(22.5)))
    mask = row_mask(raised, 0.1, math.radians(4.0))
    ground_est = GuidanceEstimator(camera, MOUNT).estimate(mask)
    plane_est = GuidanceEstimator(camera, MOUNT, GuidanceConfig(plane_height_m=plane)).estimate(mask)
    assert plane_est.lateral_offset_m == pytest.approx(0.1, abs=OFFSET_TOL_M)
    assert math.degrees(plane_est.heading_deviation_rad) == pytest.approx(4.0, abs=HEADING_TOL_DEG)
    # Projected onto the ground, the offset is scaled by 0.96 / 0.76.
    assert ground_est.lateral_offset_m == pytest.approx(0.1 * 0.96 / 0.76, abs=OFFSET_TOL_M)
    direct = estimate_guidance(mask, camera, MOUNT, GuidanceConfig(plane_height_m=plane))
    assert direct.lateral_offset_m == pytest.approx(plane_est.lateral_offset_m, abs=1e-3)


@pytest.mark.parametrize(("roll_deg", "pitch_deg"), [(0.0, 0.0), (3.0, -2.0), (-4.0, 5.0)])
def test_attitude_from_depth_of_a_tilted_ground(roll_deg, pitch_deg):
    from agrivision.geometry import ground_from_base
    from agrivision.rowfollow.guidance import attitude_from_depth

    camera = CAMERA.scaled(160, 120)
    roll, pitch = math.radians(roll_deg), math.radians(pitch_deg)
    lookup = ground_lookup(camera, MOUNT, roll, pitch, max_range=15.0)
    ground = np.concatenate([lookup.xy, np.zeros((*lookup.valid.shape, 1))], axis=-1)
    optical = (ground_from_base(roll, pitch) @ MOUNT.base_from_optical).inverse().apply(ground)
    depth = np.where(lookup.valid, optical[..., 2], 0.0)  # 0 = no return (sky)
    got = attitude_from_depth(depth, camera, MOUNT)
    assert got is not None
    assert np.degrees(got) == pytest.approx((roll_deg, pitch_deg), abs=1e-6)
    assert attitude_from_depth(np.zeros_like(depth), camera, MOUNT) is None  # no returns
