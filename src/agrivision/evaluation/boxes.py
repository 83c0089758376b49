"""Box detection scores: IoU and average precision at one IoU threshold (PASCAL VOC's all-point
interpolated AP; Baweja et al. 2017 report detection quality through counts, we add AP50)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def _boxes(name: str, boxes: ArrayLike) -> FloatArray:
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4) if np.size(boxes) else np.zeros((0, 4))
    if not np.all(np.isfinite(b)) or np.any(b[:, 2] < b[:, 0]) or np.any(b[:, 3] < b[:, 1]):
        raise ValueError(f"{name}: expected finite (K, 4) boxes [u0, v0, u1, v1] with u1 >= u0, v1 >= v0")
    return b


def box_iou(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """``(K, M)`` intersection over union of ``(K, 4)`` and ``(M, 4)`` boxes ``[u0, v0, u1, v1]``
    (pixel edges; an empty box has IoU 0 with everything)."""
    p, q = _boxes("a", a), _boxes("b", b)
    lo = np.maximum(p[:, None, :2], q[None, :, :2])
    hi = np.minimum(p[:, None, 2:], q[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=2)
    area_p = np.prod(p[:, 2:] - p[:, :2], axis=1)
    area_q = np.prod(q[:, 2:] - q[:, :2], axis=1)
    union = area_p[:, None] + area_q[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def average_precision(detections: Sequence[tuple[ArrayLike, ArrayLike]], truths: Sequence[ArrayLike],
                      iou_threshold: float = 0.5) -> float:
    """Average precision over a set of images.

    Detections of all images are ranked by score; each is a true positive when it overlaps a
    not yet matched true box of its image by at least ``iou_threshold`` (the best such box), else a
    false positive. AP is the area under the precision-recall curve with precision made monotone
    (all-point interpolation).

    Args:
        detections: per image ``(boxes (K, 4), scores (K,))``.
        truths: per image true boxes ``(M, 4)``.
        iou_threshold: in (0, 1].

    Returns:
        AP in [0, 1]; NaN when there is no true box at all.
    """
    if not 0 < iou_threshold <= 1:
        raise ValueError(f"iou_threshold: expected (0, 1], got {iou_threshold}")
    if len(detections) != len(truths):
        raise ValueError(f"expected one detection set per image, got {len(detections)} for {len(truths)}")
    n_true = sum(len(_boxes("truth", t)) for t in truths)
    if n_true == 0:
        return float("nan")
    ranked: list[tuple[float, int, int]] = []
    for image, (boxes, scores) in enumerate(detections):
        s = np.asarray(scores, dtype=np.float64).reshape(-1)
        if len(s) != len(_boxes("detections", boxes)):
            raise ValueError(f"image {image}: {len(s)} scores for {len(_boxes('detections', boxes))} boxes")
        ranked += [(float(score), image, k) for k, score in enumerate(s)]
    ranked.sort(key=lambda r: -r[0])
    ious = [box_iou(d[0], t) for d, t in zip(detections, truths, strict=True)]
    taken = [np.zeros(len(_boxes("truth", t)), bool) for t in truths]
    hits = np.zeros(len(ranked), bool)
    for rank, (_, image, k) in enumerate(ranked):
        row = np.where(taken[image], -1.0, ious[image][k]) if ious[image].shape[1] else np.zeros(0)
        if row.size and row.max() >= iou_threshold:
            taken[image][int(np.argmax(row))] = True
            hits[rank] = True
    tp = np.cumsum(hits)
    recall = np.concatenate([[0.0], tp / n_true, [1.0]]) if len(ranked) else np.array([0.0, 1.0])
    precision = (np.concatenate([[1.0], tp / np.arange(1, len(ranked) + 1), [0.0]]) if len(ranked)
                 else np.array([1.0, 0.0]))
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    return float(np.sum(np.diff(recall) * precision[1:]))


__all__ = ["box_iou", "average_precision"]
