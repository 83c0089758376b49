"""Planes in 3-D: the RANSAC ground plane of a depth image, heights above it, its frame.

Shared by crop lines (Halmetschlager et al.: NIR x height above the ground plane) and row
following (Bakken et al. 2021: base attitude from the depth camera's ground plane). The RANSAC
loop is :func:`agrivision.geometry.ransac.ransac`, the same one that fits lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import GeometryError
from agrivision.geometry.ransac import ransac
from agrivision.geometry.transforms import SE3

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]
BoolArray = NDArray[np.bool_]

#: A plane needs at least this many valid 3-D points (three span it; more make it robust).
MIN_PLANE_POINTS = 10
#: Least-squares refinements of the RANSAC plane (re-select inliers, re-fit) after the search.
PLANE_REFINEMENTS = 2
#: Cross products shorter than this (m^2) come from degenerate (collinear) samples.
DEGENERATE_AREA = 1e-12
#: When the forward axis is (nearly) parallel to the plane normal its projection is too short;
#: the image "up" direction (optical -y) is used instead.
MIN_FORWARD_PROJECTION = 1e-6
OPTICAL_FORWARD = (0.0, 0.0, 1.0)
OPTICAL_UP = (0.0, -1.0, 0.0)


@dataclass(frozen=True)
class Plane:
    """A plane ``normal . p = offset`` in the frame of the points it was fitted to.

    Attributes:
        normal: ``(3,)`` unit normal, pointing to the side of the viewpoint ("up").
        offset: ``(m)`` signed distance of the plane from the origin along ``normal``; for a
            plane fitted in the optical frame ``-offset`` is the camera's height above it.
        inlier_ratio: share of the valid points within the RANSAC threshold of the final plane.
    """

    normal: FloatArray
    offset: float
    inlier_ratio: float = 1.0

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        norm = float(np.linalg.norm(n)) if n.shape == (3,) else 0.0
        if n.shape != (3,) or not math.isfinite(norm) or norm < DEGENERATE_AREA:
            raise GeometryError(f"plane normal: expected a finite non-zero (3,) vector, got {self.normal}")
        if not math.isfinite(float(self.offset)):
            raise GeometryError(f"plane offset: expected a finite number, got {self.offset}")
        object.__setattr__(self, "normal", n / norm)
        object.__setattr__(self, "offset", float(self.offset) / norm)

    def signed_distance(self, points: ArrayLike) -> FloatArray:
        """``(...)`` signed distances (m) of ``(..., 3)`` points, > 0 on the normal's side."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.normal - self.offset


def _plane_hypotheses(samples: FloatArray) -> tuple[FloatArray, BoolArray]:
    """``(K, 3, 3)`` point triples -> ``(K, 4)`` planes ``(n, offset)`` and non-collinear triples."""
    normals = np.cross(samples[:, 1] - samples[:, 0], samples[:, 2] - samples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    ok = length > DEGENERATE_AREA
    normals = normals / np.where(ok, length, 1.0)[:, None]
    return np.column_stack([normals, np.einsum("kj,kj->k", normals, samples[:, 0])]), ok


def _plane_distances(params: FloatArray, points: FloatArray) -> FloatArray:
    return np.abs(points @ params[:, :3].T - params[:, 3])


def _plane_refit(points: FloatArray) -> FloatArray:
    """Total-least-squares plane through ``(N, 3)`` points as ``(n, offset)``.

    The normal is the eigenvector of the smallest eigenvalue of the 3 x 3 covariance (the
    last right-singular vector of the centred points, without an N x 3 SVD).
    """
    centroid = points.mean(axis=0)
    covariance = (points.T @ points) / len(points) - np.outer(centroid, centroid)
    _, vectors = np.linalg.eigh(covariance)
    normal = vectors[:, 0]
    return np.array([*normal, normal @ centroid])


def estimate_ground_plane(
    points: ArrayLike,
    rng: np.random.Generator | int | None = 0,
    threshold_m: float = 0.02,
    iterations: int = 200,
    max_points: int = 5000,
    min_inlier_ratio: float = 0.2,
    viewpoint: ArrayLike = (0.0, 0.0, 0.0),
) -> Plane:
    """RANSAC ground plane (Halmetschlager et al. Sec. 2.1, after Weiss and Biber) from a point cloud.

    All ``iterations`` hypotheses (planes through 3 random points) are scored at once on a
    random subset of at most ``max_points`` points (inliers: ``|distance| <= threshold_m``);
    the best is refined :data:`PLANE_REFINEMENTS` times by a total-least-squares fit to its
    inliers among all points. The normal is oriented towards ``viewpoint`` (the camera, at
    the origin of the optical frame), so heights above the ground are positive.

    Args:
        points: ``(N, 3)`` or ``(H, W, 3)`` points (m); rows with NaN / inf are ignored.
        rng: generator or seed of the sampling (same seed, same plane).
        threshold_m: inlier distance (m), > 0.
        iterations: number of hypotheses, >= 1.
        max_points: points used to score hypotheses (the refinement uses all).
        min_inlier_ratio: fewer inliers than this share of the valid points: no ground plane.
        viewpoint: ``(3,)`` point on the "up" side of the plane.

    Returns:
        The :class:`Plane` (in the frame of ``points``).

    Raises:
        GeometryError: fewer than :data:`MIN_PLANE_POINTS` valid points, only degenerate
            samples, or no plane with ``min_inlier_ratio`` of the points.
    """
    if not threshold_m > 0 or iterations < 1 or max_points < 3:
        raise GeometryError(f"ground plane: expected threshold_m > 0, iterations >= 1 and "
                            f"max_points >= 3, got {threshold_m}, {iterations}, {max_points}")
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] != 3:
        raise GeometryError(f"points: expected shape (N, 3) or (H, W, 3), got {p.shape}")
    flat = p.reshape(-1, 3)
    finite = flat[np.isfinite(flat).all(axis=1)]  # NaN / inf in any coordinate: no return
    if len(finite) < MIN_PLANE_POINTS:
        raise GeometryError(f"ground plane: expected at least {MIN_PLANE_POINTS} valid 3-D points "
                            f"(depth returns), got {len(finite)}")
    try:
        result = ransac(finite, 3, _plane_hypotheses, _plane_distances, _plane_refit, threshold_m,
                        iterations, rng, max_points=max_points, refinements=PLANE_REFINEMENTS,
                        min_refit_points=MIN_PLANE_POINTS)
    except GeometryError as err:
        raise GeometryError(f"ground plane: {err}") from err
    normal, offset = result.params[:3], float(result.params[3])
    ratio = float(np.count_nonzero(result.inliers)) / len(finite)
    if ratio < min_inlier_ratio:
        raise GeometryError(f"ground plane: best plane holds {ratio:.1%} of the depth points, expected "
                            f">= {min_inlier_ratio:.0%} (min_inlier_ratio); is the ground visible?")
    if float(np.asarray(viewpoint, dtype=np.float64) @ normal) - offset < 0:
        normal, offset = -normal, -offset
    return Plane(normal, offset, ratio)


