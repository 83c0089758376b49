"""Simulator ground truth against independent geometry: depth, classes, shadows, seeds."""

import numpy as np
import pytest

from agrivision.classes import CROP as CLASS_CROP
from agrivision.classes import LANE as CLASS_LANE
from agrivision.errors import ConfigError
from agrivision.geometry import SE3, Mount, PinholeCamera, pixel_to_ground
from agrivision.sim.appearance import MaterialColour, SurfaceTexture
from agrivision.sim.field import FieldSpec, build_field
from agrivision.sim.presets import PRESETS, get_preset
from agrivision.sim.render import (
    MATERIALS,
    Lighting,
    Renderer,
    Scene,
    SensorModel,
)

CAM = PinholeCamera.from_fov(640, 480, 0.746782217, 324.919, 238.484).scaled(160, 120)
MOUNT = Mount.tilted(height=0.96, tilt_down=np.radians(22.5), lateral=-0.033)
#: Almost no plants: the ground is bare but the field layout is kept.
BARE = dict(crop="radish", bed_height_m=0.0, gap_probability=0.999, rows=5)


def _view(field, x=4.0, row=2, lateral=0.0, yaw=0.0):
    y = float(field.layout.centerline_y(row, x)) + lateral
    z = float(field.terrain.height(x, y))
    base = SE3.from_rpy((x, y, z), 0.0, 0.0, float(field.layout.heading(x)) + yaw)
    return base, base @ MOUNT.base_from_optical


#: The strongest randomised appearance (agrivision.sim.appearance): the ground-truth checks hold
#: with it as without (truth never sees textures or camera effects).
TEXTURED = dict(texture=SurfaceTexture(seed=1, soil_clods=0.9, soil_stones=0.2, straw_fibres=1.0,
                                       straw_gaps=0.3, leaf_veins=0.5, leaf_variation=0.45,
                                       soil=MaterialColour(1.8, 0.2), leaf=MaterialColour(1.4, 1.3)),
                sensor=SensorModel(noise_sigma=6.0, blur_sigma_px=1.2, white_balance=(1.25, 1.0, 0.75),
                                   vignetting=0.4, jpeg_quality=25),
                rng=np.random.default_rng(0))
APPEARANCES = pytest.mark.parametrize("appearance", [dict(sensor=None), TEXTURED], ids=["plain", "randomised"])


@APPEARANCES
def test_bare_ground_depth_matches_analytic_ray_plane(appearance):
    field = build_field(FieldSpec(**BARE), seed=3)
    base, pose = _view(field)
    out = Renderer(field.scene).render(CAM, pose, **appearance)
    # Field ground (crop rows and lanes), not the background plane beyond the field.
    soil = (out.material == MATERIALS["soil"]) & (out.depth > 0) & (out.class_id > 0)
    assert soil.mean() > 0.5
    v, u = np.nonzero(soil)
    ground, valid = pixel_to_ground(CAM, MOUNT, np.stack([u, v], -1).astype(float))
    assert valid.all()
    # The analytic depth is z of the ground point in the optical frame.
    z = MOUNT.base_from_optical.inverse().apply(ground)[:, 2]
    np.testing.assert_allclose(out.depth[v, u], z, atol=1e-3)  # < 1 mm


@APPEARANCES
def test_bed_centre_points_project_to_crop_and_lane_centres_to_lane(appearance):
    field = build_field(FieldSpec(**{**BARE, "bed_height_m": 0.15}), seed=4)
    base, pose = _view(field, row=2)
    out = Renderer(field.scene).render(CAM, pose, **appearance)
    xs = np.linspace(2.5, 8.0, 30) + 4.0
    optical_from_world = pose.inverse()
    for row in (1, 2, 3):
        ys = field.layout.centerline_y(row, xs)
        pts = np.stack([xs, ys, field.ground_height(xs, ys)], -1)
        uv, ok = CAM.project(optical_from_world.apply(pts))
        inside = ok & CAM.in_image(uv)
        assert inside.sum() > 10
        px = np.rint(uv[inside]).astype(int)
        assert np.all(out.class_id[px[:, 1], px[:, 0]] == CLASS_CROP)
        assert np.all(out.strip[px[:, 1], px[:, 0]] == 2 * row)
    for lane in (1, 2):  # lane k lies between rows k and k + 1
        ys = field.layout.centerline_y(lane, xs) + field.layout.lane_spacing_m / 2
        pts = np.stack([xs, ys, field.ground_height(xs, ys)], -1)
        uv, ok = CAM.project(optical_from_world.apply(pts))
        inside = ok & CAM.in_image(uv)
        px = np.rint(uv[inside]).astype(int)
        assert inside.sum() > 10
        assert np.all(out.class_id[px[:, 1], px[:, 0]] == CLASS_LANE)
        assert np.all(out.strip[px[:, 1], px[:, 0]] == 2 * lane + 1)


