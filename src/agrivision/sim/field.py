"""Parametric, seeded crop-row fields built as a :class:`~agrivision.sim.render.Scene`.

The ground is one height-field mesh whose grid lines across the rows sit exactly on the
crop-row (bed) edges, so every ground triangle lies wholly in one crop row, lane or the
headland: class masks are exact, not rasterised approximations. Plants are small leaf
quads (vectorised), instanced per plant. Appearance variants follow seed 1 Fig. 2 (thin
plants, straw on lanes, strong shadows, red autumn leaves, green offshoots in lanes) and
seed 4 (dense elongated carrot rows, separated onion / radish plants, unstructured rows,
missing rows, weeds and dead plants lying near the ground).

Class ids (seed 1): 0 background (outside the outermost rows), 1 crop (bed / row band and
its plants), 2 lane. Each triangle keeps the index of its crop row or lane (``strip``);
the "3 middle rows / 2 middle lanes" rule of seed 1's labels is applied by label code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pydantic
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, model_validator

from agrivision.classes import BACKGROUND as CLASS_BACKGROUND
from agrivision.classes import CROP as CLASS_CROP
from agrivision.classes import LANE as CLASS_LANE
from agrivision.sim.render import (
    MATERIALS,
    NO_STRIP,
    Scene,
)
from agrivision.sim.terrain import RowLayout, Terrain

FloatArray = NDArray[np.float64]

Crop = Literal["strawberry", "carrot", "onion", "radish", "unstructured", "sugarbeet", "maize"]
LaneCover = Literal["soil", "straw", "offshoots"]

#: Ground mesh resolution along the rows (m) and the largest step across them (m).
GROUND_STEP_ALONG_M = 0.25
GROUND_STEP_ACROSS_M = 0.05
#: Margin of ground beyond the row ends and the outermost rows (m).
HEADLAND_M = 3.0
#: Width (m) of the sloped side of a raised bed, inside the bed width.
BED_SIDE_M = 0.08
#: Height (m) at which lane cover (straw, offshoots) and flat weeds float over the ground,
#: enough to avoid z-fighting with the ground triangles.
COVER_LIFT_M = 0.004

# Linear albedos (RGB, NIR): vegetation is dark in red/blue and bright in NIR; soil is not.
SOIL_RGB, SOIL_NIR = (0.30, 0.22, 0.16), 0.22
BED_SOIL_RGB, BED_SOIL_NIR = (0.24, 0.18, 0.13), 0.20
STRAW_RGB, STRAW_NIR = (0.62, 0.52, 0.32), 0.40
LEAF_RGB, LEAF_NIR = (0.07, 0.22, 0.05), 0.62
AUTUMN_RGB, AUTUMN_NIR = (0.38, 0.08, 0.04), 0.45
#: Other autumn colours of strawberry leaves: withered brown and orange.
AUTUMN_BROWN_RGB, AUTUMN_ORANGE_RGB = (0.20, 0.10, 0.04), (0.45, 0.22, 0.05)
DEAD_RGB, DEAD_NIR = (0.30, 0.24, 0.14), 0.28
WEED_RGB, WEED_NIR = (0.12, 0.30, 0.06), 0.58


class FieldSpec(BaseModel):
    """Parameters of a simulated field (all lengths in metres)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    crop: Crop = "strawberry"
    rows: int = pydantic.Field(7, ge=1, le=40)
    lane_spacing_m: float = pydantic.Field(1.25, gt=0.0, description="row centre to centre (seed 1: 1.25 m)")
    crop_width_m: float = pydantic.Field(0.60, gt=0.0, description="bed / row band width w_c")
    crop_width_jitter_m: float = pydantic.Field(0.0, ge=0.0, description="per-row width variation (uniform +-)")
    bed_height_m: float = pydantic.Field(0.15, ge=0.0, description="raised bed height (0 = flat rows)")
    row_length_m: float = pydantic.Field(30.0, gt=1.0)
    curvature_amplitude_m: float = pydantic.Field(0.0, ge=0.0)
    curvature_wavelength_m: float = pydantic.Field(60.0, gt=0.0)
    terrain_amplitude_m: float = pydantic.Field(0.0, ge=0.0, description="hills (give roll and pitch)")
    terrain_wavelength_m: float = pydantic.Field(20.0, gt=0.0)
    plant_spacing_m: float = pydantic.Field(0.30, gt=0.0, description="distance between plants along a row")
    plant_size_m: float = pydantic.Field(0.30, gt=0.0, description="plant diameter")
    plant_height_m: float = pydantic.Field(0.20, gt=0.0)
    leaves_per_plant: int = pydantic.Field(24, ge=1, le=400)
    leaf_fold: float = pydantic.Field(0.0, ge=0.0, le=1.0, description="leaf edges raised by this "
                                      "share of the half width (a V-shaped blade; 0 = flat quads)")
    leaf_droop: float = pydantic.Field(0.0, ge=0.0, le=1.0, description="leaf tips bent down by this "
                                       "share of the leaf length (an arched blade; 0 = straight)")
    thin_plants: bool = pydantic.Field(False, description="sparse, small plants (seed 1 Fig. 2a)")
    gap_probability: float = pydantic.Field(0.0, ge=0.0, lt=1.0, description="share of plants missing")
    missing_rows: tuple[int, ...] = ()
    autumn_share: float = pydantic.Field(0.0, ge=0.0, le=1.0, description="share of red autumn leaves")
    autumn_colour_spread: float = pydantic.Field(0.0, ge=0.0, le=1.0, description="autumn leaves blended "
                                                 "up to this share towards brown or orange (0 = all red)")
    lane_cover: LaneCover = "soil"
    lane_cover_density_per_m2: float = pydantic.Field(150.0, ge=0.0)
    straw_on_rows: bool = pydantic.Field(False, description="with lane_cover straw, the ground of the crop "
                                         "rows is straw too (crop residue over the whole field, as in "
                                         "no-till maize)")
    weed_density_per_m2: float = pydantic.Field(0.0, ge=0.0, description="low weeds near the ground")
    dead_plant_density_per_m2: float = pydantic.Field(0.0, ge=0.0, description="dead plants lying flat")

    @model_validator(mode="after")
    def _consistent(self) -> FieldSpec:
        if self.crop_width_m + self.crop_width_jitter_m >= self.lane_spacing_m:
            raise ValueError(
                f"crop_width_m + crop_width_jitter_m must be below lane_spacing_m "
                f"({self.crop_width_m} + {self.crop_width_jitter_m} >= {self.lane_spacing_m})"
            )
        if any(not 0 <= r < self.rows for r in self.missing_rows):
            raise ValueError(f"missing_rows must be in [0, {self.rows}), got {self.missing_rows}")
        return self


