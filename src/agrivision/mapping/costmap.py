"""A 2-D traversability cost map from the labelled voxel map (seed 2's purpose: planning
through plant-covered aisles; the cost map itself is ours).

Per x-y column, the voxels whose centres lie between ``floor_z + clearance_m`` and
``floor_z + robot_height_m`` (the *band*: what the robot's body would hit) decide the cell:

* a band voxel whose most probable class is a plant class (``cost_map.plant_classes``) costs
  ``plant_min_cost + (1 - plant_min_cost) (1 - P(plant))``: plants the map is sure of are cheap
  to push through, doubtful ones dear; the column takes its highest cost;
* any other band voxel makes the cell lethal: structure (``lethal_classes``) and, as
  conservatively, a class with no role; ties between a plant and another class count as the
  other class. A floor-class voxel in the band blocks nothing (a greenhouse floor is flat: it is
  a labelling slip, such as a low leaf called floor) and marks the floor as seen;
* a column without band voxels is free when a floor-class voxel (``floor_classes``) lies
  below the clearance (the floor was seen; lower voxels of other classes are bumps the robot
  rolls over), and unknown otherwise (nothing seen, or only the roof above the robot).

Lethal cells are then inflated by ``inflation_m`` (centre-to-centre distance, the usual
costmap inflation by the robot's inscribed radius), so the planner can treat the robot as a
point. :func:`occupancy_cost_map` is the class-blind baseline: every band voxel is lethal.

Encoding of :attr:`CostMap.cost`: free 0, plants in (0, 1), lethal ``+inf``, unknown NaN.
Grid convention: ``cost[row, col]`` with row 0 = the lowest y and col 0 = the lowest x;
``origin_xy`` is the world position of cell (0, 0)'s lower-left corner, as in a ROS
OccupancyGrid (the PGM image is flipped: its row 0 is the top).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from agrivision.config import CostMapConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.io.occupancy import FREE_THRESH, OCCUPIED_THRESH, OccupancyMap, write_occupancy_map
from agrivision.mapping.voxels import FloatArray, voxel_centres

FREE = 0.0
LETHAL = math.inf
UNKNOWN = math.nan
#: map_saver's grey levels (map_server 'scale' mode: p = (255 - v) / 255).
FREE_GREY, LETHAL_GREY, UNKNOWN_GREY = 254, 0, 205
#: A grid of more cells than this is refused (a stray voxel far away would allocate it).
MAX_CELLS = 50_000_000


@dataclass(frozen=True, eq=False)
class CostMap:
    """A 2-D cost grid.

    Attributes
    ----------
    cost : (H, W) float64
        Free 0, plant cells in (0, 1), lethal ``+inf``, unknown NaN; row 0 = lowest y.
    resolution_m : float
        Cell edge (m).
    origin_xy : tuple of 2 float
        World x, y (m) of the lower-left corner of cell (0, 0).
    structure : (H, W) bool or None
        Cells with a structure voxel (``lethal_classes``) in the height band, before
        inflation (None for maps without classes); what "a path through structure" means.
    """

    cost: FloatArray
    resolution_m: float
    origin_xy: tuple[float, float]
    structure: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        cost = np.asarray(self.cost, dtype=np.float64)
        if cost.ndim != 2:
            raise DataFormatError(f"cost map: expected an (H, W) grid, got shape {cost.shape}")
        finite = cost[np.isfinite(cost)]
        if finite.size and (finite.min() < 0 or finite.max() >= 1):
            raise DataFormatError("cost map: expected finite costs in [0, 1) (lethal = inf, unknown = NaN)")
        if np.any(cost == -np.inf):
            raise DataFormatError("cost map: -inf is not a cost (lethal = +inf)")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise DataFormatError(f"cost map: resolution_m: expected > 0, got {self.resolution_m}")
        if self.structure is not None and np.shape(self.structure) != cost.shape:
            raise DataFormatError(f"cost map: structure {np.shape(self.structure)} does not match "
                                  f"cost {cost.shape}")
        object.__setattr__(self, "cost", cost)
        if self.structure is not None:
            object.__setattr__(self, "structure", np.asarray(self.structure, dtype=bool))
        object.__setattr__(self, "origin_xy", (float(self.origin_xy[0]), float(self.origin_xy[1])))

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``: rows (y) and columns (x)."""
        return self.cost.shape  # type: ignore[return-value]

    def world_to_cell(self, xy: ArrayLike) -> NDArray[np.int64]:
        """``(..., 2)`` cell indices ``[row, col]`` of ``(..., 2)`` world x, y (m); cells may lie
        outside the grid (see :meth:`contains`)."""
        p = np.asarray(xy, dtype=np.float64)
        col = np.floor((p[..., 0] - self.origin_xy[0]) / self.resolution_m)
        row = np.floor((p[..., 1] - self.origin_xy[1]) / self.resolution_m)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def cell_to_world(self, cells: ArrayLike) -> FloatArray:
        """``(..., 2)`` world x, y (m) of the centres of ``(..., 2)`` cells ``[row, col]``."""
        c = np.asarray(cells, dtype=np.float64)
        x = self.origin_xy[0] + (c[..., 1] + 0.5) * self.resolution_m
        y = self.origin_xy[1] + (c[..., 0] + 0.5) * self.resolution_m
        return np.stack([x, y], axis=-1)

    def contains(self, cells: ArrayLike) -> NDArray[np.bool_]:
        """``(...)`` whether ``(..., 2)`` cells ``[row, col]`` lie inside the grid."""
        c = np.asarray(cells)
        h, w = self.shape
        return (c[..., 0] >= 0) & (c[..., 0] < h) & (c[..., 1] >= 0) & (c[..., 1] < w)

    def to_occupancy_image(self, occupied_thresh: float = OCCUPIED_THRESH,
                           free_thresh: float = FREE_THRESH) -> NDArray[np.uint8]:
        """``(H, W)`` uint8 map_server grey levels in PGM row order (row 0 = the top, largest y).

        Free 254, lethal 0, unknown 205; a plant cost ``c`` takes the ``floor(c n)``-th of the
        ``n`` grey levels that map_server's 'scale' mode reads as 1 .. 99 (90 .. 204 with the
        default thresholds, 205 left out), lighter for cheaper, so that map_server's
        ``p = (255 - v) / 255`` rises with the cost.

        Raises
        ------
        DataFormatError
            Thresholds under which 254 is not free, 0 not occupied, or no grey level is in
            between.
        """
        levels = plant_grey_levels(occupied_thresh, free_thresh)
        img = np.full(self.shape, UNKNOWN_GREY, np.uint8)
        img[self.cost == FREE] = FREE_GREY
        img[np.isposinf(self.cost)] = LETHAL_GREY
        plant = np.isfinite(self.cost) & (self.cost > FREE)
        index = np.minimum(np.floor(self.cost[plant] * len(levels)).astype(np.int64), len(levels) - 1)
        img[plant] = levels[index]
        return img[::-1].copy()

    @classmethod
    def from_occupancy(cls, occupancy: OccupancyMap) -> CostMap:
        """The cost map an occupancy map holds; the inverse of :meth:`to_occupancy_image` up
        to quantisation (a plant cost comes back as its grey level's bin centre, within
        ``0.5 / n``, n = 115 with the default thresholds).

        ``scale`` mode: grey levels are decoded as :meth:`to_occupancy_image` writes them (205
        unknown); ``trinary``: in-between levels are unknown, as map_server reads them.

        Raises
        ------
        DataFormatError
            A rotated map (origin yaw != 0) or ``raw`` mode.
        """
        if occupancy.origin[2] != 0.0:
            raise DataFormatError(f"{occupancy.image_path}: origin: yaw {occupancy.origin[2]} != 0 "
                                  "(rotated maps are not supported)")
        if occupancy.mode == "raw":
            raise DataFormatError(f"{occupancy.image_path}: mode: 'raw' grey levels are not occupancies")
        grey = occupancy.rows_y_up.astype(np.int64)
        if occupancy.negate:
            grey = 255 - grey
        table = np.full(256, UNKNOWN)
        p = (255.0 - np.arange(256)) / 255.0
        table[p > occupancy.occupied_thresh] = LETHAL
        table[p < occupancy.free_thresh] = FREE
        if occupancy.mode == "scale":
            levels = plant_grey_levels(occupancy.occupied_thresh, occupancy.free_thresh)
            table[levels] = (np.arange(len(levels)) + 0.5) / len(levels)
        return cls(cost=table[grey], resolution_m=occupancy.resolution_m,
                   origin_xy=(occupancy.origin[0], occupancy.origin[1]))

    def write_occupancy(self, yaml_path: str | os.PathLike[str], occupied_thresh: float = OCCUPIED_THRESH,
                        free_thresh: float = FREE_THRESH) -> Path:
        """Write the map as a map_server 'scale' map (``<stem>.pgm`` + ``yaml_path``, atomic)."""
        return write_occupancy_map(yaml_path, self.to_occupancy_image(occupied_thresh, free_thresh),
                                   self.resolution_m, (*self.origin_xy, 0.0), mode="scale",
                                   occupied_thresh=occupied_thresh, free_thresh=free_thresh)


