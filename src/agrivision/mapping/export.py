"""The labelled voxel map and labelled point clouds as PLY files (for CloudCompare, MeshLab,
Open3D: each vertex coloured by its class).

A map is written as one vertex per voxel at the voxel centre, with the properties

* ``x y z`` (float64, m) — the voxel centre;
* ``class`` (uchar, or int for more than 255 classes) — the most probable class index;
* ``prob_<class name>`` (float32) — one per class, the class probabilities;
* ``red green blue`` (uchar) — the colour of the most probable class;
* ``count`` (float32) — the points that fell into the voxel (summed probabilities for soft
  labels).

A class name is turned into a property name by replacing every character other than a
letter, digit or ``_`` with ``_``; :func:`agrivision.io.ply.read_ply` gives the columns back
by these names (a class named by a bare number would be regrouped into one ``prob`` matrix).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import DataFormatError
from agrivision.io.ply import write_ply
from agrivision.mapping.voxels import LabelVoxelMap, voxel_centres

#: Colours (RGB 0-255) of the greenhouse classes: building grey, tree green, pavement orange
#: (matplotlib's tab:grey / tab:green / tab:orange, as the experiment's map views).
CLASS_COLOURS: dict[str, tuple[int, int, int]] = {
    "building": (127, 127, 127),
    "tree": (44, 160, 44),
    "pavement": (255, 127, 14),
}
#: Colours of classes without an entry, in turn (the rest of matplotlib's tab10).
FALLBACK_PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194),
    (188, 189, 34), (23, 190, 207),
)


def class_palette(classes: Sequence[str],
                  class_colours: Mapping[str, tuple[int, int, int]] | None = None) -> NDArray[np.uint8]:
    """``(C, 3)`` uint8 colours of ``classes``: ``class_colours`` first, then
    :data:`CLASS_COLOURS`, and :data:`FALLBACK_PALETTE` in turn for the classes in neither."""
    known = {**CLASS_COLOURS, **(class_colours or {})}
    out = np.zeros((len(classes), 3), np.uint8)
    spare = 0
    for i, name in enumerate(classes):
        if name in known:
            rgb = known[name]
        else:
            rgb = FALLBACK_PALETTE[spare % len(FALLBACK_PALETTE)]
            spare += 1
        if len(rgb) != 3 or any(not 0 <= v <= 255 for v in rgb):
            raise DataFormatError(f"class_colours[{name!r}]: expected 3 values in 0..255, got {rgb}")
        out[i] = rgb
    return out


def probability_property(name: str) -> str:
    """The PLY property name of the probability of class ``name`` (``prob_<name>``)."""
    return "prob_" + re.sub(r"\W", "_", name, flags=re.ASCII)


def _class_dtype(n_classes: int) -> type[np.unsignedinteger] | type[np.signedinteger]:
    return np.uint8 if n_classes <= 256 else np.int32


def write_map_ply(path: str | os.PathLike[str], voxel_map: LabelVoxelMap,
                  probabilities: ArrayLike | None = None,
                  class_colours: Mapping[str, tuple[int, int, int]] | None = None,
                  binary: bool = True) -> None:
    """Write ``voxel_map`` as a PLY point cloud of voxel centres (the properties in the module
    docstring; rows in the map's row order), atomically.

    Args:
        path: the ``.ply`` file.
        voxel_map: the map.
        probabilities: ``(K, C)`` probabilities to write (e.g. refined by eq. 2); default
            :meth:`LabelVoxelMap.probabilities` (eq. 1).
        class_colours: class name -> RGB overriding :data:`CLASS_COLOURS`.
        binary: binary little-endian (default) or ASCII.

    Raises:
        DataFormatError: probabilities of the wrong shape or not finite, a bad colour, or
            class names that give the same property name.
    """
    classes = voxel_map.classes
    k, c = len(voxel_map), len(classes)
    probs = voxel_map.probabilities() if probabilities is None else np.asarray(probabilities, dtype=np.float64)
    if probs.shape != (k, c):
        raise DataFormatError(f"probabilities: expected shape ({k}, {c}) (a row per voxel), got {probs.shape}")
    if not np.all(np.isfinite(probs)):
        raise DataFormatError("probabilities: expected finite values")
    names = [probability_property(name) for name in classes]
    if len(set(names)) != len(names):
        raise DataFormatError(f"classes: {classes} give repeated PLY property names {names}")
    label = probs.argmax(axis=1)
    fields: dict[str, NDArray] = {"class": label.astype(_class_dtype(c))}
    fields.update({name: probs[:, j].astype(np.float32) for j, name in enumerate(names)})
    fields["colors"] = class_palette(classes, class_colours)[label]
    fields["count"] = voxel_map.counts.sum(axis=1).astype(np.float32)
    write_ply(path, voxel_centres(voxel_map.keys, voxel_map.voxel_size_m), fields, binary=binary)


def write_cloud_ply(path: str | os.PathLike[str], points: ArrayLike, labels: ArrayLike,
                    classes: Sequence[str],
                    class_colours: Mapping[str, tuple[int, int, int]] | None = None,
                    binary: bool = True) -> None:
    """Write ``(N, 3)`` points (m; float32 kept, anything else as float64) with ``(N,)`` class
    indices into ``classes`` as PLY (``x y z``, ``class``, ``red green blue``), atomically;
    points with a NaN or infinite coordinate (no depth) are left out.

    Raises:
        DataFormatError: points not ``(N, 3)``, labels not ``(N,)`` or outside ``0 .. C-1``.
    """
    p = np.asarray(points)
    if p.dtype not in (np.float32, np.float64):  # float32 clouds stay float32 (half the file)
        p = p.astype(np.float64)
    if p.size == 0:
        p = p.reshape(0, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise DataFormatError(f"points: expected shape (N, 3), got {p.shape}")
    lab = np.asarray(labels)
    if lab.shape != (len(p),):
        raise DataFormatError(f"labels: expected shape ({len(p)},), got {lab.shape}")
    c = len(classes)
    if lab.size and (lab.min() < 0 or lab.max() >= c):
        raise DataFormatError(f"labels: expected class indices 0..{c - 1}, got {lab.min()}..{lab.max()}")
    keep = np.all(np.isfinite(p), axis=1)
    lab = lab[keep].astype(np.int64)
    write_ply(path, p[keep], {"class": lab.astype(_class_dtype(c)),
                              "colors": class_palette(classes, class_colours)[lab]}, binary=binary)


__all__ = ["CLASS_COLOURS", "FALLBACK_PALETTE", "class_palette", "probability_property", "write_map_ply",
           "write_cloud_ply"]
