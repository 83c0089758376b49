"""CWFID vegetation IoU (seed 4 on real red + NIR images) and the red + NIR segmentation of
:mod:`agrivision.croplines.spectral_threshold`; the data test skips without data."""

from __future__ import annotations

import json

import numpy as np
import pytest
from skimage.filters import threshold_li

from agrivision.croplines import spectral_threshold as st
from agrivision.croplines.vegetation import ndvi, threshold_global
from agrivision.errors import DataFormatError
from agrivision.experiments import cwfid


def _iou(pred: np.ndarray, truth: np.ndarray) -> float:
    return float((pred & truth).sum() / (pred | truth).sum())


def _shaded_scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """128 x 128 uint8 red / NIR and the plant truth: sunlit soil (R 70, NIR 78) on the left,
    shaded soil (R 6, NIR 14: NDVI 0.4) on the right, four plant discs of radius 16 px
    (R 40, NIR 140: NDVI 0.56), Gaussian sensor noise of 2 counts in both bands."""
    rng = np.random.default_rng(seed)
    red, nir = np.full((128, 128), 70.0), np.full((128, 128), 78.0)
    red[:, 64:], nir[:, 64:] = 6.0, 14.0
    yy, xx = np.mgrid[:128, :128]
    truth = np.zeros((128, 128), bool)
    for cy, cx in ((32, 32), (96, 32), (32, 96), (96, 96)):
        truth |= (yy - cy) ** 2 + (xx - cx) ** 2 <= 16 ** 2
    red[truth], nir[truth] = 40.0, 140.0
    def noisy(band: np.ndarray) -> np.ndarray:
        return np.clip(np.round(band + rng.normal(0.0, 2.0, band.shape)), 0, 255).astype(np.uint8)
    return noisy(red), noisy(nir), truth


# ----------------------------------------------------------------------------- indices


def test_savi_known_values_and_limits():
    red = np.array([[0, 255, 100, 0]], np.uint8)
    nir = np.array([[255, 0, 100, 0]], np.uint8)
    # (1 + L)(n - r) / (n + r + L), L = 0.5: 1.5 / 1.5 = 1, -1, 0 for equal bands, 0 for black.
    assert st.savi(red, nir)[0].tolist() == pytest.approx([1.0, -1.0, 0.0, 0.0], abs=1e-6)
    # uint8 is scaled by 255: the same as float reflectance.
    assert np.allclose(st.savi(red, nir), st.savi(red / 255.0, nir / 255.0), atol=1e-6)
    # Dark soil: NDVI 0.4 at R 6 / NIR 14 counts, SAVI stays near bright soil's value.
    dark = st.savi(np.array([[6]], np.uint8), np.array([[14]], np.uint8))[0, 0]
    assert dark == pytest.approx(1.5 * (8 / 255) / (20 / 255 + 0.5), rel=1e-5)
    assert dark < 0.1 < ndvi(np.array([[6]], np.uint8), np.array([[14]], np.uint8))[0, 0]
    assert st.difference_index(red, nir)[0].tolist() == pytest.approx([1.0, -1.0, 0.0, 0.0])
    assert st.ratio_index(np.array([[50]], np.uint8), np.array([[100]], np.uint8))[0, 0] == pytest.approx(
        (100 / 255) / (50 / 255 + st.RATIO_EPS), rel=1e-6)


def test_savi_segmentation_survives_shaded_soil_where_ndvi_otsu_fails():
    red, nir, truth = _shaded_scene()
    # NDVI + Otsu puts the threshold between the sunlit soil and the shaded soil + plants.
    assert _iou(threshold_global(ndvi(red, nir)), truth) < 0.4  # measured 0.38
    assert _iou(st.threshold_auto(st.savi(red, nir), "otsu"), truth) == 1.0
    # The default (smoothed SAVI, Li) grows hard-edged discs by about a pixel: 0.905 measured.
    assert _iou(st.segment_vegetation(red, nir), truth) > 0.88
    assert _iou(st.segment_vegetation(red, nir, method="otsu"), truth) > 0.99
    # The experiment's "default" method is this pipeline.
    assert np.array_equal(cwfid.segment(red, nir)["default"], st.segment_vegetation(red, nir))


