"""Matsuzaki et al. 2018 end to end in a simulated greenhouse: Tables III / IV, ATE, voxel-class
accuracy and a planning table, scored against the simulator's truth.

1. **Data.** Training drives (other seeds) write images with their true class masks; the test
   drive (``seed``) is a rosbag2 of a loop through the aisles (:mod:`agrivision.sim.greenhouse_drive`).
2. **Learned labels** (Sec. IV-C): a segmentation network (``agrivision train``'s
   :func:`agrivision.learn.train.train`, ``weights=None``) for background / building / tree /
   pavement, trained on the training drives.
3. **Maps**, each by :class:`agrivision.mapping.runner.MapRunner` (the runner ``agrivision map``
   ships): rows

   * ``main``: estimated poses (RGB-D SLAM: odometry, loop closure, pose graph; anchored at the
     true start pose, the robot's dock) and the network's argmax labels: the goal row;
   * ``soft``: the same with the network's softmax summed into the voxels (Sec. VI);
   * ``true_poses``: the network's labels on the true trajectory;
   * ``reference``: true poses and the label-noise model that stood in for SegNet before
     (plant pixels called building in 8x8 px blocks with probability 0.35, random swaps 5 %).

4. **Scores** per row over the traversed voxels (inside the robot cuboid along the *true* drive
   for the truth, along the row's own poses for the refinement): Table III (labels the
   refinement changes; whether each change is right by the true voxel class), Table IV (mean class
   probabilities before / after), the goal figures (share of traversed truly-plant voxels that were
   mislabelled and end labelled tree; truly-structure voxels flipped to tree), voxel-class accuracy
   before / after; ATE of the estimated trajectory.
5. **Planning**: start / goal pairs on the true drive whose only route runs through plants (no
   path when plant cells are obstacles in the truth, one when they may be crossed); the share our
   planner solves on the ``main`` row's refined cost map, the share a plain occupancy planner
   solves on the same map, and the paths that pass a truly-structure cell.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agrivision.classes import GREENHOUSE_CLASS_IDS
from agrivision.config import AgrivisionConfig, SemanticMapConfig, TrainConfig
from agrivision.errors import AgrivisionError, ConfigError
from agrivision.evaluation.segmentation import confusion_matrix, iou_per_class
from agrivision.evaluation.trajectory import ate_rmse, path_length
from agrivision.experiments.common import check_output, write_results
from agrivision.geometry import SE3
from agrivision.io import episode as layout
from agrivision.io.masks import read_mask_png
from agrivision.io.ply import read_ply
from agrivision.io.trajectories import read_tum
from agrivision.mapping.costmap import CostMap, cost_map_from_voxels, occupancy_cost_map
from agrivision.mapping.planning import path_cells_in, plan_path
from agrivision.mapping.runner import (
    MapRunner,
    MaskFolderLabeller,
    SegmenterLabeller,
    SemanticMap,
)
from agrivision.mapping.slam import RgbdSlam  # noqa: F401  (imported with the config it reads)
from agrivision.mapping.traversal import traversed_voxels
from agrivision.mapping.voxels import key_index
from agrivision.sim.greenhouse import GreenhouseSpec
from agrivision.sim.greenhouse_drive import (
    IMAGES_DIR,
    TRAJECTORY_FILE,
    VOXEL_TRUTH_FILE,
    GreenhouseDriveSpec,
    simulate_greenhouse,
)

#: Label noise (stand-in for SegNet in the reference row): block size, plant -> building, random swaps.
NOISE_BLOCK_PX, TREE_AS_BUILDING, RANDOM_SWAP = 8, 0.35, 0.05
#: Label ids of the masks and the network: background, then the paper's classes.
LABEL_NAMES = ("background", "building", "tree", "pavement")
#: Seeds of the training drives: far from any test seed.
TRAIN_SEED_BASE = 1000
#: Every this many frames of a training drive is a training image.
TRAIN_EVERY = 3


def noisy_labels(classes: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.int64]:
    """``(H, W)`` class indices 0..2 (building, tree, pavement; -1 = background) from the
    renderer's class ids, with the block-wise label noise of the module docstring."""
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