@dataclass(frozen=True)
class Field:
    """A built field: its geometry (exact truth) and the scene to render.

    Attributes:
        spec: the parameters it was built from.
        seed: the seed it was built with.
        layout: crop-row centre lines and widths.
        terrain: the ground height field.
        scene: triangles with classes, instances, strips, materials and albedos.
        ground_scene: the ground alone (terrain, beds, background plane; no plants, lane
            cover or weeds): the "footprint" truth of where rows and lanes are.
        plant_positions: ``(P, 3)`` plant centres at ground level (m).
        plant_rows: ``(P,)`` crop-row index of each plant (-1 for unstructured strays).
    """

    spec: FieldSpec
    seed: int
    layout: RowLayout
    terrain: Terrain
    scene: Scene
    ground_scene: Scene
    plant_positions: FloatArray
    plant_rows: NDArray[np.int64]

    def ground_height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """Surface height (m) of the bare ground mesh model: terrain plus raised beds."""
        return self.terrain.height(x, y) + _bed_profile(self.layout, self.spec.bed_height_m,
                                                        np.asarray(x), np.asarray(y))


def build_field(spec: FieldSpec, seed: int) -> Field:
    """Build the field described by ``spec``; the same seed gives the same field."""
    rng = np.random.default_rng(seed)
    widths = spec.crop_width_m + rng.uniform(-1, 1, spec.rows) * spec.crop_width_jitter_m
    layout = RowLayout(
        rows=spec.rows, lane_spacing_m=spec.lane_spacing_m, length_m=spec.row_length_m,
        crop_widths_m=tuple(float(w) for w in widths),
        curvature_amplitude_m=spec.curvature_amplitude_m,
        curvature_wavelength_m=spec.curvature_wavelength_m,
        missing_rows=tuple(spec.missing_rows),
    )
    terrain = Terrain.random(spec.terrain_amplitude_m, spec.terrain_wavelength_m, rng)
    ground = Scene.concat([_ground(layout, terrain, spec), _far_ground(layout, terrain)])
    parts = [ground]
    plants, plant_rows, plant_parts = _plants(layout, terrain, spec, rng)
    parts += plant_parts
    next_instance = len(plants) + 1
    if spec.lane_cover != "soil" and spec.lane_cover_density_per_m2 > 0:
        parts.append(_lane_cover(layout, terrain, spec, rng))
    if spec.weed_density_per_m2 > 0:
        parts.append(_flat_plants(layout, terrain, spec, rng, spec.weed_density_per_m2, "weed",
                                  WEED_RGB, WEED_NIR, next_instance))
        next_instance += 1 + int(spec.weed_density_per_m2 * _area(layout) * 2)
    if spec.dead_plant_density_per_m2 > 0:
        parts.append(_flat_plants(layout, terrain, spec, rng, spec.dead_plant_density_per_m2,
                                  "dead", DEAD_RGB, DEAD_NIR, next_instance))
    return Field(spec=spec, seed=seed, layout=layout, terrain=terrain, scene=Scene.concat(parts),
                 ground_scene=ground,
                 plant_positions=plants, plant_rows=plant_rows)


