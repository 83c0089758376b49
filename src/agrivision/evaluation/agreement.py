"""Agreement of measured and true values: counts per range and widths per stalk (Baweja et al.
2017 report the count's R^2 against human counts and the width's mean absolute error)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def agreement(truth: ArrayLike, measured: ArrayLike) -> dict[str, float]:
    """Scores of ``measured`` against ``truth`` (pairs with a NaN are left out).

    Returns:
        ``mae`` and ``bias`` (mean of measured - truth), ``rmse``, ``r2`` (coefficient of
        determination of measured as a predictor of truth, ``1 - SS_res / SS_tot``: 1 only when
        they agree), ``pearson_r2`` (squared correlation: the paper's regression R^2, blind to
        bias and scale) and ``n``. Scores are NaN without pairs; both R^2 are NaN when the truth
        (or, for Pearson, either side) does not vary.
    """
    t = np.asarray(truth, dtype=np.float64).reshape(-1)
    m = np.asarray(measured, dtype=np.float64).reshape(-1)
    if t.shape != m.shape:
        raise ValueError(f"agreement: {t.size} true values for {m.size} measured")
    ok = np.isfinite(t) & np.isfinite(m)
    t, m = t[ok], m[ok]
    nan = float("nan")
    if t.size == 0:
        return {"mae": nan, "bias": nan, "rmse": nan, "r2": nan, "pearson_r2": nan, "n": 0}
    err = m - t
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    r2 = 1.0 - float(np.sum(err ** 2)) / ss_tot if ss_tot > 0 else nan
    pearson = (float(np.corrcoef(t, m)[0, 1]) ** 2 if t.size > 1 and np.std(t) > 0 and np.std(m) > 0 else nan)
    return {"mae": float(np.mean(np.abs(err))), "bias": float(np.mean(err)),
            "rmse": float(np.sqrt(np.mean(err ** 2))), "r2": r2, "pearson_r2": pearson, "n": int(t.size)}


__all__ = ["agreement"]
