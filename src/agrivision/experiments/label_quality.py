"""Seed 1 Table I: quality of automatic labels against ground truth, with and without GNSS.

Straight-and-centred and slalom drives along a simulated strawberry row (realistic RTK noise:
1.5 cm horizontal, 0.3 deg heading; survey noise 1.5 cm) are labelled by projecting the
field model with the GNSS pose and, as the paper's ablation, assuming perfect alignment.
Truth is the rendered class mask under seed 1's manual-label rule (3 middle crop rows,
2 middle lanes, within the model extent) on the footprint truth (the ground surface under
the plants, like the paper's straight-edged hand-drawn labels) and, as ``*_visible``, on the
rendered classes with every leaf. A third drive on rolling terrain shows what the base roll
and pitch (IMU relative to the surveyed ground) change — the paper's first failure case.
Beyond the paper: ``with_gnss_smoothed`` smooths the RTK track over 2 s before projecting;
``with_gnss_fused`` fuses fixes, heading and wheel odometry by a Kalman filter and a
Rauch-Tung-Striebel smoother (:mod:`agrivision.sources.pose_fusion`), and
``with_gnss_fused_rows`` also fits the local row on the survey points of the rows beside it
(``field_model.fit_neighbour_rows``); on ``hills``, ``*_terrain`` lays the model on the ground
interpolated from the survey's heights (``field_model.ground = "survey"``). Each variant also reports
the error of the label pose relative to the row (``lateral_mae_m``, ``yaw_mae_deg``).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from agrivision.config import AgrivisionConfig
from agrivision.errors import ConfigError
from agrivision.evaluation.segmentation import confusion_matrix, frequency_weighted_iou, mean_iou
from agrivision.experiments.common import (
    check_output,
    episode_truth,
    experiment_config,
    simulate,
    write_results,
)
from agrivision.geometry.transforms import wrap_angle
from agrivision.io import episode as layout
from agrivision.io.episode import TruthPoses
from agrivision.io.masks import overlay, write_image
from agrivision.io.rowmap import read_rowmap
from agrivision.rowfollow.fieldmodel import FieldModel
from agrivision.rowfollow.labelling import Attitude, FrameLabel, LabelRunner
from agrivision.sim.episode import EpisodeSpec

#: Frames per drive: quick runs / paper-sized runs (seed 1 tests on 46 frames).
QUICK_FRAMES, FULL_FRAMES = 12, 60
#: Drives of Table I (name -> simulator preset), plus the terrain case.
DRIVES = {"straight": "strawberry-straight", "slalom": "strawberry-slalom"}
TERRAIN_DRIVE = ("hills", "strawberry-hills")
#: Our extension: local linear smoothing of the GNSS track over this window (s).
SMOOTHING_WINDOW_S = 2.0
#: Our extension (``*_rows``): survey rows on each side joining the local row fit.
NEIGHBOUR_ROWS = 1


def field_model(config: AgrivisionConfig) -> FieldModel:
    fm = config.field_model
    return FieldModel(fm.lane_spacing_m, fm.crop_width_m, fm.extent_m, fm.crop_rows, fm.lanes)


def _score(labels: list[FrameLabel], reference: list[np.ndarray], visible: list[np.ndarray]
           ) -> dict[str, float]:
    """mIoU / fwIoU against the footprint truth (the paper's hand-drawn analogue) and, as
    ``*_visible``, against the rendered classes with every leaf outline."""
    conf = sum(confusion_matrix(reference[lab.index], lab.mask) for lab in labels)
    conf_vis = sum(confusion_matrix(visible[lab.index], lab.mask) for lab in labels)
    return {"miou": mean_iou(conf), "fw_iou": frequency_weighted_iou(conf),
            "miou_visible": mean_iou(conf_vis), "fw_iou_visible": frequency_weighted_iou(conf_vis),
            "frames": len(labels)}


def _pose_error(labels: list[FrameLabel], truth: TruthPoses) -> dict[str, float]:
    """Mean absolute error of the pose the labels were projected with, relative to the row
    (``lateral_mae_m``, ``yaw_mae_deg``: lateral offset and heading deviation against the true
    ones, the GNSS pose's error and the surveyed row's together; without GNSS the labels
    assume (0, 0), scored the same way), and of the GNSS base pose alone against the true pose
    (``gnss_*``; NaN without GNSS)."""
    index = np.array([lab.index for lab in labels])
    offset = np.array([lab.lateral_offset_m for lab in labels])
    deviation = np.array([lab.heading_deviation_rad for lab in labels])
    lateral = np.abs(offset - truth.lateral_offset_m[index])
    yaw = np.abs(wrap_angle(deviation - truth.heading_deviation_rad[index]))
    # The GNSS pose alone against the true base pose: its error across and along the true heading.
    true_yaw = truth.rpy[index, 2]
    error = np.array([lab.base_xy for lab in labels]) - truth.positions[index, :2]
    across = np.abs(-np.sin(true_yaw) * error[:, 0] + np.cos(true_yaw) * error[:, 1])
    base_yaw = np.abs(wrap_angle(np.array([lab.base_yaw for lab in labels]) - true_yaw))
    return {"lateral_mae_m": float(lateral.mean()), "yaw_mae_deg": float(np.degrees(yaw.mean())),
            "gnss_lateral_mae_m": float(across.mean()), "gnss_yaw_mae_deg": float(np.degrees(base_yaw.mean()))}


def run(out: str | Path, quick: bool = False, seed: int = 0, drives: tuple[str, ...] | None = None
        ) -> Iterator[str]:
    """Run the experiment into ``out``; yields progress lines; writes metrics.json + figures.

    ``drives`` narrows the run to some of ``straight``, ``slalom``, ``hills`` (the demo); the
    default is all of them."""
    out = check_output(Path(out))
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    config = experiment_config(quick)
    frames = QUICK_FRAMES if quick else FULL_FRAMES
    model = field_model(config)
    metrics: dict[str, Any] = {}
    every_drive = [*DRIVES.items(), TERRAIN_DRIVE]
    if drives is not None and not set(drives) <= {name for name, _ in every_drive}:
        raise ConfigError(f"drives: expected some of {[name for name, _ in every_drive]}, got {list(drives)}")
    for name, preset in every_drive:
        if drives is not None and name not in drives:
            continue
        folder = simulate(out, name, EpisodeSpec(preset=preset, frames=frames, seed=seed), config)
        truth = episode_truth(folder, config, model)
        rowmap = read_rowmap(folder / layout.ROWMAP_FILE)
        smoothed = config.model_copy(update={"gnss": config.gnss.model_copy(
            update={"smoothing_window_s": SMOOTHING_WINDOW_S})})
        fused = config.model_copy(update={"gnss": config.gnss.model_copy(update={"fusion": "rts"})})
        fused_rows = fused.model_copy(update={"field_model": config.field_model.model_copy(
            update={"fit_neighbour_rows": NEIGHBOUR_ROWS})})
        # variant -> (config, use GNSS, attitude source)
        variants: dict[str, tuple[AgrivisionConfig, bool, Attitude]] = {
            "with_gnss": (config, True, "none"), "without_gnss": (config, False, "none"),
            "with_gnss_smoothed": (smoothed, True, "none"), "with_gnss_fused": (fused, True, "none"),
            "with_gnss_fused_rows": (fused_rows, True, "none")}
        if name == TERRAIN_DRIVE[0]:
            variants["with_gnss_imu"] = (config, True, "imu")
            variants["with_gnss_smoothed_imu"] = (smoothed, True, "imu")
            variants["with_gnss_fused_imu"] = (fused, True, "imu")
            variants["with_gnss_fused_rows_imu"] = (fused_rows, True, "imu")
            terrain = fused_rows.model_copy(update={"field_model": fused_rows.field_model.model_copy(
                update={"ground": "survey"})})
            variants["with_gnss_fused_rows_terrain"] = (terrain, True, "none")
            variants["with_gnss_fused_rows_terrain_imu"] = (terrain, True, "imu")
        metrics[name] = {}
        for variant, (cfg, use_gnss, attitude) in variants.items():
            runner = LabelRunner(cfg, rowmap, use_gnss=use_gnss, attitude=attitude)
            source = runner.source(folder)
            labels = list(runner.run(source))
            metrics[name][variant] = {**_score(labels, truth.reference, truth.visible),
                                      **_pose_error(labels, truth.poses),
                                      "skipped": len(runner.skipped) + len(source.skipped)}
            k = len(labels) // 2
            write_image(out / f"{name}_{variant}_frame{labels[k].index:03d}.png",
                        np.concatenate([overlay(labels[k].image, labels[k].mask),
                                        overlay(labels[k].image, truth.reference[labels[k].index])], 1))
            m = metrics[name][variant]
            yield (f"{name} {variant}: mIoU {m['miou']:.3f} (vs visible leaves {m['miou_visible']:.3f}) "
                   f"over {len(labels)} frames; label pose error {100 * m['lateral_mae_m']:.2f} cm, "
                   f"{m['yaw_mae_deg']:.2f} deg (GNSS pose {100 * m['gnss_lateral_mae_m']:.2f} cm, "
                   f"{m['gnss_yaw_mae_deg']:.2f} deg)")
    metrics["frames_per_drive"] = frames
    metrics["image_size"] = f"{config.camera.width_px}x{config.camera.height_px}"
    write_results(out, metrics, config, experiment="label_quality")
    yield f"wrote {out / 'metrics.json'}"
