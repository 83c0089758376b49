"""Simulated sorghum plot (Baweja et al. 2017): upright, tapering stalks with leaves, seen from
the side by a stereo camera, with the exact width of every stalk at every height.

Baweja et al. 2017 Sec. 4.1: a row is divided into 7 ft (2.134 m) ranges of about 33 stalks,
imaged from about 0.8 m by a 9 MP stereo camera with flashes; widths were measured with
callipers at 12 in (30.48 cm) and 24 in above the ground, where the stalks taper; the count
suffered from tillers, thin side shoots hard to tell from stunted stalks (Sec. 4.2).

Geometry (field frame: x along the row, y across it, z up; the row line is ``y = 0``):

* A **stalk** is a tube along its (leaning) axis with an elliptic cross-section, a polygon of
  ``STALK_SIDES`` facets whose vertices lie on the ellipse. Its semi-axis ``a`` lies along the
  row (field x projected into the plane perpendicular to the axis, then turned by a small
  random orientation angle about the axis) and ``b = ratio * a`` across it, with ``ratio ~
  U(1, ellipticity_max)``. Both shrink linearly along the axis (the taper).
* **The calliper truth is the along-row axis**: :meth:`StalkPlot.diameter_at` returns ``2 a``
  at a height, the width a camera looking across the row (along field y) sees when the
  orientation angle is 0; :meth:`StalkPlot.diameters_at` returns both ``(2 a, 2 b)``. With the
  orientation jitter the silhouette is ``2 sqrt(a^2 cos^2 t + b^2 sin^2 t)``: at 3 deg and
  ``b / a = 1.15`` that is 0.1 % wider than ``2 a``. Widths are taken perpendicular to the
  axis (a calliper held square to the stalk), and "height" means height above the ground of
  the axis point.
* **Nodes** (``node_spacing_m > 0``): the stalk is cut into internodes; each node is a darker
  band ``node_band_m`` high, each internode has its own colour, and each facet a slight
  stripe (``facet_colour_sd``), so the stalk has texture for stereo matching.
* **Sheaths** (``sheath_fraction > 0``): a tube ``sheath_thickness_mm`` wider than the stalk
  (flared to twice that at its top) covering ``sheath_fraction`` of the internode just above
  each node; class leaf, instance 0, so it hides the stalk's silhouette there.
* **Tillers** (``tillers_per_stalk > 0``): Poisson-many thin side shoots per stalk, starting
  beside its foot and leaning outwards; class :data:`~agrivision.classes.TILLER`, own
  instance ids after the stalks', not counted as stalks (:attr:`StalkPlot.tillers`).
* **Leaves**: flat quads from the stalk axis (class leaf, instance 0), the main occluders.

Every new feature defaults to off: ``StalkPlotSpec()`` is the plain plot of round, untextured
stalks that the width experiment was built on (its layout, diameters and leaves are drawn from
the same random stream as before). :data:`HARD_STALK_PLOT` switches everything on.
Class ids are :data:`STALK_CLASSES`; stalk ``k`` is instance ``k + 1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from agrivision.classes import LEAF as CLASS_LEAF
from agrivision.classes import STALK as CLASS_STALK
from agrivision.classes import STALK_CLASSES
from agrivision.classes import TILLER as CLASS_TILLER
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.transforms import SE3
from agrivision.sim.field import leaf_quads, leaf_scene
from agrivision.sim.render import MATERIALS, NO_STRIP, Scene

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Facets around a stalk: vertices on the ellipse, so the silhouette along the row axis is
#: exact and across the view it varies by at most 1 - cos(pi / 32) = 0.5 %.
STALK_SIDES = 32
#: Rings along a plain stalk (the taper and lean are linear, so few are needed).
STALK_RINGS = 4
#: Facets of a sheath and of a tiller: occluders and distractors, whose widths nothing measures.
SHEATH_SIDES = 16
TILLER_SIDES = 12
#: A sheath's extra radius at its top edge relative to its bottom (the collar opens up).
SHEATH_FLARE = 2.0
#: A tiller's tip diameter relative to its base (young shoots taper strongly).
TILLER_TIP_RATIO = 0.6
#: Per-stalk spread of the mean internode length (relative, uniform): plants differ.
NODE_SPACING_SPREAD = 0.15
#: The thinnest base diameter drawn, relative to the mean (the normal's lower tail is cut).
MIN_DIAMETER_FRACTION = 0.4
#: Smallest semi-axis of a built ring (m): a thin, strongly tapered stalk would otherwise turn
#: inside out near its top (far above the calliper heights, where the truth stays linear).
MIN_RADIUS_M = 5e-4
#: Calliper height of Baweja et al.'s ground truth (12 in).
MEASURE_HEIGHT_M = 0.3048
#: Half size of the ground square around the plot (m).
GROUND_HALF_M = 30.0
#: Linear albedos (ours, from photographs of green sorghum): stalk, blade, sheath (yellower
#: than the blade, older tissue), tiller (greener, young tissue), soil.
STALK_RGB = (0.32, 0.36, 0.16)
LEAF_RGB = (0.12, 0.30, 0.08)
SHEATH_RGB = (0.24, 0.30, 0.11)
TILLER_RGB = (0.20, 0.34, 0.12)
SOIL_RGB = (0.30, 0.22, 0.15)
#: NIR albedos: plant tissue reflects NIR strongly, soil less.
STALK_NIR, LEAF_NIR, SOIL_NIR = 0.45, 0.5, 0.3
#: Random stream (next to the seed) of the features added after the plain plot, so a plain
#: spec draws the same plot whatever is added.
DETAIL_STREAM = 1


class StalkPlotSpec(BaseModel):
    """One range of a sorghum row (Baweja et al. 2017 Sec. 4.1 where it speaks; the rest ours).

    The defaults are the plain plot (no nodes, sheaths, tillers; round stalks);
    :data:`HARD_STALK_PLOT` is the harder one.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    length_m: float = Field(2.134, gt=0.0, description="range length (7 ft)")
    stalks: int = Field(33, ge=1, description="stalks per range (paper: ~33)")
    base_diameter_mm: float = Field(20.0, gt=0.0, description="mean along-row diameter at the ground (mm)")
    diameter_sd_mm: float = Field(3.5, ge=0.0, description="spread of base diameters (mm)")
    taper_mm_per_m: float = Field(6.0, ge=0.0, description="along-row diameter lost per metre of stalk (mm/m)")
    height_m: float = Field(1.6, gt=0.0, description="stalk length along its axis (m)")
    lean_sd_deg: float = Field(4.0, ge=0.0, description="lean from the vertical (1 sigma, deg)")
    row_jitter_m: float = Field(0.02, ge=0.0, description="stalk offsets across the row (1 sigma, m)")
    leaves_per_stalk: int = Field(6, ge=0, description="leaves per stalk")
    lowest_leaf_m: float = Field(0.25, ge=0.0, description="height of the lowest leaf base (m)")
    leaf_length_m: float = Field(0.5, gt=0.0, description="leaf length (m)")
    leaf_width_m: float = Field(0.06, gt=0.0, description="leaf width (m)")
    ellipticity_max: float = Field(1.0, ge=1.0, le=2.0,
                                   description="across-row / along-row diameter ratio ~ U(1, this)")
    orientation_sd_deg: float = Field(0.0, ge=0.0, le=45.0,
                                      description="turn of the ellipse about the stalk axis (1 sigma, deg)")
    node_spacing_m: float = Field(0.0, ge=0.0, description="mean internode length (m; 0 = no nodes, "
                                  "a plain untextured stalk)")
    node_spacing_jitter: float = Field(0.2, ge=0.0, lt=0.5,
                                       description="per-internode length spread (relative, uniform +-)")
    node_band_m: float = Field(0.012, gt=0.0, description="height of the dark band at a node (m)")
    node_darkening: float = Field(0.65, gt=0.0, le=1.0, description="albedo factor of a node band")
    internode_colour_sd: float = Field(0.08, ge=0.0, lt=0.5,
                                       description="albedo spread between internodes (relative, 1 sigma)")
    facet_colour_sd: float = Field(0.04, ge=0.0, lt=0.5,
                                   description="albedo spread between facets, vertical stripes (relative; "
                                   "with nodes)")
    sheath_fraction: float = Field(0.0, ge=0.0, lt=1.0,
                                   description="share of each internode covered by the sheath above its "
                                   "node (0 = none; needs nodes)")
    sheath_thickness_mm: float = Field(1.5, gt=0.0, description="sheath radius beyond the stalk (mm)")
    tillers_per_stalk: float = Field(0.0, ge=0.0, description="mean tillers per stalk (Poisson)")
    tiller_length_m: tuple[float, float] = Field((0.2, 0.5), description="tiller length range (m, uniform)")
    tiller_diameter_mm: tuple[float, float] = Field((4.0, 8.0), description="tiller base diameter range (mm)")
    tiller_lean_deg: tuple[float, float] = Field((15.0, 35.0),
                                                 description="tiller lean out from the vertical (deg)")

    @model_validator(mode="after")
    def _check(self) -> StalkPlotSpec:
        for name in ("tiller_length_m", "tiller_diameter_mm", "tiller_lean_deg"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name}: expected 0 < low <= high, got ({lo}, {hi})")
        if self.tiller_lean_deg[1] >= 90:
            raise ValueError(f"tiller_lean_deg: expected below 90 deg, got {self.tiller_lean_deg[1]}")
        if self.node_spacing_m > 0:
            shortest = self.node_spacing_m * (1 - NODE_SPACING_SPREAD) * (1 - self.node_spacing_jitter)
            if self.node_band_m >= shortest / 2:
                raise ValueError(f"node_band_m: expected below half the shortest internode "
                                 f"({shortest / 2:.4f} m), got {self.node_band_m}")
        if self.sheath_fraction > 0 and self.node_spacing_m == 0:
            raise ValueError("sheath_fraction: sheaths sit above nodes; set node_spacing_m > 0")
        return self


