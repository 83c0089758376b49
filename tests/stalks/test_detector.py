"""Stalk detector (Baweja et al. 2017 Sec. 3.2: Faster R-CNN on images rotated by 90 deg): the
rotation and its box maps pixel-exact, a MobileNetV3 Faster R-CNN trained from scratch that
overfits a few synthetic images of dark upright bars, ONNX export matching the torch backend,
and bad input."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from onnx import TensorProto, helper
from torchvision.ops import box_iou

from agrivision.config import StalkDetectorConfig
from agrivision.errors import DataFormatError
from agrivision.stalks.checkpoint import SNIP_SEGMENTER_TASK, read_checkpoint, save_checkpoint
from agrivision.stalks.detector import (
    META_CONFIG,
    META_TASK,
    Detections,
    _augment,
    anchor_sizes_per_level,
    boxes_from_rotated,
    boxes_to_rotated,
    build_detector,
    export_detector_onnx,
    load_detector,
    rotate_to_detector,
    train_detector,
)

# Synthetic stalks: (H, W) = (96, 128) images with 2-3 dark bars 20-26 px wide and 56-88 px tall
# on a textured bright background. At the network scale (min/max size 128/160: x1.25) a bar is
# 25-33 px thick, about one stride of MobileNetV3-FPN's finest feature map (32 px), so its best
# anchors overlap it well enough for the RPN to learn it in a few dozen iterations.
IMAGE_HW = (96, 128)
BAR_WIDTH_PX = (20, 26)
BAR_SLOT_PX = 42
# Overfit settings, the fewest iterations found to work over 7 init / data seeds (40 did too;
# 30 did not): 45 iterations of one batch of both images, SGD at lr 0.03 with a 5-iteration
# warm-up, RPN positives from IoU 0.5 and 16 sampled anchors per image (256 anchors dilute the
# one or two positive anchors of a bar; at 0.7 IoU a bar has about one), 32 RoIs per image.
# Anchors 48-128 px (sliding window on 3 levels: 48/64, 64/96, 96/128) x the config's ratios.
OVERFIT_CONFIG = StalkDetectorConfig(
    model="fasterrcnn-mobilenetv3-fpn", min_size=128, max_size=160, anchor_sizes=(48, 64, 96, 128),
    epochs=45, batch_size=2, lr=0.03, warmup_iterations=5, box_rois_per_image=32,
    rpn_anchors_per_image=16, rpn_positive_iou=0.5, flip_prob=0.0, colour_jitter=0.0, seed=0)
# Acceptance: every true box has a detection with IoU >= 0.5 (PASCAL VOC) scoring >= 0.4. Over
# the 7 seeds the weakest such detection scored 0.53 (0.47 with 2 threads instead of 1), so
# 0.4 leaves room for another CPU's arithmetic.
MATCH_IOU = 0.5
MATCH_SCORE = 0.4
# ONNX Runtime vs torch: the same float32 graph, different kernels; boxes seen within 2e-4 px.
ONNX_BOX_TOL_PX = 1e-3
ONNX_SCORE_TOL = 1e-4


def _stalk_image(seed: int, bars: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """An ``IMAGE_HW`` RGB image with dark upright bars and their exact boxes ``(K, 4)``
    ``[u0, v0, u1, v1]`` (pixel edges)."""
    h, w = IMAGE_HW
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w]
    texture = 150 + 30 * np.sin(u / 7.0 + rng.uniform(0, 6)) * np.cos(v / 5.0 + rng.uniform(0, 6))
    img = texture[..., None] + rng.normal(0, 12, (h, w, 3)) + np.array([0, 20, -20])
    n = bars or int(rng.integers(2, 4))
    boxes = []
    for slot in np.sort(rng.permutation(np.arange(2, w - 30, BAR_SLOT_PX))[:n]):
        u0 = int(slot + rng.integers(0, 7))
        u1 = u0 + int(rng.integers(BAR_WIDTH_PX[0], BAR_WIDTH_PX[1] + 1))
        v0, v1 = int(rng.integers(4, 20)), int(rng.integers(h - 20, h - 4))
        img[v0:v1, u0:u1] = 40 + rng.normal(0, 6, (v1 - v0, u1 - u0, 3))
        boxes.append([u0, v0, u1, v1])
    return np.clip(img, 0, 255).astype(np.uint8), np.array(boxes, np.float64)


@pytest.fixture(scope="module", autouse=True)
def _one_thread() -> Iterator[None]:
    # One intra-op thread: training is then bit-for-bit repeatable on a machine (the thread
    # count changes float summation order) and is not slowed by other processes on 2 cores.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def overfit(tmp_path_factory: pytest.TempPathFactory) -> dict:
    data = [_stalk_image(seed) for seed in range(2)]
    images, boxes = [d[0] for d in data], [d[1] for d in data]
    path = tmp_path_factory.mktemp("detector") / "detector.pt"
    calls: list[tuple[int, int, float]] = []
    result = train_detector(images, boxes, OVERFIT_CONFIG, path, progress=lambda *a: calls.append(a))
    return {"images": images, "boxes": boxes, "path": path, "result": result, "calls": calls}


@pytest.fixture(scope="module")
def untrained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    config = StalkDetectorConfig(min_size=64, max_size=96)
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("untrained") / "untrained.pt"
    save_checkpoint(path, "stalk-detector", config.model_dump(mode="json"), build_detector(config).state_dict())
    return path


# ------------------------------------------------------------------------------------------
# Rotation
# ------------------------------------------------------------------------------------------

def test_rotation_round_trip_exact():
    hw = (37, 53)  # not square: H and W must not be confused
    rng = np.random.default_rng(0)
    u0, v0 = rng.integers(0, 40, 50), rng.integers(0, 30, 50)
    boxes = np.stack([u0, v0, u0 + rng.integers(1, 13, 50), v0 + rng.integers(1, 7, 50)], 1).astype(float)
    rotated = boxes_to_rotated(boxes, hw)
    np.testing.assert_array_equal(boxes_from_rotated(rotated, hw), boxes)
    np.testing.assert_array_equal(boxes_to_rotated(boxes_from_rotated(boxes, hw), hw), boxes)
    # Sizes swap: a w x h box becomes h x w.
    np.testing.assert_array_equal(rotated[:, 2] - rotated[:, 0], boxes[:, 3] - boxes[:, 1])
    np.testing.assert_array_equal(rotated[:, 3] - rotated[:, 1], boxes[:, 2] - boxes[:, 0])
    # Non-integer coordinates: H - (H - v) rounds at most once (~1e-14 px at H = 37).
    frac = boxes + rng.random(boxes.shape)
    np.testing.assert_allclose(boxes_from_rotated(boxes_to_rotated(frac, hw), hw), frac, rtol=0, atol=1e-12)
    assert boxes_to_rotated(np.zeros((0, 4)), hw).shape == (0, 4)


def test_bright_bar_lands_in_the_rotated_box():
    h, w = 37, 53
    image = np.zeros((h, w, 3), np.uint8)
    u0, v0, u1, v1 = 11, 4, 14, 30  # columns 11..13, rows 4..29
    image[v0:v1, u0:u1] = 255
    rotated = rotate_to_detector(image)
    assert rotated.shape == (w, h, 3) and rotated.flags.c_contiguous
    np.testing.assert_array_equal(rotated, np.rot90(image, k=-1))
    rows, cols = np.nonzero(rotated[..., 0])
    lit = [cols.min(), rows.min(), cols.max() + 1, rows.max() + 1]  # pixel-edge box of the lit pixels
    np.testing.assert_array_equal(boxes_to_rotated(np.array([[u0, v0, u1, v1]]), (h, w))[0], lit)
    assert lit == [h - v1, u0, h - v0, u1]


def test_flip_augmentation_moves_boxes_with_the_bars():
    image, boxes = _stalk_image(3)
    config = StalkDetectorConfig(flip_prob=1.0, colour_jitter=0.0)
    flipped, fboxes = _augment(image, boxes, config, np.random.default_rng(0))
    np.testing.assert_array_equal(flipped, image[:, ::-1])
    w = IMAGE_HW[1]
    mirrored = np.stack([w - boxes[:, 2], boxes[:, 1], w - boxes[:, 0], boxes[:, 3]], 1)
    np.testing.assert_array_equal(fboxes, mirrored)
    for u0, v0, u1, v1 in fboxes.astype(int):  # the dark bar fills its flipped box exactly
        assert flipped[v0:v1, u0:u1].max() < 100
        assert u0 == 0 or flipped[v0:v1, u0 - 1].mean() > 100  # background just left of it
    # Colour jitter is seeded: the same generator state gives the same image.
    jitter = StalkDetectorConfig(flip_prob=0.0, colour_jitter=0.2)
    a, _ = _augment(image, boxes, jitter, np.random.default_rng(5))
    b, _ = _augment(image, boxes, jitter, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, image)


# ------------------------------------------------------------------------------------------
# Model
# ------------------------------------------------------------------------------------------

def test_anchor_sizes_per_level():
    assert anchor_sizes_per_level((32, 64, 128, 256, 512), 5) == ((32,), (64,), (128,), (256,), (512,))
    assert anchor_sizes_per_level((512, 32, 64, 128, 256), 3) == (
        (32, 64, 128), (64, 128, 256), (128, 256, 512))
    assert anchor_sizes_per_level((16, 32), 3) == ((16, 32),) * 3


def test_build_detector_wires_the_config_and_resnet50_runs():
    config = StalkDetectorConfig(model="fasterrcnn-resnet50-fpn", min_size=64, max_size=96, proposals=300,
                                 nms_iou=0.2, max_detections=7, score_threshold=0.0)
    torch.manual_seed(0)
    model = build_detector(config)
    assert model.training
    assert model.roi_heads.nms_thresh == 0.2 and model.roi_heads.detections_per_img == 7
    assert model.rpn._post_nms_top_n["testing"] == 300 and model.rpn._pre_nms_top_n["testing"] >= 300
    assert model.transform.min_size == (64,) and model.transform.max_size == 96
    assert model.rpn.anchor_generator.sizes == ((32,), (64,), (128,), (256,), (512,))
    assert model.rpn.head.cls_logits.out_channels == 3  # 1 size x 3 aspect ratios per location
    assert model.roi_heads.box_predictor.cls_score.out_features == 2
    model.eval()
    with torch.no_grad():
        (out,) = model([torch.rand(3, 48, 40)])
    assert out["boxes"].shape[1] == 4 and 0 < out["boxes"].shape[0] <= 7
    # Boxes come back in the input's coordinates, not the network's rescaled ones.
    assert float(out["boxes"][:, 2].max()) <= 40 and float(out["boxes"][:, 3].max()) <= 48


# ------------------------------------------------------------------------------------------
# Training and inference
# ------------------------------------------------------------------------------------------

def test_overfit_recovers_every_bar(overfit):
    result, calls = overfit["result"], overfit["calls"]
    assert result["iterations"] == OVERFIT_CONFIG.epochs == len(calls)
    assert [c[:2] for c in calls] == [(i, 45) for i in range(1, 46)]
    history = result["history"]
    assert len(history) == 45 and history[-1]["loss"] < 0.5 * history[0]["loss"]
    assert read_checkpoint(overfit["path"], "stalk-detector")["history"] == history

    detector = load_detector(overfit["path"], score_threshold=MATCH_SCORE)
    found = detector.batch(overfit["images"])
    for image, truth, det in zip(overfit["images"], overfit["boxes"], found, strict=True):
        assert isinstance(det, Detections)
        assert det.boxes.dtype == np.float32 and det.scores.dtype == np.float32
        assert np.all(det.scores >= MATCH_SCORE) and np.all(np.diff(det.scores) <= 0)
        iou = box_iou(torch.from_numpy(truth), torch.from_numpy(det.boxes.astype(np.float64))).numpy()
        assert iou.shape[1] > 0 and np.all(iou.max(axis=1) >= MATCH_IOU), iou.max(axis=1)
        single = detector(image)  # one image alone gives the batch's answer
        np.testing.assert_allclose(single.boxes, det.boxes, atol=1e-3)


def test_onnx_matches_torch(overfit, tmp_path):
    path = export_detector_onnx(overfit["path"], tmp_path / "detector.onnx")
    meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    assert meta[META_TASK] == "stalk-detector"
    assert StalkDetectorConfig.model_validate_json(meta[META_CONFIG]) == OVERFIT_CONFIG
    torch_det = load_detector(overfit["path"], score_threshold=0.0)
    onnx_det = load_detector(path, backend="onnx", num_threads=1, score_threshold=0.0)
    assert onnx_det.config == OVERFIT_CONFIG and onnx_det.backend == "onnx"
    # A training image and one of another size than the export's example (dynamic H, W).
    other = np.ascontiguousarray(np.concatenate([overfit["images"][1], overfit["images"][0][:40]], 0))
    for image in (overfit["images"][0], other):
        a, b = torch_det(image), onnx_det(image)
        assert len(a) > 0 and len(a) == len(b)
        np.testing.assert_allclose(b.boxes, a.boxes, rtol=0, atol=ONNX_BOX_TOL_PX)
        np.testing.assert_allclose(b.scores, a.scores, rtol=0, atol=ONNX_SCORE_TOL)


def test_training_accepts_images_without_stalks_and_scores_validation(tmp_path):
    image, boxes = _stalk_image(1)
    empty = np.full(IMAGE_HW + (3,), 150, np.uint8)
    config = StalkDetectorConfig(min_size=64, max_size=96, epochs=1, batch_size=2, warmup_iterations=0)
    result = train_detector([image, empty], [boxes, np.zeros((0, 4))], config, tmp_path / "d.pt",
                            val_images=[image], val_boxes=[boxes])
    (record,) = result["history"]
    assert result["iterations"] == 1 and np.isfinite(record["loss"])
    assert {"val_recall", "val_precision", "val_f1", "grad_norm", "loss_objectness"} <= set(record)
    assert 0.0 <= record["val_recall"] <= 1.0
    assert load_detector(tmp_path / "d.pt").config == config


# ------------------------------------------------------------------------------------------
# Bad input
# ------------------------------------------------------------------------------------------

def test_wrong_task_checkpoint_is_refused(tmp_path):
    path = tmp_path / "segmenter.pt"
    save_checkpoint(path, SNIP_SEGMENTER_TASK, {"model": "fcn-resnet18"}, {"w": torch.zeros(1)})
    with pytest.raises(DataFormatError, match=re.escape(str(path))) as info:
        load_detector(path)
    assert "stalk-snip-segmenter" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(DataFormatError, match=re.escape(str(path))):
        export_detector_onnx(path, tmp_path / "x.onnx")


def test_non_detector_onnx_is_refused(tmp_path):
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "identity",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    path = tmp_path / "other.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    with pytest.raises(DataFormatError, match=f"{re.escape(str(path))}.*expected a stalk-detector ONNX model"):
        load_detector(path, backend="onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    with pytest.raises(DataFormatError, match="junk.onnx: not a loadable ONNX model"):
        load_detector(tmp_path / "junk.onnx", backend="onnx")


def test_bad_images_are_refused(untrained):
    detector = load_detector(untrained)
    with pytest.raises(DataFormatError, match=r"image.*\(H, W, 3\) uint8"):
        detector(np.zeros((32, 32), np.uint8))
    with pytest.raises(DataFormatError, match=r"images\[1\].*uint8"):
        detector.batch([np.zeros((32, 32, 3), np.uint8), np.zeros((32, 32, 3), np.float32)])
    with pytest.raises(DataFormatError, match="image"):
        rotate_to_detector(np.zeros((8, 8, 4), np.uint8))
    assert len(detector(np.zeros((32, 40, 3), np.uint8)).boxes.shape) == 2


def test_bad_training_data_is_refused(tmp_path):
    image, boxes = _stalk_image(0)
    config = StalkDetectorConfig(epochs=1)
    with pytest.raises(DataFormatError, match=r"training boxes\[0\]\[0\].*u0 < u1"):
        train_detector([image], [np.array([[10, 5, 10, 50]])], config, tmp_path / "d.pt")
    with pytest.raises(DataFormatError, match="2 images but 1 box arrays"):
        train_detector([image, image], [boxes], config, tmp_path / "d.pt")
    with pytest.raises(DataFormatError, match=r"training boxes\[0\].*\(K, 4\)"):
        train_detector([image], [np.zeros((2, 3))], config, tmp_path / "d.pt")
    assert not (tmp_path / "d.pt").exists()
