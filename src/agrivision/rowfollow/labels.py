"""Seed 1 Sec. III-A: automatic crop-row labels by projecting the field model into images.

Every pixel's ground point is classified 1 crop / 2 lane / 0 background (outside the
modelled rows and lanes, beyond the extent, at or above the horizon) by the
:class:`~agrivision.rowfollow.fieldmodel.FieldModel` placed at the robot's lateral offset and
heading deviation relative to the local row.

Two exact implementations:

* :meth:`LabelProjector.project` (fast path, undistorted cameras): ground lines map to image
  lines, so each model rectangle is clipped to the camera's near plane, projected and filled
  as a polygon (sub-pixel vertices, pixel-centre sampling).
* :meth:`LabelProjector.project_per_pixel` (reference, any camera): the ground point of
  every pixel (a per-pixel lookup table from the geometry core, rebuilt only when roll or
  pitch change) is transformed into the row frame and classified.

The pose comes from GNSS (:func:`gnss_base_track`): antenna position and dual-antenna
heading, lever arm removed, interpolated to each image time. "Without GNSS" assumes perfect
alignment with the row (offset 0, deviation 0), as the paper's ablation.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.classes import BACKGROUND
from agrivision.errors import GeometryError
from agrivision.geometry import SE3, Mount, PinholeCamera, ground_from_base, ground_lookup
from agrivision.rowfollow.fieldmodel import FieldModel, LocalRow
from agrivision.rowfollow.terrain import SurveyedSurface, intersect_surface

FloatArray = NDArray[np.float64]

#: Fixed-point bits for cv2.fillPoly vertices (1/16 px).
_SUBPIXEL_BITS = 4
#: Polygons are clipped to points at least this far in front of the camera (m).
_NEAR_PLANE_M = 1e-3


def _clip_near(poly: FloatArray, near: float) -> FloatArray:
    """Sutherland-Hodgman clip of a ``(N, 3)`` optical-frame polygon to ``z >= near``."""
    out = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        p_in, q_in = p[2] >= near, q[2] >= near
        if p_in:
            out.append(p)
        if p_in != q_in:
            t = (near - p[2]) / (q[2] - p[2])
            out.append(p + t * (q - p))
    return np.array(out).reshape(-1, 3)


@dataclass
class LabelProjector:
    """Projects a :class:`FieldModel` into the images of one camera on one mount.

    Args:
        camera: intrinsics of the labelled images (or of a resized mask size).
        mount: camera pose on the base.
        model: the rectangles' geometry.
    """

    camera: PinholeCamera
    mount: Mount
    model: FieldModel

    def __post_init__(self) -> None:
        self._lut_key: tuple[float, float] | None = None
        self._lut_xy: FloatArray | None = None
        self._rays: FloatArray | None = None

    def _optical_from_row(self, offset: float, deviation: float, roll: float, pitch: float) -> SE3:
        # Row frame -> ground frame: the robot stands at (0, offset) rotated by the deviation.
        ground_from_row = SE3.from_rpy((0.0, 0.0, 0.0), yaw=-deviation) @ SE3(
            np.eye(3), np.array([0.0, -offset, 0.0]))
        optical_from_ground = (ground_from_base(roll, pitch) @ self.mount.base_from_optical).inverse()
        return optical_from_ground @ ground_from_row

    def project(self, offset: float = 0.0, deviation: float = 0.0, roll: float = 0.0,
                pitch: float = 0.0) -> NDArray[np.uint8]:
        """Label mask ``(H, W)`` uint8 for a robot at ``offset`` (m, > 0 left of the row) and
        ``deviation`` (rad, > 0 CCW), with base ``roll`` / ``pitch`` over the ground (rad)."""
        if self.camera.has_distortion:
            return self.project_per_pixel(offset, deviation, roll, pitch)
        _check_pose(offset, deviation, roll, pitch)
        cam = self.camera
        T = self._optical_from_row(offset, deviation, roll, pitch)
        strips = self.model.strips()
        e = self.model.extent_m
        corners = np.array([[[0.0, lo, 0.0], [e, lo, 0.0], [e, hi, 0.0], [0.0, hi, 0.0]]
                            for _, lo, hi in strips]).reshape(-1, 3)
        optical = T.apply(corners).reshape(len(strips), 4, 3)
        uv_all, _ = cam.project(optical)
        mask = np.zeros((cam.height, cam.width), np.uint8)
        scale = 1 << _SUBPIXEL_BITS
        box = (-cam.width, -cam.height, 2 * cam.width, 2 * cam.height)
        for (cls, _, _), poly3, uv in zip(strips, optical, uv_all, strict=True):
            # Slow path only for polygons crossing the near plane or reaching far off-screen:
            # such vertices would overflow OpenCV's fixed point. Clipping a convex polygon to
            # a box around the image keeps its part inside the image unchanged.
            if np.any(poly3[:, 2] < _NEAR_PLANE_M) or np.any(uv < box[:2]) or np.any(uv > box[2:]):
                poly3 = _clip_near(poly3, _NEAR_PLANE_M)
                if len(poly3) < 3:
                    continue
                uv = _clip_box(cam.project(poly3)[0], *box)
                if len(uv) < 3:
                    continue
            pts = np.rint(uv * scale).astype(np.int32)
            cv2.fillPoly(mask, [pts], int(cls), lineType=cv2.LINE_8, shift=_SUBPIXEL_BITS)
        return mask

    def project_per_pixel(self, offset: float = 0.0, deviation: float = 0.0, roll: float = 0.0,
                          pitch: float = 0.0) -> NDArray[np.uint8]:
        """Reference implementation: classify every pixel's ground point (same arguments)."""
        _check_pose(offset, deviation, roll, pitch)
        if self._lut_key != (roll, pitch) or self._lut_xy is None:
            self._lut_xy = ground_lookup(self.camera, self.mount, roll, pitch).xy
            self._lut_key = (roll, pitch)
        gx, gy = self._lut_xy[..., 0], self._lut_xy[..., 1]
        c, s = np.cos(deviation), np.sin(deviation)
        along = c * gx - s * gy
        across = offset + s * gx + c * gy
        return self.model.classify(along, across)


    def project_on_surface(self, world_from_base: SE3, row: LocalRow, surface: SurveyedSurface
                           ) -> NDArray[np.uint8]:
        """Label mask ``(H, W)`` with the model laid on the surveyed ground instead of a plane
        (ours): each pixel's ray meets ``surface`` (:func:`~agrivision.rowfollow.terrain.intersect_surface`)
        and the hit is classified in ``row``'s frame (along from the robot's foot on the row,
        across from its centre line).

        Args:
            world_from_base: base pose in the row map's frame, its origin on the ground.
            row: the locally fitted row the model is placed on.
            surface: the surveyed ground.
        """
        if self._rays is None:
            self._rays = self.camera.pixel_rays(self.camera.pixel_grid()).reshape(-1, 3)
        world_from_optical = world_from_base @ self.mount.base_from_optical
        hits = intersect_surface(world_from_optical.translation,
                                 self._rays @ world_from_optical.rotation.T, surface)
        along, across = np.moveaxis(row.to_row_frame(hits[:, :2]), -1, 0)
        return self.model.classify(along, across).reshape(self.camera.height, self.camera.width)


