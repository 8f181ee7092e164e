"""ODrM* (primal2.planners.odrmstar): optimal at ε = 1 against a brute-force joint A*, within ε
of it above, valid plans, time limits, unsolvable instances, and runs in every env mode."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.config import compose_config
from helpers.joint_astar import joint_astar, plan_violations, true_soc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from primal2.env.environment import Environment
from primal2.env.goals import place_agents
from primal2.errors import ConfigError
from primal2.planners import low_level, odrmstar
from primal2.planners.base import make_planner
from primal2.planners.cbsh import CBSSearch
from primal2.planners.config import CBSHConfig, ODrMStarConfig, PIBTConfig
from primal2.planners.driver import NoSolution, SolverTimeout
from primal2.planners.episode import run_episode
from primal2.planners.odrmstar import ODrMStarPlanner, solve, warm_up
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze

ROOT = Path(__file__).resolve().parents[1]

#: Worlds where agents must give way: a corridor with a side pocket, a doorway between two
#: rooms, a ring, a T junction, and an open room with pillars.
WORLDS = {
    "pocket": ["@@@@@@@@", "@......@", "@@@.@@@@", "@@@@@@@@"],
    "doorway": ["...@...", "...@...", ".......", "...@...", "...@..."],
    "ring": [".....", ".@@@.", "....."],
    "tee": ["@@.@@", ".....", "@@.@@", "@@.@@"],
    "pillars": [".....", ".@.@.", ".....", ".@.@.", "....."],
}

VARIANTS = {
    "ODrM*": {},
    "rM*": {"operator_decomposition": False},
    "ODM*": {"recursive": False},
    "M*": {"recursive": False, "operator_decomposition": False},
    "no memory": {"col_set_memory": False},
}


@functools.lru_cache(maxsize=4)
def solvable_instances(count: int, seed: int) -> list:
    """``count`` random solvable 2-3 agent instances on the worlds above, with their optimum."""
    rng = np.random.default_rng(seed)
    out = []
    trial = 0
    while len(out) < count:
        name = list(WORLDS)[trial % len(WORLDS)]
        grid = Grid.from_strings(WORLDS[name], name=name)
        free = grid.unflat(grid.free_flat)
        m = 2 + trial % 2
        trial += 1
        pick = rng.choice(len(free), 2 * m, replace=False)
        starts, goals = free[pick[:m]], free[pick[m:]]
        opt, _ = joint_astar(grid, starts, goals)
        if opt is not None:
            out.append((grid, starts, goals, opt))
    return out


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    warm_up()


# ------------------------------------------------------------------------------ the oracle
def test_oracle_on_hand_solved_instances():
    pocket = WORLDS["pocket"]
    # Head on in a corridor: one agent ducks into the pocket (2 extra moves), the other waits 1.
    soc, paths = joint_astar(pocket, [(1, 1), (1, 5)], [(1, 5), (1, 1)])
    assert soc == 4 + 6 + 1 and true_soc(paths, [(1, 5), (1, 1)]) == soc
    assert plan_violations(pocket, paths, [(1, 1), (1, 5)], [(1, 5), (1, 1)]) == []
    # An agent resting on its goal must step aside and come back: its waits there count (3, not
    # the 2 moves a free wait on the goal would charge).
    soc, paths = joint_astar(pocket, [(1, 3), (1, 1)], [(1, 3), (1, 5)])
    assert soc == 3 + 4
    # Without the pocket no one can pass.
    assert joint_astar(["@@@@@@@", "@.....@", "@@@@@@@"], [(1, 1), (1, 5)], [(1, 5), (1, 1)]) == (
        None,
        None,
    )


# ------------------------------------------------------------------------------ optimality
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_eps1_matches_the_brute_force_optimum(variant):
    for grid, starts, goals, opt in solvable_instances(40, seed=1):
        paths = solve(grid, starts, goals, 1.0, stats=(stats := {}), **VARIANTS[variant])
        assert plan_violations(grid, paths, starts, goals) == []
        assert true_soc(paths, goals) == opt == stats["cost"], (grid.name, starts, goals)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_eps1_matches_the_brute_force_on_random_grids(data):
    h = data.draw(st.integers(3, 5))
    w = data.draw(st.integers(3, 5))
    blocked = data.draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w))
    obstacles = np.array(blocked).reshape(h, w) & (np.arange(h * w).reshape(h, w) % 3 == 0)
    grid = Grid(obstacles)
    free = grid.unflat(grid.free_flat)
    m = data.draw(st.integers(2, 3))
    if len(free) < 2 * m:
        return
    pick = data.draw(st.permutations(range(len(free))))[: 2 * m]
    starts, goals = free[list(pick[:m])], free[list(pick[m:])]
    opt, _ = joint_astar(grid, starts, goals)
    if opt is None:
        return
    paths = solve(grid, starts, goals, 1.0)
    assert plan_violations(grid, paths, starts, goals) == []
    assert true_soc(paths, goals) == opt


def cbsh_optimum(grid, starts, goals, costs):
    """CBSH's optimal sum of costs (classic: agents stay on their goals; vanish: they leave)."""
    low_level.warm_up()
    stay = costs == "classic"
    low = low_level.SpaceTimeAStar(grid)
    search = CBSSearch(
        low,
        grid.flat(starts),
        grid.flat(goals),
        stay,
        CBSHConfig(),
        deadline=time.perf_counter() + 30,
    )
    res = search.solve()
    assert res.solved
    return res.cost, res.stats.expanded


