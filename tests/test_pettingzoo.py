"""The PettingZoo adapter: PettingZoo's own API test, and exact steps on tiny worlds."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test

from primal2.env.config import Mode, ObservationConfig
from primal2.env.environment import Environment
from primal2.env.pettingzoo import Primal2ParallelEnv, parallel_env
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze

ROOM = ["@@@@@@", "@....@", "@....@", "@@@@@@"]


def maze_env(mode: str, num_agents: int = 6, max_steps: int = 40, **kw) -> Primal2ParallelEnv:
    grid = generate_maze(12, 0.3, 5, seed=3)
    return Primal2ParallelEnv(Environment(grid, num_agents, mode, max_steps, seed=1, **kw))


@pytest.mark.parametrize("mode", ["lifelong", "oneshot", "classic"])
def test_parallel_api_test(mode):
    env = maze_env(mode)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=100)
    assert [str(w.message) for w in caught] == []


def test_parallel_api_test_primal1_channels():
    env = maze_env("oneshot", observation=ObservationConfig(channels=["agents", "own_goal"]))
    assert env.observation_space("agent_0")["maps"].shape == (2, 11, 11)
    parallel_api_test(env, num_cycles=50)


def test_observations_are_the_environments_and_lie_in_their_spaces():
    pz = maze_env("lifelong", num_agents=8, max_steps=30)
    obs, infos = pz.reset()
    rng = np.random.default_rng(0)
    while pz.agents:
        inner = pz.env
        ref = inner.observe()
        mask = inner.valid_actions()
        for a in pz.agents:
            i = int(a.split("_")[1])
            assert pz.observation_space(a).contains(obs[a])
            np.testing.assert_array_equal(obs[a]["maps"], ref.maps[i])
            np.testing.assert_array_equal(obs[a]["goal_vector"], ref.goal_vector[i])
            np.testing.assert_array_equal(obs[a]["action_mask"], mask[i].astype(np.int8))
        actions = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in pz.agents}
        obs, _, _, _, infos = pz.step(actions)
    assert pz.env.state.t == 30
    assert infos["agent_0"]["throughput"] == pz.env.metrics()["throughput"]
    assert sum(i["goals_reached"] for i in infos.values()) == pz.env.metrics()["goals_reached"]


def test_oneshot_exact_rewards_termination_and_pogema_action_order():
    grid = Grid.from_strings(ROOM)
    inner = Environment(grid, 2, "oneshot", 10, starts=[[1, 1], [1, 2]], goals=[[1, 3], [2, 2]])
    pz = Primal2ParallelEnv(inner)
    pz.reset()
    # Action 1 is up (-1, 0), into the wall: agent_0 stays and collided. Action 2 is down (+1, 0):
    # agent_1 steps onto its goal and vanishes.
    obs, rew, term, trunc, infos = pz.step({"agent_0": 1, "agent_1": 2})
    assert set(obs) == {"agent_0", "agent_1"}  # every agent live before the move
    assert rew == {"agent_0": pytest.approx(-2.3), "agent_1": pytest.approx(5.0)}
    assert infos["agent_0"]["collided"] and not infos["agent_1"]["collided"]
    assert infos["agent_1"]["reached"] and infos["agent_1"]["goals_reached"] == 1
    assert term == {"agent_0": False, "agent_1": True}
    assert trunc == {"agent_0": False, "agent_1": False}
    assert pz.agents == ["agent_0"]
    # Action 4 is right (0, +1), through the cell agent_1 left.
    _, rew, term, trunc, infos = pz.step({"agent_0": 4})
    assert set(rew) == {"agent_0"} and rew["agent_0"] == pytest.approx(-0.3)
    _, rew, term, trunc, infos = pz.step({"agent_0": 4})
    assert rew["agent_0"] == pytest.approx(5.0) and term["agent_0"]
    assert pz.agents == []
    assert infos["agent_0"]["throughput"] == pytest.approx(2 / 3)
    with pytest.raises(Exception, match="reset"):
        pz.step({})


def test_lifelong_truncates_everyone_at_max_steps_and_never_terminates():
    grid = Grid.from_strings(ROOM)
    pz = Primal2ParallelEnv(Environment(grid, 2, "lifelong", 3, seed=0))
    pz.reset()
    for t in range(3):
        _, _, term, trunc, _ = pz.step({})  # missing actions mean stay
        assert not any(term.values())
        assert all(trunc.values()) == (t == 2)
    assert pz.agents == []


def test_classic_terminates_the_team_when_all_stand_on_goals():
    grid = Grid.from_strings(ROOM)
    inner = Environment(grid, 2, "classic", 10, starts=[[1, 1], [2, 4]], goals=[[1, 2], [2, 3]])
    pz = Primal2ParallelEnv(inner)
    pz.reset()
    _, rew, term, _, _ = pz.step({"agent_0": 4, "agent_1": 0})
    assert term == {"agent_0": False, "agent_1": False}
    _, rew, term, _, _ = pz.step({"agent_0": 0, "agent_1": 3})
    assert term == {"agent_0": True, "agent_1": True}
    assert rew == {"agent_0": 0.0, "agent_1": pytest.approx(5.0)}


def test_classic_throughput_counts_agents_on_goals():
    grid = Grid.from_strings(ROOM)
    inner = Environment(grid, 2, "classic", 10, starts=[[1, 1], [2, 4]], goals=[[1, 2], [2, 3]])
    pz = Primal2ParallelEnv(inner)
    pz.reset()
    pz.step({"agent_0": 4, "agent_1": 0})  # agent_0 arrives
    pz.step({"agent_0": 3, "agent_1": 0})  # and leaves
    *_, infos = pz.step({"agent_0": 4, "agent_1": 0})  # and comes back
    assert infos["agent_0"]["goals_reached"] == 2  # its own arrivals
    assert infos["agent_0"]["throughput"] == pytest.approx(1 / 3)  # one agent on its goal
    assert infos["agent_0"]["throughput"] == pz.env.metrics()["throughput"]


def test_render_and_state():
    grid = Grid.from_strings(ROOM)
    inner = Environment(grid, 2, "classic", 10, starts=[[1, 1], [2, 4]], goals=[[1, 2], [2, 3]])
    pz = Primal2ParallelEnv(inner, render_mode="ansi")
    pz.reset()
    assert pz.render().splitlines() == ["@@@@@@", "@A+..@", "@..+A@", "@@@@@@"]
    st = pz.state()
    assert st.shape == (3, 4, 6) and pz.state_space.contains(st)
    assert np.array_equal(st[0], grid.obstacles)
    assert np.argwhere(st[1]).tolist() == [[1, 1], [2, 4]]
    assert np.argwhere(st[2]).tolist() == [[1, 2], [2, 3]]


def test_reset_seed_redraws_the_scenario_unless_fixed():
    pz = maze_env("lifelong")
    pz.reset(seed=1)
    first = pz.env.state.positions.copy()
    pz.reset(seed=7)
    other = pz.env.state.positions.copy()
    assert pz.env.seed == 7 and not np.array_equal(first, other)
    pz.reset(seed=1)
    assert np.array_equal(pz.env.state.positions, first)
    fixed = maze_env("lifelong")
    fixed.reseed = False
    fixed.reset(seed=7)
    assert fixed.env.seed == 1 and np.array_equal(fixed.env.state.positions, first)


def test_seeded_action_sampling_is_reproducible():
    a, b = maze_env("lifelong"), maze_env("lifelong")
    a.reset(seed=1)
    b.reset(seed=1)
    assert [a.action_space(x).sample() for x in a.agents] == [
        b.action_space(x).sample() for x in b.agents
    ]


def test_unknown_agent_is_a_clear_error():
    pz = maze_env("lifelong")
    pz.reset()
    with pytest.raises(Exception, match="unknown agent 'bob'"):
        pz.step({"bob": 0})


def test_from_config_builds_the_typed_configs_environment():
    from helpers.config import compose_config

    cfg = compose_config("env=maze", "env.size=10", "env.num_agents=3", "env.mode=oneshot")
    pz = Primal2ParallelEnv.from_config(cfg, render_mode="ansi")
    assert pz.env.mode == Mode.oneshot and pz.env.num_agents == 3 and pz.render_mode == "ansi"
    assert pz.env.grid.shape == (13, 13) and pz.env.conventions == cfg.conventions
    pz.reset(seed=5)
    assert pz.env.seed == 5 and pz.env.observation_cfg == cfg.observation


def test_parallel_env_from_overrides():
    pz = parallel_env(["env=maze", "env.size=10", "env.num_agents=3", "observation=primal1"])
    obs, _ = pz.reset()
    assert pz.possible_agents == ["agent_0", "agent_1", "agent_2"]
    assert obs["agent_0"]["maps"].shape == (4, 11, 11)
