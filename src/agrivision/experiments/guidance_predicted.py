"""Seed 1 Table III "predicted masks": heading and lateral offset from the CNN's masks.

The CNN is trained on automatic labels (with GNSS) of one row driven both ways in a slalom
(as for Table II) and segments a slalom along another row; guidance (Sec. III-C) runs on its
output masks with the camera scaled to the output size, against the simulator's truth.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from agrivision.errors import ConfigError
from agrivision.experiments.common import check_output, write_results
from agrivision.experiments.guidance_labels import errors, plot_traces
from agrivision.experiments.segmentation import prepare, train_on
from agrivision.learn.train import load_checkpoint, predict
from agrivision.rowfollow.guidance import GuidanceEstimator
from agrivision.sim.episode import default_camera, default_mount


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
    estimator = GuidanceEstimator(default_camera(prepared.config).scaled(w, h),
                                  default_mount(prepared.config), prepared.config.guidance)
    predicted = [estimator.estimate(m) for m in masks]
    truth = prepared.test_truth.poses
    metrics: dict[str, Any] = {
        "predicted": errors(predicted, truth.lateral_offset_m, truth.heading_deviation_rad),
        "best_epoch": best_epoch, "model": train_cfg.model,
        "checkpoint": str(checkpoint) if checkpoint is not None else None,
        "mask_size": f"{w}x{h}",
    }
    times = (truth.stamp_ns - truth.stamp_ns[0]) / 1e9
    plot_traces(out / "fig7_traces.png", times, (truth.lateral_offset_m, truth.heading_deviation_rad),
                {"predicted masks": predicted})
    write_results(out, metrics, prepared.config.model_copy(update={"train": train_cfg}),
                  experiment="guidance_predicted")
    m = metrics["predicted"]
    yield (f"predicted masks: yaw MAE {m['yaw_mae_deg']:.3f} deg, lateral MAE "
           f"{100 * m['lateral_mae_m']:.2f} cm ({m['no_estimate']} frames without estimate)")