@pytest.mark.parametrize("costs", ["vanish", "classic"])
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_eps1_optimum_on_a_reported_maze(variant, costs):
    # A reported counterexample: ε = 1 ODrM* cost 91 with vanish costs, CBSH 90. Collision-set
    # memory (asked for here: it is on by default) makes a node's successors depend on the path
    # that reached it, which cuts optimal paths: it is ignored at ε = 1.
    grid = generate_maze(10, 0.3, 5, seed=119)
    starts, goals = place_agents(grid, 7, 19, corridor_rule=False)
    kw = {"col_set_memory": True, **VARIANTS[variant]}
    paths = solve(grid, starts, goals, 1.0, costs=costs, stats=(stats := {}), **kw)
    assert stats["cost"] == 90
    if costs == "classic":
        assert plan_violations(grid, paths, starts, goals) == []
        assert true_soc(paths, goals) == 90


def conflicted_mazes(count, size, agents, seed0, costs):
    """Small mazes whose agents' shortest paths conflict (CBSH expands nodes), with CBSH's
    optimum."""
    for seed in range(seed0, seed0 + count):
        grid = generate_maze(size, 0.3, 3, seed=seed)
        starts, goals = place_agents(grid, agents, seed, corridor_rule=False)
        opt, expanded = cbsh_optimum(grid, starts, goals, costs)
        if expanded:
            yield grid, starts, goals, opt


@pytest.mark.parametrize("costs", ["vanish", "classic"])
def test_eps1_matches_cbsh_on_small_mazes(costs):
    # 4 agents in 9x9 mazes: vanish costs too (the brute-force oracle knows classic only).
    checked = 0
    for grid, starts, goals, opt in conflicted_mazes(40, 6, 4, 0, costs):
        for variant in ("ODrM*", "rM*", "ODM*", "M*"):
            solve(grid, starts, goals, 1.0, costs=costs, stats=(stats := {}), **VARIANTS[variant])
            assert stats["cost"] == opt, (variant, starts.tolist(), goals.tolist())
        checked += 1
    assert checked >= 20


@pytest.mark.slow
@pytest.mark.parametrize("costs", ["vanish", "classic"])
def test_eps1_matches_cbsh_on_larger_mazes(costs):
    # 5-6 agents in 13x13 mazes; an instance ODrM* cannot solve in time is skipped.
    solved = 0
    for agents in (5, 6):
        for grid, starts, goals, opt in conflicted_mazes(25, 10, agents, 100 * agents, costs):
            try:
                deadline = time.perf_counter() + 10
                solve(grid, starts, goals, 1.0, deadline, costs=costs, stats=(stats := {}))
            except SolverTimeout:
                continue
            assert stats["cost"] == opt, (starts.tolist(), goals.tolist())
            solved += 1
    assert solved >= 20


@pytest.mark.parametrize("eps", [2.0, 3.0])
@pytest.mark.parametrize("variant", ["ODrM*", "M*"])
def test_inflated_plans_are_valid_and_within_eps(eps, variant):
    for grid, starts, goals, opt in solvable_instances(40, seed=2):
        paths = solve(grid, starts, goals, eps, **VARIANTS[variant])
        assert plan_violations(grid, paths, starts, goals) == []
        assert opt <= true_soc(paths, goals) <= eps * opt


@pytest.mark.parametrize("costs", ["parked", "commit"])
@pytest.mark.parametrize("variant", ["ODrM*", "M*", "no memory"])
def test_each_true_cost_state_space_alone_is_optimal_and_within_eps(costs, variant):
    # costs="classic" races the two state spaces of the true sum of costs: each must be exact.
    for grid, starts, goals, opt in solvable_instances(40, seed=1):
        paths = solve(
            grid, starts, goals, 1.0, costs=costs, stats=(stats := {}), **VARIANTS[variant]
        )
        assert plan_violations(grid, paths, starts, goals) == []
        assert true_soc(paths, goals) == opt == stats["cost"], (grid.name, starts, goals)
    for grid, starts, goals, opt in solvable_instances(40, seed=2):
        paths = solve(grid, starts, goals, 2.0, costs=costs, **VARIANTS[variant])
        assert plan_violations(grid, paths, starts, goals) == []
        assert opt <= true_soc(paths, goals) <= 2 * opt


@pytest.mark.parametrize("size, seed, parked_nodes", [(40, 13, 4000), (20, 12, 16000)])
def test_a_goal_in_the_way_is_solved_in_both_state_spaces(size, seed, parked_nodes):
    # Slow instances of the benchmark (8 agents, maze density 0.3): an agent parked on its goal
    # must make way. Counting its waits there took the parked space about 35,000 nodes; with
    # solved paths keyed by their cost and replayed across wait counts it takes 2,104 and 14,606,
    # and the commit space under 4,500; the race answers within the same budget.
    grid = generate_maze(size, 0.3, 10, seed=seed)
    starts, goals = place_agents(grid, 8, seed)
    solve(grid, starts, goals, 2.0, costs="parked", max_nodes=1 << 15, stats=(parked := {}))
    assert parked["nodes"] < parked_nodes
    solve(grid, starts, goals, 2.0, costs="commit", max_nodes=1 << 15, stats=(commit := {}))
    assert commit["nodes"] < 4500
    paths = solve(grid, starts, goals, 2.0, max_nodes=1 << 15, stats=(stats := {}))
    assert plan_violations(grid, paths, starts, goals) == []
    assert true_soc(paths, goals) == stats["cost"]


