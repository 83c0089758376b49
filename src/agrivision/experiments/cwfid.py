"""Halmetschlager et al. on real red + NIR images: vegetation IoU on CWFID (Haug and Ostermann 2014).

The Crop/Weed Field Image Dataset holds top-down images of a carrot field taken by the
Bonirob robot with a two-band camera. Layout (``SOURCE.md`` of the shared copy):

* ``images/NNN_image.png`` - 1296 x 966, 3 x 8 bit, **R = B = red, G = NIR**;
* ``masks/NNN_mask.png`` - 1-bit, **0 = vegetation**, 1 = soil / background.

There is no depth, so only the spectral stages apply. The experiment scores a small table of
segmentation *variants*, an index times a threshold rule (:data:`VARIANTS`):

* indices: NIR alone (:func:`~agrivision.croplines.vegetation.nir_segmentation`), NDVI
  (:func:`~agrivision.croplines.vegetation.ndvi`), SAVI with Huete's ``L = 0.5``
  (:func:`~agrivision.croplines.spectral_threshold.savi`; bounds NDVI's gain on dark, shaded
  soil), the ratio ``NIR / R`` and the difference ``NIR - R``; optionally Gaussian-smoothed
  (:data:`~agrivision.croplines.spectral_threshold.SMOOTH_SIGMA_PX`);
* rules: Otsu / triangle / Li (minimum cross-entropy) per image, Otsu in 4 x 4 tiles
  (adaptive; each tile at least the global threshold), a morphological opening after Otsu,
  and a **fixed** threshold - one constant for all images, ``values >= t``. A constant
  picked on the scored images is tuning, so it is chosen by leave-one-out: for each image
  the ``t`` of a 1000-step grid that maximises the mean IoU of the *other* images, scored on
  the held-out one (``tuned: "loo"``; ``threshold_all`` is the choice on all images, for
  information). The smoothing width has its own leave-one-out variant
  (``savi_smooth_li_sigma_loo``: sigma in :data:`SIGMA_GRID_PX`).

Per image: vegetation IoU ``TP / (TP + FP + FN)``, precision and recall against the mask.
``metrics.json``: ``variants.<name>.{iou_mean, iou_min, iou_median, precision_mean,
recall_mean, tuned, worst, per_image.<id>}``; ``best`` (the variant with the highest mean
IoU; leave-one-out variants count with their held-out figure); the legacy per-image Otsu
methods ``ndvi`` and ``nir`` and the recommended pipeline ``default``
(:func:`~agrivision.croplines.spectral_threshold.segment_vegetation`, variant
``savi_smooth_li``) with means and medians (``ndvi.iou_mean``, ``default.recall_median``,
...) and ``per_image.<id>.<method>.iou``; ``n_images``. ``worst_<id>.png`` shows the image
with the lowest ``default`` IoU at half resolution, 2 x 2: the image, then the NDVI, NIR and
default results coloured green = true positive, red = false positive, blue = false negative.

The default is the best variant *without a fixed threshold*: a fixed SAVI threshold on
smoothed SAVI scores marginally higher on CWFID's single camera and day (leave-one-out
0.940 against 0.937), but SAVI of raw 8-bit counts shifts with exposure and camera, so a
constant would have to be re-chosen for every other camera; the per-image Li threshold
adapts.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.croplines.spectral_threshold import (
    DEFAULT_METHOD,
    SAVI_SOIL_L,
    SMOOTH_SIGMA_PX,
    difference_index,
    open_mask,
    ratio_index,
    savi,
    smooth,
    threshold_auto,
    threshold_tiles,
)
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
#: Per-image methods with mean / median precision, recall and IoU in metrics.json: the seed's
#: NDVI and NIR with Otsu, and the recommended pipeline.
METHODS = ("ndvi", "nir", "default")
#: The variant :func:`segment_vegetation` computes (the recommended pipeline).
DEFAULT_VARIANT = "savi_smooth_li"
#: Overlay classes and colours: 0 true negative (left as is), 1 TP, 2 FP, 3 FN.
TP, FP, FN = 1, 2, 3
ERROR_PALETTE = np.array([[0, 0, 0], [0, 220, 0], [230, 0, 0], [0, 90, 255]], dtype=np.uint8)
OVERLAY_ALPHA = 0.6
#: Scale of the worst-image figure's panels: half resolution keeps shaded-soil false positives
#: visible and the PNG small (full size took seconds to encode).
FIGURE_SCALE = 0.5
#: Candidate fixed thresholds: this many steps over each index's range (NDVI / SAVI in
#: [-1, 1]: steps of 0.002, finer than any difference that matters for IoU).
FIXED_STEPS = 1000
#: Smoothing widths (px) the leave-one-out variant chooses from.
SIGMA_GRID_PX = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
#: Radius (px) of the opening variant: removes specks up to 5 px across.
OPEN_RADIUS_PX = 2

Bands = tuple[NDArray[np.uint8], NDArray[np.uint8]]


def _savi_smooth(red: NDArray[np.uint8], nir: NDArray[np.uint8]) -> NDArray[np.float32]:
    return smooth(savi(red, nir, SAVI_SOIL_L), SMOOTH_SIGMA_PX)


#: Index images by name: ``f(red, nir) -> (H, W)`` float values, plants high; and the range
#: of the fixed-threshold grid.
INDICES: dict[str, tuple[Callable[[NDArray[np.uint8], NDArray[np.uint8]], NDArray[np.float32]],
                         tuple[float, float]]] = {
    "nir": (lambda red, nir: nir_segmentation(nir), (0.0, 1.0)),
    "ndvi": (lambda red, nir: ndvi(red, nir), (-1.0, 1.0)),
    "savi": (lambda red, nir: savi(red, nir, SAVI_SOIL_L), (-1.0, 1.0)),
    "savi_smooth": (_savi_smooth, (-1.0, 1.0)),
    "ndvi_smooth": (lambda red, nir: smooth(ndvi(red, nir), SMOOTH_SIGMA_PX), (-1.0, 1.0)),
    "ratio": (lambda red, nir: ratio_index(red, nir), (0.0, 255.0)),
    "dvi": (lambda red, nir: difference_index(red, nir), (-1.0, 1.0)),
}


@dataclass(frozen=True)
class Variant:
    """One row of the table: an index (:data:`INDICES`) and a threshold rule.

    Attributes:
        index: key of :data:`INDICES`.
        rule: ``"otsu"``, ``"li"``, ``"triangle"``, ``"tiles"`` (Otsu in tiles, floored at the
            global Otsu), ``"tiles_raw"`` (no floor), ``"otsu_open"`` (Otsu, then an opening),
            ``"fixed"`` (one threshold for all images, leave-one-out) or ``"sigma_loo"``
            (:data:`~agrivision.croplines.spectral_threshold.DEFAULT_METHOD` on the index
            smoothed by a leave-one-out sigma).
        tuned: what was chosen on the data: ``"none"``, ``"loo"`` (leave-one-out) or
            ``"all images"`` (a constant picked while looking at all 7 images).
    """

    index: str
    rule: str
    tuned: str = "none"


#: The table. ``*_smooth_*`` use SMOOTH_SIGMA_PX and the default's Li rule, both chosen while
#: looking at all 7 images ("all images"); ``savi_smooth_li_sigma_loo`` re-chooses the sigma
#: by leave-one-out (the honest figure of the default's smoothing).
VARIANTS: dict[str, Variant] = {
    "nir_fixed_loo": Variant("nir", "fixed", "loo"),
    "nir_otsu": Variant("nir", "otsu"),
    "nir_tiles": Variant("nir", "tiles"),
    "ndvi_fixed_loo": Variant("ndvi", "fixed", "loo"),
    "ndvi_otsu": Variant("ndvi", "otsu"),
    "ndvi_triangle": Variant("ndvi", "triangle"),
    "ndvi_tiles_raw": Variant("ndvi", "tiles_raw"),
    "ndvi_tiles": Variant("ndvi", "tiles"),
    "ndvi_smooth_otsu": Variant("ndvi_smooth", "otsu", "all images"),
    "ratio_otsu": Variant("ratio", "otsu"),
    "dvi_otsu": Variant("dvi", "otsu"),
    "savi_fixed_loo": Variant("savi", "fixed", "loo"),
    "savi_otsu": Variant("savi", "otsu"),
    "savi_li": Variant("savi", "li"),
    "savi_triangle": Variant("savi", "triangle"),
    "savi_tiles": Variant("savi", "tiles"),
    "savi_otsu_open": Variant("savi", "otsu_open"),
    "savi_smooth_fixed_loo": Variant("savi_smooth", "fixed", "loo + all images"),
    "savi_smooth_otsu": Variant("savi_smooth", "otsu", "all images"),
    "savi_smooth_li_sigma_loo": Variant("savi", "sigma_loo", "loo + all images"),
    DEFAULT_VARIANT: Variant("savi_smooth", "li", "all images"),
}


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


def index_images(red: NDArray[np.uint8], nir: NDArray[np.uint8]) -> dict[str, NDArray[np.float32]]:
    """Every index of :data:`INDICES` that a variant uses, computed once per image."""
    return {name: INDICES[name][0](red, nir) for name in {v.index for v in VARIANTS.values()}}


def segment(red: NDArray[np.uint8], nir: NDArray[np.uint8],
            values: dict[str, NDArray[np.float32]] | None = None) -> dict[str, NDArray[np.bool_]]:
    """Vegetation masks of :data:`METHODS`: NDVI and NIR alone with a per-image Otsu threshold,
    and the recommended pipeline (the mask of
    :func:`~agrivision.croplines.spectral_threshold.segment_vegetation`: smoothed SAVI, Li).

    Args:
        red, nir: the bands.
        values: :func:`index_images` of the bands when the caller has them (else computed).
    """
    v = index_images(red, nir) if values is None else values
    return {"ndvi": threshold_global(v["ndvi"], method="otsu"),
            "nir": threshold_global(v["nir"], method="otsu"),
            "default": threshold_auto(v["savi_smooth"], DEFAULT_METHOD)}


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


def fixed_threshold_scores(values: NDArray[np.floating], truth: NDArray[np.bool_],
                           thresholds: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """IoU, precision and recall of ``values >= t`` for every ``t`` of an equally spaced grid.

    One histogram per class over the grid and cumulative sums from the top, so the whole
    grid costs about one pass over the image. Values outside the grid count as its first /
    last cell. NaN where a denominator is 0.

    Args:
        values: ``(H, W)`` index image.
        truth: ``(H, W)`` bool vegetation.
        thresholds: increasing, equally spaced 1-D grid of >= 2 thresholds (``np.linspace``).

    Returns:
        ``{"iou", "precision", "recall"}`` -> ``(len(thresholds),)`` float64.
    """
    t = np.asarray(thresholds, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or not np.allclose(np.diff(t), t[1] - t[0]) or t[1] <= t[0]:
        raise DataFormatError(f"thresholds: expected an increasing, equally spaced 1-D grid of >= 2 "
                              f"values, got shape {t.shape}")
    v = np.asarray(values, dtype=np.float64)
    if v.shape != truth.shape:
        raise DataFormatError(f"values: expected the truth's shape {truth.shape}, got {v.shape}")
    # Cell k holds t[k] <= v < t[k+1] (the last also v >= t[-1], the first also v < t[0]);
    # (the 1e-9-step guard keeps a value equal to a grid threshold in its cell despite rounding).
    step = t[1] - t[0]
    cell = np.clip(np.floor((v.ravel() - t[0]) / step + 1e-9).astype(np.intp), 0, t.size - 1)
    truth_flat = truth.ravel()
    veg = np.bincount(cell[truth_flat], minlength=t.size)
    soil = np.bincount(cell[~truth_flat], minlength=t.size)
    tp = np.cumsum(veg[::-1])[::-1].astype(np.float64)  # vegetation pixels with v >= t[k]
    fp = np.cumsum(soil[::-1])[::-1].astype(np.float64)
    fn = float(truth_flat.sum()) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return {"iou": tp / (tp + fp + fn), "precision": tp / (tp + fp), "recall": tp / (tp + fn)}


def leave_one_out(score_matrix: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Held-out scores of a constant chosen by leave-one-out.

    Args:
        score_matrix: ``(n_images, n_candidates)`` score (higher is better) of each candidate
            constant on each image.

    Returns:
        ``(n_images,)`` the score of image ``i`` under the candidate that maximises the mean
        score of the other images, and ``(n_images,)`` that candidate's index. With one image
        there is nothing to choose on: NaN scores and index -1.
    """
    s = np.asarray(score_matrix, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] == 0:
        raise DataFormatError(f"score_matrix: expected (n_images, n_candidates), got shape {s.shape}")
    n = s.shape[0]
    if n < 2:
        return np.full(n, np.nan), np.full(n, -1, dtype=np.intp)
    filled = np.nan_to_num(s, nan=0.0)  # a candidate that is undefined on an image scores 0 there
    others = (filled.sum(axis=0, keepdims=True) - filled) / (n - 1)  # mean over the other images
    chosen = np.argmax(others, axis=1)
    return s[np.arange(n), chosen], chosen


