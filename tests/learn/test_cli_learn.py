"""train -> segment (torch) -> export-onnx -> segment (ONNX Runtime) through the CLI."""

import numpy as np
import torch
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.io.masks import read_mask_png, write_image, write_mask_png

runner = CliRunner()


def test_train_segment_export_round_trip(tmp_path):
    torch.set_num_threads(1)
    images, masks = tmp_path / "images", tmp_path / "masks"
    rng = np.random.default_rng(0)
    for k in range(6):
        mask = np.zeros((32, 48), np.uint8)
        mask[8:, :] = 2
        mask[8:, 16 + k % 3:30 + k % 3] = 1
        image = np.where(mask[..., None] == 1, [40, 160, 40], [170, 150, 100]).astype(np.uint8)
        image = np.clip(image + rng.normal(0, 8, image.shape), 0, 255).astype(np.uint8)
        write_image(images / f"{k:03d}.png", image)
        write_mask_png(masks / f"{k:03d}.png", mask)
    run = tmp_path / "run"
    result = runner.invoke(app, ["train", "--images", str(images), "--masks", str(masks), "-o", str(run),
                                 "--model", "tiny-unet", "--epochs", "2", "--input-size", "32", "48",
                                 "--output-size", "32", "48", "--optimizer", "adam"])
    assert result.exit_code == 0, result.output
    assert (run / "best.pt").is_file() and "epoch 2" in result.stdout
    result = runner.invoke(app, ["segment", str(run / "best.pt"), str(images), "-o", str(tmp_path / "t"),
                                 "--out-bag", str(tmp_path / "results")])
    assert result.exit_code == 0, result.output
    _check_segment_bag(tmp_path / "results", images, tmp_path / "t")
    result = runner.invoke(app, ["export-onnx", str(run / "best.pt"), "-o", str(tmp_path / "m.onnx")])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["segment", str(tmp_path / "m.onnx"), str(images), "-o", str(tmp_path / "o"),
                                 "--backend", "onnx"])
    assert result.exit_code == 0, result.output
    for k in range(6):
        a = read_mask_png(tmp_path / "t" / f"{k:03d}.png")
        b = read_mask_png(tmp_path / "o" / f"{k:03d}.png")
        assert a.shape == (32, 48) and (a == b).mean() > 0.999  # same model, two runtimes
    bad = runner.invoke(app, ["segment", str(run / "best.pt"), str(images), "-o", str(tmp_path / "x"),
                              "--backend", "tensorrt"])
    assert bad.exit_code == 2 and "--backend" in bad.stderr


def _check_segment_bag(bag, images, masks):
    """The input images and the predicted masks, one of each per image, stamped alike."""
    from agrivision.config import TopicsConfig
    from agrivision.io.bags import BagReader
    from agrivision.io.masks import read_image

    topic = TopicsConfig().rgb
    with BagReader(bag) as reader:
        assert set(reader.topic_names) == {topic, "/agrivision/segment/mask"}
        inputs = list(reader.messages(topic))
        predicted = list(reader.messages("/agrivision/segment/mask"))
    assert len(inputs) == len(predicted) == 6
    assert [m.timestamp_ns for m in inputs] == [m.timestamp_ns for m in predicted]
    for k, (image, mask) in enumerate(zip(inputs, predicted, strict=True)):
        np.testing.assert_array_equal(image.image, read_image(images / f"{k:03d}.png"))
        np.testing.assert_array_equal(mask.image, read_mask_png(masks / f"{k:03d}.png"))


def _write_frames(images, masks, n=6, size=(32, 48)):
    for k in range(n):
        mask = np.zeros(size, np.uint8)
        mask[8:, :] = 2
        mask[8:, 16:30] = 1
        image = np.where(mask[..., None] == 1, [40, 160, 40], [170, 150, 100]).astype(np.uint8)
        write_image(images / f"{k:03d}.png", image)
        write_mask_png(masks / f"{k:03d}.png", mask)


