"""Per-snip stalk FCN (Baweja et al. 2017 Sec. 3.3): snip cutting against exact crops, an overfit
on synthetic snips whose stalk mask and width are known exactly, the ONNX backend against torch,
and the refusals (wrong-task files, too small snips)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from agrivision.config import StalkSegmenterConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.stalks.checkpoint import (
    DETECTOR_TASK,
    IMAGE_SEGMENTER_TASK,
    SNIP_SEGMENTER_TASK,
    save_checkpoint,
)
from agrivision.stalks.snips import (
    SkippedSnip,
    build_stalk_segmenter,
    cut_snip,
    export_segmenter_onnx,
    load_stalk_segmenter,
    segment_boxes,
    stalk_masks_from_image,
    train_snip_segmenter,
)

#: Synthetic snips: 128 rows x 64 columns, twice the network input (64, 32), so that the
#: nearest-neighbour training masks at the input size are exact (bar edges on even columns).
SNIP_HW = (128, 64)
NETWORK_HW = (64, 32)
N_SNIPS = 8
#: Fewest epochs that reach the overfit tolerances for every seed tried (0 to 4: worst IoU 0.964,
#: worst width error 0.62 px at 50 epochs; at 40, seed 0 was 1.12 px off). 4 iterations per
#: epoch at batch 2; about 10 s on one CPU thread.
OVERFIT_EPOCHS = 50
#: Tolerances of the overfit: stalk IoU of every snip, and |mean over rows of the predicted
#: width - that of the truth| (px, at the snip's size).
MIN_IOU = 0.9
MAX_WIDTH_ERROR_PX = 1.0

BACKGROUND_RGB = np.array([90.0, 70.0, 50.0])
STALK_RGB = np.array([150.0, 160.0, 90.0])
LEAF_RGB = np.array([60.0, 130.0, 50.0])


def _texture(rng: np.random.Generator, hw: tuple[int, int]) -> np.ndarray:
    """Smooth noise, about unit amplitude, (h, w, 3)."""
    h, w = hw
    noise = rng.normal(0.0, 1.0, (h // 8 + 2, w // 8 + 2, 3)).astype(np.float32)
    return cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)


Snips = tuple[list[np.ndarray], list[np.ndarray]]


def synthetic_snips(n: int, seed: int, hw: tuple[int, int] = SNIP_HW) -> Snips:
    """Snips with one upright stalk (a bar of even width 3/8 .. 5/8 of the snip, 24..40 px at
    64 px, even left edge) on a textured background; every second snip has a leaf (a sloping band
    10..20 px thick) in front of it. Returns the (h, w, 3) uint8 snips and their exact (h, w) 0/1
    masks (the leaf hides the stalk)."""
    rng = np.random.default_rng(seed)
    h, w = hw
    v, u = np.mgrid[0:h, 0:w]
    snips, masks = [], []
    for i in range(n):
        tex = _texture(rng, hw)
        width = 2 * int(rng.integers(3 * w // 16, 5 * w // 16 + 1))
        left = 2 * int(rng.integers(3, (w - width) // 2 - 2))
        mask = ((u >= left) & (u < left + width)).astype(np.uint8)
        img = BACKGROUND_RGB + 25.0 * tex
        img[mask == 1] = STALK_RGB + 10.0 * tex[mask == 1]
        if i % 2 == 1:
            centre, slope, half = rng.uniform(0.25 * h, 0.75 * h), rng.uniform(-0.6, 0.6), rng.uniform(5, 10)
            leaf = np.abs(v - (centre + slope * (u - w / 2))) < half
            img[leaf] = LEAF_RGB + 10.0 * tex[leaf]
            mask[leaf] = 0
        snips.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        masks.append(mask)
    return snips, masks


def overfit_config(**update: object) -> StalkSegmenterConfig:
    """The overfit's training: the snips are memorised, so no zoom (it would resample the very
    widths to reproduce; with it, 60 epochs left seed 2 1.09 px off); flips and colour jitter stay.
    Batches of 3 at inference: the 10 snips of the backend test span a partial batch."""
    base = StalkSegmenterConfig(snip_size=NETWORK_HW, epochs=OVERFIT_EPOCHS, batch_size=2, lr=3e-3, seed=0,
                                scale_jitter=0.0, inference_batch=3)
    return base.model_copy(update=update)


def _iou(pred: np.ndarray, truth: np.ndarray) -> float:
    p, t = pred.astype(bool), truth.astype(bool)
    return float((p & t).sum() / (p | t).sum())


def _width_error(pred: np.ndarray, truth: np.ndarray) -> float:
    """|mean over rows of the stalk pixels per row, predicted - true| (px)."""
    return float(abs(pred.sum(axis=1).mean() - truth.sum(axis=1).mean()))


@contextmanager
def one_thread() -> Iterator[None]:
    """Train on one torch thread: these tiny batches gain nothing from two, and on a loaded
    2-core machine torch's spinning worker threads made training 5 to 10 times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[np.ndarray], list[np.ndarray], dict]:
    """The overfit checkpoint (shared by the overfit, ONNX and refusal tests)."""
    with one_thread():
        snips, masks = synthetic_snips(N_SNIPS, seed=0)
        path = tmp_path_factory.mktemp("snips") / "snip_fcn.pt"
        calls: list[tuple[int, int, float]] = []
        result = train_snip_segmenter(snips, masks, overfit_config(), path,
                                      progress=lambda e, n, loss: calls.append((e, n, loss)))
        result["calls"] = calls
    return path, snips, masks, result


