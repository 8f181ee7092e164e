"""Metrics of the paper's Sec. VI on hand-made trajectories and tiny hand-drawn worlds."""

from __future__ import annotations

import time

import numpy as np
import pytest
from helpers.config import compose_config
from hypothesis import given
from hypothesis import strategies as st

from primal2.data.episode_file import Episode
from primal2.env.environment import Environment
from primal2.eval.metrics import (
    agent_subsets,
    aggregate,
    required_arrivals,
    score_episode,
    score_recorded,
    score_result,
)
from primal2.eval.runner import relaxed_success
from primal2.planners.base import Planner
from primal2.planners.config import PlannerConfig
from primal2.planners.episode import run_episode
from primal2.world.grid import Grid


class Scripted(Planner):
    """Plays fixed joint actions, then stays; sleeps ``sleep`` seconds on call ``sleep_at``."""

    def __init__(self, actions, sleep_at=None, sleep=0.0):
        super().__init__(PlannerConfig(name="scripted", time_limit=0.05))
        self.actions = np.asarray(actions, dtype=np.int64)
        self.sleep_at, self.sleep = sleep_at, sleep

    def reset(self, env):
        super().reset(env)
        self.calls = 0

    def act(self, env, budget):
        k = self.calls
        self.calls += 1
        if k == self.sleep_at:
            time.sleep(self.sleep)
        if k < len(self.actions):
            return self.actions[k]
        return np.zeros(env.num_agents, dtype=np.int64)


class LaneRunner(Planner):
    """Every agent moves right, except agents starting in ``stuck_rows``, which never move."""

    def __init__(self, stuck_rows=(), centralized=False):
        super().__init__(PlannerConfig(name="lanes", time_limit=60.0))
        self.stuck_rows = set(stuck_rows)
        self.centralized = centralized

    def reset(self, env):
        super().reset(env)
        self.rows = env.state.positions[:, 0].copy()

    def act(self, env, budget):
        stuck = np.isin(self.rows, list(self.stuck_rows))
        return np.where(stuck | ~env.state.active, 0, 4).astype(np.int64)


def lanes_env(n: int = 20, length: int = 5) -> Environment:
    """``n`` separate one-cell-high lanes; agent i starts at the left of lane i, goal at the right."""
    rows = []
    for i in range(n):
        rows.append("." * length)
        if i < n - 1:
            rows.append("@" * length)
    grid = Grid.from_strings(rows, name="lanes")
    starts = np.array([[2 * i, 0] for i in range(n)])
    goals = np.array([[2 * i, length - 1] for i in range(n)])
    return Environment(grid, n, mode="oneshot", max_steps=20, seed=3, starts=starts, goals=goals)


# ----------------------------------------------------------------------------------- by hand
def test_lifelong_throughput_by_hand():
    s = score_episode("lifelong", steps=10, goals_reached=3, arrival_time=np.full(4, -1))
    assert s.throughput == pytest.approx(0.3)
    assert s.success is None and s.success_95 is None and s.makespan is None


def test_timeout_before_the_first_step_has_no_throughput():
    s = score_episode("lifelong", 0, 0, np.full(2, -1), step_seconds=[61.0], timed_out=True)
    assert s.throughput is None
    assert s.timed_out and s.max_step_seconds == 61.0


def test_oneshot_success_makespan_and_sum_of_costs_by_hand():
    ok = score_episode("oneshot", 7, 3, np.array([3, 5, 7]), step_seconds=[0.1, 0.3])
    assert ok.success and ok.success_95 and ok.arrived == 3
    assert ok.makespan == 7 and ok.sum_of_costs == 15
    assert ok.mean_step_seconds == pytest.approx(0.2) and ok.max_step_seconds == 0.3
    part = score_episode("oneshot", 320, 2, np.array([3, 5, -1]))
    assert not part.success and not part.success_95  # 2 of 3 < ceil(0.95 * 3)
    assert part.makespan is None and part.sum_of_costs is None


