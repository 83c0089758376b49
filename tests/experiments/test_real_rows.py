"""A segmentation network scored on real photos (experiments.real_rows): oracle segmenters built
from each data set's truth give exact scores; the network-free baselines keep their measured
values; bad input is refused or skipped and listed. Tests with data skip without it."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

from agrivision.classes import BACKGROUND, CROP, LANE
from agrivision.errors import DataFormatError
from agrivision.experiments import crdld
from agrivision.experiments import real_rows as rr
from agrivision.geometry.lines import Line2D
from agrivision.io.masks import read_image
from agrivision.rowfollow.fieldmodel import FieldModel

#: SOURCE.md of autolabel_strawberry: strip edges across the row (m), lane spacing, duty cycle.
SOURCE_EDGES_M = (-1.55, -0.95, -0.30, 0.30, 0.95, 1.55)
SOURCE_LANE_SPACING_M, SOURCE_DUTY, SOURCE_EXTENT_M = 1.25, 0.48, 5.0
#: Half width (px) of the crop band an oracle paints along a true row line.
BAND_HALF_PX = 8


def _data(shared_datasets: Path, name: str) -> Path:
    root = shared_datasets / name
    if not root.is_dir():
        pytest.skip(f"{name} not found at {root}")
    return root


def _digest(rgb: np.ndarray) -> str:
    """Which photo an oracle segmenter was given."""
    return hashlib.sha1(np.ascontiguousarray(rgb).tobytes()).hexdigest()


def _all_lane(rgb: np.ndarray) -> np.ndarray:
    return np.full(rgb.shape[:2], LANE, np.uint8)


# ---------------------------------------------------------------------------- without data
def test_default_field_model_is_the_authors_strawberry_field():
    model = FieldModel()
    assert rr.STRAWBERRY_FIELD == model
    assert model == FieldModel(SOURCE_LANE_SPACING_M, SOURCE_DUTY * SOURCE_LANE_SPACING_M, SOURCE_EXTENT_M)
    edges = sorted({e for _, lo, hi in model.strips() for e in (lo, hi)})
    np.testing.assert_allclose(edges, SOURCE_EDGES_M, atol=1e-12)
    crops = sorted(lo for cls, lo, _ in model.strips() if cls == CROP)
    np.testing.assert_allclose(crops, [-1.55, -0.30, 0.95], atol=1e-12)  # crop, lane, crop, lane, crop


def test_missing_folders_name_the_path_and_what_was_expected(tmp_path):
    missing = tmp_path / "nowhere"
    for score, expected in ((rr.score_strawberry, "autolabel_strawberry"), (rr.score_crdld, "CRDLDv2"),
                            (rr.score_maize, "maize_rows_roi")):
        with pytest.raises(DataFormatError, match=f"nowhere.*{expected}"):
            score(_all_lane, missing, tmp_path / "out")


def test_yolo_boxes_near_box_and_inside_test(tmp_path):
    label = tmp_path / "x.txt"
    # The near box (largest y_center) listed last: the choice must not rely on line order.
    label.write_text("0 0.5 0.1 0.1 0.1\n0 0.5 0.3 0.2 0.2\n\n0 0.5 0.8 0.5 0.4")
    boxes = rr.read_yolo_boxes(label, 1920, 1080)
    assert boxes.shape == (3, 4)
    near = rr.near_box(boxes)
    np.testing.assert_allclose(near, [480.0, 648.0, 1440.0, 1080.0])
    vertical = Line2D.from_points((960.0, 0.0), (960.0, 1079.0))
    inside, columns = rr.line_in_box(vertical, near, 1080)
    assert inside and columns == pytest.approx([960.0] * 3)
    # Leaves the box between its top edge and the bottom image row (clipped from 1080).
    slanted = Line2D.from_points((960.0, 648.0), (1500.0, 1079.0))
    inside, columns = rr.line_in_box(slanted, near, 1080)
    assert not inside and columns[0] == pytest.approx(960.0) and columns[2] == pytest.approx(1500.0)
    assert rr.line_in_box(None, near, 1080)[0] is False
    label.write_text("0 0.5 0.8 0.5\n")
    with pytest.raises(DataFormatError, match="x.txt:1: expected 5 finite numbers"):
        rr.read_yolo_boxes(label, 1920, 1080)
    label.write_text("")
    with pytest.raises(DataFormatError, match="found none"):
        rr.read_yolo_boxes(label, 1920, 1080)


def test_central_row_of_a_mask_is_the_band_over_the_bottom_centre():
    h, w = 240, 320
    rows = [Line2D.from_points((160.0, 40.0), (u, h - 1.0)) for u in (20.0, 170.0, 320.0)]
    v = np.arange(h, dtype=np.float64)[:, None]
    u = np.arange(w, dtype=np.float64)[None, :]
    mask = np.full((h, w), LANE, np.uint8)
    mask[:40] = BACKGROUND
    for line in rows:
        mask[(np.abs(u - line.x_at(v)) <= 5) & (v >= 40)] = CROP  # the bands merge near (160, 40)
    found = rr.mask_central_row(mask, v_from=100.0)
    assert found is not None
    for row in (100.0, 170.0, h - 1.0):
        assert float(found.x_at(row)) == pytest.approx(float(rows[1].x_at(row)), abs=0.6)
    assert rr.mask_central_row(np.full((h, w), LANE, np.uint8), v_from=100.0) is None
    with pytest.raises(DataFormatError, match="expected an \\(H, W\\) class mask"):
        rr.mask_central_row(np.zeros((h, w, 3), np.uint8), v_from=0.0)


# ---------------------------------------------------------------------------- strawberry
def _label_oracle(root: Path, swap: bool = False):
    """The projected label for each posed photo (found by its pixels), all lane for the others;
    ``swap`` exchanges crop and lane."""
    projector = rr.strawberry_projector(root)
    labels = {_digest(read_image(root / name)): projector.project(*pose)
              for name, pose in rr.STRAWBERRY_POSES.items()}

    def segment(rgb: np.ndarray) -> np.ndarray:
        mask = labels.get(_digest(rgb), _all_lane(rgb))
        if swap:
            mask = np.choose(mask, np.array([BACKGROUND, LANE, CROP], np.uint8)).astype(np.uint8)
        return mask

    return segment


def test_strawberry_label_oracle_scores_one_and_swapped_classes_zero(shared_datasets, tmp_path):
    root = _data(shared_datasets, "autolabel_strawberry")
    exact = rr.score_strawberry(_label_oracle(root), root, tmp_path)
    for key in ("fw_iou", "fw_iou_straight", "iou_crop", "iou_lane"):
        assert exact[key] == 1.0
    assert exact["skipped"] == {}
    assert sorted(p.name for p in tmp_path.glob("strawberry_*.png")) == [
        "strawberry_20201003_L5_S_slaloam_00085.png", "strawberry_demo_im.png",
        "strawberry_slalom.png", "strawberry_straight.png"]
    assert read_image(tmp_path / "strawberry_slalom.png").shape == (480, 2 * 640 + rr.PANEL_GAP_PX, 3)
    # Baseline (ExG + Otsu over the non-dark pixels, closed), measured: slalom fwIoU 0.778 (crop
    # IoU 0.742, lane 0.807), straight 0.707.
    base = exact["baseline"]
    assert base["fw_iou"] == pytest.approx(0.778, abs=0.01)
    assert base["iou_crop"] == pytest.approx(0.742, abs=0.01)
    assert base["iou_lane"] == pytest.approx(0.807, abs=0.01)
    assert base["fw_iou_straight"] == pytest.approx(0.707, abs=0.01)
    swapped = rr.score_strawberry(_label_oracle(root, swap=True), root, tmp_path)
    assert swapped["fw_iou"] < 0.1 and swapped["fw_iou_straight"] < 0.1
    assert swapped["baseline"]["fw_iou"] == base["fw_iou"]


def test_a_mask_of_another_shape_is_refused(shared_datasets, tmp_path):
    root = _data(shared_datasets, "autolabel_strawberry")
    wrong = r"expected a class mask of shape \(480, 640\).*got shape \(240, 320\)"
    with pytest.raises(DataFormatError, match=wrong):
        rr.score_strawberry(lambda rgb: np.zeros((240, 320), np.uint8), root, tmp_path)
    with pytest.raises(DataFormatError, match="class values"):
        rr.score_strawberry(lambda rgb: np.full(rgb.shape[:2], 7, np.uint8), root, tmp_path)


# ---------------------------------------------------------------------------- CRDLD
def _band_oracle(root: Path, limit: int):
    """Crop bands of +-BAND_HALF_PX around each labelled line, lane between (first ``limit``)."""
    labels = {_digest(read_image(image)): label for image, label in crdld.pairs(root)[:limit]}

    def segment(rgb: np.ndarray) -> np.ndarray:
        h, w = rgb.shape[:2]
        lines = crdld.label_lines(read_image(labels[_digest(rgb)]))
        v = np.arange(h, dtype=np.float64)[:, None]
        u = np.arange(w, dtype=np.float64)[None, :]
        mask = np.full((h, w), LANE, np.uint8)
        for line in lines:
            mask[np.abs(u - line.x_at(v)) <= BAND_HALF_PX] = CROP
        return mask

    return segment


def test_crdld_band_oracle_finds_the_right_row_and_the_baseline_keeps_its_score(shared_datasets, tmp_path):
    root = _data(shared_datasets, "crdld")
    result = rr.score_crdld(_band_oracle(root, 10), root, tmp_path, limit=10)
    assert result["n_images"] == 10 and result["n_without_detection"] == 0
    assert result["right_row_fraction"] >= 0.95
    assert result["angle_deg_median"] < 0.5
    assert result["offset_px_median"] < 1.0  # seen: 0.02 px, 0.007 deg
    assert set(result["per_image"]) == {p.stem for p, _ in crdld.pairs(root)[:10]}
    # Baseline (crdld.detect_central_row) on the first 10, measured: all right, |angle| median
    # 2.03 deg, |offset| median 9.6 px (on all 34: 91 %, 2.03 deg, 8.5 px, as crdld.run).
    base = result["baseline"]
    assert base["n_images"] == 10 and base["n_without_detection"] == 0
    assert base["right_row_fraction"] == 1.0
    assert base["angle_deg_median"] == pytest.approx(2.03, abs=0.05)
    assert base["offset_px_median"] == pytest.approx(9.6, abs=0.5)
    first = [p.stem for p, _ in crdld.pairs(root)[: crdld.WORST_SHOWN]]
    assert {f"crdld_{stem}.png" for stem in first} <= {p.name for p in tmp_path.glob("crdld_*.png")}
    assert len(list(tmp_path.glob("crdld_worst_*.png"))) == crdld.WORST_SHOWN


def test_crdld_all_lane_has_no_detection_and_unreadable_photos_are_skipped(shared_datasets, tmp_path):
    source = crdld.pairs(_data(shared_datasets, "crdld"))[:2]
    data = tmp_path / "crdld"
    (data / "image").mkdir(parents=True)
    (data / "label").mkdir()
    for image, label in source:
        shutil.copy(image, data / "image" / image.name)
        shutil.copy(label, data / "label" / label.name)
    (data / "image" / "999.jpg").write_bytes(b"not a jpeg")
    shutil.copy(source[0][1], data / "label" / "999.jpg")
    result = rr.score_crdld(_all_lane, data, tmp_path / "out")
    assert result["n_images"] == 2 and result["n_without_detection"] == 2
    assert result["right_row_fraction"] == 0.0 and np.isnan(result["angle_deg_median"])
    assert list(result["skipped"]) == ["999.jpg"]
    assert result["baseline"]["n_images"] == 2


# ---------------------------------------------------------------------------- maize
def _maize_band(root: Path, at_left_edge: bool = False):
    """A crop band along the near box's vertical centre line (or near the left image edge)."""

    stems = {_digest(read_image(p)): p.stem for p in (root / rr.MAIZE_IMAGES).glob("*.jpg")}

    def segment(rgb: np.ndarray) -> np.ndarray:
        h, w = rgb.shape[:2]
        label = root / rr.MAIZE_LABELS / f"{stems[_digest(rgb)]}.txt"
        box = rr.near_box(rr.read_yolo_boxes(label, w, h))
        centre = 35 if at_left_edge else round((box[0] + box[2]) / 2)
        mask = np.full((h, w), LANE, np.uint8)
        mask[:, centre - 12: centre + 13] = CROP
        return mask

    return segment


