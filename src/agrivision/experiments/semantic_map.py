"""Seed 2's label refinement by traversal (Tables III and IV) in a simulated greenhouse aisle,
scored against the true class of every voxel.

A robot drives along the aisle of :mod:`agrivision.sim.greenhouse` with a forward RGB-D
camera; every frame's labelled points go into a 0.2 m :class:`LabelVoxelMap` through the true
poses (no SLAM yet). The labels come from the renderer's classes passed through a
**label-noise model standing in for SegNet** (not built yet): in 8x8 px blocks, plant pixels
are called building with probability ``TREE_AS_BUILDING`` — the failure seed 2 targets, plants
over the path seen as obstacles — and every class is swapped at random with a small rate.
The voxels inside the robot cuboid along the drive are then refined by eq. 2.

Reported like the paper (over the traversed voxels): how many voxels whose most probable
label was building or pavement turned to tree (Table III), and the mean probability of each
class before and after (Table IV); and, because the simulator knows each voxel's true class
(the majority class of its noise-free points), the share of traversed voxels whose most
probable label is right, before and after, overall and per true class. Variants: the paper's
(``prior_count`` 0, cuboid from the floor), pseudo-counts (Sec. VI's remedy for zero
histograms), and a cuboid that leaves the floor voxels out.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig, SemanticMapConfig
from agrivision.errors import ConfigError
from agrivision.experiments.common import check_output, write_results
from agrivision.geometry import SE3, Mount, PinholeCamera
from agrivision.mapping.traversal import refine_by_traversal, traversed_voxels
from agrivision.mapping.voxels import LabelVoxelMap
from agrivision.sim.greenhouse import GREENHOUSE_CLASS_IDS, GreenhouseSpec, build_greenhouse
from agrivision.sim.render import Lighting, Renderer, SensorModel

#: Robot drive: speed (m/s) and frame rate along the aisle centre line.
SPEED_M_S, FRAME_RATE_HZ = 0.3, 6.0
#: Forward RGB-D camera on the robot (ours): image size, field of view, height, tilt.
IMAGE_SIZE, HFOV_DEG, CAMERA_HEIGHT_M, TILT_DOWN_DEG = (320, 240), 70.0, 1.0, 15.0
#: Label noise (stand-in for SegNet): block size, plant -> building rate, random swaps.
NOISE_BLOCK_PX, TREE_AS_BUILDING, RANDOM_SWAP = 8, 0.35, 0.05
#: Every this many pixels (in u and v) go into the map.
PIXEL_STRIDE = 2
#: Variants of the refinement: (name, prior_count, floor_clearance_m).
VARIANTS = (("paper", 0.0, 0.0), ("pseudo_counts", 1.0, 0.0), ("floor_clearance", 0.0, 0.15))


def noisy_labels(classes: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.int64]:
    """``(H, W)`` class indices 0..2 (building, tree, pavement; -1 = sky) from the renderer's
    class ids, with the block-wise label noise of the module docstring."""
    h, w = classes.shape
    truth = classes.astype(np.int64) - 1
    bh, bw = -(-h // NOISE_BLOCK_PX), -(-w // NOISE_BLOCK_PX)

    def blocks(p: float) -> NDArray[np.bool_]:
        hit = rng.random((bh, bw)) < p
        return np.kron(hit, np.ones((NOISE_BLOCK_PX, NOISE_BLOCK_PX), bool))[:h, :w]

    tree = GREENHOUSE_CLASS_IDS["tree"] - 1
    out = truth.copy()
    out[(truth == tree) & blocks(TREE_AS_BUILDING)] = GREENHOUSE_CLASS_IDS["building"] - 1
    swap = blocks(RANDOM_SWAP) & (truth >= 0)
    out[swap] = rng.integers(0, 3, int(swap.sum()))
    return out


def _drive(length_m: float) -> list[SE3]:
    step = SPEED_M_S / FRAME_RATE_HZ
    return [SE3.from_rpy((x, 0.0, 0.0)) for x in np.arange(0.3, length_m - 0.5, step)]


def run(out: str | Path, quick: bool = False, seed: int = 0) -> Iterator[str]:
    """Build the map along the aisle, refine it, score it; yields progress; writes
    metrics.json and the config."""
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    out = check_output(Path(out))
    config = AgrivisionConfig()
    cfg = config.semantic_map
    spec = GreenhouseSpec(length_m=5.0 if quick else 12.0)
    house = build_greenhouse(spec, seed)
    renderer = Renderer(house.scene)
    camera = PinholeCamera.from_fov(*IMAGE_SIZE, np.radians(HFOV_DEG))
    mount = Mount.tilted(height=CAMERA_HEIGHT_M, tilt_down=np.radians(TILT_DOWN_DEG))
    rng = np.random.default_rng(seed)
    noisy = LabelVoxelMap(cfg.voxel_size_m, cfg.classes)
    truth = LabelVoxelMap(cfg.voxel_size_m, cfg.classes)
    poses = _drive(spec.length_m)
    grid = camera.pixel_grid()[::PIXEL_STRIDE, ::PIXEL_STRIDE]
    for k, base in enumerate(poses):
        view = base @ mount.base_from_optical
        r = renderer.render(camera, view, Lighting(shadows=False), SensorModel(), rng)
        labels = noisy_labels(r.class_id, rng)[::PIXEL_STRIDE, ::PIXEL_STRIDE].reshape(-1)
        true = (r.class_id.astype(np.int64) - 1)[::PIXEL_STRIDE, ::PIXEL_STRIDE].reshape(-1)
        depth = r.depth[::PIXEL_STRIDE, ::PIXEL_STRIDE].reshape(-1)
        seen = (depth > 0) & (true >= 0)
        points = view.apply(camera.unproject(grid.reshape(-1, 2)[seen], depth[seen]))
        noisy.integrate(points, labels=labels[seen])
        truth.integrate(points, labels=true[seen])
        if (k + 1) % 30 == 0:
            yield f"frame {k + 1}/{len(poses)}: {len(noisy)} voxels"
    true_class = truth.counts.argmax(axis=1)  # same keys: both maps received the same points
    metrics: dict[str, object] = {"frames": len(poses), "voxels": len(noisy), "quick": quick, "seed": seed}
    for name, prior, clearance in VARIANTS:
        variant = SemanticMapConfig(**{**cfg.model_dump(), "prior_count": prior,
                                       "floor_clearance_m": clearance})
        metrics[name] = score_refinement(noisy, true_class, poses, variant)
    write_results(out, metrics, config, experiment="semantic_map")
    plot_map(out / "map_views.png", noisy, true_class, poses)
    paper = metrics["paper"]
    assert isinstance(paper, dict)
    yield (f"{paper['traversed_voxels']} traversed voxels; {paper['turned_to_tree']} of "
           f"{paper['building_or_pavement_before']} building / pavement turned to tree; accuracy "
           f"{paper['accuracy_before']:.3f} -> {paper['accuracy_after']:.3f}; wrote {out / 'metrics.json'}")


#: Colours of the map views by class index (building, tree, pavement).
CLASS_COLOURS = ("tab:grey", "tab:green", "tab:orange")


def plot_map(path: Path, noisy: LabelVoxelMap, true_class: NDArray[np.int64], poses: list[SE3]) -> None:
    """Top and side views of the voxel map: each voxel's most probable label from the noisy
    labels (before refinement) beside its true class, with the robot's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agrivision.mapping.voxels import voxel_centres

    centres = voxel_centres(noisy.keys, noisy.voxel_size_m)
    labelled = noisy.counts.argmax(axis=1)
    path_xy = np.array([p.translation for p in poses])
    fig, axes = plt.subplots(2, 2, figsize=(11, 5.5), sharex=True)
    for col, (classes, title) in enumerate(((labelled, "most probable label (noisy labels)"),
                                            (true_class, "true class"))):
        for row, (axis, name) in enumerate(((1, "y (m)"), (2, "z (m)"))):
            ax = axes[row, col]
            for c, colour in enumerate(CLASS_COLOURS):
                sel = classes == c
                ax.scatter(centres[sel, 0], centres[sel, axis], s=4, c=colour, label=noisy.classes[c])
            ax.plot(path_xy[:, 0], path_xy[:, axis], "r-", lw=1, label="robot path")
            ax.set_ylabel(name)
            ax.set_title(f"{title}: {'top' if row == 0 else 'side'} view", fontsize=9)
        axes[1, col].set_xlabel("x along the aisle (m)")
    axes[0, 0].legend(fontsize=7, markerscale=3, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def score_refinement(noisy: LabelVoxelMap, true_class: NDArray[np.int64], poses: list[SE3],
                     cfg: SemanticMapConfig) -> dict[str, object]:
    """Tables III / IV and truth-based accuracies of one refinement variant."""
    before = noisy.probabilities(cfg.prior_count)
    traversed = traversed_voxels(poses, cfg.robot_size_m, cfg.voxel_size_m, cfg.floor_clearance_m)
    after, hit = refine_by_traversal(noisy.keys, before, traversed, cfg.traversable_likelihood)
    tree = cfg.classes.index("tree")
    label_before, label_after = before[hit].argmax(axis=1), after[hit].argmax(axis=1)
    truth_hit = true_class[hit]
    non_tree = label_before != tree
    scores: dict[str, object] = {
        "traversed_voxels": int(hit.sum()),
        "building_or_pavement_before": int(non_tree.sum()),
        "turned_to_tree": int((non_tree & (label_after == tree)).sum()),
        "proportion_turned": float((non_tree & (label_after == tree)).sum() / max(1, non_tree.sum())),
        "mean_probability_before": dict(zip(cfg.classes, before[hit].mean(axis=0).tolist(), strict=True)),
        "mean_probability_after": dict(zip(cfg.classes, after[hit].mean(axis=0).tolist(), strict=True)),
        "accuracy_before": float((label_before == truth_hit).mean()) if hit.any() else float("nan"),
        "accuracy_after": float((label_after == truth_hit).mean()) if hit.any() else float("nan"),
        "map_accuracy_before": float((before.argmax(axis=1) == true_class).mean()),
        "map_accuracy_after": float((after.argmax(axis=1) == true_class).mean()),
    }
    for i, name in enumerate(cfg.classes):
        sel = truth_hit == i
        scores[f"true_{name}"] = {"voxels": int(sel.sum()),
                                  "right_before": float((label_before[sel] == i).mean()) if sel.any() else None,
                                  "right_after": float((label_after[sel] == i).mean()) if sel.any() else None}
    return scores
