"""The environment: modes, placement, lifelong goal sequences, metrics and input checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from primal2.env.config import (
    Channel,
    ConventionsConfig,
    EnvConfig,
    MazeEnvConfig,
    Mode,
    MovingAIEnvConfig,
    ObservationConfig,
    RewardConfig,
    WarehouseEnvConfig,
)
from primal2.env.environment import Environment
from primal2.env.factory import make_env, make_grid, world_meta
from primal2.env.goals import GoalSequences, place_agents
from primal2.errors import ConfigError, Primal2Error
from primal2.world.corridors import corridors
from primal2.world.distance import distance_fields
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.movingai import read_scen
from primal2.world.warehouse import generate_warehouse

STAY, UP, DOWN, LEFT, RIGHT = range(5)
LINE = Grid.from_strings(["......"])


def random_valid(env: Environment, rng: np.random.Generator) -> np.ndarray:
    m = env.valid_actions()
    return (rng.random(m.shape) * m + m).argmax(axis=1)


# ------------------------------------------------------------------------------ modes


def test_classic_success_makespan_and_sum_of_costs():
    env = Environment(LINE, 2, mode="classic", starts=[[0, 0], [0, 5]], goals=[[0, 2], [0, 4]])
    res = env.step(np.array([RIGHT, LEFT]))
    assert res.reached.tolist() == [False, True] and not res.done
    m = env.metrics()
    assert m["success"] is False and m["makespan"] is None and m["sum_of_costs"] is None
    # Agent 1 leaves its goal and comes back: its cost counts from the last arrival.
    env.step(np.array([RIGHT, RIGHT]))
    assert env.state.arrival_time.tolist() == [2, -1]
    res = env.step(np.array([STAY, LEFT]))
    assert res.done and res.reached.tolist() == [False, True]
    m = env.metrics()
    assert m["success"] is True and m["makespan"] == 3 and m["sum_of_costs"] == 5
    # Three arrivals, two agents on their goals: classic MAPF counts the agents.
    assert env.stats.goals_reached == 3 and env.state.goals_reached.tolist() == [1, 2]
    assert m["goals_reached"] == 2 and m["steps"] == 3 and m["throughput"] == pytest.approx(2 / 3)
    assert env.state.active.all()


def test_oneshot_vanishing_and_episode_end():
    env = Environment(LINE, 2, mode="oneshot", starts=[[0, 0], [0, 5]], goals=[[0, 2], [0, 4]])
    res = env.step(np.array([RIGHT, LEFT]))
    assert res.reached.tolist() == [False, True]
    assert env.state.active.tolist() == [True, False] and not env.done
    assert env.state.arrival_time.tolist() == [-1, 1]
    assert env.metrics()["success"] is False
    res = env.step(np.array([RIGHT, RIGHT]))  # agent 1's action is ignored
    assert env.state.positions.tolist() == [[0, 2], [0, 4]]
    assert res.reached.tolist() == [True, False] and res.done
    m = env.metrics()
    assert m["success"] is True and m["makespan"] == 2 and m["sum_of_costs"] == 3
    assert env.state.goals_reached.tolist() == [1, 1]
    # Vanished agents can only stay.
    assert env.valid_actions().tolist() == [[True, False, False, False, False]] * 2


def test_max_steps_ends_every_mode():
    for mode in Mode:
        env = Environment(LINE, 1, mode=mode, starts=[[0, 0]], goals=[[0, 5]], max_steps=3)
        for _ in range(3):
            assert not env.done
            res = env.step(np.array([STAY]))
        assert res.done and env.done and env.state.t == 3
        if mode != Mode.lifelong:
            assert env.metrics()["success"] is False
        else:
            assert env.metrics()["success"] is None


def test_lifelong_reassignment_and_throughput():
    env = Environment(LINE, 1, starts=[[0, 0]], goals=[[0, 1]], seed=5, max_steps=10)
    nxt = env.state.next_goals[0].tolist()
    assert env.goal_sequences.following([0], [0], [[0, 1]]).tolist() == [nxt]
    res = env.step(np.array([RIGHT]))
    assert res.reached.tolist() == [True] and env.state.goals[0].tolist() == nxt
    assert env.state.goal_index.tolist() == [1] and env.state.active.all()
    assert abs(nxt[1] - 1) >= 3
    m = env.metrics()
    assert m["goals_reached"] == 1 and m["throughput"] == 1.0 and m["success"] is None


def goal_history(env: Environment, rng_seed: int, steps: int) -> dict[int, list]:
    """The goal sequence each agent met: ``{agent: [goal 0, goal 1, ...]}``."""
    rng = np.random.default_rng(rng_seed)
    hist = {i: [env.state.goals[i].tolist()] for i in range(env.num_agents)}
    for _ in range(steps):
        env.step(random_valid(env, rng))
        for i in np.flatnonzero(env.state.goal_index + 1 > np.array([len(hist[j]) for j in hist])):
            hist[i].append(env.state.goals[i].tolist())
    return hist


def test_lifelong_goals_are_seeded_and_planner_independent():
    grid = generate_maze(10, 0.2, 3, seed=4)
    a = goal_history(Environment(grid, 12, seed=9, max_steps=400), 1, 400)
    b = goal_history(Environment(grid, 12, seed=9, max_steps=400), 2, 400)
    assert sum(len(h) for h in a.values()) > 12 + 5  # goals were reached
    for i in a:
        k = min(len(a[i]), len(b[i]))
        assert a[i][:k] == b[i][:k]
    c = goal_history(Environment(grid, 12, seed=10, max_steps=50), 1, 0)
    assert c != {i: h[:1] for i, h in a.items()}


def test_goal_sequences_are_a_pure_function():
    grid = generate_maze(20, 0.3, 5, seed=0)
    seq = GoalSequences(grid, seed=3)
    agents = np.arange(50)
    goals = grid.unflat(grid.free_flat[:50])
    index = np.arange(50) % 4
    a = seq.following(agents, index, goals)
    b = GoalSequences(grid, seed=3).following(agents[::-1], index[::-1], goals[::-1])[::-1]
    assert (a == b).all()
    assert (GoalSequences(grid, seed=4).following(agents, index, goals) != a).any()
    assert (np.abs(a - goals).max(axis=1) >= 3).all()
    assert grid.is_free(a).all()


def test_new_goals_in_a_tiny_component():
    # A two-cell component cannot honour the distance rule: the other cell is taken.
    g = Grid.from_strings(["..@......", "@@@......"])
    seq = GoalSequences(g, seed=0)
    out = seq.following(np.arange(6), np.arange(6), np.array([[0, 0]] * 6))
    assert (out == [0, 1]).all()


def test_reset_restores_the_same_episode():
    grid = generate_maze(12, 0.3, 4, seed=1)
    env = Environment(grid, 10, seed=2, max_steps=30)
    s0 = env.state.copy()
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(random_valid(env, rng))
    env.reset()
    s1 = env.state
    assert s1.t == 0 and env.stats.goals_reached == 0
    for name in ("positions", "goals", "next_goals", "goal_index", "active", "last_cells"):
        assert (getattr(s0, name) == getattr(s1, name)).all(), name


# ------------------------------------------------------------------------------ placement


@pytest.mark.parametrize("seed", range(5))
def test_placement_rules(seed):
    grid = generate_maze(20, 0.5, 10, seed=seed)
    n = 60
    starts, goals = place_agents(grid, n, seed)
    fs, fg = grid.flat(starts), grid.flat(goals)
    assert np.unique(fs).size == n and np.unique(fg).size == n
    assert grid.is_free(starts).all() and grid.is_free(goals).all()
    assert (fs != fg).all()
    assert (np.hypot(*(starts - goals).T) >= 2).all()
    comp = grid.components
    assert (comp[starts[:, 0], starts[:, 1]] == comp[goals[:, 0], goals[:, 1]]).all()
    cid = corridors(grid).corridor_id[starts[:, 0], starts[:, 1]]
    inside = cid[cid >= 0]
    assert np.unique(inside).size == inside.size  # at most one agent per corridor
    again = place_agents(grid, n, seed)
    assert (again[0] == starts).all() and (again[1] == goals).all()


def test_placement_without_the_corridor_rule_may_crowd_corridors():
    grid = generate_warehouse()
    starts, _ = place_agents(grid, 2000, 0, corridor_rule=False)
    cid = corridors(grid).corridor_id[starts[:, 0], starts[:, 1]]
    inside = cid[cid >= 0]
    assert np.unique(inside).size < inside.size
    starts, _ = place_agents(grid, 600, 0)
    cid = corridors(grid).corridor_id[starts[:, 0], starts[:, 1]]
    inside = cid[cid >= 0]
    assert np.unique(inside).size == inside.size


def test_too_many_agents():
    g = Grid.from_strings(["@@@@@", "@...@", "@@@@@"])
    with pytest.raises(ConfigError, match=r"env\.num_agents=4 exceeds the 3 free cells"):
        Environment(g, 4)
    with pytest.raises(ConfigError, match=r"env\.num_agents=0"):
        Environment(g, 0)
    # A single corridor holds one start only.
    line = Grid.from_strings(["@@@@@@@@", "@......@", "@@@@@@@@"])
    assert corridors(line).num_corridors == 1
    with pytest.raises(ConfigError, match=r"cannot place env\.num_agents=2 .*corridor_placement"):
        Environment(line, 2)
    env = Environment(line, 2, corridor_placement=False)
    assert env.num_agents == 2


def test_bad_max_steps_and_half_scenarios():
    with pytest.raises(ConfigError, match=r"env\.max_steps=0"):
        Environment(LINE, 1, max_steps=0)
    with pytest.raises(ConfigError, match="both starts and goals"):
        Environment(LINE, 1, starts=[[0, 0]])


# ------------------------------------------------------------------------------ actions


@pytest.mark.parametrize(
    ("actions", "pattern"),
    [
        ([0], r"actions must have shape \(2,\), one per agent; got \(1,\)"),
        ([[0, 0]], r"actions must have shape \(2,\), one per agent; got \(1, 2\)"),
        ([0, 5], r"action 5 of agent 1 is not in 0\.\.4"),
        ([-1, 0], r"action -1 of agent 0 is not in 0\.\.4"),
        ([0.5, 1.0], r"actions must be integers in 0\.\.4"),
    ],
)
def test_bad_actions(actions, pattern):
    env = Environment(LINE, 2, starts=[[0, 0], [0, 5]], goals=[[0, 2], [0, 3]])
    with pytest.raises(Primal2Error, match=pattern):
        env.step(np.array(actions))
    assert env.state.t == 0


def test_integral_floats_and_lists_are_accepted():
    env = Environment(LINE, 2, starts=[[0, 0], [0, 5]], goals=[[0, 2], [0, 3]])
    env.step(np.array([4.0, 3.0]))
    env.step([STAY, LEFT])
    assert env.state.positions.tolist() == [[0, 1], [0, 3]]


def test_state_bookkeeping():
    env = Environment(LINE, 1, starts=[[0, 0]], goals=[[0, 5]])
    env.step(np.array([RIGHT]))
    env.step(np.array([STAY]))
    s = env.state
    assert s.prev_positions.tolist() == [[0, 1]] and s.last_cells.tolist() == [[0, 0]]
    env.step(np.array([RIGHT]))
    assert env.state.last_cells.tolist() == [[0, 1]]
    assert env.state.prev_positions.tolist() == [[0, 1]]
    assert env.state.positions.tolist() == [[0, 2]]


def test_warm_up_fills_the_distance_cache():
    grid = generate_maze(10, 0.3, 3, seed=0)
    env = Environment(grid, 5, seed=0)
    env.warm_up()
    before = distance_fields(grid).computed
    env.observe()
    assert distance_fields(grid).computed == before


# ------------------------------------------------------------------------------ from configs

FIXTURES = Path(__file__).resolve().parent / "fixtures"


def test_make_env_builds_a_maze_observed_masked_and_rewarded_by_its_configs():
    cfg = MazeEnvConfig(size=10, density=0.3, corridor_length=3, num_agents=4, seed=3)
    observation = ObservationConfig(channels=[Channel.agents, Channel.obstacles])
    conventions = ConventionsConfig(no_following=False)
    rewards = RewardConfig(goal=1.0)
    env = make_env(cfg, observation, conventions, rewards)
    assert np.array_equal(env.grid.obstacles, generate_maze(10, 0.3, 3, seed=3).obstacles)
    assert (env.num_agents, env.mode, env.max_steps, env.seed) == (4, Mode.lifelong, 256, 3)
    assert env.conventions is conventions and env.rewards is rewards
    assert env.observe().maps.shape == (4, 2, 11, 11)
    # The same world and seed without the configs: their defaults.
    plain = make_env(cfg)
    assert np.array_equal(plain.state.positions, env.state.positions)
    assert plain.observe().maps.shape[1] == 11 and plain.rewards == RewardConfig()
    meta = world_meta(env, cfg)
    assert meta["size"] == 10 and meta["corridor_length"] == 3 and meta["num_agents"] == 4


def test_make_env_reads_a_scenario_and_builds_the_warehouse():
    tiny = MovingAIEnvConfig(
        map=str(FIXTURES / "tiny.map"), scen=str(FIXTURES / "tiny.scen"), num_agents=2
    )
    env = make_env(tiny)
    starts, goals = read_scen(FIXTURES / "tiny.scen", 2, env.grid)
    assert np.array_equal(env.state.positions, starts) and np.array_equal(env.state.goals, goals)
    assert world_meta(env, tiny)["scen"] == str(FIXTURES / "tiny.scen")
    grid, starts, goals = make_grid(WarehouseEnvConfig(distance_cache_mb=1))
    assert grid.shape == (63, 161) and starts is None and goals is None
    assert distance_fields(grid).max_bytes == 2**20  # env.distance_cache_mb bounds the cache
    assert not WarehouseEnvConfig().corridor_placement


def test_env_configs_check_themselves():
    with pytest.raises(ConfigError, match=r"env\.num_agents=0 must be >= 1"):
        MazeEnvConfig(num_agents=0)
    with pytest.raises(ConfigError, match=r"env\.mode='endless': expected one of lifelong"):
        MazeEnvConfig(mode="endless")
    assert MazeEnvConfig(mode="oneshot").mode is Mode.oneshot
    with pytest.raises(ConfigError, match=r"env\.density=1\.0"):
        MazeEnvConfig(density=1.0)
    with pytest.raises(ConfigError, match=r"env\.shelf_width=0"):
        WarehouseEnvConfig(shelf_width=0)
    with pytest.raises(ConfigError, match=r"env\.kind='\?\?\?': expected maze"):
        make_grid(EnvConfig())


def test_reseeded_keeps_the_world_and_rules_and_redraws_the_team():
    grid = generate_maze(12, 0.3, 5, seed=0)
    conventions = ConventionsConfig(no_reversing=False)
    env = Environment(grid, 6, "oneshot", 40, seed=1, conventions=conventions, new_goal_distance=5)
    other = env.reseeded(2)
    assert other.grid is grid and other.seed == 2 and other.conventions is conventions
    assert (other.num_agents, other.mode, other.max_steps) == (6, Mode.oneshot, 40)
    assert other.goal_sequences.new_goal_distance == 5
    assert not np.array_equal(other.state.positions, env.state.positions)
    again = Environment(grid, 6, "oneshot", 40, seed=2, conventions=conventions)
    assert np.array_equal(other.state.positions, again.state.positions)