def test_pair_tables_solve_a_dense_maze_where_agents_must_make_way():
    # 8 agents in a 13x13 maze (density 0.2, seed 2): two goals lie in one dead-end corridor, so
    # one agent must wait for the other to pass; the sum of distances leaves a deep depression
    # there, and without pair tables neither state space solves it in 2^18 nodes (several s).
    grid = generate_maze(10, 0.2, 10, seed=2)
    starts, goals = place_agents(grid, 8, 2)
    paths = solve(grid, starts, goals, 2.0, max_nodes=1 << 18, stats=(stats := {}))
    assert stats["pair_tables"] > 0
    assert plan_violations(grid, paths, starts, goals) == []
    assert true_soc(paths, goals) == stats["cost"]


@pytest.mark.slow
def test_without_pair_tables_the_dense_maze_runs_out_of_nodes():
    grid = generate_maze(10, 0.2, 10, seed=2)
    starts, goals = place_agents(grid, 8, 2)
    # The two ε searches alone (the race's greedy contestant solves it even without the tables).
    with pytest.raises(SolverTimeout):
        solve(grid, starts, goals, 2.0, max_nodes=1 << 18, pair_tables=False, greedy_factor=1.0)


@pytest.mark.parametrize("costs", ["classic", "vanish"])
def test_plans_with_pair_tables_from_the_first_search_stay_within_eps(costs, monkeypatch):
    # Tables built at once (no expansion threshold) on every small instance: the heuristic with
    # the pairs' excess stays a lower bound, so the plans stay within ε of the optimum.
    monkeypatch.setattr(odrmstar, "PAIR_TRIGGER", 0.0)
    built = 0
    for grid, starts, goals, opt in solvable_instances(40, seed=2):
        paths = solve(grid, starts, goals, 2.0, costs=costs, stats=(stats := {}))
        built += stats["pair_tables"]
        if costs == "classic":
            assert plan_violations(grid, paths, starts, goals) == []
            assert opt <= true_soc(paths, goals) <= 2 * opt
        else:
            # ε = 1 does without the tables: its cost is the vanish optimum.
            solve(grid, starts, goals, 1.0, costs=costs, stats=(best := {}))
            assert (paths[-1] == goals).all()
            assert best["cost"] <= stats["cost"] <= 2 * best["cost"]
    assert built > 0


def _classic_search_state(grid, starts, goals, tables=1, triples=0):
    """The compiled state of a classic (parked) ODrM* search of ``grid`` at ε = 2 with room for
    ``tables`` pair tables and ``triples`` triple tables, its top planner made (planner 0),
    nothing expanded."""
    from primal2.planners import _mstar
    from primal2.world.distance import distance_fields

    s_flat, g_flat = grid.flat(np.asarray(starts)), grid.flat(np.asarray(goals))
    fields = distance_fields(grid)
    slots = fields.slots(g_flat)
    dist = fields.table[slots].astype(np.int32)
    free = grid.free_flat.astype(np.int32)
    m, v = len(s_flat), free.size + 2
    pmax = grid.num_free
    iparams = np.array([1, 1, 1, m, _mstar.CLASSIC, pmax, v, 0], np.int64)
    caps = np.array([64, 64 * (m + 4), 128, 256, 1024], np.int64)
    state, arrays = _mstar.allocate(
        grid.neighbors.astype(np.int32),
        dist,
        g_flat.astype(np.int32),
        np.array([2.0, 0.0]),
        iparams,
        caps,
        free,
        tables,
        triples,
    )
    _mstar._intern_colset(state, np.empty(0, dtype=np.int32), 0)
    _mstar._planner_of(state, _mstar._intern_group(state, np.arange(m).astype(np.int32), m))
    return state, arrays, s_flat, g_flat


def test_pair_heuristic_counts_the_waits_of_a_parked_agent_that_must_leave():
    # Agent 0 rests on its goal in a corridor and agent 1 must pass it: 0 has to duck into the
    # pocket and come back. Parked there after p waits, 0 pays those p waits when it leaves, so
    # the pair's cost to go is p more than from its goal cell, and the heuristic must see them
    # (else the waits are free for it: a plateau of parked states, one per p).
    from primal2.planners import _mstar

    grid = Grid.from_strings(["@@@@@@@@@@", "@........@", "@@@@.@@@@@", "@@@@@@@@@@"])
    starts, goals = [(1, 4), (1, 1)], [(1, 4), (1, 8)]
    opt, _ = joint_astar(grid, starts, goals)
    state, arrays, s_flat, g_flat = _classic_search_state(grid, starts, goals)
    assert _mstar._build_pair(state, 0, 1)
    hw = grid.num_cells
    for p in (1, 3, 7):
        key = np.array([g_flat[0] + hw * p, s_flat[1]], dtype=np.int32)
        h, dead = _mstar._node_h(state, 0, 0, key)
        assert dead == 0 and h == opt + p, p
    # Past pmax a parked agent stays for good: agent 1 can then never pass.
    key = np.array([g_flat[0] + hw * (grid.num_free + 1), s_flat[1]], dtype=np.int32)
    assert _mstar._node_h(state, 0, 0, key)[1] != 0
    del arrays


