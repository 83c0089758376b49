"""`agrivision stalks ...` end to end on a tiny simulated field: train both networks briefly, export
them, measure with torch and with ONNX Runtime; the tables' columns and units; bad input (a bag
without a right image topic, a right image of another size, a frame without valid disparity, a
checkpoint of the wrong task, a one-pixel snip) as one-line errors or listed skips."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.config import SyncConfig, TopicsConfig
from agrivision.io.bags import BagWriter
from agrivision.sources.frames import frame_source
from agrivision.stalks.runner import RANGE_COLUMNS, STALK_COLUMNS, SnipMasker
from agrivision.stalks.snips import load_stalk_segmenter

runner = CliRunner()
TOPICS = TopicsConfig()
#: Tiny networks: a quarter-size field and a detector input to match (training speed, not accuracy).
CONFIG = {"stalk_detector": {"min_size": 240, "max_size": 320, "epochs": 1, "batch_size": 2,
                             "max_detections": 6},
          "stalk_segmenter": {"epochs": 1, "batch_size": 8}}


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("stalks_cli")
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    field = root / "field"
    result = runner.invoke(app, ["sim", "stalks", str(field), "--ranges", "1", "--width", "320",
                                 "--height", "240", "--seed", "1"])
    assert result.exit_code == 0, result.output
    paths = {"root": root, "config": config, "field": field, "detector": root / "det.pt",
             "segmenter": root / "fcn.pt"}
    result = runner.invoke(app, ["stalks", "train-detector", str(field), "-o", str(paths["detector"]), "-c",
                                 str(config), "--max-images", "4"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["stalks", "train-segmenter", str(field), "-o", str(paths["segmenter"]), "-c",
                                 str(config), "--snips", "16"])
    assert result.exit_code == 0, result.output
    for name in ("detector", "segmenter"):
        onnx = root / f"{name}.onnx"
        result = runner.invoke(app, ["stalks", "export", str(paths[name]), "-o", str(onnx)])
        assert result.exit_code == 0, result.output
        paths[f"{name}_onnx"] = onnx
    return paths


def _measure(paths: dict[str, Path], bag: Path, out: Path, onnx: bool = False, detector: Path | None = None,
             extra: tuple[str, ...] = ()) -> object:
    det = detector or paths["detector_onnx" if onnx else "detector"]
    seg = paths["segmenter_onnx" if onnx else "segmenter"]
    # The briefly trained detector scores low: keep its weak boxes so every stage has work.
    return runner.invoke(app, ["stalks", "measure", str(bag), "--detector", str(det), "--segmenter", str(seg),
                               "-o", str(out), "--min-score", "0.05", *extra])


def _rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open() as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames or []), list(reader)


def test_measure_writes_the_tables_with_units(trained: dict[str, Path], tmp_path: Path):
    result = _measure(trained, trained["field"], tmp_path / "torch")
    assert result.exit_code == 0, result.output
    out = tmp_path / "torch"
    header, _ = _rows(out / "stalks.csv")
    assert tuple(header) == STALK_COLUMNS
    header, _ = _rows(out / "ranges.csv")
    assert tuple(header) == RANGE_COLUMNS
    header, views = _rows(out / "views.csv")
    assert {"frame", "u0", "v0", "u1", "v1", "score", "status", "width_mm", "x_m", "y_m"} <= set(header)
    for row in views:  # widths in millimetres of a sorghum stalk, where measured
        if row["status"] == "measured":
            assert 2.0 < float(row["width_mm"]) < 60.0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames.used"] > 10 and metrics["seconds_per_image"] > 0
    assert (out / "config.yaml").is_file() and list((out / "overlays").glob("*.png"))
    # ONNX Runtime measures the same frames with the same detections (and writes a results bag).
    result = _measure(trained, trained["field"], tmp_path / "onnx", onnx=True,
                      extra=("--out-bag", str(tmp_path / "results")))
    assert result.exit_code == 0, result.output
    _, onnx_views = _rows(tmp_path / "onnx" / "views.csv")
    assert len(onnx_views) == len(views) > 0
    _check_results_bag(tmp_path / "results", tmp_path / "onnx", onnx_views, metrics["frames.used"])

    def boxes(rows: list[dict[str, str]]) -> np.ndarray:  # near-equal scores may swap the order
        return np.array(sorted((int(r["frame"]), *(float(r[k]) for k in ("u0", "v0", "u1", "v1")))
                               for r in rows))

    np.testing.assert_allclose(boxes(onnx_views), boxes(views), atol=0.5)


def _check_results_bag(bag: Path, out: Path, views: list[dict[str, str]], frames: int) -> None:
    """The left images and, per frame, a cylinder per measured view with its width as diameter."""
    from agrivision.io.bags import MARKER_CYLINDER, BagReader, MarkerArrayMsg

    with BagReader(bag) as reader:
        assert set(reader.topic_names) == {TOPICS.rgb, "/agrivision/stalks/stalks"}
        images = list(reader.messages(TOPICS.rgb))
        markers = list(reader.messages("/agrivision/stalks/stalks"))
    _, table = _rows(out / "frames.csv")
    assert len(images) == len(markers) == len(table) == frames
    assert [m.timestamp_ns for m in markers] == [m.timestamp_ns for m in images] == \
        [int(r["stamp_ns"]) for r in table]
    for row, msg in zip(table, markers, strict=True):
        assert isinstance(msg, MarkerArrayMsg)
        expected = sorted(float(v["width_mm"]) for v in views
                          if v["frame"] == row["frame"] and v["status"] == "measured")
        cylinders = sorted(1000 * m.scale[0] for m in msg.markers if m.type == MARKER_CYLINDER)
        np.testing.assert_allclose(cylinders, expected, atol=0.01)  # views.csv rounds to 0.01 mm
        if cylinders:
            assert msg.frame_id == "odom"


def test_wrong_task_checkpoint_is_one_line(trained: dict[str, Path], tmp_path: Path):
    result = _measure(trained, trained["field"], tmp_path / "out", detector=trained["segmenter"])
    assert result.exit_code == 2
    assert "stalk-snip-segmenter checkpoint; expected a stalk-detector" in result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1


def _rewrite(field: Path, bag: Path, right: str | None) -> Path:
    """The field's frames as a new bag: ``right`` None drops the right images; "small" gives frame
    3 a half-size right image; "black" gives frame 5 a black one (no valid disparity)."""
    source = frame_source(field, ["rgb", "right"], TOPICS, SyncConfig(), camera_info_roles=["rgb"],
                          odometry=True)
    with BagWriter(bag, format="mcap") as writer:
        for frame in source:
            stamp, camera = frame.stamp_ns, frame.camera("rgb")
            assert camera is not None and frame.odometry is not None
            writer.write_camera_info(TOPICS.camera_info, stamp, camera)
            writer.write_image(TOPICS.rgb, stamp, frame.image("rgb"))
            writer.write_odometry(TOPICS.odometry, stamp, frame.odometry.translation, frame.odometry.quat)
            if right is None:
                continue
            image = frame.image("right")
            if right == "small" and frame.index == 3:
                image = np.ascontiguousarray(image[::2, ::2])
            if right == "black" and frame.index == 5:
                image = np.zeros_like(image)
            writer.write_camera_info(TOPICS.right_camera_info, stamp, camera, stereo_baseline_m=0.1)
            writer.write_image(TOPICS.right, stamp, image)
    return bag


def test_bag_without_right_images_is_one_line(trained: dict[str, Path], tmp_path: Path):
    bag = _rewrite(trained["field"], tmp_path / "left_only", right=None)
    result = _measure(trained, bag, tmp_path / "out")
    assert result.exit_code == 2
    assert TOPICS.right in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1


@pytest.mark.parametrize(("kind", "frame", "reason"), [("small", 3, "right image is 160x120 px"),
                                                       ("black", 5, "valid disparity")])
def test_bad_right_images_are_listed_skips(trained: dict[str, Path], tmp_path: Path, kind: str, frame: int,
                                           reason: str):
    bag = _rewrite(trained["field"], tmp_path / kind, right=kind)
    result = _measure(trained, bag, tmp_path / "out")
    assert result.exit_code == 0, result.output
    with (tmp_path / "out" / "skipped.csv").open() as fh:
        skipped = list(csv.DictReader(fh))
    reasons = {int(s["frame"]): s["reason"] for s in skipped}
    assert reason in reasons[frame]
    assert sum(reason in r for r in reasons.values()) == 1  # only the bad frame for that reason


def test_a_one_pixel_snip_gets_no_mask_and_no_crash(trained: dict[str, Path]):
    segmenter = load_stalk_segmenter(trained["segmenter"])
    masker = SnipMasker(segmenter, segmenter.config.min_snip_px)
    image = np.full((240, 320, 3), 120, np.uint8)
    masks = masker(image, [(10, 10, 11, 60), (100, 50, 130, 120)], np.zeros((2, 4), np.float32), 0)
    assert isinstance(masks[0], str) and "min_snip_px" in masks[0]
    assert masks[1].shape == (70, 30)
