"""Sim-to-real: the row-segmentation CNN of Bakken et al. 2021 trained on simulated *automatic*
labels only, scored on real photos.

Training data: drives through the strawberry, sugar-beet and maize presets with randomised
appearance (:mod:`agrivision.sim.appearance`: textures, light, camera effects), randomised
plants (size, leaves, fold, droop, autumn leaves) and a randomised camera per drive (height,
tilt and the horizontal and vertical field of view drawn apart, so that photos of any aspect
ratio squeezed to the network's input look like some simulated camera). Each drive is
labelled the paper's way (:class:`~agrivision.rowfollow.labelling.LabelRunner`: the GNSS pose
on the surveyed row map, the field model projected into the image), never from the
simulator's truth; the CNN trains on those labels with strong augmentation
(``TrainConfig.augmentation = "strong"``).

Scoring (:mod:`agrivision.experiments.real_rows`), each beside a baseline that needs no
network: (a) Bakken et al.'s own strawberry frames against the labels agrivision projects
with the authors' calibration and pose (fwIoU, background ignored); (b) CRDLD's sugar-beet
photos (de Silva et al. 2023): the central crop row from the CNN's mask against the labelled
line; (c) Yang et al. 2023's maize photos: the followed row inside the labelled near box.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig, CameraConfig, FieldModelConfig, MountConfig, TrainConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.experiments import real_rows
from agrivision.experiments.common import check_output, simulate, write_results
from agrivision.geometry import PinholeCamera
from agrivision.io import episode as layout
from agrivision.io.atomic import write_text_atomic
from agrivision.io.masks import read_image, write_image, write_mask_png
from agrivision.io.rowmap import read_rowmap
from agrivision.learn.data import SegmentationDataset, resize_mask, split_train_val
from agrivision.learn.segmenter import load_segmenter
from agrivision.learn.train import load_checkpoint, train
from agrivision.rowfollow.labelling import LabelRunner
from agrivision.sim.episode import EpisodeSpec


@dataclass(frozen=True)
class CropDrives:
    """The randomised drives of one crop.

    Attributes:
        preset: the simulator preset (with appearance ranges).
        crop_width_m: the field model's crop-row width for its labels.
        crop_rows, lanes: rows and lanes labelled (Bakken et al.: the 3 middle rows, 2 lanes;
            narrow-row crops get 5 and 4 so the labels reach as far across as for strawberry).
        plants: field parameters drawn per drive, name -> (low, high).
    """

    preset: str
    crop_width_m: float
    crop_rows: int
    lanes: int
    plants: dict[str, tuple[float, float]]


#: What is randomised per drive, per crop. Strawberry canopies from sparse to a closed bed
#: (real beds are often fully covered and overhang the lanes); autumn leaves as Bakken et al.
#: Fig. 2; beet and maize from just emerged to large.
CROPS: tuple[CropDrives, ...] = (
    CropDrives("strawberry-slalom", 0.60, 3, 2,
               {"plant_size_m": (0.45, 0.85), "leaves_per_plant": (60, 120), "autumn_share": (0.0, 0.5),
                "autumn_colour_spread": (0.0, 1.0),
                "leaf_fold": (0.0, 0.5), "leaf_droop": (0.0, 0.4), "plant_height_m": (0.15, 0.3)}),
    CropDrives("sugar-beet", 0.20, 5, 4,
               {"plant_size_m": (0.15, 0.5), "leaves_per_plant": (6, 14), "leaf_fold": (0.1, 0.6),
                "leaf_droop": (0.0, 0.5), "plant_spacing_m": (0.12, 0.25), "lane_spacing_m": (0.45, 0.55),
                "weed_density_per_m2": (0.0, 6.0)}),
    CropDrives("maize", 0.16, 5, 4,
               {"plant_size_m": (0.2, 0.45), "leaves_per_plant": (4, 9), "leaf_fold": (0.1, 0.6),
                "leaf_droop": (0.2, 0.7), "plant_spacing_m": (0.15, 0.3), "lane_spacing_m": (0.5, 0.75),
                "lane_cover_density_per_m2": (100.0, 500.0)}),
)
#: Integer field parameters (drawn uniformly, then rounded).
INTEGER_PLANT_PARAMETERS = ("leaves_per_plant",)
#: Camera per drive: height (m), tilt below the horizon (deg), horizontal and vertical field of
#: view (deg), drawn apart: the three real cameras (a RealSense 55 x 43 deg at 0.96 m, 22 deg
#: down; CRDLD's Husky camera; handheld maize photos 16:9) all fall inside once squeezed.
CAMERA_HEIGHT_M = (0.6, 1.6)
CAMERA_TILT_DEG = (15.0, 40.0)
CAMERA_HFOV_DEG = (45.0, 80.0)
CAMERA_VFOV_DEG = (35.0, 60.0)
#: The plain ablation's camera: the autolabel RealSense (55.1 x 42.8 deg), the Thorvald mount.
PLAIN_CAMERA_FOV_DEG = (55.1, 42.8)
#: Where along the row a drive starts (m from the row's start in the driving direction).
DRIVE_START_M = (2.0, 15.0)


@dataclass(frozen=True)
class Setup:
    """A quick or full run: drives per crop, frames per drive, render and network sizes."""

    drives_per_crop: int
    frames_per_drive: int
    render_size: tuple[int, int]  # (W, H) of the simulated camera
    train: TrainConfig
    #: False: the ablation of today's simulator (the preset's appearance, plants and the
    #: Thorvald camera) with basic augmentation.
    randomise: bool = True


QUICK = Setup(drives_per_crop=3, frames_per_drive=8, render_size=(160, 120),
              train=TrainConfig(model="lraspp-mobilenetv3", input_size=(120, 160), output_size=(120, 160),
                                epochs=12, batch_size=8, patience=4, augmentation="strong",
                                optimizer="adam"))
#: The full run renders at 320x240 (downsampled to the input: edges anti-aliased as a real
#: camera's) and trains at 240x180, which a 2-core CPU trains in about 45 s per epoch.
FULL = Setup(drives_per_crop=12, frames_per_drive=10, render_size=(320, 240),
             train=TrainConfig(model="lraspp-mobilenetv3", input_size=(180, 240), output_size=(180, 240),
                               epochs=40, batch_size=8, patience=8, augmentation="strong",
                               optimizer="adam"))


def _draw_drive(crop: CropDrives, rng: np.random.Generator
                ) -> tuple[dict[str, object], MountConfig, tuple[float, float]]:
    """Field overrides, camera mount and (hfov, vfov) in degrees of one drive."""
    overrides: dict[str, object] = {}
    for name, (lo, hi) in crop.plants.items():
        value = float(rng.uniform(lo, hi))
        overrides[name] = int(round(value)) if name in INTEGER_PLANT_PARAMETERS else value
    mount = MountConfig(height_m=float(rng.uniform(*CAMERA_HEIGHT_M)),
                        tilt_down_deg=float(rng.uniform(*CAMERA_TILT_DEG)))
    fov = (float(rng.uniform(*CAMERA_HFOV_DEG)), float(rng.uniform(*CAMERA_VFOV_DEG)))
    return overrides, mount, fov


def _camera_file(folder: Path, size: tuple[int, int], fov_deg: tuple[float, float]) -> Path:
    """A camera_info YAML of a ``size = (W, H)`` camera with the given horizontal and vertical
    field of view (non-square pixels when they do not match the aspect ratio)."""
    w, h = size
    fx = (w / 2) / np.tan(np.radians(fov_deg[0]) / 2)
    fy = (h / 2) / np.tan(np.radians(fov_deg[1]) / 2)
    camera = PinholeCamera(float(fx), float(fy), (w - 1) / 2, (h - 1) / 2, w, h)
    path = folder / "camera_info.yaml"
    write_text_atomic(path, yaml.safe_dump(camera.to_camera_info_dict("sim_camera"), sort_keys=False))
    return path


def simulate_training_set(out: Path, setup: Setup, seed: int) -> Iterator[str]:
    """Simulate and auto-label every drive into ``out/data/{images,auto_labels}``; yields
    progress lines. Frames the labeller skips (no GNSS pose yet) are left out."""
    rng = np.random.default_rng([seed, 18])
    data = out / "data"
    cameras = out / "cameras"
    for crop in CROPS:
        kept = 0
        for k in range(setup.drives_per_crop):
            overrides, mount, fov = _draw_drive(crop, rng)
            name = f"{crop.preset}_{k:02d}"
            (cameras / name).mkdir(parents=True, exist_ok=True)
            if not setup.randomise:  # the same draws, so the drives' seeds match the randomised run's
                overrides, mount, fov = {}, MountConfig(), PLAIN_CAMERA_FOV_DEG
            calibration = _camera_file(cameras / name, setup.render_size, fov)
            config = AgrivisionConfig(
                camera=CameraConfig(width_px=setup.render_size[0], height_px=setup.render_size[1],
                                    calibration=calibration),
                mount=mount,
                field_model=FieldModelConfig(crop_width_m=crop.crop_width_m, crop_rows=crop.crop_rows,
                                             lanes=crop.lanes))
            spec = EpisodeSpec(preset=crop.preset, frames=setup.frames_per_drive,
                               seed=int(rng.integers(2**31)), direction=int(rng.choice([-1, 1])),
                               start_x_m=float(rng.uniform(*DRIVE_START_M)),
                               randomise_appearance=setup.randomise, field_overrides=overrides)
            folder = simulate(out, name, spec, config)
            labels = LabelRunner(config, read_rowmap(folder / layout.ROWMAP_FILE)).label(folder)
            for label in labels:
                stem = f"{name}_{label.index:04d}"
                write_image(data / "images" / f"{stem}.png", label.image)
                write_mask_png(data / "auto_labels" / f"{stem}.png", label.mask)
                kept += 1
        kind = "randomised" if setup.randomise else "plain"
        yield f"{crop.preset}: {setup.drives_per_crop} {kind} drives, {kept} auto-labelled frames"


def segmenter(checkpoint: str | Path) -> real_rows.Segment:
    """The callable the real-data scores take, through the model loader ``agrivision segment``
    ships (:func:`~agrivision.learn.segmenter.load_segmenter`: a torch checkpoint or an ONNX
    file): an ``(H, W, 3)`` photo resized to the network's input, its mask resized back
    (nearest) to ``(H, W)`` (``agrivision segment --resize``: real photos are of another size
    than the simulated training images, on purpose)."""
    model = load_segmenter(checkpoint)

    def segment(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
        return resize_mask(model(rgb[None])[0], rgb.shape[:2])

    return segment


#: CRDLD images scored by a quick run (of those in ../shared/datasets).
QUICK_CRDLD_IMAGES = 30
#: Dataset folders of the three scores.
STRAWBERRY_DATA, CRDLD_DATA, MAIZE_DATA = "autolabel_strawberry", "crdld", "maize_rows_roi"


def score_real(segment: real_rows.Segment, datasets: Path, out: Path, crdld_limit: int | None
               ) -> tuple[dict[str, Any], list[str]]:
    """The three real-data scores under ``out``, on the first ``crdld_limit`` CRDLD photos
    (None: all); a dataset folder that is absent is skipped and listed."""
    scores: tuple[tuple[str, str, Callable[[Path], dict[str, Any]]], ...] = (
        ("strawberry", STRAWBERRY_DATA, lambda root: real_rows.score_strawberry(segment, root, out)),
        ("crdld", CRDLD_DATA, lambda root: real_rows.score_crdld(segment, root, out, limit=crdld_limit)),
        ("maize", MAIZE_DATA, lambda root: real_rows.score_maize(segment, root, out)))
    metrics: dict[str, Any] = {}
    skipped: list[str] = []
    for key, folder, score in scores:
        root = datasets / folder
        if not root.is_dir():
            skipped.append(f"{key}: {root} not found")
            continue
        metrics[key] = score(root)
    return metrics, skipped


def train_on_auto_labels(out: Path, setup: Setup, seed: int) -> Generator[str, None, dict[str, Any]]:
    """Train the CNN on ``out/data``'s auto-labelled frames into ``out/model``; yields a progress
    line, returns the training summary (frames, best epoch, validation loss / mIoU, checkpoint)."""
    torch.manual_seed(seed)
    cfg = setup.train
    dataset = SegmentationDataset(out / "data" / "images", out / "data" / "auto_labels",
                                  size=cfg.input_size, mask_size=cfg.output_size, augment=True,
                                  augmentation=cfg.augmentation, seed=seed)
    train_ds, val_ds = split_train_val(dataset, seed=seed)
    result = train(cfg, train_ds, val_ds, out / "model")
    best = result.best_path or result.last_path
    if best is None:
        raise ConfigError(f"{out / 'model'}: training wrote no checkpoint")
    best_record = result.history[result.best_epoch - 1] if result.best_epoch else {}
    yield (f"trained {cfg.model} on {len(dataset)} auto-labelled frames (best epoch {result.best_epoch}, "
           f"validation mIoU {best_record.get('val_miou', float('nan')):.3f})")
    return {"frames": len(dataset), "best_epoch": result.best_epoch, "best_val_loss": result.best_val_loss,
            "val_miou": best_record.get("val_miou", float("nan")), "epochs_run": len(result.history),
            "checkpoint": str(best)}


def finetune_on_straight(checkpoint: Path, datasets: Path, out: Path, epochs: int, seed: int) -> Path:
    """Fine-tune ``checkpoint`` on one real auto-labelled frame, ``straight.png`` of Bakken et
    al.'s data (its label projected with the authors' calibration, pose 0, 0), the way a user
    fine-tunes with ``agrivision train --init``; returns the new checkpoint. ``slalom.png``
    stays held out. The one frame is also the validation set (nothing else is labelled), so
    the run takes all ``epochs``."""
    root = datasets / STRAWBERRY_DATA
    image = read_image(root / "data" / "straight.png")
    label = real_rows.strawberry_projector(root).project(0.0, 0.0)
    data = out / "finetune" / "data"
    write_image(data / "images" / "straight.png", image)
    write_mask_png(data / "auto_labels" / "straight.png", label)
    _, meta = load_checkpoint(checkpoint)
    cfg: TrainConfig = meta["config"].model_copy(update={"epochs": epochs, "patience": epochs, "seed": seed})
    dataset = SegmentationDataset(data / "images", data / "auto_labels", size=cfg.input_size,
                                  mask_size=cfg.output_size, augment=True, augmentation=cfg.augmentation,
                                  seed=seed)
    result = train(cfg, dataset, dataset.with_augment(False), out / "finetune" / "model", init=checkpoint)
    if result.last_path is None:
        raise ConfigError(f"{out / 'finetune' / 'model'}: fine-tuning wrote no checkpoint")
    return result.last_path


def run(out: str | Path, datasets: str | Path, quick: bool = False, seed: int = 0,
        drives_per_crop: int | None = None, frames_per_drive: int | None = None,
        epochs: int | None = None, checkpoint: str | Path | None = None,
        finetune_epochs: int = 0, crdld_images: int | None = None, plain: bool = False) -> Iterator[str]:
    """Train on randomised simulated drives' automatic labels and score on real photos; yields
    progress lines; writes metrics.json, the model and the overlays into ``out``.

    Args:
        out: experiment folder.
        datasets: the folder holding ``autolabel_strawberry``, ``crdld`` and ``maize_rows_roi``.
        quick: small images, few drives and epochs, 30 CRDLD images.
        seed: seeds the drives, the appearance draws and the training.
        drives_per_crop, frames_per_drive, epochs: narrow the run (tests).
        checkpoint: score this model (torch or ONNX) instead of training one.
        finetune_epochs: also fine-tune the model on ``straight.png`` for this many epochs
            (:func:`finetune_on_straight`) and score it on ``slalom.png`` (``strawberry_finetuned``).
        crdld_images: score the first this many CRDLD photos (default: all; quick: 30).
        plain: the ablation: drives with the presets' fixed appearance, plants and camera, basic
            augmentation (the recipe before domain randomisation); same drives and seeds otherwise.
    """
    out = check_output(Path(out))
    datasets = Path(datasets)
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    for name, value in (("drives_per_crop", drives_per_crop), ("frames_per_drive", frames_per_drive),
                        ("epochs", epochs)):
        if value is not None and value < 1:
            raise ConfigError(f"{name}: expected >= 1, got {value}")
    if finetune_epochs < 0:
        raise ConfigError(f"finetune_epochs: expected >= 0, got {finetune_epochs}")
    if crdld_images is not None and crdld_images < 1:
        raise ConfigError(f"crdld_images: expected >= 1, got {crdld_images}")
    crdld_limit = crdld_images if crdld_images is not None else QUICK_CRDLD_IMAGES if quick else None
    base = QUICK if quick else FULL
    train_cfg = base.train.model_copy(update={"seed": seed, "epochs": epochs or base.train.epochs,
                                              **({"augmentation": "basic"} if plain else {})})
    setup = Setup(drives_per_crop or base.drives_per_crop, frames_per_drive or base.frames_per_drive,
                  base.render_size, train_cfg, randomise=not plain)
    metrics: dict[str, Any] = {}
    if checkpoint is None:
        yield from simulate_training_set(out, setup, seed)
        metrics["training"] = yield from train_on_auto_labels(out, setup, seed)
        checkpoint = Path(metrics["training"]["checkpoint"])
    scores, skipped = score_real(segmenter(checkpoint), datasets, out, crdld_limit)
    metrics.update(scores)
    if finetune_epochs and "strawberry" in scores:
        tuned = finetune_on_straight(Path(checkpoint), datasets, out, finetune_epochs, seed)
        tuned_scores = real_rows.score_strawberry(segmenter(tuned), datasets / STRAWBERRY_DATA,
                                                  out / "finetune")
        metrics["strawberry_finetuned"] = {"fw_iou": tuned_scores["fw_iou"], "epochs": finetune_epochs,
                                           "frames": 1, "checkpoint": str(tuned)}
    metrics["checkpoint"] = str(checkpoint)
    metrics["recipe"] = "plain" if plain else "randomised"
    metrics["skipped_datasets"] = skipped
    config_used = load_checkpoint(checkpoint)[1]["config"] if Path(checkpoint).suffix == ".pt" else train_cfg
    metrics["model"] = config_used.model
    write_results(out, metrics, AgrivisionConfig(train=config_used), experiment="sim_to_real")
    for line in skipped:
        yield f"skipped {line}"
    yield summary(metrics)
    yield f"wrote {out / 'metrics.json'}"


def summary(metrics: dict[str, Any]) -> str:
    """One line of the scores against their baselines."""
    parts = []
    if "strawberry" in metrics:
        s = metrics["strawberry"]
        parts.append(f"strawberry fwIoU {s['fw_iou']:.3f} (baseline {s['baseline']['fw_iou']:.3f})")
    if "strawberry_finetuned" in metrics:
        parts.append(f"after fine-tuning on straight.png {metrics['strawberry_finetuned']['fw_iou']:.3f}")
    if "crdld" in metrics:
        c, b = metrics["crdld"], metrics["crdld"]["baseline"]
        parts.append(f"CRDLD central row {c['right_row_fraction']:.0%}, |angle| median "
                     f"{c['angle_deg_median']:.2f} deg (baseline {b['right_row_fraction']:.0%}, "
                     f"{b['angle_deg_median']:.2f} deg)")
    if "maize" in metrics:
        m, b = metrics["maize"], metrics["maize"]["baseline"]
        parts.append(f"maize followed row inside the near box {m['inside_fraction']:.0%} "
                     f"(baseline {b['inside_fraction']:.0%})")
    if not parts:
        raise DataFormatError("no real dataset found: nothing was scored")
    return "; ".join(parts)
