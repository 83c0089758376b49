"""``agrivision demo``: what the library does today, end to end on real data where present.

1. The real Thorvald strawberry camera of seed 1 (autolabel ``realsense_model.xml``) and its
   mount (autolabel SOURCE.md: 0.96 m high, 3.3 cm right, 22.15 deg down) give a per-pixel
   ground lookup; a 0.5 m metric grid and the field-model strip edges of SOURCE.md are drawn
   onto its recorded frame. Beds should fall on the plants and lanes on the straw.
2. The frame, its camera_info and a pose are written into a rosbag2 (mcap), read back through
   ``agrivision.io`` and summarised like ``ros2 bag info``.
3. The simulator drives a slalom along a strawberry bed and writes the episode (rosbag2,
   GeoJSON row map, exact ground truth) with a contact sheet.
4. Seed 1, part 1 (quick settings): simulated straight / slalom drives are labelled
   automatically from GNSS and the row map (Table I, with label overlays), and heading and
   lateral offset are estimated from truth masks and from the labels (Table III rows without
   a CNN, Fig. 7 traces).
5. Seed 4 (quick): crop lines by RANSAC and the particle filter on a short carrot drive.
6. Seeds 2 and 3 (quick), then an HTML report of every run (``index.html``).

Without ``../shared/datasets`` the demo uses a grey frame and the default camera.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from agrivision.config import AgrivisionConfig, write_resolved_config
from agrivision.geometry import Mount, PinholeCamera, ground_lookup

#: Recording of autolabel_strawberry (SOURCE.md): camera pose of the Thorvald robot.
THORVALD_MOUNT = Mount.tilted(height=0.96, tilt_down=np.radians(22.15), lateral=-0.033)
#: Field-model strip edges across the row, y in metres (SOURCE.md: 1.25 m spacing, 0.48 duty).
STRIP_EDGES_M = (-1.55, -0.95, -0.30, 0.30, 0.95, 1.55)
#: Field-model extent ahead of the robot (m).
EXTENT_M = 5.0
GRID_STEP_M = 0.5
DEMO_SIM_FRAMES = 12
DEMO_CROP_LINE_FRAMES = 10
GRID_COLOUR = (255, 255, 0)
#: The demo's HTML report (``agrivision report`` over its runs).
REPORT_FILE = "index.html"
STRIP_COLOUR = (255, 0, 255)


def default_datasets_root() -> Path:
    """``$AGRIVISION_DATASETS``, else ``../shared/datasets`` beside the checkout or the cwd."""
    env = os.environ.get("AGRIVISION_DATASETS")
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parents[2]  # src/agrivision/demo.py -> checkout
    for base in (checkout, Path.cwd()):
        candidate = base.parent / "shared" / "datasets"
        if candidate.is_dir():
            return candidate
    return checkout.parent / "shared" / "datasets"


def _grid_overlay(image: np.ndarray, camera: PinholeCamera, mount: Mount) -> tuple[np.ndarray, float]:
    """Draw ground lines x = k*step and y = strip edges; return the image and the valid share."""
    lut = ground_lookup(camera, mount, max_range=EXTENT_M * 2)
    x, y = lut.xy[..., 0], lut.xy[..., 1]
    # A pixel is on a ground line when the line passes within half a pixel footprint of it.
    footprint_x = np.abs(np.gradient(x, axis=0))
    footprint_y = np.abs(np.gradient(y, axis=1))
    with np.errstate(invalid="ignore"):
        on_grid = (np.abs((x + GRID_STEP_M / 2) % GRID_STEP_M - GRID_STEP_M / 2) < footprint_x) & (x < EXTENT_M)
        on_strip = np.zeros_like(on_grid)
        for edge in STRIP_EDGES_M:
            on_strip |= (np.abs(y - edge) < footprint_y) & (x < EXTENT_M)
    out = image.copy()
    out[on_grid & lut.valid] = GRID_COLOUR
    out[on_strip & lut.valid] = STRIP_COLOUR
    return out, float(lut.valid.mean())


def run_demo(out: str | os.PathLike[str], datasets: str | os.PathLike[str] | None = None) -> Iterator[str]:
    """Run the demo into ``out``; yields the lines to print."""
    from agrivision.io.bags import BagReader, BagWriter, ImageMsg, format_bag_info
    from agrivision.io.masks import read_image, write_image

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = AgrivisionConfig()
    write_resolved_config(out_dir, config)
    root = Path(datasets) if datasets is not None else default_datasets_root()
    strawberry = root / "autolabel_strawberry" / "data"
    if (strawberry / "realsense_model.xml").is_file() and (strawberry / "straight.png").is_file():
        camera = PinholeCamera.from_file(strawberry / "realsense_model.xml")
        image = read_image(strawberry / "straight.png")
        yield f"camera: {strawberry / 'realsense_model.xml'} (f = {camera.fx:.3f} px)"
    else:
        cfg = config.camera
        camera = PinholeCamera.from_fov(cfg.width_px, cfg.height_px, np.radians(cfg.vertical_fov_deg))
        image = np.full((camera.height, camera.width, 3), 128, np.uint8)
        yield f"shared datasets not found at {root}: using a grey frame and the default camera"
    camera.check_image(image)

    overlay, share = _grid_overlay(image, camera, THORVALD_MOUNT)
    grid_png = out_dir / "ground_grid.png"
    write_image(grid_png, overlay)
    yield f"ground grid ({GRID_STEP_M} m) and field-model strips -> {grid_png} " \
          f"({100 * share:.1f} % of pixels see the ground within {2 * EXTENT_M:.0f} m)"

    bag_dir = out_dir / "bag"
    if bag_dir.exists():
        import shutil

        shutil.rmtree(bag_dir)
    stamp_ns = 1_601_700_000_000_000_000  # 2020-10-03, the day of the autolabel recordings
    with BagWriter(bag_dir, format="mcap") as bag:
        bag.write_camera_info("/camera/color/camera_info", stamp_ns, camera, frame_id="camera")
        bag.write_image("/camera/color/image_raw", stamp_ns, image, frame_id="camera")
        for k in range(3):
            bag.write_odometry("/odom", stamp_ns + k * 100_000_000, (0.05 * k, 0.0, 0.0),
                               (0.0, 0.0, 0.0, 1.0))
    with BagReader(bag_dir) as reader:
        yield format_bag_info(reader.info())
        back = next(iter(reader.messages("/camera/color/image_raw")))
        same = isinstance(back, ImageMsg) and bool(np.array_equal(back.image, image))
    yield f"image read back from the bag is identical: {same}"

    from agrivision.config import CameraConfig
    from agrivision.io.episode import PREVIEW_FILE
    from agrivision.sim.episode import EpisodeSpec, simulate_episode
    from agrivision.sim.preview import contact_sheet

    sim_dir = out_dir / "sim_strawberry_slalom"
    small = AgrivisionConfig(camera=CameraConfig(width_px=320, height_px=240))
    summary, renderings = simulate_episode(EpisodeSpec(preset="strawberry-slalom", frames=DEMO_SIM_FRAMES,
                                                       seed=1), sim_dir, small, overwrite=True,
                                           keep_renderings=True)
    write_image(sim_dir / PREVIEW_FILE, contact_sheet(renderings))
    yield (f"simulated {summary.frames} frames of strawberry-slalom (row {summary.row}) -> {sim_dir} "
           f"(contact sheet: {sim_dir / PREVIEW_FILE})")

    from agrivision.experiments import guidance_labels, label_quality

    yield "Bakken et al. 2021 Table I (automatic labels vs truth, quick):"
    # The straight and slalom drives (Table I); `experiment label-quality` adds the hills.
    yield from ("  " + line for line in label_quality.run(out_dir / "seed1_label_quality", quick=True,
                                                          drives=("straight", "slalom")))
    yield "Bakken et al. 2021 Table III without a CNN (quick):"
    yield from ("  " + line for line in guidance_labels.run(out_dir / "seed1_guidance", quick=True))

    from agrivision.experiments import closed_loop

    yield "closed-loop row following in the simulator (Excess Green masks, 12 m, quick):"
    yield from ("  " + line for line in closed_loop.run(out_dir / "seed1_closed_loop", quick=True)
                if "cross-track RMS" in line or line.startswith("building"))

    from agrivision.experiments import crop_lines

    yield "Halmetschlager et al. 2014 crop lines on a short carrot drive (NIR + depth; quick):"
    yield from ("  " + line for line in crop_lines.run(out_dir / "seed4_crop_lines", quick=True,
                                                       crops=("carrot",), frames=DEMO_CROP_LINE_FRAMES))

    from agrivision.experiments import semantic_map, stalk_width

    yield ("Matsuzaki et al. 2018 greenhouse map (the smallest simulated drive: SLAM, a briefly trained "
           "network, traversal refinement, planning):")
    yield from ("  " + line for line in semantic_map.run(out_dir / "seed2_semantic_map", size="test")
                if line.startswith(("main:", "reference:", "planning:")))
    yield "Baweja et al. 2017 stalk widths from SGBM depth (simulated sorghum range, quick):"
    yield from ("  " + line for line in stalk_width.run(out_dir / "seed3_stalk_width", quick=True)
                if "stalks measured" in line)
    aloe = root / "middlebury_aloe"
    if aloe.is_dir():
        from agrivision.experiments import middlebury

        yield "Baweja et al. 2017: SGBM on the real Middlebury Aloe pair:"
        yield from ("  " + line for line in middlebury.run(aloe, out_dir / "seed3_middlebury"))

    from agrivision.report import build_report

    runs = sorted(p for p in out_dir.glob("seed*") if (p / "metrics.json").is_file())
    page, _ = build_report(runs, out_dir / REPORT_FILE, title="agrivision demo", command="agrivision demo")
    yield f"report of the {len(runs)} runs above: {page}"
