"""ROS map_server occupancy maps: an 8-bit PGM image and a YAML file beside it.

The YAML holds ``image`` (the PGM, relative to the YAML's folder unless absolute),
``resolution`` (m per cell), ``origin`` ``[x, y, yaw]`` (the world pose of the lower-left
corner of the lower-left pixel), ``negate``, ``occupied_thresh``, ``free_thresh`` and
``mode`` (``trinary``, ``scale`` or ``raw``; map_server's default is ``trinary``).

Row 0 of the PGM is the map's top (the largest y): map_server flips it so that cell (0, 0)
of the published grid is the lower-left pixel. :class:`OccupancyMap` keeps the image in the
PGM's row order; :attr:`OccupancyMap.rows_y_up` and :meth:`OccupancyMap.map_server_values`
(with ``y_up=True``) give the grid's order.

map_server reads a grey level ``v`` as ``p = (255 - v) / 255`` (after ``negate``): occupied
(100) when ``p > occupied_thresh``, free (0) when ``p < free_thresh``, otherwise unknown (-1)
in ``trinary`` mode and ``1 + 98 (p - free) / (occupied - free)`` (truncated) in ``scale``
mode. map_saver writes free 254, occupied 0 and unknown 205; with the default thresholds 205
is unknown in ``trinary`` mode but ~1 % occupied in ``scale`` mode (a greyscale PGM has no
alpha channel, map_server's only "unknown" in that mode).

This module is a pure format reader / writer: it knows nothing of cost maps.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import DataFormatError
from agrivision.io.atomic import atomic_open, write_text_atomic

MapMode = Literal["trinary", "scale", "raw"]
MODES: tuple[str, ...] = ("trinary", "scale", "raw")
#: map_saver's thresholds (the values every ROS tutorial's map.yaml carries).
OCCUPIED_THRESH, FREE_THRESH = 0.65, 0.196
#: Keys map_server refuses to load without (``mode`` is optional).
REQUIRED_KEYS: tuple[str, ...] = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")

_WHITESPACE = b" \t\r\n\v\f"
_DIGITS = re.compile(rb"\d+")
_PLAIN_NAME = re.compile(r"[A-Za-z0-9_.\-/]+")


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A map_server map as read from its YAML.

    Attributes
    ----------
    image : (H, W) uint8
        Grey levels in the PGM's row order: row 0 is the map's top (largest y).
    resolution_m : float
        Cell edge (m).
    origin : tuple of 3 float
        ``(x, y, yaw)``: world pose (m, rad) of the lower-left corner of the lower-left pixel.
    occupied_thresh, free_thresh : float
        map_server's thresholds on ``p = (255 - v) / 255``.
    negate : int
        1: white is occupied (map_server inverts the grey levels first).
    mode : str
        ``trinary``, ``scale`` or ``raw``.
    image_path : Path
        The PGM that was read.
    """

    image: NDArray[np.uint8]
    resolution_m: float
    origin: tuple[float, float, float]
    occupied_thresh: float = OCCUPIED_THRESH
    free_thresh: float = FREE_THRESH
    negate: int = 0
    mode: str = "trinary"
    image_path: Path | None = None

    @property
    def rows_y_up(self) -> NDArray[np.uint8]:
        """``(H, W)`` grey levels with row 0 = the lowest y (map_server's grid order)."""
        return self.image[::-1]

    def map_server_values(self, y_up: bool = False) -> NDArray[np.int8]:
        """``(H, W)`` int8 cell values map_server would publish (-1 unknown, 0 .. 100), in the
        PGM's row order (``y_up=True``: the published grid's order, row 0 = lowest y)."""
        v = self.image.astype(np.float64)
        if self.negate:
            v = 255.0 - v
        if self.mode == "raw":
            out = v.astype(np.uint8).view(np.int8)
        else:
            p = (255.0 - v) / 255.0
            ratio = (p - self.free_thresh) / (self.occupied_thresh - self.free_thresh)
            # map_server assigns 1 + 98 ratio to an unsigned char: truncation, not rounding.
            middle = np.full(p.shape, -1.0) if self.mode == "trinary" else np.trunc(1.0 + 98.0 * ratio)
            out = np.where(p > self.occupied_thresh, 100.0,
                           np.where(p < self.free_thresh, 0.0, middle)).astype(np.int8)
        return out[::-1] if y_up else out


