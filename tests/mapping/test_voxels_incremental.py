"""The incremental (hash-based) voxel map: a known scene's exact voxels and classes, frame by
frame equal to all at once (dense boxes, scattered frames, NaNs, empty frames, growth), soft
labels, lookup, the eq. 2 refinement through the map's hash, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from agrivision.errors import DataFormatError
from agrivision.mapping.traversal import refine_by_traversal
from agrivision.mapping.voxels import LabelVoxelMap, voxel_centres, voxel_keys

CLASSES = ("building", "tree", "pavement")
LIKELIHOOD = (0.05, 0.6, 0.05)  # Table I


def _sorted(keys: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Order-independent view of a map: its keys sorted lexicographically, values alongside."""
    order = np.lexsort(np.asarray(keys).T[::-1])
    return np.asarray(keys)[order], np.asarray(values)[order]


def _reference(points: np.ndarray, weights: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """The former algorithm (np.unique over all keys, sorted), as the expected histograms."""
    valid = np.all(np.isfinite(points), axis=1)
    keys, inverse = np.unique(voxel_keys(points[valid], size), axis=0, return_inverse=True)
    counts = np.zeros((len(keys), weights.shape[1]))
    np.add.at(counts, inverse.reshape(-1), weights[valid])
    return keys, counts


def test_known_scene_exact_voxels_and_classes():
    """A floor row (pavement), a wall column (building) and a plant (tree, with a few wrong
    labels): every voxel holds 10 points around its centre, the majority its class."""
    rng = np.random.default_rng(0)
    truth = {(x, 0, 0): 2 for x in range(-3, 4)}
    truth.update({(4, 0, z): 0 for z in range(0, 5)})
    truth.update({(0, 1, 1): 1, (1, 1, 1): 1})
    points, labels = [], []
    for key, cls in truth.items():
        centre = voxel_centres([key], 0.2)[0]
        points.append(centre + rng.uniform(-0.09, 0.09, (10, 3)))
        wrong = [(cls + 1) % 3] * 3 if cls == 1 else []
        labels.append([cls] * (10 - len(wrong)) + wrong)
    m = LabelVoxelMap(0.2, CLASSES)
    m.integrate(np.concatenate(points), labels=np.concatenate(labels))
    assert len(m) == len(truth) == len({tuple(k) for k in m.keys.tolist()})
    got = dict(zip(map(tuple, m.keys.tolist()), m.probabilities().argmax(axis=1).tolist(), strict=True))
    assert got == truth
    np.testing.assert_array_equal(m.counts.sum(axis=1), 10)
    np.testing.assert_allclose(m.probabilities()[m.index_of([[0, 1, 1]])[0]], [0, 0.7, 0.3])


@pytest.mark.parametrize("soft", [False, True])
def test_frame_by_frame_equals_all_at_once(soft):
    rng = np.random.default_rng(1)
    frames = [rng.uniform(-2.0, 2.0, (700, 3)) + [0.5 * k, 0.0, 0.0] for k in range(8)]
    frames[2][::7, 1] = np.nan  # no depth return
    frames.append(np.zeros((0, 3)))  # an empty frame
    frames.append(rng.uniform(-50.0, 50.0, (300, 3)) * [1e3, 1e2, 1.0])  # scattered: sorted, not dense
    frames.append(np.array([[8e7, -8e7, 1.0], [-8e7, 8e7, -1.0], [0.1, 0.1, 0.1]]))  # > 2**62 cells
    if soft:
        weights = [rng.dirichlet(np.ones(3), len(f)) for f in frames]
        weights[0][:5] = 0.0  # zero probabilities still create their voxels
    else:
        weights = [np.eye(3)[rng.integers(0, 3, len(f))] for f in frames]
    m = LabelVoxelMap(0.2, CLASSES)
    for points, w in zip(frames, weights, strict=True):
        if soft:
            m.integrate(points, probabilities=w)
        else:
            m.integrate(points, labels=w.argmax(axis=1) if len(w) else np.zeros(0, np.int64))
    all_points, all_weights = np.concatenate(frames), np.concatenate(weights)
    expected_keys, expected_counts = _reference(all_points, all_weights, 0.2)
    keys, counts = _sorted(m.keys, m.counts)
    np.testing.assert_array_equal(keys, expected_keys)
    np.testing.assert_allclose(counts, expected_counts, rtol=1e-12, atol=1e-12)
    # The same points in one call give the same map.
    once = LabelVoxelMap(0.2, CLASSES)
    once.integrate(all_points, probabilities=all_weights)
    keys, counts = _sorted(once.keys, once.counts)
    np.testing.assert_array_equal(keys, expected_keys)
    np.testing.assert_allclose(counts, expected_counts, rtol=1e-12, atol=1e-12)
    # Every key of every point is found, at its own row.
    keys = voxel_keys(all_points[np.all(np.isfinite(all_points), axis=1)], 0.2)
    rows = m.index_of(keys)
    assert np.all(rows >= 0) and np.array_equal(m.keys[rows], keys)


def test_soft_labels_sum_to_the_input():
    rng = np.random.default_rng(2)
    points = rng.uniform(0.0, 0.4, (500, 3))  # 8 voxels
    probs = rng.dirichlet(np.ones(3), 500)
    m = LabelVoxelMap(0.2, CLASSES)
    m.integrate(points[:250], probabilities=probs[:250])
    m.integrate(points[250:], probabilities=probs[250:])
    assert len(m) == 8
    np.testing.assert_allclose(m.probabilities().sum(axis=1), 1.0)
    rows = m.index_of(voxel_keys(points, 0.2))
    for r in range(len(m)):
        np.testing.assert_allclose(m.counts[r], probs[rows == r].sum(axis=0))
    np.testing.assert_allclose(m.counts.sum(), 500.0)


def test_index_of_growth_views_and_empty_map():
    m = LabelVoxelMap(0.2, CLASSES)
    m.integrate(np.zeros((0, 3)), labels=np.zeros(0, np.int64))
    assert len(m) == 0 and m.keys.shape == (0, 3) and m.counts.shape == (0, 3)
    assert m.probabilities().shape == (0, 3)
    assert m.index_of([[0, 0, 0]]).tolist() == [-1]
    probs, hit = m.refine([[0, 0, 0]], LIKELIHOOD)
    assert probs.shape == (0, 3) and hit.shape == (0,)
    # 20 frames of 1000 new voxels each: rows and hash grow past their first allocation.
    grid = np.stack(np.meshgrid(np.arange(10), np.arange(10), np.arange(10), indexing="ij"), -1).reshape(-1, 3)
    for k in range(20):
        m.integrate(voxel_centres(grid + [10 * k, 0, 0], 0.2), labels=np.full(1000, k % 3))
    assert len(m) == 20000
    first_rows = m.index_of(grid + [30, 0, 0])  # the 4th frame's voxels: rows 3000 .. 3999
    assert sorted(first_rows.tolist()) == list(range(3000, 4000))
    np.testing.assert_array_equal(m.counts[first_rows], np.tile([0.0, 0.0, 0.0], (1000, 1)) + [1, 0, 0])
    assert m.index_of([[200, 0, 0], [-1, 0, 0], [0, 0, 2**40]]).tolist() == [-1, -1, -1]
    with pytest.raises(ValueError):
        m.counts[0, 0] = 5.0  # read-only views: the map's state changes through integrate only


def test_refine_changes_exactly_the_traversed_voxels_by_eq2():
    m = LabelVoxelMap(0.2, CLASSES)
    # Voxel (0,0,0): 1 building 1 tree 2 pavement; (1,0,0): 2 building 2 tree; (5,5,5): tree.
    pts = voxel_centres([[0, 0, 0]] * 4 + [[1, 0, 0]] * 4 + [[5, 5, 5]], 0.2)
    m.integrate(pts, labels=[0, 1, 2, 2, 0, 0, 1, 1, 1])
    before = m.probabilities()
    # Traversed: (1,0,0), (0,0,0) twice, and a voxel not in the map; unsorted.
    traversed = np.array([[1, 0, 0], [9, 9, 9], [0, 0, 0], [0, 0, 0]])
    after, hit = m.refine(traversed, LIKELIHOOD)
    rows = m.index_of([[0, 0, 0], [1, 0, 0], [5, 5, 5]])
    assert hit[rows].tolist() == [True, True, False] and hit.sum() == 2
    # (0.25 * 0.05, 0.25 * 0.6, 0.5 * 0.05) / 0.1875 and (0.5 * 0.05, 0.5 * 0.6, 0) / 0.325.
    np.testing.assert_allclose(after[rows[0]], np.array([0.0125, 0.15, 0.025]) / 0.1875)
    np.testing.assert_allclose(after[rows[1]], np.array([0.025, 0.3, 0.0]) / 0.325)
    np.testing.assert_array_equal(after[rows[2]], before[rows[2]])
    # One pseudo-count per class first: (2, 2, 3) / 7 for (0,0,0).
    after_prior, _ = m.refine(traversed, LIKELIHOOD, prior_count=1.0)
    post = np.array([2, 2, 3]) / 7 * LIKELIHOOD
    np.testing.assert_allclose(after_prior[rows[0]], post / post.sum())
    # The key-array function gives the same (it wants the traversed keys sorted and unique).
    old_after, old_hit = refine_by_traversal(m.keys, before, np.unique(traversed, axis=0), LIKELIHOOD)
    np.testing.assert_allclose(old_after, after)
    np.testing.assert_array_equal(old_hit, hit)
    with pytest.raises(DataFormatError, match="do not match"):
        m.refine(traversed, (0.5, 0.5))


def test_bad_input_is_named():
    m = LabelVoxelMap(0.2, CLASSES)
    with pytest.raises(DataFormatError, match="either labels or probabilities"):
        m.integrate(np.zeros((2, 3)), labels=[0, 1], probabilities=np.ones((2, 3)) / 3)
    with pytest.raises(DataFormatError, match=r"labels: expected class indices 0..2, got -1..0"):
        m.integrate(np.zeros((2, 3)), labels=np.array([0, -1]))
    with pytest.raises(DataFormatError, match=r"probabilities: expected shape \(2, 3\)"):
        m.integrate(np.zeros((2, 3)), probabilities=np.ones((2, 2)))
    with pytest.raises(DataFormatError, match="probabilities: expected finite values >= 0"):
        m.integrate(np.zeros((1, 3)), probabilities=np.array([[-0.1, 0.6, 0.5]]))
    with pytest.raises(DataFormatError, match=r"points: expected shape \(N, 3\)"):
        m.integrate(np.zeros((2, 3, 1)), labels=np.array([0, 1]))
    with pytest.raises(DataFormatError, match=r"points: expected \|p\| / voxel_size_m < 2\*\*31"):
        m.integrate(np.array([[1e9, 0.0, 0.0]]), labels=[0])
    with pytest.raises(DataFormatError, match="classes: expected at least one class"):
        LabelVoxelMap(0.2, ())
    assert len(m) == 0  # nothing was added by the refused calls