def refit_plane(points: ArrayLike, like: Plane, inlier_ratio: float | None = None) -> Plane:
    """The total-least-squares plane through ``(N, 3)`` points, its normal on the side of
    ``like``'s (used to track a plane from frame to frame).

    Args:
        points: ``(N, 3)`` finite points (N >= 3), e.g. the inliers of ``like``.
        like: the plane whose "up" side the result keeps.
        inlier_ratio: stored on the result (default ``like``'s).

    Raises:
        GeometryError: fewer than 3 points, or collinear ones.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < 3:
        raise GeometryError(f"plane refit: expected at least 3 points, got {len(p)}")
    params = _plane_refit(p)
    normal, offset = params[:3], float(params[3])
    if float(normal @ like.normal) < 0:
        normal, offset = -normal, -offset
    return Plane(normal, offset, like.inlier_ratio if inlier_ratio is None else inlier_ratio)


def height_above_plane(points: ArrayLike, plane: Plane) -> Float32Array:
    """Height (m) of each point above ``plane`` (> 0 on the camera's side).

    Args:
        points: ``(H, W, 3)`` (or ``(..., 3)``) points in the plane's frame, NaN where none.

    Returns:
        ``(H, W)`` float32 heights, NaN where the point is NaN (no depth).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] != 3:
        raise GeometryError(f"points: expected shape (..., 3), got {p.shape}")
    return plane.signed_distance(p).astype(np.float32)


def plane_frame(plane: Plane, forward: ArrayLike = OPTICAL_FORWARD) -> SE3:
    """``T_ground_optical``: the ground frame of an optical-frame plane.

    Origin: the foot of the camera (optical origin) on the plane; z: the plane normal (up,
    towards the camera); x: ``forward`` (default the optical axis) projected onto the plane;
    y = z x x (left). When ``forward`` is (nearly) parallel to the normal (a camera looking
    straight down) the image "up" direction (optical -y) is projected instead.

    Returns:
        The :class:`SE3` mapping optical-frame points into the plane frame; ground points get
        z = their height above the plane.
    """
    z = plane.normal
    x = None
    for candidate in (forward, OPTICAL_UP):
        f = np.asarray(candidate, dtype=np.float64).reshape(3)
        proj = f - (f @ z) * z
        if np.linalg.norm(proj) > MIN_FORWARD_PROJECTION:
            x = proj / np.linalg.norm(proj)
            break
    if x is None:
        raise GeometryError("plane frame: forward axis and optical -y are both parallel to the normal")
    y = np.cross(z, x)
    rotation = np.stack([x, y, z])  # rows: ground axes in optical coordinates
    foot = plane.offset * z
    return SE3(rotation, -rotation @ foot)
