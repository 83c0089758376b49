"""Bad input across the CLI, one rule each (command x bad input).

* A user mistake ends with exit 2 and one line on stderr naming the path or key and what was
  expected, never a traceback, and changes no file outside the output folder.
* A command over many inputs skips a bad item, lists it (stderr and skipped.csv), counts it in
  metrics.json, and fails only when nothing usable is left.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from drive_helpers import CAM, T0, write_gnss_drive, write_row_map
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.geometry import PinholeCamera
from agrivision.io.bags import BagWriter
from agrivision.io.masks import write_image, write_mask_png

runner = CliRunner()


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Inputs shared by the matrix: a labelled drive, a row map, images, masks, a trained model."""
    root = tmp_path_factory.mktemp("inputs")
    write_gnss_drive(root / "drive", 12)
    write_row_map(root / "rows.geojson", 30.0)
    (root / "empty.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": []}))
    (root / "cam.yaml").write_text(yaml.safe_dump(CAM.to_camera_info_dict()))
    for k in range(6):
        mask = np.zeros((32, 48), np.uint8)
        mask[8:, :] = 2
        mask[8:, 16:30] = 1
        image = np.where(mask[..., None] == 1, [40, 160, 40], [170, 150, 100]).astype(np.uint8)
        write_image(root / "images" / f"{k:03d}.png", image)
        write_mask_png(root / "masks" / f"{k:03d}.png", mask)
    torch.set_num_threads(1)
    result = runner.invoke(app, ["train", "--images", str(root / "images"), "--masks", str(root / "masks"),
                                 "-o", str(root / "model"), "--model", "tiny-unet", "--epochs", "1",
                                 "--input-size", "32", "48", "--output-size", "32", "48"])
    assert result.exit_code == 0, result.output
    (root / "a_file.txt").write_text("not a folder\n")
    (root / "bad_epochs.yaml").write_text("train: {epochs: many}\n")
    (root / "bool_gap.yaml").write_text("sync: {max_gap_s: yes}\n")
    return root