def plant_grey_levels(occupied_thresh: float = OCCUPIED_THRESH,
                      free_thresh: float = FREE_THRESH) -> NDArray[np.uint8]:
    """The grey levels map_server's 'scale' mode reads as neither free nor occupied, lightest
    (cheapest) first, without the unknown grey 205; raises :class:`DataFormatError` when the
    thresholds leave none, or do not read 254 as free and 0 as occupied."""
    v = np.arange(256)
    p = (255.0 - v) / 255.0  # map_server's occupancy probability of a grey level
    if not (p[FREE_GREY] < free_thresh and p[LETHAL_GREY] > occupied_thresh):
        raise DataFormatError(f"occupied_thresh {occupied_thresh}, free_thresh {free_thresh}: map_server "
                              "would not read 254 as free and 0 as occupied")
    band = (p >= free_thresh) & (p <= occupied_thresh) & (v != UNKNOWN_GREY)
    if not band.any():
        raise DataFormatError(f"occupied_thresh {occupied_thresh}, free_thresh {free_thresh}: no grey "
                              "level between free and occupied for plant costs")
    return v[band][::-1].astype(np.uint8)


def cost_map_from_voxels(voxel_map_keys: ArrayLike, probabilities: ArrayLike, classes: Sequence[str],
                         voxel_size_m: float, config: CostMapConfig, floor_z_m: float = 0.0) -> CostMap:
    """The semantic cost map of a labelled voxel map (rules in the module docstring).

    Parameters
    ----------
    voxel_map_keys : (K, 3) int
        Voxel keys ``floor(p / voxel_size_m)`` (``LabelVoxelMap.keys``).
    probabilities : (K, C) float
        Class probabilities per voxel (``LabelVoxelMap.probabilities()``, refined or not).
    classes : sequence of C str
        Class names; the config's roles name them.
    voxel_size_m : float
        Voxel edge (m).
    config : CostMapConfig
        Roles, heights, costs, inflation, cell size.
    floor_z_m : float
        World z (m) of the floor the robot drives on.

    Returns
    -------
    CostMap
        Covering the x-y extent of all voxels, with the structure mask set.

    Raises
    ------
    ConfigError
        A role names a class that is not in ``classes``.
    DataFormatError
        An empty map, mismatched shapes, or a grid above :data:`MAX_CELLS`.
    """
    keys, probs = _check_voxels(voxel_map_keys, probabilities, classes)
    lethal_idx, floor_idx, plant_idx = _role_indices(tuple(classes), config)
    flat, shape, origin, height = _columns(keys, voxel_size_m, config.resolution_m, floor_z_m)
    band = (height >= config.clearance_m) & (height <= config.robot_height_m)
    below = height < config.clearance_m

    def best(idx: NDArray[np.int64]) -> FloatArray:
        return probs[:, idx].max(axis=1) if len(idx) else np.full(len(probs), -np.inf)

    def best_of_others(idx: NDArray[np.int64]) -> FloatArray:
        return best(np.setdiff1d(np.arange(probs.shape[1]), idx))

    # Strict comparisons: a tie between a plant (or floor) class and another counts as the other,
    # the conservative reading.
    is_plant = best(plant_idx) > best_of_others(plant_idx)
    is_floor = best(floor_idx) > best_of_others(floor_idx)
    is_structure = best(lethal_idx) >= probs.max(axis=1)
    p_plant = np.clip(probs[:, plant_idx].sum(axis=1), 0.0, 1.0)
    plant_cost = config.plant_min_cost + (1.0 - config.plant_min_cost) * (1.0 - p_plant)
    # A floor-class voxel in the band is a labelling slip (a greenhouse floor is flat), not a wall:
    # it marks the floor as seen and blocks nothing.
    cost = _assemble(flat, shape, lethal=band & ~is_plant & ~is_floor, plant=band & is_plant,
                     plant_cost=plant_cost, floor=(below | band) & is_floor)
    structure = _any_per_cell(flat, band & is_structure, shape)
    return CostMap(inflate_lethal(cost, config.resolution_m, config.inflation_m), config.resolution_m,
                   origin, structure)