class NoisyMaskLabeller(MaskFolderLabeller):
    """The reference row's labels: the true masks through :func:`noisy_labels`."""

    def __init__(self, folder: Path, seed: int) -> None:
        super().__init__(folder, LABEL_NAMES)
        self.rng = np.random.default_rng(seed)

    def __call__(self, frame: Any) -> NDArray[np.generic]:
        return (noisy_labels(super().__call__(frame), self.rng) + 1).astype(np.uint8)


#: Drive, image, training and planning sizes: the full run, ``--quick`` and the test suite's.
SIZES: dict[str, dict[str, Any]] = {
    "full": {"length_m": 12.0, "image_size": (512, 424), "train_drives": 2, "epochs": 12,
             "input_size": (160, 192), "pairs": 50, "curtains": 2, "speed_m_s": 0.4},
    "quick": {"length_m": 4.0, "image_size": (192, 160), "train_drives": 1, "epochs": 4,
              "input_size": (80, 96), "pairs": 12, "curtains": 1, "speed_m_s": 0.4},
    "test": {"length_m": 2.0, "image_size": (96, 80), "train_drives": 1, "epochs": 2,
             "input_size": (40, 48), "pairs": 4, "curtains": 1, "speed_m_s": 0.8},
}


def drive_spec(size: str) -> GreenhouseDriveSpec:
    """The simulated drive of a run of ``size`` (:data:`SIZES`)."""
    s = SIZES[size]
    base = GreenhouseDriveSpec()
    house = GreenhouseSpec(**{**base.greenhouse.model_dump(), "length_m": s["length_m"],
                              "curtains_per_aisle": s["curtains"]})
    return GreenhouseDriveSpec(greenhouse=house, image_size=s["image_size"], speed_m_s=s["speed_m_s"])


def run(out: str | Path, quick: bool = False, seed: int = 0, size: str | None = None) -> Iterator[str]:
    """Simulate, train, map four ways, score and plan; yields progress; writes metrics.json,
    the config and map_views.png. ``size`` (:data:`SIZES`) overrides ``quick``."""
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    size = size or ("quick" if quick else "full")
    if size not in SIZES:
        raise ConfigError(f"size: expected one of {', '.join(SIZES)}, got '{size}'")
    out = check_output(Path(out))
    sizes = SIZES[size]
    spec = drive_spec(size)
    episodes = out / "episodes"
    started = time.perf_counter()
    test = episodes / f"test_{seed}"
    kept = kept_drive(test, spec, seed)
    if not kept:
        simulate_greenhouse(spec, test, seed=seed, overwrite=True)
    frames, distance = drive_length(test)
    yield f"test drive: {frames} frames, {distance:.1f} m" + (" (kept from an earlier run)" if kept else "")
    train_dirs = []
    for k in range(sizes["train_drives"]):
        folder = episodes / f"train_{k}"
        train_seed = TRAIN_SEED_BASE + 10 * seed + k
        if not kept_drive(folder, spec, train_seed):
            kept = False
            simulate_greenhouse(spec, folder, seed=train_seed, overwrite=True, training_images=True)
        train_dirs.append(folder)
    yield f"{len(train_dirs)} training drives in {time.perf_counter() - started:.0f} s"
    checkpoint, train_metrics = train_segmenter(out / "segmenter", train_dirs, sizes, seed, keep=kept)
    yield f"segmenter: {checkpoint} (val loss {train_metrics['best_val_loss']:.3f})"

    config = AgrivisionConfig()
    from agrivision.learn.segmenter import load_segmenter

    segmenter = load_segmenter(checkpoint)
    metrics: dict[str, Any] = {"quick": quick, "size": size, "seed": seed, "frames": frames,
                               "distance_m": distance, "train": train_metrics,
                               "segmentation": score_segmentation(segmenter, test)}
    truth_keys, truth_class = read_truth_voxels(test)
    true_poses = true_base_poses(test)
    start_pose = true_poses[0]
    rows = {
        "main": (SegmenterLabeller(segmenter), True),
        "soft": (SegmenterLabeller(segmenter, soft=True), True),
        "true_poses": (SegmenterLabeller(segmenter), False),
        "reference": (NoisyMaskLabeller(test / layout.TRUTH_DIR / layout.CLASS_DIR, seed), False),
    }
    maps: dict[str, SemanticMap] = {}
    for name, (labeller, estimate) in rows.items():
        cfg = config.model_copy(deep=True)
        if name == "soft":
            cfg = AgrivisionConfig(**{**config.model_dump(), "semantic_map": {
                **config.semantic_map.model_dump(), "soft_labels": True}})
        tic = time.perf_counter()
        semantic, points, frames_used = build_map(cfg, labeller, test, estimate, start_pose)
        seconds = time.perf_counter() - tic
        maps[name] = semantic
        row = score_map(semantic, truth_keys, truth_class, true_poses, cfg.semantic_map)
        row.update({"frames_used": frames_used, "seconds": seconds, "points": points})
        if estimate:
            row.update(trajectory_scores(semantic, true_poses))
            row["slam"] = semantic.slam
        metrics[name] = row
        yield (f"{name}: {row['voxels']} voxels; traversed plant mislabelled -> tree "
               f"{row['traversed']['plant_corrected_share']:.3f}; structure flipped "
               f"{row['traversed']['structure_flipped']}; accuracy {row['accuracy_before']:.3f} -> "
               f"{row['accuracy_after']:.3f}" + (f"; ATE {row['ate_m']:.3f} m" if estimate else ""))
    main = metrics["main"]
    metrics["traversed"] = main["traversed"]
    metrics["ate_m"] = main["ate_m"]
    metrics["ate_share_of_distance"] = main["ate_share_of_distance"]
    metrics["planning"] = planning_table(maps["main"], truth_keys, truth_class, true_poses, config,
                                         sizes["pairs"], seed)
    for name in ("soft", "true_poses"):  # the same pairs (same seed) on the other maps
        metrics[name]["planning"] = planning_table(maps[name], truth_keys, truth_class, true_poses, config,
                                                   sizes["pairs"], seed)
    write_results(out, metrics, config, experiment="semantic_map")
    plot_map(out / "map_views.png", maps["main"], truth_keys, truth_class, true_poses, config.semantic_map)
    p = metrics["planning"]
    yield (f"planning: ours {p['solved_share']:.2f} of {p['pairs']} plant-covered routes, occupancy "
           f"{p['occupancy_solved_share']:.2f}, through structure {p['paths_through_structure']}; "
           f"wrote {out / 'metrics.json'}")


