"""RGB-D SLAM (:mod:`agrivision.mapping.slam`): drift of the chained odometry and its removal by
loop closure on a simulated out-and-back drive in the greenhouse aisle, the motion hint when
vision is lost, Open3D's chained odometry baseline, bad input, and a stretch of the real TUM
fr1_rpy sequence."""

from __future__ import annotations

import numpy as np
import pytest

from agrivision.config import OdometryConfig, SlamConfig
from agrivision.errors import DataFormatError
from agrivision.evaluation.trajectory import ate_rmse, path_length
from agrivision.geometry import SE3, Mount, PinholeCamera
from agrivision.mapping.slam import RgbdSlam, edge_information, open3d_chained_odometry
from agrivision.sim.greenhouse import GreenhouseSpec, build_greenhouse
from agrivision.sim.render import Lighting, Renderer, SensorModel

#: Small images keep the drive fast (61 frames in a few seconds).
CAMERA = PinholeCamera.from_fov(240, 180, np.radians(60.0))
#: Depth noise sigma = DEPTH_NOISE * z^2 (m): about twice a Kinect's.
DEPTH_NOISE = 0.003
FRAME_NS = 100_000_000


def _drive() -> list[SE3]:
    """Camera poses of an out-and-back drive along the aisle: 3 m forward in 10 cm steps and
    back, weaving +-10 cm and +-5 deg with the position (so the way back passes the same
    views), the camera 1 m high, tilted 15 deg down and always facing down the aisle."""
    mount = Mount.tilted(height=1.0, tilt_down=np.radians(15.0)).base_from_optical
    xs = np.arange(0.5, 3.5 + 1e-9, 0.1)
    phase = 2 * np.pi * np.concatenate([xs, xs[::-1][1:]]) / 3.0
    return [SE3.from_rpy((3.0 * a / (2 * np.pi), 0.1 * np.sin(a), 0.0), yaw=np.radians(5.0) * np.cos(a)) @ mount
            for a in phase]


@pytest.fixture(scope="module")
def aisle_frames() -> tuple[list[SE3], list[tuple[np.ndarray, np.ndarray]]]:
    """The drive's true camera poses and its rendered (RGB, noisy depth) frames."""
    house = build_greenhouse(GreenhouseSpec(length_m=6.0), seed=0)
    renderer = Renderer(house.scene)
    rng = np.random.default_rng(0)
    truth = _drive()
    frames = []
    for pose in truth:
        r = renderer.render(CAMERA, pose, Lighting(shadows=False), SensorModel(), rng)
        noise = rng.normal(0.0, 1.0, r.depth.shape) * DEPTH_NOISE * r.depth**2
        frames.append((r.rgb, np.where(r.depth > 0, r.depth + noise, 0.0).astype(np.float32)))
    return truth, frames


def _positions(poses: list[SE3]) -> np.ndarray:
    return np.array([p.translation for p in poses])


def test_loop_closure_removes_the_drift_of_chained_odometry(aisle_frames):
    truth, frames = aisle_frames
    slam = RgbdSlam()
    for k, (rgb, depth) in enumerate(frames):
        assert slam.add(rgb, depth, CAMERA, k * FRAME_NS) is not None
    chained, optimised = slam.odometry_poses(), slam.finish()
    assert len(optimised) == len(frames) and slam.lost == 0 and slam.loop_closures > 0
    reference = _positions([truth[0].inverse() @ p for p in truth])
    assert path_length(reference) == pytest.approx(6.0, abs=0.1)
    ate_chained = ate_rmse(_positions(chained), reference)
    ate_graph = ate_rmse(_positions(optimised), reference)
    end_chained = float(np.linalg.norm(chained[-1].translation - reference[-1]))
    end_graph = float(np.linalg.norm(optimised[-1].translation - reference[-1]))
    # Seen over noise seeds 0-2 and the renderers of 2026-12-16 and 12-17: chained ATE
    # 7.8-13.3 cm, end point 6-29 cm off after 6 m (the feature steps run ~10 % long on the
    # flat-coloured leaves: ORB corners on their edges, see test_odometry). The keyframes of the
    # way back close loops with those of the way out: end point 0.1-0.4 cm, ATE 7.0-10.3 cm (the
    # scale error along the way stays, so the ATE gain depends on the noise draw).
    assert ate_chained < 0.20 and end_chained < 0.40
    assert ate_graph < 0.11 and ate_graph < ate_chained + 0.005
    assert end_graph < 0.01 and end_chained > 0.05


