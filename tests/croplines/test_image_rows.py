"""Image-space crop rows (uncalibrated cameras): a synthetic perspective comb is recovered and
scores CRDA 1 against its own truth; CRBD images are scored when the data is present."""

import numpy as np
import pytest

from agrivision.croplines.image_rows import ImageRowModel, fit_image_rows, fit_image_rows_rgb
from agrivision.errors import DataFormatError
from agrivision.evaluation.crda import crda

H, W = 240, 320


def _rows_image(model: ImageRowModel, width_fraction: float = 0.25) -> np.ndarray:
    """A vegetation mask with rows of width ``width_fraction * d(v)`` around the model's rows."""
    v = np.arange(H)[:, None].astype(float)
    u = np.arange(W)[None, :].astype(float)
    d = model.spacing(v)
    phase = ((u - model.u_vp) / d - model.phase) % 1.0
    dist = np.minimum(phase, 1 - phase)
    return ((dist < width_fraction / 2) & (v > 20)).astype(float)


def test_synthetic_perspective_rows_are_recovered():
    truth = ImageRowModel(u_vp=170.0, v_h=-60.0, slope_spacing=0.22, phase=0.3, rows_used=0)
    fit = fit_image_rows(_rows_image(truth))
    assert fit is not None
    v = np.arange(40, H, dtype=float)
    np.testing.assert_allclose(fit.spacing(v), truth.spacing(v), rtol=0.03)
    # The three central rows lie within 10 % of a spacing of the true ones: CRDA near 1.
    c = truth.u_vp - (W - 1) / 2 + truth.spacing(np.arange(H)) * truth.phase
    gt_c = np.where(np.arange(H) > 40, c, np.nan)
    gt_d = np.where(np.arange(H) > 40, truth.spacing(np.arange(H)), np.nan)
    assert crda(gt_c, gt_d, fit.central_rows(H, W), image_width=W) > 0.9


def test_no_vegetation_no_model_and_bad_input():
    assert fit_image_rows(np.zeros((H, W))) is None
    with pytest.raises(DataFormatError, match="finite"):
        fit_image_rows(np.full((H, W), np.nan))


def test_crbd_scores(shared_datasets, tmp_path):
    import json

    from agrivision.experiments.crbd import run

    data = shared_datasets / "crbd"
    if not data.is_dir():
        pytest.skip("crbd not in the shared datasets")
    lines = list(run(data, tmp_path / "crbd", limit=6))
    metrics = json.loads((tmp_path / "crbd" / "metrics.json").read_text())
    assert metrics["n_images"] == 6 and 0.0 <= metrics["crda_mean"] <= 1.0
    assert (tmp_path / "crbd" / "crda_histogram.png").is_file()
    assert "CRDA mean" in lines[-1]


def test_row_lines_agree_with_columns_and_scale_with_the_image():
    model = ImageRowModel(u_vp=170.0, v_h=-60.0, slope_spacing=0.22, phase=0.3, rows_used=0)
    v = np.array([0.0, 100.0, 239.0])
    for k in (-2, 0, 3):
        np.testing.assert_allclose(model.line(k).x_at(v), model.columns(v, [k])[:, 0], atol=1e-9)
    assert model.central_rows(H, W, m=1)[-1, 0] == pytest.approx(
        float(model.line(model.central_index(H, W)).x_at(H - 1)))
    # A pixel x of the small image is (x + 0.5) f - 0.5 in the image f times larger.
    big = model.scaled(2.0)
    np.testing.assert_allclose(big.columns(2 * v + 0.5, [-1, 2]), 2 * model.columns(v, [-1, 2]) + 0.5)
    np.testing.assert_allclose(big.spacing(2 * v + 0.5), 2 * model.spacing(v))
    # Across and down by different factors (a 320x240 fit of a 640x360 photo).
    wide = model.scaled(2.0, 1.5)
    np.testing.assert_allclose(wide.columns(1.5 * (v + 0.5) - 0.5, [-1, 2]),
                               2 * (model.columns(v, [-1, 2]) + 0.5) - 0.5)


def test_rgb_rows_found_on_a_shrunk_copy():
    truth = ImageRowModel(u_vp=340.0, v_h=-120.0, slope_spacing=0.22, phase=0.3, rows_used=0)
    v = np.arange(2 * H)[:, None].astype(float)
    u = np.arange(2 * W)[None, :].astype(float)
    phase = ((u - truth.u_vp) / truth.spacing(v) - truth.phase) % 1.0
    crop = (np.minimum(phase, 1 - phase) < 0.125) & (v > 40)
    rgb = np.where(crop[..., None], np.uint8([60, 160, 50]), np.uint8([120, 90, 60])).astype(np.uint8)
    fit = fit_image_rows_rgb(rgb, max_width_px=W)
    assert fit is not None
    rows = np.arange(80, 2 * H, dtype=float)
    k = truth.central_index(2 * H, 2 * W)
    # The fit is made at half size and scaled back: within 1 px (0.45 px seen).
    np.testing.assert_allclose(fit.line(fit.central_index(2 * H, 2 * W)).x_at(rows),
                               truth.line(k).x_at(rows), atol=1.0)
    with pytest.raises(DataFormatError, match="H, W, 3"):
        fit_image_rows_rgb(np.zeros((H, W)))
