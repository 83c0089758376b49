"""Crop-row maps: surveyed centre-line points per row, with the crop width of each row.

Seed 1 (Bakken et al.) builds the robot's virtual field model from surveyed row centre lines;
this module reads and writes those surveys. In memory every point is in a local ENU frame
(x east, y north, z up, metres) anchored at a WGS84 origin (:class:`LocalENU`).

Two file formats:

* **GeoJSON** (RFC 7946): a ``FeatureCollection`` of ``LineString`` (or ``MultiPoint``)
  features, positions in WGS84 ``[longitude, latitude]`` or ``[longitude, latitude,
  altitude]`` (degrees, metres) — note the longitude-first order. Each feature has the
  properties ``row_id`` (int), ``crop_width_m`` (float > 0) and optionally ``name`` (str).
  A foreign top-level member ``"agrivision": {"origin": [lat, lon, alt], "lane_spacing_m":
  float | null}`` names the local frame; without it the origin is the first point of the
  first row. A position without altitude is taken at the origin's altitude.
* **CSV** with one point per line, a row's points contiguous and in order, either in local
  metres (header ``row_id,x,y,z,crop_width_m``; ``z`` optional) or in WGS84 (header
  ``row_id,lat,lon,alt,crop_width_m``; ``alt`` optional). An optional ``name`` column may
  follow. Columns may come in any order. Leading lines starting with ``#`` are comments;
  the comment ``# agrivision: {"origin": [lat, lon, alt], "lane_spacing_m": ...}`` (JSON)
  carries the same metadata as the GeoJSON member, and :func:`write_rowmap_csv` writes it.

Readers validate everything and raise :class:`~agrivision.errors.DataFormatError` naming the
file, the row (or feature index, or CSV line) and what was expected.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import DataFormatError, GeometryError
from agrivision.geometry.geodesy import LocalENU
from agrivision.io.atomic import write_text_atomic

FloatArray = NDArray[np.float64]

#: Fewest centre-line points that define a row direction.
MIN_ROW_POINTS = 2
#: Name of the foreign top-level GeoJSON member (and CSV comment key) holding the metadata.
META_KEY = "agrivision"
#: File suffixes read as GeoJSON / CSV.
GEOJSON_SUFFIXES = (".geojson", ".json")
CSV_SUFFIXES = (".csv",)
#: GeoJSON geometry types accepted for a row.
ROW_GEOMETRY_TYPES = ("LineString", "MultiPoint")
#: WGS84 coordinate ranges (degrees).
LAT_RANGE = (-90.0, 90.0)
LON_RANGE = (-180.0, 180.0)
#: Altitudes outside this range (m) are treated as corrupt data.
ALT_RANGE = (-1e5, 1e5)

_LOCAL_COLUMNS = ("x", "y", "z")
_GEODETIC_COLUMNS = ("lat", "lon", "alt")
_REQUIRED_COMMON = ("row_id", "crop_width_m")
_OPTIONAL_COMMON = ("name",)
_CSV_COMMENT = "#"


@dataclass
class CropRow:
    """One surveyed crop row.

    Attributes:
        row_id: unique integer id of the row within its map.
        points: ``(N, 3)`` float64 centre-line points in the map's local ENU frame (m),
            ``N >= 2``, in survey order along the row.
        crop_width_m: width of the crop band centred on the line (m, > 0).
        name: optional human-readable name.
    """

    row_id: int
    points: FloatArray
    crop_width_m: float
    name: str = ""

    def __post_init__(self) -> None:
        if isinstance(self.row_id, bool) or not isinstance(self.row_id, int | np.integer):
            raise GeometryError(f"row_id: expected an int, got {self.row_id!r}")
        self.row_id = int(self.row_id)
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise GeometryError(f"row {self.row_id}: expected points of shape (N, 3), "
                                f"got {pts.shape}")
        if pts.shape[0] < MIN_ROW_POINTS:
            raise GeometryError(f"row {self.row_id}: expected at least {MIN_ROW_POINTS} "
                                f"points, got {pts.shape[0]}")
        if not np.all(np.isfinite(pts)):
            raise GeometryError(f"row {self.row_id}: expected finite point coordinates")
        self.points = pts
        width = float(self.crop_width_m)
        if not math.isfinite(width) or width <= 0.0:
            raise GeometryError(f"row {self.row_id}: expected crop_width_m > 0, got {width}")
        self.crop_width_m = width
        self.name = str(self.name)


@dataclass
class RowMap:
    """A crop-row map.

    Attributes:
        rows: the rows, ids unique, in file order.
        origin: WGS84 anchor of the local ENU frame of the points; None when only local
            coordinates are known (then the map cannot be written as GeoJSON).
        lane_spacing_m: nominal lane (inter-row gap) width (m), or None when unknown.
    """

    rows: list[CropRow] = field(default_factory=list)
    origin: LocalENU | None = None
    lane_spacing_m: float | None = None

    def __post_init__(self) -> None:
        self.rows = list(self.rows)
        seen: set[int] = set()
        for row in self.rows:
            if row.row_id in seen:
                raise GeometryError(f"row map: duplicate row_id {row.row_id}")
            seen.add(row.row_id)
        if self.lane_spacing_m is not None:
            spacing = float(self.lane_spacing_m)
            if not math.isfinite(spacing) or spacing <= 0.0:
                raise GeometryError(f"lane_spacing_m: expected > 0 or None, got {spacing}")
            self.lane_spacing_m = spacing

    @property
    def row_ids(self) -> list[int]:
        """Row ids in map order."""
        return [row.row_id for row in self.rows]

    def row(self, row_id: int) -> CropRow:
        """The row with id ``row_id``.

        Raises:
            KeyError: no such row.
        """
        for row in self.rows:
            if row.row_id == row_id:
                return row
        raise KeyError(f"row map has no row_id {row_id}; ids are {self.row_ids}")


# ----------------------------------------------------------------------------- helpers


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_int(value: Any) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_range(where: str, what: str, values: FloatArray,
                 bounds: tuple[float, float]) -> None:
    """Raise unless all ``values`` are finite and within ``bounds`` (inclusive)."""
    bad = ~np.isfinite(values) | (values < bounds[0]) | (values > bounds[1])
    if np.any(bad):
        index = int(np.flatnonzero(bad)[0])
        raise DataFormatError(f"{where}: point {index}: expected a finite {what} in "
                              f"[{bounds[0]}, {bounds[1]}], got {values[index]}")


def _check_geodetic(where: str, lat: FloatArray, lon: FloatArray, alt: FloatArray) -> None:
    _check_range(where, "latitude (deg)", lat, LAT_RANGE)
    _check_range(where, "longitude (deg)", lon, LON_RANGE)
    _check_range(where, "altitude (m)", alt, ALT_RANGE)


def _check_width(where: str, width: Any) -> float:
    if width is None:
        raise DataFormatError(f"{where}: missing crop_width_m; expected a number > 0 (m)")
    if not _is_number(width) or not math.isfinite(width) or width <= 0.0:
        raise DataFormatError(f"{where}: expected crop_width_m > 0 (m), got {width!r}")
    return float(width)


def _parse_meta(where: str, meta: Any) -> tuple[LocalENU | None, float | None]:
    """Parse the ``agrivision`` metadata object into (origin, lane spacing)."""
    if not isinstance(meta, Mapping):
        raise DataFormatError(f"{where}: expected '{META_KEY}' to be an object with 'origin' "
                              f"and 'lane_spacing_m', got {type(meta).__name__}")
    origin: LocalENU | None = None
    raw_origin = meta.get("origin")
    if raw_origin is not None:
        if (not isinstance(raw_origin, Sequence) or isinstance(raw_origin, str)
                or len(raw_origin) not in (2, 3)
                or not all(_is_number(v) for v in raw_origin)):
            raise DataFormatError(f"{where}: expected '{META_KEY}.origin' = [lat, lon] or "
                                  f"[lat, lon, alt] (deg, deg, m), got {raw_origin!r}")
        values = [float(v) for v in raw_origin] + [0.0] * (3 - len(raw_origin))
        try:
            origin = LocalENU(values[0], values[1], values[2])
        except GeometryError as err:
            raise DataFormatError(f"{where}: '{META_KEY}.origin': {err}") from err
    spacing = meta.get("lane_spacing_m")
    if spacing is not None:
        if not _is_number(spacing) or not math.isfinite(spacing) or spacing <= 0.0:
            raise DataFormatError(f"{where}: expected '{META_KEY}.lane_spacing_m' > 0 (m) or "
                                  f"null, got {spacing!r}")
        spacing = float(spacing)
    return origin, spacing


def _meta_dict(rowmap: RowMap) -> dict[str, Any]:
    origin = rowmap.origin
    return {
        "origin": None if origin is None else [origin.lat0, origin.lon0, origin.alt0],
        "lane_spacing_m": rowmap.lane_spacing_m,
    }


def _to_local(where: str, origin: LocalENU, lat: FloatArray, lon: FloatArray,
              alt: FloatArray) -> FloatArray:
    try:
        return origin.to_enu(lat, lon, alt)
    except GeometryError as err:
        raise DataFormatError(f"{where}: {err}") from err


def _make_row(where: str, row_id: int, points: FloatArray, width: float,
              name: str) -> CropRow:
    try:
        return CropRow(row_id=row_id, points=points, crop_width_m=width, name=name)
    except GeometryError as err:
        raise DataFormatError(f"{where}: {err}") from err


# ----------------------------------------------------------------------------- GeoJSON


def _read_geojson(path: Path, origin: LocalENU | None) -> RowMap:
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except json.JSONDecodeError as err:
        raise DataFormatError(f"{path}: malformed JSON at line {err.lineno} column "
                              f"{err.colno}: {err.msg}") from err
    except UnicodeDecodeError as err:
        raise DataFormatError(f"{path}: expected UTF-8 GeoJSON text: {err}") from err
    if not isinstance(doc, Mapping) or doc.get("type") != "FeatureCollection":
        got = doc.get("type") if isinstance(doc, Mapping) else type(doc).__name__
        raise DataFormatError(f"{path}: expected a GeoJSON FeatureCollection, got {got!r}")
    features = doc.get("features")
    if not isinstance(features, list):
        raise DataFormatError(f"{path}: expected 'features' to be a list")
    if not features:
        raise DataFormatError(f"{path}: the FeatureCollection has no features; expected one "
                              "LineString per crop row")

    file_origin, spacing = (None, None)
    if doc.get(META_KEY) is not None:
        file_origin, spacing = _parse_meta(str(path), doc[META_KEY])
    frame = origin if origin is not None else file_origin

    parsed: list[tuple[str, int, FloatArray, float, str]] = []
    seen: dict[int, int] = {}
    for index, feature in enumerate(features):
        where = f"{path}: feature {index}"
        if not isinstance(feature, Mapping) or feature.get("type") != "Feature":
            raise DataFormatError(f"{where}: expected a GeoJSON Feature object")
        props = feature.get("properties")
        if not isinstance(props, Mapping):
            raise DataFormatError(f"{where}: expected a 'properties' object with row_id and "
                                  "crop_width_m")
        raw_id = props.get("row_id")
        if not _is_int(raw_id):
            raise DataFormatError(f"{where}: expected an integer property 'row_id', "
                                  f"got {raw_id!r}")
        row_id = int(raw_id)
        where = f"{path}: feature {index} (row {row_id})"
        if row_id in seen:
            raise DataFormatError(f"{where}: duplicate row_id {row_id} (also feature "
                                  f"{seen[row_id]})")
        seen[row_id] = index
        width = _check_width(where, props.get("crop_width_m"))
        name = props.get("name") or ""
        if not isinstance(name, str):
            raise DataFormatError(f"{where}: expected 'name' to be a string, got {name!r}")

        geometry = feature.get("geometry")
        if not isinstance(geometry, Mapping):
            geometry = {}
        gtype = geometry.get("type")
        if gtype not in ROW_GEOMETRY_TYPES:
            raise DataFormatError(f"{where}: expected geometry type "
                                  f"{' or '.join(ROW_GEOMETRY_TYPES)}, got {gtype!r}")
        coords = geometry.get("coordinates")
        if not isinstance(coords, list):
            raise DataFormatError(f"{where}: expected 'coordinates' to be a list of positions")
        if len(coords) < MIN_ROW_POINTS:
            raise DataFormatError(f"{where}: expected at least {MIN_ROW_POINTS} points, "
                                  f"got {len(coords)}")
        geo = np.full((len(coords), 3), np.nan)
        for k, pos in enumerate(coords):
            if (not isinstance(pos, list) or len(pos) not in (2, 3)
                    or not all(_is_number(v) for v in pos)):
                raise DataFormatError(f"{where}: point {k}: expected [lon, lat] or "
                                      f"[lon, lat, alt] numbers, got {pos!r}")
            geo[k, : len(pos)] = pos
        lon, lat, alt = geo[:, 0], geo[:, 1], geo[:, 2]
        missing_alt = np.array([len(pos) == 2 for pos in coords])
        _check_geodetic(where, lat, lon, np.where(missing_alt, 0.0, alt))
        if frame is None:
            first_alt = 0.0 if missing_alt[0] else float(alt[0])
            frame = LocalENU(float(lat[0]), float(lon[0]), first_alt)
        alt = np.where(missing_alt, frame.alt0, alt)
        parsed.append((where, row_id, np.stack([lat, lon, alt], axis=1), width, name))

    rows = []
    for where, row_id, geo, width, name in parsed:
        assert frame is not None  # set by the first feature
        local = _to_local(where, frame, geo[:, 0], geo[:, 1], geo[:, 2])
        rows.append(_make_row(where, row_id, local, width, name))
    return RowMap(rows=rows, origin=frame, lane_spacing_m=spacing)


def write_rowmap_geojson(path: str | os.PathLike[str], rowmap: RowMap) -> None:
    """Write a row map as an RFC 7946 GeoJSON FeatureCollection (atomically).

    Each row becomes a ``LineString`` with ``[lon, lat, alt]`` positions (degrees, m) and the
    properties ``row_id``, ``crop_width_m`` and ``name``; the origin and lane spacing go in
    the top-level ``agrivision`` member. Floats are written at full precision.

    Args:
        path: target file (``.geojson`` recommended).
        rowmap: the map; it needs an ``origin`` to convert local metres to WGS84.

    Raises:
        DataFormatError: the map has no origin.
    """
    target = Path(path)
    if rowmap.origin is None:
        raise DataFormatError(f"{target}: cannot write GeoJSON without a WGS84 origin; set "
                              "RowMap.origin (or write CSV in local metres)")
    features = []
    for row in rowmap.rows:
        lat, lon, alt = rowmap.origin.to_geodetic(row.points)
        coords = [[float(a), float(b), float(c)] for a, b, c in zip(lon, lat, alt, strict=True)]
        props: dict[str, Any] = {"row_id": row.row_id, "crop_width_m": row.crop_width_m}
        if row.name:
            props["name"] = row.name
        features.append({"type": "Feature", "properties": props,
                         "geometry": {"type": "LineString", "coordinates": coords}})
    doc = {"type": "FeatureCollection", META_KEY: _meta_dict(rowmap), "features": features}
    write_text_atomic(target, json.dumps(doc, indent=1, allow_nan=False) + "\n")


# ----------------------------------------------------------------------------- CSV


def _csv_layout(path: Path, header: list[str]) -> tuple[bool, dict[str, int]]:
    """Return (geodetic, column index by name) for a CSV header, or raise."""
    names = [h.strip().lower() for h in header]
    columns = {name: i for i, name in enumerate(names)}
    if len(columns) != len(names):
        raise DataFormatError(f"{path}: duplicate column in CSV header {header}")
    for geodetic, coords in ((False, _LOCAL_COLUMNS), (True, _GEODETIC_COLUMNS)):
        required = set(_REQUIRED_COMMON) | set(coords[:2])
        allowed = required | {coords[2]} | set(_OPTIONAL_COMMON)
        if required <= columns.keys() and columns.keys() <= allowed:
            return geodetic, columns
    raise DataFormatError(
        f"{path}: unknown CSV header {','.join(names)!r}; expected "
        f"'row_id,x,y,z,crop_width_m' (local metres, z optional) or "
        f"'row_id,lat,lon,alt,crop_width_m' (WGS84, alt optional), optionally with 'name'")


def _read_csv(path: Path, origin: LocalENU | None) -> RowMap:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise DataFormatError(f"{path}: expected UTF-8 CSV text: {err}") from err
    lines = text.splitlines()
    file_origin, spacing = None, None
    first = 0
    while first < len(lines) and (not lines[first].strip()
                                  or lines[first].lstrip().startswith(_CSV_COMMENT)):
        comment = lines[first].lstrip()[len(_CSV_COMMENT):].strip()
        if comment.startswith(f"{META_KEY}:"):
            where = f"{path}: line {first + 1}"
            try:
                meta = json.loads(comment[len(META_KEY) + 1:])
            except json.JSONDecodeError as err:
                raise DataFormatError(f"{where}: malformed '{META_KEY}' JSON comment: "
                                      f"{err.msg}") from err
            file_origin, spacing = _parse_meta(where, meta)
        first += 1
    if first >= len(lines):
        raise DataFormatError(f"{path}: empty CSV; expected a header and point lines")
    reader = csv.reader(io.StringIO("\n".join(lines[first:])))
    header = next(reader)
    geodetic, cols = _csv_layout(path, header)
    coord_names = _GEODETIC_COLUMNS if geodetic else _LOCAL_COLUMNS

    # (row_id, first line, points, width, name) in file order; a row must be contiguous.
    groups: list[tuple[int, int, list[list[float]], float, str]] = []
    done: set[int] = set()
    for offset, record in enumerate(reader):
        line_no = first + 2 + offset
        if not record or all(not cell.strip() for cell in record):
            continue
        where = f"{path}: line {line_no}"
        if len(record) != len(cols):
            raise DataFormatError(f"{where}: expected {len(cols)} columns, got {len(record)}")
        cell = {name: record[i].strip() for name, i in cols.items()}
        try:
            row_id = int(cell["row_id"])
        except ValueError as err:
            raise DataFormatError(f"{where}: expected an integer row_id, got "
                                  f"{cell['row_id']!r}") from err
        where = f"{path}: line {line_no} (row {row_id})"
        values = []
        for name in (*coord_names, "crop_width_m"):
            raw = cell.get(name, "")
            if name == coord_names[2] and not raw:
                values.append(math.nan)  # optional third coordinate
                continue
            try:
                values.append(float(raw))
            except ValueError as err:
                raise DataFormatError(f"{where}: expected a number for '{name}', got "
                                      f"{raw!r}") from err
        width = _check_width(where, values[3])
        point = values[:3]
        name = cell.get("name", "")
        if groups and groups[-1][0] == row_id:
            if groups[-1][3] != width:
                raise DataFormatError(f"{where}: crop_width_m {width} differs from "
                                      f"{groups[-1][3]} on the row's first line "
                                      f"{groups[-1][1]}; expected one width per row")
            groups[-1][2].append(point)
            continue
        if row_id in done:
            raise DataFormatError(f"{where}: duplicate row_id {row_id}; expected each row's "
                                  "points on contiguous lines")
        if groups:
            done.add(groups[-1][0])
        groups.append((row_id, line_no, [point], width, name))

    frame = origin if origin is not None else file_origin
    rows = []
    for row_id, line_no, pts, width, name in groups:
        where = f"{path}: row {row_id} (from line {line_no})"
        arr = np.asarray(pts, dtype=np.float64)
        if arr.shape[0] < MIN_ROW_POINTS:
            raise DataFormatError(f"{where}: expected at least {MIN_ROW_POINTS} points, "
                                  f"got {arr.shape[0]}")
        if geodetic:
            lat, lon, alt = arr[:, 0], arr[:, 1], arr[:, 2]
            missing_alt = np.isnan(alt)
            _check_geodetic(where, lat, lon, np.where(missing_alt, 0.0, alt))
            if frame is None:
                first_alt = 0.0 if missing_alt[0] else float(alt[0])
                frame = LocalENU(float(lat[0]), float(lon[0]), first_alt)
            arr = _to_local(where, frame, lat, lon, np.where(missing_alt, frame.alt0, alt))
        else:
            arr[:, 2] = np.where(np.isnan(arr[:, 2]), 0.0, arr[:, 2])
            for axis, axis_name in enumerate(_LOCAL_COLUMNS):
                _check_range(where, f"{axis_name} (m)", arr[:, axis], (-math.inf, math.inf))
        rows.append(_make_row(where, row_id, arr, width, name))
    return RowMap(rows=rows, origin=frame, lane_spacing_m=spacing)


def write_rowmap_csv(path: str | os.PathLike[str], rowmap: RowMap,
                     geodetic: bool = False) -> None:
    """Write a row map as CSV, one point per line (atomically).

    The first line is the comment ``# agrivision: {...}`` with origin and lane spacing, then
    the header ``row_id,x,y,z,crop_width_m,name`` (local ENU metres) or
    ``row_id,lat,lon,alt,crop_width_m,name`` (WGS84 degrees, metres). Floats are written at
    full precision (shortest round-trip repr).

    Args:
        path: target ``.csv`` file.
        rowmap: the map.
        geodetic: write WGS84 instead of local metres; needs ``rowmap.origin``.

    Raises:
        DataFormatError: ``geodetic`` without an origin.
    """
    target = Path(path)
    if geodetic and rowmap.origin is None:
        raise DataFormatError(f"{target}: cannot write WGS84 CSV without an origin; set "
                              "RowMap.origin or pass geodetic=False")
    buf = io.StringIO()
    buf.write(f"{_CSV_COMMENT} {META_KEY}: {json.dumps(_meta_dict(rowmap))}\n")
    writer = csv.writer(buf, lineterminator="\n")
    coords = _GEODETIC_COLUMNS if geodetic else _LOCAL_COLUMNS
    writer.writerow(["row_id", *coords, "crop_width_m", "name"])
    for row in rowmap.rows:
        if geodetic:
            assert rowmap.origin is not None
            lat, lon, alt = rowmap.origin.to_geodetic(row.points)
            values = np.stack([lat, lon, alt], axis=1)
        else:
            values = row.points
        for a, b, c in values:
            writer.writerow([row.row_id, repr(float(a)), repr(float(b)), repr(float(c)),
                             repr(row.crop_width_m), row.name])
    write_text_atomic(target, buf.getvalue())


# ----------------------------------------------------------------------------- entry


def read_rowmap(path: str | os.PathLike[str], origin: LocalENU | None = None) -> RowMap:
    """Read a crop-row map from GeoJSON (``.geojson``/``.json``) or CSV (``.csv``).

    Args:
        path: the file; the format is chosen by suffix.
        origin: local ENU frame for the points. When given it overrides the file's own
            origin; otherwise the file's ``agrivision.origin`` is used, and failing that the
            first point of the first row (WGS84 files). A local-metre CSV keeps its
            coordinates as they are and only records ``origin``.

    Returns:
        The :class:`RowMap`, points as ``(N, 3)`` local ENU metres.

    Raises:
        DataFormatError: missing file, unknown suffix, or invalid content (the message names
            the file and the feature index, row id or line).
    """
    source = Path(path)
    if not source.is_file():
        raise DataFormatError(f"{source}: row map file not found")
    suffix = source.suffix.lower()
    try:
        if suffix in GEOJSON_SUFFIXES:
            return _read_geojson(source, origin)
        if suffix in CSV_SUFFIXES:
            return _read_csv(source, origin)
    except OSError as err:
        raise DataFormatError(f"{source}: cannot read row map: {err}") from err
    raise DataFormatError(f"{source}: unknown row map format {suffix!r}; expected one of "
                          f"{', '.join(GEOJSON_SUFFIXES + CSV_SUFFIXES)}")


def rowmap_from_arrays(rows: Mapping[int, ArrayLike], crop_width_m: float | Mapping[int, float],
                       origin: LocalENU | None = None,
                       lane_spacing_m: float | None = None) -> RowMap:
    """Build a :class:`RowMap` from ``{row_id: (N, 3) local points}``.

    Args:
        rows: centre-line points per row id, ``(N, 3)`` local ENU metres (``(N, 2)`` gets
            z = 0).
        crop_width_m: one width for all rows, or a width per row id (m).
        origin: WGS84 anchor of the local frame, if known.
        lane_spacing_m: nominal lane width (m), if known.
    """
    out = []
    for row_id, pts in rows.items():
        arr = np.asarray(pts, dtype=np.float64)
        if arr.ndim == 2 and arr.shape[1] == 2:
            arr = np.column_stack([arr, np.zeros(len(arr))])
        width = crop_width_m[row_id] if isinstance(crop_width_m, Mapping) else crop_width_m
        out.append(CropRow(row_id=int(row_id), points=arr, crop_width_m=float(width)))
    return RowMap(rows=out, origin=origin, lane_spacing_m=lane_spacing_m)
