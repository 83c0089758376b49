"""Red + NIR plant / soil segmentation that survives shaded soil (CWFID, Halmetschlager et al.'s NIR stage).

:func:`~agrivision.croplines.vegetation.ndvi` divides by ``NIR + R``. On dark (shaded) soil
that sum is small, so the sensor noise and the 8-bit quantisation of both bands (about one
count in 255 each) are amplified: a shaded soil pixel of ``R = 20, NIR = 28`` counts has NDVI
``0.17``, as high as a pale leaf, while the same soil in the sun (``R = 70, NIR = 78``) has
``0.05``. A per-image Otsu threshold on NDVI then lets shaded soil through (CWFID image 046).

The soil-adjusted vegetation index (Huete 1988) adds a constant ``L`` to the denominator,

    ``SAVI = (1 + L) (NIR - R) / (NIR + R + L)``,

which bounds the gain on dark pixels (denominator >= ``L``) while bright pixels keep an
NDVI-like, exposure-normalised value; ``L -> 0`` is NDVI, ``L -> inf`` the plain difference
``NIR - R`` (:func:`difference_index`). ``L = 0.5`` (:data:`SAVI_SOIL_L`) is Huete's value
for intermediate vegetation cover - a literature constant, not fitted here.

:func:`segment_vegetation` is the recommended red + NIR pipeline: SAVI, a small Gaussian
smoothing (:data:`SMOOTH_SIGMA_PX`, averages the per-pixel noise before the per-pixel
decision), one automatic threshold per image (:data:`DEFAULT_METHOD`: Li's minimum
cross-entropy; Otsu is within 0.01 IoU on CWFID). The other functions are the building blocks and the
alternatives the CWFID experiment compares (:mod:`agrivision.experiments.cwfid`): the simple
ratio ``NIR / R``, Otsu / Li / triangle thresholds, Otsu in tiles, a morphological opening.

Bands are ``(H, W)`` arrays on the same scale: integer images are scaled by their dtype's
maximum (uint8 / 255), float images taken as reflectance in ``[0, 1]``. Bad input (another
shape, mismatched sizes, NaN / inf, a non-numeric dtype, invalid parameters) raises
:class:`~agrivision.errors.DataFormatError` naming the parameter.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from skimage.filters import threshold_li, threshold_otsu, threshold_triangle

from agrivision.croplines.vegetation import _image2d as _band  # one input check for every band
from agrivision.errors import DataFormatError

Float32Array = NDArray[np.float32]
BoolArray = NDArray[np.bool_]
AutoThreshold = Literal["otsu", "li", "triangle"]

#: Huete's (1988) soil-brightness correction for intermediate vegetation density (reflectance
#: units): a literature value, not fitted to CWFID.
SAVI_SOIL_L = 0.5
#: Gaussian smoothing of the index before thresholding (pixels, standard deviation). Chosen on
#: the 7 CWFID images (sigma in 0 .. 3 px; leave-one-out picks 1.5 px for 6 of 7 held-out
#: images, 2 px for the other): about the width of a few pixels of leaf edge, well under the
#: size of a seedling leaf (tens of pixels), so plants keep their shape.
SMOOTH_SIGMA_PX = 1.5
#: Threshold rule of :func:`segment_vegetation`. On the smoothed SAVI of the 7 CWFID images
#: Li's minimum cross-entropy threshold lies 0.02 - 0.03 below Otsu's (0.17 - 0.20 against
#: 0.19 - 0.23), keeping more of the paler leaf edges at almost no soil cost: mean IoU 0.937
#: against 0.929, worst 0.924 against 0.904. Chosen on those images (two candidates).
DEFAULT_METHOD: AutoThreshold = "li"
#: Guard of the simple ratio ``NIR / (R + eps)``: one count of an 8-bit band, so a black red
#: pixel gives a large but finite ratio.
RATIO_EPS = 1.0 / 255.0
#: Tiles per image side of :func:`threshold_tiles` (4 x 4: a tile of a 1296 x 966 CWFID image
#: is about 324 x 241 px, a few plants).
DEFAULT_TILES = 4
#: Automatic global thresholds by name (scikit-image, 256 bins).
AUTO_THRESHOLDS: dict[str, Callable[..., float]] = {"otsu": threshold_otsu, "li": threshold_li,
                                                    "triangle": threshold_triangle}
#: Histogram bins of the Otsu threshold (scikit-image's default).
OTSU_BINS = 256
#: Histogram bins of the Li threshold: fine enough (a 1/4096 of the value range; 1.5e-4 of
#: SAVI on CWFID) that the result matches scikit-image's all-pixel iteration in IoU to 1e-4.
LI_BINS = 4096
#: Li's iteration converges in a handful of steps; this only bounds a pathological histogram.
LI_MAX_ITERATIONS = 100
#: Index values whose spread is below this are treated as constant (no plant / soil contrast).
MIN_SPREAD = 1e-6


# ============================================================================ input checks


def _bands(red: ArrayLike, nir: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r, n = _band("red", red), _band("nir", nir)
    if r.shape != n.shape:
        raise DataFormatError(f"nir: image is {n.shape[0]}x{n.shape[1]} (HxW) but red is "
                              f"{r.shape[0]}x{r.shape[1]}; expected the same size (registered bands)")
    return r, n


def _values(name: str, values: ArrayLike) -> NDArray[np.floating]:
    """``(H, W)`` numeric values as float (float32 stays float32, anything else float64)."""
    v = np.asarray(values)
    if v.ndim != 2 or v.dtype == np.bool_ or not (np.issubdtype(v.dtype, np.integer)
                                                  or np.issubdtype(v.dtype, np.floating)):
        raise DataFormatError(f"{name}: expected an (H, W) numeric image, got {v.dtype} {v.shape}")
    return v if v.dtype == np.float32 else v.astype(np.float64)


# ============================================================================ indices


def savi(red: ArrayLike, nir: ArrayLike, soil_l: float = SAVI_SOIL_L) -> Float32Array:
    """Soil-adjusted vegetation index ``(1 + L) (NIR - R) / (NIR + R + L)`` (Huete 1988).

    Args:
        red: ``(H, W)`` red band.
        nir: ``(H, W)`` NIR band (same scale as ``red``).
        soil_l: ``L`` in reflectance units, > 0 (0 would be NDVI without its guard).

    Returns:
        ``(H, W)`` float32 in ``[-1, 1]`` for bands in ``[0, 1]``.

    Raises:
        DataFormatError: bad bands (see the module) or ``soil_l <= 0``.
    """
    if not soil_l > 0:
        raise DataFormatError(f"soil_l: expected L > 0 (reflectance units), got {soil_l}")
    r, n = _bands(red, nir)
    return ((1.0 + soil_l) * (n - r) / (n + r + soil_l)).astype(np.float32)


def difference_index(red: ArrayLike, nir: ArrayLike) -> Float32Array:
    """``NIR - R`` (difference vegetation index; SAVI's limit for large ``L``), ``(H, W)`` float32."""
    r, n = _bands(red, nir)
    return (n - r).astype(np.float32)


def ratio_index(red: ArrayLike, nir: ArrayLike) -> Float32Array:
    """Simple ratio ``NIR / (R + eps)`` (:data:`RATIO_EPS`), ``(H, W)`` float32, >= 0."""
    r, n = _bands(red, nir)
    return (n / (r + RATIO_EPS)).astype(np.float32)


# ============================================================================ filters


def smooth(values: ArrayLike, sigma_px: float = SMOOTH_SIGMA_PX) -> Float32Array:
    """Gaussian smoothing with standard deviation ``sigma_px`` (0 = unchanged copy).

    The border is reflected (OpenCV's default), so a constant image stays constant.

    Raises:
        DataFormatError: ``values`` is not ``(H, W)`` numeric, or ``sigma_px < 0``.
    """
    v = _values("values", values).astype(np.float32)  # OpenCV filters float32 natively
    if not sigma_px >= 0:
        raise DataFormatError(f"sigma_px: expected >= 0 pixels, got {sigma_px}")
    if sigma_px == 0:
        return v
    return np.asarray(cv2.GaussianBlur(v, (0, 0), float(sigma_px)), dtype=np.float32)


def open_mask(binary: ArrayLike, radius_px: int) -> BoolArray:
    """Morphological opening with a disc of ``radius_px`` (0 = unchanged): removes specks
    narrower than ``2 * radius_px + 1`` pixels (and thin leaf tips with them)."""
    b = np.asarray(binary, dtype=bool)
    if b.ndim != 2:
        raise DataFormatError(f"binary: expected an (H, W) mask, got shape {b.shape}")
    if radius_px < 0:
        raise DataFormatError(f"radius_px: expected >= 0, got {radius_px}")
    if radius_px == 0:
        return b.copy()
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1,) * 2)
    return cv2.morphologyEx(b.astype(np.uint8), cv2.MORPH_OPEN, disc).astype(bool)