# ----------------------------------------------------------------------------- ground
def _area(layout: RowLayout) -> float:
    return layout.length_m * layout.rows * layout.lane_spacing_m


def _strip_of(layout: RowLayout, u: FloatArray) -> tuple[NDArray[np.int16], NDArray[np.uint8]]:
    """Strip index and class of across-row coordinates ``u`` (m)."""
    w = layout.lane_spacing_m
    nearest = np.clip(np.rint(u / w + (layout.rows - 1) / 2), 0, layout.rows - 1).astype(int)
    half = np.asarray(layout.crop_widths_m)[nearest] / 2
    offset = u - (nearest - (layout.rows - 1) / 2) * w
    in_bed = np.abs(offset) <= half + 1e-9
    lane_left = np.where(offset > 0, nearest, nearest - 1)  # lane between rows k and k + 1
    inside = (lane_left >= 0) & (lane_left < layout.rows - 1)
    strip = np.where(in_bed, 2 * nearest, np.where(inside, 2 * lane_left + 1, NO_STRIP))
    cls = np.where(in_bed, CLASS_CROP, np.where(inside, CLASS_LANE, CLASS_BACKGROUND))
    return strip.astype(np.int16), cls.astype(np.uint8)


def _bed_profile(layout: RowLayout, bed_height: float, x: FloatArray, y: FloatArray) -> FloatArray:
    """Height of the raised beds above the terrain: flat tops with sloped sides inside w_c."""
    if bed_height <= 0:
        return np.zeros(np.broadcast_shapes(np.shape(x), np.shape(y)))
    u = layout.lateral(x, y)
    w = layout.lane_spacing_m
    nearest = np.clip(np.rint(u / w + (layout.rows - 1) / 2), 0, layout.rows - 1).astype(int)
    half = np.asarray(layout.crop_widths_m)[nearest] / 2
    dist_in = half - np.abs(u - (nearest - (layout.rows - 1) / 2) * w)  # > 0 inside the bed
    return bed_height * np.clip(dist_in / BED_SIDE_M, 0.0, 1.0)


def _across_grid(layout: RowLayout) -> FloatArray:
    """Across-row coordinates of the ground grid lines, including every bed edge and side."""
    w = layout.lane_spacing_m
    lo = -(layout.rows - 1) / 2 * w - w / 2 - HEADLAND_M
    hi = -lo
    lines = list(np.arange(lo, hi + 1e-9, GROUND_STEP_ACROSS_M))
    for i, wc in enumerate(layout.crop_widths_m):
        c = layout.row_offset(i)
        for edge in (c - wc / 2, c - wc / 2 + BED_SIDE_M, c + wc / 2 - BED_SIDE_M, c + wc / 2):
            lines.append(edge)
    u = np.unique(np.round(lines, 9))
    # Drop grid lines too close to a bed edge (keeps triangles well shaped).
    edges = np.array([layout.row_offset(i) + s * wc / 2 for i, wc in enumerate(layout.crop_widths_m)
                      for s in (-1, 1)])
    sides = np.array([layout.row_offset(i) + s * (wc / 2 - BED_SIDE_M)
                      for i, wc in enumerate(layout.crop_widths_m) for s in (-1, 1)])
    keep_lines = np.concatenate([edges, sides])
    near = np.min(np.abs(u[:, None] - keep_lines[None, :]), axis=1)
    is_keep = near < 1e-9
    return u[is_keep | (near > GROUND_STEP_ACROSS_M / 3)]


