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
        def _pair_optimum(self, node, a, b, ka, kb):
            joint = self._joint_pair(a, b, ka, kb, 10**6, node.costs[a], node.costs[b])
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
    from primal2.planners._cbs_pair import PAIR_FOUND, PAIR_LIMIT, pair_search, warm_up_pair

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
                low.nbr, low.unreachable, True, low.heuristic(g1), s1, g1, ct, block, 0, INF,
                0, low.heuristic(g2), s2, g2, ct, block, 0, INF, 0, limit,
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