@pytest.mark.parametrize(("n", "need"), [(1, 1), (4, 4), (19, 19), (20, 19), (40, 38), (100, 95)])
def test_required_arrivals(n, need):
    assert required_arrivals(n) == need


def test_score_recorded_from_a_hand_made_trajectory():
    # 2 agents, 4 steps; one-shot: agent 0 arrives at t=2, agent 1 at t=4.
    reached = np.zeros((5, 2), dtype=bool)
    reached[2, 0] = reached[4, 1] = True
    active = np.ones((5, 2), dtype=bool)
    active[2:, 0] = False
    active[4:, 1] = False
    pos = np.zeros((5, 2, 2), dtype=np.int64)
    ep = Episode(
        meta={"mode": "oneshot"},
        grid=Grid.from_strings(["..."]),
        positions=pos,
        goals=pos.copy(),
        active=active,
        actions=np.zeros((4, 2), dtype=np.int64),
        reached=reached,
    )
    s = score_recorded(ep)
    assert s.success and s.makespan == 4 and s.sum_of_costs == 6 and s.steps == 4
    life = score_recorded(ep, mode="lifelong")
    assert life.throughput == pytest.approx(2 / 4)


# ----------------------------------------------------------------------------------- on worlds
def test_lifelong_timeout_counts_throughput_up_to_the_timeout():
    # Agent 0 reaches its goal at step 1; the third planning call (t = 2) takes 0.2 s > 0.05 s.
    grid = Grid.from_strings(["......", "......"])
    env = Environment(
        grid, 1, mode="lifelong", max_steps=128, seed=0, starts=[[0, 0]], goals=[[0, 1]]
    )
    planner = Scripted([[4], [0], [0]], sleep_at=2, sleep=0.2)
    result = run_episode(env, planner)
    s = score_result(env, result)
    assert result.timed_out and s.timed_out
    assert s.steps == 2 and s.goals_reached == 1
    assert s.throughput == pytest.approx(0.5)
    assert s.max_step_seconds >= 0.2


def test_oneshot_episode_on_a_hand_drawn_world():
    env = lanes_env(n=3, length=4)
    s = score_result(env, run_episode(env, LaneRunner()))
    assert s.success and s.makespan == 3 and s.sum_of_costs == 9


# Agent 0 stands on its goal (0, 2) in the only way from agent 1's start (0, 0) to its goal
# (0, 3): it must step into the pocket (1, 2) and come back. Agent 2 steps up onto its goal.
DETOUR = Grid.from_strings([".....", "@@.@."], name="detour")
STAY, UP, DOWN, LEFT, RIGHT = range(5)
DETOUR_ACTIONS = [
    [RIGHT, STAY, UP],  # t=1: agent 0 arrives, agent 2 arrives
    [DOWN, RIGHT, STAY],  # t=2: agent 0 leaves its goal for the pocket
    [STAY, RIGHT, STAY],  # t=3: agent 1 passes over agent 0's goal
    [STAY, RIGHT, STAY],  # t=4: agent 1 arrives
    [UP, STAY, STAY],  # t=5: agent 0 is back: all three on their goals
]


def detour_env() -> Environment:
    return Environment(
        DETOUR,
        3,
        mode="classic",
        max_steps=20,
        starts=[[0, 1], [0, 0], [1, 4]],
        goals=[[0, 2], [0, 3], [0, 4]],
    )


