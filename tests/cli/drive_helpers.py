"""A tiny GNSS-labelled drive shared by the CLI tests: an 80x60 camera driving east along
row 2 of a five-row map at 0.5 m/s, 0.1 m left of it, with dual-antenna RTK at 10 Hz."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agrivision.geometry import SE3, LocalENU, PinholeCamera
from agrivision.io.bags import BagWriter
from agrivision.io.rowmap import rowmap_from_arrays, write_rowmap_geojson

T0 = 1_700_000_000_000_000_000
ORIGIN = LocalENU(59.66, 10.78, 95.0)
CAM = PinholeCamera(612.605, 612.605, 324.919, 238.484, 640, 480).scaled(80, 60)


def write_gnss_drive(bag: Path, frames: int) -> Path:
    """``frames`` black images at 6 fps with CameraInfo, GNSS fixes and headings covering them."""
    with BagWriter(bag, format="mcap") as writer:
        for k in range(frames):
            t = T0 + int(k * 1e9 / 6)
            writer.write_camera_info("/camera/color/camera_info", t, CAM)
            writer.write_image("/camera/color/image_raw", t, np.zeros((60, 80, 3), np.uint8))
        for k in range(frames * 10 // 6 + 11):
            ts = k / 10
            lat, lon, alt = ORIGIN.to_geodetic([0.5 * ts, 0.1, 0.0])
            writer.write_navsatfix("/gnss/fix", T0 + int(ts * 1e9), float(lat), float(lon), float(alt))
            writer.write_imu("/gnss/heading", T0 + int(ts * 1e9), SE3.from_rpy(yaw=0.03).quat)
    return bag


def write_row_map(path: Path, length_m: float) -> Path:
    """Five straight rows 1.25 m apart along +x, ``length_m`` long."""
    xs = np.arange(-5.0, length_m, 1.0)
    rows = {i: np.stack([xs, np.full(xs.size, (i - 2) * 1.25), np.zeros(xs.size)], 1) for i in range(5)}
    write_rowmap_geojson(path, rowmap_from_arrays(rows, 0.6, origin=ORIGIN, lane_spacing_m=1.25))
    return path
