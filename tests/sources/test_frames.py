"""The frame source (agrivision.sources.frames) on tiny bags and folders with analytic truth.

A robot moving at constant velocity and yaw rate: interpolated poses are exact to rounding.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agrivision.errors import BagError, DataFormatError, SyncError, TopicNotFoundError
from agrivision.io.bags import BagWriter
from agrivision.io.masks import write_image
from agrivision.io.sync import Trajectory
from agrivision.io.trajectories import write_tum
from agrivision.sources.frames import Frame, FrameSource, PoseSpec
from agrivision.sources.poses import trajectory_from_bag
from motion_truth import CAMERA, MS, T0, VELOCITY, YAW_RATE, truth, yaw_quat

IMAGE_TIMES_MS = list(range(0, 1000, 100))  # 0.0 ... 0.9 s
POSE_TIMES_MS = [150, 200, 250, 300, 350, 400, 650, 700, 750, 800, 850]  # gap 0.40-0.65 s
POSED_MS = [200, 300, 400, 700, 800]


def image_at(ms: int) -> np.ndarray:
    img = np.zeros((24, 32, 3), np.uint8)
    img[..., 0] = ms // 10
    return img


def write_drive(path: Path, pose_kind: str = "odometry", fmt: str | None = None,
                nan_fix_at_ms: int | None = None) -> None:
    with BagWriter(path, fmt) as bag:
        bag.write_camera_info("/cam/camera_info", T0, CAMERA, frame_id="cam_optical")
        for ms in IMAGE_TIMES_MS:
            # Receive 3 ms after the stamp: association must use the header stamp.
            bag.write_image("/cam/image", T0 + ms * MS, image_at(ms), frame_id="cam_optical",
                            receive_ns=T0 + ms * MS + 3 * MS)
        for ms in POSE_TIMES_MS:
            pos, yaw = truth(np.array([ms * 1e-3]))
            quat = yaw_quat(yaw)[0]
            if pose_kind == "odometry":
                bag.write_odometry("/odom", T0 + ms * MS, pos[0], quat, linear=VELOCITY)
            else:
                bag.write_pose("/odom", T0 + ms * MS, pos[0], quat, frame_id="map")
        for ms in range(0, 1000, 250):
            lat = float("nan") if ms == nan_fix_at_ms else 52.0 + ms * 1e-7
            bag.write_navsatfix("/gps/fix", T0 + ms * MS, lat, 13.0, 40.0)


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("frames") / "drive"
    write_drive(path)
    return path


@pytest.mark.parametrize(("pose_kind", "fmt", "name"), [
    ("odometry", "mcap", "drive"), ("pose", "sqlite3", "drive"), ("odometry", "rosbag1", "d.bag"),
])
def test_bag_frames_posed_and_skipped(tmp_path: Path, pose_kind: str, fmt: str, name: str) -> None:
    path = tmp_path / name
    write_drive(path, pose_kind, fmt)
    source = FrameSource(path, {"rgb": "/cam/image"}, camera_info={"rgb": "/cam/camera_info"},
                         pose=PoseSpec(topic="/odom"), max_gap_s=0.1)
    got = list(source)
    assert [f.stamp_ns for f in got] == [T0 + ms * MS for ms in POSED_MS]
    assert source.yielded == 5
    for frame in got:
        assert isinstance(frame, Frame)
        want_pos, want_yaw = truth(np.array([(frame.stamp_ns - T0) * 1e-9]))
        np.testing.assert_allclose(frame.pose.translation, want_pos[0], atol=1e-9, rtol=0)
        assert frame.pose.rpy[2] == pytest.approx(want_yaw[0], abs=1e-12)
        assert frame.camera("rgb") == CAMERA
        assert np.array_equal(frame.image("rgb"), image_at(int((frame.stamp_ns - T0) // MS)))
        assert frame.pose_frame_id == ("odom" if pose_kind == "odometry" else "map")
    skipped = {s.stamp_ns: s.reason for s in source.skipped}
    assert sorted(skipped) == [T0 + ms * MS for ms in (0, 100, 500, 600, 900)]
    assert [s.index for s in source.skipped] == [0, 1, 5, 6, 9]
    assert "before the first pose" in skipped[T0]
    assert "after the last pose" in skipped[T0 + 900 * MS]
    assert "pose gap 0.250000 s" in skipped[T0 + 500 * MS]


def test_frames_without_pose_yield_all(drive: Path) -> None:
    frames = list(FrameSource(drive, {"rgb": "/cam/image"}))
    assert len(frames) == len(IMAGE_TIMES_MS)
    assert [f.index for f in frames] == list(range(len(IMAGE_TIMES_MS)))
    assert all(f.pose is None and f.camera("rgb") is None and f.motion is None for f in frames)


def test_receive_time_source(drive: Path) -> None:
    source = FrameSource(drive, {"rgb": "/cam/image"}, pose=PoseSpec(topic="/odom"), max_gap_s=0.1,
                         time_source="receive")
    got = list(source)
    # Images are received 3 ms after their stamp, poses at their stamp: the 400 ms image now
    # falls 3 ms into the pose gap that starts at 400 ms.
    assert [f.stamp_ns for f in got] == [T0 + (ms + 3) * MS for ms in (200, 300, 700, 800)]
    assert T0 + 403 * MS in [s.stamp_ns for s in source.skipped]


def test_motion_is_since_the_previous_yielded_frame(drive: Path) -> None:
    # Odometry over 0.15-0.85 s with a gap: frames at 0.2, 0.3, 0.4, 0.7, 0.8 s are yielded;
    # the motion of the 0.7 s frame spans 0.4 -> 0.7 s (the skipped 0.5 / 0.6 s included).
    source = FrameSource(drive, {"rgb": "/cam/image"}, odometry_topic="/odom", max_gap_s=0.1)
    got = list(source)
    assert got[0].motion is None
    for prev, cur in zip(got[:-1], got[1:], strict=True):
        expected = prev.odometry.inverse() @ cur.odometry
        np.testing.assert_allclose(cur.motion.matrix, expected.matrix, atol=1e-12)
        dt = (cur.stamp_ns - prev.stamp_ns) * 1e-9
        assert cur.motion.rpy[2] == pytest.approx(YAW_RATE * dt, abs=1e-9)
    assert [round((f.stamp_ns - T0) / MS) for f in got] == POSED_MS
    assert np.linalg.norm(got[3].motion.translation) == pytest.approx(np.linalg.norm(VELOCITY) * 0.3,
                                                                     rel=1e-9)


def test_partner_images_matched_within_the_offset(tmp_path: Path) -> None:
    path = tmp_path / "stereo"
    with BagWriter(path) as bag:
        for ms in (0, 100, 200, 300):
            bag.write_image("/left", T0 + ms * MS, image_at(ms))
            if ms != 200:  # the right image of 200 ms is missing, that of 300 ms is 5 ms late
                bag.write_image("/right", T0 + (ms + (5 if ms == 300 else 0)) * MS, image_at(ms + 1))
    source = FrameSource(path, {"rgb": "/left", "right": "/right"}, max_image_offset_s=0.01)
    got = list(source)
    assert [round((f.stamp_ns - T0) / MS) for f in got] == [0, 100, 300]
    for f in got:
        ms = round((f.stamp_ns - T0) / MS)
        assert np.array_equal(f.image("right"), image_at(ms + 1))
    assert [(s.index, s.reason) for s in source.skipped] == [
        (2, "no right image within 0.01 s of the rgb image")]


def test_nan_fix_dropped_and_gnss_poses(tmp_path: Path) -> None:
    from agrivision.geometry.geodesy import LocalENU

    gnss = tmp_path / "gnss"
    with BagWriter(gnss) as bag:
        for ms in IMAGE_TIMES_MS:
            bag.write_image("/cam/image", T0 + ms * MS, image_at(ms))
        for ms in range(0, 1000, 50):
            lat = float("nan") if ms == 500 else 52.0 + ms * 1e-8
            bag.write_navsatfix("/gps/fix", T0 + ms * MS, lat, 13.0, 40.0)
            bag.write_imu("/gps/heading", T0 + ms * MS, yaw_quat(np.array(0.3)))
    origin = LocalENU(52.0, 13.0, 40.0)
    source = FrameSource(gnss, {"rgb": "/cam/image"}, max_gap_s=0.2,
                         pose=PoseSpec(gnss_topic="/gps/fix", heading_topic="/gps/heading", origin=origin))
    got = list(source)
    assert len(got) == 10  # the NaN fix is bridged: its neighbours are 0.1 s apart
    assert [(d.source, d.stamp_ns) for d in source.dropped] == [("/gps/fix", T0 + 500 * MS)]
    north = origin.to_enu([52.0 + 700 * 1e-8], [13.0], [40.0])[0]
    frame = got[7]
    np.testing.assert_allclose(frame.pose.translation[:2], north[:2], atol=1e-6)
    assert frame.pose.rpy[2] == pytest.approx(0.3, abs=1e-9)


def test_camera_size_mismatch_is_a_skipped_frame(tmp_path: Path) -> None:
    path = tmp_path / "mismatch"
    with BagWriter(path) as bag:
        bag.write_camera_info("/cam/camera_info", T0, CAMERA)
        bag.write_image("/cam/image", T0 + MS, np.zeros((30, 40, 3), np.uint8))
        bag.write_image("/cam/image", T0 + 2 * MS, np.zeros((24, 32, 3), np.uint8))
    source = FrameSource(path, {"rgb": "/cam/image"}, camera_info={"rgb": "/cam/camera_info"})
    assert [f.index for f in source] == [1]
    reason = source.skipped[0].reason
    assert "40x30" in reason and "32x24" in reason


def test_topic_errors(drive: Path) -> None:
    with pytest.raises(TopicNotFoundError, match="'/cam/missing' not found"):
        FrameSource(drive, {"rgb": "/cam/missing"})
    with pytest.raises(TopicNotFoundError, match="'/nope' not found"):
        FrameSource(drive, {"rgb": "/cam/image"}, pose=PoseSpec(topic="/nope"))
    with pytest.raises(BagError, match="'/odom' \\(rgb\\) is nav_msgs/msg/Odometry; expected"):
        FrameSource(drive, {"rgb": "/odom"})
    with pytest.raises(BagError, match="expected a pose topic"):
        FrameSource(drive, {"rgb": "/cam/image"}, pose=PoseSpec(topic="/gps/fix"))
    with pytest.raises(SyncError, match="one pose source"):
        PoseSpec(topic="/odom", trajectory_file=Path("t.txt"))
    with pytest.raises(DataFormatError, match="does not exist"):
        FrameSource(drive / "nothing", {"rgb": "."})


def test_episode_folder_reads_its_bag(tmp_path: Path) -> None:
    episode = tmp_path / "episode"
    write_drive(episode / "bag")
    assert len(list(FrameSource(episode, {"rgb": "/cam/image"}))) == len(IMAGE_TIMES_MS)


def test_image_folder_with_trajectory_and_a_corrupt_file(tmp_path: Path) -> None:
    folder = tmp_path / "images"
    stamps_s = [1_700_000_000.0 + 0.1 * k for k in range(4)]
    for k, t in enumerate(stamps_s):
        write_image(folder / f"{t:.6f}.png", image_at(10 * k))
    (folder / f"{stamps_s[-1] + 0.1:.6f}.png").write_bytes(b"not a png")
    times = np.array([0.0, 0.5])
    pos, yaw = truth(times)
    traj = Trajectory.from_stamps_ns(T0 + np.round(times * 1e9).astype(np.int64), pos, yaw_quat(yaw))
    write_tum(tmp_path / "poses.txt", traj)
    source = FrameSource(folder, {"rgb": "."}, cameras={"rgb": CAMERA},
                         pose=PoseSpec(trajectory_file=tmp_path / "poses.txt"))
    got = list(source)
    assert [f.name for f in got] == [f"{t:.6f}" for t in stamps_s]
    for f in got:
        want, _ = truth(np.array([(f.stamp_ns - T0) * 1e-9]))
        np.testing.assert_allclose(f.pose.translation, want[0], atol=1e-6)
        assert f.camera("rgb") == CAMERA
    assert len(source.skipped) == 1 and source.skipped[0].index == 4
    assert "1700000000.400000.png: not a readable image" in source.skipped[0].reason


def test_trajectory_from_bag(drive: Path) -> None:
    traj = trajectory_from_bag(drive, "/odom")
    assert len(traj) == len(POSE_TIMES_MS)
    assert traj.epoch_ns == T0 + 150 * MS
    assert np.array_equal(traj.times_ns, [T0 + ms * MS for ms in POSE_TIMES_MS])
    assert traj.frame_id == "odom" and traj.child_frame_id == "base_link"
    with pytest.raises(BagError, match="expected a pose topic"):
        trajectory_from_bag(drive, "/cam/image")


@pytest.mark.parametrize("fmt", ["mcap", "rosbag1"])
def test_tf_chain_poses_frames(tmp_path: Path, fmt: str) -> None:
    """map -> odom (static, 1 m north, turned 90 deg) -> base_link (moving, 20 Hz): the frame
    pose is the composed chain at the image stamp."""
    from agrivision.geometry.transforms import SE3

    path = tmp_path / ("tf.bag" if fmt == "rosbag1" else "tf")
    map_odom = SE3.from_rpy(yaw=np.pi / 2)
    map_odom = SE3(map_odom.rotation, np.array([0.0, 1.0, 0.0]))
    with BagWriter(path, fmt) as bag:
        bag.write_tf("/tf_static", T0, "map", "odom", map_odom.translation, map_odom.quat)
        for ms in range(0, 1000, 50):
            pos, yaw = truth(np.array([ms * 1e-3]))
            bag.write_tf("/tf", T0 + ms * MS, "odom", "base_link", pos[0], yaw_quat(yaw)[0])
        for ms in (120, 480, 990):
            bag.write_image("/cam/image", T0 + ms * MS, image_at(ms))
    source = FrameSource(path, {"rgb": "/cam/image"}, pose=PoseSpec(tf_frames=("map", "base_link")),
                         max_gap_s=0.1)
    got = list(source)
    assert [round((f.stamp_ns - T0) / MS) for f in got] == [120, 480]  # 990 ms: after the last TF
    assert "after the last pose" in source.skipped[0].reason
    for f in got:
        pos, yaw = truth(np.array([(f.stamp_ns - T0) * 1e-9]))
        expected = map_odom @ SE3(SE3.from_rpy(yaw=float(yaw[0])).rotation, pos[0])
        np.testing.assert_allclose(f.pose.matrix, expected.matrix, atol=1e-9)
        assert f.pose_frame_id == "map"
    # The inverse direction walks the same edges backwards. It is interpolated between the 50 ms
    # TF samples as base_link -> map, which is not exactly the inverse of interpolating
    # map -> base_link on a turning robot: 0.6 mm here.
    back = list(FrameSource(path, {"rgb": "/cam/image"}, pose=PoseSpec(tf_frames=("base_link", "map")),
                            max_gap_s=0.1))
    np.testing.assert_allclose((back[0].pose @ got[0].pose).matrix, np.eye(4), atol=1e-3)
    with pytest.raises(SyncError, match="no chain of transforms from 'map' to 'camera'"):
        FrameSource(path, {"rgb": "/cam/image"}, pose=PoseSpec(tf_frames=("map", "camera")))


def test_folder_roles_read_as_their_sensors_and_in_numeric_order(tmp_path: Path) -> None:
    """A NIR folder with depth/ beside it: NIR as one band, depth PNGs as millimetres -> metres
    (0 = no return), files in numeric order, frame numbers as stamps (a gap stays a gap)."""
    from PIL import Image

    nir, depth = tmp_path / "nir", tmp_path / "nir" / "depth"
    depth.mkdir(parents=True)
    for number in (2, 10, 3):
        write_image(nir / f"{number}.png", np.full((24, 32, 3), number, np.uint8))
        mm = np.full((24, 32), 1000 + number, np.uint16)
        mm[0, 0] = 0
        Image.fromarray(mm).save(depth / f"{number}.png")
    got = list(FrameSource(nir, {"nir": ".", "depth": "depth"}, fps=10.0))
    assert [f.name for f in got] == ["2", "3", "10"]
    assert [f.stamp_ns for f in got] == [200_000_000, 300_000_000, 1_000_000_000]
    frame = got[2]
    assert frame.image("nir").shape == (24, 32) and frame.image("nir")[5, 5] == 10
    d = frame.image("depth")
    assert d.dtype == np.float32 and np.isnan(d[0, 0]) and d[5, 5] == pytest.approx(1.010)


def test_duplicate_gnss_fix_stamps_are_kept_once(tmp_path: Path) -> None:
    from agrivision.geometry.geodesy import LocalENU

    bag = tmp_path / "dup"
    origin = LocalENU(52.0, 13.0, 40.0)
    with BagWriter(bag) as writer:
        for ms in IMAGE_TIMES_MS:
            writer.write_image("/cam/image", T0 + ms * MS, image_at(ms))
        for ms in range(0, 1000, 50):
            for _ in range(2 if ms == 300 else 1):  # a driver that publishes one fix twice
                writer.write_navsatfix("/gps/fix", T0 + ms * MS, 52.0, 13.0, 40.0)
            writer.write_imu("/gps/heading", T0 + ms * MS, yaw_quat(np.array(0.1)))
    got = list(FrameSource(bag, {"rgb": "/cam/image"}, max_gap_s=0.2,
                           pose=PoseSpec(gnss_topic="/gps/fix", heading_topic="/gps/heading", origin=origin)))
    assert len(got) == len(IMAGE_TIMES_MS)
