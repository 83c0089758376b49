"""Simulated sorghum plot for seed 3: upright, tapering stalks with leaves, seen from the side
by a stereo camera, with the exact width of every stalk at every height.

Seed 3 Sec. 4.1: a row is divided into 7 ft (2.134 m) ranges of about 33 stalks, imaged from
about 0.8 m by a 9 MP stereo camera with flashes; widths were measured with callipers at 12 in
(30.48 cm) and 24 in above the ground, where the stalks taper. Stalks here are cylinders
(``STALK_SIDES`` facets) along the row line ``y = 0`` (field frame: x along the row, z up),
with a random lean, base diameter, taper and leaves (quads, the occluders). Class ids are
:data:`STALK_CLASSES`; each stalk is its own instance (1..N); leaves carry instance 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from agrivision.classes import LEAF as CLASS_LEAF
from agrivision.classes import STALK as CLASS_STALK
from agrivision.classes import STALK_CLASSES
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.transforms import SE3
from agrivision.sim.field import leaf_quads, leaf_scene
from agrivision.sim.render import MATERIALS, NO_STRIP, Scene

FloatArray = NDArray[np.float64]

#: Pixel classes of a stalk plot (data, not crop-row classes).

#: Facets around a stalk: the polygon's width varies by 1 - cos(pi / 32) = 0.5 % with the view.
STALK_SIDES = 32
#: Rings along a stalk (the taper and lean are linear, so few are needed).
STALK_RINGS = 4
#: Calliper height of seed 3's ground truth (12 in).
MEASURE_HEIGHT_M = 0.3048
#: Half size of the ground square around the plot (m).
GROUND_HALF_M = 30.0


class StalkPlotSpec(BaseModel):
    """One range of a sorghum row (seed 3 Sec. 4.1 where it speaks; the rest ours)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    length_m: float = Field(2.134, gt=0.0, description="range length (7 ft)")
    stalks: int = Field(33, ge=1, description="stalks per range (paper: ~33)")
    base_diameter_mm: float = Field(20.0, gt=0.0, description="mean diameter at the ground (mm)")
    diameter_sd_mm: float = Field(3.5, ge=0.0, description="spread of base diameters (mm)")
    taper_mm_per_m: float = Field(6.0, ge=0.0, description="diameter lost per metre of height (mm/m)")
    height_m: float = Field(1.6, gt=0.0, description="stalk height (m)")
    lean_sd_deg: float = Field(4.0, ge=0.0, description="lean from the vertical (1 sigma, deg)")
    row_jitter_m: float = Field(0.02, ge=0.0, description="stalk offsets across the row (1 sigma, m)")
    leaves_per_stalk: int = Field(6, ge=0, description="leaves per stalk")
    lowest_leaf_m: float = Field(0.25, ge=0.0, description="height of the lowest leaf base (m)")
    leaf_length_m: float = Field(0.5, gt=0.0, description="leaf length (m)")
    leaf_width_m: float = Field(0.06, gt=0.0, description="leaf width (m)")


@dataclass(frozen=True)
class StalkPlot:
    """A built plot: the scene and each stalk's exact geometry.

    Attributes:
        scene: triangles for :class:`~agrivision.sim.render.Renderer`.
        base: ``(N, 3)`` stalk foot points (m, on the ground z = 0).
        axis: ``(N, 3)`` unit stalk directions (leaning, z > 0).
        base_diameter_m: ``(N,)`` diameters at the foot.
        taper_per_m: diameter lost per metre along the axis.
    """

    scene: Scene
    base: FloatArray
    axis: FloatArray
    base_diameter_m: FloatArray
    taper_per_m: float

    @property
    def n_stalks(self) -> int:
        return len(self.base)

    def diameter_at(self, height_m: float) -> FloatArray:
        """``(N,)`` diameters (m) at ``height_m`` above the ground (along the leaning axis)."""
        along = height_m / self.axis[:, 2]
        return self.base_diameter_m - self.taper_per_m * along

    def point_at(self, height_m: float) -> FloatArray:
        """``(N, 3)`` axis points at ``height_m`` above the ground."""
        return self.base + (height_m / self.axis[:, 2])[:, None] * self.axis