#: The harder plot (Baweja et al. 2017 Sec. 4.1-4.2 in spirit, numbers ours): textured stalks
#: with nodes every ~15 cm, sheaths over 30 % of each internode, cross-sections up to 15 %
#: elliptic, one tiller per two stalks, and denser, lower, longer leaves.
HARD_STALK_PLOT = StalkPlotSpec(
    row_jitter_m=0.03, leaves_per_stalk=10, lowest_leaf_m=0.12, leaf_length_m=0.6, leaf_width_m=0.07,
    ellipticity_max=1.15, orientation_sd_deg=3.0, node_spacing_m=0.15, sheath_fraction=0.3,
    tillers_per_stalk=0.5,
)


@dataclass(frozen=True)
class Tillers:
    """Thin side shoots (not stalks): straight tapering tubes from beside a stalk's foot.

    Attributes:
        ids: ``(T,)`` instance ids (after every stalk id).
        parent_id: ``(T,)`` instance id of the stalk each grows beside.
        base: ``(T, 3)`` foot points (m, z = 0).
        axis: ``(T, 3)`` unit directions (leaning out, z > 0).
        length_m: ``(T,)`` lengths along the axis.
        base_diameter_m: ``(T,)`` diameters at the foot (round; the tip is
            :data:`TILLER_TIP_RATIO` of it).
    """

    ids: IntArray
    parent_id: IntArray
    base: FloatArray
    axis: FloatArray
    length_m: FloatArray
    base_diameter_m: FloatArray

    @property
    def n_tillers(self) -> int:
        return len(self.ids)

    def diameter_at(self, height_m: float) -> FloatArray:
        """``(T,)`` diameters (m) at ``height_m`` above the ground; NaN above a tiller's tip."""
        along = height_m / self.axis[:, 2]
        d = self.base_diameter_m * (1 - (1 - TILLER_TIP_RATIO) * along / self.length_m)
        return np.where((along >= 0) & (along <= self.length_m), d, np.nan)

    @staticmethod
    def concat(parts: list[Tillers]) -> Tillers:
        return Tillers(*(np.concatenate([getattr(p, f) for p in parts])
                         for f in ("ids", "parent_id", "base", "axis", "length_m", "base_diameter_m")))