def test_pair_table_is_the_two_agent_optimum_from_every_joint_start():
    # The table is built backwards from the goals over the joint graph without storing it: each
    # entry must be the brute-force optimum of the two agents alone from those cells.
    from primal2.planners import _mstar

    grid = Grid.from_strings(["@@@@@@@@", "@......@", "@@@.@@@@", "@@@@@@@@"])
    starts, goals = [(1, 3), (1, 5)], [(1, 6), (1, 1)]
    state, arrays, _, _ = _classic_search_state(grid, starts, goals)
    assert _mstar._build_pair(state, 0, 1)
    free = grid.free_flat
    v = free.size + 2
    tab = arrays[_mstar.A_PTAB][: v * v]
    for ia, ca in enumerate(free):
        for ib, cb in enumerate(free):
            got = int(tab[ia * v + ib])
            if ca == cb:
                assert got == _mstar.INF
                continue
            opt, _ = joint_astar(grid, grid.unflat(np.array([ca, cb])), np.array(goals))
            assert got == (_mstar.INF if opt is None else opt), (ca, cb)
    del arrays


def _full_triple(arrays, s, v):
    """Triple table ``s`` of a search's arrays over every joint vertex, ``(V**3,)``: its entry
    ``(ia * V + ib) * V + ic``, -1 outside its region."""
    from primal2.planners import _mstar

    q = _mstar.TK * s
    off, sizes = int(arrays[_mstar.A_TKEY][q + 1]), arrays[_mstar.A_TKEY][q + 2 : q + 5]
    pool = arrays[_mstar.A_TTAB]
    ridx = pool[off - 3 * v : off].reshape(3, v).astype(np.int64)
    tab = pool[off : off + int(np.prod(sizes))].reshape(*(int(r) for r in sizes))
    ia, ib, ic = np.meshgrid(ridx[0], ridx[1], ridx[2], indexing="ij")
    inside = (ia >= 0) & (ib >= 0) & (ic >= 0)
    full = np.full((v, v, v), -1, dtype=np.int64)
    full[inside] = tab[ia[inside], ib[inside], ic[inside]]
    return full.ravel()


def test_triple_table_is_the_three_agent_optimum_from_every_joint_start():
    # The pair tables' backward Dijkstra over three agents: each entry must be the brute-force
    # optimum of the three alone from those cells.
    from primal2.planners import _mstar

    grid = Grid.from_strings(["@@@@@@@@", "@......@", "@@@.@@@@", "@@@@@@@@"])
    starts, goals = [(1, 1), (1, 3), (1, 6)], [(1, 6), (1, 1), (1, 5)]
    state, arrays, _, _ = _classic_search_state(grid, starts, goals, triples=1)
    assert _mstar._build_triple(state, np.arange(3, dtype=np.int32), -1, -1)
    free = grid.free_flat
    v = free.size + 2
    tab = _full_triple(arrays, 0, v)
    checked = 0
    for ia, ca in enumerate(free):
        for ib, cb in enumerate(free):
            for ic, cc in enumerate(free):
                got = int(tab[(ia * v + ib) * v + ic])
                if len({ca, cb, cc}) < 3:
                    assert got == _mstar.INF
                    continue
                opt, _ = joint_astar(grid, grid.unflat(np.array([ca, cb, cc])), np.array(goals))
                assert got == (_mstar.INF if opt is None else opt), (ca, cb, cc)
                checked += opt is not None
    assert checked > 0
    del arrays