def _cylinders(base: FloatArray, axis: FloatArray, length: float, d0: FloatArray, taper: float
               ) -> tuple[FloatArray, NDArray[np.int64]]:
    """Tapered open cylinders: ``(N * rings * sides, 3)`` vertices and their triangles."""
    n = len(base)
    # Two unit vectors across each axis.
    helper = np.where(np.abs(axis[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(axis, e1)
    s = np.linspace(0.0, length, STALK_RINGS)  # along the axis
    phi = 2 * np.pi * np.arange(STALK_SIDES) / STALK_SIDES
    radius = (d0[:, None] - taper * s[None, :]) / 2  # (N, R)
    # Vertices on the circle: the polygon's silhouette width lies between d cos(pi / sides)
    # and d (0.5 % apart at 32 sides).
    ring = (np.cos(phi)[None, None, :, None] * e1[:, None, None, :]
            + np.sin(phi)[None, None, :, None] * e2[:, None, None, :])  # (N, 1, S, 3)
    verts = (base[:, None, None, :] + s[None, :, None, None] * axis[:, None, None, :]
             + radius[:, :, None, None] * ring)  # (N, R, S, 3)
    r, k = np.meshgrid(np.arange(STALK_RINGS - 1), np.arange(STALK_SIDES), indexing="ij")
    a = r * STALK_SIDES + k
    b = r * STALK_SIDES + (k + 1) % STALK_SIDES
    c, d = a + STALK_SIDES, b + STALK_SIDES
    quad = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    offsets = (np.arange(n) * STALK_RINGS * STALK_SIDES)[:, None, None]
    return verts.reshape(-1, 3), (quad[None] + offsets).reshape(-1, 3)


def build_stalk_plot(spec: StalkPlotSpec, seed: int) -> StalkPlot:
    """Build a plot from ``spec``; the same seed gives the same plot."""
    rng = np.random.default_rng(seed)
    n = spec.stalks
    x = (np.arange(n) + 0.5) * spec.length_m / n + rng.uniform(-0.25, 0.25, n) * spec.length_m / n
    base = np.stack([x - spec.length_m / 2, rng.normal(0.0, spec.row_jitter_m, n), np.zeros(n)], -1)
    lean = np.radians(np.abs(rng.normal(0.0, spec.lean_sd_deg, n)))
    lean_dir = rng.uniform(0, 2 * np.pi, n)
    axis = np.stack([np.sin(lean) * np.cos(lean_dir), np.sin(lean) * np.sin(lean_dir), np.cos(lean)], -1)
    d0 = np.clip(rng.normal(spec.base_diameter_mm, spec.diameter_sd_mm, n), 0.4 * spec.base_diameter_mm,
                 None) / 1000.0
    taper = spec.taper_mm_per_m / 1000.0
    verts, tris = _cylinders(base, axis, spec.height_m, d0, taper)
    t = len(tris)
    per_stalk = t // n
    stalk_rgb = np.array([0.32, 0.36, 0.16]) * rng.uniform(0.85, 1.15, (n, 1))
    stalks = Scene(
        vertices=verts.astype(np.float32), triangles=tris.astype(np.int32),
        class_id=np.full(t, CLASS_STALK, np.uint8),
        instance_id=np.repeat(np.arange(1, n + 1), per_stalk).astype(np.int32),
        strip=np.full(t, NO_STRIP, np.int16), material=np.full(t, MATERIALS["plant"], np.uint8),
        albedo_rgb=np.repeat(stalk_rgb, per_stalk, axis=0).astype(np.float32),
        albedo_nir=np.full(t, 0.45, np.float32),
    )
    parts = [stalks, _leaves(spec, base, axis, rng), _ground()]
    return StalkPlot(scene=Scene.concat(parts), base=base, axis=axis, base_diameter_m=d0, taper_per_m=taper)


def _leaves(spec: StalkPlotSpec, base: FloatArray, axis: FloatArray, rng: np.random.Generator) -> Scene:
    n_leaf = len(base) * spec.leaves_per_stalk
    if n_leaf == 0:
        return Scene(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8),
                     np.zeros(0, np.int32), np.zeros(0, np.int16), np.zeros(0, np.uint8),
                     np.zeros((0, 3), np.float32), np.zeros(0, np.float32))
    owner = np.repeat(np.arange(len(base)), spec.leaves_per_stalk)
    height = rng.uniform(spec.lowest_leaf_m, 0.9 * spec.height_m, n_leaf)
    start = base[owner] + (height / axis[owner, 2])[:, None] * axis[owner]
    yaw = rng.uniform(0, 2 * np.pi, n_leaf)
    tilt = np.radians(rng.uniform(-10.0, 35.0, n_leaf))
    length = spec.leaf_length_m * rng.uniform(0.6, 1.2, n_leaf)
    corners, tris = leaf_quads(start, yaw, tilt, length, spec.leaf_width_m * rng.uniform(0.7, 1.3, n_leaf))
    rgb = np.array([0.12, 0.30, 0.08]) * rng.uniform(0.8, 1.2, (n_leaf, 1))
    return leaf_scene(corners, tris, np.zeros(n_leaf, np.int64), np.full(n_leaf, NO_STRIP, np.int64),
                      np.full(n_leaf, CLASS_LEAF, np.int64), MATERIALS["plant"], rgb,
                      np.full(n_leaf, 0.5))


def _ground() -> Scene:
    g = GROUND_HALF_M
    verts = np.array([[-g, -g, 0.0], [g, -g, 0.0], [g, g, 0.0], [-g, g, 0.0]], np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    soil_rgb = np.tile([0.30, 0.22, 0.15], (2, 1)).astype(np.float32)
    return Scene(verts, tris, np.zeros(2, np.uint8), np.zeros(2, np.int32), np.full(2, NO_STRIP, np.int16),
                 np.full(2, MATERIALS["soil"], np.uint8), soil_rgb, np.full(2, 0.3, np.float32))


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


__all__ = ["STALK_CLASSES", "CLASS_STALK", "CLASS_LEAF", "MEASURE_HEIGHT_M", "StalkPlotSpec", "StalkPlot",
           "build_stalk_plot", "side_camera_pose", "project_points"]
