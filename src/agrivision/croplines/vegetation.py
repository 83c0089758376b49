"""Plant / soil segmentation for crop-row detection (Halmetschlager et al. Sec. 2.1 NIRD, Sec. 2.2 thinning).

Each stage is a plain function on arrays; :class:`VegetationPipeline` chains them from a
:class:`VegetationConfig`, on every ``pixel_stride``-th pixel of the images (for speed; 1: all).
With depth it computes stages 2 and 4 together: each sampled pixel's ground x, y and height are
its depth times its ray in the plane frame (a table kept while the tracked plane is held) plus
the frame origin, the same numbers :func:`reproject_to_grid` and
:func:`~agrivision.geometry.planes.height_above_plane` give from the point cloud:

1. **Vegetation index** per pixel, normalised to ``[0, 1]``:

   * :func:`nir_segmentation` - NIR intensity, robust min-max (percentiles, see there);
   * :func:`exg` - Excess Green ``2g - r - b`` on chromatic coordinates (RGB cameras);
   * :func:`ndvi` - ``(NIR - R) / (NIR + R)`` (red + NIR cameras);

   :func:`normalise_robust` maps ExG / NDVI to ``[0, 1]`` the same way as NIR.
2. **Height segmentation**: depth to optical-frame points
   (:meth:`~agrivision.geometry.PinholeCamera.depth_to_points`), a RANSAC ground plane
   (:func:`estimate_ground_plane`), the height of every pixel above it
   (:func:`~agrivision.geometry.planes.height_above_plane`) and the plane's ground frame (:func:`plane_frame`).
3. **NIRD fusion** (:func:`nird_fusion`): ``clip(height / height_scale, 0, 1) * nir_norm``,
   the paper's pixel-wise multiplication of the two normalised maps. Weeds and dead plants
   lying on the soil are bright in NIR but have almost no height, so the product suppresses
   them.
4. **Re-projection** onto the estimated ground plane (:func:`reproject_to_grid`): each
   pixel's 3-D point is projected *orthogonally* onto the plane and binned into a
   :class:`~agrivision.geometry.grid.GroundGrid` (top view, metres per cell stated there). A
   leaf's top lands above its foot, which removes the height / perspective bias of the paper's
   Fig. 1. Cameras without depth map each pixel along its ray to a known ground plane
   (:func:`reproject_by_ground_rays`, flat-ground assumption).
5. **Binarisation** (:func:`binarize`): a local-mean adaptive threshold over seen cells only
   (or Otsu / Li), then a small morphological closing (:func:`close_mask`) that joins the
   leaf fragments of a plant.
6. **Data reduction** (:func:`skeletonize_mask`, :func:`skeleton_points`): scikit-image
   skeleton of the binary ground image, and the metric ground points of its cells, which are
   what the RANSAC line search and the particle filter consume.

Frames: points are in the camera optical frame (x right, y down, z forward, metres). The
*plane frame* of :func:`plane_frame` is a ground frame (REP 103) on the estimated plane:
origin at the foot of the camera's perpendicular on the plane, z = plane normal pointing to
the camera ("up"), x = the optical axis projected onto the plane ("forward"), y = z x x
("left"). The ground grid is laid out in that frame.

Bad input (mismatched shapes, NaN NIR, depth without any return, a method that needs depth
without depth) raises :class:`~agrivision.errors.DataFormatError`; a depth map without a
dominant plane raises :class:`~agrivision.errors.GeometryError`. Both name the input and
what was expected.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from skimage.filters import threshold_li, threshold_otsu
from skimage.morphology import skeletonize

from agrivision.config import (
    HIGH_PERCENTILE,
    LOW_PERCENTILE,
    MIN_CONTRAST,
    VegetationConfig,
)
from agrivision.config import VegetationReduce as Reduce
from agrivision.config import VegetationThreshold as Threshold
from agrivision.errors import DataFormatError
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.grid import GroundGrid
from agrivision.geometry.ground import GroundLookup, ground_lookup, ray_plane_intersection
from agrivision.geometry.planes import (
    Plane,
    estimate_ground_plane,
    plane_frame,
    refit_plane,
)
from agrivision.geometry.transforms import SE3, Mount

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]
BoolArray = NDArray[np.bool_]

GlobalThreshold = Literal["otsu", "li"]

#: Images each method's vegetation index needs (``ndvi`` also needs a red band: ``red`` or
#: the red channel of ``rgb``).
METHOD_INPUTS: dict[str, tuple[str, ...]] = {"nird": ("nir",), "nir": ("nir",), "exg": ("rgb",),
                                             "ndvi": ("nir",)}
#: Methods whose pixel values need a depth image (height above the plane).
DEPTH_METHODS: tuple[str, ...] = ("nird",)
#: Guards divisions by a sum of intensities (ExG chromatic coordinates, NDVI).
EPS = 1e-6
# LOW_PERCENTILE / HIGH_PERCENTILE (robust range of normalise_robust) and MIN_CONTRAST (the
# smallest range stretched to [0, 1], so bare soil is not inflated into "vegetation") live in
# agrivision.config beside VegetationConfig.
#: Ground-ray tables a pipeline keeps (fixed camera poses; a pose per frame clears them).
MAX_CACHED_LOOKUPS = 4
#: Plane tracking needs at least this many inliers of the tracked plane (else: RANSAC).
MIN_TRACK_POINTS = 100
#: Least-squares refinements of a tracked plane per frame.
TRACK_REFINEMENTS = 3
#: Automatic global thresholds by name (scikit-image).
GLOBAL_THRESHOLDS: dict[str, Callable[[FloatArray], float]] = {
    "otsu": threshold_otsu, "li": threshold_li}


# ============================================================================ input checks


def _image2d(name: str, image: ArrayLike) -> FloatArray:
    """``(H, W)`` image as float64 with integer dtypes scaled to ``[0, 1]`` by their range."""
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise DataFormatError(f"{name}: expected an (H, W) single-channel image, got shape {arr.shape}")
    if arr.dtype == np.bool_ or not (np.issubdtype(arr.dtype, np.integer)
                                     or np.issubdtype(arr.dtype, np.floating)):
        raise DataFormatError(f"{name}: expected an integer or float image, got {arr.dtype}")
    if np.issubdtype(arr.dtype, np.integer):
        return arr.astype(np.float64) / float(np.iinfo(arr.dtype).max)
    out = arr.astype(np.float64)
    if not np.all(np.isfinite(out)):
        raise DataFormatError(f"{name}: expected finite values, got {int((~np.isfinite(out)).sum())} "
                              "NaN / inf pixels")
    return out


def _rgb(name: str, image: ArrayLike) -> Float32Array:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise DataFormatError(f"{name}: expected an (H, W, 3) RGB image, got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise DataFormatError(f"{name}: expected an integer or float image, got {arr.dtype}")
    out = arr.astype(np.float32)  # ratios of 8- to 16-bit values: float32 is exact enough
    if not np.all(np.isfinite(out)):
        raise DataFormatError(f"{name}: expected finite values, got NaN / inf pixels")
    return out


def _same_shape(images: dict[str, ArrayLike | None]) -> tuple[int, int]:
    shapes = {k: np.shape(v)[:2] for k, v in images.items() if v is not None}
    if not shapes:
        raise DataFormatError("vegetation: expected at least one image, got none")
    first, shape = next(iter(shapes.items()))
    for name, other in shapes.items():
        if other != shape:
            raise DataFormatError(f"{name}: image is {other[0]}x{other[1]} (HxW) but {first} is "
                                  f"{shape[0]}x{shape[1]}; expected the same size (registered images)")
    return shape  # type: ignore[return-value]


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


# ============================================================================ 1. indices


def _range_checks(low_percentile: float, high_percentile: float, min_contrast: float) -> None:
    if not 0.0 <= low_percentile < high_percentile <= 100.0:
        raise DataFormatError(f"percentiles: expected 0 <= low < high <= 100, got "
                              f"{low_percentile}, {high_percentile}")
    if not min_contrast > 0:
        raise DataFormatError(f"min_contrast: expected > 0, got {min_contrast}")


def normalise_robust(values: ArrayLike, low_percentile: float = LOW_PERCENTILE,
                     high_percentile: float = HIGH_PERCENTILE,
                     min_contrast: float = MIN_CONTRAST) -> Float32Array:
    """Robust min-max normalisation to ``[0, 1]``.

    ``out = clip((v - lo) / max(hi - lo, min_contrast), 0, 1)`` with ``lo`` / ``hi`` the
    ``low_percentile`` / ``high_percentile`` of the finite values, so a few saturated or dark
    pixels do not set the scale; ``min_contrast`` keeps an image without contrast (bare soil,
    one constant value) from being stretched into noise (a constant image maps to 0).

    Args:
        values: ``(H, W)`` values (NaN allowed: they stay NaN).
        low_percentile, high_percentile: percentiles in ``[0, 100]``, low < high.
        min_contrast: smallest ``hi - lo`` (input units), > 0.

    Returns:
        ``(H, W)`` float32 in ``[0, 1]`` (NaN where the input was NaN).
    """
    v = np.asarray(values, dtype=np.float64)
    _range_checks(low_percentile, high_percentile, min_contrast)
    finite = np.isfinite(v)
    if not finite.any():
        return np.full(v.shape, np.nan, np.float32)
    lo, hi = np.percentile(v[finite], [low_percentile, high_percentile])
    with np.errstate(invalid="ignore"):
        out = np.clip((v - lo) / max(hi - lo, min_contrast), 0.0, 1.0)
    return out.astype(np.float32)


def nir_segmentation(nir: ArrayLike, low_percentile: float = LOW_PERCENTILE,
                     high_percentile: float = HIGH_PERCENTILE,
                     min_contrast: float = MIN_CONTRAST) -> Float32Array:
    """Normalised NIR image (Halmetschlager et al.'s NIR segmentation input): plants bright, soil dark.

    Integer images are first scaled by their dtype's maximum (uint8 / 255, uint16 / 65535);
    float images are taken as reflectance in ``[0, 1]``. Then :func:`normalise_robust`
    (percentiles ``low`` / ``high``, at least ``min_contrast`` of range).

    Args:
        nir: ``(H, W)`` NIR image (uint8, uint16 or float, finite).

    Returns:
        ``(H, W)`` float32 in ``[0, 1]``.

    Raises:
        DataFormatError: wrong shape / dtype or NaN / inf pixels (naming ``nir``).
    """
    arr = np.asarray(nir)
    if arr.ndim == 2 and arr.dtype in (np.uint8, np.uint16):
        # Percentiles of 8- / 16-bit images from their histogram: the same order statistics as
        # np.percentile, without partitioning a float copy of every pixel.
        _range_checks(low_percentile, high_percentile, min_contrast)
        scale = float(np.iinfo(arr.dtype).max)
        lo, hi = integer_percentiles(arr, (low_percentile, high_percentile)) / scale
        gain = np.float32(1.0 / (scale * max(hi - lo, min_contrast)))
        out = arr.astype(np.float32) * gain - np.float32(lo * scale) * gain
        return np.clip(out, 0.0, 1.0, out=out)
    return normalise_robust(_image2d("nir", nir), low_percentile, high_percentile, min_contrast)


def integer_percentiles(values: ArrayLike, percentiles: ArrayLike) -> FloatArray:
    """Percentiles of a non-empty unsigned 8- or 16-bit array from its histogram.

    Equal to ``np.percentile(values, percentiles)`` (linear interpolation between the order
    statistics) at a fraction of its cost: one ``bincount`` instead of a partition of a copy.

    Returns:
        ``(len(percentiles),)`` float64 values on the input's scale.
    """
    arr = np.asarray(values)
    if arr.dtype not in (np.uint8, np.uint16) or arr.size == 0:
        raise DataFormatError(f"values: expected a non-empty uint8 / uint16 array, got {arr.dtype} "
                              f"of size {arr.size}")
    cumulative = np.cumsum(np.bincount(arr.reshape(-1)))
    q = np.asarray(percentiles, dtype=np.float64)
    position = (arr.size - 1) * q / 100.0
    below = np.floor(position)
    # The k-th order statistic (0-based) is the first value whose cumulative count exceeds k.
    lower = np.searchsorted(cumulative, below, side="right").astype(np.float64)
    upper = np.searchsorted(cumulative, np.minimum(below + 1, arr.size - 1), side="right")
    return lower + (position - below) * (upper - lower)


def exg(rgb: ArrayLike) -> Float32Array:
    """Excess Green ``ExG = 2g - r - b`` (Woebbecke et al.) on chromatic coordinates.

    ``r = R / (R + G + B)``, ``g = G / (R + G + B)``, ``b = B / (R + G + B)`` (so the value
    does not depend on exposure; ``ExG = 3g - 1`` in ``[-1, 2]``); black pixels
    (``R + G + B = 0``) give 0.

    Args:
        rgb: ``(H, W, 3)`` RGB image (any non-negative scale, integer or float).

    Returns:
        ``(H, W)`` float32 ExG.
    """
    img = _rgb("rgb", rgb)
    total = img.sum(axis=-1)
    dark = total <= EPS
    chrom = img / np.where(dark, 1.0, total)[..., None]
    out = 2.0 * chrom[..., 1] - chrom[..., 0] - chrom[..., 2]
    return np.where(dark, 0.0, out).astype(np.float32)


def ndvi(red: ArrayLike, nir: ArrayLike) -> Float32Array:
    """Normalised difference vegetation index ``(NIR - R) / (NIR + R + eps)`` in ``[-1, 1]``.

    Both bands must be on the same scale (same dtype); ``eps`` (:data:`EPS`) makes black
    pixels 0.

    Args:
        red: ``(H, W)`` red band.
        nir: ``(H, W)`` NIR band.

    Returns:
        ``(H, W)`` float32 NDVI.
    """
    r = _image2d("red", red)
    n = _image2d("nir", nir)
    _same_shape({"nir": n, "red": r})
    return ((n - r) / (n + r + EPS)).astype(np.float32)


# ============================================================================ 2. height


def points_from_depth(depth: ArrayLike, camera: PinholeCamera,
                      normalized: FloatArray | None = None) -> FloatArray:
    """``(H, W)`` depth (m along the optical axis; 0, negative, NaN or inf = no return) to
    ``(H, W, 3)`` optical-frame points, NaN where there is no return.

    Args:
        depth: the depth image.
        camera: its camera.
        normalized: ``camera.normalized_coords(camera.pixel_grid())``, ``(H, W, 2)``, when the
            caller keeps it (it is the same for every frame of a camera; undistorting 307k
            pixels costs more than the rest of this function).

    Raises:
        DataFormatError: ``depth`` is not ``(H, W)`` of the camera's size, or has no valid return.
    """
    z = depth_metres(depth, camera).astype(np.float64)
    if normalized is None:
        return camera.depth_to_points(np.nan_to_num(z, nan=0.0))
    return np.stack([normalized[..., 0] * z, normalized[..., 1] * z, z], axis=-1)


def depth_metres(depth: ArrayLike, camera: PinholeCamera, stride: int = 1) -> Float32Array:
    """A checked ``(H, W)`` depth image (m along the optical axis) as float32, NaN where there is
    no return (0, negative, NaN or inf); with ``stride`` every n-th pixel in each direction.

    Raises:
        DataFormatError: ``depth`` is not a float image of the camera's size, or has no valid return.
    """
    d = np.asarray(depth)
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
        hint = " (integer depth is usually millimetres: convert to metres)" if d.dtype.kind in "iu" else ""
        raise DataFormatError(f"depth: expected an (H, W) float image in metres, got {d.dtype} "
                              f"{d.shape}{hint}")
    if d.shape != (camera.height, camera.width):
        raise DataFormatError(f"depth: image is {d.shape[0]}x{d.shape[1]} (HxW) but the camera is "
                              f"{camera.height}x{camera.width}; expected the camera's size")
    d = d[::stride, ::stride]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d > 0)
    if not valid.any():
        raise DataFormatError("depth: no valid return (all pixels 0, negative or NaN); expected "
                              "depth in metres with 0 / NaN only where there is no return")
    return np.where(valid, d, np.nan).astype(np.float32)



# ============================================================================ 3. fusion


def nird_fusion(nir_norm: ArrayLike, height: ArrayLike, height_scale_m: float = 0.10) -> Float32Array:
    """NIRD fusion (Halmetschlager et al. Sec. 2.1): normalised height times normalised NIR, pixel-wise.

    ``out = clip(height / height_scale_m, 0, 1) * nir_norm``: plants taller than
    ``height_scale_m`` count fully, anything on the ground (soil, flat weeds, dead plants)
    goes to 0. Pixels without depth (NaN height) are 0: no evidence of a plant.

    Args:
        nir_norm: ``(H, W)`` normalised NIR in ``[0, 1]``.
        height: ``(H, W)`` height above the ground plane (m), NaN where unknown.
        height_scale_m: height that counts as a full plant (m), > 0.

    Returns:
        ``(H, W)`` float32 in ``[0, 1]``.
    """
    n = np.asarray(nir_norm, dtype=np.float32)
    h = np.asarray(height, dtype=np.float32)
    if n.shape != h.shape:
        raise DataFormatError(f"height: map is {h.shape} but nir_norm is {n.shape}; expected the same shape")
    if not height_scale_m > 0:
        raise DataFormatError(f"height_scale_m: expected > 0 m, got {height_scale_m}")
    with np.errstate(invalid="ignore"):
        # NaN heights fail the comparison and become 0, as do heights at or below the plane.
        h_norm = np.where(h > 0, np.minimum(h * np.float32(1.0 / height_scale_m), 1.0), 0.0)
        return (h_norm * np.nan_to_num(n, nan=0.0)).astype(np.float32)


# ============================================================================ 4. re-projection


def _bin(values: FloatArray, xy: FloatArray, valid: BoolArray, grid: GroundGrid,
         reduce: Reduce) -> tuple[Float32Array, BoolArray]:
    i, j, inside = grid.to_cells(xy)
    sel = inside & valid & np.isfinite(values)
    rows, cols = grid.shape
    flat = (i * cols + j)[sel]
    v = values[sel]
    counts = np.bincount(flat, minlength=rows * cols)
    seen = counts > 0
    if reduce == "max":
        if v.size and v.min() >= 0.0:
            # Non-negative values (every index here): seen cells start at 0 and only positive
            # values can raise them. Instead of the slow unbuffered np.maximum.at, scatter the
            # pixels whose value exceeds their cell's and repeat: each pass raises every cell
            # hit, so it ends (after a few passes: most cells hold one or two pixels) with the
            # exact maximum.
            out = np.zeros(rows * cols)
            pending = v > 0.0
            cell_of, value = flat[pending], v[pending]
            while value.size:
                out[cell_of] = value  # one of the colliding values wins each cell
                higher = value > out[cell_of]
                cell_of, value = cell_of[higher], value[higher]
        else:
            out = np.full(rows * cols, -np.inf)
            np.maximum.at(out, flat, v)
    elif reduce == "mean":
        out = np.bincount(flat, weights=v, minlength=rows * cols) / np.maximum(counts, 1)
    else:
        raise DataFormatError(f"reduce: expected 'max' or 'mean', got {reduce!r}")
    out = np.where(seen, out, 0.0)
    return out.reshape(rows, cols).astype(np.float32), seen.reshape(rows, cols)


def reproject_to_grid(
    values: ArrayLike,
    points: ArrayLike,
    ground_from_optical: SE3,
    grid: GroundGrid,
    project_points_to_plane: bool = True,
    reduce: Reduce = "max",
) -> tuple[Float32Array, BoolArray]:
    """Re-project pixel values onto the ground plane as a top-view grid (Halmetschlager et al. Fig. 1, right).

    With ``project_points_to_plane`` each pixel's 3-D point is moved orthogonally onto the
    plane (its ground x, y; height dropped), so a plant's top lands above its foot. Without,
    each pixel lands where its viewing ray meets the plane - the perspective-biased position
    of an image-only method (Fig. 1, left), kept for comparison.

    Args:
        values: ``(H, W)`` pixel values (e.g. NIRD in ``[0, 1]``).
        points: ``(H, W, 3)`` optical-frame points (m), NaN where no depth.
        ground_from_optical: ``T_ground_optical``, e.g. :func:`plane_frame` of the estimated plane.
        grid: the top-view grid (ground frame x forward, y left; its ``cell_m`` is the metres
            per cell).
        project_points_to_plane: orthogonal projection (True) or along the ray (False).
        reduce: ``"max"`` (a cell is as green as its greenest pixel: thin leaves survive) or
            ``"mean"``.

    Returns:
        ``(rows, cols)`` float32 grid (empty cells 0) and a ``(rows, cols)`` bool ``seen``
        mask of the cells that received at least one pixel.
    """
    v = np.asarray(values, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if p.shape != v.shape + (3,):
        raise DataFormatError(f"points: expected shape {v.shape + (3,)} for values of {v.shape}, got {p.shape}")
    valid = np.all(np.isfinite(p), axis=-1)
    if project_points_to_plane:  # only ground x, y: two rows of the transform, contiguous output
        xy = p @ ground_from_optical.rotation[:2].T + ground_from_optical.translation[:2]
    else:
        ground, hit = ray_plane_intersection(ground_from_optical.translation,
                                             ground_from_optical.rotate(p))
        valid &= hit
        xy = ground[..., :2]
    return _bin(v, xy, valid, grid, reduce)


def ground_rays_lookup(camera: PinholeCamera, ground_from_optical: SE3) -> GroundLookup:
    """Where each pixel's ray meets the plane z = 0 of ``ground_from_optical``.

    The camera pose over the ground is expressed as a :class:`~agrivision.geometry.Mount` on a
    base that sits on the ground, so this is :func:`agrivision.geometry.ground_lookup`
    (rays at or above the horizon are invalid). Compute it once per camera pose.
    """
    return ground_lookup(camera, Mount.from_base_from_optical(ground_from_optical))


def reproject_by_ground_rays(
    values: ArrayLike,
    camera: PinholeCamera,
    ground_from_optical: SE3,
    grid: GroundGrid,
    reduce: Reduce = "max",
    lookup: GroundLookup | None = None,
) -> tuple[Float32Array, BoolArray]:
    """Top-view grid for a camera without depth: each pixel goes along its ray to the plane
    z = 0 of ``ground_from_optical`` (flat-ground assumption; plants are drawn where their
    leaves' rays hit the ground, i.e. with Halmetschlager et al. Fig. 1's height bias).

    Args:
        values: ``(H, W)`` pixel values of ``camera``'s size.
        camera: intrinsics (distortion removed through :meth:`PinholeCamera.pixel_rays`).
        ground_from_optical: ``T_ground_optical``, e.g. ``ground_from_base(...) @
            mount.base_from_optical`` (:mod:`agrivision.geometry.ground`).
        grid, reduce: as :func:`reproject_to_grid`.
        lookup: :func:`ground_rays_lookup` of this camera and pose, to skip recomputing it.

    Returns:
        ``(rows, cols)`` float32 grid and ``(rows, cols)`` bool ``seen`` mask.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (camera.height, camera.width):
        raise DataFormatError(f"values: image is {v.shape} but the camera is "
                              f"{camera.height}x{camera.width}; expected the camera's size")
    table = lookup if lookup is not None else ground_rays_lookup(camera, ground_from_optical)
    if table.shape != v.shape:
        raise DataFormatError(f"lookup: table is {table.shape} but the values are {v.shape}")
    return _bin(v, table.xy, table.valid, grid, reduce)


def fill_unseen(values: ArrayLike, seen: ArrayLike, radius_cells: int = 1
                ) -> tuple[Float32Array, BoolArray]:
    """Fill unseen cells next to seen ones with their neighbours' maximum.

    Far from the camera one pixel covers several cells, so a max-binned grid has holes
    between pixels; filling them from a ``(2r + 1)^2`` neighbourhood keeps far rows connected
    for thinning. Seen cells are unchanged.

    Returns:
        Filled ``(rows, cols)`` float32 grid and the grown ``seen`` mask.
    """
    v = np.asarray(values, dtype=np.float32)
    s = np.asarray(seen, dtype=bool)
    if radius_cells <= 0:
        return v.copy(), s.copy()
    kernel = np.ones((2 * radius_cells + 1,) * 2, np.uint8)
    grown = cv2.dilate(np.where(s, v, 0.0).astype(np.float32), kernel)
    seen_grown = cv2.dilate(np.ascontiguousarray(s, dtype=np.uint8), kernel).astype(bool)
    return np.where(s, v, np.where(seen_grown, grown, 0.0)).astype(np.float32), seen_grown


# ============================================================================ 5. binarisation


def threshold_global(values: ArrayLike, valid: ArrayLike | None = None,
                     method: GlobalThreshold = "otsu") -> BoolArray:
    """``values > t`` with one automatic threshold ``t`` of the finite (and ``valid``) values.

    ``"otsu"``: Otsu's between-class-variance maximum (scikit-image, 256 bins); ``"li"``: Li's
    minimum cross-entropy threshold (scikit-image). Li suits NIRD images, whose plant values
    are bimodal (sunlit / shaded leaves) beside a large mass of soil at 0: Otsu then splits
    the plants instead of plants from soil.

    Args:
        values: ``(H, W)`` values (NaN allowed, never foreground).
        valid: optional ``(H, W)`` bool mask of the values that set the threshold and may be
            foreground.
        method: ``"otsu"`` or ``"li"``.

    Returns:
        ``(H, W)`` bool foreground; all False when the values are constant.
    """
    v = np.asarray(values, dtype=np.float64)
    use = np.isfinite(v)
    if valid is not None:
        use &= np.asarray(valid, dtype=bool)
    if method not in GLOBAL_THRESHOLDS:
        raise DataFormatError(f"threshold method: expected one of {', '.join(GLOBAL_THRESHOLDS)}, "
                              f"got {method!r}")
    if not use.any() or v[use].min() == v[use].max():
        return np.zeros(v.shape, bool)
    t = float(GLOBAL_THRESHOLDS[method](v[use]))
    with np.errstate(invalid="ignore"):
        return use & (v > t)


def block_cells(block_size_m: float, cell_m: float) -> int:
    """Odd number of cells (>= 3) closest to ``block_size_m`` for a grid of ``cell_m``."""
    return max(3, 2 * int(round(block_size_m / cell_m / 2.0)) + 1)


def binarize(
    grid_values: ArrayLike,
    seen: ArrayLike | None = None,
    block_size_cells: int = 25,
    offset: float = 0.05,
    method: Threshold = "adaptive",
) -> BoolArray:
    """Binarise the top-view grid (Halmetschlager et al.: "adaptive thresholding"), only where ``seen``.

    ``"adaptive"``: a cell is vegetation when its value exceeds the mean of the *seen* cells
    in its ``block x block`` neighbourhood by more than ``offset`` (a local-mean threshold
    like ``cv2.adaptiveThreshold(ADAPTIVE_THRESH_MEAN_C)``, but unseen cells do not drag the
    mean down). ``"otsu"`` / ``"li"``: one global threshold over the seen cells
    (:func:`threshold_global`).

    Args:
        grid_values: ``(rows, cols)`` values in ``[0, 1]``.
        seen: ``(rows, cols)`` bool cells that received pixels (default: all).
        block_size_cells: odd neighbourhood size (cells), >= 3.
        offset: margin above the local mean (value units).
        method: ``"adaptive"``, ``"otsu"`` or ``"li"``.

    Returns:
        ``(rows, cols)`` bool vegetation mask.
    """
    v = np.asarray(grid_values, dtype=np.float32)
    if v.ndim != 2:
        raise DataFormatError(f"grid_values: expected a (rows, cols) grid, got shape {v.shape}")
    s = np.ones(v.shape, bool) if seen is None else np.asarray(seen, dtype=bool)
    if s.shape != v.shape:
        raise DataFormatError(f"seen: expected shape {v.shape}, got {s.shape}")
    if method in GLOBAL_THRESHOLDS:
        return threshold_global(v, s, method)  # type: ignore[arg-type]
    if method != "adaptive":
        raise DataFormatError(f"binarize method: expected 'adaptive', 'otsu' or 'li', got {method!r}")
    if block_size_cells < 3 or block_size_cells % 2 == 0:
        raise DataFormatError(f"block_size_cells: expected an odd number >= 3, got {block_size_cells}")
    ksize = (block_size_cells, block_size_cells)
    weight = s.astype(np.float32)
    total = cv2.boxFilter(np.where(s, v, 0.0).astype(np.float32), -1, ksize, normalize=False,
                          borderType=cv2.BORDER_CONSTANT)
    count = cv2.boxFilter(weight, -1, ksize, normalize=False, borderType=cv2.BORDER_CONSTANT)
    mean = total / np.maximum(count, 1.0)
    return s & (v > mean + offset)


def close_mask(binary: ArrayLike, radius_cells: int = 3) -> BoolArray:
    """Morphological closing with a disc of ``radius_cells`` (0 = unchanged).

    Leaves of one plant fall into the grid as separate fragments with gaps of a few cells;
    closing joins them into the areas the thinning shrinks to chains (otherwise every
    fragment becomes its own little skeleton and the data reduction is lost). Gaps wider
    than ``2 * radius_cells`` (e.g. lanes) stay open.

    Returns:
        ``(rows, cols)`` bool mask.
    """
    b = np.asarray(binary, dtype=bool)
    if b.ndim != 2:
        raise DataFormatError(f"binary: expected a (rows, cols) mask, got shape {b.shape}")
    if radius_cells <= 0:
        return b.copy()
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_cells + 1,) * 2)
    # OpenCV's default border (max for the erosion) keeps cells at the grid edge.
    closed = cv2.morphologyEx(np.ascontiguousarray(b, dtype=np.uint8), cv2.MORPH_CLOSE, disc)
    return closed.astype(bool)


