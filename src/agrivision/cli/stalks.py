"""`agrivision stalks ...` (Baweja et al. 2017, StalkNet): measure, train-detector, train-segmenter,
export."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from agrivision.cli._runs import OutBagOption, QuietOption, progress_bar, say
from agrivision.cli.app import app

stalks_app = typer.Typer(help="Stalk count and width from stereo images (Baweja et al. 2017, StalkNet).",
                         no_args_is_help=True)
app.add_typer(stalks_app, name="stalks")


def _backend(path: Path) -> str:
    return "onnx" if path.suffix.lower() == ".onnx" else "torch"


def load_networks(detector: Path, segmenter: Path, whole_image: bool = False, num_threads: int = 0,
                  min_score: float | None = None) -> tuple[Any, Any]:
    """The detector and the masker of ``stalks measure`` (checkpoints or ``.onnx`` files)."""
    from agrivision.stalks.checkpoint import IMAGE_SEGMENTER_TASK, SNIP_SEGMENTER_TASK
    from agrivision.stalks.detector import load_detector
    from agrivision.stalks.runner import ImageMasker, SnipMasker
    from agrivision.stalks.snips import load_stalk_segmenter

    det = load_detector(detector, backend=_backend(detector), num_threads=num_threads,
                        score_threshold=min_score)
    task = IMAGE_SEGMENTER_TASK if whole_image else SNIP_SEGMENTER_TASK
    seg = load_stalk_segmenter(segmenter, backend=_backend(segmenter), task=task, num_threads=num_threads)
    masker = ImageMasker(seg) if whole_image else SnipMasker(seg, seg.config.min_snip_px)
    return det, masker


@stalks_app.command("measure")
def stalks_measure(
    bag: Annotated[Path, typer.Argument(help="Bag (or episode folder) with left / right images, their "
                                        "CameraInfo (baseline in the right P) and wheel odometry.")],
    detector: Annotated[Path, typer.Option(help="Stalk detector: a checkpoint of `stalks train-detector` "
                                           "or its .onnx export (ONNX Runtime).")],
    segmenter: Annotated[Path, typer.Option(help="Stalk segmenter: a checkpoint of `stalks "
                                            "train-segmenter` or its .onnx export.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
    whole_image: Annotated[bool, typer.Option(help="The segmenter is a whole-image FCN (the paper's "
                                              "comparison) instead of the per-snip FCN.")] = False,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (topics, stereo, "
                                                "stalk_width, stalk_count, stalk_segmenter).")] = None,
    min_score: Annotated[float | None, typer.Option(help="Keep detections scoring at least this (default: "
                                                    "the detector's score_threshold).")] = None,
    overlays: Annotated[int, typer.Option(help="Write an overlay of every N-th frame (0: none).")] = 1,
    overwrite: Annotated[bool, typer.Option(help="Replace what an earlier agrivision run wrote in the "
                                            "output folder (other files are kept).")] = False,
    out_bag: OutBagOption = None,
    quiet: QuietOption = False,
) -> None:
    """Stalk count and width per range from a stereo drive past a sorghum row (Baweja et al. 2017):
    SGBM depth, Faster R-CNN boxes, an FCN mask per box at 12 in above the ground found in the
    image, the width by ellipses (Algorithm 1), and the views of a stalk merged by position.

    Writes stalks.csv (range, stalk id, position along the row, width at 12 in, views, confidence),
    ranges.csv (count, count per m, the paper's per-image count per m, mean width), views.csv
    (every detection of every frame), frames.csv, overlays/, metrics.json, config.yaml and
    skipped.csv.

    Example: agrivision stalks measure runs/plots --detector det.onnx --segmenter fcn.onnx -o runs/stalks
    """
    from agrivision.cli._result_bag import CAMERA_OPTICAL_FRAME, ResultBag, stalk_markers
    from agrivision.cli._runs import no_frame_error, record_skips, write_run_metrics
    from agrivision.config import load_config
    from agrivision.errors import ConfigError
    from agrivision.io.runs import RunWriter
    from agrivision.stalks.preview import frame_overlay
    from agrivision.stalks.runner import (
        RANGE_COLUMNS,
        STALK_COLUMNS,
        VIEW_COLUMNS,
        StalkRunner,
        range_rows,
        stalk_rows,
        view_rows,
    )

    if overlays < 0:
        raise ConfigError(f"--overlays: expected >= 0, got {overlays}")
    cfg = load_config(config)
    det, masker = load_networks(detector, segmenter, whole_image, min_score=min_score)
    runner = StalkRunner(cfg, det, masker)
    writer = RunWriter(out, overwrite=overwrite, command="stalks measure", results_name="frames.csv")
    source = runner.source(bag)
    frames = []
    started = time.perf_counter()
    results = ResultBag(out_bag, "rgb", cfg.topics.rgb)
    with writer, results, progress_bar("stalks", quiet) as advance:
        for k, (frame, result) in enumerate(runner.run_frames(results.frames(source))):
            if not writer.results:
                writer.write_config(cfg)
            frames.append(result)
            writer.add_result({"frame": result.index, "stamp_ns": result.stamp_ns,
                               "detections": len(result.views),
                               "measured": sum(v.status == "measured" for v in result.views),
                               "canopy_depth_m": f"{result.canopy_depth_m:.3f}",
                               "field_of_view_m": f"{result.field_of_view_m:.3f}"})
            if overlays and k % overlays == 0:
                writer.write_image(f"overlays/{result.name}.png", frame_overlay(frame.image("rgb"), result))
            results.input(result.index, result.stamp_ns)
            results.markers("stalks", "stalks", result.stamp_ns,
                            stalk_markers(v for v in result.views if v.status == "measured"),
                            "odom" if frame.odometry is not None else CAMERA_OPTICAL_FRAME)
            advance()
        skipped = record_skips(writer, source.skipped, runner.skipped, dropped=source.dropped)
        if not frames:
            raise no_frame_error(bag, skipped, "measured")
        seconds = (time.perf_counter() - started) / len(frames)
        merged, ranges = runner.summarise(frames)
        writer.write_csv("views.csv", VIEW_COLUMNS, view_rows(frames))
        writer.write_csv("stalks.csv", STALK_COLUMNS, stalk_rows(merged))
        writer.write_csv("ranges.csv", RANGE_COLUMNS, range_rows(ranges))
        widths = [s.width_m for s in merged if math.isfinite(s.width_m)]
        write_run_metrics(writer, skipped, source.dropped, **{
            "stalks": len(merged), "ranges": len(ranges), "stalks.measured": len(widths),
            "width.mean_mm": 1000 * sum(widths) / len(widths) if widths else None,
            "seconds_per_image": seconds})
    say(quiet, f"{len(merged)} stalks in {len(ranges)} ranges ({len(widths)} measured) from {len(frames)} "
               f"frames -> {out / 'stalks.csv'}; {len(skipped)} frames skipped"
        + (f"; results bag {out_bag}" if out_bag else ""))



@stalks_app.command("train-detector")
def stalks_train_detector(
    episodes: Annotated[list[Path], typer.Argument(help="Stalk-field episodes (`agrivision sim stalks`) "
                                                   "whose left images and truth boxes train the detector.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Checkpoint file to write (.pt).")],
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config; its stalk_detector "
                                                "section is the base the options below override.")] = None,
    model: Annotated[str | None, typer.Option(help="fasterrcnn-mobilenetv3-fpn (default, fast) | "
                                              "fasterrcnn-resnet50-fpn (accurate)")] = None,
    epochs: Annotated[int | None, typer.Option(help="Training epochs.")] = None,
    rotate: Annotated[bool | None, typer.Option(help="Rotate images by 90 deg (the paper; "
                                                "default on).")] = None,
    max_images: Annotated[int | None, typer.Option(help="Train on at most this many images (evenly "
                                                   "spread; the paper: 400).")] = None,
    quiet: QuietOption = False,
) -> None:
    """Train the Faster R-CNN stalk detector from scratch on simulated plots (Baweja et al. 2017
    Sec. 3.2: images rotated by 90 deg, NMS 0.2, 2000 proposals).

    Example: agrivision stalks train-detector runs/train_field -o runs/detector.pt --epochs 12
    """
    from agrivision.config import load_config
    from agrivision.stalks.detector import train_detector
    from agrivision.stalks.training import detector_set

    given = {k: v for k, v in {"model": model, "epochs": epochs, "rotate": rotate}.items() if v is not None}
    cfg = load_config(config, {"stalk_detector": given} if given else None)
    images, boxes = detector_set(episodes, max_images, cfg)
    say(quiet, f"training on {len(images)} images with {sum(len(b) for b in boxes)} stalk boxes")
    with progress_bar("training the detector", quiet, fields={"loss": float("nan")}) as ticker:
        result = train_detector(images, boxes, cfg.stalk_detector, out,
                                progress=lambda i, n, loss: ticker.set(i, n, loss=loss))
    say(quiet, f"wrote {out} ({result['iterations']} iterations, {result['seconds_per_iteration']:.2f} s each)")


@stalks_app.command("train-segmenter")
def stalks_train_segmenter(
    episodes: Annotated[list[Path], typer.Argument(help="Stalk-field episodes whose truth masks "
                                                   "train the FCN.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Checkpoint file to write (.pt).")],
    whole_image: Annotated[bool, typer.Option(help="Train the whole-image FCN (the paper's comparison) "
                                              "instead of the per-snip FCN.")] = False,
    snips: Annotated[int, typer.Option(help="Labelled snips (per-snip FCN; the paper: about 100).")] = 100,
    images: Annotated[int, typer.Option(help="Labelled whole images (whole-image FCN).")] = 30,
    config: Annotated[Path | None, typer.Option("--config", "-c",
                                                help="YAML config (stalk_segmenter).")] = None,
    model: Annotated[str | None, typer.Option(help="fcn-resnet18 (default) | fcn-resnet50")] = None,
    epochs: Annotated[int | None, typer.Option(help="Training epochs.")] = None,
    quiet: QuietOption = False,
) -> None:
    """Train the stalk / background FCN on snips of the stalks' boxes (Baweja et al. 2017 Sec. 3.3),
    or on whole images with --whole-image.

    Example: agrivision stalks train-segmenter runs/train_field -o runs/fcn.pt --snips 100
    """
    from agrivision.config import load_config
    from agrivision.errors import ConfigError
    from agrivision.stalks.checkpoint import IMAGE_SEGMENTER_TASK, SNIP_SEGMENTER_TASK
    from agrivision.stalks.snips import train_snip_segmenter
    from agrivision.stalks.training import snip_set, whole_image_set

    if snips < 1 or images < 1:
        raise ConfigError(f"--snips / --images: expected >= 1, got {snips}, {images}")
    given = {k: v for k, v in {"model": model, "epochs": epochs}.items() if v is not None}
    cfg = load_config(config, {"stalk_segmenter": given} if given else None)
    seg = cfg.stalk_segmenter
    if whole_image:
        inputs, masks = whole_image_set(episodes, images, cfg)
    else:
        inputs, masks = snip_set(episodes, snips, seg.pad_px, seg.seed, cfg)
    task = IMAGE_SEGMENTER_TASK if whole_image else SNIP_SEGMENTER_TASK
    say(quiet, f"training on {len(inputs)} {'images' if whole_image else 'snips'}")
    with progress_bar("training the segmenter", quiet, total=seg.epochs,
                      fields={"loss": float("nan")}) as ticker:
        train_snip_segmenter(inputs, masks, seg, out, task=task,
                             progress=lambda e, n, loss: ticker.set(e, n, loss=loss))
    say(quiet, f"wrote {out}")


@stalks_app.command("export")
def stalks_export(
    checkpoint: Annotated[Path, typer.Argument(help="A detector or segmenter checkpoint.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The .onnx file to write.")],
) -> None:
    """Export a stalk detector or segmenter to ONNX (run by ONNX Runtime in `stalks measure` when
    given a .onnx file).

    Example: agrivision stalks export runs/detector.pt -o runs/detector.onnx
    """
    from agrivision.stalks.checkpoint import DETECTOR_TASK, checkpoint_task
    from agrivision.stalks.detector import export_detector_onnx
    from agrivision.stalks.snips import export_segmenter_onnx

    task = checkpoint_task(checkpoint)
    if task == DETECTOR_TASK:
        export_detector_onnx(checkpoint, out)
    else:
        export_segmenter_onnx(checkpoint, out, task=task)
    typer.echo(f"wrote {out} ({task})")
