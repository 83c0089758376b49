"""The Crop Row Detection Lincoln Dataset (CRDLD, de Silva et al. 2023): the row to follow.

CRDLD's sugar-beet photos (512x512, a Husky robot's front camera) come without calibration;
their labels are the centre lines of the two to four crop rows around the image centre, drawn
6 px wide. A robot following a row needs the one it straddles (seed 1, Sec. III-C, here in
the image): so the score is that row's image angle and its column at the bottom image row,
detected (the curved-row comb of :mod:`agrivision.croplines.curved_rows`: Excess Green with
Otsu's threshold, a harmonic-robust comb NCC, a Viterbi comb track per image row after
Vidović, Cupec and Hocenski 2016, no refinement; the detected row is then the straight
least-squares line through its columns below :data:`LABEL_SEPARATE_BELOW`) against the label
line nearest the image centre at the bottom row. ``right_row_fraction`` counts the
images whose detected central row lies, on average over the image rows where the labelled
lines are drawn apart, within a quarter of the local row spacing of the labelled one (the
spacing measured to the neighbouring labelled line in the same image row).
"""

from __future__ import annotations

import statistics
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.croplines.curved_rows import fit_curved_rows_rgb
from agrivision.errors import AgrivisionError, DataFormatError
from agrivision.experiments.common import check_output, write_results
from agrivision.geometry.lines import Line2D, fit_line_lstsq
from agrivision.io.masks import read_image, write_image

#: Label pixels are white lines in a JPEG: on above this grey level (CRDLD's SOURCE.md).
LABEL_ON_LEVEL = 127
#: The drawn lines meet near the vanishing point; below this fraction of the image height from
#: the top they are apart, so each connected component there is one line.
LABEL_SEPARATE_BELOW = 0.45
#: A component spanning fewer image rows than this fraction of the height is no row line.
MIN_LINE_SPAN = 0.1
#: The comb detector's periods suit CRBD-sized images: larger photos are shrunk to this width.
DETECTION_WIDTH_PX = 256
#: No mean-shift refinement (stage 3 of curved_rows): at 256 px only about two rows are in
#: view, too few for its per-image-row comb fit (right row 91 % without it, 62 % with it).
REFINE_ROWS = False
#: The right row is found when the detected central row's mean distance to the labelled one
#: (in local row spacings, over the image rows below LABEL_SEPARATE_BELOW) is below this.
RIGHT_ROW_TOLERANCE = 0.25
WORST_SHOWN = 4


def pairs(data: Path) -> list[tuple[Path, Path]]:
    """``(image, label)`` pairs of CRDLD's test set (``CRDLDv2/Test Dataset/{image,label}``;
    ``data`` may also be that folder itself), matched on the file name, in numeric order."""
    for base in (data / "CRDLDv2" / "Test Dataset", data):
        if (base / "image").is_dir() and (base / "label").is_dir():
            break
    else:
        raise DataFormatError(f"{data}: expected CRDLD layout (CRDLDv2/Test Dataset/image and label)")
    labels = {p.name: p for p in (base / "label").glob("*.jpg")}
    images = [p for p in (base / "image").glob("*.jpg") if p.name in labels]
    images.sort(key=lambda p: (len(p.stem), p.stem))  # 5.jpg before 10.jpg
    return [(p, labels[p.name]) for p in images]


def label_lines(label: NDArray[np.uint8]) -> list[Line2D]:
    """The labelled row lines of an ``(H, W)`` (or RGB) label image, in ``(u, v)`` pixels,
    each a total-least-squares fit to one line's pixels below :data:`LABEL_SEPARATE_BELOW`."""
    grey = label if label.ndim == 2 else label[..., 0]
    h = grey.shape[0]
    on = (grey > LABEL_ON_LEVEL).astype(np.uint8)
    on[: int(LABEL_SEPARATE_BELOW * h)] = 0
    n, components = cv2.connectedComponents(on)
    lines = []
    for i in range(1, n):
        v, u = np.nonzero(components == i)
        if v.max() - v.min() >= MIN_LINE_SPAN * h:
            lines.append(fit_line_lstsq(np.column_stack([u, v])))
    return lines


def central_line(lines: list[Line2D], height: int, width: int) -> Line2D:
    """The line whose column at the bottom image row is nearest the image centre column."""
    return min(lines, key=lambda line: abs(float(line.x_at(height - 1)) - (width - 1) / 2))


