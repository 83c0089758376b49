"""The ``agrivision`` command line: a thin front-end over the library.

Commands parse options, call library functions and print results; no algorithm lives here.
A user mistake (an :class:`~agrivision.errors.AgrivisionError`) is printed as one line on
stderr with exit code 2, never as a traceback. Heavy imports are deferred into commands so
``agrivision --help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from agrivision import __version__
from agrivision.errors import AgrivisionError, ConfigError

#: Exit code for user mistakes (bad files, parameters), as for command-line usage errors.
EXIT_USER_ERROR = 2


class _UserErrorsAsOneLine(TyperGroup):
    """Turn domain errors raised anywhere below into ``agrivision: error: ...`` and exit 2."""

    def invoke(self, ctx: Any) -> Any:
        from pydantic import ValidationError

        try:
            return super().invoke(ctx)
        except AgrivisionError as err:
            message = " ".join(str(err).split())  # one line, whatever the message holds
        except ValidationError as err:  # a parameter that a config model rejects
            problem = err.errors()[0]
            key = ".".join(str(part) for part in problem["loc"]) or err.title
            message = f"{key}: {problem['msg']} (got {problem.get('input')!r})"
        typer.echo(f"agrivision: error: {message}", err=True)
        raise typer.Exit(EXIT_USER_ERROR) from None


app = typer.Typer(
    cls=_UserErrorsAsOneLine,
    help="Perception for agricultural robots: crop rows, greenhouse maps, stalks, crop lines.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)
config_app = typer.Typer(help="Show and check configuration files.", no_args_is_help=True)
app.add_typer(config_app, name="config")
sim_app = typer.Typer(help="Simulate crop-row fields with exact ground truth.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")
rows_app = typer.Typer(help="Crop rows from NIR + depth (seed 4).", no_args_is_help=True)
app.add_typer(rows_app, name="rows")
experiment_app = typer.Typer(help="Reproduce the papers' tables; each writes DIR/metrics.json.",
                             no_args_is_help=True)
app.add_typer(experiment_app, name="experiment")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"agrivision {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """agrivision: robot-supervised crop rows, NIR+depth crop lines, greenhouse maps, stalks."""


# --------------------------------------------------------------------------- info
@app.command()
def info(
    path: Annotated[Path, typer.Argument(help="A rosbag (rosbag1 .bag, rosbag2 folder or its "
                                         ".mcap/.db3), a camera calibration or a row map.")],
    topic: Annotated[list[str] | None, typer.Option("--topic", "-t", help="Only these bag "
                                                    "topics (repeatable); each must exist.")] = None,
    check: Annotated[bool, typer.Option("--check", help="Decode every message of the selected "
                                        "topics and report the first invalid one.")] = False,
    camera_info: Annotated[str | None, typer.Option("--camera-info", help="With --check: "
                                                    "compare each image's size with this "
                                                    "CameraInfo topic.")] = None,
) -> None:
    """Describe a data file: topics, types, counts, rates and duration of a bag (like
    ``ros2 bag info``), intrinsics of a calibration, rows of a row map.

    Examples:
        agrivision info episode/bag
        agrivision info episode/bag -t /camera/image_raw --check --camera-info /camera/camera_info
        agrivision info realsense_model.xml
        agrivision info field.geojson
    """
    from agrivision.io.detect import DataKind, detect_kind

    kind = detect_kind(path)
    if kind is not DataKind.BAG and (topic or check or camera_info):
        raise ConfigError(f"{path}: --topic, --check and --camera-info apply to bags only")
    if kind is DataKind.BAG:
        from agrivision.io.bags import bag_info, format_bag_info

        summary = bag_info(path)
        if topic:
            from dataclasses import replace

            summary = replace(summary, topics=tuple(summary.topic(name) for name in topic))
        typer.echo(format_bag_info(summary))
        if check:
            from agrivision.io.check import check_bag

            result = check_bag(path, topic, camera_info)
            typer.echo(f"check: {sum(result.messages.values())} messages decoded, all valid")
            for name, count in result.frames_checked.items():
                typer.echo(f"check: {count} images on {name} match the size of {camera_info}")
    elif kind is DataKind.CALIBRATION:
        from agrivision.geometry import PinholeCamera

        cam = PinholeCamera.from_file(path)
        typer.echo(f"camera:      {path}")
        typer.echo(f"size:        {cam.width} x {cam.height} px")
        typer.echo(f"focal:       fx={cam.fx:.3f} fy={cam.fy:.3f} px")
        typer.echo(f"principal:   cx={cam.cx:.3f} cy={cam.cy:.3f} px")
        typer.echo(f"distortion:  plumb_bob {list(cam.distortion)}")
    else:
        from agrivision.io.rowmap import read_rowmap

        rowmap = read_rowmap(path)
        typer.echo(f"row map:     {path}")
        typer.echo(f"rows:        {len(rowmap.rows)}")
        if rowmap.origin is not None:
            o = rowmap.origin
            typer.echo(f"origin:      lat {o.lat0:.8f} lon {o.lon0:.8f} alt {o.alt0:.3f} m")
        import numpy as np

        for row in rowmap.rows:
            length = float(np.linalg.norm(np.diff(row.points[:, :2], axis=0), axis=1).sum())
            typer.echo(f"  row {row.row_id:>3}: {len(row.points):>4} points, {length:7.2f} m, "
                       f"crop width {row.crop_width_m:.3f} m")


# --------------------------------------------------------------------------- config
@config_app.command("dump")
def config_dump(
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Write to this file "
                                             "instead of stdout.")] = None,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="Resolve this YAML "
                                                "on top of the defaults first.")] = None,
) -> None:
    """Print the configuration (defaults from the papers, or a resolved YAML file).

    Example: agrivision config dump -o my.yaml
    """
    from agrivision.config import dump_config, load_config, write_resolved_config

    resolved = load_config(config)
    if out is None:
        typer.echo(dump_config(resolved), nl=False)
    else:
        write_resolved_config(out.parent, resolved, name=out.name)
        typer.echo(f"wrote {out}")


@config_app.command("check")
def config_check(config: Annotated[Path, typer.Argument(help="YAML file to validate.")]) -> None:
    """Validate a YAML config; prints the first problem with its key, exit 2 when invalid."""
    from agrivision.config import load_config

    load_config(config)
    typer.echo(f"{config}: ok")


# --------------------------------------------------------------------------- sim
@sim_app.command("presets")
def sim_presets() -> None:
    """List the simulation presets."""
    from agrivision.sim.presets import PRESETS

    width = max(len(name) for name in PRESETS)
    for name, preset in PRESETS.items():
        typer.echo(f"{name:<{width}}  {preset.drive:<8}  {preset.description}")


def _parse_overrides(items: list[str]) -> dict[str, object]:
    import yaml

    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--field '{item}': expected KEY=VALUE, e.g. lane_spacing_m=1.25")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as err:
            raise ConfigError(f"--field '{item}': the value is not valid YAML") from err
    return out


@sim_app.command("field")
def sim_field(
    out: Annotated[Path, typer.Option("--out", "-o", help="Episode folder to write.")],
    preset: Annotated[str, typer.Option(help="Preset name (see `agrivision sim presets`).")]
    = "strawberry-straight",
    frames: Annotated[int, typer.Option(help="Camera frames (6 fps).")] = 20,
    seed: Annotated[int, typer.Option(help="Random seed: same seed, same bytes.")] = 0,
    row: Annotated[int | None, typer.Option(help="Row to follow (default: middle).")] = None,
    backwards: Annotated[bool, typer.Option(help="Drive the row in -x direction.")] = False,
    lane_spacing: Annotated[float | None, typer.Option(help="Override the lane spacing (m).")]
    = None,
    field: Annotated[list[str] | None, typer.Option("--field", help="Override a field "
                                                    "parameter, KEY=VALUE (repeatable).")] = None,
    stereo_baseline: Annotated[float | None, typer.Option(help="Also render a right camera "
                                                          "this far to the right (m).")] = None,
    preview: Annotated[bool, typer.Option(help="Write preview.png, a contact sheet.")] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace a non-empty output folder.")] = False,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (camera, "
                                                "mount, GNSS).")] = None,
) -> None:
    """Simulate a drive along a crop row and write it as rosbag2 + GeoJSON + ground truth.

    Examples:
        agrivision sim field --preset strawberry-slalom --frames 60 --seed 1 --out runs/slalom
        agrivision sim field --preset carrot --field weed_density_per_m2=10 --preview -o runs/c
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from agrivision.config import load_config
    from agrivision.io.episode import PREVIEW_FILE
    from agrivision.io.masks import write_image
    from agrivision.sim.episode import EpisodeSpec, simulate_episode
    from agrivision.sim.preview import contact_sheet

    overrides = _parse_overrides(field or [])
    if lane_spacing is not None:
        overrides["lane_spacing_m"] = lane_spacing
    if frames < 1:
        raise ConfigError(f"--frames: expected at least 1 frame, got {frames}")
    spec = EpisodeSpec(preset=preset, frames=frames, seed=seed, row=row,
                       direction=-1 if backwards else 1, stereo_baseline_m=stereo_baseline,
                       field_overrides=overrides)
    spec.resolved_preset()  # fail on a bad preset / parameter before any output is made
    cfg = load_config(config)
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), transient=True) as bar:
        task = bar.add_task(f"rendering {preset}", total=frames)
        summary, renderings = simulate_episode(
            spec, out, cfg, overwrite=overwrite, keep_renderings=preview,
            progress=lambda done, total: bar.update(task, completed=done))
    if preview:
        write_image(out / PREVIEW_FILE, contact_sheet(renderings))
    typer.echo(f"wrote {summary.frames} frames of {preset} (row {summary.row}, "
               f"{summary.triangles} triangles) to {out}")


