"""Episodes: written as real robot data and read back through agrivision.io unchanged;
same seed, same bytes; CLI bad input is one line with exit code 2."""

import hashlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.config import AgrivisionConfig, CameraConfig
from agrivision.geometry import LocalENU
from agrivision.io import episode as layout
from agrivision.io.bags import BagReader, ImageMsg
from agrivision.io.masks import read_label_png16, read_mask_png
from agrivision.io.rowmap import read_rowmap
from agrivision.io.runs import MANIFEST_NAME
from agrivision.sim.episode import EpisodeSpec, simulate_episode
from agrivision.sources.frames import FrameSource, PoseSpec
from agrivision.sources.poses import trajectory_from_bag

SMALL = AgrivisionConfig(camera=CameraConfig(width_px=160, height_px=120))
runner = CliRunner()


def _digest(folder: Path) -> dict[str, str]:
    """Hashes of the episode's files; the run manifest (start / end times) is not the episode."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != MANIFEST_NAME}


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    out = tmp_path_factory.mktemp("ep") / "slalom"
    spec = EpisodeSpec(preset="strawberry-slalom", frames=4, seed=3)
    _, renders = simulate_episode(spec, out, SMALL, keep_renderings=True)
    return out, renders


def test_episode_round_trip_images_masks_poses(episode):
    out, renders = episode
    topics = EpisodeSpec().topics
    with BagReader(out / layout.BAG_DIR) as bag:
        rgb = [m for m in bag.messages(topics.rgb) if isinstance(m, ImageMsg)]
        depth = [m for m in bag.messages(topics.depth) if isinstance(m, ImageMsg)]
        nir = [m for m in bag.messages(topics.nir) if isinstance(m, ImageMsg)]
        counts = {t.name: t.count for t in bag.topics}
    assert len(rgb) == len(depth) == len(nir) == 4
    for k, r in enumerate(renders):
        assert np.array_equal(rgb[k].image, r.rgb)
        assert np.array_equal(nir[k].image, r.nir)
        assert depth[k].image.dtype == np.float32 and np.array_equal(depth[k].image, r.depth)
        assert np.array_equal(read_mask_png(layout.truth_mask_path(out, "class", k)), r.class_id)
        assert np.array_equal(read_label_png16(layout.truth_mask_path(out, "instance", k)),
                              r.instance_id)
        assert np.array_equal(read_mask_png(layout.truth_mask_path(out, "strip", k)),
                              r.strip + 1)
        # Footprint truth: the bare ground under the plants. Where the view meets soil the
        # two agree; plants are crop in the rendering but may stand over lane ground.
        footprint = read_mask_png(layout.truth_mask_path(out, "footprint_class", k))
        soil = r.material == 0
        assert np.array_equal(footprint[soil & (r.class_id > 0)], r.class_id[soil & (r.class_id > 0)])
        assert (footprint != r.class_id).mean() < 0.2
    # GNSS at 10 Hz and odometry at 20 Hz over the 0.5 s drive (frames at 6 fps).
    assert counts[topics.gnss] == counts[topics.heading] >= 5
    assert counts[topics.odom] >= 10

    truth = layout.read_truth_poses(out)
    assert np.array_equal(truth.stamp_ns, np.array([m.timestamp_ns for m in rgb]))
    # Straight rows along +x, row 3 of 7 centred on y = 0 (flat field): the true base is the
    # centre line shifted by the recorded lateral offset, heading = the deviation, on z = 0.
    np.testing.assert_allclose(truth.positions[:, 1], truth.lateral_offset_m, atol=1e-6)
    np.testing.assert_allclose(truth.rpy[:, 2], truth.heading_deviation_rad, atol=1e-9)
    np.testing.assert_allclose(truth.positions[:, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.diff(truth.stamp_ns), 1e9 / 6, atol=1)
    # Slalom: the base leaves the centre line and turns; offsets are in the truth.
    assert np.abs(truth.lateral_offset_m).max() > 0.01
    # The frame iterator poses images with odometry (odom frame, starts at identity): the
    # distance driven between the first and last image matches the truth within the drift.
    frames = list(FrameSource(out, {"rgb": topics.rgb}, camera_info={"rgb": topics.rgb_info},
                              pose=PoseSpec(topic=topics.odom)))
    assert len(frames) == 4 and frames[0].camera("rgb").width == 160
    driven = np.linalg.norm(frames[-1].pose.translation - frames[0].pose.translation)
    true = np.linalg.norm(truth.positions[-1] - truth.positions[0])
    assert driven == pytest.approx(true, abs=0.02)
    odom = trajectory_from_bag(out / layout.BAG_DIR, topics.odom)
    assert odom.times_s[-1] > (truth.stamp_ns[-1] - odom.epoch_ns) / 1e9  # covers every image


def test_gnss_fixes_match_true_poses(episode):
    out, _ = episode
    truth = layout.read_truth_poses(out)
    origin = LocalENU(*EpisodeSpec().origin)
    with BagReader(out / layout.BAG_DIR) as bag:
        fixes = [f for f in bag.messages(EpisodeSpec().topics.gnss)
                 if f.timestamp_ns <= truth.stamp_ns[-1]]  # the sensors run on after the images
    enu = origin.to_enu([f.lat for f in fixes], [f.lon for f in fixes], [f.alt for f in fixes])
    # Zero lever arm by default: fixes lie on the driven path within the RTK noise.
    d = np.min(np.linalg.norm(enu[:, None, :2] - truth.positions[None, :, :2], axis=-1), axis=1)
    assert np.all(d < 0.15)  # 0.5 m/s * 1/6 s frame spacing + 5 sigma of 1.5 cm
    lat, lon, _ = origin.to_geodetic(truth.positions)
    np.testing.assert_allclose(truth.geodetic[:, 0], lat, atol=1e-9)
    np.testing.assert_allclose(truth.geodetic[:, 1], lon, atol=1e-9)


def test_rowmap_is_the_survey_of_the_rows(episode):
    out, _ = episode
    rowmap = read_rowmap(out / layout.ROWMAP_FILE)
    assert len(rowmap.rows) == 7 and rowmap.lane_spacing_m == 1.25
    centre = rowmap.row(3).points
    assert np.abs(centre[:, 1]).max() < 0.1  # row 3 of 7 is centred on y = 0, survey noise 1.5 cm


def test_same_seed_gives_identical_bytes(tmp_path):
    spec = EpisodeSpec(preset="radish", frames=2, seed=11)
    simulate_episode(spec, tmp_path / "a", SMALL)
    simulate_episode(spec, tmp_path / "b", SMALL)
    simulate_episode(spec.model_copy(update={"seed": 12}), tmp_path / "c", SMALL)
    a, b, c = (_digest(tmp_path / n) for n in "abc")
    assert a == b
    assert a.keys() == c.keys() and a != c


def _assert_one_line_error(result, fragment):
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("agrivision: error: ") and fragment in lines[0]


def test_cli_bad_input(tmp_path):
    out = tmp_path / "ep"
    _assert_one_line_error(runner.invoke(app, ["sim", "field", "--preset", "banana", "-o", str(out)]),
                           "preset 'banana' unknown")
    _assert_one_line_error(runner.invoke(app, ["sim", "field", "--lane-spacing", "-1.25", "-o", str(out)]),
                           "lane_spacing_m")
    _assert_one_line_error(runner.invoke(app, ["sim", "field", "--frames", "0", "-o", str(out)]),
                           "--frames")
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    _assert_one_line_error(runner.invoke(app, ["sim", "field", "--frames", "1", "-o", str(out)]),
                           "not empty (use --overwrite)")
    assert (out / "keep.txt").read_text() == "precious"
    assert not list(out.glob("bag*"))


def test_cli_writes_an_episode_with_preview(tmp_path):
    cfg = tmp_path / "small.yaml"
    cfg.write_text("camera: {width_px: 96, height_px: 72}\n")
    out = tmp_path / "ep"
    result = runner.invoke(app, ["sim", "field", "--preset", "onion", "--frames", "2", "-o", str(out),
                                 "--preview", "-c", str(cfg)])
    assert result.exit_code == 0, result.output
    assert (out / layout.PREVIEW_FILE).is_file() and (out / layout.SCENE_FILE).is_file()
    result = runner.invoke(app, ["sim", "presets"])
    assert result.exit_code == 0 and "strawberry-slalom" in result.stdout and "unstructured" in result.stdout