def test_classic_goals_reached_counts_agents_on_goals_not_arrivals(tmp_path):
    from primal2.data.episode_file import read_episode, write_rollout
    from primal2.tasks.rollout import summarize

    env = detour_env()
    meta = {"planner": "scripted", "mode": "classic", "map": "detour", "num_agents": 3, "seed": 0}
    result = write_rollout(tmp_path / "detour.mcap", env, Scripted(DETOUR_ACTIONS), meta)
    assert env.state.positions.tolist() == [[0, 2], [0, 3], [0, 4]] and env.done
    # Four arrivals (agent 0 twice), three agents on their goals: classic MAPF counts the latter.
    assert env.stats.goals_reached == 4
    m = env.metrics()
    assert m["goals_reached"] == 3 and m["steps"] == 5
    assert m["throughput"] == pytest.approx(3 / 5)
    assert m["success"] is True and m["makespan"] == 5 and m["sum_of_costs"] == 5 + 4 + 1
    for s in (score_result(env, result), score_recorded(read_episode(tmp_path / "detour.mcap"))):
        assert s.goals_reached == s.arrived == 3 and s.steps == 5
        assert s.throughput == pytest.approx(3 / 5)
        assert s.success and s.makespan == 5 and s.sum_of_costs == 10
    # The episode file keeps every arrival event.
    assert int(read_episode(tmp_path / "detour.mcap").reached.sum()) == 4
    summary = summarize(compose_config("planner=greedy"), env, result, None)
    assert summary["goals_reached"] == 3 <= summary["num_agents"]
    assert summary["success"] is True and summary["sum_of_costs"] == 10


def test_classic_goals_reached_before_the_end_counts_agents_on_goals_now():
    env = detour_env()
    env.reset()
    for actions in DETOUR_ACTIONS[:2]:
        env.step(np.array(actions))
    # t=2: agent 0 arrived and left, agent 2 stays: one agent on its goal.
    m = env.metrics()
    assert m["goals_reached"] == 1 and m["throughput"] == pytest.approx(1 / 2)
    assert m["success"] is False and m["makespan"] is None


def test_95_percent_metric_one_agent_never_moves():
    env = lanes_env(n=20)
    s = score_result(env, run_episode(env, LaneRunner(stuck_rows={0})))
    assert s.arrived == 19 and not s.success and s.success_95
    s2 = score_result(env, run_episode(env, LaneRunner(stuck_rows={0, 2})))
    assert s2.arrived == 18 and not s2.success_95


def test_95_percent_metric_of_a_centralized_planner_plans_subsets():
    """The stuck agent (lane 0) must be left out of one of the 10 seeded subsets."""
    outcomes = {}
    for seed in range(12):
        env = lanes_env(n=20)
        env.seed = seed
        planner = LaneRunner(stuck_rows={0}, centralized=True)
        s = score_result(env, run_episode(env, planner))
        assert not s.success and s.success_95  # the arrivals rule, before the subsets
        runs = relaxed_success(planner, env, s, 0.95, 10)
        subsets = agent_subsets(20, 0.95, 10, seed)
        expected = any(0 not in sub for sub in subsets)
        assert s.success_95 == expected
        first = next((k for k, sub in enumerate(subsets) if 0 not in sub), None)
        assert runs == (10 if first is None else first + 1)
        outcomes[seed] = expected
    assert set(outcomes.values()) == {True, False}  # both cases met


def test_centralized_full_success_counts_at_95_percent_without_subsets():
    env = lanes_env(n=20)
    planner = LaneRunner(centralized=True)
    s = score_result(env, run_episode(env, planner))
    assert s.success
    assert relaxed_success(planner, env, s, 0.95, 10) == 0 and s.success_95


@given(st.integers(1, 300), st.integers(0, 2**31 - 1))
def test_agent_subsets_are_seeded_distinct_and_sized(n, seed):
    a = agent_subsets(n, 0.95, 10, seed)
    b = agent_subsets(n, 0.95, 10, seed)
    m = required_arrivals(n)
    if m == n:
        assert len(a) == 1 and np.array_equal(a[0], np.arange(n))
    else:
        assert len(a) == 10
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)
        assert x.size == m and np.unique(x).size == m and x.min() >= 0 and x.max() < n


