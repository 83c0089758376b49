"""Cost map from labelled voxels and the planner on it, on hand-made greenhouse aisles with
known cells: walls lethal, plants costed, the occupancy baseline blocking what the semantic
map lets through, and the map_server round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrivision.config import AgrivisionConfig, CostMapConfig
from agrivision.errors import ConfigError, DataFormatError, PlanningError
from agrivision.io.occupancy import read_occupancy_map
from agrivision.io.paths import read_path_csv, write_path_csv
from agrivision.mapping.costmap import (
    CostMap,
    cost_map_from_voxels,
    inflate_lethal,
    occupancy_cost_map,
    plant_grey_levels,
)
from agrivision.mapping.planning import path_cells_in, plan_path
from agrivision.mapping.voxels import voxel_keys

CLASSES = ("building", "tree", "pavement")
BUILDING, PAVEMENT = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
NO_INFLATION = CostMapConfig(inflation_m=0.0)
SQRT2 = math.sqrt(2.0)


def tree(p: float) -> tuple[float, float, float]:
    return ((1.0 - p) / 2.0, p, (1.0 - p) / 2.0)


def aisle(layout: list[str], tree_p: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """Voxel keys and probabilities of a 0.2 m greenhouse drawn top (largest y) row first.

    Every drawn column has a pavement voxel at key z 0 (centre 0.1 m, below the 0.2 m
    clearance); '#' adds building voxels at z 1 .. 4 (0.3 .. 0.9 m), 'T' tree voxels with
    P(tree) = tree_p at z 1 .. 3; ' ' is an unobserved column. Column x = key x, row y = key y.
    """
    keys, probs = [], []
    for i, line in enumerate(layout):
        y = len(layout) - 1 - i
        for x, char in enumerate(line):
            if char == " ":
                continue
            keys.append((x, y, 0))
            probs.append(PAVEMENT)
            for z in range(1, 5 if char == "#" else 4 if char == "T" else 1):
                keys.append((x, y, z))
                probs.append(BUILDING if char == "#" else tree(tree_p))
    return np.array(keys, np.int64), np.array(probs)


def semantic(layout: list[str], config: CostMapConfig = NO_INFLATION, tree_p: float = 0.9) -> CostMap:
    keys, probs = aisle(layout, tree_p)
    return cost_map_from_voxels(keys, probs, CLASSES, 0.2, config)


WALL_ACROSS = ["#######",
               "...#...",
               "...#...",
               "...#...",
               "#######"]
WALL_WITH_GAP = ["#######",
                 "...#...",
                 "...#...",
                 ".......",
                 "#######"]
START, GOAL = (0.1, 0.5), (1.3, 0.5)  # cells (row 2, col 0) and (row 2, col 6)


def test_wall_across_the_aisle_is_lethal():
    cm = semantic(WALL_ACROSS)
    assert cm.shape == (5, 7) and cm.origin_xy == (0.0, 0.0) and cm.resolution_m == 0.2
    assert np.all(np.isinf(cm.cost[1:4, 3])) and np.all(np.isinf(cm.cost[[0, 4]]))
    assert np.all(cm.cost[1:4, [0, 1, 2, 4, 5, 6]] == 0.0)
    np.testing.assert_array_equal(cm.structure, np.isinf(cm.cost))
    # Inflated by the robot's half-width (0.25 m: the 4-neighbours at 0.2 m, not the diagonals
    # at 0.28 m) only the aisle's middle row away from the wall stays free.
    inflated = semantic(WALL_ACROSS, CostMapConfig())
    free = sorted(zip(*np.nonzero(inflated.cost == 0.0), strict=True))
    assert free == [(2, 0), (2, 1), (2, 5), (2, 6)]
    np.testing.assert_array_equal(inflated.structure, cm.structure)  # structure before inflation


def test_column_rules_known_values():
    cfg = NO_INFLATION
    keys = np.array([
        (0, 0, 0), (0, 0, 1), (0, 0, 2),  # floor + two tree voxels: P(tree) 0.6 and 0.9
        (1, 0, 0), (1, 0, 4),  # floor + a building voxel at 0.9 m, above the robot: free
        (2, 0, -1), (2, 0, 0),  # floor at -0.1 m + building bump at 0.1 m, below the clearance: free
        (3, 0, 0),  # only a low building voxel, no floor seen: unknown
        (4, 0, 5),  # only the roof: unknown
        (5, 0, 0), (5, 0, 2),  # floor + a tree / building tie at 0.5 m: lethal (conservative)
        (6, 0, 0), (6, 0, 1),  # floor + pavement at 0.3 m (a labelling slip on a flat floor): free
        # (7, 0): no voxel at all: unknown
        (8, 0, 0),
    ])
    probs = np.array([PAVEMENT, tree(0.6), tree(0.9), PAVEMENT, BUILDING, PAVEMENT, BUILDING, BUILDING,
                      BUILDING, PAVEMENT, (0.5, 0.5, 0.0), PAVEMENT, PAVEMENT, PAVEMENT])
    cm = cost_map_from_voxels(keys, probs, CLASSES, 0.2, cfg)
    # The column takes its highest cost: 0.1 + 0.9 (1 - 0.6) = 0.46.
    expected = [0.46, 0.0, 0.0, np.nan, np.nan, np.inf, 0.0, np.nan, 0.0]
    np.testing.assert_allclose(cm.cost[0], expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(cm.structure[0], [0, 0, 0, 0, 0, 1, 0, 0, 0])
    # With the floor 0.25 m up the 0.3 m tree voxel becomes a bump below the clearance: only the
    # 0.5 m one (P(tree) 0.9) is in the band.
    raised = cost_map_from_voxels(keys, probs, CLASSES, 0.2, cfg, floor_z_m=0.25)
    assert raised.cost[0, 0] == pytest.approx(0.1 + 0.9 * 0.1)


def test_inflation_radius_centre_to_centre():
    cost = np.zeros((5, 5))
    cost[2, 2] = np.inf
    assert np.isinf(inflate_lethal(cost, 0.2, 0.25)).sum() == 5  # the cross
    assert np.isinf(inflate_lethal(cost, 0.2, 0.3)).sum() == 9  # and the diagonals (0.283 m)
    assert np.isinf(inflate_lethal(cost, 0.2, 0.4)).sum() == 13  # and 2 cells out (exactly 0.4 m)
    assert np.isinf(inflate_lethal(cost, 0.2, 0.0)).sum() == 1


def test_cells_and_world_coordinates():
    cm = CostMap(np.zeros((3, 4)), 0.2, (-1.0, 2.0))
    np.testing.assert_array_equal(cm.world_to_cell([-0.9, 2.5]), [2, 0])
    np.testing.assert_array_equal(cm.world_to_cell([[-1.0, 2.0], [-0.21, 2.59]]), [[0, 0], [2, 3]])
    np.testing.assert_allclose(cm.cell_to_world([[2, 0], [0, 3]]), [[-0.9, 2.5], [-0.3, 2.1]])
    np.testing.assert_array_equal(cm.contains([[0, 0], [3, 0], [0, -1], [2, 3]]), [True, False, False, True])


def test_occupancy_image_round_trip(tmp_path):
    cost = np.array([[0.0, 0.46, np.inf], [np.nan, 0.999, 0.001]])
    cm = CostMap(cost, 0.2, (-1.0, 2.0))
    levels = plant_grey_levels()
    assert (levels[0], levels[-1], len(levels)) == (204, 90, 115)
    image = cm.to_occupancy_image()
    # Row 0 of the image is the top (cost row 1); 0.46 -> level floor(0.46 * 115) = 52 -> 152.
    np.testing.assert_array_equal(image, [[205, 90, 204], [254, 152, 0]])
    cm.write_occupancy(tmp_path / "cost.yaml")
    occ = read_occupancy_map(tmp_path / "cost.yaml")
    assert occ.resolution_m == 0.2 and occ.origin == (-1.0, 2.0, 0.0) and occ.mode == "scale"
    np.testing.assert_array_equal(occ.image, image)
    # map_server 'scale' reading rises with the cost: free 0, plants 1 .. 99, lethal 100.
    np.testing.assert_array_equal(occ.map_server_values(y_up=True), [[0, 45, 100], [1, 98, 1]])
    back = CostMap.from_occupancy(occ)
    assert back.origin_xy == (-1.0, 2.0) and back.shape == (2, 3)
    special = ~np.isfinite(cost) | (cost == 0)
    np.testing.assert_array_equal(back.cost[special], cost[special])  # free, lethal, unknown exact
    plant = ~special
    assert np.all(np.abs(back.cost[plant] - cost[plant]) <= 0.5 / 115)  # quantisation only
    assert np.all((back.cost[plant] > 0) & (back.cost[plant] < 1))


def test_planner_avoids_the_wall_through_the_gap(tmp_path):
    cm = semantic(WALL_WITH_GAP)
    path = plan_path(cm, START, GOAL, NO_INFLATION)
    assert tuple(path.cells[0]) == (2, 0) and tuple(path.cells[-1]) == (2, 6)
    assert (1, 3) in {tuple(c) for c in path.cells}  # the gap
    assert np.all(np.isfinite(cm.cost[path.cells[:, 0], path.cells[:, 1]]))
    assert path_cells_in(path, cm) == 0
    # 6 columns to cross, down to row 1 and back: 4 axial + 2 diagonal moves of 0.2 m cells.
    assert path.cost == pytest.approx(0.2 * (4 + 2 * SQRT2))
    assert path.length_m == pytest.approx(0.2 * (4 + 2 * SQRT2))
    np.testing.assert_allclose(path.xy[[0, -1]], [[0.1, 0.5], [1.3, 0.5]])
    write_path_csv(tmp_path / "path.csv", path)
    np.testing.assert_array_equal(read_path_csv(tmp_path / "path.csv"), path.xy)


def test_planner_pushes_through_plants_only_way():
    layout = WALL_WITH_GAP[:3] + ["...T..."] + WALL_WITH_GAP[4:]
    cm = semantic(layout)
    assert cm.cost[1, 3] == pytest.approx(0.19)  # 0.1 + 0.9 (1 - 0.9)
    path = plan_path(cm, START, GOAL, NO_INFLATION)
    assert (1, 3) in {tuple(c) for c in path.cells}
    plant_cell = 1 + 4.0 * 0.19  # planner cost per cell length
    assert path.cost == pytest.approx(0.2 * (2 * SQRT2 + 2 + 2 * (1 + plant_cell) / 2))
    assert path.length_m == pytest.approx(0.2 * (4 + 2 * SQRT2))


def test_planner_detours_around_a_dear_plant_but_not_a_cheap_one():
    layout = ["#######",
              ".......",
              "...T...",
              ".......",
              "#######"]
    # P(tree) 0.5: cost 0.55, cell 3.2; straight through adds 2 x 1.1 cells, the detour 2 (sqrt 2 - 1).
    dear = plan_path(semantic(layout, tree_p=0.5), START, GOAL, NO_INFLATION)
    assert (2, 3) not in {tuple(c) for c in dear.cells}
    assert dear.cost == pytest.approx(0.2 * (4 + 2 * SQRT2))
    # P(tree) 1: cost 0.1, cell 1.4; straight through adds only 2 x 0.2 cells.
    cheap = plan_path(semantic(layout, tree_p=1.0), START, GOAL, NO_INFLATION)
    assert [tuple(c) for c in cheap.cells] == [(2, c) for c in range(7)]
    assert cheap.cost == pytest.approx(0.2 * (4 + 2 * 1.2)) and cheap.length_m == pytest.approx(1.2)


def test_occupancy_baseline_blocks_the_plant_aisle_the_semantic_map_opens():
    layout = ["#######",
              "...T...",
              "...T...",
              "...T...",
              "#######"]
    keys, probs = aisle(layout)
    baseline = occupancy_cost_map(keys, 0.2, NO_INFLATION)
    assert np.all(np.isinf(baseline.cost[1:4, 3])) and baseline.structure is None
    with pytest.raises(PlanningError, match="no path from start"):
        plan_path(baseline, START, GOAL, NO_INFLATION)
    sem = cost_map_from_voxels(keys, probs, CLASSES, 0.2, NO_INFLATION)
    path = plan_path(sem, START, GOAL, NO_INFLATION)
    assert [tuple(c) for c in path.cells] == [(2, c) for c in range(7)]
    assert path_cells_in(path, sem) == 0 and path_cells_in(path, baseline, np.isinf(baseline.cost)) == 1


def test_planning_errors():
    cm = semantic(["#######",
                   "... ...",
                   "#######"])
    cfg = NO_INFLATION
    with pytest.raises(PlanningError, match=r"start \(0\.700, 0\.500\) m: in a lethal cell \(row 2, col 3\)"):
        plan_path(cm, (0.7, 0.5), (0.1, 0.3), cfg)
    outside = r"goal \(-1\.000, 0\.300\) m: outside the cost map \(x 0\.00 \.\. 1\.40 m, y 0\.00 \.\. 0\.60 m\)"
    with pytest.raises(PlanningError, match=outside):
        plan_path(cm, (0.1, 0.3), (-1.0, 0.3), cfg)
    with pytest.raises(PlanningError, match=r"goal .*: in an unknown cell"):
        plan_path(cm, (0.1, 0.3), (0.7, 0.3), cfg)
    with pytest.raises(PlanningError, match="no path from start"):
        plan_path(cm, (0.1, 0.3), (1.3, 0.3), cfg)
    with pytest.raises(PlanningError, match="expected finite world x, y"):
        plan_path(cm, (np.nan, 0.3), (1.3, 0.3), cfg)
    # Unknown cells as free floor: straight through the unobserved column.
    optimistic = CostMapConfig(inflation_m=0.0, unknown_is_lethal=False)
    assert len(plan_path(cm, (0.1, 0.3), (1.3, 0.3), optimistic).cells) == 7


def test_points_to_cost_map_and_config_checks():
    # Keys as LabelVoxelMap makes them (floor(p / size)); its integrate() is not called here
    # because it imports Open3D (~1 s).
    floor = [[x + 0.1, 0.1, 0.05] for x in (0.0, 0.2, 0.4)]
    keys = voxel_keys(floor + [[0.25, 0.1, 0.45]], 0.2)
    probs = np.array([PAVEMENT, PAVEMENT, PAVEMENT, BUILDING])
    cm = cost_map_from_voxels(keys, probs, CLASSES, 0.2,
                              AgrivisionConfig().cost_map.model_copy(update={"inflation_m": 0.0}))
    np.testing.assert_array_equal(cm.cost, [[0.0, np.inf, 0.0]])
    with pytest.raises(ConfigError, match=r"cost_map.plant_classes: 'shrub' is not one of the map's classes"):
        cost_map_from_voxels(keys, probs, CLASSES, 0.2, CostMapConfig(plant_classes=("shrub",)))
    with pytest.raises(ValueError, match="a class has two roles"):
        CostMapConfig(plant_classes=("tree", "building"))
    with pytest.raises(DataFormatError, match=r"probabilities: expected shape \(4, 3\)"):
        cost_map_from_voxels(keys, np.zeros((4, 2)), CLASSES, 0.2, NO_INFLATION)
    with pytest.raises(DataFormatError, match="finite costs in"):
        CostMap(np.full((1, 1), 2.0), 0.2, (0.0, 0.0))
