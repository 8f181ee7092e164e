"""Corridor analysis on hand-drawn worlds (the paper's Sec. IV-A and Fig. 2)."""

from __future__ import annotations

import numpy as np

from primal2.world.corridors import corridors
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.warehouse import generate_warehouse

# A two-ended corridor (10 cells) that leaves an open room at (3, 1) and comes back at (3, 6).
U_TURN = [
    "@@@@@@@@",
    "@......@",
    "@......@",
    "@.@@@@.@",
    "@.@@@@.@",
    "@......@",
    "@@@@@@@@",
]

# Three dead ends meeting at the junction (4, 3): a T.
T_JUNCTION = [
    "@@@@@@@",
    "@@@.@@@",
    "@@@.@@@",
    "@@@.@@@",
    "@.....@",
    "@@@@@@@",
    "@@@@@@@",
]

OPEN_ROOM = [
    "@@@@@@",
    "@....@",
    "@....@",
    "@....@",
    "@....@",
    "@@@@@@",
]


def cells(mask: np.ndarray) -> list[list[int]]:
    return np.argwhere(mask).tolist()


def test_two_ended_corridor():
    g = Grid.from_strings(U_TURN)
    c = corridors(g)
    assert c.num_corridors == 1
    path = [[3, 1], [4, 1], [5, 1], [5, 2], [5, 3], [5, 4], [5, 5], [5, 6], [4, 6], [3, 6]]
    # Ordered from endpoint A (the lower flat index) to endpoint B.
    assert c.corridor_cells(0).tolist() == path
    for i, (r, col) in enumerate(path):
        assert c.corridor_id[r, col] == 0 and c.index[r, col] == i
    assert (c.corridor_id >= 0).sum() == 10 and (c.index >= 0).sum() == 10
    assert c.length.tolist() == [10] and c.num_endpoints.tolist() == [2]
    assert c.endpoint_a.tolist() == [[3, 1]] and c.endpoint_b.tolist() == [[3, 6]]
    assert c.decision_a.tolist() == [[2, 1]] and c.decision_b.tolist() == [[2, 6]]
    assert c.tip.tolist() == [[-1, -1]] and not c.dead_end[0]
    assert cells(c.is_endpoint) == [[3, 1], [3, 6]]
    assert cells(c.is_decision_point) == [[2, 1], [2, 6]]
    assert not c.is_tip.any()
    assert c.stopping_points.tolist() == [[[3, 1], [3, 6]]]
    # Delta maps: x = column, y = row, own endpoint minus the other, only at endpoints.
    assert c.delta_x[3, 1] == -5 and c.delta_x[3, 6] == 5
    assert c.delta_y[3, 1] == 0 and c.delta_y[3, 6] == 0
    assert np.count_nonzero(c.delta_x) == 2 and np.count_nonzero(c.delta_y) == 0
    # The room's corner (1, 1) has two free neighbours but is a lone cell, not a corridor.
    assert g.degree[1, 1] == 2 and c.corridor_id[1, 1] == -1
    assert c.inside(np.array([[5, 3], [1, 1], [-1, 0], [9, 9]])).tolist() == [0, -1, -1, -1]


def test_t_junction_of_dead_ends():
    g = Grid.from_strings(T_JUNCTION)
    c = corridors(g)
    assert c.num_corridors == 3
    # Corridor ids follow the raster order of their first cell.
    assert c.corridor_cells(0).tolist() == [[3, 3], [2, 3], [1, 3]]
    assert c.corridor_cells(1).tolist() == [[4, 2], [4, 1]]
    assert c.corridor_cells(2).tolist() == [[4, 4], [4, 5]]
    assert c.num_endpoints.tolist() == [1, 1, 1] and c.dead_end.all()
    assert c.endpoint_a.tolist() == [[3, 3], [4, 2], [4, 4]]
    assert (c.endpoint_b == -1).all() and (c.decision_b == -1).all()
    assert c.decision_a.tolist() == [[4, 3]] * 3
    assert c.tip.tolist() == [[1, 3], [4, 1], [4, 5]]
    assert cells(c.is_decision_point) == [[4, 3]]
    assert cells(c.is_tip) == [[1, 3], [4, 1], [4, 5]]
    assert cells(c.is_endpoint) == [[3, 3], [4, 2], [4, 4]]
    # Dead ends have zero deltas.
    assert not c.delta_x.any() and not c.delta_y.any()
    assert c.corridor_id[4, 3] == -1


