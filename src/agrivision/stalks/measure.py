"""One stereo frame of a sorghum row to measured stalks (Baweja et al. 2017, Fig. 2).

1. **Depth** (Sec. 3.1): OpenCV SGBM on the rectified pair, run on the images scaled by
   ``stereo_scale`` (the disparity search is the pipeline's costliest step; depth only sets the
   metric scale of a width and a stalk's position, so half resolution is enough), its search
   window covering ``min_depth_m .. max_depth_m``; the depth is resized back to the image.
2. **Ground** (Sec. 4.3: "a part of ground is visible in every image"): a RANSAC plane on the
   depth points of the image's lower rows near the ground the camera mount predicts, accepted
   only when its normal points up in the image.
3. **Detection** (Sec. 3.2): the detector's boxes (:mod:`.detector`), given to :func:`measure_frame`.
4. **Measuring band**: for each box, the image rows where its centre columns' depth points lie
   ``measure_height_m +- band_half_m`` above the ground plane (per-row medians).
5. **Mask** (Sec. 3.3): a :class:`Masker` returns the stalk mask of the box's band (the per-snip
   FCN, a whole-image FCN, or the renderer's exact masks for the ablation); blobs away from the
   box's centre columns (neighbouring stalks inside the snip) are dropped.
6. **Width** (Sec. 3.4, Algorithm 1): :func:`agrivision.stalks.width.stalk_width`.
7. **Position**: the stalk's point at the measuring height (at the mean column and median depth
   of its mask pixels once it has a mask, else at the box's centre columns), in the odometry frame when the
   frame has odometry (``T_odom_base @ T_base_optical``), for merging views (:mod:`.count`).

Every box yields a :class:`StalkView` with a ``status``; a frame that cannot be measured at all
(no valid disparity, no ground, mismatched images) raises :class:`DataFormatError`, which the
runner lists as a skipped frame.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.config import StalkCountConfig, StalkWidthConfig, StereoConfig
from agrivision.errors import DataFormatError, GeometryError
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.planes import Plane, estimate_ground_plane
from agrivision.geometry.stereo import depth_from_disparity
from agrivision.geometry.transforms import SE3
from agrivision.stalks.stereo import disparity_sgbm, disparity_window
from agrivision.stalks.width import stalk_width

FloatArray = NDArray[np.float64]

#: The ground plane is fitted to the depth points of this lower share of the image rows (the
#: camera is pitched down so the ground fills the bottom of every frame).
GROUND_ROWS_SHARE = 0.3
#: A ground plane whose normal is farther than this from the image's "up" (optical -y) is the
#: row of stalks or a leaf, not the ground.
MAX_GROUND_TILT_DEG = 45.0
#: A frame needs this share of valid disparities to be measured (a black right image, a lost
#: camera, leaves 2 % of chance matches).
MIN_VALID_DISPARITY_SHARE = 0.05
#: A box's depth is the median over its central columns: this share of the box width.
CENTRE_COLUMNS_SHARE = 0.5
#: Fewest valid depths under a box's centre columns to place it.
MIN_BOX_DEPTHS = 10
#: Mask blobs must reach this share of the box width from the box centre (else: a neighbour).
BLOB_CENTRE_SHARE = 0.25


@dataclass(frozen=True)
class Detections:
    """Stalks found in one image (:mod:`.detector`).

    Attributes:
        boxes: ``(K, 4)`` float32 ``[u0, v0, u1, v1]`` in the unrotated image (px, pixel edges),
            highest score first.
        scores: ``(K,)`` float32 in [0, 1].
    """

    boxes: NDArray[np.float32]
    scores: NDArray[np.float32]

    def __len__(self) -> int:
        return int(self.scores.shape[0])


Detector = Callable[[NDArray[np.uint8]], Detections]


class Masker(Protocol):
    """Stalk masks of snip regions of one frame.

    ``regions`` are integer ``(u0, v0, u1, v1)`` rectangles (pixel edges, inside the image) with
    the box each was cut for; the result holds one ``(v1 - v0, u1 - u0)`` uint8 0/1 mask per
    region, or a string saying why that region got none."""

    def __call__(self, image: NDArray[np.uint8], regions: Sequence[tuple[int, int, int, int]],
                 boxes: NDArray[np.float32], frame_index: int) -> list[NDArray[np.uint8] | str]: ...


@dataclass(frozen=True)
class StalkView:
    """One detected stalk in one frame.

    Attributes:
        frame_index: index of the frame in its source.
        box: ``(4,)`` detection ``[u0, v0, u1, v1]`` (px).
        score: detector confidence.
        status: ``measured``, or why there is no width (``no depth``, ``12 in not in view``,
            ``no mask``, ``no width``, ``too wide``).
        width_m: width at the measuring height (NaN without one).
        depth_m: the stalk's median depth (NaN without one).
        position: ``(3,)`` the stalk's point at the measuring height in the odometry frame (the
            optical frame without odometry; NaN without depth).
        band: ``(v0, v1)`` image rows of the measuring band (``(-1, -1)`` without one).
        segment: ``(2, 2)`` the width segment's ends ``(u, v)`` (NaN without a width).
    """

    frame_index: int
    box: FloatArray
    score: float
    status: str
    width_m: float = float("nan")
    depth_m: float = float("nan")
    position: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    band: tuple[int, int] = (-1, -1)
    segment: FloatArray = field(default_factory=lambda: np.full((2, 2), np.nan))


@dataclass(frozen=True)
class FrameStalks:
    """The stalks measured in one frame, with the frame's ground plane and canopy distance."""

    index: int
    name: str
    stamp_ns: int
    views: tuple[StalkView, ...]
    ground: Plane
    canopy_depth_m: float
    field_of_view_m: float


