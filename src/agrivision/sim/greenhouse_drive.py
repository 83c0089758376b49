"""A recorded greenhouse drive (Matsuzaki et al. 2018): a robot with a Kinect v2-like RGB-D
camera drives a loop through the aisles of :mod:`agrivision.sim.greenhouse` and back to its start;
written as a rosbag2 like a real recording, with exact truth beside it.

Episode folder::

    EPISODE/
      bag/                       rosbag2 (mcap): /camera/color/image_raw (rgb8),
                                 /camera/depth/image_raw (16UC1 mm, 0 = no return, registered to
                                 the colour camera), /camera/color/camera_info, /odom (wheel
                                 odometry, 50 Hz, drifting), /tf_static (base_link -> camera)
      scene.yaml                 spec, seed, camera, mount, curtains, conventions
      ground_truth/
        trajectory.tum           true base_link pose in the map frame per image stamp (TUM)
        class/NNNNNN.png         class id per pixel (0 none, 1 building, 2 tree, 3 pavement)
        voxels.ply               class of every 0.2 m voxel the scene's surface passes through
                                 (majority by area; properties class_id, class)

The drive (:func:`loop_drive`) goes up aisle 0, turns through the far headland into aisle 1,
and so on (a serpentine), and returns along the near headland to its start, so the last frames
see what the first saw. The depth sensor (:class:`KinectV2Depth`) has the Kinect v2's working
range, noise growing with distance and invalid returns at depth edges and at random.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from agrivision.classes import GREENHOUSE_CLASS_IDS, GREENHOUSE_CLASSES
from agrivision.config import TopicsConfig
from agrivision.errors import ConfigError
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.transforms import SE3, Mount
from agrivision.io import episode as layout
from agrivision.io.atomic import write_text_atomic
from agrivision.io.bags import BagWriter
from agrivision.io.masks import write_image, write_mask_png
from agrivision.io.ply import write_ply
from agrivision.io.runs import mark_run
from agrivision.io.sync import Trajectory
from agrivision.io.trajectories import write_tum
from agrivision.sim.episode import prepare_output
from agrivision.sim.greenhouse import Greenhouse, GreenhouseSpec, build_greenhouse, surface_samples
from agrivision.sim.render import Lighting, Renderer, SensorModel

FloatArray = NDArray[np.float64]

#: Time origin of the simulated recordings (2018-01-01, the paper's year).
EPOCH_NS = 1_514_764_800_000_000_000
#: Wheel odometry starts this long before the first image and ends after the last.
ODOM_PAD_S = 1.0
BASE_FRAME, CAMERA_FRAME, ODOM_FRAME, MAP_FRAME = "base_link", "camera_color_optical_frame", "odom", "map"
TRAJECTORY_FILE = "trajectory.tum"
IMAGES_DIR = "images"
VOXEL_TRUTH_FILE = "voxels.ply"
TF_STATIC_TOPIC = "/tf_static"
#: Surface sample spacing (m) for the truth per voxel (about 25 samples per 0.2 m face).
TRUTH_SAMPLE_SPACING_M = 0.04
#: A voxel is on the true surface when the surface passes this close to it (m; the depth noise).
TRUTH_SURFACE_TOLERANCE_M = 0.02
#: Indoor light: a bright diffuse sky through the glass roof and a weak sun (no shadow rays).
INDOOR_LIGHT = Lighting(sun=0.35, ambient=0.75, sun_elevation_deg=60.0, shadows=False)


@dataclass(frozen=True)
class KinectV2Depth:
    """Depth as a Kinect v2 (time of flight) returns it.

    Attributes:
        min_range_m, max_range_m: working range (Microsoft: 0.5-4.5 m); outside it: no return.
        sigma0_m, sigma_per_m2: axial noise ``sigma0 + sigma_per_m2 * z^2`` (about 2 mm at 1 m,
            1.8 cm at 4 m; ours, within the published Kinect v2 error curves).
        dropout: share of pixels without a return at random (dark or specular spots).
        edge_jump_m, edge_dropout: at a depth jump larger than ``edge_jump_m`` to a neighbour the
            pixel has no return with this probability (mixed pixels the driver filters out).
    """

    min_range_m: float = 0.5
    max_range_m: float = 4.5
    sigma0_m: float = 0.0015
    sigma_per_m2: float = 0.001
    dropout: float = 0.01
    edge_jump_m: float = 0.1
    edge_dropout: float = 0.6

    def apply(self, depth: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
        """``(H, W)`` true depth (m, 0 = none) -> measured depth (m, 0 = no return)."""
        z = np.asarray(depth, dtype=np.float64)
        out = z + rng.normal(0.0, 1.0, z.shape) * (self.sigma0_m + self.sigma_per_m2 * z ** 2)
        jump = np.zeros(z.shape, bool)
        dz_u = np.abs(np.diff(z, axis=1)) > self.edge_jump_m
        dz_v = np.abs(np.diff(z, axis=0)) > self.edge_jump_m
        jump[:, 1:] |= dz_u
        jump[:, :-1] |= dz_u
        jump[1:, :] |= dz_v
        jump[:-1, :] |= dz_v
        invalid = ((z < self.min_range_m) | (z > self.max_range_m) | (rng.random(z.shape) < self.dropout)
                   | (jump & (rng.random(z.shape) < self.edge_dropout)))
        return np.where(invalid, 0.0, out).astype(np.float32)


class GreenhouseDriveSpec(BaseModel):
    """Greenhouse, robot, camera and drive of a simulated recording."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    greenhouse: GreenhouseSpec = Field(default_factory=lambda: GreenhouseSpec(
        aisles=2, aisle_overhang=(0.12, 0.35), curtains_per_aisle=2))
    image_size: tuple[int, int] = Field((512, 424), description="(W, H) px (Kinect v2 depth: 512 x 424)")
    hfov_deg: float = Field(70.6, gt=10.0, lt=170.0, description="horizontal field of view (Kinect v2)")
    camera_height_m: float = Field(1.0, gt=0.0, description="camera above the floor (m)")
    camera_forward_m: float = Field(0.25, description="camera ahead of the base origin (m)")
    tilt_down_deg: float = Field(15.0, ge=-30.0, le=80.0, description="camera pitch down (deg)")
    speed_m_s: float = Field(0.4, gt=0.0, description="driving speed (m/s)")
    frame_rate_hz: float = Field(8.0, gt=0.0, description="image rate (Hz)")
    turn_radius_m: float = Field(0.6, gt=0.1, description="radius of the headland corners (m)")
    odometry_rate_hz: float = Field(50.0, gt=0.0, description="wheel odometry rate (Hz)")
    odometry_scale_error: float = Field(0.015, description="wheel odometry distance scale error")
    odometry_yaw_drift_deg_s: float = Field(0.3, description="wheel odometry heading drift (deg/s)")
    rgb_noise_sigma: float = Field(2.0, ge=0.0, description="colour noise (8-bit levels)")
    kinect_dropout: float = Field(0.01, ge=0.0, le=1.0, description="share of random invalid depth pixels")

    def camera(self) -> PinholeCamera:
        return PinholeCamera.from_fov(*self.image_size, math.radians(self.hfov_deg))

    def mount(self) -> Mount:
        return Mount.tilted(height=self.camera_height_m, tilt_down=math.radians(self.tilt_down_deg),
                            forward=self.camera_forward_m)


