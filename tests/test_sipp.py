"""SIPP for windowed PBS (primal2.planners.sipp): equal costs to the windowed space-time A* on
seeded random instances and on a hand-drawn 6 x 6 world, valid paths, and the index of who
stands where."""

from __future__ import annotations

import numpy as np

from primal2.planners.low_level import SpaceTimeAStar
from primal2.planners.sipp import WindowPaths, WindowSIPP
from primal2.world.grid import Grid


def random_instance(seed: int):
    """A small random world, windowed rows of a few agents (random walks, some vanishing), a
    random set of them above the planning agent, and its start and goal."""
    rng = np.random.default_rng(seed)
    h, w = rng.integers(3, 8, 2)
    grid = Grid(rng.random((h, w)) < 0.2, name=f"random-{seed}")
    free = np.flatnonzero(grid.free.ravel())
    if free.size < 4:
        return None
    window = int(rng.integers(1, 7))
    n = int(rng.integers(2, min(8, free.size)))
    paths = np.empty((n, window + 1), dtype=np.int64)
    for a in range(n):
        c = int(rng.choice(free))
        for t in range(window + 1):
            paths[a, t] = c
            c = int(rng.choice([x for x in grid.neighbors[c] if x >= 0]))
        if rng.random() < 0.3:
            paths[a, rng.integers(1, window + 1) :] = -1
    agent = int(rng.integers(n))
    above = rng.random(n) < 0.5
    above[agent] = False
    start, goal = int(rng.choice(free)), int(rng.choice(free))
    paths[agent] = start
    return grid, paths, agent, above, start, goal, bool(rng.integers(2))


def check_path(grid, paths, above, path, start, goal, stay, cost):
    """The path starts at ``start``, moves along the grid, avoids every cell and swap of the
    ``above`` rows, ends where its semantics say, and costs ``cost``."""
    window = paths.shape[1] - 1
    h = SpaceTimeAStar(grid).heuristic(goal)
    assert path[0] == start and path.size <= window + 1
    for t in range(1, path.size):
        assert path[t] in grid.neighbors[path[t - 1]]
    for b in np.flatnonzero(above):
        q = paths[b]
        for t in range(path.size):
            assert q[t] != path[t]
            if t > 0 and q[t] >= 0 and q[t - 1] >= 0:
                assert not (q[t] == path[t - 1] and q[t - 1] == path[t])
        if stay and path[-1] == goal:
            assert not (q[path.size :] == goal).any()  # the goal is held to the window's end
    if not stay:
        assert goal not in path[:-1]
    ends_at_goal = path[-1] == goal
    assert ends_at_goal or path.size == window + 1
    assert cost == (path.size - 1 if ends_at_goal else window + int(h[path[-1]]))


def test_equal_costs_to_space_time_astar_on_random_instances():
    checked = found = 0
    for seed in range(300):
        inst = random_instance(seed)
        if inst is None:
            continue
        grid, paths, agent, above, start, goal, stay = inst
        low = SpaceTimeAStar(grid)
        window = paths.shape[1] - 1
        ct = low.reservation_table(paths, np.flatnonzero(above))
        rest = ~above
        rest[agent] = False
        cat = low.window_conflict_table(paths, np.flatnonzero(rest))
        ref = low.search(start, goal, stay=stay, window=window, ct=ct, cat=cat)
        wp = WindowPaths(paths, grid.num_cells)
        for soft in (True, False):
            res = WindowSIPP(low).search(wp, agent, start, goal, stay, above, soft=soft)
            assert res.found == ref.found, seed
            if res.found:
                assert res.cost == ref.cost, seed
                check_path(grid, paths, above, res.path, start, goal, stay, res.cost)
        checked += 1
        found += ref.found
    assert checked > 250 and found > 150


HAND = [
    "......",
    ".@@@@.",
    "......",
    ".@..@.",
    ".@..@.",
    "......",
]


def test_hand_drawn_head_on_detour():
    # Agent 1 runs from (2, 0) to (2, 5) along row 2; agent 0, above it, comes the other way
    # and reaches (2, 0) at t = 4. Along row 2 they would meet; through the pocket below there is
    # no room to let it pass. The one path of cost 9 climbs to row 0 and is at (0, 3) at w = 5.
    grid = Grid.from_strings(HAND)
    cells = grid.flat(np.array([(2, 4), (2, 3), (2, 2), (2, 1), (2, 0), (2, 0)]))
    start, goal = (int(x) for x in grid.flat(np.array([(2, 0), (2, 5)])))
    paths = np.stack([cells, np.full(6, start)])
    above = np.array([True, False])
    low = SpaceTimeAStar(grid)
    for stay in (True, False):
        res = WindowSIPP(low).search(
            WindowPaths(paths, grid.num_cells), 1, start, goal, stay, above
        )
        want = grid.flat(np.array([(2, 0), (1, 0), (0, 0), (0, 1), (0, 2), (0, 3)]))
        np.testing.assert_array_equal(res.path, want)
        assert res.cost == 9
        ref = low.search(start, goal, stay=stay, window=5, ct=low.reservation_table(paths, [0]))
        assert ref.cost == 9
    # Without the priority agent 1 goes straight (and meets agent 0, counted as conflicts).
    res = WindowSIPP(low).search(
        WindowPaths(paths, grid.num_cells), 1, start, goal, False, np.zeros(2, dtype=bool)
    )
    assert res.cost == 5 and res.conflicts >= 1


def test_hand_drawn_swap_sends_the_agent_into_a_pocket():
    # A corridor with a pocket above (0, 1). Agent 0 (above) walks (1, 2) -> (1, 1) -> (1, 0)
    # and stays. Agent 1 at (1, 1) must leave at t = 1, but stepping to (1, 2) swaps with agent
    # 0, and the dead end (1, 0) is a trap, so it waits in the pocket: cost 4, not 2.
    grid = Grid.from_strings(["@.@@@@", "......", "@@@@@@"])
    a0 = grid.flat(np.array([(1, 2), (1, 1), (1, 0), (1, 0), (1, 0), (1, 0)]))
    start, goal = (int(x) for x in grid.flat(np.array([(1, 1), (1, 3)])))
    paths = np.stack([a0, np.full(6, start)])
    above = np.array([True, False])
    low = SpaceTimeAStar(grid)
    want = grid.flat(np.array([(1, 1), (0, 1), (1, 1), (1, 2), (1, 3)]))
    for stay in (True, False):
        res = WindowSIPP(low).search(
            WindowPaths(paths, grid.num_cells), 1, start, goal, stay, above
        )
        np.testing.assert_array_equal(res.path, want)
        assert res.cost == 4
        check_path(grid, paths, above, res.path, start, goal, stay, res.cost)
        ref = low.search(start, goal, stay=stay, window=5, ct=low.reservation_table(paths, [0]))
        assert ref.cost == 4


def test_index_follows_row_changes():
    rng = np.random.default_rng(0)
    paths = rng.integers(-1, 12, size=(6, 4))
    wp = WindowPaths(paths, 12)
    for _ in range(50):
        a = int(rng.integers(6))
        wp.set(a, rng.integers(-1, 12, size=4))
    # The linked lists hold exactly the agents of each (t, cell).
    steps = wp.paths.shape[1]
    for t in range(steps):
        for c in range(12):
            got, b = [], wp.head[t * 12 + c]
            while b >= 0:
                got.append(int(b))
                b = wp.nxt[b * steps + t]
            assert sorted(got) == np.flatnonzero(wp.paths[:, t] == c).tolist()
