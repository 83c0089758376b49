"""Cascaded particle filter for crop-row patterns (Halmetschlager et al. Sec. 2.3, eqs. (1)-(3)).

Model: parallel rows ``x cos(theta) + y sin(theta) = r + k d`` (k integer) in the ground frame
(REP 103: x forward, y left, metres; normal form of :class:`~agrivision.geometry.lines.Line2D`,
theta in ``[0, pi)``; rows are assumed within 45 deg of the x axis, theta in
``[pi/4, 3 pi/4]``, and lines are sampled once per grid row). Two cascaded filters:

* **Filter 1** over ``(r, theta)``. Importance weight, eq. (1): ``w1 = c_p / (c_p + c_s)``, the
  plant and soil cell counts along the hypothesised pattern on the binary ground grid. The
  pattern is ``r + k d_hat`` for every ``k`` whose line crosses the grid, with ``d_hat`` the
  estimate of filter 2 once that is *locked* (its spread ``d_std <= spacing_lock_ratio *
  d_hat``); until then (first frames, after a reset) the pattern is the single line ``r``.
  Cells are counted in a strip ``line_width_m`` wide (along y) around each line: a line of
  single cells has the same ratio anywhere inside a wide row, a strip gives the ratio a slope
  towards the row centre. Only cells that were *seen* count as soil (cells outside the camera
  footprint count as neither); plant cells always count. A hypothesis with fewer counted cells
  than ``min_counted_fraction`` of one full-length strip gets ``w1 = 0`` (a line that only
  grazes the seen area would score 1 on a few weed cells).
* **Filter 2** over ``d``. Importance weight, eq. (2): ``w2 = c_p`` along the lines
  ``r_c + k d`` of each hypothesis ``d``, around a *reference row* ``(r_c, theta_ref)``: filter
  1's estimate (or its best particle while the estimate scores below ``reference_fraction``
  of it), moved by whole ``d_hat`` to the line nearest the grid centre whose own single-line w1
  is within ``reference_fraction`` of the best such line (with a harmonic ``d_hat`` every other
  step lands between rows). The window is finite on purpose. On a window covering the grid,
  ``c_p`` is the same for ``d`` and every ``d / n`` (they all contain the true lines, and soil
  lines cost nothing); on a window of ``K`` lines each side, ``d`` beats ``d / 2`` when more
  than ``K / 2`` rows fit into the grid, and beats ``2 d`` when ``K`` is larger than the number
  of ``2 d`` lines that fit. No single ``K`` works for all spacings, and ``K`` taken from
  ``d_hat`` leaves the harmonics as neutral (tied) states, so ``w2`` is the sum of ``c_p`` over
  two windows, ``K0 - 2`` and ``K0 + 1`` lines each side, ``K0`` = the lines of ``d_hat`` that
  fit between the reference row and the nearer grid edge (``spacing_half_lines`` before
  ``d_hat`` exists): the inner window makes ``d`` beat ``d / 2`` even when ``d_hat = d / 2``,
  the outer one makes ``d`` beat ``2 d`` even when ``d_hat = 2 d``. The constraint of the
  paper, ``d > eps_max``, keeps ``d`` from collapsing all lines onto the best row (the
  degenerate maximum of ``c_p``); hypotheses are reflected into ``(eps_max, d_max]`` and get
  ``w2 = 0`` at or below ``eps_max``.

Each update: prediction (odometry through eq. (3), then Gaussian noise) -> weights -> estimate
-> low-variance (systematic) resampling -> deprivation guard.

Prediction, eq. (3). ``odometry = (dx, dy, dyaw)`` is the pose of the robot at this update in
the robot frame of the previous update (x forward, y left, yaw counter-clockwise; the
transform ``T_prev_curr``). A static line ``(r, theta)`` of the previous frame is, in the new
frame::

    theta' = theta - dyaw
    r'     = r - dx cos(theta) - dy sin(theta)

(a point ``p`` of the old frame is ``R(dyaw)^T (p - t)`` in the new one; substituting into
``p . n = r`` gives the normal ``R(dyaw)^T n`` and offset ``r - t . n``). This is the paper's
eq. (3) with the previous robot frame as its world frame (the paper's ``r_w sin(theta_w)``
term reads as a typesetting slip for ``r_w``: only ``r_w`` makes it a rigid motion).
``theta'`` is wrapped into ``[0, pi)`` with ``r' -> -r'`` (:func:`predict_lines`). Every
``r + k d`` line of a pattern moves to ``r' + k d``, so the pattern and ``d`` are invariant.
The Gaussian noise then turns each line by ``N(0, theta_noise)`` about its point nearest the
grid centre and shifts it by ``N(0, r_noise)`` (turning about the origin, 2 m behind the
plants, would also move the line sideways where it is measured); ``d`` gets ``N(0, d_noise)``.

Estimates. Once ``d`` is locked, ``r`` and ``r + k d_hat`` are the same pattern, so filter 1's
particles are moved by whole periods to lie within ``d_hat / 2`` of the best particle and the
estimate is the w1-weighted mean and spread of all of them. Before that, the cloud has one mode
per row and the estimate uses the particles within ``mode_gate_r_m`` of the best one. Filter
2's estimate is the w2-weighted mean of the particles within ``mode_gate_d_fraction * d`` of
its best particle (harmonics form other modes).

Deprivation guard. (a) A frame with no evidence (every w1 zero: no plant cell on any
hypothesis, e.g. an image without vegetation) skips weighting and resampling: the particles
keep their predicted state and the estimate is the previous one moved by the odometry
(``coasted=True``); nothing is re-seeded, because re-seeding without evidence would throw the
track away. (b) Otherwise, after resampling, a fraction ``reseed_fraction`` of each filter's
particles is drawn again, raised to ``reseed_fraction_low_ess`` when the effective sample size
``1 / sum(w_n^2)`` (normalised weights) falls below ``low_ess_ratio`` times the particle count
(most particles explain the data much worse than a few: the track is being lost). Filter 1
draws them from the initial uniform ranges; filter 2 draws half of them around the harmonics
``HARMONIC_FACTORS * d_hat`` and half uniformly: a harmonic is the one wrong state that uniform
draws rarely leave, because the correct ``d`` must be hit to a few millimetres.

Guidance (conventions of :mod:`agrivision.rowfollow.guidance`): the nearest row is the pattern line
with the smallest ``|r|``; heading deviation ``pi/2 - theta`` (> 0 when the robot is rotated
counter-clockwise from the row direction) and lateral offset ``-r`` (> 0 when the robot is left
of the row line).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.config import ParticleFilterConfig
from agrivision.errors import GeometryError
from agrivision.geometry.grid import GroundGrid
from agrivision.geometry.lines import heading_offset_from_line

FloatArray = NDArray[np.float64]

_PLANT_SHIFT = 20  # cell code: plant cells add 2^20, soil cells 1 (one sum gives both counts;
_PLANT_CODE = 1 << _PLANT_SHIFT  # the soil count of a hypothesis stays far below 2^20 for
_SOIL_CODE = 1  # max_pattern_lines x grid rows x strip width <= ~10^5 cells)
_COUNT_MASK = _PLANT_CODE - 1
_FAR = -1.0e9  # column coordinate of unused pattern lines: clipped into the padding column
HARMONIC_FACTORS = (1 / 3, 1 / 2, 2.0, 3.0)
"""Multiples of d_hat that part of filter 2's re-seeded particles are drawn around."""
_PAD = 1  # padding columns on each side of the grid (always code 0)
_THETA_MIN, _THETA_MAX = math.pi / 4, 3 * math.pi / 4  # rows within 45 deg of the x axis


