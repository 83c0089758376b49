"""Analytic robot motion shared by the sync and frame-source tests: constant velocity and yaw
rate from T0, for which linear-position + slerp-rotation interpolation is exact to rounding."""

from __future__ import annotations

import numpy as np

from agrivision.geometry.camera import PinholeCamera

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
VELOCITY = np.array([2.0, -0.5, 0.1])  # m/s
YAW_RATE = 0.5  # rad/s
CAMERA = PinholeCamera(100.0, 100.0, 15.5, 11.5, 32, 24)


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """``(..., 4)`` quaternions ``(x, y, z, w)`` of rotations about z by ``yaw``."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)],
                    axis=-1)


def truth(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and yaw at time ``t_s`` (s after T0)."""
    t = np.asarray(t_s, dtype=np.float64)
    return np.array([1.0, 2.0, 0.0]) + t[:, None] * VELOCITY, YAW_RATE * t