def _ground(layout: RowLayout, terrain: Terrain, spec: FieldSpec) -> Scene:
    xs = np.arange(-HEADLAND_M, layout.length_m + HEADLAND_M + 1e-9, GROUND_STEP_ALONG_M)
    us = _across_grid(layout)
    X, U = np.meshgrid(xs, us, indexing="ij")
    Y = U + layout.bend(X)
    Z = terrain.height(X, Y) + _bed_profile(layout, spec.bed_height_m, X, Y)
    vertices = np.stack([X, Y, Z], -1).reshape(-1, 3)
    nx, nu = X.shape
    idx = np.arange(nx * nu).reshape(nx, nu)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    triangles = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                                np.stack([a, c, d], -1).reshape(-1, 3)])
    u_mid = np.tile(((us[:-1] + us[1:]) / 2)[None, :], (nx - 1, 1)).reshape(-1)
    u_mid = np.concatenate([u_mid, u_mid])
    strip, cls = _strip_of(layout, u_mid)
    in_bed = cls == CLASS_CROP
    raised = spec.bed_height_m > 0
    rgb = np.where(in_bed[:, None] & raised, BED_SOIL_RGB, SOIL_RGB)
    nir = np.where(in_bed & raised, BED_SOIL_NIR, SOIL_NIR)
    # Per-triangle brightness texture so soil is not flat-coloured (seeded by position).
    tex = 0.85 + 0.3 * _hash01(triangles[:, 0])
    straw = np.zeros(len(cls), bool)
    if spec.lane_cover == "straw":
        straw = (cls == CLASS_LANE) | ((cls == CLASS_CROP) & spec.straw_on_rows)
        rgb = np.where(straw[:, None], STRAW_RGB, rgb)
        nir = np.where(straw, STRAW_NIR, nir)
    n = len(triangles)
    return Scene(
        vertices=vertices.astype(np.float32), triangles=triangles.astype(np.int32),
        class_id=cls, instance_id=np.zeros(n, np.int32), strip=strip,
        material=np.where(straw, MATERIALS["straw"], MATERIALS["soil"]).astype(np.uint8),
        albedo_rgb=(rgb * tex[:, None]).astype(np.float32), albedo_nir=(nir * tex).astype(np.float32),
    )


#: Half-size (m) of the flat background plane that carries the view out to the horizon.
FAR_GROUND_HALF_M = 2000.0
#: Gap (m) between the lowest possible terrain and the background plane.
FAR_GROUND_CLEARANCE_M = 0.05


def _far_ground(layout: RowLayout, terrain: Terrain) -> Scene:
    """A large flat plane under the field (class background) so the view reaches the horizon
    as in real photos; it sits below the lowest possible terrain (the sum of the wave
    amplitudes), hidden wherever the field mesh is."""
    z = -(float(np.sum(np.abs(terrain.amplitudes))) + FAR_GROUND_CLEARANCE_M)
    h = FAR_GROUND_HALF_M
    cx = layout.length_m / 2
    vertices = np.array([[cx - h, -h, z], [cx + h, -h, z], [cx + h, h, z], [cx - h, h, z]])
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    return Scene(
        vertices=vertices.astype(np.float32), triangles=triangles.astype(np.int32),
        class_id=np.full(2, CLASS_BACKGROUND, np.uint8), instance_id=np.zeros(2, np.int32),
        strip=np.full(2, NO_STRIP, np.int16), material=np.full(2, MATERIALS["soil"], np.uint8),
        albedo_rgb=np.tile(np.asarray(SOIL_RGB, np.float32), (2, 1)),
        albedo_nir=np.full(2, SOIL_NIR, np.float32),
    )


def _hash01(values: NDArray[np.int64]) -> FloatArray:
    """Deterministic pseudo-random numbers in [0, 1) from integers (no generator state)."""
    v = (values.astype(np.uint64) * np.uint64(2654435761)) % np.uint64(2**32)
    return (v.astype(np.float64) / 2**32) % 1.0


