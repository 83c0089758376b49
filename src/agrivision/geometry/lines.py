"""2-D lines in normal form and robust line fitting.

A line is ``x cos(theta) + y sin(theta) = r`` with ``theta`` in ``[0, pi)`` and ``r`` signed
(metres or pixels, whatever the points are in). This (r, theta) form is the state of seed 4's
crop-line filters; it has no singularity for vertical lines, unlike ``y = a + b x``.

Fitters (all take ``(N, 2)`` points):

* :func:`fit_line_lstsq`: total (orthogonal) least squares, optionally weighted;
* :func:`fit_line_huber`: iteratively reweighted least squares with Huber weights;
* :func:`fit_line_ransac`: RANSAC on point pairs, refined on the inliers;
* :func:`fit_line_theil_sen`: Theil-Sen median of slopes (scipy), in a frame aligned with
  the points' principal direction so that any orientation works.

For curved rows, :func:`fit_polynomial_huber` fits ``y = c0 + c1 x + ... `` by iteratively
reweighted least squares with Huber weights (vertical residuals, in a frame the caller
chooses, e.g. aligned with a fitted line).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from agrivision.errors import GeometryError
from agrivision.geometry.ransac import ransac

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Line2D:
    """The line ``x cos(theta) + y sin(theta) = r``; ``theta`` in ``[0, pi)``, ``r`` signed."""

    r: float
    theta: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.r) and np.isfinite(self.theta)):
            raise GeometryError(f"line: expected finite r and theta, got {self.r}, {self.theta}")
        r, theta = float(self.r), float(self.theta) % (2 * np.pi)
        if theta >= np.pi:
            theta, r = theta - np.pi, -r
        object.__setattr__(self, "r", r)
        object.__setattr__(self, "theta", theta)

    @classmethod
    def from_point_direction(cls, point: ArrayLike, direction: ArrayLike) -> Line2D:
        """Line through ``point`` ``(2,)`` along ``direction`` ``(2,)``."""
        p = np.asarray(point, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        if np.hypot(*d) < 1e-15:
            raise GeometryError("line direction: expected a non-zero vector")
        theta = np.arctan2(d[1], d[0]) + np.pi / 2
        return cls(float(p[0] * np.cos(theta) + p[1] * np.sin(theta)), float(theta))

    @classmethod
    def from_points(cls, p: ArrayLike, q: ArrayLike) -> Line2D:
        """Line through two distinct points."""
        p = np.asarray(p, dtype=np.float64)
        return cls.from_point_direction(p, np.asarray(q, dtype=np.float64) - p)

    @property
    def normal(self) -> FloatArray:
        """Unit normal ``(cos theta, sin theta)``."""
        return np.array([np.cos(self.theta), np.sin(self.theta)])

    @property
    def direction(self) -> FloatArray:
        """Unit direction ``(-sin theta, cos theta)`` (the normal turned +90 degrees)."""
        return np.array([-np.sin(self.theta), np.cos(self.theta)])

    @property
    def point(self) -> FloatArray:
        """The point of the line closest to the origin, ``r * normal``."""
        return self.r * self.normal

    @property
    def angle(self) -> float:
        """Direction angle (rad) in ``[-pi/2, pi/2)`` from the x axis."""
        a = self.theta + np.pi / 2
        return float((a + np.pi / 2) % np.pi - np.pi / 2)

    def signed_distance(self, points: ArrayLike) -> FloatArray:
        """``(...)`` signed distances of ``(..., 2)`` points (> 0 on the side the normal points to)."""
        pts = np.asarray(points, dtype=np.float64)
        return pts @ self.normal - self.r

    def y_at(self, x: ArrayLike) -> FloatArray:
        """y of the line at ``x`` (NaN for lines parallel to y)."""
        s = np.sin(self.theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(abs(s) > 1e-12, (self.r - np.asarray(x) * np.cos(self.theta)) / s, np.nan)

    def x_at(self, y: ArrayLike) -> FloatArray:
        """x of the line at ``y`` (NaN for lines parallel to x)."""
        c = np.cos(self.theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(abs(c) > 1e-12, (self.r - np.asarray(y) * np.sin(self.theta)) / c, np.nan)


def _points(points: ArrayLike, minimum: int = 2) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise GeometryError(f"points: expected shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise GeometryError("points: expected finite coordinates, got NaN or inf")
    if len(p) < minimum:
        raise GeometryError(f"points: expected at least {minimum} points, got {len(p)}")
    return p


def fit_line_lstsq(points: ArrayLike, weights: ArrayLike | None = None) -> Line2D:
    """Total least squares: the line minimising the weighted sum of squared orthogonal distances.

    Args:
        points: ``(N, 2)``, N >= 2, not all coincident.
        weights: optional ``(N,)`` non-negative weights.
    """
    p = _points(points)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != (len(p),) or np.any(w < 0) or not np.all(np.isfinite(w)) or w.sum() <= 0:
        raise GeometryError("weights: expected (N,) finite non-negative weights with a positive sum")
    centroid = (w[:, None] * p).sum(0) / w.sum()
    d = p - centroid
    scatter = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0)
    eigval, eigvec = np.linalg.eigh(scatter)
    if eigval[1] <= 1e-18:
        raise GeometryError("points: all points coincide, the line is undefined")
    normal = eigvec[:, 0]  # smallest eigenvalue: the direction of least spread
    return Line2D(float(centroid @ normal), float(np.arctan2(normal[1], normal[0])))


def fit_line_huber(points: ArrayLike, delta: float = 1.0, max_iterations: int = 50,
                   tolerance: float = 1e-9) -> Line2D:
    """Robust fit by iteratively reweighted total least squares with Huber weights.

    Args:
        points: ``(N, 2)`` points.
        delta: residual (in point units) where the loss turns from quadratic to linear, > 0.
        max_iterations: upper bound on reweighting steps.
        tolerance: stop when r and theta change less than this.
    """
    if not delta > 0:
        raise GeometryError(f"delta: expected > 0, got {delta}")
    p = _points(points)
    line = fit_line_lstsq(p)
    for _ in range(max_iterations):
        residual = np.abs(line.signed_distance(p))
        w = np.where(residual <= delta, 1.0, delta / np.maximum(residual, 1e-300))
        new = fit_line_lstsq(p, w)
        if _same_line(new, line, tolerance):
            return new
        line = new
    return line


def fit_line_ransac(
    points: ArrayLike,
    threshold: float,
    iterations: int = 200,
    rng: np.random.Generator | int | None = 0,
    min_inliers: int = 2,
    max_points: int | None = None,
) -> tuple[Line2D, BoolArray]:
    """RANSAC: the two-point hypothesis with most inliers, refined by least squares on them.

    Args:
        points: ``(N, 2)`` points.
        threshold: inlier distance (point units), > 0.
        iterations: number of random point pairs tried.
        rng: generator or seed (same seed, same result).
        min_inliers: fewer inliers than this raises :class:`GeometryError`.
        max_points: draw the pairs from, and score them on, a random subset of at most this many
            points (the refinement and ``min_inliers`` use all points); None: all points.

    Returns:
        The refined line and an ``(N,)`` inlier mask.
    """
    p = _points(points)
    if iterations < 1:
        raise GeometryError(f"iterations: expected >= 1, got {iterations}")
    gen = np.random.default_rng(rng)
    if max_points is not None and max_points < 2:
        raise GeometryError(f"max_points: expected >= 2 or None, got {max_points}")
    if max_points is not None and len(p) > max_points:
        # ransac() draws the subset and the pairs from it; the hypothesis is then checked on all.
        result = ransac(p, 2, _line_hypotheses, _line_distances, _line_refit, threshold, iterations, gen,
                        max_points=max_points, refinements=2, keep_support=True)
        found = int(np.count_nonzero(_line_distances(result.params[None], p)[:, 0] <= threshold))
    else:
        # Each pair's first points, then its second points (the stream the crop-line figures were
        # measured with; any uniform pairs would do).
        pairs = np.stack([gen.integers(0, len(p), iterations), gen.integers(0, len(p), iterations)], axis=1)
        # One refit, then a second one only when the refit gathers at least the pair's inliers.
        result = ransac(p, 2, _line_hypotheses, _line_distances, _line_refit, threshold, iterations, gen,
                        refinements=2, keep_support=True, sample_indices=pairs)
        found = result.hypothesis_inliers
    if found < max(min_inliers, 2):
        raise GeometryError(f"RANSAC found {found} inliers, expected at least {min_inliers}")
    normal_x, normal_y, r = result.params
    return Line2D(float(r), float(np.arctan2(normal_y, normal_x))), result.support


def _line_hypotheses(samples: FloatArray) -> tuple[FloatArray, BoolArray]:
    """``(K, 2, 2)`` point pairs -> ``(K, 3)`` lines ``(n_x, n_y, r)`` and non-coincident pairs."""
    a, direction = samples[:, 0], samples[:, 1] - samples[:, 0]
    length = np.hypot(direction[:, 0], direction[:, 1])
    ok = length > 1e-12
    normal = np.stack([-direction[:, 1], direction[:, 0]], 1) / np.where(ok, length, 1.0)[:, None]
    return np.column_stack([normal, np.einsum("ij,ij->i", normal, a)]), ok


def _line_distances(params: FloatArray, points: FloatArray) -> FloatArray:
    return np.abs(points @ params[:, :2].T - params[:, 2])


def _line_refit(points: FloatArray) -> FloatArray:
    line = fit_line_lstsq(points)
    return np.array([*line.normal, line.r])


def heading_offset_from_line(r: ArrayLike, theta: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Robot heading deviation and lateral offset from crop-row line(s) in the ground frame.

    The row is ``x cos(theta) + y sin(theta) = r`` (``theta`` in ``[0, pi)``, a row along the
    base's x axis has ``theta = pi/2``) in the robot's ground frame (x forward, y left). Taking
    the row direction forward, the heading deviation (robot yaw minus row direction, > 0 when the
    robot is turned counter-clockwise from the row) is ``pi/2 - theta`` and the lateral offset
    (> 0 when the robot is left of the row) is ``-r``. Used by row following (Bakken et al.
    2021) and crop lines (Halmetschlager et al.) alike.

    Args:
        r, theta: ``(...)`` line offsets (m) and normal angles (rad).

    Returns:
        ``(heading_deviation_rad, lateral_offset_m)``, each ``(...)``.
    """
    return np.pi / 2 - np.asarray(theta, dtype=np.float64), -np.asarray(r, dtype=np.float64)


