"""CBSH-RCT (primal2.planners.cbsh): optimal sums of costs against a brute-force joint A* (and
ODrM* with eps = 1 where present), each reasoning technique on an instance that needs it (same
optimum, smaller tree), admissible heuristics, time limits, and plans executed in the env."""

from __future__ import annotations

import dataclasses
import functools
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.joint_astar import joint_astar, plan_violations, true_soc

from primal2.env.environment import Environment
from primal2.env.goals import place_agents
from primal2.errors import ConfigError
from primal2.planners.base import make_planner
from primal2.planners.cbsh import (
    CBSSearch,
    find_conflicts,
    paths_to_plan,
    solve_cbsh,
)
from primal2.planners.config import CBSHConfig, Heuristic
from primal2.planners.driver import NoSolution, SolverTimeout
from primal2.planners.episode import run_episode
from primal2.planners.low_level import SpaceTimeAStar, warm_up
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze

ROOT = Path(__file__).resolve().parents[1]

#: Worlds that need coordination: an open room, a ring, two rooms joined by a corridor with a
#: bypass, a bottleneck cell, and a corridor with a side pocket.
WORLDS = {
    "room": ["....."] * 4,
    "ring": ["@@@@@@@", "@.....@", "@.@@@.@", "@.....@", "@@@@@@@"],
    "corridor": ["@@@@@@@@@@", "@...@@...@", "@........@", "@...@@...@", "@@@@@@@@@@"],
    "bottleneck": ["@@@@@@@", "@..@..@", "@.....@", "@..@..@", "@@@@@@@"],
    "pocket": ["@@@@@@@@@", "@.......@", "@@@.@@.@@", "@@@@@@@@@"],
}

#: Prioritized conflicts and nothing else; each variant below adds one technique to it.
ONLY_PRIORITIES = CBSHConfig.plain(prioritize_conflicts=True)

VARIANTS = {
    "plain": CBSHConfig.plain(),
    "full": CBSHConfig(),
    "prioritize": ONLY_PRIORITIES,
    "bypass": CBSHConfig.plain(prioritize_conflicts=True, bypass=True),
    "cg": CBSHConfig.plain(prioritize_conflicts=True, heuristic=Heuristic.cg),
    "dg": CBSHConfig.plain(prioritize_conflicts=True, heuristic=Heuristic.dg),
    "wdg": CBSHConfig.plain(prioritize_conflicts=True, heuristic=Heuristic.wdg),
    # The WDG edge weights from the two-agent CBSH alone (no joint A*).
    "wdg_cbs": CBSHConfig.plain(
        prioritize_conflicts=True, heuristic=Heuristic.wdg, wdg_joint_expansions=0
    ),
    # The joint A*'s bound alone where it gives up (no two-agent CBSH), cut off early.
    "wdg_joint": CBSHConfig.plain(
        prioritize_conflicts=True,
        heuristic=Heuristic.wdg,
        wdg_joint_expansions=40,
        wdg_node_limit=0,
    ),
    # The joint A* cut off at once, so that most weights take their ancestors' bounds.
    "wdg_inherit": CBSHConfig.plain(
        prioritize_conflicts=True, heuristic=Heuristic.wdg, wdg_joint_expansions=3
    ),
    "rectangle": CBSHConfig.plain(prioritize_conflicts=True, rectangle=True),
    "corridor": CBSHConfig.plain(prioritize_conflicts=True, corridor=True),
    "target": CBSHConfig.plain(prioritize_conflicts=True, target=True),
}


@functools.lru_cache(maxsize=8)
def random_instances(count: int, seed: int, max_agents: int = 3):
    """Small instances on the hand-drawn worlds and on small generated mazes, each with a
    conflict between the agents' individual shortest paths (so the search has work to do)."""
    rng = np.random.default_rng(seed)
    worlds = [Grid.from_strings(w, name=k) for k, w in WORLDS.items()]
    worlds += [generate_maze(6, 0.3, 3, seed=s) for s in range(4)]
    out = []
    while len(out) < count:
        grid = worlds[len(out) % len(worlds)]
        comp = grid.components.ravel()
        free = grid.free_flat[comp[grid.free_flat] == np.bincount(comp[grid.free_flat]).argmax()]
        m = int(rng.integers(2, max_agents + 1))
        if 2 * m > free.size:
            continue
        pick = rng.choice(free, size=2 * m, replace=False)
        low = SpaceTimeAStar(grid)
        alone = [low.search(int(s), int(g)).path for s, g in zip(pick[:m], pick[m:], strict=True)]
        pair = (grid.unflat(pick[:m]), grid.unflat(pick[m:]))
        want = joint_astar(grid, *pair)[0] if find_conflicts(alone, stay=True) else None
        if want is not None:
            out.append((grid, *pair, want))
    return tuple(out)