def _clip_box(uv: FloatArray, x0: float, y0: float, x1: float, y1: float) -> FloatArray:
    """Clip a convex 2-D polygon to an axis-aligned box (Sutherland-Hodgman, 4 edges)."""
    poly = uv
    for axis, bound, keep_greater in ((0, x0, True), (0, x1, False), (1, y0, True), (1, y1, False)):
        if len(poly) == 0:
            break
        out = []
        for i in range(len(poly)):
            p, q = poly[i], poly[(i + 1) % len(poly)]
            p_in = p[axis] >= bound if keep_greater else p[axis] <= bound
            q_in = q[axis] >= bound if keep_greater else q[axis] <= bound
            if p_in:
                out.append(p)
            if p_in != q_in:
                t = (bound - p[axis]) / (q[axis] - p[axis])
                out.append(p + t * (q - p))
        poly = np.array(out).reshape(-1, 2)
    return poly


def _check_pose(offset: float, deviation: float, roll: float, pitch: float) -> None:
    values = {"lateral offset": offset, "heading deviation": deviation, "roll": roll, "pitch": pitch}
    for name, value in values.items():
        if not np.isfinite(value):
            raise GeometryError(f"label pose {name}: expected a finite number, got {value}")


def reference_mask(class_mask: NDArray[np.uint8], strip_mask: NDArray[np.int16], followed_row: int,
                   along_m: FloatArray, model: FieldModel) -> NDArray[np.uint8]:
    """Seed 1's manual-label rule applied to a full ground-truth class mask.

    Keeps crop / lane pixels of the ``model.crop_rows`` middle rows and ``model.lanes`` middle
    lanes around ``followed_row`` (strip index: ``2 i`` crop row i, ``2 i + 1`` lane between
    rows i and i + 1) and within ``0 <= along <= extent`` ahead of the robot; all else 0.

    Args:
        class_mask: ``(H, W)`` true classes (0 / 1 / 2).
        strip_mask: ``(H, W)`` true strip index (-1 = none).
        followed_row: index of the row the robot drives over.
        along_m: ``(H, W)`` distance of each pixel's surface point ahead of the robot along the
            row (m; NaN for sky).
        model: rows, lanes and extent of the labelling policy.
    """
    k_max = (model.crop_rows - 1) // 2
    rows = {2 * (followed_row + k) for k in range(-k_max, k_max + 1)}
    j_max = model.lanes // 2
    lanes = {2 * (followed_row + j) + 1 for j in range(-j_max, j_max)}
    keep = np.isin(strip_mask, sorted(rows | lanes))
    with np.errstate(invalid="ignore"):
        keep &= (along_m >= 0) & (along_m <= model.extent_m)
    return np.where(keep, class_mask, BACKGROUND).astype(np.uint8)
