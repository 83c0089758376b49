"""Simulate a drive and write it as a real-format episode (layout: :mod:`agrivision.io.episode`).

The robot drives one row of a preset field (:mod:`agrivision.sim.presets`); each camera frame
is rendered and written to a rosbag2 (mcap) together with CameraInfo, dual-antenna RTK GNSS
(NavSatFix + heading as an Imu orientation), wheel odometry; the surveyed row map goes to
GeoJSON; exact truth (class / instance / strip masks, base poses, scene parameters) beside
it. Everything is seeded: the same spec and seed give byte-identical files.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from agrivision.config import AgrivisionConfig, write_resolved_config
from agrivision.errors import ConfigError
from agrivision.geometry import SE3, LocalENU, Mount, PinholeCamera
from agrivision.io import episode as layout
from agrivision.io.atomic import write_text_atomic
from agrivision.io.bags import BagWriter
from agrivision.io.masks import write_label_png16, write_mask_png
from agrivision.io.rowmap import write_rowmap_geojson
from agrivision.io.runs import MANIFEST_NAME, mark_run
from agrivision.io.sync import Trajectory
from agrivision.sim.appearance import EpisodeAppearance, draw_episode_appearance, draw_frame_appearance
from agrivision.sim.field import Field as SimField
from agrivision.sim.field import FieldSpec, build_field
from agrivision.sim.gnss import GnssTrack, field_to_enu, simulate_gnss, simulate_odometry, survey_rows
from agrivision.sim.presets import PRESETS, Preset, get_preset
from agrivision.sim.render import Renderer, Rendering
from agrivision.sim.trajectory import BaseTrajectory, drive

#: First image stamp: 2020-10-03 (the day of the autolabel recordings), 10:00 UTC.
EPOCH_NS = 1_601_719_200_000_000_000
#: Field origin (WGS84): NMBU, Ås, Norway, where seed 1's strawberry data was recorded.
DEFAULT_ORIGIN = (59.6603, 10.7817, 95.0)
#: Random streams derived from the episode seed (field, drive, GNSS, odometry, survey, render).
_STREAMS = {"field": 0, "drive": 1, "gnss": 2, "odom": 3, "survey": 4, "render": 5, "imu": 6,
            "appearance": 7}
#: Seconds of GNSS / IMU / odometry recorded after the last image.
SENSOR_PAD_S = 0.5
#: Roll / pitch noise of the simulated IMU orientation (deg, 1 sigma; a tactical-grade AHRS).
IMU_ATTITUDE_SIGMA_DEG = 0.1
#: A deferred write into the bag (sensor messages are interleaved with frames by time).
BagWrite = Callable[[BagWriter], None]


class Topics(BaseModel):
    """Topic names written to the bag (RealSense-driver-like defaults)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rgb: str = "/camera/color/image_raw"
    rgb_info: str = "/camera/color/camera_info"
    nir: str = "/camera/nir/image_raw"
    depth: str = "/camera/depth/image_raw"
    right: str = "/camera/right/image_raw"
    right_info: str = "/camera/right/camera_info"
    gnss: str = "/gnss/fix"
    heading: str = "/gnss/heading"
    imu: str = "/imu/data"
    odom: str = "/odom"


class EpisodeSpec(BaseModel):
    """What to simulate. The field comes from the preset, with ``field_overrides`` on top."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    preset: str = "strawberry-straight"
    frames: int = Field(20, ge=1, description="camera frames to render")
    seed: int = Field(0, ge=0)
    row: int | None = Field(None, description="followed row (default: the middle one)")
    direction: int = Field(1, description="+1 along the rows' +x, -1 back along -x")
    start_x_m: float = Field(2.0, ge=0.0)
    stereo_baseline_m: float | None = Field(None, gt=0.0, description="render a right image")
    randomise_appearance: bool = Field(False, description="draw textures, light and camera effects "
                                       "from the preset's appearance ranges (domain randomisation)")
    field_overrides: dict[str, object] = Field(default_factory=dict)
    origin: tuple[float, float, float] = DEFAULT_ORIGIN
    topics: Topics = Topics()

    def resolved_preset(self) -> Preset:
        preset = get_preset(self.preset)
        if not self.field_overrides:
            return preset
        try:
            spec = FieldSpec.model_validate({**preset.field.model_dump(), **self.field_overrides})
        except ValidationError as err:
            problem = err.errors()[0]
            key = ".".join(str(p) for p in problem["loc"]) or "field"
            raise ConfigError(f"field {key}: {problem['msg']} (got {problem.get('input')!r})") from err
        return Preset(preset.description, spec, preset.drive, preset.lighting, preset.sensor,
                      preset.appearance)


@dataclass(frozen=True)
class EpisodeSummary:
    """What :func:`simulate_episode` wrote."""

    out_dir: Path
    frames: int
    row: int
    triangles: int


def default_camera(config: AgrivisionConfig | None = None) -> PinholeCamera:
    """The row camera of the config (default: 640x480 with the autolabel RealSense's FOV)."""
    cfg = (config or AgrivisionConfig()).camera
    if cfg.calibration is not None:
        return PinholeCamera.from_file(cfg.calibration)
    return PinholeCamera.from_fov(cfg.width_px, cfg.height_px, np.radians(cfg.vertical_fov_deg))


def default_mount(config: AgrivisionConfig | None = None) -> Mount:
    """The camera mount of the config (default: seed 1's 22.5 deg tilt, 0.96 m high)."""
    return (config or AgrivisionConfig()).mount.to_mount()


def _stream(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, _STREAMS[name]])


