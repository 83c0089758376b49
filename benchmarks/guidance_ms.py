"""Guidance speed: median milliseconds per 176x320 crop-row mask (seed 1 Sec. III-C; goal <= 2 ms).

Synthetic masks of three crop rows and two lanes are built from the ground table of the
autolabel RealSense camera (scaled to the CNN output size) for random lateral offsets
(+-0.2 m) and heading deviations (+-10 deg); ``--noise`` flips that fraction of pixels to
random classes, as a stand-in for CNN speckle. Timed in the same run:

* ``cached``: :class:`GuidanceEstimator` (ground table built once, indexed per frame);
* ``wrapper``: :func:`estimate_guidance` (projects only the midline pixels with
  ``pixel_to_ground`` each frame, no table);
* ``baseline``: a straightforward version — ``pixel_to_ground`` of the whole image per frame,
  ``scipy.ndimage.label``, a Python loop over image rows for the midline, least squares.

    .venv/bin/python benchmarks/guidance_ms.py [--masks 200] [--noise 0.01] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from scipy import ndimage
from timing import cpu_name, median_ms

from agrivision.geometry import (
    GroundLookup,
    Mount,
    PinholeCamera,
    fit_line_lstsq,
    ground_lookup,
    pixel_to_ground,
)
from agrivision.rowfollow.guidance import (
    GuidanceConfig,
    GuidanceEstimator,
    bottom_centre_window,
    estimate_guidance,
    guidance_from_line,
)

CAMERA = PinholeCamera(612.605, 612.605, 324.919, 238.484, 640, 480)  # autolabel RealSense
MOUNT = Mount.tilted(height=0.96, tilt_down=math.radians(22.5))
MASK_W, MASK_H = 320, 176  # seed 1's CNN output
CROP_WIDTH_M, LANE_SPACING_M = 0.6, 1.25
MAX_OFFSET_M, MAX_HEADING_DEG = 0.2, 10.0


def synthetic_mask(lookup: GroundLookup, offset: float, heading: float, noise: float,
                   rng: np.random.Generator) -> np.ndarray:
    normal = np.array([math.sin(heading), math.cos(heading)])
    s = np.where(lookup.valid[..., None], lookup.xy, 0.0) @ normal + offset
    k = np.round(s / LANE_SPACING_M)
    crop = (np.abs(s - k * LANE_SPACING_M) <= CROP_WIDTH_M / 2) & (np.abs(k) <= 1)
    mask = np.where(crop, 1, np.where(np.abs(s) < LANE_SPACING_M - CROP_WIDTH_M / 2, 2, 0)).astype(np.uint8)
    mask[~lookup.valid] = 0
    if noise > 0:
        flip = rng.random(mask.shape) < noise
        mask[flip] = rng.integers(0, 3, int(flip.sum()), dtype=np.uint8)
    return mask


def baseline(mask: np.ndarray, camera: PinholeCamera, mount: Mount, cfg: GuidanceConfig) -> tuple[float, float]:
    """Straightforward guidance: no table, no vectorised midline, plain least squares."""
    points, valid = pixel_to_ground(camera, mount, camera.pixel_grid(), max_range=cfg.max_range_m)
    labels, n = ndimage.label(mask == cfg.crop_class)
    height, width = mask.shape
    rows, cols = bottom_centre_window(height, width, cfg.window_rows_fraction, cfg.window_cols_fraction)
    cover = np.bincount(labels[rows, cols].ravel(), minlength=n + 1)
    cover[0] = 0
    blob = labels == int(np.argmax(cover))
    mid = []
    for v in range(mask.shape[0]):
        us = np.flatnonzero(blob[v])
        if len(us) >= cfg.min_run_px and us[0] > 0 and us[-1] < mask.shape[1] - 1:
            if valid[v, us[0]] and valid[v, us[-1]]:
                mid.append(0.5 * (points[v, us[0], :2] + points[v, us[-1], :2]))
    return guidance_from_line(fit_line_lstsq(np.array(mid)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--masks", type=int, default=200)
    parser.add_argument("--noise", type=float, default=0.01, help="fraction of pixels flipped")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    camera = CAMERA.scaled(MASK_W, MASK_H)
    lookup = ground_lookup(camera, MOUNT)
    cfg = GuidanceConfig()
    offsets = rng.uniform(-MAX_OFFSET_M, MAX_OFFSET_M, args.masks)
    headings = np.radians(rng.uniform(-MAX_HEADING_DEG, MAX_HEADING_DEG, args.masks))
    sets = {"clean": 0.0, "noisy": args.noise}
    estimator = GuidanceEstimator(camera, MOUNT, cfg)
    result: dict[str, object] = {
        "mask": f"{MASK_W}x{MASK_H}", "masks": args.masks, "noise": args.noise,
        "cpu": cpu_name(), "goal_ms": 2.0,
    }
    for name, noise in sets.items():
        masks = [synthetic_mask(lookup, o, h, noise, rng) for o, h in zip(offsets, headings, strict=True)]
        ests = [estimator.estimate(m) for m in masks]
        ok = np.array([e.ok for e in ests])
        err_h = np.degrees(np.abs([e.heading_deviation_rad for e in ests] - headings))
        err_o = np.abs([e.lateral_offset_m for e in ests] - offsets)
        result[name] = {
            "cached_ms": round(median_ms(estimator.estimate, masks), 3),
            "wrapper_ms": round(median_ms(lambda m: estimate_guidance(m, camera, MOUNT, cfg), masks), 3),
            "baseline_ms": round(median_ms(lambda m: baseline(m, camera, MOUNT, cfg), masks), 3),
            "ok_fraction": float(ok.mean()),
            "heading_mae_deg": round(float(np.nanmean(err_h)), 4),
            "lateral_mae_m": round(float(np.nanmean(err_o)), 5),
        }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
