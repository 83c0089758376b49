"""A simulated sorghum field of Baweja et al. 2017 Sec. 4.1, driven past by a stereo camera and
written as a real-format episode (layout: :mod:`agrivision.io.episode`) with exact truth.

**Field.** One row of ``ranges`` plots (default 29, the paper's count test), each 7 ft
(2.134 m) long and separated by 5 ft (1.524 m) alleys of bare soil: range ``r`` holds the
stalks with x in ``[r (L + A), r (L + A) + L]`` on the row line ``y = 0`` (field frame: x along
the row, y left, z up). Every range is a :func:`~agrivision.sim.stalkplot.build_stalks` plot
of ``spec.plot`` (default :data:`~agrivision.sim.stalkplot.HARD_STALK_PLOT`) drawn from its own
random streams; stalk ids run 1..N across the field (range by range, x order within a range)
and tillers get the ids above N. The soil is a grid of :data:`SOIL_CELL_M` cells of varying
albedo (texture for stereo) covering all a camera can see.

**Drive.** The robot's base moves along ``+x`` at ``speed_m_s`` on the line ``y = -distance``
(the row on its left), from ``lead_in_m`` before the first range to ``lead_in_m`` after the
last, and a stereo pair is taken every ``view_step_m``. The camera looks left across the row,
pitched down so that the stalk feet sit ~20 % above the image bottom: the ground shows in every
frame. Lighting is a flash at each camera (:attr:`~agrivision.sim.render.Lighting.flash`),
small ambient light, and by default no sun (a flash exposure drowns it, and no shadow rays
halves the cost).

**Mount** (base -> left optical frame, written to ``scene.yaml`` and ``/tf_static``): the
camera body sits at ``(0, 0, camera_height_m)`` in ``base_link`` with yaw +90 deg (looking
left) and pitch ``pitch_down_deg`` (down): :class:`~agrivision.geometry.transforms.Mount`
``(xyz=(0, 0, h), pitch=radians(p), yaw=pi / 2)``. A stalk point ``P`` (field frame) is in
the left optical frame at ``(T_odom_base @ mount.base_from_optical).inverse().apply(P)``,
where ``T_odom_base`` is the odometry pose (noise-free here: the odometry frame is the field
frame). The right camera sits ``baseline_m`` along the left's optical +x (field +x).

**Episode folder**::

    OUT/
      bag/                       rosbag2 (mcap): /camera/color/image_raw (left, rgb8),
                                 /camera/right/image_raw, /camera/color/camera_info (P[0,3] = 0),
                                 /camera/right/camera_info (P[0,3] = -fx B), /odom, /tf_static
      scene.yaml                 spec, seed, mount, camera, counts, conventions
      ground_truth/
        poses.csv                true base pose per frame (layout.POSE_COLUMNS; row 0,
                                 lateral offset -distance: the base drives right of the row)
        class/NNNNNN.png         uint8 class per left-image pixel (classes.STALK_CLASSES)
        instance/NNNNNN.png      uint16 instance per left-image pixel (stalk / tiller id, 0 none)
        boxes.csv                per frame and visible instance: frame, id, kind, x0 y0 x1 y1,
                                 pixels (:data:`BOX_COLUMNS`)
        stalks.csv               per stalk and tiller (:data:`STALK_COLUMNS`)
        ranges.csv               per range: x extent, stalk count (tillers apart)

Boxes are in pixel-edge coordinates: ``x0 = min column``, ``x1 = max column + 1`` (and so for
rows), so the box of one pixel ``(u, v)`` is ``(u, v, u + 1, v + 1)``; ``pixels`` is the
visible pixel count. Everything is seeded: the same spec and seed give the same files.
"""

from __future__ import annotations

