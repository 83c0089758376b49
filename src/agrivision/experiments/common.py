"""Shared pieces of the paper-table experiments: simulated episodes, truth masks, outputs.

Experiments build their data with the simulator, run a pipeline through the same readers a
real drive uses, score against exact truth and write ``metrics.json``, the resolved config
and figures into one folder.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig, CameraConfig, write_resolved_config
from agrivision.errors import ConfigError
from agrivision.geometry import SE3, ground_lookup
from agrivision.io import episode as layout
from agrivision.io.atomic import write_text_atomic
from agrivision.io.episode import TruthPoses, read_truth_poses
from agrivision.io.masks import read_mask_png
from agrivision.rowfollow.fieldmodel import FieldModel
from agrivision.rowfollow.labels import reference_mask
from agrivision.sim.episode import EpisodeSpec, simulate_episode

#: Image size of ``--quick`` runs (a quarter of the paper's 640x480 pixels).
QUICK_SIZE = (320, 240)


def experiment_config(quick: bool) -> AgrivisionConfig:
    """Seed 1's setup; quick runs use 320x240 images."""
    if not quick:
        return AgrivisionConfig()
    w, h = QUICK_SIZE
    return AgrivisionConfig(camera=CameraConfig(width_px=w, height_px=h))


#: When each experiment folder was checked (:func:`check_output`, the first step of every
#: experiment): :func:`write_results`, the last, records the run time from it.
_STARTED: dict[Path, float] = {}


def check_output(out: Path) -> Path:
    """The experiment folder: created; a path that exists and is no folder is an error. Starts
    the experiment's clock (``run_seconds`` in its metrics.json)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: experiment output exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    _STARTED[out.resolve()] = time.perf_counter()
    return out


def simulate(out: Path, name: str, spec: EpisodeSpec, config: AgrivisionConfig) -> Path:
    """Simulate ``spec`` into ``out/episodes/name`` (replacing an earlier run) and return it."""
    folder = out / "episodes" / name
    simulate_episode(spec, folder, config, overwrite=True)
    return folder


@dataclass
class EpisodeTruth:
    """Per-frame truth of an episode, as the experiments use it.

    Attributes:
        poses: true base poses and row offsets.
        reference: seed 1's manual-label rule on the *footprint* truth (the ground surface
            under plants): straight-edged rows and lanes, like the paper's hand-drawn labels
            ("the simplified ground truth does not capture the detailed curves around the
            plants", Sec. V).
        visible: the same rule on the rendered classes, every leaf outline included.
    """

    poses: TruthPoses
    reference: list[NDArray[np.uint8]]
    visible: list[NDArray[np.uint8]]


def along_row_distance(camera: Any, mount: Any, base: SE3, row_direction_yaw: float,
                       lateral_offset_m: float) -> NDArray[np.float64]:
    """Distance (m) ahead of the robot's foot on the row centre line, along the row, of the
    ground-plane point each pixel looks at (NaN at or above the horizon).

    This fixes the image region of seed 1's "within the extent" rule the way the label model
    sees it (ground under the robot), so plants are judged by where they appear, not by the
    3-D position of their leaves."""
    roll, pitch, yaw = base.rpy
    lut = ground_lookup(camera, mount, roll, pitch)
    c, s = math.cos(yaw), math.sin(yaw)
    world = np.stack([c * lut.xy[..., 0] - s * lut.xy[..., 1],
                      s * lut.xy[..., 0] + c * lut.xy[..., 1]], axis=-1) + base.translation[:2]
    direction = np.array([math.cos(row_direction_yaw), math.sin(row_direction_yaw)])
    left = np.array([-direction[1], direction[0]])
    foot = base.translation[:2] - lateral_offset_m * left
    return (world - foot) @ direction


def episode_truth(folder: Path, config: AgrivisionConfig, model: FieldModel) -> EpisodeTruth:
    """True classes and seed 1's reference masks (3 middle rows / 2 lanes within the extent)."""
    from agrivision.sim.episode import default_camera, default_mount

    poses = read_truth_poses(folder)
    camera, mount = default_camera(config), default_mount(config)
    refs: list[NDArray[np.uint8]] = []
    visible: list[NDArray[np.uint8]] = []
    for k in range(len(poses.frame)):
        base = SE3.from_quat(poses.positions[k], poses.quats_xyzw[k])
        row_yaw = float(poses.rpy[k, 2] - poses.heading_deviation_rad[k])
        along = along_row_distance(camera, mount, base, row_yaw, float(poses.lateral_offset_m[k]))
        for target, (cls_kind, strip_kind) in ((refs, (layout.FOOTPRINT_CLASS_DIR, layout.FOOTPRINT_STRIP_DIR)),
                                               (visible, (layout.CLASS_DIR, layout.STRIP_DIR))):
            cls = read_mask_png(layout.truth_mask_path(folder, cls_kind, k))
            strip = read_mask_png(layout.truth_mask_path(folder, strip_kind, k)).astype(np.int16) - 1
            target.append(reference_mask(cls, strip, int(poses.row[k]), along, model))
    return EpisodeTruth(poses, refs, visible)


def write_results(out: Path, metrics: dict[str, Any], config: AgrivisionConfig, experiment: str) -> Path:
    """Write ``metrics.json`` (flat dotted keys such as ``straight.with_gnss.miou``, sorted,
    NaN as null; ``experiment``: the experiment's module name, which ``agrivision report``
    files it under; ``run_seconds``: the time since :func:`check_output` made ``out``) and
    ``config.yaml`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    write_resolved_config(out, config)
    path = out / "metrics.json"
    flat = {**flatten(metrics), "experiment": experiment}
    started = _STARTED.pop(out.resolve(), None)
    if started is not None:
        flat["run_seconds"] = time.perf_counter() - started
    write_text_atomic(path, json.dumps(_jsonable(flat), indent=2, sort_keys=True) + "\n")
    return path


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float | np.floating):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def flatten(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (the dotted keys the issues name)."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out
