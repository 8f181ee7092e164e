"""The lifelong driver (primal2.planners.driver): when it replans, that a replan never costs a
wait, time-outs, reported planning times, and that every planner meets the same goal sequence."""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np
import pytest
from helpers.config import compose_config

from primal2.env.environment import Environment
from primal2.planners.base import make_planner
from primal2.planners.config import GreedyPlannerConfig, PIBTConfig, PlannerConfig
from primal2.planners.driver import (
    NoSolution,
    OneShotPlanner,
    Plan,
    SolverTimeout,
    path_actions,
)
from primal2.tasks.rollout import summarize
from primal2.world.distance import distance_fields
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze

# Three lanes, each its own connected component: every lifelong goal of an agent stays in its lane,
# so independent shortest paths never collide and every agent off its goal moves at every step.
LANES = [
    "@@@@@@@@@@@@",
    "@..........@",
    "@@@@@@@@@@@@",
    "@..........@",
    "@@@@@@@@@@@@",
    "@..........@",
    "@@@@@@@@@@@@",
]
STARTS = np.array([[1, 1], [3, 6], [5, 10]])
GOALS = np.array([[1, 8], [3, 2], [5, 4]])


@dataclass
class LaneConfig(PlannerConfig):
    """The keys of :class:`LaneSolver`."""

    name: str = "lane"
    horizon: Optional[int] = None
    """plans are truncated to this many steps"""
    timeout_at: Optional[int] = None
    """this solve call (0-based) raises SolverTimeout"""
    no_solution_at: Optional[int] = None
    """this solve call raises NoSolution"""
    sleep: float = 0.0
    """seconds spent in every call, after which a passed deadline raises SolverTimeout"""
    replan_every: Optional[int] = None
    """the driver's windowed replanning"""


class LaneSolver(OneShotPlanner):
    """Independent shortest paths along each agent's distance field (a test solver, configured
    by :class:`LaneConfig`).

    Attributes:
        calls: ``env.state.t`` of every solve call.
        lengths: the length of every returned plan.
    """

    name = "lane"
    schema = LaneConfig
    cfg: LaneConfig

    def __init__(self, **keys):
        super().__init__(LaneConfig(**keys))
        self.replan_every = self.cfg.replan_every

    def reset(self, env):
        super().reset(env)
        self.calls: list[int] = []
        self.lengths: list[int] = []

    def solve(self, grid, starts, goals, deadline, env):
        call = len(self.calls)
        self.calls.append(env.state.t)
        if self.cfg.sleep:
            time.sleep(self.cfg.sleep)
            if time.perf_counter() > deadline:
                raise SolverTimeout
        if call == self.cfg.timeout_at:
            raise SolverTimeout
        if call == self.cfg.no_solution_at:
            raise NoSolution
        g = grid.flat(goals)
        cells = grid.flat(starts)
        dist = distance_fields(grid)
        rows = [cells]
        while True:
            nbr = grid.neighbors[cells]  # (M, 5)
            d = dist.lookup(g, np.maximum(nbr, 0)).astype(np.int64)
            d[nbr < 0] = np.iinfo(np.int64).max
            nxt = nbr[np.arange(cells.size), d.argmin(axis=1)]
            if (nxt == cells).all():
                break
            rows.append(nxt)
            cells = nxt
        if self.cfg.horizon is not None:
            rows = rows[: self.cfg.horizon + 1]
        plan = Plan(paths=grid.unflat(np.stack(rows)))
        self.lengths.append(plan.length)
        return plan


def lane_env(mode="lifelong", max_steps=60, seed=3) -> Environment:
    return Environment(
        Grid.from_strings(LANES), 3, mode=mode, max_steps=max_steps, seed=seed,
        starts=STARTS, goals=GOALS,
    )  # fmt: skip


def run(env, planner, time_limit=None):
    """Run an episode and record, per step, the actions and which agents reached a goal."""
    from primal2.planners.episode import run_episode

    log = {"actions": [], "reached": [], "on_goal_before": [], "t": []}
    prev_on_goal = []

    def on_step(e, actions, reached):
        if actions is not None:
            log["actions"].append(actions.copy())
            log["reached"].append(reached.copy())
            log["on_goal_before"].append(prev_on_goal[-1])
            log["t"].append(e.state.t)
        prev_on_goal.append(e.state.on_goal() | ~e.state.active)

    result = run_episode(env, planner, time_limit=time_limit, on_step=on_step)
    return result, log


