"""RGB-D odometry on real frames: slambook's five Kinect frames against their reference poses.

Each consecutive pair goes through :func:`agrivision.mapping.odometry.rgbd_odometry` (feature
PnP, and with Open3D's dense refinement); the estimated motion is compared with the motion of
the reference camera-to-world poses (``pose.txt``), whose own consistency is 2-7 cm
(SOURCE.md). Intrinsics are the ones slambook's ``joinMap.cpp`` hard-codes.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig, OdometryConfig
from agrivision.errors import DataFormatError
from agrivision.experiments.common import check_output, write_results
from agrivision.geometry import SE3, PinholeCamera, quat_to_matrix
from agrivision.io.masks import read_image
from agrivision.io.trajectories import read_slambook_poses
from agrivision.mapping.odometry import rgbd_odometry

#: slambook joinMap's camera (fx, fy, cx, cy) and depth scale (raw / 1000 = m).
SLAMBOOK_CAMERA = PinholeCamera(fx=518.0, fy=519.0, cx=325.5, cy=253.5, width=640, height=480)
SLAMBOOK_DEPTH_SCALE = 1000.0


def pose_errors(estimate: SE3, reference: SE3) -> tuple[float, float]:
    """Translation (m) and rotation (deg) difference of two relative poses."""
    cos = (np.trace(estimate.rotation.T @ reference.rotation) - 1) / 2
    return (float(np.linalg.norm(estimate.translation - reference.translation)),
            float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))


def load_frame(folder: Path, k: int) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Frame ``k`` (0-based) of a slambook joinMap folder: RGB and depth (m, 0 = none)."""
    depth_path = folder / "depth" / f"{k + 1}.pgm"
    raw = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16:
        raise DataFormatError(f"{depth_path}: expected a 16-bit PGM depth image (mm)")
    return read_image(folder / "color" / f"{k + 1}.png"), (raw.astype(np.float32) / SLAMBOOK_DEPTH_SCALE)


def load_poses(folder: Path) -> list[SE3]:
    """The camera-to-world poses of ``pose.txt`` in a slambook joinMap folder."""
    traj = read_slambook_poses(folder / "pose.txt")
    return [SE3(quat_to_matrix(traj.quats_xyzw[k]), traj.positions[k]) for k in range(len(traj))]


def run(data_dir: str | Path, out: str | Path) -> Iterator[str]:
    """Score every consecutive pair of the slambook frames in ``data_dir`` (the
    ``slambook_rgbd`` folder or its ``ch5/joinMap``); writes metrics.json and the config."""
    out = check_output(Path(out))
    data = Path(data_dir)
    folder = data / "ch5" / "joinMap" if (data / "ch5" / "joinMap").is_dir() else data
    if not (folder / "pose.txt").is_file():
        raise DataFormatError(f"{data}: expected slambook's pose.txt, color/ and depth/ (ch5/joinMap)")
    poses = load_poses(folder)
    config = AgrivisionConfig()
    frames = [load_frame(folder, k) for k in range(len(poses))]
    metrics: dict[str, object] = {"pairs": len(poses) - 1}
    for name, odo in (("pnp", config.odometry),
                      ("pnp_dense", OdometryConfig(**{**config.odometry.model_dump(), "refine": True}))):
        per_pair: dict[str, dict[str, float | int | bool]] = {}
        for k in range(len(poses) - 1):
            (rgb_t, d_t), (rgb_s, d_s) = frames[k], frames[k + 1]
            result = rgbd_odometry(rgb_s, d_s, rgb_t, d_t, SLAMBOOK_CAMERA, odo)
            reference = poses[k].inverse() @ poses[k + 1]
            row: dict[str, float | int | bool] = {"ok": result.ok, "matches": result.matches,
                                                  "inliers": result.inliers,
                                                  "motion_m": float(np.linalg.norm(reference.translation))}
            if result.source_to_target is not None:
                row["translation_error_m"], row["rotation_error_deg"] = pose_errors(result.source_to_target,
                                                                                    reference)
            per_pair[f"{k + 1}-{k + 2}"] = row
        posed = [r for r in per_pair.values() if r["ok"]]
        metrics[name] = {"posed": len(posed), "per_pair": per_pair,
                         "translation_error_m_mean": float(np.mean([r["translation_error_m"] for r in posed]))
                         if posed else float("nan")}
        yield (f"{name}: {len(posed)} of {len(per_pair)} pairs posed; translation error "
               + ", ".join(f"{p} {r['translation_error_m'] * 100:.1f} cm" if r["ok"] else f"{p} lost"
                           for p, r in per_pair.items()))
    write_results(out, metrics, config, experiment="rgbd_odometry")
    yield f"wrote {out / 'metrics.json'}"