# ============================================================================ thresholds


def auto_threshold(values: ArrayLike, method: AutoThreshold = "otsu") -> float:
    """One automatic threshold of the finite values (``"otsu"``, ``"li"`` or ``"triangle"``).

    Returns:
        The threshold, or ``+inf`` when the values have no spread (constant image, all NaN):
        ``values > t`` is then empty - no contrast, no vegetation.

    Raises:
        DataFormatError: unknown ``method``.
    """
    if method not in AUTO_THRESHOLDS:
        raise DataFormatError(f"method: expected one of {', '.join(AUTO_THRESHOLDS)}, got {method!r}")
    v = np.asarray(values, dtype=np.float64).ravel()
    finite = np.isfinite(v)
    if not finite.all():
        v = v[finite]
    if v.size == 0:
        return float("inf")
    lo, hi = float(v.min()), float(v.max())
    if hi - lo < MIN_SPREAD:
        return float("inf")
    if method == "li":
        return _li_from_histogram(v, lo, hi)
    if method != "otsu":
        return float(AUTO_THRESHOLDS[method](v))
    # Otsu from a histogram binned by arithmetic (the same 256 equal bins over [min, max] as
    # scikit-image's own histogram, several times faster than np.histogram on a megapixel).
    cell = np.minimum(((v - lo) * (OTSU_BINS / (hi - lo))).astype(np.intp), OTSU_BINS - 1)
    counts = np.bincount(cell, minlength=OTSU_BINS)
    centres = lo + (np.arange(OTSU_BINS) + 0.5) * ((hi - lo) / OTSU_BINS)
    return float(threshold_otsu(hist=(counts, centres)))