def loop_drive(spec: GreenhouseSpec, step_m: float, turn_radius_m: float) -> list[tuple[float, float, float]]:
    """``(x, y, yaw)`` of the base every ``step_m`` along the loop of the module docstring.

    The aisles are driven on their centre lines from 0.3 m before the benches to 0.3 m past them;
    neighbouring aisles are joined by half circles in the headland. After an even number of
    aisles the robot returns along the near headland to the start; after an odd number it returns
    along the far headland and down aisle 0 (one aisle: it turns on the spot at both ends).
    Turns on the spot rotate by ``step_m / turn_radius_m`` per sample.
    """
    if not (step_m > 0 and turn_radius_m > 0):
        raise ConfigError(f"step_m {step_m}, turn_radius_m {turn_radius_m}: expected > 0")
    n, r = spec.aisles, turn_radius_m
    x0, x1 = -0.3, spec.length_m + 0.3
    y_last = spec.aisle_y(n - 1)
    # ("line", length, 0) / ("arc", radius, signed angle: > 0 left) / ("spin", radius, angle)
    pieces: list[tuple[str, float, float]] = []
    for aisle in range(n):
        pieces.append(("line", x1 - x0, 0.0))
        if aisle < n - 1:
            pieces.append(("arc", spec.aisle_pitch_m / 2, math.pi if aisle % 2 == 0 else -math.pi))
    if n % 2 == 0:  # at the near end heading -x: left turns towards -y, back to aisle 0
        pieces += [("arc", r, math.pi / 2), ("line", y_last - 2 * r, 0.0), ("arc", r, math.pi / 2)]
    elif n == 1:
        pieces += [("spin", r, math.pi), ("line", x1 - x0, 0.0), ("spin", r, math.pi)]
    else:  # at the far end heading +x: right turns along the far headland, down aisle 0
        pieces += [("arc", r, -math.pi / 2), ("line", y_last - 2 * r, 0.0), ("arc", r, -math.pi / 2),
                   ("line", x1 - x0, 0.0), ("spin", r, math.pi)]
    lengths = [a if kind == "line" else abs(b) * a for kind, a, b in pieces]
    starts = [(x0, 0.0, 0.0)]
    for (kind, a, b), length in zip(pieces, lengths, strict=True):
        starts.append(_advance(*starts[-1], kind, a, b, length))
    edges = np.concatenate([[0.0], np.cumsum(lengths)])
    samples = np.arange(0.0, edges[-1] - 1e-6, step_m)  # the end pose is the start again
    piece = np.clip(np.searchsorted(edges, samples, side="right") - 1, 0, len(pieces) - 1)
    return [_advance(*starts[i], *pieces[i], float(s - edges[i])) for i, s in zip(piece, samples, strict=True)]


