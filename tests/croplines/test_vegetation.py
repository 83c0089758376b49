"""Seed 4 segmentation stages against exact simulator truth and hand-computed values.

Scenes: the seed 4 presets (flat ground, weeds and dead plants lying within ~1 cm of the
soil) seen by a camera 0.8 m high, tilted 45 deg down (60 deg vertical field of view),
rendered without sensor noise so depth and materials are exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import pytest
from pydantic import ValidationError

from agrivision.croplines.vegetation import (
    Plane,
    VegetationConfig,
    VegetationPipeline,
    binarize,
    block_cells,
    close_mask,
    estimate_ground_plane,
    exg,
    ground_grid,
    integer_percentiles,
    ndvi,
    nir_segmentation,
    nird_fusion,
    plane_frame,
    points_from_depth,
    reproject_by_ground_rays,
    reproject_to_grid,
    skeleton_points,
    skeletonize_mask,
    threshold_global,
)
from agrivision.errors import DataFormatError, GeometryError
from agrivision.geometry import SE3, Mount, PinholeCamera, ground_from_base, pixel_to_ground
from agrivision.geometry.grid import GroundGrid
from agrivision.geometry.planes import height_above_plane
from agrivision.sim.field import Field, build_field
from agrivision.sim.presets import get_preset
from agrivision.sim.render import MATERIALS, Lighting, Renderer, Rendering, SensorModel

VFOV = math.radians(60.0)
CAM = PinholeCamera.from_fov(160, 120, VFOV)
CAM_320 = PinholeCamera.from_fov(320, 240, VFOV)
MOUNT_HEIGHT_M = 0.8
MOUNT = Mount.tilted(height=MOUNT_HEIGHT_M, tilt_down=math.radians(45.0))
#: T_ground_optical of the mount over flat ground with the base origin on it.
GROUND_FROM_OPTICAL = ground_from_base() @ MOUNT.base_from_optical
SEED = 4
GROUND_LEVEL = (MATERIALS["weed"], MATERIALS["dead"])


@dataclass(frozen=True)
class View:
    field: Field
    base: SE3
    pose: SE3  # world_from_optical
    out: Rendering


@cache
def _view(preset: str, camera: PinholeCamera = CAM, x: float = 4.0, row: int = 3) -> View:
    """The camera over row ``row`` at ``x``, driving along the (straight) rows."""
    field = build_field(get_preset(preset).field, SEED)
    y = float(field.layout.centerline_y(row, x))
    base = SE3.from_rpy((x, y, float(field.terrain.height(x, y))), 0.0, 0.0,
                        float(field.layout.heading(x)))
    pose = base @ MOUNT.base_from_optical
    return View(field, base, pose, Renderer(field.scene).render(camera, pose, Lighting(), sensor=None))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


# ----------------------------------------------------------------------------- (d) indices


def test_exg_known_values_on_chromatic_coordinates():
    rgb = np.array([[[0, 255, 0], [255, 0, 0], [0, 0, 255], [10, 10, 10], [0, 0, 0], [50, 100, 50]]],
                   dtype=np.uint8)
    # 2g - r - b with r, g, b = R, G, B / (R + G + B): green 2, red -1, blue -1, grey 0,
    # black 0 (by definition), (1, 2, 1) / 4 -> 2 * 0.5 - 0.25 - 0.25 = 0.5.
    np.testing.assert_allclose(exg(rgb)[0], [2.0, -1.0, -1.0, 0.0, 0.0, 0.5], atol=1e-6)
    # Exposure-invariant: the same chromaticity at a tenth of the brightness.
    np.testing.assert_allclose(exg(np.array([[[5, 10, 5]]], np.uint8)), [[0.5]], atol=1e-6)
    assert exg(rgb).dtype == np.float32


def test_ndvi_known_values():
    red = np.array([[50, 100, 0, 200]], np.uint8)
    nir = np.array([[150, 100, 0, 0]], np.uint8)
    # (150 - 50) / 200 = 0.5; equal bands 0; black 0 (eps); no NIR -1.
    np.testing.assert_allclose(ndvi(red, nir)[0], [0.5, 0.0, 0.0, -1.0], atol=1e-5)
    with pytest.raises(DataFormatError, match="red"):
        ndvi(np.zeros((2, 3), np.uint8), np.zeros((3, 3), np.uint8))


def test_nir_normalisation_is_robust_min_max_by_percentiles():
    ramp = np.arange(256, dtype=np.uint8).reshape(16, 16)
    out = nir_segmentation(ramp)
    lo, hi = np.percentile(np.arange(256) / 255.0, [1, 99])
    np.testing.assert_allclose(out, np.clip((ramp / 255.0 - lo) / (hi - lo), 0, 1), atol=1e-6)
    assert out.min() == 0.0 and out.max() == 1.0
    # A constant image has no contrast: nothing is stretched into "vegetation".
    assert not nir_segmentation(np.full((8, 8), 140, np.uint8)).any()
    # uint16 scales like uint8 (by the dtype's range).
    np.testing.assert_allclose(nir_segmentation(ramp.astype(np.uint16) * 257), out, atol=1e-6)


def test_integer_percentiles_equal_numpys():
    rng = np.random.default_rng(0)
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        values = rng.integers(0, top, (37, 41), endpoint=True).astype(dtype)
        q = [0.0, 1.0, 33.3, 50.0, 99.0, 100.0]
        np.testing.assert_allclose(integer_percentiles(values, q), np.percentile(values, q), rtol=0, atol=1e-9)
    assert integer_percentiles(np.array([7], np.uint8), [1, 99]).tolist() == [7.0, 7.0]
    with pytest.raises(DataFormatError, match="uint8 / uint16"):
        integer_percentiles(np.zeros(4, np.float32), [50])


def test_pixel_stride_two_keeps_the_ground_grid():
    """Every 2nd pixel (the default) against every pixel, 320x240 carrot view: the vegetation cells
    mostly agree (IoU measured 0.80: the far cells are filled from fewer pixels), the plane is the
    same (the same points: plane_stride counts full-image pixels), and the skeleton lies as close
    to the rows (share within 10 cm of a row centre line measured 0.93, every pixel 0.91)."""
    view = _view("carrot", CAM_320)
    full = VegetationPipeline(VegetationConfig(pixel_stride=1)).run(nir=view.out.nir, depth=view.out.depth,
                                                                    camera=CAM_320)
    half = VegetationPipeline(VegetationConfig(pixel_stride=2)).run(nir=view.out.nir, depth=view.out.depth,
                                                                    camera=CAM_320)
    assert half.pixel_values.shape == (120, 160) and full.pixel_values.shape == (240, 320)
    assert (full.binary & half.binary).sum() / (full.binary | half.binary).sum() > 0.75
    np.testing.assert_allclose(half.plane.normal, full.plane.normal, atol=1e-9)
    ground = np.concatenate([half.points, np.zeros((len(half.points), 1))], axis=1)
    world = view.pose.apply(half.ground_from_optical.inverse().apply(ground))
    layout = view.field.layout
    offsets = np.array([layout.row_offset(k) for k in range(layout.rows)])
    lateral = layout.lateral(world[:, 0], world[:, 1])
    assert (np.min(np.abs(lateral[:, None] - offsets[None]), axis=1) < 0.10).mean() > 0.85


# ----------------------------------------------------------------------------- (a) ground plane


@pytest.mark.parametrize("preset", ["carrot", "onion"])
def test_ground_plane_from_simulated_depth_matches_truth(preset):
    view = _view(preset)
    points = points_from_depth(view.out.depth, CAM)
    plane = estimate_ground_plane(points, rng=0)
    # Truth: the field is flat (z = 0 in the field frame); in the optical frame its normal is
    # R_wo^T e_z and the camera sits the mount height above it.
    true_normal = view.pose.rotation.T @ np.array([0.0, 0.0, 1.0])
    assert _angle_deg(plane.normal, true_normal) < 0.5  # measured ~0.005 deg
    assert abs(-plane.offset - MOUNT_HEIGHT_M) < 0.01  # measured ~0.2 mm (weeds are inliers)
    # The plane's ground frame is the robot's ground frame (no roll, no camera yaw): camera
    # 0.8 m above the origin, x forward along the rows.
    frame = plane_frame(plane)
    truth = GROUND_FROM_OPTICAL
    np.testing.assert_allclose(frame.translation, truth.translation, atol=0.01)
    assert _angle_deg(frame.rotation[0], truth.rotation[0]) < 0.5
    assert _angle_deg(frame.rotation[2], truth.rotation[2]) < 0.5
    # Heights: soil ~0, crop leaves well above the weeds lying on the soil.
    height = height_above_plane(points, plane)
    mat = view.out.material
    assert np.abs(np.median(height[mat == MATERIALS["soil"]])) < 0.002
    assert np.percentile(height[np.isin(mat, GROUND_LEVEL)], 95) < 0.015
    assert np.median(height[mat == MATERIALS["plant"]]) > 0.08


def test_ground_plane_from_tilted_synthetic_depth_with_noise_and_plants():
    # A camera 0.9 m up, tilted 30 deg down, on a base rolled 4 deg and pitched -3 deg
    # relative to the ground; depth with 3 mm noise; 30 % of the pixels see "plants" 5-30 cm
    # above the ground (their depth is shortened along the ray accordingly).
    mount = Mount.tilted(height=0.9, tilt_down=math.radians(30.0), lateral=0.1)
    roll, pitch = math.radians(4.0), math.radians(-3.0)
    gfo = ground_from_base(roll, pitch) @ mount.base_from_optical
    rng = np.random.default_rng(1)
    ground, ok = pixel_to_ground(CAM, mount, CAM.pixel_grid(), roll, pitch)
    rays = CAM.pixel_rays(CAM.pixel_grid())
    dist = np.linalg.norm(ground - gfo.translation, axis=-1)  # ray length to the ground
    plant = rng.random(ok.shape) < 0.3
    ray_z_ground = gfo.rotate(rays)[..., 2]  # < 0: descent per metre along the ray
    lift = rng.uniform(0.05, 0.30, ok.shape)
    dist = np.where(plant, dist - lift / -ray_z_ground, dist)
    depth = np.where(ok, dist * rays[..., 2] + rng.normal(0, 0.003, ok.shape), 0.0).astype(np.float32)
    assert ok.mean() > 0.5  # the top of the image sees the sky
    plane = estimate_ground_plane(points_from_depth(depth, CAM), rng=7)
    true_normal = gfo.rotation.T @ np.array([0.0, 0.0, 1.0])
    camera_height = float(gfo.translation[2])
    assert _angle_deg(plane.normal, true_normal) < 0.5
    assert abs(-plane.offset - camera_height) < 0.01
    assert 0.6 < plane.inlier_ratio < 0.8  # ~70 % of the returns are ground


def test_ground_plane_same_seed_same_plane_and_degenerate_input_raises():
    view = _view("carrot")
    points = points_from_depth(view.out.depth, CAM)
    a, b = estimate_ground_plane(points, rng=3), estimate_ground_plane(points, rng=3)
    assert np.array_equal(a.normal, b.normal) and a.offset == b.offset
    with pytest.raises(GeometryError, match="valid 3-D points"):
        estimate_ground_plane(np.full((100, 3), np.nan))
    line = np.stack([np.linspace(0, 1, 50)] * 3, axis=-1)
    with pytest.raises(GeometryError, match="degenerate"):
        estimate_ground_plane(line)
    cloud = np.random.default_rng(0).uniform(-1, 1, (2000, 3))  # no plane in a cube of points
    with pytest.raises(GeometryError, match="min_inlier_ratio"):
        estimate_ground_plane(cloud, threshold_m=0.005)


# ----------------------------------------------------------------------------- (b) NIRD vs NIR


@pytest.mark.parametrize("preset", ["carrot", "onion"])
def test_nird_suppresses_weeds_and_dead_plants_on_the_ground(preset):
    view = _view(preset)
    mat = view.out.material
    # Every pixel (pixel_stride 1), so the masks compare with the renderer's material image.
    result = VegetationPipeline(VegetationConfig(pixel_stride=1)).run(nir=view.out.nir, depth=view.out.depth,
                                                                     camera=CAM)
    # One automatic threshold per image for both (Li's minimum cross-entropy; Otsu splits the
    # NIRD plant values into sunlit and shaded leaves instead of plants from soil).
    nir_mask = threshold_global(nir_segmentation(view.out.nir), method="li")
    nird_mask = threshold_global(result.pixel_values, method="li")
    ground_level = np.isin(mat, GROUND_LEVEL)
    crop = mat == MATERIALS["plant"]
    assert ground_level.sum() > 200 and crop.sum() > 500
    nir_share, nird_share = nir_mask[ground_level].mean(), nird_mask[ground_level].mean()
    # Measured: carrot NIR 0.54 -> NIRD 0.003, onion 0.56 -> 0.008.
    assert nir_share > 0.3  # the weeds are as bright in NIR as the crop
    assert nird_share < 0.5 * nir_share
    assert nird_mask[crop].mean() > 0.7  # crop recall, measured 0.99+
    assert crop[nird_mask].mean() > crop[nir_mask].mean()  # precision for the crop
    # Otsu gives the same suppression (at a lower crop recall: the shaded leaves).
    nir_otsu = threshold_global(nir_segmentation(view.out.nir), method="otsu")
    nird_otsu = threshold_global(result.pixel_values, method="otsu")
    assert nird_otsu[ground_level].mean() < 0.5 * nir_otsu[ground_level].mean()


@pytest.mark.parametrize("preset", ["carrot", "onion"])
def test_nird_keeps_weed_cells_out_of_the_ground_grid(preset):
    view = _view(preset)
    points = points_from_depth(view.out.depth, CAM)
    flagged = {}
    for method in ("nir", "nird"):
        result = VegetationPipeline(VegetationConfig(method=method)).run(
            nir=view.out.nir, depth=view.out.depth, camera=CAM)
        frame = result.ground_from_optical
        weed, _ = reproject_to_grid(np.isin(view.out.material, GROUND_LEVEL).astype(float), points,
                                    frame, result.grid)
        crop, _ = reproject_to_grid((view.out.material == MATERIALS["plant"]).astype(float), points,
                                    frame, result.grid)
        weed_only = (weed > 0) & (crop == 0)
        assert weed_only.sum() > 100
        flagged[method] = result.binary[weed_only].mean()
    # Measured: carrot 0.86 -> 0.21, onion 0.94 -> 0.28 (what NIRD keeps touches crop cells
    # through the closing).
    assert flagged["nird"] < 0.5 * flagged["nir"]


def test_nird_fusion_is_clipped_height_times_nir():
    nir = np.array([[1.0, 0.5, 0.8, 0.9]], np.float32)
    height = np.array([[0.2, 0.05, -0.01, np.nan]], np.float32)
    np.testing.assert_allclose(nird_fusion(nir, height, 0.1), [[1.0, 0.25, 0.0, 0.0]], atol=1e-6)


# ----------------------------------------------------------------------------- (c) re-projection


def test_plane_frame_of_the_true_plane_is_the_ground_frame():
    normal = GROUND_FROM_OPTICAL.rotation.T @ np.array([0.0, 0.0, 1.0])
    frame = plane_frame(Plane(normal, -MOUNT_HEIGHT_M))
    np.testing.assert_allclose(frame.matrix, GROUND_FROM_OPTICAL.matrix, atol=1e-9)
    # A camera looking straight down: forward is the image "up" direction projected.
    down = ground_from_base() @ Mount.tilted(MOUNT_HEIGHT_M, math.pi / 2).base_from_optical
    n_down = down.rotation.T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(plane_frame(Plane(n_down, -MOUNT_HEIGHT_M)).matrix, down.matrix, atol=1e-9)


def test_reprojection_puts_a_plants_top_above_its_foot():
    grid = GroundGrid(0.3, 2.5, -1.0, 1.0, 0.01)
    foot = np.array([1.503, 0.205])
    stem = np.stack([np.full(16, foot[0]), np.full(16, foot[1]), np.linspace(0.0, 0.15, 16)], -1)
    optical = GROUND_FROM_OPTICAL.inverse().apply(stem).reshape(1, -1, 3)
    values = np.ones((1, 16))
    cells, seen = reproject_to_grid(values, optical, GROUND_FROM_OPTICAL, grid)
    i, j, inside = grid.to_cells(foot)
    assert inside and seen.sum() == 1 and cells[i, j] == 1.0
    # Along the rays (no depth-based projection) the stem smears away from the camera: its
    # top (15 cm) lands where the ray from the camera (0, 0, 0.8) through it meets z = 0.
    cells_ray, seen_ray = reproject_to_grid(values, optical, GROUND_FROM_OPTICAL, grid,
                                            project_points_to_plane=False)
    top = foot * MOUNT_HEIGHT_M / (MOUNT_HEIGHT_M - 0.15)
    ti, tj, _ = grid.to_cells(top)
    assert seen_ray.sum() > 10 and cells_ray[ti, tj] == 1.0
    np.testing.assert_allclose(np.linalg.norm(top - foot), 0.35, atol=0.01)  # a 35 cm bias


def test_reprojection_by_ground_rays_agrees_with_pixel_to_ground():
    grid = GroundGrid(0.3, 2.5, -1.0, 1.0, 0.01)
    values = np.zeros((CAM.height, CAM.width))
    pixels = np.array([[40, 90], [80, 60], [150, 40]])
    values[pixels[:, 1], pixels[:, 0]] = [0.3, 0.6, 0.9]
    cells, seen = reproject_by_ground_rays(values, CAM, GROUND_FROM_OPTICAL, grid)
    ground, ok = pixel_to_ground(CAM, MOUNT, pixels.astype(float))
    i, j, inside = grid.to_cells(ground[:, :2])
    assert ok.all() and inside.all()
    np.testing.assert_allclose(cells[i, j], [0.3, 0.6, 0.9], atol=1e-6)
    assert (cells > 0).sum() == 3 and seen.mean() > 0.2


def test_max_and_mean_binning_and_seen_mask():
    grid = GroundGrid(0.0, 0.1, 0.0, 0.1, 0.05)  # 2 x 2 cells
    gfo = SE3.identity()  # points given directly in the ground frame
    points = np.array([[[0.07, 0.07, 0.0], [0.08, 0.08, 0.3], [0.02, 0.02, 0.0], [np.nan] * 3]])
    values = np.array([[0.2, 0.6, 0.5, 1.0]])
    cmax, seen = reproject_to_grid(values, points, gfo, grid, reduce="max")
    cmean, _ = reproject_to_grid(values, points, gfo, grid, reduce="mean")
    # Cell (0, 0) holds x, y in (0.05, 0.1]; cell (1, 1) holds (0, 0.05].
    np.testing.assert_allclose(cmax, [[0.6, 0.0], [0.0, 0.5]])
    np.testing.assert_allclose(cmean, [[0.4, 0.0], [0.0, 0.5]])
    assert seen.tolist() == [[True, False], [False, True]]


# ----------------------------------------------------------------------------- binarisation


def test_adaptive_threshold_uses_seen_cells_only():
    values = np.zeros((30, 30), np.float32)
    seen = np.ones((30, 30), bool)
    values[:, 14:16] = 0.6  # a row
    values[5, 5] = 0.03  # noise below the offset
    seen[:, 25:] = False  # unseen cells neither count nor drag the mean down
    binary = binarize(values, seen, block_size_cells=11, offset=0.05)
    assert binary[:, 14:16].all() and binary.sum() == 60
    otsu = binarize(values, seen, method="otsu")
    assert otsu[:, 14:16].all() and otsu[:, 25:].sum() == 0
    assert block_cells(0.25, 0.01) == 25 and block_cells(0.001, 0.01) == 3
    with pytest.raises(DataFormatError, match="block_size_cells"):
        binarize(values, seen, block_size_cells=10)


def test_closing_joins_fragments_but_not_rows():
    b = np.zeros((40, 40), bool)
    b[::3, 10:13] = True  # a row in fragments 2 cells apart
    b[::3, 30:33] = True  # another row, 17 cells away
    closed = close_mask(b, 2)
    assert closed[:, 10:13].all()
    assert not closed[:, 14:29].any()


# ----------------------------------------------------------------------------- (e) thinning


def test_skeleton_reduces_a_carrot_row_grid_and_lies_on_the_rows():
    view = _view("carrot", CAM_320)
    result = VegetationPipeline().run(nir=view.out.nir, depth=view.out.depth, camera=CAM_320)
    n_binary, n_skeleton = int(result.binary.sum()), int(result.skeleton.sum())
    assert n_binary / n_skeleton > 5  # measured 8.1
    assert result.points.shape == (n_skeleton, 2)
    np.testing.assert_allclose(result.points, skeleton_points(result.skeleton, result.grid))
    # Skeleton points back in the field frame: most lie within 10 cm of a true row centre
    # line (rows 16 cm wide, 50 cm apart). Measured 0.90 (NIR alone: 0.56).
    ground = np.concatenate([result.points, np.zeros((n_skeleton, 1))], axis=1)
    world = view.pose.apply(result.ground_from_optical.inverse().apply(ground))
    layout = view.field.layout
    lateral = layout.lateral(world[:, 0], world[:, 1])
    offsets = np.array([layout.row_offset(k) for k in range(layout.rows)])
    near = np.min(np.abs(lateral[:, None] - offsets[None]), axis=1) < 0.10
    assert near.mean() > 0.8
    assert set(result.timings_ms) >= {"index", "plane", "height", "fusion", "reproject", "binarize",
                                      "skeleton", "total"}


def test_skeletonize_a_bar_to_a_line():
    bar = np.zeros((20, 40), bool)
    bar[8:13, 5:35] = True
    skel = skeletonize_mask(bar)
    assert skel.sum() < bar.sum() / 4 and np.mean(np.nonzero(skel)[0] == 10) > 0.9


# ----------------------------------------------------------------------------- pipeline


def test_pipeline_is_deterministic():
    view = _view("onion")
    a = VegetationPipeline().run(nir=view.out.nir, depth=view.out.depth, camera=CAM)
    b = VegetationPipeline().run(nir=view.out.nir, depth=view.out.depth, camera=CAM)
    assert np.array_equal(a.grid_values, b.grid_values) and np.array_equal(a.points, b.points)


def test_exg_and_ndvi_pipelines_without_depth_use_ground_rays():
    view = _view("radish")
    for method, inputs in (("exg", {"rgb": view.out.rgb}),
                           ("ndvi", {"nir": view.out.nir, "rgb": view.out.rgb})):
        result = VegetationPipeline(VegetationConfig(method=method)).run(
            camera=CAM, ground_from_optical=GROUND_FROM_OPTICAL, **inputs)
        assert result.plane is None and result.height is None and len(result.points) > 100
        ground = np.concatenate([result.points, np.zeros((len(result.points), 1))], axis=1)
        world = view.base.apply(ground)
        layout = view.field.layout
        lateral = layout.lateral(world[:, 0], world[:, 1])
        offsets = np.array([layout.row_offset(k) for k in range(layout.rows)])
        assert (np.min(np.abs(lateral[:, None] - offsets[None]), axis=1) < 0.10).mean() > 0.6


def test_bare_field_gives_no_vegetation_with_nird():
    # No plants, weeds or dead plants; sensor noise on: the soil has no height, so nothing
    # survives the fusion (NIR alone has no absolute reference and keeps noise cells).
    spec = get_preset("carrot").field
    spec = type(spec)(**{**spec.model_dump(), "gap_probability": 0.999, "weed_density_per_m2": 0.0,
                         "dead_plant_density_per_m2": 0.0})
    field = build_field(spec, SEED)
    base = SE3.from_rpy((4.0, float(field.layout.centerline_y(3, 4.0)), 0.0))
    out = Renderer(field.scene).render(CAM, base @ MOUNT.base_from_optical, Lighting(),
                                       sensor=SensorModel(), rng=np.random.default_rng(0))
    assert not np.any(out.material == MATERIALS["plant"])
    result = VegetationPipeline().run(nir=out.nir, depth=out.depth, camera=CAM)
    assert len(result.points) == 0 and not result.binary.any()


def test_constant_nir_gives_no_vegetation_not_a_crash():
    view = _view("carrot")
    result = VegetationPipeline().run(nir=np.full_like(view.out.nir, 120), depth=view.out.depth,
                                      camera=CAM)
    assert len(result.points) == 0 and not result.binary.any()


# ----------------------------------------------------------------------------- (f) bad input


def test_bad_inputs_raise_naming_the_input():
    view = _view("carrot")
    nir, depth = view.out.nir, view.out.depth
    run = VegetationPipeline().run
    with pytest.raises(DataFormatError, match="depth: image is 119x160 .* nir is 120x160"):
        run(nir=nir, depth=depth[:-1], camera=CAM)
    with pytest.raises(DataFormatError, match="depth: no valid return"):
        run(nir=nir, depth=np.zeros_like(depth), camera=CAM)
    with pytest.raises(DataFormatError, match="depth: no valid return"):
        run(nir=nir, depth=np.full_like(depth, np.nan), camera=CAM)
    with pytest.raises(DataFormatError, match="depth: method 'nird' expects a depth image"):
        run(nir=nir, camera=CAM, ground_from_optical=GROUND_FROM_OPTICAL)
    with pytest.raises(DataFormatError, match="nir: expected finite values"):
        run(nir=np.where(nir > 150, np.nan, nir / 255.0), depth=depth, camera=CAM)
    with pytest.raises(DataFormatError, match="camera: model is 240x320"):
        run(nir=nir, depth=depth, camera=CAM_320)
    with pytest.raises(DataFormatError, match="camera: expected the PinholeCamera"):
        run(nir=nir, depth=depth)
    with pytest.raises(DataFormatError, match="rgb: method 'exg' expects a rgb image"):
        VegetationPipeline(VegetationConfig(method="exg")).run(nir=nir, depth=depth, camera=CAM)
    with pytest.raises(DataFormatError, match="rgb: expected an \\(H, W, 3\\)"):
        VegetationPipeline(VegetationConfig(method="exg")).run(rgb=nir, depth=depth, camera=CAM)
    with pytest.raises(DataFormatError, match="ground_from_optical"):
        VegetationPipeline(VegetationConfig(method="nir")).run(nir=nir, camera=CAM)


def test_depth_without_a_ground_plane_raises_geometry_error():
    # A wall of random depths: no plane holds 20 % of the points.
    depth = np.random.default_rng(0).uniform(0.5, 5.0, (CAM.height, CAM.width)).astype(np.float32)
    with pytest.raises(GeometryError, match="ground plane"):
        VegetationPipeline().run(nir=_view("carrot").out.nir, depth=depth, camera=CAM)


def test_config_rejects_nonsense():
    with pytest.raises(ValidationError):
        VegetationConfig(low_percentile=99.0, high_percentile=1.0)
    with pytest.raises(ValidationError):
        VegetationConfig(method="hsv")
    with pytest.raises(ValidationError):
        VegetationConfig(grid_cell_m=float("nan"))
    with pytest.raises(ValidationError):
        VegetationConfig(unknown=1)
    assert ground_grid(VegetationConfig()).shape == (220, 200)  # 1 cm cells over 2.2 m x 2 m


def test_max_binning_equals_the_unbuffered_maximum():
    """The repeated scatter of _bin gives exactly np.maximum.at's cell maxima (many collisions)."""
    from agrivision.croplines.vegetation import _bin

    grid = GroundGrid(0.0, 1.0, -0.5, 0.5, 0.01)
    rng = np.random.default_rng(0)
    xy = rng.uniform([-0.1, -0.6], [1.1, 0.6], (50000, 2))
    values = np.where(rng.random(50000) < 0.5, 0.0, rng.random(50000))
    out, seen = _bin(values, xy, np.ones(50000, bool), grid, "max")
    i, j, inside = grid.to_cells(xy)
    expected = np.full(grid.shape[0] * grid.shape[1], -np.inf)
    np.maximum.at(expected, (i * grid.shape[1] + j)[inside], values[inside])
    np.testing.assert_array_equal(out, np.where(np.isfinite(expected), expected, 0.0).reshape(grid.shape)
                                  .astype(np.float32))
    assert seen.sum() == np.isfinite(expected).sum()