def _no_tillers() -> Tillers:
    return Tillers(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)),
                   np.zeros(0), np.zeros(0))


@dataclass(frozen=True)
class StalkPlot:
    """A built plot: the scene and each stalk's exact geometry.

    Attributes:
        scene: triangles for :class:`~agrivision.sim.render.Renderer`.
        base: ``(N, 3)`` stalk foot points (m, on the ground z = 0).
        axis: ``(N, 3)`` unit stalk directions (leaning, z > 0).
        base_diameter_m: ``(N,)`` along-row (calliper) diameters at the foot.
        taper_per_m: along-row diameter lost per metre along the axis.
        across_ratio: ``(N,)`` across-row / along-row diameter ratio (1 = round).
        orientation_rad: ``(N,)`` turn of the ellipse's along-row axis about the stalk axis.
        ids: ``(N,)`` instance ids of the stalks in the scene (1..N for a single plot).
        nodes_m: ``(N, M)`` node positions along each axis (m from the foot), NaN past the top
            (``M = 0`` without nodes).
        sheaths_m: ``(N, M, 2)`` start and end (m along the axis) of the sheath above each
            node, NaN where there is none.
        tillers: the side shoots (not counted as stalks).
        stalk_length_m: length of every stalk along its axis (m; 0 = not recorded).
    """

    scene: Scene
    base: FloatArray
    axis: FloatArray
    base_diameter_m: FloatArray
    taper_per_m: float
    across_ratio: FloatArray = field(default_factory=lambda: np.zeros(0))
    orientation_rad: FloatArray = field(default_factory=lambda: np.zeros(0))
    ids: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    nodes_m: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    sheaths_m: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 2)))
    tillers: Tillers = field(default_factory=_no_tillers)
    stalk_length_m: float = 0.0

    @property
    def n_stalks(self) -> int:
        return len(self.base)

    def _along(self, height_m: float) -> FloatArray:
        return height_m / self.axis[:, 2]

    def diameter_at(self, height_m: float) -> FloatArray:
        """``(N,)`` along-row (calliper) diameters (m) at ``height_m`` above the ground
        (perpendicular to the leaning axis)."""
        return self.base_diameter_m - self.taper_per_m * self._along(height_m)

    def diameters_at(self, height_m: float) -> FloatArray:
        """``(N, 2)`` diameters (m) at ``height_m``: along the row (the calliper's, column 0)
        and across it (column 1)."""
        along_row = self.diameter_at(height_m)
        return np.stack([along_row, along_row * self.across_ratio], -1)

    def point_at(self, height_m: float) -> FloatArray:
        """``(N, 3)`` axis points at ``height_m`` above the ground."""
        return self.base + self._along(height_m)[:, None] * self.axis

    def sheathed_at(self, height_m: float) -> NDArray[np.bool_]:
        """``(N,)`` True where a sheath covers the stalk at ``height_m`` (hiding its silhouette
        from a camera at the usual distance)."""
        s = self._along(height_m)[:, None]
        with np.errstate(invalid="ignore"):
            in_sheath = np.any((self.sheaths_m[..., 0] <= s) & (s <= self.sheaths_m[..., 1]), axis=1)
        return in_sheath


