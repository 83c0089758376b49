"""`agrivision experiment ...` and `agrivision demo`: the papers' tables and the demo."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from agrivision.cli._runs import QuietOption
from agrivision.cli.app import app, experiment_app
from agrivision.errors import ConfigError


# --------------------------------------------------------------------------- experiments
def _echo_lines(lines: Any, quiet: bool = False) -> None:
    """Print an experiment's progress lines as they come (with ``quiet`` run it silently)."""
    for line in lines:
        if not quiet:
            typer.echo(line)


OutOption = Annotated[Path, typer.Option("--out", "-o", help="Output folder.")]
QuickOption = Annotated[bool, typer.Option(help="Small images, few frames (a few minutes at most).")]
SeedOption = Annotated[int, typer.Option(help="Simulation seed (>= 0).")]


#: Simulated experiments that take only --out, --quick and --seed: name -> (module, help).
SIMULATED_EXPERIMENTS = {
    "label-quality": ("label_quality", "Bakken et al. 2021 Table I: mIoU of automatic labels vs truth, "
                      "straight / slalom, with / without GNSS."),
    "guidance-labels": ("guidance_labels", "Bakken et al. 2021 Table III without a CNN: yaw / "
                        "lateral MAE from truth masks and automatic labels."),
    "semantic-map": ("semantic_map", "Matsuzaki et al. 2018 Tables III / IV: voxel label histograms "
                     "refined by the robot's traversal in a simulated greenhouse, vs the true voxel classes."),
    "stalk-width": ("stalk_width", "Baweja et al. 2017 (StalkNet) width back end: SGBM + ellipses on a "
                    "simulated sorghum range "
                    "vs the true diameters at 12 in."),
}


def _register_simulated(name: str, module: str, help_text: str) -> None:
    def command(out: OutOption, quick: QuickOption = False, seed: SeedOption = 0, quiet: QuietOption = False
                ) -> None:
        import importlib

        _echo_lines(importlib.import_module(f"agrivision.experiments.{module}").run(
            out, quick=quick, seed=seed), quiet)

    command.__doc__ = help_text
    experiment_app.command(name)(command)


for _name, (_module, _help) in SIMULATED_EXPERIMENTS.items():
    _register_simulated(_name, _module, _help)


@experiment_app.command("crop-lines")
def experiment_crop_lines(
    out: OutOption, quick: QuickOption = False, seed: SeedOption = 0,
    spacing_prior: Annotated[bool, typer.Option(help="Give the particle filter ('pf') the field's nominal "
                                                "row spacing (its row map) as a prior.")] = True,
    quiet: QuietOption = False,
) -> None:
    """Halmetschlager et al. 2014 Table 1: detection rates of RANSAC and the particle filter on
    simulated fields."""
    from agrivision.experiments.crop_lines import run

    _echo_lines(run(out, quick=quick, seed=seed, spacing_prior=spacing_prior), quiet)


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
    quiet: QuietOption = False,
) -> None:
    """Bakken et al. 2021 Table II: CNN trained on automatic labels vs ground truth vs labels without GNSS."""
    from agrivision.experiments.segmentation import run

    _echo_lines(run(out, quick=quick, seed=seed, model=model, epochs=epochs,
                    labels=[k.strip() for k in labels.split(",") if k.strip()]), quiet)


@experiment_app.command("guidance-predicted")
def experiment_guidance_predicted(
    out: OutOption, quick: QuickOption = False, seed: SeedOption = 0,
    model: ModelOption = None, epochs: EpochsOption = None,
    checkpoint: Annotated[Path | None, typer.Option(
        help="Use this CNN (e.g. a segmentation run's models/auto_labels/best.pt, same --quick "
             "and --seed) instead of training one.")] = None,
    quiet: QuietOption = False,
) -> None:
    """Bakken et al. 2021 Table III 'predicted masks': yaw / lateral MAE from the CNN's masks."""
    from agrivision.experiments.guidance_predicted import run

    _echo_lines(run(out, quick=quick, seed=seed, model=model, epochs=epochs, checkpoint=checkpoint), quiet)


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
    quiet: QuietOption = False,
) -> None:
    """Closed-loop row following in the simulator: render, segment, guide, steer, move."""
    from agrivision.experiments.closed_loop import run
    from agrivision.learn.data import check_image_size

    segmenter = None
    if checkpoint is not None:
        from agrivision.learn.segmenter import load_segmenter

        model = load_segmenter(checkpoint)

        def segmenter(rgb: Any) -> Any:
            if not resize:
                check_image_size(rgb.shape, model.image_size, f"closed loop ({checkpoint})")
            return model(rgb[None])[0]

        segmenter.__name__ = f"cnn {checkpoint}"  # recorded in metrics.json
    _echo_lines(run(out, quick=quick, seed=seed, segmenter=segmenter, depth_attitude=depth_attitude), quiet)


