"""Crop rows that may curve, in the image of an uncalibrated forward-looking camera (CRBD, CRDLD).

:mod:`.image_rows` fits straight rows through one vanishing point. CRBD's ground truth is a
comb per image row, ``u_k(v) = u0(v) + k d(v)``, and on many of its fields the rows bend:
fitting the *true* comb of the tuning half of CRBD with ``u0`` and ``d`` linear in ``v`` (the
best any straight-row model can do) scores CRDA 0.76 only, cubic ``u0`` / quadratic ``d``
0.92. This detector therefore keeps a comb per image row, and fits it in three stages, in the
spirit of Vidović, Cupec and Hocenski (2016, per-image-row comb matching linked across image
rows by dynamic programming):

1. **Spacing line** ``d(v) = D (v - v_h)``: each image row's vegetation profile is folded at
   every candidate period (the mean score per phase bin) and scored by the normalised cross
   correlation (NCC) with a box comb, best over a few box widths. Unlike a Fourier amplitude,
   the NCC of a comb does not prefer harmonics: at twice the true period the box covers only
   every other row, at half of it every other box lies on soil, and either costs about
   ``1 - 1/sqrt(2)`` of the score. ``(D, v_h)`` maximise the sum over image rows (a global
   grid search, then a finer one around the best cell).
2. **Comb tracking**: the same NCC per image row over a fine phase grid and a few scales of
   ``d(v)``, and a Viterbi path from the bottom image row up that maximises the summed NCC less
   penalties on the lateral jump (px) and the scale step between neighbouring image rows.
   This follows bends and per-row spacing changes the spacing line cannot.
3. **Comb refinement** (where at least :data:`MIN_SPACINGS_ACROSS_FOR_REFINEMENT` spacings fit
   across the image): the rows around the image centre are re-centred by mean shift (a
   triangular window of :data:`REFINE_HALF_WIDTH` of the spacing, vegetation mass summed over
   :data:`REFINE_BAND_ROWS` image rows); in each image row a uniform comb ``u0 + k d`` is
   least-squares fitted to those centres; ``u0(v)`` and ``d(v)`` are smoothed with polynomials
   in ``v`` (degrees :data:`OFFSET_DEGREE`, :data:`SPACING_DEGREE`).

The result is a :class:`CurvedRowModel`; :meth:`CurvedRowModel.central_rows` is what CRDA
scores and :meth:`CurvedRowModel.line` a straight fit to one row for callers that need a line.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.croplines.image_rows import shrink_to_width
from agrivision.croplines.vegetation import exg, threshold_global
from agrivision.errors import DataFormatError
from agrivision.geometry.lines import Line2D, fit_line_lstsq

FloatArray = NDArray[np.float64]
Poly = np.polynomial.polynomial

# ----------------------------------------------------------------------------- stage 1
#: Candidate row periods (px): from this minimum up to the image width / MAX_PERIOD_DIVISOR
#: (a comb needs at least 1.5 periods across the image to be told from one blob).
MIN_PERIOD_PX = 8.0
MAX_PERIOD_DIVISOR = 1.5
#: Candidate periods are geometric, each this factor above the previous (2 %: a period error
#: of 1 % moves the next row by 1 % of a spacing, a tenth of CRDA's tolerance).
PERIOD_RATIO = 1.02
#: Phase bins of the folded profile in stage 1, and the box widths (bins) of the comb
#: template: 1/12 .. 1/3 of a period, from young maize lines to soybean rows.
COARSE_BINS = 24
COARSE_BOX_BINS = (2, 3, 4, 6, 8)
#: Image rows whose mean vegetation score is below this carry no comb.
MIN_ROW_VEGETATION = 0.02
#: Fewest usable image rows for a fit.
MIN_ROWS = 10
#: Spacing-line grid: slopes D (px of spacing per image row) and horizon rows (image heights;
#: negative = above the image), then a finer grid of REFINE_STEPS x REFINE_STEPS over the best
#: coarse cell and its neighbours.
SLOPE_RANGE, SLOPE_STEPS = (0.05, 1.5), 150
HORIZON_RANGE_HEIGHTS, HORIZON_STEPS = (-3.0, 0.3), 120
REFINE_STEPS = 11

# ----------------------------------------------------------------------------- stage 2
#: Phase bins per period in stage 2 (about 1 % of a spacing each).
FINE_BINS = 96
#: Scales of d(v) tried per image row: SCALE_STEPS factors from exp(-SCALE_SPAN) to
#: exp(+SCALE_SPAN) (+-15 %: bent rows on a slope change the spacing by about that).
SCALE_STEPS, SCALE_SPAN = 15, 0.15
#: Largest phase step (bins) between neighbouring image rows, and the penalties (in NCC units)
#: per px of lateral jump and per scale step; tuned on the tuning half of CRBD.
MAX_PHASE_STEP_BINS = 3
JUMP_PENALTY_PER_PX = 0.5
SCALE_STEP_PENALTY = 0.3

#: The tracked comb is smoothed by polynomials in v of these degrees (offset, spacing), each
#: image row weighted by its NCC plus TRACK_MIN_WEIGHT (so that no weight is zero).
TRACK_OFFSET_DEGREE, TRACK_SPACING_DEGREE = 3, 2
TRACK_MIN_WEIGHT = 1e-3

# ----------------------------------------------------------------------------- stage 3
#: Rows refined either side of the central one (5 rows: the three scored and one more on each
#: side, so that the per-image-row comb fit is over-determined).
REFINE_ROWS_EACH_SIDE = 2
#: Mean-shift iterations and the triangular window's half width (fraction of the spacing).
REFINE_ITERATIONS = 6
REFINE_HALF_WIDTH = 0.15
#: Image rows over which a row's vegetation mass and moment are summed (a vertical box).
REFINE_BAND_ROWS = 9
#: A row centre needs this much vegetation mass (mask pixels in the window, band-averaged).
REFINE_MIN_MASS = 0.5
#: Polynomial degrees in v of the reference row's column u0(v) and of the spacing d(v).
OFFSET_DEGREE = 5
SPACING_DEGREE = 3
#: Stage 3 runs only when at least this many row spacings fit across the image at the bottom
#: row: its per-image-row comb fit needs three or more rows in view (CRDLD's photos show about
#: two at the detection width, and refining them dropped the central row found from 91 % to
#: 62 %, or to 85 % with this guard alone, so CRDLD also turns stage 3 off, see `refine`).
MIN_SPACINGS_ACROSS_FOR_REFINEMENT = 2.5
#: Smallest spacing (px) a refined comb may take.
MIN_REFINED_SPACING_PX = 1.0


@dataclass(frozen=True)
class CurvedRowModel:
    """Rows ``u_k(v) = u0(v) + k d(v)`` of an image (0-based px, pixel centres at integers).

    ``u0`` and ``d`` are polynomials in ``t = (v - v_centre) / v_scale``; row ``k = 0`` is the
    row nearest the image centre column at the bottom image row when fitted.

    Attributes:
        offset_coef: ``(OFFSET_DEGREE + 1,)`` coefficients of ``u0(t)``, lowest degree first.
        spacing_coef: ``(SPACING_DEGREE + 1,)`` coefficients of ``d(t)``.
        v_centre, v_scale: the normalisation of ``v`` (px).
        v_top: topmost image row of the comb track (the model is extrapolated above).
        rows_used: image rows that entered the fit.
    """

    offset_coef: tuple[float, ...]
    spacing_coef: tuple[float, ...]
    v_centre: float
    v_scale: float
    v_top: float
    rows_used: int

    def _t(self, v: ArrayLike) -> FloatArray:
        return (np.asarray(v, dtype=np.float64) - self.v_centre) / self.v_scale

    def offset(self, v: ArrayLike) -> FloatArray:
        """Column ``u0(v)`` (px) of row 0 at image rows ``v`` (any shape)."""
        return Poly.polyval(self._t(v), np.asarray(self.offset_coef))

    def spacing(self, v: ArrayLike) -> FloatArray:
        """Row spacing ``d(v)`` (px) at image rows ``v`` (any shape)."""
        return Poly.polyval(self._t(v), np.asarray(self.spacing_coef))

    def columns(self, v: ArrayLike, k: ArrayLike) -> FloatArray:
        """``(V, K)`` columns of rows ``k`` at image rows ``v``."""
        vv = np.asarray(v, dtype=np.float64).reshape(-1)
        kk = np.asarray(k, dtype=np.float64).reshape(-1)
        return self.offset(vv)[:, None] + kk[None, :] * self.spacing(vv)[:, None]

    def central_index(self, height: int, width: int) -> int:
        """Index ``k`` of the row nearest the image centre column at the bottom image row."""
        bottom = float(height - 1)
        return int(np.rint(((width - 1) / 2 - float(self.offset(bottom))) / float(self.spacing(bottom))))

    def central_rows(self, height: int, width: int, m: int = 3) -> FloatArray:
        """``(height, m)`` columns of the ``m`` rows nearest the image centre at the bottom row,
        left to right (CRDA's detected rows)."""
        k = self.central_index(height, width) + np.arange(m) - (m - 1) // 2
        return self.columns(np.arange(height, dtype=np.float64), k)

    def line(self, k: int, v_from: float | None = None, v_to: float | None = None) -> Line2D:
        """Row ``k`` as a straight :class:`~agrivision.geometry.lines.Line2D` in ``(u, v)`` px:
        the least-squares line through its columns at the image rows ``v_from .. v_to``
        (default: from :attr:`v_top` to the bottom image row, ``v_centre + v_scale``)."""
        top = self.v_top if v_from is None else v_from
        bottom = self.v_centre + self.v_scale if v_to is None else v_to
        v = np.linspace(top, bottom, max(2, int(round(bottom - top)) + 1))
        return fit_line_lstsq(np.column_stack([self.columns(v, [k])[:, 0], v]))

    def scaled(self, factor_u: float, factor_v: float | None = None) -> CurvedRowModel:
        """The same rows in an image resized by ``factor_u`` across and ``factor_v`` down
        (default: the same; pixel centres at integers, so x maps to ``(x + 0.5) f - 0.5``)."""
        fv = factor_u if factor_v is None else factor_v
        offset = np.asarray(self.offset_coef) * factor_u
        offset[0] += 0.5 * factor_u - 0.5
        return CurvedRowModel(offset_coef=tuple(float(x) for x in offset),
                              spacing_coef=tuple(float(x) * factor_u for x in self.spacing_coef),
                              v_centre=(self.v_centre + 0.5) * fv - 0.5, v_scale=self.v_scale * fv,
                              v_top=(self.v_top + 0.5) * fv - 0.5, rows_used=self.rows_used)


def vegetation_mask(rgb: ArrayLike) -> FloatArray:
    """``(H, W)`` 0/1 vegetation of an ``(H, W, 3)`` RGB photo: Excess Green on chromatic
    coordinates (Woebbecke et al. 1995), Otsu threshold. On CRBD's tuning half (full detector)
    this scored CRDA 0.816; a soft score (ExG ramped from its median to twice Otsu's threshold)
    0.811, ExG - ExR (Meyer and Neto 2008) with Otsu 0.795, soft 0.802."""
    return threshold_global(exg(rgb)).astype(np.float64)


def _box_ncc(folded: NDArray[np.floating], box_bins: tuple[int, ...]) -> NDArray[np.floating]:
    """``(..., B)`` best NCC over box widths of a comb centred at each phase bin, for folded
    profiles ``(..., B)`` (mean score per phase bin).

    A box of ``b`` bins starting ``b // 2`` bins before bin ``j`` is centred at phase ``j / B``
    for even ``b`` (``(j + 0.5) / B`` for odd ``b``). NCC of a box of duty ``w = b / B`` with the
    profile: ``w (box mean - mean) / (sqrt(w (1 - w)) std)``."""
    n = folded.shape[-1]
    mean = folded.mean(axis=-1, keepdims=True)
    std = np.sqrt(np.maximum((folded**2).mean(axis=-1, keepdims=True) - mean**2, 1e-12))
    cumulative = np.cumsum(np.concatenate([folded] * 3, axis=-1), axis=-1)
    best = np.full(folded.shape, -np.inf, dtype=folded.dtype)
    for b in box_bins:
        duty = b / n
        start = np.arange(n) - b // 2 + n
        box = (cumulative[..., start + b - 1] - cumulative[..., start - 1]) / b
        best = np.maximum(best, duty * (box - mean) / (np.sqrt(duty * (1 - duty)) * std))
    return best


def _fold(score: FloatArray, periods: FloatArray, n_bins: int, centre: float) -> FloatArray:
    """``(R, S, n_bins)`` mean score per phase bin of each image row of ``score`` ``(R, W)`` at
    periods ``(R, S)`` (or ``(S,)`` for all rows), phase measured from column ``centre``."""
    rows, width = score.shape
    u = np.arange(width, dtype=np.float64) - centre
    if np.ndim(periods) == 1:  # the same periods in every row: one matrix product with one-hot bins
        per1 = np.asarray(periods, dtype=np.float64)
        bins1 = np.floor(((u[:, None] / per1[None, :]) % 1.0) * n_bins).astype(np.int64) % n_bins  # (W, S)
        one_hot = np.zeros((width, per1.size * n_bins))
        one_hot[np.arange(width)[:, None], np.arange(per1.size)[None, :] * n_bins + bins1] = 1.0
        return ((score @ one_hot) / np.maximum(one_hot.sum(axis=0), 1.0)).reshape(rows, per1.size, n_bins)
    per = np.broadcast_to(np.asarray(periods, dtype=np.float64), (rows, np.shape(periods)[-1]))
    n_per = per.shape[1]
    bins = np.floor(((u[None, None, :] / per[:, :, None]) % 1.0) * n_bins).astype(np.int64) % n_bins
    flat = (np.arange(rows * n_per).reshape(rows, n_per, 1) * n_bins + bins).ravel()
    size = rows * n_per * n_bins
    sums = np.bincount(flat, weights=np.broadcast_to(score[:, None, :], bins.shape).ravel(), minlength=size)
    counts = np.bincount(flat, minlength=size)
    return (sums / np.maximum(counts, 1)).reshape(rows, n_per, n_bins)


def _spacing_line(score: FloatArray, usable: NDArray[np.bool_]) -> tuple[float, float, FloatArray]:
    """Stage 1: ``(D, v_h, periods)`` of the spacing line ``d(v) = D (v - v_h)``."""
    h, w = score.shape
    v = np.arange(h, dtype=np.float64)
    log_ratio = np.log(PERIOD_RATIO)
    n_periods = int(np.log(w / MAX_PERIOD_DIVISOR / MIN_PERIOD_PX) / log_ratio) + 1
    periods = MIN_PERIOD_PX * PERIOD_RATIO ** np.arange(n_periods)
    strength = _box_ncc(_fold(score, periods, COARSE_BINS, (w - 1) / 2), COARSE_BOX_BINS).max(axis=2)
    strength = (strength * usable[:, None]).astype(np.float32)  # (H, P)
    rr = np.arange(h)[None, None, :]

    def total(slopes: FloatArray, horizons: FloatArray) -> FloatArray:
        """``(S, Z)`` summed strength along each line (linear interpolation in log period)."""
        # log d = log D + log(v - v_h): separable, so the logarithms are taken on (S,) and (Z, H).
        log_d = (np.log(slopes)[:, None, None]
                 + np.log(np.maximum(v[None, :] - horizons[:, None], 1e-9))[None, :, :])
        x = ((log_d - np.log(periods[0])) / log_ratio).astype(np.float32)
        i0 = np.floor(x).astype(np.int64)
        frac = x - i0
        inside = (i0 >= 0) & (i0 < n_periods - 1)
        i0 = np.clip(i0, 0, n_periods - 2)
        return np.where(inside, (1 - frac) * strength[rr, i0] + frac * strength[rr, i0 + 1], 0.0).sum(axis=2)

    slopes = np.linspace(*SLOPE_RANGE, SLOPE_STEPS)
    horizons = np.linspace(HORIZON_RANGE_HEIGHTS[0] * h, HORIZON_RANGE_HEIGHTS[1] * h, HORIZON_STEPS)
    coarse = total(slopes, horizons)
    i, j = np.unravel_index(int(np.argmax(coarse)), coarse.shape)
    fine_s = slopes[i] + np.linspace(-1, 1, REFINE_STEPS) * (slopes[1] - slopes[0])
    fine_h = horizons[j] + np.linspace(-1, 1, REFINE_STEPS) * (horizons[1] - horizons[0])
    fine = total(fine_s, fine_h)
    i, j = np.unravel_index(int(np.argmax(fine)), fine.shape)
    return float(fine_s[i]), float(fine_h[j]), periods


def _track_comb(score: FloatArray, rows: NDArray[np.int64], d_line: FloatArray
                ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Stage 2: Viterbi comb per image row. ``rows`` ``(R,)`` top to bottom, ``d_line`` ``(R,)``
    the spacing line there. Returns ``(u0, d)``, each ``(R,)``: the column of one row followed
    continuously from the bottom image row up, and the tracked spacing."""
    w = score.shape[1]
    centre = (w - 1) / 2
    scales = np.exp(np.linspace(-SCALE_SPAN, SCALE_SPAN, SCALE_STEPS))
    d = d_line[:, None] * scales[None, :]  # (R, S)
    box = tuple(sorted({2 * max(1, round(b * FINE_BINS / COARSE_BINS / 2)) for b in COARSE_BOX_BINS}))
    ncc = _box_ncc(_fold(score[rows], d, FINE_BINS, centre), box)  # (R, S, B), even boxes: phase j / B
    n = rows.size
    phase_steps = np.arange(-MAX_PHASE_STEP_BINS, MAX_PHASE_STEP_BINS + 1)
    moves = [(ds, dj) for ds in (-1, 0, 1) for dj in phase_steps]
    # Candidate a state (s, j) at row i reaches from (s + ds, j + dj) at row i + 1.
    acc = ncc[-1].astype(np.float64)
    back = np.zeros((n, SCALE_STEPS, FINE_BINS), dtype=np.int16)
    for i in range(n - 2, -1, -1):
        jump_px = np.abs(phase_steps) * d_line[i] / FINE_BINS
        candidates = np.empty((len(moves), SCALE_STEPS, FINE_BINS))
        # acc padded by one -inf scale either side (no wrap-around) and J bins of phase (wraps).
        padded = np.pad(np.pad(acc, ((0, 0), (MAX_PHASE_STEP_BINS,) * 2), mode="wrap"),
                        ((1, 1), (0, 0)), constant_values=-np.inf)
        for m, (ds, dj) in enumerate(moves):
            shifted = padded[1 + ds: 1 + ds + SCALE_STEPS,
                             MAX_PHASE_STEP_BINS + dj: MAX_PHASE_STEP_BINS + dj + FINE_BINS]
            penalty = SCALE_STEP_PENALTY * abs(ds) + JUMP_PENALTY_PER_PX * jump_px[dj + MAX_PHASE_STEP_BINS]
            candidates[m] = shifted - penalty
        best = np.argmax(candidates, axis=0)
        back[i] = best
        acc = ncc[i] + np.take_along_axis(candidates, best[None], axis=0)[0]
    s, j = np.unravel_index(int(np.argmax(acc)), acc.shape)
    scale_idx = np.empty(n, dtype=np.int64)
    phase_bin = np.empty(n, dtype=np.int64)
    unwrapped = np.empty(n)
    scale_idx[0], phase_bin[0], unwrapped[0] = s, j, j
    for i in range(1, n):
        ds, dj = moves[back[i - 1][scale_idx[i - 1], phase_bin[i - 1]]]
        scale_idx[i] = scale_idx[i - 1] + ds
        phase_bin[i] = (phase_bin[i - 1] + dj) % FINE_BINS
        unwrapped[i] = unwrapped[i - 1] + dj
    spacing = d[np.arange(n), scale_idx]
    strength = ncc[np.arange(n), scale_idx, phase_bin]
    return centre + unwrapped / FINE_BINS * spacing, spacing, strength


def _refine_comb(score: FloatArray, t: FloatArray, u0: FloatArray, d: FloatArray
                 ) -> tuple[FloatArray, FloatArray, int] | None:
    """Stage 3: mean-shift row centres, a uniform comb per image row, polynomial smoothing.

    Args:
        score: ``(H, W)`` vegetation score.
        t: ``(H,)`` normalised image row of every image row (the model's ``t``).
        u0, d: ``(H,)`` the comb of stage 2 on every image row.

    Returns:
        ``(offset_coef, spacing_coef, rows_used)`` of the refined comb, or None when fewer than
        :data:`MIN_ROWS` image rows hold enough vegetation.
    """
    w = score.shape[1]
    k = np.arange(-REFINE_ROWS_EACH_SIDE, REFINE_ROWS_EACH_SIDE + 1, dtype=np.float64)
    u = np.arange(w, dtype=np.float64)
    cols = u0[:, None] + k[None, :] * d[:, None]  # (H, K)
    result = None
    for _ in range(REFINE_ITERATIONS):
        window = np.maximum(0.0, 1 - np.abs(u[None, None, :] - cols[:, :, None])
                            / (REFINE_HALF_WIDTH * d[:, None, None]))  # (H, K, W)
        weighted = window * score[:, None, :]
        mass = cv2.blur(weighted.sum(axis=2), (1, REFINE_BAND_ROWS), borderType=cv2.BORDER_REPLICATE)
        moment = cv2.blur((weighted * u).sum(axis=2), (1, REFINE_BAND_ROWS), borderType=cv2.BORDER_REPLICATE)
        centres = moment / np.maximum(mass, 1e-9)
        wt = np.where((mass > REFINE_MIN_MASS) & (cols > 0) & (cols < w - 1), mass, 0.0)
        # Weighted least squares of centres = u0 + k d in each image row.
        sw, sk, skk = wt.sum(1), (wt * k).sum(1), (wt * k**2).sum(1)
        su, sku = (wt * centres).sum(1), (wt * k * centres).sum(1)
        det = sw * skk - sk**2
        good = ((wt > 0).sum(1) >= 2) & (det > 1e-6 * np.maximum(sw, 1e-9) ** 2)
        if good.sum() < MIN_ROWS:
            break
        c_row = (skk * su - sk * sku)[good] / det[good]
        d_row = (sw * sku - sk * su)[good] / det[good]
        offset_coef = Poly.polyfit(t[good], c_row, OFFSET_DEGREE, w=np.sqrt(sw[good]))
        spacing_coef = Poly.polyfit(t[good], d_row, SPACING_DEGREE, w=np.sqrt(sw[good]))
        result = offset_coef, spacing_coef, int(good.sum())
        u0 = Poly.polyval(t, offset_coef)
        d = np.maximum(Poly.polyval(t, spacing_coef), MIN_REFINED_SPACING_PX)
        cols = u0[:, None] + k[None, :] * d[:, None]
    return result


def fit_curved_rows(score: ArrayLike, refine: bool = True) -> CurvedRowModel | None:
    """Fit :class:`CurvedRowModel` to an ``(H, W)`` vegetation score in [0, 1]; None if no comb.

    ``refine=False`` skips stage 3 (the comb is then the smoothed Viterbi track).

    Raises:
        DataFormatError: not a finite 2-D array.
    """
    s = np.asarray(score, dtype=np.float64)
    if s.ndim != 2 or not np.all(np.isfinite(s)):
        raise DataFormatError(f"vegetation score: expected a finite (H, W) array, got shape {s.shape}")
    h, w = s.shape
    usable = s.mean(axis=1) > MIN_ROW_VEGETATION
    if usable.sum() < MIN_ROWS:
        return None
    slope, v_h, periods = _spacing_line(s, usable)
    v = np.arange(h, dtype=np.float64)
    d_line = slope * (v - v_h)
    ok = usable & (d_line >= periods[0]) & (d_line <= periods[-1])
    if ok.sum() < MIN_ROWS:
        return None
    rows = np.nonzero(ok)[0]
    u_track, d_track, strength = _track_comb(s, rows, d_line[rows])
    # Row 0: the tracked row moved to the one nearest the image centre at the bottom.
    u_track = u_track + np.rint(((w - 1) / 2 - u_track[-1]) / d_track[-1]) * d_track
    v_centre, v_scale = (h - 1) / 2, max((h - 1) / 2, 1.0)
    t = (v - v_centre) / v_scale
    weight = np.maximum(strength, 0.0) + TRACK_MIN_WEIGHT
    offset_coef = Poly.polyfit(t[rows], u_track, TRACK_OFFSET_DEGREE, w=weight)
    spacing_coef = Poly.polyfit(t[rows], d_track, TRACK_SPACING_DEGREE, w=weight)
    rows_used = rows.size
    refined = None
    if refine and w >= MIN_SPACINGS_ACROSS_FOR_REFINEMENT * d_track[-1]:
        refined = _refine_comb(s, t, Poly.polyval(t, offset_coef),
                               np.maximum(Poly.polyval(t, spacing_coef), MIN_REFINED_SPACING_PX))
    if refined is not None:
        offset_coef, spacing_coef, rows_used = refined
    return CurvedRowModel(offset_coef=tuple(float(x) for x in offset_coef),
                          spacing_coef=tuple(float(x) for x in spacing_coef),
                          v_centre=v_centre, v_scale=v_scale, v_top=float(rows[0]), rows_used=int(rows_used))


def fit_curved_rows_rgb(rgb: ArrayLike, max_width_px: int | None = None,
                        refine: bool = True) -> CurvedRowModel | None:
    """Rows of an ``(H, W, 3)`` uint8 RGB photo: :func:`vegetation_mask`, :func:`fit_curved_rows`.

    Args:
        rgb: the photo.
        max_width_px: images wider than this are shrunk (area averaging) before the fit and the
            model is scaled back; the candidate periods suit images of CRBD's 320 px width.
        refine: run stage 3 (see :func:`fit_curved_rows`).
    """
    image, factors = shrink_to_width(rgb, max_width_px)
    model = fit_curved_rows(vegetation_mask(image), refine=refine)
    return model if model is None or factors is None else model.scaled(*factors)


__all__ = ["CurvedRowModel", "fit_curved_rows", "fit_curved_rows_rgb", "vegetation_mask"]