def write_occupancy_map(yaml_path: str | os.PathLike[str], image: ArrayLike, resolution_m: float,
                        origin_xy_yaw: ArrayLike, *, mode: MapMode = "scale",
                        occupied_thresh: float = OCCUPIED_THRESH, free_thresh: float = FREE_THRESH,
                        negate: int = 0) -> Path:
    """Write ``<stem>.pgm`` (binary P5, 8 bit) and the YAML ``yaml_path`` beside it, atomically.

    Parameters
    ----------
    yaml_path : path
        The YAML file; the PGM takes its stem and folder.
    image : (H, W) uint8
        Grey levels in PGM row order: row 0 = the map's top (largest y).
    resolution_m : float
        Cell edge (m), > 0.
    origin_xy_yaw : (3,)
        World pose ``(x, y, yaw)`` (m, rad) of the lower-left corner of the lower-left pixel.
    mode, occupied_thresh, free_thresh, negate
        Written to the YAML as map_server reads them.

    Returns
    -------
    Path
        ``yaml_path``.

    Raises
    ------
    DataFormatError
        A non-2-D or non-uint8 image, or a value map_server would not accept.
    """
    target = Path(yaml_path)
    if target.suffix.lower() == ".pgm":
        raise DataFormatError(f"{target}: expected the YAML path, got the image's")
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8 or 0 in img.shape:
        raise DataFormatError(f"{target}: image: expected a non-empty (H, W) uint8 array, "
                              f"got {img.dtype} {img.shape}")
    res = _positive(target, "resolution", resolution_m)
    origin = _origin(target, origin_xy_yaw)
    occ, free = _thresholds(target, occupied_thresh, free_thresh)
    neg = _negate(target, negate)
    if mode not in MODES:
        raise DataFormatError(f"{target}: mode: expected one of {', '.join(MODES)}, got {mode!r}")
    pgm = target.with_suffix(".pgm")
    header = f"P5\n# CREATOR: agrivision {res:.3f} m/pix\n{img.shape[1]} {img.shape[0]}\n255\n"
    # The image first: a YAML on disk always names a complete PGM.
    with atomic_open(pgm, "wb") as fh:
        fh.write(header.encode("ascii") + np.ascontiguousarray(img).tobytes())
    name = pgm.name if _PLAIN_NAME.fullmatch(pgm.name) else json.dumps(pgm.name)
    lines = [f"image: {name}", f"mode: {mode}", f"resolution: {_yaml_float(res)}",
             f"origin: [{', '.join(_yaml_float(v) for v in origin)}]", f"negate: {neg}",
             f"occupied_thresh: {_yaml_float(occ)}", f"free_thresh: {_yaml_float(free)}"]
    write_text_atomic(target, "\n".join(lines) + "\n")
    return target


