"""`agrivision rows detect`: rows per frame from a bag; broken frames are skipped and listed,
frames without plants give "no rows", never a crash of the run."""

import numpy as np
import pytest
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.geometry import Mount, PinholeCamera, pixel_to_ground
from agrivision.io.bags import BagWriter

runner = CliRunner()
CAM = PinholeCamera.from_fov(96, 72, np.radians(60.0))
MOUNT = Mount.tilted(height=0.8, tilt_down=np.radians(45.0))
T0 = 1_700_000_000_000_000_000


def _flat_depth() -> np.ndarray:
    ground, valid = pixel_to_ground(CAM, MOUNT, CAM.pixel_grid())
    z = MOUNT.base_from_optical.inverse().apply(np.where(valid[..., None], ground, 0.0))[..., 2]
    return np.where(valid, z, 0.0).astype(np.float32)


@pytest.fixture(params=["32FC1", "16UC1", "compressedDepth"])
def bag(tmp_path, request):
    """Depth as robots record it: float metres, millimetres, or image_transport compressedDepth."""
    path = tmp_path / "bag"
    with BagWriter(path, format="mcap") as writer:
        for k in range(4):
            t = T0 + k * 166_666_667
            writer.write_camera_info("/camera/color/camera_info", t, CAM)
            writer.write_image("/camera/nir/image_raw", t, np.full((72, 96), 90, np.uint8))
            depth = np.zeros((72, 96), np.float32) if k == 0 else _flat_depth()
            if request.param == "32FC1":
                writer.write_image("/camera/depth/image_raw", t, depth, encoding="32FC1")
            elif request.param == "16UC1":
                writer.write_image("/camera/depth/image_raw", t, np.rint(depth * 1000).astype(np.uint16),
                                   encoding="16UC1")
            else:
                writer.write_compressed_depth("/camera/depth/image_raw", t, depth)
            writer.write_odometry("/odom", t, (0.08 * k, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    return path


@pytest.mark.parametrize("method", ["ransac", "pf"])
def test_bare_ground_and_broken_depth(bag, tmp_path, method):
    out = tmp_path / method
    result = runner.invoke(app, ["rows", "detect", str(bag), "--method", method, "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "skipped frame 0" in result.stderr and "depth" in result.stderr
    lines = (out / "rows.csv").read_text().strip().splitlines()[1:]
    assert [line.split(",")[0] for line in lines] == ["1", "2", "3"]
    # A constant NIR image over bare ground: no vegetation, no rows.
    assert all(line.split(",")[-1] == "0" for line in lines)
    assert (out / "overlays" / "000001.png").is_file()


def test_bad_method_and_missing_topic(bag, tmp_path):
    result = runner.invoke(app, ["rows", "detect", str(bag), "--method", "hough", "-o", str(tmp_path / "a")])
    assert result.exit_code == 2 and "method" in result.stderr
    result = runner.invoke(app, ["rows", "detect", str(bag), "--input", "exg", "--rgb-topic", "/nope",
                                 "-o", str(tmp_path / "b")])
    assert result.exit_code == 2 and "/nope" in result.stderr
    result = runner.invoke(app, ["rows", "detect", str(bag), "--row-spacing", "0", "-o", str(tmp_path / "c")])
    assert result.exit_code == 2 and "spacing_prior_m" in result.stderr and "Traceback" not in result.stderr


def test_row_spacing_prior_reaches_the_filter_and_pf_paper_stays_the_papers():
    from agrivision.config import AgrivisionConfig
    from agrivision.croplines.runner import CropLineRunner

    cfg = AgrivisionConfig.model_validate({"particle_filter": {"spacing_prior_m": 0.45}})
    shipped = CropLineRunner(cfg, methods=("pf", "pf-paper"))
    assert shipped._filter_config("pf").spacing_prior_m == 0.45
    paper = shipped._filter_config("pf-paper")
    assert paper.spacing_prior_m is None and paper.unlocked_extra_updates == 0


def _drive(path, broken_at=None, depth_kind="32FC1", yaw_rate=0.03):
    """Bare flat ground, 5 frames at 6 fps; odometry drives 8 cm and turns ``yaw_rate`` per frame.
    The depth image of frame ``broken_at`` has no return at all (a broken depth image)."""
    from agrivision.geometry import SE3

    with BagWriter(path, format="mcap") as writer:
        for k in range(5):
            t = T0 + k * 166_666_667
            writer.write_camera_info("/camera/color/camera_info", t, CAM)
            writer.write_image("/camera/nir/image_raw", t, np.full((72, 96), 90, np.uint8))
            writer.write_image("/camera/color/image_raw", t, np.full((72, 96, 3), 90, np.uint8))
            depth = np.zeros((72, 96), np.float32) if k == broken_at else _flat_depth()
            writer.write_image("/camera/depth/image_raw", t, depth, encoding="32FC1")
            pose = SE3.from_rpy(yaw=yaw_rate * k)
            writer.write_odometry("/odom", t, (0.08 * k, 0.01 * k * k, 0.0), pose.quat)
    return path


def test_particle_filter_prediction_spans_a_broken_frame(tmp_path):
    """Frame 2's depth has no return: the runner skips it, and the filter's prediction at frame 3
    is the odometry motion from frame 1 to frame 3 (not only 2 -> 3)."""
    from agrivision.config import AgrivisionConfig
    from agrivision.croplines.runner import CropLineRunner
    from agrivision.geometry import SE3

    path = _drive(tmp_path / "bag", broken_at=2)
    runner_ = CropLineRunner(AgrivisionConfig(), methods=("pf",))
    results = list(runner_.run(runner_.source(path, CAM)))
    assert [r.index for r in results] == [0, 1, 3, 4]
    assert [s.index for s in runner_.skipped] == [2] and "depth" in runner_.skipped[0].reason
    assert results[0].odometry_step is None

    def pose(k):
        return SE3(SE3.from_rpy(yaw=0.03 * k).rotation, np.array([0.08 * k, 0.01 * k * k, 0.0]))

    expected = pose(1).inverse() @ pose(3)
    step = results[2].odometry_step
    np.testing.assert_allclose(step, [expected.translation[0], expected.translation[1], 0.06], atol=1e-9)
    # One frame's motion alone would be about half as far: the skipped frame is not lost.
    assert step[0] > 0.15
    after = pose(3).inverse() @ pose(4)
    np.testing.assert_allclose(results[3].odometry_step, [after.translation[0], after.translation[1], 0.03],
                               atol=1e-9)


@pytest.mark.parametrize("vegetation", ["ndvi", "nir", "exg"])
def test_inputs_without_depth_read_their_bands(tmp_path, vegetation):
    """NDVI needs the NIR image and the red band of the RGB image (both read from the bag); NIR
    and ExG run over the configured flat-ground mount: every frame is processed."""
    path = _drive(tmp_path / "bag")
    out = tmp_path / vegetation
    config = tmp_path / "mount.yaml"
    config.write_text("mount: {height_m: 0.8, tilt_down_deg: 45.0, lateral_m: 0.0}\n")
    result = runner.invoke(app, ["rows", "detect", str(path), "--input", vegetation, "-c", str(config),
                                 "-o", str(out)])
    assert result.exit_code == 0, result.output
    lines = (out / "rows.csv").read_text().strip().splitlines()[1:]
    assert [line.split(",")[0] for line in lines] == ["0", "1", "2", "3", "4"]
