"""The compiled kernels behind CBSH-RCT against plain-Python oracles: the weighted vertex cover of
the WDG heuristic, the pairwise dependency test on two MDDs, and the earliest arrival with a
banned move (the corridor reasoning's exit search)."""

from __future__ import annotations

import itertools
from collections import deque

import numpy as np
import pytest

from primal2.planners import cbs_reasoning as rs
from primal2.planners.low_level import INF, AgentConstraints, SpaceTimeAStar
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze


def brute_force_cover(edges: dict[tuple[int, int], int]) -> int:
    """``min sum x_v`` over integer ``x_v`` in ``[0, max weight]`` with ``x_u + x_v >= w_uv``."""
    nodes = sorted({v for e in edges for v in e})
    top = max(edges.values())
    best = None
    for xs in itertools.product(range(top + 1), repeat=len(nodes)):
        x = dict(zip(nodes, xs, strict=True))
        if all(x[u] + x[v] >= w for (u, v), w in edges.items()):
            s = sum(xs)
            best = s if best is None else min(best, s)
    return best


def random_graph(rng, n: int, p: float, top: int) -> dict[tuple[int, int], int]:
    return {
        (u, v): int(rng.integers(1, top + 1))
        for u in range(n)
        for v in range(u + 1, n)
        if rng.random() < p
    }


def test_weighted_vertex_cover_is_exact_on_small_graphs():
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(60):
        edges = random_graph(rng, int(rng.integers(2, 7)), 0.5, 3)
        if not edges:
            continue
        rs._COVER_CACHE.clear()
        assert rs.min_weighted_vertex_cover(edges) == brute_force_cover(edges), edges
        checked += 1
    assert checked > 40


def test_weighted_vertex_cover_past_its_node_limit_stays_admissible():
    rng = np.random.default_rng(5)
    for _ in range(20):
        edges = random_graph(rng, 18, 0.4, 3)
        rs._COVER_CACHE.clear()
        exact = rs.min_weighted_vertex_cover(edges)
        rs._COVER_CACHE.clear()
        cut = rs.min_weighted_vertex_cover(edges, max_nodes=3)
        # A cut search falls back to a matching, a lower bound on every cover.
        assert 0 < cut <= exact


# ------------------------------------------------------------------------------ MDD pairs
def mdd_paths(mdd, nbr) -> list[list[int]]:
    """Every path of an MDD, as flat cells for t = 0..cost."""
    cost = mdd.cost
    starts = np.flatnonzero(mdd.nodes[0])
    out = [[int(s)] for s in starts]
    for t in range(cost):
        out = [
            [*p, int(nbr[p[-1], a])]
            for p in out
            for a in range(5)
            if int(mdd.moves[t, p[-1]]) & (1 << a)
        ]
    return out


def conflict_free(p1: list[int], p2: list[int], stay: bool) -> bool:
    """No vertex or swap conflict; past its path an agent holds its goal or is gone."""
    horizon = max(len(p1), len(p2))

    def at(p, t):
        if t < len(p):
            return p[t]
        return p[-1] if stay else -1 - len(p)  # gone: a cell nobody else is in

    for t in range(horizon):
        a, b = at(p1, t), at(p2, t)
        if a == b and a >= 0:
            return False
        if t > 0 and a >= 0 and b >= 0 and a == at(p2, t - 1) and b == at(p1, t - 1) and a != b:
            return False
    return True