# ----------------------------------------------------------------------------------- cells
def test_aggregate_all_timed_out_is_dash_partial_is_mean():
    t = [
        score_episode("lifelong", 40, 10, np.full(2, -1), [1.0], timed_out=True).as_dict(),
        score_episode("lifelong", 0, 0, np.full(2, -1), [61.0], timed_out=True).as_dict(),
    ]
    st_all = aggregate(t)
    assert st_all.all_timed_out and st_all.throughput is None and st_all.timeouts == 2
    ok = score_episode("lifelong", 128, 64, np.full(2, -1), [0.5, 1.5]).as_dict()
    st_mix = aggregate([*t, ok])
    assert not st_mix.all_timed_out
    # the episode without a step has no throughput; the others: (0.25 + 0.5) / 2
    assert st_mix.throughput == pytest.approx(0.375)
    assert st_mix.max_step_seconds == 61.0
    assert st_mix.mean_step_seconds == pytest.approx((1.0 + 61.0 + 1.0) / 3)


def test_aggregate_oneshot_rates_and_means_over_successes():
    ms = [
        score_episode("oneshot", 9, 3, np.array([3, 5, 9])).as_dict(),
        score_episode("oneshot", 5, 3, np.array([2, 4, 5])).as_dict(),
        score_episode("oneshot", 320, 2, np.array([2, 4, -1])).as_dict(),
    ]
    c = aggregate(ms)
    assert c.success == pytest.approx(2 / 3) and c.success_95 == pytest.approx(2 / 3)
    assert c.makespan == pytest.approx(7.0) and c.sum_of_costs == pytest.approx(14.0)


# Two rows; the three agents start on the top row with goals on the bottom one, which nobody
# reaches in these four steps. Collided moves, by step:
#   t=0: agents 0 and 1 try to swap (both), agent 2 walks off the map: 3;
#   t=1: agent 0 follows agent 1 to the right, into the cell it leaves: 0;
#   t=2: agent 1 walks into agent 2, who stays, and agent 0 queues behind agent 1: 2;
#   t=3: everyone waits: 0.
COLLIDING = [[RIGHT, LEFT, UP], [RIGHT, RIGHT, STAY], [RIGHT, RIGHT, STAY], [STAY, STAY, STAY]]


def colliding_env() -> Environment:
    grid = Grid.from_strings([".....", "....."])
    starts, goals = [[0, 0], [0, 1], [0, 3]], [[1, 0], [1, 1], [1, 4]]
    return Environment(grid, 3, mode="lifelong", max_steps=4, seed=0, starts=starts, goals=goals)


def test_collision_rate_counts_every_kind_of_collided_move(tmp_path):
    from primal2.data.episode_file import read_episode, write_rollout

    env = colliding_env()
    s = score_result(env, run_episode(env, Scripted(COLLIDING)))
    assert env.stats.collisions == 5 and s.collision_rate == pytest.approx(5 / 12)
    # The same episode written to a file and scored from its states and actions.
    env = colliding_env()
    write_rollout(tmp_path / "ep.mcap", env, Scripted(COLLIDING), {"planner": "scripted"})
    again = score_recorded(read_episode(tmp_path / "ep.mcap"), mode="lifelong")
    assert again.collision_rate == pytest.approx(5 / 12)


def test_collision_rate_counts_only_the_steps_an_agent_acts():
    # One-shot agents arrived at t=3 and t=5 act in 3 and 5 steps, the third in all 7.
    s = score_episode("oneshot", 7, 2, np.array([3, 5, -1]), collisions=3)
    assert s.collision_rate == pytest.approx(3 / 15)
    assert score_episode("lifelong", 10, 0, np.full(4, -1), collisions=6).collision_rate == 0.15
    assert score_episode("lifelong", 10, 0, np.full(4, -1)).collision_rate is None
    # timed out before its first step: no rate, as no throughput
    assert score_episode("lifelong", 0, 0, np.full(4, -1), collisions=0).collision_rate is None
    st = aggregate([{"collision_rate": 0.1}, {"collision_rate": 0.3}, {"collision_rate": None}])
    assert st.collision_rate == pytest.approx(0.2)
