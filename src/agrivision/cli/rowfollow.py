"""`agrivision label` and `agrivision guide` (Bakken et al. 2021): automatic labels, guidance."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from agrivision.cli._runs import OutBagOption, QuietOption, progress_bar, say
from agrivision.cli.app import app

ConfigOption = Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (topics, mount, "
                                                   "field model, GNSS, guidance).")]
OverwriteOption = Annotated[bool, typer.Option(help="Replace what an earlier agrivision run wrote in the "
                                               "output folder (other files are kept).")]


# --------------------------------------------------------------------------- label
@app.command()
def label(
    bag: Annotated[Path, typer.Argument(help="Bag (or episode folder) with images, CameraInfo, GNSS fix "
                                        "and heading.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
    rowmap: Annotated[Path | None, typer.Option(help="Surveyed row map (GeoJSON / CSV).")] = None,
    image_topic: Annotated[str | None, typer.Option(help="Image topic (default: topics.rgb).")] = None,
    camera_info_topic: Annotated[str | None, typer.Option(help="CameraInfo topic (default: "
                                                          "topics.camera_info).")] = None,
    calibration: Annotated[Path | None, typer.Option(help="Camera calibration file instead of "
                                                     "the CameraInfo topic.")] = None,
    gnss_topic: Annotated[str | None, typer.Option(help="NavSatFix topic (default: topics.gnss).")] = None,
    heading_topic: Annotated[str | None, typer.Option(help="Dual-antenna heading (Imu) topic (default: "
                                                      "topics.heading).")] = None,
    imu_topic: Annotated[str | None, typer.Option(help="IMU topic for --attitude imu (default: "
                                                  "topics.imu).")] = None,
    without_gnss: Annotated[bool, typer.Option(help="Assume perfect alignment with the row "
                                               "(the paper's ablation).")] = False,
    attitude: Annotated[str, typer.Option(help="'none' (flat, as the paper) or 'imu' (IMU roll / "
                                          "pitch relative to the surveyed ground).")] = "none",
    config: ConfigOption = None,
    overwrite: OverwriteOption = False,
    out_bag: OutBagOption = None,
    quiet: QuietOption = False,
) -> None:
    """Automatic crop-row labels (Bakken et al. 2021 Sec. III-A): one PNG mask per image, colour
    overlays and labels.csv (timestamp, lateral offset, yaw deviation, pose source).

    Example: agrivision label runs/slalom/bag --rowmap runs/slalom/rowmap.geojson -o runs/labels
    """
    from agrivision.cli._result_bag import ResultBag
    from agrivision.cli._runs import no_frame_error, record_skips, write_run_metrics
    from agrivision.config import load_config
    from agrivision.geometry import PinholeCamera
    from agrivision.io.masks import overlay
    from agrivision.io.rowmap import read_rowmap
    from agrivision.io.runs import RunWriter
    from agrivision.rowfollow.labelling import LabelRunner

    topics = {"rgb": image_topic, "camera_info": camera_info_topic, "gnss": gnss_topic,
              "heading": heading_topic, "imu": imu_topic}
    cfg = load_config(config, {"topics": {k: v for k, v in topics.items() if v is not None}})
    rows = read_rowmap(rowmap) if rowmap is not None else None
    camera = PinholeCamera.from_file(calibration) if calibration is not None else None
    runner = LabelRunner(cfg, rows, use_gnss=not without_gnss, attitude=attitude)  # type: ignore[arg-type]
    writer = RunWriter(out, overwrite=overwrite, command="label", results_name="labels.csv")
    source = runner.source(bag, camera)
    results = ResultBag(out_bag, "rgb", cfg.topics.rgb)
    with writer, results, progress_bar("labelling", quiet) as advance:
        for lab in runner.run(results.frames(source)):
            if not writer.results:
                writer.write_config(cfg)
            writer.write_mask(f"masks/{lab.name}.png", lab.mask)
            writer.write_image(f"overlays/{lab.name}.jpg", overlay(lab.image, lab.mask))
            writer.add_result({"frame": lab.index, "stamp_ns": lab.stamp_ns,
                               "lateral_offset_m": f"{lab.lateral_offset_m:.6f}",
                               "yaw_deviation_rad": f"{lab.heading_deviation_rad:.8f}",
                               "roll_rad": f"{lab.roll_rad:.8f}", "pitch_rad": f"{lab.pitch_rad:.8f}",
                               "row_id": lab.row_id, "pose_source": lab.source})
            results.input(lab.index, lab.stamp_ns)
            results.mask("mask", lab.stamp_ns, lab.mask, "label")
            results.row_pose("label", lab.stamp_ns, lab.heading_deviation_rad, lab.lateral_offset_m)
            advance()
        skipped = record_skips(writer, source.skipped, runner.skipped, dropped=source.dropped)
        if not writer.results:
            raise no_frame_error(bag, skipped, "labelled")
        write_run_metrics(writer, skipped, source.dropped)
    say(quiet, f"labelled {len(writer.results)} frames ({len(skipped)} skipped) -> {out}"
        + (f"; results bag {out_bag}" if out_bag else ""))


# --------------------------------------------------------------------------- guide
@app.command()
def guide(
    source: Annotated[Path, typer.Argument(help="A folder of PNG class masks, or a bag with a "
                                           "mask topic (mono8 Image).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (guidance.csv).")],
    camera: Annotated[Path | None, typer.Option(help="Calibration of the full-size camera; scaled "
                                                "to the mask size.")] = None,
    topic: Annotated[str | None, typer.Option(help="Mask topic when SOURCE is a bag (default: "
                                              "topics.mask).")] = None,
    camera_info_topic: Annotated[str | None, typer.Option(help="CameraInfo topic in the bag "
                                                          "(instead of --camera).")] = None,
    fps: Annotated[float, typer.Option(help="Frame rate of a mask folder (for --filter).")] = 6.0,
    filter: Annotated[bool, typer.Option("--filter", help="Constant-velocity Kalman filter over "
                                         "frames (off: the paper's per-frame estimates).")] = False,
    config: ConfigOption = None,
    overwrite: OverwriteOption = False,
    out_bag: OutBagOption = None,
    quiet: QuietOption = False,
) -> None:
    """Heading deviation and lateral offset of the robot from crop-row masks (Bakken et al. 2021
    Sec. III-C).

    Example: agrivision guide runs/labels/masks --camera realsense_model.xml -o runs/guidance
    """
    from agrivision.cli._result_bag import ResultBag
    from agrivision.cli._runs import no_frame_error, record_skips, write_run_metrics
    from agrivision.config import load_config
    from agrivision.errors import ConfigError
    from agrivision.geometry import PinholeCamera
    from agrivision.io.bags import BagReader
    from agrivision.io.runs import RunWriter
    from agrivision.rowfollow.guiding import GuidanceRunner
    from agrivision.sources.frames import source_kind

    if not fps > 0:
        raise ConfigError(f"--fps: expected a frame rate > 0, got {fps}")
    cfg = load_config(config, {"topics": {"mask": topic}} if topic is not None else None)
    full = PinholeCamera.from_file(camera) if camera is not None else None
    kind = source_kind(source)
    if full is None and camera_info_topic is not None and kind != "folder":
        with BagReader(source / "bag" if kind == "episode" else source) as bag:
            full = bag.read_camera_info(camera_info_topic).camera
    runner = GuidanceRunner(cfg, full, use_filter=filter, fps=fps)
    if full is None:
        raise ConfigError("guide: a camera is needed (--camera FILE or --camera-info-topic)")
    writer = RunWriter(out, overwrite=overwrite, command="guide", results_name="guidance.csv")
    frames = runner.source(source)
    results = ResultBag(out_bag, "mask", topic or cfg.topics.mask)
    with writer, results, progress_bar("guidance", quiet) as advance:
        for g in runner.run(results.frames(frames)):
            if not writer.results:
                writer.write_config(cfg)
            est = g.estimate
            writer.add_result({"frame": g.name, "stamp_ns": g.stamp_ns,
                               "heading_deviation_rad": f"{est.heading_deviation_rad:.8f}",
                               "lateral_offset_m": f"{est.lateral_offset_m:.6f}", "ok": int(est.ok),
                               "n_points": est.n_points, "inlier_ratio": f"{est.inlier_ratio:.4f}",
                               "reason": est.reason})
            results.input(g.index, g.stamp_ns)
            if est.ok:
                results.row_pose("guide", g.stamp_ns, est.heading_deviation_rad, est.lateral_offset_m)
            advance()
        skipped = record_skips(writer, frames.skipped, runner.skipped, dropped=frames.dropped)
        if not writer.results:
            raise no_frame_error(source, skipped, "guided")
        write_run_metrics(writer, skipped, frames.dropped)
    say(quiet, f"guidance for {len(writer.results)} masks ({len(skipped)} skipped) -> {out / 'guidance.csv'}"
        + (f"; results bag {out_bag}" if out_bag else ""))
