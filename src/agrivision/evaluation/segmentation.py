"""Segmentation metrics: confusion matrix, per-class IoU, mean IoU, frequency-weighted IoU.

All functions work on integer class maps of any (matching) shape: one ``(H, W)`` mask or a
stack ``(N, H, W)`` scored as one pool of pixels. The confusion matrix ``conf`` has **rows =
truth** and **columns = prediction**: ``conf[t, p]`` counts pixels of true class ``t``
predicted as ``p``. From it, for class ``c``::

    TP_c = conf[c, c]
    FP_c = sum_t conf[t, c] - TP_c      (predicted c, truth another class)
    FN_c = sum_p conf[c, p] - TP_c      (truth c, predicted another class)
    IoU_c = TP_c / (TP_c + FP_c + FN_c)

Seed 1 (Sec. IV-A.4) scores label masks and segmentations with the frequency-weighted IoU
"ignoring the background class"; :func:`frequency_weighted_iou` gives the exact formula used
here, and :func:`mean_iou` by default also averages over the crop and lane classes only.
Crop-row classes: 0 background, 1 crop, 2 lane.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.classes import BACKGROUND
from agrivision.classes import NUM_CROP_ROW_CLASSES as NUM_ROW_CLASSES
from agrivision.errors import DataFormatError

Int64Array = NDArray[np.int64]
FloatArray = NDArray[np.float64]

#: Crop-row classes of seed 1: background, crop, lane.

#: Classes averaged by :func:`mean_iou` by default (seed 1 ignores the background).
DEFAULT_MIOU_CLASSES: tuple[int, ...] = (1, 2)
#: Classes left out of the frequency weighting by default (seed 1: the background).
DEFAULT_FW_IGNORE: tuple[int, ...] = (BACKGROUND,)
#: How many distinct bad values an error message lists before it abbreviates.
_MAX_LISTED_VALUES = 10


def _class_map(name: str, values: ArrayLike) -> NDArray[np.integer]:
    arr = np.asarray(values)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise DataFormatError(f"{name}: expected an integer class map, got dtype {arr.dtype}")
    return arr


def _describe_values(values: NDArray[np.integer]) -> str:
    shown = ", ".join(str(int(v)) for v in values[:_MAX_LISTED_VALUES])
    more = f", ... ({len(values)} distinct)" if len(values) > _MAX_LISTED_VALUES else ""
    return f"[{shown}{more}]"


def _check_classes(name: str, arr: NDArray[np.integer], num_classes: int,
                   allowed_extra: int | None = None) -> None:
    if arr.size == 0:
        return
    lo, hi = int(arr.min()), int(arr.max())
    if lo >= 0 and hi < num_classes:
        return
    found = np.unique(arr)
    bad = found[(found < 0) | (found >= num_classes)]
    if allowed_extra is not None:
        bad = bad[bad != allowed_extra]
    if bad.size:
        raise DataFormatError(
            f"{name}: class values {_describe_values(bad)} are outside [0, {num_classes})"
            f" (values found: {_describe_values(found)})")


def confusion_matrix(truth: ArrayLike, pred: ArrayLike, num_classes: int = NUM_ROW_CLASSES,
                     ignore_index: int | None = None) -> Int64Array:
    """Confusion matrix of two class maps.

    Args:
        truth: integer class map, any shape (e.g. ``(H, W)`` or ``(N, H, W)``).
        pred: integer class map of the same shape.
        num_classes: number of classes ``C``; valid classes are ``0 .. C-1``.
        ignore_index: optional truth value whose pixels are dropped entirely (neither counted
            for any class nor as errors), e.g. 255 for "unlabelled". It may also be a class in
            ``[0, C)``; then that class's row of the matrix is all zeros. This differs from the
            ``ignore`` of :func:`frequency_weighted_iou`, which keeps those pixels as errors.

    Returns:
        ``(C, C)`` int64 counts, rows = truth class, columns = predicted class.

    Raises:
        DataFormatError: shapes differ, a map is not integer-valued, or a value lies outside
            ``[0, C)`` (other than ``ignore_index`` in ``truth``); the message lists the values.
    """
    if num_classes < 1:
        raise DataFormatError(f"num_classes: expected >= 1, got {num_classes}")
    t = _class_map("truth", truth)
    p = _class_map("pred", pred)
    if t.shape != p.shape:
        raise DataFormatError(f"truth and pred: shapes differ, {t.shape} vs {p.shape}")
    _check_classes("truth", t, num_classes, allowed_extra=ignore_index)
    if ignore_index is not None:
        keep = t != ignore_index
        t, p = t[keep], p[keep]
    _check_classes("pred", p, num_classes)
    flat = t.reshape(-1).astype(np.int64) * num_classes + p.reshape(-1).astype(np.int64)
    counts = np.bincount(flat, minlength=num_classes * num_classes)
    return counts.reshape(num_classes, num_classes).astype(np.int64)


def _conf(conf: ArrayLike) -> Int64Array:
    c = np.asarray(conf)
    if c.ndim != 2 or c.shape[0] != c.shape[1] or c.shape[0] < 1:
        raise DataFormatError(f"confusion matrix: expected shape (C, C), got {c.shape}")
    if not np.issubdtype(c.dtype, np.number) or np.any(~np.isfinite(c)) or np.any(c < 0):
        raise DataFormatError("confusion matrix: expected finite non-negative counts")
    return c.astype(np.int64)


def _class_list(name: str, classes: Sequence[int], num_classes: int) -> list[int]:
    out = [int(c) for c in classes]
    bad = [c for c in out if not 0 <= c < num_classes]
    if bad:
        raise DataFormatError(f"{name}: classes {bad} are outside [0, {num_classes})")
    return out


def iou_per_class(conf: ArrayLike) -> FloatArray:
    """Intersection over union of every class, ``TP / (TP + FP + FN)``.

    Args:
        conf: ``(C, C)`` confusion matrix (rows truth, columns prediction).

    Returns:
        ``(C,)`` IoU in ``[0, 1]``; NaN for a class absent from both truth and prediction.
    """
    c = _conf(conf)
    tp = np.diag(c).astype(np.float64)
    union = c.sum(0) + c.sum(1) - np.diag(c)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / np.maximum(union, 1), np.nan)


def mean_iou(conf: ArrayLike, classes: Sequence[int] | None = DEFAULT_MIOU_CLASSES) -> float:
    """Mean IoU over ``classes`` (default crop and lane: seed 1 ignores the background).

    Classes absent from both truth and prediction (IoU NaN) are left out of the mean.

    Args:
        conf: ``(C, C)`` confusion matrix.
        classes: classes to average; ``None`` averages all ``C``.

    Returns:
        The mean, or NaN when none of the classes occurs.
    """
    iou = iou_per_class(conf)
    idx = list(range(len(iou))) if classes is None else _class_list("classes", classes, len(iou))
    vals = iou[idx]
    vals = vals[np.isfinite(vals)]
    return float(vals.mean()) if vals.size else float("nan")


def frequency_weighted_iou(conf: ArrayLike, ignore: Sequence[int] = DEFAULT_FW_IGNORE) -> float:
    """Frequency-weighted IoU over the classes not in ``ignore`` (seed 1 Sec. IV-A.4).

    With ``K`` the classes not in ``ignore`` and ``n_c = sum_p conf[c, p]`` the number of
    pixels whose *truth* is ``c``::

        fwIoU = sum_{c in K} f_c * IoU_c,    f_c = n_c / sum_{k in K} n_k,
        IoU_c = TP_c / (TP_c + FP_c + FN_c)  (from the full confusion matrix)

    The ignored classes only leave the *weighting*: pixels whose truth is an ignored class
    (e.g. background) but that are predicted as a class in ``K`` still count as ``FP`` of that
    class, and pixels of a class in ``K`` predicted as an ignored class still count as ``FN``.
    Why: in seed 1 "background" is everything outside the three middle crop rows and two
    middle lanes, so a crop prediction on a fourth row or a lane painted into the sky is a
    real error of the crop / lane masks; dropping those pixels would reward masks that bleed
    outwards. To drop pixels entirely instead, build the matrix with
    ``confusion_matrix(..., ignore_index=...)``.

    A class in ``K`` that is absent from the truth has ``f_c = 0`` and contributes nothing
    (its NaN or zero IoU is not used).

    Args:
        conf: ``(C, C)`` confusion matrix (rows truth, columns prediction).
        ignore: classes left out of the weighting (default: background 0).

    Returns:
        fwIoU in ``[0, 1]``; NaN when no truth pixel belongs to a class in ``K``.
    """
    c = _conf(conf)
    num = c.shape[0]
    ignored = set(_class_list("ignore", ignore, num))
    kept = [k for k in range(num) if k not in ignored]
    n_truth = c.sum(1).astype(np.float64)[kept]
    total = n_truth.sum()
    if total <= 0:
        return float("nan")
    iou = np.nan_to_num(iou_per_class(c)[kept], nan=0.0)
    return float(np.sum(n_truth / total * iou))


def pixel_accuracy(conf: ArrayLike) -> float:
    """Fraction of pixels predicted correctly, ``trace(conf) / sum(conf)`` (NaN when empty)."""
    c = _conf(conf)
    total = c.sum()
    return float(np.trace(c) / total) if total > 0 else float("nan")


@dataclass(frozen=True)
class MaskScores:
    """Scores of a predicted class map against the truth.

    Attributes:
        confusion: ``(C, C)`` int64 confusion matrix (rows truth, columns prediction).
        iou: ``(C,)`` per-class IoU (NaN where a class is absent from both).
        miou: mean IoU over the ``miou_classes`` of :func:`score_masks`.
        fwiou: frequency-weighted IoU without the ``fw_ignore`` classes.
        pixel_accuracy: fraction of all counted pixels predicted correctly.
    """

    confusion: Int64Array
    iou: FloatArray
    miou: float
    fwiou: float
    pixel_accuracy: float

    @property
    def n_pixels(self) -> int:
        """Number of pixels counted."""
        return int(self.confusion.sum())

    def as_dict(self) -> dict[str, object]:
        """JSON-ready scores (NaN kept as float NaN)."""
        return {"iou": [float(v) for v in self.iou], "miou": self.miou, "fwiou": self.fwiou,
                "pixel_accuracy": self.pixel_accuracy, "n_pixels": self.n_pixels,
                "confusion": self.confusion.tolist()}


def score_masks(truth: ArrayLike, pred: ArrayLike, num_classes: int = NUM_ROW_CLASSES,
                ignore_index: int | None = None,
                miou_classes: Sequence[int] | None = DEFAULT_MIOU_CLASSES,
                fw_ignore: Sequence[int] = DEFAULT_FW_IGNORE) -> MaskScores:
    """Per-class IoU, mean IoU, frequency-weighted IoU and pixel accuracy of ``pred``.

    Args:
        truth: integer class map, e.g. ``(H, W)`` uint8, or a stack ``(N, H, W)``.
        pred: class map of the same shape.
        num_classes: number of classes (3 for crop rows).
        ignore_index: truth value dropped entirely (see :func:`confusion_matrix`).
        miou_classes: classes of the mean IoU (default crop and lane; ``None``: all).
        fw_ignore: classes left out of the fwIoU weighting (default background).

    Raises:
        DataFormatError: as :func:`confusion_matrix`.
    """
    conf = confusion_matrix(truth, pred, num_classes, ignore_index)
    return MaskScores(confusion=conf, iou=iou_per_class(conf), miou=mean_iou(conf, miou_classes),
                      fwiou=frequency_weighted_iou(conf, fw_ignore),
                      pixel_accuracy=pixel_accuracy(conf))