def solve(grid, starts, goals, options, stay=True, limit=30.0):
    warm_up()
    search = CBSSearch(
        SpaceTimeAStar(grid),
        grid.flat(starts),
        grid.flat(goals),
        stay,
        options,
        deadline=time.perf_counter() + limit,
    )
    return search.solve()


# ------------------------------------------------------------------------------ optimality
def check_against_brute_force(instances, options, max_expansions):
    """Every instance solved within the expansion budget has the brute-force optimum; the others
    report an admissible lower bound. Returns the number solved."""
    solved = 0
    for grid, starts, goals, want in instances:
        search = CBSSearch(
            SpaceTimeAStar(grid), grid.flat(starts), grid.flat(goals), True, options,
            max_expansions=max_expansions,
        )  # fmt: skip
        res = search.solve()
        where = (grid.name, starts.tolist(), goals.tolist())
        if not res.solved:
            assert res.lower_bound <= want, where
            continue
        solved += 1
        assert res.cost == want, where
        plan = paths_to_plan(grid, res.paths).paths
        assert plan_violations(grid, plan, starts, goals) == []
        assert true_soc(plan, goals) == want
    return solved


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_agrees_with_brute_force_on_small_instances(variant):
    instances = random_instances(16, seed=7)
    solved = check_against_brute_force(instances, VARIANTS[variant], 300)
    assert solved >= len(instances) - (3 if variant == "plain" else 1)


@pytest.mark.slow
@pytest.mark.parametrize(
    "variant", ["plain", "full", "wdg", "wdg_inherit", "corridor", "target", "rectangle"]
)
def test_agrees_with_brute_force_on_many_instances(variant):
    instances = random_instances(100, seed=11)
    solved = check_against_brute_force(instances, VARIANTS[variant], 5000)
    assert solved >= 0.8 * len(instances)


@pytest.mark.parametrize("stay", [True, False])
def test_agrees_with_odrmstar_eps1(stay):
    odrmstar = pytest.importorskip("primal2.planners.odrmstar")
    for seed in range(4):
        grid = generate_maze(8, 0.3, 4, seed=seed)
        starts, goals = place_agents(grid, 3 + seed % 2, seed)
        costs = "classic" if stay else "vanish"
        paths = odrmstar.solve(grid, starts, goals, 1.0, costs=costs, stats=(stats := {}))
        res = solve(grid, starts, goals, CBSHConfig(), stay=stay)
        assert res.cost == stats["cost"], (seed, paths.shape)
        assert not find_conflicts(res.paths, stay)


@pytest.mark.parametrize("stay", [True, False])
def test_every_variant_finds_the_same_optimum_on_mazes(stay):
    for seed in range(4):
        grid = generate_maze(10, 0.3, 5, seed=40 + seed)
        starts, goals = place_agents(grid, 5, seed)
        costs = set()
        for name in ("full", "wdg", "wdg_cbs", "corridor", "target", "rectangle", "bypass"):
            res = solve(grid, starts, goals, VARIANTS[name], stay=stay)
            assert not find_conflicts(res.paths, stay), name
            costs.add(res.cost)
        assert len(costs) == 1


# ------------------------------------------------------------------------------ reasoning
def expansions(rows, starts, goals, options, stay=True):
    grid = Grid.from_strings(rows)
    starts, goals = np.array(starts), np.array(goals)
    res = solve(grid, starts, goals, options, stay=stay)
    return res.cost, res.stats


def test_rectangle_reasoning_breaks_the_open_room_symmetry():
    rows = ["....."] * 5
    starts, goals = [[0, 1], [1, 0]], [[4, 3], [3, 4]]
    want, _ = joint_astar(Grid.from_strings(rows), np.array(starts), np.array(goals))
    base_cost, base = expansions(rows, starts, goals, ONLY_PRIORITIES)
    cost, stats = expansions(rows, starts, goals, VARIANTS["rectangle"])
    assert base_cost == cost == want == 13
    assert stats.kinds == {"rectangle": 1} and stats.expanded == 1
    assert base.expanded >= 10 * stats.expanded