# ----------------------------------------------------------------------------- leaves
def leaf_quads(centres: FloatArray, yaw: FloatArray, tilt: FloatArray, length: FloatArray,
           width: FloatArray) -> tuple[FloatArray, NDArray[np.int64]]:
    """Leaf quads: ``(N, 4, 3)`` corners and ``(2N, 3)`` triangles.

    A leaf starts at its centre (its base) and extends ``length`` along the direction with
    azimuth ``yaw`` raised ``tilt`` above the horizontal; ``width`` is across it, horizontal.
    """
    n = len(centres)
    along = np.stack([np.cos(tilt) * np.cos(yaw), np.cos(tilt) * np.sin(yaw), np.sin(tilt)], -1)
    across = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros(n)], -1)
    half = (width / 2)[:, None] * across
    tip = centres + length[:, None] * along
    mid = centres + 0.5 * length[:, None] * along
    corners = np.stack([centres, mid - half, tip, mid + half], 1)
    base = 4 * np.arange(n)
    tris = np.concatenate([np.stack([base, base + 1, base + 2], -1),
                           np.stack([base, base + 2, base + 3], -1)])
    return corners.reshape(-1, 3), tris


def leaf_mesh(centres: FloatArray, yaw: FloatArray, tilt: FloatArray, length: FloatArray,
              width: FloatArray, fold: float = 0.0, droop: float = 0.0
              ) -> tuple[FloatArray, NDArray[np.int64]]:
    """Leaves that are not flat: ``(6N, 3)`` vertices and ``(4N, 3)`` triangles (triangle k of
    every leaf in block k, as :func:`leaf_quads` orders its two).

    The blade of :func:`leaf_quads` with its midrib bent down by ``droop * length * s^2`` at the
    share ``s`` of its length (an arched leaf) and its edges at mid length raised by ``fold``
    times the half width (a V-shaped blade): base, left, midrib, right at mid length, tip;
    triangles base-left-mid, base-mid-right, mid-left-tip, mid-tip-right. ``fold = droop = 0``
    gives :func:`leaf_quads`' flat diamonds exactly.
    """
    if fold == 0 and droop == 0:
        return leaf_quads(centres, yaw, tilt, length, width)
    n = len(centres)
    along = np.stack([np.cos(tilt) * np.cos(yaw), np.cos(tilt) * np.sin(yaw), np.sin(tilt)], -1)
    across = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros(n)], -1)
    up = np.array([0.0, 0.0, 1.0])

    def midrib(share: float) -> FloatArray:
        return (centres + share * length[:, None] * along
                - (droop * share**2 * length)[:, None] * up)

    mid, tip = midrib(0.5), midrib(1.0)
    half = (width / 2)[:, None] * across
    raise_ = (fold * width / 2)[:, None] * up
    vertices = np.stack([centres, mid - half + raise_, mid, mid + half + raise_, tip], 1)
    base = 5 * np.arange(n)
    b, left, m, right, t = base, base + 1, base + 2, base + 3, base + 4
    tris = np.concatenate([np.stack(corners, -1) for corners in
                           ((b, left, m), (b, m, right), (m, left, t), (m, t, right))])
    return vertices.reshape(-1, 3), tris


def leaf_scene(corners: FloatArray, tris: NDArray[np.int64], leaf_instance: NDArray[np.int64],
                leaf_strip: NDArray[np.int64], leaf_class: NDArray[np.int64], material: int,
                leaf_rgb: FloatArray, leaf_nir: FloatArray) -> Scene:
    """Scene of leaves (:func:`leaf_quads`, :func:`leaf_mesh`) with per-leaf attributes repeated
    for each of a leaf's triangles (blocks of one triangle per leaf)."""
    per_leaf = len(tris) // len(leaf_instance) if len(leaf_instance) else 2
    rep = lambda a: np.concatenate([a] * per_leaf)  # noqa: E731 -- one copy per triangle block
    n = len(tris)
    return Scene(
        vertices=corners.astype(np.float32), triangles=tris.astype(np.int32),
        class_id=rep(leaf_class).astype(np.uint8), instance_id=rep(leaf_instance).astype(np.int32),
        strip=rep(leaf_strip).astype(np.int16), material=np.full(n, material, np.uint8),
        albedo_rgb=rep(leaf_rgb).astype(np.float32), albedo_nir=rep(leaf_nir).astype(np.float32),
    )