@dataclass(frozen=True)
class PatternEstimate:
    """Per-frame output of :class:`CascadedParticleFilter`.

    Attributes:
        r: offset (m) of the pattern line nearest to the ground-frame origin (smallest ``|r|``;
            ``r`` in ``[-d/2, d/2)`` once d is known).
        theta: orientation (rad, ``[0, pi)``), ``x cos(theta) + y sin(theta) = r + k d``.
        d: row spacing (m), > eps_max; NaN before filter 2 has seen plants.
        r_std, theta_std, d_std: weighted standard deviations of the particles behind the
            estimate (m, rad, m).
        heading_deviation_rad: ``pi/2 - theta``, > 0 when the robot is rotated counter-clockwise
            from the row direction.
        lateral_offset_m: ``-r``, > 0 when the robot is left of the nearest row line.
        support: the best filter-1 weight ``c_p / (c_p + c_s)`` of this frame (0 when coasting).
        coasted: True when the frame had no evidence and the estimate is the prediction only.
    """

    r: float
    theta: float
    d: float
    r_std: float
    theta_std: float
    d_std: float
    heading_deviation_rad: float
    lateral_offset_m: float
    support: float = 0.0
    coasted: bool = False

    @property
    def valid(self) -> bool:
        """True when r and theta are known (d may still be NaN)."""
        return math.isfinite(self.r) and math.isfinite(self.theta)