# --------------------------------------------------------------------------- label
@app.command()
def label(
    bag: Annotated[Path, typer.Argument(help="Bag with images, CameraInfo, GNSS fix and heading.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
    rowmap: Annotated[Path | None, typer.Option(help="Surveyed row map (GeoJSON / CSV).")] = None,
    image_topic: Annotated[str, typer.Option(help="Image topic.")] = "/camera/color/image_raw",
    camera_info_topic: Annotated[str, typer.Option(help="CameraInfo topic.")]
    = "/camera/color/camera_info",
    calibration: Annotated[Path | None, typer.Option(help="Camera calibration file instead of "
                                                     "the CameraInfo topic.")] = None,
    gnss_topic: Annotated[str, typer.Option(help="NavSatFix topic.")] = "/gnss/fix",
    heading_topic: Annotated[str, typer.Option(help="Dual-antenna heading (Imu) topic.")]
    = "/gnss/heading",
    imu_topic: Annotated[str, typer.Option(help="IMU topic for --attitude imu.")] = "/imu/data",
    without_gnss: Annotated[bool, typer.Option(help="Assume perfect alignment with the row "
                                               "(seed 1's ablation).")] = False,
    attitude: Annotated[str, typer.Option(help="'none' (flat, as seed 1) or 'imu' (IMU roll / "
                                          "pitch relative to the surveyed ground).")] = "none",
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (mount, "
                                                "field model, GNSS lever arm).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace a non-empty output folder.")] = False,
) -> None:
    """Automatic crop-row labels (seed 1 Sec. III-A): one PNG mask per image, colour
    overlays and labels.csv (timestamp, lateral offset, yaw deviation, pose source).

    Example: agrivision label runs/slalom/bag --rowmap runs/slalom/rowmap.geojson -o runs/labels
    """
    import csv
    import io

    from rich.progress import Progress

    from agrivision.config import load_config, write_resolved_config
    from agrivision.geometry import PinholeCamera
    from agrivision.io.atomic import write_text_atomic
    from agrivision.io.masks import overlay, write_image, write_mask_png
    from agrivision.io.rowmap import read_rowmap
    from agrivision.rowfollow.labelling import LabelRun, LabelTopics
    from agrivision.sim.episode import prepare_output

    cfg = load_config(config)
    rows = read_rowmap(rowmap) if rowmap is not None else None
    camera = PinholeCamera.from_file(calibration) if calibration is not None else None
    topics = LabelTopics(image=image_topic, camera_info=None if camera else camera_info_topic,
                         gnss=gnss_topic, heading=heading_topic, imu=imu_topic)
    run = LabelRun(bag, rows, cfg, topics, use_gnss=not without_gnss, attitude=attitude,  # type: ignore[arg-type]
                   camera=camera)
    if out.is_dir() and any(out.iterdir()) and not overwrite:  # fail before any work
        raise ConfigError(f"{out}: output folder exists and is not empty (use --overwrite)")
    table = io.StringIO()
    writer = csv.writer(table, lineterminator="\n")
    writer.writerow(["frame", "stamp_ns", "lateral_offset_m", "yaw_deviation_rad", "roll_rad",
                     "pitch_rad", "row_id", "pose_source"])
    done = 0
    with Progress(transient=True) as bar:
        task = bar.add_task("labelling", total=None)
        for lab in run:
            if done == 0:  # the output appears only once a frame could be labelled
                prepare_output(out, overwrite)
                write_resolved_config(out, cfg)
            name = f"{lab.index:06d}"
            write_mask_png(out / "masks" / f"{name}.png", lab.mask)
            write_image(out / "overlays" / f"{name}.jpg", overlay(lab.image, lab.mask))
            writer.writerow([lab.index, lab.stamp_ns, f"{lab.lateral_offset_m:.6f}",
                             f"{lab.heading_deviation_rad:.8f}", f"{lab.roll_rad:.8f}",
                             f"{lab.pitch_rad:.8f}", lab.row_id, lab.source])
            done += 1
            bar.update(task, advance=1)
    for i, t, reason in run.skipped:
        typer.echo(f"skipped frame {i} ({t} ns): {reason}", err=True)
    if done == 0:
        raise ConfigError(f"{bag}: no frame could be labelled (first reason: "
                          f"{run.skipped[0][2] if run.skipped else 'no images'})")
    write_text_atomic(out / "labels.csv", table.getvalue())
    if run.skipped:
        lines = [f"{i},{t},{reason}" for i, t, reason in run.skipped]
        write_text_atomic(out / "skipped.csv", "frame,stamp_ns,reason\n" + "\n".join(lines) + "\n")
    typer.echo(f"labelled {done} frames -> {out}")


# --------------------------------------------------------------------------- guide
@app.command()
def guide(
    source: Annotated[Path, typer.Argument(help="A folder of PNG class masks, or a bag with a "
                                           "mask topic (mono8 Image).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (guidance.csv).")],
    camera: Annotated[Path | None, typer.Option(help="Calibration of the full-size camera; scaled "
                                                "to the mask size.")] = None,
    topic: Annotated[str, typer.Option(help="Mask topic when SOURCE is a bag.")] = "/labels/mask",
    camera_info_topic: Annotated[str | None, typer.Option(help="CameraInfo topic in the bag "
                                                          "(instead of --camera).")] = None,
    fps: Annotated[float, typer.Option(help="Frame rate of a mask folder (for --filter).")] = 6.0,
    filter: Annotated[bool, typer.Option("--filter", help="Constant-velocity Kalman filter over "
                                         "frames (off: seed 1's per-frame estimates).")] = False,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (mount, "
                                                "guidance).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace a non-empty output folder.")] = False,
) -> None:
    """Heading deviation and lateral offset of the robot from crop-row masks (seed 1 Sec. III-C).

    Example: agrivision guide runs/labels/masks --camera realsense_model.xml -o runs/guidance
    """
    import csv
    import io

    from agrivision.config import load_config, write_resolved_config
    from agrivision.errors import DataFormatError
    from agrivision.geometry import PinholeCamera
    from agrivision.io.atomic import write_text_atomic
    from agrivision.io.detect import DataKind, detect_kind
    from agrivision.io.masks import read_mask_png
    from agrivision.rowfollow.guidance import GuidanceEstimator, RowKalmanFilter
    from agrivision.sim.episode import prepare_output

    if not fps > 0:
        raise ConfigError(f"--fps: expected a frame rate > 0, got {fps}")
    cfg = load_config(config)
    full = PinholeCamera.from_file(camera) if camera is not None else None
    items: list[tuple[str, int | None, object]] = []  # (name, stamp, mask or error)
    if source.is_dir() and _kind_or_none(source) is not DataKind.BAG:
        files = sorted(source.glob("*.png"))
        if not files:
            raise DataFormatError(f"{source}: no PNG masks in the folder")
        for path in files:
            try:
                items.append((path.name, None, read_mask_png(path)))
            except DataFormatError as err:
                items.append((path.name, None, err))
    else:
        detect_kind(source)  # a clear error when the path is neither
        from agrivision.io.bags import BagReader, ImageMsg

        with BagReader(source) as bag:
            if full is None and camera_info_topic is not None:
                full = bag.read_camera_info(camera_info_topic).camera
            for k, msg in enumerate(bag.messages(topic)):
                if isinstance(msg, ImageMsg):
                    items.append((f"{k:06d}", msg.timestamp_ns, msg.image))
    if full is None:
        raise ConfigError("guide: a camera is needed (--camera FILE or --camera-info-topic)")
    prepare_output(out, overwrite)
    write_resolved_config(out, cfg)
    estimators: dict[tuple[int, int], GuidanceEstimator] = {}
    kalman = RowKalmanFilter(cfg.guidance.filter) if filter else None
    table = io.StringIO()
    writer = csv.writer(table, lineterminator="\n")
    writer.writerow(["frame", "stamp_ns", "heading_deviation_rad", "lateral_offset_m", "ok",
                     "n_points", "inlier_ratio", "reason"])
    skipped, previous_stamp = [], None
    for name, stamp, mask in items:
        if isinstance(mask, Exception):
            skipped.append((name, " ".join(str(mask).split())))
            continue
        h, w = mask.shape[:2]  # type: ignore[attr-defined]
        if (w, h) not in estimators:
            estimators[(w, h)] = GuidanceEstimator(full.scaled(w, h), cfg.mount.to_mount(), cfg.guidance)
        try:
            est = estimators[(w, h)].estimate(mask)  # type: ignore[arg-type]
        except DataFormatError as err:
            skipped.append((name, f"{source / name if stamp is None else source}: {err}"))
            continue
        if kalman is not None:
            dt = 1.0 / fps if stamp is None or previous_stamp is None else (stamp - previous_stamp) / 1e9
            est = kalman.update(est, dt if dt > 0 else 1.0 / fps)
            previous_stamp = stamp
        writer.writerow([name, "" if stamp is None else stamp, f"{est.heading_deviation_rad:.8f}",
                         f"{est.lateral_offset_m:.6f}", int(est.ok), est.n_points,
                         f"{est.inlier_ratio:.4f}", est.reason])
    write_text_atomic(out / "guidance.csv", table.getvalue())
    typer.echo(f"guidance for {len(items) - len(skipped)} masks -> {out / 'guidance.csv'}")
    for name, reason in skipped:
        typer.echo(f"skipped {name}: {reason}", err=True)
    if len(skipped) == len(items):
        raise ConfigError(f"{source}: no usable mask ({skipped[0][1] if skipped else 'none found'})")


