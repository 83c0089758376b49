"""Training of the crop-row segmentation CNN (seed 1 Sec. III-B), checkpoints, prediction.

Seed 1's setup: categorical cross-entropy "ignoring the zero class" (here
``torch.nn.CrossEntropyLoss(ignore_index=0)``: pixels labelled background contribute neither
loss nor gradient), Adadelta, and early stopping that keeps the epoch with the lowest validation
loss. The validation mean IoU is over crop and lane (:func:`agrivision.evaluation.segmentation.mean_iou`),
scored on the pixels whose label is not 0, the same pixels the loss sees.

Determinism: the model is initialised after ``torch.manual_seed(seed)``; epoch ``e`` shuffles
with a ``torch.Generator`` seeded ``seed + e`` and draws augmentations from ``(seed, e, index)``
(:meth:`agrivision.learn.data.SegmentationDataset.set_epoch`); ``num_workers=0``. A run resumed
from ``last.pt`` therefore repeats the uninterrupted run on the same machine.

Checkpoints (``torch.save`` of a dict, written atomically): ``model_state``,
``optimizer_state``, ``epoch`` (completed epochs, 1-based), ``best_epoch``, ``best_val_loss``,
``epochs_since_best``, ``history``, ``config`` (the :class:`TrainConfig` as a dict: model name,
sizes, ...), ``class_names`` and ``init_checkpoint`` (the checkpoint a fine-tuning run started
from, or None). ``last.pt`` is written after every epoch, ``best.pt`` whenever the validation
loss improves; ``history.csv`` (one row per completed epoch) beside them lets a long run be
watched with any CSV reader.

Fine-tuning (``train(..., init=CKPT)``): the model starts from the weights of another run's
checkpoint of the same network, class count and output size (e.g. trained on simulated labels,
then tuned on a few real automatically labelled frames); the optimizer starts fresh and the
epochs count from 0.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import ValidationError
from torch import nn
from torch.utils.data import DataLoader, Dataset

from agrivision.config import TrainConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.evaluation.segmentation import confusion_matrix, mean_iou
from agrivision.io.atomic import atomic_path, write_text_atomic
from agrivision.learn.data import CLASS_NAMES, preprocess
from agrivision.learn.models import build_model

#: Class whose pixels the loss ignores (seed 1: "ignoring the zero class").
IGNORE_CLASS = 0
#: File names of the checkpoints in the output folder.
LAST_CHECKPOINT = "last.pt"
BEST_CHECKPOINT = "best.pt"
HISTORY_FILE = "history.csv"
#: Columns of ``history.csv`` (the keys of one :attr:`TrainResult.history` record).
HISTORY_COLUMNS: tuple[str, ...] = ("epoch", "train_loss", "val_loss", "val_miou", "seconds")
#: Checkpoint format version, stored in every checkpoint.
CHECKPOINT_VERSION = 1
#: Config keys a fine-tuning checkpoint (``init``) must share with the config: they fix the
#: shapes of the weights.
INIT_KEYS: tuple[str, ...] = ("model", "num_classes", "output_size")

ProgressCallback = Callable[[dict[str, Any]], None]

__all__ = ["TrainConfig", "TrainResult", "evaluate", "load_checkpoint", "predict",
           "read_init_checkpoint", "train"]


@dataclass
class TrainResult:
    """Outcome of :func:`train`.

    Attributes:
        best_epoch: 1-based epoch with the lowest validation loss (the one in ``best.pt``).
        best_val_loss: its validation loss.
        history: one dict per completed epoch: ``epoch``, ``train_loss``, ``val_loss``,
            ``val_miou``, ``seconds``.
        stopped_early: training stopped on patience before ``epochs``.
        best_path, last_path: the checkpoint files.
        init_checkpoint: the checkpoint the weights started from (fine-tuning), or None.
    """

    best_epoch: int
    best_val_loss: float
    history: list[dict[str, float]] = field(default_factory=list)
    stopped_early: bool = False
    best_path: Path | None = None
    last_path: Path | None = None
    init_checkpoint: str | None = None


def _loss_fn() -> nn.CrossEntropyLoss:
    return nn.CrossEntropyLoss(ignore_index=IGNORE_CLASS, reduction="sum")


def _make_optimizer(config: TrainConfig, model: nn.Module) -> torch.optim.Optimizer:
    if config.optimizer == "adam":
        return torch.optim.Adam(model.parameters(), lr=config.learning_rate,
                                weight_decay=config.weight_decay)
    return torch.optim.Adadelta(model.parameters(), lr=config.learning_rate,
                                weight_decay=config.weight_decay)


def _model_for(config: TrainConfig, pretrained: bool | None = None) -> nn.Module:
    return build_model(config.model, num_classes=config.num_classes,
                       pretrained=config.pretrained if pretrained is None else pretrained,
                       output_size=config.output_size)


def check_train_config(config: TrainConfig) -> None:
    """Build the configured network and check its sizes (:func:`check_model_sizes`)."""
    check_model_sizes(config, _model_for(config))


def check_model_sizes(config: TrainConfig, model: nn.Module) -> None:
    """Refuse an ``input_size`` / ``output_size`` the network cannot take or give: one forward
    pass of a blank image, before any training time is spent.

    Raises:
        ConfigError: naming both sizes and the model.
    """
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            out = model(torch.zeros(1, 3, *config.input_size))
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ConfigError(f"train.input_size {tuple(config.input_size)}: the {config.model} network cannot "
                          f"take it ({first})") from err
    finally:
        model.train(was_training)
    if tuple(out.shape[-2:]) != tuple(config.output_size):
        raise ConfigError(f"train.output_size {tuple(config.output_size)}: the {config.model} network gives "
                          f"{tuple(out.shape[-2:])} for input_size {tuple(config.input_size)}")


def _set_epoch(ds: Dataset, epoch: int) -> None:
    base = getattr(ds, "dataset", ds)  # a Subset wraps the dataset
    if hasattr(base, "set_epoch"):
        base.set_epoch(epoch)


def _check_batch(config: TrainConfig, images: torch.Tensor, masks: torch.Tensor) -> None:
    if tuple(images.shape[-2:]) != tuple(config.input_size):
        raise DataFormatError(f"training images are {tuple(images.shape[-2:])} (HxW) but the "
                              f"config's input_size is {config.input_size}")
    if tuple(masks.shape[-2:]) != tuple(config.output_size):
        raise DataFormatError(f"training masks are {tuple(masks.shape[-2:])} (HxW) but the "
                              f"config's output_size is {config.output_size}")


def evaluate(model: nn.Module, dataset: Dataset, config: TrainConfig) -> tuple[float, float]:
    """Validation loss (mean over non-ignored pixels) and mean IoU (crop, lane) of ``model``.

    Args:
        model: the network (switched to eval mode).
        dataset: items ``(image (3, H_in, W_in), mask (H_out, W_out))``.
        config: sizes, classes and batch size.

    Returns:
        ``(loss, miou)``; NaN where no pixel has a non-zero label.
    """
    model.eval()
    loss_fn = _loss_fn()
    total, count = 0.0, 0
    conf = np.zeros((config.num_classes, config.num_classes), dtype=np.int64)
    loader = DataLoader(dataset, batch_size=config.batch_size, shuffle=False, num_workers=0)
    with torch.no_grad():
        for images, masks in loader:
            _check_batch(config, images, masks)
            logits = model(images)
            total += float(loss_fn(logits, masks))
            count += int((masks != IGNORE_CLASS).sum())
            pred = logits.argmax(1).numpy()
            conf += confusion_matrix(masks.numpy(), pred, config.num_classes,
                                     ignore_index=IGNORE_CLASS)
    loss = total / count if count else float("nan")
    return loss, mean_iou(conf)


def _save(path: Path, payload: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def _read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    source = Path(path)
    if not source.is_file():
        raise DataFormatError(f"{source}: checkpoint not found")
    try:
        ckpt = torch.load(source, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a bad file
        raise DataFormatError(f"{source}: not a readable torch checkpoint: {err}") from err
    missing = [k for k in ("model_state", "config", "class_names", "epoch")
               if not isinstance(ckpt, dict) or k not in ckpt]
    if missing:
        raise DataFormatError(f"{source}: not an agrivision checkpoint (missing "
                              f"{', '.join(missing)})")
    return ckpt


def _config_from(source: Path, raw: dict[str, Any]) -> TrainConfig:
    try:
        return TrainConfig(**raw)
    except ValidationError as err:
        raise DataFormatError(f"{source}: checkpoint config is incompatible: {err}") from err


def _same(a: Any, b: Any) -> bool:
    """Config values equal, a stored list and a tuple alike."""
    return tuple(np.atleast_1d(a)) == tuple(np.atleast_1d(b))


def read_init_checkpoint(config: TrainConfig,
                         path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The weights of a checkpoint to fine-tune from, checked against ``config``.

    Args:
        config: the training config; its ``model``, ``num_classes`` and ``output_size``
            (:data:`INIT_KEYS`) must be the checkpoint's.
        path: a ``best.pt`` / ``last.pt`` written by :func:`train`.

    Returns:
        The checkpoint's ``model_state``.

    Raises:
        DataFormatError: missing / unreadable file, or not an agrivision checkpoint.
        ConfigError: the checkpoint differs from the config in an :data:`INIT_KEYS` key (one
            line naming the path and both values).
    """
    source = Path(path)
    ckpt = _read_checkpoint(source)
    old = ckpt["config"]
    if not isinstance(old, dict) or not isinstance(ckpt["model_state"], dict):
        raise DataFormatError(f"{source}: not an agrivision checkpoint (config / model_state "
                              "are not mappings)")
    diff = [k for k in INIT_KEYS if not _same(old.get(k), getattr(config, k))]
    if diff:
        raise ConfigError(f"{source}: cannot start from this checkpoint, it differs in "
                          f"{', '.join(diff)} (" + ", ".join(
                              f"{k}={_plain(old.get(k))!r} in the checkpoint vs "
                              f"{_plain(getattr(config, k))!r} in the config" for k in diff) + ")")
    return dict(ckpt["model_state"])


