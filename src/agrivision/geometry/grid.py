"""A bird's-eye grid on the ground plane: the common currency of the crop-line stages
(Halmetschlager et al.).

The NIRD segmentation re-projects its result onto the (estimated) ground plane; thinning,
RANSAC and the particle filter work on this grid or on the metric points of its cells.

Ground frame (REP 103, as :mod:`agrivision.geometry.ground`): x forward, y left, metres.
Grid cell ``(i, j)`` = (row, column) covers ``x`` from ``x_max - (i + 1) * cell`` to
``x_max - i * cell`` and ``y`` from ``y_max - (j + 1) * cell`` to ``y_max - j * cell``: the
image of the grid looks like a top view with forward up and left on the left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import GeometryError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class GroundGrid:
    """Geometry of a top-view grid (no defaults: a pipeline takes its extent from its config,
    e.g. :func:`agrivision.croplines.vegetation.ground_grid`).

    Attributes:
        x_min, x_max: forward extent (m), x_max > x_min.
        y_min, y_max: lateral extent (m), y_max > y_min (left positive).
        cell_m: cell size (m).
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    cell_m: float

    def __post_init__(self) -> None:
        if not (self.x_max > self.x_min and self.y_max > self.y_min and self.cell_m > 0):
            raise GeometryError(
                f"ground grid: expected x_max > x_min, y_max > y_min and cell_m > 0, got "
                f"x [{self.x_min}, {self.x_max}], y [{self.y_min}, {self.y_max}], cell {self.cell_m}"
            )

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the grid."""
        return (int(round((self.x_max - self.x_min) / self.cell_m)),
                int(round((self.y_max - self.y_min) / self.cell_m)))

    def cell_centres(self) -> FloatArray:
        """``(rows, cols, 2)`` ground coordinates ``(x, y)`` of the cell centres (m)."""
        rows, cols = self.shape
        x = self.x_max - (np.arange(rows) + 0.5) * self.cell_m
        y = self.y_max - (np.arange(cols) + 0.5) * self.cell_m
        X, Y = np.meshgrid(x, y, indexing="ij")
        return np.stack([X, Y], axis=-1)

    def to_cells(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """Cell indices ``(i, j)`` of ``(..., 2)`` ground points and a mask of those inside."""
        p = np.asarray(xy, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            i = np.floor((self.x_max - p[..., 0]) / self.cell_m)
            j = np.floor((self.y_max - p[..., 1]) / self.cell_m)
        rows, cols = self.shape
        inside = np.isfinite(i) & np.isfinite(j) & (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        return (np.where(inside, i, 0).astype(np.int64), np.where(inside, j, 0).astype(np.int64),
                inside)

    def to_points(self, cells_ij: ArrayLike) -> FloatArray:
        """``(N, 2)`` cell indices ``(i, j)`` to their centres' ground coordinates ``(N, 2)``."""
        ij = np.asarray(cells_ij, dtype=np.float64).reshape(-1, 2)
        return np.stack([self.x_max - (ij[:, 0] + 0.5) * self.cell_m,
                         self.y_max - (ij[:, 1] + 0.5) * self.cell_m], axis=-1)
