"""Seed 4 on real red + NIR images: vegetation IoU on CWFID (Haug and Ostermann 2014).

The Crop/Weed Field Image Dataset holds top-down images of a carrot field taken by the
Bonirob robot with a two-band camera. Layout (``SOURCE.md`` of the shared copy):

* ``images/NNN_image.png`` - 1296 x 966, 3 x 8 bit, **R = B = red, G = NIR**;
* ``masks/NNN_mask.png`` - 1-bit, **0 = vegetation**, 1 = soil / background.

There is no depth, so only the spectral stages of :mod:`agrivision.croplines.vegetation` apply:
NDVI ``(NIR - R) / (NIR + R)`` (:func:`~agrivision.croplines.vegetation.ndvi`) and NIR alone
(:func:`~agrivision.croplines.vegetation.nir_segmentation`), each thresholded per image by Otsu
(:func:`~agrivision.croplines.vegetation.threshold_global`) - no training, no tuned constant.
Per image: vegetation IoU ``TP / (TP + FP + FN)``, precision ``TP / (TP + FP)`` and recall
``TP / (TP + FN)`` against the mask; ``metrics.json`` holds their means and medians per
method (``ndvi.iou_mean``, ``nir.iou_mean``, ...), ``n_images`` and per-image values
(``per_image.<id>.<method>.iou``). ``worst_<id>.png`` shows the image with the lowest NDVI
IoU: the image, then the NDVI and NIR results coloured green = true positive, red = false
positive, blue = false negative.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.croplines.vegetation import ndvi, nir_segmentation, threshold_global
from agrivision.errors import AgrivisionError, DataFormatError
from agrivision.experiments.common import check_output, write_results
from agrivision.io.masks import overlay, read_image, read_mask_png, write_image

IMAGE_DIR, MASK_DIR = "images", "masks"
IMAGE_SUFFIX, MASK_SUFFIX = "_image.png", "_mask.png"
#: Channels of a CWFID image (SOURCE.md): R = B = red, G = NIR.
RED_CHANNEL, NIR_CHANNEL = 0, 1
#: Mask value of vegetation pixels (SOURCE.md: 0 = vegetation, 1 = soil).
MASK_VEGETATION = 0
METHODS = ("ndvi", "nir")
#: Overlay classes and colours: 0 true negative (left as is), 1 TP, 2 FP, 3 FN.
TP, FP, FN = 1, 2, 3
ERROR_PALETTE = np.array([[0, 0, 0], [0, 220, 0], [230, 0, 0], [0, 90, 255]], dtype=np.uint8)
OVERLAY_ALPHA = 0.6


def list_samples(data_dir: Path) -> list[str]:
    """Sample ids (``"001"``, ...) that have both an image and a mask, sorted.

    Raises:
        DataFormatError: the folder lacks ``images/`` or holds no image with a mask.
    """
    images = data_dir / IMAGE_DIR
    if not images.is_dir():
        raise DataFormatError(f"{data_dir}: expected a CWFID folder with {IMAGE_DIR}/ and "
                              f"{MASK_DIR}/ (see its SOURCE.md)")
    ids = sorted(p.name[: -len(IMAGE_SUFFIX)] for p in images.glob(f"*{IMAGE_SUFFIX}")
                 if (data_dir / MASK_DIR / f"{p.name[: -len(IMAGE_SUFFIX)]}{MASK_SUFFIX}").is_file())
    if not ids:
        raise DataFormatError(f"{data_dir}: no NNN{IMAGE_SUFFIX} with a matching "
                              f"{MASK_DIR}/NNN{MASK_SUFFIX}")
    return ids


def read_sample(data_dir: Path, sample: str) -> tuple[NDArray[np.uint8], NDArray[np.uint8],
                                                       NDArray[np.bool_]]:
    """One sample: the stored image, its red and NIR planes and the vegetation truth.

    Returns:
        ``(H, W, 3)`` uint8 image as stored (R = B = red, G = NIR), ``(2, H, W)`` uint8
        ``[red, nir]`` and the ``(H, W)`` bool vegetation mask.

    Raises:
        DataFormatError: unreadable files or a mask of another size than its image.
    """
    image = read_image(data_dir / IMAGE_DIR / f"{sample}{IMAGE_SUFFIX}")
    mask = read_mask_png(data_dir / MASK_DIR / f"{sample}{MASK_SUFFIX}", image.shape[:2])
    bands = np.stack([image[..., RED_CHANNEL], image[..., NIR_CHANNEL]])
    return image, bands, mask == MASK_VEGETATION


def segment(red: NDArray[np.uint8], nir: NDArray[np.uint8]) -> dict[str, NDArray[np.bool_]]:
    """Vegetation masks by NDVI and by NIR alone, each with a per-image Otsu threshold."""
    return {"ndvi": threshold_global(ndvi(red, nir), method="otsu"),
            "nir": threshold_global(nir_segmentation(nir), method="otsu")}


def scores(predicted: NDArray[np.bool_], truth: NDArray[np.bool_]) -> dict[str, float]:
    """Vegetation IoU, precision and recall (NaN where the denominator is 0)."""
    tp = float(np.sum(predicted & truth))
    fp = float(np.sum(predicted & ~truth))
    fn = float(np.sum(~predicted & truth))
    def ratio(a: float, b: float) -> float:
        return a / b if b > 0 else float("nan")
    return {"iou": ratio(tp, tp + fp + fn), "precision": ratio(tp, tp + fp), "recall": ratio(tp, tp + fn)}


def error_mask(predicted: NDArray[np.bool_], truth: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """``(H, W)`` uint8: :data:`TP`, :data:`FP`, :data:`FN`, 0 elsewhere."""
    out = np.zeros(truth.shape, np.uint8)
    out[predicted & truth] = TP
    out[predicted & ~truth] = FP
    out[~predicted & truth] = FN
    return out


def run(data_dir: str | Path, out: str | Path, limit: int | None = None) -> Iterator[str]:
    """Score NDVI and NIR-only segmentation on CWFID; yields progress lines.

    Args:
        data_dir: the CWFID folder (``images/``, ``masks/``).
        out: output folder (``metrics.json``, ``config.yaml``, ``worst_<id>.png``).
        limit: score only the first ``limit`` samples (sorted ids).
    """
    data, target = Path(data_dir), check_output(Path(out))
    samples = list_samples(data)[:limit]
    per_image: dict[str, dict[str, dict[str, float]]] = {}
    worst: tuple[float, str, dict[str, NDArray[np.bool_]]] | None = None
    skipped: dict[str, str] = {}
    for sample in list(samples):
        try:  # the batch rule: an unreadable image or mask is skipped and listed
            image, (red, nir), truth = read_sample(data, sample)
        except AgrivisionError as err:
            skipped[sample] = " ".join(str(err).split())
            samples.remove(sample)
            yield f"skipped {sample}: {skipped[sample]}"
            continue
        masks = segment(red, nir)
        per_image[sample] = {m: scores(masks[m], truth) for m in METHODS}
        iou = per_image[sample]["ndvi"]["iou"]
        if worst is None or iou < worst[0]:
            worst = (iou, sample, masks)
        yield (f"{sample}: IoU NDVI {iou:.3f}, NIR {per_image[sample]['nir']['iou']:.3f} "
               f"(vegetation {truth.mean():.1%})")
    if not samples:
        raise AgrivisionError(f"{data_dir}: no CWFID sample could be read ({len(skipped)} skipped)")
    metrics: dict[str, Any] = {"n_images": len(samples), "threshold": "otsu", "per_image": per_image,
                               "n_skipped": len(skipped), "skipped": skipped}
    for m in METHODS:
        metrics[m] = {}
        for key in ("iou", "precision", "recall"):
            values = np.array([per_image[s][m][key] for s in samples], dtype=np.float64)
            metrics[m][f"{key}_mean"] = float(np.nanmean(values))
            metrics[m][f"{key}_median"] = float(np.nanmedian(values))
    assert worst is not None  # list_samples never returns an empty list
    _, sample, masks = worst
    image, _, truth = read_sample(data, sample)
    panels = [image] + [overlay(image, error_mask(masks[m], truth), ERROR_PALETTE, OVERLAY_ALPHA)
                        for m in METHODS]
    write_image(target / f"worst_{sample}.png", np.concatenate(panels, axis=1))
    path = write_results(target, metrics, AgrivisionConfig(), experiment="cwfid")
    yield (f"mean IoU NDVI {metrics['ndvi']['iou_mean']:.3f}, NIR {metrics['nir']['iou_mean']:.3f} over "
           f"{len(samples)} images; wrote {path}")