def stereo_depth(left: NDArray[np.uint8], right: NDArray[np.uint8], camera: PinholeCamera,
                 baseline_m: float, count: StalkCountConfig, stereo: StereoConfig | None = None
                 ) -> NDArray[np.float32]:
    """``(H, W)`` float32 left depth (m, NaN = no match) of a rectified pair by SGBM on the
    images scaled by ``count.stereo_scale``, searching depths ``min_depth_m .. max_depth_m``.

    Raises:
        DataFormatError: the images differ in size from each other or from ``camera``, the
            baseline is not positive, or fewer than 5 % of the pixels got a disparity.
    """
    if left.shape != right.shape:
        raise DataFormatError(f"stereo: right image {right.shape[1]}x{right.shape[0]} differs from the left "
                              f"{left.shape[1]}x{left.shape[0]}")
    if left.shape[:2] != (camera.height, camera.width):
        raise DataFormatError(f"stereo: image {left.shape[1]}x{left.shape[0]} is not the camera's "
                              f"{camera.width}x{camera.height}")
    if not (math.isfinite(baseline_m) and baseline_m > 0):
        raise DataFormatError(f"stereo: expected a positive baseline (right CameraInfo P[0,3] = -fx B), "
                              f"got {baseline_m} m")
    scale = count.stereo_scale
    small = (max(1, round(camera.width * scale)), max(1, round(camera.height * scale)))
    cam_small = camera.scaled(*small)
    if small != (camera.width, camera.height):
        lt = cv2.resize(left, small, interpolation=cv2.INTER_AREA)
        rt = cv2.resize(right, small, interpolation=cv2.INTER_AREA)
    else:
        lt, rt = left, right
    window = disparity_window(cam_small.fx * baseline_m / count.max_depth_m,
                              cam_small.fx * baseline_m / count.min_depth_m, stereo)
    disparity = disparity_sgbm(lt, rt, window)
    valid = np.isfinite(disparity)
    if valid.mean() < MIN_VALID_DISPARITY_SHARE:
        raise DataFormatError(f"stereo: only {valid.mean():.1%} of the pixels have a valid disparity "
                              f"(expected >= {MIN_VALID_DISPARITY_SHARE:.0%}); is the right image the "
                              "left's stereo partner?")
    depth = depth_from_disparity(disparity, cam_small.fx, baseline_m)
    if small != (camera.width, camera.height):
        depth = cv2.resize(depth, (camera.width, camera.height), interpolation=cv2.INTER_NEAREST)
    return depth.astype(np.float32)


def mount_ground(base_from_optical: SE3) -> Plane:
    """The ground ``z = 0`` of the base frame as a plane in the optical frame (normal up): the
    prior the mount gives before any depth is seen."""
    rotation, translation = base_from_optical.rotation, base_from_optical.translation
    normal = rotation.T @ np.array([0.0, 0.0, 1.0])  # base "up" in optical coordinates
    return Plane(normal, float(-normal @ (rotation.T @ translation)))


