"""Fused label poses (:mod:`agrivision.sources.pose_fusion`): the smoother against the raw fixes
on a simulated slalom with known noise, outlier rejection, segments split at gaps and, through
the frame source, frames in a gap skipped rather than bridged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agrivision.errors import ConfigError
from agrivision.geometry.geodesy import LocalENU
from agrivision.io.bags import BagWriter
from agrivision.sources.frames import FrameSource, PoseSpec
from agrivision.sources.pose_fusion import FusionNoise, fuse_gnss, segments_of

RATE_HZ = 10.0
SPEED = 0.5
HORIZONTAL_SIGMA, VERTICAL_SIGMA, HEADING_SIGMA = 0.015, 0.03, np.radians(0.3)
#: Wheel odometry: 1 % speed noise and 0.5 deg/s yaw-rate noise per 0.1 s (the simulator's).
SPEED_NOISE, YAW_RATE_NOISE = 0.01, np.radians(0.5)


def _slalom(duration_s: float = 30.0, seed: int = 0):
    """True poses of a 0.5 m/s slalom (+-0.2 m, 6 m wavelength), its noisy fixes and headings,
    and the odometry's noisy motion between fixes (base frame)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    x = SPEED * t
    y = 0.2 * np.sin(2 * np.pi * x / 6.0)
    yaw = np.arctan2(0.2 * 2 * np.pi / 6.0 * np.cos(2 * np.pi * x / 6.0), 1.0)
    truth = np.column_stack([x, y, np.zeros_like(t)])
    fixes = truth + rng.standard_normal(truth.shape) * [HORIZONTAL_SIGMA, HORIZONTAL_SIGMA, VERTICAL_SIGMA]
    headings = yaw + HEADING_SIGMA * rng.standard_normal(t.size)
    d = np.diff(truth[:, :2], axis=0)
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    forward = (c * d[:, 0] + s * d[:, 1]) * (1 + SPEED_NOISE * rng.standard_normal(t.size - 1))
    left = -s * d[:, 0] + c * d[:, 1]
    turn = np.diff(yaw) + YAW_RATE_NOISE / RATE_HZ * rng.standard_normal(t.size - 1)
    steps = np.vstack([[np.nan] * 3, np.column_stack([forward, left, turn])])
    return t, truth, yaw, fixes, headings, steps


def _lateral_mae(positions, truth, yaw) -> float:
    e = positions[:, :2] - truth[:, :2]
    return float(np.mean(np.abs(-np.sin(yaw) * e[:, 0] + np.cos(yaw) * e[:, 1])))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_smoother_beats_the_raw_fixes_by_a_stated_factor(seed):
    t, truth, yaw, fixes, headings, steps = _slalom(seed=seed)
    raw_lateral, raw_yaw = _lateral_mae(fixes, truth, yaw), np.mean(np.abs(headings - yaw))
    smoothed = fuse_gnss(t, fixes, headings, FusionNoise(), steps)
    forward = fuse_gnss(t, fixes, headings, FusionNoise(smooth=False), steps)
    alone = fuse_gnss(t, fixes, headings, FusionNoise())  # no odometry
    # Seen (seed 0): raw 11.7 mm / 0.24 deg; forward filter 2.0 mm / 0.12 deg; RTS smoother
    # 1.3 mm / 0.09 deg; the smoother without odometry 4.3 mm / 0.13 deg.
    assert raw_lateral == pytest.approx(0.8 * HORIZONTAL_SIGMA, rel=0.15)  # E|N(0, s)| = 0.8 s
    assert _lateral_mae(smoothed.positions, truth, yaw) < raw_lateral / 5
    assert _lateral_mae(forward.positions, truth, yaw) < raw_lateral / 3
    assert _lateral_mae(alone.positions, truth, yaw) < raw_lateral / 2
    assert np.mean(np.abs(smoothed.yaw - yaw)) < raw_yaw / 2
    assert smoothed.rejected == [] and smoothed.segments == [(0, t.size)]


def test_an_outlier_fix_is_rejected_by_its_innovation():
    t, truth, yaw, fixes, headings, steps = _slalom(duration_s=10.0)
    jumped = fixes.copy()
    jumped[50, 1] += 0.4  # an RTK float fix: 40 cm off across the row
    fused = fuse_gnss(t, jumped, headings, FusionNoise(), steps)
    assert [k for k, _ in fused.rejected] == [50]
    assert "GNSS fix outlier" in fused.rejected[0][1]
    assert np.linalg.norm(fused.positions[50, :2] - truth[50, :2]) < 0.01
    # Unfused, the jump is the pose.
    assert np.linalg.norm(jumped[50, :2] - truth[50, :2]) > 0.35