def _plain(value: Any) -> Any:
    """A stored list shown like the config's tuple."""
    return tuple(value) if isinstance(value, list) else value


def _history_csv(history: list[dict[str, float]]) -> str:
    lines = [",".join(HISTORY_COLUMNS)]
    lines += [",".join(f"{r[c]:g}" for c in HISTORY_COLUMNS) for r in history]
    return "\n".join(lines) + "\n"


def train(config: TrainConfig, train_ds: Dataset, val_ds: Dataset,
          out_dir: str | os.PathLike[str], progress: ProgressCallback | None = None,
          resume: bool = False, init: str | os.PathLike[str] | None = None) -> TrainResult:
    """Train a segmentation model with early stopping on the validation loss.

    Args:
        config: model, sizes, optimizer, epochs, patience, seed.
        train_ds: items ``(image (3, H_in, W_in) float32, mask (H_out, W_out) int64)``
            (e.g. from :func:`agrivision.learn.data.split_train_val`).
        val_ds: validation items of the same form (at least one).
        out_dir: folder for ``last.pt``, ``best.pt`` and ``history.csv``.
        progress: called after every epoch with that epoch's history dict (plus
            ``best_epoch`` and ``epochs``).
        resume: continue from ``out_dir/last.pt`` (its model, optimizer, history and
            early-stopping state); starts fresh when it does not exist.
        init: start from this checkpoint's weights (fine-tuning; :func:`read_init_checkpoint`):
            the optimizer starts fresh, epochs count from 0, ImageNet weights are not fetched.
            Its path is stored in the new checkpoints (``init_checkpoint``).

    Returns:
        :class:`TrainResult`.

    Raises:
        ConfigError: empty datasets, ``last.pt`` written for another model / size / class
            count, ``init`` together with ``resume``, or an ``init`` checkpoint of another
            model / class count / output size.
        DataFormatError: items whose sizes differ from the config; an unreadable ``init``
            file, or weights that do not fit the model.
    """
    if init is not None and resume:
        raise ConfigError(f"train: init {init} and resume cannot be combined (resume continues "
                          "its own last.pt; init starts a new run from another run's weights)")
    n_train, n_val = len(train_ds), len(val_ds)  # type: ignore[arg-type]
    if n_train == 0 or n_val == 0:
        raise ConfigError(f"train: need at least one training and one validation item, got "
                          f"{n_train} and {n_val}")
    init_state = read_init_checkpoint(config, init) if init is not None else None
    init_checkpoint = str(init) if init is not None else None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    last_path, best_path = out / LAST_CHECKPOINT, out / BEST_CHECKPOINT
    torch.manual_seed(config.seed)
    model = _model_for(config, pretrained=False if init_state is not None else None)
    if init_state is not None:
        try:
            model.load_state_dict(init_state)
        except (RuntimeError, KeyError) as err:
            raise DataFormatError(f"{init}: weights do not fit model {config.model!r}: "
                                  f"{str(err).splitlines()[0]}") from err
    check_model_sizes(config, model)
    optimizer = _make_optimizer(config, model)
    history: list[dict[str, float]] = []
    best_epoch, best_val, since_best, start = 0, math.inf, 0, 0
    if resume and last_path.is_file():
        ckpt = _read_checkpoint(last_path)
        old = ckpt["config"]
        keys = ("model", "num_classes", "input_size", "output_size", "optimizer")
        diff = [k for k in keys if tuple(np.atleast_1d(old.get(k))) !=
                tuple(np.atleast_1d(getattr(config, k)))]
        if diff:
            raise ConfigError(f"{last_path}: cannot resume, the checkpoint differs in "
                              f"{', '.join(diff)} (" + ", ".join(
                                  f"{k}={old.get(k)!r} vs {getattr(config, k)!r}" for k in diff)
                              + ")")
        model.load_state_dict(ckpt["model_state"])
        optimizer.load_state_dict(ckpt["optimizer_state"])
        start = int(ckpt["epoch"])
        history = list(ckpt.get("history", []))
        best_epoch = int(ckpt.get("best_epoch", 0))
        best_val = float(ckpt.get("best_val_loss", math.inf))
        since_best = int(ckpt.get("epochs_since_best", 0))
        init_checkpoint = ckpt.get("init_checkpoint")  # a resumed fine-tuning run stays one
    loss_fn = _loss_fn()
    stopped = since_best >= config.patience
    for epoch in range(start, config.epochs):
        if stopped:
            break
        t0 = time.perf_counter()
        _set_epoch(train_ds, epoch)
        gen = torch.Generator().manual_seed(config.seed + epoch)
        loader = DataLoader(train_ds, batch_size=config.batch_size, shuffle=True,
                            generator=gen, num_workers=0)
        model.train()
        total, count = 0.0, 0
        for images, masks in loader:
            _check_batch(config, images, masks)
            n_valid = int((masks != IGNORE_CLASS).sum())
            if n_valid == 0:
                continue
            optimizer.zero_grad()
            loss_sum = loss_fn(model(images), masks)
            (loss_sum / n_valid).backward()
            optimizer.step()
            total += float(loss_sum.detach())
            count += n_valid
        val_loss, val_miou = evaluate(model, val_ds, config)
        done = epoch + 1
        record = {"epoch": float(done),
                  "train_loss": total / count if count else float("nan"),
                  "val_loss": val_loss, "val_miou": val_miou,
                  "seconds": time.perf_counter() - t0}
        history.append(record)
        improved = val_loss < best_val
        if improved:
            best_val, best_epoch, since_best = val_loss, done, 0
        else:
            since_best += 1
        stopped = since_best >= config.patience
        payload = {"version": CHECKPOINT_VERSION, "model_state": model.state_dict(),
                   "optimizer_state": optimizer.state_dict(), "epoch": done,
                   "best_epoch": best_epoch, "best_val_loss": best_val,
                   "epochs_since_best": since_best, "history": history,
                   "config": config.model_dump(mode="python"),
                   "class_names": list(config.class_names or CLASS_NAMES[:config.num_classes]),
                   "init_checkpoint": init_checkpoint}
        if improved:
            _save(best_path, payload)
        _save(last_path, payload)
        write_text_atomic(out / HISTORY_FILE, _history_csv(history))
        if progress is not None:
            progress({**record, "best_epoch": best_epoch, "epochs": config.epochs})
    return TrainResult(best_epoch=best_epoch, best_val_loss=best_val, history=history,
                       stopped_early=stopped and len(history) < config.epochs,
                       best_path=best_path if best_path.is_file() else None,
                       last_path=last_path if last_path.is_file() else None,
                       init_checkpoint=init_checkpoint)


