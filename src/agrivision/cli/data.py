"""`agrivision info` and `agrivision config`: describe data files, show and check configurations."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from agrivision.cli.app import app, config_app
from agrivision.errors import ConfigError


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

        if check:  # checksums first: a corrupt chunk is named with its topics and messages
            from agrivision.io.check import check_mcap_crcs

            check_mcap_crcs(path)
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