def _advance(x: float, y: float, yaw: float, kind: str, a: float, b: float, s: float
             ) -> tuple[float, float, float]:
    """Pose after ``s`` metres along a line, an arc (radius ``a``, signed angle ``b``) or a turn
    on the spot (``s / a`` radians towards the sign of ``b``)."""
    if kind == "line":
        return x + s * math.cos(yaw), y + s * math.sin(yaw), yaw
    turn = math.copysign(s / a, b)
    if kind == "spin":
        return x, y, yaw + turn
    left = math.copysign(1.0, b)
    cx, cy = x - left * a * math.sin(yaw), y + left * a * math.cos(yaw)
    new_yaw = yaw + turn
    return cx + left * a * math.sin(new_yaw), cy - left * a * math.cos(new_yaw), new_yaw


def base_poses(xy_yaw: list[tuple[float, float, float]]) -> list[SE3]:
    """World-from-base poses on the floor (z = 0, no roll / pitch)."""
    return [SE3.from_rpy((x, y, 0.0), yaw=yaw) for x, y, yaw in xy_yaw]


@dataclass(frozen=True)
class GreenhouseSummary:
    """What :func:`simulate_greenhouse` wrote."""

    out_dir: Path
    frames: int
    distance_m: float
    triangles: int
    truth_voxels: int
    render_s_per_frame: float


def truth_voxels(house: Greenhouse, voxel_size_m: float) -> tuple[NDArray[np.int64], NDArray[np.uint8]]:
    """``(K, 3)`` keys ``floor(p / size)`` of the voxels the scene's surface passes within
    :data:`TRUTH_SURFACE_TOLERANCE_M` of, and the ``(K,)`` class id (1 building, 2 tree, 3 pavement)
    that covers most of each by area."""
    points, classes, normals = surface_samples(house.scene, TRUTH_SAMPLE_SPACING_M)
    # Walls and the floor lie on voxel boundaries (x, y, z multiples of 0.2 m): a surface counts
    # in every voxel within TRUTH_SURFACE_TOLERANCE_M of it, as its measured points do.
    offsets = (-TRUTH_SURFACE_TOLERANCE_M, 0.0, TRUTH_SURFACE_TOLERANCE_M)
    points = np.concatenate([points + d * normals for d in offsets])
    classes = np.tile(classes, len(offsets))
    keys = np.floor(points / voxel_size_m).astype(np.int64)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    votes = np.zeros((len(unique), int(classes.max()) + 1), np.int64)
    np.add.at(votes, (inverse.reshape(-1), classes.astype(np.int64)), 1)
    return unique, votes.argmax(axis=1).astype(np.uint8)