def test_triple_table_over_a_region_is_a_lower_bound_and_exact_inside():
    # A triple table built over the cells the planner's nodes hold (within a slack) is -1 outside
    # that region, where it reads the pairs' bound; every entry, read through _triple_cost, is a
    # lower bound of the brute-force optimum, and with a slack that covers the maze it is the
    # full table.
    from primal2.planners import _mstar

    grid = Grid.from_strings(["@@@@@@@@@", "@.......@", "@@@.@@@@@", "@@@@@@@@@"])
    starts, goals = [(1, 1), (1, 3), (1, 7)], [(1, 7), (1, 1), (1, 6)]
    free = grid.free_flat
    v = free.size + 2
    ag = np.arange(3, dtype=np.int32)
    state, arrays, s_flat, _ = _classic_search_state(grid, starts, goals, tables=3, triples=2)
    for a, b in ((0, 1), (0, 2), (1, 2)):
        assert _mstar._build_pair(state, a, b)
    pairs, _ = _mstar._node_h(state, 0, 0, s_flat.astype(np.int32))
    assert _mstar._get_node(state, 0, 0, s_flat.astype(np.int32), 3) >= 0
    assert _mstar._build_triple(state, ag, 0, 1)
    assert _mstar._build_triple(state, ag, 0, 20)
    region, wide = _full_triple(arrays, 0, v), _full_triple(arrays, 1, v)
    outside = int((region < 0).sum())
    # The table's vertices under CLASSIC's table model (COMMIT): the free cells and the goal.
    nv = free.size + 1
    assert 0 < outside < v**3 and (wide.reshape(v, v, v)[:nv, :nv, :nv] >= 0).all()
    # The region's table stores its joint vertices only.
    tkey = arrays[_mstar.A_TKEY]
    assert tkey[2] * tkey[3] * tkey[4] < nv**3 == tkey[_mstar.TK + 2] ** 3
    state2, arrays2, _, _ = _classic_search_state(grid, starts, goals, triples=1)
    assert _mstar._build_triple(state2, ag, -1, -1)
    assert np.array_equal(wide, _full_triple(arrays2, 0, v))
    exact = 0
    for ca in free:
        for cb in free:
            for cc in free:
                if len({ca, cb, cc}) < 3:
                    continue
                opt, _ = joint_astar(grid, grid.unflat(np.array([ca, cb, cc])), np.array(goals))
                got = _mstar._triple_cost(state, 0, ag, ca, cb, cc, _mstar.CLASSIC)
                if opt is None:
                    continue
                assert got <= opt, (ca, cb, cc)
                exact += got == opt
    assert exact > 0
    # At the start (whose optimal plan leaves this small region) it is still no weaker than the
    # pairs' bound, which it falls back to outside.
    key = s_flat.astype(np.int32)
    start = _mstar._triple_cost(state, 0, ag, *key, _mstar.CLASSIC)
    assert pairs <= start <= joint_astar(grid, starts, goals)[0]
    del arrays, arrays2


def test_triple_heuristic_sees_what_the_pairs_miss():
    # Three agents in a corridor with one pocket: each pair alone needs the pocket once, but all
    # three must take turns in it. The pairs' bound falls short of the optimum; the triple table
    # is exact at a standard node, and within the optimum at the intermediate nodes of a step.
    from primal2.planners import _mstar

    grid = Grid.from_strings(["@@@@@@@@", "@......@", "@@@.@@@@", "@@@@@@@@"])
    starts, goals = [(1, 1), (1, 3), (1, 6)], [(1, 6), (1, 1), (1, 5)]
    opt, _ = joint_astar(grid, starts, goals)
    state, arrays, s_flat, _ = _classic_search_state(grid, starts, goals, tables=3, triples=1)
    key = s_flat.astype(np.int32)
    for a, b in ((0, 1), (0, 2), (1, 2)):
        assert _mstar._build_pair(state, a, b)
    pairs, dead = _mstar._node_h(state, 0, 0, key)
    assert dead == 0 and pairs < opt
    assert _mstar._build_triple(state, np.arange(3, dtype=np.int32), -1, -1)
    assert _mstar._node_h(state, 0, 0, key) == (opt, 0)
    # Agent 0 has made the first move of the joint step (key: its new cell, then its origin).
    nbr = grid.neighbors[key[0]]
    for to in nbr[nbr >= 0]:
        inter = np.array([to, key[1], key[2], key[0]], dtype=np.int32)
        h, _ = _mstar._node_h(state, 0, 1, inter)
        rest, _ = joint_astar(grid, grid.unflat(np.array([to, key[1], key[2]])), np.array(goals))
        # Every plan from the intermediate node completes the step: at most 1 + the optimum
        # after agent 0's move (which it has paid), and at least the bound.
        assert pairs <= h and (rest is None or h <= rest + 2)
    del arrays


@pytest.mark.parametrize("costs", ["classic", "parked", "commit"])
def test_plans_with_triple_tables_from_the_first_search_stay_within_eps(costs, monkeypatch):
    # Pair and triple tables built at once: every three-agent planner's heuristic reads its
    # triple table, and the plans stay within ε of the optimum in every true-cost state space.
    monkeypatch.setattr(odrmstar, "PAIR_TRIGGER", 0.0)
    monkeypatch.setattr(odrmstar, "TRIPLE_TRIGGER", 0.0)
    built = 0
    for grid, starts, goals, opt in solvable_instances(40, seed=5):
        paths = solve(grid, starts, goals, 2.0, costs=costs, greedy_factor=1.0, stats=(st := {}))
        built += st["triple_tables"]
        assert plan_violations(grid, paths, starts, goals) == []
        assert opt <= true_soc(paths, goals) == st["cost"] <= 2 * opt
    assert built > 0


def test_a_maze_of_more_than_128_vertices_builds_a_region_triple_table():
    # 20 x 20 maze, density 0.7, seed 1 (V = 266): a three-agent planner builds a table over
    # its region (at most TRIPLE_MAX_ENTRIES joint vertices, not V^3), and the call expands
    # under half of what it does with pairs only (52,000 against 234,000).
    from primal2.planners import _mstar

    grid = generate_maze(20, 0.7, 10, seed=1)
    starts, goals = place_agents(grid, 8, 1)
    v = grid.free_flat.size + 2
    assert v > 128 and v**3 > _mstar.TRIPLE_MAX_ENTRIES
    paths = solve(grid, starts, goals, 2.0, stats=(with_t := {}))
    solve(grid, starts, goals, 2.0, triple_tables=False, stats=(pairs := {}))
    assert with_t["triple_tables"] >= 1 and pairs["triple_tables"] == 0
    assert with_t["expanded"] * 2 < pairs["expanded"]
    assert plan_violations(grid, paths, starts, goals) == []
    assert true_soc(paths, goals) == with_t["cost"]


