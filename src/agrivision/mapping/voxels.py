"""Label histograms in voxels (seed 2 Sec. IV-D, eq. 1).

Space is cut into cubes of edge ``voxel_size_m`` with integer keys ``floor(p / size)``; each
voxel counts the labels of the points that fall into it, and its class probabilities are the
normalised counts, ``P(o = i) = N_i / sum_j N_j`` (eq. 1). Points may also carry per-class
probabilities (the "soft" labels of a network's softmax, the paper's Sec. VI remedy), which
are summed instead of counted. The map is sparse: only voxels that received points exist.

The map grows frame by frame without touching the voxels a frame does not see: a frame's
points are first reduced to its few thousand occupied voxels (a ``bincount`` over the frame's
voxel bounding box), those are looked up in a persistent hash map (Open3D's
``open3d.core.HashMap``, voxel key -> row) and their histograms are added to the rows; new
voxels are appended. Rows are therefore in **insertion order** (the order voxels were first
seen; within one :meth:`LabelVoxelMap.integrate` call in no particular order), not sorted:
use :meth:`LabelVoxelMap.index_of` to find a voxel, never a search over :attr:`keys`. The
order depends only on the points, so two maps fed the same points in the same calls (with
different labels, say) have the same rows.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agrivision.errors import DataFormatError

if TYPE_CHECKING:
    import open3d as o3d

FloatArray = NDArray[np.float64]
KeyArray = NDArray[np.int64]

#: Keys live in the hash map as int32 triples: +-2**31 voxels (+-430000 km at 0.2 m).
_KEY_LIMIT = 2**31 - 1
#: A frame is aggregated with a dense ``bincount`` over its voxel bounding box while the box
#: has at most this many cells more than ``4 x`` its points (a Kinect frame at 0.2 m: ~5e4
#: cells); larger boxes (scattered points) fall back to sorting the frame's keys.
_DENSE_BOX_EXTRA_CELLS = 1 << 18
#: Rows and hash capacity allocated by the first frame (then doubled when full).
_INITIAL_CAPACITY = 4096


def voxel_keys(points: ArrayLike, voxel_size_m: float) -> KeyArray:
    """``(N, 3)`` integer voxel keys ``floor(p / size)`` of ``(N, 3)`` points (m)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise DataFormatError(f"points: expected shape (N, 3), got {p.shape}")
    return np.floor(p / voxel_size_m).astype(np.int64)


def voxel_centres(keys: ArrayLike, voxel_size_m: float) -> FloatArray:
    """``(K, 3)`` centres (m) of voxels with ``(K, 3)`` keys."""
    return (np.asarray(keys, dtype=np.float64) + 0.5) * voxel_size_m


def _new_hash_map(capacity: int) -> o3d.core.HashMap:
    # Imported here: Open3D takes ~1 s to import and most users of this module never build a map.
    import open3d as o3d

    return o3d.core.HashMap(capacity, key_dtype=o3d.core.int32, key_element_shape=o3d.core.SizeVector([3]),
                            value_dtype=o3d.core.int64, value_element_shape=o3d.core.SizeVector([1]),
                            device=o3d.core.Device("CPU:0"))


def _tensor(array: NDArray) -> o3d.core.Tensor:
    """An Open3D tensor sharing ``array``'s memory (the hash map copies what it keeps)."""
    import open3d as o3d

    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(array))


