"""Suites and scenario files: the paper's grids of cells, explicit axes, hashes."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from helpers.config import compose_config

from primal2.env.config import ConventionsConfig, MazeEnvConfig, ObservationConfig
from primal2.errors import ConfigError
from primal2.eval.config import SuiteConfig
from primal2.eval.scenarios import (
    Scenario,
    build_env,
    env_config,
    env_digest,
    read_scenarios,
    scenario_hash,
    write_scenarios,
)
from primal2.eval.suites import expand_suite, paper_episode_length
from primal2.planners.config import GreedyPlannerConfig
from primal2.planners.episode import run_episode
from primal2.planners.simple import GreedyPlanner


def cfg_of(*overrides: str):
    return compose_config("task=evaluate", *overrides)


def expand(*overrides: str):
    cfg = cfg_of(*overrides)
    return expand_suite(cfg.suite, cfg.env)


def view(cfg):
    """The planner's view of the world: the observation, conventions and rewards configs."""
    return cfg.observation, cfg.conventions, cfg.rewards


# ----------------------------------------------------------------------------------- suites
@pytest.mark.parametrize("suite", ["paper_lifelong", "paper_oneshot"])
def test_paper_suites_have_the_papers_cells(suite):
    sc = expand(f"suite={suite}")
    cells = Counter(s.cell for s in sc)
    # sizes 20 / 40 / 80 / 160 keep 4 / 6 / 8 / 9 team sizes, x 2 densities x 3 corridor lengths
    assert len(cells) == (4 + 6 + 8 + 9) * 6 == 162
    assert set(cells.values()) == {50}
    for s in sc:
        n, size = s.num_agents, s.env["size"]
        assert not (size == 20 and n >= 64)
        assert not (size == 40 and n >= 256)
        assert not (size == 80 and n >= 1024)
        assert s.env["mode"] == suite.split("_")[1]
    assert {s.num_agents for s in sc if s.env["size"] == 160} == {4 * 2**k for k in range(9)}
    lengths = {s.env["size"]: s.env["max_steps"] for s in sc}
    if suite == "paper_oneshot":
        assert lengths == {20: 320, 40: 320, 80: 480, 160: 640}
    else:
        assert lengths == {20: 128, 40: 128, 80: 192, 160: 256}
    # scenario i of a world has seed i at every team size, so the maze is shared across teams
    assert {s.env["seed"] for s in sc} == set(range(50))
    assert len({s.hash for s in sc}) == len(sc)


def test_paper_episode_lengths_by_side():
    assert [paper_episode_length("lifelong", s) for s in (23, 43, 83, 163)] == [128, 128, 192, 256]
    assert [paper_episode_length("oneshot", s) for s in (23, 43, 83, 163)] == [320, 320, 480, 640]


def test_empty_axes_take_the_env_keys():
    sc = expand("suite=smoke", "env.density=0.65", "env.corridor_length=20", "env.mode=oneshot")
    assert len(sc) == 4  # 2 team sizes x 2 scenarios
    assert {(s.env["density"], s.env["corridor_length"], s.env["mode"]) for s in sc} == {
        (0.65, 20, "oneshot")
    }
    assert {s.num_agents for s in sc} == {4, 8}
    assert {s.env["max_steps"] for s in sc} == {64}


def test_listed_axes_are_the_suites_and_suite_keys_narrow_them():
    sc = expand("suite=paper_lifelong", "suite.densities=[0.65]", "suite.team_sizes=[32]")
    assert {s.env["density"] for s in sc} == {0.65}
    assert {s.num_agents for s in sc} == {32}
    assert {s.env["size"] for s in sc} == {20, 40, 80, 160}
    assert len(sc) == 4 * 3 * 50
    # an env key does not replace an axis the suite lists (it fills only the empty ones)
    sc = expand("suite=paper_lifelong", "env.density=0.65", "env.num_agents=32", "env.size=20")
    assert len(sc) == 8100 and {s.env["density"] for s in sc} == {0.3, 0.65}