def test_lost_frames_take_the_motion_hint(aisle_frames):
    truth, frames = aisle_frames
    blank = (np.full_like(frames[0][0], 128), frames[0][1])
    slam = RgbdSlam(SlamConfig(loop_max_candidates=0))
    poses = []
    for k in range(8):
        # Frames 3 and 4 show nothing to match: their motion is the hint (the true motion here).
        rgb, depth = blank if k in (3, 4) else frames[k]
        hint = truth[k - 1].inverse() @ truth[k] if k else None
        poses.append(slam.add(rgb, depth, CAMERA, k * FRAME_NS, motion_hint=hint))
    assert [p is None for p in poses] == [False, False, False, True, True, False, False, False]
    assert slam.lost == 2 and slam.tracked() == [p is not None for p in poses]
    out = slam.finish()
    reference = [truth[0].inverse() @ p for p in truth[:8]]
    # Frame 5 is matched again with the last keyframe seen before the gap (frame 1). Seen: at
    # most 3.4 cm off.
    errors = [np.linalg.norm(e.translation - r.translation) for e, r in zip(out, reference, strict=True)]
    assert max(errors) < 0.06
    # Without a hint, the lost frames move on at the previous frame's velocity.
    slam = RgbdSlam(SlamConfig(loop_max_candidates=0))
    for k in range(4):
        slam.add(*(blank if k == 3 else frames[k]), CAMERA, k * FRAME_NS)
    p = slam.odometry_poses()
    step = p[1].inverse() @ p[2]
    np.testing.assert_allclose((p[2] @ step).translation, p[3].translation, atol=1e-9)


def test_open3d_chained_odometry_baseline():
    # 2 cm steps: Open3D's default odometry options drop depth differences over 3 cm, and the
    # drive's 10 cm steps leave it almost nothing to fit.
    house = build_greenhouse(GreenhouseSpec(length_m=3.0), seed=1)
    renderer = Renderer(house.scene)
    mount = Mount.tilted(height=1.0, tilt_down=np.radians(15.0)).base_from_optical
    truth = [SE3.from_rpy((0.5 + 0.02 * k, 0.0, 0.0), yaw=np.radians(0.5 * k)) @ mount for k in range(5)]
    renders = [renderer.render(CAMERA, p, Lighting(shadows=False), None) for p in truth]
    frames = [(r.rgb, r.depth) for r in renders]
    poses, failed = open3d_chained_odometry(frames, CAMERA)
    assert len(poses) == 5 and failed == 0
    np.testing.assert_allclose(poses[0].matrix, np.eye(4))
    reference = [truth[0].inverse() @ p for p in truth]
    # Seen: 1.2 cm off after 8 cm.
    assert np.linalg.norm(poses[-1].translation - reference[-1].translation) < 0.02


def test_edge_information_counts_the_points():
    points = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 2.0], [0.0, 1.0, 3.0]])
    info = edge_information(points, scale=2.0)
    assert info.shape == (6, 6) and np.allclose(info, info.T)
    np.testing.assert_allclose(np.diag(info)[3:], 6.0)  # Open3D: entry (5, 5) = correspondences
    assert np.all(np.linalg.eigvalsh(info) > 0)


def test_bad_input_is_refused(aisle_frames):
    _, frames = aisle_frames
    rgb, depth = frames[0]
    slam = RgbdSlam()
    with pytest.raises(DataFormatError, match=r"depth: expected .*RGB image's size \(180, 240\), got \(90, "):
        slam.add(rgb, depth[::2, ::2], CAMERA, 0)
    with pytest.raises(DataFormatError, match="at least one added frame"):
        slam.finish()
    slam.add(rgb, depth, CAMERA, 0)
    with pytest.raises(DataFormatError, match="stamp_ns: expected a time after"):
        slam.add(rgb, depth, CAMERA, 0)
    with pytest.raises(DataFormatError, match="camera: expected the first frame's camera"):
        slam.add(rgb, depth, PinholeCamera(300.0, 300.0, 120.0, 90.0, 240, 180), FRAME_NS)
    with pytest.raises(DataFormatError, match="frame 1 depth"):
        open3d_chained_odometry([(rgb, depth), (rgb, depth[:10])], CAMERA)


def test_real_tum_stretch(shared_datasets):
    """20 frames (0.7 s) of TUM fr1_rpy: the camera turns 41 deg nearly in place; the setup of
    experiment rgbd-odometry (undistorted images, depth residuals: TUM's depth is registered)."""
    folder = shared_datasets / "tum_fr1_rpy"
    if not (folder / "rgbd_assoc.txt").is_file():
        pytest.skip(f"TUM fr1_rpy frames not found at {folder}")
    from agrivision.experiments.rgbd_odometry import tum_sequence

    sequence = tum_sequence(folder, frames=20)
    assert len(sequence) == 20 and all(r is not None for r in sequence.reference)
    slam = RgbdSlam(SlamConfig(), OdometryConfig(depth_residuals=True))
    for k in range(len(sequence)):
        slam.add(*sequence.load(k), sequence.camera, sequence.stamps_ns[k])
    poses = slam.finish()
    reference = _positions([r for r in sequence.reference if r is not None])
    ate = ate_rmse(_positions(poses), reference)
    # Seen: 0.4 cm (1.1 cm without the depth residuals; ORB-SLAM2 reports about 2 cm on the
    # whole sequence).
    assert slam.lost == 0 and ate < 0.02