def _kind_or_none(path: Path) -> object:
    """:func:`detect_kind`, or None where the path is not a known kind (e.g. a mask folder)."""
    from agrivision.io.detect import detect_kind

    try:
        return detect_kind(path)
    except AgrivisionError:
        return None


# --------------------------------------------------------------------------- rows detect
@rows_app.command("detect")
def rows_detect(
    bag: Annotated[Path, typer.Argument(help="Bag with NIR (and depth, or RGB) images and CameraInfo.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
    method: Annotated[str, typer.Option(help="'ransac' (per frame) or 'pf' (cascaded particle "
                                        "filter over frames, uses odometry).")] = "pf",
    input: Annotated[str, typer.Option("--input", help="Segmentation: nird (NIR x height, "
                                       "needs depth), nir, exg (RGB) or ndvi.")] = "nird",
    nir_topic: Annotated[str, typer.Option(help="NIR image topic.")] = "/camera/nir/image_raw",
    depth_topic: Annotated[str, typer.Option(
        help="Depth topic (32FC1 m / 16UC1 mm, or compressedDepth).")] = "/camera/depth/image_raw",
    rgb_topic: Annotated[str, typer.Option(help="RGB topic (exg).")] = "/camera/color/image_raw",
    camera_info_topic: Annotated[str, typer.Option(help="CameraInfo topic.")] = "/camera/color/camera_info",
    odom_topic: Annotated[str, typer.Option(help="Odometry topic (pf).")] = "/odom",
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (vegetation, "
                                                "ransac, particle_filter, mount).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace a non-empty output folder.")] = False,
) -> None:
    """Crop lines per frame (seed 4): rows.csv (r, theta, d, heading deviation, lateral offset)
    and top-view overlays of the segmented ground grid with the detected rows.

    Example: agrivision rows detect runs/carrot/bag --method pf --input nird -o runs/lines
    """
    import csv
    import io

    from rich.progress import Progress

    from agrivision.config import load_config, write_resolved_config
    from agrivision.croplines.preview import grid_overlay
    from agrivision.croplines.runner import CropLineRun, LineTopics
    from agrivision.io.atomic import write_text_atomic
    from agrivision.io.masks import write_image
    from agrivision.sim.episode import prepare_output

    cfg = load_config(config, overrides={"vegetation": {"method": input}})
    run = CropLineRun(bag, cfg, method, LineTopics(nir_topic, depth_topic, rgb_topic,  # type: ignore[arg-type]
                                                   camera_info_topic, odom_topic))
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise ConfigError(f"{out}: output folder exists and is not empty (use --overwrite)")
    table = io.StringIO()
    writer = csv.writer(table, lineterminator="\n")
    writer.writerow(["frame", "stamp_ns", "r_m", "theta_rad", "d_m", "heading_deviation_rad",
                     "lateral_offset_m", "found"])
    done = 0
    with Progress(transient=True) as bar:
        task = bar.add_task(f"crop lines ({method}, {input})", total=None)
        for rows in run:
            if done == 0:
                prepare_output(out, overwrite)
                write_resolved_config(out, cfg)
            writer.writerow([rows.index, rows.stamp_ns, f"{rows.r:.5f}", f"{rows.theta:.6f}",
                             f"{rows.d:.5f}", f"{rows.heading_deviation_rad:.6f}",
                             f"{rows.lateral_offset_m:.5f}", int(rows.found)])
            write_image(out / "overlays" / f"{rows.index:06d}.png",
                        grid_overlay(rows.segmentation, rows.r, rows.theta, rows.d))
            done += 1
            bar.update(task, advance=1)
    for i, t, reason in run.skipped:
        typer.echo(f"skipped frame {i} ({t} ns): {reason}", err=True)
    if done == 0:
        raise ConfigError(f"{bag}: no frame could be processed (first reason: "
                          f"{run.skipped[0][2] if run.skipped else 'no images'})")
    write_text_atomic(out / "rows.csv", table.getvalue())
    typer.echo(f"crop lines for {done} frames -> {out / 'rows.csv'}")


# --------------------------------------------------------------------------- learn (seed 1 CNN)
@app.command()
def train(
    images: Annotated[Path, typer.Option(help="Folder of training images.")],
    masks: Annotated[Path, typer.Option(help="Folder of PNG masks (or Labelme JSON) by stem.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Run folder (last.pt, best.pt, history.csv).")],
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config; its train "
                                                "section is the base the options below override.")]
    = None,
    model: Annotated[str | None, typer.Option(help="segnet-resnet50 (default) | lraspp-mobilenetv3 | "
                                              "tiny-unet")] = None,
    epochs: Annotated[int | None, typer.Option(help="Most epochs (early stopping on validation "
                                               "loss; default 30).")] = None,
    input_size: Annotated[tuple[int, int] | None, typer.Option(help="Network input H W (default 360 640).")]
    = None,
    output_size: Annotated[tuple[int, int] | None, typer.Option(help="Network output H W (default 176 320).")]
    = None,
    optimizer: Annotated[str | None, typer.Option(help="adadelta (seed 1, default) or adam.")] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed (default 0).")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from OUT/last.pt.")] = False,
) -> None:
    """Train a crop-row segmentation CNN (seed 1 Sec. III-B: cross-entropy ignoring class 0,
    Adadelta, 20 % validation split, early stopping on the lowest validation loss).

    Masks that cannot be used (corrupt, wrong size, unknown class ids) are skipped and listed.
    The resolved training config is written to OUT/train_config.yaml.

    Example: agrivision train --images runs/imgs --masks runs/labels/masks --model tiny-unet -o runs/cnn
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from agrivision.config import load_config, write_resolved_config
    from agrivision.learn.data import SegmentationDataset, split_train_val
    from agrivision.learn.train import LAST_CHECKPOINT
    from agrivision.learn.train import train as run_training

    options = {"model": model, "epochs": epochs, "input_size": input_size,
               "output_size": output_size, "optimizer": optimizer, "seed": seed}
    given = {k: v for k, v in options.items() if v is not None}
    cfg = load_config(config, {"train": given} if given else None).train
    dataset = SegmentationDataset(images, masks, size=cfg.input_size, mask_size=cfg.output_size,
                                  augment=True, seed=cfg.seed, num_classes=cfg.num_classes)
    for name in dataset.skipped:
        typer.echo(f"skipped {name}: no mask", err=True)
    for _, reason in dataset.drop_invalid():
        typer.echo(f"skipped {reason}", err=True)
    if len(dataset.image_sizes) == 1:  # remembered, so segment can refuse other cameras
        cfg = cfg.model_copy(update={"image_size": next(iter(dataset.image_sizes))})
    train_ds, val_ds = split_train_val(dataset, seed=cfg.seed)
    out.mkdir(parents=True, exist_ok=True)
    if not (resume and (out / LAST_CHECKPOINT).is_file()):  # a resume checks last.pt first
        write_resolved_config(out, cfg, name="train_config.yaml")
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[scores]}"), TimeRemainingColumn()) as bar:
        task = bar.add_task(f"training {cfg.model}", total=cfg.epochs, scores="")

        def report(r: dict[str, Any]) -> None:
            scores = (f"train loss {r['train_loss']:.4f}, val loss {r['val_loss']:.4f}, "
                      f"val mIoU {r['val_miou']:.3f}")
            bar.console.print(f"epoch {int(r['epoch'])}: {scores} (best epoch {r['best_epoch']})")
            bar.update(task, completed=int(r["epoch"]), scores=scores)

        result = run_training(cfg, train_ds, val_ds, out, resume=resume, progress=report)
        bar.update(task, total=len(result.history), completed=len(result.history))
    write_resolved_config(out, cfg, name="train_config.yaml")
    stop = "stopped early, " if result.stopped_early else ""
    typer.echo(f"{stop}best epoch {result.best_epoch} -> {result.best_path}")


@app.command()
def segment(
    checkpoint: Annotated[Path, typer.Argument(help="best.pt (torch) or model.onnx (--backend onnx).")],
    images: Annotated[Path, typer.Argument(help="Folder of images, or a bag (--topic).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder of masks.")],
    backend: Annotated[str, typer.Option(help="torch or onnx (ONNX Runtime).")] = "torch",
    topic: Annotated[str, typer.Option(help="Image topic of a bag.")] = "/camera/color/image_raw",
    resize: Annotated[bool, typer.Option(help="Resample images whose size differs from the images "
                                         "the model was trained on (otherwise refused).")] = False,
) -> None:
    """Segment images with a trained model; one PNG mask per image (model output size).

    Images are resized to the network input as in training. Images of another size than the
    training images (recorded in the checkpoint / ONNX file) are refused unless --resize:
    a model trained on one camera's 640x480 frames says little about another camera's 1280x720.
    """
    from agrivision.io.detect import DataKind
    from agrivision.io.masks import read_image, write_mask_png
    from agrivision.learn.data import check_image_size

    if backend not in ("torch", "onnx"):
        raise ConfigError(f"--backend: expected torch or onnx, got '{backend}'")
    run, trained_size = _segmenter(checkpoint, backend)
    if images.is_dir() and _kind_or_none(images) is not DataKind.BAG:
        named = [(p.stem, read_image(p)) for p in sorted(images.iterdir())
                 if p.suffix.lower() in (".png", ".jpg", ".jpeg")]
    else:
        from agrivision.io.bags import BagReader, ImageMsg

        with BagReader(images) as bag:
            named = [(f"{k:06d}", m.image) for k, m in enumerate(bag.messages(topic))
                     if isinstance(m, ImageMsg)]
    if not named:
        raise ConfigError(f"{images}: no images found")
    if not resize:
        for name, image in named:  # all checked before any mask is written
            check_image_size(image.shape, trained_size, f"{images} ({name}, {checkpoint.name})")
    for name, image in named:
        write_mask_png(out / f"{name}.png", run(image[None])[0])
    typer.echo(f"segmented {len(named)} images -> {out}")


def _segmenter(checkpoint: Path, backend: str) -> tuple[Any, tuple[int, int] | None]:
    """``(segment(batch) -> masks, size of the training images or None)`` of a model file."""
    if backend == "onnx":
        from agrivision.learn.onnx import OnnxSegmenter

        onnx_model = OnnxSegmenter(checkpoint)
        return onnx_model, onnx_model.image_size
    from agrivision.learn.train import load_checkpoint, predict

    net, meta = load_checkpoint(checkpoint)
    cfg = meta["config"]
    return (lambda batch: predict(net, batch, input_size=cfg.input_size)), cfg.image_size


@app.command("export-onnx")
def export_onnx_command(
    checkpoint: Annotated[Path, typer.Argument(help="Checkpoint (best.pt).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="model.onnx to write.")],
) -> None:
    """Export a trained model to ONNX (opset 18, one self-contained file) for ONNX Runtime."""
    from agrivision.learn.onnx import export_onnx

    info = export_onnx(checkpoint, out)
    typer.echo(f"wrote {info.path} ({info.exporter} exporter)")


# --------------------------------------------------------------------------- experiments
def _echo_lines(lines: Any) -> None:
    for line in lines:
        typer.echo(line)


OutOption = Annotated[Path, typer.Option("--out", "-o", help="Output folder.")]
QuickOption = Annotated[bool, typer.Option(help="Small images, few frames (a few minutes at most).")]
SeedOption = Annotated[int, typer.Option(help="Simulation seed (>= 0).")]


#: Simulated experiments that take only --out, --quick and --seed: name -> (module, help).
SIMULATED_EXPERIMENTS = {
    "label-quality": ("label_quality", "Seed 1 Table I: mIoU of automatic labels vs truth, "
                      "straight / slalom, with / without GNSS."),
    "guidance-labels": ("guidance_labels", "Seed 1 Table III without a CNN: yaw / lateral MAE from "
                        "truth masks and automatic labels."),
    "crop-lines": ("crop_lines", "Seed 4 Table 1: detection rates of RANSAC and the particle filter "
                   "on simulated fields."),
    "semantic-map": ("semantic_map", "Seed 2 Tables III / IV: voxel label histograms refined by the robot's "
                     "traversal in a simulated greenhouse, vs the true voxel classes."),
    "stalk-width": ("stalk_width", "Seed 3 width back end: SGBM + ellipses on a simulated sorghum range "
                    "vs the true diameters at 12 in."),
}


def _register_simulated(name: str, module: str, help_text: str) -> None:
    def command(out: OutOption, quick: QuickOption = False, seed: SeedOption = 0) -> None:
        import importlib

        _echo_lines(importlib.import_module(f"agrivision.experiments.{module}").run(
            out, quick=quick, seed=seed))

    command.__doc__ = help_text
    experiment_app.command(name)(command)


for _name, (_module, _help) in SIMULATED_EXPERIMENTS.items():
    _register_simulated(_name, _module, _help)


ModelOption = Annotated[str | None, typer.Option(
    help="Network (segnet-resnet50 | lraspp-mobilenetv3 | tiny-unet); default tiny-unet with "
         "--quick, else segnet-resnet50 (the paper's).")]
EpochsOption = Annotated[int | None, typer.Option(help="Most training epochs (default: 8 quick, 30 full).")]


@experiment_app.command("segmentation")
def experiment_segmentation(
    out: OutOption, quick: QuickOption = False, seed: SeedOption = 0,
    model: ModelOption = None, epochs: EpochsOption = None,
    labels: Annotated[str, typer.Option(help="Comma-separated label kinds to train on.")]
    = "auto_labels,gt_labels,without_gnss_labels",
) -> None:
    """Seed 1 Table II: CNN trained on automatic labels vs ground truth vs labels without GNSS."""
    from agrivision.experiments.segmentation import run

    _echo_lines(run(out, quick=quick, seed=seed, model=model, epochs=epochs,
                    labels=[k.strip() for k in labels.split(",") if k.strip()]))


@experiment_app.command("guidance-predicted")
def experiment_guidance_predicted(
    out: OutOption, quick: QuickOption = False, seed: SeedOption = 0,
    model: ModelOption = None, epochs: EpochsOption = None,
    checkpoint: Annotated[Path | None, typer.Option(
        help="Use this CNN (e.g. a segmentation run's models/auto_labels/best.pt, same --quick "
             "and --seed) instead of training one.")] = None,
) -> None:
    """Seed 1 Table III 'predicted masks': yaw / lateral MAE from the CNN's masks."""
    from agrivision.experiments.guidance_predicted import run

    _echo_lines(run(out, quick=quick, seed=seed, model=model, epochs=epochs, checkpoint=checkpoint))


