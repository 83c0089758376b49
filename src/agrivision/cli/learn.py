"""`agrivision train`, `segment` and `export-onnx`: the segmentation CNN."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from agrivision.cli._runs import OutBagOption, QuietOption, progress_bar, say
from agrivision.cli.app import app


# --------------------------------------------------------------------------- learn (the segmentation CNN)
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
    output_size: Annotated[tuple[int, int] | None,
                           typer.Option(help="Network output H W (default 176 320).")]
    = None,
    optimizer: Annotated[str | None, typer.Option(help="adadelta (Bakken et al. 2021, default) or "
                                                "adam.")] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed (default 0).")] = None,
    augmentation: Annotated[str | None, typer.Option(
        help="basic (default: colour jitter, horizontal flips) or strong (sim-to-real: adds "
             "scale-crop, small rotations, white balance, gamma, hue, blur, noise, JPEG, shadows)."
    )] = None,
    init: Annotated[Path | None, typer.Option(
        "--init", metavar="CKPT",
        help="Start from this checkpoint's weights (fine-tuning, e.g. a model trained on simulated "
             "labels, on a few real auto-labelled frames); same model, classes and output size. "
             "Not with --resume.")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from OUT/last.pt (refused when there is none).")]
    = False,
    overwrite: Annotated[bool, typer.Option(help="Replace what an earlier agrivision run wrote in OUT "
                                            "(other files are kept).")] = False,
    quiet: QuietOption = False,
) -> None:
    """Train a crop-row segmentation CNN (Bakken et al. 2021 Sec. III-B: cross-entropy ignoring class 0,
    Adadelta, 20 % validation split, early stopping on the lowest validation loss).

    Masks that cannot be used (corrupt, wrong size, unknown class ids) are skipped and listed.
    The resolved training config is written to OUT/train_config.yaml (with init_checkpoint when
    --init is given).

    Example: agrivision train --images runs/imgs --masks runs/labels/masks --model tiny-unet -o runs/cnn
    """

    from agrivision.config import load_config
    from agrivision.errors import ConfigError
    from agrivision.io.runs import MANIFEST_NAME, RunWriter
    from agrivision.learn.data import SegmentationDataset, split_train_val
    from agrivision.learn.train import (
        BEST_CHECKPOINT,
        HISTORY_FILE,
        LAST_CHECKPOINT,
        check_train_config,
        read_init_checkpoint,
    )
    from agrivision.learn.train import train as run_training

    options = {"model": model, "epochs": epochs, "input_size": input_size,
               "output_size": output_size, "optimizer": optimizer, "seed": seed,
               "augmentation": augmentation}
    given = {k: v for k, v in options.items() if v is not None}
    if init is not None and resume:
        raise ConfigError(f"--init {init} and --resume cannot be combined: --resume continues "
                          f"{out / LAST_CHECKPOINT}, --init starts a new run from other weights")
    cfg = load_config(config, {"train": given} if given else None).train
    if init is not None:
        read_init_checkpoint(cfg, init)  # refused before the folder is touched
    if resume and not (out / LAST_CHECKPOINT).is_file():
        raise ConfigError(f"{out}: --resume: no {LAST_CHECKPOINT} to resume from")
    # A run folder of an earlier version has last.pt but no manifest: resumed like one that has.
    has_manifest = (out / MANIFEST_NAME).is_file()
    writer = RunWriter(out, command="train", overwrite=overwrite or (resume and not has_manifest),
                       resume=resume and has_manifest)
    dataset = SegmentationDataset(images, masks, size=cfg.input_size, mask_size=cfg.output_size,
                                  augment=True, augmentation=cfg.augmentation, seed=cfg.seed,
                                  num_classes=cfg.num_classes)
    for name in dataset.skipped:
        typer.echo(f"skipped {name}: no mask", err=True)
    for _, reason in dataset.drop_invalid():
        typer.echo(f"skipped {reason}", err=True)
    if len(dataset.image_sizes) == 1:  # remembered, so segment can refuse other cameras
        cfg = cfg.model_copy(update={"image_size": next(iter(dataset.image_sizes))})
    train_ds, val_ds = split_train_val(dataset, seed=cfg.seed)
    check_train_config(cfg)  # before the folder is touched
    with writer:
        if not resume:  # a resume keeps the config it started with (checked against last.pt)
            writer.write_config(_resolved(cfg, init), name="train_config.yaml")
        # Listed before they exist, so an interrupted run's checkpoints belong to the run.
        for produced in (LAST_CHECKPOINT, BEST_CHECKPOINT, HISTORY_FILE):
            writer.path(produced)  # refuses a foreign file of that name
            writer.record(produced)
        result = _train_with_progress(cfg, train_ds, val_ds, out, resume, init, run_training, quiet)
        writer.write_config(_resolved(cfg, result.init_checkpoint), name="train_config.yaml")
    stop = "stopped early, " if result.stopped_early else ""
    say(quiet, f"{stop}best epoch {result.best_epoch} -> {result.best_path}")


def _resolved(cfg: Any, init: Path | str | None) -> Any:
    """The config written to train_config.yaml: the train config, plus ``init_checkpoint``
    (the path) for a fine-tuning run."""
    if init is None:
        return cfg
    return {**cfg.model_dump(mode="json"), "init_checkpoint": str(init)}


def _train_with_progress(cfg: Any, train_ds: Any, val_ds: Any, out: Path, resume: bool,
                         init: Path | None, run_training: Any, quiet: bool) -> Any:
    """Run the training with a progress bar over the epochs and one line per epoch (neither
    with ``quiet``)."""
    with progress_bar(f"training {cfg.model}", quiet, total=cfg.epochs) as ticker:

        def report(r: dict[str, Any]) -> None:
            ticker.note(f"epoch {int(r['epoch'])}: train loss {r['train_loss']:.4f}, val loss "
                        f"{r['val_loss']:.4f}, val mIoU {r['val_miou']:.3f} (best epoch {r['best_epoch']})")
            ticker.set(int(r["epoch"]), cfg.epochs)

        result = run_training(cfg, train_ds, val_ds, out, resume=resume, init=init, progress=report)
    return result


@app.command()
def segment(
    checkpoint: Annotated[Path, typer.Argument(help="best.pt (torch) or model.onnx (--backend onnx).")],
    images: Annotated[Path, typer.Argument(help="Folder of images, or a bag / episode (--topic).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder of masks.")],
    backend: Annotated[str | None, typer.Option(help="torch or onnx (ONNX Runtime); default by the file "
                                                "suffix.")] = None,
    topic: Annotated[str | None, typer.Option(help="Image topic of a bag (default: topics.rgb).")] = None,
    resize: Annotated[bool, typer.Option(help="Resample images whose size differs from the images "
                                         "the model was trained on (otherwise skipped).")] = False,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (topics).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace what an earlier agrivision run wrote in the "
                                            "output folder (other files are kept).")] = False,
    out_bag: OutBagOption = None,
    quiet: QuietOption = False,
) -> None:
    """Segment images with a trained model; one PNG mask per image (model output size).

    Images are resized to the network input as in training. Images of another size than the
    training images (recorded in the checkpoint / ONNX file) are skipped and listed unless
    --resize: a model trained on one camera's 640x480 frames says little about another camera's
    1280x720. Unreadable images are skipped and listed too; the batch goes on.
    """
    from agrivision.cli._result_bag import ResultBag
    from agrivision.cli._runs import no_frame_error, record_skips, write_run_metrics
    from agrivision.config import load_config
    from agrivision.io.runs import RunWriter
    from agrivision.learn.segmenter import SegmentRunner, load_segmenter

    cfg = load_config(config, {"topics": {"rgb": topic}} if topic is not None else None)
    model = load_segmenter(checkpoint, backend)
    runner = SegmentRunner(cfg, model, resize=resize)
    writer = RunWriter(out, overwrite=overwrite, command="segment", results_name="masks.csv")
    source = runner.source(images)
    results = ResultBag(out_bag, "rgb", cfg.topics.rgb)
    with writer, results, progress_bar("segmenting", quiet) as advance:
        for item in runner.run(results.frames(source), where=str(images)):
            writer.write_mask(f"{item.name}.png", item.mask)
            writer.add_result({"frame": item.index, "name": item.name, "stamp_ns": item.stamp_ns,
                               "mask": f"{item.name}.png"})
            results.input(item.index, item.stamp_ns)
            results.mask("mask", item.stamp_ns, item.mask, "segment")
            advance()
        skipped = record_skips(writer, source.skipped, runner.skipped, dropped=source.dropped)
        if not writer.results:
            raise no_frame_error(images, skipped, "segmented")
        write_run_metrics(writer, skipped, source.dropped)
    say(quiet, f"segmented {len(writer.results)} images ({len(skipped)} skipped) -> {out}"
        + (f"; results bag {out_bag}" if out_bag else ""))


@app.command("export-onnx")
def export_onnx_command(
    checkpoint: Annotated[Path, typer.Argument(help="Checkpoint (best.pt).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="model.onnx to write.")],
) -> None:
    """Export a trained model to ONNX (opset 18, one self-contained file) for ONNX Runtime."""
    from agrivision.learn.onnx import export_onnx

    info = export_onnx(checkpoint, out)
    typer.echo(f"wrote {info.path} ({info.exporter} exporter)")


