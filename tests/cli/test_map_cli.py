"""`agrivision map` and `agrivision map plan` (Matsuzaki et al. 2018) on the tiny simulated
greenhouse: the map folder's files read back; a planned path; bad input as one-line errors."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.io import episode as layout
from agrivision.io.occupancy import read_occupancy_map
from agrivision.io.paths import read_path_csv
from agrivision.io.ply import read_ply
from agrivision.io.trajectories import read_tum
from agrivision.mapping.costmap import CostMap

runner = CliRunner()


@pytest.fixture(scope="module")
def mapped(tiny_greenhouse, tmp_path_factory):
    out = tmp_path_factory.mktemp("map") / "map"
    truth = tiny_greenhouse / layout.TRUTH_DIR
    result = runner.invoke(app, ["map", str(tiny_greenhouse), "--poses", str(truth / "trajectory.tum"),
                                 "--labels", str(truth / layout.CLASS_DIR), "-o", str(out), "-q"])
    assert result.exit_code == 0, result.output
    return out


def test_map_folder_holds_the_map_the_cost_maps_and_the_trajectory(mapped, tiny_greenhouse):
    m = json.loads((mapped / "metrics.json").read_text())
    ply = read_ply(mapped / "map.ply")
    assert len(ply["points"]) == m["voxels"] > 1000
    probs = np.stack([ply[f"prob_{c}"] for c in ("building", "tree", "pavement")], axis=1).reshape(-1, 3)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(ply["class"]).reshape(-1), probs.argmax(axis=1))
    assert len(read_ply(mapped / "cloud.ply")["points"]) > 1000
    grid = read_occupancy_map(mapped / "costmap.yaml")
    assert grid.resolution_m == 0.2 and grid.mode == "scale"
    # The grid covers the greenhouse's walls (x -2.0..4.0, y -1.6..3.4) and the origin is a cell corner.
    x0, y0, _ = grid.origin
    assert -2.4 <= x0 <= -2.0 and -2.0 <= y0 <= -1.6
    assert np.isclose(x0 / 0.2, round(x0 / 0.2)) and np.isclose(y0 / 0.2, round(y0 / 0.2))
    est = read_tum(mapped / "trajectory.tum").positions
    truth = read_tum(tiny_greenhouse / layout.TRUTH_DIR / "trajectory.tum").positions
    np.testing.assert_allclose(est, truth, atol=1e-9)  # --poses: the map's trajectory is the given one
    with open(mapped / "frames.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == m["frames.used"] == len(truth)


def test_plan_on_the_map_stays_on_free_or_plant_cells(mapped, tmp_path):
    path = tmp_path / "path.csv"
    # From the start of aisle 0 to the start of aisle 1 through the near headland.
    result = runner.invoke(app, ["map", "plan", str(mapped), "--start", "-1.0,0.1", "--goal", "-1.0,1.7",
                                 "-o", str(path)])
    assert result.exit_code == 0, result.output
    xy = read_path_csv(path)
    grid = CostMap.from_occupancy(read_occupancy_map(mapped / "costmap.yaml"))
    cells = grid.world_to_cell(xy)
    assert np.all(np.isfinite(grid.cost[cells[:, 0], cells[:, 1]]))
    # Start and goal are snapped to the centres of their cells: within half a cell.
    assert np.all(np.abs(xy[0] - [-1.0, 0.1]) <= 0.1 + 1e-9)
    assert np.all(np.abs(xy[-1] - [-1.0, 1.7]) <= 0.1 + 1e-9)


@pytest.mark.parametrize("args, message", [
    (["--start", "1,2,3"], "--start: expected X,Y"),
    (["--start", "nan,0"], "--start: expected finite"),
    (["--start", "50,50"], "outside"),
])
def test_plan_bad_input(mapped, tmp_path, args, message):
    opts = {"--start": "-1.0,0.1", "--goal": "-1.0,1.7"}
    opts.update(dict(zip(args[::2], args[1::2], strict=True)))
    result = runner.invoke(app, ["map", "plan", str(mapped), *[v for kv in opts.items() for v in kv],
                                 "-o", str(tmp_path / "p.csv")])
    assert result.exit_code == 2 and message in result.output, result.output
    assert "Traceback" not in result.output


def test_map_bad_input(tiny_greenhouse, tmp_path):
    truth = tiny_greenhouse / layout.TRUTH_DIR
    cases = [
        (["--labels", str(truth / "class")], "no poses"),
        (["--poses", str(truth / "trajectory.tum")], "give one source of labels"),
        (["--poses", str(truth / "trajectory.tum"), "--labels", str(truth / "class"), "--soft"], "--soft"),
        (["--poses", str(tmp_path / "missing.tum"), "--labels", str(truth / "class")], "missing.tum"),
    ]
    for args, message in cases:
        result = runner.invoke(app, ["map", str(tiny_greenhouse), *args, "-o", str(tmp_path / "out")])
        assert result.exit_code == 2 and message in result.output, (args, result.output)
        assert "Traceback" not in result.output


# ---------------------------------------------------------------------------------------------------------
# Real RGB-D folders (../shared/datasets): slambook's joinMap (5 frames, camera-to-world poses without
# stamps) and RTAB-Map's data/rgbd (2 frames, a calibration per frame, no poses). Neither has labels:
# --single-class maps the geometry only, so what these frames check is back-projection, the pose
# convention and the index rule, voxelisation and the bad-input paths; not labels or refinement.

#: slambook's joinMap.cpp intrinsics (see experiments/rgbd_odometry.py SLAMBOOK_CAMERA).
SLAMBOOK_INTRINSICS = {"fx": 518.0, "fy": 519.0, "cx": 325.5, "cy": 253.5, "width": 640, "height": 480}


def _camera_info_yaml(path, fx, fy, cx, cy, width, height):
    path.write_text(f"image_width: {width}\nimage_height: {height}\ncamera_name: test\n"
                    f"camera_matrix: {{rows: 3, cols: 3, data: [{fx}, 0, {cx}, 0, {fy}, {cy}, 0, 0, 1]}}\n"
                    "distortion_model: plumb_bob\n"
                    "distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n")
    return path


def _quat_matrix(q):
    """Rotation matrix of a unit quaternion (x, y, z, w): written out here, independent of the package."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.fixture()