def occupancy_cost_map(voxel_map_keys: ArrayLike, voxel_size_m: float, config: CostMapConfig,
                       floor_z_m: float = 0.0) -> CostMap:
    """The plain occupancy baseline: every voxel in the height band, of any class, is lethal; a
    column with only voxels below the clearance is free; one with none unknown. Same grid,
    heights and inflation as :func:`cost_map_from_voxels` on the same keys; no structure mask.
    """
    keys = np.asarray(voxel_map_keys, dtype=np.int64)
    if keys.ndim != 2 or keys.shape[1] != 3 or not len(keys):
        raise DataFormatError(f"voxel keys: expected a non-empty (K, 3) array, got shape {keys.shape}")
    flat, shape, origin, height = _columns(keys, voxel_size_m, config.resolution_m, floor_z_m)
    band = (height >= config.clearance_m) & (height <= config.robot_height_m)
    cost = _assemble(flat, shape, lethal=band, plant=np.zeros(len(keys), bool), plant_cost=np.zeros(len(keys)),
                     floor=height < config.clearance_m)
    return CostMap(inflate_lethal(cost, config.resolution_m, config.inflation_m), config.resolution_m, origin)


def inflate_lethal(cost: ArrayLike, resolution_m: float, radius_m: float) -> FloatArray:
    """``(H, W)`` copy of ``cost`` in which every cell whose centre lies within ``radius_m``
    of a lethal cell's centre is lethal too (unknown and plant cells included)."""
    out = np.array(cost, dtype=np.float64, copy=True)
    lethal = np.isposinf(out)
    if radius_m <= 0 or not lethal.any():
        return out
    distance = ndimage.distance_transform_edt(~lethal, sampling=resolution_m)
    # The tolerance keeps a radius of exactly k cells inclusive despite rounding.
    out[distance <= radius_m + 1e-9] = LETHAL
    return out