@pytest.mark.parametrize("stay", [True, False])
def test_dependency_of_two_mdds_matches_path_enumeration(stay):
    worlds = [
        Grid.from_strings(["....", "....", "...."]),
        Grid.from_strings(["@@@@@@", "@....@", "@.@@.@", "@....@", "@@@@@@"]),
        generate_maze(7, 0.3, 3, seed=1),
    ]
    rng = np.random.default_rng(11)
    seen = {True: 0, False: 0}
    for grid in worlds:
        low = SpaceTimeAStar(grid)
        free = grid.free_flat
        for _ in range(40):
            s1, g1, s2, g2 = (int(c) for c in rng.choice(free, size=4, replace=False))
            if grid.components.ravel()[s1] != grid.components.ravel()[g1]:
                continue
            if grid.components.ravel()[s2] != grid.components.ravel()[g2]:
                continue
            c1 = low.search(s1, g1, stay=stay).cost + int(rng.integers(0, 2))
            c2 = low.search(s2, g2, stay=stay).cost + int(rng.integers(0, 2))
            m1 = low.mdd(s1, g1, c1, AgentConstraints(), stay)
            m2 = low.mdd(s2, g2, c2, AgentConstraints(), stay)
            if m1.empty or m2.empty:
                continue
            paths1, paths2 = mdd_paths(m1, low.nbr), mdd_paths(m2, low.nbr)
            if len(paths1) * len(paths2) > 20_000:
                continue
            want = not any(conflict_free(p, q, stay) for p in paths1 for q in paths2)
            assert low.dependent(m1, g1, m2, g2, stay) == want, (grid.name, s1, g1, s2, g2)
            seen[want] += 1
    assert seen[True] > 0 and seen[False] > 0


# ------------------------------------------------------------------------------ exits
def earliest_arrival_oracle(grid: Grid, start: int, target: int, banned, vertex) -> int:
    """Breadth-first search over (cell, t) with waits, one banned move and vertex constraints
    ``{(cell, t)}``; the first time at ``target``."""
    nbr = grid.neighbors
    horizon = grid.num_cells + max((t for _, t in vertex), default=0) + 2
    seen = {(start, 0)}
    queue = deque([(start, 0)])
    while queue:
        cell, t = queue.popleft()
        if cell == target:
            return t
        if t >= horizon:
            continue
        for a in range(5):
            n = int(nbr[cell, a])
            if n < 0 or (cell, a) == banned or (n, t + 1) in vertex or (n, t + 1) in seen:
                continue
            seen.add((n, t + 1))
            queue.append((n, t + 1))
    return INF


def test_earliest_arrival_behind_a_banned_move():
    # A ring: with the direct exit banned, the agent goes the long way round.
    grid = Grid.from_strings(["@@@@@@@", "@.....@", "@.@@@.@", "@.....@", "@@@@@@@"])
    low = SpaceTimeAStar(grid)
    rng = np.random.default_rng(2)
    free = grid.free_flat
    longer = 0
    for _ in range(60):
        start, target = (int(c) for c in rng.choice(free, size=2, replace=False))
        cell = int(rng.choice(free))
        moves = [a for a in range(1, 5) if grid.neighbors[cell, a] >= 0]
        banned = (cell, int(rng.choice(moves)))
        blocked = {(int(rng.choice(free)), int(rng.integers(1, 6))) for _ in range(2)}
        blocked.discard((start, 0))
        cons = AgentConstraints(np.array([[c, t, t] for c, t in blocked]).reshape(-1, 3))
        want = earliest_arrival_oracle(grid, start, target, banned, blocked)
        assert low.earliest_arrival(start, target, cons, banned_move=banned) == want
        longer += want > low.earliest_arrival(start, target, cons)
    assert longer > 0


