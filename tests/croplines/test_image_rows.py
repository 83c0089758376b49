"""Image-space crop rows (uncalibrated cameras): a synthetic perspective comb is recovered and
scores CRDA 1 against its own truth; CRBD images are scored when the data is present."""

import numpy as np
import pytest

from agrivision.croplines.curved_rows import CurvedRowModel, fit_curved_rows, fit_curved_rows_rgb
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
    lines = list(run(data, tmp_path / "crbd", limit=4))
    metrics = json.loads((tmp_path / "crbd" / "metrics.json").read_text())
    # The first four images (001-004): mean CRDA 0.833 with the curved-row detector (all 94: 0.809).
    assert metrics["n_images"] == 4 and metrics["crda_mean"] > 0.75
    assert metrics["n_tuning"] + metrics["n_heldout"] == 4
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


# ----------------------------------------------------------------------------- curved rows

def _curved_truth(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row 0's column and the spacing of a bending comb: ``u0`` quadratic in ``v`` (the rows
    swing 40 px to the right between the bottom and the top), ``d`` linear (perspective)."""
    d = 0.3 * (v + 60.0)
    u0 = (W - 1) / 2 + 6.0 + 40.0 * ((H - 1 - v) / H) ** 2
    return u0, d


def test_curved_rows_are_recovered():
    v = np.arange(H, dtype=float)
    u0, d = _curved_truth(v)
    k = np.arange(-6, 7)
    cols = u0[:, None] + k[None, :] * d[:, None]
    u = np.arange(W, dtype=float)
    dist = np.abs(u[None, None, :] - cols[:, :, None]).min(axis=1)
    score = ((dist < 0.1 * d[:, None]) & (v[:, None] > 20)).astype(float)
    fit = fit_curved_rows(score)
    assert fit is not None
    # Tolerance: the three central rows' columns within 3 px of the truth in every image row
    # from v = 40 down (3-8 % of the 30 .. 90 px spacing there; 0.51 px worst seen; the
    # straight comb of fit_image_rows is 10.5 px off).
    rows = np.arange(40, H)
    truth = u0[:, None] + np.arange(-1, 2)[None, :] * d[:, None]
    np.testing.assert_allclose(fit.central_rows(H, W)[rows], truth[rows], atol=3.0)
    # A straight comb through one vanishing point cannot follow the bend.
    straight = fit_image_rows(score)
    assert straight is not None
    assert np.abs(straight.central_rows(H, W)[rows] - truth[rows]).max() > 3.0


def test_sparse_every_other_row_keeps_the_true_spacing():
    """Rows of plant blobs; every second row keeps only a third of its plants (the sparse-plant
    case where twice the spacing is the tempting answer). The fitted spacing at the bottom must
    be the true one (within 5 %; 0.5 % seen), not twice it, and the central row within a tenth
    of a spacing (0.2 px seen). (The straight fit also passes this one; on CRBD 088 it did not.)"""
    rng = np.random.default_rng(3)
    v = np.arange(H, dtype=float)
    u0, d = (W - 1) / 2 + 0.0 * v, 0.3 * (v + 60.0)
    score = np.zeros((H, W))
    for k in range(-6, 7):
        keep = 1.0 if k % 2 == 0 else 1 / 3
        for vc in np.arange(30.0, H, 12.0):
            if rng.random() < keep:
                uc = u0[int(vc)] + k * d[int(vc)]
                r = 0.07 * d[int(vc)]
                yy, xx = np.ogrid[:H, :W]
                score[(yy - vc) ** 2 + (xx - uc) ** 2 < r**2] = 1.0
    fit = fit_curved_rows(score)
    assert fit is not None
    assert float(fit.spacing(H - 1)) == pytest.approx(float(d[-1]), rel=0.05)
    np.testing.assert_allclose(fit.central_rows(H, W, m=1)[60:, 0], u0[60:], atol=0.1 * d[-1])


def test_curved_model_bad_input_lines_and_scaling():
    assert fit_curved_rows(np.zeros((H, W))) is None
    with pytest.raises(DataFormatError, match="finite"):
        fit_curved_rows(np.full((H, W), np.nan))
    with pytest.raises(DataFormatError, match="H, W, 3"):
        fit_curved_rows_rgb(np.zeros((H, W)))
    model = CurvedRowModel(offset_coef=(160.0, -5.0, 8.0), spacing_coef=(50.0, 30.0), v_centre=119.5,
                           v_scale=119.5, v_top=20.0, rows_used=0)
    v = np.array([20.0, 100.0, 239.0])
    wide = model.scaled(2.0, 1.5)
    np.testing.assert_allclose(wide.columns(1.5 * (v + 0.5) - 0.5, [-1, 2]),
                               2 * (model.columns(v, [-1, 2]) + 0.5) - 0.5)
    np.testing.assert_allclose(wide.spacing(1.5 * (v + 0.5) - 0.5), 2 * model.spacing(v))
    # A straight model row: line() goes through its columns.
    straight = CurvedRowModel(offset_coef=(160.0, -20.0), spacing_coef=(50.0, 30.0), v_centre=119.5,
                              v_scale=119.5, v_top=0.0, rows_used=0)
    k = straight.central_index(H, W)
    np.testing.assert_allclose(straight.line(k).x_at(v), straight.columns(v, [k])[:, 0], atol=1e-6)
