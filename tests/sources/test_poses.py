"""GNSS base track: lever arm, heading interpolation, gaps, smoothing."""

import numpy as np
import pytest

from agrivision.errors import SyncError
from agrivision.geometry import SE3, LocalENU
from agrivision.io.bags import GnssFix, ImuSample
from agrivision.sources.poses import gnss_base_track, smooth_track

ORIGIN = LocalENU(59.66, 10.78, 95.0)
T0 = 1_700_000_000_000_000_000


def _fix(t_ns, enu):
    lat, lon, alt = ORIGIN.to_geodetic(enu)
    return GnssFix(topic="/gnss/fix", timestamp_ns=t_ns, receive_ns=t_ns, frame_id="gnss",
                   lat=float(lat), lon=float(lon), alt=float(alt), status=0, service=1,
                   covariance=np.eye(3), covariance_type=0)


def _heading(t_ns, yaw):
    return ImuSample(topic="/gnss/heading", timestamp_ns=t_ns, receive_ns=t_ns, frame_id="gnss",
                     quat_xyzw=SE3.from_rpy(yaw=yaw).quat, angular_velocity=None,
                     linear_acceleration=None, orientation_covariance=np.zeros((3, 3)),
                     angular_velocity_covariance=np.zeros((3, 3)),
                     linear_acceleration_covariance=np.zeros((3, 3)))


def test_lever_arm_and_heading():
    # Robot facing north (yaw 90 deg); antenna 0.5 m ahead, 1.2 m up on the base.
    fixes = [_fix(T0 + k * 100_000_000, [2.0, 0.1 * k + 0.5, 1.2]) for k in range(5)]
    heads = [_heading(T0 + k * 100_000_000, np.pi / 2) for k in range(5)]
    track, dropped = gnss_base_track(fixes, heads, ORIGIN, lever_arm_m=(0.5, 0.0, 1.2))
    assert not dropped
    np.testing.assert_allclose(track.positions[:, 0], 2.0, atol=1e-3)
    np.testing.assert_allclose(track.positions[:, 1], 0.1 * np.arange(5), atol=1e-3)
    np.testing.assert_allclose(track.positions[:, 2], 0.0, atol=1e-3)


def test_fixes_without_heading_cover_are_dropped():
    fixes = [_fix(T0 + k * 100_000_000, [0.1 * k, 0.0, 0.0]) for k in range(10)]
    heads = [_heading(T0 + k * 100_000_000, 0.0) for k in (0, 1, 2, 8, 9)]  # 0.6 s gap
    track, dropped = gnss_base_track(fixes, heads, ORIGIN, max_gap_s=0.5)
    assert len(track.times_s) == 5 and len(dropped) == 5
    assert all("heading gap" in reason for _, reason in dropped)
    with pytest.raises(SyncError, match="heading"):
        gnss_base_track(fixes, [], ORIGIN)


def test_smoothing_keeps_a_line_and_cuts_white_noise():
    t = np.arange(0, 10, 0.1)
    line = np.column_stack([0.5 * t, 0.1 * t])
    np.testing.assert_allclose(smooth_track(t, line, 2.0), line, atol=1e-12)
    rng = np.random.default_rng(0)
    noisy = line + rng.normal(0, 0.015, line.shape)
    residual = smooth_track(t, noisy, 2.0) - line
    assert residual[10:-10].std() < 0.015 / 2.5  # 21-sample local line: ~sqrt(21)/2 reduction
