"""Cascaded particle filter (seed 4 Sec. 2.3) on synthetic binary ground grids of known r, theta, d.

Grids: rows ``x cos(theta) + y sin(theta) = r0 + k d`` on the default 300 x 300 ground grid
(1 cm cells), 8 cm wide, with 30 % of their cells dropped (gaps), 1 % weed cells everywhere and
optionally a missing row and a camera footprint (seen mask). Tolerances are the issue's brief:
theta within 1 deg, r of the nearest row within 2 cm, d within 5 %; measured errors on these
grids after 10 updates are below 0.7 deg, 1.3 cm and 0.6 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from agrivision.croplines.particle import (
    CascadedParticleFilter,
    ParticleFilterConfig,
    PatternEstimate,
    guidance_from_pattern,
    low_variance_resample,
    predict_lines,
    wrap_lines,
)
from agrivision.errors import GeometryError
from agrivision.geometry.grid import GroundGrid
from agrivision.geometry.lines import Line2D
from agrivision.geometry.transforms import SE3
from agrivision.rowfollow.guidance import guidance_from_line

GRID = GroundGrid(0.5, 3.5, -1.5, 1.5, 0.01)
CENTRES = GRID.cell_centres()
THETA_TOL = math.radians(1.0)
R_TOL_M = 0.02
D_REL_TOL = 0.05
ROW_HALF_WIDTH_M = 0.04
DROPOUT = 0.3
WEEDS = 0.01
CONVERGE_UPDATES = 10
CAMERA_FOV = math.radians(80.0)


def pattern_grid(
    r0: float, theta: float, d: float, rng: np.random.Generator, missing: tuple[int, ...] = (),
    footprint: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """``(plant, seen)`` grids of the rows ``r0 + k d`` (k in ``missing`` left out)."""
    rho = CENTRES @ np.array([math.cos(theta), math.sin(theta)]) - r0
    k = np.round(rho / d)
    plant = np.abs(rho - k * d) < ROW_HALF_WIDTH_M
    for m in missing:
        plant &= k != m
    plant &= rng.uniform(size=plant.shape) > DROPOUT
    plant |= rng.uniform(size=plant.shape) < WEEDS
    seen = np.ones_like(plant)
    if footprint:  # a camera's wedge: |y| <= x tan(fov / 2)
        seen = np.abs(CENTRES[..., 1]) <= CENTRES[..., 0] * math.tan(CAMERA_FOV / 2)
        plant &= seen
    return plant, seen


def nearest(r0: float, d: float) -> float:
    return r0 - math.floor(r0 / d + 0.5) * d


def assert_close(e: PatternEstimate, r0: float, theta: float, d: float) -> None:
    """Estimate within tolerance; r is compared modulo d (midway between two rows either is the
    nearest) and must be the nearest row, ``|r| <= d / 2``."""
    assert abs(e.theta - theta) < THETA_TOL, (math.degrees(e.theta - theta), e)
    assert abs(e.d - d) < D_REL_TOL * d, (e.d, d)
    assert abs(nearest(e.r - r0, d)) < R_TOL_M, (e.r, nearest(r0, d))
    assert abs(e.r) <= e.d / 2 + 1e-12


# -- eq. (3), wrapping, guidance conventions ---------------------------------------------------


def test_predict_lines_matches_a_rigid_motion() -> None:
    # Independent check: two points of each line moved into the new frame with SE3, the line
    # through them rebuilt with Line2D.
    rng = np.random.default_rng(0)
    for _ in range(50):
        line = Line2D(rng.uniform(-2, 2), rng.uniform(0, math.pi))
        dx, dy, dyaw = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.6, 0.6)
        pts = np.stack([line.point, line.point + 1.0 * line.direction])
        new_from_old = SE3.from_rpy((dx, dy, 0.0), yaw=dyaw).inverse()
        moved = new_from_old.apply(np.column_stack([pts, np.zeros(2)]))[:, :2]
        expected = Line2D.from_points(moved[0], moved[1])
        r, theta = predict_lines(line.r, line.theta, dx, dy, dyaw)
        assert float(theta) == pytest.approx(expected.theta, abs=1e-12)
        assert float(r) == pytest.approx(expected.r, abs=1e-12)


def test_predict_lines_signs() -> None:
    # A row 0.3 m to the left (theta = pi/2, r = 0.3): driving 0.1 m left brings it to 0.2 m;
    # turning the robot 0.1 rad counter-clockwise turns the row clockwise in the robot frame.
    r, theta = predict_lines(0.3, math.pi / 2, 0.0, 0.1, 0.0)
    assert (float(r), float(theta)) == pytest.approx((0.2, math.pi / 2))
    r, theta = predict_lines(0.3, math.pi / 2, 0.0, 0.0, 0.1)
    assert (float(r), float(theta)) == pytest.approx((0.3, math.pi / 2 - 0.1))
    r, theta = predict_lines(0.3, math.pi / 2, 1.0, 0.0, 0.0)  # driving along the row: no change
    assert (float(r), float(theta)) == pytest.approx((0.3, math.pi / 2))


def test_wrap_lines_flips_r() -> None:
    r, theta = wrap_lines(np.array([0.5, 0.5, 0.5]), np.array([-0.1, math.pi + 0.1, 2 * math.pi + 0.1]))
    np.testing.assert_allclose(theta, [math.pi - 0.1, 0.1, 0.1])
    np.testing.assert_allclose(r, [-0.5, -0.5, 0.5])


def test_guidance_from_pattern_follows_the_project_conventions() -> None:
    # Rows every 0.5 m, one at y = 0.3 and one at y = -0.2 (the nearest): the robot is left of
    # that row (offset +0.2). Heading: the rows appear turned clockwise, theta < pi/2, when the
    # robot is turned counter-clockwise: heading deviation > 0.
    r_near, heading, offset = guidance_from_pattern(0.3, math.pi / 2 - 0.05, 0.5)
    assert float(r_near) == pytest.approx(-0.2)
    assert float(offset) == pytest.approx(0.2)
    assert float(heading) == pytest.approx(0.05)
    expected = guidance_from_line(Line2D(-0.2, math.pi / 2 - 0.05))
    assert (float(heading), float(offset)) == pytest.approx(expected)
    r_single, _, _ = guidance_from_pattern(0.3, math.pi / 2, math.nan)
    assert float(r_single) == pytest.approx(0.3)


def test_low_variance_resampling_keeps_proportions() -> None:
    rng = np.random.default_rng(1)
    w = rng.uniform(0, 1, 1000) ** 3
    idx = low_variance_resample(w, rng=2)
    counts = np.bincount(idx, minlength=len(w))
    expected = len(w) * w / w.sum()
    assert np.all(np.abs(counts - expected) < 1.0 + 1e-9)  # systematic: floor or ceil of M w_n
    assert np.all(np.diff(idx) >= 0)
    np.testing.assert_array_equal(low_variance_resample([0.0, 1.0, 0.0], rng=0), [1, 1, 1])
    with pytest.raises(GeometryError):
        low_variance_resample([0.0, 0.0])
    with pytest.raises(GeometryError):
        low_variance_resample([1.0, -1.0, 2.0])


# -- the filter ---------------------------------------------------------------------------------

CASES = [
    # r0 (m), theta (rad), d (m), missing rows
    (0.12, math.pi / 2, 0.50, (1,)),
    (-0.20, math.pi / 2 + math.radians(4.0), 0.45, (-2,)),
    (0.30, math.pi / 2 + math.radians(10.0), 0.30, (2,)),
    (0.00, math.pi / 2 - math.radians(6.0), 0.90, ()),
]


@pytest.mark.parametrize(("r0", "theta", "d", "missing"), CASES)
def test_converges_on_a_static_pattern(r0: float, theta: float, d: float, missing: tuple[int, ...]) -> None:
    rng = np.random.default_rng(3)
    pf = CascadedParticleFilter(ParticleFilterConfig(seed=4), GRID)
    eps = pf.config.eps_max_m
    for n in range(CONVERGE_UPDATES + 5):
        e = pf.update(*pattern_grid(r0, theta, d, rng, missing))
        assert np.all(pf.spacing_particles > eps)
        if n >= CONVERGE_UPDATES - 1:  # converged by the 10th update and staying there
            assert_close(e, r0, theta, d)
            assert not e.coasted and e.support > 0.5
            assert e.heading_deviation_rad == pytest.approx(math.pi / 2 - e.theta)
            assert e.lateral_offset_m == pytest.approx(-e.r)
            assert 0 < e.r_std < 0.1 and 0 < e.theta_std < math.radians(5) and 0 < e.d_std < 0.1 * d


def test_tracks_a_pattern_moving_with_known_odometry() -> None:
    # World rows along x at y = 0.1 + 0.5 k (one missing); the robot drives a slalom at
    # 8 cm per frame; the grid is seen through a camera wedge. The truth in the robot frame is
    # computed with SE3, independently of predict_lines.
    rng = np.random.default_rng(5)
    pf = CascadedParticleFilter(ParticleFilterConfig(seed=6), GRID)
    world_row = Line2D(0.1, math.pi / 2)
    d = 0.5
    pose = SE3.identity()
    errors = []
    for n in range(40):
        yaw = 0.15 * math.sin(0.3 * n)
        x, y, _ = pose.translation
        new_pose = SE3.from_rpy((x + 0.08 * math.cos(yaw), y + 0.08 * math.sin(yaw) + 0.01, 0.0), yaw=yaw)
        step = pose.inverse() @ new_pose  # T_prev_curr
        odometry = (step.translation[0], step.translation[1], step.rpy[2]) if n else None
        pose = new_pose
        # the world row seen from the robot
        pts = np.stack([world_row.point, world_row.point + world_row.direction])
        local = pose.inverse().apply(np.column_stack([pts, np.zeros(2)]))[:, :2]
        row = Line2D.from_points(local[0], local[1])
        plant, seen = pattern_grid(row.r, row.theta, d, rng, missing=(2,), footprint=True)
        e = pf.update(plant, seen, odometry)
        assert np.all(pf.spacing_particles > pf.config.eps_max_m)
        if n >= CONVERGE_UPDATES:
            assert_close(e, row.r, row.theta, d)
            errors.append(abs(nearest(e.r - row.r, d)))
    assert np.mean(errors) < R_TOL_M / 2


def test_odometry_carries_the_estimate_over_a_jump() -> None:
    # After convergence the robot jumps 15 cm sideways and turns 6 deg in one frame: with the
    # odometry the first estimate after the jump is already right.
    rng = np.random.default_rng(7)
    r0, theta, d = 0.1, math.pi / 2, 0.5
    pf = CascadedParticleFilter(ParticleFilterConfig(seed=8), GRID)
    for _ in range(CONVERGE_UPDATES):
        pf.update(*pattern_grid(r0, theta, d, rng))
    dx, dy, dyaw = 0.1, 0.15, math.radians(6.0)
    r1, theta1 = (float(v) for v in predict_lines(r0, theta, dx, dy, dyaw))
    e = pf.update(*pattern_grid(r1, theta1, d, rng), odometry=(dx, dy, dyaw))
    assert_close(e, r1, theta1, d)


def test_survives_frames_without_plants() -> None:
    rng = np.random.default_rng(9)
    r0, theta, d = 0.12, math.pi / 2 + 0.02, 0.5
    pf = CascadedParticleFilter(ParticleFilterConfig(seed=10), GRID)
    empty = np.zeros(GRID.shape, dtype=bool)
    first = pf.update(empty)
    assert first.coasted and not first.valid and math.isnan(first.d)
    for _ in range(CONVERGE_UPDATES):
        before = pf.update(*pattern_grid(r0, theta, d, rng))
    assert_close(before, r0, theta, d)
    step = (0.1, 0.0, 0.0)
    r_moved, theta_moved = r0, theta
    for _ in range(5):  # bare soil: the estimate coasts on the odometry
        e = pf.update(empty, None, step)
        r_moved, theta_moved = (float(v) for v in predict_lines(r_moved, theta_moved, *step))
        assert e.coasted and e.valid and e.support == 0.0
        assert np.all(pf.spacing_particles > pf.config.eps_max_m)
        assert_close(e, r_moved, theta_moved, d)
    for _ in range(3):
        e = pf.update(*pattern_grid(r_moved, theta_moved, d, rng))
    assert not e.coasted
    assert_close(e, r_moved, theta_moved, d)


def test_keeps_d_above_eps_max() -> None:
    # Rows 15 cm apart with eps_max = 0.2 m: d cannot go there; the filter settles on 2 d.
    rng = np.random.default_rng(11)
    cfg = ParticleFilterConfig(seed=12, eps_max_m=0.2)
    pf = CascadedParticleFilter(cfg, GRID)
    for _ in range(15):
        e = pf.update(*pattern_grid(0.05, math.pi / 2, 0.15, rng))
        assert np.all(pf.spacing_particles > cfg.eps_max_m)
        assert not e.d <= cfg.eps_max_m  # NaN or above
    assert e.d == pytest.approx(0.30, rel=D_REL_TOL)


@pytest.mark.parametrize("factor", [0.5, 2.0])
def test_recovers_from_a_harmonic_spacing(factor: float) -> None:
    # The deprivation guard re-seeds around harmonics of d_hat: a filter 2 collapsed onto d/2 or
    # 2d finds d again within a few updates.
    rng = np.random.default_rng(13)
    r0, theta, d = 0.12, math.pi / 2, 0.5
    pf = CascadedParticleFilter(ParticleFilterConfig(seed=14), GRID)
    for _ in range(CONVERGE_UPDATES):
        pf.update(*pattern_grid(r0, theta, d, rng))
    pf.spacing_particles[:] = factor * d
    for _ in range(5):
        e = pf.update(*pattern_grid(r0, theta, d, rng))
    assert_close(e, r0, theta, d)


def test_same_seed_same_estimates() -> None:
    grids = [pattern_grid(0.1, math.pi / 2, 0.5, np.random.default_rng(n)) for n in range(3)]
    runs = []
    for seed in (0, 0, 1):
        pf = CascadedParticleFilter(ParticleFilterConfig(seed=seed), GRID)
        runs.append([pf.update(*g) for g in grids])
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]
    pf.reset()
    assert [pf.update(*g) for g in grids] == runs[2]


def test_other_grid_geometry() -> None:
    grid = GroundGrid(x_min=1.0, x_max=3.0, y_min=-1.0, y_max=1.0, cell_m=0.02)  # 100 x 100
    centres = grid.cell_centres()
    rng = np.random.default_rng(15)
    r0, theta, d = -0.1, math.pi / 2 + 0.05, 0.4
    pf = CascadedParticleFilter(ParticleFilterConfig(seed=16), grid)
    for _ in range(CONVERGE_UPDATES):
        rho = centres @ np.array([math.cos(theta), math.sin(theta)]) - r0
        on_row = np.abs(rho - np.round(rho / d) * d) < ROW_HALF_WIDTH_M
        plant = on_row & (rng.uniform(size=grid.shape) > DROPOUT)
        e = pf.update(plant)
    assert_close(e, r0, theta, d)


def test_bad_input() -> None:
    pf = CascadedParticleFilter(ParticleFilterConfig(), GRID)
    with pytest.raises(GeometryError, match="binary_grid"):
        pf.update(np.zeros((10, 10), dtype=bool))
    with pytest.raises(GeometryError, match="seen_mask"):
        pf.update(np.zeros(GRID.shape, dtype=bool), np.ones((3, 3), dtype=bool))
    with pytest.raises(GeometryError, match="odometry"):
        pf.update(np.zeros(GRID.shape, dtype=bool), None, (0.1, 0.2))
    with pytest.raises(ValidationError):
        ParticleFilterConfig(eps_max_m=0.5, d_max_m=0.4)
    with pytest.raises(ValidationError):
        ParticleFilterConfig(particles_line=0)


#: With each frame's RANSAC bundle as a proposal (method "pf": drawn from until d is locked, the
#: first frame weighed 1 + unlocked_extra_updates times) the filter is within the tolerances from
#: this update on (the paper's filter alone needs CONVERGE_UPDATES). Measured on these cases over
#: seeds 5-8: within tolerance from the 1st update in all 16 runs (worst theta error 0.80 deg).
PROPOSAL_CONVERGE_UPDATES = 1


@pytest.mark.parametrize(("r0", "theta", "d", "missing"), CASES)
def test_converges_from_the_first_update_with_proposals(r0: float, theta: float, d: float,
                                                       missing: tuple[int, ...]) -> None:
    rng = np.random.default_rng(5)
    pf = CascadedParticleFilter(ParticleFilterConfig(seed=6), GRID)
    for n in range(PROPOSAL_CONVERGE_UPDATES + 4):
        # A RANSAC bundle as it comes: a row of the pattern (any k), a little off.
        k = int(rng.integers(-1, 2))
        proposal = (r0 + k * d + rng.normal(0, 0.01), theta + rng.normal(0, math.radians(0.3)),
                    d * (1 + rng.normal(0, 0.01)))
        e = pf.update(*pattern_grid(r0, theta, d, rng, missing), proposal=proposal)
        if n >= PROPOSAL_CONVERGE_UPDATES - 1:
            assert_close(e, r0, theta, d)


def test_a_wrong_proposal_does_not_take_over() -> None:
    """After convergence, proposals at twice the spacing and a row-and-a-half off (a RANSAC
    bundle on the wrong harmonic) for several frames: the estimate stays on the true pattern."""
    rng = np.random.default_rng(7)
    r0, theta, d = 0.12, math.pi / 2, 0.5
    pf = CascadedParticleFilter(ParticleFilterConfig(seed=8), GRID)
    for _ in range(CONVERGE_UPDATES):
        pf.update(*pattern_grid(r0, theta, d, rng, (1,)))
    for _ in range(5):
        e = pf.update(*pattern_grid(r0, theta, d, rng, (1,)), proposal=(r0 + 0.75 * d, theta + 0.05, 2 * d))
        assert_close(e, r0, theta, d)


def test_proposal_fraction_zero_is_the_papers_filter() -> None:
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    a = CascadedParticleFilter(ParticleFilterConfig(seed=1, proposal_fraction=0.0), GRID)
    b = CascadedParticleFilter(ParticleFilterConfig(seed=1, proposal_fraction=0.0), GRID)
    for _ in range(3):
        ea = a.update(*pattern_grid(0.1, math.pi / 2, 0.5, rng_a))
        eb = b.update(*pattern_grid(0.1, math.pi / 2, 0.5, rng_b), proposal=(0.3, 1.5, 0.7))
        assert (ea.r, ea.theta, ea.d) == (eb.r, eb.theta, eb.d)


def test_spacing_prior_draws_and_holds_the_nominal_spacing() -> None:
    """With the row map's spacing as a prior, d starts within 4 sigma of it, and across a missing
    row next to the followed one the filter finds d (within 5 %) in CONVERGE_UPDATES."""
    prior, sigma = 0.5, 0.1
    cfg = ParticleFilterConfig(seed=3, spacing_prior_m=prior, spacing_prior_std_fraction=sigma)
    pf = CascadedParticleFilter(cfg, GRID)
    assert np.all(np.abs(pf.spacing_particles - prior) <= 4 * sigma * prior)
    rng = np.random.default_rng(4)
    r0, theta, d = 0.05, math.pi / 2 + 0.03, 0.47  # the field's spacing, 6 % off the nominal
    for _ in range(CONVERGE_UPDATES):
        e = pf.update(*pattern_grid(r0, theta, d, rng, missing=(1,)))
    assert_close(e, r0, theta, d)
    with pytest.raises(ValidationError):
        ParticleFilterConfig(spacing_prior_m=0.0)


def test_proposals_stop_once_the_pattern_is_locked() -> None:
    """RANSAC seeds the filter: once d is locked (and the ESS is healthy) a proposal changes
    nothing, so a filter given proposals on every frame equals one given them only while it
    would use them."""
    rng_a, rng_b = np.random.default_rng(11), np.random.default_rng(11)
    r0, theta, d = 0.1, math.pi / 2, 0.5
    proposal = (r0 + 0.01, theta, d)
    a = CascadedParticleFilter(ParticleFilterConfig(seed=2), GRID)
    b = CascadedParticleFilter(ParticleFilterConfig(seed=2), GRID)
    skipped = 0
    for _ in range(CONVERGE_UPDATES):
        wanted = not b.spacing_locked or b._line_ess < b.config.low_ess_ratio
        skipped += not wanted
        ea = a.update(*pattern_grid(r0, theta, d, rng_a), proposal=proposal)
        eb = b.update(*pattern_grid(r0, theta, d, rng_b), proposal=proposal if wanted else None)
        assert (ea.r, ea.theta, ea.d) == (eb.r, eb.theta, eb.d)
    assert skipped >= CONVERGE_UPDATES // 2  # it locked early: most frames went without a proposal
    assert_close(ea, r0, theta, d)
