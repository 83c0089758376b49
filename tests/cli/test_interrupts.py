"""Ctrl-C in the middle of a run: what was finished stays readable, the folder is marked
incomplete (the manifest's ``complete`` is false), and a rerun with --overwrite (or --resume
for training) completes it."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from drive_helpers import write_gnss_drive, write_row_map

from agrivision.errors import DataFormatError
from agrivision.io.masks import read_mask_png, write_image, write_mask_png
from agrivision.io.runs import MANIFEST_NAME, is_complete_run
from agrivision.sources.frames import FrameSource

AGRIVISION = shutil.which("agrivision", path=str(Path(sys.executable).parent)) or shutil.which("agrivision")
TIMEOUT_S = 120


def _interrupt_when(args: list[str], ready: Callable[[], bool]) -> subprocess.CompletedProcess[str]:
    """Run ``agrivision ARGS``, send SIGINT once ``ready()`` holds, wait for the exit."""
    assert AGRIVISION is not None
    # The default SIGINT handling in the child even where pytest runs as a background job (a
    # non-interactive shell starts those with SIGINT ignored, and children inherit that).
    proc = subprocess.Popen([AGRIVISION, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "COLUMNS": "120"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + TIMEOUT_S
    while not ready():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the run ended before it could be interrupted: {err[-2000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("the run never reached the point to interrupt")
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=TIMEOUT_S)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    assert AGRIVISION is not None
    return subprocess.run([AGRIVISION, *args], capture_output=True, text=True, timeout=TIMEOUT_S)


def _manifest(folder: Path) -> dict:
    return json.loads((folder / MANIFEST_NAME).read_text())


def _assert_interrupted(result: subprocess.CompletedProcess[str], folder: Path) -> None:
    assert result.returncode == 130, result.stderr[-2000:]
    assert "interrupted" in result.stderr and "Traceback" not in result.stderr
    assert _manifest(folder)["complete"] is False and not is_complete_run(folder)


def test_interrupted_label_keeps_finished_masks(tmp_path: Path) -> None:
    bag = tmp_path / "drive"
    frames = 400
    write_gnss_drive(bag, frames)
    rowmap = write_row_map(tmp_path / "rows.geojson", 60.0)
    out = tmp_path / "labels"
    args = ["label", str(bag), "--rowmap", str(rowmap), "-o", str(out)]
    result = _interrupt_when(args, lambda: (out / "masks" / "000030.png").is_file())
    _assert_interrupted(result, out)
    # The masks the run finished (pathlib's glob also lists the dot-named temporary file of a
    # write that the signal may have cut between its creation and its cleanup).
    done = sorted(p for p in (out / "masks").glob("*.png") if not p.name.startswith("."))
    assert 30 <= len(done) < frames
    for mask in done:  # every finished mask reads back (written atomically)
        assert read_mask_png(mask).shape == (60, 80)
    again = _run([*args, "--overwrite"])
    assert again.returncode == 0, again.stderr[-2000:]
    assert is_complete_run(out) and (out / "labels.csv").read_text().count("\n") == frames + 1


def test_interrupted_training_resumes(tmp_path: Path) -> None:
    images, masks = tmp_path / "images", tmp_path / "masks"
    rng = np.random.default_rng(0)
    for k in range(24):
        mask = np.zeros((64, 96), np.uint8)
        mask[16:, :] = 2
        mask[16:, 30 + k % 5:60] = 1
        image = np.where(mask[..., None] == 1, [40, 160, 40], [170, 150, 100]).astype(np.uint8)
        write_image(images / f"{k:03d}.png", np.clip(image + rng.integers(0, 20, image.shape), 0, 255)
                    .astype(np.uint8))
        write_mask_png(masks / f"{k:03d}.png", mask)
    out = tmp_path / "run"
    args = ["train", "--images", str(images), "--masks", str(masks), "-o", str(out), "--model", "tiny-unet",
            "--epochs", "4", "--input-size", "64", "96", "--output-size", "64", "96"]
    result = _interrupt_when(args, lambda: (out / "history.csv").is_file())
    _assert_interrupted(result, out)
    assert (out / "last.pt").is_file() and (out / "train_config.yaml").is_file()
    refused = _run(args)
    assert refused.returncode == 2 and "not empty" in refused.stderr
    resumed = _run([*args, "--resume"])
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert is_complete_run(out)
    history = (out / "history.csv").read_text().strip().splitlines()
    assert [line.split(",")[0] for line in history[1:]] == ["1", "2", "3", "4"]
    assert {"last.pt", "best.pt", "history.csv", "train_config.yaml"} <= set(_manifest(out)["files"])


def test_interrupted_simulation_is_not_read_as_an_episode(tmp_path: Path) -> None:
    config = tmp_path / "small.yaml"
    config.write_text(yaml.safe_dump({"camera": {"width_px": 160, "height_px": 120}}))
    out = tmp_path / "episode"
    args = ["sim", "field", "--preset", "strawberry-straight", "--frames", "120", "-c", str(config),
            "-o", str(out)]
    result = _interrupt_when(args, lambda: (out / "ground_truth" / "class" / "000004.png").is_file())
    _assert_interrupted(result, out)
    assert read_mask_png(out / "ground_truth" / "class" / "000000.png").shape == (120, 160)
    with pytest.raises(DataFormatError, match="episode or run is incomplete"):
        FrameSource(out, {"rgb": "/camera/color/image_raw"})
    again = _run([*args[:5], "12", *args[6:], "--overwrite"])
    assert again.returncode == 0, again.stderr[-2000:]
    assert is_complete_run(out)
    assert len(list(FrameSource(out, {"rgb": "/camera/color/image_raw"}))) == 12