# ============================================================================ 6. thinning


def skeletonize_mask(binary: ArrayLike) -> BoolArray:
    """Thin vegetation areas to one-cell-wide chains (Halmetschlager et al. Sec. 2.2, scikit-image skeleton).

    Unlike a centre-of-mass reduction, the skeleton keeps the extent and direction of
    elongated rows that appear as one connected area.

    Args:
        binary: ``(rows, cols)`` bool mask.

    Returns:
        ``(rows, cols)`` bool skeleton.
    """
    b = np.asarray(binary, dtype=bool)
    if b.ndim != 2:
        raise DataFormatError(f"binary: expected a (rows, cols) mask, got shape {b.shape}")
    return np.asarray(skeletonize(b), dtype=bool)


def skeleton_points(skeleton: ArrayLike, grid: GroundGrid) -> FloatArray:
    """``(N, 2)`` ground points ``(x forward, y left)`` (m) of the set cells' centres."""
    s = np.asarray(skeleton, dtype=bool)
    if s.shape != grid.shape:
        raise DataFormatError(f"skeleton: expected the grid's shape {grid.shape}, got {s.shape}")
    return grid.to_points(np.argwhere(s))


# ============================================================================ 7. pipeline


@dataclass
class VegetationResult:
    """Output of :meth:`VegetationPipeline.run`.

    Attributes:
        pixel_values: ``(H', W')`` float32 segmentation image before re-projection, ``[0, 1]``,
            of every ``pixel_stride``-th pixel (``H' = ceil(H / pixel_stride)``).
        height: ``(H', W')`` float32 height above the plane (m; NaN without depth) or None.
        grid_values: ``(rows, cols)`` float32 top-view values (0 where unseen).
        seen: ``(rows, cols)`` bool cells that received pixels.
        binary: ``(rows, cols)`` bool vegetation cells (binarised, then closed).
        skeleton: ``(rows, cols)`` bool thinned vegetation (= ``binary`` with skeleton off).
        points: ``(N, 2)`` ground points ``(x, y)`` (m) of the skeleton cells.
        plane: the estimated ground plane (optical frame) or None without depth.
        ground_from_optical: the ground frame the grid is laid out in.
        grid: the grid geometry.
        timings_ms: milliseconds per stage (``index``, ``plane``, ``height``, ``fusion``,
            ``reproject``, ``binarize``, ``skeleton``, ``total``; only the stages that ran).
    """

    pixel_values: Float32Array
    height: Float32Array | None
    grid_values: Float32Array
    seen: BoolArray
    binary: BoolArray
    skeleton: BoolArray
    points: FloatArray
    plane: Plane | None
    ground_from_optical: SE3
    grid: GroundGrid
    timings_ms: dict[str, float] = field(default_factory=dict)


