"""Ground-plane tracking in the vegetation pipeline: on a drive over rolling ground the tracked
plane equals a fresh RANSAC fit, and a sudden tilt makes it refit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrivision.config import VegetationConfig
from agrivision.croplines.vegetation import VegetationPipeline
from agrivision.geometry import PinholeCamera
from agrivision.geometry.planes import Plane, estimate_ground_plane, refit_plane

CAMERA = PinholeCamera.from_fov(160, 120, math.radians(50.0))
HEIGHT_M, TILT_DEG = 0.8, 45.0
#: Tracked and fresh planes agree to within these (normal angle, offset): 0.2 deg moves the
#: ground 9 mm at the grid's far end (2.5 m), under the RANSAC inlier distance of 2 cm and a
#: tenth of NIRD's 10 cm height scale.
ANGLE_TOL_DEG, OFFSET_TOL_M = 0.2, 0.003


def _ground_depth(pitch_deg: float, rng: np.random.Generator) -> np.ndarray:
    """Depth of the ground seen by a camera 0.8 m up, looking 45 deg (+ ``pitch_deg``) down,
    with 1 mm noise and 10 % of the pixels on 'plants' 5-15 cm nearer."""
    a = math.radians(TILT_DEG + pitch_deg)
    # Optical frame: z forward, y down. The ground normal (up) in it, and the plane n . p = -h.
    normal = np.array([0.0, -math.cos(a), -math.sin(a)])
    rays = np.concatenate([CAMERA.normalized_coords(CAMERA.pixel_grid()), np.ones((120, 160, 1))], axis=-1)
    z = -HEIGHT_M / (rays @ normal)
    z = z + rng.normal(0.0, 0.001, z.shape)
    plants = rng.random(z.shape) < 0.1
    z[plants] -= rng.uniform(0.05, 0.15, int(plants.sum()))
    return z.astype(np.float32)


def _angle_deg(a: Plane, b: Plane) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(a.normal @ b.normal)))))


def test_refit_plane_keeps_the_side_and_recovers_a_known_plane():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (500, 2))
    points = np.column_stack([xy, 0.3 + 0.1 * xy[:, 0]])  # z = 0.3 + 0.1 x
    like = Plane(np.array([0.0, 0.0, -1.0]), -0.3)
    fitted = refit_plane(points, like, 0.7)
    expected = np.array([-0.1, 0.0, 1.0]) / math.hypot(0.1, 1.0)
    np.testing.assert_allclose(fitted.normal, -expected, atol=1e-9)  # on like's side
    assert fitted.offset == pytest.approx(-0.3 / math.hypot(0.1, 1.0), abs=1e-9)
    assert fitted.inlier_ratio == 0.7
    with pytest.raises(Exception, match="at least 3 points"):
        refit_plane(points[:2], like)


def test_tracked_plane_follows_rolling_ground_and_refits_on_a_tilt():
    rng = np.random.default_rng(1)
    nir = rng.random((120, 160)).astype(np.float32)
    config = VegetationConfig(method="nird", grid_x_max_m=1.5, grid_y_min_m=-0.5, grid_y_max_m=0.5)
    pipeline = VegetationPipeline(config)
    fresh_config = config.model_copy(update={"plane_tracking": False})
    refits = []
    # Rolling ground: the pitch under the camera swings by +-1 deg over 20 frames, then the
    # robot drives onto a 6 deg slope in one frame.
    pitches = [math.sin(k / 3) for k in range(20)] + [6.0, 6.0]
    for k, pitch in enumerate(pitches):
        depth = _ground_depth(pitch, rng)
        result = pipeline.run(nir=nir, depth=depth, camera=CAMERA)
        refits.append(pipeline.plane_refitted)
        points = CAMERA.depth_to_points(depth)
        fresh = estimate_ground_plane(points[::fresh_config.plane_stride, ::fresh_config.plane_stride],
                                      np.random.default_rng(0), config.plane_threshold_m,
                                      config.plane_iterations, config.plane_max_points)
        assert result.plane is not None
        assert _angle_deg(result.plane, fresh) < ANGLE_TOL_DEG, k
        assert abs(result.plane.offset - fresh.offset) < OFFSET_TOL_M, k
    assert refits[0]  # the first frame has nothing to track
    assert sum(refits[1:20]) <= 3  # a +-1 deg roll is tracked, not refitted every frame
    assert refits[20] and not refits[21]  # the 6 deg step: refit once, then tracked again


def test_a_plane_within_the_hold_tolerance_is_kept_and_a_larger_change_adopted():
    """Frames of the same ground with fresh noise: the tracked plane is held exactly (so the
    per-pixel ground table is reused); a 0.3 deg pitch change (above plane_hold_deg 0.05) is
    adopted without a RANSAC refit."""
    rng = np.random.default_rng(2)
    nir = rng.random((120, 160)).astype(np.float32)
    config = VegetationConfig(method="nird", grid_x_max_m=1.5, grid_y_min_m=-0.5, grid_y_max_m=0.5)
    pipeline = VegetationPipeline(config)
    first = pipeline.run(nir=nir, depth=_ground_depth(0.0, rng), camera=CAMERA).plane
    second = pipeline.run(nir=nir, depth=_ground_depth(0.0, rng), camera=CAMERA).plane
    assert not pipeline.plane_refitted
    assert np.array_equal(first.normal, second.normal) and first.offset == second.offset
    tilted = pipeline.run(nir=nir, depth=_ground_depth(0.3, rng), camera=CAMERA).plane
    assert not pipeline.plane_refitted
    assert 0.2 < _angle_deg(tilted, second) < 0.4