def clip_line_to_box(r: float, theta: float, x_range: tuple[float, float], y_range: tuple[float, float]
                     ) -> FloatArray | None:
    """The part of the line ``x cos(theta) + y sin(theta) = r`` inside an axis-aligned box.

    Args:
        r, theta: the line (m, rad).
        x_range, y_range: ``(low, high)`` of the box.

    Returns:
        ``(2, 2)`` end points ``[[x0, y0], [x1, y1]]``, or None when the line misses the box
        (or only touches a corner).
    """
    c, s = math.cos(theta), math.sin(theta)
    foot = np.array([r * c, r * s])
    direction = np.array([-s, c])
    t_low, t_high = -math.inf, math.inf
    for axis, (low, high) in enumerate((x_range, y_range)):
        if abs(direction[axis]) < 1e-12:  # parallel to this pair of sides
            if not low <= foot[axis] <= high:
                return None
            continue
        a, b = (low - foot[axis]) / direction[axis], (high - foot[axis]) / direction[axis]
        t_low, t_high = max(t_low, min(a, b)), min(t_high, max(a, b))
    if not t_high > t_low:
        return None
    return np.stack([foot + t_low * direction, foot + t_high * direction])


def fit_line_theil_sen(points: ArrayLike) -> Line2D:
    """Theil-Sen fit (median of pairwise slopes, breakdown point ~29 %) for any orientation.

    The points are rotated so their principal direction is the x axis; the median slope is
    taken there (scipy.stats.theilslopes) and the line rotated back.
    """
    p = _points(points, minimum=3)
    axis_line = fit_line_lstsq(p)
    c, s = axis_line.direction
    rot = np.array([[c, s], [-s, c]])  # world -> aligned
    q = p @ rot.T
    if np.ptp(q[:, 0]) <= 1e-12:
        raise GeometryError("points: all points coincide, the line is undefined")
    slope, intercept, _, _ = stats.theilslopes(q[:, 1], q[:, 0])
    point = rot.T @ np.array([0.0, intercept])
    direction = rot.T @ np.array([1.0, slope])
    return Line2D.from_point_direction(point, direction)


