"""Seed 1 Table III "predicted masks": heading and lateral offset from the CNN's masks.

The CNN is trained on automatic labels (with GNSS) of one row driven both ways in a slalom
(as for Table II) and segments a slalom along another row; guidance (Sec. III-C) runs on its
output masks with the camera scaled to the output size, against the simulator's truth.
``predicted``: guidance made robust to a CNN's masks (ours: :func:`robust_guidance`);
``predicted_component``: the paper's whole-component active row, for the side-by-side.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from agrivision.config import AgrivisionConfig, GuidanceConfig
from agrivision.errors import ConfigError
from agrivision.experiments.common import check_output, write_results
from agrivision.experiments.guidance_labels import errors, plot_traces
from agrivision.experiments.segmentation import prepare, train_on
from agrivision.learn.train import load_checkpoint, predict
from agrivision.rowfollow.guidance import GuidanceEstimator
from agrivision.sim.episode import default_camera, default_mount

#: Wrong-row check of the robust guidance: a heading this far from the robot's is another row
#: (the test slalom swings +-7 deg).
MAX_HEADING_DEVIATION_DEG = 20.0


def robust_guidance(config: AgrivisionConfig) -> GuidanceConfig:
    """Guidance for a CNN's masks (ours): the active row tracked from the bottom up, and an
    estimate more than half a lane spacing off the row or turned more than
    :data:`MAX_HEADING_DEVIATION_DEG` rejected as another row's."""
    return config.guidance.model_copy(update={
        "active_row": "tracked", "max_lateral_offset_m": config.field_model.lane_spacing_m / 2,
        "max_heading_deviation_deg": MAX_HEADING_DEVIATION_DEG})


def run(out: str | Path, quick: bool = False, seed: int = 0, frames: tuple[int, int] | None = None,
        epochs: int | None = None, model: str | None = None,
        checkpoint: str | Path | None = None) -> Iterator[str]:
    """Run into ``out``; yields progress lines; writes metrics.json and the Fig. 7 traces.

    ``frames``, ``epochs`` and ``model`` as for :func:`agrivision.experiments.segmentation.run`.
    ``checkpoint``: segment with this trained model instead of training one (train it on the
    same drive: a segmentation run with the same ``quick`` and ``seed``); its sizes are used.
    """
    out = check_output(Path(out))
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    torch.manual_seed(seed)
    loaded = None
    if checkpoint is not None:  # before minutes of simulation: a bad file fails at once
        if model is not None or epochs is not None:
            raise ConfigError("guidance-predicted: --model / --epochs train a CNN; they do not "
                              "apply with --checkpoint")
        loaded = load_checkpoint(checkpoint)
    prepared = yield from prepare(out, quick, seed, frames, epochs, model, training=loaded is None)
    if loaded is None:
        net, best_epoch = train_on(prepared, "auto_labels", out / "models" / "auto_labels", seed)
        train_cfg = prepared.train
    else:
        net, meta = loaded
        best_epoch, train_cfg = meta["best_epoch"], meta["config"]
    masks = predict(net, prepared.test_images, input_size=train_cfg.input_size)
    h, w = train_cfg.output_size
    camera, mount = default_camera(prepared.config).scaled(w, h), default_mount(prepared.config)
    component = GuidanceEstimator(camera, mount, prepared.config.guidance)
    robust = GuidanceEstimator(camera, mount, robust_guidance(prepared.config))
    predicted = [robust.estimate(m) for m in masks]
    predicted_component = [component.estimate(m) for m in masks]
    truth = prepared.test_truth.poses
    metrics: dict[str, Any] = {
        "predicted": errors(predicted, truth.lateral_offset_m, truth.heading_deviation_rad),
        "predicted_component": errors(predicted_component, truth.lateral_offset_m, truth.heading_deviation_rad),
        "best_epoch": best_epoch, "model": train_cfg.model,
        "checkpoint": str(checkpoint) if checkpoint is not None else None,
        "mask_size": f"{w}x{h}",
    }
    times = (truth.stamp_ns - truth.stamp_ns[0]) / 1e9
    plot_traces(out / "fig7_traces.png", times, (truth.lateral_offset_m, truth.heading_deviation_rad),
                {"predicted masks": predicted, "predicted masks, whole component": predicted_component})
    write_results(out, metrics, prepared.config.model_copy(update={"train": train_cfg}),
                  experiment="guidance_predicted")
    for key, what in (("predicted", "tracked row, wrong-row check"),
                      ("predicted_component", "whole component")):
        m = metrics[key]
        yield (f"predicted masks ({what}): yaw MAE {m['yaw_mae_deg']:.3f} deg, lateral MAE "
               f"{100 * m['lateral_mae_m']:.2f} cm ({m['no_estimate']} frames without estimate)")
