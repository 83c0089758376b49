"""The surveyed ground as a surface, for labels on rolling fields (ours).

Bakken et al. 2021 project the field model onto one plane through the robot; on a rolling
field the ground ahead is not one, and the labels slide off the rows where it bends. The row
survey already holds heights: :class:`SurveyedSurface` interpolates them linearly over a
Delaunay triangulation of the survey points (along each row between its points, across the
lanes between neighbouring rows), and :func:`intersect_surface` finds where camera rays meet it.
Outside the survey's convex hull the surface is the least-squares plane of the survey.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import LinearNDInterpolator

from agrivision.errors import GeometryError
from agrivision.io.rowmap import RowMap

FloatArray = NDArray[np.float64]

#: Ray / surface intersection: stop when the height moves less than this (m) ...
INTERSECT_TOLERANCE_M = 1e-4
#: ... or after this many fixed-point steps (rays steeper than the slope converge fast).
INTERSECT_ITERATIONS = 12


@dataclass
class SurveyedSurface:
    """Ground heights from surveyed points.

    Args:
        points: ``(N, 3)`` surveyed ground points (map frame, m), at least 3 not on one line.
    """

    points: FloatArray

    def __post_init__(self) -> None:
        p = np.asarray(self.points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3 or not np.all(np.isfinite(p)):
            raise GeometryError(f"surveyed surface: expected (N >= 3, 3) finite points, got shape {p.shape}")
        centred = p[:, :2] - p[:, :2].mean(axis=0)
        if np.linalg.matrix_rank(centred, tol=1e-6) < 2:
            raise GeometryError("surveyed surface: the points lie on one line (survey more than one row)")
        self.points = p
        self._interpolate = LinearNDInterpolator(p[:, :2], p[:, 2])
        A = np.column_stack([np.ones(len(p)), p[:, :2]])
        self._plane, *_ = np.linalg.lstsq(A, p[:, 2], rcond=None)

    @classmethod
    def from_rowmap(cls, rowmap: RowMap) -> SurveyedSurface | None:
        """The surface of a row map's centre-line points; None where the survey has no heights
        (every point at the same height: a 2-D survey) or fewer than two rows."""
        pts = np.concatenate([r.points for r in rowmap.rows]) if rowmap.rows else np.empty((0, 3))
        if len(rowmap.rows) < 2 or not np.all(np.isfinite(pts)) or np.ptp(pts[:, 2]) == 0:
            return None
        return cls(pts)

    def height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """Heights (m) at ``(...)`` map positions: the triangulated survey, its plane outside."""
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        z = self._interpolate(xa.ravel(), ya.ravel()).reshape(xa.shape)
        a, gx, gy = self._plane
        return np.where(np.isfinite(z), z, a + gx * xa + gy * ya)

    def gradient(self, x: float, y: float, step_m: float = 0.25) -> tuple[float, float]:
        """``(dz/dx, dz/dy)`` at a map position, by central differences over ``step_m``."""
        h = self.height(np.array([x + step_m, x - step_m, x, x]), np.array([y, y, y + step_m, y - step_m]))
        return float((h[0] - h[1]) / (2 * step_m)), float((h[2] - h[3]) / (2 * step_m))


def intersect_surface(origin: FloatArray, directions: FloatArray, surface: SurveyedSurface
                      ) -> FloatArray:
    """Where rays from ``origin`` ``(3,)`` along ``directions`` ``(N, 3)`` (map frame) meet the
    surface: ``(N, 3)`` points, NaN for rays that do not point down or do not converge.

    Fixed-point iteration on the ray parameter: intersect the level plane at the height found
    at the previous hit. It converges where the ray descends more steeply than the ground
    rises along it, i.e. everywhere a camera a metre up sees the ground of a field.
    """
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    down = d[:, 2] < -1e-9
    t = np.full(len(d), np.nan)
    level = surface.height(np.array([o[0]]), np.array([o[1]]))[0]
    t[down] = (level - o[2]) / d[down, 2]
    for _ in range(INTERSECT_ITERATIONS):
        hit = o + t[:, None] * d
        z = surface.height(hit[:, 0], hit[:, 1])
        t_new = np.where(down, (z - o[2]) / np.where(down, d[:, 2], -1.0), np.nan)
        moved = np.abs((t_new - t) * d[:, 2])
        t = t_new
        if not np.any(moved[down & np.isfinite(moved)] > INTERSECT_TOLERANCE_M):
            break
    hit = o + t[:, None] * d
    with np.errstate(invalid="ignore"):
        ok = down & (t > 0) & np.isfinite(t)
        ok &= np.abs(surface.height(hit[:, 0], hit[:, 1]) - hit[:, 2]) <= 10 * INTERSECT_TOLERANCE_M
    hit[~ok] = np.nan
    return hit
