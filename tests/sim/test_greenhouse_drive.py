"""The simulated greenhouse drive (Matsuzaki et al. 2018): a closed loop, Kinect v2-like depth,
a rosbag2 with the truth beside it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrivision.classes import GREENHOUSE_CLASS_IDS
from agrivision.errors import ConfigError
from agrivision.io import episode as layout
from agrivision.io.bags import BagReader
from agrivision.io.ply import read_ply
from agrivision.io.trajectories import read_tum
from agrivision.sim.greenhouse import GreenhouseSpec, build_greenhouse, surface_samples
from agrivision.sim.greenhouse_drive import (
    TRAJECTORY_FILE,
    VOXEL_TRUTH_FILE,
    KinectV2Depth,
    loop_drive,
    truth_voxels,
)


@pytest.mark.parametrize("aisles", [1, 2, 3, 4])
def test_loop_drive_visits_every_aisle_and_returns_to_its_start(aisles):
    spec = GreenhouseSpec(aisles=aisles, length_m=4.0)
    poses = np.array(loop_drive(spec, 0.05, 0.6))
    steps = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    spins = np.abs(np.diff(poses[:, 2])) > 1e-9
    # Constant speed: 0.05 m per step (a chord of an arc is a little shorter; turns on the spot
    # move less and rotate 0.05 / 0.6 rad per step).
    assert np.all(steps <= 0.05 + 1e-9)
    assert np.all((steps > 0.0499) | spins)
    assert np.abs(np.diff(poses[:, 2])).max() <= 0.05 / 0.6 + 1e-9
    # The step after the last sample is the first pose again: a closed loop.
    assert np.hypot(*(poses[-1, :2] - poses[0, :2])) <= 0.05 + 1e-6
    assert math.cos(poses[-1, 2] - poses[0, 2]) > math.cos(0.05 / 0.6) - 1e-9
    for aisle in range(aisles):  # each aisle's centre line is driven from end to end
        on = np.abs(poses[:, 1] - spec.aisle_y(aisle)) < 1e-6
        assert poses[on, 0].min() <= 0.0 and poses[on, 0].max() >= spec.length_m
    (x_lo, x_hi), (y_lo, y_hi) = spec.extent_m
    half_robot = 0.3
    assert x_lo + half_robot < poses[:, 0].min() and poses[:, 0].max() < x_hi - half_robot
    assert y_lo < poses[:, 1].min() and poses[:, 1].max() < y_hi


def test_loop_drive_rejects_nonsense():
    with pytest.raises(ConfigError, match="step_m"):
        loop_drive(GreenhouseSpec(), 0.0, 0.6)


def test_kinect_depth_range_noise_and_dropouts():
    rng = np.random.default_rng(0)
    z = np.concatenate([np.full((200, 200), 1.0), np.full((200, 200), 4.0)], axis=1).astype(np.float32)
    z[:, :5] = 0.3  # nearer than the working range
    kinect = KinectV2Depth(dropout=0.0, edge_dropout=1.0)
    d = kinect.apply(z, rng)
    assert np.all(d[:, :5] == 0)
    near, far = d[:, 10:190], d[:, 210:390]
    # sigma = 1.5 mm + 1 mm/m^2 z^2: 2.5 mm at 1 m, 17.5 mm at 4 m (5 % sampling tolerance).
    assert near.std() == pytest.approx(0.0025, rel=0.05) and near.mean() == pytest.approx(1.0, abs=1e-3)
    assert far.std() == pytest.approx(0.0175, rel=0.05)
    assert np.all(d[:, 199:201] == 0)  # the 3 m depth jump: mixed pixels removed
    assert np.mean(KinectV2Depth(dropout=0.2).apply(np.full((100, 100), 2.0, np.float32), rng) == 0) \
        == pytest.approx(0.2, abs=0.02)
    assert np.all(KinectV2Depth().apply(np.full((4, 4), 5.0, np.float32), rng) == 0)  # beyond 4.5 m


def test_truth_voxels_are_the_majority_class_of_the_surface():
    house = build_greenhouse(GreenhouseSpec(aisles=2, length_m=2.0, leaves_per_plant=5), seed=0)
    points, classes, normals = surface_samples(house.scene, 0.05)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert set(np.unique(classes)) == set(GREENHOUSE_CLASS_IDS.values())
    keys, cls = truth_voxels(house, 0.2)
    # The floor of the aisle centre (z = 0: key 0): pavement; a bench-top voxel: building.
    floor = np.flatnonzero((keys == [5, 0, 0]).all(axis=1))
    assert len(floor) == 1 and cls[floor[0]] == GREENHOUSE_CLASS_IDS["pavement"]
    bench_top = np.flatnonzero((keys == [5, -5, 3]).all(axis=1))  # bench row 0 spans y -1.3..-0.5, top 0.7 m
    assert len(bench_top) == 1 and cls[bench_top[0]] == GREENHOUSE_CLASS_IDS["building"]


def test_episode_holds_the_recording_and_its_truth(tiny_greenhouse):
    with BagReader(tiny_greenhouse / layout.BAG_DIR) as bag:
        names = set(bag.topic_names)
        assert {"/camera/color/image_raw", "/camera/depth/image_raw", "/camera/color/camera_info", "/odom",
                "/tf_static"} <= names
        depth = next(iter(bag.messages("/camera/depth/image_raw")))
        assert depth.encoding == "16UC1"
    traj = read_tum(tiny_greenhouse / layout.TRUTH_DIR / TRAJECTORY_FILE)
    masks = sorted((tiny_greenhouse / layout.TRUTH_DIR / layout.CLASS_DIR).glob("*.png"))
    assert len(masks) == len(traj.positions) > 80
    ply = read_ply(tiny_greenhouse / layout.TRUTH_DIR / VOXEL_TRUTH_FILE)
    assert set(np.unique(ply["class"])) == {0, 1, 2}  # building, tree, pavement
