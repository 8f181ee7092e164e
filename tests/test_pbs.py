"""Windowed PBS (primal2.planners.pbs): conflict detection, priorities and replanning on small
worlds, the waiting fallback of an exhausted tree, the replanning cadence, time limits, and
collision-free lifelong runs in the env."""

from __future__ import annotations

import contextlib
import itertools
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from primal2.env.environment import Environment
from primal2.errors import ConfigError
from primal2.planners import pbs as pbs_module
from primal2.planners.base import make_planner
from primal2.planners.config import PBSConfig, WindowFallback
from primal2.planners.driver import SolverTimeout
from primal2.planners.episode import run_episode
from primal2.planners.low_level import SpaceTimeAStar, warm_up
from primal2.planners.pbs import (
    WindowedPBS,
    _first_conflict,
    _first_conflict_indexed,
    resolve_first_step,
)
from primal2.planners.sipp import WindowPaths
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.warehouse import generate_warehouse

ROOT = Path(__file__).resolve().parents[1]


def flat(grid: Grid, *rc) -> np.ndarray:
    return grid.flat(np.array(rc))


def test_first_conflict_finds_the_earliest_vertex_or_swap():
    n = 20
    # Agent 1 follows agent 0 (legal); agent 2 meets agent 0 head on at t = 2 (a swap at t = 3
    # would come later); agents 3 and 4 swap at t = 1.
    paths = np.array(
        [
            [0, 1, 2, 3],
            [5, 0, 1, 2],
            [4, 3, 2, 1],
            [10, 11, 11, 11],
            [11, 10, 10, 10],
        ]
    )
    assert _first_conflict(paths, n) == (1, 3, 4)
    assert _first_conflict(paths[:3], n) == (2, 0, 2)
    assert _first_conflict(paths[:2], n) == (-1, -1, -1)
    # Absent (vanished) agents conflict with nobody.
    gone = np.array([[0, 1, -1, -1], [2, 2, 1, 0]])
    assert _first_conflict(gone, n) == (-1, -1, -1)
    assert _first_conflict(np.array([[0, 1, 1], [2, 2, 1]]), n) == (2, 0, 1)


def test_indexed_first_conflict_equals_the_dense_scan():
    rng = np.random.default_rng(1)
    for _ in range(300):
        n, steps = int(rng.integers(1, 9)), int(rng.integers(1, 7))
        paths = rng.integers(-1, 10, size=(n, steps))
        wp = WindowPaths(paths, 10)
        got = _first_conflict_indexed(wp.head, wp.nxt, wp.paths)
        assert got == _first_conflict(paths, 10)


def test_nodes_hold_only_their_changes():
    # A node keeps the rows it replanned and its priority pair, not N rows and an N x N matrix;
    # the full paths of any node are rebuilt from its branch and obey its priorities.
    grid = generate_maze(20, 0.3, 5, seed=3)
    env = Environment(grid, 40, "lifelong", 1, seed=3)
    s = env.state
    pbs = WindowedPBS(SpaceTimeAStar(grid), grid.flat(s.positions), grid.flat(s.goals), False, 5)
    paths, solved = pbs.solve()
    assert pbs.stats.expanded >= 3
    assert _first_conflict(paths, grid.num_cells)[0] == -1 or not solved
    node, seen = pbs.best, 0
    while node.parent is not None:
        assert node.agents.size < pbs.n and node.paths.shape == (node.agents.size, 6)
        assert not hasattr(node, "higher")
        full = pbs.paths_of(node)
        np.testing.assert_array_equal(full[node.agents], node.paths)
        hi, lo = node.pair
        # lo's row avoids every agent above it, hi among them.
        above = np.zeros(pbs.n, dtype=bool)
        above[pbs._closure(lo, pbs._up)] = True
        assert above[hi] and pbs.wp.obeys(lo, above)
        node, seen = node.parent, seen + 1
    assert node is pbs.root and seen >= 1


def test_priorities_resolve_a_crossing_within_the_window():
    grid = Grid.from_strings(["....."] * 5)
    low = SpaceTimeAStar(grid)
    starts = flat(grid, (2, 0), (0, 2))
    goals = flat(grid, (2, 4), (4, 2))
    pbs = WindowedPBS(low, starts, goals, stay=False, window=5)
    paths, solved = pbs.solve()
    assert solved and _first_conflict(paths, grid.num_cells)[0] == -1
    assert pbs.stats.expanded >= 1
    # One agent keeps its shortest path, the other pays exactly one wait or detour.
    root = pbs.root.paths
    assert _first_conflict(root, grid.num_cells)[0] == 2
    arrivals = sorted(int(np.flatnonzero(p == g)[0]) for p, g in zip(paths, goals, strict=True))
    assert arrivals in ([4, 5], [4, 6])