class _StageTimer:
    """Wall-clock milliseconds per named stage (``with timer("name"): ...``)."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = 1000.0 * (time.perf_counter() - start)


def _planes_within(a: Plane, b: Plane, angle_deg: float, offset_m: float) -> bool:
    """Whether two planes (normals on the same side) differ by at most ``angle_deg`` and ``offset_m``."""
    cos_angle = float(np.clip(a.normal @ b.normal, -1.0, 1.0))
    return (math.degrees(math.acos(cos_angle)) <= angle_deg and abs(a.offset - b.offset) <= offset_m)


def ground_grid(config: VegetationConfig) -> GroundGrid:
    """The top-view grid of a vegetation config (its ``grid_*`` fields)."""
    return GroundGrid(config.grid_x_min_m, config.grid_x_max_m, config.grid_y_min_m,
                      config.grid_y_max_m, config.grid_cell_m)


class VegetationPipeline:
    """Chains the vegetation stages from a :class:`VegetationConfig`.

    Args:
        config: stage parameters.
    """

    def __init__(self, config: VegetationConfig | None = None) -> None:
        self.config = config or VegetationConfig()
        self.grid = ground_grid(self.config)
        # Ground-ray tables of fixed camera poses (cameras without depth): one per pose.
        self._lookups: dict[tuple[PinholeCamera, bytes], GroundLookup] = {}
        # Rays of the sampled pixels per camera, and the last plane's per-pixel ground table.
        self._camera_rays: dict[PinholeCamera, Float32Array] = {}
        self._ground_table: tuple[tuple[PinholeCamera, bytes], Float32Array] | None = None
        # The tracked ground plane and its inlier share at its last RANSAC fit.
        self._tracked: tuple[Plane, float] | None = None
        # The plane the last frame returned (a tracked plane is held while refits stay close).
        self._held: Plane | None = None
        #: Whether the last frame's plane was a fresh RANSAC fit (False: tracked).
        self.plane_refitted = False

    def run(
        self,
        nir: ArrayLike | None = None,
        rgb: ArrayLike | None = None,
        red: ArrayLike | None = None,
        depth: ArrayLike | None = None,
        camera: PinholeCamera | None = None,
        ground_from_optical: SE3 | None = None,
    ) -> VegetationResult:
        """Segment one frame.

        Args:
            nir: ``(H, W)`` NIR image (methods ``nird``, ``nir``, ``ndvi``).
            rgb: ``(H, W, 3)`` RGB image (``exg``; ``ndvi`` takes its red channel when
                ``red`` is None).
            red: ``(H, W)`` red band (``ndvi``).
            depth: ``(H, W)`` depth (m; 0 / NaN = no return), registered to the other images.
            camera: intrinsics of the images (needed for depth or ground rays).
            ground_from_optical: known camera pose over a flat ground, used when there is no
                depth (``T_ground_optical``); with depth the plane is estimated instead.

        Returns:
            A :class:`VegetationResult`.

        Raises:
            DataFormatError: a missing input for the method, mismatched sizes, NaN images,
                depth without any return.
            GeometryError: no dominant ground plane in the depth.
        """
        cfg = self.config
        timer = _StageTimer()
        with timer("total"):
            self._check_inputs(nir, rgb, red, depth, camera, ground_from_optical)
            stride = cfg.pixel_stride
            with timer("index"):
                pixel_values = self._index(*(None if image is None else np.asarray(image)[::stride, ::stride]
                                             for image in (nir, rgb, red)))
            plane: Plane | None = None
            height: Float32Array | None = None
            ground: Float32Array | None = None
            if depth is not None:
                assert camera is not None  # _check_inputs: depth comes with its camera
                with timer("plane"):  # point cloud + RANSAC (the paper's "3D data preparation")
                    z = depth_metres(depth, camera, stride)
                    rays = self._rays(camera)
                    step = max(1, round(cfg.plane_stride / stride))  # plane_stride is in full-image px
                    plane = self._ground_plane(rays[::step, ::step] * z[::step, ::step, None])
                    ground_from_optical = plane_frame(plane)
                    # Ground-frame (x, y, height) of every sampled pixel: depth times its ray in
                    # the plane frame (a table kept while the plane is held) plus the origin.
                    ground = (z[..., None] * self._ground_rays(camera, ground_from_optical)
                              + ground_from_optical.translation.astype(np.float32))
                if cfg.method == "nird":
                    with timer("height"):
                        height = ground[..., 2]
                    with timer("fusion"):
                        pixel_values = nird_fusion(pixel_values, height, cfg.height_scale_m)
            assert ground_from_optical is not None  # from the plane, or given (_check_inputs)
            with timer("reproject"):
                if ground is not None:  # each point moved orthogonally onto the plane (height dropped)
                    grid_values, seen = _bin(pixel_values, ground[..., :2], np.isfinite(ground[..., 0]),
                                             self.grid, cfg.reduce)
                else:
                    assert camera is not None
                    lookup = self._lookup(camera, ground_from_optical)
                    grid_values, seen = _bin(pixel_values, lookup.xy[::stride, ::stride],
                                             lookup.valid[::stride, ::stride], self.grid, cfg.reduce)
                grid_values, seen = fill_unseen(grid_values, seen, cfg.fill_radius_cells)
            with timer("binarize"):
                block = block_cells(cfg.block_size_m, cfg.grid_cell_m)
                binary = close_mask(binarize(grid_values, seen, block, cfg.threshold_offset, cfg.threshold),
                                    cfg.close_radius_cells)
            with timer("skeleton"):
                skeleton = skeletonize_mask(binary) if cfg.skeleton else binary.copy()
                ground_points = skeleton_points(skeleton, self.grid)
        return VegetationResult(pixel_values, height, grid_values, seen, binary, skeleton, ground_points,
                                plane, ground_from_optical, self.grid, timer.ms)

    def _rays(self, camera: PinholeCamera) -> Float32Array:
        """``(H', W', 3)`` optical-frame rays ``(x/z, y/z, 1)`` of the sampled pixels of ``camera``
        (undistorted; kept per camera: undistorting every pixel costs more than a frame's rest)."""
        if camera not in self._camera_rays:
            if len(self._camera_rays) >= MAX_CACHED_LOOKUPS:
                self._camera_rays.clear()
            s = self.config.pixel_stride
            xy = camera.normalized_coords(camera.pixel_grid()[::s, ::s])
            self._camera_rays[camera] = np.concatenate([xy, np.ones(xy.shape[:2] + (1,))],
                                                       axis=-1).astype(np.float32)
        return self._camera_rays[camera]

    def _ground_rays(self, camera: PinholeCamera, ground_from_optical: SE3) -> Float32Array:
        """The sampled pixels' rays rotated into the plane frame, ``(H', W', 3)``: a pixel at depth
        z is at ``z * ray + translation`` on the ground (x, y) and above it (z). Kept for the last
        (camera, plane rotation): while the tracked plane is held the table is reused."""
        key = (camera, ground_from_optical.rotation.tobytes())
        if self._ground_table is None or self._ground_table[0] != key:
            table = self._rays(camera) @ ground_from_optical.rotation.T.astype(np.float32)
            self._ground_table = (key, table)
        return self._ground_table[1]

    def _ground_plane(self, points: FloatArray) -> Plane:
        """The ground plane of a frame's (sub-sampled) points: the tracked plane refined by one
        total-least-squares fit to its inliers while its inlier share stays above
        ``plane_track_ratio`` of the share at its last RANSAC fit, else a fresh RANSAC fit."""
        cfg = self.config
        # Tracking refits to an evenly spread subset of about plane_max_points (the points a RANSAC
        # hypothesis is scored on): a plane's fit does not need ~19k points per frame. float64
        # once: every distance and refit below would convert float32 points again.
        spread = points.reshape(-1, 3)
        spread = spread[::max(1, -(-len(spread) // cfg.plane_max_points))]
        finite = spread[np.isfinite(spread).all(axis=1)].astype(np.float64)
        if cfg.plane_tracking and self._tracked is not None and len(finite) >= MIN_TRACK_POINTS:
            plane, fitted_share = self._tracked
            for _ in range(TRACK_REFINEMENTS):  # refit to the inliers, as RANSAC's refinement does
                inliers = np.abs(plane.signed_distance(finite)) <= cfg.plane_threshold_m
                if inliers.sum() < MIN_TRACK_POINTS:
                    break
                plane = refit_plane(finite[inliers], plane)
            inliers = np.abs(plane.signed_distance(finite)) <= cfg.plane_threshold_m
            share = float(inliers.mean())
            if share >= cfg.plane_track_ratio * fitted_share and inliers.sum() >= MIN_TRACK_POINTS:
                self.plane_refitted = False
                held = self._held
                if held is not None and _planes_within(plane, held, cfg.plane_hold_deg, cfg.plane_hold_m):
                    plane = held  # unchanged within tolerance: the per-pixel ground table stays valid
                self._held = Plane(plane.normal, plane.offset, share)
                return self._held
        plane = estimate_ground_plane(points, np.random.default_rng(cfg.seed), cfg.plane_threshold_m,
                                      cfg.plane_iterations, cfg.plane_max_points, cfg.plane_min_inlier_ratio)
        self._tracked = (plane, plane.inlier_ratio)
        self._held = plane
        self.plane_refitted = True
        return plane

    def _lookup(self, camera: PinholeCamera, ground_from_optical: SE3) -> GroundLookup:
        key = (camera, ground_from_optical.matrix.tobytes())
        if key not in self._lookups:
            if len(self._lookups) >= MAX_CACHED_LOOKUPS:  # a moving pose: keep the newest only
                self._lookups.clear()
            self._lookups[key] = ground_rays_lookup(camera, ground_from_optical)
        return self._lookups[key]

    def _check_inputs(self, nir: ArrayLike | None, rgb: ArrayLike | None, red: ArrayLike | None,
                      depth: ArrayLike | None, camera: PinholeCamera | None,
                      ground_from_optical: SE3 | None) -> None:
        method = self.config.method
        given = {"nir": nir, "rgb": rgb, "red": red, "depth": depth}
        needs = METHOD_INPUTS[method] + (("depth",) if method in DEPTH_METHODS else ())
        for name in needs:
            if given[name] is None:
                why = " (the height channel of NIRD)" if name == "depth" else ""
                raise DataFormatError(f"{name}: method '{method}' expects a {name} image{why}, got None")
        if method == "ndvi" and red is None and rgb is None:
            raise DataFormatError("red: method 'ndvi' expects a red band (red or rgb), got None")
        shape = _same_shape(given)
        if depth is not None or ground_from_optical is not None:
            if camera is None:
                raise DataFormatError("camera: expected the PinholeCamera of the images to turn depth "
                                      "or ground rays into ground points, got None")
            if (camera.height, camera.width) != shape:
                raise DataFormatError(f"camera: model is {camera.height}x{camera.width} (HxW) but the "
                                      f"images are {shape[0]}x{shape[1]}; expected the same size "
                                      "(PinholeCamera.scaled)")
        if depth is None and ground_from_optical is None:
            raise DataFormatError(f"depth: method '{method}' needs depth (to estimate the ground plane) "
                                  "or a known ground_from_optical pose with the camera, got neither")

    def _index(self, nir: ArrayLike | None, rgb: ArrayLike | None, red: ArrayLike | None) -> Float32Array:
        cfg = self.config
        if cfg.method in ("nird", "nir"):
            return nir_segmentation(nir, cfg.low_percentile, cfg.high_percentile,  # type: ignore[arg-type]
                                    cfg.min_contrast)
        if cfg.method == "exg":
            raw = exg(rgb)  # type: ignore[arg-type]
        else:
            band = red if red is not None else np.asarray(rgb)[..., 0]
            raw = ndvi(band, nir)  # type: ignore[arg-type]
        return normalise_robust(raw, cfg.low_percentile, cfg.high_percentile, cfg.min_contrast)
