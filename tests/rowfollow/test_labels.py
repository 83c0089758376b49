"""Label projection: the fast polygon path against the per-pixel reference, and against the
seed 1 authors' own overlay of a real strawberry frame."""

from pathlib import Path

import numpy as np
import pytest

from agrivision.classes import CROP, LANE
from agrivision.errors import GeometryError
from agrivision.geometry import SE3, Mount, PinholeCamera, ground_to_pixel
from agrivision.io.masks import read_image
from agrivision.rowfollow.fieldmodel import FieldModel
from agrivision.rowfollow.labels import LabelProjector

CAM = PinholeCamera(612.605, 612.605, 324.919, 238.484, 640, 480)
MOUNT = Mount.tilted(height=0.96, tilt_down=np.radians(22.15), lateral=-0.033)
# autolabel SOURCE.md: pose of the robot relative to the centre bed in slalom.png.
SLALOM_OFFSET, SLALOM_YAW = 0.2309212808500685, -0.08151692116980125


@pytest.mark.parametrize("pose", [(0, 0, 0, 0), (SLALOM_OFFSET, SLALOM_YAW, 0, 0),
                                  (-0.3, 0.25, 0.05, -0.03), (0.1, 1.2, 0.0, 0.0)])
def test_polygon_path_matches_per_pixel_reference(pose):
    lp = LabelProjector(CAM.scaled(320, 240), MOUNT, FieldModel())
    fast, ref = lp.project(*pose), lp.project_per_pixel(*pose)
    differ = fast != ref
    # cv2.fillPoly also sets the pixels its edges touch: up to ~1 % of a 320x240 mask, all
    # on class boundaries.
    assert differ.mean() < 0.01
    # Every disagreement sits on a class boundary of the reference (within 2 px).
    ys, xs = np.nonzero(differ)
    r = 2
    pad = np.pad(ref, r, mode="edge")
    neighbours = np.stack([pad[r + dy:pad.shape[0] - r + dy, r + dx:pad.shape[1] - r + dx]
                           for dy in range(-r, r + 1) for dx in range(-r, r + 1)])
    assert np.all(np.any(neighbours[:, ys, xs] != ref[ys, xs], axis=0))


def test_masks_of_a_resized_camera():
    full = LabelProjector(CAM, MOUNT, FieldModel()).project(0.1, 0.05)
    small = LabelProjector(CAM.scaled(320, 176), MOUNT, FieldModel()).project(0.1, 0.05)
    assert small.shape == (176, 320)
    # Class shares agree between resolutions within 1 % of the pixels.
    for cls in (CROP, LANE):
        assert abs((full == cls).mean() - (small == cls).mean()) < 0.01


def test_lateral_offset_moves_the_bed_the_right_way():
    lp = LabelProjector(CAM, MOUNT, FieldModel())
    row = 400
    centre = lambda m: np.flatnonzero(m[row] == CROP)  # noqa: E731
    straight = lp.project(0.0, 0.0)
    left = lp.project(0.2, 0.0)  # robot left of the bed: the bed appears to the right
    mid = lambda cols: cols[(cols > 150) & (cols < 500)].mean()  # noqa: E731
    assert mid(centre(left)) > mid(centre(straight)) + 30


def test_bad_pose():
    with pytest.raises(GeometryError, match="lateral offset"):
        LabelProjector(CAM, MOUNT, FieldModel()).project(float("nan"), 0.0)


def test_projected_edges_fall_on_the_authors_overlay(shared_datasets: Path):
    """Seed 1's own data: strip edges projected with SOURCE.md's calibration, mount and pose
    land on the colour boundaries of the authors' docs/example.png (label over slalom.png)."""
    root = shared_datasets / "autolabel_strawberry"
    cam = PinholeCamera.from_file(root / "data" / "realsense_model.xml")
    example = read_image(root / "docs" / "example.png").astype(int)
    # SOURCE.md: the image area of the matplotlib figure is rows 58-426, cols 82-574.
    sx, sy = (574 - 82) / cam.width, (426 - 58) / cam.height
    magenta = (example[..., 0] + example[..., 2]) / 2 - example[..., 1] > 40  # the lane colour
    base_in_row = SE3.from_rpy((0.0, SLALOM_OFFSET, 0.0), yaw=SLALOM_YAW)
    xs = np.linspace(0.5, 5.0, 4000)
    checked = 0
    for edge in (-0.95, -0.30, 0.30, 0.95):  # the lane edges
        pts = np.stack([xs, np.full_like(xs, edge), np.zeros_like(xs)], 1)
        uv, _ = ground_to_pixel(cam, MOUNT, base_in_row.inverse().apply(pts))
        for v in (250, 300, 350, 400, 450):
            u = uv[np.argmin(np.abs(uv[:, 1] - v)), 0]
            if not 5 < u < cam.width - 5:
                continue
            u_fig, v_fig = 82 + u * sx, int(round(58 + v * sy))
            transitions = np.flatnonzero(np.diff(magenta[v_fig].astype(int))) + 0.5
            # 3 figure px = 3.9 image px: the authors' code rounds ray directions to integers.
            assert np.min(np.abs(transitions - u_fig)) <= 3.0, (edge, v)
            checked += 1
    assert checked >= 14
