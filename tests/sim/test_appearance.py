"""Appearance realism and domain randomisation: truth stays exact, draws are seeded, zero ranges
give today's images, each effect does what it says."""

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from agrivision.config import AgrivisionConfig, CameraConfig
from agrivision.errors import ConfigError
from agrivision.geometry import SE3, Mount, PinholeCamera
from agrivision.io.runs import MANIFEST_NAME
from agrivision.sim.appearance import (
    AppearanceRanges,
    MaterialColour,
    SurfaceTexture,
    draw_episode_appearance,
    draw_frame_appearance,
    fractal_noise,
    value_noise,
)
from agrivision.sim.episode import EpisodeSpec, simulate_episode
from agrivision.sim.field import FieldSpec, build_field, leaf_mesh, leaf_quads
from agrivision.sim.presets import get_preset
from agrivision.sim.render import MATERIALS, Renderer, SensorModel

CAM = PinholeCamera.from_fov(640, 480, 0.746782217, 324.919, 238.484).scaled(160, 120)
MOUNT = Mount.tilted(height=0.96, tilt_down=np.radians(22.5), lateral=-0.033)
TRUTH = ("depth", "class_id", "instance_id", "strip", "material", "lit")
SMALL = AgrivisionConfig(camera=CameraConfig(width_px=96, height_px=72))


def _pose(field, x=4.0):
    row = field.layout.rows // 2
    y = float(field.layout.centerline_y(row, x))
    base = SE3.from_rpy((x, y, float(field.terrain.height(x, y))), 0.0, 0.0, float(field.layout.heading(x)))
    return base @ MOUNT.base_from_optical


@pytest.fixture(scope="module")
def strawberry():
    preset = get_preset("strawberry-slalom")
    field = build_field(preset.field, seed=5)
    return preset, field, Renderer(field.scene), _pose(field)


def _strongest(preset):
    """The top of every range: the most texture, the strongest camera effects."""
    top = {k: (v[1], v[1]) for k, v in preset.appearance.model_dump(exclude_none=True).items()}
    return AppearanceRanges(**top)


def test_randomised_appearance_keeps_masks_and_depth_exact(strawberry):
    preset, _, renderer, pose = strawberry
    plain = renderer.render(CAM, pose, preset.lighting, preset.sensor, np.random.default_rng(0))
    ranges = _strongest(preset)
    rng = np.random.default_rng(1)
    episode = draw_episode_appearance(ranges, preset.lighting, rng, texture_seed=3)
    # Same sun as the plain view, so the lit mask is comparable too.
    same_sun = replace(episode.lighting, sun_elevation_deg=preset.lighting.sun_elevation_deg,
                       sun_azimuth_deg=preset.lighting.sun_azimuth_deg)
    episode = replace(episode, lighting=same_sun)
    look = draw_frame_appearance(ranges, episode, preset.sensor, rng)
    assert look.texture is not None and look.sensor.jpeg_quality == 95
    textured = renderer.render(CAM, pose, look.lighting, look.sensor, np.random.default_rng(0), look.texture)
    for name in TRUTH:
        assert getattr(textured, name).tobytes() == getattr(plain, name).tobytes(), name
    assert np.abs(textured.rgb.astype(int) - plain.rgb).mean() > 5


def test_folded_and_drooping_leaves_keep_instance_masks_on_plants():
    spec = get_preset("sugar-beet").field
    assert spec.leaf_fold > 0 and spec.leaf_droop > 0
    field = build_field(spec, seed=2)
    out = Renderer(field.scene).render(CAM, _pose(field), sensor=None)
    plant = out.material == MATERIALS["plant"]
    assert plant.mean() > 0.02
    assert np.all(out.instance_id[plant] >= 1)
    assert np.all(out.instance_id[out.material == MATERIALS["soil"]] == 0)
    assert np.all(out.class_id[plant] == 1)  # crop