def read_occupancy_map(yaml_path: str | os.PathLike[str]) -> OccupancyMap:
    """Read a map_server YAML and its PGM (P5 or P2, maxval <= 255, scaled to 0 .. 255).

    Raises
    ------
    DataFormatError
        A missing or malformed YAML, a missing key of :data:`REQUIRED_KEYS`, a nonsense value
        (resolution <= 0, an origin that is not 3 finite numbers, thresholds outside
        ``0 <= free < occupied <= 1``, negate not 0 / 1, an unknown mode), or a missing or
        corrupt PGM; the one-line message names the file and the key.
    """
    path = Path(yaml_path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise DataFormatError(f"{path}: map YAML not found") from err
    except IsADirectoryError as err:
        raise DataFormatError(f"{path}: is a folder; expected a map YAML") from err
    except OSError as err:
        raise DataFormatError(f"{path}: cannot read the map YAML ({err.strerror})") from err
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DataFormatError(f"{path}: malformed YAML ({first})") from err
    if not isinstance(doc, dict):
        raise DataFormatError(f"{path}: expected a mapping with keys {', '.join(REQUIRED_KEYS)}")
    missing = [key for key in REQUIRED_KEYS if key not in doc]
    if missing:
        raise DataFormatError(f"{path}: {missing[0]}: missing (map_server needs {', '.join(REQUIRED_KEYS)})")
    image_name = doc["image"]
    if not isinstance(image_name, str) or not image_name.strip():
        raise DataFormatError(f"{path}: image: expected a file name, got {image_name!r}")
    resolution = _positive(path, "resolution", doc["resolution"])
    origin = _origin(path, doc["origin"])
    occ, free = _thresholds(path, doc["occupied_thresh"], doc["free_thresh"])
    negate = _negate(path, doc["negate"])
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise DataFormatError(f"{path}: mode: expected one of {', '.join(MODES)}, got {mode!r}")
    image_path = Path(image_name)
    if not image_path.is_absolute():  # map_server: relative to the YAML's folder
        image_path = path.parent / image_path
    return OccupancyMap(image=read_pgm(image_path, where=f"{path}: image"), resolution_m=resolution,
                        origin=origin, occupied_thresh=occ, free_thresh=free, negate=negate, mode=mode,
                        image_path=image_path)


def read_pgm(path: str | os.PathLike[str], where: str | None = None) -> NDArray[np.uint8]:
    """``(H, W)`` uint8 grey levels of a PGM (binary P5 or ASCII P2), in file row order.

    ``where`` prefixes error messages (the YAML that names the image). Raises
    :class:`DataFormatError` for a missing file, a bad header, maxval > 255 or short data.
    """
    p = Path(path)
    prefix = f"{where} {p}" if where else str(p)
    try:
        data = p.read_bytes()
    except FileNotFoundError as err:
        raise DataFormatError(f"{prefix}: image file not found") from err
    except OSError as err:
        raise DataFormatError(f"{prefix}: cannot read the image ({err.strerror or err})") from err
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise DataFormatError(f"{prefix}: not a PGM (expected magic P5 or P2, got {magic!r})")
    pos = 2
    fields: list[int] = []
    while len(fields) < 3:
        pos = _skip_space_and_comments(data, pos)
        match = _DIGITS.match(data, pos)
        if match is None:
            raise DataFormatError(f"{prefix}: malformed PGM header (width, height, maxval)")
        fields.append(int(match.group()))
        pos = match.end()
    width, height, maxval = fields
    if width <= 0 or height <= 0:
        raise DataFormatError(f"{prefix}: PGM size {width} x {height}: expected > 0")
    if not 0 < maxval <= 255:
        raise DataFormatError(f"{prefix}: PGM maxval {maxval}: expected 1 .. 255 (8-bit images only)")
    count = width * height
    if magic == b"P5":
        if pos >= len(data) or data[pos] not in _WHITESPACE:
            raise DataFormatError(f"{prefix}: malformed PGM header (no whitespace after maxval)")
        raw = data[pos + 1: pos + 1 + count]
        if len(raw) < count:
            raise DataFormatError(f"{prefix}: truncated PGM ({len(raw)} of {count} bytes)")
        values = np.frombuffer(raw, np.uint8).astype(np.int64)
    else:
        tokens = data[pos:].split()
        if len(tokens) < count:
            raise DataFormatError(f"{prefix}: truncated PGM ({len(tokens)} of {count} values)")
        try:
            values = np.array([int(t) for t in tokens[:count]], np.int64)
        except ValueError as err:
            raise DataFormatError(f"{prefix}: PGM values: expected integers") from err
    if values.max() > maxval:
        raise DataFormatError(f"{prefix}: PGM value {values.max()} above maxval {maxval}")
    if maxval != 255:
        values = (values * 255 + maxval // 2) // maxval
    return values.astype(np.uint8).reshape(height, width)


def _skip_space_and_comments(data: bytes, pos: int) -> int:
    while pos < len(data) and (data[pos] in _WHITESPACE or data[pos] == ord("#")):
        if data[pos] == ord("#"):  # a comment runs to the end of its line
            end = data.find(b"\n", pos)
            pos = len(data) if end < 0 else end + 1
        else:
            pos += 1
    return pos


def _number(where: Path, key: str, value: Any) -> float:
    """A finite float from a YAML value; numeric strings pass (PyYAML reads ``1e-3`` as text,
    yaml-cpp, which map_server uses, as a number)."""
    if isinstance(value, bool):
        raise DataFormatError(f"{where}: {key}: expected a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError) as err:
        raise DataFormatError(f"{where}: {key}: expected a number, got {value!r}") from err
    if not math.isfinite(number):
        raise DataFormatError(f"{where}: {key}: expected a finite number, got {value!r}")
    return number


def _positive(where: Path, key: str, value: Any) -> float:
    number = _number(where, key, value)
    if number <= 0:
        raise DataFormatError(f"{where}: {key}: expected > 0 (m per cell), got {value!r}")
    return number


def _origin(where: Path, value: Any) -> tuple[float, float, float]:
    items = value.tolist() if isinstance(value, np.ndarray) else value
    if not isinstance(items, list | tuple) or len(items) != 3:
        raise DataFormatError(f"{where}: origin: expected [x, y, yaw], got {value!r}")
    x, y, yaw = (_number(where, "origin", v) for v in items)
    return (x, y, yaw)


def _thresholds(where: Path, occupied: Any, free: Any) -> tuple[float, float]:
    occ = _number(where, "occupied_thresh", occupied)
    fr = _number(where, "free_thresh", free)
    if not 0.0 <= occ <= 1.0:
        raise DataFormatError(f"{where}: occupied_thresh: expected 0 .. 1, got {occupied!r}")
    if not 0.0 <= fr < occ:
        raise DataFormatError(f"{where}: free_thresh: expected 0 <= free_thresh < occupied_thresh "
                              f"({occ}), got {free!r}")
    return occ, fr


def _negate(where: Path, value: Any) -> int:
    # map_server reads an int; YAML booleans (true / false) are not one.
    if isinstance(value, bool) or value not in (0, 1, "0", "1"):
        raise DataFormatError(f"{where}: negate: expected 0 or 1, got {value!r}")
    return int(value)


def _yaml_float(value: float) -> str:
    """A float PyYAML reads back as a float: its resolver wants a dot and a signed exponent
    (``1e-05`` would be a string), which ``repr`` omits."""
    text = repr(float(value))
    mantissa, e, exponent = text.partition("e")
    if e and "." not in mantissa:
        text = f"{mantissa}.0e{exponent}"
    return text


__all__ = ["OccupancyMap", "MapMode", "MODES", "OCCUPIED_THRESH", "FREE_THRESH", "REQUIRED_KEYS",
           "write_occupancy_map", "read_occupancy_map", "read_pgm"]
