"""Simulated greenhouse aisle for seed 2: a concrete path between cultivation benches whose
plants hang their branches into it, walls and a roof, with the class of every surface.

Seed 2's classes are building (structures: benches, walls, pipes), tree (plants) and
pavement (the floor); in a rendering their pixel class ids are :data:`GREENHOUSE_CLASS_IDS`
(0 stays the sky / background). Field frame: x along the aisle, y left, z up; the path is
``|y| < path_width / 2``, benches stand beyond it on both sides, and branches from the bench
plants reach over the path (the traversable obstacles of seed 2 Fig. 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from agrivision.classes import GREENHOUSE_CLASS_IDS
from agrivision.sim.field import leaf_quads, leaf_scene
from agrivision.sim.render import MATERIALS, NO_STRIP, Scene

FloatArray = NDArray[np.float64]

#: Pixel class ids of the renderer for seed 2's classes (building, tree, pavement); 0 = sky.


class GreenhouseSpec(BaseModel):
    """One aisle (ours; seed 2 shows a tomato greenhouse, Fig. 4, without dimensions)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    length_m: float = Field(12.0, gt=1.0, description="aisle length (m)")
    path_width_m: float = Field(1.0, gt=0.2, description="free floor between the benches (m)")
    bench_width_m: float = Field(0.8, gt=0.0, description="bench depth (m)")
    bench_height_m: float = Field(0.7, gt=0.0, description="bench top height (m)")
    plant_height_m: float = Field(1.2, gt=0.0, description="plant canopy above the bench (m)")
    plants_per_m: float = Field(3.0, gt=0.0, description="plants per metre of bench, each side")
    leaves_per_plant: int = Field(80, ge=1, description="leaves per plant")
    overhang_fraction: float = Field(0.2, ge=0.0, le=1.0,
                                     description="share of leaves on branches reaching into the path")
    overhang_reach_m: float = Field(0.45, ge=0.0, description="branch leaves start up to this far in "
                                                              "from 5 cm outside the path edge (m)")
    wall_distance_m: float = Field(3.0, gt=0.0, description="side walls' distance from the path centre (m)")
    roof_height_m: float = Field(3.5, gt=0.0, description="roof height (m)")


@dataclass(frozen=True)
class Greenhouse:
    """A built aisle: its scene and spec."""

    scene: Scene
    spec: GreenhouseSpec


def _box(lo: FloatArray, hi: FloatArray, class_id: int, rgb: tuple[float, float, float],
         material: int) -> Scene:
    """An axis-aligned box (12 triangles)."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [0, 5, 1], [0, 4, 5],
                  [1, 6, 2], [1, 5, 6], [2, 7, 3], [2, 6, 7], [3, 4, 0], [3, 7, 4]], np.int32)
    n = len(f)
    return Scene(v, f, np.full(n, class_id, np.uint8), np.zeros(n, np.int32), np.full(n, NO_STRIP, np.int16),
                 np.full(n, material, np.uint8), np.tile(rgb, (n, 1)).astype(np.float32),
                 np.full(n, 0.3, np.float32))


def build_greenhouse(spec: GreenhouseSpec, seed: int) -> Greenhouse:
    """Build an aisle from ``spec``; the same seed gives the same aisle."""
    rng = np.random.default_rng(seed)
    building, tree, pavement = (GREENHOUSE_CLASS_IDS[c] for c in ("building", "tree", "pavement"))
    half = spec.path_width_m / 2
    length, wall = spec.length_m, spec.wall_distance_m
    parts = [
        _box(np.array([-2.0, -wall, -0.05]), np.array([length + 2.0, wall, 0.0]), pavement,
             (0.45, 0.45, 0.42), MATERIALS["soil"]),
        _box(np.array([-2.0, wall, 0.0]), np.array([length + 2.0, wall + 0.1, spec.roof_height_m]), building,
             (0.7, 0.7, 0.72), MATERIALS["soil"]),
        _box(np.array([-2.0, -wall - 0.1, 0.0]), np.array([length + 2.0, -wall, spec.roof_height_m]), building,
             (0.7, 0.7, 0.72), MATERIALS["soil"]),
        _box(np.array([length + 2.0, -wall, 0.0]), np.array([length + 2.1, wall, spec.roof_height_m]), building,
             (0.65, 0.66, 0.7), MATERIALS["soil"]),
        _box(np.array([-2.0, -wall, spec.roof_height_m]),
             np.array([length + 2.1, wall, spec.roof_height_m + 0.05]), building, (0.85, 0.88, 0.9),
             MATERIALS["soil"]),
    ]
    for side in (-1.0, 1.0):
        near, far = half, half + spec.bench_width_m
        y0, y1 = sorted((side * near, side * far))
        parts.append(_box(np.array([0.0, y0, 0.0]), np.array([length, y1, spec.bench_height_m]), building,
                          (0.55, 0.5, 0.45), MATERIALS["soil"]))
        parts.append(_plants(spec, side, rng))
    return Greenhouse(scene=Scene.concat(parts), spec=spec)


def _plants(spec: GreenhouseSpec, side: float, rng: np.random.Generator) -> Scene:
    n_plants = max(1, int(spec.plants_per_m * spec.length_m))
    n = n_plants * spec.leaves_per_plant
    owner = np.repeat(np.arange(n_plants), spec.leaves_per_plant)
    x_plant = (np.arange(n_plants) + rng.uniform(0.2, 0.8, n_plants)) * spec.length_m / n_plants
    y_plant = side * (spec.path_width_m / 2 + spec.bench_width_m / 2)
    over = rng.random(n) < spec.overhang_fraction
    # Canopy leaves around the stem; branch leaves start at the bench edge and reach over the path.
    x = x_plant[owner] + rng.normal(0.0, 0.12, n)
    reach = rng.uniform(0.0, spec.overhang_reach_m, n)
    y = np.where(over, side * (spec.path_width_m / 2 + 0.05 - reach), y_plant + rng.normal(0.0, 0.15, n))
    z = np.where(over, rng.uniform(0.3, spec.bench_height_m + 0.4, n),
                 spec.bench_height_m + rng.uniform(0.05, spec.plant_height_m, n))
    yaw = rng.uniform(0, 2 * np.pi, n)
    tilt = np.radians(rng.uniform(-40.0, 40.0, n))
    length = rng.uniform(0.08, 0.2, n)
    corners, tris = leaf_quads(np.stack([x, y, z], -1), yaw, tilt, length, 0.6 * length)
    rgb = np.array([0.10, 0.32, 0.08]) * rng.uniform(0.8, 1.2, (n, 1))
    return leaf_scene(corners, tris, owner + 1, np.full(n, NO_STRIP, np.int64),
                      np.full(n, GREENHOUSE_CLASS_IDS["tree"], np.int64), MATERIALS["plant"], rgb,
                      np.full(n, 0.5))


__all__ = ["GREENHOUSE_CLASS_IDS", "GreenhouseSpec", "Greenhouse", "build_greenhouse"]
