"""Simulated greenhouse for Matsuzaki et al. 2018: parallel aisles between cultivation benches,
joined by headlands, with plants hanging into the aisles and the structure a robot must avoid.

The paper's classes are building (structure: benches, posts, heating pipes, walls, roof), tree
(plants) and pavement (the floor); in a rendering their pixel class ids are
:data:`GREENHOUSE_CLASS_IDS` (0 stays the background). Greenhouse frame: x along the aisles,
y left, z up. Aisle ``i`` is centred on ``y = i * aisle_pitch_m`` and runs ``0 <= x <=
length_m``; bench rows stand between neighbouring aisles (and beyond the outer two), each with a
row of plants whose branches reach into the aisles beside it; headlands of ``headland_m`` at both
ends join the aisles, so a drive can return to where it started (loop closure).

Plants cross the path in two ways, at densities that differ from aisle to aisle:

* **overhang**: branch leaves from the bench plants reaching up to ``overhang_reach_m`` into the
  path (share of each plant's leaves: ``aisle_overhang[i]``, cycled over the aisles);
* **curtains**: ``curtains_per_aisle`` stretches ``curtain_length_m`` long where hanging plants
  close the whole path width (the traversable obstacles of the paper's Fig. 1: an occupancy
  planner sees a wall there, the robot pushes through).

Floor, walls and bench fronts are tiled with small albedo variations, the texture that makes
feature odometry possible (real concrete, glass panes and bench boards have it too).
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


class GreenhouseSpec(BaseModel):
    """A greenhouse of parallel aisles (ours; the paper shows a tomato greenhouse, Fig. 4,
    without dimensions)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    aisles: int = Field(1, ge=1, le=20, description="parallel aisles")
    length_m: float = Field(12.0, gt=1.0, description="aisle (and bench) length (m)")
    headland_m: float = Field(2.0, gt=0.5, description="free floor beyond both bench ends (m)")
    path_width_m: float = Field(1.0, gt=0.2, description="free floor between the benches (m)")
    bench_width_m: float = Field(0.8, gt=0.0, description="bench depth (m)")
    bench_height_m: float = Field(0.7, gt=0.0, description="bench top height (m)")
    plant_height_m: float = Field(1.2, gt=0.0, description="plant canopy above the bench (m)")
    plants_per_m: float = Field(3.0, gt=0.0, description="plants per metre of bench row")
    leaves_per_plant: int = Field(80, ge=1, description="leaves per plant")
    overhang_fraction: float = Field(0.2, ge=0.0, le=1.0,
                                     description="share of leaves on branches reaching into the path "
                                                 "(aisles without an aisle_overhang value)")
    aisle_overhang: tuple[float, ...] = Field((), description="overhang share per aisle, cycled "
                                                              "(empty: overhang_fraction everywhere)")
    overhang_reach_m: float = Field(0.45, ge=0.0, description="branch leaves start up to this far in "
                                                              "from 5 cm outside the path edge (m)")
    curtains_per_aisle: int = Field(0, ge=0, description="stretches where hanging plants close the path")
    curtain_length_m: float = Field(0.5, gt=0.0, description="length of each curtain along the aisle (m)")
    curtain_leaves_per_m2: float = Field(120.0, gt=0.0, description="leaves per m^2 of curtain cross-section")
    post_spacing_m: float = Field(3.0, gt=0.2, description="structure posts along the bench rows (m)")
    wall_distance_m: float = Field(1.6, gt=0.0, description="side walls' distance from the outer aisles' "
                                                            "centres (m)")
    roof_height_m: float = Field(3.5, gt=0.0, description="roof height (m)")
    tile_m: float = Field(0.25, gt=0.02, description="texture tile of floor, walls and bench fronts (m)")

    @property
    def aisle_pitch_m(self) -> float:
        """Centre-to-centre distance of neighbouring aisles (one bench row between them)."""
        return self.path_width_m + self.bench_width_m

    def aisle_y(self, aisle: int) -> float:
        """y (m) of the centre line of aisle ``aisle``."""
        return aisle * self.aisle_pitch_m

    def overhang_of(self, aisle: int) -> float:
        """Overhang share of the leaves of the plants beside ``aisle``."""
        values = self.aisle_overhang or (self.overhang_fraction,)
        return float(values[aisle % len(values)])

    @property
    def extent_m(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``((x_min, x_max), (y_min, y_max))`` inside the walls (m)."""
        return ((-self.headland_m, self.length_m + self.headland_m),
                (-self.wall_distance_m, self.aisle_y(self.aisles - 1) + self.wall_distance_m))


@dataclass(frozen=True)
class Greenhouse:
    """A built greenhouse: its scene, spec and the curtains' ``(aisle, x_start, x_end)``."""

    scene: Scene
    spec: GreenhouseSpec
    curtains: tuple[tuple[int, float, float], ...] = ()


_BUILDING, _TREE, _PAVEMENT = (GREENHOUSE_CLASS_IDS[c] for c in ("building", "tree", "pavement"))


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


def _tiled_quad(origin: FloatArray, u: FloatArray, v: FloatArray, tile_m: float, class_id: int,
                rgb: tuple[float, float, float], rng: np.random.Generator, jitter: float = 0.15) -> Scene:
    """A planar rectangle ``origin + s u + t v`` (``s, t`` in [0, 1]) cut into tiles of about
    ``tile_m`` whose albedos vary by ``jitter`` (relative): texture for feature odometry."""
    nu = max(1, int(round(np.linalg.norm(u) / tile_m)))
    nv = max(1, int(round(np.linalg.norm(v) / tile_m)))
    s, t = np.meshgrid(np.arange(nu + 1) / nu, np.arange(nv + 1) / nv, indexing="ij")
    verts = origin + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = (i * (nv + 1) + j).reshape(-1)
    b, c, d = a + (nv + 1), a + nv + 2, a + 1
    tris = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)])
    shade = np.clip(rng.normal(1.0, jitter, nu * nv), 0.4, 1.6)
    albedo = np.clip(np.asarray(rgb)[None, :] * np.concatenate([shade, shade])[:, None], 0.0, 1.0)
    n = len(tris)
    return Scene(verts.astype(np.float32), tris.astype(np.int32), np.full(n, class_id, np.uint8),
                 np.zeros(n, np.int32), np.full(n, NO_STRIP, np.int16), np.full(n, MATERIALS["soil"], np.uint8),
                 albedo.astype(np.float32), np.full(n, 0.3, np.float32))


