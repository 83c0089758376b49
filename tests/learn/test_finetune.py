"""Fine-tuning: ``train(..., init=CKPT)`` starts from a checkpoint's weights, or refuses it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agrivision.config import TrainConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.io.masks import write_image, write_mask_png
from agrivision.learn.data import SegmentationDataset, split_train_val
from agrivision.learn.train import (
    IGNORE_CLASS,
    LAST_CHECKPOINT,
    load_checkpoint,
    read_init_checkpoint,
    train,
)

torch.set_num_threads(1)

#: Frame size (H, W), frame count and seed of the tiny data set.
H, W = 24, 32
N_FRAMES = 5
SEED = 0


def _config(**kw: object) -> TrainConfig:
    base = {"model": "tiny-unet", "input_size": (H, W), "output_size": (H, W),
            "optimizer": "adam", "lr": 1e-2, "epochs": 1, "batch_size": N_FRAMES,
            "patience": 100, "seed": SEED}
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def splits(tmp_path_factory: pytest.TempPathFactory) -> tuple[torch.utils.data.Subset, ...]:
    """Train / validation subsets of a tiny crop / lane stripe set, unaugmented."""
    root = tmp_path_factory.mktemp("finetune")
    rng = np.random.default_rng(SEED)
    for k in range(N_FRAMES):
        mask = np.zeros((H, W), np.uint8)
        mask[6:, :] = 2
        mask[6:, 8 + k:18 + k] = 1
        image = np.where(mask[..., None] == 1, [40, 160, 40], [170, 150, 100]).astype(np.float64)
        image = np.clip(image + rng.normal(0, 8, image.shape), 0, 255).astype(np.uint8)
        write_image(root / "images" / f"{k}.png", image)
        write_mask_png(root / "masks" / f"{k}.png", mask)
    ds = SegmentationDataset(root / "images", root / "masks", size=(H, W))
    return split_train_val(ds, 0.2, seed=SEED)


@pytest.fixture(scope="module")
def source_checkpoint(tmp_path_factory: pytest.TempPathFactory,
                      splits: tuple[torch.utils.data.Subset, ...]) -> Path:
    """``last.pt`` of a one-epoch run with another seed (its weights differ from a fresh init)."""
    out = tmp_path_factory.mktemp("source")
    result = train(_config(seed=11, epochs=2), *splits, out)
    assert result.last_path is not None
    return result.last_path


def _train_mode_loss(model: torch.nn.Module, subset: torch.utils.data.Subset) -> float:
    """Mean loss over the labelled pixels of ``subset`` as one batch, in training mode
    (BatchNorm on the batch's statistics, as the first step of an epoch sees it)."""
    images = torch.stack([subset[i][0] for i in range(len(subset))])
    masks = torch.stack([subset[i][1] for i in range(len(subset))])
    model.train()
    with torch.no_grad():
        loss = torch.nn.CrossEntropyLoss(ignore_index=IGNORE_CLASS, reduction="sum")(
            model(images), masks)
    return float(loss) / int((masks != IGNORE_CLASS).sum())


def test_init_starts_from_the_checkpoint_weights(tmp_path: Path, source_checkpoint: Path,
                                                 splits: tuple[torch.utils.data.Subset, ...]
                                                 ) -> None:
    """With the whole training split in one batch, epoch 1's training loss is the loss of the
    model before its first step: the checkpoint's model, not a fresh one."""
    tr, va = splits
    source_model, _ = load_checkpoint(source_checkpoint)
    expected = _train_mode_loss(source_model, tr)
    tuned = train(_config(), tr, va, tmp_path / "tuned", init=source_checkpoint)
    fresh = train(_config(), tr, va, tmp_path / "fresh")
    assert [r["epoch"] for r in tuned.history] == [1.0]  # epochs count from 0
    assert tuned.history[0]["train_loss"] == pytest.approx(expected, abs=1e-5)
    assert abs(fresh.history[0]["train_loss"] - expected) > 1e-2  # the init made the difference
    assert tuned.init_checkpoint == str(source_checkpoint) and fresh.init_checkpoint is None
    payload = torch.load(tmp_path / "tuned" / LAST_CHECKPOINT, weights_only=True)
    assert payload["init_checkpoint"] == str(source_checkpoint)
    assert "init_checkpoint" not in payload["config"]  # the checkpoint config stays a TrainConfig
    assert torch.load(tmp_path / "fresh" / LAST_CHECKPOINT, weights_only=True)["init_checkpoint"] is None
    # A resumed fine-tuning run keeps saying where its weights came from.
    again = train(_config(epochs=2), tr, va, tmp_path / "tuned", resume=True)
    assert [r["epoch"] for r in again.history] == [1.0, 2.0]
    assert again.init_checkpoint == str(source_checkpoint)


def test_init_refuses_other_networks_and_bad_files(tmp_path: Path, source_checkpoint: Path,
                                                   splits: tuple[torch.utils.data.Subset, ...]
                                                   ) -> None:
    tr, va = splits
    with pytest.raises(ConfigError) as err:
        train(_config(num_classes=4), tr, va, tmp_path / "r", init=source_checkpoint)
    message = str(err.value)
    assert str(source_checkpoint) in message and "\n" not in message
    assert "num_classes=3 in the checkpoint vs 4 in the config" in message
    with pytest.raises(ConfigError, match=r"model='tiny-unet' in the checkpoint vs "
                                          r"'lraspp-mobilenetv3' in the config"):
        read_init_checkpoint(_config(model="lraspp-mobilenetv3"), source_checkpoint)
    with pytest.raises(ConfigError, match=r"output_size=\(24, 32\) in the checkpoint vs "
                                          r"\(12, 16\) in the config"):
        read_init_checkpoint(_config(output_size=(12, 16)), source_checkpoint)
    # Another input size is fine: the weights do not depend on it.
    assert read_init_checkpoint(_config(input_size=(48, 64)), source_checkpoint)
    with pytest.raises(ConfigError, match="init .* and resume cannot be combined"):
        train(_config(), tr, va, tmp_path / "r", init=source_checkpoint, resume=True)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(DataFormatError, match="garbage.pt: not a readable torch checkpoint"):
        train(_config(), tr, va, tmp_path / "r", init=garbage)
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(DataFormatError, match="foreign.pt: not an agrivision checkpoint"):
        train(_config(), tr, va, tmp_path / "r", init=tmp_path / "foreign.pt")
    with pytest.raises(DataFormatError, match="missing.pt: checkpoint not found"):
        train(_config(), tr, va, tmp_path / "r", init=tmp_path / "missing.pt")
    assert not (tmp_path / "r").exists()  # refused before the folder is made
