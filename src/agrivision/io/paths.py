"""Planned 2-D paths as CSV: a header ``x_m,y_m`` and one waypoint (world metres) per line."""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import DataFormatError
from agrivision.io.atomic import write_text_atomic

PATH_COLUMNS: tuple[str, str] = ("x_m", "y_m")


def write_path_csv(path: str | os.PathLike[str], planned: Any) -> Path:
    """Write waypoints as CSV ``x_m,y_m`` (atomic, full float precision); returns ``path``.

    ``planned`` is an ``(N, 2)`` array of world x, y (m) or any object with such an ``xy``
    attribute (a :class:`agrivision.mapping.planning.PlannedPath`; io does not import it).
    """
    xy = _as_xy(getattr(planned, "xy", planned), Path(path))
    lines = [",".join(PATH_COLUMNS)] + [f"{float(x)!r},{float(y)!r}" for x, y in xy]
    write_text_atomic(path, "\n".join(lines) + "\n")
    return Path(path)


def read_path_csv(path: str | os.PathLike[str]) -> NDArray[np.float64]:
    """``(N, 2)`` waypoints of a path CSV written by :func:`write_path_csv`.

    Raises:
        DataFormatError: missing file, a header other than ``x_m,y_m``, non-numeric values.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise DataFormatError(f"{p}: path CSV not found") from err
    rows = [row for row in csv.reader(io.StringIO(text)) if row]
    if not rows or tuple(c.strip() for c in rows[0]) != PATH_COLUMNS:
        raise DataFormatError(f"{p}: header: expected {','.join(PATH_COLUMNS)}")
    try:
        values = [(float(r[0]), float(r[1])) for r in rows[1:] if len(r) == 2]
    except ValueError as err:
        raise DataFormatError(f"{p}: expected numbers in x_m, y_m") from err
    if len(values) != len(rows) - 1:
        raise DataFormatError(f"{p}: expected 2 columns on every line")
    return np.array(values, np.float64).reshape(-1, 2)


def _as_xy(values: ArrayLike, where: Path) -> NDArray[np.float64]:
    xy = np.asarray(values, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise DataFormatError(f"{where}: path: expected (N, 2) x, y, got shape {xy.shape}")
    if not np.all(np.isfinite(xy)):
        raise DataFormatError(f"{where}: path: expected finite coordinates")
    return xy


__all__ = ["PATH_COLUMNS", "write_path_csv", "read_path_csv"]