def test_a_gap_splits_the_track_and_is_not_bridged():
    t, truth, yaw, fixes, headings, steps = _slalom(duration_s=10.0)
    keep = (t < 4.0) | (t > 6.0)
    fused = fuse_gnss(t[keep], fixes[keep], headings[keep], FusionNoise(max_gap_s=0.5), steps[keep])
    first = int(np.count_nonzero(t < 4.0))
    assert fused.segments == [(0, first), (first, int(keep.sum()))]
    # The second segment starts from its own first fix, not from the first segment's motion.
    alone = fuse_gnss(t[keep][first:], fixes[keep][first:], headings[keep][first:], FusionNoise(),
                      np.vstack([[np.nan] * 3, steps[keep][first + 1:]]))
    np.testing.assert_allclose(fused.positions[first:], alone.positions, atol=1e-9)
    assert segments_of(np.array([0.0, 0.1, 0.2, 1.0, 1.1]), 0.5) == [(0, 3), (3, 5)]


def test_bad_input_is_one_clear_error():
    t, _, _, fixes, headings, steps = _slalom(duration_s=2.0)
    with pytest.raises(ConfigError, match="positions"):
        fuse_gnss(t, fixes[:-1], headings, FusionNoise())
    with pytest.raises(ConfigError, match="odometry steps"):
        fuse_gnss(t, fixes, headings, FusionNoise(), steps[:, :2])
    with pytest.raises(ConfigError, match="finite"):
        fuse_gnss(t, np.where(np.arange(t.size)[:, None] == 3, np.nan, fixes), headings, FusionNoise())
    with pytest.raises(ConfigError, match="increase"):
        fuse_gnss(t[::-1], fixes, headings, FusionNoise())
    with pytest.raises(ConfigError, match="accel_sigma"):
        FusionNoise(accel_sigma=0.0)


def test_frames_in_a_gnss_gap_are_skipped_not_bridged(tmp_path: Path) -> None:
    # Fixes at 20 Hz with a 0.7 s outage (0.25-0.95 s) in a 1.5 s drive north at 0.5 m/s, wheel
    # odometry throughout, images every 0.1 s: the fused track is split at the outage and the
    # images inside it get no pose (the frame source's gap rule), listed as skipped.
    origin = LocalENU(52.0, 13.0, 40.0)
    bag = tmp_path / "gnss_gap"
    image = np.zeros((4, 6, 3), np.uint8)
    t0, ms = 1_700_000_000_000_000_000, 1_000_000
    with BagWriter(bag) as writer:
        for k in range(0, 1500, 100):
            writer.write_image("/cam/image", t0 + k * ms, image)
        for k in range(0, 1500, 50):
            north = 0.5 * k / 1000
            quat = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # yaw 90 deg: north
            writer.write_odometry("/odom", t0 + k * ms, [0.0, north, 0.0], quat)
            if 250 < k < 950:
                continue
            lat, lon, alt = origin.to_geodetic([0.0, north, 0.0])
            writer.write_navsatfix("/gps/fix", t0 + k * ms, float(lat), float(lon), float(alt))
            writer.write_imu("/gps/heading", t0 + k * ms, quat)
    spec = PoseSpec(gnss_topic="/gps/fix", heading_topic="/gps/heading", origin=origin,
                    fusion=FusionNoise(max_gap_s=0.2), fusion_odometry_topic="/odom")
    source = FrameSource(bag, {"rgb": "/cam/image"}, max_gap_s=0.2, pose=spec)
    posed = list(source)
    assert [round((f.stamp_ns - t0) / ms) for f in posed] == [0, 100, 200, 1000, 1100, 1200, 1300, 1400]
    assert [round((s.stamp_ns - t0) / ms) for s in source.skipped] == [300, 400, 500, 600, 700, 800, 900]
    assert all("gap" in s.reason for s in source.skipped)
    # Noise-free fixes, heading and odometry: the fused poses are the true ones.
    for f in posed:
        assert f.pose.translation[1] == pytest.approx(0.5 * (f.stamp_ns - t0) / 1e9, abs=1e-3)
        assert f.pose.rpy[2] == pytest.approx(np.pi / 2, abs=1e-4)