def _cross_axes(axis: FloatArray, turn: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit vectors across each ``(N, 3)`` axis: the along-row one (field x projected into the
    cross-section plane, turned by ``turn`` rad about the axis) and the across-row one."""
    x = np.array([1.0, 0.0, 0.0])
    e_a = x - (axis @ x)[:, None] * axis
    e_a /= np.linalg.norm(e_a, axis=1, keepdims=True)
    e_b = np.cross(axis, e_a)
    e_a, e_b = (np.cos(turn)[:, None] * e_a + np.sin(turn)[:, None] * e_b,
                -np.sin(turn)[:, None] * e_a + np.cos(turn)[:, None] * e_b)
    return e_a, e_b


def _tubes(base: FloatArray, axis: FloatArray, e_a: FloatArray, e_b: FloatArray, s: FloatArray,
           ra: FloatArray, rb: FloatArray, sides: int) -> tuple[FloatArray, IntArray]:
    """Open elliptic tubes: ``(N * R * sides, 3)`` vertices and ``(N * (R-1) * sides * 2, 3)``
    triangles, ordered (tube, segment, facet, 2) so per-segment and per-facet attributes map
    by reshaping.

    Args:
        base, axis, e_a, e_b: ``(N, 3)`` foot, axis and the two cross-section directions.
        s: ``(N, R)`` ring positions along the axis (m, non-decreasing).
        ra, rb: ``(N, R)`` semi-axes along ``e_a`` and ``e_b`` (m).
    """
    n, rings = s.shape
    phi = 2 * np.pi * np.arange(sides) / sides  # a vertex at phi = 0, pi: exact along-row extent
    cos, sin = np.cos(phi)[None, None, :, None], np.sin(phi)[None, None, :, None]
    verts = (base[:, None, None, :] + s[:, :, None, None] * axis[:, None, None, :]
             + ra[:, :, None, None] * cos * e_a[:, None, None, :]
             + rb[:, :, None, None] * sin * e_b[:, None, None, :])  # (N, R, S, 3)
    r, k = np.meshgrid(np.arange(rings - 1), np.arange(sides), indexing="ij")
    a = r * sides + k
    b = r * sides + (k + 1) % sides
    c, d = a + sides, b + sides
    quad = np.stack([np.stack([a, b, d], -1), np.stack([a, d, c], -1)], axis=2)  # (R-1, S, 2, 3)
    offsets = (np.arange(n) * rings * sides)[:, None, None, None, None]
    return verts.reshape(-1, 3), (quad[None] + offsets).reshape(-1, 3)


def _empty_scene() -> Scene:
    return Scene(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8),
                 np.zeros(0, np.int32), np.zeros(0, np.int16), np.zeros(0, np.uint8),
                 np.zeros((0, 3), np.float32), np.zeros(0, np.float32))


def _tube_scene(verts: FloatArray, tris: IntArray, class_id: int, instance: IntArray, rgb: FloatArray,
                nir: float) -> Scene:
    """A scene of tube triangles with per-triangle ``instance`` ``(T,)`` and ``rgb`` ``(T, 3)``."""
    t = len(tris)
    return Scene(vertices=verts.astype(np.float32), triangles=tris.astype(np.int32),
                 class_id=np.full(t, class_id, np.uint8), instance_id=instance.astype(np.int32),
                 strip=np.full(t, NO_STRIP, np.int16), material=np.full(t, MATERIALS["plant"], np.uint8),
                 albedo_rgb=rgb.astype(np.float32), albedo_nir=np.full(t, nir, np.float32))


def build_stalk_plot(spec: StalkPlotSpec, seed: int) -> StalkPlot:
    """Build a plot from ``spec`` (stalks at x in [-length / 2, length / 2], on a ground
    square); the same seed gives the same plot."""
    plot = build_stalks(spec, np.random.default_rng(seed), np.random.default_rng([seed, DETAIL_STREAM]),
                        x_offset_m=-spec.length_m / 2, first_id=1, first_tiller_id=spec.stalks + 1)
    return replace(plot, scene=Scene.concat([plot.scene, ground_scene()]))


def build_stalks(spec: StalkPlotSpec, rng: np.random.Generator, detail_rng: np.random.Generator,
                 x_offset_m: float, first_id: int, first_tiller_id: int) -> StalkPlot:
    """One range's stalks, sheaths, tillers and leaves (no ground), stalks at x in
    ``[x_offset_m, x_offset_m + length]``, ids ``first_id..first_id + N - 1`` and tiller ids
    from ``first_tiller_id``.

    ``rng`` draws the plain plot (layout, lean, diameters, colours, leaves, in that order);
    ``detail_rng`` everything a plain spec leaves off.
    """
    n = spec.stalks
    x = (np.arange(n) + 0.5) * spec.length_m / n + rng.uniform(-0.25, 0.25, n) * spec.length_m / n
    base = np.stack([x + x_offset_m, rng.normal(0.0, spec.row_jitter_m, n), np.zeros(n)], -1)
    lean = np.radians(np.abs(rng.normal(0.0, spec.lean_sd_deg, n)))
    lean_dir = rng.uniform(0, 2 * np.pi, n)
    axis = np.stack([np.sin(lean) * np.cos(lean_dir), np.sin(lean) * np.sin(lean_dir), np.cos(lean)], -1)
    d0 = np.clip(rng.normal(spec.base_diameter_mm, spec.diameter_sd_mm, n),
                 MIN_DIAMETER_FRACTION * spec.base_diameter_mm, None) / 1000.0
    taper = spec.taper_mm_per_m / 1000.0
    stalk_rgb = np.array(STALK_RGB) * rng.uniform(0.85, 1.15, (n, 1))
    leaves = _leaves(spec, base, axis, rng)

    ratio = detail_rng.uniform(1.0, spec.ellipticity_max, n)
    turn = np.radians(detail_rng.normal(0.0, spec.orientation_sd_deg, n))
    ids = np.arange(first_id, first_id + n, dtype=np.int64)
    e_a, e_b = _cross_axes(axis, turn)
    nodes, rings, seg_factor = _nodes(spec, n, detail_rng)
    ra = np.maximum((d0[:, None] - taper * rings) / 2, MIN_RADIUS_M)
    verts, tris = _tubes(base, axis, e_a, e_b, rings, ra, ra * ratio[:, None], STALK_SIDES)
    if spec.node_spacing_m > 0:
        facet = 1 + spec.facet_colour_sd * detail_rng.standard_normal((n, STALK_SIDES))
    else:
        facet = np.ones((n, STALK_SIDES))
    per_tri = (stalk_rgb[:, None, None, None, :] * seg_factor[:, :, None, None, None]
               * facet[:, None, :, None, None])  # (N, R-1, S, 1, 3)
    segs = rings.shape[1] - 1
    rgb = np.broadcast_to(per_tri, (n, segs, STALK_SIDES, 2, 3)).reshape(-1, 3)
    instance = np.repeat(ids, segs * STALK_SIDES * 2)
    stalks = _tube_scene(verts, tris, CLASS_STALK, instance, np.clip(rgb, 0.0, 1.0), STALK_NIR)

    sheaths_m, sheath_scene = _sheaths(spec, base, axis, e_a, e_b, d0, taper, ratio, nodes, detail_rng)
    tillers, tiller_scene = _tillers(spec, base, d0, ids, first_tiller_id, detail_rng)
    return StalkPlot(scene=Scene.concat([stalks, sheath_scene, tiller_scene, leaves]), base=base, axis=axis,
                     base_diameter_m=d0, taper_per_m=taper, across_ratio=ratio, orientation_rad=turn, ids=ids,
                     nodes_m=nodes, sheaths_m=sheaths_m, tillers=tillers, stalk_length_m=spec.height_m)


def _nodes(spec: StalkPlotSpec, n: int, rng: np.random.Generator
           ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Node positions ``(N, M)`` (NaN past the top), ring positions ``(N, R)`` and the albedo
    factor of each segment between rings ``(N, R - 1)``.

    Rings without nodes are ``STALK_RINGS`` evenly spaced (factor 1); with nodes they are
    ``0, s1 - band/2, s1 + band/2, ..., H`` (internode, node band, internode, ...), the
    node-band segments darkened. Nodes past the top collapse onto it (empty segments), so
    every stalk has the same ring count.
    """
    h = spec.height_m
    if spec.node_spacing_m == 0:
        plain = np.tile(np.linspace(0.0, h, STALK_RINGS), (n, 1))
        return np.zeros((n, 0)), plain, np.ones((n, STALK_RINGS - 1))
    shortest = spec.node_spacing_m * (1 - NODE_SPACING_SPREAD) * (1 - spec.node_spacing_jitter)
    m = int(np.ceil(h / shortest))
    spacing = spec.node_spacing_m * rng.uniform(1 - NODE_SPACING_SPREAD, 1 + NODE_SPACING_SPREAD, (n, 1))
    internode = spacing * rng.uniform(1 - spec.node_spacing_jitter, 1 + spec.node_spacing_jitter, (n, m))
    s = np.cumsum(internode, axis=1)
    band = spec.node_band_m / 2
    valid = s + band < h
    nodes = np.where(valid, s, np.nan)
    inner = np.minimum(np.stack([s - band, s + band], -1).reshape(n, 2 * m), h)
    rings = np.concatenate([np.zeros((n, 1)), inner, np.full((n, 1), h)], axis=1)
    colour = 1 + spec.internode_colour_sd * rng.standard_normal((n, m + 1))
    factor = np.empty((n, 2 * m + 1))
    factor[:, 0::2] = colour  # internodes
    factor[:, 1::2] = spec.node_darkening * colour[:, 1:]  # the node band, darker than the internode above
    return nodes, rings, factor


def _sheaths(spec: StalkPlotSpec, base: FloatArray, axis: FloatArray, e_a: FloatArray, e_b: FloatArray,
             d0: FloatArray, taper: float, ratio: FloatArray, nodes: FloatArray, rng: np.random.Generator
             ) -> tuple[FloatArray, Scene]:
    """``(N, M, 2)`` sheath extents along each axis (NaN = none) and their scene: a short tube
    from each node band's top over ``sheath_fraction`` of the internode above."""
    n, m = nodes.shape
    extent = np.full((n, m, 2), np.nan)
    if spec.sheath_fraction == 0 or m == 0:
        return extent, _empty_scene()
    band = spec.node_band_m / 2
    above = np.diff(np.concatenate([nodes, np.full((n, 1), np.nan)], axis=1), axis=1)  # next internode
    start = nodes + band
    end = start + spec.sheath_fraction * np.where(np.isfinite(above), above, spec.node_spacing_m)
    ok = np.isfinite(nodes) & (end < spec.height_m)
    extent[ok] = np.stack([start[ok], end[ok]], -1)
    k, _ = np.nonzero(ok)
    s = np.stack([start[ok], end[ok]], -1)  # (K, 2)
    thick = spec.sheath_thickness_mm / 1000.0 * np.array([1.0, SHEATH_FLARE])
    ra = np.maximum((d0[k, None] - taper * s) / 2, MIN_RADIUS_M) + thick
    rb = np.maximum((d0[k, None] - taper * s) / 2, MIN_RADIUS_M) * ratio[k, None] + thick
    verts, tris = _tubes(base[k], axis[k], e_a[k], e_b[k], s, ra, rb, SHEATH_SIDES)
    rgb = np.array(SHEATH_RGB) * rng.uniform(0.85, 1.15, (len(k), 1))
    per_tube = SHEATH_SIDES * 2
    return extent, _tube_scene(verts, tris, CLASS_LEAF, np.zeros(len(tris), np.int64),
                               np.repeat(rgb, per_tube, axis=0), LEAF_NIR)


def _tillers(spec: StalkPlotSpec, base: FloatArray, d0: FloatArray, ids: IntArray, first_id: int,
             rng: np.random.Generator) -> tuple[Tillers, Scene]:
    """Poisson-many tillers per stalk, each a tapering tube from beside the stalk's foot,
    leaning out (away from the stalk) by ``tiller_lean_deg``."""
    if spec.tillers_per_stalk == 0:
        return _no_tillers(), _empty_scene()
    count = rng.poisson(spec.tillers_per_stalk, len(base))
    parent = np.repeat(np.arange(len(base)), count)
    t = len(parent)
    if t == 0:
        return _no_tillers(), _empty_scene()
    azimuth = rng.uniform(0, 2 * np.pi, t)
    lean = np.radians(rng.uniform(*spec.tiller_lean_deg, t))
    length = rng.uniform(*spec.tiller_length_m, t)
    diameter = rng.uniform(*spec.tiller_diameter_mm, t) / 1000.0
    out = np.stack([np.cos(azimuth), np.sin(azimuth), np.zeros(t)], -1)
    foot = base[parent] + ((d0[parent] + diameter) / 2)[:, None] * out  # touching the stalk
    axis = np.stack([np.sin(lean) * out[:, 0], np.sin(lean) * out[:, 1], np.cos(lean)], -1)
    e_a, e_b = _cross_axes(axis, np.zeros(t))
    s = np.stack([np.zeros(t), length], -1)
    r = diameter[:, None] / 2 * np.array([1.0, TILLER_TIP_RATIO])
    verts, tris = _tubes(foot, axis, e_a, e_b, s, r, r, TILLER_SIDES)
    tiller_ids = np.arange(first_id, first_id + t, dtype=np.int64)
    per_tube = TILLER_SIDES * 2
    rgb = np.array(TILLER_RGB) * rng.uniform(0.85, 1.15, (t, 1))
    scene = _tube_scene(verts, tris, CLASS_TILLER, np.repeat(tiller_ids, per_tube),
                        np.repeat(rgb, per_tube, axis=0), STALK_NIR)
    return Tillers(tiller_ids, ids[parent], foot, axis, length, diameter), scene


def _leaves(spec: StalkPlotSpec, base: FloatArray, axis: FloatArray, rng: np.random.Generator) -> Scene:
    n_leaf = len(base) * spec.leaves_per_stalk
    if n_leaf == 0:
        return _empty_scene()
    owner = np.repeat(np.arange(len(base)), spec.leaves_per_stalk)
    height = rng.uniform(spec.lowest_leaf_m, 0.9 * spec.height_m, n_leaf)
    start = base[owner] + (height / axis[owner, 2])[:, None] * axis[owner]
    yaw = rng.uniform(0, 2 * np.pi, n_leaf)
    tilt = np.radians(rng.uniform(-10.0, 35.0, n_leaf))
    length = spec.leaf_length_m * rng.uniform(0.6, 1.2, n_leaf)
    corners, tris = leaf_quads(start, yaw, tilt, length, spec.leaf_width_m * rng.uniform(0.7, 1.3, n_leaf))
    rgb = np.array(LEAF_RGB) * rng.uniform(0.8, 1.2, (n_leaf, 1))
    return leaf_scene(corners, tris, np.zeros(n_leaf, np.int64), np.full(n_leaf, NO_STRIP, np.int64),
                      np.full(n_leaf, CLASS_LEAF, np.int64), MATERIALS["plant"], rgb,
                      np.full(n_leaf, LEAF_NIR))


def ground_scene(x_range_m: tuple[float, float] = (-GROUND_HALF_M, GROUND_HALF_M),
                 y_range_m: tuple[float, float] = (-GROUND_HALF_M, GROUND_HALF_M)) -> Scene:
    """Flat bare soil (class background, instance 0) over the given rectangle at z = 0."""
    (x0, x1), (y0, y1) = x_range_m, y_range_m
    verts = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]], np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    soil_rgb = np.tile(SOIL_RGB, (2, 1)).astype(np.float32)
    return Scene(verts, tris, np.zeros(2, np.uint8), np.zeros(2, np.int32), np.full(2, NO_STRIP, np.int16),
                 np.full(2, MATERIALS["soil"], np.uint8), soil_rgb, np.full(2, SOIL_NIR, np.float32))


