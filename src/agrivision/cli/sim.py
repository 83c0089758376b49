"""`agrivision sim`: simulated fields with exact ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from agrivision.cli._runs import QuietOption, progress_bar, say
from agrivision.cli.app import sim_app
from agrivision.errors import ConfigError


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
    randomise_appearance: Annotated[bool, typer.Option(
        help="Domain randomisation: draw textures (soil clods and stones, straw fibres, leaf veins), "
             "light and camera effects (white balance, noise, blur, vignetting, JPEG) from the "
             "preset's seeded ranges; masks and depth stay exact.")] = False,
    preview: Annotated[bool, typer.Option(help="Write preview.png, a contact sheet.")] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace a non-empty output folder.")] = False,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (camera, "
                                                "mount, GNSS).")] = None,
    quiet: QuietOption = False,
) -> None:
    """Simulate a drive along a crop row and write it as rosbag2 + GeoJSON + ground truth.

    Examples:
        agrivision sim field --preset strawberry-slalom --frames 60 --seed 1 --out runs/slalom
        agrivision sim field --preset carrot --field weed_density_per_m2=10 --preview -o runs/c
        agrivision sim field --preset sugar-beet --randomise-appearance --preview -o runs/beet
    """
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
                       randomise_appearance=randomise_appearance, field_overrides=overrides)
    spec.resolved_preset()  # fail on a bad preset / parameter before any output is made
    cfg = load_config(config)
    with progress_bar(f"rendering {preset}", quiet, total=frames) as ticker:
        summary, renderings = simulate_episode(spec, out, cfg, overwrite=overwrite, keep_renderings=preview,
                                               progress=ticker.set)
    if preview:
        write_image(out / PREVIEW_FILE, contact_sheet(renderings))
    say(quiet, f"wrote {summary.frames} frames of {preset} (row {summary.row}, "
               f"{summary.triangles} triangles) to {out}")




#: Image size at which the stalk field's default focal length (2000 px) holds; another
#: --width scales the focal length with it, so the view stays the same.
STALK_REFERENCE_WIDTH_PX = 1280


@sim_app.command("stalks")
def sim_stalks(
    out: Annotated[Path, typer.Argument(help="Episode folder to write.")],
    seed: Annotated[int, typer.Option(help="Random seed (>= 0): same seed, same files.")] = 0,
    ranges: Annotated[int, typer.Option(help="7 ft ranges in the row (paper: 29).")] = 29,
    width: Annotated[int, typer.Option(help="Image width (px); the focal length scales with it.")]
    = STALK_REFERENCE_WIDTH_PX,
    height: Annotated[int, typer.Option(help="Image height (px).")] = 960,
    overwrite: Annotated[bool, typer.Option(help="Replace a non-empty output folder.")] = False,
    quiet: QuietOption = False,
) -> None:
    """Simulate a sorghum row of 7 ft ranges and 5 ft alleys (Baweja et al. 2017), driven past
    by a flash-lit stereo camera at 0.8 m; write rosbag2 + exact stalk truth.

    Examples:
        agrivision sim stalks runs/sorghum --seed 1
        agrivision sim stalks runs/small --ranges 2 --width 640 --height 480
    """
    from agrivision.sim.stalkfield import StalkFieldSpec, simulate_stalk_field

    if seed < 0:
        raise ConfigError(f"--seed: expected >= 0, got {seed}")
    base = StalkFieldSpec()
    spec = StalkFieldSpec(ranges=ranges, width_px=width, height_px=height,
                          focal_px=base.focal_px * width / STALK_REFERENCE_WIDTH_PX)
    frames = len(spec.view_x())
    with progress_bar(f"rendering {ranges} ranges", quiet, total=frames) as ticker:
        summary = simulate_stalk_field(spec, out, seed=seed, overwrite=overwrite, progress=ticker.set)
    say(quiet, f"wrote {summary.frames} stereo pairs of {summary.ranges} ranges ({summary.stalks} stalks, "
               f"{summary.tillers} tillers, {summary.render_s_per_pair:.2f} s per pair) to {out}")


@sim_app.command("greenhouse")
def sim_greenhouse(
    out: Annotated[Path, typer.Argument(help="Episode folder to write.")],
    seed: Annotated[int, typer.Option(help="Random seed (>= 0): same seed, same files.")] = 0,
    aisles: Annotated[int, typer.Option(help="Parallel aisles (an even number returns along the near "
                                        "headland).")] = 2,
    length: Annotated[float, typer.Option(help="Aisle length (m).")] = 12.0,
    curtains: Annotated[int, typer.Option(help="Stretches per aisle where hanging plants close the path.")] = 2,
    width: Annotated[int, typer.Option(help="Image width (px; Kinect v2 depth: 512).")] = 512,
    height: Annotated[int, typer.Option(help="Image height (px; Kinect v2 depth: 424).")] = 424,
    training_images: Annotated[bool, typer.Option(help="Also write images/ (with ground_truth/class: a "
                                                  "training set for `agrivision train`).")] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace a non-empty output folder.")] = False,
    quiet: QuietOption = False,
) -> None:
    """Simulate a greenhouse drive (Matsuzaki et al. 2018): a robot with a Kinect v2-like RGB-D
    camera drives a loop through parallel aisles with plants hanging into them and back to its
    start; writes rosbag2 (colour, 16-bit depth, camera_info, drifting wheel odometry, static TF)
    with the true trajectory, class masks and the class of every 0.2 m voxel beside it.

    Examples:
        agrivision sim greenhouse runs/greenhouse --seed 1
        agrivision sim greenhouse runs/small --length 4 --width 256 --height 212
    """
    from agrivision.sim.greenhouse import GreenhouseSpec
    from agrivision.sim.greenhouse_drive import GreenhouseDriveSpec, simulate_greenhouse

    if seed < 0:
        raise ConfigError(f"--seed: expected >= 0, got {seed}")
    base = GreenhouseDriveSpec()
    spec = GreenhouseDriveSpec(
        greenhouse=GreenhouseSpec(**{**base.greenhouse.model_dump(), "aisles": aisles, "length_m": length,
                                     "curtains_per_aisle": curtains}),
        image_size=(width, height))
    with progress_bar(f"rendering {aisles} aisles", quiet) as ticker:
        summary = simulate_greenhouse(spec, out, seed=seed, overwrite=overwrite, progress=ticker.set,
                                      training_images=training_images)
    say(quiet, f"wrote {summary.frames} RGB-D frames ({summary.distance_m:.1f} m driven, "
               f"{summary.render_s_per_frame:.2f} s per frame, {summary.truth_voxels} truth voxels) to {out}")
