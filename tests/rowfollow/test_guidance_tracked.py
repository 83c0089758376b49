"""Guidance on masks like a CNN's (trained without a background class it paints crop beyond the
labelled rows): the active row tracked from the bottom up against the whole component, and the
per-frame check that rejects another row's estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrivision.classes import CROP
from agrivision.config import GuidanceConfig
from agrivision.geometry import Mount, PinholeCamera
from agrivision.rowfollow.fieldmodel import FieldModel
from agrivision.rowfollow.guidance import GuidanceEstimator, tracked_runs
from agrivision.rowfollow.labels import LabelProjector

CAMERA = PinholeCamera(612.605, 612.605, 324.919, 238.484, 640, 480).scaled(320, 176)
MOUNT = Mount.tilted(height=0.96, tilt_down=math.radians(22.5), lateral=0.0)
TRACKED = GuidanceConfig(active_row="tracked")


def _cnn_like(offset: float, deviation: float) -> np.ndarray:
    """The field model's mask with every background pixel painted crop: beyond the model's
    5 m the active row merges with everything, and the outer rows join it at the far end."""
    mask = LabelProjector(CAMERA, MOUNT, FieldModel()).project(offset, deviation)
    return np.where(mask == 0, CROP, mask).astype(np.uint8)


@pytest.mark.parametrize(("offset", "deviation_deg", "component_fails"),
                         [(0.0, 0.0, False), (0.12, 5.0, True), (-0.15, -7.0, True)])
def test_tracked_row_recovers_the_pose_where_the_component_merges(offset, deviation_deg, component_fails):
    mask = _cnn_like(offset, math.radians(deviation_deg))
    tracked = GuidanceEstimator(CAMERA, MOUNT, TRACKED).estimate(mask)
    whole = GuidanceEstimator(CAMERA, MOUNT, GuidanceConfig()).estimate(mask)
    assert tracked.ok, tracked.reason
    assert tracked.lateral_offset_m == pytest.approx(offset, abs=0.01)
    assert math.degrees(tracked.heading_deviation_rad) == pytest.approx(deviation_deg, abs=0.3)
    # The whole component runs from border to border beyond 5 m (rows skipped) and, turned
    # or off the row, its runs end at other rows': the paper's extraction is lost or off.
    # Straight and centred the merge is symmetric and it still holds.
    off = (not whole.ok) or abs(whole.lateral_offset_m - offset) > 0.02 \
        or abs(math.degrees(whole.heading_deviation_rad) - deviation_deg) > 0.5
    assert off == component_fails


def test_tracking_stops_where_the_run_widens_and_follows_overlaps():
    crop = np.zeros((12, 40), bool)
    for v in range(12):  # a row narrowing upwards, centred at column 20 ...
        half = 2 + v // 2
        crop[v, 20 - half: 20 + half + 1] = True
    crop[:3] = True  # ... merging with everything in the top 3 image rows
    crop[8:, 2:5] = True  # another crop strip at the bottom left, never overlapping the row
    v, left, right = tracked_runs(crop, crop.copy(), max_widening=0.5)
    assert v.tolist() == list(range(11, 2, -1))
    assert np.all((left + right) / 2 == 20)


def test_wrong_row_estimates_are_rejected_not_reported():
    mask = LabelProjector(CAMERA, MOUNT, FieldModel()).project(0.0, math.radians(12.0))
    free = GuidanceEstimator(CAMERA, MOUNT, GuidanceConfig()).estimate(mask)
    assert free.ok and math.degrees(free.heading_deviation_rad) == pytest.approx(12.0, abs=0.3)
    checked = GuidanceEstimator(CAMERA, MOUNT, GuidanceConfig(max_heading_deviation_deg=10.0)).estimate(mask)
    assert not checked.ok and "another row" in checked.reason and "max_heading_deviation_deg" in checked.reason
    off = LabelProjector(CAMERA, MOUNT, FieldModel()).project(0.4, 0.0)
    near = GuidanceEstimator(CAMERA, MOUNT, GuidanceConfig(max_lateral_offset_m=0.3)).estimate(off)
    assert not near.ok and "max_lateral_offset_m" in near.reason