def _check_voxels(keys: ArrayLike, probabilities: ArrayLike,
                  classes: Sequence[str]) -> tuple[NDArray[np.int64], FloatArray]:
    k = np.asarray(keys, dtype=np.int64)
    p = np.asarray(probabilities, dtype=np.float64)
    if k.ndim != 2 or k.shape[1] != 3 or not len(k):
        raise DataFormatError(f"voxel keys: expected a non-empty (K, 3) array, got shape {k.shape}")
    if p.shape != (len(k), len(classes)):
        raise DataFormatError(f"probabilities: expected shape ({len(k)}, {len(classes)}), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise DataFormatError("probabilities: expected finite values")
    return k, p


def _role_indices(classes: tuple[str, ...],
                  config: CostMapConfig) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    out = []
    for field in ("lethal_classes", "floor_classes", "plant_classes"):
        names = getattr(config, field)
        for name in names:
            if name not in classes:
                raise ConfigError(f"cost_map.{field}: {name!r} is not one of the map's classes {classes}")
        out.append(np.array([classes.index(n) for n in names], np.int64))
    return out[0], out[1], out[2]


def _columns(keys: NDArray[np.int64], voxel_size_m: float, resolution_m: float,
             floor_z_m: float) -> tuple[NDArray[np.int64], tuple[int, int], tuple[float, float], FloatArray]:
    """Flat cell index ``row * W + col`` of each voxel's centre, the grid shape ``(H, W)``, its
    origin, and each voxel centre's height above the floor."""
    if not (math.isfinite(voxel_size_m) and voxel_size_m > 0):
        raise DataFormatError(f"voxel_size_m: expected > 0 m, got {voxel_size_m}")
    centres = voxel_centres(keys, voxel_size_m)
    col = np.floor(centres[:, 0] / resolution_m).astype(np.int64)
    row = np.floor(centres[:, 1] / resolution_m).astype(np.int64)
    c0, r0 = int(col.min()), int(row.min())
    shape = (int(row.max()) - r0 + 1, int(col.max()) - c0 + 1)
    if shape[0] * shape[1] > MAX_CELLS:
        raise DataFormatError(f"cost map: {shape[0]} x {shape[1]} cells at {resolution_m} m exceed "
                              f"{MAX_CELLS} (stray voxels far from the map?)")
    flat = (row - r0) * shape[1] + (col - c0)
    return flat, shape, (c0 * resolution_m, r0 * resolution_m), centres[:, 2] - floor_z_m


def _any_per_cell(flat: NDArray[np.int64], mask: NDArray[np.bool_],
                  shape: tuple[int, int]) -> NDArray[np.bool_]:
    return (np.bincount(flat[mask], minlength=shape[0] * shape[1]) > 0).reshape(shape)


def _assemble(flat: NDArray[np.int64], shape: tuple[int, int], *, lethal: NDArray[np.bool_],
              plant: NDArray[np.bool_], plant_cost: FloatArray, floor: NDArray[np.bool_]) -> FloatArray:
    """Unknown everywhere, then free floor, then plants (highest per column), then lethal:
    each later rule overrides the earlier ones."""
    cost = np.full(shape[0] * shape[1], UNKNOWN)
    cost[_any_per_cell(flat, floor, shape).reshape(-1)] = FREE
    highest = np.full(shape[0] * shape[1], -1.0)
    np.maximum.at(highest, flat[plant], plant_cost[plant])
    cost[highest > 0] = highest[highest > 0]
    cost[_any_per_cell(flat, lethal, shape).reshape(-1)] = LETHAL
    return cost.reshape(shape)


__all__ = ["CostMap", "FREE", "LETHAL", "UNKNOWN", "FREE_GREY", "LETHAL_GREY", "UNKNOWN_GREY", "MAX_CELLS",
           "plant_grey_levels", "cost_map_from_voxels", "occupancy_cost_map", "inflate_lethal"]
