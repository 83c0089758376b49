"""RGB-D SLAM with a pose graph: the role RTAB-Map plays in seed 2 (Matsuzaki et al. 2018).

Seed 2 takes its map poses from RTAB-Map's RGB-D SLAM: visual odometry between frames, a
graph of keyframes, loop closures to earlier keyframes, and graph optimisation. Ours, fed one
frame at a time (:class:`RgbdSlam`):

* **Front end.** Each frame's ORB features are computed once
  (:func:`~agrivision.mapping.odometry.frame_features`) and matched with the current keyframe
  by PnP RANSAC (:func:`~agrivision.mapping.odometry.match_frames`; optionally refined by
  Open3D's dense RGB-D odometry, for which the keyframe's images are kept); when that fails,
  with the previous frame, and after a gap of lost frames with the last keyframe that was
  tracked. When all fail the frame is *lost*: its motion is the wheel odometry motion given
  as ``motion_hint`` or, without one, the previous frame's motion again (constant velocity),
  on a weak edge (``lost_information``).
* **Keyframes** every ``keyframe_every`` frames, or sooner once the camera moved or turned
  far enough from its keyframe, its inliers drop, or it was lost. Only keyframes' features are
  stored (no images), which bounds memory on long drives.
* **Loop closures.** Each new keyframe is matched with the earlier keyframes within
  ``loop_radius_m`` and ``loop_max_angle_deg`` of its estimate and at least ``loop_min_gap``
  keyframes back (nearest first, at most ``loop_max_candidates``), accepted with
  ``loop_min_inliers`` PnP inliers. Candidates come from the pose estimate only (no
  appearance search such as RTAB-Map's bag of words): a drift beyond ``loop_radius_m`` is not
  closed.
* **Back end** (:meth:`RgbdSlam.finish`): Open3D's pose graph (keyframe nodes; odometry edges
  certain, loop closures uncertain so that its line process can prune wrong ones), optimised
  with Levenberg-Marquardt; every frame is re-anchored to its keyframe's optimised pose.

Edge information matrices follow Open3D's convention (``[-p_x | I]^T [-p_x | I]`` summed over
the 3-D points of the inliers, so entry (5, 5) counts them). Poses are ``T_world_camera`` of
the optical frame; the world is the first camera.

:func:`open3d_chained_odometry` is the baseline the real-data experiment compares with:
Open3D's own ``compute_rgbd_odometry`` (legacy API, hybrid photometric + geometric Jacobian)
chained frame to frame.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agrivision.config import OdometryConfig, SlamConfig
from agrivision.errors import DataFormatError
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.transforms import SE3
from agrivision.mapping.odometry import FrameFeatures, dense_refine, frame_features, match_frames

FloatArray = NDArray[np.float64]


def rotation_angle_deg(pose: SE3) -> float:
    """Angle (deg) of a pose's rotation."""
    cos = (np.trace(pose.rotation) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def edge_information(points: FloatArray, scale: float = 1.0) -> FloatArray:
    """``(6, 6)`` information of a relative pose supported by ``(K, 3)`` 3-D points (m):
    ``scale * sum_k [-p_k x | I]^T [-p_k x | I]`` (Open3D's ``[alpha beta gamma a b c]`` order,
    as ``get_information_matrix_from_point_clouds`` builds it from correspondences)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    jac = np.zeros((len(p), 3, 6))
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    jac[:, 0, 1], jac[:, 0, 2] = z, -y
    jac[:, 1, 0], jac[:, 1, 2] = -z, x
    jac[:, 2, 0], jac[:, 2, 1] = y, -x
    jac[:, :, 3:] = np.eye(3)
    return scale * np.einsum("kri,krj->ij", jac, jac)


@dataclass(frozen=True)
class _Keyframe:
    frame: int
    features: FrameFeatures
    pose: SE3  # T_world_camera from the front end (before optimisation)
    hint_pose: SE3 | None = None  # T_world_camera chained from the motion hints alone, if every frame had one


@dataclass(frozen=True)
class _Edge:
    source: int  # keyframe indices
    target: int
    source_to_target: SE3
    information: FloatArray
    loop: bool


#: A frame matched with a keyframe: its index, ``T_keyframe_camera``, the PnP inliers and their
#: ``(K, 3)`` points in that keyframe's frame.
_Match = tuple[int, SE3, int, FloatArray]


@dataclass(frozen=True)
class _Frame:
    keyframe: int
    keyframe_from_camera: SE3
    tracked: bool
    stamp_ns: int


class RgbdSlam:
    """Keyframe RGB-D SLAM fed frame by frame (see the module docstring).

    Args:
        config: keyframe, loop-closure and pose-graph parameters (None: the defaults).
        odometry: feature and RANSAC parameters of the front end (None: the defaults).

    Attributes:
        lost: frames whose motion came from the motion hint or constant velocity.
        loop_closures: verified loop-closure edges added to the graph.
    """

    def __init__(self, config: SlamConfig | None = None, odometry: OdometryConfig | None = None) -> None:
        self.config = config or SlamConfig()
        self.odometry = odometry or OdometryConfig()
        self._keyframes: list[_Keyframe] = []
        self._edges: list[_Edge] = []
        self._frames: list[_Frame] = []
        self._camera: PinholeCamera | None = None
        self._previous: tuple[FrameFeatures, SE3] | None = None  # last frame's features and pose
        self._velocity = SE3()  # the last frame-to-frame motion, T_previous_current
        self._keyframe_images: tuple[NDArray[np.uint8], NDArray[np.float32]] | None = None
        self.lost = 0
        self.loop_closures = 0
        # Motion hints chained since the current keyframe (T_keyframe_camera); None once a frame had none.
        self._hint_since_keyframe: SE3 | None = SE3()

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def keyframes(self) -> int:
        """Number of keyframes (pose-graph nodes)."""
        return len(self._keyframes)

    @property
    def stamps_ns(self) -> list[int]:
        """The stamps of the added frames (ns), in order."""
        return [f.stamp_ns for f in self._frames]

    def add(self, rgb: NDArray[np.uint8], depth: NDArray[np.float32], camera: PinholeCamera, stamp_ns: int,
            motion_hint: SE3 | None = None) -> SE3 | None:
        """Track one frame.

        Args:
            rgb: ``(H, W, 3)`` RGB or ``(H, W)`` grey uint8 image.
            depth: ``(H, W)`` depth (m; 0 / NaN = none) registered to ``rgb``.
            camera: the frame's camera (the same for every frame).
            stamp_ns: the frame's time (ns), after the previous frame's.
            motion_hint: the camera's motion since the previous frame, ``T_previous_current``
                in the camera frame (e.g. wheel odometry through the mount), used only when
                visual odometry is lost.

        Returns:
            The frame's front-end pose ``T_world_camera``, or None when it was lost (its
            pose then comes from the hint or constant velocity; :meth:`finish` still gives one).

        Raises:
            DataFormatError: a depth image of another size than the RGB image, another camera
                than the first frame's, or a stamp not after the previous one.
        """
        if self._camera is not None and camera != self._camera:
            raise DataFormatError(f"camera: expected the first frame's camera {self._camera}, got {camera}")
        if self._frames and stamp_ns <= self._frames[-1].stamp_ns:
            raise DataFormatError(f"stamp_ns: expected a time after the previous frame's "
                                  f"{self._frames[-1].stamp_ns} ns, got {stamp_ns}")
        features = frame_features(rgb, depth, camera, self.odometry)
        index = len(self._frames)
        self._camera = camera
        if not self._keyframes:
            self._new_keyframe(index, features, SE3(), rgb, depth, SE3())
            self._frames.append(_Frame(0, SE3(), True, int(stamp_ns)))
            self._previous = (features, SE3())
            return SE3()
        assert self._previous is not None
        kf_index, keyframe = len(self._keyframes) - 1, self._keyframes[-1]
        previous_features, previous_pose = self._previous
        match = self._track(features, kf_index, rgb, depth, camera) or self._fallback(features, index, camera)
        if match is not None:
            target, target_from_camera, inliers, points = match
            keyframe_from_camera = (target_from_camera if target == kf_index else
                                    keyframe.pose.inverse() @ self._keyframes[target].pose @ target_from_camera)
        else:
            self.lost += 1
            target, inliers, points = kf_index, 0, np.zeros((0, 3))
            keyframe_from_camera = keyframe.pose.inverse() @ previous_pose @ (
                motion_hint if motion_hint is not None else self._velocity)
            target_from_camera = keyframe_from_camera
        tracked = match is not None
        chained = self._hint_since_keyframe
        self._hint_since_keyframe = (chained @ motion_hint if chained is not None and motion_hint is not None
                                     else None)
        pose = keyframe.pose @ keyframe_from_camera
        self._velocity = previous_pose.inverse() @ pose
        self._previous = (features, pose)
        cfg = self.config
        if (not tracked or target != kf_index or index - keyframe.frame >= cfg.keyframe_every
                or np.linalg.norm(keyframe_from_camera.translation) >= cfg.keyframe_distance_m
                or rotation_angle_deg(keyframe_from_camera) >= cfg.keyframe_angle_deg
                or inliers < cfg.keyframe_min_inliers):
            information = (self._information(target_from_camera.inverse().apply(points))
                           if tracked else cfg.lost_information * np.eye(6))
            new = len(self._keyframes)
            self._edges.append(_Edge(new, target, target_from_camera, information, loop=False))
            hint = self._hint_since_keyframe
            hint_pose = None
            if hint is not None and cfg.motion_hint_edges:
                self._edges.append(_Edge(new, kf_index, hint, self._hint_information(), loop=False))
                if keyframe.hint_pose is not None:
                    hint_pose = keyframe.hint_pose @ hint
            self._new_keyframe(index, features, pose, rgb, depth, hint_pose)
            self._hint_since_keyframe = SE3()
            self._frames.append(_Frame(new, SE3(), tracked, int(stamp_ns)))
            if tracked:
                self._close_loops(new, camera)
        else:
            self._frames.append(_Frame(kf_index, keyframe_from_camera, tracked, int(stamp_ns)))
        return pose if tracked else None

    def _track(self, features: FrameFeatures, kf_index: int, rgb: NDArray[np.uint8], depth: NDArray[np.float32],
               camera: PinholeCamera) -> _Match | None:
        """The frame matched with the current keyframe (optionally densely refined)."""
        result = match_frames(features, self._keyframes[kf_index].features, camera, self.odometry)
        if result.source_to_target is None or result.inlier_points is None:
            return None
        motion = result.source_to_target
        if self.config.use_dense_refine and self._keyframe_images is not None:
            kf_rgb, kf_depth = self._keyframe_images
            motion = dense_refine(rgb, depth, kf_rgb, kf_depth, camera, motion, self.odometry.max_depth_m)
        return kf_index, motion, result.inliers, result.inlier_points

    def _fallback(self, features: FrameFeatures, index: int, camera: PinholeCamera) -> _Match | None:
        """Lost against the keyframe: the frame matched with the previous frame (chained to its
        keyframe), else, when the keyframe itself was lost (a gap), with the last keyframe that
        was tracked."""
        assert self._previous is not None
        kf_index, keyframe = len(self._keyframes) - 1, self._keyframes[-1]
        candidates: list[tuple[int, FrameFeatures, SE3]] = []
        if index - 1 != keyframe.frame:
            previous_features, previous_pose = self._previous
            candidates.append((kf_index, previous_features, keyframe.pose.inverse() @ previous_pose))
        if not self._frames[keyframe.frame].tracked:
            good = next((j for j in range(kf_index - 1, -1, -1)
                         if self._frames[self._keyframes[j].frame].tracked), None)
            if good is not None:
                candidates.append((good, self._keyframes[good].features, SE3()))
        for target, other, target_from_other in candidates:
            result = match_frames(features, other, camera, self.odometry)
            if result.source_to_target is not None and result.inlier_points is not None:
                return (target, target_from_other @ result.source_to_target, result.inliers,
                        target_from_other.apply(result.inlier_points))
        return None

    def _new_keyframe(self, index: int, features: FrameFeatures, pose: SE3, rgb: NDArray[np.uint8],
                      depth: NDArray[np.float32], hint_pose: SE3 | None = None) -> None:
        self._keyframes.append(_Keyframe(index, features, pose, hint_pose))
        # Images of the current keyframe only, for the dense refinement; earlier ones are dropped.
        self._keyframe_images = (np.asarray(rgb), np.asarray(depth)) if self.config.use_dense_refine else None

    def _close_loops(self, new: int, camera: PinholeCamera) -> None:
        cfg = self.config
        if cfg.loop_max_candidates == 0:
            return
        current = self._keyframes[new]
        candidates: list[tuple[float, int]] = []
        for j in range(new - cfg.loop_min_gap + 1):
            earlier = self._keyframes[j]
            # Along the motion hints when both have them (wheel odometry drifts less than a
            # visual chain through texture-poor turns), else along the front end.
            if cfg.motion_hint_edges and earlier.hint_pose is not None and current.hint_pose is not None:
                relative = earlier.hint_pose.inverse() @ current.hint_pose
            else:
                relative = earlier.pose.inverse() @ current.pose
            distance, angle = float(np.linalg.norm(relative.translation)), rotation_angle_deg(relative)
            if distance <= cfg.loop_radius_m and angle <= cfg.loop_max_angle_deg:
                # Nearest first, distance and angle in units of their limits.
                candidates.append((distance / max(cfg.loop_radius_m, 1e-9) + angle / cfg.loop_max_angle_deg, j))
        strict = self.odometry.model_copy(update={"min_inliers": max(cfg.loop_min_inliers,
                                                                     self.odometry.min_inliers)})
        for _, j in sorted(candidates)[:cfg.loop_max_candidates]:
            result = match_frames(current.features, self._keyframes[j].features, camera, strict)
            if result.source_to_target is not None and result.inlier_points is not None:
                points = result.source_to_target.inverse().apply(result.inlier_points)
                self._edges.append(_Edge(new, j, result.source_to_target,
                                         self._information(points), loop=True))
                self.loop_closures += 1

    def _hint_information(self) -> FloatArray:
        """Information of a motion-hint edge: rotation first (Open3D's order), from its sigmas."""
        cfg = self.config
        rot = 1.0 / np.radians(cfg.hint_rotation_sigma_deg) ** 2
        trans = 1.0 / cfg.hint_translation_sigma_m ** 2
        return np.diag([rot, rot, rot, trans, trans, trans])

    def _information(self, source_points: FloatArray) -> FloatArray:
        """An edge's information from its inliers' 3-D points in the source (new) keyframe's
        frame, where Open3D's misalignment ``X^-1 T_target^-1 T_source`` of the edge lives."""
        return edge_information(source_points, self.config.information_scale)

    def odometry_poses(self) -> list[SE3]:
        """``T_world_camera`` of every frame from the front end alone (no graph optimisation)."""
        return [self._keyframes[f.keyframe].pose @ f.keyframe_from_camera for f in self._frames]

    def tracked(self) -> list[bool]:
        """Per frame: True where visual odometry gave its pose (False: lost)."""
        return [f.tracked for f in self._frames]

    def finish(self) -> list[SE3]:
        """Optimise the pose graph; ``T_world_camera`` of every added frame (the first is the
        identity), each non-keyframe re-anchored to its keyframe's optimised pose.

        Raises:
            DataFormatError: no frame was added.
        """
        if not self._frames:
            raise DataFormatError("RgbdSlam.finish: expected at least one added frame, got none")
        poses = [k.pose for k in self._keyframes]
        # Without loops or hint edges the chain already fits every edge.
        if any(e.loop for e in self._edges) or (self.config.motion_hint_edges and self._has_hint_edges()):
            poses = self._optimise()
        return [poses[f.keyframe] @ f.keyframe_from_camera for f in self._frames]

    def _has_hint_edges(self) -> bool:
        """Whether two non-loop edges join the same keyframes (a visual and a motion-hint one)."""
        pairs = [(e.source, e.target) for e in self._edges if not e.loop]
        return len(pairs) != len(set(pairs))

    def _optimise(self) -> list[SE3]:
        import open3d as o3d

        reg = o3d.pipelines.registration
        graph = reg.PoseGraph()
        for keyframe in self._keyframes:
            graph.nodes.append(reg.PoseGraphNode(keyframe.pose.matrix))
        for e in self._edges:
            graph.edges.append(reg.PoseGraphEdge(e.source, e.target, e.source_to_target.matrix, e.information,
                                                 uncertain=e.loop))
        cfg = self.config
        option = reg.GlobalOptimizationOption(
            max_correspondence_distance=cfg.max_correspondence_m, edge_prune_threshold=cfg.edge_prune_threshold,
            preference_loop_closure=cfg.preference_loop_closure, reference_node=0)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                    reg.GlobalOptimizationConvergenceCriteria(), option)
        # Orthonormalise: the optimiser's rotations drift from SO(3) by rounding only.
        out = []
        for node in graph.nodes:
            m = np.asarray(node.pose)
            u, _, vt = np.linalg.svd(m[:3, :3])
            out.append(SE3(u @ vt, m[:3, 3]))
        return out