@experiment_app.command("stalknet")
def experiment_stalknet(
    out: OutOption, quick: QuickOption = False, seed: SeedOption = 0,
    detector: Annotated[str | None, typer.Option(help="fasterrcnn-mobilenetv3-fpn (default) | "
                                                 "fasterrcnn-resnet50-fpn")] = None,
    quiet: QuietOption = False,
) -> None:
    """Baweja et al. 2017 (StalkNet) end to end: detector and FCNs trained on one simulated sorghum
    field, count R^2 per range and width MAE at 12 in on another of 29 ranges, with ablations."""
    from agrivision.experiments.stalknet import run

    _echo_lines(run(out, quick=quick, seed=seed, detector_model=detector), quiet)


@experiment_app.command("sim-to-real")
def experiment_sim_to_real(
    out: OutOption, quick: QuickOption = False, seed: SeedOption = 0,
    data: Annotated[Path | None, typer.Option(
        "--data", help="Folder holding autolabel_strawberry, crdld and maize_rows_roi (default: "
                       "../shared/datasets or $AGRIVISION_DATASETS).")] = None,
    epochs: Annotated[int | None, typer.Option(
        help="Most training epochs (default: 12 quick, 40 full).")] = None,
    checkpoint: Annotated[Path | None, typer.Option(
        help="Score this CNN (best.pt of an earlier sim-to-real run, or model.onnx) instead of "
             "training one.")] = None,
    finetune_epochs: Annotated[int, typer.Option(
        help="Also fine-tune the CNN for this many epochs on one real auto-labelled frame (the authors' "
             "straight.png; as `agrivision train --init`) and score it on slalom.png.")] = 0,
    crdld_images: Annotated[int | None, typer.Option(
        help="Score only the first N CRDLD photos (default: all; 30 with --quick).")] = None,
    plain: Annotated[bool, typer.Option(
        help="Ablation: train on drives with the presets' fixed appearance, plants and camera and basic "
             "augmentation (the recipe before domain randomisation).")] = False,
    quiet: QuietOption = False,
) -> None:
    """Bakken et al. 2021's row CNN trained on randomised simulated drives' automatic labels only,
    scored on real photos: the authors' strawberry frames (fwIoU), CRDLD's sugar beet (central
    row; de Silva et al. 2023) and maize (followed row in the near box; Yang et al. 2023)."""
    from agrivision.demo import default_datasets_root
    from agrivision.experiments.sim_to_real import run

    root = data if data is not None else default_datasets_root()
    if not root.is_dir():
        raise ConfigError(f"{root}: datasets folder not found (use --data)")
    _echo_lines(run(out, root, quick=quick, seed=seed, epochs=epochs, checkpoint=checkpoint,
                    finetune_epochs=finetune_epochs, crdld_images=crdld_images, plain=plain), quiet)


#: Experiments on real public data: name -> (module, dataset folder, what the folder holds, help).
REAL_DATA_EXPERIMENTS = {
    "crbd": ("crbd", "crbd", "CRBD/Images, CRBD/GT data",
             "Crop Row Benchmark Dataset scored with CRDA (Vidović et al. 2016), image-space rows."),
    "crdld": ("crdld", "crdld", "CRDLDv2/Test Dataset/image, label",
              "Central crop row of CRDLD's sugar-beet photos (de Silva et al. 2023): angle, offset."),
    "middlebury": ("middlebury", "middlebury_aloe", "images/Aloe/view1.png, view5.png, disp1.png",
                   "SGBM disparity on the Middlebury 2006 Aloe plant pair vs its ground truth "
                   "(Baweja et al. 2017)."),
    "cwfid": ("cwfid", "cwfid", "images/, masks/",
              "Vegetation IoU on CWFID's red + NIR carrot images: SAVI (default), NDVI and NIR with "
              "fixed, per-image and local thresholds."),
}


DatasetOption = Annotated[Path | None, typer.Option(
    "--data", help="Dataset folder (default: the experiment's folder in ../shared/datasets or "
                   "$AGRIVISION_DATASETS).")]


