"""Trajectory accuracy: absolute trajectory error and relative pose error (Sturm et al. 2012).

The TUM RGB-D benchmark's two measures of a SLAM / odometry estimate against reference poses:

* **ATE** (absolute trajectory error): the RMSE of the position differences after the
  estimate is rigidly aligned to the reference by least squares (Horn 1987 / Umeyama 1991;
  with a scale for monocular estimates). An estimate's own world frame is arbitrary (here: its
  first camera), so it is aligned first.
* **RPE** (relative pose error): the RMSE of the error of the motion over ``delta`` frames,
  ``(Q_i^-1 Q_{i+d})^-1 (P_i^-1 P_{i+d})``, split into translation (m) and rotation (deg);
  it measures drift per step and needs no alignment.

Positions are ``(N, 3)`` arrays in metres; poses are :class:`~agrivision.geometry.SE3`
camera-to-world (``T_world_camera``), frame ``k`` of the estimate paired with frame ``k`` of
the reference.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import GeometryError
from agrivision.geometry.transforms import SE3

FloatArray = NDArray[np.float64]


class Alignment(NamedTuple):
    """A similarity transform ``reference ~ scale * rotation @ estimate + translation``.

    Attributes:
        rotation: ``(3, 3)`` rotation.
        translation: ``(3,)`` translation (m).
        scale: scale factor (1.0 unless aligned with scale).
    """

    rotation: FloatArray
    translation: FloatArray
    scale: float

    def apply(self, points: ArrayLike) -> FloatArray:
        """``(N, 3)`` points mapped by the alignment."""
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation


def _positions(name: str, value: ArrayLike) -> FloatArray:
    p = np.asarray(value, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise GeometryError(f"{name}: expected an (N, 3) array of positions with N >= 1, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise GeometryError(f"{name}: expected finite positions")
    return p


def _pair(estimate: ArrayLike, reference: ArrayLike) -> tuple[FloatArray, FloatArray]:
    e, r = _positions("estimate", estimate), _positions("reference", reference)
    if len(e) != len(r):
        raise GeometryError(f"estimate / reference: expected the same number of positions, "
                            f"got {len(e)} and {len(r)}")
    return e, r


def align_trajectories(estimate: ArrayLike, reference: ArrayLike, with_scale: bool = False) -> Alignment:
    """The least-squares rigid (or similarity) transform taking ``estimate`` onto ``reference``.

    Umeyama's closed form (the SVD of the cross-covariance, with the reflection guard), which
    minimises ``sum_k |reference_k - (s R estimate_k + t)|^2``.

    Args:
        estimate: ``(N, 3)`` estimated positions (m).
        reference: ``(N, 3)`` reference positions (m), paired by index.
        with_scale: also fit the scale ``s`` (monocular estimates); otherwise ``s = 1``.

    Returns:
        The :class:`Alignment` (rotation, translation, scale). With fewer than three
        non-collinear positions the rotation is not unique; one of the minimisers is returned.

    Raises:
        GeometryError: shapes other than ``(N, 3)``, different N, or non-finite values.
    """
    e, r = _pair(estimate, reference)
    mu_e, mu_r = e.mean(axis=0), r.mean(axis=0)
    de, dr = e - mu_e, r - mu_r
    covariance = dr.T @ de / len(e)
    u, d, vt = np.linalg.svd(covariance)
    # Flip the last axis when the best orthogonal matrix is a reflection (Umeyama eq. 39).
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[2, 2] = -1.0
    rotation = u @ s @ vt
    variance = float((de**2).sum() / len(e))
    scale = float(np.trace(np.diag(d) @ s) / variance) if with_scale and variance > 0 else 1.0
    return Alignment(rotation, mu_r - scale * rotation @ mu_e, scale)


def ate_rmse(estimate_positions: ArrayLike, reference_positions: ArrayLike, align: bool = True,
             with_scale: bool = False) -> float:
    """Absolute trajectory error: RMSE (m) of the position differences.

    Args:
        estimate_positions, reference_positions: ``(N, 3)`` positions (m) paired by index.
        align: first align the estimate to the reference (:func:`align_trajectories`); False
            compares them as given (both in one world frame).
        with_scale: align with a scale as well (only with ``align``).
    """
    e, r = _pair(estimate_positions, reference_positions)
    if align:
        e = align_trajectories(e, r, with_scale).apply(e)
    return float(np.sqrt(np.mean(np.sum((e - r) ** 2, axis=1))))


def _rotation_deg(rotation: FloatArray) -> float:
    cos = (np.trace(rotation) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def relative_pose_error(estimate: Sequence[SE3], reference: Sequence[SE3],
                        delta: int = 1) -> tuple[float, float]:
    """Relative pose error over ``delta`` frames: translation RMSE (m) and rotation RMSE (deg).

    Args:
        estimate, reference: camera-to-world poses paired by index (N each).
        delta: frame step of the compared motions (>= 1, < N).

    Returns:
        ``(translation_rmse_m, rotation_rmse_deg)`` over the ``N - delta`` motions.

    Raises:
        GeometryError: different lengths or a ``delta`` that leaves no motion.
    """
    if len(estimate) != len(reference):
        raise GeometryError(f"estimate / reference: expected the same number of poses, "
                            f"got {len(estimate)} and {len(reference)}")
    if not (isinstance(delta, int | np.integer) and 1 <= delta < len(estimate)):
        raise GeometryError(f"delta: expected an integer in 1..{len(estimate) - 1} (N = {len(estimate)}), "
                            f"got {delta}")
    translation, rotation = [], []
    for i in range(len(estimate) - delta):
        est = estimate[i].inverse() @ estimate[i + delta]
        ref = reference[i].inverse() @ reference[i + delta]
        error = ref.inverse() @ est
        translation.append(float(np.linalg.norm(error.translation)))
        rotation.append(_rotation_deg(error.rotation))
    return (float(np.sqrt(np.mean(np.square(translation)))), float(np.sqrt(np.mean(np.square(rotation)))))


def path_length(positions: ArrayLike) -> float:
    """Length (m) of the polyline through ``(N, 3)`` positions (0 for one position)."""
    p = _positions("positions", positions)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


__all__ = ["Alignment", "align_trajectories", "ate_rmse", "path_length", "relative_pose_error"]
