"""`agrivision map BAG ...` and `agrivision map plan MAP_DIR ...` (Matsuzaki et al. 2018): a
greenhouse's 3-D semantic map from an RGB-D recording, its cost map, and paths planned on it."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import click
import typer
from typer.core import TyperGroup

from agrivision.cli._runs import QuietOption, progress_bar, say
from agrivision.cli.app import app
from agrivision.errors import ConfigError

#: Files of a map folder.
MAP_PLY, UNREFINED_PLY, CLOUD_PLY, COSTMAP_YAML, OCCUPANCY_YAML = (
    "map.ply", "map_unrefined.ply", "cloud.ply", "costmap.yaml", "occupancy_costmap.yaml")
TRAJECTORY_TUM = "trajectory.tum"


class _BuildByDefault(TyperGroup):
    """`agrivision map BAG ...` builds a map; `agrivision map plan ...` plans on one: a first
    argument that names no subcommand is the BAG of `build`."""

    def resolve_command(self, ctx: click.Context, args: list[str]) -> Any:
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args.insert(0, "build")
        return super().resolve_command(ctx, args)


map_app = typer.Typer(cls=_BuildByDefault, no_args_is_help=True, help=(
    "Greenhouse 3-D semantic maps from RGB-D recordings (Matsuzaki et al. 2018): `agrivision map BAG -o DIR` "
    "builds one, `agrivision map plan DIR --start X,Y --goal X,Y -o path.csv` plans a path on it."))
app.add_typer(map_app, name="map")


def _xy(text: str, option: str) -> tuple[float, float]:
    import math

    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"{option}: expected X,Y in metres (e.g. 1.5,0), got '{text}'") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(f"{option}: expected finite X,Y, got '{text}'")
    return x, y


@map_app.command("build")
def map_build(
    bag: Annotated[Path, typer.Argument(help="Bag (or episode folder) with colour, registered depth and "
                                        "the colour CameraInfo (and wheel odometry for --odometry); or an "
                                        "RGB-D folder: color/ (or rgb/) and depth/ (16-bit PNG / PGM) "
                                        "matched by file stem, with --camera.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
    poses: Annotated[Path | None, typer.Option(help="Robot poses as a TUM / CSV trajectory (base_link in "
                                               "the map frame; the camera mount from the bag's static "
                                               "TF, else semantic_map.camera_mount, else none: the "
                                               "camera's own poses). Without stamps (slambook pose.txt: "
                                               "tx ty tz qx qy qz qw) pose k is the k-th image's.")] = None,
    camera: Annotated[Path | None, typer.Option(help="Colour camera calibration (ROS camera_info YAML or "
                                                "OpenCV FileStorage YAML / XML, e.g. RTAB-Map's calib "
                                                "yaml); needed for an image folder, overrides a bag's "
                                                "CameraInfo.")] = None,
    depth_scale: Annotated[float, typer.Option(help="Metres per count of an image folder's 16-bit depth "
                                               "images (0.001: millimetres; TUM RGB-D: 0.0002).")] = 0.001,
    odometry: Annotated[bool, typer.Option("--odometry", help="Estimate the poses: RGB-D odometry chained "
                                           "frame to frame, loop closures and a pose graph.")] = False,
    segmenter: Annotated[Path | None, typer.Option(help="Segmentation checkpoint of `agrivision train` "
                                                   "with the map's classes (train.class_names).")] = None,
    labels: Annotated[Path | None, typer.Option(help="Instead of a segmenter: a folder of label masks named "
                                                "like the frames (e.g. an episode's ground_truth/class).")]
    = None,
    single_class: Annotated[str | None, typer.Option(help="Instead of labels (real frames have none): every "
                                                     "pixel is class NAME, the map a one-class voxel "
                                                     "occupancy map (semantic_map.classes becomes [NAME], "
                                                     "traversable_likelihood [1.0]; cost_map roles are "
                                                     "cleared, so only occupancy_costmap is written).")]
    = None,
    soft: Annotated[bool, typer.Option("--soft", help="Sum the segmenter's softmax probabilities into the "
                                       "voxels instead of counting its labels (Sec. VI).")] = False,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (semantic_map, cost_map, "
                                                "slam, odometry, topics).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace what an earlier agrivision run wrote in the "
                                            "output folder (other files are kept).")] = False,
    quiet: QuietOption = False,
) -> None:
    """Build a labelled 0.2 m voxel map of a greenhouse from an RGB-D drive (Matsuzaki et al. 2018):
    per-pixel labels of a trained network into label histograms (eq. 1), refined where the robot
    drove through (eq. 2), and a traversability cost map for planning.

    Writes map.ply (voxel centres with class, per-class probabilities after refinement, colours),
    map_unrefined.ply, cloud.ply (labelled points), costmap.pgm/.yaml (ROS map_server: structure
    lethal, floor free, plants costed by their tree probability, unknown 205),
    occupancy_costmap.pgm/.yaml (every occupied voxel an obstacle), trajectory.tum, frames.csv,
    skipped.csv, metrics.json and config.yaml. costmap.pgm/.yaml is left out (with a note) when none
    of the map's classes has a cost_map role (e.g. --single-class).

    Examples:
        agrivision map runs/gh --poses runs/gh/ground_truth/trajectory.tum --segmenter cnn/best.pt -o runs/map
        agrivision map runs/gh --odometry --segmenter cnn/best.pt --soft -o runs/map_slam
        agrivision map joinMap --camera kinect.yaml --poses joinMap/pose.txt --single-class occupied -o runs/jm
    """
    from agrivision.cli._runs import no_frame_error, record_skips, write_run_metrics
    from agrivision.config import load_config
    from agrivision.io.runs import RunWriter
    from agrivision.mapping.runner import MapRunner, MaskFolderLabeller, SegmenterLabeller, SingleClassLabeller

    if sum(x is not None for x in (segmenter, labels, single_class)) != 1:
        raise ConfigError("--segmenter / --labels / --single-class: give one source of labels")
    overrides: dict[str, Any] = {}
    if soft:
        overrides["semantic_map"] = {"soft_labels": True}
    if single_class is not None:
        overrides["semantic_map"] = {"classes": [single_class], "traversable_likelihood": [1.0],
                                     "label_names": [single_class]}
        overrides["cost_map"] = {"lethal_classes": [], "floor_classes": [], "plant_classes": []}
    cfg = load_config(config, overrides or None)
    if soft and segmenter is None:
        raise ConfigError("--soft: needs --segmenter (label masks have no probabilities)")
    if single_class is not None:
        labeller: Any = SingleClassLabeller(single_class)
    elif segmenter is not None:
        from agrivision.learn.segmenter import load_segmenter

        labeller = SegmenterLabeller(load_segmenter(segmenter), soft=cfg.semantic_map.soft_labels)
    else:
        labeller = MaskFolderLabeller(Path(labels), cfg.semantic_map.label_names)  # type: ignore[arg-type]
    if not (depth_scale > 0 and depth_scale < float("inf")):
        raise ConfigError(f"--depth-scale: expected metres per depth count > 0 (0.001 = mm), got {depth_scale}")
    runner = MapRunner(cfg, labeller, estimate_poses=odometry)
    model = None
    if camera is not None:
        from agrivision.geometry.camera import PinholeCamera

        model = PinholeCamera.from_file(camera)
    source = runner.source(bag, poses, camera=model, depth_scale_m=depth_scale)
    writer = RunWriter(out, overwrite=overwrite, command="map", results_name="frames.csv")
    started = time.perf_counter()
    integrated = 0
    with writer, progress_bar("mapping", quiet) as advance:
        for result in runner.run(source):
            if not writer.results:
                writer.write_config(cfg)
            integrated += result.points
            writer.add_result({"frame": result.index, "stamp_ns": result.stamp_ns, "points": result.points,
                               "odometry_lost": int(result.odometry_lost)})
            advance()
        skipped = record_skips(writer, source.skipped, runner.skipped, dropped=source.dropped)
        if not writer.results:
            raise no_frame_error(bag, skipped, "mapped")
        semantic = runner.finish()
        seconds = time.perf_counter() - started
        metrics = write_map_outputs(writer, cfg, semantic)
        write_run_metrics(writer, skipped, source.dropped, **metrics, **{
            "points.integrated": integrated, "seconds": seconds,
            "points.per_s": integrated / seconds if seconds > 0 else 0.0,
            "odometry.lost_frames": sum(int(r["odometry_lost"]) for r in writer.results)})
    note = metrics.get("costmap.skipped")
    if note:
        say(quiet, f"note: {COSTMAP_YAML} not written: {note}; {OCCUPANCY_YAML} is "
                   "(`agrivision map plan --occupancy`)")
    say(quiet, f"{len(semantic.voxels)} voxels from {len(writer.results)} frames "
               f"({metrics['traversed.voxels']} traversed, {metrics['traversed.turned_to_tree']} turned to "
               "tree) "
               f"-> {out / MAP_PLY}, {out / (OCCUPANCY_YAML if note else COSTMAP_YAML)}; {len(skipped)} frames "
               "skipped")


def write_map_outputs(writer: Any, cfg: Any, semantic: Any) -> dict[str, object]:
    """The map folder's PLYs, cost maps and trajectory; returns the map's metrics. The semantic cost
    map is left out (``costmap.skipped`` says why) when none of the map's classes has a cost_map
    role: it would only repeat the occupancy cost map."""
    import numpy as np

    from agrivision.io.sync import Trajectory
    from agrivision.io.trajectories import write_tum
    from agrivision.mapping.costmap import cost_map_from_voxels, occupancy_cost_map
    from agrivision.mapping.export import write_cloud_ply, write_map_ply

    sm = cfg.semantic_map
    voxels = semantic.voxels
    write_map_ply(writer.path(MAP_PLY), voxels, semantic.after)
    writer.record(MAP_PLY)
    write_map_ply(writer.path(UNREFINED_PLY), voxels, semantic.before)
    writer.record(UNREFINED_PLY)
    write_cloud_ply(writer.path(CLOUD_PLY), semantic.cloud_points, semantic.cloud_labels, sm.classes)
    writer.record(CLOUD_PLY)
    roles = {*cfg.cost_map.lethal_classes, *cfg.cost_map.floor_classes, *cfg.cost_map.plant_classes}
    skip = None if roles & set(sm.classes) else (
        f"no class of the map {list(sm.classes)} has a cost_map role (lethal_classes, floor_classes, "
        "plant_classes)")
    grids = [] if skip else [(COSTMAP_YAML, cost_map_from_voxels(voxels.keys, semantic.after, sm.classes,
                                                                 sm.voxel_size_m, cfg.cost_map))]
    grids.append((OCCUPANCY_YAML, occupancy_cost_map(voxels.keys, sm.voxel_size_m, cfg.cost_map)))
    for name, grid in grids:
        grid.write_occupancy(writer.path(name))
        writer.record(name)
        writer.record(name.replace(".yaml", ".pgm"))
    stamps = np.array(semantic.stamps_ns, dtype=np.int64)
    poses = semantic.base_poses
    write_tum(writer.path(TRAJECTORY_TUM), Trajectory(
        times_s=(stamps - stamps[0]) * 1e-9, positions=np.array([p.translation for p in poses]),
        quats_xyzw=np.array([p.quat for p in poses]), frame_id="map", child_frame_id=sm.base_frame,
        epoch_ns=int(stamps[0])))
    writer.record(TRAJECTORY_TUM)
    tree = sm.classes.index("tree") if "tree" in sm.classes else None
    hit = semantic.traversed
    before, after = semantic.before[hit].argmax(axis=1), semantic.after[hit].argmax(axis=1)
    extra: dict[str, object] = {"costmap.skipped": skip} if skip else {}
    return {"voxels": len(voxels), "traversed.voxels": int(hit.sum()), **extra,
            "traversed.turned_to_tree": 0 if tree is None else int(((before != tree) & (after == tree)).sum()),
            "classes": {c: int((semantic.after.argmax(axis=1) == i).sum()) for i, c in enumerate(sm.classes)}}


@map_app.command("plan")
def map_plan(
    map_dir: Annotated[Path, typer.Argument(help="A folder written by `agrivision map` (costmap.yaml), or a "
                                            "map_server YAML file.")],
    start: Annotated[str, typer.Option(help="Start X,Y in the map frame (m).")],
    goal: Annotated[str, typer.Option(help="Goal X,Y in the map frame (m).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Path CSV to write (x_m, y_m).")],
    occupancy: Annotated[bool, typer.Option(help="Plan on the plain occupancy cost map instead (every "
                                            "occupied voxel an obstacle).")] = False,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (cost_map).")] = None,
    quiet: QuietOption = False,
) -> None:
    """Plan the cheapest path on a map's cost map (scikit-image minimum-cost path): free floor costs
    its length, plant cells more by their tree probability, structure and unknown cells are not
    entered.

    Example: agrivision map plan runs/map --start 0,0 --goal 10,1.8 -o runs/path.csv
    """
    from agrivision.config import load_config
    from agrivision.io.occupancy import read_occupancy_map
    from agrivision.io.paths import write_path_csv
    from agrivision.mapping.costmap import CostMap
    from agrivision.mapping.planning import plan_path

    cfg = load_config(config)
    yaml_path = map_dir / (OCCUPANCY_YAML if occupancy else COSTMAP_YAML) if map_dir.is_dir() else map_dir
    grid = CostMap.from_occupancy(read_occupancy_map(yaml_path))
    planned = plan_path(grid, _xy(start, "--start"), _xy(goal, "--goal"), cfg.cost_map)
    write_path_csv(out, planned)
    say(quiet, f"path of {planned.length_m:.2f} m ({len(planned.xy)} cells, cost {planned.cost:.2f}) -> {out}")
