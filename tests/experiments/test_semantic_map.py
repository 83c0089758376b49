"""Matsuzaki et al. 2018 end to end on the smallest simulated greenhouse: the experiment runs the
shipped runner for every row and its metrics hold what the issue asks, with truth-checked values."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agrivision.errors import ConfigError
from agrivision.experiments import semantic_map
from agrivision.sim.greenhouse import GREENHOUSE_CLASS_IDS


def test_noise_model_only_confuses_what_it_says():
    rng = np.random.default_rng(0)
    classes = np.full((240, 320), GREENHOUSE_CLASS_IDS["tree"], np.uint8)
    classes[:, :160] = GREENHOUSE_CLASS_IDS["pavement"]
    classes[:8] = 0  # background stays -1
    noisy = semantic_map.noisy_labels(classes, rng)
    tree = noisy[8:, 160:]
    # Tree blocks called building: 35 % plus the random swaps' share (5 % x 1/3).
    assert np.mean(tree == 0) == pytest.approx(semantic_map.TREE_AS_BUILDING + semantic_map.RANDOM_SWAP / 3,
                                               abs=0.05)
    pavement = noisy[8:, :160]
    assert np.mean(pavement != 2) == pytest.approx(semantic_map.RANDOM_SWAP * 2 / 3, abs=0.03)
    assert np.all(noisy[:8] == -1)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("semantic_map")
    lines = list(semantic_map.run(out, seed=0, size="test"))
    return out, lines, json.loads((out / "metrics.json").read_text())


def test_every_row_and_the_goal_keys_are_measured(tiny_run):
    out, lines, m = tiny_run
    assert "wrote" in lines[-1] and (out / "map_views.png").is_file()
    for key in ("traversed.plant_corrected_share", "traversed.structure_flipped", "ate_m",
                "ate_share_of_distance", "planning.solved_share", "planning.occupancy_solved_share",
                "planning.paths_through_structure"):
        assert key in m, key
    for row in ("main", "soft", "true_poses", "reference"):
        assert m[f"{row}.frames_used"] == m["frames"] > 80
        assert m[f"{row}.voxels"] > 1000
        probs = [m[f"{row}.traversed.mean_probability_after.{c}"] for c in ("building", "tree", "pavement")]
        assert sum(probs) == pytest.approx(1.0)
    assert m["segmentation.iou.building"] > 0.3  # 2 epochs on 96 x 80 images: a weak but real network


def test_reference_row_refines_like_the_paper(tiny_run):
    _, _, m = tiny_run
    # True poses and the noise model (35 % of plant blocks called building): the traversal update
    # turns the traversed plant voxels to tree and no truly-structure voxel flips.
    r = "reference.traversed"
    assert m[f"{r}.plant_mislabelled_before"] >= 1
    assert m[f"{r}.plant_corrected_share"] >= 0.8
    assert m[f"{r}.structure_flipped"] == 0
    assert m[f"{r}.mean_probability_after.tree"] > m[f"{r}.mean_probability_before.tree"]
    assert m["reference.accuracy_before"] > 0.85


def test_estimated_poses_are_scored_against_the_truth(tiny_run):
    _, _, m = tiny_run
    assert 0 < m["ate_m"] < 0.5
    assert m["ate_share_of_distance"] == pytest.approx(m["ate_m"] / m["distance_m"], rel=0.05)
    # The learned labels on the true drive: 2 epochs on 96 x 80 px are weak but far above
    # the 1/3 of chance (seen 0.57).
    assert m["true_poses.accuracy_before"] > 0.45


def test_planning_pairs_are_plant_only_routes(tiny_run):
    _, _, m = tiny_run
    assert m["planning.pairs"] >= 1
    # Each share counts whole pairs.
    for key in ("planning.solved_share", "planning.occupancy_solved_share"):
        assert m[key] * m["planning.pairs"] == pytest.approx(round(m[key] * m["planning.pairs"]))
    assert m["planning.paths_through_structure"] == 0


def test_bad_seed_and_size():
    with pytest.raises(ConfigError, match="seed"):
        list(semantic_map.run("unused", seed=-1))
    with pytest.raises(ConfigError, match="size"):
        list(semantic_map.run("unused", size="huge"))