def simulate_greenhouse(spec: GreenhouseDriveSpec, out_dir: str | os.PathLike[str], seed: int = 0,
                        overwrite: bool = False, progress: Callable[[int, int], None] | None = None,
                        voxel_size_m: float = 0.2, threads: int = 0,
                        training_images: bool = False) -> GreenhouseSummary:
    """Build the greenhouse of ``spec``, drive the loop and write the episode into ``out_dir``.

    Args:
        spec: greenhouse, camera and drive.
        out_dir: episode folder (created; must be empty unless ``overwrite``).
        seed: random seed (>= 0): the same seed gives the same files.
        overwrite: replace the episode entries of a non-empty ``out_dir`` (other files are kept).
        progress: called as ``progress(done, total)`` after each frame.
        voxel_size_m: edge of the truth voxels (the map's, 0.2 m in the paper).
        threads: ray-casting threads (0 = all cores).
        training_images: also write every colour image as ``images/NNNNNN.png`` (with
            ``ground_truth/class`` a training set for ``agrivision train``).

    Raises:
        ConfigError: a negative seed, or a non-empty ``out_dir`` without ``overwrite``.
    """
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    out = Path(out_dir)
    house = build_greenhouse(spec.greenhouse, seed)
    camera, mount = spec.camera(), spec.mount()
    poses = base_poses(loop_drive(spec.greenhouse, spec.speed_m_s / spec.frame_rate_hz, spec.turn_radius_m))
    frame_t = ODOM_PAD_S + np.arange(len(poses)) / spec.frame_rate_hz
    stamps = EPOCH_NS + np.rint(frame_t * 1e9).astype(np.int64)

    prepare_output(out, overwrite)
    entries = [layout.BAG_DIR, layout.SCENE_FILE, layout.TRUTH_DIR] + ([IMAGES_DIR] if training_images else [])
    mark_run(out, "sim greenhouse", entries, complete=False)
    truth = out / layout.TRUTH_DIR
    keys, classes = truth_voxels(house, voxel_size_m)
    names = np.array(("none", *GREENHOUSE_CLASSES))
    write_ply(truth / VOXEL_TRUTH_FILE, (keys + 0.5) * voxel_size_m,
              {"class_id": classes, "class": np.maximum(classes.astype(np.int16) - 1, -1)})
    write_tum(truth / TRAJECTORY_FILE, _trajectory(poses, stamps, MAP_FRAME))
    _write_scene(out, spec, seed, camera, mount, house, len(poses), voxel_size_m, names)

    renderer = Renderer(house.scene, threads=threads)
    rng = np.random.default_rng([seed, 2])
    sensor = SensorModel(noise_sigma=spec.rgb_noise_sigma)
    kinect = KinectV2Depth(dropout=spec.kinect_dropout)
    topics = TopicsConfig()
    odometry = _wheel_odometry(spec, poses, frame_t, np.random.default_rng([seed, 3]))
    render_s = 0.0
    with BagWriter(out / layout.BAG_DIR, format="mcap") as bag:
        bp = mount.base_from_optical
        bag.write_tf(TF_STATIC_TOPIC, EPOCH_NS, BASE_FRAME, CAMERA_FRAME, bp.translation, bp.quat)
        pending = 0
        for k, (stamp, base) in enumerate(zip(stamps, poses, strict=True)):
            while pending < len(odometry) and odometry[pending][0] <= stamp:
                _write_odometry(bag, topics.odometry, *odometry[pending])
                pending += 1
            tic = time.perf_counter()
            view = renderer.render(camera, base @ bp, INDOOR_LIGHT, sensor, rng)
            render_s += time.perf_counter() - tic
            s = int(stamp)
            depth_mm = np.rint(kinect.apply(view.depth, rng) * 1000.0).astype(np.uint16)
            bag.write_camera_info(topics.camera_info, s, camera, frame_id=CAMERA_FRAME)
            bag.write_image(topics.rgb, s, view.rgb, frame_id=CAMERA_FRAME)
            bag.write_image(topics.depth, s, depth_mm, encoding="16UC1", frame_id=CAMERA_FRAME)
            write_mask_png(truth / layout.CLASS_DIR / f"{layout.frame_name(k)}.png", view.class_id)
            if training_images:
                write_image(out / IMAGES_DIR / f"{layout.frame_name(k)}.png", view.rgb)
            if progress is not None:
                progress(k + 1, len(poses))
        for event in odometry[pending:]:
            _write_odometry(bag, topics.odometry, *event)
    mark_run(out, "sim greenhouse", entries, complete=True)
    distance = float(np.sum(np.linalg.norm(np.diff([p.translation for p in poses], axis=0), axis=1)))
    return GreenhouseSummary(out, len(poses), distance, house.scene.n_triangles, len(keys),
                             render_s / len(poses))