def test_a_sweep_over_a_suites_axis_is_one_list_per_job():
    """``-m suite.densities=[0.3],[0.65]`` gives one job per list, each a one-density suite."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    (override,) = OverridesParser.create().parse_overrides(["suite.densities=[0.3],[0.65]"])
    jobs = [f"suite.densities=[{','.join(map(str, v))}]" for v in override.sweep_iterator()]
    assert jobs == ["suite.densities=[0.3]", "suite.densities=[0.65]"]
    for job, density in zip(jobs, (0.3, 0.65), strict=True):
        sc = expand("suite=paper_lifelong", job, "suite.team_sizes=[4]", "suite.sizes=[20]")
        assert {s.env["density"] for s in sc} == {density}


def test_suite_max_steps_sets_the_episode_length_and_env_max_steps_does_not():
    sc = expand("suite=paper_oneshot", "suite.max_steps=50", "suite.sizes=[20]")
    assert {s.env["max_steps"] for s in sc} == {50}
    assert {s.env["size"] for s in sc} == {20}
    sc = expand("suite=paper_oneshot", "env.max_steps=50", "suite.sizes=[20]")
    assert {s.env["max_steps"] for s in sc} == {320}


def test_an_empty_axis_without_an_env_key_names_both():
    with pytest.raises(ConfigError, match=r"suite\.sizes is empty and env\.size is not set"):
        expand("suite=smoke", "env=warehouse", "suite.sizes=[]")


def test_suite_world_and_starts_are_enums():
    with pytest.raises(Exception, match=r"suite\.world"):
        cfg_of("suite.world=grid")
    with pytest.raises(Exception, match=r"suite\.starts"):
        cfg_of("suite.starts=file")


def test_scenario_hashes_are_pinned():
    """A scenario's hash is its identity in results files and across machines: the same content
    keeps the same hash."""
    sc = expand("suite=smoke")
    assert [s.hash for s in sc] == [
        "91e19c23c4a12219",
        "b53fe30a03081689",
        "c517f0a5567ab944",
        "dcb15583f28b8727",
    ]
    assert sc[0].env == {
        "kind": "maze",
        "num_agents": 4,
        "mode": "lifelong",
        "max_steps": 64,
        "seed": 0,
        "corridor_placement": True,
        "start_goal_distance": 2.0,
        "new_goal_distance": 3,
        "size": 10,
        "density": 0.3,
        "corridor_length": 10,
        "go_straight": 0.8,
    }


def test_a_suite_expands_from_the_typed_configs_alone():
    suite = SuiteConfig(name="mine", team_sizes=[2], sizes=[10], scenarios_per_cell=1)
    (s,) = expand_suite(suite, MazeEnvConfig(density=0.4, corridor_length=3, seed=9))
    assert (s.env["density"], s.env["corridor_length"], s.env["seed"]) == (0.4, 3, 9)
    assert s.cell == "lifelong/maze-s10-d0.4-c3/n2" and s.env["max_steps"] == 128
    env_cfg = env_config(s, distance_cache_mb=7)
    assert isinstance(env_cfg, MazeEnvConfig) and env_cfg.distance_cache_mb == 7
    assert env_cfg.density == 0.4 and env_cfg.num_agents == 2


def test_a_scenario_env_the_schema_refuses_names_the_scenario_and_key():
    s = Scenario(env={**expand("suite=smoke")[0].env, "density": 1.5})
    with pytest.raises(ConfigError, match=rf"scenario {s.hash}: bad env.*env\.density=1\.5"):
        env_config(s)
    s = Scenario(env={"kind": "warehouse", "seed": 0})
    with pytest.raises(ConfigError, match=r"env\.kind='warehouse'"):
        env_config(s)


def test_suite_seed_defaults_to_env_seed():
    sc = expand("suite=smoke", "env.seed=100")
    assert sorted({s.env["seed"] for s in sc}) == [100, 101]


def test_movingai_suite_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match=r"suite\.maps_dir"):
        expand("suite=movingai", f"suite.maps_dir={tmp_path / 'nowhere'}")


def test_movingai_suite_cells(movingai_dir):
    sc = expand("suite=movingai", f"suite.maps_dir={movingai_dir}", "suite.scenarios_per_cell=3")
    by_map = {}
    for s in sc:
        by_map.setdefault(s.params()["map"], set()).add(s.num_agents)
    # maze-32-32-4 has 790 free cells: teams up to 0.7 x 790 = 553
    assert max(by_map["maze-32-32-4"]) == 512
    assert max(by_map["warehouse-10-20-10-2-1"]) == 2048
    ware = [s for s in sc if s.params()["map"].startswith("warehouse")]
    assert {s.env["max_steps"] for s in ware} == {256}  # 161 cells wide
    assert {s.params()["map_type"] for s in sc} == {"maze", "warehouse"}


def test_movingai_scen_starts_where_the_scen_has_enough_rows(movingai_dir):
    sc = expand(
        "suite=movingai",
        f"suite.maps_dir={movingai_dir}",
        "suite.starts=scen",
        "suite.maps=[maze-32-32-4]",
        "suite.team_sizes=[16,512]",
        "suite.scenarios_per_cell=4",
    )
    scen = {(s.num_agents, s.index): s.env["scen"] for s in sc}
    assert scen[(16, 0)].endswith("maze-32-32-4-random-1.scen")
    assert scen[(16, 2)].endswith("maze-32-32-4-random-3.scen")
    assert scen[(16, 3)] is None  # no fourth scen file: random starts
    assert scen[(512, 0)] is None  # 395 rows < 512 agents
    env = build_env(next(s for s in sc if s.num_agents == 16 and s.index == 0), *view(cfg_of()))
    from primal2.world.movingai import read_scen

    starts, goals = read_scen(scen[(16, 0)], 16)
    assert np.array_equal(env.state.positions, starts)
    assert np.array_equal(env.state.goals, goals)


# ----------------------------------------------------------------------------------- files
def test_hash_is_content_only():
    sc = expand("suite=smoke")[0]
    env = dict(sc.env)
    assert scenario_hash(dict(reversed(list(env.items())))) == sc.hash
    assert scenario_hash({**env, "seed": env["seed"] + 1}) != sc.hash
    assert scenario_hash({**env, "distance_cache_mb": 1}) == sc.hash
    m = {"kind": "movingai", "map": "/a/b/maze-32-32-4.map", "seed": 0}
    assert scenario_hash(m) == scenario_hash({**m, "map": "/elsewhere/maze-32-32-4.map"})


def test_scenario_file_round_trip_and_hash_check(tmp_path):
    sc = expand("suite=smoke")
    path = write_scenarios(tmp_path / "s.jsonl", sc)
    back = read_scenarios(path)
    assert [s.to_dict() for s in back] == [s.to_dict() for s in sc]
    lines = path.read_text().splitlines()
    d = json.loads(lines[1])
    d["env"]["seed"] += 7
    lines[1] = json.dumps(d)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"s\.jsonl:2: hash"):
        read_scenarios(path)
    with pytest.raises(ConfigError, match="no such file"):
        read_scenarios(tmp_path / "missing.jsonl")


def test_materialized_scenarios_hold_the_task_the_env_plays(tmp_path):
    sc = expand("suite=smoke", "suite.team_sizes=[8]", "suite.scenarios_per_cell=1")
    path = write_scenarios(tmp_path / "m.jsonl", sc, materialize=True)
    (s,) = read_scenarios(path)
    env = build_env(s, *view(cfg_of()))
    assert s.extra["world"] == env.grid.to_strings()
    assert s.extra["starts"] == env.state.positions.tolist()
    assert s.extra["digest"] == env_digest(env)
    seqs = np.array(s.extra["goal_sequences"])  # (N, K, 2)
    assert seqs.shape == (8, 64 // 3 + 3, 2)
    # every goal the env hands out during a greedy episode is the next one of the sequence
    seen = [[tuple(g)] for g in env.state.goals]

    def on_step(e, actions, reached):
        for a in np.flatnonzero(reached):
            seen[a].append(tuple(e.state.goals[a]))

    run_episode(env, GreedyPlanner(GreedyPlannerConfig()), on_step=on_step)
    assert sum(len(x) for x in seen) > 8  # some goals were reached
    for a in range(8):
        assert [tuple(g) for g in seqs[a, : len(seen[a])]] == seen[a]


def test_scenarios_are_the_same_for_every_planner():
    a = expand("suite=smoke", "planner=greedy")
    b = expand("suite=smoke", "planner=random", "observation=primal1")
    assert [s.hash for s in a] == [s.hash for s in b]
    cfg = cfg_of()
    assert env_digest(build_env(a[1], *view(cfg))) == env_digest(build_env(b[1], *view(cfg)))
    # the planner's view (observation, conventions) is not part of the task
    other = build_env(a[1], ObservationConfig(fov=7), ConventionsConfig(no_following=False))
    assert env_digest(other) == env_digest(build_env(a[1]))


def test_scenario_from_dict_keeps_extra_fields():
    s = Scenario.from_dict({"env": {"kind": "maze", "seed": 1}, "digest": "x", "index": 3})
    assert s.extra == {"digest": "x"} and s.index == 3 and s.hash == scenario_hash(s.env)