@experiment_app.command("closed-loop")
def experiment_closed_loop(
    out: OutOption, quick: QuickOption = False, seed: SeedOption = 0,
    checkpoint: Annotated[Path | None, typer.Option(help="Segment with this trained CNN (best.pt, "
                                                    "or model.onnx for ONNX Runtime) instead of "
                                                    "Excess Green + Otsu.")] = None,
    resize: Annotated[bool, typer.Option(help="Let the CNN take rendered images of another size than "
                                         "its training images.")] = False,
    depth_attitude: Annotated[bool, typer.Option(help="Project masks with the roll / pitch of the "
                                                 "ground plane fitted to the depth image.")] = False,
) -> None:
    """Closed-loop row following in the simulator: render, segment, guide, steer, move."""
    from agrivision.experiments.closed_loop import run
    from agrivision.learn.data import check_image_size

    segmenter = None
    if checkpoint is not None:
        backend = "onnx" if checkpoint.suffix.lower() == ".onnx" else "torch"
        segment_batch, trained_size = _segmenter(checkpoint, backend)

        def segmenter(rgb: Any) -> Any:
            if not resize:
                check_image_size(rgb.shape, trained_size, f"closed loop ({checkpoint})")
            return segment_batch(rgb[None])[0]

        segmenter.__name__ = f"cnn {checkpoint}"  # recorded in metrics.json
    _echo_lines(run(out, quick=quick, seed=seed, segmenter=segmenter, depth_attitude=depth_attitude))


