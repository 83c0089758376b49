"""Sim-to-real experiment: randomised drives labelled automatically (not from truth), the
shipped training and scoring path end to end on tiny settings, bad input."""

from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.config import load_config
from agrivision.errors import ConfigError
from agrivision.evaluation.segmentation import confusion_matrix, frequency_weighted_iou
from agrivision.experiments import sim_to_real
from agrivision.experiments.common import episode_truth
from agrivision.experiments.label_quality import field_model
from agrivision.geometry import PinholeCamera
from agrivision.io.masks import read_image, read_mask_png

runner = CliRunner()
#: CRDLD photos scored by the end-to-end test (the scores' own tests cover the rest).
CRDLD_IMAGES = 4
TINY = sim_to_real.Setup(drives_per_crop=1, frames_per_drive=3, render_size=(96, 72),
                         train=sim_to_real.QUICK.train)


@pytest.fixture(scope="module")
def training_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("s2r")
    lines = list(sim_to_real.simulate_training_set(out, TINY, seed=2))
    return out, lines


def test_training_labels_are_automatic_not_truth(training_set):
    out, lines = training_set
    assert len(lines) == len(sim_to_real.CROPS)
    for crop in sim_to_real.CROPS:
        name = f"{crop.preset}_00"
        folder = out / "episodes" / name
        config = load_config(folder / "config.yaml")
        truth = episode_truth(folder, config, field_model(config))
        labels = sorted((out / "data" / "auto_labels").glob(f"{name}_*.png"))
        assert len(labels) >= TINY.frames_per_drive - 1, name  # the first frame may precede GNSS
        conf = sum(confusion_matrix(truth.reference[int(p.stem[-4:])], read_mask_png(p), ignore_index=0)
                   for p in labels)
        agreement = frequency_weighted_iou(conf)
        # GNSS-posed labels on the surveyed row map: close to the truth, never equal to it.
        assert 0.75 < agreement < 1.0, (name, agreement)
        image = read_image(out / "data" / "images" / labels[0].name)
        assert image.shape == (TINY.render_size[1], TINY.render_size[0], 3)


def test_each_drive_has_its_own_camera_within_the_ranges(training_set):
    out, _ = training_set
    fovs = []
    for crop in sim_to_real.CROPS:
        camera = PinholeCamera.from_file(out / "cameras" / f"{crop.preset}_00" / "camera_info.yaml")
        w, h = TINY.render_size
        hfov = np.degrees(2 * np.arctan(w / 2 / camera.fx))
        vfov = np.degrees(2 * np.arctan(h / 2 / camera.fy))
        assert sim_to_real.CAMERA_HFOV_DEG[0] <= hfov <= sim_to_real.CAMERA_HFOV_DEG[1]
        assert sim_to_real.CAMERA_VFOV_DEG[0] <= vfov <= sim_to_real.CAMERA_VFOV_DEG[1]
        mount = yaml.safe_load((out / "episodes" / f"{crop.preset}_00" / "config.yaml").read_text())["mount"]
        assert sim_to_real.CAMERA_HEIGHT_M[0] <= mount["height_m"] <= sim_to_real.CAMERA_HEIGHT_M[1]
        fovs.append((round(hfov, 3), round(vfov, 3)))
    assert len(set(fovs)) == len(fovs)


def test_end_to_end_on_tiny_settings(tmp_path: Path, shared_datasets: Path):
    out = tmp_path / "run"
    lines = list(sim_to_real.run(out, shared_datasets, quick=True, drives_per_crop=1, frames_per_drive=3,
                                 epochs=1, finetune_epochs=1, crdld_images=CRDLD_IMAGES))
    assert lines[-1].endswith("metrics.json")
    metrics = yaml.safe_load((out / "metrics.json").read_text())
    assert metrics["experiment"] == "sim_to_real"
    for key in ("strawberry.fw_iou", "crdld.right_row_fraction", "crdld.angle_deg_median",
                "maize.inside_fraction", "strawberry_finetuned.fw_iou"):
        assert key in metrics
    # The baselines need no network: their figures are what they measure on these photos.
    assert metrics["strawberry.baseline.fw_iou"] == pytest.approx(0.778, abs=0.005)
    assert metrics["crdld.baseline.n_images"] == CRDLD_IMAGES
    assert metrics["maize.baseline.inside_fraction"] == 1.0
    assert metrics["training.frames"] >= 3 * (TINY.frames_per_drive - 1)
    for name in ("strawberry_slalom.png", "crdld_0.png", "maize_1139.png", "model/best.pt"):
        assert (out / name).is_file(), name
    # Scoring the trained model again through the CLI (--checkpoint) gives the same figures.
    rescored = tmp_path / "rescored"
    result = runner.invoke(app, ["experiment", "sim-to-real", "--quick", "-o", str(rescored), "--data",
                                 str(shared_datasets), "--checkpoint", str(out / "model" / "best.pt"),
                                 "--crdld-images", str(CRDLD_IMAGES), "--quiet"])
    assert result.exit_code == 0, result.output
    again = yaml.safe_load((rescored / "metrics.json").read_text())
    for key in ("strawberry.fw_iou", "crdld.right_row_fraction", "maize.inside_fraction"):
        assert again[key] == metrics[key], key


def test_bad_input(tmp_path: Path):
    with pytest.raises(ConfigError, match="epochs"):
        list(sim_to_real.run(tmp_path / "a", tmp_path, epochs=0))
    with pytest.raises(ConfigError, match="finetune_epochs"):
        list(sim_to_real.run(tmp_path / "b", tmp_path, finetune_epochs=-1))
    result = runner.invoke(app, ["experiment", "sim-to-real", "-o", str(tmp_path / "c"), "--data",
                                 str(tmp_path / "missing")])
    assert result.exit_code == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "missing" in lines[0]
    assert "datasets folder not found" in lines[0]
    result = runner.invoke(app, ["experiment", "sim-to-real", "-o", str(tmp_path / "d"), "--data",
                                 str(tmp_path), "--checkpoint", str(tmp_path / "none.pt")])
    assert result.exit_code == 2
    assert "none.pt" in result.stderr and "Traceback" not in result.output