def test_t_junction_of_through_corridors():
    # Three two-ended corridors meet at the junction (5, 4).
    g = Grid.from_strings(
        [
            "@@@@@@@@@",
            "@@@...@@@",
            "@@@...@@@",
            "@@@@.@@@@",
            "@@@@.@@@@",
            "@@.....@@",
            "@..@@@..@",
            "@..@@@..@",
            "@@@@@@@@@",
        ]
    )
    c = corridors(g)
    assert g.degree[5, 4] == 3 and c.is_decision_point[5, 4] and c.corridor_id[5, 4] == -1
    up, left, right = c.corridor_id[3, 4], c.corridor_id[5, 3], c.corridor_id[5, 5]
    assert len({up, left, right}) == 3 and min(up, left, right) >= 0
    assert c.corridor_cells(up).tolist() == [[3, 4], [4, 4]]
    assert c.decision_a[up].tolist() == [2, 4] and c.decision_b[up].tolist() == [5, 4]
    assert c.corridor_cells(left).tolist() == [[5, 2], [5, 3]]
    assert c.decision_a[left].tolist() == [6, 2] and c.decision_b[left].tolist() == [5, 4]
    assert c.corridor_cells(right).tolist() == [[5, 5], [5, 6]]
    assert c.decision_a[right].tolist() == [5, 4] and c.decision_b[right].tolist() == [6, 6]
    assert (c.num_endpoints[[up, left, right]] == 2).all()
    assert (c.delta_x[3, 4], c.delta_y[3, 4], c.delta_x[4, 4], c.delta_y[4, 4]) == (0, -1, 0, 1)
    assert (c.delta_x[5, 2], c.delta_y[5, 2], c.delta_x[5, 3], c.delta_y[5, 3]) == (-1, 0, 1, 0)
    assert (c.delta_x[5, 5], c.delta_x[5, 6]) == (-1, 1)
    # The 2x2 room's three cells other than (6, 2) form a corridor around it, both ends at (6, 2).
    cap = c.corridor_id[6, 1]
    assert c.corridor_cells(cap).tolist() == [[6, 1], [7, 1], [7, 2]]
    assert c.decision_a[cap].tolist() == [6, 2] and c.decision_b[cap].tolist() == [6, 2]


def test_no_corridors():
    g = Grid.from_strings(OPEN_ROOM)
    c = corridors(g)
    assert c.num_corridors == 0
    assert c.cells.shape == (0, 2) and c.offsets.tolist() == [0]
    assert (c.corridor_id == -1).all() and not c.is_endpoint.any()
    assert not c.delta_x.any() and not c.delta_y.any()


def test_isolated_runs_and_loops_have_no_endpoints():
    g = Grid.from_strings(
        [
            "@@@@@@@@@",
            "@..@...@@",
            "@@@@.@.@@",
            "@@@@...@@",
            "@@@@@@@@@",
        ]
    )
    c = corridors(g)
    pocket, ring = c.corridor_id[1, 1], c.corridor_id[1, 4]
    assert pocket >= 0 and ring >= 0 and pocket != ring
    assert c.num_endpoints[pocket] == 0 and c.num_endpoints[ring] == 0
    assert c.length[pocket] == 2 and c.length[ring] == 8
    assert (c.tip[[pocket, ring]] == -1).all() and not c.is_endpoint.any()
    # The ring is walked in order: consecutive cells are neighbours.
    ring_cells = c.corridor_cells(ring)
    steps = np.abs(np.diff(ring_cells, axis=0)).sum(axis=1)
    assert (steps == 1).all()


