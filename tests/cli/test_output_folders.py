"""Output folders through the CLI: a non-empty folder is refused without --overwrite, and
--overwrite replaces only what an earlier agrivision run wrote there (its manifest), never a
file agrivision did not write."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.geometry import Mount, PinholeCamera, pixel_to_ground
from agrivision.io.bags import BagWriter
from agrivision.io.runs import MANIFEST_NAME

runner = CliRunner()
CAM = PinholeCamera.from_fov(96, 72, np.radians(60.0))
MOUNT = Mount.tilted(height=0.8, tilt_down=np.radians(45.0))
T0 = 1_700_000_000_000_000_000


def _bag(path: Path, frames: int) -> Path:
    ground, valid = pixel_to_ground(CAM, MOUNT, CAM.pixel_grid())
    z = MOUNT.base_from_optical.inverse().apply(np.where(valid[..., None], ground, 0.0))[..., 2]
    depth = np.where(valid, z, 0.0).astype(np.float32)
    with BagWriter(path, format="mcap") as writer:
        for k in range(frames):
            t = T0 + k * 166_666_667
            writer.write_camera_info("/camera/color/camera_info", t, CAM)
            writer.write_image("/camera/nir/image_raw", t, np.full((72, 96), 90, np.uint8))
            writer.write_image("/camera/depth/image_raw", t, depth, encoding="32FC1")
            writer.write_odometry("/odom", t, (0.08 * k, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    return path


def test_overwrite_keeps_files_agrivision_did_not_write(tmp_path: Path) -> None:
    out = tmp_path / "lines"
    out.mkdir()
    notes = out / "notes.txt"
    notes.write_bytes(b"field notes, 16 Dec\n")
    long_bag, short_bag = _bag(tmp_path / "long", 4), _bag(tmp_path / "short", 2)
    refused = runner.invoke(app, ["rows", "detect", str(long_bag), "-o", str(out)])
    assert refused.exit_code == 2 and "not empty (use --overwrite)" in refused.stderr
    first = runner.invoke(app, ["rows", "detect", str(long_bag), "-o", str(out), "--overwrite"])
    assert first.exit_code == 0, first.output
    assert sorted(p.name for p in (out / "overlays").iterdir()) == [f"{k:06d}.png" for k in range(4)]
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    assert manifest["complete"] is True and "notes.txt" not in manifest["files"]
    assert "rows.csv" in manifest["files"] and "overlays/000003.png" in manifest["files"]
    # A second, shorter run replaces the first run's files (frames 2 and 3 disappear) and keeps
    # the notes byte for byte.
    second = runner.invoke(app, ["rows", "detect", str(short_bag), "-o", str(out), "--overwrite"])
    assert second.exit_code == 0, second.output
    assert sorted(p.name for p in (out / "overlays").iterdir()) == ["000000.png", "000001.png"]
    assert (out / "rows.csv").read_text().count("\n") == 3
    assert notes.read_bytes() == b"field notes, 16 Dec\n"


def test_a_run_without_any_usable_frame_leaves_no_folder(tmp_path: Path) -> None:
    bag = tmp_path / "broken"
    with BagWriter(bag, format="mcap") as writer:
        writer.write_camera_info("/camera/color/camera_info", T0, CAM)
        writer.write_image("/camera/nir/image_raw", T0, np.full((72, 96), 90, np.uint8))
        writer.write_image("/camera/depth/image_raw", T0, np.zeros((72, 96), np.float32), encoding="32FC1")
        writer.write_odometry("/odom", T0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    out = tmp_path / "lines"
    result = runner.invoke(app, ["rows", "detect", str(bag), "-o", str(out)])
    assert result.exit_code == 2
    assert "no frame could be processed" in result.stderr and "depth" in result.stderr
    assert not out.exists()
