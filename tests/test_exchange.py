"""Scenario exchange: export to moving.ai files plus a goals file, and import back."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from primal2.data.episode_file import read_episode
from primal2.env.environment import Environment
from primal2.env.exchange import (
    FileGoalSequences,
    GoalsExhausted,
    export_scenario,
    goal_lists,
    import_scenario,
    read_goals,
    use_goals_file,
)
from primal2.errors import ConfigError, MapFormatError
from primal2.planners.base import make_planner
from primal2.planners.config import GreedyPlannerConfig, PIBTConfig, RandomPlannerConfig
from primal2.planners.episode import run_episode
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.movingai import read_map, read_scen

OPEN_ROOM = ["@@@@@@@@", *["@......@"] * 6, "@@@@@@@@"]


def maze_env(mode: str = "lifelong", num_agents: int = 8, max_steps: int = 64, seed: int = 3):
    grid = generate_maze(20, 0.3, 10, seed=11)
    return Environment(grid, num_agents, mode, max_steps, seed=seed)


def trace(env: Environment, planner_cfg) -> dict[str, np.ndarray]:
    """Every state, action and reward of one episode, and each step's observation checksum."""
    rec: dict[str, list] = {k: [] for k in ("pos", "goals", "next", "index", "active", "act")}
    rec["obs"] = []

    def on_step(e, actions, reached):
        s = e.state
        rec["pos"].append(s.positions.copy())
        rec["goals"].append(s.goals.copy())
        rec["next"].append(s.next_goals.copy())
        rec["index"].append(s.goal_index.copy())
        rec["active"].append(s.active.copy())
        rec["act"].append(np.zeros(e.num_agents, np.int64) if actions is None else actions.copy())
        o = e.observe()
        rec["obs"].append(np.concatenate([o.maps.reshape(e.num_agents, -1), o.goal_vector], 1))

    result = run_episode(env, make_planner(planner_cfg), on_step=on_step)
    out = {k: np.stack(v) for k, v in rec.items()}
    out["throughput"] = np.array(result.metrics["throughput"])
    return out


@pytest.mark.parametrize("mode", ["lifelong", "oneshot"])
@pytest.mark.parametrize(
    "planner", [GreedyPlannerConfig(), RandomPlannerConfig(valid_only=True), PIBTConfig()]
)
def test_round_trip_gives_identical_episodes(tmp_path, mode, planner):
    original = maze_env(mode)
    files = export_scenario(original, tmp_path)
    imported = import_scenario(files.map, files.scen, files.goals)
    assert (imported.mode, imported.max_steps, imported.seed) == (
        original.mode,
        original.max_steps,
        original.seed,
    )
    a, b = trace(original, planner), trace(imported, planner)
    assert a["pos"].shape[0] == b["pos"].shape[0] > 1
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    if mode == "lifelong" and planner.name != "random":
        assert a["index"][-1].sum() > 0  # the episode did use goals from the file


def test_exported_files_are_plain_movingai(tmp_path):
    env = maze_env()
    files = export_scenario(env, tmp_path, stem="demo")
    assert [p.name for p in (files.map, files.scen, files.goals)] == [
        "demo.map",
        "demo.scen",
        "demo.goals.json",
    ]
    assert np.array_equal(read_map(files.map).obstacles, env.grid.obstacles)
    starts, goals = read_scen(files.scen, env.num_agents, env.grid)
    s = env.reset()
    assert np.array_equal(starts, s.positions) and np.array_equal(goals, s.goals)
    rows = files.scen.read_text().splitlines()
    assert rows[0] == "version 1" and len(rows) == 1 + env.num_agents
    assert all(len(r.split("\t")) == 9 and r.split("\t")[1] == "demo.map" for r in rows[1:])
    doc = json.loads(files.goals.read_text())
    assert doc["format"] == "primal2.goals" and doc["num_agents"] == env.num_agents
    # [x, y] pairs: goal 0 of agent 0 is the scen's first goal, x = column.
    assert doc["goals"][0][0] == [int(s.goals[0, 1]), int(s.goals[0, 0])]


def test_goal_lists_follow_the_seeded_sequences():
    env = maze_env(max_steps=32)
    lists = goal_lists(env, goals=5)
    assert all(g.shape == (5, 2) for g in lists)
    goals = env.reset().goals
    for k in range(4):
        ids = np.arange(env.num_agents)
        nxt = env.goal_sequences.following(ids, np.full(ids.size, k), goals)
        assert np.array_equal(nxt, np.stack([g[k + 1] for g in lists]))
        goals = nxt


def test_default_goal_count_covers_the_fastest_agent():
    # One agent alone in an open room reaches every goal by a shortest path: arrivals come at
    # exactly the Manhattan bound, the tightest case of the default count.
    grid = Grid.from_strings(OPEN_ROOM)
    for seed in range(5):
        env = Environment(grid, 1, "lifelong", 60, seed=seed)
        lists = goal_lists(env)
        imported = Environment(grid, 1, "lifelong", 60, seed=seed)
        imported.goal_sequences = FileGoalSequences(lists, "room.goals.json")
        imported.reset()
        result = run_episode(imported, make_planner(GreedyPlannerConfig()))
        assert result.metrics["steps"] == 60
        assert result.metrics["goals_reached"] >= len(lists[0]) - 3


