"""The trained models that ship in primal2/models: they load, fit the default observation, and
plan; planner=primal2 and planner=primal2_oneshot select them."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.config import compose_config

import primal2.models as models
from primal2.env.config import ObservationConfig, PredictionAgents
from primal2.env.environment import Environment
from primal2.errors import CheckpointError
from primal2.planners.base import make_planner
from primal2.planners.config import PolicyPlannerConfig, Shield
from primal2.policy.checkpoint import load_checkpoint
from primal2.world.maze import generate_maze

#: Each shipped model's observation (the option of observation=) and its planner option.
OBSERVATION = {
    "lifelong": "primal2",
    "oneshot": "primal2",
    "primal": "primal1",
    "free": "primal2",
    "free_a3c": "primal2",
}
MODE = {
    "lifelong": "lifelong",
    "oneshot": "oneshot",
    "primal": "lifelong",
    "free": "lifelong",
    "free_a3c": "lifelong",
}


def observation_of(name: str) -> ObservationConfig:
    return compose_config(f"observation={OBSERVATION[name]}").observation


def test_every_shipped_model_is_listed_here():
    assert set(models.SHIPPED) == set(OBSERVATION) == set(MODE)


@pytest.mark.parametrize("name", sorted(models.SHIPPED))
def test_shipped_model_loads_small_and_runnable(name):
    path = models.resolve_checkpoint(name)
    assert path.is_file() and path.stat().st_size <= 20 * 2**20
    obs = observation_of(name)
    ck = load_checkpoint(path, observation=obs)
    assert ck.optimizer_state is None  # shipped for inference only
    assert ck.observation_config == obs  # the config it carries, typed
    if OBSERVATION[name] == "primal2":
        # Trained on every agent's predictions (their files predate the key): they refuse the
        # paper's visible-neighbours variant.
        assert ck.observation["prediction_agents"] == "all"
        with pytest.raises(CheckpointError, match=r"observation\.prediction_agents is 'all'"):
            load_checkpoint(
                path, observation=ObservationConfig(prediction_agents=PredictionAgents.visible)
            )
    else:
        with pytest.raises(CheckpointError, match=r"observation\.channels"):
            load_checkpoint(path, observation=ObservationConfig())
    assert ck.extra["model_card"]["name"] == name
    learner = ck.config["learner"]
    # the older files keep the mode at learner.mode, newer ones at learner.worlds.mode
    assert learner.get("mode", learner.get("worlds", {}).get("mode")) == MODE[name]


@pytest.mark.parametrize(
    ("option", "name"),
    [
        ("primal2", "lifelong"),
        ("primal2_oneshot", "oneshot"),
        ("primal", "primal"),
        ("primal2_free", "free"),
        ("primal2_shield", "free"),
        ("primal2_free_a3c", "free_a3c"),
    ],
)
def test_planner_options_select_the_shipped_models(option, name):
    cfg = compose_config(f"planner={option}")
    assert isinstance(cfg.planner, PolicyPlannerConfig)
    assert cfg.planner.checkpoint == name
    assert cfg.planner.name == ("primal" if option == "primal" else "primal2")
    assert cfg.observation == observation_of(name)


def test_planner_primal_runs_without_corridor_conventions():
    c = compose_config("planner=primal").conventions
    assert (c.corridor_blocking, c.no_reversing) == (False, False)
    assert (c.no_return, c.no_following) == (True, True)
    # a key on the command line still wins over the option's
    assert compose_config(
        "planner=primal", "conventions.no_reversing=true"
    ).conventions.no_reversing


@pytest.mark.parametrize("option", ["primal2_free", "primal2_free_a3c"])
def test_planner_primal2_free_runs_without_any_move_rule(option):
    c = compose_config(f"planner={option}").conventions
    assert (c.corridor_blocking, c.no_reversing, c.no_return, c.no_following) == (False,) * 4
    assert compose_config("planner=primal2").conventions.no_following


def test_planner_primal2_shield_is_the_free_model_under_the_pibt_shield():
    cfg = compose_config("planner=primal2_shield")
    assert (cfg.planner.shield, cfg.planner.shield_weight) == (Shield.pibt, 0.0)
    c = cfg.conventions
    assert (c.corridor_blocking, c.no_reversing, c.no_return, c.no_following) == (False,) * 4
    assert compose_config("planner=primal2_free").planner.shield is None
    assert compose_config("planner=primal2_shield", "planner.shield_weight=0.05").planner.shield


@pytest.mark.parametrize("name", sorted(models.SHIPPED))
def test_shipped_model_plans_valid_moves(name):
    grid = generate_maze(20, 0.3, 5, seed=3)
    env = Environment(
        grid, 12, mode=MODE[name], max_steps=16, seed=0, observation=observation_of(name)
    )
    planner = make_planner(PolicyPlannerConfig(checkpoint=name, threads=1))
    env.reset()
    planner.reset(env)
    for _ in range(8):
        actions = planner.act(env, 60.0)
        assert actions.shape == (12,)
        valid = env.valid_actions()
        active = env.state.active
        assert valid[np.flatnonzero(active), actions[active]].all()
        env.step(actions)


def test_a_missing_shipped_file_names_it(monkeypatch, tmp_path):
    monkeypatch.setattr(models, "MODELS_DIR", tmp_path)
    with pytest.raises(CheckpointError, match=r"primal2_lifelong\.pt.*shipped 'lifelong' model"):
        models.resolve_checkpoint("lifelong")
    assert models.resolve_checkpoint("some/file.pt").name == "file.pt"
