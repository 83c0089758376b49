"""Virtual field model: strips, classification, local row fit and robot pose relative to it."""

import numpy as np
import pytest

from agrivision.classes import BACKGROUND, CROP, LANE
from agrivision.errors import GeometryError
from agrivision.geometry import LocalENU
from agrivision.io.rowmap import rowmap_from_arrays
from agrivision.rowfollow.fieldmodel import FieldModel, fit_local_row

ORIGIN = LocalENU(59.66, 10.78, 95.0)


def test_strip_edges_are_seed1s():
    # SOURCE.md of autolabel: edges at y = -1.55, -0.95, -0.30, 0.30, 0.95, 1.55 m.
    edges = sorted({round(e, 6) for _, lo, hi in FieldModel().strips() for e in (lo, hi)})
    assert edges == [-1.55, -0.95, -0.3, 0.3, 0.95, 1.55]


def test_classify_known_points():
    m = FieldModel()
    along = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 6.0, -0.1, 1.0])
    across = np.array([0.0, 0.5, -1.25, 1.6, -0.62, 0.0, 0.0, np.nan])
    assert m.classify(along, across).tolist() == [CROP, LANE, CROP, BACKGROUND, LANE,
                                                  BACKGROUND, BACKGROUND, BACKGROUND]


def _rows(bend=0.0, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    xs = np.arange(0.0, 30.0, 1.0)
    rows = {}
    for i in range(5):
        y = (i - 2) * 1.25 + bend * (xs / 30.0) ** 2
        rows[i] = np.stack([xs, y + rng.normal(0, noise, xs.size), np.zeros(xs.size)], 1)
    return rowmap_from_arrays(rows, 0.6, origin=ORIGIN, lane_spacing_m=1.25)


def test_local_fit_and_robot_pose_signs():
    rowmap = _rows()
    # Robot 0.2 m left (+y) of row 2, heading rotated 5 deg CCW from the row (+x).
    local = fit_local_row(rowmap, [10.0, 0.2], np.radians(5.0))
    assert local.row_id == 2
    offset, deviation = local.robot_pose([10.0, 0.2], np.radians(5.0))
    assert offset == pytest.approx(0.2, abs=1e-9)
    assert deviation == pytest.approx(np.radians(5.0), abs=1e-9)
    # Driving the other way: the row direction flips, left becomes -y.
    back = fit_local_row(rowmap, [10.0, 0.2], np.pi)
    off_b, dev_b = back.robot_pose([10.0, 0.2], np.pi)
    assert off_b == pytest.approx(-0.2, abs=1e-9) and dev_b == pytest.approx(0.0, abs=1e-9)


def test_local_fit_follows_a_curved_row():
    rowmap = _rows(bend=3.0)  # y = 3 (x / 30)^2: slope 2 * 3 * x / 900
    x = 20.0
    local = fit_local_row(rowmap, [x, 3.0 * (x / 30) ** 2], 0.0, window_m=4.0)
    assert local.heading == pytest.approx(np.arctan(6 * x / 900), abs=np.radians(0.2))


def test_no_row_within_reach():
    with pytest.raises(GeometryError, match=r"no crop row within 1.25 m of the robot at \(10.00, 50.00\)"):
        fit_local_row(_rows(), [10.0, 50.0], 0.0)


def test_bad_model():
    with pytest.raises(GeometryError, match="crop_width_m"):
        FieldModel(crop_width_m=1.5)
    with pytest.raises(GeometryError, match="odd"):
        FieldModel(crop_rows=2)