def test_leaf_mesh_shape():
    rng = np.random.default_rng(0)
    n = 5
    centres, yaw = rng.uniform(-1, 1, (n, 3)), rng.uniform(0, 6, n)
    tilt, length, width = np.full(n, 0.3), np.full(n, 0.2), np.full(n, 0.06)
    flat = leaf_quads(centres, yaw, tilt, length, width)
    same = leaf_mesh(centres, yaw, tilt, length, width)
    assert all(np.array_equal(a, b) for a, b in zip(flat, same, strict=True))
    vertices, tris = leaf_mesh(centres, yaw, tilt, length, width, fold=0.5, droop=0.4)
    v = vertices.reshape(n, 5, 3)
    assert tris.shape == (4 * n, 3)
    # The tip falls by droop * length below the straight blade's tip ...
    straight_tip = flat[0].reshape(n, 4, 3)[:, 2]
    np.testing.assert_allclose(straight_tip[:, 2] - v[:, 4, 2], 0.4 * 0.2, atol=1e-12)
    # ... and the edges at mid length sit fold * half width above the midrib.
    np.testing.assert_allclose(v[:, 1, 2] - v[:, 2, 2], 0.5 * 0.03, atol=1e-12)
    np.testing.assert_allclose(v[:, 3, 2] - v[:, 2, 2], 0.5 * 0.03, atol=1e-12)


def test_same_seed_same_images_other_seed_differs(tmp_path: Path):
    def digest(folder: Path) -> dict[str, str]:
        return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(folder.rglob("*")) if p.is_file() and p.name != MANIFEST_NAME}

    spec = EpisodeSpec(preset="sugar-beet", frames=2, seed=4, randomise_appearance=True)
    simulate_episode(spec, tmp_path / "a", SMALL)
    simulate_episode(spec, tmp_path / "b", SMALL)
    simulate_episode(spec.model_copy(update={"seed": 5}), tmp_path / "c", SMALL)
    a, b, c = (digest(tmp_path / n) for n in "abc")
    assert a == b
    assert a != c


def test_zero_width_ranges_give_todays_images(strawberry):
    preset, _, renderer, pose = strawberry
    today = renderer.render(CAM, pose, preset.lighting, preset.sensor, np.random.default_rng(0))
    identity = {name: (1.0, 1.0) for name in ("soil_brightness", "soil_saturation", "straw_brightness",
                                              "straw_saturation", "leaf_brightness", "leaf_saturation")}
    zero_texture = {name: (0.0, 0.0) for name in ("soil_clods", "soil_stones", "straw_fibres", "straw_gaps",
                                                  "leaf_veins", "leaf_variation", "vignetting", "jpeg_quality")}
    light = preset.lighting
    at_preset = dict(sun_elevation_deg=(light.sun_elevation_deg,) * 2, sun=(light.sun,) * 2,
                     exposure=(1.0, 1.0), white_balance_red=(1.0, 1.0), noise_sigma=(2.0, 2.0))
    ranges = AppearanceRanges(**identity, **zero_texture, **at_preset)
    rng = np.random.default_rng(9)
    look = draw_frame_appearance(ranges, draw_episode_appearance(ranges, light, rng, 1), preset.sensor, rng)
    assert look.texture is None and look.lighting == light and look.sensor == preset.sensor
    drawn = renderer.render(CAM, pose, look.lighting, look.sensor, np.random.default_rng(0), look.texture)
    explicit = renderer.render(CAM, pose, light, preset.sensor, np.random.default_rng(0), SurfaceTexture())
    for view in (drawn, explicit):
        for name in ("rgb", "nir", *TRUTH):
            assert getattr(view, name).tobytes() == getattr(today, name).tobytes(), name


