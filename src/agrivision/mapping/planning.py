"""Shortest weighted paths on a :class:`~agrivision.mapping.costmap.CostMap` (ours: seed 2
builds its map for planning but names no planner).

Minimum-cost paths come from scikit-image's :class:`skimage.graph.MCP_Geometric` on the
8-connected grid, each cell costing ``1 + plant_cost_weight * cost`` per cell length: free
floor 1, plants more, lethal cells (and unknown ones while ``unknown_is_lethal``) infinite,
which MCP treats as impassable. A move between neighbours costs its length (1 or sqrt 2 cells)
times the mean of the two cells' costs, so the path cost in metres equals the path length on
free floor. Diagonal moves may pass between two lethal cells that touch only at a corner;
inflation by more than ``resolution / sqrt 2`` (the default 0.25 m at 0.2 m cells) closes
such gaps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from skimage.graph import MCP_Geometric

from agrivision.config import CostMapConfig
from agrivision.errors import DataFormatError, PlanningError
from agrivision.mapping.costmap import CostMap
from agrivision.mapping.voxels import FloatArray


@dataclass(frozen=True, eq=False)
class PlannedPath:
    """A planned path.

    Attributes
    ----------
    xy : (N, 2) float64
        World x, y (m) of the centres of the visited cells, start cell first (start and goal
        are snapped to their cells' centres).
    length_m : float
        Length of the polyline ``xy`` (m).
    cost : float
        Accumulated planner cost (m-equivalent): ``length_m`` on free floor, more through plants.
    cells : (N, 2) int64
        Visited cells ``[row, col]`` of the cost map.
    """

    xy: FloatArray
    length_m: float
    cost: float
    cells: NDArray[np.int64]


def planner_costs(cost_map: CostMap, config: CostMapConfig) -> FloatArray:
    """``(H, W)`` per-cell costs for MCP: ``1 + plant_cost_weight * cost``, ``inf`` where lethal,
    and at unknown cells ``inf`` (``unknown_is_lethal``) or 1 (treated as free floor)."""
    cost = cost_map.cost
    out = 1.0 + config.plant_cost_weight * np.where(np.isnan(cost), 0.0, cost)
    if config.unknown_is_lethal:
        out[np.isnan(cost)] = np.inf
    return out


def plan_path(cost_map: CostMap, start_xy: ArrayLike, goal_xy: ArrayLike, config: CostMapConfig) -> PlannedPath:
    """The minimum-cost path from ``start_xy`` to ``goal_xy`` (world x, y in m).

    Raises
    ------
    PlanningError
        Start or goal not finite, outside the map, in a lethal cell or (``unknown_is_lethal``)
        an unknown one; or no path connects them.
    """
    costs = planner_costs(cost_map, config)
    start = _cell(cost_map, costs, start_xy, "start")
    goal = _cell(cost_map, costs, goal_xy, "goal")
    mcp = MCP_Geometric(costs, fully_connected=True)
    cumulative, _ = mcp.find_costs([start], [goal])
    total = float(cumulative[goal])
    if not math.isfinite(total):
        raise PlanningError(f"no path from start {_fmt(cost_map.cell_to_world(start))} to goal "
                            f"{_fmt(cost_map.cell_to_world(goal))}: lethal or unknown cells separate them")
    cells = np.array(mcp.traceback(goal), dtype=np.int64).reshape(-1, 2)
    xy = cost_map.cell_to_world(cells)
    length = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
    return PlannedPath(xy=xy, length_m=length, cost=total * cost_map.resolution_m, cells=cells)


def path_cells_in(planned: PlannedPath, grid: CostMap, mask: ArrayLike | None = None) -> int:
    """Number of distinct cells of ``grid`` that the path's polyline passes through and where
    ``mask`` (``(H, W)`` bool; default ``grid.structure``) is set, e.g. paths through structure.

    The polyline is sampled at its vertices and at the midpoints of pieces of at most a quarter
    cell, so ``grid`` may be another grid than the one planned on (a ground-truth map); points
    outside ``grid`` are not counted. An even number of pieces per segment keeps the samples off
    the corner a diagonal move passes, so the two cells beside that move do not count.
    """
    m = grid.structure if mask is None else np.asarray(mask, dtype=bool)
    if m is None:
        raise DataFormatError("path_cells_in: the grid has no structure mask; pass mask")
    if m.shape != grid.shape:
        raise DataFormatError(f"path_cells_in: mask {m.shape} does not match the grid {grid.shape}")
    xy = np.asarray(planned.xy, dtype=np.float64).reshape(-1, 2)
    step = grid.resolution_m / 4.0
    samples = [xy]
    for a, b in zip(xy[:-1], xy[1:], strict=True):
        n = 2 * max(1, math.ceil(float(np.linalg.norm(b - a)) / (2 * step)))
        t = ((np.arange(n) + 0.5) / n)[:, None]
        samples.append(a + t * (b - a))
    cells = grid.world_to_cell(np.concatenate(samples))
    cells = np.unique(cells[grid.contains(cells)], axis=0)
    return int(m[cells[:, 0], cells[:, 1]].sum()) if len(cells) else 0


def _cell(cost_map: CostMap, costs: FloatArray, xy: ArrayLike, name: str) -> tuple[int, int]:
    p = np.asarray(xy, dtype=np.float64).reshape(-1)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise PlanningError(f"{name} {xy!r}: expected finite world x, y (m)")
    cell = cost_map.world_to_cell(p)
    if not cost_map.contains(cell):
        h, w = cost_map.shape
        x0, y0 = cost_map.origin_xy
        r = cost_map.resolution_m
        raise PlanningError(f"{name} {_fmt(p)}: outside the cost map (x {x0:.2f} .. {x0 + w * r:.2f} m, "
                            f"y {y0:.2f} .. {y0 + h * r:.2f} m)")
    row, col = int(cell[0]), int(cell[1])
    if not math.isfinite(costs[row, col]):
        what = ("an unknown cell (cost_map.unknown_is_lethal)" if math.isnan(cost_map.cost[row, col])
                else "a lethal cell")
        raise PlanningError(f"{name} {_fmt(p)}: in {what} (row {row}, col {col})")
    return row, col


def _fmt(xy: ArrayLike) -> str:
    x, y = np.asarray(xy, dtype=np.float64).reshape(-1)[:2]
    return f"({x:.3f}, {y:.3f}) m"


__all__ = ["PlannedPath", "plan_path", "planner_costs", "path_cells_in"]