def test_window_limits_what_is_resolved():
    grid = Grid.from_strings(["..........", "..........", ".........."])
    low = SpaceTimeAStar(grid)
    starts = flat(grid, (1, 0), (1, 9))
    goals = flat(grid, (1, 9), (1, 0))
    # They meet at t = 4 or 5: beyond a window of 2 nothing is resolved.
    short = WindowedPBS(low, starts, goals, stay=True, window=2)
    paths, solved = short.solve()
    assert solved and short.stats.expanded == 0
    long = WindowedPBS(low, starts, goals, stay=True, window=6)
    paths, solved = long.solve()
    assert solved and long.stats.expanded >= 1
    assert _first_conflict(paths, grid.num_cells)[0] == -1


def test_exhausted_tree_falls_back_to_waiting():
    grid = Grid.from_strings(["@@@@@@", "@....@", "@@@@@@"])
    low = SpaceTimeAStar(grid)
    starts = flat(grid, (1, 2), (1, 3))
    goals = flat(grid, (1, 4), (1, 1))
    pbs = WindowedPBS(low, starts, goals, stay=True, window=5)
    paths, solved = pbs.solve()
    assert not solved and pbs.stats.fallback
    step = resolve_first_step(grid, paths, stay=True)
    # The two moves would swap: both wait.
    np.testing.assert_array_equal(step[1], step[0])
    env = Environment(grid, 2, "lifelong", 4, starts=grid.unflat(starts), goals=grid.unflat(goals))
    planner = make_planner(PBSConfig(fallback=WindowFallback.wait))
    res = run_episode(env, planner)
    assert res.metrics["collisions"] == 0 and planner.fallbacks == 4 and not res.timed_out


def test_fallback_lets_the_free_agents_move():
    grid = Grid.from_strings(["@@@@@@@@", "@....@.@", "@@@@@@.@", "@......@", "@@@@@@@@"])
    low = SpaceTimeAStar(grid)
    starts = flat(grid, (1, 2), (1, 3), (3, 1))
    goals = flat(grid, (1, 4), (1, 1), (3, 6))
    paths, solved = WindowedPBS(low, starts, goals, stay=True, window=5).solve()
    assert not solved
    step = resolve_first_step(grid, paths, stay=True)
    assert step[1, 2] == flat(grid, (3, 2))[0] and (step[1, :2] == step[0, :2]).all()


def test_search_deadline_ends_the_tree_search_with_the_best_node():
    # The crossing of the test above, with the tree search's share of time already spent: the
    # search returns its best node (still conflicting) instead of raising SolverTimeout.
    grid = Grid.from_strings(["....."] * 5)
    low = SpaceTimeAStar(grid)
    starts = flat(grid, (2, 0), (0, 2))
    goals = flat(grid, (2, 4), (4, 2))
    now = time.perf_counter()
    pbs = WindowedPBS(low, starts, goals, False, 5, now + 600, search_deadline=now - 1)
    paths, solved = pbs.solve()
    assert not solved and pbs.stats.fallback and pbs.stats.expanded == 0
    assert _first_conflict(paths, grid.num_cells)[0] == 2


def test_expansion_budget_ends_the_tree_search_with_the_best_node():
    grid = Grid.from_strings(["....."] * 5)
    starts = flat(grid, (2, 0), (0, 2))
    goals = flat(grid, (2, 4), (4, 2))
    pbs = WindowedPBS(SpaceTimeAStar(grid), starts, goals, False, 5, max_expansions=0)
    paths, solved = pbs.solve()
    assert not solved and pbs.stats.fallback and pbs.stats.expanded == 0
    assert _first_conflict(paths, grid.num_cells)[0] == 2
    pbs = WindowedPBS(SpaceTimeAStar(grid), starts, goals, False, 5, max_expansions=1)
    assert pbs.solve()[1] and pbs.stats.expanded == 1