def build_greenhouse(spec: GreenhouseSpec, seed: int) -> Greenhouse:
    """Build the greenhouse of ``spec``; the same seed gives the same greenhouse."""
    rng = np.random.default_rng(seed)
    (x_lo, x_hi), (y_lo, y_hi) = spec.extent_m
    top = spec.roof_height_m
    parts = [
        _tiled_quad(np.array([x_lo, y_lo, 0.0]), np.array([x_hi - x_lo, 0, 0]), np.array([0, y_hi - y_lo, 0]),
                    spec.tile_m, _PAVEMENT, (0.45, 0.45, 0.42), rng),
        _box(np.array([x_lo - 0.5, y_lo - 0.5, -0.1]), np.array([x_hi + 0.5, y_hi + 0.5, 0.0]), _PAVEMENT,
             (0.45, 0.45, 0.42), MATERIALS["soil"]),
        _box(np.array([x_lo - 0.1, y_lo - 0.1, top]), np.array([x_hi + 0.1, y_hi + 0.1, top + 0.05]), _BUILDING,
             (0.85, 0.88, 0.9), MATERIALS["soil"]),
    ]
    wall_rgb = (0.7, 0.7, 0.72)
    for origin, u in (((x_lo, y_lo), (x_hi - x_lo, 0)), ((x_lo, y_hi), (x_hi - x_lo, 0)),
                      ((x_lo, y_lo), (0, y_hi - y_lo)), ((x_hi, y_lo), (0, y_hi - y_lo))):
        parts.append(_tiled_quad(np.array([*origin, 0.0]), np.array([*u, 0.0]), np.array([0, 0, top]),
                                 2 * spec.tile_m, _BUILDING, wall_rgb, rng, jitter=0.25))
    half_bench = spec.bench_width_m / 2
    for row in range(spec.aisles + 1):  # bench row `row` lies between aisles row - 1 and row
        yc = spec.aisle_y(row) - spec.aisle_pitch_m / 2
        y0, y1 = yc - half_bench, yc + half_bench
        parts.append(_box(np.array([0.0, y0, 0.2]), np.array([spec.length_m, y1, spec.bench_height_m]),
                          _BUILDING, (0.55, 0.5, 0.45), MATERIALS["soil"]))
        for y_face in (y0, y1):  # boarded bench fronts, textured
            parts.append(_tiled_quad(np.array([0.0, y_face, 0.2]), np.array([spec.length_m, 0, 0]),
                                     np.array([0, 0, spec.bench_height_m - 0.2]), spec.tile_m, _BUILDING,
                                     (0.55, 0.5, 0.45), rng, jitter=0.2))
            # Heating pipes along the bench, under its edge (structure the robot must not hit).
            inward = 0.06 if y_face == y0 else -0.06
            parts.append(_box(np.array([-0.1, y_face + inward - 0.025, 0.08]),
                              np.array([spec.length_m + 0.1, y_face + inward + 0.025, 0.13]), _BUILDING,
                              (0.8, 0.8, 0.82), MATERIALS["soil"]))
        for x in (-0.15, *np.arange(spec.post_spacing_m, spec.length_m, spec.post_spacing_m),
                  spec.length_m + 0.15):
            parts.append(_box(np.array([x - 0.04, yc - 0.04, 0.0]), np.array([x + 0.04, yc + 0.04, top]),
                              _BUILDING, (0.6, 0.62, 0.65), MATERIALS["soil"]))
        parts.append(_plants(spec, row, yc, rng))
    curtains: list[tuple[int, float, float]] = []
    for aisle in range(spec.aisles):
        for x0 in _curtain_starts(spec, rng):
            curtains.append((aisle, float(x0), float(x0 + spec.curtain_length_m)))
            parts.append(_curtain(spec, aisle, x0, rng))
    return Greenhouse(scene=Scene.concat(parts), spec=spec, curtains=tuple(curtains))


