"""Labels on the surveyed terrain (:mod:`agrivision.rowfollow.terrain`): the surface holds the
survey's heights and a known slope between rows, rays meet it where they should, a flat survey
gives the plane's labels, a 2-D survey falls back to the plane, and the neighbour-row fit."""

import numpy as np
import pytest

from agrivision.config import AgrivisionConfig
from agrivision.errors import GeometryError
from agrivision.geometry import SE3, LocalENU, Mount, PinholeCamera
from agrivision.io.rowmap import rowmap_from_arrays
from agrivision.rowfollow.fieldmodel import FieldModel, fit_local_row
from agrivision.rowfollow.labels import LabelProjector
from agrivision.rowfollow.terrain import SurveyedSurface, intersect_surface

ORIGIN = LocalENU(59.66, 10.78, 95.0)
SPACING = 1.25
CAM = PinholeCamera(612.605, 612.605, 324.919, 238.484, 640, 480).scaled(160, 120)
MOUNT = Mount.tilted(height=0.96, tilt_down=np.radians(22.15), lateral=-0.033)


def _rows(height_of_row=lambda i, x: 0.0 * x, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    xs = np.arange(-5.0, 30.0, 1.0)
    rows = {}
    for i in range(5):
        y = (i - 2) * SPACING + noise * rng.standard_normal(xs.size)
        rows[i] = np.stack([xs, y, height_of_row(i, xs)], 1)
    return rowmap_from_arrays(rows, 0.6, origin=ORIGIN, lane_spacing_m=SPACING)


def test_surface_reproduces_survey_heights_and_a_slope_between_rows():
    # Rows climbing 8 cm per row across the field and 1 % along it.
    rowmap = _rows(lambda i, x: 0.08 * i + 0.01 * x)
    surface = SurveyedSurface.from_rowmap(rowmap)
    assert surface is not None
    pts = np.concatenate([r.points for r in rowmap.rows])
    np.testing.assert_allclose(surface.height(pts[:, 0], pts[:, 1]), pts[:, 2], atol=1e-12)
    # Between rows (a lane centre) the height is the linear slope's: exact for a plane.
    x, y = np.array([3.3, 12.7]), np.array([-0.625, 0.625])
    expected = 0.08 * (y / SPACING + 2) + 0.01 * x
    np.testing.assert_allclose(surface.height(x, y), expected, atol=1e-12)
    gx, gy = surface.gradient(10.0, 0.3)
    assert gx == pytest.approx(0.01, abs=1e-9) and gy == pytest.approx(0.08 / SPACING, abs=1e-9)
    # Off the survey: its plane.
    assert surface.height(np.array([60.0]), np.array([0.0]))[0] == pytest.approx(0.08 * 2 + 0.6, abs=1e-9)


def test_rays_meet_a_bent_surface_at_its_height():
    # A ridge between rows: heights 0, 0.2, 0, 0.2, 0 (m).
    surface = SurveyedSurface.from_rowmap(_rows(lambda i, x: 0.2 * (i % 2) + 0.0 * x))
    assert surface is not None
    origin = np.array([2.0, -0.1, 1.5])
    rng = np.random.default_rng(0)
    d = np.column_stack([rng.uniform(0.3, 1.0, 500), rng.uniform(-0.6, 0.6, 500), -rng.uniform(0.3, 1.0, 500)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = intersect_surface(origin, d, surface)
    ok = np.isfinite(hits[:, 0])
    assert ok.mean() > 0.99
    np.testing.assert_allclose(hits[ok, 2], surface.height(hits[ok, 0], hits[ok, 1]), atol=1e-3)
    # On the ray: hit = origin + t d with t > 0.
    t = (hits[ok] - origin) @ np.array([0.0, 0.0, 1.0]) / d[ok, 2]
    np.testing.assert_allclose(origin + t[:, None] * d[ok], hits[ok], atol=1e-9)
    up = intersect_surface(origin, np.array([[1.0, 0.0, 0.1]]), surface)
    assert np.all(np.isnan(up))


def test_a_flat_survey_gives_the_plane_labels_and_a_2d_survey_no_surface():
    # Flat ground 0.3 m up: the surface labels equal the plane projection's (same geometry).
    rowmap = _rows(lambda i, x: 0.3 + 0.0 * x)
    assert SurveyedSurface.from_rowmap(rowmap) is None  # no height variation: the plane
    sloped = _rows(lambda i, x: 0.3 + 1e-9 * i + 0.0 * x)
    surface = SurveyedSurface.from_rowmap(sloped)
    assert surface is not None
    xy, yaw = np.array([4.0, 0.1]), np.radians(3.0)
    row = fit_local_row(sloped, xy, yaw, 6.0)
    offset, deviation = row.robot_pose(xy, yaw)
    projector = LabelProjector(CAM, MOUNT, FieldModel())
    on_plane = projector.project_per_pixel(offset, deviation)
    base = SE3.from_rpy((xy[0], xy[1], 0.3), yaw=yaw)
    on_surface = projector.project_on_surface(base, row, surface)
    assert np.mean(on_plane != on_surface) < 1e-3
    with pytest.raises(GeometryError, match="one line"):
        SurveyedSurface(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.1], [2.0, 0.0, 0.2]]))


def test_labelling_lays_the_model_on_the_survey_when_asked():
    from agrivision.rowfollow.labelling import LabelRunner

    rowmap = _rows(lambda i, x: 0.05 * np.sin(x / 3.0) + 0.0 * i)
    config = AgrivisionConfig()
    survey = config.field_model.model_copy(update={"ground": "survey"})
    config = config.model_copy(update={"field_model": survey})
    runner = LabelRunner(config, rowmap)
    assert runner.surface is not None
    plane = LabelRunner(AgrivisionConfig(), rowmap)
    assert plane.surface is None


def test_neighbour_rows_cut_the_survey_noise_of_the_local_fit():
    # 1.5 cm survey noise across the rows: the nearest row alone vs with 1 / 2 rows on each side.
    mae = {0: [], 1: [], 2: []}
    for seed in range(6):
        rowmap = _rows(noise=0.015, seed=seed)
        for k in mae:
            errors = []
            for x in np.arange(2.0, 26.0, 0.5):
                row = fit_local_row(rowmap, np.array([x, 0.05]), 0.0, 6.0, neighbour_rows=k)
                errors.append(abs(row.robot_pose(np.array([x, 0.05]), 0.0)[0] - 0.05))
            mae[k].append(float(np.mean(errors)))
    k0, k1, k2 = (np.array(mae[k]) for k in (0, 1, 2))
    # Seen over seeds 0-5: 0.53 / 0.28 / 0.17 cm on average (sqrt(3), sqrt(5) more points
    # predict 0.31 / 0.24); every seed improves.
    assert np.all(k1 < k0) and np.all(k2 < 0.6 * k0)
    assert k1.mean() < 0.7 * k0.mean() and k2.mean() < 0.45 * k0.mean() and k0.mean() < 0.008