def kept_drive(folder: Path, spec: GreenhouseDriveSpec, seed: int) -> bool:
    """Whether ``folder`` holds a complete drive of ``spec`` and ``seed`` from an earlier run
    (rendering takes minutes: a rerun keeps it)."""
    import yaml

    from agrivision.io.runs import is_complete_run

    if not (is_complete_run(folder) and (folder / layout.SCENE_FILE).is_file()):
        return False
    scene = yaml.safe_load((folder / layout.SCENE_FILE).read_text())
    return bool(scene.get("seed") == seed and scene.get("spec") == spec.model_dump(mode="json"))


def drive_length(episode: Path) -> tuple[int, float]:
    """Frames and distance (m) of a drive, from its true trajectory."""
    poses = true_base_poses(episode)
    return len(poses), path_length([p.translation for p in poses])


def train_segmenter(out: Path, drives: list[Path], sizes: dict[str, Any], seed: int, keep: bool = False
                    ) -> tuple[Path, dict[str, Any]]:
    """Train the greenhouse segmentation network on every :data:`TRAIN_EVERY`-th image of the
    training drives (the images and class masks ``agrivision sim greenhouse --training-images``
    writes); the same training ``agrivision train`` runs. With ``keep``, a network an earlier run
    trained with the same config on the same (kept) drives is used again."""
    import json
    import shutil

    from torch.utils.data import ConcatDataset

    from agrivision.learn.data import SegmentationDataset, split_train_val
    from agrivision.learn.train import train

    cfg = TrainConfig(model="tiny-unet", num_classes=len(LABEL_NAMES), class_names=LABEL_NAMES,
                      input_size=sizes["input_size"], output_size=sizes["input_size"], optimizer="adam",
                      epochs=sizes["epochs"], patience=3, seed=seed, batch_size=8)
    meta_path = out / "experiment_training.json"
    if keep and meta_path.is_file() and (out / "best.pt").is_file():
        meta = json.loads(meta_path.read_text())
        if meta.get("config") == cfg.model_dump(mode="json") and meta.get("drives") == [d.name for d in drives]:
            return out / "best.pt", {**meta["metrics"], "kept": True}
    sets = []
    for drive in drives:
        subset = drive / "train_subset"
        (subset / "images").mkdir(parents=True, exist_ok=True)
        (subset / "masks").mkdir(parents=True, exist_ok=True)
        for image in sorted((drive / IMAGES_DIR).glob("*.png"))[::TRAIN_EVERY]:
            shutil.copyfile(image, subset / "images" / image.name)
            mask = drive / layout.TRUTH_DIR / layout.CLASS_DIR / image.name
            shutil.copyfile(mask, subset / "masks" / image.name)
        sets.append(SegmentationDataset(subset / "images", subset / "masks", size=cfg.input_size,
                                        mask_size=cfg.output_size, augment=True, seed=seed,
                                        num_classes=cfg.num_classes, cache=True))
    dataset = ConcatDataset(sets)
    train_ds, val_ds = split_train_val(dataset, seed=seed)
    tic = time.perf_counter()
    result = train(cfg, train_ds, val_ds, out)
    if result.best_path is None:
        raise AgrivisionError(f"{out}: training wrote no checkpoint")
    metrics = {"images": len(dataset), "epochs": len(result.history), "best_epoch": result.best_epoch,
               "best_val_loss": result.best_val_loss, "seconds": time.perf_counter() - tic, "model": cfg.model}
    meta_path.write_text(json.dumps({"config": cfg.model_dump(mode="json"), "drives": [d.name for d in drives],
                                     "metrics": metrics}))
    return result.best_path, metrics


