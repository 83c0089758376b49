"""RGB-D odometry and SLAM on real frames against their reference poses.

* **slambook** (5 Kinect frames, ``pose.txt``): each consecutive pair goes through
  :func:`agrivision.mapping.odometry.rgbd_odometry` (feature PnP, and with Open3D's dense
  refinement); the estimated motion is compared with the motion of the reference
  camera-to-world poses, whose own consistency is 2-7 cm (SOURCE.md). Intrinsics are the ones
  slambook's ``joinMap.cpp`` hard-codes.
* **TUM fr1_rpy** (100 frames, motion-capture poses) and **7-Scenes redkitchen** (300 frames,
  KinectFusion poses), with a datasets folder: the sequence goes through
  :class:`agrivision.mapping.slam.RgbdSlam` (feature odometry + pose graph, seed 2's RTAB-Map
  role) and, as the baseline in the same run, through Open3D's own ``compute_rgbd_odometry``
  chained frame to frame (:func:`agrivision.mapping.slam.open3d_chained_odometry`); both are
  scored by ATE (after a rigid alignment) and RPE against the reference poses. TUM's
  freiburg1 colour images are distorted (k1 = 0.26): colour and the depth registered to it
  are undistorted with TUM's published coefficients (depth by nearest neighbour), so both
  methods see ideal pinhole images. Where the depth is registered to the colour image (TUM, not
  7-Scenes) the PnP pose is also fitted to the source frame's 3-D points
  (``OdometryConfig.depth_residuals``). Reference poses are associated by the nearest stamp within
  0.02 s (TUM's rule); 7-Scenes' pose files are per frame. Mapping speed: every frame's depth
  points, placed by the reference pose, integrated into a 0.2 m :class:`LabelVoxelMap`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig, OdometryConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.evaluation.trajectory import ate_rmse, path_length, relative_pose_error
from agrivision.experiments.common import check_output, write_results
from agrivision.geometry import SE3, PinholeCamera, quat_to_matrix
from agrivision.io.masks import read_depth_png, read_image
from agrivision.io.sync import Trajectory
from agrivision.io.trajectories import read_slambook_poses, read_tum, write_tum
from agrivision.mapping.odometry import rgbd_odometry
from agrivision.mapping.slam import RgbdSlam, open3d_chained_odometry
from agrivision.mapping.voxels import LabelVoxelMap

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


#: TUM's published freiburg1 intrinsics (SOURCE.md; no calibration file in the dataset), with
#: the colour camera's plumb-bob distortion; depth PNGs hold 5000 counts per metre.
TUM_FR1_CAMERA = PinholeCamera(fx=517.3, fy=516.5, cx=318.6, cy=255.3, width=640, height=480,
                               distortion=(0.2624, -0.9531, -0.0054, 0.0026, 1.1633))
TUM_DEPTH_SCALE_M = 1.0 / 5000.0
#: The camera of the undistorted TUM images (same K, no distortion).
TUM_FR1_PINHOLE = PinholeCamera(fx=517.3, fy=516.5, cx=318.6, cy=255.3, width=640, height=480)
#: TUM's association rule: a reference pose within this of the frame's stamp (s).
TUM_MAX_STAMP_GAP_S = 0.02
#: 7-Scenes records at about 30 Hz and has no stamps: frame k gets k / 30 s.
SEVENSCENES_FRAME_NS = 1_000_000_000 // 30
#: Dataset folders (under the datasets root) of the sequences, in the order they run.
SEQUENCES = ("tum_fr1_rpy", "sevenscenes_redkitchen")
#: Voxel edge of the mapping-speed measurement (seed 2: 0.2 m).
MAPPING_VOXEL_M = 0.2


@dataclass(frozen=True)
class RgbdSequence:
    """A real RGB-D sequence: its frames' files and stamps, reference poses, and camera.

    Attributes:
        name: the dataset folder's name.
        camera: the camera of the images :meth:`load` returns (undistorted pinhole).
        rgb_paths, depth_paths: per frame.
        stamps_ns: per frame (ns).
        reference: per frame, the reference ``T_world_camera`` (None: no pose near its stamp).
        depth_scale_m: metres per depth count.
        raw_camera: the camera of the files (with distortion, where :meth:`load` removes it).
        registered: whether the depth is registered to the colour image (TUM: yes, by the
            Kinect driver; 7-Scenes: no, SOURCE.md), i.e. whether the depth under a colour
            keypoint belongs to it: then the odometry also fits the source frame's 3-D points
            (``OdometryConfig.depth_residuals``).
    """

    name: str
    camera: PinholeCamera
    rgb_paths: list[Path]
    depth_paths: list[Path]
    stamps_ns: list[int]
    reference: list[SE3 | None]
    depth_scale_m: float
    raw_camera: PinholeCamera
    registered: bool

    def __len__(self) -> int:
        return len(self.rgb_paths)

    def load(self, k: int) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """Frame ``k``: ``(H, W, 3)`` RGB and ``(H, W)`` depth (m, NaN = none), undistorted."""
        rgb = read_image(self.rgb_paths[k])
        depth = read_depth_png(self.depth_paths[k], self.depth_scale_m)
        # 7-Scenes marks missing depth with 65535 as well as 0.
        depth[depth >= 65535 * self.depth_scale_m] = np.nan
        self.raw_camera.check_image(rgb, str(self.rgb_paths[k]))
        self.raw_camera.check_image(depth, str(self.depth_paths[k]))
        if self.raw_camera.has_distortion:
            map_u, map_v = _undistort_maps(self.raw_camera)
            rgb = np.asarray(cv2.remap(rgb, map_u, map_v, cv2.INTER_LINEAR), dtype=np.uint8)
            depth = np.asarray(cv2.remap(depth, map_u, map_v, cv2.INTER_NEAREST, borderValue=float("nan")),
                               dtype=np.float32)
        return rgb, depth.astype(np.float32)


_MAPS: dict[PinholeCamera, tuple[NDArray[np.float32], NDArray[np.float32]]] = {}


def _undistort_maps(camera: PinholeCamera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    if camera not in _MAPS:
        map_u, map_v = cv2.initUndistortRectifyMap(camera.K, camera.dist_coeffs, None, camera.K, camera.size,
                                                   cv2.CV_32FC1)
        _MAPS[camera] = (np.asarray(map_u, dtype=np.float32), np.asarray(map_v, dtype=np.float32))
    return _MAPS[camera]


def tum_sequence(folder: Path, frames: int | None = None) -> RgbdSequence:
    """The TUM RGB-D sequence in ``folder`` (``rgbd_assoc.txt``, ``groundtruth.txt``): the
    associated pairs whose image files are there, first ``frames`` of them (None: all)."""
    assoc = folder / "rgbd_assoc.txt"
    if not assoc.is_file():
        raise DataFormatError(f"{folder}: expected TUM's rgbd_assoc.txt, groundtruth.txt, rgb/ and depth/")
    rgb_paths, depth_paths, stamps = [], [], []
    for number, line in enumerate(assoc.read_text(encoding="utf-8").splitlines(), start=1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        if len(tokens) != 4:
            raise DataFormatError(f"{assoc}: line {number}: expected 't_rgb rgb/<stamp>.png t_depth "
                                  f"depth/<stamp>.png', got {len(tokens)} columns")
        if not ((folder / tokens[1]).is_file() and (folder / tokens[3]).is_file()):
            continue  # the subset holds the first pairs only
        rgb_paths.append(folder / tokens[1])
        depth_paths.append(folder / tokens[3])
        stamps.append(round(float(tokens[0]) * 1e9))
        if frames is not None and len(rgb_paths) == frames:
            break
    if not rgb_paths:
        raise DataFormatError(f"{assoc}: none of the listed image pairs is in {folder}")
    truth = read_tum(folder / "groundtruth.txt")
    return RgbdSequence(folder.name, TUM_FR1_PINHOLE, rgb_paths, depth_paths, stamps,
                        nearest_poses(truth, stamps, TUM_MAX_STAMP_GAP_S), TUM_DEPTH_SCALE_M, TUM_FR1_CAMERA,
                        registered=True)


def nearest_poses(truth: Trajectory, stamps_ns: list[int], max_gap_s: float) -> list[SE3 | None]:
    """Per stamp, the pose of ``truth`` with the nearest stamp, or None farther than ``max_gap_s``."""
    times = truth.times_ns
    out: list[SE3 | None] = []
    for stamp in stamps_ns:
        i = int(np.clip(np.searchsorted(times, stamp), 1, len(times) - 1))
        j = i - 1 if abs(times[i - 1] - stamp) <= abs(times[i] - stamp) else i
        out.append(truth.pose(j) if abs(int(times[j]) - stamp) <= max_gap_s * 1e9 else None)
    return out


def sevenscenes_sequence(folder: Path, frames: int | None = None) -> RgbdSequence:
    """The 7-Scenes sequence in ``folder`` (``frame-NNNNNN.{color.jpg,depth.png,pose.txt}``,
    ``camera-intrinsics.txt``), first ``frames`` frames (None: all)."""
    intrinsics = folder / "camera-intrinsics.txt"
    if not intrinsics.is_file():
        raise DataFormatError(f"{folder}: expected 7-Scenes' camera-intrinsics.txt and frame-NNNNNN files")
    try:
        k = np.loadtxt(intrinsics)
    except ValueError as err:
        raise DataFormatError(f"{intrinsics}: expected a 3 x 3 matrix of numbers") from err
    if k.shape != (3, 3):
        raise DataFormatError(f"{intrinsics}: expected a 3 x 3 matrix, got shape {k.shape}")
    camera = PinholeCamera.from_matrix(k, 640, 480)
    rgb_paths, depth_paths = [], []
    reference: list[SE3 | None] = []
    n = 0
    while (folder / f"frame-{n:06d}.color.jpg").is_file() and (frames is None or n < frames):
        stem = folder / f"frame-{n:06d}"
        pose_path = stem.with_suffix(".pose.txt")
        try:
            matrix = np.loadtxt(pose_path)
        except (OSError, ValueError) as err:
            raise DataFormatError(f"{pose_path}: expected a 4 x 4 camera-to-world matrix") from err
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            raise DataFormatError(f"{pose_path}: expected a 4 x 4 camera-to-world matrix of finite numbers")
        # KinectFusion's rotations are orthonormal to about 2e-4 only: take the nearest rotation.
        u, _, vt = np.linalg.svd(matrix[:3, :3])
        if np.linalg.det(u @ vt) < 0:
            raise DataFormatError(f"{pose_path}: expected a rotation, got a reflection")
        reference.append(SE3(u @ vt, matrix[:3, 3]))
        rgb_paths.append(stem.with_suffix(".color.jpg"))
        depth_paths.append(stem.with_suffix(".depth.png"))
        n += 1
    if not rgb_paths:
        raise DataFormatError(f"{folder}: no frame-000000.color.jpg")
    return RgbdSequence(folder.name, camera, rgb_paths, depth_paths,
                        [i * SEVENSCENES_FRAME_NS for i in range(n)], reference, 1e-3, camera,
                        registered=False)


def load_sequence(folder: Path, frames: int | None = None) -> RgbdSequence:
    """A TUM or 7-Scenes sequence, told apart by its files."""
    if (folder / "rgbd_assoc.txt").is_file():
        return tum_sequence(folder, frames)
    return sevenscenes_sequence(folder, frames)


def score_sequence(sequence: RgbdSequence, config: AgrivisionConfig
                   ) -> tuple[dict[str, object], dict[str, list[SE3]]]:
    """Our SLAM and Open3D's chained odometry on ``sequence`` against its reference poses, and
    the mapping speed; returns the metrics and the trajectories (``ours``, ``ours_odometry``,
    ``open3d``, ``reference`` on the frames with a reference pose)."""
    n = len(sequence)
    odometry = config.odometry.model_copy(update={"depth_residuals": sequence.registered})
    slam = RgbdSlam(config.slam, odometry)
    ours_s = 0.0
    for k in range(n):
        rgb, depth = sequence.load(k)
        start = time.perf_counter()
        slam.add(rgb, depth, sequence.camera, sequence.stamps_ns[k])
        ours_s += time.perf_counter() - start
    start = time.perf_counter()
    ours = slam.finish()
    ours_s += time.perf_counter() - start
    front = slam.odometry_poses()

    load_s = 0.0

    def frames() -> Iterator[tuple[NDArray[np.uint8], NDArray[np.float32]]]:
        nonlocal load_s
        for k in range(n):
            t0 = time.perf_counter()
            frame = sequence.load(k)
            load_s += time.perf_counter() - t0
            yield frame

    start = time.perf_counter()
    baseline, failed = open3d_chained_odometry(frames(), sequence.camera)
    open3d_s = time.perf_counter() - start - load_s

    keep = [k for k in range(n) if sequence.reference[k] is not None]
    ref = [r for r in sequence.reference if r is not None]
    ref_xyz = np.array([r.translation for r in ref])
    tracks = {"ours": [ours[k] for k in keep], "ours_odometry": [front[k] for k in keep],
              "open3d": [baseline[k] for k in keep], "reference": ref}
    metrics: dict[str, object] = {
        "frames": n, "frames_with_reference": len(keep), "depth_residuals": sequence.registered,
        "posed": int(sum(slam.tracked())), "lost": slam.lost,
        "keyframes": slam.keyframes, "loop_closures": slam.loop_closures, "open3d_failed": failed,
        "reference_path_length_m": path_length(ref_xyz),
        "seconds_per_frame": ours_s / n, "open3d_seconds_per_frame": open3d_s / n,
    }
    for prefix, track in (("", tracks["ours"]), ("odometry_", tracks["ours_odometry"]),
                          ("open3d_", tracks["open3d"])):
        xyz = np.array([p.translation for p in track])
        metrics[f"{prefix}ate_rmse_m"] = ate_rmse(xyz, ref_xyz)
        if len(ref) > 1:
            metrics[f"{prefix}rpe_translation_m"], metrics[f"{prefix}rpe_rotation_deg"] = \
                relative_pose_error(track, ref)
    metrics["mapping"] = mapping_speed(sequence)
    return metrics, tracks


def mapping_speed(sequence: RgbdSequence) -> dict[str, float | int]:
    """Every frame's depth points placed by its reference pose into a 0.2 m voxel map (one
    class, labels 0): points, voxels, seconds (back-projection, transform and integration,
    not file reading) and points per second."""
    voxel_map = LabelVoxelMap(MAPPING_VOXEL_M, ("occupied",))
    points, seconds = 0, 0.0
    for k, pose in enumerate(sequence.reference):
        if pose is None:
            continue
        _, depth = sequence.load(k)
        start = time.perf_counter()
        xyz = sequence.camera.depth_to_points(depth).reshape(-1, 3)
        xyz = pose.apply(xyz[np.isfinite(xyz[:, 2])])
        voxel_map.integrate(xyz, labels=np.zeros(len(xyz), np.int64))
        seconds += time.perf_counter() - start
        points += len(xyz)
    return {"points": points, "voxels": len(voxel_map), "seconds": seconds,
            "points_per_second": points / seconds if seconds > 0 else float("nan")}


def _write_tracks(folder: Path, sequence: RgbdSequence, tracks: dict[str, list[SE3]]) -> None:
    """TUM files of the trajectories (stamps of the frames with a reference pose)."""
    folder.mkdir(parents=True, exist_ok=True)
    stamps = [s for s, r in zip(sequence.stamps_ns, sequence.reference, strict=True) if r is not None]
    for name, track in tracks.items():
        write_tum(folder / f"{sequence.name}_{name}.txt", Trajectory.from_stamps_ns(
            stamps, np.array([p.translation for p in track]), np.array([p.quat for p in track])))


def run(data_dir: str | Path, out: str | Path, datasets_dir: str | Path | None = None,
        frames: int | None = None) -> Iterator[str]:
    """Score every consecutive pair of the slambook frames in ``data_dir`` (the
    ``slambook_rgbd`` folder or its ``ch5/joinMap``) and, with ``datasets_dir`` (the shared
    datasets root), SLAM and Open3D's odometry on the TUM fr1_rpy and 7-Scenes redkitchen
    sequences there (first ``frames`` frames of each; None: all); writes metrics.json, the
    config and the trajectories (TUM text, ``trajectories/``)."""
    if frames is not None and frames < 2:
        raise ConfigError(f"frames: expected at least 2 frames, got {frames}")
    out = check_output(Path(out))
    data = Path(data_dir)
    folder = data / "ch5" / "joinMap" if (data / "ch5" / "joinMap").is_dir() else data
    if not (folder / "pose.txt").is_file():
        raise DataFormatError(f"{data}: expected slambook's pose.txt, color/ and depth/ (ch5/joinMap)")
    poses = load_poses(folder)
    config = AgrivisionConfig()
    images = [load_frame(folder, k) for k in range(len(poses))]
    metrics: dict[str, object] = {"pairs": len(poses) - 1}
    for name, odo in (("pnp", config.odometry),
                      ("pnp_dense", OdometryConfig(**{**config.odometry.model_dump(), "refine": True}))):
        per_pair: dict[str, dict[str, float | int | bool]] = {}
        for k in range(len(poses) - 1):
            (rgb_t, d_t), (rgb_s, d_s) = images[k], images[k + 1]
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
    if datasets_dir is not None:
        for name in SEQUENCES:
            seq_folder = Path(datasets_dir) / name
            if not seq_folder.is_dir():
                yield f"{name}: skipped ({seq_folder} not found)"
                continue
            sequence = load_sequence(seq_folder, frames)
            scores, tracks = score_sequence(sequence, config)
            metrics[name] = scores
            _write_tracks(out / "trajectories", sequence, tracks)
            mapping = scores["mapping"]
            assert isinstance(mapping, dict)
            yield (f"{name}: {scores['frames']} frames ({scores['lost']} lost, {scores['loop_closures']} loop "
                   f"closures): ATE {_cm(scores['ate_rmse_m'])} "
                   f"(front end {_cm(scores['odometry_ate_rmse_m'])}), "
                   f"Open3D chained {_cm(scores['open3d_ate_rmse_m'])}; "
                   f"{scores['seconds_per_frame']:.3f} s/frame vs {scores['open3d_seconds_per_frame']:.3f}; "
                   f"mapping {mapping['points_per_second'] / 1e6:.2f} M points/s")
    write_results(out, metrics, config, experiment="rgbd_odometry")
    yield f"wrote {out / 'metrics.json'}"


def _cm(value: object) -> str:
    return f"{float(value) * 100:.1f} cm" if isinstance(value, float | int) else "n/a"
