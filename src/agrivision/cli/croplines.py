"""`agrivision rows detect` (Halmetschlager et al.): crop lines per frame."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from agrivision.cli._runs import OutBagOption, QuietOption, progress_bar, say
from agrivision.cli.app import rows_app


# --------------------------------------------------------------------------- rows detect
@rows_app.command("detect")
def rows_detect(
    bag: Annotated[Path, typer.Argument(help="Bag (or episode folder) with NIR (and depth, or RGB) "
                                        "images and CameraInfo.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
    method: Annotated[str, typer.Option(help="'ransac' (per frame), 'pf' (cascaded particle filter over "
                                        "frames, uses odometry, seeded by RANSAC bundles until the pattern "
                                        "is locked) or 'pf-paper' (the paper's filter alone).")] = "pf",
    row_spacing: Annotated[float | None, typer.Option(
        min=0.0, help="The field's nominal row spacing (m, from its row map or the drill): a prior on "
                      "the particle filter's d (particle_filter.spacing_prior_m).")] = None,
    input: Annotated[str, typer.Option("--input", help="Segmentation: nird (NIR x height, "
                                       "needs depth), nir, exg (RGB) or ndvi (NIR and the red band "
                                       "of the RGB image).")] = "nird",
    nir_topic: Annotated[str | None, typer.Option(help="NIR image topic (default: topics.nir).")] = None,
    depth_topic: Annotated[str | None, typer.Option(
        help="Depth topic (32FC1 m / 16UC1 mm, or compressedDepth; default: topics.depth).")] = None,
    rgb_topic: Annotated[str | None, typer.Option(help="RGB topic (exg, ndvi; default: topics.rgb).")] = None,
    camera_info_topic: Annotated[str | None, typer.Option(help="CameraInfo topic (default: "
                                                          "topics.camera_info).")] = None,
    odom_topic: Annotated[str | None, typer.Option(help="Odometry topic (pf; default: "
                                                   "topics.odometry).")] = None,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML config (topics, vegetation, "
                                                "ransac, particle_filter, mount).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace what an earlier agrivision run wrote in the "
                                            "output folder (other files are kept).")] = False,
    out_bag: OutBagOption = None,
    quiet: QuietOption = False,
) -> None:
    """Crop lines per frame (Halmetschlager et al.): rows.csv (r, theta, d, heading deviation,
    lateral offset) and top-view overlays of the segmented ground grid with the detected rows.

    Example: agrivision rows detect runs/carrot/bag --method pf --input nird -o runs/lines
    """
    from agrivision.cli._result_bag import BASE_FRAME, ResultBag, line_markers
    from agrivision.cli._runs import no_frame_error, record_skips, write_run_metrics
    from agrivision.config import load_config
    from agrivision.croplines.preview import grid_overlay, row_segments
    from agrivision.croplines.runner import CropLineRunner
    from agrivision.io.runs import RunWriter

    topics = {"nir": nir_topic, "depth": depth_topic, "rgb": rgb_topic, "camera_info": camera_info_topic,
              "odometry": odom_topic}
    overrides: dict[str, object] = {"vegetation": {"method": input},
                                    "topics": {k: v for k, v in topics.items() if v is not None}}
    if row_spacing is not None:
        overrides["particle_filter"] = {"spacing_prior_m": row_spacing}
    cfg = load_config(config, overrides)
    runner = CropLineRunner(cfg, methods=(method,))
    writer = RunWriter(out, overwrite=overwrite, command="rows detect", results_name="rows.csv")
    source = runner.source(bag)
    results = ResultBag(out_bag, "nir", cfg.topics.nir)
    with writer, results, progress_bar(f"crop lines ({method}, {input})", quiet) as advance:
        for rows in runner.run(results.frames(source)):
            if not writer.results:
                writer.write_config(cfg)
            line = rows.line
            writer.add_result({"frame": rows.index, "stamp_ns": rows.stamp_ns, "r_m": f"{line.r:.5f}",
                               "theta_rad": f"{line.theta:.6f}", "d_m": f"{line.d:.5f}",
                               "heading_deviation_rad": f"{line.heading_deviation_rad:.6f}",
                               "lateral_offset_m": f"{line.lateral_offset_m:.5f}", "found": int(line.found)})
            writer.write_image(f"overlays/{rows.name}.png",
                               grid_overlay(rows.segmentation, line.r, line.theta, line.d))
            results.input(rows.index, rows.stamp_ns)
            results.markers("rows", "crop_lines", rows.stamp_ns,
                            line_markers(row_segments(rows.segmentation.grid, line.r, line.theta, line.d)),
                            BASE_FRAME)
            if line.found:
                results.row_pose("rows", rows.stamp_ns, line.heading_deviation_rad, line.lateral_offset_m)
            advance()
        skipped = record_skips(writer, source.skipped, runner.skipped, dropped=source.dropped)
        if not writer.results:
            raise no_frame_error(bag, skipped, "processed")
        without = sum(1 for r in writer.results if r["found"] == 0)
        write_run_metrics(writer, skipped, source.dropped, **{"frames.without_rows": without})
    say(quiet, f"crop lines for {len(writer.results)} frames -> {out / 'rows.csv'}; {without} of them "
               f"without rows, {len(skipped)} frames skipped" + (f"; results bag {out_bag}" if out_bag else ""))
    if without == len(writer.results):
        typer.echo(f"warning: no rows found in any frame of {bag} (is there vegetation in the "
                   f"{input} images?)", err=True)
