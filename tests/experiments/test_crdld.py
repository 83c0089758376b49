"""CRDLD central-row scoring: label lines recovered from drawn JPEG labels, error measures on
known lines, the detector on a synthetic photo; real images scored when the data is present."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from agrivision.errors import DataFormatError
from agrivision.experiments import crdld
from agrivision.geometry.lines import Line2D

H = W = 512
#: Three labelled rows through a vanishing point at (250, 60): bottom columns 90, 270, 450.
VP = (250.0, 60.0)
BOTTOM_U = (90.0, 270.0, 450.0)


def _truth_lines() -> list[Line2D]:
    return [Line2D.from_points(VP, (u, H - 1)) for u in BOTTOM_U]


def _label_jpeg(lines: list[Line2D]) -> np.ndarray:
    """White 6 px lines on black through a JPEG round trip, like CRDLD's label files."""
    image = np.zeros((H, W), np.uint8)
    for line in lines:
        ends = [(round(float(line.x_at(v))), v) for v in (80, H - 1)]
        cv2.line(image, ends[0], ends[1], 255, 6)
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 75])
    assert ok
    return cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)


def test_label_lines_are_recovered_from_a_jpeg_label():
    found = sorted(crdld.label_lines(_label_jpeg(_truth_lines())), key=lambda line: float(line.x_at(H - 1)))
    assert len(found) == 3
    for line, truth in zip(found, _truth_lines(), strict=True):
        # Drawing rounds the end points to pixels: within 1 px and 0.3 deg.
        assert float(line.x_at(H - 1)) == pytest.approx(float(truth.x_at(H - 1)), abs=1.0)
        assert float(line.x_at(300)) == pytest.approx(float(truth.x_at(300)), abs=1.0)
        assert np.degrees(line.angle) == pytest.approx(np.degrees(truth.angle), abs=0.3)
    # A blank label holds no line; a short stroke is not a row line.
    assert crdld.label_lines(np.zeros((H, W), np.uint8)) == []
    stub = np.zeros((H, W), np.uint8)
    cv2.line(stub, (100, H - 1), (100, H - 30), 255, 6)
    assert crdld.label_lines(stub) == []


def test_central_line_and_spacing_known_values():
    lines = _truth_lines()
    central = crdld.central_line(lines, H, W)
    assert central is lines[1]  # bottom column 270 is nearest the centre column 255.5
    v = np.array([H - 1.0, 285.5])  # halfway between the vanishing point row and the bottom
    np.testing.assert_allclose(crdld.row_spacing_px(lines, central, v), [180.0, 90.0])
    assert np.isnan(crdld.row_spacing_px([central], central, v)).all()


def test_central_row_error_known_values():
    truth = Line2D.from_points((200.0, 0.0), (200.0, H - 1))  # vertical at u = 200
    v = np.arange(256, H, dtype=np.float64)
    spacing = np.full(v.shape, 100.0)
    same = crdld.central_row_error(truth, truth, spacing, v)
    assert (same.offset_px, same.angle_deg, same.mean_error_spacings) == pytest.approx((0, 0, 0), abs=1e-9)
    shifted = crdld.central_row_error(Line2D.from_points((210.0, 0.0), (210.0, H - 1)), truth, spacing, v)
    assert shifted.offset_px == pytest.approx(10.0)
    assert shifted.mean_error_spacings == pytest.approx(0.1)
    # Tilted by atan(0.1) about the bottom point: the offset there is 0, the angle 5.71 deg, the
    # mean distance 0.1 px per image row above the bottom.
    tilted = Line2D.from_point_direction((200.0, H - 1.0), (0.1, 1.0))
    err = crdld.central_row_error(tilted, truth, spacing, v)
    assert err.offset_px == pytest.approx(0.0, abs=1e-9)
    assert abs(err.angle_deg) == pytest.approx(np.degrees(np.arctan(0.1)))
    assert err.mean_error_spacings == pytest.approx(np.mean(0.1 * (H - 1 - v)) / 100.0)


