"""`agrivision train --init CKPT` (fine-tuning) and `--augmentation basic|strong`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.io.masks import write_image, write_mask_png

runner = CliRunner()
#: Frame size (H, W) and count of the tiny training set.
H, W = 24, 32
N_FRAMES = 5
SIZES = ["--input-size", str(H), str(W), "--output-size", str(H), str(W)]
TINY = ["--model", "tiny-unet", "--epochs", "1", "--optimizer", "adam", *SIZES]


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("frames")
    for k in range(N_FRAMES):
        mask = np.zeros((H, W), np.uint8)
        mask[6:, :] = 2
        mask[6:, 8 + k:18 + k] = 1
        image = np.where(mask[..., None] == 1, [40, 160, 40], [170, 150, 100]).astype(np.uint8)
        write_image(root / "images" / f"{k:03d}.png", image)
        write_mask_png(root / "masks" / f"{k:03d}.png", mask)
    return root / "images", root / "masks"


@pytest.fixture(scope="module")
def source_run(tmp_path_factory: pytest.TempPathFactory, frames: tuple[Path, Path]) -> Path:
    """A one-epoch run whose best.pt the fine-tuning runs start from."""
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("source") / "run"
    result = _train(frames, out, *TINY)
    assert result.exit_code == 0, result.output
    return out


def _train(frames: tuple[Path, Path], out: Path, *args: str):
    return runner.invoke(app, ["train", "--images", str(frames[0]), "--masks", str(frames[1]),
                               "-o", str(out), *args])


def _one_line_error(result, *needles: str) -> str:
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("agrivision: error: "), result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def test_train_init_fine_tunes_with_strong_augmentation(tmp_path: Path, frames: tuple[Path, Path],
                                                        source_run: Path) -> None:
    init = source_run / "best.pt"
    out = tmp_path / "tuned"
    result = _train(frames, out, *TINY, "--init", str(init), "--augmentation", "strong")
    assert result.exit_code == 0, result.output
    written = yaml.safe_load((out / "train_config.yaml").read_text(encoding="utf-8"))
    assert written["augmentation"] == "strong" and written["init_checkpoint"] == str(init)
    assert torch.load(out / "last.pt", weights_only=True)["init_checkpoint"] == str(init)
    plain = yaml.safe_load((source_run / "train_config.yaml").read_text(encoding="utf-8"))
    assert plain["augmentation"] == "basic" and "init_checkpoint" not in plain


def test_train_init_refusals(tmp_path: Path, frames: tuple[Path, Path], source_run: Path) -> None:
    out = tmp_path / "r"
    _one_line_error(_train(frames, out, *TINY, "--init", str(tmp_path / "missing.pt")),
                    "missing.pt: checkpoint not found")
    _one_line_error(_train(frames, out, *TINY, "--init", str(source_run / "best.pt"), "--resume"),
                    "--init", "--resume")
    line = _one_line_error(_train(frames, out, "--model", "tiny-unet", "--epochs", "1",
                                  "--input-size", str(H), str(W), "--output-size", "12", "16",
                                  "--init", str(source_run / "best.pt")),
                           str(source_run / "best.pt"))
    assert "output_size=(24, 32) in the checkpoint vs (12, 16) in the config" in line
    _one_line_error(_train(frames, out, *TINY, "--augmentation", "wild"), "train.augmentation")
    assert not out.exists()  # every refusal before the folder is touched
