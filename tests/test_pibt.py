"""PIBT (primal2.planners.pibt): exact small cases of the kernel, validity of every joint move,
no starvation in lifelong MAPF, and one-shot / classic success."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.moves import joint_move_violations
from hypothesis import given, settings
from hypothesis import strategies as st

from primal2.env.collisions import resolve_moves
from primal2.env.config import Mode
from primal2.env.environment import Environment
from primal2.planners._pibt import pibt_step
from primal2.planners.base import make_planner, planner_names
from primal2.planners.config import PIBTConfig
from primal2.planners.episode import run_episode
from primal2.planners.pibt import PIBTPlanner
from primal2.world.distance import distance_fields
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.warehouse import generate_warehouse

ROOT = Path(__file__).resolve().parents[1]


def kernel(grid: Grid, positions, goals, order, active=None, noise=None) -> np.ndarray:
    """One PIBT step on ``grid``; returns the ``(N, 2)`` planned cells."""
    positions = np.asarray(positions)
    n = positions.shape[0]
    cells = grid.flat(positions)
    slots = distance_fields(grid).slots(grid.flat(np.asarray(goals)))
    active = np.ones(n, dtype=bool) if active is None else np.asarray(active)
    noise = np.zeros((n, 5)) if noise is None else noise
    occ_now = np.full(grid.num_cells, -1, dtype=np.int64)
    occ_next = np.full(grid.num_cells, -1, dtype=np.int64)
    nxt = np.empty(n, dtype=np.int64)
    pibt_step(
        grid.neighbors, distance_fields(grid).table, slots, cells, active,
        np.asarray(order, dtype=np.int64), noise, occ_now, occ_next, nxt,
        np.ones((n, 5), dtype=bool), np.zeros((n, 5)),
    )  # fmt: skip
    # The scratch arrays come back clean, ready for the next step.
    assert (occ_now == -1).all() and (occ_next == -1).all()
    return grid.unflat(nxt)


# ------------------------------------------------------------------------------ kernel, exact

CORRIDOR = ["@@@@@@@@", "@......@", "@@@@@@@@"]


def test_chain_pushing():
    # Agent 0 goes right; agents 1 and 2 stand on their goals in its way and are pushed along.
    g = Grid.from_strings(CORRIDOR)
    nxt = kernel(g, [[1, 1], [1, 2], [1, 3]], [[1, 6], [1, 2], [1, 3]], order=[0, 1, 2])
    np.testing.assert_array_equal(nxt, [[1, 2], [1, 3], [1, 4]])


def test_blocked_chain_backtracks_and_everyone_stays():
    g = Grid.from_strings(["@@@@@@", "@....@", "@@@@@@"])  # a dead end at (1, 4)
    pos = [[1, 1], [1, 2], [1, 3], [1, 4]]
    nxt = kernel(g, pos, [[1, 4], [1, 2], [1, 3], [1, 4]], order=[0, 1, 2, 3])
    np.testing.assert_array_equal(nxt, pos)


def test_pushed_agent_steps_aside_instead_of_swapping():
    g = Grid.from_strings(["@@@@@", "@...@", "@...@", "@@@@@"])
    # Agent 1's goal is agent 0's cell: it may not swap, and steps out of 0's way (down, not
    # ahead of it to the right, which ties on its own distance).
    for noise in (np.zeros((2, 5)), np.tile(np.linspace(1, 0, 5, endpoint=False), (2, 1))):
        nxt = kernel(g, [[1, 1], [1, 2]], [[1, 3], [1, 1]], order=[0, 1], noise=noise)
        np.testing.assert_array_equal(nxt, [[1, 2], [2, 2]])


def test_lower_priority_agent_waits_for_the_contested_cell():
    g = Grid.from_strings(CORRIDOR)
    nxt = kernel(g, [[1, 2], [1, 4]], [[1, 6], [1, 1]], order=[1, 0])
    np.testing.assert_array_equal(nxt, [[1, 2], [1, 3]])
    nxt = kernel(g, [[1, 2], [1, 4]], [[1, 6], [1, 1]], order=[0, 1])
    np.testing.assert_array_equal(nxt, [[1, 3], [1, 4]])


def test_inactive_agents_are_absent():
    g = Grid.from_strings(CORRIDOR)
    nxt = kernel(g, [[1, 1], [1, 2]], [[1, 6], [1, 2]], order=[0], active=[True, False])
    np.testing.assert_array_equal(nxt, [[1, 2], [1, 2]])


def test_rotation_of_four_is_planned_and_legal_in_the_env():
    g = Grid.from_strings(["@@@@", "@..@", "@..@", "@@@@"])
    pos = np.array([[1, 1], [1, 2], [2, 2], [2, 1]])  # clockwise
    goals = np.roll(pos, -1, axis=0)  # each wants the next agent's cell
    nxt = kernel(g, pos, goals, order=[0, 1, 2, 3])
    np.testing.assert_array_equal(nxt, goals)
    actions = (g.neighbors[g.flat(pos)] == g.flat(nxt)[:, None]).argmax(axis=1)
    new, collided = resolve_moves(g.move_table, g.flat(pos), actions, np.ones(4, bool), g.num_cells)
    np.testing.assert_array_equal(new, g.flat(goals))
    assert not collided.any()


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    shape=st.tuples(st.integers(2, 8), st.integers(2, 8)),
    density=st.floats(0.0, 0.4),
    fill=st.floats(0.1, 1.0),
)
def test_every_joint_move_is_valid(seed, shape, density, fill):
    rng = np.random.default_rng(seed)
    obstacles = rng.random(shape) < density
    grid = Grid(obstacles)
    free = grid.free_flat
    if free.size == 0:
        return
    n = max(1, int(fill * free.size))
    cells = rng.choice(free, n, replace=False)
    goals = rng.choice(free, n)  # any free cell, possibly unreachable or shared
    active = rng.random(n) < 0.9
    order = rng.permutation(np.flatnonzero(active))
    nxt = kernel(grid, grid.unflat(cells), grid.unflat(goals), order, active, rng.random((n, 5)))
    new = grid.flat(nxt)
    assert joint_move_violations(grid, cells, new, active) == []
    # The env's collision rules accept the whole move: nobody is stopped.
    actions = (grid.neighbors[cells] == new[:, None]).argmax(axis=1)
    res, collided = resolve_moves(grid.move_table, cells, actions, active, grid.num_cells)
    np.testing.assert_array_equal(res, new)
    assert not collided.any()


# ------------------------------------------------------------------------------ planner, exact

# A corridor with a side pocket near each end: two agents swap sides; the pushed one backs up
# to a pocket and steps into it, whichever of them has the higher priority.
POCKETS = ["@@@@@@@@@", "@@.@@@.@@", "@.......@", "@@@@@@@@@"]


@pytest.mark.parametrize("mode", ["oneshot", "classic"])
@pytest.mark.parametrize("seed", range(4))
def test_two_agents_swap_sides_via_a_side_pocket(mode, seed):
    g = Grid.from_strings(POCKETS)
    env = Environment(
        g, 2, mode=mode, max_steps=40, starts=np.array([[2, 1], [2, 7]]),
        goals=np.array([[2, 7], [2, 1]]),
    )  # fmt: skip
    visited = []
    planner = make_planner(PIBTConfig(seed=seed))
    result = run_episode(env, planner, on_step=lambda e, a, r: visited.append(e.state.positions))
    m = result.metrics
    assert m["success"] is True and m["collisions"] == 0
    # The higher-priority agent walks straight through (6 moves); the other backs up 1 cell,
    # waits 1 step in a pocket and comes back: 11 steps.
    assert (m["makespan"], m["sum_of_costs"]) == (11, 17)
    pockets = {(1, 2), (1, 6)}
    assert any(tuple(p) in pockets for step in visited for p in step)


def test_classic_agent_on_its_goal_is_pushed_away_and_comes_back():
    g = Grid.from_strings(["@@@@@@@", "@@@.@@@", "@.....@", "@@@@@@@"])
    env = Environment(
        g, 2, mode="classic", max_steps=20, starts=np.array([[2, 1], [2, 3]]),
        goals=np.array([[2, 5], [2, 3]]),
    )  # fmt: skip
    traj = []
    result = run_episode(
        env, make_planner(PIBTConfig()), on_step=lambda e, a, r: traj.append(e.state.positions)
    )
    # Agent 1 steps into the pocket to let agent 0 pass, then returns at once.
    np.testing.assert_array_equal(np.stack(traj)[:, 1], [[2, 3], [2, 3], [1, 3], [2, 3], [2, 3]])
    np.testing.assert_array_equal(np.stack(traj)[:, 0], [[2, 1], [2, 2], [2, 3], [2, 4], [2, 5]])
    assert result.metrics["success"] is True
    assert (result.metrics["makespan"], result.metrics["sum_of_costs"]) == (4, 7)


def test_priorities_reset_on_arrival_and_are_distinct():
    grid = generate_maze(20, 0.3, 5, seed=1)
    env = Environment(grid, 16, max_steps=64, seed=1)
    planner = PIBTPlanner(PIBTConfig())
    planner.reset(env)
    assert np.unique(planner.tie).size == 16
    assert (planner.tie >= 0).all() and (planner.tie < 1).all()
    prev_reached, prev_elapsed = env.state.goals_reached.copy(), planner.elapsed.copy()
    arrivals = 0
    for _ in range(48):
        actions = planner.act(env, 1.0)  # updates the priorities of the current state
        arrived = env.state.goals_reached != prev_reached
        arrivals += int(arrived.sum())
        assert (planner.elapsed[arrived] == 0).all()
        np.testing.assert_array_equal(planner.elapsed[~arrived], prev_elapsed[~arrived] + 1)
        assert np.unique(planner.elapsed + planner.tie).size == 16
        prev_reached, prev_elapsed = env.state.goals_reached.copy(), planner.elapsed.copy()
        env.step(actions)
    assert arrivals > 0


# ------------------------------------------------------------------------------ modes


@pytest.mark.parametrize("seed", range(6))
def test_oneshot_success_on_small_mazes(seed):
    grid = generate_maze(20, 0.3, 5, seed=seed)
    env = Environment(grid, 8, mode="oneshot", max_steps=256, seed=seed)
    result = run_episode(env, make_planner(PIBTConfig()))
    m = result.metrics
    assert m["success"] is True and m["collisions"] == 0
    lower = distance_fields(env.grid).lookup(
        env.grid.flat(env._first_goals), env.grid.flat(env._starts)
    )
    assert m["sum_of_costs"] >= lower.sum() and m["makespan"] >= lower.max()


@pytest.mark.parametrize("seed", range(6))
def test_classic_success_on_small_mazes(seed):
    grid = generate_maze(10, 0.2, 5, seed=seed)
    env = Environment(grid, 4, mode="classic", max_steps=256, seed=seed)
    result = run_episode(env, make_planner(PIBTConfig()))
    assert result.metrics["success"] is True and result.metrics["collisions"] == 0
    assert env.state.on_goal().all()


# ------------------------------------------------------------------------------ lifelong


def lifelong_check(num_agents: int, steps: int) -> np.ndarray:
    """Run PIBT on the warehouse; check every joint move; return goals reached per agent."""
    grid = generate_warehouse()
    env = Environment(grid, num_agents, max_steps=steps, seed=5, corridor_placement=False)
    env.warm_up()
    planner = make_planner(PIBTConfig())
    planner.reset(env)
    while not env.done:
        s = env.state
        actions = planner.act(env, 1.0)
        cells = grid.flat(s.positions)
        planned = grid.neighbors[cells, actions]
        assert joint_move_violations(grid, cells, planned, s.active) == [], s.t
        res = env.step(actions)
        assert not res.collided.any(), s.t
        np.testing.assert_array_equal(grid.flat(env.state.positions), planned)
    assert env.stats.collisions == 0
    return env.state.goals_reached


def test_lifelong_warehouse_256_agents_short():
    reached = lifelong_check(256, 400)
    assert reached.sum() / 400 > 1.5  # throughput
    assert (reached >= 1).mean() > 0.9


@pytest.mark.slow
def test_lifelong_warehouse_256_agents_10k_steps_no_starvation():
    reached = lifelong_check(256, 10_000)
    print(f"min goals per agent over 10^4 steps: {reached.min()}, mean {reached.mean():.1f}")
    assert reached.min() >= 1


# ------------------------------------------------------------------------------ config, CLI


def test_registered_serves_every_mode_and_is_deterministic():
    assert "pibt" in planner_names()
    assert PIBTPlanner.modes == frozenset(Mode)
    grid = generate_maze(20, 0.3, 5, seed=2)

    def actions_of(seed: int) -> np.ndarray:
        env = Environment(grid, 24, max_steps=64, seed=3)
        actions = []
        run_episode(
            env, make_planner(PIBTConfig(seed=seed)), on_step=lambda e, a, r: actions.append(a)
        )
        return np.stack(actions[1:])

    runs = [actions_of(seed) for seed in (0, 0, 1)]
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_time_limit_ends_the_episode():
    env = Environment(generate_maze(20, 0.3, 5, seed=0), 8, max_steps=64)
    result = run_episode(env, make_planner(PIBTConfig(time_limit=1e-9)))
    assert result.timed_out and result.metrics["steps"] == 0


def test_cli_rollout(tmp_path):
    cmd = [
        sys.executable, "-m", "primal2", "task=rollout", "planner=pibt", "planner.seed=2",
        "env=maze", "env.size=20", "env.num_agents=12", "env.max_steps=48", "record.rerun=false",
        f"record.out_dir={tmp_path}", f"hydra.run.dir={tmp_path}",
    ]  # fmt: skip
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["planner"] == "pibt" and summary["steps"] == 48
    assert summary["collisions"] == 0 and summary["goals_reached"] > 0
    assert 0 < summary["mean_step_seconds"] <= summary["max_step_seconds"]
    assert (tmp_path / "episode.mcap").is_file()