def _one_line_error(result, *needles):
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert lines[-1].startswith("agrivision: error: ") and "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[-1], lines[-1]


def test_train_and_segment_bad_input(tmp_path):
    torch.set_num_threads(1)
    images, masks, other = tmp_path / "images", tmp_path / "masks", tmp_path / "other"
    _write_frames(images, masks)
    _write_frames(tmp_path / "imgs2", other, n=2)
    for p in other.iterdir():
        p.rename(other / f"x{p.name}")  # masks named after no image
    args = ["--model", "tiny-unet", "--epochs", "1", "--input-size", "32", "48",
            "--output-size", "32", "48"]
    result = runner.invoke(app, ["train", "--images", str(images), "--masks", str(other),
                                 "-o", str(tmp_path / "r0"), *args])
    _one_line_error(result, "no mask matches any of the 6 images")
    write_mask_png(masks / "001.png", np.full((32, 48), 7, np.uint8))
    result = runner.invoke(app, ["train", "--images", str(images), "--masks", str(masks),
                                 "-o", str(tmp_path / "r1"), *args])
    assert result.exit_code == 0, result.output
    assert "001.png: unknown class ids [7]" in result.stderr  # skipped and listed, training went on
    # An incompatible checkpoint.
    (tmp_path / "junk.pt").write_bytes(b"junk")
    result = runner.invoke(app, ["segment", str(tmp_path / "junk.pt"), str(images), "-o", str(tmp_path / "s")])
    _one_line_error(result, "junk.pt: not a readable torch checkpoint")
    # Images of another size than the training images are refused unless --resize (the size
    # travels in the checkpoint config and the ONNX metadata).
    result = runner.invoke(app, ["export-onnx", str(tmp_path / "r1" / "best.pt"),
                                 "-o", str(tmp_path / "m.onnx")])
    assert result.exit_code == 0, result.output
    big = tmp_path / "big"
    write_image(big / "a.png", np.zeros((40, 48, 3), np.uint8))
    result = runner.invoke(app, ["segment", str(tmp_path / "m.onnx"), str(big), "-o", str(tmp_path / "s"),
                                 "--backend", "onnx"])
    _one_line_error(result, "(a, m.onnx): image is 40x48 (HxW) but the model was trained on 32x48", "--resize")
    assert not (tmp_path / "s").exists()
    result = runner.invoke(app, ["segment", str(tmp_path / "r1" / "best.pt"), str(big),
                                 "-o", str(tmp_path / "s")])
    _one_line_error(result, "(a, best.pt): image is 40x48 (HxW) but the model was trained on 32x48")
    result = runner.invoke(app, ["segment", str(tmp_path / "m.onnx"), str(big), "-o", str(tmp_path / "s"),
                                 "--backend", "onnx", "--resize"])
    assert result.exit_code == 0 and read_mask_png(tmp_path / "s" / "a.png").shape == (32, 48)


def test_train_reads_the_config_train_section(tmp_path):
    torch.set_num_threads(1)
    images, masks = tmp_path / "images", tmp_path / "masks"
    _write_frames(images, masks)
    config = tmp_path / "c.yaml"
    config.write_text("train:\n  model: tiny-unet\n  epochs: 1\n  input_size: [32, 48]\n"
                      "  output_size: [32, 48]\n  optimizer: adam\n", encoding="utf-8")
    result = runner.invoke(app, ["train", "--images", str(images), "--masks", str(masks),
                                 "-o", str(tmp_path / "run"), "-c", str(config), "--seed", "3"])
    assert result.exit_code == 0, result.output
    written = (tmp_path / "run" / "train_config.yaml").read_text(encoding="utf-8")
    assert "model: tiny-unet" in written and "seed: 3" in written and "optimizer: adam" in written
    config.write_text("train:\n  optimizer: sgd\n", encoding="utf-8")
    bad = runner.invoke(app, ["train", "--images", str(images), "--masks", str(masks),
                              "-o", str(tmp_path / "bad"), "-c", str(config)])
    _one_line_error(bad, "train.optimizer")