def joinmap(shared_datasets):
    folder = shared_datasets / "slambook_rgbd" / "ch5" / "joinMap"
    if not (folder / "pose.txt").is_file():
        pytest.skip(f"slambook joinMap frames not found at {folder}")
    return folder


def _map_keys(out):
    centres = np.asarray(read_ply(out / "map.ply")["points"], np.float64)
    return {tuple(k) for k in np.floor(centres / 0.2).astype(np.int64)}


def test_slambook_joinmap_voxels_match_an_independent_back_projection(joinmap, tmp_path):
    import cv2

    from agrivision.config import AgrivisionConfig

    camera = _camera_info_yaml(tmp_path / "slambook.yaml", **SLAMBOOK_INTRINSICS)
    out = tmp_path / "map"
    result = runner.invoke(app, ["map", str(joinmap), "--camera", str(camera), "--poses",
                                 str(joinmap / "pose.txt"), "--single-class", "occupied", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "costmap.yaml not written" in result.output
    # The same map by hand: depth (mm, PGM) back-projected with joinMap's intrinsics, the same stride and
    # depth range as semantic_map's defaults, moved by pose k = T_world_camera of image k + 1, 0.2 m voxels.
    sm = AgrivisionConfig().semantic_map
    assert (sm.pixel_stride, sm.min_depth_m, sm.max_depth_m, sm.voxel_size_m) == (2, 0.3, 4.5, 0.2)
    fx, fy, cx, cy = (SLAMBOOK_INTRINSICS[k] for k in ("fx", "fy", "cx", "cy"))
    poses = np.loadtxt(joinmap / "pose.txt")
    keys, points = set(), 0
    for k, pose in enumerate(poses):
        z = cv2.imread(str(joinmap / "depth" / f"{k + 1}.pgm"), cv2.IMREAD_UNCHANGED)[::2, ::2] / 1000.0
        v, u = np.mgrid[0:480:2, 0:640:2]
        keep = (z > 0.3) & (z <= 4.5)
        cam = np.stack([(u[keep] - cx) * z[keep] / fx, (v[keep] - cy) * z[keep] / fy, z[keep]], axis=1)
        world = cam @ _quat_matrix(pose[3:]).T + pose[:3]
        keys |= {tuple(key) for key in np.floor(world / 0.2).astype(np.int64)}
        points += len(world)
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames.used"] == 5 and m["frames.skipped"] == 0
    assert m["points.integrated"] == points
    mapped = _map_keys(out)
    assert m["voxels"] == len(mapped)
    # Float32 camera points may put a point on the other side of a voxel face: allow 0.5 % of the keys.
    assert len(mapped ^ keys) <= 0.005 * len(keys), (len(mapped), len(keys), len(mapped ^ keys))
    assert m["points.per_s"] > 0 and m["classes"] == {"occupied": m["voxels"]}
    assert (out / "occupancy_costmap.yaml").is_file() and not (out / "costmap.yaml").exists()
    # The map's trajectory is pose.txt's, in its order.
    np.testing.assert_allclose(read_tum(out / "trajectory.tum").positions, poses[:, :3], atol=1e-9)


def test_slambook_fewer_poses_than_images_skips_and_lists_the_rest(joinmap, tmp_path):
    camera = _camera_info_yaml(tmp_path / "slambook.yaml", **SLAMBOOK_INTRINSICS)
    short = tmp_path / "pose3.txt"
    short.write_text("".join((joinmap / "pose.txt").read_text().splitlines(keepends=True)[:3]))
    out = tmp_path / "map"
    result = runner.invoke(app, ["map", str(joinmap), "--camera", str(camera), "--poses", str(short),
                                 "--single-class", "occupied", "-o", str(out)])
    assert result.exit_code == 0, result.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames.used"] == 3 and m["frames.skipped"] == 2
    with open(out / "skipped.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["frame"] for r in rows] == ["4", "5"]
    assert all("has 3 poses without stamps" in r["reason"] for r in rows), rows


def test_rtabmap_rgbd_frames_map_finite_points_near_the_camera(shared_datasets, tmp_path):
    import yaml

    folder = shared_datasets / "rtabmap_samples" / "data" / "rgbd"
    if not (folder / "calib" / "17.yaml").is_file():
        pytest.skip(f"RTAB-Map rgbd frames not found at {folder}")
    # The camera's pose on the robot base (local_transform, 3x4 [R | t]) of each frame, in the folder's
    # natural order (17, 154), as a stamp-less pose file: the map is in the base frame.
    lines, positions = [], []
    for name in ("17", "154"):
        text = (folder / "calib" / f"{name}.yaml").read_text()
        calib = yaml.safe_load("\n".join(ln for ln in text.splitlines() if not ln.startswith("%YAML")))
        T = np.asarray(calib["local_transform"]["data"], np.float64).reshape(3, 4)
        from agrivision.geometry.transforms import SE3

        pose = SE3.from_matrix(np.vstack([T, [0, 0, 0, 1]]))
        lines.append(" ".join(repr(float(v)) for v in (*pose.translation, *pose.quat)))
        positions.append(T[:, 3])
    poses = tmp_path / "local_transform.txt"
    poses.write_text("\n".join(lines) + "\n")
    out = tmp_path / "map"
    result = runner.invoke(app, ["map", str(folder), "--camera", str(folder / "calib" / "17.yaml"),
                                 "--poses", str(poses), "--single-class", "occupied", "-o", str(out)])
    assert result.exit_code == 0, result.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames.used"] == 2 and m["voxels"] > 100
    for ply in ("map.ply", "cloud.ply"):
        p = np.asarray(read_ply(out / ply)["points"], np.float64)
        assert len(p) and np.all(np.isfinite(p))
        distance = np.min([np.linalg.norm(p - c, axis=1) for c in positions], axis=0)
        assert 0.1 <= distance.min() and distance.max() <= 10.0, (ply, distance.min(), distance.max())
    # The base frame is x forward, z up: the scene lies ahead of the robot.
    cloud = np.asarray(read_ply(out / "cloud.ply")["points"], np.float64)
    assert np.median(cloud[:, 0]) > 0.5


def test_rgbd_folder_bad_input(tmp_path):
    import cv2

    folder = tmp_path / "rgbd"
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir()
    for name, (w, h) in (("1", (16, 12)), ("2", (8, 6))):  # frame 2's depth is of another size
        cv2.imwrite(str(folder / "color" / f"{name}.png"), np.full((12, 16, 3), 128, np.uint8))
        cv2.imwrite(str(folder / "depth" / f"{name}.png"), np.full((h, w), 1300, np.uint16))
    camera = _camera_info_yaml(tmp_path / "cam.yaml", 20.0, 20.0, 7.5, 5.5, 16, 12)
    poses = tmp_path / "poses.txt"
    poses.write_text("0 0 0 0 0 0 1\n0 0 0 0 0 0 1\n0 0 0 0 0 0 1\n")  # one pose more than images
    base = ["map", str(folder), "--poses", str(poses), "--single-class", "occupied"]
    # No --camera: a folder has no CameraInfo.
    result = runner.invoke(app, [*base, "-o", str(tmp_path / "a")])
    assert result.exit_code == 2 and "--camera" in result.output, result.output
    assert "Traceback" not in result.output
    # Labels and --single-class together.
    result = runner.invoke(app, [*base, "--camera", str(camera), "--labels", str(folder),
                                 "-o", str(tmp_path / "b")])
    assert result.exit_code == 2 and "give one source of labels" in result.output, result.output
    # The depth of another size is skipped with its reason; the spare pose is listed as dropped.
    out = tmp_path / "c"
    result = runner.invoke(app, [*base, "--camera", str(camera), "-o", str(out)])
    assert result.exit_code == 0, result.output
    with open(out / "skipped.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["frame"] for r in rows] == ["2"] and "not the size of the colour image" in rows[0]["reason"]
    assert "matched no image" in (out / "dropped.csv").read_text()
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames.used"] == 1 and m["voxels"] >= 1
    # Depth at 1.3 m (1300 counts of 1 mm): every voxel lies in the 1.2..1.4 m layer in front of the camera.
    centres = np.asarray(read_ply(out / "map.ply")["points"], np.float64)
    assert np.all(np.floor(centres[:, 2] / 0.2) == 6)
    # --depth-scale 0.0002 (TUM's 5000 per metre): the same counts are 0.26 m, nearer than min_depth_m 0.3.
    result = runner.invoke(app, [*base, "--camera", str(camera), "--depth-scale", "0.0002",
                                 "-o", str(tmp_path / "d")])
    assert result.exit_code == 2 and "no valid depth" in result.output, result.output