def test_constant_and_bare_images_give_no_vegetation():
    flat = np.full((20, 30), 90, np.uint8)
    assert not st.segment_vegetation(flat, flat).any()
    assert not st.segment_vegetation(flat, np.full((20, 30), 200, np.uint8)).any()  # no contrast
    assert st.auto_threshold(np.full((4, 4), 0.3)) == float("inf")
    assert st.auto_threshold(np.full((4, 4), np.nan)) == float("inf")
    assert not st.threshold_auto(np.zeros((5, 5)), "li").any()
    assert not st.threshold_tiles(np.ones((8, 8))).any()
    assert np.array_equal(st.smooth(np.full((9, 9), 0.25, np.float32)), np.full((9, 9), 0.25, np.float32))
    # Bare noisy soil: Otsu splits the noise; a SAVI floor keeps the frame empty.
    rng = np.random.default_rng(1)
    red = np.clip(70 + rng.normal(0, 2, (64, 64)), 0, 255).astype(np.uint8)
    nir = np.clip(78 + rng.normal(0, 2, (64, 64)), 0, 255).astype(np.uint8)
    assert st.segment_vegetation(red, nir).mean() > 0.2
    assert not st.segment_vegetation(red, nir, min_index=0.1).any()


def test_thresholds_tiles_li_and_exact_float32_comparison():
    # Left half bare soil with noise, right half soil and plants: raw tile Otsu marks soil
    # noise in the bare tiles, the global floor does not.
    rng = np.random.default_rng(2)
    v = rng.normal(0.05, 0.01, (64, 64))
    v[16:48, 40:56] = 0.5
    truth = v > 0.3
    # (> 0.99, not 1: a threshold is a histogram bin's centre, the bin of the brightest soil
    # pixel may put that pixel above it.)
    assert _iou(st.threshold_tiles(v, tiles=2), truth) > 0.99
    assert st.threshold_tiles(v, tiles=2)[:, :32].mean() < 0.01
    assert st.threshold_tiles(v, tiles=2, floor_global=False)[:, :32].mean() > 0.2
    assert np.array_equal(st.threshold_tiles(v, tiles=1), st.threshold_auto(v))
    # The histogram Li matches scikit-image's all-pixel iteration.
    mix = np.concatenate([rng.normal(0.1, 0.03, 20000), rng.normal(0.6, 0.1, 2000)])
    assert st.auto_threshold(mix, "li") == pytest.approx(threshold_li(mix), abs=2e-4)
    # float32 values are compared with the float64 threshold exactly (no rounding of t).
    x = np.array([[0.1]], np.float32)
    assert not st._above(x, float(x[0, 0]))[0, 0]
    assert st._above(x, float(x[0, 0]) - 1e-12)[0, 0]
    assert st.open_mask(np.pad(np.ones((1, 1), bool), 5), 1).sum() == 0


@pytest.mark.parametrize(("call", "name"), [
    (lambda: st.savi(np.zeros((4, 4, 3)), np.zeros((4, 4))), "red"),
    (lambda: st.savi(np.zeros((4, 4)), np.zeros((4, 5))), "nir"),
    (lambda: st.savi(np.zeros((4, 4)), np.full((4, 4), np.nan)), "nir"),
    (lambda: st.savi(np.zeros((4, 4)), np.zeros((4, 4)), soil_l=0.0), "soil_l"),
    (lambda: st.segment_vegetation(np.zeros((4, 4), bool), np.zeros((4, 4))), "red"),
    (lambda: st.smooth(np.zeros((4, 4)), -1.0), "sigma_px"),
    (lambda: st.smooth(np.zeros(4), 1.0), "values"),
    (lambda: st.threshold_tiles(np.zeros((4, 4)), tiles=0), "tiles"),
    (lambda: st.auto_threshold(np.zeros((4, 4)), "mean"), "method"),  # type: ignore[arg-type]
    (lambda: st.open_mask(np.zeros((4, 4)), -1), "radius_px"),
    (lambda: cwfid.fixed_threshold_scores(np.zeros((2, 2)), np.zeros((2, 2), bool),
                                          np.array([0.0, 0.1, 0.5])), "thresholds"),
    (lambda: cwfid.fixed_threshold_scores(np.zeros((2, 3)), np.zeros((2, 2), bool),
                                          np.linspace(0, 1, 5)), "values"),
    (lambda: cwfid.leave_one_out(np.zeros(3)), "score_matrix"),
])
def test_bad_input_names_the_parameter(call, name):
    with pytest.raises(DataFormatError, match=name):
        call()


# ----------------------------------------------------------------------------- experiment parts


