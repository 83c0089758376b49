"""Simulator speed: frames per second of 640x480 RGB + NIR + depth + labels with shadows.

Median over renders along a strawberry-straight drive. Measured in the same run: today's
renderer (shadow map, ``full``), the renderer of 2026-12-16 (``baseline``: a shadow ray per
lit pixel, benchmarks/renderer_2026_12_16.py), today's shading with shadow rays instead of
the map, no shadows, and Open3D's bare primary ray cast (the floor any renderer on
RaycastingScene pays). Also: the one-time shadow-map build, how many pixels' lit flag the map
decides differently from a shadow ray, and a check that masks and depth equal the baseline's.

    .venv/bin/python benchmarks/sim_fps.py [--frames 30] [--preset strawberry-straight]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

import numpy as np
from renderer_2026_12_16 import render_2026_12_16
from timing import median_ms

from agrivision.geometry import SE3
from agrivision.sim.episode import default_camera, default_mount
from agrivision.sim.field import build_field
from agrivision.sim.presets import get_preset
from agrivision.sim.render import Renderer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--preset", default="strawberry-straight")
    args = parser.parse_args()

    preset = get_preset(args.preset)
    field = build_field(preset.field, seed=0)
    renderer = Renderer(field.scene)
    camera, mount = default_camera(), default_mount()
    row = field.layout.rows // 2
    poses = []
    for x in np.linspace(3.0, 3.0 + 0.5 / 6 * args.frames, args.frames):  # 0.5 m/s at 6 fps
        y = float(field.layout.centerline_y(row, x))
        base = SE3.from_rpy((x, y, float(field.terrain.height(x, y))), yaw=float(field.layout.heading(x)))
        poses.append(base @ mount.base_from_optical)
    rng = np.random.default_rng(0)
    light = preset.lighting
    t0 = time.perf_counter()
    renderer._shadow_map(light.sun_direction.astype(np.float32), light.shadow_texel_m)
    build_s = time.perf_counter() - t0

    def full_render(p: SE3) -> object:
        return renderer.render(camera, p, light, preset.sensor, rng)

    full = median_ms(full_render, poses)
    baseline = median_ms(lambda p: render_2026_12_16(renderer, camera, p, light, preset.sensor, rng), poses)
    rays_light = replace(light, shadow_texel_m=0.0)
    rays = median_ms(lambda p: renderer.render(camera, p, rays_light, preset.sensor, rng), poses)
    no_shadow = replace(light, shadows=False)
    flat = median_ms(lambda p: renderer.render(camera, p, no_shadow, preset.sensor, rng), poses)
    optical = renderer._optical_rays(camera)

    def bare_cast(pose: SE3) -> None:
        d = (optical @ pose.rotation.T).astype(np.float32)
        renderer.cast(np.broadcast_to(pose.translation.astype(np.float32), d.shape), d)

    cast = median_ms(bare_cast, poses)
    differ, candidates = 0, 0
    for p in poses[:: max(1, len(poses) // 5)]:
        new, old = renderer.render(camera, p, light, None), render_2026_12_16(renderer, camera, p, light,
                                                                              preset.sensor, rng)
        for name in ("depth", "class_id", "instance_id", "strip", "material"):
            if not np.array_equal(getattr(new, name), old[name]):
                raise SystemExit(f"{name} differs from the 2026-12-16 renderer")
        by_ray = renderer.render(camera, p, rays_light, None).lit
        differ += int(np.count_nonzero(new.lit != by_ray))
        candidates += int(np.count_nonzero(new.lit | by_ray))
    result = {
        "preset": args.preset, "size": f"{camera.width}x{camera.height}", "frames": args.frames,
        "triangles": field.scene.n_triangles, "cpu_count": os.cpu_count(),
        "full_ms": round(full, 1), "full_fps": round(1000 / full, 2),
        "baseline_2026_12_16_ms": round(baseline, 1), "baseline_2026_12_16_fps": round(1000 / baseline, 2),
        "speed_up": round(baseline / full, 2),
        "shadow_rays_ms": round(rays, 1), "no_shadows_ms": round(flat, 1),
        "bare_cast_ms": round(cast, 1), "bare_cast_fps": round(1000 / cast, 2),
        "shadow_map_build_s": round(build_s, 2),
        "shadow_map_texels": list(renderer._shadow_map(light.sun_direction.astype(np.float32),
                                                       light.shadow_texel_m).shape),
        "lit_flag_differs_from_rays": round(differ / max(candidates, 1), 4),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
