"""Halmetschlager et al. 2014 per-frame cost at 640x480 on one core: segmentation + RANSAC + filter.

Renders a short carrot drive (simulator), then runs three chains frame by frame, interleaved,
and reports the median of every stage: today's defaults; the pipeline before the speed work of
2026-12-17 (every pixel, RANSAC scored on every skeleton point; the same-run baseline); and the
paper's data preparation (a fresh RANSAC plane on all 307k points every frame). The paper's
figures: 15 + 83 + 145 = 243 ms.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/crop_lines_ms.py [--frames 20] [--repeats 3]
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

from agrivision.config import AgrivisionConfig, RansacConfig, VegetationConfig  # noqa: E402
from agrivision.croplines.particle import CascadedParticleFilter  # noqa: E402
from agrivision.croplines.ransac import detect_rows_ransac  # noqa: E402
from agrivision.croplines.vegetation import VegetationPipeline  # noqa: E402
from agrivision.experiments.crop_lines import experiment_config  # noqa: E402
from agrivision.io.bags import BagReader, ImageMsg  # noqa: E402
from agrivision.sim.episode import EpisodeSpec, default_camera, simulate_episode  # noqa: E402

#: The pipeline as it was before the speed work of 2026-12-17 (every pixel, a tracked plane
#: re-adopted every frame, RANSAC hypotheses scored on every skeleton point and a bundle every
#: frame for the proposals, the pattern sampled on every grid row).
BEFORE = {"vegetation": {"pixel_stride": 1, "plane_hold_deg": 0.0, "plane_hold_m": 0.0},
          "ransac": {"max_points": None},
          "particle_filter": {"proposal_while_locked": True, "unlocked_extra_updates": 0, "row_stride": 1,
                              "proposal_r_std_m": 0.01, "proposal_theta_std_deg": 0.5}}
#: The paper's data preparation: a fresh RANSAC plane on all 307k points every frame.
FRESH_PLANE = {"vegetation": {"pixel_stride": 1, "plane_stride": 1, "plane_tracking": False},
               "ransac": {"max_points": None}, "particle_filter": BEFORE["particle_filter"]}


class Chain:
    """Segmentation -> RANSAC -> seeded particle filter with one set of config overrides."""

    def __init__(self, config: AgrivisionConfig, overrides: dict[str, dict[str, object]]) -> None:
        self.vegetation = VegetationPipeline(VegetationConfig(method="nird", **overrides.get("vegetation", {})))
        self.ransac = RansacConfig(**overrides.get("ransac", {}))
        self.pf = CascadedParticleFilter(config.particle_filter.model_copy(
            update=overrides.get("particle_filter", {})), self.vegetation.grid)
        self.times: dict[str, list[float]] = {"segmentation": [], "ransac": [], "pf": [], "total": []}
        self.ransac_ran: list[float] = []  # ms of the frames whose bundle was found
        self.stages: dict[str, list[float]] = {}

    def frame(self, camera: object, nir: object, depth: object) -> None:
        t0 = time.perf_counter()
        seg = self.vegetation.run(nir=nir, depth=depth, camera=camera)
        t1 = time.perf_counter()
        # As CropLineRunner: the RANSAC bundle only on frames the filter draws from (seeding).
        ran = self.pf.wants_proposal
        pattern = detect_rows_ransac(seg.points, self.ransac) if ran else None
        t2 = time.perf_counter()
        self.pf.update(seg.binary, seg.seen, None,
                       None if pattern is None else (pattern.r, pattern.theta, pattern.d))
        t3 = time.perf_counter()
        if ran:
            self.ransac_ran.append(1000 * (t2 - t1))
        for key, dt in zip(self.times, (t1 - t0, t2 - t1, t3 - t2, t3 - t0), strict=True):
            self.times[key].append(1000 * dt)
        for name, ms in seg.timings_ms.items():
            self.stages.setdefault(name, []).append(ms)

    def medians(self) -> dict[str, object]:
        out: dict[str, object] = {k: round(statistics.median(v), 2) for k, v in self.times.items()}
        out["segmentation_stages"] = {k: round(statistics.median(v), 2) for k, v in self.stages.items()}
        out["total_mean"] = round(statistics.mean(self.times["total"]), 2)
        out["ransac_frames_share"] = round(len(self.ransac_ran) / len(self.times["total"]), 3)
        out["ransac_when_run"] = round(statistics.median(self.ransac_ran), 2) if self.ransac_ran else 0.0
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3, help="passes over the frames (median of all)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    config: AgrivisionConfig = experiment_config(quick=False)
    camera = default_camera(config)
    with tempfile.TemporaryDirectory() as tmp:
        simulate_episode(EpisodeSpec(preset="carrot", frames=args.frames, seed=0), Path(tmp) / "ep", config)
        with BagReader(Path(tmp) / "ep" / "bag") as bag:
            nir = [m.image for m in bag.messages("/camera/nir/image_raw") if isinstance(m, ImageMsg)]
            depth = [m.image for m in bag.messages("/camera/depth/image_raw") if isinstance(m, ImageMsg)]
    chains = {"default": Chain(config, {}), "before_2026_12_17": Chain(config, BEFORE),
              "fresh_plane_every_frame": Chain(config, FRESH_PLANE)}
    for _ in range(args.repeats):
        for image, dep in zip(nir, depth, strict=True):
            for chain in chains.values():  # interleaved, so load changes hit every chain alike
                chain.frame(camera, image, dep)
    result: dict[str, object] = {name: chain.medians() for name, chain in chains.items()}
    result.update({"paper_total": 243.0, "goal_total": 10.0, "frames": args.frames, "repeats": args.repeats,
                   "image_size": f"{camera.width}x{camera.height}"})
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