#: Experiments on real public data: name -> (module, dataset folder, what the folder holds, help).
REAL_DATA_EXPERIMENTS = {
    "crbd": ("crbd", "crbd", "CRBD/Images, CRBD/GT data",
             "Crop Row Benchmark Dataset scored with CRDA (Vidović et al. 2016), image-space rows."),
    "crdld": ("crdld", "crdld", "CRDLDv2/Test Dataset/image, label",
              "Central crop row of CRDLD's sugar-beet photos (de Silva et al. 2023): angle, offset."),
    "middlebury": ("middlebury", "middlebury_aloe", "images/Aloe/view1.png, view5.png, disp1.png",
                   "SGBM disparity on the Middlebury 2006 Aloe plant pair vs its ground truth (seed 3)."),
    "rgbd-odometry": ("rgbd_odometry", "slambook_rgbd", "ch5/joinMap/pose.txt, color/, depth/",
                      "RGB-D odometry (ORB + PnP) on slambook's real Kinect frames vs their poses (seed 2)."),
    "cwfid": ("cwfid", "cwfid", "images/, masks/",
              "Vegetation IoU of NDVI and NIR segmentation on CWFID's red + NIR carrot images."),
}


DatasetOption = Annotated[Path | None, typer.Option(
    "--data", help="Dataset folder (default: the experiment's folder in ../shared/datasets or "
                   "$AGRIVISION_DATASETS).")]