def _snapshot(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _user_error(data: Path, args: list[str], *needles: str) -> None:
    before = _snapshot(data)
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines and lines[-1].startswith("agrivision: error: "), result.stderr
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[-1], lines[-1]
    assert _snapshot(data) == before  # no input changed


Case = Callable[[Path, Path], tuple[list[str], tuple[str, ...]]]
CASES: dict[str, Case] = {
    # operating-system errors on output, input and config paths
    "label output under a file": lambda d, o: (
        ["label", str(d / "drive"), "--rowmap", str(d / "rows.geojson"), "-o", str(d / "a_file.txt" / "sub")],
        ("a_file.txt",)),
    "config check on a folder": lambda d, o: (["config", "check", str(d / "images")], ("is a folder",)),
    "label missing bag": lambda d, o: (
        ["label", str(d / "nope"), "--rowmap", str(d / "rows.geojson"), "-o", str(o)],
        ("nope", "does not exist")),
    "segment missing checkpoint": lambda d, o: (
        ["segment", str(d / "none.pt"), str(d / "images"), "-o", str(o)], ("none.pt",)),
    # row maps
    "label on a row map without features": lambda d, o: (
        ["label", str(d / "drive"), "--rowmap", str(d / "empty.geojson"), "-o", str(o)],
        ("empty.geojson", "no features")),
    # output folders
    "train into a finished run": lambda d, o: (
        ["train", "--images", str(d / "images"), "--masks", str(d / "masks"), "-o", str(d / "model"),
         "--model", "tiny-unet", "--epochs", "1"], ("model", "not empty")),
    "train --resume without last.pt": lambda d, o: (
        ["train", "--images", str(d / "images"), "--masks", str(d / "masks"), "-o", str(o), "--resume"],
        ("no last.pt",)),
    "rows detect into a non-empty folder": lambda d, o: (
        ["rows", "detect", str(d / "drive"), "-o", str(d / "images")], ("images", "not empty")),
    # values
    "an option does not hide a bad config value": lambda d, o: (
        ["train", "--images", str(d / "images"), "--masks", str(d / "masks"), "-o", str(o), "-c",
         str(d / "bad_epochs.yaml"), "--epochs", "1"], ("bad_epochs.yaml", "train.epochs")),
    "an input size the network cannot take": lambda d, o: (
        ["train", "--images", str(d / "images"), "--masks", str(d / "masks"), "-o", str(o), "--model",
         "tiny-unet", "--epochs", "1", "--input-size", "3", "5", "--output-size", "3", "5"],
        ("train.input_size (3, 5)",)),
    "a boolean is not a number": lambda d, o: (["config", "check", str(d / "bool_gap.yaml")],
                                                ("sync.max_gap_s", "boolean")),
    "guide with a bad --fps": lambda d, o: (["guide", str(d / "masks"), "--camera", str(d / "cam.yaml"),
                                             "--fps", "0", "-o", str(o)], ("--fps",)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_user_mistakes_are_one_line(data: Path, tmp_path: Path, case: str) -> None:
    args, needles = CASES[case](data, tmp_path / "out")
    _user_error(data, args, *needles)
    assert not (tmp_path / "out").exists()


def _broken_images(folder: Path, good: Path) -> dict[str, str]:
    """Good images plus the bad kinds a batch meets; returns name -> expected reason fragment."""
    for p in sorted(good.iterdir()):
        (folder / p.name).write_bytes(p.read_bytes())
    png = (good / "000.png").read_bytes()
    (folder / "truncated.png").write_bytes(png[: len(png) // 2])
    (folder / "empty.png").write_bytes(b"")
    (folder / "garbage.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    write_image(folder / "other_size.png", np.zeros((40, 48, 3), np.uint8))
    return {"truncated": "truncated.png: cannot decode image", "empty": "empty.png",
            "garbage": "garbage.jpg: not a readable image", "other_size": "image is 40x48 (HxW)"}


def test_segment_skips_bad_images_and_lists_them(data: Path, tmp_path: Path) -> None:
    images = tmp_path / "images"
    images.mkdir()
    expected = _broken_images(images, data / "images")
    out = tmp_path / "masks"
    result = runner.invoke(app, ["segment", str(data / "model" / "best.pt"), str(images), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert sorted(p.stem for p in out.glob("*.png")) == [f"{k:03d}" for k in range(6)]
    skipped = (out / "skipped.csv").read_text().strip().splitlines()
    assert skipped[0] == "frame,stamp_ns,reason" and len(skipped) == 1 + len(expected)
    for name, fragment in expected.items():
        row = next(r for r in skipped if r.startswith(name + ","))
        assert fragment in row and name in result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames.used"] == 6 and metrics["frames.skipped"] == 4


def test_guide_skips_bad_masks_and_fails_only_when_none_is_left(data: Path, tmp_path: Path) -> None:
    masks = tmp_path / "masks"
    masks.mkdir()
    for p in sorted((data / "masks").iterdir()):
        (masks / p.name).write_bytes(p.read_bytes())
    write_mask_png(masks / "bad_class.png", np.full((32, 48), 9, np.uint8))
    (masks / "truncated.png").write_bytes((data / "masks" / "000.png").read_bytes()[:40])
    result = runner.invoke(app, ["guide", str(masks), "--camera", str(data / "cam.yaml"),
                                 "-o", str(tmp_path / "g")])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "g" / "metrics.json").read_text())["frames.skipped"] == 2
    only_bad = tmp_path / "only_bad"
    only_bad.mkdir()
    write_mask_png(only_bad / "x.png", np.full((32, 48), 9, np.uint8))
    _user_error(data, ["guide", str(only_bad), "--camera", str(data / "cam.yaml"), "-o", str(tmp_path / "h")],
                "no frame could be guided", "class values")
    assert not (tmp_path / "h").exists()


def test_flipped_bytes_in_an_mcap_chunk_are_reported(data: Path, tmp_path: Path) -> None:
    bag = tmp_path / "corrupt"
    with BagWriter(bag, format="mcap") as writer:
        for k in range(20):
            writer.write_image("/camera/color/image_raw", T0 + k * 10**8, np.full((60, 80, 3), k, np.uint8))
            writer.write_odometry("/odom", T0 + k * 10**8, (0.1 * k, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    ok = runner.invoke(app, ["info", str(bag), "--check"])
    assert ok.exit_code == 0 and "all valid" in ok.stdout
    mcap = next(bag.glob("*.mcap"))
    raw = bytearray(mcap.read_bytes())
    middle = len(raw) // 2  # inside the image data of the one chunk
    raw[middle:middle + 300] = bytes(b ^ 0x5A for b in raw[middle:middle + 300])
    mcap.write_bytes(bytes(raw))
    result = runner.invoke(app, ["info", str(bag), "--check"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    line = result.stderr.strip().splitlines()[-1]
    assert "fails its CRC check" in line and "'/camera/color/image_raw' messages 0-19" in line
    assert "'/odom' messages 0-19" in line
    # The pipelines refuse the same bag (rosbags verifies the CRC agrivision wrote).
    refused = runner.invoke(app, ["segment", str(data / "model" / "best.pt"), str(bag), "--resize",
                                  "-o", str(tmp_path / "r")])
    assert refused.exit_code == 2 and "checksum mismatch" in refused.stderr.lower()
    assert not (tmp_path / "r").exists()


def test_a_drive_without_vegetation_says_so(tmp_path: Path) -> None:
    from agrivision.geometry import Mount, pixel_to_ground

    cam = PinholeCamera.from_fov(96, 72, np.radians(60.0))
    mount = Mount.tilted(height=0.8, tilt_down=np.radians(45.0))
    ground, valid = pixel_to_ground(cam, mount, cam.pixel_grid())
    z = mount.base_from_optical.inverse().apply(np.where(valid[..., None], ground, 0.0))[..., 2]
    depth = np.where(valid, z, 0.0).astype(np.float32)
    bag = tmp_path / "bare"
    with BagWriter(bag, format="mcap") as writer:
        for k in range(3):
            t = T0 + k * 166_666_667
            writer.write_camera_info("/camera/color/camera_info", t, cam)
            writer.write_image("/camera/nir/image_raw", t, np.zeros((72, 96), np.uint8))
            writer.write_image("/camera/depth/image_raw", t, depth, encoding="32FC1")
            writer.write_odometry("/odom", t, (0.08 * k, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    out = tmp_path / "lines"
    result = runner.invoke(app, ["rows", "detect", str(bag), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "3 of them without rows" in result.stdout and "no rows found in any frame" in result.stderr
    assert json.loads((out / "metrics.json").read_text())["frames.without_rows"] == 3


def test_real_data_experiments_skip_bad_files(shared_datasets: Path, tmp_path: Path) -> None:
    """CRBD with a truncated JPEG and a malformed .crp, CRDLD with an unreadable photo: each
    bad file is skipped and listed, the rest is scored (copies of three real images in tmp)."""
    import shutil

    crbd = shared_datasets / "crbd" / "CRBD"
    if not crbd.is_dir() or not (shared_datasets / "crdld" / "CRDLDv2").is_dir():
        pytest.skip("CRBD / CRDLD not in the shared datasets")
    fake = tmp_path / "crbd" / "CRBD"
    (fake / "Images").mkdir(parents=True)
    (fake / "GT data").mkdir()
    images = sorted((crbd / "Images").glob("*.jpg"))[:3]
    for img in images:
        shutil.copy(img, fake / "Images" / img.name)
        shutil.copy(next((crbd / "GT data").glob(f"{img.stem}.crp")), fake / "GT data" / f"{img.stem}.crp")
    jpeg = images[0].read_bytes()
    (fake / "Images" / "truncated.jpg").write_bytes(jpeg[: len(jpeg) // 3])
    shutil.copy(next((crbd / "GT data").glob(f"{images[0].stem}.crp")), fake / "GT data" / "truncated.crp")
    shutil.copy(images[1], fake / "Images" / "malformed.jpg")
    (fake / "GT data" / "malformed.crp").write_text("1.0 2.0\nnot numbers\n")
    result = runner.invoke(app, ["experiment", "crbd", "--data", str(tmp_path / "crbd"),
                                 "-o", str(tmp_path / "o")])
    assert result.exit_code == 0, result.output
    metrics = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert metrics["n_images"] == 3 and metrics["n_skipped"] == 2
    skipped = {k.removeprefix("skipped."): v for k, v in metrics.items() if k.startswith("skipped.")}
    assert set(skipped) == {"truncated.jpg", "malformed.jpg"}  # metrics.json keys are flat, dotted
    assert "skipped malformed.jpg" in result.stdout and "malformed.crp" in skipped["malformed.jpg"]

    crdld = shared_datasets / "crdld" / "CRDLDv2" / "Test Dataset"
    fake = tmp_path / "crdld"
    (fake / "image").mkdir(parents=True)
    (fake / "label").mkdir()
    photos = sorted((crdld / "image").glob("*.jpg"), key=lambda p: (len(p.stem), p.stem))[:2]
    for p in photos:
        shutil.copy(p, fake / "image" / p.name)
        shutil.copy(crdld / "label" / p.name, fake / "label" / p.name)
    (fake / "image" / "999.jpg").write_bytes(b"\xff\xd8\xff not an image")
    shutil.copy(crdld / "label" / photos[0].name, fake / "label" / "999.jpg")
    result = runner.invoke(app, ["experiment", "crdld", "--data", str(fake), "-o", str(tmp_path / "d")])
    assert result.exit_code == 0, result.output
    assert "skipped 999.jpg" in result.stdout


def test_truncated_mcap_and_foreign_episode_folders(data: Path, tmp_path: Path) -> None:
    bag = tmp_path / "cut"
    with BagWriter(bag, format="mcap") as writer:
        for k in range(5):
            writer.write_image("/camera/color/image_raw", T0 + k * 10**8, np.full((60, 80, 3), k, np.uint8))
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])  # a recorder killed mid-write
    result = runner.invoke(app, ["info", str(bag), "--check"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "truncated or corrupt" in result.stderr.strip().splitlines()[-1]
    # --overwrite on a folder whose bag/ agrivision did not write: refused, nothing deleted.
    recordings = tmp_path / "recordings"
    (recordings / "bag").mkdir(parents=True)
    (recordings / "bag" / "field_day.mcap").write_bytes(b"precious")
    refused = runner.invoke(app, ["sim", "field", "--frames", "1", "-o", str(recordings), "--overwrite"])
    assert refused.exit_code == 2 and "no agrivision manifest" in refused.stderr
    assert (recordings / "bag" / "field_day.mcap").read_bytes() == b"precious"