def test_running_past_the_exported_goals_is_a_clear_error(tmp_path):
    env = maze_env(num_agents=2, max_steps=200)
    files = export_scenario(env, tmp_path, goals=3)
    assert files.goals_per_agent.tolist() == [3, 3]
    imported = import_scenario(files.map, files.scen, files.goals)
    with pytest.raises(
        GoalsExhausted, match=r"maze\.goals\.json: agent \d needs goal 3 .* holds 3"
    ):
        run_episode(imported, make_planner(GreedyPlannerConfig()))


def test_goal_counts_by_mode():
    assert [len(g) for g in goal_lists(maze_env("oneshot"))] == [1] * 8
    assert [len(g) for g in goal_lists(maze_env("oneshot"), goals=4)] == [4] * 8
    with pytest.raises(ConfigError, match=r"task.goals=1"):
        goal_lists(maze_env("lifelong"), goals=1)
    with pytest.raises(ConfigError, match=r"task.goals=0"):
        goal_lists(maze_env("oneshot"), goals=0)


def test_a_team_smaller_than_the_file_takes_its_first_agents(tmp_path):
    files = export_scenario(maze_env(), tmp_path)
    env = import_scenario(files.map, files.scen, files.goals, num_agents=3)
    assert env.num_agents == 3
    assert np.array_equal(env.state.next_goals, maze_env().state.next_goals[:3])


def _edit(path, fn):
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def test_bad_goals_files_name_the_file_and_the_fault(tmp_path):
    files = export_scenario(maze_env(), tmp_path)
    grid = read_map(files.map)
    with pytest.raises(MapFormatError, match=r"nope.json: no such goals file"):
        read_goals(tmp_path / "nope.json")
    (tmp_path / "garbage.json").write_text("{not json")
    with pytest.raises(MapFormatError, match=r"garbage.json: not a readable JSON"):
        read_goals(tmp_path / "garbage.json")
    (tmp_path / "other.json").write_text('{"format": "other"}')
    with pytest.raises(MapFormatError, match=r"other.json: not a primal2 goals file"):
        read_goals(tmp_path / "other.json")

    _edit(files.goals, lambda d: d.update(width=99))
    with pytest.raises(MapFormatError, match=r"written for a 23x99 map, but maze is 23x23"):
        read_goals(files.goals, grid)
    _edit(files.goals, lambda d: d.update(width=23))

    wall = np.argwhere(grid.obstacles)[0]
    _edit(files.goals, lambda d: d["goals"][2].__setitem__(1, [int(wall[1]), int(wall[0])]))
    with pytest.raises(MapFormatError, match=r"goal 1 of agent 2 .* is in a wall"):
        import_scenario(files.map, files.scen, files.goals)

    files = export_scenario(maze_env(), tmp_path)
    _edit(files.goals, lambda d: d["goals"][0].reverse())
    with pytest.raises(MapFormatError, match=r"goal 0 of agent 0 .* differs from the scenario"):
        import_scenario(files.map, files.scen, files.goals)

    files = export_scenario(maze_env(), tmp_path)
    with pytest.raises(MapFormatError, match=r"holds goals for 8 agents but env.num_agents=9"):
        env = Environment(grid, 9, "lifelong", 16, seed=0)
        use_goals_file(env, files.goals)


def run_cli(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "primal2", *args], capture_output=True, text=True, cwd=cwd
    )


@pytest.mark.slow
def test_cli_export_then_rollout_gives_the_same_episode_file(tmp_path):
    world = ["env=maze", "env.size=16", "env.num_agents=6", "env.max_steps=48", "env.seed=5"]
    out = run_cli("task=export", *world, f"task.dir={tmp_path / 'scen'}", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    overrides = summary["overrides"].split()
    assert overrides[0] == "env=movingai" and summary["goals_per_agent"]["min"] >= 2
    episodes = []
    for name, args in (("original", world), ("imported", overrides)):
        run = run_cli(
            "task=rollout",
            "planner=random",
            *args,
            f"hydra.run.dir={tmp_path / name}",
            cwd=tmp_path,
        )
        assert run.returncode == 0, run.stderr
        episodes.append(read_episode(tmp_path / name / "episode.mcap"))
    a, b = episodes
    assert a.num_steps == b.num_steps == 48
    for key in ("positions", "goals", "active", "actions", "reached"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert b.meta["goals_file"] == summary["goals_file"]

    bad = run_cli(
        "task=rollout",
        *overrides[:-2],
        "env.max_steps=400",
        f"hydra.run.dir={tmp_path / 'long'}",
        cwd=tmp_path,
    )
    assert bad.returncode == 2
    err = bad.stderr.strip().splitlines()
    assert len(err) == 1 and "needs goal" in err[0] and "Traceback" not in bad.stderr