def test_corridor_arrival_without_constraints_is_the_distance_field():
    """The corridor reasoning reads the arrival of an unconstrained agent off the distance field
    (with or without the banned exit move): the same value as the search, unreachable as INF."""
    from primal2.planners.cbsh import CBSNode, CBSSearch

    # A ring, where a banned move sends the agent round, beside a room it cannot reach.
    grid = Grid.from_strings(["@@@@@@@@@@", "@.....@..@", "@.@@@.@..@", "@.....@..@", "@@@@@@@@@@"])
    low = SpaceTimeAStar(grid)
    rng = np.random.default_rng(5)
    free = grid.free_flat
    starts = rng.choice(free, size=30)
    search = CBSSearch(low, starts, starts, stay=False)
    node = CBSNode(None, (), [np.array([s]) for s in starts], [], 0)
    node.keys = {a: frozenset() for a in range(starts.size)}
    unreachable = longer = 0
    for a in range(starts.size):
        target = int(rng.choice(free))
        cell = int(rng.choice(free))
        moves = [m for m in range(1, 5) if grid.neighbors[cell, m] >= 0]
        for banned in ((-1, -1), (cell, int(rng.choice(moves)))):
            want = low.earliest_arrival(int(starts[a]), target, AgentConstraints(), banned)
            assert search._arrival(node, a, target, banned) == want
            unreachable += want >= INF
            longer += banned[0] >= 0 and INF > want > low.heuristic(target)[starts[a]]
    assert unreachable > 0 and longer > 0


@pytest.mark.parametrize("stay", [True, False])
def test_corridor_arrival_read_off_the_path_is_the_search(stay):
    """Where the node's own path of the agent reaches the corridor end at the distance (the
    banned exit move not taken before), the corridor reasoning reads the arrival off it without
    a search. On the trees of real searches over seeded mazes, every arrival it computes under
    vertex or edge constraints equals the search's, and fewer than three in four searched."""
    from primal2.env.goals import place_agents
    from primal2.planners.cbsh import CBSSearch
    from primal2.planners.config import CBSHConfig

    computed = searched = 0

    class Checking(CBSSearch):
        def _arrival(self, node, agent, target, banned):
            nonlocal computed
            key = self.key(node, agent)
            new = (int(self.starts[agent]), key, target, banned) not in self.caches.arrival
            v = super()._arrival(node, agent, target, banned)
            cons = self.agent_constraints(key)
            if new and (cons.vertex.size or cons.edge.size):
                computed += 1
                assert v == self.oracle(int(self.starts[agent]), target, cons, banned)
            return v

    def counting(search_fn):
        def call(*args, **kw):
            nonlocal searched
            searched += 1
            return search_fn(*args, **kw)

        return call

    for seed in range(6):
        grid = generate_maze(12, 0.3, 4, seed=seed)
        low = SpaceTimeAStar(grid)
        starts, goals = place_agents(grid, 8, seed)
        search = Checking(
            low, grid.flat(starts), grid.flat(goals), stay, CBSHConfig(), max_expansions=40
        )
        search.oracle = low.earliest_arrival
        low.earliest_arrival = counting(search.oracle)
        search.solve()
    # Before, each of them searched (and the two-agent sub-searches' arrivals add to
    # ``searched``), so this read at least 1.
    assert computed > 0 and searched < 0.75 * computed, (computed, searched)


# ------------------------------------------------------------------------------ WDG pair search
def pair_calls(grid, starts, goals, stay: bool, expansions: int = 25):
    """Every WDG edge weight a CBSH search of this instance asks for, as ``(joint status, joint
    value, two-agent CBSH value, whether that CBSH finished)``; the CBSH gets 1,000 expansions,
    so it is exact on these small instances. The constraint sets are the tree's own."""
    from primal2.planners.cbsh import CBSSearch
    from primal2.planners.config import CBSHConfig
    from primal2.planners.driver import NoSolution

    rows = []

    class Recording(CBSSearch):
        def _pair_optimum(self, node, a, b, ka, kb, floor=0):
            joint = self._joint_pair(a, b, ka, kb, 10**6)
            sub = CBSSearch(
                self.low, self.starts[[a, b]], self.goals[[a, b]], self.stay,
                CBSHConfig(heuristic="cg"), max_expansions=1000, base=[ka, kb],
                root_paths=[node.paths[a], node.paths[b]],
            )  # fmt: skip
            try:
                res = sub.solve()
                rows.append((*joint, res.lower_bound, res.solved))
            except NoSolution:
                rows.append((*joint, INF, True))
            return joint[1]

    search = Recording(
        SpaceTimeAStar(grid), grid.flat(starts), grid.flat(goals), stay, CBSHConfig(),
        max_expansions=expansions,
    )  # fmt: skip
    try:
        search.solve()
    except NoSolution:
        pass
    return rows