def _trajectory(poses: list[SE3], stamps: NDArray[np.int64], frame_id: str) -> Trajectory:
    return Trajectory(times_s=(stamps - stamps[0]) * 1e-9, positions=np.array([p.translation for p in poses]),
                      quats_xyzw=np.array([p.quat for p in poses]), frame_id=frame_id,
                      child_frame_id=BASE_FRAME, epoch_ns=int(stamps[0]))


def _wheel_odometry(spec: GreenhouseDriveSpec, poses: list[SE3], frame_t: FloatArray,
                    rng: np.random.Generator) -> list[tuple[int, FloatArray, float]]:
    """``(stamp_ns, xy, yaw)`` of drifting wheel odometry at ``odometry_rate_hz``: the true
    motion with a distance scale error, a heading drift and a little noise, integrated."""
    xy = np.array([p.translation[:2] for p in poses])
    yaw = np.unwrap([p.rpy[2] for p in poses])
    t = np.arange(0.0, frame_t[-1] + ODOM_PAD_S + 1e-9, 1.0 / spec.odometry_rate_hz)
    tx = np.clip(t, frame_t[0], frame_t[-1])
    true_xy = np.stack([np.interp(tx, frame_t, xy[:, 0]), np.interp(tx, frame_t, xy[:, 1])], -1)
    true_yaw = np.interp(tx, frame_t, yaw)
    d_yaw = np.diff(true_yaw, prepend=true_yaw[0])
    d_xy = np.diff(true_xy, axis=0, prepend=true_xy[:1])
    step = np.linalg.norm(d_xy, axis=1) * (1 + spec.odometry_scale_error)
    drift = math.radians(spec.odometry_yaw_drift_deg_s) / spec.odometry_rate_hz
    odo_yaw = true_yaw[0] + np.cumsum(d_yaw + drift * (step > 0) + rng.normal(0.0, 1e-4, len(t)) * (step > 0))
    heading = odo_yaw - d_yaw / 2  # move along the mid-step heading
    odo_xy = true_xy[0] + np.cumsum(step[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1), axis=0)
    return [(EPOCH_NS + int(round(ti * 1e9)), odo_xy[k], float(odo_yaw[k])) for k, ti in enumerate(t)]


def _write_odometry(bag: BagWriter, topic: str, stamp: int, xy: FloatArray, yaw: float) -> None:
    q = SE3.from_rpy(yaw=yaw).quat
    bag.write_odometry(topic, stamp, np.array([xy[0], xy[1], 0.0]), q, frame_id=ODOM_FRAME,
                       child_frame_id=BASE_FRAME)


def _write_scene(out: Path, spec: GreenhouseDriveSpec, seed: int, camera: PinholeCamera, mount: Mount,
                 house: Greenhouse, frames: int, voxel_size_m: float, names: NDArray[np.str_]) -> None:
    bp = mount.base_from_optical
    scene = {
        "kind": "greenhouse drive (Matsuzaki et al. 2018)",
        "seed": seed,
        "spec": spec.model_dump(mode="json"),
        "frames": frames,
        "triangles": house.scene.n_triangles,
        "curtains": [{"aisle": a, "x_start_m": x0, "x_end_m": x1} for a, x0, x1 in house.curtains],
        "classes": {int(GREENHOUSE_CLASS_IDS[n]): str(n) for n in names[1:]},
        "truth_voxel_size_m": voxel_size_m,
        "camera": camera.to_camera_info_dict(CAMERA_FRAME),
        "mount": {"parent": BASE_FRAME, "child": CAMERA_FRAME, "xyz_m": list(mount.xyz), "roll_rad": mount.roll,
                  "pitch_rad": mount.pitch, "yaw_rad": mount.yaw,
                  "base_from_optical": [[float(v) for v in row] for row in bp.matrix]},
        "conventions": {
            "map": "greenhouse frame: x along the aisles, y left, z up; aisle i centred on y = i * aisle pitch",
            "trajectory": "ground_truth/trajectory.tum: base_link in map at every image stamp",
            "odom": "wheel odometry drifts (scale error, heading drift); it starts at the true first pose",
            "depth": "16UC1 millimetres registered to the colour image; 0 = no return",
        },
    }
    write_text_atomic(out / layout.SCENE_FILE, yaml.safe_dump(scene, sort_keys=False))


__all__ = ["EPOCH_NS", "GreenhouseDriveSpec", "GreenhouseSummary", "KinectV2Depth", "TRAJECTORY_FILE",
           "VOXEL_TRUTH_FILE", "base_poses", "loop_drive", "simulate_greenhouse", "truth_voxels"]
