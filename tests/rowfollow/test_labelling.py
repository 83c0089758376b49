"""The labelling batch over a bag: poses from GNSS, frames it cannot label are skipped and
listed, user mistakes are one-line errors (exit 2)."""

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.config import AgrivisionConfig
from agrivision.errors import TopicNotFoundError
from agrivision.geometry import SE3, LocalENU, PinholeCamera
from agrivision.io.bags import BagWriter
from agrivision.io.masks import read_mask_png
from agrivision.io.rowmap import rowmap_from_arrays, write_rowmap_geojson
from agrivision.rowfollow.fieldmodel import FieldModel
from agrivision.rowfollow.labelling import LabelRunner
from agrivision.rowfollow.labels import LabelProjector

ORIGIN = LocalENU(59.66, 10.78, 95.0)
CAM = PinholeCamera(612.605, 612.605, 324.919, 238.484, 640, 480).scaled(80, 60)
T0 = 1_700_000_000_000_000_000
runner = CliRunner()


def _rowmap(shift_north=0.0):
    xs = np.arange(-5.0, 30.0, 1.0)
    rows = {i: np.stack([xs, np.full(xs.size, (i - 2) * 1.25 + shift_north), np.zeros(xs.size)], 1)
            for i in range(5)}
    return rowmap_from_arrays(rows, 0.6, origin=ORIGIN, lane_spacing_m=1.25)


def _bag(path: Path, gnss_gap=None, heading=True, heading_gap=None) -> Path:
    """A robot driving east along row 2 at 0.5 m/s, 0.1 m left of it, yawed 2 deg CCW."""
    with BagWriter(path, format="mcap") as bag:
        for k in range(13):  # images at 6 fps for 2 s
            t = T0 + int(k * 1e9 / 6)
            bag.write_camera_info("/camera/color/camera_info", t, CAM)
            bag.write_image("/camera/color/image_raw", t, np.zeros((60, 80, 3), np.uint8))
        for k in range(21):  # GNSS at 10 Hz
            ts = k / 10
            if gnss_gap and gnss_gap[0] < ts < gnss_gap[1]:
                continue
            lat, lon, alt = ORIGIN.to_geodetic([0.5 * ts, 0.1, 0.0])
            bag.write_navsatfix("/gnss/fix", T0 + int(ts * 1e9), float(lat), float(lon), float(alt))
            if heading and not (heading_gap and heading_gap[0] < ts < heading_gap[1]):
                bag.write_imu("/gnss/heading", T0 + int(ts * 1e9), SE3.from_rpy(yaw=np.radians(2.0)).quat)
    return path


def test_labels_follow_the_gnss_pose(tmp_path):
    run = LabelRunner(AgrivisionConfig(), _rowmap())
    source = run.source(_bag(tmp_path / "b"))
    labels = list(run.run(source))
    assert len(labels) == 13 and not run.skipped and not source.skipped
    expected = LabelProjector(CAM, AgrivisionConfig().mount.to_mount(), FieldModel()).project(
        0.1, np.radians(2.0))
    for lab in labels:
        assert lab.lateral_offset_m == pytest.approx(0.1, abs=1e-6)
        assert lab.heading_deviation_rad == pytest.approx(np.radians(2.0), abs=1e-9)
        assert lab.row_id == 2 and lab.source == "gnss"
        assert np.array_equal(lab.mask, expected)


def test_gnss_gap_frames_are_skipped_and_listed(tmp_path):
    run = LabelRunner(AgrivisionConfig(), _rowmap())
    source = run.source(_bag(tmp_path / "b", gnss_gap=(0.6, 1.5)))
    labels = list(run.run(source))
    # The gap from 0.6 s to 1.5 s (0.9 s > the 0.5 s sync limit) hides the images at 4/6 .. 8/6 s.
    assert [lab.index for lab in labels] == [0, 1, 2, 3, 9, 10, 11, 12]
    assert [s.index for s in source.skipped] == [4, 5, 6, 7, 8] and not run.skipped
    assert all("no pose from GNSS '/gnss/fix': pose gap" in s.reason for s in source.skipped)


def test_missing_heading_topic(tmp_path):
    with pytest.raises(TopicNotFoundError, match="/gnss/heading"):
        LabelRunner(AgrivisionConfig(), _rowmap()).source(_bag(tmp_path / "b", heading=False))