def ground_plane(depth: NDArray[np.float32], camera: PinholeCamera, count: StalkCountConfig,
                 rng: np.random.Generator | int = 0, prior: Plane | None = None) -> Plane:
    """The ground plane (optical frame, normal up) from the depth of the lower image rows.

    With a ``prior`` (:func:`mount_ground`), only points within ``count.ground_prior_m`` of it are
    fitted: leaves hanging in front of the camera fill the lower rows too.

    Raises:
        DataFormatError: no plane, or one tilted more than :data:`MAX_GROUND_TILT_DEG` from the
            image's up direction.
    """
    top = int(camera.height * (1 - GROUND_ROWS_SHARE))
    points = camera.depth_to_points(depth)[top:].reshape(-1, 3)
    if prior is not None:
        with np.errstate(invalid="ignore"):
            points = points[np.abs(prior.signed_distance(points)) <= count.ground_prior_m]
    try:
        plane = estimate_ground_plane(points, rng=rng, threshold_m=count.ground_inlier_m,
                                      iterations=count.ground_iterations)
    except GeometryError as err:
        raise DataFormatError(f"no ground plane in the lower image rows: {err}") from err
    tilt = math.degrees(math.acos(float(np.clip(-plane.normal[1], -1.0, 1.0))))
    if tilt > MAX_GROUND_TILT_DEG:
        raise DataFormatError(f"no ground plane: the best plane in the lower rows is tilted {tilt:.0f} deg "
                              f"from the image's up direction (expected <= {MAX_GROUND_TILT_DEG:.0f})")
    return plane


def box_depth(depth: NDArray[np.float32], box: FloatArray) -> float:
    """Median valid depth (m) under the central columns of ``box`` (NaN with too few)."""
    u0, v0, u1, v1 = box
    half = (u1 - u0) * CENTRE_COLUMNS_SHARE / 2
    uc = (u0 + u1) / 2
    c0, c1 = max(0, int(math.floor(uc - half))), min(depth.shape[1], int(math.ceil(uc + half)))
    r0, r1 = max(0, int(math.floor(v0))), min(depth.shape[0], int(math.ceil(v1)))
    values = depth[r0:r1, c0:c1]
    values = values[np.isfinite(values) & (values > 0)]
    return float(np.median(values)) if values.size >= MIN_BOX_DEPTHS else float("nan")


def measuring_band(box: FloatArray, depth: NDArray[np.float32], camera: PinholeCamera, ground: Plane,
                   height_m: float, band_half_m: float) -> tuple[tuple[int, int], float] | None:
    """Image rows ``(v0, v1)`` (pixel edges) of the band where the box's centre columns lie
    ``height_m +- band_half_m`` above the ground, and the median depth (m) there; None when the
    box has no such rows.

    Each row's height is the median height above ``ground`` of the valid depth points under the
    box's central columns: the stalk fills them, so the median is the stalk's height at that row
    (a lone depth from the background or a leaf does not move it)."""
    u0, v0, u1, v1 = box
    half = (u1 - u0) * CENTRE_COLUMNS_SHARE / 2
    uc = (u0 + u1) / 2
    c0, c1 = max(0, int(math.floor(uc - half))), min(camera.width, max(int(math.ceil(uc + half)), int(uc) + 1))
    r0, r1 = max(0, int(math.floor(v0))), min(camera.height, int(math.ceil(v1)))
    if r1 <= r0 or c1 <= c0:
        return None
    z = depth[r0:r1, c0:c1].astype(np.float64)
    cols, rows = np.meshgrid(np.arange(c0, c1, dtype=np.float64), np.arange(r0, r1, dtype=np.float64))
    points = camera.unproject(np.stack([cols, rows], -1), np.where(np.isfinite(z) & (z > 0), z, np.nan))
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rows without a valid depth: NaN
        heights = np.nanmedian(ground.signed_distance(points), axis=1)
    inside = np.abs(heights - height_m) <= band_half_m
    if not inside.any():
        return None
    hit = np.flatnonzero(inside)
    top, bottom = r0 + int(hit[0]), r0 + int(hit[-1]) + 1
    band_depths = z[hit[0]:hit[-1] + 1]
    band_depths = band_depths[np.isfinite(band_depths) & (band_depths > 0)]
    if band_depths.size < MIN_BOX_DEPTHS:
        return None
    return (top, bottom), float(np.median(band_depths))


def snip_region(box: FloatArray, band: tuple[int, int], pad_px: int, camera: PinholeCamera
                ) -> tuple[int, int, int, int]:
    """Integer ``(u0, v0, u1, v1)`` of the box's columns (grown by ``pad_px``) over the band rows."""
    u0 = max(0, int(math.floor(box[0])) - pad_px)
    u1 = min(camera.width, int(math.ceil(box[2])) + pad_px)
    return u0, band[0], u1, band[1]


def keep_centre_blobs(mask: NDArray[np.uint8], box: FloatArray, region: tuple[int, int, int, int]
                      ) -> NDArray[np.uint8]:
    """The blobs (8-connected) of a region's mask that reach the box's centre columns: a snip of
    one stalk also shows parts of its neighbours, which must not be taken for its width."""
    n, labels = cv2.connectedComponents((mask > 0).astype(np.uint8), connectivity=8)
    uc = (box[0] + box[2]) / 2 - region[0]
    half = max(1.0, (box[2] - box[0]) * BLOB_CENTRE_SHARE)
    c0, c1 = max(0, int(math.floor(uc - half))), min(mask.shape[1], int(math.ceil(uc + half)))
    central = set(np.unique(labels[:, c0:c1]).tolist()) - {0}
    return np.isin(labels, list(central)).astype(np.uint8) if n > 1 else np.zeros_like(mask, np.uint8)


