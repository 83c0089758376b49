"""Segmentation metrics against hand-computed values on tiny class maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrivision.errors import DataFormatError
from agrivision.evaluation.segmentation import (
    MaskScores,
    confusion_matrix,
    frequency_weighted_iou,
    iou_per_class,
    mean_iou,
    pixel_accuracy,
    score_masks,
)

# Six pixels, worked by hand:
#   pairs (truth, pred): (0,1) (1,1) (1,0) / (2,2) (2,1) (1,1)
#   conf = [[0,1,0], [1,2,0], [0,1,1]]
#   IoU0 = 0 / (1 + 1 - 0) = 0;  IoU1 = 2 / (4 + 3 - 2) = 0.4;  IoU2 = 1 / (1 + 2 - 1) = 0.5
#   mIoU(1, 2) = 0.45;  fwIoU = 3/5 * 0.4 + 2/5 * 0.5 = 0.44;  pixel accuracy = 3/6
TRUTH = np.array([[0, 1, 1], [2, 2, 1]], dtype=np.uint8)
PRED = np.array([[1, 1, 0], [2, 1, 1]], dtype=np.uint8)
CONF = np.array([[0, 1, 0], [1, 2, 0], [0, 1, 1]])


def test_confusion_matrix_known_values():
    conf = confusion_matrix(TRUTH, PRED)
    assert conf.dtype == np.int64 and conf.shape == (3, 3)
    np.testing.assert_array_equal(conf, CONF)
    assert conf.sum() == TRUTH.size


def test_iou_miou_fwiou_known_values():
    np.testing.assert_allclose(iou_per_class(CONF), [0.0, 0.4, 0.5])
    assert mean_iou(CONF) == pytest.approx(0.45)
    assert mean_iou(CONF, classes=None) == pytest.approx(0.3)
    assert frequency_weighted_iou(CONF) == pytest.approx(0.44)
    assert pixel_accuracy(CONF) == pytest.approx(0.5)


def test_score_masks_bundles_everything():
    s = score_masks(TRUTH, PRED)
    assert isinstance(s, MaskScores)
    np.testing.assert_allclose(s.iou, [0.0, 0.4, 0.5])
    assert (s.miou, s.fwiou, s.pixel_accuracy) == pytest.approx((0.45, 0.44, 0.5))
    assert s.n_pixels == 6
    assert s.as_dict()["confusion"] == CONF.tolist()


def test_stack_of_masks_pools_pixels():
    s = score_masks(np.stack([TRUTH, TRUTH]), np.stack([PRED, PRED]))
    np.testing.assert_array_equal(s.confusion, 2 * CONF)
    assert s.fwiou == pytest.approx(0.44)


def test_perfect_prediction_scores_one():
    rng = np.random.default_rng(0)
    truth = rng.integers(0, 3, (5, 7)).astype(np.uint8)
    s = score_masks(truth, truth.copy())
    np.testing.assert_allclose(s.iou, 1.0)
    assert s.miou == s.fwiou == s.pixel_accuracy == 1.0


def test_swapped_classes_score_zero():
    truth = np.array([[1, 1, 2, 2]], dtype=np.uint8)
    pred = np.array([[2, 2, 1, 1]], dtype=np.uint8)
    s = score_masks(truth, pred)
    np.testing.assert_array_equal(s.confusion, [[0, 0, 0], [0, 0, 2], [0, 2, 0]])
    assert np.isnan(s.iou[0])  # background absent from both
    assert s.iou[1] == s.iou[2] == 0.0
    assert s.miou == 0.0 and s.fwiou == 0.0 and s.pixel_accuracy == 0.0


def test_background_truth_still_counts_as_false_positive():
    # fwIoU ignores class 0 only in the weights: the background pixel predicted as crop is a
    # crop FP (IoU1 = 0.4). Dropping truth-background pixels (ignore_index=0) removes it:
    #   conf = [[0,0,0], [1,2,0], [0,1,1]] -> IoU1 = 2/(3+3-2) = 0.5, IoU2 = 0.5, fwIoU = 0.5.
    assert score_masks(TRUTH, PRED).fwiou == pytest.approx(0.44)
    dropped = score_masks(TRUTH, PRED, ignore_index=0)
    np.testing.assert_array_equal(dropped.confusion[0], [0, 0, 0])
    assert dropped.fwiou == pytest.approx(0.5)
    assert dropped.iou[1] == pytest.approx(0.5)


def test_ignore_index_outside_classes_drops_pixels():
    truth = np.array([[1, 255, 2]], dtype=np.uint8)
    pred = np.array([[1, 0, 2]], dtype=np.uint8)
    s = score_masks(truth, pred, ignore_index=255)
    assert s.n_pixels == 2 and s.miou == 1.0


def test_fwiou_weights_and_absent_classes():
    # Crop 3 pixels all right, lane 1 pixel predicted crop: IoU1 = 3/4, IoU2 = 0;
    # f1 = 3/4, f2 = 1/4 -> fwIoU = 9/16.  Ignoring nothing adds background (absent: f0 = 0).
    conf = np.array([[0, 0, 0], [0, 3, 0], [0, 1, 0]])
    assert frequency_weighted_iou(conf) == pytest.approx(9 / 16)
    assert frequency_weighted_iou(conf, ignore=()) == pytest.approx(9 / 16)
    # Lane predicted where truth is all background: f2 = 0, so it does not count.
    conf2 = np.array([[0, 0, 2], [0, 4, 0], [0, 0, 0]])
    assert frequency_weighted_iou(conf2) == pytest.approx(1.0)
    assert math.isnan(frequency_weighted_iou(np.array([[5, 0, 0], [0, 0, 0], [0, 0, 0]])))
    assert math.isnan(mean_iou(np.zeros((3, 3), dtype=np.int64)))


def test_bad_inputs_raise_data_format_error():
    with pytest.raises(DataFormatError, match="shapes differ"):
        confusion_matrix(TRUTH, PRED[:, :2])
    with pytest.raises(DataFormatError, match=r"\[3, 7\]"):
        confusion_matrix(np.array([[0, 3, 7]], np.uint8), np.array([[0, 1, 1]], np.uint8))
    with pytest.raises(DataFormatError, match="pred.*-1"):
        confusion_matrix(np.array([0, 1]), np.array([0, -1]))
    with pytest.raises(DataFormatError, match="dtype"):
        confusion_matrix(TRUTH.astype(float), PRED)
    with pytest.raises(DataFormatError, match=r"\(C, C\)"):
        iou_per_class(np.zeros((3, 2)))
    with pytest.raises(DataFormatError, match="classes"):
        mean_iou(CONF, classes=(1, 5))