def _field_photo(lines: list[Line2D], rng: np.random.Generator) -> np.ndarray:
    """Brown soil with green crop rows along ``lines`` (width growing towards the camera)."""
    photo = np.empty((H, W, 3), np.uint8)
    photo[:] = (120, 90, 60)
    v = np.arange(H, dtype=np.float64)[:, None]
    u = np.arange(W, dtype=np.float64)[None, :]
    for line in lines:
        half_width = 0.05 * (v - VP[1])  # a twentieth of the row's distance to the horizon
        on = (np.abs(u - line.x_at(v)) < half_width) & (v > 120)
        photo[on] = (60, 160, 50)
    noise = rng.normal(0, 6, photo.shape)
    return np.clip(photo + noise, 0, 255).astype(np.uint8)


def test_detector_finds_the_central_row_of_a_synthetic_photo():
    # A regular comb: rows every 180 px at the bottom (the three labelled ones and their
    # neighbours), as on CRDLD's wider images that are shrunk to 256 px for the fit.
    comb = [Line2D.from_points(VP, (u, H - 1)) for u in np.arange(-450.0, 1000.0, 180.0)]
    detected = crdld.detect_central_row(_field_photo(comb, np.random.default_rng(0)))
    assert detected is not None
    lines = _truth_lines()
    central = crdld.central_line(lines, H, W)
    v = np.arange(int(crdld.LABEL_SEPARATE_BELOW * H), H, dtype=np.float64)
    err = crdld.central_row_error(detected, central, crdld.row_spacing_px(lines, central, v), v)
    # Seen: -0.8 px, 0.19 deg, 0.0025 spacings.
    assert abs(err.offset_px) < 2.0
    assert abs(err.angle_deg) < 0.5
    assert err.mean_error_spacings < 0.01


def test_bad_layout_names_the_expected_folders(tmp_path):
    with pytest.raises(DataFormatError, match="CRDLDv2/Test Dataset/image"):
        crdld.pairs(tmp_path)


def test_unscorable_images_are_skipped_and_listed(tmp_path):
    data = tmp_path / "crdld"
    (data / "image").mkdir(parents=True)
    (data / "label").mkdir()
    rng = np.random.default_rng(1)
    comb = [Line2D.from_points(VP, (u, H - 1)) for u in np.arange(-450.0, 1000.0, 180.0)]
    for name, label in (("1", _label_jpeg(_truth_lines())), ("2", np.zeros((H, W), np.uint8)),
                        ("3", np.zeros((H // 2, W // 2), np.uint8))):
        cv2.imwrite(str(data / "image" / f"{name}.jpg"), _field_photo(comb, rng)[..., ::-1])
        cv2.imwrite(str(data / "label" / f"{name}.jpg"), label)
    lines = list(crdld.run(data, tmp_path / "out"))
    assert lines[0] == "skipped 2.jpg: no labelled line"
    assert lines[1] == "skipped 3.jpg: label 256x256, image 512x512"
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["n_images"] == 1 and metrics["right_row_fraction"] == 1.0
    assert metrics["skipped.2.jpg"] == "no labelled line"


def test_crdld_real_images(shared_datasets, tmp_path):
    data = shared_datasets / "crdld"
    if not data.is_dir():
        pytest.skip(f"CRDLD not found at {data}")
    lines = list(crdld.run(data, tmp_path, limit=8))
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["n_images"] == 8 and "wrote" in lines[-1]
    # Full run (34 images, curved_rows without refinement): right row 91 %, |offset| median
    # 8.5 px, |angle| median 2.03 deg (straight comb before: 88 %, 9.1 px, 1.47 deg).
    # The first eight (0 .. 95) are all found, with mean errors of 0.013-0.075 row spacings.
    assert metrics["right_row_fraction"] == 1.0
    assert metrics["offset_px_median"] < 20.0
    assert metrics["angle_deg_median"] < 4.0
    assert 200.0 < metrics["spacing_px_median"] < 320.0
    assert len(list(tmp_path.glob("worst_*.png"))) == crdld.WORST_SHOWN
