"""Top-view pictures of seed 4's ground grid with detected crop rows."""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.croplines.vegetation import VegetationResult

#: Colours (RGB) of the overlay: plant cells, skeleton, rows.
PLANT_RGB, SKELETON_RGB, ROW_RGB, UNSEEN_RGB = (60, 160, 60), (255, 255, 255), (255, 0, 255), (40, 40, 40)
#: Rows drawn either side of the nearest one.
ROWS_EACH_SIDE = 6


def grid_overlay(seg: VegetationResult, r: float, theta: float, d: float) -> NDArray[np.uint8]:
    """``(rows, cols, 3)`` top view (forward up, left on the left): unseen cells dark, plant
    cells green, skeleton white, the row pattern ``r + k d`` magenta (only the line at ``r``
    when ``d`` is unknown; nothing when ``r`` is NaN)."""
    grid = seg.grid
    out = np.zeros(grid.shape + (3,), np.uint8)
    out[~seg.seen] = UNSEEN_RGB
    out[seg.binary] = PLANT_RGB
    out[seg.skeleton] = SKELETON_RGB
    if not (math.isfinite(r) and math.isfinite(theta)):
        return out
    ks = range(-ROWS_EACH_SIDE, ROWS_EACH_SIDE + 1) if math.isfinite(d) else (0,)
    c, s = math.cos(theta), math.sin(theta)
    direction = np.array([-s, c])
    span = max(grid.x_max - grid.x_min, grid.y_max - grid.y_min) * 2
    for k in ks:
        point = (r + k * (d if math.isfinite(d) else 0.0)) * np.array([c, s])
        ends = np.stack([point - span * direction, point + span * direction])
        # Image column from y (left = small column), row from x (forward = small row);
        # OpenCV clips the line to the image.
        cols = np.rint((grid.y_max - ends[:, 1]) / grid.cell_m).astype(int)
        rows = np.rint((grid.x_max - ends[:, 0]) / grid.cell_m).astype(int)
        cv2.line(out, (int(cols[0]), int(rows[0])), (int(cols[1]), int(rows[1])), ROW_RGB, 1)
    return out