def _grid(index: str) -> NDArray[np.float64]:
    lo, hi = INDICES[index][1]
    return np.linspace(lo, hi, FIXED_STEPS + 1)


def _rule_mask(values: NDArray[np.float32], rule: str) -> NDArray[np.bool_]:
    if rule in ("otsu", "li", "triangle"):
        return threshold_auto(values, rule)  # type: ignore[arg-type]
    if rule == "tiles":
        return threshold_tiles(values, floor_global=True)
    if rule == "tiles_raw":
        return threshold_tiles(values, floor_global=False)
    if rule == "otsu_open":
        return open_mask(threshold_auto(values, "otsu"), OPEN_RADIUS_PX)
    raise DataFormatError(f"rule: unknown variant rule {rule!r}")


def score_variants(red: NDArray[np.uint8], nir: NDArray[np.uint8], truth: NDArray[np.bool_],
                   values: dict[str, NDArray[np.float32]] | None = None
                   ) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, NDArray[np.float64]]]]:
    """Every variant of :data:`VARIANTS` on one image (``values``: its :func:`index_images`,
    computed when None).

    Returns:
        ``{variant: {"iou", "precision", "recall"}}`` for the per-image rules, and for the
        leave-one-out ones ``{variant: {"iou", "precision", "recall"} -> (n_candidates,)}`` (the
        fixed-threshold grid of :func:`fixed_threshold_scores`, or one entry per sigma of
        :data:`SIGMA_GRID_PX`), to be chosen across images by :func:`leave_one_out`.
    """
    values = index_images(red, nir) if values is None else values
    direct: dict[str, dict[str, float]] = {}
    curves: dict[str, dict[str, NDArray[np.float64]]] = {}
    for name, variant in VARIANTS.items():
        v = values[variant.index]
        if variant.rule == "fixed":
            curves[name] = fixed_threshold_scores(v, truth, _grid(variant.index))
        elif variant.rule == "sigma_loo":
            per_sigma = [scores(threshold_auto(smooth(v, s), DEFAULT_METHOD), truth) for s in SIGMA_GRID_PX]
            curves[name] = {k: np.array([p[k] for p in per_sigma]) for k in ("iou", "precision", "recall")}
        else:
            direct[name] = scores(_rule_mask(v, variant.rule), truth)
    return direct, curves