def test_textures_and_camera_effects_do_what_they_say(strawberry):
    preset, _, renderer, pose = strawberry
    light = replace(preset.lighting, shadows=False)
    plain = renderer.render(CAM, pose, light, sensor=None)
    lane = plain.material == MATERIALS["straw"]
    assert lane.mean() > 0.1
    fibres = renderer.render(CAM, pose, light, sensor=None, texture=SurfaceTexture(seed=1, straw_fibres=1.0))
    assert fibres.rgb[lane][:, 1].std() > 1.3 * plain.rgb[lane][:, 1].std()  # green: no colour spread
    grey = renderer.render(CAM, pose, light, sensor=None,
                           texture=SurfaceTexture(straw=MaterialColour(brightness=1.0, saturation=0.0)))
    straw = grey.rgb[lane].astype(int)
    assert np.abs(straw[:, 0] - straw[:, 2]).mean() < 3  # grey: red and blue alike
    warm = renderer.render(CAM, pose, light, SensorModel(noise_sigma=0.0, white_balance=(1.3, 1.0, 1.0)))
    base = renderer.render(CAM, pose, light, SensorModel(noise_sigma=0.0))
    ratio = warm.rgb[..., 0].astype(float).mean() / base.rgb[..., 0].mean()
    assert 1.05 < ratio < 1.3 ** (1 / 2.2) + 0.02  # linear gain 1.3 through display gamma
    vignetted = renderer.render(CAM, pose, light, SensorModel(noise_sigma=0.0, vignetting=0.5))
    corner = vignetted.rgb[:4, :4].astype(float).mean() / max(base.rgb[:4, :4].mean(), 1)
    centre = vignetted.rgb[58:62, 78:82].astype(float).mean() / base.rgb[58:62, 78:82].mean()
    assert corner == pytest.approx(0.5 ** (1 / 2.2), abs=0.06) and centre == pytest.approx(1.0, abs=0.02)
    errors = {}
    for quality in (30, 90):
        jpeg = renderer.render(CAM, pose, light, SensorModel(noise_sigma=0.0, jpeg_quality=quality))
        errors[quality] = np.abs(jpeg.rgb.astype(int) - base.rgb).mean()
        assert np.array_equal(jpeg.nir, base.nir)
    # Measured 8.3 and ~2 grey levels on this leafy 160x120 view: lower quality, larger error.
    assert 0.5 < errors[90] < errors[30] < 12


def test_noise_functions():
    pts = np.random.default_rng(0).uniform(-5, 5, (20000, 3))
    v = value_noise(pts, 0.1, seed=3)
    assert v.min() >= 0 and v.max() < 1 and 0.4 < v.mean() < 0.6
    assert np.array_equal(v, value_noise(pts, 0.1, seed=3))
    assert not np.array_equal(v, value_noise(pts, 0.1, seed=4))
    # Continuous: points 1 mm apart on a 10 cm lattice differ by little.
    near = value_noise(pts + 0.001, 0.1, seed=3)
    assert np.abs(near - v).max() < 0.1
    f = fractal_noise(pts, 0.1, seed=3)
    assert abs(f.mean()) < 0.05 and f.min() >= -1 and f.max() <= 1


def test_bad_appearance_input():
    with pytest.raises(ValidationError, match="low <= high"):
        AppearanceRanges(sun=(1.0, 0.5))
    with pytest.raises(ValidationError, match="vignetting"):
        AppearanceRanges(vignetting=(0.0, 2.0))
    with pytest.raises(ConfigError, match="soil_stones"):
        SurfaceTexture(soil_stones=1.5)
    with pytest.raises(ConfigError, match="jpeg_quality"):
        SensorModel(jpeg_quality=120)
    with pytest.raises(ConfigError, match="no appearance ranges"):
        simulate_episode(EpisodeSpec(preset="carrot", frames=1, randomise_appearance=True),
                         "/nonexistent/x", SMALL)
    with pytest.raises(ValueError, match="leaf_fold"):
        FieldSpec(leaf_fold=2.0)


def test_maize_residue_covers_rows_and_lanes():
    spec = get_preset("maize").field
    assert spec.straw_on_rows
    field = build_field(spec, seed=1)
    out = Renderer(field.scene).render(CAM, _pose(field), sensor=None)
    straw = out.material == MATERIALS["straw"]
    # Residue lies on the crop rows' ground too, not only in the lanes (no-till maize).
    assert (straw & (out.class_id == 1)).sum() > 20 and (straw & (out.class_id == 2)).sum() > 200
    plain = build_field(spec.model_copy(update={"straw_on_rows": False}), seed=1)
    rows_only = Renderer(plain.scene).render(CAM, _pose(plain), sensor=None)
    # Without it, straw (ground and stalks, each classed by where it lies) is lane only.
    assert not np.any((rows_only.material == MATERIALS["straw"]) & (rows_only.class_id == 1))
