"""The shadow map against analytic shadows and against one shadow ray per pixel."""

from dataclasses import replace

import numpy as np
import pytest

from agrivision.errors import ConfigError
from agrivision.geometry import SE3, Mount, PinholeCamera
from agrivision.sim.field import build_field
from agrivision.sim.presets import get_preset
from agrivision.sim.render import Lighting, Renderer, Scene
from agrivision.sim.shadow_map import ShadowMap

PLATE_HEIGHT_M = 0.5
PLATE_HALF_M = 0.25
TEXEL_M = 0.01


def _quads(quads: list[np.ndarray]) -> Scene:
    """A scene of quads (4 corners each, counter-clockwise), two triangles per quad."""
    vertices = np.concatenate(quads).astype(np.float32)
    tris = np.concatenate([[[4 * k, 4 * k + 1, 4 * k + 2], [4 * k, 4 * k + 2, 4 * k + 3]]
                           for k in range(len(quads))])
    t = len(tris)
    return Scene(vertices=vertices, triangles=tris.astype(np.int32), class_id=np.ones(t, np.uint8),
                 instance_id=np.zeros(t, np.int32), strip=np.zeros(t, np.int16), material=np.zeros(t, np.uint8),
                 albedo_rgb=np.full((t, 3), 0.5, np.float32), albedo_nir=np.full(t, 0.5, np.float32))


def _plate_over_ground() -> Scene:
    g, p, h = 5.0, PLATE_HALF_M, PLATE_HEIGHT_M
    ground = np.array([[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]])
    plate = np.array([[-p, -p, h], [p, -p, h], [p, p, h], [-p, p, h]])
    return _quads([ground, plate])


def _map(scene: Scene, sun: np.ndarray, texel: float = TEXEL_M) -> ShadowMap:
    return ShadowMap(Renderer(scene).cast, scene.vertices, scene.triangles, sun, texel)


def test_plate_shadow_lands_where_the_sun_projects_it():
    # Sun from +x at 45 deg: the plate's shadow is the plate shifted by -0.5 m along x.
    sun = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    shadow_map = _map(_plate_over_ground(), sun)
    x = np.linspace(-1.2, 0.6, 1801)  # 1 mm steps along the shadow's centre line
    points = np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1).astype(np.float32)
    up = np.tile(np.float32([0.0, 0.0, 1.0]), (len(x), 1))
    lit = shadow_map.lit(points, up)
    shadowed_x = x[~lit]
    # Analytic shadow: x in [-0.75, -0.25]; edges placed within one texel along the ground
    # (a texel on the plane normal to a 45 deg sun spans 1.41 texels of ground).
    tolerance = TEXEL_M * np.sqrt(2.0)
    assert shadowed_x.min() == pytest.approx(-PLATE_HEIGHT_M - PLATE_HALF_M, abs=tolerance)
    assert shadowed_x.max() == pytest.approx(-PLATE_HEIGHT_M + PLATE_HALF_M, abs=tolerance)
    assert np.all(~lit[(x > -0.74) & (x < -0.26)])  # one connected shadow, no holes
    # The plate's own top is lit, however close to its edge.
    top = np.stack([np.linspace(-0.249, 0.249, 200), np.zeros(200), np.full(200, PLATE_HEIGHT_M)], -1)
    assert np.all(shadow_map.lit(top.astype(np.float32), up[:200]))


@pytest.mark.parametrize("elevation_deg", [15.0, 35.0, 60.0, 89.0])
def test_an_open_tilted_surface_never_shadows_itself(elevation_deg):
    # A roof-like plane tilted 30 deg towards the sun (+x), nothing above it: lit everywhere.
    # Down-facing normals too: the plane test does not depend on the side.
    el = np.radians(elevation_deg)
    sun = np.array([np.cos(el), 0.0, np.sin(el)])
    tilt = np.radians(30.0)
    corner = lambda u, v: [u * np.cos(tilt), v, -u * np.sin(tilt)]  # noqa: E731
    scene = _quads([np.array([corner(-2, -2), corner(2, -2), corner(2, 2), corner(-2, 2)])])
    normal = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    shadow_map = _map(scene, sun)
    rng = np.random.default_rng(0)
    u, v = rng.uniform(-1.9, 1.9, (2, 5000))
    points = np.stack([u * np.cos(tilt), v, -u * np.sin(tilt)], -1).astype(np.float32)
    for side in (1.0, -1.0):
        assert np.all(shadow_map.lit(points, np.tile(side * normal.astype(np.float32), (len(points), 1))))


def test_points_off_the_map_are_lit_and_the_texel_grows_to_the_cap():
    sun = np.array([0.0, 0.6, 0.8])
    shadow_map = ShadowMap(Renderer(_plate_over_ground()).cast, _plate_over_ground().vertices,
                           _plate_over_ground().triangles, sun, TEXEL_M, max_texels=10_000)
    assert shadow_map.texel_m > TEXEL_M
    assert np.prod(shadow_map.shape) <= 10_000 * 1.05
    far = np.array([[50.0, 50.0, 0.0]], np.float32)
    assert shadow_map.lit(far, np.array([[0.0, 0.0, 1.0]], np.float32))[0]


def test_bad_texel_is_refused():
    with pytest.raises(ConfigError, match="shadow_texel_m"):
        _map(_plate_over_ground(), np.array([0.0, 0.0, 1.0]), texel=0.0)
    with pytest.raises(ConfigError, match="shadow_texel_m"):
        Lighting(shadow_texel_m=-0.01)


def test_field_shadows_agree_with_a_ray_per_pixel():
    # The default map (1 cm) against exact shadow rays on a strawberry view with low sun:
    # measured 10 % of lit flags differ (seeds 0, 3; 6-8 % on strawberry-straight and carrot:
    # edges within half a texel, straw fibres' thin shadows); masks and depth are the same
    # cast and must be identical.
    preset = get_preset("strawberry-shadows")
    field = build_field(preset.field, seed=3)
    cam = PinholeCamera.from_fov(640, 480, 0.746782217, 324.919, 238.484).scaled(320, 240)
    mount = Mount.tilted(height=0.96, tilt_down=np.radians(22.5), lateral=-0.033)
    x, y = 5.0, float(field.layout.centerline_y(3, 5.0))
    pose = SE3.from_rpy((x, y, float(field.terrain.height(x, y))), 0.0, 0.0, float(field.layout.heading(x)))
    renderer = Renderer(field.scene)
    by_map = renderer.render(cam, pose @ mount.base_from_optical, preset.lighting, sensor=None)
    by_ray = renderer.render(cam, pose @ mount.base_from_optical, replace(preset.lighting, shadow_texel_m=0.0),
                             sensor=None)
    for name in ("depth", "class_id", "instance_id", "strip", "material"):
        assert np.array_equal(getattr(by_map, name), getattr(by_ray, name)), name
    lit_either = by_map.lit | by_ray.lit
    differ = np.count_nonzero(by_map.lit != by_ray.lit) / np.count_nonzero(lit_either)
    assert differ < 0.12
    shaded_map, shaded_ray = 1 - by_map.lit[lit_either].mean(), 1 - by_ray.lit[lit_either].mean()
    assert shaded_map == pytest.approx(shaded_ray, abs=0.02)
    assert np.abs(by_map.rgb.astype(int) - by_ray.rgb).mean() < 2.0
