"""Rigid transforms: rotations, SE(3) poses and the camera mount on the robot.

Conventions (ROS REP 103):

* robot base frame: x forward, y left, z up;
* camera optical frame: x right, y down, z forward (out of the lens);
* roll, pitch, yaw are rotations about the fixed x, y, z axes applied in that order,
  i.e. ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``;
* quaternions are ``(x, y, z, w)``, as in ROS messages.

A pose ``T_ab`` maps points expressed in frame ``b`` into frame ``a``:
``p_a = T_ab.apply(p_b)``. Poses compose as ``T_ac = T_ab @ T_bc``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from agrivision.errors import GeometryError

FloatArray = NDArray[np.float64]

#: Rotation whose columns are the optical-frame axes (x right, y down, z forward) written in
#: a body frame with x forward, y left, z up. It turns a forward-looking camera body into the
#: optical convention: ``p_body = OPTICAL_TO_BODY @ p_optical``.
OPTICAL_TO_BODY: FloatArray = np.array(
    [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=np.float64
)


def _finite(name: str, value: ArrayLike) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name}: expected finite numbers, got {arr!r}")
    return arr


def rpy_to_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> FloatArray:
    """Rotation matrix from roll, pitch, yaw (radians, fixed axes x-y-z).

    Args:
        roll, pitch, yaw: scalars or arrays of one shape ``(...)``.

    Returns:
        ``(..., 3, 3)`` rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
    """
    r, p, y = np.broadcast_arrays(
        _finite("roll", roll), _finite("pitch", pitch), _finite("yaw", yaw)
    )
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out = np.empty(r.shape + (3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def matrix_to_rpy(rotation: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Roll, pitch, yaw (radians) of ``(..., 3, 3)`` rotations; inverse of :func:`rpy_to_matrix`.

    Pitch is in ``[-pi/2, pi/2]``; at gimbal lock (|pitch| = pi/2) roll is set to 0.
    """
    m = _finite("rotation", rotation)
    if m.shape[-2:] != (3, 3):
        raise GeometryError(f"rotation: expected shape (..., 3, 3), got {m.shape}")
    pitch = np.arcsin(np.clip(-m[..., 2, 0], -1.0, 1.0))
    locked = np.abs(m[..., 2, 0]) > 1.0 - 1e-12
    roll = np.where(locked, 0.0, np.arctan2(m[..., 2, 1], m[..., 2, 2]))
    yaw = np.where(
        locked, np.arctan2(-m[..., 0, 1], m[..., 1, 1]), np.arctan2(m[..., 1, 0], m[..., 0, 0])
    )
    return roll, pitch, yaw


