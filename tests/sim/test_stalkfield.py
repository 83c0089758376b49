"""Simulated sorghum field (Baweja et al. 2017 Sec. 4.1): harder stalk plots, ranges and alleys,
the flash, rendered silhouettes against the built cross-sections, the truth tables and boxes,
and the episode's bag read back by the bag reader and the frame source."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agrivision.classes import BACKGROUND, LEAF, STALK, TILLER
from agrivision.config import SyncConfig, TopicsConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.geometry import SE3
from agrivision.geometry.camera import PinholeCamera
from agrivision.io.bags import BagReader, CameraInfoMsg, ImageMsg
from agrivision.io.episode import CLASS_DIR, INSTANCE_DIR, TRUTH_DIR, read_truth_poses
from agrivision.io.masks import read_label_png16, read_mask_png
from agrivision.sim.render import Lighting, Renderer, Scene
from agrivision.sim.stalkfield import (
    RIGHT_INFO_TOPIC,
    STALKS_FILE,
    StalkFieldSpec,
    build_stalk_field,
    instance_boxes,
    read_stalk_truth,
    simulate_stalk_field,
)
from agrivision.sim.stalkplot import (
    HARD_STALK_PLOT,
    MEASURE_HEIGHT_M,
    StalkPlotSpec,
    build_stalk_plot,
    project_points,
    side_camera_pose,
)
from agrivision.sources.frames import frame_source

SEED = 4
#: Two ranges at 160x120 (focal scaled from 2000 px at 1280 wide: the same view), 32 pairs.
SMALL = StalkFieldSpec(ranges=2, width_px=160, height_px=120, focal_px=250.0)
#: An isolated, upright, untapered stalk with no leaves (the silhouette tests' subject).
LONE = dict(stalks=1, length_m=0.01, diameter_sd_mm=0.0, lean_sd_deg=0.0, row_jitter_m=0.0, leaves_per_stalk=0)


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("stalks") / "episode"
    summary = simulate_stalk_field(SMALL, out, seed=SEED)
    assert summary.frames == len(SMALL.view_x()) == 32
    return out


def _view_along_row(distance_m: float, height_m: float) -> SE3:
    """Optical frame looking along field +x from ``distance_m`` behind the origin, level: optical
    x = field -y, y = -z, z = +x."""
    rot = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    return SE3(rot, np.array([-distance_m, 0.0, height_m]))


def _silhouette_px(renderer: Renderer, camera: PinholeCamera, pose: SE3, point: np.ndarray) -> int:
    """Instance-1 pixels in the image row where ``point`` (field frame) projects."""
    v = int(round(project_points(camera, pose, point[None])[0, 1]))
    return int((renderer.render(camera, pose, Lighting(), None).instance_id[v] == 1).sum())


# ------------------------------------------------------------------------------ stalk plots
def test_hard_plot_features_within_their_specified_ranges():
    plot = build_stalk_plot(HARD_STALK_PLOT.model_copy(update={"stalks": 400}), seed=1)
    n = plot.n_stalks
    assert np.all((plot.across_ratio >= 1.0) & (plot.across_ratio <= 1.15))
    np.testing.assert_allclose(plot.diameters_at(0.5)[:, 0], plot.diameter_at(0.5))
    np.testing.assert_allclose(plot.diameters_at(0.5)[:, 1], plot.diameter_at(0.5) * plot.across_ratio)
    # Sheaths: 30 % of the internode above each node band; ~38 % of stalks sheathed at any height
    # (30 % of each internode, node bands aside), binomial spread on 400 stalks ~2.4 %.
    internode = np.diff(plot.nodes_m, axis=1)
    sheath = plot.sheaths_m[:, :-1]
    ok = np.isfinite(sheath[..., 0]) & np.isfinite(internode)  # the top node has no internode above
    np.testing.assert_allclose((sheath[..., 1] - sheath[..., 0])[ok], 0.3 * internode[ok], atol=1e-12)
    assert 0.2 < plot.sheathed_at(MEASURE_HEIGHT_M).mean() < 0.45
    # Tillers: Poisson(0.5) per stalk (mean 200 of 400, sd 14), in range, ids after the stalks'.
    t = plot.tillers
    assert 150 < t.n_tillers < 250
    assert np.array_equal(t.ids, np.arange(n + 1, n + 1 + t.n_tillers))
    assert set(t.parent_id) <= set(plot.ids)
    lean = np.degrees(np.arccos(t.axis[:, 2]))
    assert lean.min() >= 15.0 and lean.max() <= 35.0
    assert t.length_m.min() >= 0.2 and t.length_m.max() <= 0.5
    assert t.base_diameter_m.min() >= 0.004 and t.base_diameter_m.max() <= 0.008
    assert set(np.unique(plot.scene.class_id)) == {BACKGROUND, STALK, LEAF, TILLER}
    assert set(np.unique(plot.scene.instance_id)) == {0, *plot.ids, *t.ids}


def test_plain_spec_draws_the_plain_plot():
    # New features off: same layout, diameters and leaves from the seed's stream as before,
    # one instance per stalk, no tillers or sheaths.
    plot = build_stalk_plot(StalkPlotSpec(stalks=5), seed=3)
    assert plot.tillers.n_tillers == 0 and plot.nodes_m.shape == (5, 0)
    np.testing.assert_array_equal(plot.across_ratio, np.ones(5))
    rng = np.random.default_rng(3)
    x = (np.arange(5) + 0.5) * 2.134 / 5 + rng.uniform(-0.25, 0.25, 5) * 2.134 / 5 - 2.134 / 2
    np.testing.assert_allclose(plot.base[:, 0], x)
    with pytest.raises(ValueError, match="sheath_fraction"):
        StalkPlotSpec(sheath_fraction=0.3)


@pytest.mark.parametrize("view", ["across", "along"])
def test_silhouette_width_matches_the_built_cross_section(view):
    # Upright elliptic stalk, 30 mm along the row, ratio U(1, 1.3), tapering 20 mm/m. Looking
    # across the row (along field y) from D = 0.8 m the silhouette is 2 f a / sqrt(D^2 - b^2);
    # along the row, 2 f b / sqrt(D^2 - a^2). Tolerance 1.2 px: pixel quantisation of one row
    # (a 32-gon with vertices on both axes has exactly the ellipse's extent along them).
    spec = StalkPlotSpec(**LONE, base_diameter_mm=30.0, taper_mm_per_m=20.0, ellipticity_max=1.3)
    plot = build_stalk_plot(spec, seed=2)
    camera = PinholeCamera(fx=2000.0, fy=2000.0, cx=319.5, cy=239.5, width=640, height=480)
    renderer = Renderer(plot.scene)
    x0 = float(plot.base[0, 0])
    d_cam = 0.8
    for h in (0.33, 0.47):  # both inside the +-0.096 m the view covers at 0.8 m
        a, b = plot.diameters_at(h)[0] / 2
        if view == "across":
            pose = side_camera_pose(d_cam, 0.4, 0.0, x_m=x0)
            expected = 2 * 2000.0 * a / np.sqrt(d_cam ** 2 - b ** 2)
        else:
            pose = SE3(np.eye(3), np.array([x0, 0.0, 0.0])) @ _view_along_row(d_cam, 0.4)
            expected = 2 * 2000.0 * b / np.sqrt(d_cam ** 2 - a ** 2)
        width = _silhouette_px(renderer, camera, pose, plot.point_at(h)[0])
        assert width == pytest.approx(expected, abs=1.2)
    ratio = float(plot.across_ratio[0])
    # The two views differ by > 3 px: the test tells a and b apart.
    assert 2 * 2000.0 * 0.015 / 0.8 * (ratio - 1) > 3.0


def test_a_sheath_hides_the_stalk_silhouette():
    spec = StalkPlotSpec(**LONE, base_diameter_mm=24.0, taper_mm_per_m=0.0, node_spacing_m=0.15,
                         sheath_fraction=0.3)
    plot = build_stalk_plot(spec, seed=5)
    camera = PinholeCamera(fx=1000.0, fy=1000.0, cx=319.5, cy=239.5, width=640, height=480)
    start, end = plot.sheaths_m[0, 1]  # the second node's sheath, ~0.3 m up
    s_clear = end + 0.02  # in the open internode above it
    pose = side_camera_pose(0.8, (start + end) / 2, 0.0, x_m=float(plot.base[0, 0]))
    render = Renderer(plot.scene).render(camera, pose, Lighting(), None)
    for s, visible in (((start + end) / 2, False), (s_clear, True)):
        v = int(round(project_points(camera, pose, plot.point_at(s)[0][None])[0, 1]))
        row_inst, row_cls = render.instance_id[v], render.class_id[v]
        assert plot.sheathed_at(s)[0] == (not visible)
        if visible:  # 24 mm at 0.8 m: 30.0 px +- quantisation
            assert (row_inst == 1).sum() == pytest.approx(30.0, abs=1.2)
        else:
            assert (row_inst == 1).sum() == 0 and (row_cls == LEAF).sum() >= 30


def test_flash_falls_off_with_the_square_of_the_distance():
    # Two facing squares of albedo 0.5, at 1 m and 2 m, both 8.5 deg off the axis (same cos);
    # flash only. Linear radiance
    # 0.5 * flash * cos^3(ray) / z^2 (cos / r^2 with r = z / cos); 8-bit display gamma.
    def square(z: float, x: float) -> Scene:  # 0.1 z half size: 40x40 px at either distance
        e = 0.1 * z
        v = np.array([[x - e, -e, z], [x + e, -e, z], [x + e, e, z], [x - e, e, z]], np.float32)
        return Scene(v, np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.ones(2, np.uint8), np.ones(2, np.int32),
                     np.full(2, -1, np.int16), np.ones(2, np.uint8), np.full((2, 3), 0.5, np.float32),
                     np.full(2, 0.5, np.float32))

    camera = PinholeCamera(fx=200.0, fy=200.0, cx=79.5, cy=59.5, width=160, height=120)
    scene = Scene.concat([square(1.0, -0.15), square(2.0, 0.3)])
    light = Lighting(sun=0.0, ambient=0.0, flash=1.0, shadows=False)
    out = Renderer(scene).render(camera, SE3.identity(), light, None)
    hit = out.depth > 0
    rays = camera.pixel_rays(camera.pixel_grid())
    expected = 0.5 * rays[..., 2] ** 3 / np.where(hit, out.depth, 1.0) ** 2
    linear = (out.rgb[..., 0] / 255.0) ** 2.2
    near, far = hit & (out.depth < 1.5), hit & (out.depth > 1.5)
    assert near.sum() > 500 and far.sum() > 500
    np.testing.assert_allclose(linear[hit], expected[hit], rtol=0.02)  # < half a grey level
    assert np.median(linear[far]) / np.median(linear[near]) == pytest.approx(0.25, rel=0.03)
    with pytest.raises(ConfigError, match="flash"):
        Lighting(flash=-1.0)


# ------------------------------------------------------------------------------ the field
def test_ranges_hold_their_stalks_and_are_separated_by_alleys():
    field = build_stalk_field(SMALL, seed=SEED)
    plot = field.plot
    counts = field.stalks_per_range()
    assert np.all((counts >= SMALL.stalks_per_range[0]) & (counts <= SMALL.stalks_per_range[1]))
    fixed = build_stalk_field(SMALL.model_copy(update={"stalks_per_range": (33, 33)}), seed=SEED)
    np.testing.assert_array_equal(fixed.stalks_per_range(), [33, 33])
    np.testing.assert_allclose(field.range_x, [[0.0, 2.134], [3.658, 5.792]])
    assert field.range_x[1, 0] - field.range_x[0, 1] == pytest.approx(1.524)
    x = plot.base[:, 0]
    lo, hi = field.range_x[field.stalk_range].T
    assert np.all((x >= lo) & (x <= hi))
    np.testing.assert_array_equal(plot.ids, np.arange(1, counts.sum() + 1))
    assert np.all(plot.tillers.ids > counts.sum())
    again = build_stalk_field(SMALL, seed=SEED)
    assert np.array_equal(again.scene.vertices, field.scene.vertices)
    assert not np.array_equal(build_stalk_field(SMALL, seed=SEED + 1).plot.base, plot.base)


def test_default_view_shows_ground_and_the_calliper_height():
    spec = StalkFieldSpec()
    pose = SE3(np.eye(3), np.array([0.0, -spec.camera_distance_m, 0.0])) @ spec.mount().base_from_optical
    camera = spec.camera()
    np.testing.assert_allclose(pose.matrix, side_camera_pose(0.8, 0.7, 33.0).matrix, atol=1e-12)
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, MEASURE_HEIGHT_M + 0.05]])
    foot, band_top = project_points(camera, pose, points)
    assert 0.15 <= 1 - foot[1] / camera.height <= 0.25  # lower 15-25 % of the image: ground before the row
    assert band_top[1] > 0  # 12 in +- 5 cm inside the image


def test_truth_tables_match_the_built_field(episode):
    truth = read_stalk_truth(episode)
    field = build_stalk_field(SMALL, seed=SEED)
    s = truth.stalks
    n, t = field.n_stalks, field.plot.tillers.n_tillers
    assert len(s.ids) == n + t and s.is_stalk.sum() == n
    np.testing.assert_array_equal(truth.ranges.stalks, field.stalks_per_range())
    np.testing.assert_array_equal(truth.ranges.stalks, np.bincount(s.range_index[s.is_stalk]))
    np.testing.assert_array_equal(truth.ranges.tillers, field.tillers_per_range())
    np.testing.assert_allclose(truth.ranges.x_m, field.range_x)
    for h in (0.1, MEASURE_HEIGHT_M, 0.6):  # CSV keeps 1e-6 mm: 1e-9 m
        np.testing.assert_allclose(s.diameters_at(h)[:n], field.plot.diameters_at(h), atol=1e-8)
    np.testing.assert_allclose(s.diameter_12in_m[:n], field.plot.diameters_at(MEASURE_HEIGHT_M), atol=1e-8)
    tiller_d = field.plot.tillers.diameter_at(0.1)
    np.testing.assert_allclose(s.diameters_at(0.1)[n:, 0], tiller_d, atol=1e-8)
    np.testing.assert_allclose(s.base[:n, :2], field.plot.base[:, :2], atol=1e-6)
    np.testing.assert_array_equal(s.sheathed_12in[:n], field.plot.sheathed_at(MEASURE_HEIGHT_M))
    poses = read_truth_poses(episode)
    np.testing.assert_allclose(poses.positions[:, 0], SMALL.view_x(), atol=1e-9)
    np.testing.assert_allclose(truth.base_from_optical.matrix, SMALL.mount().base_from_optical.matrix)


def test_masks_hold_known_ids_and_boxes_are_their_exact_bounds(episode):
    truth = read_stalk_truth(episode)
    s = truth.stalks
    kind_of = dict(zip(s.ids.tolist(), s.kind.tolist(), strict=True))
    n = int(s.is_stalk.sum())
    tiller_boxes = 0
    for k in range(truth.frames):
        inst = read_label_png16(episode / TRUTH_DIR / INSTANCE_DIR / f"{k:06d}.png").astype(np.int64)
        cls = read_mask_png(episode / TRUTH_DIR / CLASS_DIR / f"{k:06d}.png")
        assert inst.shape == cls.shape == (120, 160)
        ids = set(np.unique(inst).tolist()) - {0}
        assert ids <= set(kind_of)
        assert np.all(cls[(inst > 0) & (inst <= n)] == STALK) and np.all(cls[inst > n] == TILLER)
        assert np.all(inst[(cls == BACKGROUND) | (cls == LEAF)] == 0)
        assert (cls[int(0.85 * 120):] == BACKGROUND).mean() > 0.5  # ground in the lower 15 % of every frame
        boxes = truth.frame_boxes(k)
        assert set(boxes.ids.tolist()) == ids
        for i, kind, box, pixels in zip(boxes.ids, boxes.kind, boxes.boxes, boxes.pixels, strict=True):
            v, u = np.nonzero(inst == i)
            assert box.tolist() == [u.min(), v.min(), u.max() + 1, v.max() + 1]
            assert pixels == len(u) and kind == kind_of[int(i)]
        tiller_boxes += int((boxes.kind == "tiller").sum())
    assert tiller_boxes > 0


def test_instance_boxes_of_a_known_mask():
    mask = np.zeros((5, 6), np.int32)
    mask[1:3, 2] = 7
    mask[4, 0:6] = 3
    mask[0, 5] = 7
    ids, boxes, pixels = instance_boxes(mask)
    assert ids.tolist() == [3, 7]
    assert boxes.tolist() == [[0, 4, 6, 5], [2, 0, 6, 3]]
    assert pixels.tolist() == [6, 3]
    assert instance_boxes(np.zeros((2, 2), np.int32))[0].size == 0


def test_bag_round_trips_and_the_frame_source_reads_stereo_frames(episode):
    topics = TopicsConfig()
    with BagReader(episode / "bag") as bag:
        names = set(bag.topic_names)
        assert {topics.rgb, topics.right, topics.camera_info, RIGHT_INFO_TOPIC, topics.odometry} <= names
        left_info, right_info = bag.read_camera_info(topics.camera_info), bag.read_camera_info(RIGHT_INFO_TOPIC)
        assert isinstance(left_info, CameraInfoMsg) and left_info.stereo_baseline_m == 0.0
        assert right_info.stereo_baseline_m == pytest.approx(SMALL.baseline_m, abs=1e-12)
        np.testing.assert_allclose(left_info.camera.K, SMALL.camera().K)
        images = [m for m in bag.messages([topics.rgb]) if isinstance(m, ImageMsg)]
        assert len(images) == 32 and images[0].image.shape == (120, 160, 3)
    source = frame_source(episode, ["rgb", "right"], topics, SyncConfig(), camera_info_roles=["rgb"],
                          odometry=True)
    frames = list(source)
    assert len(frames) == 32
    xs = SMALL.view_x()
    for frame, x in zip(frames, xs, strict=True):
        assert frame.image("rgb").shape == frame.image("right").shape == (120, 160, 3)
        assert not np.array_equal(frame.image("rgb"), frame.image("right"))
        assert frame.odometry is not None
        np.testing.assert_allclose(frame.odometry.translation, [x, -0.8, 0.0], atol=1e-9)
    np.testing.assert_allclose(frames[0].cameras["rgb"].K, SMALL.camera().K)


def test_output_and_reader_refuse_bad_folders(tmp_path, episode):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not empty"):
        simulate_stalk_field(SMALL, busy, seed=0)
    with pytest.raises(DataFormatError, match="scene"):
        read_stalk_truth(tmp_path)
    broken = tmp_path / "broken"
    (broken / TRUTH_DIR).mkdir(parents=True)
    (broken / "scene.yaml").write_text((episode / "scene.yaml").read_text())
    with pytest.raises(DataFormatError, match="stalks.csv: stalk table not found"):
        read_stalk_truth(broken)
    (broken / TRUTH_DIR / STALKS_FILE).write_text("id,range\n1,0\n")
    with pytest.raises(DataFormatError, match="expected header"):
        read_stalk_truth(broken)
