"""The low level of the centralized planners (primal2.planners.low_level): space-time A* under
vertex, edge, range and length constraints in both goal semantics, conflict-avoidance tie-breaks,
windowed search with a reservation table, MDDs and their pairwise dependency, conflict finding."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from primal2.planners.low_level import (
    INF,
    NO_PATH,
    AgentConstraints,
    SpaceTimeAStar,
)
from primal2.world.distance import distance_fields
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze

LINE = Grid.from_strings([".........."])  # 1 x 10
SQUARE = Grid.from_strings(["..", ".."])
ROOM = Grid.from_strings(["....", "....", "...."])


def cells(grid: Grid, *rc) -> list[int]:
    return [int(grid.flat(np.array(p))) for p in rc]


def vertex(*rows) -> AgentConstraints:
    return AgentConstraints(np.array(rows, dtype=np.int64).reshape(-1, 3))


def test_shortest_paths_follow_the_distance_field():
    grid = generate_maze(20, 0.3, 5, seed=3)
    low = SpaceTimeAStar(grid)
    rng = np.random.default_rng(0)
    comp = grid.components.ravel()
    free = grid.free_flat[comp[grid.free_flat] == 0]
    for s, g in rng.choice(free, size=(20, 2)):
        res = low.search(int(s), int(g))
        assert res.found
        assert res.cost == distance_fields(grid).lookup(np.array([g]), np.array([s]))[0]
        assert res.path[0] == s and res.path[-1] == g and res.path.size == res.cost + 1
        step = np.abs(np.diff(grid.unflat(res.path), axis=0)).sum(axis=1)
        assert (step == 1).all()


def test_vertex_constraint_costs_one_wait():
    a, b = cells(LINE, (0, 0), (0, 4))
    blocked = cells(LINE, (0, 2))[0]
    res = SpaceTimeAStar(LINE).search(a, b, vertex([blocked, 2, 2]))
    assert res.cost == 5
    assert res.path[2] != blocked
    assert list(res.path).count(res.path[1]) == 2 or list(res.path).count(res.path[3]) == 2


def test_range_constraint_holds_the_agent_back():
    low = SpaceTimeAStar(LINE)
    a, b = cells(LINE, (0, 0), (0, 4))
    mid = cells(LINE, (0, 2))[0]
    res = low.search(a, b, vertex([mid, 0, 6]))
    assert res.cost == 9  # it may step on (0, 2) at t = 7 at the earliest
    assert int(np.flatnonzero(res.path == mid)[0]) == 7


def test_edge_constraint_forbids_one_move_at_one_time():
    low = SpaceTimeAStar(SQUARE)
    s, g = cells(SQUARE, (0, 0), (0, 1))
    free = low.search(s, g)
    assert free.cost == 1
    cons = AgentConstraints(edge=np.array([[s, 4, 0]]))  # no "right" from (0, 0) at t = 0
    res = low.search(s, g, cons)
    assert res.cost == 2 and not (res.path[0] == s and res.path[1] == g)


def test_stay_path_ends_after_the_last_constraint_on_its_goal():
    low = SpaceTimeAStar(LINE)
    a, b = cells(LINE, (0, 0), (0, 3))
    res = low.search(a, b, vertex([b, 6, 6]), stay=True)
    # It may pass its goal early but has to be elsewhere at t = 6, so it finishes at 7.
    assert res.cost == 7 and res.path[-1] == b and res.path[6] != b


def test_vanish_path_never_visits_its_goal_early():
    low = SpaceTimeAStar(LINE)
    a, b = cells(LINE, (0, 0), (0, 3))
    res = low.search(a, b, vertex([b, 3, 3]), stay=False)
    assert res.cost == 4
    assert (res.path[:-1] != b).all()
    # Stay semantics, with the goal banned only at t = 3, finishes at 4 too; banned at t = 8 it
    # must come back after, while vanish semantics ignores constraints past arrival.
    assert low.search(a, b, vertex([b, 8, 8]), stay=True).cost == 9
    assert low.search(a, b, vertex([b, 8, 8]), stay=False).cost == 3


def test_goal_banned_for_ever_is_unreachable_for_a_stay_path_only():
    low = SpaceTimeAStar(LINE)
    a, b = cells(LINE, (0, 0), (0, 3))
    cons = vertex([b, 5, INF])
    assert low.search(a, b, cons, stay=True).status == NO_PATH
    assert low.search(a, b, cons, stay=False).cost == 3


def test_length_constraints():
    low = SpaceTimeAStar(LINE)
    a, b = cells(LINE, (0, 0), (0, 3))
    assert low.search(a, b, AgentConstraints(min_finish=6)).cost == 6
    assert low.search(a, b, AgentConstraints(max_finish=3)).cost == 3
    assert low.search(a, b, AgentConstraints(max_finish=2)).status == NO_PATH
    both = AgentConstraints(vertex=np.array([[b, 3, 3]]), max_finish=3)
    assert low.search(a, b, both).status == NO_PATH


def test_conflict_table_breaks_ties_between_shortest_paths():
    low = SpaceTimeAStar(ROOM)
    s, g = cells(ROOM, (0, 0), (2, 3))
    other_row0 = np.array(cells(ROOM, (0, 1), (0, 1), (0, 1), (0, 1), (0, 1), (0, 1)))
    other_col0 = np.array(cells(ROOM, (1, 0), (1, 0), (1, 0), (1, 0), (1, 0), (1, 0)))
    for other in (other_row0, other_col0):
        cat = low.conflict_table([other], stay=False)
        res = low.search(s, g, cat=cat, stay=False)
        assert res.cost == 5 and res.conflicts == 0
        assert other[0] not in res.path[:6]


def test_windowed_search_costs_the_rest_by_the_distance_field():
    low = SpaceTimeAStar(LINE)
    a, b = cells(LINE, (0, 0), (0, 9))
    res = low.search(a, b, window=3)
    assert res.path.size == 4 and res.cost == 3 + 6
    # Another agent stands on (0, 3) throughout the window: the plan stops in front of it.
    other = np.array([cells(LINE, (0, 3), (0, 3), (0, 3), (0, 3))])
    ct = low.reservation_table(other, [0])
    res = low.search(a, b, window=3, ct=ct)
    assert res.path.tolist() == cells(LINE, (0, 0), (0, 1), (0, 2), (0, 2))
    assert res.cost == 3 + 7


def test_reservation_table_forbids_swaps():
    low = SpaceTimeAStar(LINE)
    a, b = cells(LINE, (0, 0), (0, 1))
    # The reserved agent moves (0, 1) -> (0, 0) at t = 0: moving (0, 0) -> (0, 1) then is a swap.
    ct = low.reservation_table(np.array([[b, a, a]]), [0])
    assert ct[0, b] & 1 and ct[1, a] & 1
    res = low.search(a, b, window=2, ct=ct)
    assert res.status == NO_PATH  # (0, 0) is taken at t = 1 and 2, and there is nowhere else


def test_mdd_levels_and_pruning():
    low = SpaceTimeAStar(SQUARE)
    s, g = cells(SQUARE, (0, 0), (1, 1))
    mdd = low.mdd(s, g, 2, AgentConstraints(), stay=True)
    np.testing.assert_array_equal(mdd.widths, [1, 2, 1])
    right = cells(SQUARE, (0, 1))[0]
    narrowed = low.mdd(s, g, 2, vertex([right, 1, 1]), stay=True)
    np.testing.assert_array_equal(narrowed.widths, [1, 1, 1])
    assert narrowed.nodes[1, cells(SQUARE, (1, 0))[0]]
    forbid = np.zeros_like(mdd.nodes)
    assert low.mdd_has_path(mdd, forbid)
    forbid[1, right] = True
    assert low.mdd_has_path(mdd, forbid)
    forbid[1, cells(SQUARE, (1, 0))[0]] = True
    assert not low.mdd_has_path(mdd, forbid)
    # A cost below the optimum has no MDD; one above it includes waits.
    assert low.mdd(s, g, 1, AgentConstraints(), stay=True).empty
    assert low.mdd(s, g, 3, AgentConstraints(), stay=True).nodes[1, s]


def test_mdd_dependency():
    low = SpaceTimeAStar(LINE)
    a, b = cells(LINE, (0, 0), (0, 3))
    fwd = low.mdd(a, b, 3, AgentConstraints(), stay=True)
    back = low.mdd(b, a, 3, AgentConstraints(), stay=True)
    assert low.dependent(fwd, b, back, a, stay=True)  # head on in a corridor
    c, d = cells(LINE, (0, 5), (0, 9))
    apart = low.mdd(c, d, 4, AgentConstraints(), stay=True)
    assert not low.dependent(fwd, b, apart, d, stay=True)
    # Following is fine: one agent one step behind the other.
    e, f = cells(LINE, (0, 1), (0, 4))
    lead = low.mdd(e, f, 3, AgentConstraints(), stay=True)
    assert not low.dependent(fwd, b, lead, f, stay=True)
    # A finished agent blocks a passer-by in stay semantics but not once it vanished.
    short = low.mdd(*cells(LINE, (0, 4), (0, 5)), 1, AgentConstraints(), stay=True)
    passer = low.mdd(*cells(LINE, (0, 2), (0, 8)), 6, AgentConstraints(), stay=True)
    assert low.dependent(short, cells(LINE, (0, 5))[0], passer, cells(LINE, (0, 8))[0], True)
    short_v = low.mdd(*cells(LINE, (0, 4), (0, 5)), 1, AgentConstraints(), stay=False)
    passer_v = low.mdd(*cells(LINE, (0, 2), (0, 8)), 6, AgentConstraints(), stay=False)
    assert not low.dependent(
        short_v, cells(LINE, (0, 5))[0], passer_v, cells(LINE, (0, 8))[0], False
    )


def test_find_conflicts_vertex_swap_and_following():
    low = SpaceTimeAStar(LINE)
    p = [
        np.array([0, 1, 2, 3]),
        np.array([4, 3, 2, 1]),  # meets agent 0 at cell 2, t = 2
        np.array([5, 4, 3]),  # follows agent 1 (legal), then holds 3
    ]
    rows = low.find_conflicts(p, stay=True).tolist()
    assert [0, 1, 2, 2, -1] in rows
    # Agent 0 reaches 3 at t = 3 where agent 2 has stayed since t = 2.
    assert [0, 2, 3, 3, -1] in rows
    assert not any(r[:2] == [1, 2] for r in rows)
    swap = low.find_conflicts([np.array([0, 1]), np.array([1, 0])], stay=True).tolist()
    assert swap == [[0, 1, 1, 0, 1]]
    # Vanished agents conflict with nobody.
    gone = low.find_conflicts([np.array([0, 1]), np.array([3, 2, 1, 0])], stay=False).tolist()
    assert gone == []
    assert low.find_conflicts([np.array([0, 1]), np.array([3, 2, 1, 0])], stay=True).tolist()


# ------------------------------------------------------------------------------ brute force
def brute_force_cost(grid: Grid, start, goal, vertex_rows, edge_rows, stay, horizon=40):
    """The optimal cost by breadth-first search over (cell, t), straight from the definitions."""
    nbr = grid.neighbors

    def blocked(c, t):
        return any(v == c and lo <= t <= hi for v, lo, hi in vertex_rows)

    def banned(c, a, t):
        return any(v == c and aa == a and tt == t for v, aa, tt in edge_rows)

    def may_finish(t):
        if stay:
            return not any(v == goal and hi > t for v, _lo, hi in vertex_rows)
        return True

    if blocked(start, 0):
        return None
    frontier = {start}
    for t in range(horizon):
        if goal in frontier and may_finish(t):
            return t
        nxt = set()
        for c in frontier:
            if not stay and c == goal:
                continue
            for a in range(5):
                n = nbr[c, a]
                if n >= 0 and not banned(c, a, t) and not blocked(n, t + 1):
                    nxt.add(int(n))
        frontier = nxt
    return None


SMALL = Grid.from_strings([".....", ".@.@.", ".....", "..@.."])


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, SMALL.num_free - 1),
    st.integers(0, SMALL.num_free - 1),
    st.lists(
        st.tuples(st.integers(0, SMALL.num_free - 1), st.integers(0, 8), st.integers(0, 3)),
        max_size=8,
    ),
    st.lists(
        st.tuples(st.integers(0, SMALL.num_free - 1), st.integers(1, 4), st.integers(0, 8)),
        max_size=4,
    ),
    st.booleans(),
)
def test_search_is_optimal_and_obeys_its_constraints(si, gi, vs, es, stay):
    free = SMALL.free_flat
    start, goal = int(free[si]), int(free[gi])
    vertex_rows = [(int(free[c]), lo, lo + d) for c, lo, d in vs if int(free[c]) != start or lo > 0]
    edge_rows = [(int(free[c]), a, t) for c, a, t in es]
    cons = AgentConstraints(
        np.array(vertex_rows, dtype=np.int64).reshape(-1, 3),
        np.array(edge_rows, dtype=np.int64).reshape(-1, 3),
    )
    res = SpaceTimeAStar(SMALL).search(start, goal, cons, stay=stay)
    want = brute_force_cost(SMALL, start, goal, vertex_rows, edge_rows, stay)
    if want is None:
        assert not res.found
        return
    assert res.found and res.cost == want
    path = res.path
    for t, c in enumerate(path):
        assert not any(v == c and lo <= t <= hi for v, lo, hi in vertex_rows)
        if t + 1 < path.size:
            a = int(np.flatnonzero(SMALL.neighbors[c] == path[t + 1])[0])
            assert (int(c), a, t) not in edge_rows
    if not stay:
        assert (path[:-1] != goal).all()


@pytest.mark.parametrize("stay", [True, False])
def test_search_limit_and_warm_up(stay):
    from primal2.planners.low_level import NODE_LIMIT, warm_up

    warm_up()
    grid = generate_maze(20, 0.3, 5, seed=1)
    low = SpaceTimeAStar(grid)
    free = grid.free_flat[grid.components.ravel()[grid.free_flat] == 0]
    res = low.search(int(free[0]), int(free[-1]), stay=stay, max_nodes=3)
    assert res.status == NODE_LIMIT