def test_scores_and_error_mask_known_values():
    truth = np.array([[1, 1, 0, 0]], bool)
    pred = np.array([[1, 0, 1, 0]], bool)
    # TP 1, FP 1, FN 1: IoU 1/3, precision 1/2, recall 1/2.
    s = cwfid.scores(pred, truth)
    assert s == pytest.approx({"iou": 1 / 3, "precision": 0.5, "recall": 0.5})
    assert cwfid.error_mask(pred, truth).tolist() == [[cwfid.TP, cwfid.FN, cwfid.FP, 0]]
    assert np.isnan(cwfid.scores(np.zeros((2, 2), bool), np.zeros((2, 2), bool))["iou"])


def test_fixed_threshold_scores_match_direct_scoring():
    rng = np.random.default_rng(3)
    values = rng.uniform(-1.0, 1.0, (40, 50))
    truth = values + rng.normal(0.0, 0.3, values.shape) > 0.4
    grid = np.linspace(-1.0, 1.0, 201)
    curve = cwfid.fixed_threshold_scores(values, truth, grid)
    for k in (0, 57, 120, 140, 200):
        direct = cwfid.scores(values >= grid[k], truth)
        for key in ("iou", "precision", "recall"):  # NaN precision where nothing is predicted
            assert curve[key][k] == pytest.approx(direct[key], nan_ok=True)


def test_leave_one_out_scores_each_image_with_the_others_choice():
    # Candidate 0 is best for images 0 and 1, candidate 1 for image 2 alone.
    s = np.array([[0.9, 0.5], [0.8, 0.6], [0.1, 0.95]])
    held, chosen = cwfid.leave_one_out(s)
    # Image 0: others' means (0.45, 0.775) -> 1; image 1: (0.5, 0.725) -> 1; image 2: (0.85, 0.55) -> 0.
    assert chosen.tolist() == [1, 1, 0]
    assert held.tolist() == pytest.approx([0.5, 0.6, 0.1])
    one, idx = cwfid.leave_one_out(s[:1])
    assert np.isnan(one).all() and idx.tolist() == [-1]


def test_missing_folder_names_the_expected_layout(tmp_path):
    with pytest.raises(DataFormatError, match="images/"):
        list(cwfid.run(tmp_path, tmp_path / "out"))


def test_cwfid_savi_beats_ndvi_beats_nir(shared_datasets, tmp_path):
    data = shared_datasets / "cwfid"
    if not data.is_dir():
        pytest.skip(f"CWFID not found at {data}")
    lines = list(cwfid.run(data, tmp_path, limit=2))  # 2 of the images keep the test short
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["n_images"] == 2 and "wrote" in lines[-1]
    # Full run (7 images): default (smoothed SAVI, Li) IoU 0.937 mean, worst 0.924; NDVI + Otsu
    # 0.739; NIR alone 0.401. Images 001 and 010: default 0.931 / 0.933, NDVI 0.835 / 0.797,
    # NIR 0.731 / 0.500; SAVI + Otsu (no smoothing) 0.897 mean.
    assert metrics["default.iou_mean"] > 0.92
    assert metrics["variants.savi_otsu.iou_mean"] > 0.88
    assert metrics["ndvi.iou_mean"] > 0.8
    assert metrics["nir.iou_mean"] < metrics["ndvi.iou_mean"] < metrics["default.iou_mean"]
    assert metrics["default.recall_mean"] > 0.95
    assert metrics["variants.savi_smooth_li.iou_mean"] == pytest.approx(metrics["default.iou_mean"])
    assert metrics["variants.ndvi_otsu.iou_mean"] == pytest.approx(metrics["ndvi.iou_mean"])
    # With 2 images, leave-one-out chooses each image's constant on the other one.
    assert metrics["variants.savi_fixed_loo.iou_mean"] > 0.85
    assert metrics["best"] in cwfid.VARIANTS
    assert metrics[f"variants.{metrics['best']}.iou_mean"] >= metrics["default.iou_mean"]
    assert set(metrics) >= {"ndvi.iou_median", "nir.precision_mean", "per_image.001.ndvi.iou",
                            "variants.nir_otsu.iou_min", "variants.savi_fixed_loo.threshold_chosen.001",
                            "variants.savi_smooth_li_sigma_loo.sigma_px_chosen.010"}
    assert len(list(tmp_path.glob("worst_*.png"))) == 1
