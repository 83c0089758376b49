"""CRDA (Vidović, Cupec and Hocenski 2016) and the CRBD ``.crp`` reader.

Expected values are worked out by hand from the definition in ``agrivision.evaluation.crda``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agrivision.errors import DataFormatError, GeometryError
from agrivision.evaluation.crda import (
    CRBD_IMAGE_HEIGHT,
    CRBD_IMAGE_WIDTH,
    centre_column,
    crda,
    crda_by_shift,
    gt_columns,
    read_crp,
)

WIDTH = 64
HEIGHT = 10
GT_ROWS = 6  # bottom image rows with truth
SPACING_PX = 20.0  # sigma * d = 2 px with sigma = 0.1
ROWS = np.arange(-1, 2)  # the m = 3 detected rows, left to right


def _truth(height: int = HEIGHT, gt_rows: int = GT_ROWS) -> tuple[np.ndarray, np.ndarray]:
    c = np.full(height, np.nan)
    d = np.full(height, np.nan)
    c[height - gt_rows:] = np.linspace(-3.0, 2.0, gt_rows)
    d[height - gt_rows:] = np.linspace(SPACING_PX, SPACING_PX, gt_rows)
    return c, d


def test_centre_column_is_between_the_middle_pixels() -> None:
    assert centre_column(320) == 159.5
    assert centre_column(5) == 2.0


def test_ground_truth_itself_scores_one() -> None:
    c, d = _truth()
    u = gt_columns(c, d, ROWS, WIDTH)
    assert crda(c, d, u, image_width=WIDTH) == pytest.approx(1.0)


def test_shift_by_one_row_period_scores_one_but_not_by_four() -> None:
    # One shift of the truth index holds for the whole image, so a detection that is one (or
    # three) whole periods off everywhere still scores 1; four periods leave the 9 truth rows
    # k = -4..4 and score 0 (the nearest shift is one period = 10 sigma away).
    c, d = _truth()
    for periods, expected in [(1, 1.0), (-1, 1.0), (3, 1.0), (-3, 1.0), (4, 0.0), (-4, 0.0)]:
        u = gt_columns(c, d, ROWS + periods, WIDTH)
        assert crda(c, d, u, image_width=WIDTH) == pytest.approx(expected, abs=1e-12), periods
    by_shift = crda_by_shift(c, d, gt_columns(c, d, ROWS + 1, WIDTH), image_width=WIDTH)
    np.testing.assert_allclose(by_shift, [0, 0, 0, 0, 1, 0, 0], atol=1e-12)


def test_offset_of_sigma_times_spacing_scores_zero() -> None:
    c, d = _truth()
    u = gt_columns(c, d, ROWS, WIDTH) + 0.1 * d[:, None]
    assert crda(c, d, u, image_width=WIDTH) == pytest.approx(0.0, abs=1e-12)
    assert crda(c, d, u - 2.0 * 0.1 * d[:, None], image_width=WIDTH) == pytest.approx(0.0, abs=1e-12)


def test_intermediate_value_by_hand() -> None:
    c, d = _truth()
    u = gt_columns(c, d, ROWS, WIDTH)
    # Centre row 1 px off (sigma d = 2 px): s = 1 - (1/2)^2 = 0.75 in every truth row; the
    # left row 1.5 px off in the bottom 3 truth rows: s = 1 - 0.75^2 = 0.4375; the right row
    # missing (NaN) in the top truth row: 0. Mean over 3 x 6 scores:
    u[:, 1] += 1.0
    u[-3:, 0] -= 1.5
    u[HEIGHT - GT_ROWS, 2] = np.nan
    expected = (6 * 0.75 + 3 * 1.0 + 3 * 0.4375 + 5 * 1.0 + 0.0) / 18
    assert crda(c, d, u, image_width=WIDTH) == pytest.approx(expected, abs=1e-12)


def test_rows_without_truth_are_ignored() -> None:
    c, d = _truth()
    u = gt_columns(c, d, ROWS, WIDTH)
    u[: HEIGHT - GT_ROWS] = 1e6  # garbage where there is no truth
    assert crda(c, d, u, image_width=WIDTH) == pytest.approx(1.0)


def test_other_sigma_and_m() -> None:
    c, d = _truth()
    rows5 = np.arange(-2, 3)
    u = gt_columns(c, d, rows5, WIDTH) + 2.0  # 2 px off, sigma d = 4 px: s = 0.75
    assert crda(c, d, u, m=5, sigma=0.2, image_width=WIDTH) == pytest.approx(0.75)


def test_bad_arguments() -> None:
    c, d = _truth()
    u = gt_columns(c, d, ROWS, WIDTH)
    with pytest.raises(GeometryError, match="shape"):
        crda(c, d, u[:, :2], image_width=WIDTH)
    with pytest.raises(GeometryError, match="odd"):
        crda(c, d, gt_columns(c, d, np.arange(4), WIDTH), m=4, image_width=WIDTH)
    with pytest.raises(GeometryError, match="no image row"):
        crda(np.full(HEIGHT, np.nan), np.full(HEIGHT, np.nan), u, image_width=WIDTH)


def test_read_crp_pads_the_top_rows(tmp_path: Path) -> None:
    path = tmp_path / "x.crp"
    path.write_bytes(b"-7.5\t42.25\r\n-7.25\t42.5\r\n")
    c, d = read_crp(path, image_height=4)
    np.testing.assert_array_equal(np.isnan(c), [True, True, False, False])
    np.testing.assert_allclose(c[2:], [-7.5, -7.25])
    np.testing.assert_allclose(d[2:], [42.25, 42.5])


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"", "empty"),
        (b"1 2\n" * 5, "5 lines"),
        (b"1 2 3\n", "2 numbers"),
        (b"1 x\n", "2 numbers"),
        (b"1 nan\n", "finite"),
        (b"1 0\n", "d > 0"),
    ],
)
def test_read_crp_rejects_bad_files(tmp_path: Path, content: bytes, match: str) -> None:
    path = tmp_path / "bad.crp"
    path.write_bytes(content)
    with pytest.raises(DataFormatError, match=match) as info:
        read_crp(path, image_height=4)
    assert "bad.crp" in str(info.value)


def test_read_crp_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match="cannot read"):
        read_crp(tmp_path / "missing.crp")


def test_real_crbd_file(shared_datasets: Path) -> None:
    gt_dir = shared_datasets / "crbd" / "CRBD" / "GT data"
    files = sorted(gt_dir.glob("*.crp"))
    if not files:
        pytest.skip(f"no .crp files in {gt_dir}")
    path = gt_dir / "crop_row_001.crp"
    path = path if path.exists() else files[0]
    lines = len([ln for ln in path.read_text().splitlines() if ln.strip()])
    c, d = read_crp(path)
    assert c.shape == d.shape == (CRBD_IMAGE_HEIGHT,)
    assert np.isfinite(c).sum() == lines
    assert np.all(np.isnan(c[: CRBD_IMAGE_HEIGHT - lines]))
    assert np.all(d[np.isfinite(d)] > 0)
    # Its own truth scores 1 on the 320-px-wide image.
    own = gt_columns(c, d, ROWS, CRBD_IMAGE_WIDTH)
    assert crda(c, d, own, image_width=CRBD_IMAGE_WIDTH) == pytest.approx(1.0)
    if path.name == "crop_row_001.crp":  # SOURCE.md: 238 lines, first line -7.170042 42.270042
        assert lines == 238
        assert c[CRBD_IMAGE_HEIGHT - lines] == pytest.approx(-7.170042)
        assert d[CRBD_IMAGE_HEIGHT - lines] == pytest.approx(42.270042)