def _register_real_data(name: str, module: str, folder: str, holds: str, help_text: str) -> None:
    def command(
        out: OutOption,
        data: DatasetOption = None,
        quiet: QuietOption = False,
    ) -> None:
        import importlib

        from agrivision.demo import default_datasets_root

        root = data if data is not None else default_datasets_root() / folder
        if not root.is_dir():
            raise ConfigError(f"{root}: {folder} folder not found (use --data)")
        _echo_lines(importlib.import_module(f"agrivision.experiments.{module}").run(root, out), quiet)

    command.__doc__ = (f"{help_text}\n\nData: the {folder} folder ({holds}) of ../shared/datasets "
                       "or $AGRIVISION_DATASETS, or --data.")
    experiment_app.command(name)(command)


for _name, (_module, _folder, _holds, _help) in REAL_DATA_EXPERIMENTS.items():
    _register_real_data(_name, _module, _folder, _holds, _help)


@experiment_app.command("rgbd-odometry")
def experiment_rgbd_odometry(
    out: OutOption,
    data: DatasetOption = None,
    data_dir: Annotated[Path | None, typer.Option(
        "--data-dir", help="Datasets root with tum_fr1_rpy/ and sevenscenes_redkitchen/ (default: "
                           "../shared/datasets or $AGRIVISION_DATASETS); absent ones are skipped.")] = None,
    frames: Annotated[int | None, typer.Option(help="Only the first N frames of each sequence (default: all, "
                                                    "100 TUM and 300 7-Scenes frames).")] = None,
    quiet: QuietOption = False,
) -> None:
    """RGB-D odometry (ORB + PnP) on slambook's real Kinect pairs vs their poses, and RGB-D SLAM
    (feature odometry + pose graph) vs Open3D's chained RGB-D odometry on TUM fr1_rpy and 7-Scenes
    redkitchen: ATE, RPE, speed (Matsuzaki et al. 2018).

    Data: the slambook_rgbd folder (ch5/joinMap/pose.txt, color/, depth/) of ../shared/datasets or
    $AGRIVISION_DATASETS, or --data; the sequences from the same datasets root, or --data-dir.
    """
    from agrivision.demo import default_datasets_root
    from agrivision.experiments.rgbd_odometry import run

    slambook = data if data is not None else default_datasets_root() / "slambook_rgbd"
    if not slambook.is_dir():
        raise ConfigError(f"{slambook}: slambook_rgbd folder not found (use --data)")
    datasets = data_dir if data_dir is not None else default_datasets_root()
    _echo_lines(run(slambook, out, datasets_dir=datasets, frames=frames), quiet)


# --------------------------------------------------------------------------- demo
@app.command()
def demo(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("out/demo"),
    datasets: Annotated[Path | None, typer.Option(help="Shared datasets folder (default: "
                                                  "../shared/datasets or $AGRIVISION_DATASETS).")] = None,
    quiet: QuietOption = False,
) -> None:
    """Run what agrivision can show today and write it to OUT.

    Projects a metric ground grid through the real Thorvald strawberry camera of Bakken et al. 2021 onto
    its frame and round-trips it through a rosbag2; simulates a slalom drive (contact sheet);
    runs the automatic labels and guidance, a short closed-loop row following, the
    crop lines (Halmetschlager et al.), traversal refinement (Matsuzaki et al.) and stalk
    widths (Baweja et al.) on short
    simulated runs (and SGBM on the real Middlebury pair when present), with figures and
    metrics.json, and ends with an HTML report of those runs (OUT/index.html). About two minutes.
    """
    from agrivision.demo import run_demo

    _echo_lines(run_demo(out, datasets), quiet)




# --------------------------------------------------------------------------- report
@app.command()
def report(
    runs: Annotated[list[Path], typer.Argument(help="Run folders (experiment outputs with metrics.json).",
                                               show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="The HTML file to write.")] = Path("report.html"),
    title: Annotated[str, typer.Option(help="Title of the page.")] = "agrivision report",
    quiet: QuietOption = False,
) -> None:
    """Write one self-contained HTML page (figures embedded, opens offline) from run folders.

    Per paper (Bakken et al. 2021, Matsuzaki et al. 2018, Baweja et al. 2017, Halmetschlager et
    al.) a section with each run's figures beside the paper's, goals met or missed, the figures
    the run wrote, run time, configuration and versions. A run with a missing or malformed
    metrics.json is shown with what is missing; exit 2 only when no folder is readable.
    """
    import shlex

    from agrivision.report import build_report

    command = shlex.join(["agrivision", "report", *(str(r) for r in runs), "-o", str(out)])
    target, records = build_report(runs, out, title, command=command)
    for record in records:
        for problem in record.problems:
            typer.echo(f"agrivision: warning: {problem}", err=True)
    if not quiet:
        typer.echo(f"wrote {target} ({len(records)} runs)")