def arrival_steps(log) -> list[int]:
    """Steps t (1-based: the state after move t) at which some agent reached a goal."""
    return [t for t, r in zip(log["t"], log["reached"], strict=True) if r.any()]


def ideal_goals_reached(env: Environment, steps: int) -> np.ndarray:
    """Goals each agent reaches in ``steps`` moves if it moves along a shortest path at every
    step, from the env's own seeded goal sequences."""
    grid = env.grid
    out = np.zeros(env.num_agents, dtype=np.int64)
    for a in range(env.num_agents):
        cell, goal, k, t = STARTS[a], GOALS[a], 0, 0
        while True:
            t += int(distance_fields(grid).lookup(grid.flat(goal)[None], grid.flat(cell)[None])[0])
            if t > steps:
                break
            out[a] += 1
            cell = goal
            goal = env.goal_sequences.following(np.array([a]), np.array([k]), goal[None])[0]
            k += 1
    return out


# ------------------------------------------------------------------------------ replanning


def test_replans_exactly_on_arrivals_and_never_wastes_a_wait():
    env = lane_env(max_steps=60)
    planner = LaneSolver()
    result, log = run(env, planner)
    arrivals = arrival_steps(log)
    assert len(arrivals) >= 10
    # A replan at t = 0, then at every state right after an arrival (the last step is not planned).
    assert planner.calls == [0, *[t for t in arrivals if t < env.max_steps]]
    assert planner.replans == len(planner.calls)
    # Every agent moves along a shortest path at every step: the ideal count of goals, exactly.
    np.testing.assert_array_equal(env.state.goals_reached, ideal_goals_reached(env, 60))
    assert result.metrics["throughput"] == env.state.goals_reached.sum() / 60
    # In particular, the first action after each replan moves every agent that is off its goal.
    for t in planner.calls:
        moved = log["actions"][t] != 0
        assert (moved | log["on_goal_before"][t]).all()


def test_replans_when_the_plan_runs_out():
    env = lane_env(max_steps=40)
    planner = LaneSolver(horizon=2)
    _, log = run(env, planner)
    arrivals = set(arrival_steps(log))
    calls = planner.calls
    assert calls[0] == 0
    ran_out = 0
    for prev, t, length in zip(calls, calls[1:], planner.lengths, strict=False):
        # Each replan comes from an arrival or from the previous plan running out.
        assert t in arrivals or t - prev == length
        assert t - prev <= length <= 2
        ran_out += t not in arrivals
    assert ran_out >= 3
    # Short plans cost no throughput: still a shortest-path move at every step.
    np.testing.assert_array_equal(env.state.goals_reached, ideal_goals_reached(env, 40))


def test_replan_every_h_steps():
    env = lane_env(max_steps=40)
    planner = LaneSolver(replan_every=3)
    _, log = run(env, planner)
    arrivals = set(arrival_steps(log))
    calls = planner.calls
    windowed = 0
    for prev, t in itertools.pairwise(calls):
        assert t - prev <= 3
        assert t in arrivals or t - prev == 3
        windowed += t not in arrivals
    assert windowed >= 2
    np.testing.assert_array_equal(env.state.goals_reached, ideal_goals_reached(env, 40))


def test_oneshot_and_classic_through_the_driver():
    dist = np.abs(STARTS - GOALS).sum(axis=1)  # lane paths are straight
    for mode in ("oneshot", "classic"):
        env = lane_env(mode=mode, max_steps=60)
        planner = LaneSolver()
        result, _ = run(env, planner)
        m = result.metrics
        assert m["success"] is True, mode
        assert m["makespan"] == dist.max()
        assert m["sum_of_costs"] == dist.sum()
        assert m["steps"] == dist.max()
        # Replans at 0 and after every arrival but the last (the episode is over then).
        assert planner.calls == [0, *sorted(set(dist[dist < dist.max()]))]


def test_replans_when_positions_drift_from_the_plan():
    # Two agents in one lane heading for each other: independent paths collide, the env stops
    # both, and the driver must notice the drift and replan at once.
    env = Environment(
        Grid.from_strings(["@@@@@@@@", "@......@", "@@@@@@@@"]), 2, max_steps=6,
        starts=np.array([[1, 1], [1, 6]]), goals=np.array([[1, 6], [1, 1]]),
    )  # fmt: skip
    planner = LaneSolver()
    run(env, planner)
    # The plan of t = 0 has them swap cells at step 3: both stay, and the driver replans at t = 3.
    assert env.stats.collisions > 0
    assert planner.calls[:2] == [0, 3]


