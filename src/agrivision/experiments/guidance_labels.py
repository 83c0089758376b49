"""Seed 1 Table III rows that need no CNN: heading deviation and lateral offset estimated
from ground-truth masks and from automatic labels (Sec. III-C), against the true pose.

A slalom drive along a simulated strawberry row; truth masks follow seed 1's manual-label
rule on the footprint truth (``gt_masks``) and on the visible leaf outlines
(``gt_masks_visible``); automatic labels use the GNSS pose. Writes metrics.json and a
Fig. 7-style plot.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agrivision.errors import AgrivisionError, ConfigError
from agrivision.experiments.common import (
    check_output,
    episode_truth,
    experiment_config,
    simulate,
    write_results,
)
from agrivision.experiments.label_quality import field_model
from agrivision.io import episode as layout
from agrivision.io.rowmap import read_rowmap
from agrivision.rowfollow.guidance import GuidanceEstimate, GuidanceEstimator
from agrivision.rowfollow.labelling import LabelRunner
from agrivision.sim.episode import EpisodeSpec, default_camera, default_mount

QUICK_FRAMES, FULL_FRAMES = 12, 60
PRESET = "strawberry-slalom"


def errors(estimates: list[GuidanceEstimate], true_offset: NDArray[np.float64],
           true_heading: NDArray[np.float64]) -> dict[str, float]:
    """Yaw and lateral MAE over the frames with an estimate, and how many had none."""
    ok = np.array([e.ok for e in estimates])
    yaw = np.array([e.heading_deviation_rad for e in estimates])
    off = np.array([e.lateral_offset_m for e in estimates])
    if not ok.any():
        return {"yaw_mae_deg": float("nan"), "lateral_mae_m": float("nan"), "frames": int(ok.size),
                "no_estimate": int(ok.size)}
    return {
        "yaw_mae_deg": float(np.degrees(np.mean(np.abs(yaw[ok] - true_heading[ok])))),
        "lateral_mae_m": float(np.mean(np.abs(off[ok] - true_offset[ok]))),
        "frames": int(ok.size), "no_estimate": int((~ok).sum()),
    }


def plot_traces(path: Path, times: NDArray[np.float64], truth: tuple[NDArray, NDArray],
                traces: dict[str, list[GuidanceEstimate]]) -> None:
    """Fig. 7 of seed 1: yaw deviation (top) and lateral offset (bottom) against the truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_yaw, ax_off) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax_yaw.plot(times, np.degrees(truth[1]), "k-", lw=2, label="truth (simulator)")
    ax_off.plot(times, 100 * truth[0], "k-", lw=2)
    for (name, est), colour in zip(traces.items(), ("tab:green", "tab:red", "tab:blue"), strict=False):
        ax_yaw.plot(times, np.degrees([e.heading_deviation_rad for e in est]), ".-", color=colour, label=name)
        ax_off.plot(times, 100 * np.array([e.lateral_offset_m for e in est]), ".-", color=colour)
    ax_yaw.set_ylabel("yaw deviation (deg)")
    ax_off.set_ylabel("lateral offset (cm)")
    ax_off.set_xlabel("time (s)")
    ax_yaw.legend(loc="best", fontsize=8)
    ax_yaw.grid(alpha=0.3)
    ax_off.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(out: str | Path, quick: bool = False, seed: int = 0) -> Iterator[str]:
    """Run the experiment into ``out``; yields progress lines."""
    out = check_output(Path(out))
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    config = experiment_config(quick)
    frames = QUICK_FRAMES if quick else FULL_FRAMES
    model = field_model(config)
    folder = simulate(out, "slalom", EpisodeSpec(preset=PRESET, frames=frames, seed=seed), config)
    truth = episode_truth(folder, config, model)
    labels = LabelRunner(config, read_rowmap(folder / layout.ROWMAP_FILE)).label(folder)
    if len(labels) != len(truth.reference):
        raise AgrivisionError(f"{len(truth.reference) - len(labels)} frames of the simulated drive "
                              "could not be labelled")
    estimator = GuidanceEstimator(default_camera(config), default_mount(config))
    traces = {"ground-truth masks": [estimator.estimate(m) for m in truth.reference],
              "automatic labels": [estimator.estimate(lab.mask) for lab in labels]}
    visible = [estimator.estimate(m) for m in truth.visible]
    true_off, true_yaw = truth.poses.lateral_offset_m, truth.poses.heading_deviation_rad
    label_off = np.array([lab.lateral_offset_m for lab in labels])
    label_yaw = np.array([lab.heading_deviation_rad for lab in labels])
    metrics: dict[str, Any] = {
        "gt_masks": errors(traces["ground-truth masks"], true_off, true_yaw),
        # The same rule on the rendered classes, every leaf outline included.
        "gt_masks_visible": errors(visible, true_off, true_yaw),
        "auto_labels": errors(traces["automatic labels"], true_off, true_yaw),
        "label_pose": {  # the GNSS pose the labels were projected with, against the truth
            "yaw_mae_deg": float(np.degrees(np.mean(np.abs(label_yaw - true_yaw)))),
            "lateral_mae_m": float(np.mean(np.abs(label_off - true_off))),
        },
        "frames": frames, "image_size": f"{config.camera.width_px}x{config.camera.height_px}",
    }
    times = (truth.poses.stamp_ns - truth.poses.stamp_ns[0]) / 1e9
    plot_traces(out / "fig7_traces.png", times, (true_off, true_yaw), traces)
    write_results(out, metrics, config, experiment="guidance_labels")
    for name in ("gt_masks", "gt_masks_visible", "auto_labels"):
        m = metrics[name]
        yield f"{name}: yaw MAE {m['yaw_mae_deg']:.3f} deg, lateral MAE {100 * m['lateral_mae_m']:.2f} cm"
    yield f"wrote {out / 'metrics.json'} and {out / 'fig7_traces.png'}"
