"""Traversed voxels and the Bayes refinement of their labels (seed 2 Sec. IV-E, eq. 2).

The robot is a cuboid of ``length x width x height`` standing on its base frame (x forward,
y left, z up; the base origin at the centre of the cuboid's floor). Every voxel whose centre
lies inside the cuboid at one of the trajectory's poses has been traversed; for those, the
class probabilities become ``P(o | tau) = alpha P(tau | o) P(o)`` (eq. 2), with the
likelihoods of Table I (building 0.05, tree 0.6, pavement 0.05): a region the robot drove
through is more likely plants pushed aside than a wall or the floor.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import DataFormatError
from agrivision.geometry.transforms import SE3
from agrivision.mapping.voxels import FloatArray, KeyArray, key_index, voxel_centres


def traversed_voxels(poses: Sequence[SE3], robot_size_m: tuple[float, float, float],
                     voxel_size_m: float, floor_clearance_m: float = 0.0) -> KeyArray:
    """``(K, 3)`` sorted unique keys of the voxels whose centres lie inside the robot cuboid at
    any of ``poses`` (world-from-base); the cuboid spans ``floor_clearance_m`` to its height
    above the base (seed 2: from the floor, so floor voxels count as traversed)."""
    length, width, height = robot_size_m
    if min(robot_size_m) <= 0 or voxel_size_m <= 0:
        raise DataFormatError(f"robot_size_m {robot_size_m} and voxel_size_m {voxel_size_m}: expected > 0")
    corners = np.array([[x, y, z] for x in (-length / 2, length / 2) for y in (-width / 2, width / 2)
                        for z in (floor_clearance_m, height)])
    found = [np.zeros((0, 3), np.int64)]
    for pose in poses:
        world = pose.apply(corners)
        lo = np.floor(world.min(axis=0) / voxel_size_m).astype(np.int64)
        hi = np.floor(world.max(axis=0) / voxel_size_m).astype(np.int64)
        grid = np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(lo, hi, strict=True)],
                                    indexing="ij"), -1).reshape(-1, 3)
        local = pose.inverse().apply(voxel_centres(grid, voxel_size_m))
        inside = ((np.abs(local[:, 0]) <= length / 2) & (np.abs(local[:, 1]) <= width / 2)
                  & (local[:, 2] >= floor_clearance_m) & (local[:, 2] <= height))
        found.append(grid[inside])
    return np.unique(np.concatenate(found), axis=0)


def bayes_traversal_update(probabilities: ArrayLike, likelihood: ArrayLike) -> FloatArray:
    """Eq. 2: ``(K, C)`` posteriors ``alpha P(tau | o) P(o)`` of traversed voxels from their
    ``(K, C)`` priors and the ``(C,)`` traversal likelihoods."""
    prior = np.asarray(probabilities, dtype=np.float64)
    lik = np.asarray(likelihood, dtype=np.float64)
    if prior.ndim != 2 or lik.shape != (prior.shape[1],):
        raise DataFormatError(f"bayes update: priors {prior.shape} and likelihoods {lik.shape} do not match")
    post = prior * lik[None, :]
    total = post.sum(axis=1, keepdims=True)
    # A prior that is zero wherever the likelihood is non-zero cannot be updated: kept as is.
    return np.where(total > 0, post / np.where(total > 0, total, 1.0), prior)


def refine_by_traversal(keys: KeyArray, probabilities: ArrayLike, traversed: KeyArray,
                        likelihood: ArrayLike) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Apply :func:`bayes_traversal_update` to the map voxels (``(K, 3)`` ``keys``, any order,
    and their ``(K, C)`` ``probabilities``) whose keys are in the sorted, unique ``(T, 3)``
    ``traversed`` keys; returns the refined ``(K, C)`` probabilities and the ``(K,)`` mask of
    traversed map voxels.

    Only the map keys inside the traversed keys' bounding box are searched for, which is what
    keeps a long map with a short drive cheap; :meth:`LabelVoxelMap.refine
    <agrivision.mapping.voxels.LabelVoxelMap.refine>` looks the traversed keys up in the map's
    hash instead and costs nothing per map voxel beyond its probabilities.
    """
    probs = np.array(probabilities, dtype=np.float64, copy=True)
    k = np.asarray(keys, dtype=np.int64).reshape(-1, 3)
    table = np.asarray(traversed, dtype=np.int64).reshape(-1, 3)
    hit = np.zeros(len(k), bool)
    if len(k) and len(table):
        # Column by column: numpy compares three (K,) columns far faster than a (K, 3) array's rows.
        near = np.ones(len(k), bool)
        for j in range(3):
            col = k[:, j]
            near &= (col >= table[:, j].min()) & (col <= table[:, j].max())
        candidates = np.flatnonzero(near)
        hit[candidates] = key_index(table, k[candidates]) >= 0
    probs[hit] = bayes_traversal_update(probs[hit], likelihood)
    return probs, hit


__all__ = ["traversed_voxels", "bayes_traversal_update", "refine_by_traversal"]
