"""Top-view pictures of Halmetschlager et al.'s ground grid with detected crop rows."""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.croplines.vegetation import VegetationResult
from agrivision.geometry.grid import GroundGrid
from agrivision.geometry.lines import clip_line_to_box

#: Colours (RGB) of the overlay: plant cells, skeleton, rows.
PLANT_RGB, SKELETON_RGB, ROW_RGB, UNSEEN_RGB = (60, 160, 60), (255, 255, 255), (255, 0, 255), (40, 40, 40)
#: Rows drawn either side of the nearest one.
ROWS_EACH_SIDE = 6


def row_segments(grid: GroundGrid, r: float, theta: float, d: float) -> list[NDArray[np.float64]]:
    """The row pattern ``x cos(theta) + y sin(theta) = r + k d`` (``|k| <=`` :data:`ROWS_EACH_SIDE`;
    only ``k = 0`` when ``d`` is unknown) clipped to the grid: ``(2, 2)`` ground end points
    ``(x, y)`` (m) per row that crosses it; none when ``r`` or ``theta`` is NaN."""
    if not (math.isfinite(r) and math.isfinite(theta)):
        return []
    ks = range(-ROWS_EACH_SIDE, ROWS_EACH_SIDE + 1) if math.isfinite(d) else (0,)
    out = []
    for k in ks:
        ends = clip_line_to_box(r + k * (d if math.isfinite(d) else 0.0), theta, (grid.x_min, grid.x_max),
                                (grid.y_min, grid.y_max))
        if ends is not None:
            out.append(ends)
    return out


def grid_overlay(seg: VegetationResult, r: float, theta: float, d: float) -> NDArray[np.uint8]:
    """``(rows, cols, 3)`` top view (forward up, left on the left): unseen cells dark, plant
    cells green, skeleton white, the row pattern ``r + k d`` magenta (:func:`row_segments`)."""
    grid = seg.grid
    out = np.zeros(grid.shape + (3,), np.uint8)
    out[~seg.seen] = UNSEEN_RGB
    out[seg.binary] = PLANT_RGB
    out[seg.skeleton] = SKELETON_RGB
    for ends in row_segments(grid, r, theta, d):
        # Image column from y (left = small column), row from x (forward = small row).
        cols = np.rint((grid.y_max - ends[:, 1]) / grid.cell_m).astype(int)
        rows = np.rint((grid.x_max - ends[:, 0]) / grid.cell_m).astype(int)
        cv2.line(out, (int(cols[0]), int(rows[0])), (int(cols[1]), int(rows[1])), ROW_RGB, 1)
    return out
