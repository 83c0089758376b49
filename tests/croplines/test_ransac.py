"""RANSAC crop-line detection (seed 4 Sec. 2.2) on synthetic row patterns of known r, theta, d.

Points are drawn on lines ``x cos(theta) + y sin(theta) = r0 + k d`` over the default ground
grid's forward range with lateral noise, gaps, weeds (uniform clutter) and a missing row.
Tolerances are the issue's brief: theta within 1 deg, r within 2 cm, d within 5 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from agrivision.croplines.ransac import (
    LineBundle,
    RansacConfig,
    RansacLine,
    RowPattern,
    cluster_parallel,
    detect_rows_ransac,
    estimate_spacing,
    find_lines,
    merge_similar,
    pattern_from_bundle,
)
from agrivision.errors import GeometryError
from agrivision.geometry.grid import GroundGrid
from agrivision.geometry.lines import Line2D
from agrivision.rowfollow.guidance import guidance_from_line

GRID = GroundGrid(0.5, 3.5, -1.5, 1.5, 0.01)  # x 0.5 .. 3.5 m, y -1.5 .. 1.5 m, 1 cm cells
THETA_TOL = math.radians(1.0)
R_TOL_M = 0.02
D_REL_TOL = 0.05
NOISE_M = 0.01  # lateral noise of skeleton points (1 sigma)


def pattern_points(
    r0: float,
    theta: float,
    d: float,
    rng: np.random.Generator,
    points_per_row: int = 300,
    ks: range = range(-3, 4),
    missing: tuple[int, ...] = (),
    gap_fraction: float = 0.0,
    weeds: int = 0,
    noise_m: float = NOISE_M,
) -> np.ndarray:
    """``(N, 2)`` points on the rows ``r0 + k d`` inside the grid, with gaps and weeds.

    Gaps: the points of a row between ``x_a`` and ``x_a + gap_fraction * length`` (random
    ``x_a`` per row) are removed.
    """
    n = np.array([math.cos(theta), math.sin(theta)])
    along = np.array([-math.sin(theta), math.cos(theta)])
    length = GRID.x_max - GRID.x_min
    chunks = []
    for k in ks:
        if k in missing:
            continue
        s = rng.uniform(0.0, 1.0, points_per_row)
        if gap_fraction > 0:
            start = rng.uniform(0.0, 1.0 - gap_fraction)
            s = s[(s < start) | (s > start + gap_fraction)]
        # x runs over the grid; the point on the line at that x plus normal noise
        x = GRID.x_min + s * length
        base = (r0 + k * d) * n
        t = (x - base[0]) / along[0]
        pts = base + t[:, None] * along + rng.normal(0.0, noise_m, len(x))[:, None] * n
        chunks.append(pts)
    if weeds:
        chunks.append(np.stack([rng.uniform(GRID.x_min, GRID.x_max, weeds),
                                rng.uniform(GRID.y_min, GRID.y_max, weeds)], 1))
    p = np.concatenate(chunks)
    inside = (p[:, 0] >= GRID.x_min) & (p[:, 0] < GRID.x_max) & (p[:, 1] >= GRID.y_min) & (p[:, 1] < GRID.y_max)
    return rng.permutation(p[inside])


def nearest_offset(r0: float, d: float) -> float:
    """The pattern offset ``r0 + k d`` of smallest magnitude."""
    return r0 - round(r0 / d) * d


def assert_pattern(found: RowPattern | None, r: float, theta: float, d: float) -> None:
    assert found is not None
    assert abs(found.theta - theta) < THETA_TOL, (found.theta, theta)
    assert abs(found.r - r) < R_TOL_M, (found.r, r)
    assert abs(found.d - d) < D_REL_TOL * d, (found.d, d)


CASES = [
    # r0, theta (rad), d (m)
    (0.12, math.pi / 2, 0.50),
    (-0.20, math.pi / 2 + math.radians(4.0), 0.45),
    (0.05, math.pi / 2 - math.radians(8.0), 0.75),
]


@pytest.mark.parametrize(("r0", "theta", "d"), CASES)
def test_recovers_clean_pattern(r0: float, theta: float, d: float) -> None:
    rng = np.random.default_rng(1)
    pts = pattern_points(r0, theta, d, rng)
    assert_pattern(detect_rows_ransac(pts, RansacConfig(), rng=2), nearest_offset(r0, d), theta, d)


@pytest.mark.parametrize(("r0", "theta", "d"), CASES)
def test_recovers_pattern_with_gaps_weeds_and_a_missing_row(r0: float, theta: float, d: float) -> None:
    rng = np.random.default_rng(3)
    pts = pattern_points(r0, theta, d, rng, points_per_row=450, missing=(2,), gap_fraction=0.3, weeds=400)
    assert 1000 < len(pts) < 2600  # about the size of a skeleton of a 300 x 300 grid
    found = detect_rows_ransac(pts, RansacConfig(), rng=4)
    assert_pattern(found, nearest_offset(r0, d), theta, d)
    assert found is not None and found.n_lines >= 3


def test_missing_nearest_row_reports_nearest_detected_row() -> None:
    rng = np.random.default_rng(5)
    pts = pattern_points(0.1, math.pi / 2, 0.5, rng, missing=(0,))
    found = detect_rows_ransac(pts, RansacConfig(), rng=6)
    assert found is not None
    assert abs(found.r - (-0.4)) < R_TOL_M  # 0.1 is missing; 0.6 and -0.4 remain, -0.4 nearer
    assert abs(found.d - 0.5) < D_REL_TOL * 0.5  # the 1.0 m difference counts as 2 periods


def test_single_row_has_nan_spacing() -> None:
    rng = np.random.default_rng(7)
    pts = pattern_points(0.3, math.pi / 2, 0.5, rng, ks=range(0, 1))
    found = detect_rows_ransac(pts, RansacConfig(), rng=8)
    assert found is not None and found.n_lines == 1 and math.isnan(found.d)
    assert abs(found.r - 0.3) < R_TOL_M


def test_no_rows_found_on_clutter_or_few_points() -> None:
    rng = np.random.default_rng(9)
    clutter = np.stack([rng.uniform(0.5, 3.5, 300), rng.uniform(-1.5, 1.5, 300)], 1)
    assert detect_rows_ransac(clutter, RansacConfig(min_inliers=40), rng=0) is None
    assert detect_rows_ransac(np.zeros((0, 2)), RansacConfig()) is None
    assert detect_rows_ransac(clutter[:5], RansacConfig()) is None


def test_skeleton_cells_of_a_grid() -> None:
    # Cell centres of rasterised rows (what the thinning stage hands over): quantised to 1 cm.
    r0, theta, d = -0.07, math.pi / 2 + math.radians(2.0), 0.6
    centres = GRID.cell_centres().reshape(-1, 2)
    dist = centres @ np.array([math.cos(theta), math.sin(theta)]) - r0
    on_row = np.abs(dist - np.round(dist / d) * d) < GRID.cell_m / 2
    pts = centres[on_row]
    found = detect_rows_ransac(pts, RansacConfig(), rng=0)
    assert_pattern(found, nearest_offset(r0, d), theta, d)


def test_same_seed_same_result() -> None:
    rng = np.random.default_rng(11)
    pts = pattern_points(0.12, math.pi / 2, 0.5, rng, weeds=300)
    assert detect_rows_ransac(pts, rng=5) == detect_rows_ransac(pts, rng=5)


def test_find_lines_removes_inliers_and_stops() -> None:
    rng = np.random.default_rng(13)
    pts = pattern_points(0.0, math.pi / 2, 0.5, rng, ks=range(-1, 2), noise_m=0.002)
    lines = find_lines(pts, threshold_m=0.01, iterations=100, min_inliers=50, max_lines=10, rng=0)
    assert len(lines) == 3  # three rows; no fourth line with 50 inliers
    assert sum(line.n_inliers for line in lines) == len(pts)
    np.testing.assert_allclose(sorted(line.r for line in lines), [-0.5, 0.0, 0.5], atol=0.005)
    assert len(find_lines(pts, 0.01, 100, 50, max_lines=2, rng=0)) == 2


def test_cluster_parallel_separates_orientations() -> None:
    lines = [RansacLine(Line2D(0.0, math.pi / 2), 100),
             RansacLine(Line2D(0.5, math.pi / 2 + 0.01), 90),
             RansacLine(Line2D(1.0, math.pi / 4), 120),  # a diagonal line
             RansacLine(Line2D(-0.5, math.pi / 2 - 0.01), 80)]
    bundles = cluster_parallel(lines, math.radians(3.0))
    assert [len(b.lines) for b in bundles] == [3, 1]
    assert bundles[0].n_inliers == 270
    assert bundles[0].theta == pytest.approx(math.pi / 2 + (0.9 - 0.8) / 270, abs=1e-12)
    assert [len(b.lines) for b in cluster_parallel(lines, math.radians(3.0), max_offset_m=0.6)] == [3, 1]
    assert [len(b.lines) for b in cluster_parallel(lines, math.radians(3.0), max_offset_m=0.4)] == [1] * 4


def test_cluster_parallel_across_the_theta_wrap() -> None:
    # theta = 0.01 and theta = pi - 0.01 are 0.02 rad apart; the offsets flip sign with it.
    lines = [RansacLine(Line2D(1.0, 0.01), 50), RansacLine(Line2D(-2.0, math.pi - 0.01), 50)]
    (bundle,) = cluster_parallel(lines, math.radians(3.0))
    offsets = bundle.offsets()
    assert offsets[0] == pytest.approx(1.0, abs=1e-3) and offsets[1] == pytest.approx(2.0, abs=1e-3)


def test_merge_similar_reduces_close_lines() -> None:
    theta = math.pi / 2
    lines = (RansacLine(Line2D(0.00, theta), 100), RansacLine(Line2D(0.04, theta), 300),
             RansacLine(Line2D(0.50, theta), 200))
    merged = merge_similar(LineBundle(lines, theta), r_tol_m=0.05)
    assert [line.n_inliers for line in merged.lines] == [400, 200]
    np.testing.assert_allclose(merged.offsets(), [0.03, 0.50], atol=1e-12)
    assert len(merge_similar(LineBundle(lines, theta), r_tol_m=0.01).lines) == 3
    with pytest.raises(GeometryError):
        merge_similar(LineBundle(lines, theta), r_tol_m=0.0)


def test_estimate_spacing_rule() -> None:
    assert estimate_spacing([0.0, 0.5, 1.0, 2.0]) == pytest.approx(0.5)  # a missing row
    assert estimate_spacing([0.0, 0.5, 1.5]) == pytest.approx(0.5)
    assert estimate_spacing([0.0, 0.49, 1.0, 1.52]) == pytest.approx(0.51)
    assert math.isnan(estimate_spacing([0.3]))


def test_weak_lines_dropped_before_spacing() -> None:
    theta = math.pi / 2
    lines = (RansacLine(Line2D(0.0, theta), 300), RansacLine(Line2D(0.5, theta), 280),
             RansacLine(Line2D(0.2, theta), 25), RansacLine(Line2D(1.0, theta), 260))
    assert pattern_from_bundle(LineBundle(lines, theta), 0.05, 0.25).d == pytest.approx(0.5)
    assert pattern_from_bundle(LineBundle(lines, theta), 0.05, 0.0).d < 0.4  # the weed line


def test_pattern_guidance_follows_the_guidance_conventions() -> None:
    pattern = RowPattern(r=0.1, theta=math.pi / 2 - 0.05, d=0.5, n_lines=3, inliers=10)
    heading, offset = guidance_from_line(Line2D(0.1, math.pi / 2 - 0.05))
    assert pattern.heading_deviation_rad == pytest.approx(heading) == pytest.approx(0.05)
    assert pattern.lateral_offset_m == pytest.approx(offset) == pytest.approx(-0.1)  # row to the left


def test_bad_input() -> None:
    with pytest.raises(GeometryError, match="shape"):
        detect_rows_ransac(np.zeros((10, 3)))
    with pytest.raises(GeometryError, match="finite"):
        detect_rows_ransac(np.full((30, 2), np.nan))
    with pytest.raises(ValidationError):
        RansacConfig(threshold_m=0.0)