@pytest.mark.parametrize("sun_from_left", [True, False])
def test_shadows_fall_on_the_side_away_from_the_sun(sun_from_left):
    # Raised beds with plants; the sun across the rows from +y (left) or -y (right), high
    # enough (45 deg) that a ~0.35 m bush shades part of the 0.65 m lane, not all of it.
    spec = get_preset("strawberry-straight").field
    field = build_field(spec, seed=5)
    base, pose = _view(field)
    light = Lighting(sun_azimuth_deg=90.0 if sun_from_left else -90.0, sun_elevation_deg=45.0)
    out = Renderer(field.scene).render(CAM, pose, light, sensor=None)
    lane = (out.class_id == CLASS_LANE) & (out.depth > 0)
    v, u = np.nonzero(lane)
    pts = pose.apply(CAM.unproject(np.stack([u, v], -1).astype(float), out.depth[v, u]))
    across = field.layout.lateral(pts[:, 0], pts[:, 1])
    lane_index = (out.strip[v, u] - 1) // 2
    lane_centre = np.array([field.layout.row_offset(k) for k in lane_index]) + spec.lane_spacing_m / 2
    left_half = across > lane_centre
    shade_left = 1 - out.lit[v, u][left_half].mean()
    shade_right = 1 - out.lit[v, u][~left_half].mean()
    # The bed on the sunny side shades the lane half next to it.
    if sun_from_left:
        assert shade_left > shade_right + 0.2
    else:
        assert shade_right > shade_left + 0.2


def test_same_seed_same_bytes_and_different_seed_differs():
    spec = get_preset("strawberry-autumn").field
    renders = []
    for seed in (7, 7, 8):
        field = build_field(spec, seed=seed)
        _, pose = _view(field)
        renders.append(Renderer(field.scene).render(CAM, pose, rng=np.random.default_rng(seed)))
    for name in ("rgb", "nir", "depth", "class_id", "instance_id"):
        a, b, c = (getattr(r, name) for r in renders)
        assert a.tobytes() == b.tobytes(), name
        assert a.tobytes() != c.tobytes(), name


def test_nir_separates_plants_from_soil():
    field = build_field(get_preset("radish").field, seed=2)
    _, pose = _view(field)
    out = Renderer(field.scene).render(CAM, pose, Lighting(shadows=False), sensor=None)
    plant = out.nir[out.material == MATERIALS["plant"]]
    soil = out.nir[out.material == MATERIALS["soil"]]
    assert plant.size > 50 and np.median(plant) > np.median(soil) + 40


def test_instances_are_plants():
    field = build_field(get_preset("onion").field, seed=2)
    _, pose = _view(field)
    out = Renderer(field.scene).render(CAM, pose, sensor=None)
    assert np.all(out.instance_id[out.material == MATERIALS["soil"]] == 0)
    ids = np.unique(out.instance_id[out.material == MATERIALS["plant"]])
    assert ids.size > 5 and ids.min() >= 1


def test_stereo_pair_disparity_matches_depth():
    field = build_field(FieldSpec(**BARE), seed=3)
    _, pose = _view(field)
    baseline = 0.12
    left, right = Renderer(field.scene).render_stereo(CAM, pose, baseline, sensor=None)
    # A ground point seen at depth z in the left image lies fx * B / z pixels to the left in
    # the right image, at the same depth (rectified pair).
    v, u = 100, 80
    z = left.depth[v, u]
    d = CAM.fx * baseline / z
    u_right = int(round(u - d))
    assert right.depth[v, u_right] == pytest.approx(z, rel=0.01)


def test_presets_all_build():
    for name, preset in PRESETS.items():
        field = build_field(preset.field, seed=0)
        assert field.scene.n_triangles > 1000, name


def test_bad_parameters():
    with pytest.raises(ConfigError, match="unknown"):
        get_preset("banana")
    with pytest.raises(ValueError, match="lane_spacing_m"):
        FieldSpec(lane_spacing_m=-1.25)
    with pytest.raises(ValueError, match="crop_width_m"):
        FieldSpec(crop_width_m=2.0)
    with pytest.raises(ConfigError, match="sun_elevation_deg"):
        Lighting(sun_elevation_deg=-5)
    with pytest.raises(ConfigError, match="exposure"):
        SensorModel(exposure=0)
    with pytest.raises(Exception, match="albedo_rgb"):
        Scene(np.zeros((3, 3), np.float32), np.zeros((1, 3), np.int32), np.zeros(1, np.uint8),
              np.zeros(1, np.int32), np.zeros(1, np.int16), np.zeros(1, np.uint8),
              np.zeros((2, 3), np.float32), np.zeros(1, np.float32))


def test_background_plane_never_shows_inside_a_hilly_field():
    # The background plane lies below the lowest possible terrain: rays straight down over
    # the field always meet the field mesh (crop or lane), for several seeds.
    spec = get_preset("strawberry-hills").field
    for seed in range(6):
        field = build_field(spec, seed=seed)
        renderer = Renderer(field.scene)
        x, u = np.meshgrid(np.linspace(0, spec.row_length_m, 120),
                           np.linspace(field.layout.row_offset(0), field.layout.row_offset(6), 60))
        y = u + field.layout.bend(x)
        origins = np.stack([x.ravel(), y.ravel(), np.full(x.size, 5.0)], 1).astype(np.float32)
        down = np.tile(np.array([0, 0, -1], np.float32), (x.size, 1))
        _, prim, _ = renderer.cast(origins, down)
        assert np.all(prim >= 0)
        assert np.all(field.scene.class_id[prim] > 0), seed
