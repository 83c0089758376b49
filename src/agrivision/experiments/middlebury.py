"""SGBM on a real plant: the Middlebury 2006 "Aloe" pair against its structured-light disparity.

Seed 3 measures stalk widths through OpenCV's SGBM disparity; no real stalk stereo pair with
ground truth is at hand, so the disparity step is measured on Middlebury's aloe (thick,
rounded leaves). Scores over the pixels with known truth: density (the share SGBM matched),
and, where both exist, the median and mean absolute error and the share of errors above 1
and 2 px (Middlebury's "bad" rates), at full and half size. The search range is the
truth's largest disparity rounded up to a multiple of 16 (SGBM needs one; a robot would set
it from its nearest working distance).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.errors import DataFormatError
from agrivision.experiments.common import check_output, write_results
from agrivision.io.masks import read_image, write_image
from agrivision.stalks.stereo import disparity_sgbm, disparity_window

#: Image scales scored: full size and half size (1/scale of the full-size pixels per side).
SCALES = (1, 2)
#: Errors shown white in the error image (px).
ERROR_WHITE_PX = 4.0


def read_aloe(folder: Path, scale: int = 1) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32]]:
    """Left (view1), right (view5) RGB and the left-view truth disparity (px, NaN = unknown),
    shrunk by ``scale`` (images area-averaged, truth nearest-neighbour and divided by ``scale``)."""
    paths = [folder / name for name in ("view1.png", "view5.png", "disp1.png")]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        raise DataFormatError(f"{folder}: expected Middlebury view1.png, view5.png and disp1.png "
                              f"(missing {', '.join(missing)})")
    left, right = read_image(paths[0]), read_image(paths[1])
    truth = read_image(paths[2]).astype(np.float32)
    if truth.ndim == 3:
        truth = truth[..., 0]
    if not (left.shape == right.shape and left.shape[:2] == truth.shape):
        raise DataFormatError(f"{folder}: view1 {left.shape}, view5 {right.shape} and disp1 {truth.shape} "
                              "differ in size")
    truth[truth == 0] = np.nan  # 0 = unknown (occlusions)
    if scale > 1:
        size = (left.shape[1] // scale, left.shape[0] // scale)
        left = cv2.resize(left, size, interpolation=cv2.INTER_AREA).astype(np.uint8)
        right = cv2.resize(right, size, interpolation=cv2.INTER_AREA).astype(np.uint8)
        truth = (cv2.resize(truth, size, interpolation=cv2.INTER_NEAREST) / scale).astype(np.float32)
    return left, right, truth


def score_disparity(disparity: NDArray[np.float32], truth: NDArray[np.float32]) -> dict[str, float]:
    """Density and errors of ``disparity`` against ``truth`` (both px, NaN = none), over the
    pixels where the truth is known."""
    known = np.isfinite(truth)
    both = known & np.isfinite(disparity)
    if not both.any():
        raise DataFormatError("disparity: no pixel has both a match and a known truth")
    error = np.abs(disparity[both] - truth[both])
    return {"density": float(both.sum() / known.sum()),
            "median_abs_error_px": float(np.median(error)), "mean_abs_error_px": float(error.mean()),
            "bad_1px": float((error > 1.0).mean()), "bad_2px": float((error > 2.0).mean())}


def run(data_dir: str | Path, out: str | Path) -> Iterator[str]:
    """Score SGBM on the Aloe pair in ``data_dir`` (the ``middlebury_aloe`` folder or the Aloe
    folder itself) at full and half size; writes metrics.json, the config and error images."""
    out = check_output(Path(out))
    data = Path(data_dir)
    folder = data / "images" / "Aloe" if (data / "images" / "Aloe").is_dir() else data
    metrics: dict[str, object] = {}
    config = AgrivisionConfig()
    for scale in SCALES:
        left, right, truth = read_aloe(folder, scale)
        if not np.isfinite(truth).any():
            raise DataFormatError(f"{folder / 'disp1.png'}: no known disparity (all 0)")
        stereo = disparity_window(0.0, float(np.nanmax(truth)), config.stereo)
        disparity = disparity_sgbm(left, right, stereo)
        scores = score_disparity(disparity, truth)
        name = "full" if scale == 1 else f"1_{scale}"
        metrics[name] = {**scores, "width_px": left.shape[1], "height_px": left.shape[0],
                         "num_disparities": stereo.num_disparities}
        error = np.abs(disparity - truth)
        grey = np.clip(np.nan_to_num(error, nan=0.0) / ERROR_WHITE_PX * 255, 0, 255).astype(np.uint8)
        image = np.dstack([grey] * 3)
        image[~np.isfinite(disparity) & np.isfinite(truth)] = (255, 0, 0)  # truth, but no match
        write_image(out / f"error_{name}.png", image)
        yield (f"{name} ({left.shape[1]}x{left.shape[0]}): density {scores['density']:.1%}, median |error| "
               f"{scores['median_abs_error_px']:.3f} px, bad-2 {scores['bad_2px']:.1%}")
    write_results(out, metrics, config, experiment="middlebury")
    yield f"wrote {out / 'metrics.json'}"
