"""Label projection speed: masks per second for 640x480 (seed 1 Sec. III-A).

Three implementations, same poses, same run:

* polygon fast path (``LabelProjector.project``): project the model rectangles, fill polygons;
* per-pixel with a cached lookup table (``LabelProjector.project_per_pixel``);
* straightforward per-pixel ray casting: every pixel's ray intersected with the ground for
  every frame (``pixel_to_ground`` on the whole pixel grid), then classified.

    .venv/bin/python benchmarks/label_projection.py [--masks 300]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from agrivision.geometry import Mount, PinholeCamera, pixel_to_ground
from agrivision.rowfollow.fieldmodel import FieldModel
from agrivision.rowfollow.labels import LabelProjector


def _per_frame_ms(fn, poses, repeats: int = 5) -> float:
    fn(*poses[0])
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for pose in poses:
            fn(*pose)
        runs.append((time.perf_counter() - t0) / len(poses))
    return 1000 * statistics.median(runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--masks", type=int, default=300)
    args = parser.parse_args()
    camera = PinholeCamera(612.605, 612.605, 324.919, 238.484, 640, 480)
    mount = Mount.tilted(0.96, np.radians(22.5), -0.033)
    model = FieldModel()
    projector = LabelProjector(camera, mount, model)
    rng = np.random.default_rng(0)
    poses = [(float(o), float(d), 0.0, 0.0) for o, d in zip(rng.uniform(-0.3, 0.3, args.masks),
                                                            rng.uniform(-0.2, 0.2, args.masks), strict=True)]
    grid = camera.pixel_grid()

    def ray_cast(offset: float, deviation: float, roll: float, pitch: float) -> np.ndarray:
        ground, _ = pixel_to_ground(camera, mount, grid, roll, pitch)
        c, s = np.cos(deviation), np.sin(deviation)
        along = c * ground[..., 0] - s * ground[..., 1]
        across = offset + s * ground[..., 0] + c * ground[..., 1]
        return model.classify(along, across)

    fast = _per_frame_ms(projector.project, poses)
    lut = _per_frame_ms(projector.project_per_pixel, poses[: max(20, args.masks // 10)], repeats=3)
    naive = _per_frame_ms(ray_cast, poses[:20], repeats=3)
    agree = float(np.mean(projector.project(*poses[1]) == ray_cast(*poses[1])))
    print(json.dumps({
        "size": "640x480", "masks": args.masks,
        "polygon_ms": round(fast, 3), "polygon_masks_per_s": round(1000 / fast, 1),
        "per_pixel_lut_ms": round(lut, 3), "per_pixel_lut_masks_per_s": round(1000 / lut, 1),
        "per_pixel_raycast_ms": round(naive, 3), "per_pixel_raycast_masks_per_s": round(1000 / naive, 1),
        "pixel_agreement_polygon_vs_raycast": round(agree, 5),
    }, indent=2))


if __name__ == "__main__":
    main()