def predict_lines(
    r: ArrayLike, theta: ArrayLike, dx: float, dy: float, dyaw: float
) -> tuple[FloatArray, FloatArray]:
    """Static lines seen from the moved robot, eq. (3) (sign conventions: module docstring).

    Args:
        r, theta: ``(...)`` lines in the previous robot frame (m, rad).
        dx, dy, dyaw: pose of the robot now in its previous frame (m, m, rad; x forward, y left,
            yaw counter-clockwise).

    Returns:
        ``(r', theta')`` in the current robot frame, theta' in ``[0, pi)``.
    """
    r = np.asarray(r, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    r_new = r - dx * np.cos(theta) - dy * np.sin(theta)
    return wrap_lines(r_new, theta - dyaw)


def wrap_lines(r: ArrayLike, theta: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Normal form with theta in ``[0, pi)``: ``(r, theta + pi)`` is the line ``(-r, theta)``."""
    r = np.asarray(r, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    turns = np.floor(theta / math.pi)
    sign = np.where(turns % 2 == 0, 1.0, -1.0)
    return r * sign, theta - turns * math.pi


def guidance_from_pattern(
    r: ArrayLike, theta: ArrayLike, d: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Nearest row and guidance of a pattern.

    Args:
        r, theta, d: ``(...)`` pattern (m, rad, m); d NaN = a single line.

    Returns:
        ``(r_nearest, heading_deviation_rad, lateral_offset_m)``: ``r_nearest = r - round(r / d) d``
        (r itself when d is NaN), ``pi/2 - theta`` and ``-r_nearest`` (signs: module docstring).
    """
    r = np.asarray(r, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        nearest = np.where(np.isfinite(d), r - np.floor(r / d + 0.5) * d, r)
    heading, offset = heading_offset_from_line(nearest, theta)
    return nearest, heading, offset


class CascadedParticleFilter:
    """Halmetschlager et al.'s cascaded particle filter: ``(r, theta)`` then ``d`` (module docstring).

    Args:
        config: parameters (defaults: :class:`ParticleFilterConfig`).
        grid: geometry of the binary ground grids passed to :meth:`update`.

    Attributes:
        line_particles: ``(P1, 2)`` filter-1 particles ``(r, theta)`` (m, rad).
        spacing_particles: ``(P2,)`` filter-2 particles ``d`` (m), all > eps_max.
    """

    def __init__(self, config: ParticleFilterConfig | None, grid: GroundGrid) -> None:
        self.config = config or ParticleFilterConfig()
        self.grid = grid
        rows, cols = self.grid.shape
        self._rows_sampled = np.arange(0, rows, self.config.row_stride)
        self._x_sampled = self.grid.x_max - (self._rows_sampled + 0.5) * self.grid.cell_m
        self._row_offsets = self._rows_sampled * (cols + 2 * _PAD)
        self._strip_half_cells = int(round(self.config.line_width_m / (2 * self.grid.cell_m)))
        full_line_cells = len(self._rows_sampled) * (2 * self._strip_half_cells + 1)
        self._min_counted = max(1, int(math.ceil(self.config.min_counted_fraction * full_line_cells)))
        self._grid_centre = np.array([(self.grid.x_min + self.grid.x_max) / 2,
                                      (self.grid.y_min + self.grid.y_max) / 2])
        self._corners = np.array([[self.grid.x_min, self.grid.y_min], [self.grid.x_min, self.grid.y_max],
                                  [self.grid.x_max, self.grid.y_min], [self.grid.x_max, self.grid.y_max]])
        self.reset()

    def reset(self) -> None:
        """Forget everything: particles drawn again from the initial ranges, same seed."""
        cfg = self.config
        self._rng = np.random.default_rng(cfg.seed)
        self._line_ess = 0.0  # filter 1's effective sample size ratio at the last weighting
        self._prior_std = (cfg.spacing_prior_std_fraction * cfg.spacing_prior_m
                           if cfg.spacing_prior_m is not None else math.inf)
        self.line_particles = self._draw_lines(cfg.particles_line)
        self.spacing_particles = self._draw_spacings(cfg.particles_spacing)
        self._r_hat = math.nan  # filter-1 estimate (any pattern representative)
        self._theta_hat = math.nan
        self._d_hat = math.nan
        self._stds = (math.nan, math.nan, math.nan)

    # -- public -----------------------------------------------------------------------------

    def update(
        self,
        binary_grid: ArrayLike,
        seen_mask: ArrayLike | None = None,
        odometry: ArrayLike | None = None,
        proposal: tuple[float, float, float] | None = None,
    ) -> PatternEstimate:
        """One filter step on a binary ground grid.

        Args:
            binary_grid: ``(rows, cols)`` plant mask on :attr:`grid` (bool or 0 / non-zero).
            seen_mask: ``(rows, cols)`` cells the camera saw (None: all); unseen non-plant cells
                count as neither plant nor soil.
            odometry: ``(dx, dy, dyaw)`` pose of the robot now in its frame at the previous
                update (m, m, rad); None = no motion.
            proposal: ``(r, theta, d)`` of a line bundle found in this frame by another method
                (RANSAC): after the prediction, ``proposal_fraction`` of each filter's particles
                are drawn around it (a NaN ``d`` proposes the line only). The weights then decide,
                as for any particle; a wrong proposal costs those particles for one frame.

        Returns:
            The estimate of this frame (NaN fields before any plant was seen).
        """
        code = self._code_grid(binary_grid, seen_mask)
        first = not math.isfinite(self._r_hat)
        estimate = self._step(code, odometry, proposal)
        # The first frame with plants, and any frame while the pattern is not locked, is weighed
        # again without motion and without drawing around the proposal again (the frame's own
        # evidence decides between the proposed and the other particles): a robot entering a field
        # gets a converged filter within a few frames.
        for _ in range(self.config.unlocked_extra_updates):
            if estimate.coasted or (self.spacing_locked and not first):
                break
            estimate = self._step(code, None, None)
        return estimate

    def _step(self, code: NDArray[np.int64], odometry: ArrayLike | None,
              proposal: tuple[float, float, float] | None) -> PatternEstimate:
        """Prediction, proposal, weights, estimates and resampling of both filters on one grid."""
        self._predict(odometry)
        if proposal is not None and self.wants_proposal:
            self._propose(code, *proposal)

        # Filter 1: (r, theta), eq. (1), along the pattern with the current d_hat.
        r, theta = self.line_particles[:, 0], self.line_particles[:, 1]
        w1 = self._line_weights(code, r, theta)
        if not np.any(w1 > 0):
            return self._coast()
        self._estimate_lines(w1)
        best = int(np.argmax(w1))
        support = float(w1[best])
        r_best, theta_best = (float(v) for v in self.line_particles[best])
        self.line_particles = self.line_particles[_low_variance_indices(w1, self._rng)]
        self._line_ess = _ess_ratio(w1)
        self._reseed_lines(self._line_ess)

        # Filter 2: d, eq. (2), along r_ref + k d, k = -K .. K: the reference line is filter 1's
        # estimate, or its best particle while the estimate scores clearly worse (an unsettled
        # mean can lie beside every row and would teach filter 2 a wrong d).
        r_ref, theta_ref = self._reference_line(code, r_best, theta_best, support)
        w2 = self._spacing_weights(code, r_ref, theta_ref)
        if np.any(w2 > 0):
            self._estimate_spacing(w2)
            self.spacing_particles = self.spacing_particles[_low_variance_indices(w2, self._rng)]
            self._reseed_spacings(_ess_ratio(w2))
        return self._output(support, coasted=False)

    # -- prediction -------------------------------------------------------------------------

    def _predict(self, odometry: ArrayLike | None) -> None:
        cfg = self.config
        r, theta = self.line_particles[:, 0], self.line_particles[:, 1]
        if odometry is not None:
            dx, dy, dyaw = _odometry(odometry)
            r, theta = predict_lines(r, theta, dx, dy, dyaw)
            if math.isfinite(self._r_hat):
                r_hat, theta_hat = predict_lines(self._r_hat, self._theta_hat, dx, dy, dyaw)
                self._r_hat, self._theta_hat = float(r_hat), float(theta_hat)
        n = len(r)
        # Gaussian noise on the line's orientation about its point nearest the grid centre and
        # on its offset: turning a line about the origin (2 m behind the grid centre) would
        # also shift it sideways where the plants are.
        c = self._grid_centre
        normal = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        foot = c[None, :] - (normal @ c - r)[:, None] * normal  # (P, 2) on the line, nearest c
        theta = theta + self._rng.normal(0.0, math.radians(cfg.theta_noise_deg), n)
        r = foot[:, 0] * np.cos(theta) + foot[:, 1] * np.sin(theta) + self._rng.normal(0.0, cfg.r_noise_m, n)
        r, theta = wrap_lines(r, theta)
        theta = _reflect(theta, _THETA_MIN, _THETA_MAX)  # lines are sampled once per grid row
        self.line_particles = np.stack([r, theta], axis=1)
        d = self.spacing_particles + self._rng.normal(0.0, cfg.d_noise_m, len(self.spacing_particles))
        self.spacing_particles = _reflect(d, cfg.eps_max_m, cfg.d_max_m)

    # -- weights ----------------------------------------------------------------------------

    def _code_grid(self, binary_grid: ArrayLike, seen_mask: ArrayLike | None) -> NDArray[np.int64]:
        b = np.asarray(binary_grid)
        if b.shape != self.grid.shape:
            raise GeometryError(
                f"binary_grid: expected shape {self.grid.shape} of the ground grid, got {b.shape}")
        plant = b.astype(bool)
        if seen_mask is None:
            seen = np.ones_like(plant)
        else:
            seen = np.asarray(seen_mask)
            if seen.shape != self.grid.shape:
                raise GeometryError(f"seen_mask: expected shape {self.grid.shape}, got {seen.shape}")
            seen = seen.astype(bool)
        code = np.where(plant, _PLANT_CODE, np.where(seen, _SOIL_CODE, 0)).astype(np.int64)
        # The counted line is a strip of 2h + 1 cells along y: a box sum along the columns.
        h = self._strip_half_cells
        if h:
            summed = np.cumsum(np.pad(code, ((0, 0), (h + 1, h))), axis=1)
            code = summed[:, 2 * h + 1:] - summed[:, : -(2 * h + 1)]
        return np.pad(code, ((0, 0), (_PAD, _PAD))).reshape(-1)

    def _pattern_counts(self, code: NDArray[np.int64], rho: FloatArray, theta: FloatArray) -> NDArray[np.int64]:
        """Summed cell codes along each line of each hypothesis' pattern.

        Args:
            code: flattened padded cell codes (:meth:`_code_grid`).
            rho: ``(P, L)`` line offsets of each hypothesis (m); NaN = unused slot.
            theta: ``(P,)`` orientations (rad), within 45 deg of pi/2 (lines sampled per grid row).

        Returns:
            ``(P, L)`` sums: ``c_p << _PLANT_SHIFT | c_s`` per line.
        """
        sin, cos = np.sin(theta), np.cos(theta)
        cell = self.grid.cell_m
        # Column coordinate of line rho at row x: (y_max - (rho - x cos) / sin) / cell.
        a = (self.grid.y_max - rho / sin[:, None]) / cell + _PAD
        a = np.where(np.isfinite(a), a, _FAR)
        b = cos / (sin * cell)
        col = a[:, :, None] + b[:, None, None] * self._x_sampled[None, None, :]
        cols = self.grid.shape[1]
        np.clip(col, 0.0, cols + 2 * _PAD - 1, out=col)  # outside the grid -> padding (code 0)
        flat = col.astype(np.intp) + self._row_offsets[None, None, :]
        return code[flat].sum(axis=2, dtype=np.int64)

    @property
    def wants_proposal(self) -> bool:
        """Whether the next update draws around a proposal: always with ``proposal_while_locked``,
        else until the pattern is locked and whenever the track is being lost (low ESS). A caller
        can skip finding the RANSAC bundle of a frame the filter would not use."""
        cfg = self.config
        return cfg.proposal_fraction > 0 and (cfg.proposal_while_locked or not self.spacing_locked
                                              or self._line_ess < cfg.low_ess_ratio)

    @property
    def spacing_locked(self) -> bool:
        """True when filter 2's estimate is tight enough for filter 1's pattern."""
        return math.isfinite(self._d_hat) and self._stds[2] <= self.config.spacing_lock_ratio * self._d_hat

    def _line_weights(self, code: NDArray[np.int64], r: FloatArray, theta: FloatArray) -> FloatArray:
        """Filter 1 weights ``c_p / (c_p + c_s)`` (eq. 1); 0 where no cell was counted."""
        counts = self._pattern_counts(code, self._line_pattern_offsets(r, theta), theta).sum(axis=1)
        plant, soil = counts >> _PLANT_SHIFT, counts & _COUNT_MASK
        total = plant + soil
        # A line that crosses only a sliver of the seen area would score 1 on a few weed cells.
        return np.where(total >= self._min_counted, plant / np.maximum(total, 1), 0.0)

    def _reference_line(
        self, code: NDArray[np.int64], r_best: float, theta_best: float, w_best: float
    ) -> tuple[float, float]:
        """Filter 2's centre line: the estimate if it scores >= reference_fraction * w_best."""
        w_hat = self._line_weights(code, np.array([self._r_hat]), np.array([self._theta_hat]))[0]
        if w_hat >= self.config.reference_fraction * w_best:
            return self._r_hat, self._theta_hat
        return float(r_best), float(theta_best)

    def _line_pattern_offsets(self, r: FloatArray, theta: FloatArray) -> FloatArray:
        """``(P, L)`` filter-1 pattern: every ``r + k d_hat`` crossing the grid, or ``r`` alone."""
        d = self._d_hat
        if not self.spacing_locked:
            return r[:, None]
        normal = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        proj = normal @ self._corners.T  # (P, 4): the grid spans [min, max] along each normal
        k_lo = np.ceil((proj.min(axis=1) - r) / d)
        k_hi = np.floor((proj.max(axis=1) - r) / d)
        n_lines = int(min(self.config.max_pattern_lines, max(1.0, float((k_hi - k_lo).max()) + 1)))
        k = k_lo[:, None] + np.arange(n_lines)[None, :]
        return np.where(k <= k_hi[:, None], r[:, None] + k * d, np.nan)

    def _spacing_weights(self, code: NDArray[np.int64], r_ref: float, theta_ref: float,
                         d: FloatArray | None = None) -> FloatArray:
        """Filter 2 weights (eq. 2): ``c_p`` of every d hypothesis (default: the particles)
        around the reference line, summed over the windows ``K0 - 2`` and ``K0 + 1`` (module
        docstring)."""
        cfg = self.config
        d = self.spacing_particles if d is None else d
        r_centre = self._centred_offset(code, r_ref, theta_ref)
        k0 = self._spacing_half_lines(r_centre, theta_ref)
        inner, outer = max(1, k0 - 2), k0 + 1
        ks = np.arange(-outer, outer + 1, dtype=np.float64)
        rho = r_centre + ks[None, :] * d[:, None]
        plant = self._pattern_counts(code, rho, np.full(len(d), theta_ref)) >> _PLANT_SHIFT  # (P, L)
        window_weight = np.where(np.abs(ks) <= inner, 2.0, 1.0)  # inner lines are in both windows
        w2 = plant @ window_weight
        if cfg.spacing_prior_m is not None:
            w2 = w2 * np.exp(-0.5 * ((d - cfg.spacing_prior_m) / self._prior_std) ** 2)
        return np.where(d > cfg.eps_max_m, w2, 0.0)

    def _spacing_half_lines(self, r_centre: float, theta: float) -> int:
        """K0: as many lines of d_hat as fit on each side of the centre line
        (``spacing_half_lines`` before d_hat exists)."""
        cfg = self.config
        if not math.isfinite(self._d_hat):
            return cfg.spacing_half_lines
        x_mid = (self.grid.x_min + self.grid.x_max) / 2
        normal = np.array([math.cos(theta), math.sin(theta)])
        ends = np.array([[x_mid, self.grid.y_min], [x_mid, self.grid.y_max]]) @ normal
        room = min(abs(ends[0] - r_centre), abs(ends[1] - r_centre))
        return int(min(cfg.max_spacing_half_lines, max(1, math.floor(room / self._d_hat))))

    def _centred_offset(self, code: NDArray[np.int64], r: float, theta: float) -> float:
        """The line ``r + k d_hat`` nearest the grid centre that lies on a row (r without d_hat).

        Lines whose single-line w1 is below ``reference_fraction`` times the best of them are
        skipped: with a harmonic d_hat, every other line of the pattern lies between the rows,
        and filter 1 cannot tell which (its pattern weight is the same for all of them).
        """
        if not math.isfinite(self._d_hat):
            return r
        normal = np.array([math.cos(theta), math.sin(theta)])
        proj = self._corners @ normal
        ks = np.arange(math.ceil((proj.min() - r) / self._d_hat),
                       math.floor((proj.max() - r) / self._d_hat) + 1)
        if len(ks) == 0 or len(ks) > self.config.max_pattern_lines:
            return r
        candidates = r + ks * self._d_hat
        counts = self._pattern_counts(code, candidates[:, None], np.full(len(ks), theta))[:, 0]
        plant, soil = counts >> _PLANT_SHIFT, counts & _COUNT_MASK
        w = np.where(plant + soil >= self._min_counted, plant / np.maximum(plant + soil, 1), 0.0)
        if not w.max() > 0:
            return r
        good = w >= self.config.reference_fraction * w.max()
        rho_c = float(self._grid_centre @ normal)
        return float(candidates[good][np.argmin(np.abs(candidates[good] - rho_c))])

    # -- estimates --------------------------------------------------------------------------

    def _estimate_lines(self, w1: FloatArray) -> None:
        cfg = self.config
        r, theta = self.line_particles[:, 0], self.line_particles[:, 1]
        best = int(np.argmax(w1))
        d = self._d_hat
        if self.spacing_locked:
            # r and r + k d are the same pattern: bring every particle within d/2 of the best.
            r = r - np.floor((r - r[best]) / d + 0.5) * d
            self.line_particles = np.stack([r, theta], axis=1)
            gate = np.ones(len(r), dtype=bool)
        else:
            gate = np.abs(r - r[best]) <= cfg.mode_gate_r_m
        w = np.where(gate, w1, 0.0)
        r_mean, r_std = _weighted_mean_std(r, w)
        theta_mean, theta_std = _weighted_mean_std(theta, w)
        self._r_hat, self._theta_hat = float(r_mean), float(theta_mean)
        self._stds = (r_std, theta_std, self._stds[2])

    def _estimate_spacing(self, w2: FloatArray) -> None:
        d = self.spacing_particles
        best = d[int(np.argmax(w2))]
        gate = np.abs(d - best) <= self.config.mode_gate_d_fraction * best
        mean, std = _weighted_mean_std(d, np.where(gate, w2, 0.0))
        self._d_hat = float(mean)
        self._stds = (self._stds[0], self._stds[1], std)

    def _coast(self) -> PatternEstimate:
        return self._output(0.0, coasted=True)

    def _output(self, support: float, coasted: bool) -> PatternEstimate:
        nearest, heading, offset = guidance_from_pattern(self._r_hat, self._theta_hat, self._d_hat)
        r_std, theta_std, d_std = self._stds
        return PatternEstimate(
            r=float(nearest), theta=self._theta_hat, d=self._d_hat,
            r_std=r_std, theta_std=theta_std, d_std=d_std,
            heading_deviation_rad=float(heading), lateral_offset_m=float(offset),
            support=support, coasted=coasted,
        )

    # -- initial draws and the deprivation guard ------------------------------------------------

    def _draw_lines(self, n: int) -> FloatArray:
        cfg = self.config
        half = math.radians(cfg.theta_init_halfwidth_deg)
        r = self._rng.uniform(-cfg.r_init_halfwidth_m, cfg.r_init_halfwidth_m, n)
        theta = self._rng.uniform(math.pi / 2 - half, math.pi / 2 + half, n)
        return np.stack([r, theta], axis=1)

    def _draw_spacings(self, n: int) -> FloatArray:
        cfg = self.config
        if cfg.spacing_prior_m is not None:
            drawn = self._rng.normal(cfg.spacing_prior_m, self._prior_std, n)
            return _reflect(drawn, cfg.eps_max_m, cfg.d_max_m)
        # Open at eps_max: d > eps_max strictly (uniform on (eps_max, d_max]).
        return cfg.d_max_m - self._rng.uniform(0.0, 1.0, n) * (cfg.d_max_m - cfg.eps_max_m)

    def _propose(self, code: NDArray[np.int64], r: float, theta: float, d: float) -> None:
        """Draw ``proposal_fraction`` of the particles around a proposed bundle (:meth:`update`),
        each filter only where the proposal scores at least as well as its own (predicted)
        estimate: a tracked pattern is not pulled away by a worse RANSAC bundle."""
        cfg = self.config
        if not (math.isfinite(r) and math.isfinite(theta)) or cfg.proposal_fraction <= 0:
            return
        tracked = math.isfinite(self._r_hat) and math.isfinite(self._theta_hat)
        line_wins = True
        if tracked:
            w = self._line_weights(code, np.array([r, self._r_hat]), np.array([theta, self._theta_hat]))
            line_wins = bool(w[0] >= w[1])
        n = int(round(cfg.proposal_fraction * len(self.line_particles)))
        if n and line_wins:
            lines_r = r + self._rng.normal(0.0, cfg.proposal_r_std_m, n)
            lines_theta = theta + self._rng.normal(0.0, math.radians(cfg.proposal_theta_std_deg), n)
            lines_r, lines_theta = wrap_lines(lines_r, lines_theta)
            idx = self._rng.choice(len(self.line_particles), n, replace=False)
            lines_theta = _reflect(lines_theta, _THETA_MIN, _THETA_MAX)
            self.line_particles[idx] = np.stack([lines_r, lines_theta], axis=1)
        m = int(round(cfg.proposal_fraction * len(self.spacing_particles)))
        if not (m and math.isfinite(d) and cfg.eps_max_m < d <= cfg.d_max_m):
            return
        if tracked and math.isfinite(self._d_hat):
            w2 = self._spacing_weights(code, self._r_hat, self._theta_hat, np.array([d, self._d_hat]))
            if w2[0] < w2[1]:
                return
        idx = self._rng.choice(len(self.spacing_particles), m, replace=False)
        self.spacing_particles[idx] = _reflect(d + self._rng.normal(0.0, cfg.proposal_d_std_m, m),
                                               cfg.eps_max_m, cfg.d_max_m)

    def _reseed_count(self, n: int, ess_ratio: float) -> int:
        cfg = self.config
        fraction = cfg.reseed_fraction_low_ess if ess_ratio < cfg.low_ess_ratio else cfg.reseed_fraction
        return int(round(fraction * n))

    def _reseed_lines(self, ess_ratio: float) -> None:
        n = self._reseed_count(len(self.line_particles), ess_ratio)
        if n:
            idx = self._rng.choice(len(self.line_particles), n, replace=False)
            self.line_particles[idx] = self._draw_lines(n)

    def _reseed_spacings(self, ess_ratio: float) -> None:
        n = self._reseed_count(len(self.spacing_particles), ess_ratio)
        if not n:
            return
        cfg = self.config
        fresh = self._draw_spacings(n)
        # Half of them around harmonics of the estimate (module docstring).
        harmonics = [f * self._d_hat for f in HARMONIC_FACTORS
                     if math.isfinite(self._d_hat) and cfg.eps_max_m < f * self._d_hat <= cfg.d_max_m]
        if harmonics:
            n_harmonic = n // 2
            centres = np.resize(np.array(harmonics), n_harmonic)
            fresh[:n_harmonic] = _reflect(centres + self._rng.normal(0.0, cfg.d_noise_m, n_harmonic),
                                          cfg.eps_max_m, cfg.d_max_m)
        idx = self._rng.choice(len(self.spacing_particles), n, replace=False)
        self.spacing_particles[idx] = fresh


def low_variance_resample(weights: ArrayLike, rng: np.random.Generator | int | None = 0) -> NDArray[np.intp]:
    """Low-variance (systematic) resampling: indices of the particles drawn.

    One uniform offset ``u0`` in ``[0, 1/M)``; particle ``n`` is drawn for every pointer
    ``u0 + m / M`` (m = 0 .. M-1) that falls into its slice of the cumulative normalised weights.

    Args:
        weights: ``(M,)`` non-negative weights with a positive sum.
        rng: generator or seed.

    Returns:
        ``(M,)`` indices, non-decreasing.
    """
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) == 0 or np.any(w < 0) or not np.all(np.isfinite(w)) or not w.sum() > 0:
        raise GeometryError("weights: expected finite non-negative weights with a positive sum")
    return _low_variance_indices(w, np.random.default_rng(rng))


def _low_variance_indices(w: FloatArray, rng: np.random.Generator) -> NDArray[np.intp]:
    m = len(w)
    cumulative = np.cumsum(w / w.sum())
    cumulative[-1] = 1.0  # guard against round-off leaving the last pointer outside
    pointers = (rng.uniform(0.0, 1.0) + np.arange(m)) / m
    return np.searchsorted(cumulative, pointers, side="right").astype(np.intp)


def _ess_ratio(w: FloatArray) -> float:
    """Effective sample size ``1 / sum(w_n^2)`` of the normalised weights, over M."""
    wn = w / w.sum()
    return float(1.0 / np.sum(wn ** 2) / len(w))


def _weighted_mean_std(values: FloatArray, weights: FloatArray) -> tuple[float, float]:
    mean = float(np.average(values, weights=weights))
    std = float(np.sqrt(np.average((values - mean) ** 2, weights=weights)))
    return mean, std


def _reflect(d: FloatArray, low: float, high: float) -> FloatArray:
    """Reflect values into ``(low, high]`` (a reflecting boundary keeps the noise unbiased)."""
    span = high - low
    t = np.mod(d - low, 2 * span)
    t = np.where(t > span, 2 * span - t, t)
    # t == 0 would sit on the excluded bound d = eps_max; move it by one ulp-scale step inside.
    t = np.where(t <= 0, span * np.finfo(np.float64).eps, t)
    return low + t


def _odometry(odometry: ArrayLike) -> tuple[float, float, float]:
    o = np.asarray(odometry, dtype=np.float64).reshape(-1)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise GeometryError(f"odometry: expected finite (dx, dy, dyaw), got {np.asarray(odometry).tolist()}")
    return float(o[0]), float(o[1]), float(o[2])
