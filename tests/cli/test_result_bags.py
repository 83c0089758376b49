"""--out-bag: results as ROS 2 messages beside the input images, read back with rosbags."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from drive_helpers import write_gnss_drive, write_row_map
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.config import AgrivisionConfig
from agrivision.io.bags import MARKER_LINE_LIST, BagReader, ImageMsg, MarkerArrayMsg, PoseSample
from agrivision.io.masks import read_mask_png

runner = CliRunner()
FRAMES = 6


def _read(bag: Path) -> dict[str, list]:
    with BagReader(bag) as reader:
        out: dict[str, list] = {t: [] for t in reader.topic_names}
        for msg in reader.messages():
            out[msg.topic].append(msg)
    return out


def _yaw(pose: PoseSample) -> float:
    x, y, z, w = pose.quat_xyzw
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("drive")
    bag = write_gnss_drive(root / "drive", FRAMES)
    rows = write_row_map(root / "rows.geojson", 20.0)
    out, results = root / "labels", root / "results"
    result = runner.invoke(app, ["label", str(bag), "--rowmap", str(rows), "-o", str(out), "--out-bag",
                                 str(results), "--quiet"])
    assert result.exit_code == 0, result.output
    assert result.output == ""  # --quiet: no progress bar, no summary line
    return bag, out, results


def test_label_results_bag_round_trip(labelled: tuple[Path, Path, Path]) -> None:
    bag, out, results = labelled
    topics = _read(results)
    assert set(topics) == {"/camera/color/image_raw", "/agrivision/label/mask", "/agrivision/label/row_pose"}
    with BagReader(bag) as reader:
        stamps = [m.timestamp_ns for m in reader.messages("/camera/color/image_raw")]
    with (out / "labels.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == FRAMES
    for name, messages in topics.items():
        assert [m.timestamp_ns for m in messages] == stamps, name  # one per input frame, same stamps
    for row, mask, pose in zip(table, topics["/agrivision/label/mask"], topics["/agrivision/label/row_pose"],
                               strict=True):
        assert isinstance(mask, ImageMsg) and mask.encoding == "mono8"
        expected = read_mask_png(out / "masks" / f"{int(row['frame']):06d}.png")
        assert np.array_equal(mask.image, expected)  # the mask the pipeline computed, bit for bit
        assert pose.frame_id == "row"
        assert pose.position[1] == pytest.approx(float(row["lateral_offset_m"]), abs=1e-6)
        assert _yaw(pose) == pytest.approx(float(row["yaw_deviation_rad"]), abs=1e-7)


def test_out_bag_that_exists_is_refused(labelled: tuple[Path, Path, Path], tmp_path: Path) -> None:
    bag, _, results = labelled
    rows = write_row_map(tmp_path / "rows.geojson", 20.0)
    result = runner.invoke(app, ["label", str(bag), "--rowmap", str(rows), "-o", str(tmp_path / "o"),
                                 "--out-bag", str(results)])
    assert result.exit_code == 2
    assert "--out-bag" in result.output and "already exists" in result.output


def test_line_markers_decode_to_the_rows(tmp_path: Path) -> None:
    """Crop-line markers: LINE_LIST segments on the ground on the lines r + k d of rows.csv."""
    import yaml
    from test_rows_detect_e2e import CONFIG  # the crop-line camera

    config = tmp_path / "seed4.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    episode = tmp_path / "episode"
    result = runner.invoke(app, ["sim", "field", "--preset", "carrot", "--frames", "4", "--seed", "3", "-c",
                                 str(config), "-o", str(episode)])
    assert result.exit_code == 0, result.output
    out, results = tmp_path / "lines", tmp_path / "results"
    result = runner.invoke(app, ["rows", "detect", str(episode), "--method", "ransac", "-c", str(config), "-o",
                                 str(out), "--out-bag", str(results)])
    assert result.exit_code == 0, result.output
    topics = _read(results)
    nir = topics.pop(AgrivisionConfig().topics.nir)  # the input images, under their own topic
    assert set(topics) == {"/agrivision/rows/crop_lines", "/agrivision/rows/row_pose"}
    with (out / "rows.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(nir) == len(table) == 4
    poses = {p.timestamp_ns: p for p in topics["/agrivision/rows/row_pose"]}
    assert len(poses) == sum(row["found"] == "1" for row in table) > 0  # a pose per frame with rows
    for row, image, lines in zip(table, nir, topics["/agrivision/rows/crop_lines"], strict=True):
        assert image.timestamp_ns == lines.timestamp_ns == int(row["stamp_ns"])
        assert isinstance(lines, MarkerArrayMsg)
        if row["found"] != "1":
            assert lines.markers == ()  # DELETEALL: nothing to show
            continue
        pose = poses[int(row["stamp_ns"])]
        (marker,) = lines.markers
        assert marker.type == MARKER_LINE_LIST and lines.frame_id == "base_link"
        r, theta, d = float(row["r_m"]), float(row["theta_rad"]), float(row["d_m"])
        along = marker.points[:, 0] * math.cos(theta) + marker.points[:, 1] * math.sin(theta) - r
        k = np.round(along / d)
        assert np.abs(along - k * d).max() < 1e-3  # every end point on a line of the pattern
        assert 0 in k and np.all(marker.points[:, 2] == 0.0)
        assert pose.position[1] == pytest.approx(float(row["lateral_offset_m"]), abs=1e-5)


def test_quiet_sim_prints_nothing(tmp_path: Path) -> None:
    """--quiet: no progress bar, no summary line; the episode is written all the same."""
    result = runner.invoke(app, ["sim", "field", "--preset", "carrot", "--frames", "2", "-o",
                                 str(tmp_path / "e"), "-c", str(_tiny_camera(tmp_path)), "--quiet"])
    assert result.exit_code == 0, result.output
    assert result.output == "" and (tmp_path / "e" / "bag" / "metadata.yaml").is_file()
    loud = runner.invoke(app, ["sim", "field", "--preset", "carrot", "--frames", "2", "-o", str(tmp_path / "f"),
                               "-c", str(_tiny_camera(tmp_path))])
    assert loud.exit_code == 0 and "wrote 2 frames of carrot" in loud.output


def _tiny_camera(folder: Path) -> Path:
    path = folder / "tiny.yaml"
    path.write_text("camera: {width_px: 64, height_px: 48}\n")
    return path


def test_guide_results_bag_round_trip(labelled: tuple[Path, Path, Path], tmp_path: Path) -> None:
    """guide on the label masks: the masks and a row pose per mask, pose = guidance.csv."""
    import yaml
    from drive_helpers import CAM

    _, labels, _ = labelled
    camera = tmp_path / "camera.yaml"
    camera.write_text(yaml.safe_dump(CAM.to_camera_info_dict()))
    out, results = tmp_path / "guidance", tmp_path / "results"
    result = runner.invoke(app, ["guide", str(labels / "masks"), "--camera", str(camera), "-o", str(out),
                                 "--out-bag", str(results)])
    assert result.exit_code == 0, result.output
    topics = _read(results)
    mask_topic = AgrivisionConfig().topics.mask
    assert set(topics) == {mask_topic, "/agrivision/guide/row_pose"}
    with (out / "guidance.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(topics[mask_topic]) == FRAMES
    for row, mask in zip(table, topics[mask_topic], strict=True):
        np.testing.assert_array_equal(mask.image, read_mask_png(labels / "masks" / f"{row['frame']}.png"))
    # A pose for every mask with an estimate (a non-finite pose would be refused by readers).
    posed = [row for row in table if row["ok"] == "1"]
    poses = topics["/agrivision/guide/row_pose"]
    assert posed and len(poses) == len(posed)
    for row, pose in zip(posed, poses, strict=True):
        assert pose.timestamp_ns == int(row["stamp_ns"])
        assert pose.position[1] == pytest.approx(float(row["lateral_offset_m"]), abs=1e-6)
        assert _yaw(pose) == pytest.approx(float(row["heading_deviation_rad"]), abs=1e-7)
