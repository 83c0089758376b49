"""Measuring band, ground plane, snip masks, multi-view merging and range counts (Baweja et al. 2017
pipeline back end), against exactly constructed scenes."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from agrivision.config import StalkCountConfig, StalkWidthConfig
from agrivision.errors import DataFormatError
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.planes import Plane
from agrivision.stalks.count import merge_views, split_ranges
from agrivision.stalks.measure import (
    FrameStalks,
    StalkView,
    box_depth,
    ground_plane,
    keep_centre_blobs,
    measuring_band,
    stereo_depth,
)
from agrivision.stalks.width import stalk_width

CAMERA = PinholeCamera(fx=500.0, fy=500.0, cx=159.5, cy=119.5, width=320, height=240)
#: A level camera 0.4 m above flat ground: in the optical frame (y down) the ground is y = 0.4.
CAMERA_HEIGHT_M = 0.4
LEVEL_GROUND = Plane(np.array([0.0, -1.0, 0.0]), -CAMERA_HEIGHT_M)


def _frame(index: int, positions: list[tuple[float, float]],
           widths_mm: list[float] | None = None) -> FrameStalks:
    widths = widths_mm or [20.0] * len(positions)
    views = tuple(StalkView(frame_index=index, box=np.array([0.0, 0.0, 10.0, 100.0]), score=0.9,
                            status="measured", width_m=w / 1000, depth_m=0.8, position=np.array([x, y, 0.3048]))
                  for (x, y), w in zip(positions, widths, strict=True))
    return FrameStalks(index=index, name=f"{index:06d}", stamp_ns=index, views=views, ground=LEVEL_GROUND,
                       canopy_depth_m=0.8, field_of_view_m=1.0)


def test_a_stalk_seen_in_three_frames_is_counted_once():
    # Two stalks 6 cm apart, each seen in three frames with 4 mm of position noise.
    rng = np.random.default_rng(0)
    frames = [_frame(k, [(0.10 + rng.normal(0, 0.004), rng.normal(0, 0.004)),
                         (0.16 + rng.normal(0, 0.004), rng.normal(0, 0.004))], [20.0 + k, 15.0 - k])
              for k in range(3)]
    merged = merge_views(frames, radius_m=0.03)
    assert len(merged) == 2
    assert [len(s.views) for s in merged] == [3, 3]
    assert merged[0].position[0] == pytest.approx(0.10, abs=0.006)
    assert merged[0].width_m == pytest.approx(0.021, abs=1e-9)  # median of 20, 21, 22 mm
    assert merged[1].width_m == pytest.approx(0.014, abs=1e-9)
    assert [s.stalk_id for s in merged] == [1, 2]


def test_stalks_of_one_frame_stay_apart_and_a_stalk_boxed_twice_is_one():
    # 4-5 cm apart (beyond the 3 cm radius) in two frames: two stalks of two views each, although a
    # greedy nearest-track merge of the second frame could pull both towards their mean.
    frames = [_frame(0, [(0.0, 0.0), (0.05, 0.0)]), _frame(1, [(0.02, 0.0), (0.06, 0.0)])]
    merged = merge_views(frames, radius_m=0.03)
    assert len(merged) == 2
    assert sorted(len(s.views) for s in merged) == [2, 2]
    # Two boxes of one frame at one place (a hidden stalk's box showing the stalk in front): one.
    assert len(merge_views([_frame(0, [(0.0, 0.0), (0.01, 0.0)])], radius_m=0.03)) == 1


def test_unplaced_views_are_not_counted():
    frame = _frame(0, [(0.0, 0.0)])
    lost = StalkView(frame_index=0, box=np.zeros(4), score=0.5, status="no depth")
    frame = FrameStalks(0, "0", 0, frame.views + (lost,), LEVEL_GROUND, 0.8, 1.0)
    assert len(merge_views([frame], 0.03)) == 1


def test_ranges_split_at_alleys_with_counts_and_count_per_metre():
    # Range 0: 5 stalks 0.1 m apart; a 1.5 m alley; range 1: 3 stalks 0.2 m apart.
    xs = [0.0, 0.1, 0.2, 0.3, 0.4, 1.9, 2.1, 2.3]
    frames = [_frame(k, [(x, 0.0)]) for k, x in enumerate(xs)]
    merged = merge_views(frames, 0.03)
    ranges = split_ranges(merged, alley_gap_m=0.8, frames=frames, frame_x_m=xs)
    assert [r.count for r in ranges] == [5, 3]
    assert ranges[0].x_start_m == pytest.approx(0.0) and ranges[0].x_end_m == pytest.approx(0.4)
    assert ranges[0].count_per_m == pytest.approx(10.0)  # 5 stalks over 4 spacings + 1 of 0.1 m
    assert ranges[1].count_per_m == pytest.approx(5.0)
    assert ranges[0].image_count_per_m == pytest.approx(1.0)  # one detection per 1 m field of view
    assert [s.range_index for s in merged] == [0] * 5 + [1] * 3
    assert ranges[0].mean_width_m == pytest.approx(0.02)
    with pytest.raises(ValueError, match="alley_gap_m"):
        split_ranges(merged, alley_gap_m=0.0)
    with pytest.raises(ValueError, match="radius_m"):
        merge_views(frames, radius_m=-1.0)


def test_measuring_band_of_a_level_camera():
    # An upright stalk 0.8 m away; 12 in above the ground is 0.4 - 0.3048 m below the optical axis:
    # row cy + f (0.0952 / 0.8). Leaves nearer the camera in some pixels do not move the band.
    depth = np.full((240, 320), 0.8, np.float32)
    depth[100:110, 158:160] = 0.5
    box = np.array([150.0, 0.0, 170.0, 240.0])
    found = measuring_band(box, depth, CAMERA, LEVEL_GROUND, 0.3048, 0.02)
    assert found is not None
    (top, bottom), z = found
    centre_row = CAMERA.cy + CAMERA.fy * (CAMERA_HEIGHT_M - 0.3048) / 0.8
    half_rows = CAMERA.fy * 0.02 / 0.8
    assert (top + bottom - 1) / 2 == pytest.approx(centre_row, abs=1.0)
    assert bottom - top == pytest.approx(2 * half_rows, abs=2.0)
    assert z == pytest.approx(0.8)
    # A box that ends above 12 in has no band.
    assert measuring_band(np.array([150.0, 0.0, 170.0, 150.0]), depth, CAMERA, LEVEL_GROUND, 0.3048,
                          0.02) is None


def test_ground_plane_from_the_lower_rows_and_box_depth():
    rays = CAMERA.pixel_rays(CAMERA.pixel_grid())
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rays[..., 1] > 1e-6, CAMERA_HEIGHT_M / rays[..., 1], np.nan)  # hits of y = 0.4
    depth = (t * rays[..., 2]).astype(np.float32)
    depth[:, 150:170] = 0.8  # an upright stalk at 0.8 m in front of the ground
    plane = ground_plane(depth, CAMERA, StalkCountConfig())
    assert plane.normal == pytest.approx([0.0, -1.0, 0.0], abs=1e-6)
    assert plane.offset == pytest.approx(-CAMERA_HEIGHT_M, abs=1e-6)
    assert box_depth(depth, np.array([150.0, 0.0, 170.0, 240.0])) == pytest.approx(0.8)
    wall = np.full((240, 320), 0.8, np.float32)  # a wall facing the camera: no ground
    with pytest.raises(DataFormatError, match="ground plane"):
        ground_plane(wall, CAMERA, StalkCountConfig())


def test_width_of_a_drawn_ellipse_at_a_known_depth():
    # An upright ellipse of axes 40 px x 200 px seen at 0.8 m with f = 500 px: 64 mm wide.
    mask = np.zeros((240, 320), np.uint8)
    cv2.ellipse(mask, (160, 120), (20, 100), 0, 0, 360, 1, -1)
    depth = np.full((240, 320), 0.8, np.float32)
    result = stalk_width(mask, depth, CAMERA, StalkWidthConfig())
    assert result is not None
    assert 1000 * result.width_m == pytest.approx(41 * 0.8 / 500 * 1000, abs=1.6)  # 41 px +- 1 px


def test_centre_blobs_drop_the_neighbours_in_a_snip():
    mask = np.zeros((20, 40), np.uint8)
    mask[:, 2:6] = 1  # a neighbour at the snip's edge
    mask[:, 16:24] = 1  # the stalk of the box
    kept = keep_centre_blobs(mask, np.array([10.0, 0.0, 30.0, 20.0]), (0, 0, 40, 20))
    assert kept[:, 16:24].all() and not kept[:, 2:6].any()
    assert not keep_centre_blobs(np.zeros((5, 5), np.uint8), np.array([0.0, 0, 5, 5]), (0, 0, 5, 5)).any()


def test_stereo_depth_bad_input():
    count = StalkCountConfig(min_depth_m=0.5, max_depth_m=2.0)
    rng = np.random.default_rng(1)
    left = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    with pytest.raises(DataFormatError, match="right image 160x120 differs"):
        stereo_depth(left, left[:120, :160], CAMERA, 0.1, count)
    black = np.zeros_like(left)  # a lost right camera: no disparity beyond chance
    with pytest.raises(DataFormatError, match="valid disparity"):
        stereo_depth(left, black, CAMERA, 0.1, count)
    with pytest.raises(DataFormatError, match="baseline"):
        stereo_depth(left, left, CAMERA, math.nan, count)
    # A textured pair shifted by a known disparity gives the known depth.
    shift = 40  # px at full size: z = 500 * 0.1 / 40 = 1.25 m
    right = np.roll(left, -shift, axis=1)
    depth = stereo_depth(left, right, CAMERA, 0.1, StalkCountConfig(min_depth_m=0.5, max_depth_m=2.0,
                                                                     stereo_scale=1.0))
    centre = depth[60:180, 120:280]
    assert np.nanmedian(centre) == pytest.approx(1.25, rel=0.01)


def test_views_placed_off_the_row_line_are_not_counted():
    # Stalks on the line y = 0.02; one view's depth came from a leaf 0.3 m nearer the camera.
    frames = [_frame(0, [(0.0, 0.02), (0.1, 0.02), (0.2, -0.28)]), _frame(1, [(0.1, 0.03), (0.3, 0.01)])]
    assert len(merge_views(frames, 0.03, 0.3)) == 4
    kept = merge_views(frames, 0.03, 0.3, row_half_width_m=0.15)
    assert [round(float(s.position[0]), 3) for s in kept] == [0.0, 0.1, 0.3]
