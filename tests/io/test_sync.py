"""Pose interpolation (agrivision.io.sync).

Ground truth is analytic: a robot moving at constant velocity and constant yaw rate, for
which linear-position + slerp-rotation interpolation is exact up to float rounding.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agrivision.errors import (
    GeometryError,
    SyncError,
)
from agrivision.geometry.transforms import matrix_to_rpy, quat_to_matrix, wrap_angle
from agrivision.io.sync import Trajectory, interpolate_pose, pose_at, pose_at_ns
from motion_truth import MS, T0, truth, yaw_quat


def linear_trajectory(times_s: np.ndarray) -> Trajectory:
    pos, yaw = truth(times_s)
    return Trajectory(np.asarray(times_s, float), pos, yaw_quat(yaw), frame_id="odom")


def yaw_of(quats: np.ndarray) -> np.ndarray:
    return matrix_to_rpy(quat_to_matrix(quats))[2]


# ---------------------------------------------------------------- Trajectory
def test_trajectory_validation() -> None:
    q = yaw_quat(np.zeros(3))
    with pytest.raises(GeometryError, match="strictly increasing"):
        Trajectory(np.array([0.0, 0.2, 0.1]), np.zeros((3, 3)), q)
    with pytest.raises(GeometryError, match="strictly increasing"):
        Trajectory(np.array([0.0, 0.1, 0.1]), np.zeros((3, 3)), q)
    with pytest.raises(GeometryError, match="positions: expected finite"):
        Trajectory(np.array([0.0, 0.1, 0.2]), np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0, 0]]), q)
    with pytest.raises(GeometryError, match="\\(N, 3\\) positions"):
        Trajectory(np.array([0.0, 0.1, 0.2]), np.zeros((3, 2)), q)
    with pytest.raises(GeometryError, match="zero quaternion"):
        Trajectory(np.array([0.0, 0.1, 0.2]), np.zeros((3, 3)), np.zeros((3, 4)))
    with pytest.raises(GeometryError, match="at least one"):
        Trajectory(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))
    traj = Trajectory(np.array([0.0, 1.0]), np.zeros((2, 3)), [[0, 0, 0, 2.0], [0, 0, 0, 1.0]])
    assert np.array_equal(traj.quats_xyzw[0], [0, 0, 0, 1.0])  # normalised


def test_from_stamps_ns_keeps_nanosecond_times() -> None:
    stamps = T0 + np.array([0, 100 * MS, 250 * MS + 1])
    traj = Trajectory.from_stamps_ns(stamps, np.zeros((3, 3)), yaw_quat(np.zeros(3)))
    assert traj.epoch_ns == T0
    assert np.array_equal(traj.times_ns, stamps)
    assert traj.times_s[2] == pytest.approx(0.250000001, abs=1e-15)


# ---------------------------------------------------------------- pose_at
def test_pose_at_exact_on_linear_motion_and_constant_yaw_rate() -> None:
    times = np.array([0.0, 0.1, 0.25, 0.3, 0.7, 0.75, 1.0])
    traj = linear_trajectory(times)
    queries = np.linspace(0.0, 1.0, 41)
    pos, quat, valid = pose_at(traj, queries, max_gap_s=0.5)
    assert valid.all()
    want_pos, want_yaw = truth(queries)
    np.testing.assert_allclose(pos, want_pos, atol=1e-9, rtol=0)
    np.testing.assert_allclose(yaw_of(quat), want_yaw, atol=1e-12, rtol=0)
    np.testing.assert_allclose(quat, yaw_quat(want_yaw), atol=1e-12, rtol=0)


def test_pose_at_ns_exact_with_epoch_stamps() -> None:
    stamps = T0 + np.arange(0, 1001, 50) * MS
    t = (stamps - T0) * 1e-9
    pos, yaw = truth(t)
    traj = Trajectory.from_stamps_ns(stamps, pos, yaw_quat(yaw))
    queries = T0 + np.array([0, 1, 333_333_333, 999_999_999, 1_000_000_000])
    got_pos, got_quat, valid = pose_at_ns(traj, queries)
    assert valid.all()
    want_pos, want_yaw = truth((queries - T0) * 1e-9)
    np.testing.assert_allclose(got_pos, want_pos, atol=1e-9, rtol=0)
    np.testing.assert_allclose(yaw_of(got_quat), want_yaw, atol=1e-12, rtol=0)
    pose = interpolate_pose(traj, int(queries[2]))
    np.testing.assert_allclose(pose.translation, want_pos[2], atol=1e-9)


def test_pose_at_refuses_extrapolation() -> None:
    traj = linear_trajectory(np.array([1.0, 1.1, 1.2]))
    pos, quat, valid = pose_at(traj, [0.999, 1.0, 1.2, 1.2001])
    assert valid.tolist() == [False, True, True, False]
    assert np.isnan(pos[[0, 3]]).all() and np.isnan(quat[[0, 3]]).all()
    with pytest.raises(SyncError, match="before the first pose"):
        pose_at(traj, [0.5], strict=True)
    with pytest.raises(SyncError, match="after the last pose"):
        pose_at(traj, [1.5], strict=True)


def test_pose_at_refuses_gaps() -> None:
    traj = linear_trajectory(np.array([0.0, 0.1, 0.2, 1.0, 1.1]))
    pos, _, valid = pose_at(traj, [0.15, 0.2, 0.5, 0.9999, 1.0, 1.05], max_gap_s=0.5)
    # 0.2 and 1.0 are sample times (answered exactly); 0.5 and 0.9999 lie in the 0.8 s gap.
    assert valid.tolist() == [True, True, False, False, True, True]
    np.testing.assert_allclose(pos[valid], truth(np.array([0.15, 0.2, 1.0, 1.05]))[0],
                               atol=1e-12)
    with pytest.raises(SyncError, match="pose gap 0.800000 s .* > max_gap_s 0.5 s"):
        pose_at(traj, [0.5], max_gap_s=0.5, strict=True)
    # A wider allowance bridges the gap.
    assert pose_at(traj, [0.5], max_gap_s=1.0)[2].all()


def test_pose_at_single_sample_trajectory() -> None:
    traj = linear_trajectory(np.array([2.0]))
    pos, _, valid = pose_at(traj, [1.9, 2.0, 2.1])
    assert valid.tolist() == [False, True, False]
    np.testing.assert_allclose(pos[1], truth(np.array([2.0]))[0][0])


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(st.floats(0.01, 1.0), min_size=1, max_size=12),
    fractions=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=8),
    max_gap=st.floats(0.05, 1.0),
)
def test_pose_at_property(steps: list[float], fractions: list[float], max_gap: float) -> None:
    """For any sampling, answered queries match the analytic motion; validity obeys the gap rule."""
    times = np.concatenate([[0.0], np.cumsum(steps)])
    traj = linear_trajectory(times)
    queries = np.array(fractions) * times[-1]
    pos, quat, valid = pose_at(traj, queries, max_gap_s=max_gap)
    for q, ok in zip(queries, valid, strict=True):
        i = np.searchsorted(times, q, side="right") - 1
        exact = times[i] == q
        gap = times[min(i + 1, times.size - 1)] - times[i]
        assert ok == (exact or gap <= max_gap)
    want_pos, want_yaw = truth(queries[valid])
    np.testing.assert_allclose(pos[valid], want_pos, atol=1e-9, rtol=0)
    # Yaw steps stay below pi (0.5 rad/s * 1 s), so slerp follows the constant rate exactly.
    if valid.any():
        # Yaw accumulates past pi over long trajectories: compare wrapped differences.
        np.testing.assert_allclose(wrap_angle(yaw_of(quat[valid]) - want_yaw), 0.0, atol=1e-9)