# ------------------------------------------------------------------------------------------
# cut_snip
# ------------------------------------------------------------------------------------------

def _index_image(h: int = 20, w: int = 30) -> np.ndarray:
    """(h, w, 3) uint8 whose pixel (v, u) holds (v, u, 7): every crop is identifiable."""
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([v, u, np.full_like(v, 7)], axis=-1).astype(np.uint8)


def test_cut_snip_exact_crop_and_origin():
    image = _index_image()
    # Columns floor(5.2)-2 .. ceil(9.7)+2-1 = 3..11, rows floor(3.5)-2 .. ceil(8.0)+2-1 = 1..9.
    snip, origin = cut_snip(image, [5.2, 3.5, 9.7, 8.0], pad_px=2)
    assert origin == (3, 1)
    assert snip.shape == (9, 9, 3)
    np.testing.assert_array_equal(snip, image[1:10, 3:12])
    snip[:] = 0  # a copy, not a view
    assert image[1, 3, 2] == 7
    # Integer edges without padding: columns u0..u1-1 exactly.
    snip, origin = cut_snip(image, np.array([4.0, 2.0, 6.0, 5.0]), pad_px=0)
    assert origin == (4, 2) and snip.shape == (3, 2, 3)
    np.testing.assert_array_equal(snip[..., 1], [[4, 5]] * 3)
    # A mask (H, W) is cut the same way.
    mask, origin = cut_snip(image[..., 0], [4.0, 2.0, 6.0, 5.0], pad_px=1)
    assert origin == (3, 1) and mask.shape == (5, 4)


def test_cut_snip_clips_at_the_border():
    image = _index_image()
    snip, origin = cut_snip(image, [-3.0, 15.5, 4.2, 25.0], pad_px=3)
    assert origin == (0, 12)
    np.testing.assert_array_equal(snip, image[12:20, 0:8])
    snip, origin = cut_snip(image, [27.5, 0.0, 29.0, 1.0], pad_px=6)
    assert origin == (21, 0)
    np.testing.assert_array_equal(snip, image[0:7, 21:30])


@pytest.mark.parametrize("box, pad", [
    ([40.0, 5.0, 41.0, 6.0], 3),      # a 1 px box beyond the right edge
    ([5.0, -9.0, 6.0, -4.0], 2),      # above the image
    ([5.0, 5.0, 5.0, 9.0], 0),        # no width
    ([8.0, 5.0, 6.0, 9.0], 2),        # u1 < u0
    ([5.0, 5.0, float("nan"), 9.0], 2),
    ([5.0, 5.0, 9.0], 2),             # not 4 numbers
])
def test_cut_snip_refuses_boxes_without_pixels(box, pad):
    with pytest.raises(DataFormatError, match="box"):
        cut_snip(_index_image(), box, pad_px=pad)


def test_cut_snip_refuses_negative_padding():
    with pytest.raises(ConfigError, match="pad_px"):
        cut_snip(_index_image(), [5.0, 5.0, 9.0, 9.0], pad_px=-1)


# ------------------------------------------------------------------------------------------
# Networks
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["fcn-resnet18", "fcn-resnet50"])
def test_networks_map_a_snip_to_logits_at_its_size(model):
    torch.manual_seed(0)
    net = build_stalk_segmenter(StalkSegmenterConfig(model=model)).eval()
    with torch.no_grad():
        out = net(torch.zeros(1, 3, 64, 32))
        odd = net(torch.zeros(2, 3, 45, 27))
    assert tuple(out.shape) == (1, 2, 64, 32)
    assert tuple(odd.shape) == (2, 2, 45, 27)


# ------------------------------------------------------------------------------------------
# Overfit
# ------------------------------------------------------------------------------------------

