"""Layout of a recorded (or simulated) drive folder, and readers for its ground truth.

An episode folder holds what a robot records plus, for simulated drives, exact truth::

    EPISODE/
      bag/                      rosbag2 (mcap): images, camera_info, GNSS, heading, odometry
      rowmap.geojson            surveyed crop-row centre lines (GeoJSON, WGS84)
      scene.yaml                simulation parameters (field, light, sensor, drive, origin)
      config.yaml               resolved agrivision configuration
      ground_truth/
        poses.csv               true base pose per frame (field frame and WGS84) + row truth
        class/NNNNNN.png        uint8 class ids (0 background, 1 crop, 2 lane)
        instance/NNNNNN.png     uint16 plant / weed instance ids (0 = none)
        strip/NNNNNN.png        uint8 strip index + 1 (0 = none; 2i+1 = crop row i, 2i+2 =
                                lane between rows i and i+1)
        footprint_class/        class and strip of the bare ground surface each pixel looks
        footprint_strip/        at (plants, lane cover and weeds removed): where the rows
                                and lanes are, like hand-drawn straight-edged row labels
      preview.png               contact sheet (optional)

Readers here know nothing of the simulator: a real drive with hand-made truth can use the
same layout.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from agrivision.errors import DataFormatError

BAG_DIR = "bag"
ROWMAP_FILE = "rowmap.geojson"
SCENE_FILE = "scene.yaml"
TRUTH_DIR = "ground_truth"
POSES_FILE = "poses.csv"
CLASS_DIR = "class"
INSTANCE_DIR = "instance"
STRIP_DIR = "strip"
FOOTPRINT_CLASS_DIR = "footprint_class"
FOOTPRINT_STRIP_DIR = "footprint_strip"
MASK_KINDS = (CLASS_DIR, INSTANCE_DIR, STRIP_DIR, FOOTPRINT_CLASS_DIR, FOOTPRINT_STRIP_DIR)
PREVIEW_FILE = "preview.png"
CONFIG_FILE = "config.yaml"
#: Everything an episode folder holds (what ``sim field --overwrite`` may replace).
EPISODE_ENTRIES = (BAG_DIR, ROWMAP_FILE, SCENE_FILE, CONFIG_FILE, TRUTH_DIR, PREVIEW_FILE)

#: Columns of ``ground_truth/poses.csv``: frame index, image header stamp (ns), base pose in the
#: field frame (m, rad, quaternion x y z w), base origin in WGS84 (deg, m), followed row,
#: lateral offset (m, > 0 left of the row centre line) and heading deviation (rad, > 0 CCW).
POSE_COLUMNS = ("frame", "stamp_ns", "x", "y", "z", "roll", "pitch", "yaw", "qx", "qy", "qz",
                "qw", "lat", "lon", "alt", "row", "lateral_offset_m", "heading_deviation_rad")


def frame_name(index: int) -> str:
    """File stem of frame ``index`` (zero-padded, sorts in time order)."""
    return f"{index:06d}"


@dataclass(frozen=True)
class TruthPoses:
    """``ground_truth/poses.csv`` as arrays (one entry per frame)."""

    frame: NDArray[np.int64]
    stamp_ns: NDArray[np.int64]
    positions: NDArray[np.float64]
    rpy: NDArray[np.float64]
    quats_xyzw: NDArray[np.float64]
    geodetic: NDArray[np.float64]
    row: NDArray[np.int64]
    lateral_offset_m: NDArray[np.float64]
    heading_deviation_rad: NDArray[np.float64]


def read_truth_poses(path: str | os.PathLike[str]) -> TruthPoses:
    """Read ``poses.csv`` (or the episode folder holding it).

    Raises:
        DataFormatError: missing file, wrong header or non-numeric values (naming the line).
    """
    p = Path(path)
    if p.is_dir():
        p = p / TRUTH_DIR / POSES_FILE
    try:
        with open(p, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None or tuple(header) != POSE_COLUMNS:
                raise DataFormatError(f"{p}: expected header {','.join(POSE_COLUMNS)}")
            rows, stamps = [], []
            for line_no, row in enumerate(reader, start=2):
                if len(row) != len(POSE_COLUMNS):
                    raise DataFormatError(f"{p}: line {line_no}: expected {len(POSE_COLUMNS)} values")
                try:
                    rows.append([float(v) for v in row])
                    stamps.append(int(row[1]))  # exact: float64 would lose nanoseconds
                except ValueError as err:
                    raise DataFormatError(f"{p}: line {line_no}: non-numeric value") from err
    except FileNotFoundError as err:
        raise DataFormatError(f"{p}: ground-truth poses not found") from err
    data = np.asarray(rows, dtype=np.float64).reshape(-1, len(POSE_COLUMNS))
    col = {name: data[:, i] for i, name in enumerate(POSE_COLUMNS)}
    return TruthPoses(
        frame=col["frame"].astype(np.int64), stamp_ns=np.asarray(stamps, dtype=np.int64),
        positions=data[:, 2:5], rpy=data[:, 5:8], quats_xyzw=data[:, 8:12], geodetic=data[:, 12:15],
        row=col["row"].astype(np.int64), lateral_offset_m=col["lateral_offset_m"],
        heading_deviation_rad=col["heading_deviation_rad"],
    )


def truth_mask_path(episode: str | os.PathLike[str], kind: str, index: int) -> Path:
    """Path of frame ``index``'s truth mask of ``kind`` (one of :data:`MASK_KINDS`)."""
    if kind not in MASK_KINDS:
        raise DataFormatError(f"truth mask kind: expected one of {', '.join(MASK_KINDS)}, got '{kind}'")
    return Path(episode) / TRUTH_DIR / kind / f"{frame_name(index)}.png"