def score_segmentation(segmenter: Any, episode: Path, every: int = 10) -> dict[str, Any]:
    """Pixel IoU of the network on every ``every``-th image of the test drive against its truth."""
    import cv2

    from agrivision.config import TopicsConfig
    from agrivision.sources.frames import FrameSource

    cm = np.zeros((len(LABEL_NAMES), len(LABEL_NAMES)), np.int64)
    for frame in FrameSource(episode, {"rgb": TopicsConfig().rgb}):
        if frame.index % every:
            continue
        truth = read_mask_png(episode / layout.TRUTH_DIR / layout.CLASS_DIR / f"{frame.name}.png")
        pred = segmenter(frame.image("rgb")[None])[0]
        pred = cv2.resize(pred, truth.shape[::-1], interpolation=cv2.INTER_NEAREST)
        cm += confusion_matrix(truth, pred, len(LABEL_NAMES))
    iou = iou_per_class(cm)
    return {"iou": {n: float(v) for n, v in zip(LABEL_NAMES, iou, strict=True)},
            "miou_classes": float(np.nanmean(iou[1:]))}


def read_truth_voxels(episode: Path) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Sorted ``(K, 3)`` truth voxel keys and their class index (0 building, 1 tree, 2 pavement)."""
    import yaml

    ply = read_ply(episode / layout.TRUTH_DIR / VOXEL_TRUTH_FILE)
    size = float(yaml.safe_load((episode / layout.SCENE_FILE).read_text())["truth_voxel_size_m"])
    keys = np.floor(np.asarray(ply["points"], np.float64) / size).astype(np.int64)
    cls = np.asarray(ply["class"], np.int64).reshape(-1)
    order = np.lexsort(keys.T[::-1])
    return keys[order], cls[order]


def true_base_poses(episode: Path) -> list[SE3]:
    traj = read_tum(episode / layout.TRUTH_DIR / TRAJECTORY_FILE)
    return [SE3.from_quat(p, q) for p, q in zip(traj.positions, traj.quats_xyzw, strict=True)]


def build_map(config: AgrivisionConfig, labeller: Any, episode: Path, estimate: bool, start: SE3
              ) -> tuple[SemanticMap, int, int]:
    """One row's map by the shipped runner; returns it, the points integrated and frames used."""
    runner = MapRunner(config, labeller, estimate_poses=estimate, initial_pose=start if estimate else None)
    source = runner.source(episode, None if estimate else episode / layout.TRUTH_DIR / TRAJECTORY_FILE)
    frames = list(runner.run(source))
    return runner.finish(), sum(f.points for f in frames), len(frames)


