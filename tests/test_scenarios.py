"""Suites and scenario files: the paper's grids of cells, the env override rules, hashes."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from hydra import compose, initialize
from omegaconf import OmegaConf

import primal2.config  # noqa: F401  (registers the schemas)
from primal2.errors import ConfigError
from primal2.planners.episode import run_episode
from primal2.eval.scenarios import (
    Scenario,
    build_env,
    env_digest,
    read_scenarios,
    scenario_hash,
    write_scenarios,
)
from primal2.eval.suites import env_override_keys, expand_suite, paper_episode_length
from primal2.planners.simple import GreedyPlanner


def cfg_of(*overrides: str):
    with initialize(version_base="1.3", config_path="../conf"):
        return compose("config", overrides=["task=evaluate", *overrides])


def expand(*overrides: str, cli: set[str] = frozenset()):
    cfg = cfg_of(*overrides)
    return expand_suite(cfg.suite, cfg.env, cli)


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


def test_command_line_env_keys_restrict_a_suite():
    sc = expand(
        "suite=paper_lifelong",
        "env.density=0.65",
        "env.num_agents=32",
        cli={"density", "num_agents"},
    )
    assert {s.env["density"] for s in sc} == {0.65}
    assert {s.num_agents for s in sc} == {32}
    assert {s.env["size"] for s in sc} == {20, 40, 80, 160}
    assert len(sc) == 4 * 3 * 50
    # the same value in the config but not on the command line does not restrict
    assert len(expand("suite=paper_lifelong", "env.density=0.65")) == 8100


def test_env_override_keys():
    keys = env_override_keys(
        ["task=evaluate", "env=movingai", "env.density=0.3", "+env.max_steps=9", "planner=x"]
    )
    assert keys == {"density", "max_steps"}


def test_command_line_max_steps_replaces_the_papers_length():
    sc = expand("suite=paper_oneshot", "env.max_steps=50", "env.size=20", cli={"max_steps", "size"})
    assert {s.env["max_steps"] for s in sc} == {50}
    assert {s.env["size"] for s in sc} == {20}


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
        "suite.num_agents=[16,512]",
        "suite.scenarios_per_cell=4",
    )
    scen = {(s.num_agents, s.index): s.env["scen"] for s in sc}
    assert scen[(16, 0)].endswith("maze-32-32-4-random-1.scen")
    assert scen[(16, 2)].endswith("maze-32-32-4-random-3.scen")
    assert scen[(16, 3)] is None  # no fourth scen file: random starts
    assert scen[(512, 0)] is None  # 395 rows < 512 agents
    env = build_env(next(s for s in sc if s.num_agents == 16 and s.index == 0), cfg_of())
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
    sc = expand("suite=smoke", "suite.num_agents=[8]", "suite.scenarios_per_cell=1")
    path = write_scenarios(tmp_path / "m.jsonl", sc, materialize=True)
    (s,) = read_scenarios(path)
    cfg = cfg_of()
    env = build_env(s, cfg)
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

    run_episode(env, GreedyPlanner(OmegaConf.create({"name": "greedy"})), on_step=on_step)
    assert sum(len(x) for x in seen) > 8  # some goals were reached
    for a in range(8):
        assert [tuple(g) for g in seqs[a, : len(seen[a])]] == seen[a]


def test_scenarios_are_the_same_for_every_planner():
    a = expand("suite=smoke", "planner=greedy")
    b = expand("suite=smoke", "planner=random", "observation=primal1")
    assert [s.hash for s in a] == [s.hash for s in b]
    cfg = cfg_of()
    assert env_digest(build_env(a[1], cfg)) == env_digest(build_env(b[1], cfg))


def test_scenario_from_dict_keeps_extra_fields():
    s = Scenario.from_dict({"env": {"kind": "maze", "seed": 1}, "digest": "x", "index": 3})
    assert s.extra == {"digest": "x"} and s.index == 3 and s.hash == scenario_hash(s.env)
