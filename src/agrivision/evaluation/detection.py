"""Crop-line detection rate (Halmetschlager et al., Table 1): a parameter of the row pattern
``x cos(theta) + y sin(theta) = r + k d`` counts as detected in a frame when it lies within the
tolerance of the truth."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: Detection tolerances: |d theta| < 2 deg, |d r| < 5 cm, |d d| < 10 % of the true spacing.
THETA_TOL_DEG, R_TOL_M, D_TOL_FRACTION = 2.0, 0.05, 0.10
PARAMETERS = ("r", "theta", "d", "all")


def line_hits(r: float, theta: float, d: float, r_true: float, theta_true: float, d_true: float, *,
              theta_tol_deg: float = THETA_TOL_DEG, r_tol_m: float = R_TOL_M,
              d_tol_fraction: float = D_TOL_FRACTION) -> dict[str, bool]:
    """Which parameters of one frame's estimate are within tolerance (NaN: not detected).

    ``theta`` is compared modulo pi (a line has no direction); ``all`` needs the three.
    """
    dtheta = abs(math.degrees((theta - theta_true + math.pi / 2) % math.pi - math.pi / 2))
    hit = {"theta": bool(np.isfinite(theta) and dtheta < theta_tol_deg),
           "r": bool(np.isfinite(r) and abs(r - r_true) < r_tol_m),
           "d": bool(np.isfinite(d) and abs(d - d_true) < d_tol_fraction * d_true)}
    hit["all"] = all(hit.values())
    return hit


def detection_rates(hits: Sequence[dict[str, bool]]) -> dict[str, float]:
    """Per parameter, the percentage of frames detected (NaN for no frames)."""
    if not hits:
        return {k: math.nan for k in PARAMETERS}
    return {k: 100.0 * float(np.mean([h[k] for h in hits])) for k in PARAMETERS}


__all__ = ["THETA_TOL_DEG", "R_TOL_M", "D_TOL_FRACTION", "line_hits", "detection_rates"]