def row_spacing_px(lines: list[Line2D], central: Line2D, v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(V,)`` distances (px) in image rows ``v`` from ``central`` to its nearest neighbour in
    ``lines`` (NaN where it has none)."""
    u0 = central.x_at(v)
    gaps = [np.abs(line.x_at(v) - u0) for line in lines if line is not central]
    return np.min(gaps, axis=0) if gaps else np.full(v.shape, np.nan)


@dataclass(frozen=True)
class CentralRowError:
    """Detected minus labelled central row.

    Attributes:
        offset_px: column difference at the bottom image row (px, + = detected to the right).
        angle_deg: image angle difference (deg, + = the detected line turned clockwise on screen).
        mean_error_spacings: mean column distance over the scored image rows, each in units of
            that row's labelled row spacing (NaN without a neighbouring labelled line).
    """

    offset_px: float
    angle_deg: float
    mean_error_spacings: float


def central_row_error(detected: Line2D, truth: Line2D, spacing_px: NDArray[np.float64],
                      v: NDArray[np.float64]) -> CentralRowError:
    """Compare two image lines over image rows ``v`` (the last is the bottom row), with the
    labelled row spacing ``spacing_px`` ``(V,)`` in those rows."""
    distance = np.abs(detected.x_at(v) - truth.x_at(v))
    offset = float(detected.x_at(v[-1])) - float(truth.x_at(v[-1]))
    turn = (detected.angle - truth.angle + np.pi / 2) % np.pi - np.pi / 2
    return CentralRowError(offset_px=offset, angle_deg=float(np.degrees(turn)),
                           mean_error_spacings=float(np.mean(distance / spacing_px)))


def detect_central_row(rgb: NDArray[np.uint8], v_from: float | None = None) -> Line2D | None:
    """The detected row nearest the image centre at the bottom row (None: no rows found) of an
    ``(H, W, 3)`` uint8 photo: the straight least-squares line through its columns at the image
    rows from ``v_from`` (default ``LABEL_SEPARATE_BELOW * H``) to the bottom row."""
    model = fit_curved_rows_rgb(rgb, max_width_px=DETECTION_WIDTH_PX, refine=REFINE_ROWS)
    if model is None:
        return None
    h, w = rgb.shape[:2]
    # The labels are straight lines fitted below LABEL_SEPARATE_BELOW: compare like with like.
    top = LABEL_SEPARATE_BELOW * h if v_from is None else float(v_from)
    return model.line(model.central_index(h, w), v_from=top, v_to=h - 1.0)


#: Colours (RGB) of :func:`draw_rows`: labelled lines yellow, the detected central row magenta.
LABEL_COLOUR = (255, 255, 0)
DETECTED_COLOUR = (255, 0, 255)
LINE_THICKNESS_PX = 2


def draw_rows(rgb: NDArray[np.uint8], truth: list[Line2D], detected: Line2D | None) -> NDArray[np.uint8]:
    """A copy of the ``(H, W, 3)`` photo with the labelled lines (yellow) and the detected
    central row (magenta) drawn from ``LABEL_SEPARATE_BELOW * H`` to the bottom row."""
    out = np.ascontiguousarray(rgb.copy())
    h = rgb.shape[0]
    top = int(LABEL_SEPARATE_BELOW * h)
    drawn = [(line, LABEL_COLOUR) for line in truth] + ([(detected, DETECTED_COLOUR)] if detected else [])
    for line, colour in drawn:
        ends = [(round(float(line.x_at(v))), v) for v in (top, h - 1)]
        cv2.line(out, ends[0], ends[1], colour, LINE_THICKNESS_PX)
    return out


def read_pair(image_path: Path, label_path: Path) -> tuple[NDArray[np.uint8], list[Line2D]]:
    """The ``(H, W, 3)`` uint8 photo and its labelled row lines (:func:`label_lines`).

    Raises:
        AgrivisionError: an unreadable photo or label, or a pair that cannot be scored (label of
            another size, no labelled line); the message is the reason :func:`run` lists the
            image under ``skipped`` with.
    """
    rgb, label = read_image(image_path), read_image(label_path)
    h, w = rgb.shape[:2]
    if rgb.ndim != 3:
        raise DataFormatError("not an RGB photo")
    if label.shape[:2] != (h, w):
        raise DataFormatError(f"label {label.shape[1]}x{label.shape[0]}, image {w}x{h}")
    truth = label_lines(label)
    if not truth:
        raise DataFormatError("no labelled line")
    return rgb, truth


def score_central_row(detected: Line2D | None, truth: list[Line2D], height: int,
                      width: int) -> dict[str, float | bool]:
    """One image's scores of a detected central row (None: nothing detected) against the
    labelled ``truth`` lines of an ``height x width`` image: ``detected``, ``spacing_px`` (the
    labelled row spacing at the bottom row), with a detection ``offset_px``, ``angle_deg`` and
    ``mean_error_spacings`` (:func:`central_row_error` over the image rows below
    :data:`LABEL_SEPARATE_BELOW`), and ``right_row`` (mean error below
    :data:`RIGHT_ROW_TOLERANCE`)."""
    central = central_line(truth, height, width)
    v = np.arange(int(LABEL_SEPARATE_BELOW * height), height, dtype=np.float64)
    spacing = row_spacing_px(truth, central, v)
    scores: dict[str, float | bool] = {"detected": detected is not None, "spacing_px": float(spacing[-1])}
    if detected is not None:
        err = central_row_error(detected, central, spacing, v)
        scores.update(offset_px=err.offset_px, angle_deg=err.angle_deg,
                      mean_error_spacings=err.mean_error_spacings)
    # No detection, or no neighbouring labelled line to measure the spacing (NaN): not found.
    scores["right_row"] = bool(scores.get("mean_error_spacings", np.nan) < RIGHT_ROW_TOLERANCE)
    return scores


def summarise_central_rows(per_image: dict[str, dict[str, float | bool]]) -> dict[str, float | int]:
    """Summary of :func:`score_central_row` scores (stem -> scores, at least one): ``n_images``,
    ``n_without_detection``, ``right_row_fraction`` (over all images), medians and means of
    ``|offset_px|`` and ``|angle_deg|`` (over the detections; NaN without any) and
    ``spacing_px_median``."""
    found = [m for m in per_image.values() if m["detected"]]
    offsets = [abs(float(m["offset_px"])) for m in found]
    angles = [abs(float(m["angle_deg"])) for m in found]
    spacings = [float(m["spacing_px"]) for m in per_image.values() if np.isfinite(float(m["spacing_px"]))]
    return {
        "n_images": len(per_image),
        "n_without_detection": len(per_image) - len(found),
        "right_row_fraction": sum(bool(m["right_row"]) for m in per_image.values()) / len(per_image),
        "offset_px_median": _median(offsets),
        "offset_px_mean": _mean(offsets),
        "angle_deg_median": _median(angles),
        "angle_deg_mean": _mean(angles),
        "spacing_px_median": _median(spacings),
    }


def worst_images(per_image: dict[str, dict[str, float | bool]], n: int = WORST_SHOWN) -> list[str]:
    """The ``n`` stems with the largest ``mean_error_spacings``, worst first (no detection or no
    measurable error counts as worst)."""

    def badness(stem: str) -> float:
        error = float(per_image[stem].get("mean_error_spacings", np.nan))
        return error if np.isfinite(error) else float("inf")  # NaN would make the sort undefined

    return sorted(per_image, key=badness, reverse=True)[:n]


def run(data_dir: str | Path, out: str | Path, limit: int | None = None) -> Iterator[str]:
    """Score the central row of every CRDLD test image in ``data_dir``; yields progress lines;
    writes metrics.json, the resolved config and overlays of the worst images (labelled lines
    yellow, detected central row magenta). Images whose label holds no line are skipped and
    listed."""
    out = check_output(Path(out))
    items = pairs(Path(data_dir))[:limit]
    if not items:
        raise AgrivisionError(f"{data_dir}: no CRDLD image with a label found")
    per_image: dict[str, dict[str, float | bool]] = {}
    skipped: dict[str, str] = {}
    shown: dict[str, tuple[NDArray[np.uint8], list[Line2D], Line2D | None]] = {}
    for image_path, label_path in items:
        try:  # the batch rule: an unreadable photo or label is skipped and listed
            rgb, truth = read_pair(image_path, label_path)
        except AgrivisionError as problem:
            skipped[image_path.name] = " ".join(str(problem).split())
            continue
        h, w = rgb.shape[:2]
        detected = detect_central_row(rgb)
        per_image[image_path.stem] = score_central_row(detected, truth, h, w)
        shown[image_path.stem] = (rgb, truth, detected)
    if not per_image:
        raise AgrivisionError(f"{data_dir}: no CRDLD image could be scored ({len(skipped)} skipped)")
    metrics: dict[str, object] = {**summarise_central_rows(per_image), "per_image": per_image,
                                  "skipped": skipped}
    for stem in worst_images(per_image):
        write_image(out / f"worst_{stem}.png", draw_rows(*shown[stem]))
    write_results(out, metrics, AgrivisionConfig(), experiment="crdld")
    for name, why in skipped.items():
        yield f"skipped {name}: {why}"
    yield (f"central row found in {metrics['right_row_fraction']:.0%} of {len(per_image)} images; "
           f"|offset| median {metrics['offset_px_median']:.1f} px, |angle| median "
           f"{metrics['angle_deg_median']:.2f} deg; wrote {out / 'metrics.json'}")


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def _mean(values: list[float]) -> float:
    return statistics.mean(values) if values else float("nan")