def test_start_bound_is_a_lower_bound_and_exact_for_two_agents():
    from primal2.planners import _mstar

    exact = 0
    for grid, starts, goals, opt in solvable_instances(40, seed=3):
        m = len(starts)
        state, arrays, s_flat, _ = _classic_search_state(grid, starts, goals, tables=m)
        low = int(_mstar.start_bound(state, s_flat.astype(np.int32)))
        dist = arrays[_mstar.A_DIST][np.arange(m), s_flat].sum()
        assert dist <= low <= opt
        if m == 2:
            assert low == opt
            exact += 1
        del arrays
    assert exact > 0


def test_the_race_takes_a_greedy_plan_only_within_eps_of_its_bound():
    # 8 agents in a 10x10 maze of one-wide corridors (density 0.6, seed 14): the sum of
    # distances is 99 and the plans cost 165-225, so the ε = 2 searches of both state spaces
    # wander for some 230,000 expansions. The race's greedy search (g + 3ε·h) finds a plan
    # in a few thousand, and it is taken because it costs at most ε times a lower bound of the
    # optimum (here the sum of distances raised by the best pairing's pair-table excess).
    grid = generate_maze(10, 0.6, 10, seed=14)
    starts, goals = place_agents(grid, 8, 14)
    paths = solve(grid, starts, goals, 2.0, max_nodes=1 << 18, stats=(stats := {}))
    assert stats["model"] == "greedy" and stats["expanded"] < 50_000
    assert stats["cost"] <= 2 * stats["bound"] and stats["bound"] >= 99
    assert plan_violations(grid, paths, starts, goals) == []
    assert true_soc(paths, goals) == stats["cost"]


def test_a_rejected_greedy_plan_restarts_the_contestant_less_greedy():
    # 13 x 13 maze, density 0.6, seed 8: the greedy plan at 3ε costs more than ε times any
    # bound of the optimum and is rejected; the contestant then runs again at once at 2ε, and
    # that plan is certified, long before the ε searches answer (49,000 expansions).
    grid = generate_maze(13, 0.6, 10, seed=8)
    starts, goals = place_agents(grid, 8, 8)
    paths = solve(grid, starts, goals, 2.0, stats=(stats := {}))
    assert stats["rejected"] == 1 and stats["model"] == "greedy"
    assert stats["cost"] <= 2 * stats["bound"] and stats["expanded"] < 10_000
    assert plan_violations(grid, paths, starts, goals) == []
    assert true_soc(paths, goals) == stats["cost"]
    # Without the greedy contestant the ε searches answer, after many more expansions.
    solve(grid, starts, goals, 2.0, stats=(once := {}), greedy_factor=1.0)
    assert once["model"] != "greedy" and once["expanded"] > 5 * stats["expanded"]


@pytest.mark.slow
def test_without_the_greedy_contestant_the_corridor_maze_runs_out_of_nodes():
    # The greedy contestant answers this corridor maze within 2,000 nodes; the two ε searches
    # alone need some 160,000 (with the triple tables; without them, more than 2^18).
    grid = generate_maze(10, 0.6, 10, seed=14)
    starts, goals = place_agents(grid, 8, 14)
    with pytest.raises(SolverTimeout):
        solve(grid, starts, goals, 2.0, max_nodes=1 << 16, greedy_factor=1.0)
    paths = solve(grid, starts, goals, 2.0, max_nodes=1 << 16, stats=(stats := {}))
    assert stats["model"] == "greedy" and plan_violations(grid, paths, starts, goals) == []


def test_greedy_plans_stay_within_eps_of_the_optimum(monkeypatch):
    # The greedy contestant first in every round: its plans are taken (they are within ε of the
    # bound) or rejected, and what the race returns stays within ε of the optimum.
    monkeypatch.setattr(odrmstar, "GREEDY_POSITION", 0)
    greedy = 0
    for grid, starts, goals, opt in solvable_instances(40, seed=4):
        paths = solve(grid, starts, goals, 2.0, stats=(stats := {}))
        greedy += stats["model"] == "greedy"
        assert plan_violations(grid, paths, starts, goals) == []
        assert opt <= true_soc(paths, goals) == stats["cost"] <= 2 * opt
    assert greedy > 0


