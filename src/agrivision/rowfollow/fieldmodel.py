"""Seed 1 Sec. III-A: the virtual field model, placed from a surveyed row map.

For a robot position, the nearest surveyed crop-row centre line is found, fitted locally
(total least squares over the survey points within a window), and the model's rectangles
are aligned to that local line: crop rows of width ``w_c`` centred at multiples of the lane
spacing ``w``, lanes between them, from the robot out to the extent ``e``. Curved rows work
because the fit is local.

**Row frame** of a :class:`LocalRow`: origin at the foot of the robot position on the fitted
centre line, ``a`` along the row (in the robot's direction of travel), ``c`` across it
(``c > 0`` to the left). The robot's **lateral offset** is its ``c`` (> 0 left of the
centre line) and its **heading deviation** is its yaw minus the row direction
(> 0 counter-clockwise), the same conventions as the simulator truth and
:mod:`agrivision.rowfollow.guidance`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.classes import CROP, LANE
from agrivision.errors import GeometryError
from agrivision.geometry.lines import Line2D, fit_line_lstsq
from agrivision.geometry.transforms import wrap_angle
from agrivision.io.rowmap import RowMap

FloatArray = NDArray[np.float64]

#: Class ids of seed 1.


@dataclass(frozen=True)
class FieldModel:
    """Geometry of the rectangles (seed 1 Fig. 3).

    Attributes:
        lane_spacing_m: row centre to centre, ``w``.
        crop_width_m: crop-row width ``w_c``.
        extent_m: how far ahead of the robot the model reaches, ``e``.
        crop_rows: crop rows modelled (odd; 3 = the active row and one each side).
        lanes: lanes modelled (the ones between the modelled crop rows).
    """

    lane_spacing_m: float = 1.25
    crop_width_m: float = 0.60
    extent_m: float = 5.0
    crop_rows: int = 3
    lanes: int = 2

    def __post_init__(self) -> None:
        if not (self.lane_spacing_m > 0 and 0 < self.crop_width_m < self.lane_spacing_m):
            raise GeometryError(
                f"field model: expected 0 < crop_width_m < lane_spacing_m, got "
                f"{self.crop_width_m} and {self.lane_spacing_m}"
            )
        if not self.extent_m > 0:
            raise GeometryError(f"field model extent_m: expected > 0, got {self.extent_m}")
        if self.crop_rows < 1 or self.crop_rows % 2 == 0:
            raise GeometryError(f"field model crop_rows: expected an odd number >= 1, got {self.crop_rows}")
        if not 0 <= self.lanes <= self.crop_rows + 1 or self.lanes % 2:
            raise GeometryError(
                f"field model lanes: expected an even number <= crop_rows + 1, got {self.lanes}")

    def strips(self) -> list[tuple[int, float, float]]:
        """``(class, c_min, c_max)`` of every modelled strip, across the row (m)."""
        w, half = self.lane_spacing_m, self.crop_width_m / 2
        k_max = (self.crop_rows - 1) // 2
        out = [(CROP, k * w - half, k * w + half) for k in range(-k_max, k_max + 1)]
        j_max = self.lanes // 2
        out += [(LANE, j * w + half, (j + 1) * w - half) for j in range(-j_max, j_max)]
        return out

    def classify(self, along: ArrayLike, across: ArrayLike) -> NDArray[np.uint8]:
        """Class of row-frame points ``(along, across)`` (m); NaN -> background."""
        a = np.asarray(along, dtype=np.float64)
        c = np.asarray(across, dtype=np.float64)
        out = np.zeros(np.broadcast_shapes(a.shape, c.shape), np.uint8)
        with np.errstate(invalid="ignore"):
            inside = (a >= 0) & (a <= self.extent_m)
            for cls, lo, hi in self.strips():
                out[inside & (c >= lo) & (c <= hi)] = cls
        return out


@dataclass(frozen=True)
class LocalRow:
    """The locally fitted centre line of the row nearest to the robot.

    Attributes:
        row_id: id of the row in the row map.
        origin: ``(2,)`` foot of the robot position on the fitted line (map frame, m).
        direction: ``(2,)`` unit vector along the row, pointing the way the robot faces.
        crop_width_m: the row's surveyed crop width.
        distance_m: distance of the robot from the surveyed centre line.
        points_used: survey points in the local fit.
    """

    row_id: int
    origin: FloatArray
    direction: FloatArray
    crop_width_m: float
    distance_m: float
    points_used: int

    @property
    def heading(self) -> float:
        """Row direction (rad, CCW from the map x axis)."""
        return float(np.arctan2(self.direction[1], self.direction[0]))

    def to_row_frame(self, points_xy: ArrayLike) -> FloatArray:
        """``(..., 2)`` map-frame points to ``(..., 2)`` row-frame ``(along, across)``."""
        d = np.asarray(points_xy, dtype=np.float64)[..., :2] - self.origin
        left = np.array([-self.direction[1], self.direction[0]])
        return np.stack([d @ self.direction, d @ left], axis=-1)

    def robot_pose(self, xy: ArrayLike, yaw: float) -> tuple[float, float]:
        """``(lateral_offset_m, heading_deviation_rad)`` of a robot at ``xy`` with ``yaw``."""
        across = float(self.to_row_frame(xy)[1])
        return across, float(wrap_angle(yaw - self.heading))


def _distance_to_polyline(points: FloatArray, q: FloatArray) -> tuple[float, FloatArray]:
    """Distance from ``q`` to a polyline and the closest point on it."""
    a, b = points[:-1], points[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
    foot = a + t[:, None] * ab
    dist = np.linalg.norm(foot - q, axis=1)
    i = int(np.argmin(dist))
    return float(dist[i]), foot[i]


def fit_local_row(rowmap: RowMap, xy: ArrayLike, yaw: float, window_m: float = 3.0,
                  max_distance_m: float | None = None, neighbour_rows: int = 0) -> LocalRow:
    """Fit the centre line of the row nearest to ``xy`` locally (seed 1 Sec. III-A).

    Args:
        rowmap: surveyed centre lines (map frame = the row map's local ENU).
        xy: ``(2,)`` robot position in the map frame (m).
        yaw: robot heading (rad, CCW from map x); orients the fitted direction.
        window_m: survey points within ``window_m / 2`` of the robot's foot point on the
            centre line enter the fit (at least the two nearest are always used).
        max_distance_m: refuse rows farther than this (default: the row map's lane spacing,
            else 2 m): the robot is not in this field.
        neighbour_rows: also fit the survey points of this many rows on each side (ours): one
            direction for all (rows are parallel locally) and the nearest row's offset averaged
            with each neighbour's shifted by a whole number of the row map's lane spacing (rows
            sown in one pass at a fixed spacing). Survey noise on the fitted line falls with the
            square root of the points used; a field whose spacing varies should keep 0.

    Raises:
        GeometryError: no row within ``max_distance_m`` (names the position and distance).
    """
    q = np.asarray(xy, dtype=np.float64).reshape(-1)[:2]
    if not np.all(np.isfinite(q)) or not np.isfinite(yaw):
        raise GeometryError(f"robot pose: expected finite position and yaw, got {q}, {yaw}")
    if not window_m > 0:
        raise GeometryError(f"window_m: expected > 0 m, got {window_m}")
    limit = max_distance_m if max_distance_m is not None else (rowmap.lane_spacing_m or 2.0)
    best = min(((_distance_to_polyline(row.points[:, :2], q), row) for row in rowmap.rows),
               key=lambda item: item[0][0])
    (dist, foot), row = best
    if dist > limit:
        raise GeometryError(
            f"no crop row within {limit:.2f} m of the robot at ({q[0]:.2f}, {q[1]:.2f}) m; the nearest "
            f"(row {row.row_id}) is {dist:.2f} m away: is the row map from this field?"
        )
    pts = row.points[:, :2]
    near = np.linalg.norm(pts - foot, axis=1)
    use = near <= window_m / 2
    if use.sum() < 2:
        use = np.zeros(len(pts), bool)
        use[np.argsort(near)[:2]] = True
    line = fit_line_lstsq(pts[use])
    used = int(use.sum())
    normal, offset = line.normal, float(line.normal @ pts[use].mean(axis=0))
    spacing = rowmap.lane_spacing_m
    if neighbour_rows > 0 and spacing:
        normal, offset, used = _fit_parallel_rows(rowmap, pts[use], line, foot, window_m, neighbour_rows,
                                                  spacing)
    direction = np.array([normal[1], -normal[0]])
    if direction @ np.array([np.cos(yaw), np.sin(yaw)]) < 0:
        direction = -direction
    origin = q - (normal @ q - offset) * normal
    return LocalRow(row_id=row.row_id, origin=origin, direction=direction,
                    crop_width_m=row.crop_width_m, distance_m=dist, points_used=used)


def _fit_parallel_rows(rowmap: RowMap, own: FloatArray, line: Line2D, foot: FloatArray, window_m: float,
                       neighbours: int, spacing: float) -> tuple[FloatArray, float, int]:
    """Unit normal, offset ``normal . p`` of the nearest row, and points used, from the nearest
    row's windowed points ``own`` and those of up to ``neighbours`` rows on each side."""
    along_dir = line.direction
    groups = [own]
    for other in rowmap.rows:
        pts = other.points[:, :2]
        rel = pts - foot
        across = rel @ line.normal
        k = int(np.round(np.median(across) / spacing))
        if k == 0 or abs(k) > neighbours:
            continue
        near = np.abs(rel @ along_dir) <= window_m / 2
        if near.sum() >= 2:
            groups.append(pts[near])
    # One direction for all: the principal axis of the rows' points, each row centred on its mean.
    centred = np.concatenate([g - g.mean(axis=0) for g in groups])
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    direction = vt[0]
    normal = np.array([-direction[1], direction[0]])
    if normal @ line.normal < 0:
        normal = -normal
    own_offset = float(normal @ own.mean(axis=0))
    estimates, weights = [], []
    for g in groups:
        c = float(normal @ g.mean(axis=0))
        k = np.round((c - own_offset) / spacing)
        estimates.append(c - k * spacing)
        weights.append(len(g))
    return normal, float(np.average(estimates, weights=weights)), int(sum(weights))