def test_rectangle_reasoning_enters_at_an_mdd_singleton():
    # The agent at (2, 0) must step up out of its nook first, so it is not on schedule from its
    # start; from (1, 0) on (a singleton of its MDD) both agents cross the room on schedule.
    rows = [".......", ".......", ".@.....", "@......", "@......", "@......"]
    starts, goals = [[0, 0], [2, 0]], [[5, 5], [4, 6]]
    want, _ = joint_astar(Grid.from_strings(rows), np.array(starts), np.array(goals))
    at_starts = CBSHConfig.plain(prioritize_conflicts=True, rectangle=True, rectangle_mdd=False)
    for stay in (True, False):
        old_cost, old = expansions(rows, starts, goals, at_starts, stay)
        cost, stats = expansions(rows, starts, goals, VARIANTS["rectangle"], stay)
        assert old_cost == cost == want == 21  # no agent waits, so both cost models agree
        assert old.kinds == {"standard": 54} and old.expanded == 54
        assert stats.kinds == {"rectangle": 1} and stats.expanded == 1
        assert stats.late_rectangles == 1


def seeded_small_instances(count: int, seed: int):
    """Open grids (15 % walls) and mazes of sizes 6-10 with 4-6 agents, both cost models."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        size = int(rng.integers(6, 11))
        if len(out) % 4 != 3:
            free = rng.random((size, size)) > 0.15
            grid = Grid.from_strings(["".join(".@"[not f] for f in row) for row in free])
        else:
            grid = generate_maze(size, 0.3, 3, seed=int(rng.integers(1 << 30)))
        try:
            starts, goals = place_agents(grid, int(rng.integers(4, 7)), int(rng.integers(1 << 30)))
        except ConfigError:
            continue  # too few free cells for the team
        out.append((grid, starts, goals, len(out) % 4 < 2))
    return out


def test_rectangle_reasoning_keeps_the_plain_optimum_on_seeded_instances():
    late = solved = 0
    for grid, starts, goals, stay in seeded_small_instances(40, seed=3):
        flat = grid.flat(starts), grid.flat(goals)
        plain = CBSSearch(SpaceTimeAStar(grid), *flat, stay, VARIANTS["plain"], max_expansions=3000)
        want = plain.solve()
        for name in ("full", "rectangle"):
            search = CBSSearch(SpaceTimeAStar(grid), *flat, stay, VARIANTS[name])
            res = search.solve()
            assert not find_conflicts(res.paths, stay)
            if want.solved:
                assert res.cost == want.cost, (name, grid.name, starts.tolist(), goals.tolist())
            else:
                assert res.cost >= want.lower_bound
            late += search.stats.late_rectangles
        solved += want.solved
    assert solved >= 38 and late > 0


def test_corridor_reasoning_resolves_a_head_on_swap():
    rows = [
        "@@@@@@@@@@@@@",
        "@...@@@@@...@",
        "@...........@",
        "@...@@@@@...@",
        "@@@@@@@@@@@@@",
    ]
    starts, goals = [[2, 1], [2, 11]], [[2, 11], [2, 1]]
    want, _ = joint_astar(Grid.from_strings(rows), np.array(starts), np.array(goals))
    for stay in (True, False):
        base_cost, base = expansions(rows, starts, goals, ONLY_PRIORITIES, stay)
        cost, stats = expansions(rows, starts, goals, VARIANTS["corridor"], stay)
        assert cost == base_cost
        if stay:
            assert cost == want
        assert stats.kinds.get("corridor", 0) > 0
        assert 2 * stats.expanded < base.expanded


def test_target_reasoning_lets_a_finished_agent_give_way():
    rows = ["@" * 15, "@" + "." * 13 + "@", "@" * 5 + "." + "@" * 9, "@" * 15]
    starts, goals = [[1, 7], [1, 1]], [[1, 6], [1, 13]]
    want, _ = joint_astar(Grid.from_strings(rows), np.array(starts), np.array(goals))
    base_cost, base = expansions(rows, starts, goals, ONLY_PRIORITIES)
    cost, stats = expansions(rows, starts, goals, VARIANTS["target"])
    assert base_cost == cost == want
    assert stats.kinds == {"target": 1} and stats.expanded == 1 < base.expanded


def test_bypass_adopts_equal_cost_paths():
    bypasses = 0
    for seed in range(8):
        grid = Grid.from_strings(["........"] * 8)
        starts, goals = place_agents(grid, 10, seed, corridor_rule=False)
        for stay in (True, False):
            res = solve(grid, starts, goals, VARIANTS["bypass"], stay=stay)
            assert res.cost == solve(grid, starts, goals, ONLY_PRIORITIES, stay=stay).cost
            assert not find_conflicts(res.paths, stay)
            bypasses += res.stats.bypasses
    assert bypasses > 0


def test_heuristics_are_ordered_and_admissible():
    """At the root, h_CG <= h_DG <= h_WDG <= C* - g."""
    checked = 0
    for seed in range(6):
        grid = generate_maze(10, 0.3, 5, seed=seed)
        starts, goals = place_agents(grid, 6, seed)
        optimum = solve(grid, starts, goals, CBSHConfig()).cost
        hs = []
        for kind in (Heuristic.cg, Heuristic.dg, Heuristic.wdg):
            s = CBSSearch(
                SpaceTimeAStar(grid), grid.flat(starts), grid.flat(goals), True,
                CBSHConfig(heuristic=kind),
            )  # fmt: skip
            root = s._root()
            s._classify(root)
            hs.append(s._heuristic(root))
            g = root.g
        assert hs[0] <= hs[1] <= hs[2] <= optimum - g, (seed, hs, optimum - g)
        checked += hs[2] > 0
    assert checked > 0


# ------------------------------------------------------------------------------ limits, env
def impossible_instance():
    """Two agents swapping ends of a corridor: no solution, and CBS under the CG heuristic
    cannot prove it, so every search runs into its time limit however fast the machine."""
    grid = Grid.from_strings(["@@@@@@@@", "@......@", "@@@@@@@@"])
    return grid, np.array([[1, 1], [1, 6]]), np.array([[1, 6], [1, 1]])


#: CBSH-RCT short of the WDG heuristic, which proves the instance above unsolvable at once.
UNPROVING = CBSHConfig(heuristic=Heuristic.cg)


@pytest.mark.parametrize("stay", [True, False])
@pytest.mark.parametrize("joint", [5000, 0])
def test_wdg_drops_a_node_whose_pair_has_no_joint_solution(stay, joint):
    """The swap above has no joint solution (neither agent can step aside), though each agent
    alone has a path: the WDG edge weight's joint A* exhausts the pair's joint states, so the
    root is dropped and the tree is empty (formerly the weight was 1 and CBS branched for
    ever). With the two-agent CBSH alone (``wdg_joint_expansions=0``), which cannot prove it
    within its node limit, the search still branches."""
    grid, starts, goals = impossible_instance()
    low = SpaceTimeAStar(grid)
    search = CBSSearch(
        low,
        grid.flat(starts),
        grid.flat(goals),
        stay,
        CBSHConfig(wdg_joint_expansions=joint),
        max_expansions=30,
    )
    if joint:
        with pytest.raises(NoSolution, match="exhausted"):
            search.solve()
        assert search.stats.pruned == 1 and search.stats.expanded == 0
    else:
        res = search.solve()
        assert not res.solved and search.stats.expanded == 30 and search.stats.pruned == 0


def test_wdg_pruning_keeps_a_solvable_sibling():
    """Two rooms joined by a corridor, three agents: a node below the root whose constraints
    leave one pair no joint solution is dropped, and the search still ends at the brute-force
    optimum (28)."""
    grid = Grid.from_strings(WORLDS["corridor"], name="corridor")
    starts = np.array([[2, 7], [1, 1], [1, 8]])
    goals = np.array([[2, 3], [3, 8], [2, 4]])
    search = CBSSearch(
        SpaceTimeAStar(grid), grid.flat(starts), grid.flat(goals), True, CBSHConfig()
    )
    res = search.solve()
    assert res.solved and res.cost == joint_astar(grid, starts, goals)[0] == 28
    assert search.stats.pruned >= 1


def test_time_limit_raises():
    grid, starts, goals = impossible_instance()
    with pytest.raises(SolverTimeout):
        solve_cbsh(grid, starts, goals, True, UNPROVING, time_limit=0.05)


def test_time_limit_ends_the_episode():
    grid, starts, goals = impossible_instance()
    env = Environment(grid, 2, "classic", 64, seed=0, starts=starts, goals=goals)
    res = run_episode(env, make_planner(dataclasses.replace(UNPROVING, time_limit=0.05)))
    assert res.timed_out and res.metrics["steps"] == 0


@pytest.mark.slow
def test_time_limit_is_kept_on_time():
    # Wall-time bounds, loose on purpose (a loaded machine stalls): out of the default run.
    # benchmarks/bench_time_limits.py prints the overshoot.
    grid, starts, goals = impossible_instance()
    warm_up()
    for limit in (0.5, 2.0):
        t0 = time.perf_counter()
        with pytest.raises(SolverTimeout):
            solve_cbsh(grid, starts, goals, True, UNPROVING, time_limit=limit)
        assert limit <= time.perf_counter() - t0 < limit + 1.5
    env = Environment(grid, 2, "classic", 64, seed=0, starts=starts, goals=goals)
    res = run_episode(env, make_planner(dataclasses.replace(UNPROVING, time_limit=1.0)))
    assert res.timed_out and 1.0 <= res.step_seconds[-1] < 2.5


@pytest.mark.parametrize("seed", [0, 1])
def test_classic_plan_executes_collision_free_at_the_optimal_cost(seed):
    grid = generate_maze(20, 0.3, 5, seed=seed)
    env = Environment(grid, 10, "classic", 256, seed=seed)
    want = solve_cbsh(grid, env.state.positions, env.state.goals, True).cost
    res = run_episode(env, make_planner(CBSHConfig(time_limit=30)))
    m = res.metrics
    assert not res.timed_out and m["collisions"] == 0 and m["success"]
    assert m["sum_of_costs"] == want


@pytest.mark.parametrize("mode", ["oneshot", "lifelong"])
def test_oneshot_and_lifelong_plans_execute_collision_free(mode):
    grid = generate_maze(20, 0.3, 5, seed=2)
    env = Environment(grid, 8, mode, 48, seed=2)
    want = solve_cbsh(grid, env.state.positions, env.state.goals, False).cost
    planner = make_planner(CBSHConfig(time_limit=30))
    res = run_episode(env, planner)
    m = res.metrics
    assert not res.timed_out and m["collisions"] == 0 and m["goals_reached"] > 0
    if mode == "oneshot":
        assert m["success"] and m["sum_of_costs"] == want


def test_config_errors_and_registration():
    planner = make_planner(CBSHConfig())
    assert planner.name == "cbsh"
    # The schema checks the heuristic when it is built, before any planner exists.
    with pytest.raises(ConfigError, match=r"planner\.heuristic='wgd': expected one of none, cg"):
        CBSHConfig(heuristic="wgd")
    assert CBSHConfig(heuristic="dg").heuristic is Heuristic.dg
    with pytest.raises(ConfigError, match=r"planner\.wdg_joint_expansions=-1 must be >= 0"):
        CBSHConfig(wdg_joint_expansions=-1)
    with pytest.raises(ConfigError, match=r"planner\.wdg_node_limit=-1 must be >= 0"):
        CBSHConfig(wdg_node_limit=-1)


def test_wdg_node_limit_zero_weights_by_the_joint_bound_alone():
    """``wdg_node_limit=0``: where the joint A* gives up, the edge weight is its bound (at least
    1) and no two-agent CBSH runs; the search still ends at the brute-force optimum."""
    from primal2.planners._cbs_pair import PAIR_LIMIT

    sub_searches = 0
    limits = []

    class Counting(CBSSearch):
        def _pair_cbs(self, node, a, b, ka, kb):
            nonlocal sub_searches
            sub_searches += 1
            return super()._pair_cbs(node, a, b, ka, kb)

        def _joint_pair(self, a, b, ka, kb, limit):
            out = super()._joint_pair(a, b, ka, kb, limit)
            if out[0] == PAIR_LIMIT:
                limits.append(out[1])
            return out

    opts = CBSHConfig(wdg_joint_expansions=3, wdg_node_limit=0)
    for grid, starts, goals, want in random_instances(20, 3, 4):
        search = Counting(
            SpaceTimeAStar(grid), grid.flat(starts), grid.flat(goals), True, opts,
            max_expansions=200,
        )  # fmt: skip
        res = search.solve()
        assert res.cost == want if res.solved else res.lower_bound <= want
    assert limits and sub_searches == 0


@pytest.mark.slow
def test_cli_rollout(tmp_path):
    cmd = [
        sys.executable, "-m", "primal2", "task=rollout", "planner=cbsh", "planner.heuristic=dg",
        "env=maze", "env.size=20", "env.num_agents=8", "env.mode=classic", "record.rerun=false",
        f"record.out_dir={tmp_path}", f"hydra.run.dir={tmp_path}",
    ]  # fmt: skip
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["planner"] == "cbsh" and summary["success"] is True
    assert summary["collisions"] == 0 and summary["sum_of_costs"] > 0