def test_overfit_reaches_the_exact_masks_and_widths(trained):
    path, snips, masks, result = trained
    assert len(result["history"]) == OVERFIT_EPOCHS
    assert result["iterations"] == OVERFIT_EPOCHS * N_SNIPS // 2
    assert [c[0] for c in result["calls"]] == list(range(1, OVERFIT_EPOCHS + 1))
    assert result["history"][-1]["loss"] < result["history"][0]["loss"] / 4
    segmenter = load_stalk_segmenter(path)
    predicted = segmenter(snips)
    for k, (pred, truth) in enumerate(zip(predicted, masks, strict=True)):
        assert pred.shape == truth.shape == SNIP_HW and pred.dtype == np.uint8
        assert _iou(pred, truth) >= MIN_IOU, f"snip {k}: IoU {_iou(pred, truth):.3f}"
        assert _width_error(pred, truth) <= MAX_WIDTH_ERROR_PX, f"snip {k}: {_width_error(pred, truth):.2f} px"


def test_training_is_deterministic_for_a_seed(trained, tmp_path):
    path, snips, masks, _ = trained
    short = overfit_config(epochs=2)
    with one_thread():
        a = train_snip_segmenter(snips[:4], masks[:4], short, tmp_path / "a.pt")
        b = train_snip_segmenter(snips[:4], masks[:4], short, tmp_path / "b.pt")
    assert [r["loss"] for r in a["history"]] == [r["loss"] for r in b["history"]]


# ------------------------------------------------------------------------------------------
# Backends
# ------------------------------------------------------------------------------------------

def test_onnx_backend_equals_torch(trained, tmp_path):
    path, snips, _, _ = trained
    onnx_path = export_segmenter_onnx(path, tmp_path / "snip_fcn.onnx")
    torch_seg = load_stalk_segmenter(path, backend="torch")
    onnx_seg = load_stalk_segmenter(onnx_path, backend="onnx", num_threads=1)
    assert onnx_seg.config == torch_seg.config and onnx_seg.task == SNIP_SEGMENTER_TASK
    # Several sizes (each resized to the input and back) and more snips than one batch.
    varied = snips + [snips[0][:50, :30], snips[1][10:, 5:]]
    p_torch, p_onnx = torch_seg.probabilities(varied), onnx_seg.probabilities(varied)
    for a, b in zip(p_torch, p_onnx, strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype == np.float32
        np.testing.assert_allclose(a, b, atol=1e-4)
    m_torch, m_onnx = torch_seg(varied), onnx_seg(varied)
    # Masks may differ only where the probability lies within the tolerance of 0.5.
    for a, b, p in zip(m_torch, m_onnx, p_torch, strict=True):
        differ = a != b
        assert differ.sum() <= 3
        assert np.all(np.abs(p[differ] - 0.5) <= 1e-4)


def test_wrong_task_files_are_refused(trained, tmp_path):
    path, _, _, _ = trained
    with pytest.raises(DataFormatError, match="expected a stalk-image-segmenter checkpoint"):
        load_stalk_segmenter(path, task=IMAGE_SEGMENTER_TASK)
    with pytest.raises(DataFormatError, match="expected a stalk-image-segmenter checkpoint"):
        export_segmenter_onnx(path, tmp_path / "x.onnx", task=IMAGE_SEGMENTER_TASK)
    detector = save_checkpoint(tmp_path / "det.pt", DETECTOR_TASK, {}, {})
    with pytest.raises(DataFormatError, match="a stalk-detector checkpoint"):
        load_stalk_segmenter(detector)
    onnx_path = export_segmenter_onnx(path, tmp_path / "snip.onnx")
    with pytest.raises(DataFormatError) as err:
        load_stalk_segmenter(onnx_path, backend="onnx", task=IMAGE_SEGMENTER_TASK)
    assert "a stalk-snip-segmenter ONNX model; expected a stalk-image-segmenter" in str(err.value)
    assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="backend"):
        load_stalk_segmenter(path, backend="tensorrt")


# ------------------------------------------------------------------------------------------
# Too small snips, boxes of an image
# ------------------------------------------------------------------------------------------

def test_a_one_pixel_snip_is_refused_naming_min_snip_px(trained):
    segmenter = load_stalk_segmenter(trained[0])
    image = _index_image()
    one, _ = cut_snip(image, [3.0, 3.0, 4.0, 4.0], pad_px=0)
    assert one.shape == (1, 1, 3)
    with pytest.raises(DataFormatError,
                       match=r"snips\[1\]: a 1x1 px \(HxW\) snip is smaller than min_snip_px = 4"):
        segmenter([trained[1][0], one])


