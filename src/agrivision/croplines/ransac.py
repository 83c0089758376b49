"""RANSAC crop-line detection on ground-plane points (Halmetschlager et al. Sec. 2.2).

Steps, each a function on arrays:

1. :func:`find_lines` — repeated RANSAC: the line with most inliers
   (:func:`agrivision.geometry.lines.fit_line_ransac`), its inliers removed, again, until
   ``max_lines`` lines are found or no line has ``min_inliers`` inliers left.
2. :func:`cluster_parallel` — bundles of parallel lines: the strongest unassigned line seeds a
   bundle that takes every unassigned line within ``angle_tol_rad`` of its orientation (and,
   optionally, within ``max_offset_m`` of its offset); repeated until every line has a bundle.
3. :func:`merge_similar` — lines of a bundle whose offsets differ by at most ``r_tol_m`` are
   one crop row (both edges of a wide row, a row found twice) and become one line.
4. :func:`pattern_from_bundle` — the :class:`RowPattern` ``(r, theta, d)``.

Frames and conventions: ground frame (REP 103) x forward, y left, metres; a line is
``x cos(theta) + y sin(theta) = r`` (:class:`~agrivision.geometry.lines.Line2D`, theta in
``[0, pi)``). Crop rows run roughly along x, so a row has theta near pi/2 and r near its
lateral position y. A pattern of parallel rows is ``r + k d`` for integer k.

Offsets inside a bundle: the lines of a bundle are nearly, not exactly, parallel; each is
given the signed offset ``t`` at which it crosses the bundle's normal through the origin
(``t n0`` lies on the line, ``n0 = (cos theta0, sin theta0)``), so offsets of all lines are
measured along one axis, ``t = r / cos(theta - theta0)`` (with the normal-form sign flip when
the two normals point apart).

Row spacing (:func:`estimate_spacing`): with the sorted offsets' differences ``D_j`` and the
smallest one ``D_min``, each difference spans ``n_j = max(1, round(D_j / D_min))`` row periods
and ``d = median_j(D_j / n_j)``. A missing row (a difference of 2 d) then still gives d; a
spurious line between two rows would halve it, which is why lines much weaker than the
bundle's strongest are dropped first (``min_line_fraction``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.config import RansacConfig
from agrivision.errors import GeometryError
from agrivision.geometry.lines import Line2D, fit_line_ransac, heading_offset_from_line

FloatArray = NDArray[np.float64]

_MIN_RANSAC_POINTS = 2  # two points define a line hypothesis


@dataclass(frozen=True)
class RansacLine:
    """A line found by RANSAC and the number of its inliers."""

    line: Line2D
    n_inliers: int

    @property
    def r(self) -> float:
        return self.line.r

    @property
    def theta(self) -> float:
        return self.line.theta


@dataclass(frozen=True)
class LineBundle:
    """Nearly parallel lines.

    Attributes:
        lines: the member lines, strongest first (or by offset after :func:`merge_similar`).
        theta: bundle orientation (rad, ``[0, pi)``): inlier-weighted mean of the members'.
    """

    lines: tuple[RansacLine, ...]
    theta: float

    @property
    def n_inliers(self) -> int:
        return int(sum(line.n_inliers for line in self.lines))

    def offsets(self) -> FloatArray:
        """``(n,)`` signed offsets (m) of the lines along the bundle normal (module docstring)."""
        return _offsets(self.lines, self.theta)


@dataclass(frozen=True)
class RowPattern:
    """A pattern of parallel crop rows ``x cos(theta) + y sin(theta) = r + k d``.

    Attributes:
        r: offset (m) of the detected row nearest to the ground-frame origin (smallest ``|r|``),
            measured along the pattern normal ``(cos theta, sin theta)``.
        theta: pattern orientation (rad, ``[0, pi)``; pi/2 for rows along x).
        d: row spacing (m); NaN when only one row was found.
        n_lines: number of rows (merged lines) in the pattern.
        inliers: number of points on them.
        offsets: ``(n_lines,)`` sorted offsets of all rows of the pattern (m).
    """

    r: float
    theta: float
    d: float
    n_lines: int
    inliers: int
    offsets: tuple[float, ...] = ()

    @property
    def heading_deviation_rad(self) -> float:
        """Robot yaw minus row direction (rad), > 0 when the robot is turned counter-clockwise
        from the rows (:func:`agrivision.geometry.lines.heading_offset_from_line`): ``pi/2 - theta``."""
        return float(heading_offset_from_line(self.r, self.theta)[0])

    @property
    def lateral_offset_m(self) -> float:
        """Signed distance (m) of the origin from the nearest row, > 0 when the robot is left of
        it (:func:`agrivision.geometry.lines.heading_offset_from_line`): ``-r``."""
        return float(heading_offset_from_line(self.r, self.theta)[1])


def find_lines(
    points: ArrayLike,
    threshold_m: float,
    iterations: int,
    min_inliers: int,
    max_lines: int,
    rng: np.random.Generator | int | None = 0,
    max_points: int | None = None,
) -> list[RansacLine]:
    """Repeated RANSAC: best line, remove its inliers, repeat.

    Args:
        points: ``(N, 2)`` finite ground points (m).
        threshold_m: inlier distance (m), > 0.
        iterations: point pairs tried per line, >= 1.
        min_inliers: stop when the best remaining line has fewer inliers, >= 2.
        max_lines: at most this many lines, >= 1.
        rng: generator or seed (same seed, same lines).
        max_points: score each line's hypotheses on at most this many of the remaining points
            (:func:`~agrivision.geometry.lines.fit_line_ransac`); None: all.

    Returns:
        Lines in the order found (non-increasing inlier count in the typical case), each with
        its inlier count; empty when no line has ``min_inliers`` inliers.
    """
    p = _check_points(points)
    if max_lines < 1:
        raise GeometryError(f"max_lines: expected >= 1, got {max_lines}")
    if min_inliers < _MIN_RANSAC_POINTS:
        raise GeometryError(f"min_inliers: expected >= {_MIN_RANSAC_POINTS}, got {min_inliers}")
    gen = np.random.default_rng(rng)
    remaining = p
    found: list[RansacLine] = []
    while len(found) < max_lines and len(remaining) >= min_inliers:
        try:
            line, inliers = fit_line_ransac(remaining, threshold_m, iterations, gen, min_inliers,
                                            max_points)
        except GeometryError:
            break  # no hypothesis with min_inliers inliers (or only coincident pairs) is left
        found.append(RansacLine(line, int(inliers.sum())))
        remaining = remaining[~inliers]
    return found


def cluster_parallel(
    lines: Sequence[RansacLine],
    angle_tol_rad: float,
    max_offset_m: float | None = None,
) -> list[LineBundle]:
    """Group lines into bundles of parallel lines.

    The strongest unassigned line seeds a bundle; every unassigned line whose orientation
    differs by at most ``angle_tol_rad`` (modulo pi) and, when ``max_offset_m`` is given, whose
    offset along the seed's normal differs by at most ``max_offset_m`` joins it.

    Args:
        lines: RANSAC lines.
        angle_tol_rad: orientation tolerance (rad), in ``(0, pi/2)``.
        max_offset_m: optional offset limit (m) from the seed line.

    Returns:
        Bundles, most inliers first; each bundle's lines strongest first.
    """
    if not 0 < angle_tol_rad < math.pi / 2:
        raise GeometryError(f"angle_tol_rad: expected in (0, pi/2), got {angle_tol_rad}")
    if max_offset_m is not None and not max_offset_m > 0:
        raise GeometryError(f"max_offset_m: expected > 0 or None, got {max_offset_m}")
    order = sorted(range(len(lines)), key=lambda n: -lines[n].n_inliers)
    unassigned = list(order)
    bundles: list[LineBundle] = []
    while unassigned:
        seed = lines[unassigned[0]]
        members = []
        for n in unassigned:
            delta = _angle_difference(lines[n].theta, seed.theta)
            if abs(delta) > angle_tol_rad:
                continue
            if max_offset_m is not None:
                offset = _offsets([lines[n]], seed.theta)[0]
                if abs(offset - seed.r) > max_offset_m:
                    continue
            members.append(n)
        unassigned = [n for n in unassigned if n not in members]
        group = tuple(lines[n] for n in members)
        bundles.append(LineBundle(group, _mean_orientation(group, seed.theta)))
    bundles.sort(key=lambda b: -b.n_inliers)
    return bundles


def merge_similar(bundle: LineBundle, r_tol_m: float) -> LineBundle:
    """Reduce lines of a bundle with similar offsets to one line each.

    Lines are sorted by offset along the bundle normal; consecutive lines at most ``r_tol_m``
    apart form a group (single linkage). A group becomes one line through the inlier-weighted
    mean offset with the inlier-weighted mean orientation and the summed inlier count.

    Args:
        bundle: a bundle from :func:`cluster_parallel`.
        r_tol_m: merge distance (m), > 0.

    Returns:
        A bundle of the merged lines sorted by offset, orientation recomputed.
    """
    if not r_tol_m > 0:
        raise GeometryError(f"r_tol_m: expected > 0, got {r_tol_m}")
    if not bundle.lines:
        return bundle
    offsets = bundle.offsets()
    order = np.argsort(offsets, kind="stable")
    groups: list[list[int]] = [[int(order[0])]]
    for prev, n in zip(order[:-1], order[1:], strict=True):
        if offsets[n] - offsets[prev] <= r_tol_m:
            groups[-1].append(int(n))
        else:
            groups.append([int(n)])
    merged = []
    for group in groups:
        members = tuple(bundle.lines[n] for n in group)
        weights = np.array([m.n_inliers for m in members], dtype=np.float64)
        offset = float(np.average(offsets[group], weights=weights))
        theta = _mean_orientation(members, bundle.theta)
        merged.append(RansacLine(_line_at_offset(offset, bundle.theta, theta), int(weights.sum())))
    lines = tuple(merged)
    return LineBundle(lines, _mean_orientation(lines, bundle.theta))


def estimate_spacing(offsets: ArrayLike) -> float:
    """Row spacing from row offsets: ``median(D_j / n_j)``, ``n_j = max(1, round(D_j / D_min))``.

    Args:
        offsets: ``(n,)`` row offsets (m), any order, distinct.

    Returns:
        The spacing (m); NaN for fewer than two offsets.
    """
    t = np.sort(np.asarray(offsets, dtype=np.float64).reshape(-1))
    if len(t) < _MIN_RANSAC_POINTS:
        return math.nan
    diffs = np.diff(t)
    smallest = diffs.min()
    if not smallest > 0:
        raise GeometryError("offsets: expected distinct row offsets (merge similar lines first)")
    periods = np.maximum(1.0, np.round(diffs / smallest))
    return float(np.median(diffs / periods))


def pattern_from_bundle(bundle: LineBundle, r_tol_m: float, min_line_fraction: float = 0.0) -> RowPattern:
    """The row pattern of a bundle: weak lines dropped, similar lines merged, d estimated.

    Args:
        bundle: a bundle from :func:`cluster_parallel`, not empty.
        r_tol_m: merge distance (m) of :func:`merge_similar`.
        min_line_fraction: lines with fewer inliers than this fraction of the strongest line's
            are dropped before merging.

    Returns:
        The pattern: theta = the merged bundle's orientation, r = the offset of the row nearest
        the origin, d from :func:`estimate_spacing` (NaN for one row).
    """
    if not bundle.lines:
        raise GeometryError("bundle: expected at least one line")
    strongest = max(line.n_inliers for line in bundle.lines)
    kept = tuple(line for line in bundle.lines if line.n_inliers >= min_line_fraction * strongest)
    merged = merge_similar(LineBundle(kept, _mean_orientation(kept, bundle.theta)), r_tol_m)
    offsets = merged.offsets()
    nearest = int(np.argmin(np.abs(offsets)))
    return RowPattern(
        r=float(offsets[nearest]),
        theta=merged.theta,
        d=estimate_spacing(offsets),
        n_lines=len(merged.lines),
        inliers=merged.n_inliers,
        offsets=tuple(float(t) for t in offsets),
    )


def detect_rows_ransac(
    points: ArrayLike,
    config: RansacConfig | None = None,
    rng: np.random.Generator | int | None = 0,
) -> RowPattern | None:
    """RANSAC crop-row pattern of ``(N, 2)`` ground points (e.g. skeleton cells of the grid).

    Args:
        points: ``(N, 2)`` finite ground points (m), ground frame x forward, y left.
        config: parameters (defaults: :class:`RansacConfig`).
        rng: generator or seed (same seed, same result).

    Returns:
        The pattern of the bundle with most inliers, or None when no line has
        ``min_inliers`` inliers (no rows found; also for fewer points than that).
    """
    cfg = config or RansacConfig()
    p = _check_points(points)
    if len(p) < cfg.min_inliers:
        return None
    lines = find_lines(p, cfg.threshold_m, cfg.iterations, cfg.min_inliers, cfg.max_lines, rng,
                       cfg.max_points)
    if not lines:
        return None
    bundles = cluster_parallel(lines, math.radians(cfg.angle_tol_deg), cfg.max_offset_m)
    return pattern_from_bundle(bundles[0], cfg.merge_r_tol_m, cfg.min_line_fraction)


def _check_points(points: ArrayLike) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise GeometryError(f"points: expected shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise GeometryError("points: expected finite coordinates, got NaN or inf")
    return p


def _angle_difference(theta: float, reference: float) -> float:
    """``theta - reference`` modulo pi, in ``[-pi/2, pi/2)`` (line orientations)."""
    return float((theta - reference + math.pi / 2) % math.pi - math.pi / 2)


def _mean_orientation(lines: Sequence[RansacLine], reference: float) -> float:
    """Inlier-weighted mean orientation (modulo pi, near ``reference``), in ``[0, pi)``."""
    if not lines:
        return float(reference % math.pi)
    deltas = np.array([_angle_difference(line.theta, reference) for line in lines])
    weights = np.array([line.n_inliers for line in lines], dtype=np.float64)
    return float((reference + np.average(deltas, weights=weights)) % math.pi)


def _offsets(lines: Sequence[RansacLine], theta0: float) -> FloatArray:
    """Offsets ``t`` with ``t (cos theta0, sin theta0)`` on each line (module docstring)."""
    r = np.array([line.r for line in lines], dtype=np.float64)
    theta = np.array([line.theta for line in lines], dtype=np.float64)
    return r / np.cos(theta - theta0)  # cos < 0 flips the sign where the normals point apart


def _line_at_offset(offset: float, theta0: float, theta: float) -> Line2D:
    """The line of orientation ``theta`` through ``offset * (cos theta0, sin theta0)``."""
    return Line2D(offset * math.cos(theta - theta0), theta)