def quat_to_matrix(quat_xyzw: ArrayLike) -> FloatArray:
    """``(..., 4)`` quaternions ``(x, y, z, w)`` to ``(..., 3, 3)`` rotations (normalised first)."""
    q = _finite("quaternion", quat_xyzw)
    if q.shape[-1] != 4:
        raise GeometryError(f"quaternion: expected shape (..., 4) as (x, y, z, w), got {q.shape}")
    norm = np.linalg.norm(q, axis=-1)
    if np.any(norm < 1e-12):
        raise GeometryError("quaternion: expected a non-zero quaternion")
    flat = Rotation.from_quat(q.reshape(-1, 4)).as_matrix()
    return flat.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(rotation: ArrayLike) -> FloatArray:
    """``(..., 3, 3)`` rotations to ``(..., 4)`` unit quaternions ``(x, y, z, w)`` with w >= 0."""
    m = _finite("rotation", rotation)
    if m.shape[-2:] != (3, 3):
        raise GeometryError(f"rotation: expected shape (..., 3, 3), got {m.shape}")
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat()
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(m.shape[:-2] + (4,))


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles (radians) to ``[-pi, pi)``."""
    a = np.asarray(angle, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class SE3:
    """A rigid transform ``p_a = R @ p_b + t`` (frame ``b`` into frame ``a``).

    Attributes:
        rotation: ``(3, 3)`` rotation matrix.
        translation: ``(3,)`` translation in metres.
    """

    rotation: FloatArray = field(default_factory=lambda: np.eye(3))
    translation: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        rot = _finite("rotation", self.rotation)
        trans = _finite("translation", self.translation).reshape(-1)
        if rot.shape != (3, 3):
            raise GeometryError(f"rotation: expected shape (3, 3), got {rot.shape}")
        if trans.shape != (3,):
            raise GeometryError(f"translation: expected shape (3,), got {trans.shape}")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise GeometryError("rotation: expected an orthonormal matrix with det +1")
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "translation", trans)

    @classmethod
    def identity(cls) -> SE3:
        return cls()

    @classmethod
    def from_rpy(
        cls, xyz: ArrayLike = (0.0, 0.0, 0.0), roll: float = 0.0, pitch: float = 0.0,
        yaw: float = 0.0,
    ) -> SE3:
        """Pose from a translation ``xyz`` (m) and roll, pitch, yaw (rad)."""
        return cls(rpy_to_matrix(roll, pitch, yaw), np.asarray(xyz, dtype=np.float64))

    @classmethod
    def from_quat(cls, xyz: ArrayLike, quat_xyzw: ArrayLike) -> SE3:
        """Pose from a translation (m) and a quaternion ``(x, y, z, w)``."""
        return cls(quat_to_matrix(quat_xyzw), np.asarray(xyz, dtype=np.float64))

    @classmethod
    def from_matrix(cls, matrix: ArrayLike) -> SE3:
        """Pose from a ``(4, 4)`` or ``(3, 4)`` homogeneous matrix."""
        m = _finite("matrix", matrix)
        if m.shape not in ((4, 4), (3, 4)):
            raise GeometryError(f"matrix: expected shape (4, 4) or (3, 4), got {m.shape}")
        return cls(m[:3, :3], m[:3, 3])

    @property
    def matrix(self) -> FloatArray:
        """``(4, 4)`` homogeneous matrix."""
        out = np.eye(4)
        out[:3, :3] = self.rotation
        out[:3, 3] = self.translation
        return out

    @property
    def quat(self) -> FloatArray:
        """Rotation as a ``(4,)`` quaternion ``(x, y, z, w)``."""
        return matrix_to_quat(self.rotation)

    @property
    def rpy(self) -> tuple[float, float, float]:
        """Rotation as (roll, pitch, yaw) in radians."""
        r, p, y = matrix_to_rpy(self.rotation)
        return float(r), float(p), float(y)

    def inverse(self) -> SE3:
        rt = self.rotation.T
        return SE3(rt, -rt @ self.translation)

    def __matmul__(self, other: SE3) -> SE3:
        rot = self.rotation @ other.rotation
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9):
            # Long chains (odometry, pose graphs) accumulate rounding: project back onto SO(3).
            u, _, vt = np.linalg.svd(rot)
            rot = u @ vt
        return SE3(rot, self.rotation @ other.translation + self.translation)

    def apply(self, points: ArrayLike) -> FloatArray:
        """Transform ``(..., 3)`` points from frame ``b`` into frame ``a``."""
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1] != 3:
            raise GeometryError(f"points: expected shape (..., 3), got {p.shape}")
        return p @ self.rotation.T + self.translation

    def rotate(self, vectors: ArrayLike) -> FloatArray:
        """Rotate ``(..., 3)`` direction vectors (no translation)."""
        v = np.asarray(vectors, dtype=np.float64)
        if v.shape[-1] != 3:
            raise GeometryError(f"vectors: expected shape (..., 3), got {v.shape}")
        return v @ self.rotation.T


def interpolate_poses(
    times: ArrayLike,
    positions: ArrayLike,
    quats_xyzw: ArrayLike,
    query_times: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Interpolate a trajectory: linear in position, spherical-linear (slerp) in rotation.

    Args:
        times: ``(N,)`` strictly increasing sample times (s), N >= 2.
        positions: ``(N, 3)`` positions (m).
        quats_xyzw: ``(N, 4)`` orientations ``(x, y, z, w)``.
        query_times: ``(M,)`` times inside ``[times[0], times[-1]]``.

    Returns:
        ``(M, 3)`` positions and ``(M, 4)`` quaternions.

    Raises:
        GeometryError: on bad shapes, unsorted times or queries outside the sample range
            (this function never extrapolates; callers that allow a gap clamp first).
    """
    t = _finite("times", times).reshape(-1)
    pos = _finite("positions", positions)
    q = _finite("quaternions", quats_xyzw)
    tq = _finite("query_times", query_times).reshape(-1)
    if t.size < 2 or pos.shape != (t.size, 3) or q.shape != (t.size, 4):
        raise GeometryError(
            f"trajectory: expected N>=2 times with (N, 3) positions and (N, 4) quaternions, "
            f"got {t.shape}, {pos.shape}, {q.shape}"
        )
    if np.any(np.diff(t) <= 0):
        raise GeometryError("times: expected strictly increasing timestamps")
    if tq.size and (tq.min() < t[0] or tq.max() > t[-1]):
        raise GeometryError(
            f"query_times: expected times within [{t[0]}, {t[-1]}], got [{tq.min()}, {tq.max()}]"
        )
    out_pos = np.stack([np.interp(tq, t, pos[:, k]) for k in range(3)], axis=-1)
    out_q = Slerp(t, Rotation.from_quat(q))(tq).as_quat()
    out_q = np.where(out_q[:, 3:4] < 0, -out_q, out_q)
    return out_pos, out_q


@dataclass(frozen=True)
class Mount:
    """Pose of a camera on the robot.

    The camera body (x forward, y left, z up, like the base) sits at ``xyz`` in the base frame
    and is rotated by ``roll``, ``pitch``, ``yaw`` relative to the base; pitch > 0 tilts the
    camera *down* (REP 103: positive pitch about y-left rotates x-forward towards -z).
    The optical frame follows from :data:`OPTICAL_TO_BODY`.

    Attributes:
        xyz: camera position in the base frame (m).
        roll, pitch, yaw: camera body orientation relative to the base (rad).
    """

    xyz: tuple[float, float, float] = (0.0, 0.0, 1.0)
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        _finite("mount", [*self.xyz, self.roll, self.pitch, self.yaw])
        object.__setattr__(self, "xyz", tuple(float(v) for v in self.xyz))

    @classmethod
    def tilted(
        cls, height: float, tilt_down: float, lateral: float = 0.0, forward: float = 0.0
    ) -> Mount:
        """Camera at ``height`` (m) above the base origin, pitched ``tilt_down`` (rad) down.

        ``lateral`` > 0 places the camera to the left of the base origin.
        """
        return cls(xyz=(forward, lateral, height), pitch=tilt_down)

    @property
    def base_from_optical(self) -> SE3:
        """``T_base_optical``: maps optical-frame points into the base frame."""
        body = rpy_to_matrix(self.roll, self.pitch, self.yaw)
        return SE3(body @ OPTICAL_TO_BODY, np.asarray(self.xyz))

    @classmethod
    def from_base_from_optical(cls, pose: SE3) -> Mount:
        """Inverse of :attr:`base_from_optical` (e.g. for a calibrated 3x4 extrinsic)."""
        body = pose.rotation @ OPTICAL_TO_BODY.T
        r, p, y = matrix_to_rpy(body)
        return cls(xyz=tuple(pose.translation), roll=float(r), pitch=float(p), yaw=float(y))
