"""Trajectory accuracy (ATE, RPE, alignment, path length) on trajectories with known errors."""

from __future__ import annotations

import numpy as np
import pytest

from agrivision.errors import GeometryError
from agrivision.evaluation.trajectory import align_trajectories, ate_rmse, path_length, relative_pose_error
from agrivision.geometry import SE3, rpy_to_matrix


def _helix(n: int = 50) -> np.ndarray:
    t = np.linspace(0.0, 4 * np.pi, n)
    return np.stack([np.cos(t), np.sin(t), 0.1 * t], axis=1)


def test_a_rotated_and_translated_copy_has_no_error():
    reference = _helix()
    rotation = rpy_to_matrix(0.3, -0.2, 1.1)
    estimate = reference @ rotation.T + np.array([5.0, -2.0, 0.7])
    alignment = align_trajectories(estimate, reference)
    assert alignment.scale == 1.0
    np.testing.assert_allclose(alignment.rotation, rotation.T, atol=1e-9)
    np.testing.assert_allclose(alignment.apply(estimate), reference, atol=1e-9)
    assert ate_rmse(estimate, reference) == pytest.approx(0.0, abs=1e-9)
    # Unaligned, the error is the offset of the frames.
    assert ate_rmse(estimate, reference, align=False) > 1.0


def test_scale_is_fitted_only_when_asked():
    reference = _helix()
    estimate = 0.5 * reference @ rpy_to_matrix(0.0, 0.0, 0.4).T + 1.0
    assert align_trajectories(estimate, reference, with_scale=True).scale == pytest.approx(2.0)
    assert ate_rmse(estimate, reference, with_scale=True) == pytest.approx(0.0, abs=1e-9)
    assert ate_rmse(estimate, reference) > 0.1


def test_known_offsets_give_known_rmse():
    reference = _helix()
    # A constant offset is aligned away; unaligned its RMSE is its length.
    shifted = reference + np.array([0.03, 0.0, 0.04])
    assert ate_rmse(shifted, reference, align=False) == pytest.approx(0.05)
    assert ate_rmse(shifted, reference) == pytest.approx(0.0, abs=1e-12)
    # Alternating +-1 cm along z on a planar path cannot be aligned away: RMSE 1 cm (a tilt
    # takes off 0.1 %).
    planar = np.stack([np.linspace(0, 5, 40), np.zeros(40), np.zeros(40)], axis=1)
    planar[:, 1] = np.sin(planar[:, 0])
    wobble = planar + np.array([0.0, 0.0, 0.01]) * np.where(np.arange(40) % 2, 1.0, -1.0)[:, None]
    assert ate_rmse(wobble, planar) == pytest.approx(0.01, rel=0.005)


def test_relative_pose_error():
    # A robot driving 10 cm and turning 0.05 rad per step; the estimate's steps are 1 cm too
    # long and turn 0.5 deg more: RPE 1 cm and 0.5 deg, though the positions drift apart.
    truth_step = SE3(rpy_to_matrix(0.0, 0.0, 0.05), np.array([0.1, 0.0, 0.0]))
    step = SE3(rpy_to_matrix(0.0, 0.0, 0.05 + np.radians(0.5)), np.array([0.11, 0.0, 0.0]))
    reference, estimate = [SE3()], [SE3()]
    for _ in range(19):
        reference.append(reference[-1] @ truth_step)
        estimate.append(estimate[-1] @ step)
    assert relative_pose_error(reference, reference) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert relative_pose_error(estimate, reference) == pytest.approx((0.01, 0.5))
    assert ate_rmse([p.translation for p in estimate], [p.translation for p in reference]) > 0.05
    # A rigidly moved copy has the same relative motions.
    moved = [SE3.from_rpy((3.0, 1.0, 0.0), yaw=2.0) @ p for p in reference]
    assert relative_pose_error(moved, reference, delta=5) == pytest.approx((0.0, 0.0), abs=1e-9)


def test_path_length_and_bad_input():
    assert path_length(np.array([[0.0, 0, 0], [3, 4, 0], [3, 4, 2]])) == pytest.approx(7.0)
    assert path_length(np.zeros((1, 3))) == 0.0
    with pytest.raises(GeometryError, match="estimate / reference: .* 3 and 4"):
        ate_rmse(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(GeometryError, match=r"reference: expected an \(N, 3\)"):
        ate_rmse(np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(GeometryError, match="delta"):
        relative_pose_error([SE3(), SE3()], [SE3(), SE3()], delta=2)