import csv
import io
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from agrivision.config import TopicsConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.geometry import SE3, LocalENU, Mount, PinholeCamera
from agrivision.io import episode as layout
from agrivision.io.atomic import write_text_atomic
from agrivision.io.bags import BagWriter
from agrivision.io.masks import write_label_png16, write_mask_png
from agrivision.io.runs import mark_run
from agrivision.sim.episode import Topics, prepare_output
from agrivision.sim.gnss import field_to_enu
from agrivision.sim.render import MATERIALS, NO_STRIP, Lighting, Renderer, Scene, SensorModel
from agrivision.sim.stalkplot import (
    HARD_STALK_PLOT,
    MEASURE_HEIGHT_M,
    SOIL_NIR,
    SOIL_RGB,
    TILLER_TIP_RATIO,
    StalkPlot,
    StalkPlotSpec,
    Tillers,
    build_stalks,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: First image stamp: 2017-02-15 12:00 UTC (Baweja et al.'s test data were taken in February
#: 2017; the day is ours).
EPOCH_NS = 1_487_160_000_000_000_000
#: Field origin (WGS84) for the geodetic columns of poses.csv: near Puerto Vallarta, Mexico,
#: the paper's test site (coordinates ours).
ORIGIN = (20.70, -105.20, 10.0)
#: Seconds of odometry recorded before the first and after the last image (the frame source
#: interpolates, never extrapolates, so every image needs readings on both sides).
ODOM_PAD_S = 1.0
#: Random streams derived from the seed: per-range plain plot, per-range details, soil, render noise.
_STREAMS = {"plot": 0, "detail": 1, "soil": 2, "render": 3, "counts": 4}
#: Soil grid cell (m) and its albedo spread (relative, uniform +-): visible texture at 1-2 m
#: for a few hundred thousand triangles over the 29 ranges.
SOIL_CELL_M = 0.05
SOIL_SPREAD = 0.15
#: The soil grid reaches this far beyond the drive (m, along x) and spans these y (m): the view
#: at 0.8 m, pitched ~33 deg down, meets the ground from y ~ -0.2 to ~ +1.3 m.
SOIL_MARGIN_M = 2.0
SOIL_Y_RANGE_M = (-1.0, 3.0)
#: Frame ids of the bag (RealSense-driver-like names; the base / odometry frames of REP 105).
LEFT_FRAME, RIGHT_FRAME, BASE_FRAME, ODOM_FRAME = ("camera_color_optical_frame", "camera_right_optical_frame",
                                                   "base_link", "odom")
#: Topic of the right camera's CameraInfo (TopicsConfig has none; the simulator's usual name).
RIGHT_INFO_TOPIC = Topics().right_info
TF_STATIC_TOPIC = "/tf_static"
BOXES_FILE, STALKS_FILE, RANGES_FILE = "boxes.csv", "stalks.csv", "ranges.csv"
#: Columns of ``boxes.csv`` (pixel-edge box of the visible pixels in the left image).
BOX_COLUMNS = ("frame", "id", "kind", "x0", "y0", "x1", "y1", "pixels")
#: Columns of ``stalks.csv``: id, range, kind (stalk | tiller), parent stalk id (0 for a
#: stalk), foot x y (m), unit axis, lean from vertical (deg), length along the axis (m),
#: along-row diameter at the foot (mm), its loss per metre along the axis (mm/m), across /
#: along ratio, both diameters at 12 in (mm; nan above a tiller's tip), and whether a sheath
#: covers the stalk at 12 in (0 / 1). Diameter at height h: s = h / axis_z, along = base -
#: taper * s, across = ratio * along, for 0 <= s <= length.
STALK_COLUMNS = ("id", "range", "kind", "parent_id", "x_m", "y_m", "axis_x", "axis_y", "axis_z", "lean_deg",
                 "length_m", "base_along_mm", "taper_mm_per_m", "across_ratio", "along_12in_mm",
                 "across_12in_mm", "sheathed_12in")
RANGE_COLUMNS = ("range", "x_start_m", "x_end_m", "stalks", "tillers")
KINDS = ("stalk", "tiller")


class StalkFieldSpec(BaseModel):
    """What to simulate (Baweja et al. 2017 Sec. 4.1 where it speaks; the rest ours)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    ranges: int = Field(29, ge=1, description="ranges in the row (paper: 29 counted)")
    alley_m: float = Field(1.524, ge=0.0, description="bare gap between ranges (5 ft)")
    plot: StalkPlotSpec = Field(HARD_STALK_PLOT, description="one range; its length_m is the range length "
                                "(7 ft)")
    stalks_per_range: tuple[int, int] = Field(
        (24, 40), description="each range's stalk count is drawn uniformly from this (paper: ~33 on average; "
                              "counts must vary for a count R^2 to mean anything; plot.stalks is not used)")
    camera_distance_m: float = Field(0.8, gt=0.0, description="camera to the row line (paper: ~0.8 m)")
    camera_height_m: float = Field(0.7, gt=0.0, description="camera above the ground (m)")
    pitch_down_deg: float = Field(33.0, ge=0.0, lt=90.0, description="camera pitch below the horizontal; "
                                  "33 deg at 0.7 m puts the stalk feet ~20 % above the image bottom "
                                  "and 12 in + 5 cm inside the image at 960 px, 2000 px focal")
    width_px: int = Field(1280, ge=16, description="image width")
    height_px: int = Field(960, ge=16, description="image height")
    focal_px: float = Field(2000.0, gt=0.0, description="focal length (0.4 mm per pixel at 0.8 m)")
    baseline_m: float = Field(0.1, gt=0.0, description="stereo baseline (right camera along +x)")
    view_step_m: float = Field(0.2, gt=0.0, description="distance driven between stereo pairs")
    lead_in_m: float = Field(0.3, ge=0.0, description="drive before the first / after the last range "
                             "(about half the view's width at the row)")
    speed_m_s: float = Field(0.05, gt=0.0, description="driving speed (paper: ~0.05 m/s)")
    odometry_rate_hz: float = Field(10.0, gt=2.0, description="wheel odometry rate (above 2 Hz: the frame "
                                    "source bridges gaps up to 0.5 s)")
    flash: float = Field(1.2, ge=0.0, description="flash irradiance at 1 m (a 0.3 albedo stalk at 0.9 m "
                         "renders mid-grey)")
    ambient: float = Field(0.05, ge=0.0, description="ambient irradiance")
    sun: float = Field(0.0, ge=0.0, description="sun irradiance (0: flash exposure, no shadow rays)")
    sun_elevation_deg: float = Field(25.0, gt=0.0, le=90.0, description="sun elevation (a low sun)")
    sky_rgb: tuple[float, float, float] = Field((0.02, 0.02, 0.03), description="linear sky radiance "
                                                "(dark at flash exposure)")
    noise_sigma: float = Field(2.0, ge=0.0, description="sensor noise (8-bit grey levels)")

    @field_validator("stalks_per_range")
    @classmethod
    def _count_range(cls, value: tuple[int, int]) -> tuple[int, int]:
        if not 1 <= value[0] <= value[1]:
            raise ValueError(f"expected 1 <= low <= high, got {value}")
        return value

    @property
    def range_length_m(self) -> float:
        return self.plot.length_m

    def range_start_m(self, r: int | IntArray) -> FloatArray:
        """x (m) where range ``r`` starts."""
        return np.asarray(r, dtype=np.float64) * (self.plot.length_m + self.alley_m)

    @property
    def field_end_m(self) -> float:
        return float(self.range_start_m(self.ranges - 1)) + self.plot.length_m

    def camera(self) -> PinholeCamera:
        w, h = self.width_px, self.height_px
        return PinholeCamera(fx=self.focal_px, fy=self.focal_px, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w,
                             height=h)

    def mount(self) -> Mount:
        """base_link -> left camera (module docstring)."""
        return Mount(xyz=(0.0, 0.0, self.camera_height_m), pitch=float(np.radians(self.pitch_down_deg)),
                     yaw=float(np.pi / 2))

    def lighting(self) -> Lighting:
        return Lighting(sun=self.sun, ambient=self.ambient, flash=self.flash,
                        sun_elevation_deg=self.sun_elevation_deg, sky_rgb=self.sky_rgb,
                        sky_nir=float(np.mean(self.sky_rgb)), shadows=self.sun > 0)

    def view_x(self) -> FloatArray:
        """``(F,)`` base x (m) of each stereo pair."""
        n = int(np.floor((self.field_end_m + 2 * self.lead_in_m) / self.view_step_m + 1e-9)) + 1
        return -self.lead_in_m + self.view_step_m * np.arange(n, dtype=np.float64)


@dataclass(frozen=True)
class StalkField:
    """A built field: one scene and every stalk's and tiller's exact geometry.

    Attributes:
        scene: all ranges and the soil.
        plot: the stalks of all ranges as one :class:`~agrivision.sim.stalkplot.StalkPlot`
            (``plot.ids`` = 1..N; ``plot.tillers`` with ids above N).
        stalk_range: ``(N,)`` range index of each stalk.
        tiller_range: ``(T,)`` range index of each tiller.
        range_x: ``(R, 2)`` x start and end (m) of each range.
    """

    scene: Scene
    plot: StalkPlot
    stalk_range: IntArray
    tiller_range: IntArray
    range_x: FloatArray

    @property
    def n_stalks(self) -> int:
        return self.plot.n_stalks

    def stalks_per_range(self) -> IntArray:
        """``(R,)`` stalk counts (tillers not counted)."""
        return np.bincount(self.stalk_range, minlength=len(self.range_x))

    def tillers_per_range(self) -> IntArray:
        return np.bincount(self.tiller_range, minlength=len(self.range_x))


def _stream(seed: int, name: str, *more: int) -> np.random.Generator:
    return np.random.default_rng([seed, _STREAMS[name], *more])


def build_stalk_field(spec: StalkFieldSpec, seed: int) -> StalkField:
    """All ranges of ``spec`` in one scene; the same seed gives the same field."""
    lo, hi = spec.stalks_per_range
    counts = _stream(seed, "counts").integers(lo, hi + 1, spec.ranges)
    firsts = 1 + np.concatenate([[0], np.cumsum(counts)[:-1]])
    plots: list[StalkPlot] = []
    next_tiller = int(counts.sum()) + 1
    for r in range(spec.ranges):
        plot = build_stalks(spec.plot.model_copy(update={"stalks": int(counts[r])}), _stream(seed, "plot", r),
                            _stream(seed, "detail", r), x_offset_m=float(spec.range_start_m(r)),
                            first_id=int(firsts[r]), first_tiller_id=next_tiller)
        next_tiller += plot.tillers.n_tillers
        plots.append(plot)
    first = plots[0]
    merged = StalkPlot(
        scene=Scene.concat([p.scene for p in plots] + [_soil(spec, _stream(seed, "soil"))]),
        base=np.concatenate([p.base for p in plots]), axis=np.concatenate([p.axis for p in plots]),
        base_diameter_m=np.concatenate([p.base_diameter_m for p in plots]), taper_per_m=first.taper_per_m,
        across_ratio=np.concatenate([p.across_ratio for p in plots]),
        orientation_rad=np.concatenate([p.orientation_rad for p in plots]),
        ids=np.concatenate([p.ids for p in plots]), nodes_m=np.concatenate([p.nodes_m for p in plots]),
        sheaths_m=np.concatenate([p.sheaths_m for p in plots]),
        tillers=Tillers.concat([p.tillers for p in plots]), stalk_length_m=first.stalk_length_m)
    starts = spec.range_start_m(np.arange(spec.ranges))
    return StalkField(
        scene=merged.scene, plot=merged, stalk_range=np.repeat(np.arange(spec.ranges), counts),
        tiller_range=np.concatenate([np.full(p.tillers.n_tillers, r, np.int64) for r, p in enumerate(plots)]),
        range_x=np.stack([starts, starts + spec.plot.length_m], -1))


def _soil(spec: StalkFieldSpec, rng: np.random.Generator) -> Scene:
    """Bare soil at z = 0 (class background, instance 0) as a grid of cells with random albedo."""
    x = np.arange(-spec.lead_in_m - SOIL_MARGIN_M, spec.field_end_m + spec.lead_in_m + SOIL_MARGIN_M
                  + SOIL_CELL_M, SOIL_CELL_M)
    y = np.arange(SOIL_Y_RANGE_M[0], SOIL_Y_RANGE_M[1] + SOIL_CELL_M, SOIL_CELL_M)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    verts = np.stack([gx, gy, np.zeros_like(gx)], -1).reshape(-1, 3)
    nx, ny = len(x), len(y)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    b, c, d = a + ny, a + ny + 1, a + 1
    tris = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)])
    cells = len(a)
    factor = np.tile(rng.uniform(1 - SOIL_SPREAD, 1 + SOIL_SPREAD, cells), 2)
    t = len(tris)
    return Scene(verts.astype(np.float32), tris.astype(np.int32), np.zeros(t, np.uint8), np.zeros(t, np.int32),
                 np.full(t, NO_STRIP, np.int16), np.full(t, MATERIALS["soil"], np.uint8),
                 (np.array(SOIL_RGB)[None, :] * factor[:, None]).astype(np.float32),
                 (SOIL_NIR * factor).astype(np.float32))


def instance_boxes(instance: NDArray[np.integer]) -> tuple[IntArray, IntArray, IntArray]:
    """Pixel-edge bounding boxes of every instance in an ``(H, W)`` id image (0 = none).

    Returns:
        ``(B,)`` ids (ascending), ``(B, 4)`` boxes ``x0, y0, x1, y1`` (``x1 = max column + 1``)
        and ``(B,)`` pixel counts.
    """
    w = instance.shape[1]
    flat = instance.ravel()
    nz = np.flatnonzero(flat)
    if nz.size == 0:
        return np.zeros(0, np.int64), np.zeros((0, 4), np.int64), np.zeros(0, np.int64)
    order = np.argsort(flat[nz], kind="stable")  # raster order kept inside each id
    pix = nz[order]
    ids_sorted = flat[pix]
    start = np.flatnonzero(np.r_[True, ids_sorted[1:] != ids_sorted[:-1]])
    end = np.r_[start[1:], len(pix)] - 1
    rows, cols = pix // w, pix % w
    boxes = np.stack([np.minimum.reduceat(cols, start), rows[start],
                      np.maximum.reduceat(cols, start) + 1, rows[end] + 1], -1)
    return ids_sorted[start].astype(np.int64), boxes.astype(np.int64), (end - start + 1).astype(np.int64)


@dataclass(frozen=True)
class StalkFieldSummary:
    """What :func:`simulate_stalk_field` wrote."""

    out_dir: Path
    frames: int
    ranges: int
    stalks: int
    tillers: int
    triangles: int
    render_s_per_pair: float


def simulate_stalk_field(spec: StalkFieldSpec, out_dir: str | os.PathLike[str], seed: int = 0,
                         overwrite: bool = False, progress: Callable[[int, int], None] | None = None,
                         threads: int = 0) -> StalkFieldSummary:
    """Build the field of ``spec``, drive past it and write the episode into ``out_dir``.

    Args:
        spec: field, camera, drive and light.
        out_dir: episode folder (created; must be empty unless ``overwrite``).
        seed: random seed (>= 0): the same seed gives the same files.
        overwrite: replace the episode entries of a non-empty ``out_dir`` (other files are kept).
        progress: called as ``progress(done, total)`` after each stereo pair.
        threads: ray-casting threads (0 = all cores).

    Raises:
        ConfigError: a negative seed, or a non-empty ``out_dir`` without ``overwrite`` (nothing
            written).
    """
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    out = Path(out_dir)
    field = build_stalk_field(spec, seed)
    camera, mount = spec.camera(), spec.mount()
    xs = spec.view_x()
    frame_t = ODOM_PAD_S + (xs - xs[0]) / spec.speed_m_s
    stamps = EPOCH_NS + np.rint(frame_t * 1e9).astype(np.int64)
    base_poses = [SE3(np.eye(3), np.array([x, -spec.camera_distance_m, 0.0])) for x in xs]

    prepare_output(out, overwrite)
    entries = [layout.BAG_DIR, layout.SCENE_FILE, layout.TRUTH_DIR]
    mark_run(out, "sim stalks", entries, complete=False)  # until the last file
    truth = out / layout.TRUTH_DIR
    _write_scene(out, spec, seed, camera, mount, field, len(xs))
    _write_stalks(truth / STALKS_FILE, field)
    _write_ranges(truth / RANGES_FILE, field)

    renderer = Renderer(field.scene, threads=threads)
    lighting, sensor = spec.lighting(), SensorModel(noise_sigma=spec.noise_sigma)
    render_rng = _stream(seed, "render")
    events = _odometry_events(spec, xs[0], float(frame_t[-1]) + ODOM_PAD_S)
    topics = TopicsConfig()
    box_rows: list[str] = []
    render_s = 0.0
    with BagWriter(out / layout.BAG_DIR, format="mcap") as bag:
        bp = mount.base_from_optical
        bag.write_tf(TF_STATIC_TOPIC, EPOCH_NS, BASE_FRAME, LEFT_FRAME, bp.translation, bp.quat)
        pending = 0
        for k, (stamp, base) in enumerate(zip(stamps, base_poses, strict=True)):
            while pending < len(events) and events[pending][0] <= stamp:
                events[pending][1](bag)
                pending += 1
            tic = time.perf_counter()
            left, right = renderer.render_stereo(camera, base @ mount.base_from_optical, spec.baseline_m,
                                                 lighting, sensor, render_rng)
            render_s += time.perf_counter() - tic
            s = int(stamp)
            bag.write_camera_info(topics.camera_info, s, camera, frame_id=LEFT_FRAME)
            bag.write_image(topics.rgb, s, left.rgb, frame_id=LEFT_FRAME)
            bag.write_camera_info(RIGHT_INFO_TOPIC, s, camera, frame_id=RIGHT_FRAME,
                                  stereo_baseline_m=spec.baseline_m)
            bag.write_image(topics.right, s, right.rgb, frame_id=RIGHT_FRAME)
            name = layout.frame_name(k)
            write_mask_png(truth / layout.CLASS_DIR / f"{name}.png", left.class_id)
            write_label_png16(truth / layout.INSTANCE_DIR / f"{name}.png", left.instance_id)
            ids, boxes, pixels = instance_boxes(left.instance_id)
            n_stalks = field.n_stalks
            for i, box, p in zip(ids, boxes, pixels, strict=True):
                kind = KINDS[int(i > n_stalks)]
                box_rows.append(f"{k},{i},{kind},{box[0]},{box[1]},{box[2]},{box[3]},{p}")
            if progress is not None:
                progress(k + 1, len(xs))
        for _, write in events[pending:]:
            write(bag)
    write_text_atomic(truth / BOXES_FILE, ",".join(BOX_COLUMNS) + "\n" + "".join(r + "\n" for r in box_rows))
    _write_poses(truth / layout.POSES_FILE, spec, base_poses, stamps)
    mark_run(out, "sim stalks", entries, complete=True)
    return StalkFieldSummary(out, len(xs), spec.ranges, field.n_stalks, field.plot.tillers.n_tillers,
                             field.scene.n_triangles, render_s / len(xs))


def _odometry_events(spec: StalkFieldSpec, x_first: float, end_s: float
                     ) -> list[tuple[int, Callable[[BagWriter], None]]]:
    """Noise-free wheel odometry of the base (odom = field frame) from t = 0 to ``end_s``."""
    t = np.arange(0.0, end_s + 1e-9, 1.0 / spec.odometry_rate_hz)
    x = x_first + spec.speed_m_s * (t - ODOM_PAD_S)
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    events: list[tuple[int, Callable[[BagWriter], None]]] = []
    for ti, xi in zip(t, x, strict=True):
        stamp = EPOCH_NS + int(round(ti * 1e9))
        events.append((stamp, partial(BagWriter.write_odometry, topic=TopicsConfig().odometry, stamp_ns=stamp,
                                      position=np.array([xi, -spec.camera_distance_m, 0.0]), quat=identity,
                                      frame_id=ODOM_FRAME, child_frame_id=BASE_FRAME,
                                      linear=np.array([spec.speed_m_s, 0.0, 0.0]))))
    return events


def _fmt(v: float) -> str:
    return "nan" if not np.isfinite(v) else f"{v:.6f}"


def _write_stalks(path: Path, field: StalkField) -> None:
    plot, tillers = field.plot, field.plot.tillers
    d12 = plot.diameters_at(MEASURE_HEIGHT_M)
    sheathed = plot.sheathed_at(MEASURE_HEIGHT_M)
    lean = np.degrees(np.arccos(np.clip(plot.axis[:, 2], -1, 1)))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(STALK_COLUMNS)
    for k in range(plot.n_stalks):
        writer.writerow([int(plot.ids[k]), int(field.stalk_range[k]), "stalk", 0, _fmt(plot.base[k, 0]),
                         _fmt(plot.base[k, 1]), *(_fmt(v) for v in plot.axis[k]), _fmt(lean[k]),
                         _fmt(plot.stalk_length_m), _fmt(1000 * plot.base_diameter_m[k]),
                         _fmt(1000 * plot.taper_per_m), _fmt(plot.across_ratio[k]), _fmt(1000 * d12[k, 0]),
                         _fmt(1000 * d12[k, 1]), int(sheathed[k])])
    t12 = tillers.diameter_at(MEASURE_HEIGHT_M)
    t_lean = np.degrees(np.arccos(np.clip(tillers.axis[:, 2], -1, 1)))
    for k in range(tillers.n_tillers):
        taper = 1000 * tillers.base_diameter_m[k] * (1 - TILLER_TIP_RATIO) / tillers.length_m[k]
        writer.writerow([int(tillers.ids[k]), int(field.tiller_range[k]), "tiller", int(tillers.parent_id[k]),
                         _fmt(tillers.base[k, 0]), _fmt(tillers.base[k, 1]),
                         *(_fmt(v) for v in tillers.axis[k]), _fmt(t_lean[k]), _fmt(tillers.length_m[k]),
                         _fmt(1000 * tillers.base_diameter_m[k]),
                         _fmt(taper), _fmt(1.0), _fmt(1000 * t12[k]), _fmt(1000 * t12[k]), 0])
    write_text_atomic(path, buf.getvalue())


def _write_ranges(path: Path, field: StalkField) -> None:
    counts, tillers = field.stalks_per_range(), field.tillers_per_range()
    lines = [",".join(RANGE_COLUMNS)]
    for r, (x0, x1) in enumerate(field.range_x):
        lines.append(f"{r},{x0:.6f},{x1:.6f},{counts[r]},{tillers[r]}")
    write_text_atomic(path, "\n".join(lines) + "\n")


def _write_poses(path: Path, spec: StalkFieldSpec, base_poses: list[SE3], stamps: IntArray) -> None:
    positions = np.array([p.translation for p in base_poses])
    lat, lon, alt = LocalENU(*ORIGIN).to_geodetic(field_to_enu(positions))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(layout.POSE_COLUMNS)
    for k, pose in enumerate(base_poses):
        writer.writerow([k, int(stamps[k]), *(f"{v:.9f}" for v in pose.translation),
                         *(f"{v:.12f}" for v in pose.rpy), *(f"{v:.12f}" for v in pose.quat),
                         f"{lat[k]:.10f}", f"{lon[k]:.10f}", f"{alt[k]:.6f}", 0,
                         f"{-spec.camera_distance_m:.9f}", f"{0.0:.12f}"])
    write_text_atomic(path, buf.getvalue())


def _write_scene(out: Path, spec: StalkFieldSpec, seed: int, camera: PinholeCamera, mount: Mount,
                 field: StalkField, frames: int) -> None:
    bp = mount.base_from_optical
    scene = {
        "kind": "stalk field (Baweja et al. 2017 Sec. 4.1)",
        "seed": seed,
        "spec": spec.model_dump(mode="json"),
        "frames": frames,
        "stalks": field.n_stalks,
        "tillers": field.plot.tillers.n_tillers,
        "triangles": field.scene.n_triangles,
        "camera": camera.to_camera_info_dict("camera_color"),
        "stereo_baseline_m": spec.baseline_m,
        "mount": {"parent": BASE_FRAME, "child": LEFT_FRAME, "xyz_m": list(mount.xyz), "roll_rad": mount.roll,
                  "pitch_rad": mount.pitch, "yaw_rad": mount.yaw,
                  "base_from_optical": [[float(v) for v in row] for row in bp.matrix]},
        "conventions": {
            "field": "x along the row, y left, z up; odom = field frame (noise-free odometry)",
            "base": "base_link at (x, -camera_distance_m, 0), yaw 0, driving along +x",
            "stalk_in_left_optical": "(T_odom_base @ base_from_optical).inverse().apply(P_field)",
            "right_camera": "baseline_m along the left optical +x",
            "calliper_diameter": "along-row axis of the cross-section (stalks.csv along_*)",
            "boxes": "pixel edges: x1 = max column + 1, y1 = max row + 1, left image",
        },
    }
    write_text_atomic(out / layout.SCENE_FILE, yaml.safe_dump(scene, sort_keys=False))


# ---------------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class StalkTable:
    """``ground_truth/stalks.csv`` as arrays (K rows: the stalks, then the tillers; SI units).

    Attributes:
        ids, range_index, parent_id: ``(K,)`` instance id, range, parent stalk id (0 for a stalk).
        kind: ``(K,)`` ``"stalk"`` or ``"tiller"``.
        base, axis: ``(K, 3)`` foot (m, z = 0) and unit axis.
        lean_deg, length_m: ``(K,)`` lean from the vertical and length along the axis.
        base_along_m, taper_per_m, across_ratio: ``(K,)`` along-row diameter at the foot (m),
            its loss per metre along the axis, and the across / along ratio.
        diameter_12in_m: ``(K, 2)`` along-row and across-row diameters at 12 in (NaN above a
            tiller's tip).
        sheathed_12in: ``(K,)`` True where a sheath hides the stalk at 12 in.
    """

    ids: IntArray
    range_index: IntArray
    kind: NDArray[np.str_]
    parent_id: IntArray
    base: FloatArray
    axis: FloatArray
    lean_deg: FloatArray
    length_m: FloatArray
    base_along_m: FloatArray
    taper_per_m: FloatArray
    across_ratio: FloatArray
    diameter_12in_m: FloatArray
    sheathed_12in: NDArray[np.bool_]

    @property
    def is_stalk(self) -> NDArray[np.bool_]:
        return self.kind == "stalk"

    def diameters_at(self, height_m: float) -> FloatArray:
        """``(K, 2)`` along-row and across-row diameters (m) at ``height_m`` above the ground;
        NaN where the height is beyond a stalk's or tiller's length."""
        s = height_m / self.axis[:, 2]
        along = self.base_along_m - self.taper_per_m * s
        d = np.stack([along, along * self.across_ratio], -1)
        return np.where(((s >= 0) & (s <= self.length_m))[:, None], d, np.nan)


@dataclass(frozen=True)
class RangeTable:
    """``ground_truth/ranges.csv``: ``(R,)`` index, ``(R, 2)`` x start / end (m), ``(R,)``
    stalk counts (tillers not counted) and tiller counts."""

    index: IntArray
    x_m: FloatArray
    stalks: IntArray
    tillers: IntArray


@dataclass(frozen=True)
class FrameBoxes:
    """One frame's visible instances in the left image: ``(B,)`` ids, kinds, ``(B, 4)``
    pixel-edge boxes ``x0 y0 x1 y1`` and ``(B,)`` visible pixel counts."""

    ids: IntArray
    kind: NDArray[np.str_]
    boxes: IntArray
    pixels: IntArray

    @property
    def stalks(self) -> FrameBoxes:
        """The stalk boxes only (tillers left out)."""
        keep = self.kind == "stalk"
        return FrameBoxes(self.ids[keep], self.kind[keep], self.boxes[keep], self.pixels[keep])


_NO_BOXES = FrameBoxes(np.zeros(0, np.int64), np.zeros(0, "<U6"), np.zeros((0, 4), np.int64),
                       np.zeros(0, np.int64))


@dataclass(frozen=True)
class StalkTruth:
    """The truth of a stalk-field episode (:func:`read_stalk_truth`).

    Attributes:
        stalks: every stalk and tiller.
        ranges: the ranges and their counts.
        boxes: frame index -> the frame's boxes (frames without a visible instance absent;
            use :meth:`frame_boxes`).
        frames: frames in the episode.
        base_from_optical: the mount, ``T_base_leftoptical``.
        baseline_m: stereo baseline.
    """

    stalks: StalkTable
    ranges: RangeTable
    boxes: Mapping[int, FrameBoxes]
    frames: int
    base_from_optical: SE3
    baseline_m: float

    def frame_boxes(self, index: int) -> FrameBoxes:
        """Boxes of frame ``index`` (empty when nothing is visible)."""
        if not 0 <= index < self.frames:
            raise DataFormatError(f"frame {index}: expected 0..{self.frames - 1}")
        return self.boxes.get(index, _NO_BOXES)


def _read_table(path: Path, columns: tuple[str, ...], what: str) -> list[list[str]]:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None or tuple(header) != columns:
                raise DataFormatError(f"{path}: expected header {','.join(columns)}")
            rows = []
            for line_no, row in enumerate(reader, start=2):
                if len(row) != len(columns):
                    raise DataFormatError(f"{path}: line {line_no}: expected {len(columns)} values, "
                                          f"got {len(row)}")
                rows.append(row)
    except FileNotFoundError as err:
        raise DataFormatError(f"{path}: {what} not found (not a stalk-field episode?)") from err
    return rows


def _numbers(path: Path, rows: list[list[str]], cols: list[int]) -> FloatArray:
    """``(len(rows), len(cols))`` floats of the given columns (nan allowed)."""
    out = np.empty((len(rows), len(cols)))
    for i, row in enumerate(rows):
        try:
            out[i] = [float(row[c]) for c in cols]
        except ValueError as err:
            raise DataFormatError(f"{path}: line {i + 2}: non-numeric value") from err
    return out


def _kinds(path: Path, rows: list[list[str]], col: int) -> NDArray[np.str_]:
    for i, r in enumerate(rows):
        if r[col] not in KINDS:
            raise DataFormatError(f"{path}: line {i + 2}: kind '{r[col]}', expected stalk or tiller")
    return np.array([r[col] for r in rows], dtype="<U6")


def read_stalk_truth(episode_dir: str | os.PathLike[str]) -> StalkTruth:
    """Read the truth of a stalk-field episode folder (module docstring).

    Raises:
        DataFormatError: a missing file, a wrong header, a short row or a non-numeric value
            (naming the file and line).
    """
    ep = Path(episode_dir)
    truth = ep / layout.TRUTH_DIR
    scene_path = ep / layout.SCENE_FILE
    try:
        scene = yaml.safe_load(scene_path.read_text(encoding="utf-8"))
        mount = np.asarray(scene["mount"]["base_from_optical"], np.float64)
        frames, baseline = int(scene["frames"]), float(scene["stereo_baseline_m"])
    except FileNotFoundError as err:
        raise DataFormatError(f"{scene_path}: scene file not found (not a stalk-field episode?)") from err
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        raise DataFormatError(f"{scene_path}: expected mount.base_from_optical (4x4), frames and "
                              "stereo_baseline_m") from err
    if mount.shape != (4, 4):
        raise DataFormatError(f"{scene_path}: mount.base_from_optical: expected 4x4, got {mount.shape}")

    path = truth / STALKS_FILE
    rows = _read_table(path, STALK_COLUMNS, "stalk table")
    c = {name: i for i, name in enumerate(STALK_COLUMNS)}
    num = _numbers(path, rows, [i for name, i in c.items() if name != "kind"])
    col = {name: num[:, j] for j, name in enumerate(n for n in STALK_COLUMNS if n != "kind")}
    k = len(rows)
    stalks = StalkTable(
        ids=col["id"].astype(np.int64), range_index=col["range"].astype(np.int64),
        kind=_kinds(path, rows, c["kind"]), parent_id=col["parent_id"].astype(np.int64),
        base=np.stack([col["x_m"], col["y_m"], np.zeros(k)], -1),
        axis=np.stack([col["axis_x"], col["axis_y"], col["axis_z"]], -1), lean_deg=col["lean_deg"],
        length_m=col["length_m"], base_along_m=col["base_along_mm"] / 1000,
        taper_per_m=col["taper_mm_per_m"] / 1000, across_ratio=col["across_ratio"],
        diameter_12in_m=np.stack([col["along_12in_mm"], col["across_12in_mm"]], -1) / 1000,
        sheathed_12in=col["sheathed_12in"] > 0)

    path = truth / RANGES_FILE
    rows = _read_table(path, RANGE_COLUMNS, "range table")
    num = _numbers(path, rows, list(range(len(RANGE_COLUMNS))))
    ranges = RangeTable(num[:, 0].astype(np.int64), num[:, 1:3], num[:, 3].astype(np.int64),
                        num[:, 4].astype(np.int64))

    path = truth / BOXES_FILE
    rows = _read_table(path, BOX_COLUMNS, "box table")
    cells: IntArray = _numbers(path, rows, [0, 1, 3, 4, 5, 6, 7]).astype(np.int64)
    kinds = _kinds(path, rows, 2)
    boxes: dict[int, FrameBoxes] = {}
    if len(rows):
        frame = cells[:, 0]
        for f in np.unique(frame):
            sel = frame == f
            boxes[int(f)] = FrameBoxes(cells[sel, 1], kinds[sel], cells[sel, 2:6], cells[sel, 6])
    return StalkTruth(stalks, ranges, boxes, frames, SE3.from_matrix(mount), baseline)


__all__ = ["StalkFieldSpec", "StalkField", "StalkFieldSummary", "StalkTruth", "StalkTable", "RangeTable",
           "FrameBoxes", "build_stalk_field", "simulate_stalk_field", "read_stalk_truth", "instance_boxes",
           "BOX_COLUMNS", "STALK_COLUMNS", "RANGE_COLUMNS"]