# ------------------------------------------------------------------------------ time-outs


def test_solver_timeout_ends_episode_with_throughput_so_far():
    env = lane_env(max_steps=60)
    planner = LaneSolver(timeout_at=4)
    result, log = run(env, planner)
    assert result.timed_out and not result.failed
    t_end = planner.calls[4]
    m = result.metrics
    assert m["steps"] == t_end == len(log["actions"])
    assert m["goals_reached"] == sum(int(r.sum()) for r in log["reached"])
    assert m["goals_reached"] == 4  # the four arrivals that caused the four replans
    assert m["throughput"] == pytest.approx(4 / t_end)
    np.testing.assert_array_equal(env.state.goals_reached, ideal_goals_reached(env, t_end))
    summary = summarize(replace(compose_config(), planner=LaneConfig()), env, result, None)
    assert summary["timed_out"] is True and summary["throughput"] == m["throughput"]
    assert summary["planner"] == "lane"


def test_solver_past_its_deadline_times_out():
    env = lane_env(max_steps=60)
    planner = LaneSolver(sleep=0.03)
    result, _ = run(env, planner, time_limit=0.01)
    assert result.timed_out
    assert result.metrics["steps"] == 0 and result.metrics["throughput"] == 0.0


def test_no_solution_sets_failed():
    env = lane_env(max_steps=60)
    planner = LaneSolver(no_solution_at=0)
    result, _ = run(env, planner)
    assert result.failed and not result.timed_out
    assert result.metrics["steps"] == 0


def test_planning_time_per_step_is_reported():
    env = lane_env(max_steps=30)
    planner = LaneSolver(sleep=0.02)
    result, _ = run(env, planner)
    assert len(result.step_seconds) == result.metrics["steps"] == 30
    replan_steps = np.asarray(result.step_seconds)[planner.calls]
    assert (replan_steps >= 0.02).all()
    summary = summarize(replace(compose_config(), planner=LaneConfig()), env, result, None)
    assert summary["max_step_seconds"] == max(result.step_seconds) >= 0.02
    assert summary["mean_step_seconds"] == pytest.approx(np.mean(result.step_seconds))
    # Steps between replans only read the plan.
    assert summary["mean_step_seconds"] < summary["max_step_seconds"]


def test_path_actions_rejects_jumps():
    paths = np.array([[[1, 1]], [[1, 2]], [[1, 4]]])
    np.testing.assert_array_equal(path_actions(paths, 0), [4])
    np.testing.assert_array_equal(path_actions(paths, 2), [0])  # past the end: stay
    with pytest.raises(ValueError, match="agent 0"):
        path_actions(paths, 1)


# ------------------------------------------------------------------------------ same goals


def goal_log(env, planner) -> dict[tuple[int, int], tuple[int, int]]:
    """``{(agent, goal index): goal cell}`` of every goal an agent held during an episode."""
    seen: dict[tuple[int, int], tuple[int, int]] = {}

    def on_step(e, actions, reached):
        s = e.state
        for a in range(e.num_agents):
            seen[(a, int(s.goal_index[a]))] = tuple(int(x) for x in s.goals[a])
            seen[(a, int(s.goal_index[a]) + 1)] = tuple(int(x) for x in s.next_goals[a])

    from primal2.planners.episode import run_episode

    run_episode(env, planner, on_step=on_step)
    return seen


def test_every_planner_meets_the_same_goal_sequence():
    grid = generate_maze(20, 0.3, 5, seed=7)
    logs = []
    planners = [
        make_planner(PIBTConfig()),
        make_planner(GreedyPlannerConfig()),
        LaneSolver(),  # independent paths: collisions happen, the driver replans on drift
    ]
    for p in planners:
        env = Environment(grid, 12, max_steps=96, seed=11)
        logs.append((goal_log(env, p), env.state.goals_reached.copy()))
    reached = [r for _, r in logs]
    # The planners really progress differently...
    assert len({tuple(r) for r in reached}) > 1
    assert max(int(r.sum()) for r in reached) >= 24
    # ...yet the k-th goal of each agent is the same for all of them.
    for other, _ in logs[1:]:
        common = logs[0][0].keys() & other.keys()
        assert len(common) >= 2 * 12
        assert sum(k >= 2 for _, k in common) >= 5  # goals drawn after arrivals, not only the first
        for key in common:
            assert logs[0][0][key] == other[key], key