def test_segment_boxes_masks_each_box_and_lists_the_skipped(trained):
    path, snips, masks, _ = trained
    segmenter = load_stalk_segmenter(path)
    # A 160 x 200 scene holding two of the training snips; the boxes (padded by 4 px) cut them
    # back out exactly.
    image = np.full((160, 200, 3), 80, np.uint8)
    image[10:138, 20:84], image[20:148, 120:184] = snips[0], snips[3]
    boxes = np.array([[24.0, 14.0, 80.0, 134.0], [124.0, 24.0, 180.0, 144.0],
                      [250.0, 10.0, 260.0, 40.0], [202.5, 162.5, 203.0, 163.0]])
    out = segment_boxes(segmenter, image, boxes, pad_px=4)
    assert len(out) == 4
    (m0, o0), (m1, o1) = out[0], out[1]
    assert o0 == (20, 10) and o1 == (120, 20)
    np.testing.assert_array_equal(m0, segmenter([snips[0]])[0])
    np.testing.assert_array_equal(m1, segmenter([snips[3]])[0])
    assert isinstance(out[2], SkippedSnip) and out[2].box_index == 2 and "no pixel" in out[2].reason
    # Beyond the corner, the padded box keeps 2x2 px of the image: too small to segment.
    assert isinstance(out[3], SkippedSnip)
    assert out[3].reason == "box 3: a 2x2 px (HxW) snip is smaller than min_snip_px = 4"
    with pytest.raises(ConfigError, match="stalk-image-segmenter"):
        stalk_masks_from_image(segmenter, image, boxes, pad_px=4)


def test_whole_image_variant_crops_the_image_mask(tmp_path):
    """The whole-image FCN, trained briefly on scenes of two stalks: its per-box masks are the
    crops of its one image mask (thresholded probability at the image size)."""
    rng = np.random.default_rng(5)
    images, masks = [], []
    for seed in range(4):
        snips, snip_masks = synthetic_snips(2, seed=10 + seed, hw=(96, 48))
        image = (BACKGROUND_RGB + 25.0 * _texture(rng, (96, 128))).clip(0, 255).astype(np.uint8)
        mask = np.zeros((96, 128), np.uint8)
        for k, (s, m) in enumerate(zip(snips, snip_masks, strict=True)):
            image[:, 8 + 64 * k:56 + 64 * k], mask[:, 8 + 64 * k:56 + 64 * k] = s, m
        images.append(image)
        masks.append(mask)
    config = overfit_config(image_size=(48, 64), epochs=8, batch_size=2)
    path = tmp_path / "image_fcn.pt"
    with one_thread():
        train_snip_segmenter(images, masks, config, path, task=IMAGE_SEGMENTER_TASK)
    segmenter = load_stalk_segmenter(path, task=IMAGE_SEGMENTER_TASK)
    boxes = np.array([[10.0, 0.0, 50.0, 96.0], [80.0, 4.0, 110.0, 90.0], [300.0, 0.0, 310.0, 10.0]])
    out = stalk_masks_from_image(segmenter, images[0], boxes, pad_px=2)
    whole = (segmenter.probabilities([images[0]])[0] > 0.5).astype(np.uint8)
    assert whole.shape == (96, 128)
    assert _iou(whole, masks[0]) >= 0.8  # a learnt mask, not an empty one (measured: 0.88)
    (m0, o0), (m1, o1) = out[0], out[1]
    assert o0 == (8, 0) and o1 == (78, 2)
    np.testing.assert_array_equal(m0, whole[0:96, 8:52])
    np.testing.assert_array_equal(m1, whole[2:92, 78:112])
    assert isinstance(out[2], SkippedSnip)
    with pytest.raises(ConfigError, match="stalk-snip-segmenter"):
        segment_boxes(segmenter, images[0], boxes, pad_px=2)


def test_training_refuses_bad_snips_and_masks(tmp_path):
    snips, masks = synthetic_snips(2, seed=0)
    config = overfit_config(epochs=1)
    with pytest.raises(DataFormatError, match="one mask per snip"):
        train_snip_segmenter(snips, masks[:1], config, tmp_path / "x.pt")
    with pytest.raises(DataFormatError, match=r"masks\[1\]: expected 0 \(background\) / 1"):
        train_snip_segmenter(snips, [masks[0], masks[1] * 255], config, tmp_path / "x.pt")
    with pytest.raises(DataFormatError, match=r"masks\[0\]: expected an integer 128x64"):
        train_snip_segmenter(snips, [masks[0][:, :10], masks[1]], config, tmp_path / "x.pt")
    with pytest.raises(DataFormatError, match="no snips"):
        train_snip_segmenter([], [], config, tmp_path / "x.pt")
    with pytest.raises(ConfigError, match="task"):
        train_snip_segmenter(snips, masks, config, tmp_path / "x.pt", task=DETECTOR_TASK)
    with pytest.raises(ConfigError, match="no stalk pixel"):
        train_snip_segmenter(snips, [m * 0 for m in masks], config.model_copy(update={"class_balanced": True}),
                             tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()
