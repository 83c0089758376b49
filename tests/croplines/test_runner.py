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
