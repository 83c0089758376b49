"""The mapping runner (Matsuzaki et al. 2018) on a tiny simulated drive: the right classes per
voxel from known poses, soft labels, SLAM poses, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from agrivision.config import AgrivisionConfig, SemanticMapConfig
from agrivision.errors import ConfigError
from agrivision.geometry import SE3, PinholeCamera
from agrivision.io import episode as layout
from agrivision.io.ply import read_ply
from agrivision.mapping.runner import MapRunner, MaskFolderLabeller
from agrivision.mapping.voxels import key_index
from agrivision.sim.greenhouse_drive import TRAJECTORY_FILE, VOXEL_TRUTH_FILE
from agrivision.sources.frames import Frame

NAMES = ("background", "building", "tree", "pavement")


def _truth(episode):
    ply = read_ply(episode / layout.TRUTH_DIR / VOXEL_TRUTH_FILE)
    keys = np.floor(np.asarray(ply["points"]) / 0.2).astype(np.int64)
    order = np.lexsort(keys.T[::-1])
    return keys[order], np.asarray(ply["class"]).reshape(-1)[order]


def _map(episode, config=None, labeller=None, estimate=False):
    config = config or AgrivisionConfig()
    labeller = labeller or MaskFolderLabeller(episode / layout.TRUTH_DIR / layout.CLASS_DIR, NAMES)
    runner = MapRunner(config, labeller, estimate_poses=estimate)
    source = runner.source(episode, None if estimate else episode / layout.TRUTH_DIR / TRAJECTORY_FILE)
    frames = list(runner.run(source))
    return runner, frames, runner.finish()


def test_known_poses_and_true_labels_give_the_true_class_per_voxel(tiny_greenhouse):
    runner, frames, semantic = _map(tiny_greenhouse)
    assert len(frames) > 80 and not runner.skipped
    # The camera mount came from the bag's static TF: 1 m above the base, 0.25 m ahead.
    np.testing.assert_allclose(runner.base_from_camera.translation, [0.25, 0.0, 1.0], atol=1e-9)
    keys, cls = _truth(tiny_greenhouse)
    row = key_index(keys, semantic.voxels.keys)
    known = row >= 0
    # Depth noise (a few mm) puts a few points into the voxel beside the surface: >= 97 % of
    # the map's voxels lie on the true surface, and >= 90 % of those carry its majority class
    # (boundary voxels hold two classes; seen: 0.99 and 0.95).
    assert known.mean() >= 0.97
    label = semantic.before.argmax(axis=1)
    assert np.mean(label[known] == cls[row[known]]) >= 0.90
    # Every probability row sums to one, before and after the traversal update.
    np.testing.assert_allclose(semantic.before.sum(axis=1), 1.0)
    np.testing.assert_allclose(semantic.after.sum(axis=1), 1.0)
    # Only the traversed voxels change.
    changed = np.any(semantic.before != semantic.after, axis=1)
    assert semantic.traversed.any() and not np.any(changed & ~semantic.traversed)


def test_soft_labels_sum_as_probabilities(tiny_greenhouse):
    class HalfSure:
        """Every pixel: 0.5 its true class, 0.5 split over the other two map classes."""

        names = NAMES

        def __init__(self, folder):
            self.masks = MaskFolderLabeller(folder, NAMES)

        def __call__(self, frame):
            mask = self.masks(frame)
            probs = np.full((4, *mask.shape), 0.25, np.float32)
            probs[0] = 0.0
            np.put_along_axis(probs, mask[None].astype(np.int64), 0.5, axis=0)
            return probs

    config = AgrivisionConfig(semantic_map=SemanticMapConfig(soft_labels=True))
    runner, _, semantic = _map(tiny_greenhouse, config, HalfSure(tiny_greenhouse / layout.TRUTH_DIR / "class"))
    counts = semantic.voxels.counts
    # The counts are sums of per-pixel probabilities: each voxel's total is its number of points.
    assert np.allclose(counts.sum(axis=1), np.round(counts.sum(axis=1)), atol=1e-3)
    probs = semantic.before
    np.testing.assert_allclose(probs.sum(axis=1), 1.0)
    assert probs.max() <= 0.5 + 1e-6 and probs.min() >= 0.25 - 1e-6


def test_slam_poses_stay_close_to_the_truth(tiny_greenhouse):
    from agrivision.evaluation.trajectory import ate_rmse
    from agrivision.io.trajectories import read_tum

    runner, frames, semantic = _map(tiny_greenhouse, estimate=True)
    truth = read_tum(tiny_greenhouse / layout.TRUTH_DIR / TRAJECTORY_FILE).positions
    est = np.array([p.translation for p in semantic.base_poses])
    assert len(est) == len(truth)
    # The first base pose is the map origin; the drive is ~9 m at 96 x 80 px (seen: ATE 0.05 m).
    np.testing.assert_allclose(est[0], [0, 0, 0], atol=1e-9)
    assert ate_rmse(est, truth - truth[0]) < 0.25


def _frame(rgb, depth, camera):
    return Frame(index=0, stamp_ns=1, name="000000", images={"rgb": rgb, "depth": depth},
                 cameras={"rgb": camera}, pose=SE3())


class _Constant:
    names = NAMES

    def __call__(self, frame):
        return np.full(frame.image("rgb").shape[:2], 2, np.uint8)


def test_bad_frames_are_skipped_with_their_reason():
    camera = PinholeCamera.from_fov(32, 24, np.radians(70.0))
    rgb = np.zeros((24, 32, 3), np.uint8)
    runner = MapRunner(AgrivisionConfig(), _Constant())
    frames = [_frame(rgb, np.ones((12, 16), np.float32), camera),
              _frame(rgb, np.full((24, 32), np.nan, np.float32), camera),
              _frame(rgb, np.full((24, 32), 2.0, np.float32), camera)]
    results = list(runner.run(frames))
    assert len(results) == 1 and results[0].points == 12 * 16  # every 2nd pixel in u and v
    reasons = [s.reason for s in runner.skipped]
    assert "depth 16x12 px is not the size of the colour image 32x24" in reasons[0]
    assert "no valid depth" in reasons[1]
    semantic = runner.finish()
    assert set(semantic.before.argmax(axis=1)) == {1}  # label 2 = tree = map class 1


def test_labels_without_the_map_classes_are_refused():
    class Rows:
        names = ("background", "crop", "lane")

        def __call__(self, frame):
            raise AssertionError("not called")

    with pytest.raises(ConfigError, match="need \\['building', 'tree', 'pavement'\\]"):
        MapRunner(AgrivisionConfig(), Rows())


def test_no_pose_source_is_refused(tiny_greenhouse):
    runner = MapRunner(AgrivisionConfig(), _Constant())
    with pytest.raises(ConfigError, match="no poses"):
        runner.source(tiny_greenhouse)
    with pytest.raises(ConfigError, match="one source of poses"):
        MapRunner(AgrivisionConfig(), _Constant(), estimate_poses=True).source(tiny_greenhouse, "poses.tum")


def test_a_pose_file_with_stamps_out_of_order_is_refused(tiny_greenhouse, tmp_path):
    from agrivision.errors import AgrivisionError

    bad = tmp_path / "poses.tum"
    bad.write_text("1514764801.0 0 0 0 0 0 0 1\n1514764800.5 0 0 0 0 0 0 1\n")
    with pytest.raises(AgrivisionError, match="increasing"):
        MapRunner(AgrivisionConfig(), _Constant()).source(tiny_greenhouse, bad)


def test_frames_beyond_a_gap_in_the_pose_file_are_skipped(tiny_greenhouse, tmp_path):
    truth = (tiny_greenhouse / layout.TRUTH_DIR / TRAJECTORY_FILE).read_text().splitlines()
    header, rows = truth[0], truth[1:]
    gapped = tmp_path / "gapped.tum"
    gapped.write_text("\n".join([header, *rows[:20], *rows[40:]]) + "\n")  # 2.5 s without poses
    labeller = MaskFolderLabeller(tiny_greenhouse / layout.TRUTH_DIR / "class", NAMES)
    runner = MapRunner(AgrivisionConfig(), labeller)
    source = runner.source(tiny_greenhouse, gapped)
    used = list(runner.run(source))
    assert len(source.skipped) >= 15 and len(used) == len(rows) - len(source.skipped)
    assert all("gap" in s.reason or "pose" in s.reason for s in source.skipped)
