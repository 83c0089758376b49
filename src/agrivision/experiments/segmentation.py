"""Seed 1 Table II: a segmentation CNN trained on automatic labels vs on ground truth.

Training data: one simulated strawberry row driven in both directions in a slalom; labels are
the automatic labels with GNSS, the automatic labels without GNSS, or the ground truth
(footprint truth under seed 1's 3-rows / 2-lanes rule). Test: a slalom on another row, scored
against its ground truth with the frequency-weighted IoU ignoring the background class (the
loss ignores class 0 too, so background pixels are "don't care" in training and scoring).
``training_labels.fw_iou`` scores the automatic labels themselves against the truth: seed 1's
central finding is that the CNN beats the labels it was trained on.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agrivision.config import AgrivisionConfig
from agrivision.errors import ConfigError
from agrivision.evaluation.segmentation import confusion_matrix, frequency_weighted_iou
from agrivision.experiments.common import (
    EpisodeTruth,
    check_output,
    episode_truth,
    experiment_config,
    simulate,
    write_results,
)
from agrivision.experiments.label_quality import field_model
from agrivision.io import episode as layout
from agrivision.io.masks import write_image, write_mask_png
from agrivision.io.rowmap import read_rowmap
from agrivision.learn.data import SegmentationDataset, resize_mask, split_train_val
from agrivision.learn.train import TrainConfig, load_checkpoint, predict, train
from agrivision.rowfollow.labelling import LabelRunner
from agrivision.sim.episode import EpisodeSpec
from agrivision.sources.frames import frame_source

PRESET = "strawberry-slalom"
TRAIN_ROW, TEST_ROW = 3, 1
#: Frames per training direction and test frames: quick / full (seed 1: 195 training frames
#: from one row in both directions, 46 test frames from another row).
QUICK_FRAMES, FULL_FRAMES = (20, 12), (98, 46)
QUICK_TRAIN = TrainConfig(model="tiny-unet", input_size=(96, 128), output_size=(96, 128),
                          epochs=8, batch_size=4, patience=3)
FULL_TRAIN = TrainConfig(model="segnet-resnet50")
LABEL_KINDS = ("auto_labels", "gt_labels", "without_gnss_labels")


def _frames(folder: Path) -> list[np.ndarray]:
    """The RGB images of an episode, through the frame source every pipeline reads."""
    config = AgrivisionConfig()
    return [f.image("rgb") for f in frame_source(folder, ("rgb",), config.topics, config.sync)]


def _fw_iou(truth: list[np.ndarray], pred: list[np.ndarray]) -> float:
    conf = sum(confusion_matrix(t, p, ignore_index=0) for t, p in zip(truth, pred, strict=True))
    return frequency_weighted_iou(conf)


@dataclass
class Prepared:
    """Training images / label folders and the test drive of Table II (and Table III)."""

    config: AgrivisionConfig
    train: TrainConfig
    data: Path
    labels: list[tuple[np.ndarray, np.ndarray]]
    test_folder: Path
    test_images: np.ndarray
    test_reference: list[np.ndarray]
    test_truth: EpisodeTruth


def train_config(quick: bool, model: str | None = None, epochs: int | None = None) -> TrainConfig:
    """The training setup of a quick / full run, with ``model`` and ``epochs`` replaced when given
    (validated: an unknown model name raises ``pydantic.ValidationError``)."""
    base = QUICK_TRAIN if quick else FULL_TRAIN
    update = {k: v for k, v in (("model", model), ("epochs", epochs)) if v is not None}
    return TrainConfig(**{**base.model_dump(), **update})


def prepare(out: Path, quick: bool, seed: int, frames: tuple[int, int] | None = None,
            epochs: int | None = None, model: str | None = None,
            training: bool = True) -> Generator[str, None, Prepared]:
    """Simulate the training row (both directions) and the test row, label them, write the
    image / label folders under ``out/data``; yields progress lines, returns :class:`Prepared`.

    ``frames`` (per training direction, test), ``epochs`` and ``model`` replace the quick / full
    defaults; ``training=False`` simulates the test row only (for an already trained model)."""
    config: AgrivisionConfig = experiment_config(quick)
    n_train, n_test = frames if frames is not None else (QUICK_FRAMES if quick else FULL_FRAMES)
    train_cfg = train_config(quick, model, epochs).model_copy(
        update={"image_size": (config.camera.height_px, config.camera.width_px)})
    rows_model = field_model(config)
    data = out / "data"
    labels_score: list[tuple[np.ndarray, np.ndarray]] = []
    for direction, name in ((1, "forward"), (-1, "backward")) if training else ():
        spec = EpisodeSpec(preset=PRESET, frames=n_train, seed=seed, row=TRAIN_ROW, direction=direction)
        folder = simulate(out, f"train_{name}", spec, config)
        truth = episode_truth(folder, config, rows_model)
        rowmap = read_rowmap(folder / layout.ROWMAP_FILE)
        auto = {lab.index: lab.mask for lab in LabelRunner(config, rowmap).label(folder)}
        blind = {lab.index: lab.mask for lab in LabelRunner(config, rowmap, use_gnss=False).label(folder)}
        for k, image in enumerate(_frames(folder)):
            if k not in auto:
                continue
            stem = f"{name}_{k:04d}"
            write_image(data / "images" / f"{stem}.png", image)
            write_mask_png(data / "auto_labels" / f"{stem}.png", auto[k])
            write_mask_png(data / "gt_labels" / f"{stem}.png", truth.reference[k])
            write_mask_png(data / "without_gnss_labels" / f"{stem}.png", blind[k])
            labels_score.append((truth.reference[k], auto[k]))
        yield f"training drive {name}: {len(auto)} labelled frames"
    test_folder = simulate(out, "test", EpisodeSpec(preset=PRESET, frames=n_test, seed=seed + 1,
                                                    row=TEST_ROW), config)
    test_truth = episode_truth(test_folder, config, rows_model)
    test_images = np.stack(_frames(test_folder))
    size = train_cfg.output_size
    test_ref = [resize_mask(m, size) for m in test_truth.reference]
    return Prepared(config, train_cfg, data, labels_score, test_folder, test_images, test_ref,
                    test_truth)


def train_on(prepared: Prepared, kind: str, out: Path, seed: int) -> tuple[torch.nn.Module, int]:
    """Train the CNN on the ``kind`` label folder; returns the best model and its epoch."""
    cfg = prepared.train.model_copy(update={"seed": seed})
    dataset = SegmentationDataset(prepared.data / "images", prepared.data / kind, size=cfg.input_size,
                                  mask_size=cfg.output_size, augment=True, seed=seed)
    train_ds, val_ds = split_train_val(dataset, seed=seed)
    result = train(cfg, train_ds, val_ds, out)
    best = result.best_path or result.last_path
    if best is None:
        raise ConfigError(f"{kind}: training wrote no checkpoint")
    net, _ = load_checkpoint(best)
    return net, result.best_epoch


def run(out: str | Path, quick: bool = False, seed: int = 0, frames: tuple[int, int] | None = None,
        epochs: int | None = None, model: str | None = None,
        labels: Sequence[str] = LABEL_KINDS) -> Iterator[str]:
    """Run Table II into ``out``; yields progress lines; writes metrics.json.

    ``frames`` (per training direction, test) and ``epochs`` narrow the run (tests); ``model``
    replaces the default network (quick: tiny-unet, full: segnet-resnet50); ``labels`` trains
    on only some of :data:`LABEL_KINDS` (one CNN each).
    """
    out = check_output(Path(out))
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    unknown = [k for k in labels if k not in LABEL_KINDS]
    if unknown or not labels:
        raise ConfigError(f"labels: expected some of {', '.join(LABEL_KINDS)}, got {list(labels)}")
    torch.manual_seed(seed)
    prepared = yield from prepare(out, quick, seed, frames, epochs, model)
    config, train_cfg, labels_score = prepared.config, prepared.train, prepared.labels
    test_images, test_ref = prepared.test_images, prepared.test_reference
    metrics: dict[str, Any] = {
        "training_labels": {"fw_iou": _fw_iou([t for t, _ in labels_score], [a for _, a in labels_score])},
    }
    for kind in labels:
        net, best_epoch = train_on(prepared, kind, out / "models" / kind, seed)
        pred = predict(net, test_images, input_size=train_cfg.input_size)
        metrics[kind] = {"fw_iou": _fw_iou(test_ref, list(pred)), "best_epoch": best_epoch}
        yield f"{kind}: test fwIoU {metrics[kind]['fw_iou']:.3f} (best epoch {best_epoch})"
    if "auto_labels" in metrics:
        metrics["cnn_beats_its_labels"] = bool(
            metrics["auto_labels"]["fw_iou"] > metrics["training_labels"]["fw_iou"])
    metrics["model"] = train_cfg.model
    metrics["frames"] = {"train": len(labels_score), "test": len(test_images)}
    write_results(out, metrics, config.model_copy(update={"train": train_cfg}),
                  experiment="segmentation")
    yield (f"training labels fwIoU {metrics['training_labels']['fw_iou']:.3f}; "
           f"wrote {out / 'metrics.json'}")