def open3d_chained_odometry(frames: Iterable[tuple[NDArray[np.uint8], NDArray[np.float32]]],
                            camera: PinholeCamera, depth_max_m: float = 4.0) -> tuple[list[SE3], int]:
    """Baseline: Open3D's ``compute_rgbd_odometry`` (legacy API, hybrid Jacobian, its default
    options but ``depth_max``) between consecutive frames, chained.

    Args:
        frames: ``(rgb, depth)`` per frame: ``(H, W, 3)`` uint8 and ``(H, W)`` depth (m; 0 /
            NaN = none), registered; an iterable, so frames can be read as they are used.
        camera: the (undistorted) camera of every frame.
        depth_max_m: depth beyond this is ignored (m; Open3D's default 4.0).

    Returns:
        ``T_world_camera`` per frame (the first is the identity) and the number of pairs that
        Open3D reported as failed (their motion is the previous pair's again).
    """
    import open3d as o3d

    intrinsic = o3d.camera.PinholeCameraIntrinsic(camera.width, camera.height, camera.fx, camera.fy,
                                                  camera.cx, camera.cy)
    option = o3d.pipelines.odometry.OdometryOption()
    option.depth_max = depth_max_m
    jacobian = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
    poses: list[SE3] = []
    failed = 0
    velocity = np.eye(4)
    previous = None
    for k, (rgb, depth) in enumerate(frames):
        rgb_arr, depth_arr = np.asarray(rgb), np.asarray(depth)
        if depth_arr.shape != rgb_arr.shape[:2]:
            raise DataFormatError(f"frame {k} depth: expected an (H, W) image of the RGB image's size "
                                  f"{rgb_arr.shape[:2]}, got {depth_arr.shape}")
        camera.check_image(rgb_arr, f"frame {k} rgb")
        colour = np.ascontiguousarray(rgb_arr if rgb_arr.ndim == 3 else np.dstack([rgb_arr] * 3),
                                      dtype=np.uint8)
        metres = np.ascontiguousarray(np.nan_to_num(depth_arr.astype(np.float32), nan=0.0))
        image = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(colour), o3d.geometry.Image(metres),  # type: ignore[call-overload]
            depth_scale=1.0, depth_trunc=depth_max_m, convert_rgb_to_intensity=True)
        if previous is None:
            poses.append(SE3())
        else:
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                ok, motion, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
                    image, previous, intrinsic, np.eye(4), jacobian, option)
            if ok:
                velocity = np.asarray(motion)
            else:
                failed += 1
            u, _, vt = np.linalg.svd(velocity[:3, :3])
            poses.append(poses[-1] @ SE3(u @ vt, velocity[:3, 3]))
        previous = image
    return poses, failed


__all__ = ["RgbdSlam", "edge_information", "open3d_chained_odometry", "rotation_angle_deg"]
