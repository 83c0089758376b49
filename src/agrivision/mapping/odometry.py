"""RGB-D visual odometry: the motion between two frames from ORB features and depth.

Seed 2 builds its map with RTAB-Map, whose visual odometry matches image features and solves
for the pose from their 3-D positions. Here: ORB features in both images (OpenCV), brute-force
Hamming matches with a cross check, the target frame's matched features back-projected with
its depth, and the source camera's pose solved by PnP with RANSAC; optionally refined by
Open3D's dense multi-scale RGB-D odometry (photometric + geometric) from that start. A pair
with fewer than ``min_inliers`` PnP inliers, or inliers below ``min_inlier_ratio`` of the
matches, is reported as lost rather than given a pose.

A frame's features are computed once (:func:`frame_features`) and can be matched against any
number of other frames (:func:`match_frames`): the SLAM front end
(:mod:`agrivision.mapping.slam`) matches each frame with its keyframe and keyframes with
loop-closure candidates, and keeps only their features, not their images.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.config import OdometryConfig
from agrivision.errors import DataFormatError
from agrivision.geometry.camera import PinholeCamera, sample_pixels
from agrivision.geometry.transforms import SE3


@dataclass(frozen=True)
class OdometryResult:
    """Motion between two frames.

    Attributes:
        source_to_target: maps points of the source camera frame into the target camera
            frame (the source camera's pose in the target frame); None when lost.
        matches: cross-checked feature matches with valid target depth.
        inliers: PnP RANSAC inliers.
        inlier_points: ``(inliers, 3)`` the inliers' 3-D points in the target camera frame
            (m), for a pose graph's information matrix; None when lost.
    """

    source_to_target: SE3 | None
    matches: int
    inliers: int
    inlier_points: NDArray[np.float64] | None = None

    @property
    def ok(self) -> bool:
        return self.source_to_target is not None


@dataclass(frozen=True)
class FrameFeatures:
    """ORB features of one RGB-D frame, with their 3-D points from the frame's depth.

    Attributes:
        uv: ``(N, 2)`` keypoint pixels ``(u, v)``.
        descriptors: ``(N, 32)`` uint8 ORB descriptors.
        points: ``(N, 3)`` keypoints back-projected with the depth under them, in the camera's
            optical frame (m); NaN where ``valid`` is False.
        valid: ``(N,)`` True where the depth is finite, > 0 and below ``max_depth_m``.
        size: the image size ``(width, height)`` (px).
    """

    uv: NDArray[np.float64]
    descriptors: NDArray[np.uint8]
    points: NDArray[np.float64]
    valid: NDArray[np.bool_]
    size: tuple[int, int]

    def __len__(self) -> int:
        return len(self.uv)


def _grey(image: NDArray[np.uint8], name: str) -> NDArray[np.uint8]:
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim not in (2, 3):
        raise DataFormatError(f"{name}: expected an (H, W) or (H, W, 3) uint8 image, "
                              f"got {arr.shape} {arr.dtype}")
    return np.asarray(cv2.cvtColor(arr, cv2.COLOR_RGB2GRAY) if arr.ndim == 3 else arr, dtype=np.uint8)


def frame_features(rgb: NDArray[np.uint8], depth: NDArray[np.float32], camera: PinholeCamera,
                   config: OdometryConfig | None = None, name: str = "frame") -> FrameFeatures:
    """ORB keypoints and descriptors of one frame and their 3-D points.

    Args:
        rgb: ``(H, W, 3)`` RGB or ``(H, W)`` grey uint8 image.
        depth: ``(H, W)`` depth in metres (0 / NaN = none), registered to ``rgb``.
        camera: the frame's camera (distortion is honoured when back-projecting).
        config: feature count and depth limit (None: the defaults).
        name: how errors name the frame (``"<name> depth"``, ``"<name> rgb"``).

    Raises:
        DataFormatError: a depth image of another size than the RGB image, or a non-uint8 image.
        CalibrationError: images of another size than ``camera``.
    """
    config = config or OdometryConfig()
    rgb_arr, depth_arr = np.asarray(rgb), np.asarray(depth)
    if depth_arr.ndim != 2 or depth_arr.shape != rgb_arr.shape[:2]:
        raise DataFormatError(f"{name} depth: expected an (H, W) image of the RGB image's size "
                              f"{rgb_arr.shape[:2]}, got {depth_arr.shape}")
    camera.check_image(rgb_arr, f"{name} rgb")
    grey = _grey(rgb_arr, f"{name} rgb")
    keypoints, descriptors = cv2.ORB.create(config.features).detectAndCompute(grey, None)
    if descriptors is None or not keypoints:
        return FrameFeatures(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros((0, 3)),
                             np.zeros(0, bool), camera.size)
    uv = np.array([k.pt for k in keypoints], dtype=np.float64)
    values, inside = sample_pixels(depth_arr.astype(np.float64, copy=False), uv)
    z = np.full(len(uv), np.nan)
    z[inside] = values
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0) & (z < config.max_depth_m)
    if config.depth_edge_px > 0 and valid.any():
        spread, _ = sample_pixels(_depth_spread(depth_arr, config.depth_edge_px), uv[valid])
        keep = np.zeros(len(uv), bool)
        keep[np.flatnonzero(valid)] = spread <= config.depth_edge_ratio * z[valid]
        valid &= keep
    points = np.full((len(uv), 3), np.nan)
    if valid.any():
        points[valid] = camera.unproject(uv[valid], z[valid])
    return FrameFeatures(uv, np.asarray(descriptors, dtype=np.uint8), points, valid, camera.size)


def _depth_spread(depth: NDArray[np.float32], radius_px: int) -> NDArray[np.float32]:
    """``(H, W)`` max - min of the valid depth (> 0) in the ``(2 r + 1)^2`` window around each
    pixel (missing returns are left out: a sensor drops single pixels everywhere)."""
    d = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0)
    kernel = np.ones((2 * radius_px + 1, 2 * radius_px + 1), np.uint8)
    high = cv2.dilate(d, kernel)
    low = cv2.erode(np.where(d > 0, d, np.float32(np.inf)), kernel)
    return np.where(np.isfinite(low), high - low, np.float32(0.0)).astype(np.float32)


def match_frames(source: FrameFeatures, target: FrameFeatures, camera: PinholeCamera,
                 config: OdometryConfig | None = None) -> OdometryResult:
    """Motion from the target frame to the source frame's camera, from their features.

    The target's matched features with valid depth are the 3-D points, the source's keypoints
    their images: PnP RANSAC gives the source camera in the target frame. With
    ``config.depth_residuals`` the pose is then refined with the source's depth as well
    (:func:`refine_with_depth`).

    Args:
        source, target: :func:`frame_features` of the two frames (same camera).
        camera: the camera of both frames.
        config: RANSAC parameters and the lost rule (None: the defaults).
    """
    config = config or OdometryConfig()
    if source.size != target.size:
        raise DataFormatError(f"match_frames: expected features of images of one size, got "
                              f"{source.size[0]}x{source.size[1]} and {target.size[0]}x{target.size[1]}")
    if not len(source) or not len(target):
        return OdometryResult(None, 0, 0)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(target.descriptors, source.descriptors)
    if not matches:
        return OdometryResult(None, 0, 0)
    query = np.array([m.queryIdx for m in matches])
    train = np.array([m.trainIdx for m in matches])
    valid = target.valid[query]
    n = int(valid.sum())
    if n < config.min_inliers:
        return OdometryResult(None, n, 0)
    object_points, image_points = target.points[query[valid]], source.uv[train[valid]]
    cv2.setRNGSeed(config.seed)  # RANSAC draws from OpenCV's global generator
    found, rvec, tvec, inliers = cv2.solvePnPRansac(
        object_points, image_points, camera.K, camera.dist_coeffs,
        reprojectionError=config.reprojection_px, iterationsCount=config.ransac_iterations)
    count = 0 if inliers is None else len(inliers)
    if not found or count < max(config.min_inliers, config.min_inlier_ratio * n):
        return OdometryResult(None, n, count)
    # PnP gives the target frame's points in the source camera: invert for source -> target.
    rotation = np.asarray(cv2.Rodrigues(rvec)[0], dtype=np.float64)
    target_to_source = SE3(rotation, np.asarray(tvec, dtype=np.float64).reshape(3))
    keep = np.asarray(inliers).reshape(-1)
    if config.depth_residuals:
        target_to_source = refine_with_depth(target_to_source, object_points[keep], image_points[keep],
                                             source.points[train[valid]][keep], camera, config)
    return OdometryResult(target_to_source.inverse(), n, count, object_points[keep])


def refine_with_depth(target_to_source: SE3, target_points: NDArray[np.float64],
                      source_uv: NDArray[np.float64], source_points: NDArray[np.float64],
                      camera: PinholeCamera, config: OdometryConfig, iterations: int = 10) -> SE3:
    """Refine a PnP pose with the source frame's depth as well.

    PnP fits only the target's 3-D points to the source's pixels, which leaves rotation and
    translation trading off against each other when the camera mostly turns (a 1 deg error
    moves a point 1 m away as much as 1.7 cm of translation does). Here the inliers' source
    3-D points (where the source has depth) pin the translation: Gauss-Newton on the
    reprojection residuals (``reprojection_sigma_px``) and the 3-D residuals ``P p_t - p_s``
    (sigma ``depth_noise * z^2``, Kinect-like, with a floor of one pixel's footprint), with
    Huber weights at 2 sigma.

    Args:
        target_to_source: the PnP pose ``P`` (target points into the source camera).
        target_points: ``(K, 3)`` inliers' points in the target frame (m).
        source_uv: ``(K, 2)`` their source pixels.
        source_points: ``(K, 3)`` their source-frame points from the source depth (NaN: none).
        camera: the camera of both frames.
        config: ``reprojection_sigma_px`` and ``depth_noise``.
    """
    rotation, translation = target_to_source.rotation.copy(), target_to_source.translation.copy()
    has_depth = np.all(np.isfinite(source_points), axis=1)
    p_s = source_points[has_depth]
    z_s = p_s[:, 2]
    sigma_3d = np.maximum(config.depth_noise * z_s**2, z_s / camera.fx * config.reprojection_sigma_px)
    for _ in range(iterations):
        q = target_points @ rotation.T + translation
        x, y, z = q[:, 0], q[:, 1], q[:, 2]
        if np.any(z <= 1e-6):
            return target_to_source
        # Left perturbation exp(d) P, d = [w, v]: q -> q + w x q + v.
        dq = np.zeros((len(q), 3, 6))
        dq[:, 0, 1], dq[:, 0, 2] = z, -y
        dq[:, 1, 0], dq[:, 1, 2] = -z, x
        dq[:, 2, 0], dq[:, 2, 1] = y, -x
        dq[:, :, 3:] = np.eye(3)
        proj = np.zeros((len(q), 2, 3))
        proj[:, 0, 0], proj[:, 0, 2] = camera.fx / z, -camera.fx * x / z**2
        proj[:, 1, 1], proj[:, 1, 2] = camera.fy / z, -camera.fy * y / z**2
        r2 = (np.stack([camera.fx * x / z + camera.cx, camera.fy * y / z + camera.cy], 1) - source_uv)
        r2 /= config.reprojection_sigma_px
        j2 = proj @ dq / config.reprojection_sigma_px
        r3 = (q[has_depth] - p_s) / sigma_3d[:, None]
        j3 = dq[has_depth] / sigma_3d[:, None, None]
        residuals = np.concatenate([r2.reshape(-1), r3.reshape(-1)])
        jac = np.concatenate([j2.reshape(-1, 6), j3.reshape(-1, 6)])
        w = np.minimum(1.0, 2.0 / np.maximum(np.abs(residuals), 1e-12))  # Huber at 2 sigma
        weighted = jac * w[:, None]
        step = np.linalg.solve(weighted.T @ jac + 1e-9 * np.eye(6), -weighted.T @ residuals)
        turn = np.asarray(cv2.Rodrigues(step[:3])[0], dtype=np.float64)
        rotation, translation = turn @ rotation, turn @ translation + step[3:]
        if np.linalg.norm(step) < 1e-8:
            break
    u, _, vt = np.linalg.svd(rotation)
    return SE3(u @ vt, translation)


def rgbd_odometry(source_rgb: NDArray[np.uint8], source_depth: NDArray[np.float32],
                  target_rgb: NDArray[np.uint8], target_depth: NDArray[np.float32],
                  camera: PinholeCamera, config: OdometryConfig | None = None) -> OdometryResult:
    """Motion from the target frame to the source frame's camera.

    :func:`frame_features` of both frames, :func:`match_frames`, and with ``config.refine``
    :func:`dense_refine` from the PnP pose.

    Args:
        source_rgb, target_rgb: ``(H, W, 3)`` RGB or ``(H, W)`` grey uint8 images.
        source_depth, target_depth: ``(H, W)`` depth in metres (0 / NaN = none), registered.
        camera: the (undistorted) camera of both frames.
        config: feature and RANSAC parameters (None: the defaults).
    """
    config = config or OdometryConfig()
    for name, image in (("source_rgb", source_rgb), ("target_rgb", target_rgb),
                        ("source_depth", source_depth), ("target_depth", target_depth)):
        camera.check_image(np.asarray(image), name)
    target = frame_features(target_rgb, target_depth, camera, config, "target")
    source = frame_features(source_rgb, source_depth, camera, config, "source")
    result = match_frames(source, target, camera, config)
    if config.refine and result.source_to_target is not None:
        refined = dense_refine(source_rgb, source_depth, target_rgb, target_depth, camera,
                               result.source_to_target, config.max_depth_m)
        return OdometryResult(refined, result.matches, result.inliers, result.inlier_points)
    return result


def dense_refine(source_rgb: NDArray[np.uint8], source_depth: NDArray[np.float32],
                 target_rgb: NDArray[np.uint8], target_depth: NDArray[np.float32], camera: PinholeCamera,
                 init: SE3, max_depth_m: float) -> SE3:
    """Open3D's multi-scale hybrid (photometric + geometric) RGB-D odometry started from
    ``init`` (source -> target); returns the refined source -> target motion."""
    import open3d as o3d

    def tensor(array: NDArray[np.float32] | NDArray[np.float64]) -> o3d.core.Tensor:
        return o3d.core.Tensor.from_numpy(np.ascontiguousarray(array))

    def rgbd(rgb: NDArray[np.uint8], depth: NDArray[np.float32]) -> o3d.t.geometry.RGBDImage:
        colour = rgb if rgb.ndim == 3 else np.dstack([rgb] * 3)
        d = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0)
        return o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(tensor(colour.astype(np.float32) / 255)),
                                        o3d.t.geometry.Image(tensor(d)))

    result = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
        rgbd(source_rgb, source_depth), rgbd(target_rgb, target_depth), tensor(camera.K),
        tensor(init.matrix), 1.0, max_depth_m)
    t = result.transformation.numpy()
    return SE3(t[:3, :3], t[:3, 3])


__all__ = ["FrameFeatures", "OdometryResult", "dense_refine", "frame_features", "match_frames",
           "refine_with_depth", "rgbd_odometry"]