def _li_from_histogram(v: NDArray[np.float64], lo: float, hi: float) -> float:
    """Li's iterative minimum cross-entropy threshold (the iteration of scikit-image's
    ``threshold_li``: ``t <- (m_b - m_f) / (ln m_b - ln m_f)`` with the class means of the
    values shifted to start at 0) on a :data:`LI_BINS`-bin histogram of per-bin counts and
    sums, so each iteration costs ``LI_BINS`` operations instead of a pass over the image (and
    no sort of all values for the tolerance). Stops when ``t`` moves less than half a bin."""
    width = (hi - lo) / LI_BINS
    cell = np.minimum(((v - lo) / width).astype(np.intp), LI_BINS - 1)
    counts = np.bincount(cell, minlength=LI_BINS).astype(np.float64)
    sums = np.bincount(cell, weights=v - lo, minlength=LI_BINS)  # exact per-bin sums
    centres = (np.arange(LI_BINS) + 0.5) * width
    total_n, total_s = counts.sum(), sums.sum()
    cum_n, cum_s = np.cumsum(counts), np.cumsum(sums)
    t_next, t_curr = total_s / total_n, -np.inf  # start at the mean, as scikit-image
    for _ in range(LI_MAX_ITERATIONS):
        if abs(t_next - t_curr) <= 0.5 * width:
            break
        t_curr = t_next
        k = int(np.searchsorted(centres, t_curr, side="right"))  # bins [0, k) are background
        n_back = cum_n[k - 1] if k > 0 else 0.0
        if n_back == 0 or n_back == total_n:
            break
        s_back = cum_s[k - 1]
        mean_back, mean_fore = s_back / n_back, (total_s - s_back) / (total_n - n_back)
        if mean_back <= 0:  # all background at the minimum: as scikit-image, stop here
            break
        t_next = (mean_back - mean_fore) / (np.log(mean_back) - np.log(mean_fore))
    return float(t_next + lo)


