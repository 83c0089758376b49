"""Round trips and error paths of agrivision.io.bags on tiny bags written into tmp_path.

Every comparison is exact (``np.array_equal`` / ``==``) except JPEG, which is lossy: there
the tolerance is stated in the test.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from agrivision.errors import BagError, DataFormatError, TopicNotFoundError
from agrivision.geometry.camera import PinholeCamera
from agrivision.io.bags import (
    BagReader,
    BagWriter,
    CameraInfoMsg,
    GnssFix,
    ImageMsg,
    ImuSample,
    PoseSample,
    bag_info,
    decode_compressed_depth,
    decode_image,
    encode_compressed_depth,
    encode_image,
    format_bag_info,
)

T0 = 1_700_000_000_000_000_000  # ns since the epoch
MS = 1_000_000
FORMATS = [("mcap", "drive"), ("sqlite3", "drive"), ("rosbag1", "drive.bag")]
FORMAT_IDS = [f for f, _ in FORMATS]

CAMERA = PinholeCamera(fx=120.5, fy=121.25, cx=15.5, cy=11.75, width=32, height=24,
                       distortion=(-0.12, 0.03, 0.001, -0.002, 0.0005))


def _images(rng: np.random.Generator) -> dict[str, np.ndarray]:
    depth = rng.uniform(0.3, 8.0, (24, 32)).astype(np.float32)
    depth[0, 0] = np.nan  # no return
    depth[0, 1] = 0.0
    return {
        "rgb": rng.integers(0, 256, (24, 32, 3), dtype=np.uint8),
        "bgr": rng.integers(0, 256, (24, 32, 3), dtype=np.uint8),
        "mono8": rng.integers(0, 256, (24, 32), dtype=np.uint8),
        "mono16": rng.integers(0, 65536, (24, 32), dtype=np.uint16),
        "depth32": depth,
        "depth16": rng.integers(0, 10000, (24, 32), dtype=np.uint16),
        "png_rgb": rng.integers(0, 256, (24, 32, 3), dtype=np.uint8),
        "png_mono": rng.integers(0, 256, (24, 32), dtype=np.uint8),
    }


def _smooth_rgb() -> np.ndarray:
    v, u = np.mgrid[0:24, 0:32]
    return np.stack([u * 8, v * 10, 255 - u * 4], axis=-1).astype(np.uint8)


def write_everything(path: Path, fmt: str) -> dict[str, np.ndarray]:
    """One message of every supported type; two are received 5 ms after their stamps."""
    img = _images(np.random.default_rng(7))
    rx = 5 * MS
    with BagWriter(path, fmt) as bag:
        bag.write_image("/cam/rgb", T0, img["rgb"], frame_id="cam_optical", receive_ns=T0 + rx)
        bag.write_image("/cam/bgr", T0 + 1, img["bgr"], encoding="bgr8")
        bag.write_image("/cam/mono8", T0 + 2, img["mono8"])
        bag.write_image("/cam/mono16", T0 + 3, img["mono16"])
        bag.write_image("/depth/m", T0 + 4, img["depth32"], frame_id="depth_optical")
        bag.write_image("/depth/mm", T0 + 5, img["depth16"], encoding="16UC1")
        bag.write_compressed_image("/cam/png", T0 + 6, img["png_rgb"], fmt="png")
        bag.write_compressed_image("/cam/png_mono", T0 + 7, img["png_mono"], fmt="png")
        bag.write_compressed_image("/cam/jpeg", T0 + 8, _smooth_rgb(), fmt="jpeg")
        bag.write_compressed_depth("/depth/m/compressedDepth", T0 + 8, img["depth32"])
        bag.write_compressed_depth("/depth/mm/compressedDepth", T0 + 8, img["depth16"])
        bag.write_camera_info("/cam/camera_info", T0 + 9, CAMERA, frame_id="cam_optical")
        bag.write_navsatfix("/gps/fix", T0 + 10, 52.123456789, 13.987654321, 41.25,
                            covariance=np.diag([0.01, 0.02, 0.09]), status=2, frame_id="gps")
        bag.write_imu("/imu", T0 + 11, (0.0, 0.0, 0.38268343236508984, 0.9238795325112867),
                      angular_velocity=(0.01, -0.02, 0.3),
                      linear_acceleration=(0.1, 0.2, 9.81),
                      orientation_covariance=np.diag([1e-4, 2e-4, 3e-4]), frame_id="imu_link")
        bag.write_imu("/imu_gyro_only", T0 + 12, None, angular_velocity=(1.0, 2.0, 3.0))
        bag.write_odometry("/odom", T0 + 13, (1.5, -2.25, 0.125), (0.0, 0.0, 0.6, 0.8),
                           linear=(0.9, 0.0, 0.0), angular=(0.0, 0.0, 0.15))
        bag.write_pose("/pose", T0 + 14, (10.0, 20.0, 0.5), (0.0, 0.0, -0.6, 0.8),
                       frame_id="map", receive_ns=T0 + 14 + rx)
    return img


@pytest.fixture(params=FORMATS, ids=FORMAT_IDS)
def everything(request: pytest.FixtureRequest, tmp_path: Path):
    fmt, name = request.param
    path = tmp_path / name
    img = write_everything(path, fmt)
    with BagReader(path) as bag:
        ordered = list(bag.messages())
        storage = bag.storage
    return fmt, storage, ordered, img


def _by_topic(everything):
    fmt, storage, ordered, img = everything
    return fmt, storage, {r.topic: r for r in ordered}, img


def test_round_trip_images(everything) -> None:
    _, _, rec, img = _by_topic(everything)
    rgb = rec["/cam/rgb"]
    assert isinstance(rgb, ImageMsg)
    assert rgb.encoding == "rgb8" and rgb.frame_id == "cam_optical"
    assert rgb.timestamp_ns == T0 and rgb.receive_ns == T0 + 5 * MS
    assert rgb.image.dtype == np.uint8 and np.array_equal(rgb.image, img["rgb"])
    assert rec["/cam/bgr"].encoding == "bgr8"
    assert np.array_equal(rec["/cam/bgr"].image, img["bgr"])  # back in RGB order
    for topic, key, dtype in [("/cam/mono8", "mono8", np.uint8),
                              ("/cam/mono16", "mono16", np.uint16),
                              ("/depth/mm", "depth16", np.uint16)]:
        out = rec[topic].image
        assert out.dtype == dtype and out.shape == (24, 32)
        assert np.array_equal(out, img[key])
    assert rec["/depth/mm"].encoding == "16UC1"
    depth = rec["/depth/m"]
    assert depth.encoding == "32FC1" and depth.image.dtype == np.float32
    assert np.array_equal(depth.image, img["depth32"], equal_nan=True)
    assert rec["/cam/rgb"].compressed_format is None


def test_round_trip_compressed(everything) -> None:
    _, _, rec, img = _by_topic(everything)
    png = rec["/cam/png"]
    assert png.compressed_format == "rgb8; png compressed bgr8"
    assert png.encoding == "rgb8" and np.array_equal(png.image, img["png_rgb"])
    assert np.array_equal(rec["/cam/png_mono"].image, img["png_mono"])
    jpeg = rec["/cam/jpeg"].image
    assert jpeg.shape == (24, 32, 3)
    # JPEG is lossy: on a smooth gradient at quality 95 the mean error stays below 2 levels.
    assert np.mean(np.abs(jpeg.astype(int) - _smooth_rgb().astype(int))) < 2.0


def test_round_trip_compressed_depth(everything) -> None:
    _, _, rec, img = _by_topic(everything)
    mm = rec["/depth/mm/compressedDepth"]
    assert mm.compressed_format == "16UC1; compressedDepth png" and mm.encoding == "16UC1"
    assert np.array_equal(mm.image, img["depth16"])  # PNG of raw millimetres: lossless
    m = rec["/depth/m/compressedDepth"]
    assert m.encoding == "32FC1" and m.image.dtype == np.float32
    truth = img["depth32"]
    valid = np.isfinite(truth) & (truth > 0)
    assert np.array_equal(np.isnan(m.image), ~valid)  # NaN and 0 come back as NaN (no return)
    # 16-bit inverse depth with z0 = 100: one step is z^2 / 10100 m, so the truncation error
    # stays below that (1 cm at 8 m, the farthest depth here).
    step = truth[valid] ** 2 / 10100.0
    assert np.all(np.abs(m.image[valid] - truth[valid]) <= step * 1.001)


def test_compressed_depth_layout_known_values() -> None:
    """The image_transport layout built by hand (ConfigHeader <i f f> + 16-bit PNG) decodes to
    the depths the transport defines: z = A / (q - B)."""
    import cv2

    a, b = 100.0 * 101.0, 1.0 - 100.0 * 101.0 / 10.0  # z0 = 100, depth_max = 10 m
    q = np.array([[9091, 0], [int(a / 2.5 + b), 65535]], np.uint16)  # 1 m, none, 2.5 m, nearest
    ok, png = cv2.imencode(".png", q)
    assert ok
    data = np.frombuffer(struct.pack("<iff", 0, a, b) + png.tobytes(), np.uint8)
    depth, enc = decode_compressed_depth("32FC1; compressedDepth png", data)
    assert enc == "32FC1"
    assert depth[0, 0] == pytest.approx(1.0, abs=1e-6) and np.isnan(depth[0, 1])
    assert depth[1, 0] == pytest.approx(2.5, abs=1e-3)
    assert depth[1, 1] == pytest.approx(a / (65535 - b), rel=1e-6)  # 0.1515 m
    # Our encoder writes the same bytes for the same depths (header, then the PNG of q).
    fmt, ours = encode_compressed_depth(np.array([[1.0, np.nan], [2.5, 20.0]], np.float32))
    assert fmt == "32FC1; compressedDepth png"
    assert struct.unpack("<iff", ours[:12].tobytes()) == (0, pytest.approx(a), pytest.approx(b))
    stored = cv2.imdecode(ours[12:], cv2.IMREAD_UNCHANGED)
    assert stored.tolist() == [[9091, 0], [int(a / 2.5 + b), 0]]  # beyond depth_max: none
    # The older transport wrote format "32FC1; compressedDepth" (png implied).
    assert np.array_equal(decode_compressed_depth("32FC1; compressedDepth", data)[0], depth, equal_nan=True)


@pytest.mark.parametrize(("fmt", "data", "match"), [
    ("32FC1; compressedDepth rvl", b"\0" * 20, "codec 'rvl'"),
    ("32FC1; compresseddepth RVL", b"\0" * 20, "codec 'rvl'"),
    ("8UC3; compressedDepth png", b"\0" * 20, "encoding '8UC3'"),
    ("32FC1; compressedDepth png", b"\0" * 8, "cannot decode compressedDepth"),
    ("32FC1; compressedDepth png", b"\0" * 12 + b"not a png", "cannot decode compressedDepth"),
])
def test_compressed_depth_bad_data(fmt: str, data: bytes, match: str) -> None:
    with pytest.raises(BagError, match=match):
        decode_compressed_depth(fmt, np.frombuffer(data, np.uint8), "/depth")


def test_compressed_depth_encoder_rejects_bad_input() -> None:
    with pytest.raises(BagError, match="float32 m or uint16 mm"):
        encode_compressed_depth(np.zeros((4, 4), np.float64))
    with pytest.raises(BagError, match="must be > 0"):
        encode_compressed_depth(np.ones((4, 4), np.float32), depth_max_m=0.0)


def test_round_trip_camera_info(everything) -> None:
    _, _, rec, _ = _by_topic(everything)
    info = rec["/cam/camera_info"]
    assert isinstance(info, CameraInfoMsg)
    assert info.camera == CAMERA
    assert info.frame_id == "cam_optical" and info.timestamp_ns == T0 + 9


def test_round_trip_navsatfix(everything) -> None:
    _, _, rec, _ = _by_topic(everything)
    fix = rec["/gps/fix"]
    assert isinstance(fix, GnssFix)
    assert (fix.lat, fix.lon, fix.alt) == (52.123456789, 13.987654321, 41.25)
    assert fix.status == 2 and fix.service == 1 and fix.covariance_type == 3
    assert np.array_equal(fix.covariance, np.diag([0.01, 0.02, 0.09]))
    assert fix.frame_id == "gps" and fix.timestamp_ns == T0 + 10


def test_round_trip_imu(everything) -> None:
    _, _, rec, _ = _by_topic(everything)
    imu = rec["/imu"]
    assert isinstance(imu, ImuSample)
    assert np.array_equal(imu.quat_xyzw, [0.0, 0.0, 0.38268343236508984, 0.9238795325112867])
    assert np.array_equal(imu.angular_velocity, [0.01, -0.02, 0.3])
    assert np.array_equal(imu.linear_acceleration, [0.1, 0.2, 9.81])
    assert np.array_equal(imu.orientation_covariance, np.diag([1e-4, 2e-4, 3e-4]))
    assert imu.frame_id == "imu_link"
    gyro = rec["/imu_gyro_only"]
    assert gyro.quat_xyzw is None and gyro.linear_acceleration is None
    assert np.array_equal(gyro.angular_velocity, [1.0, 2.0, 3.0])


def test_round_trip_odometry_and_pose(everything) -> None:
    _, _, rec, _ = _by_topic(everything)
    odom = rec["/odom"]
    assert isinstance(odom, PoseSample)
    assert odom.msgtype == "nav_msgs/msg/Odometry"
    assert np.array_equal(odom.position, [1.5, -2.25, 0.125])
    assert np.array_equal(odom.quat_xyzw, [0.0, 0.0, 0.6, 0.8])
    assert odom.frame_id == "odom" and odom.child_frame_id == "base_link"
    assert np.array_equal(odom.linear, [0.9, 0.0, 0.0])
    assert np.array_equal(odom.angular, [0.0, 0.0, 0.15])
    assert np.allclose(odom.se3.translation, [1.5, -2.25, 0.125])
    pose = rec["/pose"]
    assert pose.msgtype == "geometry_msgs/msg/PoseStamped"
    assert np.array_equal(pose.position, [10.0, 20.0, 0.5])
    assert np.array_equal(pose.quat_xyzw, [0.0, 0.0, -0.6, 0.8])
    assert pose.frame_id == "map" and pose.child_frame_id == ""
    assert pose.linear is None and pose.angular is None
    assert pose.timestamp_ns == T0 + 14 and pose.receive_ns == T0 + 14 + 5 * MS


def test_messages_in_receive_order_and_storage(everything) -> None:
    fmt, storage, ordered, _ = everything
    assert storage == fmt
    assert len(ordered) == 17
    receive = [r.receive_ns for r in ordered]
    assert receive == sorted(receive)
    assert ordered[0].topic == "/cam/bgr" and ordered[-1].topic == "/pose"


@pytest.mark.parametrize(("fmt", "name"), FORMATS, ids=FORMAT_IDS)
def test_bag_info_counts_rates_duration(tmp_path: Path, fmt: str, name: str) -> None:
    path = tmp_path / name
    frame = np.zeros((4, 5), np.uint8)
    with BagWriter(path, fmt) as bag:
        for i in range(11):  # 10 Hz for 1.0 s
            bag.write_image("/cam/image", T0 + i * 100 * MS, frame)
        for i in range(6):  # 5 Hz for 1.0 s
            bag.write_navsatfix("/gps/fix", T0 + i * 200 * MS, 52.0, 13.0, 40.0)
        bag.write_camera_info("/cam/camera_info", T0 + 500 * MS, CAMERA)
    info = bag_info(path)
    assert info.storage == fmt
    assert info.message_count == 18
    assert info.start_ns == T0 and info.end_ns == T0 + 1000 * MS
    assert info.duration_s == pytest.approx(1.0, abs=1e-12)
    assert [t.name for t in info.topics] == ["/cam/camera_info", "/cam/image", "/gps/fix"]
    assert info.topic("/cam/image").count == 11
    assert info.topic("/cam/image").msgtype == "sensor_msgs/msg/Image"
    assert info.topic("/cam/image").frequency_hz == pytest.approx(10.0, rel=1e-12)
    assert info.topic("/gps/fix").frequency_hz == pytest.approx(5.0, rel=1e-12)
    assert info.topic("/cam/camera_info").frequency_hz is None
    assert info.size_bytes > 0
    text = format_bag_info(info)
    assert "Messages:          18" in text
    assert "Duration:          1.000000000s" in text
    assert "/cam/image" in text and "10.00 Hz" in text and "sensor_msgs/msg/NavSatFix" in text
    with pytest.raises(TopicNotFoundError, match="/nope"):
        info.topic("/nope")


def test_reader_accepts_storage_file_inside_rosbag2_dir(tmp_path: Path) -> None:
    path = tmp_path / "run"
    with BagWriter(path) as bag:  # default format: mcap
        bag.write_pose("/pose", T0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    with BagReader(path / "run.mcap") as bag:
        assert bag.path == path and bag.storage == "mcap"
        assert bag.topic_names == ["/pose"]
        assert bag.start_ns == bag.end_ns == T0 and bag.duration_s == 0.0


def test_read_camera_info_returns_first(tmp_path: Path) -> None:
    path = tmp_path / "cal.bag"
    other = PinholeCamera(200.0, 200.0, 16.0, 12.0, 32, 24)
    with BagWriter(path) as bag:  # .bag -> rosbag1
        bag.write_camera_info("/cam/camera_info", T0, CAMERA, frame_id="cam")
        bag.write_camera_info("/cam/camera_info", T0 + MS, other, frame_id="cam")
        bag.write_pose("/pose", T0, (0, 0, 0), (0, 0, 0, 1))
    with BagReader(path) as bag:
        assert bag.storage == "rosbag1"
        first = bag.read_camera_info("/cam/camera_info")
        assert first.camera == CAMERA and first.frame_id == "cam"
        with pytest.raises(BagError, match="expected sensor_msgs/msg/CameraInfo"):
            bag.read_camera_info("/pose")


# ---------------------------------------------------------------- image codec details
def test_decode_image_handles_row_padding_and_big_endian() -> None:
    values = np.arange(12, dtype=np.uint16).reshape(3, 4) * 1000
    rows = values.astype(">u2").view(np.uint8).reshape(3, 8)
    padded = np.concatenate([rows, np.full((3, 4), 0xEE, np.uint8)], axis=1)  # step 12
    msg = SimpleNamespace(height=3, width=4, encoding="mono16", is_bigendian=1, step=12,
                          data=padded.reshape(-1))
    image, enc = decode_image(msg)
    assert enc == "mono16" and image.dtype == np.uint16
    assert np.array_equal(image, values)


def test_decode_image_rejects_short_data() -> None:
    msg = SimpleNamespace(height=3, width=4, encoding="rgb8", is_bigendian=0, step=12,
                          data=np.zeros(20, np.uint8))
    with pytest.raises(BagError, match="needs 12 bytes per row"):
        decode_image(msg, "/cam/image")


def test_decode_bgra_drops_alpha() -> None:
    bgra = np.array([[[1, 2, 3, 255], [4, 5, 6, 0]]], np.uint8)
    msg = SimpleNamespace(height=1, width=2, encoding="bgra8", is_bigendian=0, step=8,
                          data=bgra.reshape(-1))
    image, _ = decode_image(msg)
    assert np.array_equal(image, [[[3, 2, 1], [6, 5, 4]]])


def test_encode_image_checks_dtype_and_shape() -> None:
    with pytest.raises(BagError, match="expects dtype uint16"):
        encode_image(np.zeros((2, 2), np.uint8), "16UC1")
    with pytest.raises(BagError, match="cannot infer"):
        encode_image(np.zeros((2, 2), np.float64))
    with pytest.raises(BagError, match="expects \\(H, W, 3\\)"):
        encode_image(np.zeros((2, 2), np.uint8), "rgb8")


# ---------------------------------------------------------------- writer behaviour
def test_writer_refuses_existing_path(tmp_path: Path) -> None:
    (tmp_path / "existing").mkdir()
    (tmp_path / "existing.bag").write_bytes(b"x")
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "existing")
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "existing.bag", "rosbag1")
    assert (tmp_path / "existing.bag").read_bytes() == b"x"


@pytest.mark.parametrize(("fmt", "name"), FORMATS, ids=FORMAT_IDS)
def test_writer_removes_partial_output_on_error(tmp_path: Path, fmt: str, name: str) -> None:
    path = tmp_path / name
    with pytest.raises(RuntimeError, match="boom"), BagWriter(path, fmt) as bag:
        bag.write_pose("/pose", T0, (0, 0, 0), (0, 0, 0, 1))
        assert not path.exists()  # written beside the target, renamed at close
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="must end in .bag"):
        BagWriter(tmp_path / "x", "rosbag1")
    with pytest.raises(BagError, match="format 'zip' unknown"):
        BagWriter(tmp_path / "x", "zip")  # type: ignore[arg-type]
    with BagWriter(tmp_path / "y") as bag, pytest.raises(BagError, match="cannot write a"):
        bag.write_pose("/topic", T0, (0, 0, 0), (0, 0, 0, 1))
        bag.write_imu("/topic", T0, (0, 0, 0, 1))
    with pytest.raises(BagError, match="not open"):
        BagWriter(tmp_path / "z").write_pose("/p", T0, (0, 0, 0), (0, 0, 0, 1))


# ---------------------------------------------------------------- reader errors
def test_missing_path_names_it(tmp_path: Path) -> None:
    missing = tmp_path / "no_such_bag"
    with pytest.raises(BagError, match="no_such_bag: bag not found"):
        BagReader(missing)
    with pytest.raises(BagError, match="no_such_bag"):
        bag_info(missing)


@pytest.mark.parametrize(("fmt", "name"), FORMATS, ids=FORMAT_IDS)
def test_missing_topic_names_topic_bag_and_available(tmp_path: Path, fmt: str, name: str) -> None:
    path = tmp_path / name
    with BagWriter(path, fmt) as bag:
        bag.write_pose("/pose", T0, (0, 0, 0), (0, 0, 0, 1))
        bag.write_imu("/imu", T0, (0, 0, 0, 1))
    with BagReader(path) as bag, pytest.raises(TopicNotFoundError) as err:
        list(bag.messages(["/camera/image_raw"]))
    msg = str(err.value)
    assert "'/camera/image_raw' not found" in msg and str(path) in msg
    assert "available topics: /imu, /pose" in msg


def test_corrupt_rosbag1_file(tmp_path: Path) -> None:
    path = tmp_path / "garbage.bag"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, np.uint8).tobytes())
    with pytest.raises(BagError, match="garbage.bag: cannot open bag file") as err:
        BagReader(path).open()
    assert err.value.__cause__ is not None


def test_truncated_rosbag1_file(tmp_path: Path) -> None:
    path = tmp_path / "short.bag"
    with BagWriter(path) as bag:
        for i in range(5):
            bag.write_image("/img", T0 + i * MS, np.full((20, 30), i, np.uint8))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match="short.bag"):
        with BagReader(path) as reader:
            list(reader.messages())


@pytest.mark.parametrize("fmt", ["mcap", "sqlite3"])
@pytest.mark.parametrize("damage", ["garbage", "truncate"])
def test_corrupt_rosbag2_storage_file(tmp_path: Path, fmt: str, damage: str) -> None:
    path = tmp_path / "run"
    with BagWriter(path, fmt) as bag:
        for i in range(5):
            bag.write_image("/img", T0 + i * MS, np.full((20, 30), i, np.uint8))
    storage = path / ("run.mcap" if fmt == "mcap" else "run.db3")
    data = storage.read_bytes()
    if damage == "garbage":
        noise = np.random.default_rng(1).integers(0, 256, len(data), np.uint8)
        storage.write_bytes(noise.tobytes())
    else:
        storage.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=str(storage)) as err:
        with BagReader(path) as reader:
            list(reader.messages())
    assert err.value.__cause__ is not None


@pytest.mark.parametrize("content", [b"{{{: not yaml", os.urandom(64)])
def test_corrupt_rosbag2_metadata(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "run"
    with BagWriter(path, "mcap") as bag:
        bag.write_pose("/pose", T0, (0, 0, 0), (0, 0, 0, 1))
    (path / "metadata.yaml").write_bytes(content)
    with pytest.raises(BagError, match="metadata.yaml: cannot open rosbag2 directory"):
        BagReader(path).open()


def test_unsupported_message_type(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "chatter"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        msg = store.types["std_msgs/msg/String"](data="hello")
        writer.write(conn, T0, store.serialize_cdr(msg, "std_msgs/msg/String"))
        pose_conn = writer.add_connection("/pose", "geometry_msgs/msg/PoseStamped",
                                          typestore=store)
        t = store.types
        pose = t["geometry_msgs/msg/PoseStamped"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="map"),
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=1.0, y=0.0, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
        writer.write(pose_conn, T0, store.serialize_cdr(pose, "geometry_msgs/msg/PoseStamped"))
    with BagReader(path) as bag:
        assert {t.name: t.msgtype for t in bag.topics} == {
            "/chatter": "std_msgs/msg/String", "/pose": "geometry_msgs/msg/PoseStamped"}
        with pytest.raises(BagError, match="'/chatter' has unsupported message type "
                                           "'std_msgs/msg/String'"):
            list(bag.messages("/chatter"))
        # Reading every topic leaves unsupported ones out.
        assert [r.topic for r in bag.messages()] == ["/pose"]


@pytest.mark.parametrize(("fmt", "name"), FORMATS, ids=FORMAT_IDS)
def test_nan_latitude_rejected_or_skipped(tmp_path: Path, fmt: str, name: str) -> None:
    path = tmp_path / name
    with BagWriter(path, fmt) as bag:
        bag.write_navsatfix("/gps/fix", T0, 52.0, 13.0, 40.0)
        bag.write_navsatfix("/gps/fix", T0 + 100 * MS, float("nan"), 13.0, 40.0, status=-1)
        bag.write_navsatfix("/gps/fix", T0 + 200 * MS, 52.1, 13.1, 40.0)
    with BagReader(path) as bag, pytest.raises(DataFormatError) as err:
        list(bag.messages("/gps/fix"))
    assert "/gps/fix" in str(err.value) and str(T0 + 100 * MS) in str(err.value)
    assert "latitude" in str(err.value)
    with BagReader(path, skip_invalid=True) as bag:
        fixes = list(bag.messages("/gps/fix"))
        assert [f.lat for f in fixes] == [52.0, 52.1]
        assert len(bag.invalid) == 1
        assert bag.invalid[0].topic == "/gps/fix"
        assert bag.invalid[0].timestamp_ns == T0 + 100 * MS


def test_uncalibrated_camera_info_rejected_or_skipped(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from agrivision.errors import CalibrationError

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    path = tmp_path / "uncalibrated"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/cam/camera_info", "sensor_msgs/msg/CameraInfo",
                                     typestore=store)
        info = t["sensor_msgs/msg/CameraInfo"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=5, nanosec=7), frame_id="cam"),
            height=24, width=32, distortion_model="plumb_bob", d=np.zeros(5), k=np.zeros(9),
            r=np.eye(3).reshape(-1), p=np.zeros(12), binning_x=0, binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                      width=0, do_rectify=False))
        writer.write(conn, T0, store.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
    with BagReader(path) as bag, pytest.raises(CalibrationError, match="'/cam/camera_info'.*fx"):
        bag.read_camera_info("/cam/camera_info")
    with BagReader(path, skip_invalid=True) as bag:
        assert list(bag.messages()) == []
        assert bag.invalid[0].timestamp_ns == 5_000_000_007


@pytest.mark.parametrize("fmt", ["mcap", "rosbag1"])
def test_stereo_baseline_round_trip(tmp_path, fmt):
    from agrivision.geometry import PinholeCamera

    cam = PinholeCamera(487.6, 487.6, 318.1, 249.4, 640, 480)
    path = tmp_path / ("s.bag" if fmt == "rosbag1" else "s")
    with BagWriter(path, format=fmt) as bag:
        bag.write_camera_info("/right/camera_info", 1, cam, stereo_baseline_m=0.11969)
        bag.write_camera_info("/left/camera_info", 1, cam)
    with BagReader(path) as bag:
        assert bag.read_camera_info("/right/camera_info").stereo_baseline_m == pytest.approx(0.11969)
        assert bag.read_camera_info("/left/camera_info").stereo_baseline_m == 0.0


def test_depth_metres_from_every_depth_encoding() -> None:
    base = {"topic": "/depth", "timestamp_ns": T0, "receive_ns": T0, "frame_id": "cam"}
    metres = ImageMsg(**base, image=np.array([[1.25, 0.0], [np.nan, 3.0]], np.float32), encoding="32FC1")
    np.testing.assert_array_equal(metres.depth_metres(), [[1.25, np.nan], [np.nan, 3.0]])
    assert metres.image[0, 1] == 0.0  # the message's own array is left as it was
    mm = ImageMsg(**base, image=np.array([[1250, 0]], np.uint16), encoding="16UC1")
    np.testing.assert_array_equal(mm.depth_metres(), np.array([[1.25, np.nan]], np.float32))
    rgb = ImageMsg(**base, image=np.zeros((2, 2, 3), np.uint8), encoding="rgb8")
    with pytest.raises(BagError, match="/depth: encoding 'rgb8' is no depth image"):
        rgb.depth_metres()


def test_markers_and_point_cloud_round_trip(tmp_path):
    """MarkerArray (lines, an empty frame) and PointCloud2 with a label channel decode to what
    was written; stamps and frames kept."""
    from agrivision.io.bags import MARKER_LINE_LIST, Marker, MarkerArrayMsg, PointCloudMsg

    line = Marker("rows", 3, MARKER_LINE_LIST, np.array([[0.0, 0.5, 0.0], [2.0, 0.4, 0.0]]), np.zeros(3),
                  np.array([0.02, 0.0, 0.0]), np.array([1.0, 0.0, 1.0, 1.0]), "row")
    points = np.array([[0.1, 0.2, 0.3], [1.0, -2.0, 0.5], [4.0, 5.0, 6.0]], np.float32)
    labels = np.array([0, 2, 1], np.uint8)
    with BagWriter(tmp_path / "b", format="mcap") as writer:
        writer.write_markers("/m", 10, [line], "base_link")
        writer.write_markers("/m", 20, [], "base_link")
        writer.write_point_cloud("/map", 30, points, "map", {"label": labels})
    with BagReader(tmp_path / "b") as reader:
        first, empty = list(reader.messages("/m"))
        (cloud,) = list(reader.messages("/map"))
    assert isinstance(first, MarkerArrayMsg) and (first.timestamp_ns, first.frame_id) == (10, "base_link")
    (m,) = first.markers
    assert (m.ns, m.id, m.type, m.text) == ("rows", 3, MARKER_LINE_LIST, "row")
    np.testing.assert_array_equal(m.points, line.points)
    np.testing.assert_array_equal(m.rgba, line.rgba)
    assert empty.timestamp_ns == 20 and empty.markers == ()
    assert isinstance(cloud, PointCloudMsg) and (cloud.timestamp_ns, cloud.frame_id) == (30, "map")
    np.testing.assert_array_equal(np.column_stack([cloud.points[k] for k in "xyz"]), points)
    np.testing.assert_array_equal(cloud.points["label"], labels)
    with pytest.raises(DataFormatError, match="channel 'label'"):
        with BagWriter(tmp_path / "c", format="mcap") as writer:
            writer.write_point_cloud("/map", 30, points, "map", {"label": labels[:2]})
