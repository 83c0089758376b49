"""Seed 4 per-frame cost at 640x480 on one core: segmentation + RANSAC + particle filter.

Renders a short carrot drive (simulator), then times each stage over its frames (median).
Baselines in the same run: the segmentation with a fresh RANSAC plane on all 307k points every
frame (``plane_stride=1, plane_tracking=False``, as the paper and as agrivision did before
plane tracking), NIR-only segmentation with a known flat-ground pose (no point cloud, no plane
fit), and the paper's figures (15 + 83 + 145 = 243 ms).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/crop_lines_ms.py [--frames 20]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the goal states
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402

from agrivision.config import AgrivisionConfig, VegetationConfig  # noqa: E402
from agrivision.croplines.particle import CascadedParticleFilter  # noqa: E402
from agrivision.croplines.ransac import detect_rows_ransac  # noqa: E402
from agrivision.croplines.vegetation import VegetationPipeline  # noqa: E402
from agrivision.experiments.crop_lines import experiment_config  # noqa: E402
from agrivision.io.bags import BagReader, ImageMsg  # noqa: E402
from agrivision.sim.episode import EpisodeSpec, default_camera, simulate_episode  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    config: AgrivisionConfig = experiment_config(quick=False)
    camera = default_camera(config)
    with tempfile.TemporaryDirectory() as tmp:
        simulate_episode(EpisodeSpec(preset="carrot", frames=args.frames, seed=0), Path(tmp) / "ep", config)
        with BagReader(Path(tmp) / "ep" / "bag") as bag:
            nir = [m.image for m in bag.messages("/camera/nir/image_raw") if isinstance(m, ImageMsg)]
            depth = [m.image for m in bag.messages("/camera/depth/image_raw") if isinstance(m, ImageMsg)]
    nird = VegetationPipeline(VegetationConfig(method="nird"))
    nird_fresh_plane = VegetationPipeline(VegetationConfig(method="nird", plane_stride=1,
                                                           plane_tracking=False))
    nir_only = VegetationPipeline(VegetationConfig(method="nir"))
    flat = config.mount.to_mount().base_from_optical
    pf = CascadedParticleFilter(config.particle_filter, nird.grid)
    times: dict[str, list[float]] = {
        "segmentation_nird": [], "ransac": [], "pf": [], "segmentation_nir_flat": [],
        "segmentation_nird_fresh_plane": []}
    stages: dict[str, list[float]] = {}
    for image, dep in zip(nir, depth, strict=True):
        t0 = time.perf_counter()
        seg = nird.run(nir=image, depth=dep, camera=camera)
        t1 = time.perf_counter()
        detect_rows_ransac(seg.points, config.ransac)
        t2 = time.perf_counter()
        pf.update(seg.binary, seg.seen)
        t3 = time.perf_counter()
        nir_only.run(nir=image, camera=camera, ground_from_optical=flat)
        t4 = time.perf_counter()
        nird_fresh_plane.run(nir=image, depth=dep, camera=camera)
        t5 = time.perf_counter()
        for key, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
            times[key].append(1000 * dt)
        for name, ms in seg.timings_ms.items():
            stages.setdefault(name, []).append(ms)
    med = {k: round(statistics.median(v), 1) for k, v in times.items()}
    med["total_nird_ransac_pf"] = round(med["segmentation_nird"] + med["ransac"] + med["pf"], 1)
    med["total_fresh_plane_ransac_pf"] = round(
        med["segmentation_nird_fresh_plane"] + med["ransac"] + med["pf"], 1)
    med["segmentation_nird_stages"] = {k: round(statistics.median(v), 1) for k, v in stages.items()}
    med["paper_total"] = 243.0
    med["goal_total"] = 10.0
    med["frames"] = args.frames
    print(json.dumps(med, indent=2))


if __name__ == "__main__":
    main()