def side_camera_pose(distance_m: float, height_m: float, pitch_down_deg: float, x_m: float = 0.0) -> SE3:
    """Pose of a camera's optical frame (x right, y down, z forward) that looks at the row from
    ``distance_m`` on its ``-y`` side, ``height_m`` above the ground, pitched down."""
    # Looking along +y with z up: optical x = field +x, optical y = field -z, optical z = field +y.
    level = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    p = np.radians(pitch_down_deg)
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(p), np.sin(p)], [0.0, -np.sin(p), np.cos(p)]])
    return SE3(level @ pitch, np.array([x_m, -distance_m, height_m]))


def project_points(camera: PinholeCamera, world_from_optical: SE3, points: FloatArray) -> FloatArray:
    """``(N, 2)`` pixels of field-frame ``(N, 3)`` points (NaN behind the camera)."""
    optical = world_from_optical.inverse().apply(points)
    uv, valid = camera.project(optical)
    return np.where(valid[:, None], uv, np.nan)


__all__ = ["STALK_CLASSES", "CLASS_STALK", "CLASS_LEAF", "CLASS_TILLER", "MEASURE_HEIGHT_M", "HARD_STALK_PLOT",
           "StalkPlotSpec", "StalkPlot", "Tillers", "build_stalk_plot", "build_stalks", "ground_scene",
           "side_camera_pose", "project_points"]
