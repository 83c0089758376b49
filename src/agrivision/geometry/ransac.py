"""One RANSAC core: sample minimal sets, score every hypothesis at once, refine on the inliers.

Lines (:func:`agrivision.geometry.lines.fit_line_ransac`, two points) and planes
(:func:`agrivision.geometry.planes.fit_plane_ransac`, three points) are the same loop with a
different model; only the model is written per shape:

* ``hypotheses(samples)``: ``(K, s, D)`` minimal samples -> ``(K, P)`` model parameters and a
  ``(K,)`` mask of non-degenerate samples;
* ``distances(params, points)``: ``(K, P)`` models and ``(N, D)`` points -> ``(N, K)``
  absolute point-to-model distances;
* ``refit(points)``: ``(M, D)`` inliers -> ``(P,)`` least-squares model.

All hypotheses are scored in one matrix product (vectorised over ``K``), which is what makes a
few hundred hypotheses cheap in numpy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agrivision.errors import GeometryError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

Hypotheses = Callable[[FloatArray], tuple[FloatArray, BoolArray]]
Distances = Callable[[FloatArray, FloatArray], FloatArray]
Refit = Callable[[FloatArray], FloatArray]


@dataclass(frozen=True)
class RansacResult:
    """The refined model and its support.

    Attributes:
        params: ``(P,)`` model parameters after refinement.
        support: ``(N,)`` the points the model was last fitted to (the hypothesis' inliers when
            no refinement ran).
        inliers: ``(N,)`` points within the threshold of the refined model.
        hypothesis_inliers: inliers of the best minimal-sample hypothesis (on the scored subset).
    """

    params: FloatArray
    support: BoolArray
    inliers: BoolArray
    hypothesis_inliers: int


def ransac(points: FloatArray, sample_size: int, hypotheses: Hypotheses, distances: Distances,
           refit: Refit, threshold: float, iterations: int,
           rng: np.random.Generator | int | None = 0, *, max_points: int | None = None,
           refinements: int = 1, min_refit_points: int | None = None,
           keep_support: bool = False, sample_indices: NDArray[np.integer] | None = None) -> RansacResult:
    """Fit a model to ``(N, D)`` finite points by RANSAC.

    Args:
        points: ``(N, D)`` finite points, N >= ``sample_size``.
        sample_size: points per minimal sample (2 for a line, 3 for a plane).
        hypotheses, distances, refit: the model (module docstring).
        threshold: inlier distance (point units), > 0; inliers have distance <= threshold.
        iterations: number of minimal samples, >= 1.
        rng: generator or seed (same seed, same model).
        max_points: score hypotheses on a random subset of at most this many points (the
            refinement always uses all points); None: all points.
        refinements: rounds of (refit to the current support, take the refit's inliers as the
            new support); refining stops when the support has fewer than ``min_refit_points``.
        min_refit_points: default ``sample_size``.
        keep_support: also stop when a refit would hold fewer points than its support (the
            model is then the last refit, fitted to that support).
        sample_indices: ``(K, s)`` minimal samples drawn by the caller (indices into the scored
            points); None draws ``iterations`` uniform samples from ``rng``.

    Returns:
        A :class:`RansacResult`.

    Raises:
        GeometryError: bad parameters, too few points, or only degenerate samples.
    """
    if not threshold > 0 or iterations < 1 or sample_size < 1:
        raise GeometryError(f"RANSAC: expected threshold > 0, iterations >= 1 and sample_size >= 1, "
                            f"got {threshold}, {iterations}, {sample_size}")
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or len(p) < sample_size:
        raise GeometryError(f"RANSAC: expected (N, D) points with N >= {sample_size}, got {p.shape}")
    gen = np.random.default_rng(rng)
    subset = p
    if max_points is not None and len(p) > max_points:
        subset = p[gen.choice(len(p), max_points, replace=False)]
    if sample_indices is None:
        sample_indices = gen.integers(0, len(subset), size=(iterations, sample_size))
    samples = subset[np.asarray(sample_indices)]  # (K, s, D)
    params, ok = hypotheses(samples)
    if not np.any(ok):
        raise GeometryError("RANSAC: every sample was degenerate (coincident or collinear points)")
    params = params[ok]
    with np.errstate(invalid="ignore"):
        counts = (distances(params, subset) <= threshold).sum(axis=0)
    best = int(np.argmax(counts))
    model = params[best]
    minimum = sample_size if min_refit_points is None else min_refit_points
    support = fitted = distances(model[None], p)[:, 0] <= threshold
    for _ in range(refinements):
        if np.count_nonzero(support) < minimum:
            break
        model, fitted = refit(p[support]), support
        refined = distances(model[None], p)[:, 0] <= threshold
        if keep_support and np.count_nonzero(refined) < np.count_nonzero(support):
            break
        support = refined
    return RansacResult(model, fitted, distances(model[None], p)[:, 0] <= threshold, int(counts[best]))


__all__ = ["RansacResult", "ransac"]