@pytest.mark.parametrize("stay", [True, False])
def test_joint_pair_search_equals_the_two_agent_cbsh(stay):
    """On seeded random small mazes, at every WDG edge weight of a real search (so under the
    tree's vertex, edge, range and length constraints), the compiled joint A* finds exactly the
    optimum of the two-agent CBSH that the weight was computed with before."""
    from primal2.env.goals import place_agents
    from primal2.planners._cbs_pair import PAIR_LIMIT, warm_up_pair

    warm_up_pair()
    compared = 0
    for seed in range(24):
        grid = generate_maze(8 + seed % 3, 0.3, 4, seed=seed)
        starts, goals = place_agents(grid, 4 + seed % 4, seed)
        for status, joint, cbs, exact in pair_calls(grid, starts, goals, stay):
            assert status != PAIR_LIMIT
            if exact:
                assert joint == cbs, (seed, joint, cbs)
                compared += 1
            else:
                assert joint >= cbs, (seed, joint, cbs)
    assert compared >= 40, compared


def test_joint_pair_search_past_its_limit_gives_a_lower_bound():
    """Cut off after a few states, the kernel returns a bound no larger than the optimum."""
    from primal2.planners._cbs_pair import (
        PAIR_FOUND,
        PAIR_LIMIT,
        cost_to_go,
        pair_search,
        warm_up_pair,
    )

    warm_up_pair()
    rng = np.random.default_rng(3)
    grid = generate_maze(10, 0.3, 5, seed=5)
    low = SpaceTimeAStar(grid)
    free = grid.free_flat[grid.components.ravel()[grid.free_flat] == 0]
    cut = 0
    for _ in range(40):
        s1, g1, s2, g2 = (int(x) for x in rng.choice(free, size=4, replace=False))
        ct, block = AgentConstraints().tables(low.num_cells)

        def run(limit, s1=s1, g1=g1, s2=s2, g2=g2, ct=ct, block=block):
            return pair_search(
                low.nbr, True, cost_to_go(low.nbr, g1, ct, block, 0, INF, True), s1, g1, ct,
                block, 0, INF, cost_to_go(low.nbr, g2, ct, block, 0, INF, True), s2, g2, ct,
                block, 0, INF, limit,
            )  # fmt: skip

        status, optimum, _ = run(10**6)
        if status != PAIR_FOUND:
            continue
        assert optimum >= int(low.heuristic(g1)[s1]) + int(low.heuristic(g2)[s2])
        status, bound, expanded = run(3)
        if status == PAIR_LIMIT:
            cut += 1
            assert expanded == 3
            assert bound <= optimum
    assert cut >= 10