def _above(v: NDArray[np.floating], t: float) -> BoolArray:
    """``v > t`` exactly, without a float64 copy of a float32 image: NumPy would round ``t`` to
    float32 (possibly upwards); the largest float32 <= ``t`` gives the same answer."""
    if v.dtype == np.float32 and np.isfinite(t):
        t32 = np.float32(t)
        if float(t32) > t:
            t32 = np.nextafter(t32, np.float32(-np.inf))
        with np.errstate(invalid="ignore"):
            return v > t32
    with np.errstate(invalid="ignore"):
        return v > t


def threshold_auto(values: ArrayLike, method: AutoThreshold = "otsu") -> BoolArray:
    """``values > t`` with ``t = auto_threshold(values, method)``; all False without contrast."""
    v = _values("values", values)
    return _above(v, auto_threshold(v, method))


def threshold_tiles(values: ArrayLike, tiles: int = DEFAULT_TILES, floor_global: bool = True) -> BoolArray:
    """Adaptive threshold: Otsu per tile of a ``tiles x tiles`` partition of the image.

    A tile without plants has a unimodal soil histogram that Otsu still splits in two, so raw
    tile thresholds mark half the soil of such a tile; with ``floor_global`` each tile's
    threshold is at least the whole image's Otsu threshold (tiles can only be stricter).

    Args:
        values: ``(H, W)`` index image.
        tiles: tiles per side, >= 1 (1 = global Otsu).
        floor_global: raise each tile threshold to the global one.

    Returns:
        ``(H, W)`` bool foreground.
    """
    v = _values("values", values)
    if tiles < 1:
        raise DataFormatError(f"tiles: expected >= 1 tile per side, got {tiles}")
    h, w = v.shape
    rows = np.linspace(0, h, tiles + 1).astype(int)
    cols = np.linspace(0, w, tiles + 1).astype(int)
    floor = auto_threshold(v) if floor_global else -np.inf
    out = np.zeros(v.shape, bool)
    for r0, r1 in zip(rows[:-1], rows[1:], strict=True):
        for c0, c1 in zip(cols[:-1], cols[1:], strict=True):
            tile = v[r0:r1, c0:c1]
            out[r0:r1, c0:c1] = _above(tile, max(auto_threshold(tile), floor))
    return out


# ============================================================================ pipeline


def segment_vegetation(red: ArrayLike, nir: ArrayLike, soil_l: float = SAVI_SOIL_L,
                       sigma_px: float = SMOOTH_SIGMA_PX, method: AutoThreshold = DEFAULT_METHOD,
                       min_index: float | None = None) -> BoolArray:
    """Plant / soil mask of a red + NIR image: SAVI, Gaussian smoothing, one automatic threshold.

    Args:
        red: ``(H, W)`` red band.
        nir: ``(H, W)`` NIR band (same scale).
        soil_l: SAVI's ``L`` (:data:`SAVI_SOIL_L`).
        sigma_px: smoothing (:data:`SMOOTH_SIGMA_PX`; 0 = none).
        method: ``"li"`` (:data:`DEFAULT_METHOD`), ``"otsu"`` or ``"triangle"``.
        min_index: optional least smoothed SAVI of a plant. Li and Otsu always split an image in
            two, so a frame of bare soil would be half "vegetation"; a floor (e.g. the
            smoothed SAVI of the brightest soil of the camera) keeps such frames empty. None:
            the automatic threshold alone.

    Returns:
        ``(H, W)`` bool vegetation; all False for bands without index contrast (e.g. constant).
    """
    values = smooth(savi(red, nir, soil_l), sigma_px)
    t = auto_threshold(values, method)
    if min_index is not None:
        t = max(t, float(min_index))
    return _above(values, t)