def test_a_node_on_a_solved_path_is_keyed_by_its_whole_cost():
    # Its h is the cost to go along the path already found: g + h is a solution's cost, not an
    # estimate to inflate (else a search from a start one step away runs past it first).
    from primal2.planners import _mstar

    grid = Grid.from_strings(["......", "......"])
    starts, goals = [(0, 0), (1, 0)], [(0, 5), (1, 5)]
    state, arrays, s_flat, _ = _classic_search_state(grid, starts, goals)
    x = _mstar._get_node(state, 0, 0, s_flat.astype(np.int32), 2)
    n32, n64 = arrays[_mstar.A_N32], arrays[_mstar.A_N64]
    n32[x, _mstar.F_G] = 3
    n32[x, _mstar.F_H] = 10
    _mstar._push(state, 0, x)
    assert arrays[_mstar.A_HKEY][0] == 3 + 2.0 * 10
    n64[x, _mstar.L_FWD] = x
    _mstar._push(state, 0, x)
    assert sorted(arrays[_mstar.A_HKEY][:2]) == [3 + 10, 3 + 2.0 * 10]
    del arrays


def test_a_sub_planner_replays_a_solved_path_for_a_start_that_differs_in_wait_counts():
    # 6 agents in a small maze: sub-planners are asked again from starts whose agents parked on
    # their goals have waited more or less; 142 searches without the replay, 73 with it.
    grid = generate_maze(8, 0.3, 10, seed=13)
    starts, goals = place_agents(grid, 6, 13)
    paths = solve(grid, starts, goals, 2.0, costs="parked", stats=(stats := {}))
    assert stats["searches"] < 100 and stats["reused"] > 0
    assert plan_violations(grid, paths, starts, goals) == []
    assert true_soc(paths, goals) == stats["cost"]
    opt, _ = cbsh_optimum(grid, starts, goals, "classic")
    assert opt <= stats["cost"] <= 2 * opt
    solve(grid, starts, goals, 2.0, costs="parked", reuse_solved=False, stats=(former := {}))
    assert former["reused"] == 0 and former["searches"] > stats["searches"]


def test_dominated_parked_children_are_not_searched_and_stay_exact():
    # A child with the cells of a node already reached at no higher cost, and no fewer waits
    # counted, is linked to that node: 1,840 expansions without it, 296 with it, same cost.
    grid = generate_maze(8, 0.3, 10, seed=27)
    starts, goals = place_agents(grid, 5, 27)
    kw = {"costs": "parked", "prune_dominated": True}
    paths = solve(grid, starts, goals, 2.0, stats=(stats := {}), **kw)
    assert stats["dominated"] > 0 and stats["expanded"] < 600
    assert plan_violations(grid, paths, starts, goals) == []
    assert true_soc(paths, goals) == stats["cost"]
    for grid, starts, goals, opt in solvable_instances(40, seed=1):
        paths = solve(grid, starts, goals, 1.0, stats=(stats := {}), **kw)
        assert plan_violations(grid, paths, starts, goals) == []
        assert true_soc(paths, goals) == opt == stats["cost"]


def test_the_race_resumes_its_searches_instead_of_starting_them_again():
    # 8 agents, size 10, density 0.3, seed 0: more tries of the race than searches, since each
    # contestant's search (the two state spaces and the greedy one) starts once, and a later
    # round carries on where the earlier one stopped.
    grid = generate_maze(10, 0.3, 10, seed=0)
    starts, goals = place_agents(grid, 8, 0)
    paths = solve(grid, starts, goals, 2.0, stats=(stats := {}))
    assert stats["tries"] > stats["attempts"] == 3
    assert plan_violations(grid, paths, starts, goals) == []
    assert true_soc(paths, goals) == stats["cost"]


def test_free_wait_costs_count_no_wait_on_the_goal():
    pocket = Grid.from_strings(WORLDS["pocket"])
    starts, goals = np.array([(1, 3), (1, 1)]), np.array([(1, 3), (1, 5)])
    solve(pocket, starts, goals, 1.0, costs="free_wait", stats=(stats := {}))
    assert stats["cost"] == 2 + 4  # the resting agent pays only its two moves
    solve(pocket, starts, goals, 1.0, stats=(stats := {}))
    assert stats["cost"] == 3 + 4


def test_vanish_costs_let_agents_share_a_goal_and_leave():
    # Both agents head for the far end of a dead-end corridor; the first to arrive leaves the
    # world, so the second can follow it in.
    grid = Grid.from_strings(["@@@@@@", "@....@", "@@@@@@"])
    starts, goals = np.array([(1, 2), (1, 1)]), np.array([(1, 4), (1, 4)])
    with pytest.raises(NoSolution):
        solve(grid, starts, goals, 1.0)
    paths = solve(grid, starts, goals, 1.0, costs="vanish", stats=(stats := {}))
    assert stats["cost"] == 2 + 3
    assert (paths[-1] == goals).all()


def test_solutions_are_deterministic():
    grid = generate_maze(20, 0.3, 10, seed=5)
    starts, goals = place_agents(grid, 8, 5)
    a = solve(grid, starts, goals, 2.0)
    b = solve(grid, starts, goals, 2.0)
    assert np.array_equal(a, b)


# ------------------------------------------------------------------------------ failure modes
def test_unreachable_goal_is_no_solution_at_once():
    grid = Grid.from_strings(["..@..", "..@..", "..@.."])
    # A deadline already past: the answer comes before any search (which would time out).
    with pytest.raises(NoSolution, match="unreachable"):
        solve(grid, [(0, 0), (2, 4)], [(0, 4), (2, 3)], 1.0, time.perf_counter() - 1)