def test_maize_band_in_the_near_box_is_inside_and_at_the_edge_is_not(shared_datasets, tmp_path):
    root = _data(shared_datasets, "maize_rows_roi")
    n = len(list((root / rr.MAIZE_IMAGES).glob("*.jpg")))
    inside = rr.score_maize(_maize_band(root), root, tmp_path)
    assert inside["n_images"] == n and inside["inside_fraction"] == 1.0
    assert inside["skipped"] == {}
    assert len(list(tmp_path.glob("maize_*.png"))) == n
    assert read_image(next(tmp_path.glob("maize_*.png"))).shape == (540, rr.MAIZE_OVERLAY_WIDTH_PX, 3)
    # Baseline (the curved-row comb's central row from the near box's top down), measured: the
    # followed row is inside the near box on all 4 photos here.
    assert inside["baseline"]["n_images"] == n and inside["baseline"]["inside_fraction"] == 1.0
    outside = rr.score_maize(_maize_band(root, at_left_edge=True), root, tmp_path)
    assert outside["inside_fraction"] == 0.0
    assert all(m["columns_px"] == [35.0] * 3 for m in outside["per_image"].values())


def test_maize_unreadable_photo_or_label_is_skipped(shared_datasets, tmp_path):
    root = _data(shared_datasets, "maize_rows_roi")
    data = tmp_path / "maize"
    (data / rr.MAIZE_IMAGES).mkdir(parents=True)
    (data / rr.MAIZE_LABELS).mkdir(parents=True)
    photo = sorted((root / rr.MAIZE_IMAGES).glob("*.jpg"))[0]
    shutil.copy(photo, data / rr.MAIZE_IMAGES / "1.jpg")
    shutil.copy(root / rr.MAIZE_LABELS / f"{photo.stem}.txt", data / rr.MAIZE_LABELS / "1.txt")
    shutil.copy(photo, data / rr.MAIZE_IMAGES / "2.jpg")  # no label
    (data / rr.MAIZE_IMAGES / "3.jpg").write_bytes(b"broken")
    result = rr.score_maize(_all_lane, data, tmp_path / "out")
    assert result["n_images"] == 1 and result["inside_fraction"] == 0.0
    assert set(result["skipped"]) == {"2.jpg", "3.jpg"}
    assert "2.txt" in result["skipped"]["2.jpg"]