# Crop shapes: (leaf length factor, leaf width factor, tilt range deg, height factor).
_CROP_SHAPES = {
    "strawberry": (0.22, 0.20, (0.0, 40.0), 1.0),
    "carrot": (0.55, 0.22, (25.0, 70.0), 1.0),
    "onion": (1.10, 0.05, (60.0, 88.0), 0.15),
    "radish": (0.50, 0.35, (5.0, 35.0), 0.3),
    "unstructured": (0.45, 0.35, (5.0, 50.0), 0.8),
    # Young sugar beet: broad blades on petioles, a rosette half as high as wide.
    "sugarbeet": (0.50, 0.32, (20.0, 60.0), 0.5),
    # Young maize (V3-V6): few long, narrow blades rising from the stem and arching over.
    "maize": (0.75, 0.09, (25.0, 65.0), 1.0),
}


def _plant_centres(layout: RowLayout, terrain: Terrain, spec: FieldSpec,
                   rng: np.random.Generator) -> tuple[FloatArray, NDArray[np.int64]]:
    """Plant base points (on the bed top) and their row indices."""
    xs_all, rows_all, us_all = [], [], []
    spacing = spec.plant_spacing_m * (1.6 if spec.thin_plants else 1.0)
    for row in range(layout.rows):
        if row in layout.missing_rows:
            continue
        xs = np.arange(spacing / 2, layout.length_m, spacing)
        xs = xs + rng.uniform(-0.25, 0.25, xs.size) * spacing
        half = layout.crop_widths_m[row] / 2
        if spec.crop == "carrot":
            us = rng.uniform(-0.6, 0.6, xs.size) * half  # dense band filling the row
        elif spec.crop == "unstructured":
            us = rng.normal(0.0, 0.9, xs.size) * half  # plants stray far off the line
        else:
            us = rng.normal(0.0, 0.12, xs.size) * half
        keep = rng.uniform(size=xs.size) >= spec.gap_probability
        xs_all.append(xs[keep])
        us_all.append(layout.row_offset(row) + us[keep])
        rows_all.append(np.full(int(keep.sum()), row))
    if not xs_all:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    x = np.concatenate(xs_all)
    u = np.concatenate(us_all)
    y = u + layout.bend(x)
    z = terrain.height(x, y) + _bed_profile(layout, spec.bed_height_m, x, y)
    return np.stack([x, y, z], -1), np.concatenate(rows_all).astype(np.int64)


