"""Crop rows in the image of an uncalibrated forward-looking camera (for CRBD and the like).

Halmetschlager et al.'s stages need the ground plane (depth or a calibrated mount). Benchmark photos such as
CRBD come without either, so this detector works in the image under one assumption: the rows
are parallel lines on a flat field, so in the image they meet at a vanishing point
``(u_vp, v_h)`` and, in image row ``v``, lie at ``u = u_vp + (v - v_h) (s0 + k D)`` — a comb
with spacing ``d(v) = D (v - v_h)`` that shrinks linearly towards the horizon.

1. vegetation score per pixel (Excess Green, robustly normalised; any index can be passed);
2. the Fourier amplitude of every image row's vegetation profile at every candidate period
   (a periodic row pattern concentrates its energy at its period);
3. the spacing line ``d(v) = D (v - v_h)`` that collects the most amplitude over all image
   rows, by a grid search over ``D`` and ``v_h`` (global, so a harmonic in a few rows cannot
   pull it; a per-row maximum with a line fit scored CRDA 0.48 on CRBD, this 0.68);
4. each row's comb phase at its period, and the vanishing point column and the comb phase by
   a grid search that best explains every row's phase.

Rows that bend, and a spacing search that does not prefer harmonics, are in
:mod:`.curved_rows` (what the CRBD and CRDLD experiments now use).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.croplines.vegetation import exg, threshold_global
from agrivision.errors import DataFormatError
from agrivision.geometry.lines import Line2D

FloatArray = NDArray[np.float64]

#: Candidate row periods in the image (px).
MIN_PERIOD_PX, MAX_PERIOD_PX = 10.0, 200.0
PERIOD_STEP_PX = 1.0
#: Rows whose vegetation profile is weaker than this (mean score) carry no comb.
MIN_ROW_VEGETATION = 0.02
#: Vanishing-point column search: this many image widths either side, in 1 px steps.
VP_SEARCH_WIDTHS = 1.5


@dataclass(frozen=True)
class ImageRowModel:
    """Rows ``u = u_vp + (v - v_h) (s0 + k D)`` of an image (0-based px, centres at integers).

    Attributes:
        u_vp, v_h: vanishing point column and row (px; v_h above the image is < 0).
        slope_spacing: ``D`` (px of spacing per px of image row below the horizon).
        phase: ``s0 / D`` in [0, 1): the comb's phase at the vanishing point.
        rows_used: image rows whose comb entered the fit.
    """

    u_vp: float
    v_h: float
    slope_spacing: float
    phase: float
    rows_used: int

    def spacing(self, v: ArrayLike) -> FloatArray:
        """Row spacing ``d(v)`` (px) at image rows ``v``."""
        return self.slope_spacing * (np.asarray(v, dtype=np.float64) - self.v_h)

    def columns(self, v: ArrayLike, k: ArrayLike) -> FloatArray:
        """``(V, K)`` columns of rows ``k`` at image rows ``v``."""
        vv = np.asarray(v, dtype=np.float64)[:, None]
        kk = np.asarray(k, dtype=np.float64)[None, :]
        return self.u_vp + (vv - self.v_h) * self.slope_spacing * (self.phase + kk)

    def central_index(self, height: int, width: int) -> int:
        """Index ``k`` of the row nearest the image centre column at the bottom image row (the
        row a robot straddling it follows)."""
        centre = (width - 1) / 2
        return int(np.rint((centre - self.u_vp) / self.spacing(float(height - 1)) - self.phase))

    def central_rows(self, height: int, width: int, m: int = 3) -> FloatArray:
        """``(height, m)`` columns of the ``m`` rows nearest the image centre at the bottom row,
        left to right (CRDA's detected rows)."""
        k = self.central_index(height, width) + np.arange(m) - (m - 1) // 2
        return self.columns(np.arange(height, dtype=np.float64), k)

    def line(self, k: int) -> Line2D:
        """Row ``k`` as a :class:`~agrivision.geometry.lines.Line2D` in ``(u, v)`` pixels: it
        passes through the vanishing point ``(u_vp, v_h)`` with ``du/dv = D (phase + k)``."""
        return Line2D.from_point_direction((self.u_vp, self.v_h),
                                           (self.slope_spacing * (self.phase + k), 1.0))

    def scaled(self, factor_u: float, factor_v: float | None = None) -> ImageRowModel:
        """The same rows in an image resized by ``factor_u`` across and ``factor_v`` down
        (default: the same; pixel centres at integers, so x maps to ``(x + 0.5) f - 0.5``)."""
        fv = factor_u if factor_v is None else factor_v
        # d scales with the width, the distance to the horizon with the height: D by fu / fv.
        return ImageRowModel(u_vp=(self.u_vp + 0.5) * factor_u - 0.5, v_h=(self.v_h + 0.5) * fv - 0.5,
                             slope_spacing=self.slope_spacing * factor_u / fv, phase=self.phase,
                             rows_used=self.rows_used)


#: Global search of d(v) = D (v - v_h): spacing slopes D and horizon rows (in image heights).
SLOPE_RANGE, SLOPE_STEPS = (0.05, 1.5), 120
HORIZON_RANGE_ROWS, HORIZON_STEPS = (-3.0, 0.3), 120


def _amplitudes(score: FloatArray, periods: FloatArray) -> FloatArray:
    """``(H, P)`` normalised Fourier amplitude of each image row at each candidate period."""
    u = np.arange(score.shape[1], dtype=np.float64)
    coeff = score @ np.exp(-2j * np.pi * u[:, None] / periods[None, :])
    return np.abs(coeff) / np.maximum(score.sum(axis=1, keepdims=True), 1e-9)


def _phase_at(score: FloatArray, period: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per image row: comb phase (fraction of ``period``) and amplitude at the given period."""
    u = np.arange(score.shape[1], dtype=np.float64)
    coeff = (score * np.exp(-2j * np.pi * u[None, :] / period[:, None])).sum(axis=1)
    amplitude = np.abs(coeff) / np.maximum(score.sum(axis=1), 1e-9)
    return (-np.angle(coeff) / (2 * np.pi)) % 1.0, amplitude


def fit_image_rows(score: ArrayLike) -> ImageRowModel | None:
    """Fit :class:`ImageRowModel` to an ``(H, W)`` vegetation score in [0, 1]; None if no comb."""
    s = np.asarray(score, dtype=np.float64)
    if s.ndim != 2 or not np.all(np.isfinite(s)):
        raise DataFormatError(f"vegetation score: expected a finite (H, W) array, got shape {s.shape}")
    h, w = s.shape
    periods = np.arange(MIN_PERIOD_PX, min(MAX_PERIOD_PX, w / 1.5), PERIOD_STEP_PX)
    v = np.arange(h, dtype=np.float64)
    usable = s.mean(axis=1) > MIN_ROW_VEGETATION
    if usable.sum() < 10:
        return None
    # d(v) = D (v - v_h): the line through the per-row spectra that collects the most Fourier
    # amplitude over all image rows (a global search, so one row's harmonic cannot pull it).
    slopes = np.linspace(SLOPE_RANGE[0], SLOPE_RANGE[1], SLOPE_STEPS)
    horizons = np.linspace(HORIZON_RANGE_ROWS[0] * h, HORIZON_RANGE_ROWS[1] * h, HORIZON_STEPS)
    d_grid = slopes[:, None, None] * (v[None, None, :] - horizons[None, :, None])  # (S, Hz, H)
    index = np.rint((d_grid - periods[0]) / PERIOD_STEP_PX).astype(int)
    inside = (index >= 0) & (index < periods.size) & usable[None, None, :]
    spectra = _amplitudes(s, periods)
    score = np.where(inside, spectra[np.arange(h)[None, None, :], np.clip(index, 0, periods.size - 1)], 0.0)
    best_s, best_h = np.unravel_index(int(np.argmax(score.sum(axis=2))), score.shape[:2])
    d_slope, v_h = float(slopes[best_s]), float(horizons[best_h])
    # Phase relative to the vanishing point: row at u => (u - u_vp) / d(v) = phase0 + k, using
    # the image rows whose model spacing lies within the candidate periods.
    d_model = d_slope * (v - v_h)
    ok = usable & (d_model >= periods[0]) & (d_model <= periods[-1])
    if ok.sum() < 10:
        return None
    phase, strength = _phase_at(s, np.where(ok, d_model, periods[0]))
    u_candidates = np.arange(-VP_SEARCH_WIDTHS * w, (1 + VP_SEARCH_WIDTHS) * w, 1.0)
    # Measured rows at u = phase * period (mod period); predicted phase of candidate u_vp:
    # (phase * d_v - u_vp) / d_v (mod 1) must equal the constant phase0 for every image row.
    rel = (phase[ok][None, :] * d_model[ok][None, :] - u_candidates[:, None]) / d_model[ok][None, :]
    angle = np.exp(2j * np.pi * rel) * strength[ok][None, :]
    resultant = np.abs(angle.sum(axis=1))
    best = int(np.argmax(resultant))
    phase0 = (np.angle(angle[best].sum()) / (2 * np.pi)) % 1.0
    return ImageRowModel(u_vp=float(u_candidates[best]), v_h=float(v_h), slope_spacing=float(d_slope),
                         phase=float(phase0), rows_used=int(ok.sum()))


def fit_image_rows_rgb(rgb: ArrayLike, max_width_px: int | None = None) -> ImageRowModel | None:
    """Rows of an ``(H, W, 3)`` uint8 RGB photo: Excess Green, Otsu threshold, :func:`fit_image_rows`.

    Args:
        rgb: the photo.
        max_width_px: images wider than this are shrunk (area averaging) before the fit and the
            model is scaled back; the candidate periods (``MIN_PERIOD_PX`` .. ``MAX_PERIOD_PX``)
            suit images of CRBD's 320 px width.
    """
    image, factors = shrink_to_width(rgb, max_width_px)
    model = fit_image_rows(threshold_global(exg(image)).astype(np.float64))
    return model if model is None or factors is None else model.scaled(*factors)


def shrink_to_width(rgb: ArrayLike, max_width_px: int | None
                    ) -> tuple[NDArray[np.uint8], tuple[float, float] | None]:
    """An ``(H, W, 3)`` photo shrunk (area averaging) to at most ``max_width_px`` wide, and the
    ``(factor_u, factor_v)`` that scale a model fitted to it back (None when not shrunk)."""
    image = np.asarray(rgb)
    if image.ndim != 3 or image.shape[2] != 3:
        raise DataFormatError(f"rgb: expected an (H, W, 3) image, got shape {image.shape}")
    h, w = image.shape[:2]
    if max_width_px is None or w <= max_width_px:
        return image, None
    small = cv2.resize(image, (max_width_px, max(1, round(h * max_width_px / w))), interpolation=cv2.INTER_AREA)
    return small, (w / small.shape[1], h / small.shape[0])


__all__ = ["ImageRowModel", "fit_image_rows", "fit_image_rows_rgb", "shrink_to_width"]