def prepare_output(out_dir: Path, overwrite: bool) -> None:
    """Create ``out_dir``; refuse a non-empty one unless ``overwrite``, which removes only the
    entries of an episode layout (:mod:`agrivision.io.episode`) and keeps every other file."""
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"{out_dir}: output path exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not overwrite:
            raise ConfigError(f"{out_dir}: output folder exists and is not empty (use --overwrite)")
        present = [name for name in layout.EPISODE_ENTRIES if (out_dir / name).exists()]
        if present and not (out_dir / MANIFEST_NAME).is_file():
            raise ConfigError(f"{out_dir}: holds {', '.join(present)} but no agrivision manifest: not an "
                              "episode agrivision wrote; refusing to replace them (choose another folder)")
        for name in (*layout.EPISODE_ENTRIES, MANIFEST_NAME):
            entry = out_dir / name
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            elif entry.exists() or entry.is_symlink():
                entry.unlink()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"{out_dir}: cannot create the output folder ({err.strerror})") from err


def simulate_episode(
    spec: EpisodeSpec,
    out_dir: str | os.PathLike[str],
    config: AgrivisionConfig | None = None,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
    keep_renderings: bool = False,
) -> tuple[EpisodeSummary, list[Rendering]]:
    """Simulate ``spec`` and write the episode into ``out_dir``.

    Args:
        spec: preset, frame count, seed, row and options.
        out_dir: episode folder (created; must be empty unless ``overwrite``).
        config: camera, mount, GNSS settings (defaults: seed 1's setup).
        overwrite: replace a non-empty ``out_dir``.
        progress: called as ``progress(done, total)`` after each frame.
        keep_renderings: also return every :class:`Rendering` (for previews; costs memory).

    Returns:
        A summary and the renderings (empty unless ``keep_renderings``).
    """
    config = config or AgrivisionConfig()
    preset = spec.resolved_preset()
    out = Path(out_dir)
    if spec.randomise_appearance and preset.appearance is None:
        with_ranges = [name for name, p in PRESETS.items() if p.appearance is not None]
        raise ConfigError(f"preset '{spec.preset}' has no appearance ranges to randomise; "
                          f"presets with ranges: {', '.join(with_ranges)}")

    field = build_field(preset.field, seed=int(_stream(spec.seed, "field").integers(2**31)))
    row = field.layout.rows // 2 if spec.row is None else spec.row
    if not 0 <= row < field.layout.rows:
        raise ConfigError(f"row: expected 0..{field.layout.rows - 1}, got {row}")
    fps = config.camera.fps

    def drive_frames(frames: int) -> BaseTrajectory:
        return drive(field.layout, field.terrain, row, preset.drive, frames=frames, rate_hz=fps,
                     start_x_m=spec.start_x_m, direction=spec.direction,
                     rng=_stream(spec.seed, "drive"))

    traj = drive_frames(spec.frames)  # validates the frame count before any output exists
    # The sensors run on a little longer than the camera so every image lies inside the GNSS
    # and odometry coverage (a real recording starts and stops them around the images too);
    # at the very end of a row there is no room, and the last images may go unposed.
    try:
        sensor_traj = drive_frames(spec.frames + int(np.ceil(SENSOR_PAD_S * fps)))
    except ConfigError:
        sensor_traj = traj
    prepare_output(out, overwrite)
    mark_run(out, "sim field", list(layout.EPISODE_ENTRIES), complete=False)  # until the last file
    origin = LocalENU(*spec.origin)
    g = config.gnss
    gnss = simulate_gnss(sensor_traj, origin, g.rate_hz, g.horizontal_sigma_m, g.vertical_sigma_m,
                         g.heading_sigma_deg, g.lever_arm_m, rng=_stream(spec.seed, "gnss"))
    odom = simulate_odometry(sensor_traj, rng=_stream(spec.seed, "odom"), epoch_ns=EPOCH_NS)
    rowmap = survey_rows(field.layout, field.terrain, origin, rng=_stream(spec.seed, "survey"))

    camera, mount = default_camera(config), default_mount(config)
    renderer = Renderer(field.scene)
    footprint = Renderer(field.ground_scene)
    render_rng = _stream(spec.seed, "render")
    appearance = _episode_appearance(spec, preset)
    stamps = EPOCH_NS + np.rint(traj.times_s * 1e9).astype(np.int64)
    base_poses = traj.poses()
    topics = spec.topics

    write_rowmap_geojson(out / layout.ROWMAP_FILE, rowmap)
    write_resolved_config(out, config)
    _write_scene(out, spec, preset, field, row, camera, mount,
                 None if appearance is None else appearance[0])
    truth = out / layout.TRUTH_DIR
    events = _sensor_events(gnss, odom, topics, _stream(spec.seed, "imu"))
    renderings: list[Rendering] = []
    with BagWriter(out / layout.BAG_DIR, format="mcap") as bag:
        pending = 0
        for k, (stamp, base) in enumerate(zip(stamps, base_poses, strict=True)):
            while pending < len(events) and events[pending][0] <= stamp:
                events[pending][1](bag)
                pending += 1
            pose = base @ mount.base_from_optical
            if appearance is None:
                lighting, sensor, texture = preset.lighting, preset.sensor, None
            else:
                look = draw_frame_appearance(preset.appearance, appearance[0], preset.sensor, appearance[1])
                lighting, sensor, texture = look.lighting, look.sensor, look.texture
            if spec.stereo_baseline_m:
                view, right = renderer.render_stereo(camera, pose, spec.stereo_baseline_m,
                                                     lighting, sensor, render_rng, texture)
            else:
                view, right = renderer.render(camera, pose, lighting, sensor, render_rng, texture), None
            _write_frame(bag, truth, topics, k, int(stamp), camera, view, right,
                         spec.stereo_baseline_m or 0.0)
            ground_cls, ground_strip = footprint.render_labels(camera, pose)
            name = layout.frame_name(k)
            write_mask_png(truth / layout.FOOTPRINT_CLASS_DIR / f"{name}.png", ground_cls)
            write_mask_png(truth / layout.FOOTPRINT_STRIP_DIR / f"{name}.png",
                           (ground_strip + 1).astype(np.uint8))
            if keep_renderings:
                renderings.append(view)
            if progress is not None:
                progress(k + 1, spec.frames)
        for _, write in events[pending:]:
            write(bag)
    _write_truth_poses(truth, traj, stamps, origin)
    mark_run(out, "sim field", [e for e in layout.EPISODE_ENTRIES if (out / e).exists()], complete=True)
    return EpisodeSummary(out, spec.frames, row, field.scene.n_triangles), renderings