class LabelVoxelMap:
    """A sparse voxel map of label counts, grown incrementally.

    Args:
        voxel_size_m: voxel edge (m; seed 2: 0.2).
        classes: class names; labels are indices into them.

    Attributes:
        voxel_size_m: the voxel edge (m).
        classes: the class names.
        keys: ``(K, 3)`` int64 voxel keys in insertion order (see the module docstring); a
            read-only view of the used rows, which later :meth:`integrate` calls may or may
            not update in place: copy it to keep it.
        counts: ``(K, C)`` float64 label counts (or summed probabilities) per voxel, row for
            row with :attr:`keys`; a read-only view like :attr:`keys`.
    """

    def __init__(self, voxel_size_m: float, classes: tuple[str, ...]) -> None:
        if not (np.isfinite(voxel_size_m) and voxel_size_m > 0):
            raise DataFormatError(f"voxel_size_m: expected > 0 m, got {voxel_size_m}")
        if not classes:
            raise DataFormatError("classes: expected at least one class")
        self.voxel_size_m = float(voxel_size_m)
        self.classes = tuple(classes)
        self._size = 0
        # Amortised growth: rows are allocated in doubling blocks, keys / counts view the used ones.
        self._keys: KeyArray = np.zeros((0, 3), np.int64)
        self._counts: FloatArray = np.zeros((0, len(self.classes)))
        self._hash: o3d.core.HashMap | None = None  # created by the first non-empty frame

    @property
    def keys(self) -> KeyArray:
        """``(K, 3)`` int64 voxel keys, in insertion order (read-only view)."""
        view = self._keys[: self._size]
        view.flags.writeable = False
        return view

    @property
    def counts(self) -> FloatArray:
        """``(K, C)`` float64 summed labels / probabilities per voxel (read-only view)."""
        view = self._counts[: self._size]
        view.flags.writeable = False
        return view

    def __len__(self) -> int:
        return self._size

    def integrate(self, points: ArrayLike, labels: ArrayLike | None = None,
                  probabilities: ArrayLike | None = None) -> None:
        """Add ``(N, 3)`` world points with hard ``(N,)`` labels or ``(N, C)`` probabilities.

        Points with a NaN coordinate are ignored (no depth return). The cost is that of the
        frame (its points and the voxels they fall into), not of the map.

        Raises:
            DataFormatError: both or neither of labels / probabilities, wrong shapes, labels
                outside ``0 .. C-1``, probabilities not finite and >= 0, or points so far out
                that their voxel keys leave the int32 range.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.size == 0:
            p = p.reshape(0, 3)
        c = len(self.classes)
        if (labels is None) == (probabilities is None):
            raise DataFormatError("integrate: give either labels or probabilities")
        lab: NDArray[np.int64] | None = None
        weights: FloatArray | None = None
        if labels is not None:
            raw = np.asarray(labels)
            if raw.shape != p.shape[:1]:
                raise DataFormatError(f"labels: expected shape ({len(p)},), got {raw.shape}")
            if raw.size and (raw.min() < 0 or raw.max() >= c):
                raise DataFormatError(f"labels: expected class indices 0..{c - 1}, "
                                      f"got {raw.min()}..{raw.max()}")
            lab = raw.astype(np.int64, copy=False)
        else:
            weights = np.asarray(probabilities, dtype=np.float64)
            if weights.shape != (len(p), c):
                raise DataFormatError(f"probabilities: expected shape ({len(p)}, {c}), got {weights.shape}")
            # min / max over the flat array (fast): NaN propagates into both, +inf shows in the max.
            if weights.size and not (weights.min() >= 0 and np.isfinite(weights.max())):
                raise DataFormatError("probabilities: expected finite values >= 0")
        if p.ndim != 2 or p.shape[1] != 3:
            raise DataFormatError(f"points: expected shape (N, 3), got {p.shape}")
        # Column by column throughout: numpy reduces the short axis of an (N, 3) array ~10x
        # slower than it reduces three (N,) columns. A NaN or inf coordinate makes the sum non-finite.
        valid = np.isfinite(p[:, 0] + p[:, 1] + p[:, 2])
        if not valid.all():
            keep = np.flatnonzero(valid)  # take() copies rows ~4x faster than a boolean mask
            p = p.take(keep, axis=0)
            lab = lab.take(keep) if lab is not None else None
            weights = weights.take(keep, axis=0) if weights is not None else None
        if not len(p):
            return
        # Division (not a multiplication by 1 / size), so the keys equal voxel_keys' exactly.
        scaled = [p[:, j] / self.voxel_size_m for j in range(3)]
        for col in scaled:
            np.floor(col, out=col)
        lo_f, hi_f = [float(col.min()) for col in scaled], [float(col.max()) for col in scaled]
        if min(lo_f) < -_KEY_LIMIT or max(hi_f) > _KEY_LIMIT:
            size = self.voxel_size_m
            raise DataFormatError(f"points: expected |p| / voxel_size_m < 2**31, got coordinates "
                                  f"{min(lo_f) * size:.3g} .. {max(hi_f) * size:.3g} m")
        frame_keys, frame_counts = _aggregate([col.astype(np.int64) for col in scaled],
                                              [int(v) for v in lo_f], [int(v) for v in hi_f], lab, weights, c)
        rows = self._rows_for(frame_keys)
        # Each voxel occurs once in a frame, so a plain fancy-index add is exact (no np.add.at needed).
        self._counts[rows] += frame_counts

    def _rows_for(self, keys: KeyArray) -> NDArray[np.int64]:
        """Rows of the ``(M, 3)`` unique ``keys``, appending the voxels not yet in the map."""
        m = len(keys)
        query = _tensor(keys.astype(np.int32))
        if self._hash is None:
            self._hash = _new_hash_map(max(_INITIAL_CAPACITY, 2 * m))
        rows = np.empty(m, np.int64)
        found = np.zeros(m, bool)
        if self._size:
            buf, mask = self._hash.find(query)
            found = mask.numpy()
            # value_tensor() is a view of the hash map's buffer: read it now, before an insert
            # may reallocate it.
            rows[found] = self._hash.value_tensor().numpy()[buf.numpy()[found].astype(np.int64), 0]
        new = np.flatnonzero(~found)
        if len(new):
            start, end = self._size, self._size + len(new)
            self._reserve(end)
            new_rows = np.arange(start, end, dtype=np.int64)
            self._hash.insert(_tensor(keys[new].astype(np.int32)), _tensor(new_rows[:, None]))
            self._keys[start:end] = keys[new]
            rows[new] = new_rows
            self._size = end
        return rows

    def _reserve(self, rows: int) -> None:
        """Make room for ``rows`` rows (doubling, so n frames cost O(total rows) copies)."""
        if rows <= len(self._keys):
            return
        capacity = max(_INITIAL_CAPACITY, 2 * len(self._keys), rows)
        keys = np.zeros((capacity, 3), np.int64)
        counts = np.zeros((capacity, len(self.classes)))
        keys[: self._size] = self._keys[: self._size]
        counts[: self._size] = self._counts[: self._size]
        self._keys, self._counts = keys, counts
        assert self._hash is not None
        if self._hash.capacity() < capacity:
            # Open3D doubles on its own too; reserving with the rows keeps both in step.
            self._hash.reserve(capacity)

    def probabilities(self, prior_count: float = 0.0) -> FloatArray:
        """``(K, C)`` class probabilities per voxel: eq. 1, with ``prior_count`` pseudo-counts
        added to every class first (0 = the paper); a voxel without any count gets ``1 / C``."""
        n = self.counts + prior_count  # a new array, normalised in place below
        # Column sums instead of n.sum(axis=1): numpy reduces a short last axis slowly.
        total = n[:, 0].copy()
        for j in range(1, n.shape[1]):
            total += n[:, j]
        positive = total > 0
        # One division per voxel, then a multiplication per entry (~25 % faster on 1M voxels).
        n *= np.divide(1.0, total, out=np.zeros_like(total), where=positive)[:, None]
        if not positive.all():
            n[~positive] = 1.0 / len(self.classes)
        return n

    def index_of(self, keys: ArrayLike) -> NDArray[np.int64]:
        """``(M,)`` row of each ``(M, 3)`` key in :attr:`keys`, -1 for voxels not in the map
        (a hash lookup: the cost is that of the query, not of the map)."""
        k = np.asarray(keys, dtype=np.int64).reshape(-1, 3)
        out = np.full(len(k), -1, np.int64)
        if not (len(k) and self._size):
            return out
        assert self._hash is not None
        # Keys outside the int32 range cannot be in the map (integrate refuses them).
        inside = np.flatnonzero(np.all((k >= -_KEY_LIMIT) & (k <= _KEY_LIMIT), axis=1))
        if not len(inside):
            return out
        buf, mask = self._hash.find(_tensor(k[inside].astype(np.int32)))
        hit = mask.numpy()
        out[inside[hit]] = self._hash.value_tensor().numpy()[buf.numpy()[hit].astype(np.int64), 0]
        return out

    def refine(self, traversed_keys: ArrayLike, likelihood: ArrayLike,
               prior_count: float = 0.0) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Eq. 2 over the map: the probabilities (:meth:`probabilities` with ``prior_count``)
        of the voxels among ``(T, 3)`` ``traversed_keys`` (any order, repeats allowed) updated by
        the ``(C,)`` traversal ``likelihood``.

        The traversed keys are looked up in the map's hash, so the cost beyond computing the
        ``(K, C)`` probabilities is that of the ``T`` traversed voxels.

        Returns:
            The refined ``(K, C)`` probabilities and the ``(K,)`` mask of traversed map voxels,
            row for row with :attr:`keys`.
        """
        # Imported here: traversal imports this module (for keys and centres).
        from agrivision.mapping.traversal import bayes_traversal_update

        probs = self.probabilities(prior_count)
        rows = self.index_of(traversed_keys)
        rows = rows[rows >= 0]
        # A repeated key gives the same row twice; both get the same update from the same prior.
        probs[rows] = bayes_traversal_update(probs[rows], likelihood)
        hit = np.zeros(self._size, bool)
        hit[rows] = True
        return probs, hit


