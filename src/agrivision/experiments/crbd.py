"""The Crop Row Benchmark Dataset (CRBD) scored with CRDA (Vidović, Cupec, Hocenski 2016).

CRBD photos have neither depth nor calibration, so the detector works in the image: the
curved-row comb of :mod:`agrivision.croplines.curved_rows` (Excess Green of Woebbecke et al.
1995 with Otsu's threshold; a harmonic-robust comb NCC for the spacing line; a Viterbi comb
track per image row after Vidović et al. 2016; mean-shift refinement of the central rows and
polynomial smoothing). The three rows nearest the image centre are scored with
:func:`agrivision.evaluation.crda.crda`.

The detector's constants were tuned on half of the images only: the images in file-name order
are split by the parity of their index (0-based even: tuning, odd: held out), and the mean on
the held-out half is the figure that counts; metrics.json reports both halves and all images.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from agrivision.config import AgrivisionConfig
from agrivision.croplines.curved_rows import fit_curved_rows_rgb
from agrivision.errors import AgrivisionError, DataFormatError
from agrivision.evaluation.crda import crda, gt_columns, read_crp
from agrivision.experiments.common import check_output, write_results
from agrivision.io.masks import read_image, write_image

#: Rows scored per image (CRDA's m) and overlays written for the worst images.
ROWS_SCORED = 3
WORST_SHOWN = 4
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
#: The tuning / held-out split: image i (0-based, file-name order) is tuning when i % 2 == 0.
SPLIT_MODULUS = 2
SPLIT = "index parity in file-name order: even (0-based) = tuning, odd = held out"


def is_tuning(index: int) -> bool:
    """Whether image ``index`` (0-based position in :func:`pairs`) is in the tuning half."""
    return index % SPLIT_MODULUS == 0


def pairs(data: Path) -> list[tuple[Path, Path]]:
    """``(image, .crp)`` pairs of a CRBD folder, matched case-insensitively on the stem."""
    images = data / "Images" if (data / "Images").is_dir() else data / "CRBD" / "Images"
    truth = images.parent / "GT data"
    if not images.is_dir() or not truth.is_dir():
        raise DataFormatError(f"{data}: expected CRBD layout (CRBD/Images and CRBD/GT data)")
    gts = {p.stem.lower(): p for p in truth.glob("*.crp")}
    return [(img, gts[img.stem.lower()]) for img in sorted(images.iterdir())
            if img.suffix.lower() in IMAGE_SUFFIXES and img.stem.lower() in gts]


def detect(rgb: np.ndarray) -> np.ndarray:
    """``(H, 3)`` columns of the three detected rows nearest the centre (NaN when none)."""
    model = fit_curved_rows_rgb(rgb)
    h, w = rgb.shape[:2]
    if model is None:
        return np.full((h, ROWS_SCORED), np.nan)
    return model.central_rows(h, w, ROWS_SCORED)


def _overlay(rgb: np.ndarray, gt_u: np.ndarray, det_u: np.ndarray) -> np.ndarray:
    out = rgb.copy()
    h, w = rgb.shape[:2]
    for cols, colour in ((gt_u, (255, 255, 0)), (det_u, (255, 0, 255))):
        for v in range(h):
            for u in cols[v]:
                if np.isfinite(u) and 0 <= int(round(u)) < w:
                    out[v, int(round(u))] = colour
    return out


def run(data_dir: str | Path, out: str | Path, limit: int | None = None) -> Iterator[str]:
    """Score every CRBD image in ``data_dir``; yields progress lines; writes metrics.json,
    a CRDA histogram and overlays of the worst images (truth yellow, detection magenta)."""
    out = check_output(Path(out))
    items = pairs(Path(data_dir))[:limit]
    if not items:
        raise AgrivisionError(f"{data_dir}: no CRBD image with ground truth found")
    scores: dict[str, float] = {}
    detections: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    skipped: dict[str, str] = {}
    tuning: set[str] = set()
    for index, (image_path, crp_path) in enumerate(items):
        try:  # the batch rule: a bad image or ground-truth file is skipped and listed
            rgb = read_image(image_path)
            if rgb.ndim != 3:
                raise AgrivisionError(f"{image_path}: expected an RGB photo, got shape {rgb.shape}")
            h, w = rgb.shape[:2]
            c, d = read_crp(crp_path, image_height=h)
        except AgrivisionError as err:
            skipped[image_path.name] = " ".join(str(err).split())
            continue
        det = detect(rgb)
        scores[image_path.stem] = crda(c, d, det, m=ROWS_SCORED, image_width=w)
        if is_tuning(index):
            tuning.add(image_path.stem)
        gt = gt_columns(c, d, np.arange(-4, 5), w)
        detections[image_path.stem] = (rgb, gt, det)
    if not scores:
        raise AgrivisionError(f"{data_dir}: no CRBD image could be scored ({len(skipped)} skipped; first: "
                              f"{next(iter(skipped.values()))})")
    values = list(scores.values())
    _histogram(out / "crda_histogram.png", values)
    for stem in sorted(scores, key=lambda name: scores[name])[:WORST_SHOWN]:
        rgb, gt, det = detections[stem]
        write_image(out / f"worst_{stem}.png", _overlay(rgb, gt, det))
    halves = {"tuning": [v for k, v in scores.items() if k in tuning],
              "heldout": [v for k, v in scores.items() if k not in tuning]}
    metrics: dict[str, object] = {"crda_mean": statistics.mean(values),
                                  "crda_median": statistics.median(values), "n_images": len(values),
                                  "split": SPLIT}
    for half, vals in halves.items():
        metrics[f"crda_mean_{half}"] = statistics.mean(vals) if vals else float("nan")
        metrics[f"crda_median_{half}"] = statistics.median(vals) if vals else float("nan")
        metrics[f"n_{half}"] = len(vals)
    metrics.update(per_image=scores, n_skipped=len(skipped), skipped=skipped)
    write_results(out, metrics, AgrivisionConfig(), experiment="crbd")
    for name, why in skipped.items():
        yield f"skipped {name}: {why}"
    yield (f"CRDA mean {metrics['crda_mean']:.3f}, median {metrics['crda_median']:.3f} over "
           f"{len(values)} images ({len(skipped)} skipped); held-out half {metrics['crda_mean_heldout']:.3f}, "
           f"tuning half {metrics['crda_mean_tuning']:.3f}; wrote {out / 'metrics.json'}")


def _histogram(path: Path, values: list[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(values, bins=[i / 20 for i in range(21)], color="tab:green", edgecolor="k")
    ax.set_xlabel("CRDA")
    ax.set_ylabel("images")
    ax.set_title(f"CRBD, {len(values)} images, mean {np.mean(values):.3f}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