def test_random_restart_plans_a_collision_free_window():
    grid = generate_maze(20, 0.3, 5, seed=3)
    env = Environment(grid, 24, "lifelong", 1, seed=3)
    low = SpaceTimeAStar(grid)
    s = env.state
    pbs = WindowedPBS(low, grid.flat(s.positions), grid.flat(s.goals), False, 5)
    rng = np.random.default_rng(0)
    paths = next(p for p in (pbs.restart(rng) for _ in range(20)) if p is not None)
    assert paths.shape == (24, 6) and _first_conflict(paths, grid.num_cells)[0] == -1
    assert (paths[:, 0] == grid.flat(s.positions)).all() and pbs.stats.restarts >= 1


def test_a_failed_window_falls_back_to_restarts_not_a_timeout(monkeypatch):
    # Every tree search gives up at once (as a hard window out of its share of time would):
    # the random restarts plan the windows, and the episode runs to its end without a timeout.
    def give_up(self, root):
        raise pbs_module._SearchOver

    monkeypatch.setattr(WindowedPBS, "_search", give_up)
    grid = generate_maze(20, 0.3, 5, seed=4)
    env = Environment(grid, 16, "lifelong", 40, seed=4)
    planner = make_planner(PBSConfig())
    res = run_episode(env, planner)
    assert not res.timed_out and res.metrics["steps"] == 40 and res.metrics["collisions"] == 0
    assert planner.fallbacks == planner.replans and planner.restarted >= 1
    assert planner.restarted + planner.waited == planner.fallbacks
    assert res.metrics["goals_reached"] > 0


def test_a_failed_window_is_searched_again_over_a_shorter_window(monkeypatch):
    # Every search over the full window gives up at once; the one-step window then plans every
    # replan, and the episode runs collision-free with goals reached.
    search = WindowedPBS._search

    def give_up_long(self, root):
        if self.window > 1:
            raise pbs_module._SearchOver
        return search(self, root)

    monkeypatch.setattr(WindowedPBS, "_search", give_up_long)
    grid = generate_maze(20, 0.3, 5, seed=4)
    env = Environment(grid, 16, "lifelong", 40, seed=4)
    planner = make_planner(PBSConfig(fallback_window=1))
    res = run_episode(env, planner)
    assert not res.timed_out and res.metrics["steps"] == 40 and res.metrics["collisions"] == 0
    assert planner.fallbacks == planner.replans == planner.shortened
    assert planner.restarted == planner.waited == 0 and res.metrics["goals_reached"] > 0
    with pytest.raises(ConfigError, match=r"planner\.fallback_window=-1"):
        PBSConfig(fallback_window=-1)


def test_replanning_cadence():
    grid = generate_maze(20, 0.3, 5, seed=4)
    env = Environment(grid, 12, "lifelong", 60, seed=4)
    planner = make_planner(PBSConfig(window=5, horizon=3))
    calls: list[int] = []
    solve = planner.solve

    def spy(grid, starts, goals, deadline, e):
        calls.append(e.state.t)
        return solve(grid, starts, goals, deadline, e)

    planner.solve = spy
    res = run_episode(env, planner)
    assert planner.replan_every == 3 and res.metrics["collisions"] == 0
    gaps = np.diff(calls)
    assert gaps.max() <= 3 and (gaps < 3).any()
    # A replan sooner than h steps after the last one follows an arrival at the step before.
    arrivals = env.stats.reached_per_step
    for prev, t in itertools.pairwise(calls):
        assert t - prev == 3 or arrivals[t - 1] > 0


@pytest.mark.parametrize("mode", ["oneshot", "classic"])
def test_oneshot_and_classic_runs(mode):
    grid = generate_maze(20, 0.3, 5, seed=2)
    env = Environment(grid, 12, mode, 200, seed=2)
    res = run_episode(env, make_planner(PBSConfig()))
    assert res.metrics["collisions"] == 0 and not res.timed_out
    assert res.metrics["goals_reached"] >= 10


def test_lifelong_maze_64_agents_short():
    grid = generate_maze(40, 0.3, 10, seed=0)
    env = Environment(grid, 64, "lifelong", 100, seed=0)
    res = run_episode(env, make_planner(PBSConfig()))
    m = res.metrics
    assert m["collisions"] == 0 and not res.timed_out and m["throughput"] > 0.5


@pytest.mark.slow
@pytest.mark.parametrize("world", ["warehouse", "maze"])
def test_lifelong_64_agents_1000_steps_collision_free(world):
    if world == "warehouse":
        grid = generate_warehouse()
    else:
        grid = generate_maze(40, 0.3, 10, seed=3)
    env = Environment(grid, 64, "lifelong", 1000, seed=3)
    planner = make_planner(PBSConfig())
    res = run_episode(env, planner)
    m = res.metrics
    assert m["steps"] == 1000 and m["collisions"] == 0 and not res.timed_out
    assert m["throughput"] > 0.3


