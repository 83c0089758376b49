"""Pose sources of a frame source: pose topics, dual-antenna RTK GNSS, IMU attitude.

* :func:`read_pose_topic`: an Odometry / PoseStamped / PoseWithCovarianceStamped topic as a
  :class:`~agrivision.io.sync.Trajectory` (the robot pose, or wheel odometry for motion);
* :func:`gnss_base_track`: robot pose from dual-antenna RTK GNSS (Bakken et al. 2021 Sec. III-A);
* :func:`imu_orientation_track`: the IMU's world orientation (roll / pitch of the base);
* :func:`tf_track`: a chain of the TF tree (``/tf``, ``/tf_static``), e.g. ``map -> base_link``.

Every source becomes a Trajectory, so the frame source poses every image by one rule
(:func:`agrivision.io.sync.pose_at`: interpolation within ``max_gap_s``, never extrapolation).

The base track is built at the GNSS fix times: each fix (WGS84) is converted to the row map's
local ENU frame, the heading of the same instant (dual-antenna yaw, published as an Imu
orientation) is interpolated onto it, and the antenna lever arm is removed. Images are then
posed by interpolation (:func:`agrivision.io.sync.pose_at_ns`), never by extrapolation.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from agrivision.errors import BagError, DataFormatError, SyncError
from agrivision.geometry import SE3, LocalENU, remove_lever_arm
from agrivision.geometry.transforms import matrix_to_rpy, quat_to_matrix, wrap_angle
from agrivision.io.bags import (
    POSE_MSGTYPES,
    BagReader,
    GnssFix,
    ImuSample,
    PoseSample,
    TfMessage,
    TransformSample,
)
from agrivision.io.sync import Trajectory, pose_at_ns, query_status
from agrivision.sources.pose_fusion import FusionNoise, fuse_gnss

FloatArray = NDArray[np.float64]
#: Associate by header stamps (default) or by bag receive times.
TimeSource = Literal["header", "receive"]


def _yaw_of(quats: FloatArray) -> FloatArray:
    return matrix_to_rpy(quat_to_matrix(quats))[2]


def smooth_track(times_s: FloatArray, values: FloatArray, window_s: float) -> FloatArray:
    """Local linear regression of ``(N, K)`` samples over ``+- window_s / 2`` around each time.

    RTK fixes carry ~white noise of 1.5 cm; a robot at 0.5 m/s moves smoothly over a second,
    so a local line through 2 * 5 neighbours cuts the noise by about sqrt(11) without lagging
    (the fit is centred) and without bending a slalom of metres wavelength noticeably.
    """
    if window_s <= 0:
        return values
    out = np.empty_like(values)
    for i, t in enumerate(times_s):
        near = np.abs(times_s - t) <= window_s / 2
        dt = times_s[near] - t
        if near.sum() < 3 or np.ptp(dt) == 0:
            out[i] = values[i]
            continue
        A = np.column_stack([np.ones(dt.size), dt])
        coef, *_ = np.linalg.lstsq(A, values[near], rcond=None)
        out[i] = coef[0]
    return out


def odometry_steps(odometry: Trajectory, stamps_ns: NDArray[np.int64], max_gap_s: float) -> FloatArray:
    """``(N, 3)`` wheel-odometry motion between consecutive stamps: forward and left (m) in the
    base frame at the earlier stamp, and the yaw change (rad); NaN where the odometry cannot be
    interpolated at either stamp (and in row 0)."""
    pos, quat, ok = pose_at_ns(odometry, stamps_ns, max_gap_s)
    yaw = np.full(len(stamps_ns), np.nan)
    yaw[ok] = _yaw_of(quat[ok])  # NaN rows stay NaN through every step below
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    d = np.diff(pos[:, :2], axis=0)
    steps = np.full((len(stamps_ns), 3), np.nan)
    steps[1:] = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1],
                                 wrap_angle(np.diff(yaw))])
    return steps


def gnss_base_track(fixes: Sequence[GnssFix], headings: Sequence[ImuSample], origin: LocalENU,
                    lever_arm_m: Sequence[float] = (0.0, 0.0, 0.0), max_gap_s: float = 0.5,
                    antenna_yaw: float = 0.0, smoothing_window_s: float = 0.0,
                    fusion: FusionNoise | None = None, odometry: Trajectory | None = None,
                    ) -> tuple[Trajectory, list[tuple[int, str]]]:
    """Base-origin track (ENU) from GNSS fixes and dual-antenna headings.

    Args:
        fixes: NavSatFix records in time order.
        headings: Imu records whose orientation yaw is the GNSS heading (ENU, CCW from east).
        origin: the map's local ENU origin (the row map's).
        lever_arm_m: primary antenna position in the base frame (m).
        max_gap_s: a fix is used only when headings on both sides lie within this gap.
        antenna_yaw: heading offset of the antenna baseline in the base frame (rad).
        smoothing_window_s: local linear smoothing of positions and headings over this window
            (0 = raw fixes, as seed 1; see :func:`smooth_track`).
        fusion: fuse fixes, headings and ``odometry`` by a Kalman filter / RTS smoother instead
            (:func:`agrivision.sources.pose_fusion.fuse_gnss`; ``smoothing_window_s`` is then
            not used). Outliers it rejects are returned with the dropped fixes; segments are
            split at gaps longer than ``fusion.max_gap_s`` and never bridged.
        odometry: wheel odometry (any frame; only its motion is used), for ``fusion``.

    Returns:
        The trajectory (``frame_id`` "enu", child "base_link"; flat: roll = pitch = 0) and the
        fixes dropped as ``(stamp_ns, reason)``.

    Raises:
        SyncError: fewer than two usable fixes (no trajectory can be interpolated).
    """
    if not fixes:
        raise SyncError("GNSS: no NavSatFix messages")
    if not headings:
        raise SyncError("GNSS heading: no heading messages (dual-antenna Imu orientation)")
    h_t = np.array([h.timestamp_ns for h in headings], dtype=np.int64)
    h_quats = np.array([h.quat_xyzw if h.quat_xyzw is not None else [np.nan] * 4 for h in headings])
    usable = np.all(np.isfinite(h_quats), axis=1)
    if not usable.any():
        raise SyncError("GNSS heading: no heading message with a finite orientation")
    order = np.flatnonzero(usable)[np.argsort(h_t[usable], kind="stable")]
    order = order[np.concatenate([[True], np.diff(h_t[order]) > 0])]  # one heading per stamp
    h_t, h_quats = h_t[order], h_quats[order]
    h_yaw = np.unwrap(_yaw_of(h_quats))
    f_t = np.array([f.timestamp_ns for f in fixes], dtype=np.int64)
    order = np.argsort(f_t, kind="stable")
    order = order[np.concatenate([[True], np.diff(f_t[order]) > 0])]  # one fix per stamp (the first)
    fixes = [fixes[i] for i in order]
    f_t = f_t[order]
    epoch = int(f_t[0])
    # The frame source's one matching rule: a heading is interpolated only between two headings
    # at most max_gap_s apart (io.sync.query_status), never extrapolated.
    heading_track = Trajectory.from_stamps_ns(h_t, np.zeros((len(h_t), 3)), h_quats)
    valid, reasons = query_status(heading_track, heading_track.to_seconds(f_t), max_gap_s)
    keep = np.flatnonzero(valid).tolist()
    dropped = [(int(f_t[k]), "no GNSS heading: " + str(reasons[k]).replace("pose", "heading"))
               for k in np.flatnonzero(~valid)]
    if len(keep) < 2:
        raise SyncError(f"GNSS: {len(keep)} fixes with a heading, need at least 2 to pose images")
    idx = np.array(keep)
    t_rel = (f_t[idx] - epoch) / 1e9
    yaw = np.interp(f_t[idx].astype(np.float64), h_t.astype(np.float64), h_yaw)
    yaw = yaw - antenna_yaw
    enu = origin.to_enu([fixes[k].lat for k in idx], [fixes[k].lon for k in idx],
                        [fixes[k].alt for k in idx])
    if fusion is not None:
        steps = None if odometry is None else odometry_steps(odometry, f_t[idx], max_gap_s)
        fused = fuse_gnss(t_rel, enu, yaw, fusion, steps)
        enu, yaw = fused.positions, fused.yaw
        dropped += [(int(f_t[idx[k]]), why) for k, why in fused.rejected]
    else:
        smoothed = smooth_track(t_rel, np.column_stack([enu, yaw]), smoothing_window_s)
        enu, yaw = smoothed[:, :3], smoothed[:, 3]
    base = remove_lever_arm(enu, lever_arm_m, yaw)
    quats = np.array([SE3.from_rpy(yaw=float(y)).quat for y in yaw])
    return Trajectory(t_rel, base, quats, frame_id="enu", child_frame_id="base_link",
                      epoch_ns=epoch), dropped


def imu_orientation_track(samples: Sequence[ImuSample]) -> Trajectory:
    """World orientations of Imu messages as a trajectory (positions zero; roll and pitch of the
    base are read from the interpolated orientation)."""
    usable = [s for s in samples if s.quat_xyzw is not None and np.all(np.isfinite(s.quat_xyzw))]
    if not usable:
        raise SyncError("IMU: no orientation in the Imu messages")
    stamps = np.array([s.timestamp_ns for s in usable], dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    keep = order[np.concatenate([[True], np.diff(stamps[order]) > 0])]
    return Trajectory.from_stamps_ns(stamps[keep], np.zeros((len(keep), 3)),
                                     np.stack([usable[i].quat_xyzw for i in keep]),
                                     frame_id="world", child_frame_id=usable[0].frame_id)


def read_pose_topic(bag: BagReader, topic: str, *, time_source: TimeSource = "header") -> Trajectory:
    """The poses of an Odometry / PoseStamped / PoseWithCovarianceStamped topic, sorted by time
    (samples with an already-seen stamp are dropped).

    Raises:
        TopicNotFoundError: ``topic`` is not in the bag.
        BagError: ``topic`` is not a pose topic or has no valid messages.
        DataFormatError: mixed frame ids, or a non-finite pose when the reader does not skip.
    """
    msgtype = bag.msgtype(topic)
    if msgtype not in POSE_MSGTYPES:
        raise BagError(f"{bag.path}: topic '{topic}' is {msgtype}; expected a pose topic "
                       f"({', '.join(POSE_MSGTYPES)})")
    samples = [r for r in bag.messages([topic]) if isinstance(r, PoseSample)]
    if not samples:
        raise BagError(f"{bag.path}: topic '{topic}' has no valid pose messages")
    frames = {s.frame_id for s in samples}
    if len(frames) > 1:
        raise DataFormatError(f"{bag.path}: topic '{topic}' mixes poses in frames {sorted(frames)}; "
                              "expected one frame_id")
    stamps = np.array([s.timestamp_ns if time_source == "header" else s.receive_ns for s in samples],
                      dtype=np.int64)
    # Header stamps can be out of receive order; equal stamps keep the first sample.
    order = np.argsort(stamps, kind="stable")
    keep = np.concatenate([[True], np.diff(stamps[order]) > 0])
    chosen = order[keep]
    return Trajectory.from_stamps_ns(stamps[chosen], np.stack([samples[i].position for i in chosen]),
                                     np.stack([samples[i].quat_xyzw for i in chosen]),
                                     frame_id=samples[0].frame_id,
                                     child_frame_id=samples[0].child_frame_id)


def trajectory_from_bag(path: str | os.PathLike[str], topic: str, *, skip_invalid: bool = False,
                        time_source: TimeSource = "header") -> Trajectory:
    """:func:`read_pose_topic` of a bag file (opened and closed here)."""
    with BagReader(path, skip_invalid=skip_invalid) as bag:
        return read_pose_topic(bag, topic, time_source=time_source)


def tf_track(messages: Sequence[TfMessage], parent: str, child: str,
             max_gap_s: float = 0.5) -> Trajectory:
    """``T_parent_child`` over time from TF messages (``/tf`` and ``/tf_static``).

    The chain from ``parent`` to ``child`` is found in the TF tree (edges may be walked against
    their direction, as inverses). Static edges (a single transform, as ``/tf_static`` holds)
    are constant; the chain is sampled at the stamps of its moving edges, each interpolated by
    the one matching rule (within ``max_gap_s``), and samples where one cannot be are left out.

    Raises:
        SyncError: no chain links the frames, or it has no moving transform.
    """
    edges: dict[tuple[str, str], list[TransformSample]] = {}
    for msg in messages:
        for t in msg.transforms:
            edges.setdefault((t.parent, t.child), []).append(t)
    path = _tf_path(edges, parent, child)
    if path is None:
        frames = sorted({f for edge in edges for f in edge})
        raise SyncError(f"TF: no chain of transforms from '{parent}' to '{child}' (frames: "
                        f"{', '.join(frames) or 'none'})")
    tracks: list[tuple[Trajectory | SE3, bool]] = []  # (edge pose or track, inverted)
    for a, b in path:
        inverted = (a, b) not in edges
        samples = sorted(edges[(b, a) if inverted else (a, b)], key=lambda t: t.timestamp_ns)
        stamps = np.array([t.timestamp_ns for t in samples], dtype=np.int64)
        keep = np.concatenate([[True], np.diff(stamps) > 0])
        if keep.sum() == 1:
            tracks.append((SE3.from_quat(samples[-1].position, samples[-1].quat_xyzw), inverted))
            continue
        chosen = [samples[i] for i in np.flatnonzero(keep)]
        tracks.append((Trajectory.from_stamps_ns(stamps[keep], np.stack([t.position for t in chosen]),
                                                 np.stack([t.quat_xyzw for t in chosen])), inverted))
    moving = [tr for tr, _ in tracks if isinstance(tr, Trajectory)]
    if not moving:
        raise SyncError(f"TF: the chain '{parent}' -> '{child}' is static; give the pose as a calibration")
    times = np.unique(np.concatenate([tr.times_ns for tr in moving]))
    ok = np.ones(times.size, dtype=bool)
    poses = [SE3()] * times.size
    for track, inverted in tracks:
        if isinstance(track, SE3):
            edge = [track.inverse() if inverted else track] * times.size
        else:
            pos, quat, valid = pose_at_ns(track, times, max_gap_s)
            ok &= valid
            edge = [SE3.from_quat(p, q) if v else SE3() for p, q, v in zip(pos, quat, valid, strict=True)]
            if inverted:
                edge = [e.inverse() for e in edge]
        poses = [a @ b for a, b in zip(poses, edge, strict=True)]
    if ok.sum() == 0:
        raise SyncError(f"TF: the moving transforms of '{parent}' -> '{child}' never overlap")
    chosen_poses = [p for p, v in zip(poses, ok, strict=True) if v]
    return Trajectory.from_stamps_ns(times[ok], np.stack([p.translation for p in chosen_poses]),
                                     np.stack([p.quat for p in chosen_poses]), frame_id=parent,
                                     child_frame_id=child)


def _tf_path(edges: dict[tuple[str, str], list[TransformSample]], start: str,
             goal: str) -> list[tuple[str, str]] | None:
    """Frames ``start -> ... -> goal`` as hops ``(a, b)`` (breadth first over both directions)."""
    neighbours: dict[str, set[str]] = {}
    for a, b in edges:
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    previous: dict[str, str | None] = {start: None}
    queue = [start]
    while queue:
        frame = queue.pop(0)
        if frame == goal:
            hops: list[tuple[str, str]] = []
            while previous[frame] is not None:
                before = previous[frame]
                assert before is not None
                hops.append((before, frame))
                frame = before
            return hops[::-1] if hops else None
        for nxt in sorted(neighbours.get(frame, ())):
            if nxt not in previous:
                previous[nxt] = frame
                queue.append(nxt)
    return None