def _episode_appearance(spec: EpisodeSpec, preset: Preset
                        ) -> tuple[EpisodeAppearance, np.random.Generator] | None:
    """The episode's appearance draw and the generator of its per-frame draws (None unless
    ``spec.randomise_appearance``). A stream of its own: the other streams, and so the field,
    drive and sensor noise, are the same with and without randomisation."""
    if not spec.randomise_appearance or preset.appearance is None:
        return None
    rng = _stream(spec.seed, "appearance")
    episode = draw_episode_appearance(preset.appearance, preset.lighting, rng,
                                      texture_seed=int(rng.integers(2**31)))
    return episode, rng


def _write_frame(bag: BagWriter, truth: Path, topics: Topics, k: int, stamp: int,
                 camera: PinholeCamera, view: Rendering, right: Rendering | None,
                 baseline_m: float = 0.0) -> None:
    bag.write_camera_info(topics.rgb_info, stamp, camera, frame_id="camera_color_optical_frame")
    bag.write_image(topics.rgb, stamp, view.rgb, frame_id="camera_color_optical_frame")
    bag.write_image(topics.nir, stamp, view.nir, frame_id="camera_color_optical_frame")
    bag.write_image(topics.depth, stamp, view.depth, encoding="32FC1",
                    frame_id="camera_color_optical_frame")
    if right is not None:
        bag.write_camera_info(topics.right_info, stamp, camera, frame_id="camera_right_optical_frame",
                              stereo_baseline_m=baseline_m)
        bag.write_image(topics.right, stamp, right.rgb, frame_id="camera_right_optical_frame")
    name = layout.frame_name(k)
    write_mask_png(truth / layout.CLASS_DIR / f"{name}.png", view.class_id)
    write_label_png16(truth / layout.INSTANCE_DIR / f"{name}.png", view.instance_id)
    write_mask_png(truth / layout.STRIP_DIR / f"{name}.png", (view.strip + 1).astype(np.uint8))


