"""Crop Row Detection Accuracy (CRDA) of Vidović, Cupec and Hocenski (2016) and the CRBD ``.crp``
ground truth.

Ground truth (CRBD ``.crp``, see ``shared/datasets/crbd/SOURCE.md``): one line ``c d`` per image
row for the bottom ``N`` image rows; in image row ``v`` the crop rows lie at ``c_v + k d_v``
pixels from the image centre, for every integer ``k``. ``c_v`` is the offset of a reference row
(``k = 0``; in the CRBD files not always the row nearest the centre, ``|c| / d`` reaches 3.7)
and ``d_v > 0`` the spacing of neighbouring rows in that image row.

Pixel frame. The CRBD renderer marks 0-based column ``floor(c + k d + W / 2)``, so ``c + k d +
W / 2`` is a continuous column whose pixel *edges* are the integers and ``W / 2`` is the exact
image centre (between columns ``W / 2 - 1`` and ``W / 2`` of an even-width image). This project's
pixel convention puts pixel *centres* at integers (``docs/architecture.md``), so a ground-truth
row is at column::

    u_gt = c + k d + (W - 1) / 2            (0-based, pixel centre at integer)

which :func:`centre_column` and :func:`gt_columns` implement. Detections passed to :func:`crda`
are in the same project convention.

CRDA (m odd, default 3; sigma = 0.1; shifts i = -3 .. 3, i.e. 9 adjacent ground-truth rows
``k = -4 .. 4`` for m = 3)::

    s(u_gt, u, d) = max(0, 1 - ((u_gt - u) / (sigma d)) ^ 2)

    CRDA = max_i  1 / (m |V|)  sum_{v in V}  sum_{j = -(m-1)/2}^{(m-1)/2}  s(u_gt(v, k = i + j), u_{v, j}, d_v)

``V`` = the image rows with ground truth; detected column ``j`` (left to right) is matched with
ground-truth row ``k = i + j``. One shift ``i`` holds for the whole image (the maximum is taken
over whole-image averages, not per image row), so a detection that is off by one whole row
period everywhere scores 1 (shift ``i = +-1``) while one that jumps between rows does not.
A detection that is NaN (no row found in that image row) scores 0 there; the original MATLAB
code has no such case.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import DataFormatError, GeometryError

FloatArray = NDArray[np.float64]

CRBD_IMAGE_HEIGHT = 240
"""Image height (px) of the CRBD images (320 x 240)."""
CRBD_IMAGE_WIDTH = 320
"""Image width (px) of the CRBD images."""
DEFAULT_ROWS = 3
"""m: number of adjacent detected crop rows scored (Vidović et al. 2016)."""
DEFAULT_SIGMA = 0.1
"""sigma: a detection scores > 0 only within 10 % of the row spacing of the truth."""
DEFAULT_SHIFTS = range(-3, 4)
"""Shifts of the ground-truth row index: 9 adjacent ground-truth rows for m = 3."""
CRP_COLUMNS = 2


def read_crp(
    path: str | os.PathLike[str], image_height: int = CRBD_IMAGE_HEIGHT
) -> tuple[FloatArray, FloatArray]:
    """Read a CRBD ``.crp`` ground-truth file.

    Args:
        path: text file, one line ``c<TAB>d`` (any whitespace) per image row, for the bottom
            ``N <= image_height`` image rows (line 1 is 0-based image row ``image_height - N``).
        image_height: height ``H`` of the image the file belongs to (px).

    Returns:
        ``(c, d)``, each ``(H,)`` float64 in pixels: ``c[v]`` the offset of the reference row
        from the image centre, ``d[v] > 0`` the row spacing in image row ``v``; NaN in the top
        ``H - N`` rows that have no ground truth.

    Raises:
        DataFormatError: the file is missing or unreadable, a line has not two numbers, a value
            is not finite, a spacing is not positive, or there are zero or more than
            ``image_height`` lines. The message names the file.
    """
    p = Path(path)
    if image_height < 1:
        raise DataFormatError(f"{p}: image_height must be >= 1, got {image_height}")
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as err:
        raise DataFormatError(f"{p}: cannot read the .crp ground truth ({err})") from err
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        raise DataFormatError(f"{p}: empty .crp file, expected one 'c d' line per image row")
    if len(lines) > image_height:
        raise DataFormatError(
            f"{p}: {len(lines)} lines, expected at most one per image row ({image_height} rows)")
    values = np.empty((len(lines), CRP_COLUMNS))
    for n, line in enumerate(lines):
        fields = line.split()
        if len(fields) != CRP_COLUMNS:
            raise DataFormatError(f"{p}: line {n + 1}: expected 2 numbers 'c d', got {line.strip()!r}")
        try:
            values[n] = [float(f) for f in fields]
        except ValueError as err:
            raise DataFormatError(f"{p}: line {n + 1}: expected 2 numbers 'c d', got {line.strip()!r}") from err
    if not np.all(np.isfinite(values)):
        bad = int(np.argmax(~np.all(np.isfinite(values), axis=1)))
        raise DataFormatError(f"{p}: line {bad + 1}: expected finite c and d")
    if np.any(values[:, 1] <= 0):
        bad = int(np.argmax(values[:, 1] <= 0))
        raise DataFormatError(f"{p}: line {bad + 1}: expected a row spacing d > 0, got {values[bad, 1]}")
    c = np.full(image_height, np.nan)
    d = np.full(image_height, np.nan)
    c[image_height - len(lines):] = values[:, 0]
    d[image_height - len(lines):] = values[:, 1]
    return c, d


def centre_column(image_width: int) -> float:
    """Column (px, pixel centres at integers) of the image centre the ``.crp`` offsets refer to.

    ``(W - 1) / 2``: the CRBD renderer's ``W / 2`` in its edge-based columns (module docstring).
    """
    if image_width < 1:
        raise GeometryError(f"image_width: expected >= 1, got {image_width}")
    return (image_width - 1) / 2.0


def gt_columns(gt_c: ArrayLike, gt_d: ArrayLike, k: ArrayLike, image_width: int) -> FloatArray:
    """Ground-truth row columns ``c_v + k d_v + (W - 1) / 2``.

    Args:
        gt_c, gt_d: ``(H,)`` ground truth as returned by :func:`read_crp` (NaN where absent).
        k: ``(K,)`` integer row indices (need not lie inside the image).
        image_width: image width ``W`` (px).

    Returns:
        ``(H, K)`` columns (px, 0-based, pixel centres at integers); NaN where there is no truth.
    """
    c, d = _gt(gt_c, gt_d)
    kk = np.asarray(k, dtype=np.float64).reshape(-1)
    return c[:, None] + kk[None, :] * d[:, None] + centre_column(image_width)


def crda_by_shift(
    gt_c: ArrayLike,
    gt_d: ArrayLike,
    detected_u: ArrayLike,
    m: int = DEFAULT_ROWS,
    sigma: float = DEFAULT_SIGMA,
    shifts: Iterable[int] = DEFAULT_SHIFTS,
    *,
    image_width: int,
) -> FloatArray:
    """The whole-image CRDA average for each shift of the ground-truth row index.

    Arguments as :func:`crda`. Returns ``(len(shifts),)`` values in ``[0, 1]``, in the order of
    ``shifts``.
    """
    c, d = _gt(gt_c, gt_d)
    u = np.asarray(detected_u, dtype=np.float64)
    if m < 1 or m % 2 == 0:
        raise GeometryError(f"m: expected an odd number of crop rows >= 1, got {m}")
    if not sigma > 0:
        raise GeometryError(f"sigma: expected > 0, got {sigma}")
    if u.shape != (len(c), m):
        raise GeometryError(
            f"detected_u: expected shape (H, m) = ({len(c)}, {m}) like the ground truth, got {u.shape}")
    shift_list = [int(s) for s in shifts]
    if not shift_list:
        raise GeometryError("shifts: expected at least one shift")
    rows = np.isfinite(c)
    if not np.any(rows):
        raise GeometryError("ground truth: no image row has ground truth (all NaN)")
    c, d, u = c[rows], d[rows], u[rows]
    j = np.arange(m) - (m - 1) // 2  # detected row index, left to right, centred on 0
    centre = centre_column(image_width)
    out = np.empty(len(shift_list))
    for n, shift in enumerate(shift_list):
        u_gt = c[:, None] + (shift + j)[None, :] * d[:, None] + centre  # (V, m)
        with np.errstate(invalid="ignore"):
            score = 1.0 - ((u_gt - u) / (sigma * d[:, None])) ** 2
        score = np.where(np.isfinite(score), np.maximum(score, 0.0), 0.0)  # NaN detection -> 0
        out[n] = score.sum() / (m * len(c))
    return out


def crda(
    gt_c: ArrayLike,
    gt_d: ArrayLike,
    detected_u: ArrayLike,
    m: int = DEFAULT_ROWS,
    sigma: float = DEFAULT_SIGMA,
    shifts: Iterable[int] = DEFAULT_SHIFTS,
    *,
    image_width: int,
) -> float:
    """Crop Row Detection Accuracy of one image (Vidović, Cupec and Hocenski 2016).

    Args:
        gt_c, gt_d: ``(H,)`` ground-truth offsets from the image centre and row spacings (px)
            per image row, NaN in rows without truth (:func:`read_crp`).
        detected_u: ``(H, m)`` columns (px, 0-based, pixel centres at integers) of ``m``
            adjacent detected crop rows per image row, ordered left to right; NaN where the
            method found no row (scores 0). Rows without ground truth are ignored.
        m: number of detected rows, odd.
        sigma: tolerance as a fraction of the row spacing.
        shifts: shifts ``i`` of the ground-truth row index; detected column ``j`` (centred,
            ``-(m-1)/2 .. (m-1)/2``) is compared with ground-truth row ``k = i + j``.
        image_width: image width ``W`` (px), which fixes the centre column ``(W - 1) / 2``.

    Returns:
        CRDA in ``[0, 1]`` (formula in the module docstring): 1 for a perfect detection.
    """
    return float(np.max(crda_by_shift(gt_c, gt_d, detected_u, m, sigma, shifts, image_width=image_width)))


def _gt(gt_c: ArrayLike, gt_d: ArrayLike) -> tuple[FloatArray, FloatArray]:
    c = np.asarray(gt_c, dtype=np.float64).reshape(-1)
    d = np.asarray(gt_d, dtype=np.float64).reshape(-1)
    if c.shape != d.shape:
        raise GeometryError(f"ground truth: c and d must have the same shape, got {c.shape} and {d.shape}")
    if not np.array_equal(np.isfinite(c), np.isfinite(d)):
        raise GeometryError("ground truth: c and d must be NaN in the same image rows")
    with np.errstate(invalid="ignore"):
        if np.any(d[np.isfinite(d)] <= 0):
            raise GeometryError("ground truth: expected row spacings d > 0")
    return c, d