def voxel_truth(keys: NDArray[np.int64], truth_keys: NDArray[np.int64], truth_class: NDArray[np.int64]
                ) -> NDArray[np.int64]:
    """True class index of each map voxel key (-1: no true surface there)."""
    row = key_index(truth_keys, keys)
    return np.where(row >= 0, truth_class[np.maximum(row, 0)], -1)


def score_map(semantic: SemanticMap, truth_keys: NDArray[np.int64], truth_class: NDArray[np.int64],
              true_poses: list[SE3], cfg: SemanticMapConfig) -> dict[str, Any]:
    """Tables III / IV, the goal figures and accuracies of one map (module docstring, step 4)."""
    classes = cfg.classes
    tree, building = classes.index("tree"), classes.index("building")
    keys = semantic.voxels.keys
    true = voxel_truth(keys, truth_keys, truth_class)
    hit = semantic.traversed
    before, after = semantic.before.argmax(axis=1), semantic.after.argmax(axis=1)
    b, a, t = before[hit], after[hit], true[hit]
    changed = b != a
    known = true >= 0
    mislabelled_plant = (t == tree) & (b != tree)
    traversed = {
        "voxels": int(hit.sum()),
        "changed": int(changed.sum()),
        "changed_share": float(changed.mean()) if hit.any() else float("nan"),
        "changes_right": int((changed & (a == t)).sum()),
        "changes_wrong": int((changed & (a != t) & (t >= 0)).sum()),
        "turned_to_tree": int(((b != tree) & (a == tree)).sum()),
        "building_or_pavement_before": int((b != tree).sum()),
        "plant_mislabelled_before": int(mislabelled_plant.sum()),
        "plant_corrected_share": float((mislabelled_plant & (a == tree)).sum() / mislabelled_plant.sum())
        if mislabelled_plant.any() else float("nan"),
        "structure_flipped": int(((t == building) & (b != tree) & (a == tree)).sum()),
        "mean_probability_before": dict(zip(classes, semantic.before[hit].mean(axis=0).tolist(), strict=True)),
        "mean_probability_after": dict(zip(classes, semantic.after[hit].mean(axis=0).tolist(), strict=True)),
    }
    for i, name in enumerate(classes):
        sel = t == i
        traversed[f"true_{name}"] = {"voxels": int(sel.sum()),
                                     "right_before": float((b[sel] == i).mean()) if sel.any() else None,
                                     "right_after": float((a[sel] == i).mean()) if sel.any() else None}
    truly_traversed = key_index(traversed_voxels(true_poses, cfg.robot_size_m, cfg.voxel_size_m,
                                                 cfg.floor_clearance_m), keys) >= 0
    return {"voxels": len(keys), "voxels_with_truth": int(known.sum()), "traversed": traversed,
            "traversed_by_truth": int(truly_traversed.sum()),
            "accuracy_before": float((before[known] == true[known]).mean()),
            "accuracy_after": float((after[known] == true[known]).mean()),
            "traversed_accuracy_before": _share(b[t >= 0] == t[t >= 0]),
            "traversed_accuracy_after": _share(a[t >= 0] == t[t >= 0])}


def _share(right: NDArray[np.bool_]) -> float:
    """Share of True (NaN for none)."""
    return float(right.mean()) if right.size else float("nan")


def trajectory_scores(semantic: SemanticMap, true_poses: list[SE3]) -> dict[str, Any]:
    """ATE (aligned RMSE of the base positions) and its share of the distance driven, and the
    unaligned end-point error (the loop returns to its start)."""
    est = np.array([p.translation for p in semantic.base_poses])
    ref = np.array([p.translation for p in true_poses[:len(est)]])
    ate = ate_rmse(est, ref)
    distance = path_length(ref)
    return {"ate_m": ate, "ate_share_of_distance": ate / distance if distance > 0 else float("nan"),
            "ate_unaligned_m": ate_rmse(est, ref, align=False),
            "end_error_m": float(np.linalg.norm(est[-1] - ref[-1]))}


def truth_cost_maps(truth_keys: NDArray[np.int64], truth_class: NDArray[np.int64], config: AgrivisionConfig
                    ) -> tuple[CostMap, CostMap]:
    """The truth's semantic cost map (plants crossable) and its occupancy map (plants obstacles)."""
    c = len(config.semantic_map.classes)
    onehot = np.eye(c)[truth_class]
    size = config.semantic_map.voxel_size_m
    return (cost_map_from_voxels(truth_keys, onehot, config.semantic_map.classes, size, config.cost_map),
            occupancy_cost_map(truth_keys, size, config.cost_map))


