"""The static grid: parsing, the move graph, components and the BFS distance fields."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from scipy.sparse import csgraph, csr_matrix

from primal2.world.distance import bound_cache, distance_fields
from primal2.world.grid import ACTION_DELTAS, OPPOSITE_ACTION, Grid
from primal2.world.maze import generate_maze

ROOM = [
    "@@@@@@",
    "@....@",
    "@.@@.@",
    "@....@",
    "@@@.@@",
    "@@@.@@",
]


def bfs(grid: Grid, goal: tuple[int, int]) -> np.ndarray:
    """An independent plain-Python BFS oracle: ``(H, W)`` int64, -1 where unreachable."""
    d = np.full(grid.shape, -1, dtype=np.int64)
    if grid.obstacles[goal]:
        return d
    d[goal] = 0
    q = deque([goal])
    while q:
        r, c = q.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < grid.height and 0 <= cc < grid.width:
                if not grid.obstacles[rr, cc] and d[rr, cc] < 0:
                    d[rr, cc] = d[r, c] + 1
                    q.append((rr, cc))
    return d


def test_from_strings_and_back():
    g = Grid.from_strings(ROOM, name="room")
    assert g.shape == (6, 6) and g.num_cells == 36
    assert g.to_strings() == ROOM
    assert g.num_free == 12
    assert g.obstacle_fraction == pytest.approx(24 / 36)
    # Every blocked character counts as an obstacle, and G as free.
    g2 = Grid.from_strings(["@OTSW#", ".G...."])
    assert g2.obstacles[0].all() and not g2.obstacles[1].any()


@pytest.mark.parametrize(
    ("rows", "needle"),
    [
        (["...", ".."], "row 1 has 2 cells, expected 3"),
        (["...", ".x."], "unknown character 'x' at row 1, col 1"),
        ([], "no rows"),
    ],
)
def test_from_strings_errors(rows, needle):
    with pytest.raises(ValueError, match=needle):
        Grid.from_strings(rows)


def test_flat_unflat_in_bounds_is_free():
    g = Grid.from_strings(ROOM)
    rc = np.array([[0, 0], [1, 1], [5, 3], [2, 4]])
    flat = g.flat(rc)
    assert flat.tolist() == [0, 7, 33, 16]
    assert g.unflat(flat).tolist() == rc.tolist()
    assert g.in_bounds(np.array([[-1, 0], [0, 6], [5, 5], [6, 0]])).tolist() == [
        False,
        False,
        True,
        False,
    ]
    assert g.is_free(np.array([[-1, 0], [1, 1], [2, 2], [5, 3], [9, 9]])).tolist() == [
        False,
        True,
        False,
        True,
        False,
    ]


def test_neighbors_and_move_table():
    g = Grid.from_strings(ROOM)
    nb = g.neighbors
    assert nb.shape == (36, 5) and nb.dtype == np.int64
    # (1, 1): stay itself, up wall, down (2, 1), left wall, right (1, 2).
    assert nb[g.flat(np.array([1, 1]))].tolist() == [7, -1, 13, -1, 8]
    # (5, 3) on the bottom row: down is off the map.
    assert nb[g.flat(np.array([5, 3]))].tolist() == [33, 27, -1, -1, -1]
    # Blocked cells have all -1.
    assert (nb[g.obstacles.ravel()] == -1).all()
    # The move table stays put where the move is blocked.
    mt = g.move_table
    assert mt[7].tolist() == [7, 7, 13, 7, 8]
    # Free moves agree with ACTION_DELTAS; every move is undone by its opposite action.
    for cell in g.free_flat:
        for a in range(1, 5):
            tgt = nb[cell, a]
            if tgt >= 0:
                assert (g.unflat(tgt) - g.unflat(cell)).tolist() == ACTION_DELTAS[a].tolist()
                assert nb[tgt, OPPOSITE_ACTION[a]] == cell
    with pytest.raises(ValueError):
        nb[0, 0] = 1  # read only


def test_neighbors_at_map_bounds_without_walls():
    g = Grid.from_strings(["...", "..."])
    nb = g.neighbors
    assert nb[0].tolist() == [0, -1, 3, -1, 1]
    assert nb[5].tolist() == [5, 2, -1, 4, -1]


def test_degree_and_components():
    g = Grid.from_strings(ROOM)
    expect = np.array(
        [
            [0, 0, 0, 0, 0, 0],
            [0, 2, 2, 2, 2, 0],
            [0, 2, 0, 0, 2, 0],
            [0, 2, 2, 3, 2, 0],
            [0, 0, 0, 2, 0, 0],
            [0, 0, 0, 1, 0, 0],
        ]
    )
    assert g.degree.tolist() == expect.tolist()
    two = Grid.from_strings(["..@..", "..@.@", "@@@.."])
    assert two.num_components == 2
    comp = two.components
    assert comp[0, 0] == comp[1, 1] and comp[0, 3] == comp[2, 4]
    assert comp[0, 0] != comp[0, 3]
    assert (comp[two.obstacles] == -1).all()
    assert sorted(two.component_sizes.tolist()) == [4, 5]


def test_distance_fields_match_bfs_oracle():
    g = generate_maze(12, 0.4, 4, seed=3)
    goals = g.free_flat[:: max(1, g.num_free // 7)][:7]
    for goal in goals:
        ref = bfs(g, tuple(g.unflat(goal)))
        got = distance_fields(g).field(int(goal)).astype(np.int64)
        got[got == distance_fields(g).unreachable] = -1
        assert (got == ref).all()


def test_distance_fields_match_scipy():
    g = generate_maze(20, 0.3, 6, seed=1)
    free = g.free_flat
    nb = g.neighbors[free, 1:]
    index = np.full(g.num_cells, -1)
    index[free] = np.arange(free.size)
    rows = np.repeat(np.arange(free.size), 4)
    cols = index[np.maximum(nb.ravel(), 0)]
    ok = nb.ravel() >= 0
    adj = csr_matrix((np.ones(ok.sum()), (rows[ok], cols[ok])), shape=(free.size, free.size))
    src = np.array([0, free.size // 2, free.size - 1])
    ref = csgraph.shortest_path(adj, unweighted=True, indices=src)
    got = distance_fields(g).compute(free[src])[:, free].astype(np.float64)
    got[got == distance_fields(g).unreachable] = np.inf
    assert (got == ref).all()


def test_unreachable_and_lookup():
    g = Grid.from_strings(["..@..", "..@..", "..@.."])
    df = distance_fields(g)
    assert df.dtype == np.uint16 and df.unreachable == 65535
    goal = int(g.flat(np.array([0, 0])))
    f = df.field(goal)
    assert f[2, 1] == 3 and f[0, 3] == df.unreachable and f[0, 2] == df.unreachable
    goals = g.flat(np.array([[0, 0], [0, 4]]))
    cells = g.flat(np.array([[[1, 1], [0, 4]], [[2, 3], [0, 0]]]))
    assert df.lookup(goals, cells).tolist() == [[2, 65535], [3, 65535]]
    with pytest.raises(ValueError, match=r"goal cell \(0, 2\) is not a free cell"):
        df.slots(np.array([2]))


def test_distance_cache_is_lru_and_bounded():
    g = generate_maze(10, 0.2, 3, seed=0)
    row = g.num_cells * 2
    bound_cache(g, 4 * row)
    df = distance_fields(g)
    free = g.free_flat
    df.slots(free[:4])
    assert df.capacity == 4 and df.computed == 4
    df.slots(free[:2])  # touch the first two: the others become the oldest
    df.slots(free[4:6])  # evicts free[2], free[3]
    assert df.capacity == 4 and df.computed == 6
    df.slots(free[:2])  # still cached
    assert df.computed == 6
    df.slots(free[2:3])  # was evicted: recomputed
    assert df.computed == 7
    # A single request larger than the bound grows the table to its working set, correctly.
    slots = df.slots(free[:9])
    assert df.capacity >= 9 and np.unique(slots).size == 9
    for goal, s in zip(free[:9], slots, strict=True):
        ref = bfs(g, tuple(g.unflat(goal)))
        got = df.table[s].reshape(g.shape).astype(np.int64)
        got[got == df.unreachable] = -1
        assert (got == ref).all()


def test_repeated_goals_in_one_request():
    g = Grid.from_strings(["....", "...."])
    s = distance_fields(g).slots(np.array([[1, 1], [2, 1]]))
    assert s[0, 0] == s[0, 1] == s[1, 1] and s[1, 0] != s[0, 0]
    assert distance_fields(g).computed == 2


def test_large_grid_uses_int32():
    g = Grid(np.zeros((300, 300), dtype=bool))
    df = distance_fields(g)
    assert df.dtype == np.int32
    assert df.field(0)[299, 299] == 598


def test_bad_obstacle_arrays():
    with pytest.raises(ValueError, match="non-empty 2-D"):
        Grid(np.zeros(5, dtype=bool))
    with pytest.raises(ValueError, match="non-empty 2-D"):
        Grid(np.zeros((0, 3), dtype=bool))
