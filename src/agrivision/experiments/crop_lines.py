"""Halmetschlager et al. Table 1: crop-line detection rates of RANSAC and the cascaded particle filter.

Simulated drives along carrot (dense, elongated rows), onion and radish (separated plants)
and unstructured rows, all with weeds and dead plants lying near the ground, 10 % gaps, and a
missing row in the unstructured field. Each frame's NIR image and depth go through the
vegetation pipeline (NIRD, and NIR alone for comparison), then RANSAC and the particle filter
(predicted with the recorded wheel odometry). A parameter counts as detected when it is within
the tolerance of the truth: |d theta| < 2 deg, |d r| < 5 cm, |d d| < 10 % of the spacing.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from agrivision.config import (
    AgrivisionConfig,
    CameraConfig,
    MountConfig,
    ParticleFilterConfig,
    RansacConfig,
    VegetationConfig,
)
from agrivision.croplines.runner import LINE_METHODS, CropLineRunner
from agrivision.errors import ConfigError
from agrivision.evaluation.detection import D_TOL_FRACTION, R_TOL_M, THETA_TOL_DEG, detection_rates, line_hits
from agrivision.experiments.common import check_output, simulate, write_results
from agrivision.io.episode import read_truth_poses
from agrivision.sim.episode import EpisodeSpec, default_camera
from agrivision.sim.presets import get_preset

CROPS = ("carrot", "onion", "radish", "unstructured")
SEGMENTATIONS = ("nird", "nir")
#: Frames per crop: quick / full. Halmetschlager et al. ran ten repeated runs per dataset; we run one drive.
QUICK_FRAMES, FULL_FRAMES = 12, 60
QUICK_PIXEL_STRIDE = 1
#: Halmetschlager et al.'s camera setup (ours where the paper is silent): 0.8 m high, 45 deg down, wide lens.
SEED4_MOUNT = MountConfig(height_m=0.8, tilt_down_deg=45.0, lateral_m=0.0, forward_m=0.0)
SEED4_FOV_DEG = 60.0
PAPER_TABLE1 = {"ransac": {"carrot": 94.4, "unstructured": 75.5, "separated": 62.9},
                "pf": {"carrot": 97.7, "unstructured": 80.5, "separated": 95.6}}
PAPER_TIMINGS_MS = {"segmentation": 15.0, "ransac": 83.0, "pf": 145.0}


def experiment_config(quick: bool) -> AgrivisionConfig:
    w, h = (320, 240) if quick else (640, 480)
    return AgrivisionConfig(camera=CameraConfig(width_px=w, height_px=h, vertical_fov_deg=SEED4_FOV_DEG),
                            mount=SEED4_MOUNT)


def _truth(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """True line of the followed row per frame in the base ground frame (the rows' convention
    of :class:`~agrivision.croplines.particle.PatternEstimate`): r = -offset, theta = pi/2 - dev."""
    poses = read_truth_poses(folder)
    return -poses.lateral_offset_m, math.pi / 2 - poses.heading_deviation_rad


def run(out: str | Path, quick: bool = False, seed: int = 0, crops: tuple[str, ...] = CROPS,
        frames: int | None = None, spacing_prior: bool = True) -> Iterator[str]:
    """Run Table 1 into ``out``; yields progress lines; writes metrics.json.

    ``crops`` and ``frames`` narrow the run (tests); the defaults are the full table. With
    ``spacing_prior`` the filter ``pf`` gets each field's nominal row spacing (what its row map or
    drill says) as ``particle_filter.spacing_prior_m``; ``pf-paper`` never does.
    """
    out = check_output(Path(out))
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    config = experiment_config(quick)
    frames = frames or (QUICK_FRAMES if quick else FULL_FRAMES)
    camera = default_camera(config)
    pf_config = ParticleFilterConfig(seed=seed)
    ransac_config = RansacConfig()  # merge_r_tol_m: the particle filter's eps_max_m (config.py)
    rates: dict[str, Any] = {}
    rates_nir: dict[str, Any] = {}
    timings: dict[str, list[float]] = {"segmentation": [], **{m: [] for m in LINE_METHODS}, "total_pf": []}
    for crop in crops:
        folder = simulate(out, crop, EpisodeSpec(preset=crop, frames=frames, seed=seed), config)
        d_true = get_preset(crop).field.lane_spacing_m
        r_true, theta_true = _truth(folder)
        crop_pf = pf_config.model_copy(update={"spacing_prior_m": d_true if spacing_prior else None})
        for method in SEGMENTATIONS:
            # Both columns re-project onto the depth image's ground plane: only the pixel values
            # differ (NIR x height vs NIR), as in the paper's comparison.
            # --quick renders 320x240, already a quarter of the pixels: it segments every one.
            stride = QUICK_PIXEL_STRIDE if quick else VegetationConfig().pixel_stride
            vegetation = VegetationConfig(method=method, seed=seed, ground="depth", pixel_stride=stride)
            cfg = config.model_copy(update={"vegetation": vegetation,
                                            "ransac": ransac_config, "particle_filter": crop_pf})
            runner = CropLineRunner(cfg, methods=LINE_METHODS)
            hits: dict[str, list[dict[str, bool]]] = {m: [] for m in LINE_METHODS}
            source = runner.source(folder, camera)
            for result in runner.run(source):
                if method == "nird":
                    timings["segmentation"].append(result.segmentation.timings_ms["total"])
                    for m in LINE_METHODS:
                        timings[m].append(result.lines[m].ms)
                    # The whole chain of 'pf': its ms already hold the frame's RANSAC bundle.
                    timings["total_pf"].append(result.segmentation.timings_ms["total"] + result.lines["pf"].ms)
                truth = (float(r_true[result.index]), float(theta_true[result.index]), d_true)
                for name, est in result.lines.items():
                    hits[name].append(line_hits(est.r, est.theta, est.d, *truth))
            # A frame the source or the runner could not use counts as missed by both methods.
            missed = len(source.skipped) + len(runner.skipped)
            for name in hits:
                hits[name] += [dict.fromkeys(("r", "theta", "d", "all"), False)] * missed
            target = rates if method == "nird" else rates_nir
            target[crop] = {name: detection_rates(h) for name, h in hits.items()}
            yield (f"{crop} {method}: RANSAC all {target[crop]['ransac']['all']:.0f} %, "
                   f"PF all {target[crop]['pf']['all']:.0f} % (the paper's PF "
                   f"{target[crop]['pf-paper']['all']:.0f} %) over {frames} frames")
    metrics = {
        "detection_rate": rates, "detection_rate_nir": rates_nir,
        "timing_ms": {k: statistics.median(v) for k, v in timings.items()},
        "paper": {"table1_percent": PAPER_TABLE1, "timing_ms": PAPER_TIMINGS_MS},
        "tolerance": {"theta_deg": THETA_TOL_DEG, "r_m": R_TOL_M, "d_fraction": D_TOL_FRACTION},
        "frames_per_crop": frames, "image_size": f"{camera.width}x{camera.height}",
        "spacing_prior": spacing_prior,
    }
    write_results(out, metrics, config, experiment="crop_lines")
    yield f"wrote {out / 'metrics.json'}"


__all__ = ["run", "CROPS"]