def _aggregate(columns: list[NDArray[np.int64]], lo: list[int], hi: list[int], labels: NDArray[np.int64] | None,
               weights: FloatArray | None, c: int) -> tuple[KeyArray, FloatArray]:
    """One frame's point keys (three ``(N,)`` columns, bounding box ``lo .. hi``) reduced to
    its ``(M, 3)`` unique voxel keys and their ``(M, C)`` summed hard-label counts or
    ``weights``."""
    dims = [b - a + 1 for a, b in zip(lo, hi, strict=True)]
    cells = dims[0] * dims[1] * dims[2]  # Python ints: no overflow for a scattered frame
    dense = cells <= 4 * len(columns[0]) + _DENSE_BOX_EXTRA_CELLS
    linear: NDArray[np.int64] | None = None  # the occupied cells' box indices, when packed
    if cells < 2**62:
        cell = ((columns[0] - lo[0]) * dims[1] + (columns[1] - lo[1])) * dims[2] + (columns[2] - lo[2])
        if dense:
            n_cells = cells  # the bounding box is the cell table
        else:
            linear, cell = np.unique(cell, return_inverse=True)
            n_cells = len(linear)
    else:
        # Keys spread over more than 2**62 cells do not pack into one int64: sort the rows.
        unique_keys, cell = np.unique(np.stack(columns, axis=1), axis=0, return_inverse=True)
        cell, n_cells = cell.reshape(-1), len(unique_keys)
    occupied: NDArray[np.int64] | slice = slice(None)
    if labels is not None:
        counts = np.bincount(cell * c + labels, minlength=n_cells * c).reshape(n_cells, c)
        if dense:
            occupied = np.flatnonzero(counts.any(axis=1))
        hist = counts[occupied].astype(np.float64)
    else:
        assert weights is not None
        if dense:
            # A point whose probabilities are all zero still creates its voxel: occupancy is counted.
            occupied = np.flatnonzero(np.bincount(cell, minlength=n_cells))
        hist = np.empty((n_cells, c))
        for j in range(c):
            hist[:, j] = np.bincount(cell, weights=weights[:, j], minlength=n_cells)
        hist = hist[occupied]
    if dense:
        linear = np.asarray(occupied)
    if linear is None:
        return unique_keys, hist
    keys = np.empty((len(linear), 3), np.int64)
    keys[:, 2] = linear % dims[2] + lo[2]
    rest = linear // dims[2]
    keys[:, 1] = rest % dims[1] + lo[1]
    keys[:, 0] = rest // dims[1] + lo[0]
    return keys, hist


def key_index(table: KeyArray, keys: ArrayLike) -> NDArray[np.int64]:
    """Row of each ``(M, 3)`` key in the lexicographically sorted, unique ``(K, 3)`` ``table``
    (as ``np.unique(..., axis=0)`` returns it); -1 where absent. For a map's own keys (which
    are not sorted) use :meth:`LabelVoxelMap.index_of`."""
    k = np.asarray(keys, dtype=np.int64).reshape(-1, 3)
    if not len(table):
        return np.full(len(k), -1, np.int64)
    # Rows as structured scalars compare field by field, i.e. lexicographically and signed.
    dtype = np.dtype([("x", np.int64), ("y", np.int64), ("z", np.int64)])
    rows = np.ascontiguousarray(table, dtype=np.int64).view(dtype).reshape(-1)
    query = np.ascontiguousarray(k).view(dtype).reshape(-1)
    pos = np.minimum(np.searchsorted(rows, query), len(rows) - 1)
    return np.where(rows[pos] == query, pos, -1).astype(np.int64)


__all__ = ["LabelVoxelMap", "key_index", "voxel_keys", "voxel_centres"]