@pytest.mark.parametrize("stay", [True, False])
def test_cost_to_go_at_the_start_is_the_single_agent_optimum(stay):
    """Row 0 of the joint A*'s per-agent table (the exact remaining cost under the agent's
    constraints) equals the cost the single-agent A* finds from each start, under random vertex,
    range, permanent, edge and length constraints; INF exactly where it finds no path."""
    from primal2.planners._cbs_pair import cost_to_go, warm_up_pair

    warm_up_pair()
    rng = np.random.default_rng(11)
    checked = unreachable = 0
    for seed in range(6):
        grid = generate_maze(8, 0.3, 4, seed=seed)
        low = SpaceTimeAStar(grid)
        free = grid.free_flat
        for _ in range(6):
            goal = int(rng.choice(free))
            k = int(rng.integers(1, 12))
            cells = rng.choice(free, size=k)
            lo = rng.integers(0, 10, size=k)
            hi = lo + rng.integers(0, 4, size=k)
            hi[rng.random(k) < 0.15] = INF  # blocked from lo on
            vertex = np.stack([cells, lo, hi], axis=1)
            e = int(rng.integers(0, 6))
            edge = np.stack(
                [rng.choice(free, size=e), rng.integers(0, 5, size=e), rng.integers(0, 10, size=e)],
                axis=1,
            )
            lo_f = int(rng.integers(0, 8)) if stay and rng.random() < 0.3 else 0
            hi_f = int(rng.integers(lo_f, 20)) if stay and rng.random() < 0.3 else INF
            cons = AgentConstraints(vertex, edge, lo_f, hi_f)
            ct, block = cons.tables(low.num_cells)
            togo = cost_to_go(low.nbr, goal, ct, block, cons.min_finish, cons.max_finish, stay)
            for start in free.tolist():
                if (ct.shape[0] and ct[0, start] & 1) or block[start] <= 0:
                    continue  # the search rejects such a start itself
                res = low.search(int(start), goal, cons, stay=stay)
                want = res.cost if res.found else INF
                assert int(togo[0, start]) == want, (seed, start, goal, want, int(togo[0, start]))
                checked += 1
                unreachable += want >= INF
    # (Without length constraints, vanishing agents reach their goals from almost anywhere.)
    assert checked > 1000 and (unreachable > 10 or not stay), (checked, unreachable)


@pytest.mark.parametrize("stay", [True, False])
def test_inherited_pair_bounds_never_exceed_the_pair_optimum(stay):
    """``wdg_inherit``: a node's pair bound inherited from its ancestors (the floor of its WDG
    edge weight where the joint A* gives up) is at most the pair's optimum under the node's own
    constraint sets, which hold the ancestors'; checked against the joint A* run to the end at
    every such weight of real searches, whose joint A* is cut off after 3 states."""
    from primal2.env.goals import place_agents
    from primal2.planners._cbs_pair import PAIR_LIMIT, warm_up_pair
    from primal2.planners.cbsh import CBSSearch
    from primal2.planners.config import CBSHConfig
    from primal2.planners.driver import NoSolution

    warm_up_pair()
    floors = 0
    for seed in range(16):
        grid = generate_maze(8 + seed % 3, 0.3, 4, seed=seed)
        starts, goals = place_agents(grid, 4 + seed % 4, seed)

        class Checking(CBSSearch):
            def _pair_optimum(self, node, a, b, ka, kb, floor=0):
                nonlocal floors
                out = super()._pair_optimum(node, a, b, ka, kb, floor)
                if floor > 0:
                    status, exact = self._joint_pair(a, b, ka, kb, 10**6)
                    assert status != PAIR_LIMIT  # found, or INF: no joint solution
                    assert out <= exact and floor <= exact, (floor, out, exact)
                    floors += 1
                return out

        search = Checking(
            SpaceTimeAStar(grid), grid.flat(starts), grid.flat(goals), stay,
            CBSHConfig(wdg_joint_expansions=3), max_expansions=40,
        )  # fmt: skip
        try:
            search.solve()
        except NoSolution:
            pass
    assert floors >= 30, floors


def test_distances_from_a_set_are_the_nearest_distance_field():
    """The rectangle reasoning's entry test reads one BFS from a set of cells: the minimum of
    the cells' own distance fields (unreachable everywhere for an empty set)."""
    from primal2.planners.low_level import _distances_from_set

    rng = np.random.default_rng(2)
    for seed in range(4):
        grid = generate_maze(9, 0.35, 3, seed=seed)
        low = SpaceTimeAStar(grid)
        for k in (0, 1, 3, 7):
            cells = rng.choice(grid.free_flat, size=k, replace=False).astype(np.int64)
            got = _distances_from_set(low.nbr, cells, low.unreachable)
            want = np.full(low.num_cells, low.unreachable, dtype=np.int64)
            for c in cells.tolist():
                want = np.minimum(want, low.heuristic(c).astype(np.int64))
            np.testing.assert_array_equal(got, want)


