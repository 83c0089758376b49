"""Normal-form lines and robust fitters: known values, noise, outliers, bad input."""

import numpy as np
import pytest

from agrivision.errors import GeometryError
from agrivision.geometry import (
    Line2D,
    fit_line_huber,
    fit_line_lstsq,
    fit_line_ransac,
    fit_line_theil_sen,
    fit_polynomial_huber,
)


def test_normal_form_canonical():
    # theta is kept in [0, pi): the same line written with theta + pi flips the sign of r.
    a = Line2D(2.0, np.pi + 0.3)
    assert a.theta == pytest.approx(0.3) and a.r == pytest.approx(-2.0)
    vertical = Line2D.from_points([3.0, -1.0], [3.0, 5.0])  # x = 3
    assert vertical.theta == pytest.approx(0.0, abs=1e-12) and vertical.r == pytest.approx(3.0)
    np.testing.assert_allclose(vertical.signed_distance([[4.0, 0.0], [1.0, 7.0]]), [1.0, -2.0])
    horizontal = Line2D.from_points([0.0, 2.0], [1.0, 2.0])
    assert horizontal.theta == pytest.approx(np.pi / 2) and horizontal.r == pytest.approx(2.0)
    assert horizontal.y_at(10.0) == pytest.approx(2.0)
    assert vertical.x_at(-4.0) == pytest.approx(3.0)


def _noisy_line(rng, n=200, noise=0.01, outliers=0):
    t = rng.uniform(-5, 5, n)
    truth = Line2D.from_point_direction([1.0, 0.5], [np.cos(1.2), np.sin(1.2)])
    pts = truth.point + t[:, None] * truth.direction + rng.normal(0, noise, (n, 1)) * truth.normal
    if outliers:
        pts[:outliers] = rng.uniform(-5, 5, (outliers, 2))
    return truth, pts


@pytest.mark.parametrize("fitter", [fit_line_lstsq, fit_line_huber, fit_line_theil_sen])
def test_fitters_recover_a_noisy_line(fitter):
    truth, pts = _noisy_line(np.random.default_rng(3))
    line = fitter(pts)
    assert abs(line.theta - truth.theta) < 0.005
    assert abs(line.r - truth.r) < 0.005


@pytest.mark.parametrize("fitter", [
    lambda p: fit_line_huber(p, delta=0.02),
    fit_line_theil_sen,
    lambda p: fit_line_ransac(p, threshold=0.03, rng=1)[0],
])
def test_robust_fitters_ignore_outliers(fitter):
    truth, pts = _noisy_line(np.random.default_rng(4), outliers=40)  # 20 % outliers
    line = fitter(pts)
    assert abs(line.theta - truth.theta) < 0.01
    assert abs(line.r - truth.r) < 0.02
    # Plain least squares is pulled away by the same outliers (the test can fail).
    plain = fit_line_lstsq(pts)
    assert abs(plain.theta - truth.theta) + abs(plain.r - truth.r) > 0.05


def test_ransac_inliers_and_determinism():
    truth, pts = _noisy_line(np.random.default_rng(5), outliers=50)
    line_a, inl_a = fit_line_ransac(pts, 0.03, rng=7)
    line_b, inl_b = fit_line_ransac(pts, 0.03, rng=7)
    assert line_a == line_b and np.array_equal(inl_a, inl_b)
    assert inl_a[50:].mean() > 0.98 and inl_a[:50].mean() < 0.1


def test_ransac_scored_on_a_subset_finds_the_same_line():
    """Hypotheses scored on 60 of the points (max_points): the same line within the fit's noise,
    inliers and min_inliers counted on all points."""
    truth, pts = _noisy_line(np.random.default_rng(5), outliers=50)
    full, _ = fit_line_ransac(pts, 0.03, rng=7)
    sub, inliers = fit_line_ransac(pts, 0.03, rng=7, max_points=60)
    assert abs(sub.theta - full.theta) < 0.005 and abs(sub.r - full.r) < 0.005
    assert inliers.shape == (len(pts),) and inliers[50:].mean() > 0.98
    with pytest.raises(GeometryError, match="inliers"):
        fit_line_ransac(pts, 0.03, rng=7, min_inliers=len(pts), max_points=60)
    with pytest.raises(GeometryError, match="max_points"):
        fit_line_ransac(pts, 0.03, max_points=1)


def test_bad_input():
    with pytest.raises(GeometryError, match=r"\(N, 2\)"):
        fit_line_lstsq(np.zeros((5, 3)))
    with pytest.raises(GeometryError, match="at least 2"):
        fit_line_lstsq(np.zeros((1, 2)))
    with pytest.raises(GeometryError, match="coincide"):
        fit_line_lstsq(np.ones((4, 2)))
    with pytest.raises(GeometryError, match="finite"):
        fit_line_lstsq([[0, 0], [np.nan, 1]])
    with pytest.raises(GeometryError, match="threshold"):
        fit_line_ransac(np.random.default_rng(0).normal(size=(10, 2)), threshold=-1)


def test_fit_polynomial_huber_known_values_and_outliers():
    x = np.linspace(1.0, 5.0, 200)
    coef = np.array([0.1, -0.02, 0.0055])
    y = coef[0] + coef[1] * x + coef[2] * x**2
    np.testing.assert_allclose(fit_polynomial_huber(x, y, 2, delta=0.03), coef, atol=1e-9)
    noisy = y + np.random.default_rng(0).normal(0.0, 0.005, x.size)
    noisy[::20] += 0.5  # 5 % gross outliers
    robust = fit_polynomial_huber(x, noisy, 2, delta=0.01)
    plain = np.polynomial.polynomial.polyfit(x, noisy, 2)
    assert abs(robust[0] - coef[0]) < 0.01 < abs(plain[0] - coef[0])
    assert fit_polynomial_huber(x, np.full_like(x, 2.0), 3).tolist() == pytest.approx([2.0, 0, 0, 0], abs=1e-9)


def test_fit_polynomial_huber_bad_input():
    with pytest.raises(GeometryError, match="degree"):
        fit_polynomial_huber([0, 1], [0, 1], -1)
    with pytest.raises(GeometryError, match="distinct"):
        fit_polynomial_huber([1, 1, 1], [0, 1, 2], 2)
    with pytest.raises(GeometryError, match="finite"):
        fit_polynomial_huber([0, 1, np.nan], [0, 1, 2], 1)
    with pytest.raises(GeometryError, match="delta"):
        fit_polynomial_huber([0, 1], [0, 1], 1, delta=0.0)
