"""Box IoU, AP50 and count / width agreement against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from agrivision.evaluation.agreement import agreement
from agrivision.evaluation.boxes import average_precision, box_iou


def test_box_iou_known_values():
    iou = box_iou([[0, 0, 10, 10]], [[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 0, 0]])
    assert iou[0] == pytest.approx([1.0, 50 / 150, 0.0, 0.0])
    with pytest.raises(ValueError, match="u1 >= u0"):
        box_iou([[10, 0, 0, 10]], [[0, 0, 1, 1]])


def test_average_precision_known_values():
    truth = [np.array([[0, 0, 10, 10], [20, 0, 30, 10]])]
    perfect = [(truth[0], np.array([0.9, 0.8]))]
    assert average_precision(perfect, truth) == pytest.approx(1.0)
    # A false positive ranked first, then both hits: precision 1/2 at recall 1/2, 2/3 at 1.
    with_fp = [(np.array([[50, 50, 60, 60], [0, 0, 10, 10], [20, 0, 30, 10]]), np.array([0.95, 0.9, 0.8]))]
    assert average_precision(with_fp, truth) == pytest.approx(0.5 * 2 / 3 + 0.5 * 2 / 3)
    # One of two found, no false positive: AP 0.5; a duplicate of a found box is a false positive.
    half = [(np.array([[0, 0, 10, 10], [0, 0, 10, 10]]), np.array([0.9, 0.8]))]
    assert average_precision(half, truth) == pytest.approx(0.5)
    assert average_precision([(np.zeros((0, 4)), np.zeros(0))], truth) == 0.0
    assert np.isnan(average_precision([(np.zeros((0, 4)), np.zeros(0))], [np.zeros((0, 4))]))
    with pytest.raises(ValueError, match="iou_threshold"):
        average_precision(perfect, truth, iou_threshold=0.0)


def test_agreement_known_values():
    s = agreement([30, 32, 34, 36], [31, 33, 35, 37])
    assert s["mae"] == pytest.approx(1.0) and s["bias"] == pytest.approx(1.0)
    assert s["pearson_r2"] == pytest.approx(1.0)  # the paper's R^2 ignores the offset
    assert s["r2"] == pytest.approx(1 - 4 / 20)  # the coefficient of determination does not
    assert agreement([1, np.nan], [1, 2])["n"] == 1
    assert np.isnan(agreement([33, 33], [33, 34])["r2"])
    with pytest.raises(ValueError):
        agreement([1, 2], [1])