def _sensor_events(gnss: GnssTrack, odom: Trajectory, topics: Topics,
                   rng: np.random.Generator) -> list[tuple[int, BagWrite]]:
    """GNSS fixes, headings, IMU attitude and odometry as time-stamped bag writes, in time order.

    The IMU (at the GNSS rate) reports the true roll and pitch with noise and the measured
    GNSS heading as yaw; its orientation is the base in ENU.
    """
    events: list[tuple[int, BagWrite]] = []
    cov = np.asarray(gnss.position_covariance)
    attitude_noise = np.radians(IMU_ATTITUDE_SIGMA_DEG) * rng.standard_normal((len(gnss.times_s), 2))
    for k, (t, lat, lon, alt, yaw) in enumerate(zip(gnss.times_s, gnss.lat, gnss.lon, gnss.alt,
                                                     gnss.yaw, strict=True)):
        stamp = EPOCH_NS + int(round(t * 1e9))
        roll, pitch = gnss.true_rpy[k, :2] + attitude_noise[k]
        events.append((stamp, partial(BagWriter.write_imu, topic=topics.imu, stamp_ns=stamp,
                                      quat_xyzw=SE3.from_rpy(roll=float(roll), pitch=float(pitch),
                                                             yaw=float(yaw)).quat, frame_id="imu")))
        events.append((stamp, partial(BagWriter.write_navsatfix, topic=topics.gnss, stamp_ns=stamp,
                                      lat=float(lat), lon=float(lon), alt=float(alt),
                                      covariance=cov, frame_id="gnss")))
        events.append((stamp, partial(BagWriter.write_imu, topic=topics.heading, stamp_ns=stamp,
                                      quat_xyzw=SE3.from_rpy(yaw=float(yaw)).quat, frame_id="gnss")))
    for i in range(len(odom.times_s)):
        stamp = int(odom.times_ns[i])
        events.append((stamp, partial(BagWriter.write_odometry, topic=topics.odom, stamp_ns=stamp,
                                      position=odom.positions[i], quat=odom.quats_xyzw[i])))
    events.sort(key=lambda e: e[0])
    return events


def _write_truth_poses(truth: Path, traj: BaseTrajectory, stamps: np.ndarray, origin: LocalENU) -> None:
    enu = field_to_enu(traj.positions)
    lat, lon, alt = origin.to_geodetic(enu)
    quats = traj.quats_xyzw
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(layout.POSE_COLUMNS)
    for k in range(len(traj)):
        writer.writerow([k, int(stamps[k]), *(f"{v:.9f}" for v in traj.positions[k]),
                         *(f"{v:.12f}" for v in traj.rpy[k]), *(f"{v:.12f}" for v in quats[k]),
                         f"{lat[k]:.10f}", f"{lon[k]:.10f}", f"{alt[k]:.6f}", traj.row,
                         f"{traj.lateral_offset_m[k]:.9f}", f"{traj.heading_deviation_rad[k]:.12f}"])
    write_text_atomic(truth / layout.POSES_FILE, buf.getvalue())


def _write_scene(out: Path, spec: EpisodeSpec, preset: Preset, field: SimField, row: int,
                 camera: PinholeCamera, mount: Mount, appearance: EpisodeAppearance | None = None) -> None:
    scene = {
        "episode": spec.model_dump(mode="json"),
        "preset": {"description": preset.description, "drive": preset.drive,
                   "lighting": asdict(preset.lighting), "sensor": asdict(preset.sensor)},
        "field": preset.field.model_dump(mode="json"),
        "layout": {"rows": field.layout.rows, "lane_spacing_m": field.layout.lane_spacing_m,
                   "length_m": field.layout.length_m,
                   "crop_widths_m": list(field.layout.crop_widths_m),
                   "curvature_amplitude_m": field.layout.curvature_amplitude_m,
                   "curvature_wavelength_m": field.layout.curvature_wavelength_m,
                   "missing_rows": list(field.layout.missing_rows)},
        "terrain": {k: [float(x) for x in v] for k, v in asdict(field.terrain).items()},
        "followed_row": row,
        "camera": camera.to_camera_info_dict("camera_color"),
        "mount": {"xyz_m": list(mount.xyz), "roll_rad": mount.roll, "pitch_rad": mount.pitch,
                  "yaw_rad": mount.yaw},
        "frames": {"field": "x along the rows, y left, z up; treated as local ENU at origin"},
    }
    if appearance is not None and preset.appearance is not None:
        scene["appearance"] = {
            "ranges": preset.appearance.model_dump(mode="json", exclude_none=True),
            "episode": {"lighting": asdict(appearance.lighting), "texture": asdict(appearance.texture)},
            "per_frame": "light, camera effects and material colours drawn per frame from the ranges"}
    write_text_atomic(out / layout.SCENE_FILE, yaml.safe_dump(scene, sort_keys=False))


__all__ = ["EpisodeSpec", "EpisodeSummary", "Topics", "default_camera", "default_mount",
           "simulate_episode", "prepare_output"]
