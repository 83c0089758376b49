"""Steering law for following a crop row from camera guidance (closed loop, issue 5).

The input is the per-frame guidance of :mod:`agrivision.rowfollow.guidance`:

* heading deviation ``psi`` (rad): robot yaw minus row direction, > 0 when the robot is
  turned counter-clockwise (to the left) from the row;
* lateral offset ``e`` (m): signed distance of the base origin from the row centre line,
  > 0 when the robot is *left* of it.

Law (Stanley's heading + cross-track term, turned into a yaw rate for a skid-steer /
differential-drive robot such as Thorvald, which has no steering angle):

.. code-block:: text

    delta = -psi - atan(k_e * e / (v + v_soft))                 (Stanley "steering angle")
    omega = clip(k_psi * delta, -omega_max, +omega_max)          (yaw rate, rad/s, > 0 CCW)

Signs: the unicycle kinematics relative to a straight row are ``de/dt = v sin(psi)`` (turned
left, the robot drifts left) and ``dpsi/dt = omega`` (yaw rate > 0 turns CCW). A robot left
of the row (``e > 0``) must turn right (``omega < 0``): ``-atan(k_e e / ...) < 0``. A robot
turned left (``psi > 0``) must turn right: ``-psi < 0``. The same holds mirrored on the
other side, so the law steers back towards the row from either side. Linearised about the
row, ``psi'' + k_psi psi' + k_psi k_e v / (v + v_soft) psi = 0``: with the defaults
(``k_psi = 1.5 /s``, ``k_e = 0.5 /s``, ``v_soft = 0.1 m/s``, ``v = 0.5 m/s``) the natural
frequency is 0.79 rad/s and the damping ratio 0.95 — a 0.2 m offset decays to under 1 cm in
about 3 m of travel without overshooting the row by more than a few millimetres.

Why ``omega = k_psi delta`` and not the bicycle conversion ``omega = v tan(delta) / L``: a
skid-steer robot commands its yaw rate directly; the bicycle form would tie the heading
gain to a wheelbase the robot does not steer with (with Thorvald's 1.5 m it is
``v / L = 0.33 /s``, too slow to damp the cross-track loop at 0.5 m/s).

Lost guidance (``ok=False`` or a NaN input): :func:`steer` *holds* the last command by
default (``on_lost="hold"``), as a row follower coasting through a plant gap would;
``on_lost="straight"`` returns 0 (drive straight on). :class:`SteeringController` keeps
the last command and, after ``max_hold_frames`` lost frames in a row, goes straight.
"""

from __future__ import annotations

import math

from agrivision.config import ControlConfig
from agrivision.rowfollow.guidance import GuidanceEstimate

__all__ = ["ControlConfig", "SteeringController", "stanley_angle", "steer"]


def stanley_angle(heading_deviation_rad: float, lateral_offset_m: float,
                  config: ControlConfig | None = None) -> float:
    """Stanley steering angle ``delta = -psi - atan(k_e e / (v + v_soft))`` (rad, > 0 = turn
    left / CCW); signs in the module docstring."""
    cfg = config or ControlConfig()
    return -heading_deviation_rad - math.atan(
        cfg.cross_track_gain_per_s * lateral_offset_m / (cfg.speed_mps + cfg.softening_speed_mps))


def _clip(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def steer(guidance: GuidanceEstimate | tuple[float, float], config: ControlConfig | None = None,
          last_yaw_rate: float = 0.0) -> float:
    """Yaw-rate command (rad/s, > 0 counter-clockwise) from one guidance estimate.

    Args:
        guidance: a :class:`GuidanceEstimate`, or ``(heading_deviation_rad, lateral_offset_m)``.
        config: gains and limits.
        last_yaw_rate: the previous command, returned (clipped) when the estimate is unusable
            and ``config.on_lost == "hold"``.

    Returns:
        ``clip(k_psi * delta, +-max_yaw_rate)``; for an estimate with ``ok=False`` or a NaN
        input: ``last_yaw_rate`` (``"hold"``) or 0 (``"straight"``).
    """
    cfg = config or ControlConfig()
    if isinstance(guidance, GuidanceEstimate):
        ok = guidance.ok
        psi, e = guidance.heading_deviation_rad, guidance.lateral_offset_m
    else:
        psi, e = (float(v) for v in guidance)
        ok = True
    if not ok or not (math.isfinite(psi) and math.isfinite(e)):
        held = last_yaw_rate if cfg.on_lost == "hold" and math.isfinite(last_yaw_rate) else 0.0
        return _clip(held, cfg.max_yaw_rate_rad_s)
    return _clip(cfg.heading_gain_per_s * stanley_angle(psi, e, cfg), cfg.max_yaw_rate_rad_s)


class SteeringController:
    """:func:`steer` with memory: holds the last command through at most
    ``config.max_hold_frames`` unusable frames in a row, then drives straight (``omega = 0``)
    until guidance returns. With ``on_lost="straight"`` it goes straight at once.

    Attributes:
        last_yaw_rate: the latest command (rad/s).
        lost_frames: unusable frames in a row so far.
    """

    def __init__(self, config: ControlConfig | None = None) -> None:
        self.config = config or ControlConfig()
        self.last_yaw_rate = 0.0
        self.lost_frames = 0

    def __call__(self, guidance: GuidanceEstimate | tuple[float, float]) -> float:
        """Yaw-rate command (rad/s) for this frame."""
        usable = not isinstance(guidance, GuidanceEstimate) or guidance.ok
        if usable:
            psi, e = ((guidance.heading_deviation_rad, guidance.lateral_offset_m)
                      if isinstance(guidance, GuidanceEstimate) else guidance)
            usable = math.isfinite(psi) and math.isfinite(e)
        if usable:
            self.lost_frames = 0
            self.last_yaw_rate = steer(guidance, self.config)
        else:
            self.lost_frames += 1
            hold = self.config.on_lost == "hold" and self.lost_frames <= self.config.max_hold_frames
            self.last_yaw_rate = steer(GuidanceEstimate.failed("lost"), self.config,
                                       self.last_yaw_rate if hold else 0.0)
        return self.last_yaw_rate

    def reset(self) -> None:
        """Forget the last command."""
        self.last_yaw_rate = 0.0
        self.lost_frames = 0