def crowded_warehouse() -> Environment:
    """2048 agents in the warehouse (a first plan needs 2048 distance fields and searches)."""
    return Environment(generate_warehouse(), 2048, "lifelong", 8, seed=0)


def test_time_limit_raises():
    env = crowded_warehouse()
    warm_up()
    low, grid, s = SpaceTimeAStar(env.grid), env.grid, env.state
    # Limits no machine can meet, so that the outcome does not depend on its speed.
    with pytest.raises(SolverTimeout):
        WindowedPBS(
            low, grid.flat(s.positions), grid.flat(s.goals), False, 5, time.perf_counter() - 1.0
        ).solve()
    res = run_episode(env, make_planner(PBSConfig(time_limit=1e-6)))
    assert res.timed_out and res.metrics["steps"] == 0


@pytest.mark.slow
def test_time_limit_raises_on_time():
    # Wall-time bounds, loose on purpose (a loaded machine stalls): out of the default run.
    # benchmarks/bench_time_limits.py prints the overshoot.
    env = crowded_warehouse()
    grid = env.grid
    warm_up()
    low = SpaceTimeAStar(grid)
    s = env.state
    # 2048 agents: a fast machine plans the window within the limit, a slow one gives up at
    # it; either way the call ends within it (plus a loose margin).
    limit = 0.05
    t0 = time.perf_counter()
    with contextlib.suppress(SolverTimeout):
        WindowedPBS(
            low, grid.flat(s.positions), grid.flat(s.goals), False, 5, time.perf_counter() + limit
        ).solve()
    assert time.perf_counter() - t0 < limit + 1.5
    res = run_episode(env, make_planner(PBSConfig(time_limit=limit)))
    assert max(res.step_seconds) < limit + 1.5
    assert res.timed_out or res.metrics["steps"] == env.max_steps


def test_config_errors():
    # The schema checks its keys when it is built, before any planner exists.
    with pytest.raises(ConfigError, match=r"planner\.window=0 and planner\.horizon=5"):
        PBSConfig(window=0)
    with pytest.raises(ConfigError, match=r"planner\.horizon=0"):
        PBSConfig(horizon=0)
    with pytest.raises(ConfigError, match=r"planner\.time_limit=0"):
        PBSConfig(time_limit=0.0)
    with pytest.raises(ConfigError, match=r"planner\.search_share=1"):
        PBSConfig(search_share=1.0)
    with pytest.raises(ConfigError, match=r"planner\.restarts=-1"):
        PBSConfig(restarts=-1)
    with pytest.raises(ConfigError, match=r"planner\.expansions_per_agent=0"):
        PBSConfig(expansions_per_agent=0)


@pytest.mark.slow
def test_cli_rollout(tmp_path):
    cmd = [
        sys.executable, "-m", "primal2", "task=rollout", "planner=pbs", "planner.horizon=3",
        "env=maze", "env.size=20", "env.num_agents=16", "env.max_steps=48", "record.rerun=false",
        f"record.out_dir={tmp_path}", f"hydra.run.dir={tmp_path}",
    ]  # fmt: skip
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["planner"] == "pbs" and summary["steps"] == 48
    assert summary["collisions"] == 0 and summary["goals_reached"] > 0


def test_pibt_fallback_moves_a_crowd_that_waiting_leaves_stuck():
    # Every tree search stops after one expansion and no restart is tried, so crowded windows
    # fail: planner.fallback=pibt (the default) then takes one PIBT step (collision-free,
    # checked by the env) where planner.fallback=wait waits with the best node's conflicts
    # resolved.
    grid = generate_maze(20, 0.3, 5, seed=3)
    goals = {}
    for fallback in ("wait", "pibt"):
        env = Environment(grid, 120, "lifelong", 24, seed=3)
        planner = make_planner(
            PBSConfig(expansions_per_agent=1e-6, restarts=0, fallback=WindowFallback(fallback))
        )
        res = run_episode(env, planner)
        assert res.metrics["collisions"] == 0 and not res.timed_out and planner.waited > 0
        assert planner.pibt_steps == (planner.waited if fallback == "pibt" else 0)
        goals[fallback] = res.metrics["goals_reached"]
    assert goals["pibt"] > goals["wait"]