def fit_polynomial_huber(x: ArrayLike, y: ArrayLike, degree: int, delta: float = 1.0,
                         max_iterations: int = 50, tolerance: float = 1e-9) -> FloatArray:
    """Robust polynomial ``y = sum_k c_k x^k`` by IRLS with Huber weights on ``y`` residuals.

    Args:
        x, y: ``(N,)`` samples, ``N > degree``, with at least ``degree + 1`` distinct ``x``.
        degree: polynomial degree, >= 0.
        delta: residual (units of ``y``) where the loss turns from quadratic to linear, > 0.
        max_iterations: upper bound on reweighting steps.
        tolerance: stop when no coefficient changes more than this.

    Returns:
        ``(degree + 1,)`` coefficients, lowest order first (``numpy.polynomial`` order).

    Raises:
        GeometryError: bad parameters, too few or non-finite samples.
    """
    if degree < 0:
        raise GeometryError(f"degree: expected >= 0, got {degree}")
    if not delta > 0:
        raise GeometryError(f"delta: expected > 0, got {delta}")
    xs, ys = np.asarray(x, dtype=np.float64).ravel(), np.asarray(y, dtype=np.float64).ravel()
    if xs.shape != ys.shape or not (np.isfinite(xs).all() and np.isfinite(ys).all()):
        raise GeometryError(f"x, y: expected finite arrays of one length, got {xs.shape} and {ys.shape}")
    if np.unique(xs).size <= degree:
        raise GeometryError(f"x: need at least {degree + 1} distinct values for degree {degree}, "
                            f"got {np.unique(xs).size}")
    # Scale x to [-1, 1] so the Vandermonde system stays well conditioned.
    centre, half = 0.5 * (xs.max() + xs.min()), max(0.5 * float(np.ptp(xs)), 1e-12)
    basis = np.polynomial.polynomial.polyvander((xs - centre) / half, degree)
    weights = np.ones_like(xs)
    coef = np.zeros(degree + 1)
    for _ in range(max_iterations):
        sw = np.sqrt(weights)
        new = np.linalg.lstsq(basis * sw[:, None], ys * sw, rcond=None)[0]
        residual = np.abs(ys - basis @ new)
        weights = np.where(residual <= delta, 1.0, delta / np.maximum(residual, 1e-300))
        done = bool(np.max(np.abs(new - coef)) < tolerance)
        coef = new
        if done:
            break
    # Back from the scaled variable: y = P((x - centre) / half).
    scaled = np.polynomial.Polynomial(coef, domain=[centre - half, centre + half], window=[-1, 1])
    out = np.zeros(degree + 1)
    converted = scaled.convert().coef  # numpy may trim trailing zero coefficients
    out[:converted.size] = converted
    return out


def _same_line(a: Line2D, b: Line2D, tolerance: float) -> bool:
    return abs(a.r - b.r) < tolerance and abs(a.theta - b.theta) < tolerance
