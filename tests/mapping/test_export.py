"""PLY export of the labelled voxel map and of labelled point clouds, read back with
agrivision.io.ply.read_ply."""

from __future__ import annotations

import numpy as np
import pytest

from agrivision.errors import DataFormatError
from agrivision.io.ply import read_ply
from agrivision.mapping.export import (
    CLASS_COLOURS,
    FALLBACK_PALETTE,
    class_palette,
    write_cloud_ply,
    write_map_ply,
)
from agrivision.mapping.voxels import LabelVoxelMap, voxel_centres

CLASSES = ("building", "tree", "pavement")


def _map() -> LabelVoxelMap:
    m = LabelVoxelMap(0.2, CLASSES)
    # (0,0,0): 3 tree + 1 building; (2,0,-1): 2 pavement; (-1,3,0): 1 building.
    pts = voxel_centres([[0, 0, 0]] * 4 + [[2, 0, -1]] * 2 + [[-1, 3, 0]], 0.2)
    m.integrate(pts, labels=[1, 1, 1, 0, 2, 2, 0])
    return m


@pytest.mark.parametrize("binary", [True, False])
def test_map_round_trip(tmp_path, binary):
    m = _map()
    path = tmp_path / "map.ply"
    write_map_ply(path, m, binary=binary)
    got = read_ply(path)
    assert set(got) == {"points", "class", "prob_building", "prob_tree", "prob_pavement", "colors", "count"}
    np.testing.assert_allclose(got["points"], voxel_centres(m.keys, 0.2))
    rows = m.index_of([[0, 0, 0], [2, 0, -1], [-1, 3, 0]])
    assert got["class"][rows].tolist() == [1, 2, 0] and got["class"].dtype == np.uint8
    np.testing.assert_allclose(got["prob_tree"][rows], [0.75, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(got["prob_building"][rows], [0.25, 0.0, 1.0], rtol=1e-6)
    assert got["colors"][rows].tolist() == [list(CLASS_COLOURS[c]) for c in ("tree", "pavement", "building")]
    assert got["count"][rows].tolist() == [4.0, 2.0, 1.0]


def test_map_with_refined_probabilities_and_own_colours(tmp_path):
    m = _map()
    probs, _ = m.refine([[2, 0, -1]], (0.05, 0.6, 0.05), prior_count=1.0)
    write_map_ply(tmp_path / "refined.ply", m, probabilities=probs, class_colours={"tree": (0, 255, 0)})
    got = read_ply(tmp_path / "refined.ply")
    row = m.index_of([[2, 0, -1]])[0]
    assert got["class"][row] == 1  # (1, 1, 3) / 5 prior, x (0.05, 0.6, 0.05): tree
    np.testing.assert_allclose(got["prob_tree"][row], 0.6 / (0.05 + 0.6 + 0.15), rtol=1e-6)
    assert got["colors"][row].tolist() == [0, 255, 0]
    with pytest.raises(DataFormatError, match=r"probabilities: expected shape \(3, 3\)"):
        write_map_ply(tmp_path / "bad.ply", m, probabilities=probs[:2])
    with pytest.raises(DataFormatError, match="class_colours"):
        write_map_ply(tmp_path / "bad.ply", m, class_colours={"tree": (0, 300, 0)})
    empty = LabelVoxelMap(0.2, CLASSES)
    write_map_ply(tmp_path / "empty.ply", empty)
    assert read_ply(tmp_path / "empty.ply")["points"].shape == (0, 3)


def test_cloud_round_trip_and_fallback_colours(tmp_path):
    classes = ("tree", "stem", "sky")
    pts = np.array([[0.0, 1.0, 2.0], [np.nan, 0.0, 0.0], [3.0, 4.0, 5.0], [1.0, 1.0, 1.0]])
    write_cloud_ply(tmp_path / "cloud.ply", pts, np.array([0, 1, 1, 2]), classes)
    got = read_ply(tmp_path / "cloud.ply")
    np.testing.assert_array_equal(got["points"], pts[[0, 2, 3]])  # the NaN point is left out
    assert got["class"].tolist() == [0, 1, 2]
    # Known classes keep their colour; the others take the fallback palette in turn.
    assert got["colors"].tolist() == [list(CLASS_COLOURS["tree"]), list(FALLBACK_PALETTE[0]),
                                      list(FALLBACK_PALETTE[1])]
    assert class_palette(("a",) * 9)[7].tolist() == list(FALLBACK_PALETTE[0])
    with pytest.raises(DataFormatError, match="labels: expected class indices 0..2"):
        write_cloud_ply(tmp_path / "bad.ply", pts, np.array([0, 1, 1, 3]), classes)
    with pytest.raises(DataFormatError, match=r"labels: expected shape \(4,\)"):
        write_cloud_ply(tmp_path / "bad.ply", pts, np.array([0, 1]), classes)
    assert not (tmp_path / "bad.ply").exists()