def summarise_variants(samples: list[str], direct: dict[str, dict[str, dict[str, float]]],
                       curves: dict[str, dict[str, dict[str, NDArray[np.float64]]]]) -> dict[str, Any]:
    """``variants`` metrics: per variant the mean / min / median IoU, mean precision and
    recall, the worst image and per-image IoU; leave-one-out variants use held-out scores and
    add the chosen constants (``chosen``, per image) and ``*_all`` (the choice on all images)."""
    out: dict[str, Any] = {}
    for name, variant in VARIANTS.items():
        if variant.rule in ("fixed", "sigma_loo"):
            candidates = (_grid(variant.index) if variant.rule == "fixed"
                          else np.array(SIGMA_GRID_PX, dtype=np.float64))
            iou = np.stack([curves[s][name]["iou"] for s in samples])
            held, chosen = leave_one_out(iou)
            per = {k: np.array([curves[s][name][k][c] if c >= 0 else np.nan
                                for s, c in zip(samples, chosen, strict=True)])
                   for k in ("precision", "recall")}
            per["iou"] = held
            key = "threshold" if variant.rule == "fixed" else "sigma_px"
            extra: dict[str, Any] = {
                f"{key}_chosen": {s: float(candidates[c]) if c >= 0 else float("nan")
                                  for s, c in zip(samples, chosen, strict=True)},
                f"{key}_all": float(candidates[int(np.argmax(np.nan_to_num(iou, nan=0.0).mean(axis=0)))]),
                "iou_mean_all": float(np.nanmax(np.nanmean(iou, axis=0))),
            }
        else:
            per = {k: np.array([direct[s][name][k] for s in samples]) for k in ("iou", "precision", "recall")}
            extra = {}
        finite = np.isfinite(per["iou"])
        out[name] = {
            "index": variant.index, "rule": variant.rule, "tuned": variant.tuned,
            "iou_mean": float(np.nanmean(per["iou"])) if finite.any() else float("nan"),
            "iou_median": float(np.nanmedian(per["iou"])) if finite.any() else float("nan"),
            "iou_min": float(np.nanmin(per["iou"])) if finite.any() else float("nan"),
            "worst": samples[int(np.nanargmin(per["iou"]))] if finite.any() else "",
            "precision_mean": float(np.nanmean(per["precision"])) if finite.any() else float("nan"),
            "recall_mean": float(np.nanmean(per["recall"])) if finite.any() else float("nan"),
            "per_image": {s: float(x) for s, x in zip(samples, per["iou"], strict=True)},
            **extra,
        }
    return out


