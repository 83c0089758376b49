"""The renderer's shading as it was on 2026-12-16 (commit c96e05d), the baseline that
``sim_fps.py`` times in the same run: one shadow ray per lit pixel, per-output gathers and
selects, gamma and ``standard_normal`` noise per channel group. It runs on today's
:class:`~agrivision.sim.render.Renderer` (same scene, same ray cast), so the ratio measures
what changed in shading and shadows, not Open3D."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from agrivision.geometry import SE3, PinholeCamera
from agrivision.sim.render import DISPLAY_GAMMA, SHADOW_EPSILON_M, Lighting, Renderer, SensorModel

GAMMA_LUT = (255.0 * np.linspace(0.0, 1.0, 16384) ** (1.0 / DISPLAY_GAMMA)).astype(np.float32)


def render_2026_12_16(renderer: Renderer, camera: PinholeCamera, world_from_optical: SE3,
                      lighting: Lighting, sensor: SensorModel, rng: np.random.Generator
                      ) -> dict[str, np.ndarray]:
    """RGB, NIR, depth, classes, instances, strips, materials and the lit mask, as then."""
    h, w = camera.height, camera.width
    d_opt = renderer._optical_rays(camera)
    d_world = d_opt @ world_from_optical.rotation.T.astype(np.float32)
    origin = world_from_optical.translation.astype(np.float32)
    t_hit, prim, normals = renderer.cast(np.broadcast_to(origin, d_world.shape), d_world)
    hit = prim >= 0
    idx = np.where(hit, prim, 0)
    sc = renderer.scene
    depth = np.where(hit, t_hit * d_opt[:, 2], np.float32(0.0))
    flip = np.where(np.einsum("ij,ij->i", normals, d_world) > 0, -1.0, 1.0).astype(np.float32)
    sun_dir = lighting.sun_direction.astype(np.float32)
    cos_sun = np.maximum((normals @ sun_dir) * flip, 0.0) * hit
    lit = cos_sun > 0
    if lighting.shadows and np.any(lit):
        sel = np.flatnonzero(lit)
        rays = np.empty((sel.size, 6), np.float32)
        rays[:, :3] = (origin + d_world[sel] * t_hit[sel, None]
                       + SHADOW_EPSILON_M * flip[sel, None] * normals[sel])
        rays[:, 3:] = sun_dir
        occluded = renderer._raycaster.test_occlusions(
            o3d.core.Tensor.from_numpy(rays), tfar=lighting.shadow_range_m, nthreads=renderer.threads).numpy()
        lit[sel[occluded]] = False
        cos_sun[sel[occluded]] = 0.0
    irradiance = (lighting.ambient + lighting.sun * cos_sun).astype(np.float32)
    rgb_lin = sc.albedo_rgb[idx] * irradiance[:, None]
    rgb_lin[~hit] = np.asarray(lighting.sky_rgb, np.float32)
    nir_lin = sc.albedo_nir[idx] * irradiance
    nir_lin[~hit] = lighting.sky_nir

    def expose(linear: np.ndarray) -> np.ndarray:
        scaled = linear * (sensor.exposure * (GAMMA_LUT.size - 1))
        index = np.clip(scaled, 0, GAMMA_LUT.size - 1).astype(np.int32)
        img = GAMMA_LUT[index]
        img = img + np.float32(sensor.noise_sigma) * rng.standard_normal(img.shape, np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    return {
        "rgb": expose(rgb_lin.reshape(h, w, 3)), "nir": expose(nir_lin.reshape(h, w)),
        "depth": depth.reshape(h, w),
        "class_id": np.where(hit, sc.class_id[idx], 0).astype(np.uint8).reshape(h, w),
        "instance_id": np.where(hit, sc.instance_id[idx], 0).astype(np.int32).reshape(h, w),
        "strip": np.where(hit, sc.strip[idx], -1).astype(np.int16).reshape(h, w),
        "material": np.where(hit, sc.material[idx], 255).astype(np.uint8).reshape(h, w),
        "lit": lit.reshape(h, w),
    }