def load_checkpoint(path: str | os.PathLike[str]) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the model of a checkpoint, in eval mode.

    Args:
        path: a ``best.pt`` / ``last.pt`` written by :func:`train`.

    Returns:
        ``(model, meta)``; ``meta`` holds ``config`` (:class:`TrainConfig`), ``class_names``,
        ``epoch``, ``best_epoch``, ``history`` and ``path``.

    Raises:
        DataFormatError: missing / unreadable file, not an agrivision checkpoint, or weights
            that do not fit the model named in it.
    """
    source = Path(path)
    ckpt = _read_checkpoint(source)
    config = _config_from(source, ckpt["config"])
    model = build_model(config.model, num_classes=config.num_classes, pretrained=False,
                        output_size=config.output_size)
    try:
        model.load_state_dict(ckpt["model_state"])
    except (RuntimeError, KeyError) as err:
        raise DataFormatError(f"{source}: weights do not fit model {config.model!r}: "
                              f"{str(err).splitlines()[0]}") from err
    model.eval()
    meta = {"config": config, "class_names": list(ckpt["class_names"]),
            "epoch": int(ckpt["epoch"]), "best_epoch": int(ckpt.get("best_epoch", 0)),
            "history": list(ckpt.get("history", [])), "path": source}
    return model, meta


def predict(model: nn.Module, images: np.ndarray, input_size: tuple[int, int] | None = None,
            return_logits: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Segment a batch of images.

    Args:
        model: a network from :func:`build_model` / :func:`load_checkpoint`.
        images: ``(N, H, W, 3)`` or ``(H, W, 3)`` uint8 RGB (any size; resized bilinearly to
            the input size by :func:`agrivision.learn.data.preprocess`).
        input_size: model input ``(H_in, W_in)``; default the images' own size.
        return_logits: also return the logits.

    Returns:
        ``(N, H_out, W_out)`` uint8 class masks (argmax over classes), and with
        ``return_logits`` also the ``(N, C, H_out, W_out)`` float32 logits.
    """
    arr = np.asarray(images)
    size = ((int(input_size[0]), int(input_size[1])) if input_size is not None
            else (int(arr.shape[-3]), int(arr.shape[-2])))
    x = torch.from_numpy(preprocess(arr, size))
    was_training = model.training
    model.eval()
    with torch.no_grad():
        logits = model(x)
    model.train(was_training)
    masks = logits.argmax(1).to(torch.uint8).numpy()
    return (masks, logits.numpy()) if return_logits else masks