def best_variant(variants: dict[str, Any]) -> str:
    """The variant with the highest mean IoU (ties: the first in :data:`VARIANTS`); "" if none
    has a finite score."""
    finite = {k: v["iou_mean"] for k, v in variants.items() if np.isfinite(v["iou_mean"])}
    return max(finite, key=lambda k: finite[k]) if finite else ""


def run(data_dir: str | Path, out: str | Path, limit: int | None = None) -> Iterator[str]:
    """Score the segmentation variants on CWFID; yields progress lines.

    Args:
        data_dir: the CWFID folder (``images/``, ``masks/``).
        out: output folder (``metrics.json``, ``config.yaml``, ``worst_<id>.png``).
        limit: score only the first ``limit`` samples (sorted ids).
    """
    data, target = Path(data_dir), check_output(Path(out))
    samples = list_samples(data)[:limit]
    per_image: dict[str, dict[str, dict[str, float]]] = {}
    direct: dict[str, dict[str, dict[str, float]]] = {}
    curves: dict[str, dict[str, dict[str, NDArray[np.float64]]]] = {}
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
        values = index_images(red, nir)
        masks = segment(red, nir, values)
        per_image[sample] = {m: scores(masks[m], truth) for m in METHODS}
        direct[sample], curves[sample] = score_variants(red, nir, truth, values)
        del values  # eight float32 megapixel images: keep one image's worth at a time
        iou = per_image[sample]["default"]["iou"]
        if worst is None or iou < worst[0]:
            worst = (iou, sample, masks)
        yield (f"{sample}: IoU default {iou:.3f}, NDVI {per_image[sample]['ndvi']['iou']:.3f}, "
               f"NIR {per_image[sample]['nir']['iou']:.3f} (vegetation {truth.mean():.1%})")
    if not samples:
        raise AgrivisionError(f"{data_dir}: no CWFID sample could be read ({len(skipped)} skipped)")
    variants = summarise_variants(samples, direct, curves)
    best = best_variant(variants)
    metrics: dict[str, Any] = {"n_images": len(samples), "threshold": "otsu", "per_image": per_image,
                               "n_skipped": len(skipped), "skipped": skipped, "variants": variants,
                               "best": best, "default_variant": DEFAULT_VARIANT,
                               "savi_soil_l": SAVI_SOIL_L, "smooth_sigma_px": SMOOTH_SIGMA_PX}
    for m in METHODS:
        metrics[m] = {}
        for key in ("iou", "precision", "recall"):
            column = np.array([per_image[s][m][key] for s in samples], dtype=np.float64)
            metrics[m][f"{key}_mean"] = float(np.nanmean(column))
            metrics[m][f"{key}_median"] = float(np.nanmedian(column))
    assert worst is not None  # list_samples never returns an empty list
    _, sample, masks = worst
    image, _, truth = read_sample(data, sample)
    panels = [image] + [overlay(image, error_mask(masks[m], truth), ERROR_PALETTE, OVERLAY_ALPHA)
                        for m in METHODS]
    small = [cv2.resize(p, None, fx=FIGURE_SCALE, fy=FIGURE_SCALE, interpolation=cv2.INTER_AREA)
             for p in panels]
    write_image(target / f"worst_{sample}.png",
                np.concatenate([np.concatenate(small[:2], axis=1), np.concatenate(small[2:], axis=1)]))
    path = write_results(target, metrics, AgrivisionConfig(), experiment="cwfid")
    for name, v in variants.items():
        yield (f"  {name:22s} IoU mean {v['iou_mean']:.3f}  min {v['iou_min']:.3f} ({v['worst']})  "
               f"P {v['precision_mean']:.3f}  R {v['recall_mean']:.3f}  tuned: {v['tuned']}")
    yield (f"mean IoU default {metrics['default']['iou_mean']:.3f}, NDVI {metrics['ndvi']['iou_mean']:.3f}, "
           f"NIR {metrics['nir']['iou_mean']:.3f} over {len(samples)} images; best variant {best} "
           f"({variants[best]['iou_mean']:.3f}); wrote {path}" if best else
           f"mean IoU NDVI {metrics['ndvi']['iou_mean']:.3f} over {len(samples)} images; wrote {path}")
