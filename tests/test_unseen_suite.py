"""The generalization suites (suite=unseen, suite=unseen_heldout): they compose, their maps ship
with the package and load, the tuning and held-out maps are apart, and a tiny cell runs."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers.config import compose_config

from primal2.eval.runner import run_scenarios
from primal2.eval.suites import SHIPPED_MAPS, expand_suite, resolve_maps
from primal2.tasks.evaluate import evaluation_job
from primal2.world.movingai import read_map

ROOT = Path(__file__).resolve().parents[1]
#: The moving.ai maps that training worlds are built after (env=warehouse's), or that other
#: suites tune on: none may be in the generalization suites.
SEEN = {"warehouse-10-20-10-2-1", "maze-32-32-4"}


def suite(name: str, *overrides: str):
    cfg = compose_config("task=evaluate", f"suite={name}", "ray.enabled=false", *overrides)
    return cfg, expand_suite(cfg.suite, cfg.env)


@pytest.mark.parametrize("name", ["unseen", "unseen_heldout"])
def test_the_suite_composes_into_lifelong_cells_of_64_to_512_agents(name):
    cfg, scenarios = suite(name)
    assert cfg.suite.name == name and cfg.suite.mode.value == "lifelong"
    assert {s.env["max_steps"] for s in scenarios} == {256}
    assert {s.num_agents for s in scenarios} <= {64, 128, 256, 512}
    maps = resolve_maps(cfg.suite.maps, cfg.suite.maps_dir)
    assert len(maps) == 6
    for path in maps:
        grid = read_map(path)
        teams = {s.num_agents for s in scenarios if s.env["map"] == str(path)}
        # every map holds 64 agents; teams over 70 % of its free cells are left out
        assert 64 in teams and max(teams) <= 0.7 * grid.num_free
    assert not {p.stem for p in maps} & SEEN


def test_tuning_and_held_out_maps_are_apart_and_documented():
    cfg_t, _ = suite("unseen")
    cfg_h, _ = suite("unseen_heldout")
    tuning, held = set(cfg_t.suite.maps), set(cfg_h.suite.maps)
    assert not tuning & held
    listing = (SHIPPED_MAPS / "UNSEEN.md").read_text()
    for name in tuning | held:
        assert (SHIPPED_MAPS / f"{name}.map").is_file()
        assert f"`{name}`" in listing


def test_the_maps_are_found_beside_another_maps_dir(tmp_path):
    # A maps_dir that lacks them (e.g. the Table I folder) still finds the shipped maps.
    (path,) = resolve_maps(["room-32-32-4"], str(tmp_path))
    assert path == SHIPPED_MAPS / "room-32-32-4.map"


def test_a_tiny_cell_runs_pibt(tmp_path):
    cfg, scenarios = suite(
        "unseen",
        "planner=pibt",
        "suite.maps=[room-32-32-4]",
        "suite.team_sizes=[64]",
        "suite.scenarios_per_cell=1",
        "suite.max_steps=8",
        "suite.save_episodes=0",
    )
    out = run_scenarios(scenarios, evaluation_job(cfg), tmp_path, cfg.ray, progress=False)
    (record,) = out.records
    assert record["params"]["map"] == "room-32-32-4" and record["params"]["num_agents"] == 64
    assert record["metrics"]["steps"] == 8
    assert record["metrics"]["goals_reached"] > 0