def test_loop_with_a_shared_decision_point():
    g = Grid.from_strings(
        [
            "@@@@@@@",
            "@.....@",
            "@.@@@.@",
            "@.@@@.@",
            "@.@.@.@",
            "@.....@",
            "@@@@@@@",
        ]
    )
    c = corridors(g)
    loop, stub = c.corridor_id[5, 2], c.corridor_id[4, 3]
    assert c.endpoint_a[loop].tolist() == [5, 2] and c.endpoint_b[loop].tolist() == [5, 4]
    assert c.decision_a[loop].tolist() == [5, 3] and c.decision_b[loop].tolist() == [5, 3]
    assert c.length[loop] == 15 and c.delta_x[5, 2] == -2 and c.delta_x[5, 4] == 2
    # (4, 3) alone is a dead end of a single cell, which is open space, not a corridor.
    assert stub == -1


def test_warehouse_gaps_and_aisles():
    g = generate_warehouse()
    c = corridors(g)
    # 20 shelf rows x 9 two-cell gaps, and 21 aisle rows x 10 one-wide aisle segments.
    assert c.num_corridors == 390
    assert sorted(set(c.length.tolist())) == [2, 10]
    assert (c.length == 2).sum() == 180 and (c.length == 10).sum() == 210
    assert (c.num_endpoints == 2).all()
    gap = c.corridor_id[2, 36]
    assert c.corridor_cells(gap).tolist() == [[2, 36], [3, 36]]
    assert c.decision_a[gap].tolist() == [1, 36] and c.decision_b[gap].tolist() == [4, 36]
    assert c.delta_y[2, 36] == -1 and c.delta_y[3, 36] == 1 and c.delta_x[2, 36] == 0
    aisle = c.corridor_id[1, 30]
    assert c.corridor_cells(aisle)[[0, -1]].tolist() == [[1, 26], [1, 35]]
    assert c.decision_a[aisle].tolist() == [1, 25] and c.decision_b[aisle].tolist() == [1, 36]
    assert c.delta_x[1, 26] == -9 and c.delta_x[1, 35] == 9
    # The margins are open space.
    assert (c.corridor_id[1:-1, 1:25] == -1).all()


def test_corridor_invariants_on_random_mazes():
    for seed in range(4):
        g = generate_maze(30, 0.5, 12, seed=seed)
        c = corridors(g)
        cid = c.corridor_id
        inside = cid >= 0
        assert (g.degree[inside] <= 2).all() and (g.degree[inside] >= 1).all()
        assert c.offsets[-1] == c.cells.shape[0] == inside.sum()
        for k in range(c.num_corridors):
            run = c.corridor_cells(k)
            assert (cid[run[:, 0], run[:, 1]] == k).all()
            assert c.index[run[:, 0], run[:, 1]].tolist() == list(range(len(run)))
            if len(run) > 1:
                assert (np.abs(np.diff(run, axis=0)).sum(axis=1) == 1).all()
            for end, dec in (
                (c.endpoint_a[k], c.decision_a[k]),
                (c.endpoint_b[k], c.decision_b[k]),
            ):
                if end[0] >= 0:
                    assert np.abs(end - dec).sum() == 1
                    assert g.degree[tuple(dec)] >= 3 and cid[tuple(dec)] == -1
            if c.num_endpoints[k] == 2:
                a, b = c.endpoint_a[k], c.endpoint_b[k]
                assert c.delta_x[tuple(a)] == a[1] - b[1] and c.delta_y[tuple(a)] == a[0] - b[0]
        # Deltas only at endpoints, blocking candidates only at endpoints.
        assert not (c.delta_x[~c.is_endpoint]).any() and not (c.delta_y[~c.is_endpoint]).any()