def _unfiltered_rectangles(grid, t, v, p1, p2, entries1, entries2, exits1, exits2, stay, e1, e2):
    """:func:`rs.rectangle_branches` without its filter of the exits by sign: every entry and
    exit pair goes to ``_rectangle``."""
    w = grid.width
    vr, vc = divmod(int(v), w)
    goals1 = [divmod(int(p1[e]), w) for e in exits1]
    goals1 = [
        g for g, e in zip(goals1, exits1, strict=True) if abs(g[0] - vr) + abs(g[1] - vc) == e - t
    ]
    goals2 = [divmod(int(p2[e]), w) for e in exits2]
    goals2 = [
        g for g, e in zip(goals2, exits2, strict=True) if abs(g[0] - vr) + abs(g[1] - vc) == e - t
    ]
    out, seen = [], set()
    for t1 in entries1:
        s1 = divmod(int(p1[t1]), w)
        if abs(vr - s1[0]) + abs(vc - s1[1]) != t - t1:
            continue
        for t2 in entries2:
            s2 = divmod(int(p2[t2]), w)
            if abs(vr - s2[0]) + abs(vc - s2[1]) != t - t2:
                continue
            en1 = (s1, t1, e1[t1] if t1 > 0 else rs._NONE)
            en2 = (s2, t2, e2[t2] if t2 > 0 else rs._NONE)
            for g1 in goals1:
                for g2 in goals2:
                    r = rs._rectangle(grid, t, (vr, vc), en1, en2, g1, g2, p1, p2, stay, seen)
                    if r is not None:
                        out.append(r)
    return out


@pytest.mark.parametrize("stay", [True, False])
def test_rectangle_candidates_and_chosen_conflicts_are_the_full_loops(stay):
    """Two per-node loops that skip work keep their results: the rectangle candidates of every
    vertex conflict a real search asks about equal those of every entry and exit pair, and
    the conflict each expansion branches on is the least ``sort_key`` (the first of them)."""
    from primal2.env.goals import place_agents
    from primal2.planners.cbsh import CBSSearch
    from primal2.planners.config import CBSHConfig
    from primal2.planners.driver import NoSolution

    calls = {"rect": 0, "found": 0, "choose": 0}
    original = rs.rectangle_branches

    def checked(grid, t, v, p1, p2, en1, en2, ex1, ex2, stay_, early1=None, early2=None):
        got = original(grid, t, v, p1, p2, en1, en2, ex1, ex2, stay_, early1, early2)
        want = _unfiltered_rectangles(grid, t, v, p1, p2, en1, en2, ex1, ex2, stay_, early1, early2)
        assert got == want
        calls["rect"] += 1
        calls["found"] += len(got)
        return got

    class Checking(CBSSearch):
        def _choose(self, node):
            first = min(node.conflicts, key=lambda c: c.sort_key(self.opt.prioritize_conflicts))
            c = super()._choose(node)
            assert c is first
            calls["choose"] += 1
            return c

    rs.rectangle_branches = checked
    try:
        for seed in range(10):
            grid = generate_maze(10, 0.2, 5, seed=seed)
            starts, goals = place_agents(grid, 8, seed)
            search = Checking(
                SpaceTimeAStar(grid), grid.flat(starts), grid.flat(goals), stay, CBSHConfig(),
                max_expansions=40,
            )  # fmt: skip
            try:
                search.solve()
            except NoSolution:
                pass
    finally:
        rs.rectangle_branches = original
    # (Vanishing agents leave fewer rectangles behind.)
    assert calls["rect"] >= (20 if stay else 5) and calls["found"] >= 2, calls
    assert calls["choose"] >= 50, calls