def test_jointly_unsolvable_instance_is_no_solution():
    # Two agents must swap ends of a corridor with no room to pass: the space is exhausted.
    grid = Grid.from_strings(["@@@@@@@", "@.....@", "@@@@@@@"])
    with pytest.raises(NoSolution, match="no solution"):
        solve(grid, [(1, 1), (1, 5)], [(1, 5), (1, 1)], 1.0, time.perf_counter() + 30)
    with pytest.raises(NoSolution, match="share a goal"):
        solve(grid, [(1, 1), (1, 5)], [(1, 3), (1, 3)], 1.0)


def hard_instance():
    """8 agents in a 23x23 maze: optimal (ε = 1) ODrM* needs far more than 0.5 s here."""
    grid = generate_maze(20, 0.3, 10, seed=12)
    return grid, *place_agents(grid, 8, 12)


def test_time_limit_raises():
    grid, starts, goals = hard_instance()
    with pytest.raises(SolverTimeout):
        solve(grid, starts, goals, 1.0, time.perf_counter() + 0.05)


@pytest.mark.slow
def test_time_limit_is_honoured():
    # Wall-time bounds, loose on purpose (a loaded machine stalls): out of the default run.
    # benchmarks/bench_time_limits.py prints the overshoot.
    grid, starts, goals = hard_instance()
    for limit in (0.5, 1.0):
        t0 = time.perf_counter()
        with pytest.raises(SolverTimeout):
            solve(grid, starts, goals, 1.0, t0 + limit)
        assert limit <= time.perf_counter() - t0 < limit + 1.5


def test_settings_errors_name_the_key():
    # The schema checks its keys when it is built, before any planner exists.
    with pytest.raises(ConfigError, match=r"planner\.inflation=0\.5"):
        ODrMStarConfig(inflation=0.5)
    with pytest.raises(ConfigError, match=r"planner\.time_limit=0"):
        ODrMStarConfig(time_limit=0.0)
    with pytest.raises(ConfigError, match=r"planner\.time_limit=-1"):
        ODrMStarConfig(time_limit=-1.0)
    with pytest.raises(ConfigError, match=r"planner\.max_nodes=8"):
        ODrMStarConfig(max_nodes=8)
    with pytest.raises(ConfigError, match="inflation"):
        solve(Grid.from_strings(["..."]), [(0, 0)], [(0, 2)], 0.9)
    # No silent default any more: a null inflation is refused at composition, naming the key.
    with pytest.raises(Exception, match=r"planner\.inflation"):
        compose_config("planner=odrmstar", "planner.inflation=null")
    with pytest.raises(ConfigError, match=r"planner=odrmstar takes a ODrMStarConfig"):
        make_planner(PIBTConfig(name="odrmstar"))


# ------------------------------------------------------------------------------ as a planner
def planner(**kw) -> ODrMStarPlanner:
    return make_planner(ODrMStarConfig(**kw))


def test_classic_plan_executes_without_collisions():
    for seed in range(3):
        grid = generate_maze(20, 0.3, 10, seed=seed)
        env = Environment(grid, 8, mode="classic", max_steps=256, seed=seed)
        p = planner(inflation=1.5)
        res = run_episode(env, p, track_valid=False)
        m = res.metrics
        assert m["success"] and m["collisions"] == 0
        assert p.replans == 1  # classic MAPF: one plan, executed to its end
        assert not res.timed_out and not res.failed
        # The env's sum of costs is the plan's (the solver's cost, with ε = 1.5 bounded).
        assert m["sum_of_costs"] == p.stats["cost"]


def test_oneshot_and_lifelong_rollouts_run_without_collisions():
    grid = generate_maze(20, 0.3, 10, seed=3)
    env = Environment(grid, 8, mode="oneshot", max_steps=256, seed=3)
    res = run_episode(env, planner(inflation=2.0))
    assert res.metrics["success"] and res.metrics["collisions"] == 0
    env = Environment(grid, 8, mode="lifelong", max_steps=48, seed=3)
    p = planner(inflation=3.0)
    res = run_episode(env, p)
    assert res.metrics["steps"] == 48 and res.metrics["collisions"] == 0
    assert res.metrics["goals_reached"] > 0 and p.replans >= 2


def test_planner_time_limit_ends_the_episode_as_timed_out():
    grid = generate_maze(20, 0.3, 10, seed=12)
    starts, goals = place_agents(grid, 8, 12)
    env = Environment(grid, 8, mode="classic", max_steps=64, starts=starts, goals=goals)
    res = run_episode(env, planner(inflation=1.0, time_limit=0.3))
    assert res.timed_out and res.metrics["steps"] == 0


def test_cli_lifelong_rollout(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "primal2",
            "task=rollout",
            "planner=odrmstar",
            "env=maze",
            "env.num_agents=8",
            "env.size=20",
            "env.max_steps=32",
            "record.rerun=false",
            f"hydra.run.dir={tmp_path}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["planner"] == "odrmstar" and summary["mode"] == "lifelong"
    assert summary["steps"] == 32 and summary["collisions"] == 0
    assert summary["goals_reached"] > 0 and not summary["timed_out"]
    assert Path(summary["episode"]).exists()