def _plants(layout: RowLayout, terrain: Terrain, spec: FieldSpec, rng: np.random.Generator
            ) -> tuple[FloatArray, NDArray[np.int64], list[Scene]]:
    centres, rows = _plant_centres(layout, terrain, spec, rng)
    if len(centres) == 0:
        return centres, rows, []
    length_f, width_f, (tilt_lo, tilt_hi), height_f = _CROP_SHAPES[spec.crop]
    size = spec.plant_size_m * (0.55 if spec.thin_plants else 1.0)
    leaves = max(1, spec.leaves_per_plant // (2 if spec.thin_plants else 1))
    p = len(centres)
    plant_scale = rng.uniform(0.7, 1.3, p)
    leaf_plant = np.repeat(np.arange(p), leaves)
    n = leaf_plant.size
    scale = plant_scale[leaf_plant]
    # Leaves start near the plant's crown, spread over its footprint, up to its height.
    radius = 0.25 * size * scale * np.sqrt(rng.uniform(size=n))
    ang = rng.uniform(0, 2 * np.pi, n)
    lift = spec.plant_height_m * height_f * scale * rng.uniform(0.1, 0.8, n)
    base = centres[leaf_plant] + np.stack([radius * np.cos(ang), radius * np.sin(ang), lift], -1)
    yaw = ang + rng.normal(0, 0.4, n)
    tilt = np.radians(rng.uniform(tilt_lo, tilt_hi, n))
    length = length_f * size * scale * rng.uniform(0.7, 1.2, n)
    if spec.crop == "onion":
        length = np.maximum(length, spec.plant_height_m * scale)
    width = width_f * size * scale * rng.uniform(0.7, 1.2, n)
    corners, tris = leaf_mesh(base, yaw, tilt, length, width, spec.leaf_fold, spec.leaf_droop)
    autumn = rng.uniform(size=n) < spec.autumn_share
    shade = rng.uniform(0.75, 1.25, n)
    rgb = np.where(autumn[:, None], AUTUMN_RGB, LEAF_RGB) * shade[:, None]
    if spec.autumn_colour_spread > 0:
        # By a hash of the leaf index, not the generator: every other draw stays as it was.
        leaf = np.arange(n)
        mix = (spec.autumn_colour_spread * _hash01(leaf))[:, None]
        target = np.where(_hash01(leaf + 7919)[:, None] < 0.5, AUTUMN_BROWN_RGB, AUTUMN_ORANGE_RGB)
        rgb = np.where(autumn[:, None], (1 - mix) * rgb + mix * target * shade[:, None], rgb)
    nir = np.where(autumn, AUTUMN_NIR, LEAF_NIR) * rng.uniform(0.9, 1.1, n)
    strip = 2 * rows[leaf_plant]
    cls = np.full(n, CLASS_CROP)
    scene = leaf_scene(corners, tris, leaf_plant + 1, strip, cls, MATERIALS["plant"], rgb, nir)
    return centres, rows, [scene]


def _lane_points(layout: RowLayout, terrain: Terrain, spec: FieldSpec, rng: np.random.Generator,
                 density: float, lanes_only: bool) -> FloatArray:
    """Random ground points, in lanes only or anywhere between the outer rows."""
    w = layout.lane_spacing_m
    n = rng.poisson(density * _area(layout))
    x = rng.uniform(0, layout.length_m, n)
    u = rng.uniform(layout.row_offset(0) - w / 2, layout.row_offset(layout.rows - 1) + w / 2, n)
    if lanes_only:
        _, cls = _strip_of(layout, u)
        keep = cls == CLASS_LANE
        x, u = x[keep], u[keep]
    y = u + layout.bend(x)
    z = terrain.height(x, y) + _bed_profile(layout, spec.bed_height_m, x, y) + COVER_LIFT_M
    return np.stack([x, y, z], -1)


def _lane_cover(layout: RowLayout, terrain: Terrain, spec: FieldSpec,
                rng: np.random.Generator) -> Scene:
    """Straw stalks or green offshoots (runners) lying on the lanes."""
    pts = _lane_points(layout, terrain, spec, rng, spec.lane_cover_density_per_m2,
                       lanes_only=not (spec.straw_on_rows and spec.lane_cover == "straw"))
    n = len(pts)
    yaw = rng.uniform(0, 2 * np.pi, n)
    straw = spec.lane_cover == "straw"
    length = rng.uniform(0.08, 0.22, n) if straw else rng.uniform(0.05, 0.15, n)
    width = rng.uniform(0.004, 0.008, n) if straw else rng.uniform(0.02, 0.05, n)
    corners, tris = leaf_quads(pts, yaw, np.zeros(n), length, width)
    u = layout.lateral(pts[:, 0], pts[:, 1])
    strip, cls = _strip_of(layout, u)
    shade = rng.uniform(0.7, 1.3, n)[:, None]
    rgb = (np.asarray(STRAW_RGB) if straw else np.asarray(WEED_RGB)) * shade
    nir = np.full(n, STRAW_NIR if straw else WEED_NIR)
    material = MATERIALS["straw"] if straw else MATERIALS["offshoot"]
    return leaf_scene(corners, tris, np.zeros(n, np.int64), strip.astype(np.int64),
                       cls.astype(np.int64), material, rgb, nir)


def _flat_plants(layout: RowLayout, terrain: Terrain, spec: FieldSpec, rng: np.random.Generator,
                 density: float, kind: str, rgb0: tuple[float, float, float], nir0: float,
                 first_instance: int) -> Scene:
    """Small rosettes lying within a few cm of the ground: weeds or dead plants (seed 4)."""
    pts = _lane_points(layout, terrain, spec, rng, density, lanes_only=False)
    p = len(pts)
    leaves = 6
    leaf_plant = np.repeat(np.arange(p), leaves)
    n = leaf_plant.size
    yaw = rng.uniform(0, 2 * np.pi, n)
    tilt = np.radians(rng.uniform(0, 12, n))
    length = rng.uniform(0.03, 0.07, n)
    corners, tris = leaf_quads(pts[leaf_plant], yaw, tilt, length, 0.5 * length)
    u = layout.lateral(pts[leaf_plant, 0], pts[leaf_plant, 1])
    strip, cls = _strip_of(layout, u)
    rgb = np.asarray(rgb0) * rng.uniform(0.8, 1.2, (n, 1))
    nir = np.full(n, nir0)
    return leaf_scene(corners, tris, first_instance + leaf_plant, strip.astype(np.int64),
                       cls.astype(np.int64), MATERIALS[kind], rgb, nir)