def planning_table(semantic: SemanticMap, truth_keys: NDArray[np.int64], truth_class: NDArray[np.int64],
                   true_poses: list[SE3], config: AgrivisionConfig, n_pairs: int, seed: int) -> dict[str, Any]:
    """Module docstring, step 5: pairs of true drive positions that only plants separate."""
    sm, cm_cfg = config.semantic_map, config.cost_map
    truth_semantic, truth_occupancy = truth_cost_maps(truth_keys, truth_class, config)
    ours = cost_map_from_voxels(semantic.voxels.keys, semantic.after, sm.classes, sm.voxel_size_m, cm_cfg)
    occupancy = occupancy_cost_map(semantic.voxels.keys, sm.voxel_size_m, cm_cfg)
    rng = np.random.default_rng(seed)
    xy = np.array([p.translation[:2] for p in true_poses])
    pairs: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    tries = 0
    while len(pairs) < n_pairs and tries < 40 * n_pairs:
        tries += 1
        i, j = rng.choice(len(xy), 2, replace=False)
        try:
            plan_path(truth_semantic, xy[i], xy[j], cm_cfg)
        except AgrivisionError:
            continue  # not reachable even through plants (e.g. a truth cell the inflation closes)
        try:
            plan_path(truth_occupancy, xy[i], xy[j], cm_cfg)
            continue  # a plant-free route exists: not a plant-covered route
        except AgrivisionError:
            pairs.append((xy[i], xy[j]))
    solved = occupancy_solved = through_structure = 0
    lengths = []
    for start, goal in pairs:
        try:
            path = plan_path(ours, start, goal, cm_cfg)
        except AgrivisionError:
            path = None
        if path is not None:
            hits = path_cells_in(path, truth_semantic)
            through_structure += int(hits > 0)
            solved += int(hits == 0)
            lengths.append(path.length_m)
        try:
            plan_path(occupancy, start, goal, cm_cfg)
            occupancy_solved += 1
        except AgrivisionError:
            pass
    n = len(pairs)
    return {"pairs": n, "pair_draws": tries, "solved_share": solved / n if n else float("nan"),
            "occupancy_solved_share": occupancy_solved / n if n else float("nan"),
            "paths_through_structure": through_structure,
            "mean_path_length_m": float(np.mean(lengths)) if lengths else float("nan")}


#: Colours of the map views by class index (building, tree, pavement).
CLASS_COLOURS = ("tab:grey", "tab:green", "tab:orange")


def plot_map(path: Path, semantic: SemanticMap, truth_keys: NDArray[np.int64], truth_class: NDArray[np.int64],
             true_poses: list[SE3], cfg: SemanticMapConfig) -> None:
    """Top views of the main row's map: most probable label after refinement beside the true
    class, with the true and estimated drives."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agrivision.mapping.voxels import voxel_centres

    centres = voxel_centres(semantic.voxels.keys, cfg.voxel_size_m)
    labelled = semantic.after.argmax(axis=1)
    true = voxel_truth(semantic.voxels.keys, truth_keys, truth_class)
    above = centres[:, 2] > 0.2  # the floor would hide everything in a top view
    truth_xy = np.array([p.translation[:2] for p in true_poses])
    est_xy = np.array([p.translation[:2] for p in semantic.base_poses])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharex=True, sharey=True)
    for ax, classes, title in ((axes[0], labelled, "most probable label after refinement (learned labels, "
                                "SLAM poses)"), (axes[1], true, "true class")):
        for c, colour in enumerate(CLASS_COLOURS):
            sel = (classes == c) & above
            ax.scatter(centres[sel, 0], centres[sel, 1], s=3, c=colour, label=cfg.classes[c])
        ax.plot(truth_xy[:, 0], truth_xy[:, 1], "k-", lw=1, label="true drive")
        ax.plot(est_xy[:, 0], est_xy[:, 1], "r--", lw=1, label="estimated drive")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal")
    axes[0].set_ylabel("y (m)")
    axes[0].legend(fontsize=7, markerscale=3, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
