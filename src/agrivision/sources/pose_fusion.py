"""Fused label poses: RTK fixes, dual-antenna heading and wheel odometry through a Kalman filter
(forward, for online use) and a Rauch-Tung-Striebel smoother (offline, for labelling a
recorded drive). Ours: Bakken et al. 2021 project the labels with the raw RTK pose.

Two linear filters run in turn, both on filterpy's :class:`~filterpy.kalman.KalmanFilter` and
its ``rts_smoother``:

1. **heading** ``[yaw, yaw rate]``, constant turn rate driven by white angular acceleration
   (``yaw_accel_sigma``): the dual-antenna heading measures the yaw, the odometry's heading
   change between two fixes the yaw rate;
2. **position** ``[e, n, u, v_e, v_n, v_u]`` (ENU, m), constant velocity driven by white
   acceleration (``accel_sigma``): the fixes measure the position, the odometry's forward and
   sideways motion between two fixes, turned into ENU by the fused heading, the horizontal
   velocity.

Wheel odometry drifts but its motion over 0.1 s is good to millimetres, so the smoother can
average the fixes of several seconds without bending the track. A fix or heading whose
innovation lies beyond ``outlier_gate`` (squared Mahalanobis distance; 16.3 is chi-square 3
dof at 99.9 %) is rejected (an RTK float fix, a jump) and listed. A gap between fixes longer
than ``max_gap_s`` ends a segment: each segment is filtered and smoothed alone, never bridged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from agrivision.config import GnssConfig
from agrivision.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FusionNoise:
    """Process and measurement noise of the fusion (1-sigma, SI units).

    Attributes:
        horizontal_sigma_m, vertical_sigma_m: GNSS fix noise per axis.
        heading_sigma_rad: dual-antenna heading noise.
        accel_sigma: white acceleration of the constant-velocity position model (m/s^2).
        yaw_accel_sigma: white angular acceleration of the heading model (rad/s^2).
        odometry_speed_sigma: odometry velocity noise over one fix interval (m/s).
        odometry_yaw_rate_sigma: odometry yaw-rate noise over one fix interval (rad/s).
        outlier_gate: squared Mahalanobis distance beyond which a measurement is rejected.
        max_gap_s: longest gap between fixes one segment may span (s).
        smooth: True: RTS smoother (offline); False: the forward filter alone (online).
    """

    horizontal_sigma_m: float = 0.015
    vertical_sigma_m: float = 0.03
    heading_sigma_rad: float = float(np.radians(0.3))
    accel_sigma: float = 0.5
    yaw_accel_sigma: float = 0.5
    odometry_speed_sigma: float = 0.01
    odometry_yaw_rate_sigma: float = float(np.radians(1.0))
    outlier_gate: float = 16.3
    max_gap_s: float = 0.5
    smooth: bool = True

    @classmethod
    def from_config(cls, gnss: GnssConfig, max_gap_s: float) -> FusionNoise | None:
        """The noise model of a GNSS configuration (None when its ``fusion`` is 'none')."""
        if gnss.fusion == "none":
            return None
        return cls(horizontal_sigma_m=gnss.horizontal_sigma_m, vertical_sigma_m=gnss.vertical_sigma_m,
                   heading_sigma_rad=float(np.radians(gnss.heading_sigma_deg)),
                   accel_sigma=gnss.fusion_accel_sigma, yaw_accel_sigma=gnss.fusion_yaw_accel_sigma,
                   odometry_speed_sigma=gnss.odometry_speed_sigma,
                   odometry_yaw_rate_sigma=float(np.radians(gnss.odometry_yaw_rate_sigma_deg)),
                   outlier_gate=gnss.outlier_gate, max_gap_s=max_gap_s, smooth=gnss.fusion == "rts")

    def __post_init__(self) -> None:
        for name in ("horizontal_sigma_m", "vertical_sigma_m", "heading_sigma_rad", "accel_sigma",
                     "yaw_accel_sigma", "odometry_speed_sigma", "odometry_yaw_rate_sigma",
                     "outlier_gate", "max_gap_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"GNSS fusion {name}: expected a finite value > 0, got {value}")


@dataclass(frozen=True)
class FusedTrack:
    """The fused track at the fix times.

    Attributes:
        positions: ``(N, 3)`` ENU positions of what the fixes measure (the antenna), m.
        yaw: ``(N,)`` heading (rad, unwrapped).
        rejected: ``(index, reason)`` of the fixes / headings left out as outliers.
        segments: ``(start, stop)`` index ranges filtered alone (split at gaps).
    """

    positions: FloatArray
    yaw: FloatArray
    rejected: list[tuple[int, str]]
    segments: list[tuple[int, int]]


def segments_of(times_s: FloatArray, max_gap_s: float) -> list[tuple[int, int]]:
    """``(start, stop)`` ranges of ``times_s`` with no step longer than ``max_gap_s``."""
    cuts = np.flatnonzero(np.diff(times_s) > max_gap_s) + 1
    bounds = [0, *cuts.tolist(), len(times_s)]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def _white_acceleration(dt: float, sigma: float, axes: int) -> tuple[FloatArray, FloatArray]:
    """Transition and process noise of ``axes`` constant-velocity axes, state order
    ``[p_1..p_axes, v_1..v_axes]``."""
    eye = np.eye(axes)
    F = np.block([[eye, dt * eye], [np.zeros((axes, axes)), eye]])
    q = sigma**2
    Q = np.block([[q * dt**4 / 4 * eye, q * dt**3 / 2 * eye], [q * dt**3 / 2 * eye, q * dt**2 * eye]])
    return F, Q


def _run(times: FloatArray, first_state: FloatArray, first_cov: FloatArray, sigma: float, axes: int,
         measurements: list[list[tuple[FloatArray, FloatArray, FloatArray, str]]], gate: float,
         smooth: bool) -> tuple[FloatArray, list[tuple[int, str]]]:
    """One segment through a constant-velocity filter: ``measurements[k]`` lists ``(z, H, R,
    name)`` applied at step k. Returns the states ``(K, 2 axes)`` and the rejected ones."""
    kf = KalmanFilter(dim_x=2 * axes, dim_z=1)
    kf.x, kf.P = first_state.copy(), first_cov.copy()
    xs, ps, fs, qs, rejected = [], [], [], [], []
    for k, t in enumerate(times):
        F, Q = _white_acceleration(float(t - times[k - 1]) if k else 0.0, sigma, axes)
        if k:
            kf.predict(F=F, Q=Q)
        for z, H, R, name in measurements[k]:
            innovation = z - H @ kf.x
            S = H @ kf.P @ H.T + R
            distance = float(innovation @ np.linalg.solve(S, innovation))
            if distance > gate:
                rejected.append((k, f"{name} outlier: innovation {np.sqrt(distance):.1f} sigma"))
                continue
            kf.update(z, R=R, H=H)
        xs.append(kf.x.copy())
        ps.append(kf.P.copy())
        fs.append(F)
        qs.append(Q)
    states = np.array(xs)
    if smooth and len(times) > 1:
        states, *_ = kf.rts_smoother(states, np.array(ps), np.array(fs), np.array(qs))
    return states, rejected


def fuse_gnss(times_s: FloatArray, positions: FloatArray, yaw: FloatArray, noise: FusionNoise,
              odometry_step: FloatArray | None = None) -> FusedTrack:
    """Fuse fixes, headings and odometry (see the module docstring).

    Args:
        times_s: ``(N,)`` increasing fix times (s).
        positions: ``(N, 3)`` ENU fix positions (m).
        yaw: ``(N,)`` unwrapped dual-antenna heading at the fix times (rad).
        noise: the filter's noise and limits.
        odometry_step: ``(N, 3)`` wheel-odometry motion from fix k-1 to fix k in the base frame
            at k-1: forward, left (m) and yaw change (rad); row 0 and NaN rows are not used.

    Raises:
        ConfigError: arrays of mismatched length, non-finite values or times not increasing.
    """
    t = np.asarray(times_s, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    y = np.asarray(yaw, dtype=np.float64)
    if p.shape != (len(t), 3) or y.shape != (len(t),):
        raise ConfigError(f"GNSS fusion: expected {len(t)} positions (N, 3) and headings, "
                          f"got {p.shape} and {y.shape}")
    if odometry_step is not None and np.shape(odometry_step) != (len(t), 3):
        raise ConfigError(f"GNSS fusion: expected odometry steps of shape ({len(t)}, 3), "
                          f"got {np.shape(odometry_step)}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(y))):
        raise ConfigError("GNSS fusion: fixes and headings must be finite")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise ConfigError("GNSS fusion: fix times must increase")
    odo = None if odometry_step is None else np.asarray(odometry_step, dtype=np.float64)
    fused_p, fused_yaw = np.empty_like(p), np.empty_like(y)
    rejected: list[tuple[int, str]] = []
    segments = segments_of(t, noise.max_gap_s)
    for a, b in segments:
        ts = t[a:b]
        dts = np.diff(ts, prepend=ts[0])
        steps = odo[a:b] if odo is not None else np.full((b - a, 3), np.nan)
        usable = np.isfinite(steps).all(axis=1) & (np.arange(b - a) > 0)

        # 1. Heading: yaw from the antennas, yaw rate from the odometry.
        h_meas: list[list[tuple[FloatArray, FloatArray, FloatArray, str]]] = []
        for k in range(b - a):
            m = [(y[a + k: a + k + 1], np.array([[1.0, 0.0]]), np.array([[noise.heading_sigma_rad**2]]),
                  "heading")]
            if usable[k]:
                m.append((np.array([steps[k, 2] / dts[k]]), np.array([[0.0, 1.0]]),
                          np.array([[noise.odometry_yaw_rate_sigma**2]]), "odometry yaw rate"))
            h_meas.append(m)
        heading, bad = _run(ts, np.array([y[a], 0.0]), np.diag([noise.heading_sigma_rad**2, 1.0]),
                            noise.yaw_accel_sigma, 1, h_meas, noise.outlier_gate, noise.smooth)
        rejected += [(a + k, why) for k, why in bad]
        fused_yaw[a:b] = heading[:, 0]

        # 2. Position: fixes, and the odometry's motion turned into ENU by the fused heading
        # at the middle of each interval.
        p_meas: list[list[tuple[FloatArray, FloatArray, FloatArray, str]]] = []
        fix_H = np.hstack([np.eye(3), np.zeros((3, 3))])
        fix_R = np.diag([noise.horizontal_sigma_m**2] * 2 + [noise.vertical_sigma_m**2])
        vel_H = np.hstack([np.zeros((2, 3)), np.eye(3)[:2]])
        vel_R = np.eye(2) * noise.odometry_speed_sigma**2
        for k in range(b - a):
            m = [(p[a + k], fix_H, fix_R, "GNSS fix")]
            if usable[k]:
                mid = 0.5 * (heading[k - 1, 0] + heading[k, 0])
                c, s = np.cos(mid), np.sin(mid)
                forward, left = steps[k, 0], steps[k, 1]
                m.append((np.array([c * forward - s * left, s * forward + c * left]) / dts[k], vel_H, vel_R,
                          "odometry velocity"))
            p_meas.append(m)
        first = np.concatenate([p[a], np.zeros(3)])
        cov = np.diag([noise.horizontal_sigma_m**2] * 2 + [noise.vertical_sigma_m**2] + [1.0] * 3)
        states, bad = _run(ts, first, cov, noise.accel_sigma, 3, p_meas, noise.outlier_gate, noise.smooth)
        rejected += [(a + k, why) for k, why in bad]
        fused_p[a:b] = states[:, :3]
    return FusedTrack(fused_p, fused_yaw, sorted(rejected), segments)
