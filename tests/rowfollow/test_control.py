"""Tests of the row-following steering law (agrivision.rowfollow.control)."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from agrivision.rowfollow.control import ControlConfig, SteeringController, stanley_angle, steer
from agrivision.rowfollow.guidance import GuidanceEstimate


def _estimate(psi: float, e: float) -> GuidanceEstimate:
    return GuidanceEstimate(psi, e, True, 50, 1.0, 0.01, "ok")


@pytest.mark.parametrize("offset", [0.05, 0.2, 1.0])
def test_offset_steers_back_from_both_sides(offset: float) -> None:
    # Left of the row (e > 0): turn right (omega < 0); right of it: turn left.
    assert steer((0.0, offset)) < 0
    assert steer((0.0, -offset)) > 0
    assert steer((0.0, offset)) == pytest.approx(-steer((0.0, -offset)))


@pytest.mark.parametrize("heading", [0.01, 0.1, 0.5])
def test_heading_steers_back_from_both_sides(heading: float) -> None:
    # Turned CCW (psi > 0): turn CW (omega < 0), and the mirror case.
    assert steer((heading, 0.0)) < 0
    assert steer((-heading, 0.0)) > 0


def test_estimate_and_tuple_agree_and_zero_on_the_row() -> None:
    assert steer(_estimate(0.03, -0.04)) == steer((0.03, -0.04))
    assert steer((0.0, 0.0)) == 0.0


def test_linear_law_values() -> None:
    cfg = ControlConfig()
    psi, e = 0.02, 0.03
    delta = -psi - math.atan(cfg.cross_track_gain_per_s * e / (cfg.speed_mps + cfg.softening_speed_mps))
    assert stanley_angle(psi, e, cfg) == pytest.approx(delta)
    assert steer((psi, e), cfg) == pytest.approx(cfg.heading_gain_per_s * delta)


def test_saturation() -> None:
    cfg = ControlConfig(max_yaw_rate_rad_s=0.3)
    assert steer((0.0, 5.0), cfg) == pytest.approx(-0.3)
    assert steer((-1.0, -5.0), cfg) == pytest.approx(0.3)
    assert abs(steer((0.01, 0.0), cfg)) < 0.3


def test_not_ok_hold_or_straight() -> None:
    lost = GuidanceEstimate.failed("no crop pixels")
    assert steer(lost, ControlConfig(), last_yaw_rate=0.12) == pytest.approx(0.12)
    assert steer(lost, ControlConfig(max_yaw_rate_rad_s=0.1), last_yaw_rate=0.5) == pytest.approx(0.1)
    assert steer(lost, ControlConfig(on_lost="straight"), last_yaw_rate=0.12) == 0.0
    assert steer((math.nan, 0.1), ControlConfig(), last_yaw_rate=-0.05) == pytest.approx(-0.05)


def test_controller_holds_then_goes_straight() -> None:
    ctl = SteeringController(ControlConfig(max_hold_frames=2))
    first = ctl(_estimate(0.0, 0.1))
    lost = GuidanceEstimate.failed("lost")
    assert ctl(lost) == first and ctl(lost) == first
    assert ctl(lost) == 0.0 and ctl.lost_frames == 3
    assert ctl(_estimate(0.0, -0.1)) > 0 and ctl.lost_frames == 0
    straight = SteeringController(ControlConfig(on_lost="straight"))
    straight(_estimate(0.0, 0.1))
    assert straight(lost) == 0.0


def test_config_rejects_unknown_and_bad_values() -> None:
    with pytest.raises(ValidationError):
        ControlConfig(gain=1.0)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        ControlConfig(max_yaw_rate_rad_s=0.0)


def _simulate(e0: float, psi0: float, distance_m: float, cfg: ControlConfig,
              dt: float = 1 / 6) -> list[float]:
    """Unicycle along a straight row (x axis), perfect measurements at the camera rate."""
    y, yaw, out = e0, psi0, []
    for _ in range(int(distance_m / (cfg.speed_mps * dt))):
        omega = steer((yaw, y), cfg)
        # exact arc over dt
        if abs(omega) < 1e-12:
            y += cfg.speed_mps * dt * math.sin(yaw)
        else:
            y -= cfg.speed_mps / omega * (math.cos(yaw + omega * dt) - math.cos(yaw))
        yaw += omega * dt
        out.append(y)
    return out


@pytest.mark.parametrize("e0", [0.2, -0.2])
@pytest.mark.parametrize("psi0_deg", [0.0, 5.0, -5.0])
def test_kinematic_convergence_from_both_sides(e0: float, psi0_deg: float) -> None:
    cfg = ControlConfig()
    path = _simulate(e0, math.radians(psi0_deg), 6.0, cfg)
    steps_per_m = int(1 / (cfg.speed_mps / 6))
    # Within 1 cm after 4 m, within 1 mm after 6 m; overshoot below 1.5 cm (damping 0.95).
    assert max(abs(e) for e in path[4 * steps_per_m:]) < 0.01
    assert abs(path[-1]) < 1e-3
    assert max(-math.copysign(1, e0) * e for e in path) < 0.015
