"""Seed 2 label histograms (eq. 1): known counts and probabilities, soft labels, lookup, bad
input; real RGB-D frames fused through their poses land on the same voxels."""

from __future__ import annotations

import numpy as np
import pytest

from agrivision.errors import DataFormatError
from agrivision.geometry import SE3
from agrivision.mapping.voxels import LabelVoxelMap, key_index, voxel_centres, voxel_keys

CLASSES = ("building", "tree", "pavement")


def test_eq1_known_values():
    m = LabelVoxelMap(0.2, CLASSES)
    # Voxel (0,0,0): 3 tree, 1 building; voxel (-1,0,0): 2 pavement; one point without depth.
    pts = np.array([[0.01, 0.01, 0.01], [0.19, 0.1, 0.1], [0.1, 0.19, 0.05], [0.1, 0.1, 0.1],
                    [-0.01, 0.1, 0.1], [-0.19, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    m.integrate(pts, labels=np.array([1, 1, 1, 0, 2, 2, 1]))
    rows = m.index_of([[-1, 0, 0], [0, 0, 0]])  # rows are in insertion order, not sorted
    assert sorted(rows.tolist()) == [0, 1] and len(m) == 2
    np.testing.assert_array_equal(m.counts[rows], [[0, 0, 2], [1, 3, 0]])
    np.testing.assert_allclose(m.probabilities()[rows], [[0, 0, 1], [0.25, 0.75, 0]])
    # One pseudo-count per class keeps every class possible: (1 + 1, 3 + 1, 0 + 1) / 7.
    np.testing.assert_allclose(m.probabilities(prior_count=1.0)[rows[1]], [2 / 7, 4 / 7, 1 / 7])
    # Later frames add to the same histograms; soft labels add their probabilities.
    m.integrate(np.array([[0.1, 0.1, 0.1]]), probabilities=np.array([[0.2, 0.5, 0.3]]))
    np.testing.assert_allclose(m.counts[rows[1]], [1.2, 3.5, 0.3])
    assert len(m) == 2


def test_keys_centres_and_lookup_round_trip():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-3.0, 3.0, (2000, 3))
    keys = voxel_keys(pts, 0.2)
    centres = voxel_centres(keys, 0.2)
    assert np.all(np.abs(pts - centres) <= 0.1 + 1e-12)  # every point within half a voxel
    m = LabelVoxelMap(0.2, CLASSES)
    m.integrate(pts, labels=rng.integers(0, 3, 2000))
    rows = m.index_of(keys)
    assert np.all(rows >= 0) and np.array_equal(m.keys[rows], keys)
    assert m.counts.sum() == 2000
    assert key_index(m.keys, [[99, 0, 0], [-16, -16, -16]]).tolist() == [-1, -1]
    assert key_index(np.zeros((0, 3), np.int64), [[0, 0, 0]]).tolist() == [-1]


def test_bad_input_is_named():
    m = LabelVoxelMap(0.2, CLASSES)
    with pytest.raises(DataFormatError, match="either labels or probabilities"):
        m.integrate(np.zeros((2, 3)))
    with pytest.raises(DataFormatError, match="class indices 0..2"):
        m.integrate(np.zeros((2, 3)), labels=np.array([0, 3]))
    with pytest.raises(DataFormatError, match=r"labels: expected shape \(2,\)"):
        m.integrate(np.zeros((2, 3)), labels=np.array([0]))
    with pytest.raises(DataFormatError, match="finite values >= 0"):
        m.integrate(np.zeros((1, 3)), probabilities=np.array([[np.nan, 0.5, 0.5]]))
    with pytest.raises(DataFormatError, match=r"points: expected shape \(N, 3\)"):
        m.integrate(np.zeros((2, 2)), labels=np.array([0, 1]))
    with pytest.raises(DataFormatError, match="voxel_size_m"):
        LabelVoxelMap(0.0, CLASSES)


def test_real_rgbd_frames_fuse_onto_the_same_voxels(shared_datasets):
    """slambook's 5 Kinect frames: with their camera-to-world poses, the voxels each later frame
    sees overlap the first frame's map far more than without poses or with inverted ones."""
    from agrivision.experiments.rgbd_odometry import SLAMBOOK_CAMERA, load_frame, load_poses

    root = shared_datasets / "slambook_rgbd" / "ch5" / "joinMap"
    if not (root / "pose.txt").is_file():
        pytest.skip(f"slambook RGB-D frames not found at {root}")
    poses = load_poses(root)

    def world_points(k: int, pose: SE3) -> np.ndarray:
        p = SLAMBOOK_CAMERA.depth_to_points(load_frame(root, k)[1]).reshape(-1, 3)
        return pose.apply(p[np.all(np.isfinite(p), axis=1)])

    def overlap(frame_poses: list[SE3]) -> np.ndarray:
        m = LabelVoxelMap(0.2, ("surface",))
        first = world_points(0, frame_poses[0])
        m.integrate(first, labels=np.zeros(len(first), np.int64))
        return np.array([(m.index_of(np.unique(voxel_keys(world_points(k, frame_poses[k]), 0.2), axis=0)) >= 0)
                         .mean() for k in range(1, 5)])

    with_poses = overlap(poses)
    # Seen: 0.35 / 0.40 / 0.37 / 0.32 with the poses, 0.10-0.15 without, 0.04-0.07 inverted.
    assert np.all(with_poses > 0.3)
    assert np.all(with_poses > 2 * overlap([SE3()] * 5))
    assert np.all(with_poses > 4 * overlap([p.inverse() for p in poses]))