def test_cli_writes_masks_and_reports_a_far_row_map(tmp_path):
    bag = _bag(tmp_path / "b")
    near, far = tmp_path / "near.geojson", tmp_path / "far.geojson"
    write_rowmap_geojson(near, _rowmap())
    write_rowmap_geojson(far, _rowmap(shift_north=100.0))
    out = tmp_path / "labels"
    result = runner.invoke(app, ["label", str(bag), "--rowmap", str(near), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert read_mask_png(out / "masks" / "000000.png").shape == (60, 80)
    assert (out / "labels.csv").read_text().count("\n") == 14
    result = runner.invoke(app, ["label", str(bag), "--rowmap", str(far), "-o", str(tmp_path / "x")])
    assert result.exit_code == 2
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("agrivision: error:") and "no crop row within 1.25 m" in last
    result = runner.invoke(app, ["label", str(bag), "-o", str(tmp_path / "y")])
    assert result.exit_code == 2 and "row map" in result.stderr


def test_cli_guide_on_label_masks_and_bad_masks(tmp_path):
    bag = _bag(tmp_path / "b")
    rowmap = tmp_path / "rows.geojson"
    write_rowmap_geojson(rowmap, _rowmap())
    labels = tmp_path / "labels"
    assert runner.invoke(app, ["label", str(bag), "--rowmap", str(rowmap), "-o", str(labels)]).exit_code == 0
    calib = tmp_path / "cam.yaml"
    import yaml

    calib.write_text(yaml.safe_dump(CAM.to_camera_info_dict()))
    # A mask with a class outside {0, 1, 2} is skipped with its reason; the batch goes on.
    from agrivision.io.masks import write_mask_png

    write_mask_png(labels / "masks" / "999999.png", np.full((60, 80), 7, np.uint8))
    out = tmp_path / "guide"
    result = runner.invoke(app, ["guide", str(labels / "masks"), "--camera", str(calib), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "(999999, " in result.stderr and "class values [7]" in result.stderr
    rows = (out / "guidance.csv").read_text().strip().splitlines()[1:]
    assert len(rows) == 13
    # 80x60 masks: the 0.1 m / 2 deg pose of the robot is recovered roughly.
    offsets = [float(r.split(",")[3]) for r in rows if r.split(",")[4] == "1"]
    assert len(offsets) >= 10 and abs(np.median(offsets) - 0.1) < 0.03


def test_lever_arm_with_imu_roll(tmp_path):
    """A 1.5 m antenna mast on a base rolled 3 deg: the antenna sits 7.8 cm to the side. With
    the IMU roll the labeller puts the base back where it is; yaw alone cannot."""
    from agrivision.config import GnssConfig
    from agrivision.geometry import rpy_to_matrix

    roll, yaw, arm = np.radians(3.0), np.radians(2.0), np.array([0.0, 0.0, 1.5])
    path = tmp_path / "rolled"
    with BagWriter(path, format="mcap") as bag:
        for k in range(7):
            t = T0 + int(k * 1e9 / 6)
            bag.write_camera_info("/camera/color/camera_info", t, CAM)
            bag.write_image("/camera/color/image_raw", t, np.zeros((60, 80, 3), np.uint8))
        for k in range(12):
            ts = k / 10
            antenna = np.array([0.5 * ts, 0.1, 0.0]) + rpy_to_matrix(roll, 0.0, yaw) @ arm
            lat, lon, alt = ORIGIN.to_geodetic(antenna)
            stamp = T0 + int(ts * 1e9)
            bag.write_navsatfix("/gnss/fix", stamp, float(lat), float(lon), float(alt))
            bag.write_imu("/gnss/heading", stamp, SE3.from_rpy(yaw=yaw).quat)
            bag.write_imu("/imu/data", stamp, SE3.from_rpy(roll=roll, yaw=yaw).quat)
    config = AgrivisionConfig(gnss=GnssConfig(lever_arm_m=(0.0, 0.0, 1.5)))
    with_imu = LabelRunner(config, _rowmap(), attitude="imu").label(path)
    yaw_only = LabelRunner(config, _rowmap()).label(path)
    assert len(with_imu) == len(yaw_only) == 7
    assert all(abs(lab.lateral_offset_m - 0.1) < 1e-3 for lab in with_imu)
    assert all(abs(lab.roll_rad - roll) < 1e-6 for lab in with_imu)  # flat survey: IMU roll
    assert all(abs(lab.lateral_offset_m - 0.1) > 0.07 for lab in yaw_only)


def test_cli_lists_the_gnss_fixes_it_could_not_use(tmp_path):
    """Fixes without a heading on both sides within the sync limit are dropped by the GNSS track:
    listed in dropped.csv and counted on stderr, not silently ignored."""
    bag = _bag(tmp_path / "b", heading_gap=(0.35, 1.25))  # headings missing 0.4 .. 1.2 s
    rowmap = tmp_path / "rows.geojson"
    write_rowmap_geojson(rowmap, _rowmap())
    out = tmp_path / "labels"
    result = runner.invoke(app, ["label", str(bag), "--rowmap", str(rowmap), "-o", str(out)])
    assert result.exit_code == 0, result.output
    rows = (out / "dropped.csv").read_text().strip().splitlines()
    assert rows[0] == "source,stamp_ns,reason"
    # The fixes at 0.4 .. 1.2 s lie in the 1.0 s heading gap from 0.3 to 1.3 s (> 0.5 s): all nine listed.
    stamps = [int(r.split(",")[1]) for r in rows[1:]]
    assert stamps == [T0 + int(k / 10 * 1e9) for k in range(4, 13)]
    assert all("/gnss/fix" in r and "no GNSS heading: heading gap 1.000000 s" in r for r in rows[1:])
    assert "dropped 9 readings" in result.stderr