def _curtain_starts(spec: GreenhouseSpec, rng: np.random.Generator) -> FloatArray:
    """Start x of the curtains of one aisle: spread along it, never at its very ends."""
    n = spec.curtains_per_aisle
    if n == 0:
        return np.zeros(0)
    slot = (spec.length_m - 1.0) / n
    return 0.5 + slot * np.arange(n) + rng.uniform(0.0, max(0.0, slot - spec.curtain_length_m), n)


def _plants(spec: GreenhouseSpec, row: int, yc: float, rng: np.random.Generator) -> Scene:
    """The plants of bench row ``row`` (centre ``yc``): canopy above the bench, branches into
    the aisle on each side that has one."""
    n_plants = max(1, int(spec.plants_per_m * spec.length_m))
    n = n_plants * spec.leaves_per_plant
    owner = np.repeat(np.arange(n_plants), spec.leaves_per_plant)
    x_plant = (np.arange(n_plants) + rng.uniform(0.2, 0.8, n_plants)) * spec.length_m / n_plants
    # side -1: into aisle row - 1 (y below the bench); +1: into aisle row.
    sides = [s for s, aisle in ((-1.0, row - 1), (1.0, row)) if 0 <= aisle < spec.aisles]
    side = np.array(sides)[rng.integers(0, len(sides), n)]
    share = np.array([spec.overhang_of(row - 1 if s < 0 else row) for s in sides])
    over = rng.random(n) < share[(side > 0).astype(int) if len(sides) == 2 else np.zeros(n, int)]
    x = x_plant[owner] + rng.normal(0.0, 0.12, n)
    reach = rng.uniform(0.0, spec.overhang_reach_m, n)
    edge = yc + side * (spec.bench_width_m / 2)  # the path edge on that side
    # Canopy leaves start on the bench (within 0.3 m of its centre line); branch leaves beyond it.
    canopy_y = yc + np.clip(rng.normal(0.0, 0.15, n), -0.3, 0.3)
    y = np.where(over, edge + side * (reach - 0.05), canopy_y)
    z = np.where(over, rng.uniform(0.3, spec.bench_height_m + 0.4, n),
                 spec.bench_height_m + rng.uniform(0.05, spec.plant_height_m, n))
    return _leaves(np.stack([x, y, z], -1), owner + 1 + row * 10_000, rng)


def _curtain(spec: GreenhouseSpec, aisle: int, x0: float, rng: np.random.Generator) -> Scene:
    """Hanging plants closing the whole path width of ``aisle`` from ``x0`` for the curtain length."""
    half = spec.path_width_m / 2 + 0.05
    area = spec.curtain_length_m * 2 * half
    n = max(1, int(spec.curtain_leaves_per_m2 * area * 1.2))
    x = x0 + rng.uniform(0.0, spec.curtain_length_m, n)
    y = spec.aisle_y(aisle) + rng.uniform(-half, half, n)
    z = rng.uniform(0.25, spec.bench_height_m + 0.9, n)
    return _leaves(np.stack([x, y, z], -1), np.full(n, 900_000 + aisle), rng)


def _leaves(base: FloatArray, instance: NDArray[np.int64], rng: np.random.Generator) -> Scene:
    n = len(base)
    yaw = rng.uniform(0, 2 * np.pi, n)
    tilt = np.radians(rng.uniform(-40.0, 40.0, n))
    length = rng.uniform(0.08, 0.2, n)
    corners, tris = leaf_quads(base, yaw, tilt, length, 0.6 * length)
    rgb = np.array([0.10, 0.32, 0.08]) * rng.uniform(0.7, 1.3, (n, 1))
    return leaf_scene(corners, tris, np.asarray(instance, np.int64), np.full(n, NO_STRIP, np.int64),
                      np.full(n, _TREE, np.int64), MATERIALS["plant"], rgb, np.full(n, 0.5))


def surface_samples(scene: Scene, spacing_m: float, seed: int = 0
                    ) -> tuple[FloatArray, NDArray[np.uint8], FloatArray]:
    """``(N, 3)`` points spread over every triangle (about one per ``spacing_m^2``, at least one
    per triangle), their ``(N,)`` class ids and the ``(N, 3)`` unit normals of their triangles:
    the scene's true surface, for truth per voxel."""
    rng = np.random.default_rng(seed)
    tri = scene.vertices[scene.triangles].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    count = np.maximum(1, np.ceil(area / spacing_m ** 2)).astype(np.int64)
    owner = np.repeat(np.arange(len(tri)), count)
    a, b = rng.random(len(owner)), rng.random(len(owner))
    flip = a + b > 1  # fold the unit square onto the triangle: uniform barycentric samples
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    t = tri[owner]
    points = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return points, scene.class_id[owner], normal[owner]


__all__ = ["GREENHOUSE_CLASS_IDS", "GreenhouseSpec", "Greenhouse", "build_greenhouse", "surface_samples"]