def _register_real_data(name: str, module: str, folder: str, holds: str, help_text: str) -> None:
    def command(
        out: OutOption,
        data: DatasetOption = None,
    ) -> None:
        import importlib

        from agrivision.demo import default_datasets_root

        root = data if data is not None else default_datasets_root() / folder
        if not root.is_dir():
            raise ConfigError(f"{root}: {folder} folder not found (use --data)")
        _echo_lines(importlib.import_module(f"agrivision.experiments.{module}").run(root, out))

    command.__doc__ = (f"{help_text}\n\nData: the {folder} folder ({holds}) of ../shared/datasets "
                       "or $AGRIVISION_DATASETS, or --data.")
    experiment_app.command(name)(command)


for _name, (_module, _folder, _holds, _help) in REAL_DATA_EXPERIMENTS.items():
    _register_real_data(_name, _module, _folder, _holds, _help)


# --------------------------------------------------------------------------- demo
@app.command()
def demo(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("out/demo"),
    datasets: Annotated[Path | None, typer.Option(help="Shared datasets folder (default: "
                                                  "../shared/datasets or $AGRIVISION_DATASETS).")] = None,
) -> None:
    """Run what agrivision can show today and write it to OUT.

    Projects a metric ground grid through the real Thorvald strawberry camera of seed 1 onto
    its frame and round-trips it through a rosbag2; simulates a slalom drive (contact sheet);
    runs seed 1's automatic labels and guidance, a short closed-loop row following, seed
    4's crop lines, seed 2's traversal refinement and seed 3's stalk widths on short
    simulated runs (and SGBM on the real Middlebury pair when present), with figures and
    metrics.json. About a minute.
    """
    from agrivision.demo import run_demo

    for line in run_demo(out, datasets):
        typer.echo(line)


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except AgrivisionError as err:  # raised outside command dispatch (e.g. during parsing)
        typer.echo(f"agrivision: error: {' '.join(str(err).split())}", err=True)
        sys.exit(EXIT_USER_ERROR)


if __name__ == "__main__":
    main()