def measure_frame(left: NDArray[np.uint8], right: NDArray[np.uint8], camera: PinholeCamera,
                  baseline_m: float, detections: Detections, masker: Masker, count: StalkCountConfig,
                  width: StalkWidthConfig, stereo: StereoConfig | None = None, pad_px: int = 6,
                  odom_from_optical: SE3 | None = None, ground_prior: Plane | None = None,
                  index: int = 0, name: str = "",
                  stamp_ns: int = 0) -> FrameStalks:
    """Measure every detected stalk of one rectified stereo frame (module docstring).

    Raises:
        DataFormatError: the frame cannot be measured (mismatched images, no valid disparity,
            no ground plane).
    """
    depth = stereo_depth(left, right, camera, baseline_m, count, stereo)
    ground = ground_plane(depth, camera, count, rng=index, prior=ground_prior)
    boxes = np.asarray(detections.boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(detections.scores, np.float64).reshape(-1)
    depths = [box_depth(depth, b) for b in boxes]
    found = [measuring_band(b, depth, camera, ground, count.measure_height_m, count.band_half_m)
             if np.isfinite(z) else None for b, z in zip(boxes, depths, strict=True)]
    bands = [None if f is None else f[0] for f in found]
    depths = [z if f is None else f[1] for z, f in zip(depths, found, strict=True)]
    wanted = [k for k, band in enumerate(bands) if band is not None]
    regions = [snip_region(boxes[k], bands[k], pad_px, camera) for k in wanted]  # type: ignore[arg-type]
    masks = masker(left, regions, boxes[wanted].astype(np.float32), index) if wanted else []
    mask_of = dict(zip(wanted, zip(regions, masks, strict=True), strict=True))
    views = []
    for k, (box, score, z, band) in enumerate(zip(boxes, scores, depths, bands, strict=True)):
        common = {"frame_index": index, "box": box, "score": float(score)}
        if not np.isfinite(z):
            views.append(StalkView(status="no depth", **common))
            continue
        if band is None:
            views.append(StalkView(status="12 in not in view", depth_m=z, **common))
            continue
        centre = np.array([[(box[0] + box[2]) / 2 - 0.5, (band[0] + band[1]) / 2 - 0.5]])
        optical = camera.unproject(centre, np.array([z]))[0]
        position = odom_from_optical.apply(optical[None])[0] if odom_from_optical is not None else optical
        region, mask = mask_of[k]
        if isinstance(mask, str):
            views.append(StalkView(status=f"no mask ({mask})", depth_m=z, position=position, band=band,
                                   **common))
            continue
        mask = keep_centre_blobs(mask, box, region)
        on_stalk = depth[region[1]:region[3], region[0]:region[2]][mask > 0]
        on_stalk = on_stalk[np.isfinite(on_stalk) & (on_stalk > 0)]
        if on_stalk.size >= MIN_BOX_DEPTHS:
            # The stalk's own depth, free of leaves and background, and its own column in the band:
            # a leaning stalk's box centre lies centimetres off its 12 in point.
            z = float(np.median(on_stalk))
            centre[0, 0] = region[0] + float(np.nonzero(mask)[1].mean())
            optical = camera.unproject(centre, np.array([z]))[0]
            position = odom_from_optical.apply(optical[None])[0] if odom_from_optical is not None else optical
        result = stalk_width(mask, depth, camera, width, origin=(region[0], region[1])) if mask.any() else None
        if result is None:
            views.append(StalkView(status="no width", depth_m=z, position=position, band=band, **common))
            continue
        status = "measured" if result.width_m * 1000 <= count.max_width_mm else "too wide"
        views.append(StalkView(status=status, width_m=result.width_m if status == "measured" else float("nan"),
                               depth_m=z, position=position, band=band, segment=result.segment.ends,
                               **common))
    canopy = float(np.nanmedian(depths)) if np.isfinite(depths).any() else float("nan")
    return FrameStalks(index=index, name=name or f"{index:06d}", stamp_ns=stamp_ns, views=tuple(views),
                       ground=ground, canopy_depth_m=canopy,
                       field_of_view_m=(camera.width * canopy / camera.fx if np.isfinite(canopy)
                                        else float("nan")))


__all__ = ["Detections", "Detector", "Masker", "StalkView", "FrameStalks", "stereo_depth", "mount_ground",
           "ground_plane",
           "box_depth", "measuring_band", "snip_region", "keep_centre_blobs", "measure_frame"]
