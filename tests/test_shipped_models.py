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
from primal2.planners.config import PolicyPlannerConfig
from primal2.policy.checkpoint import load_checkpoint
from primal2.world.maze import generate_maze


@pytest.mark.parametrize("name", sorted(models.SHIPPED))
def test_shipped_model_loads_small_and_runnable(name):
    path = models.resolve_checkpoint(name)
    assert path.is_file() and path.stat().st_size <= 20 * 2**20
    ck = load_checkpoint(path, observation=ObservationConfig())
    assert ck.optimizer_state is None  # shipped for inference only
    assert ck.observation_config == ObservationConfig()  # the config it carries, typed
    # Trained on every agent's predictions (their files predate the key): they refuse the
    # paper's visible-neighbours variant.
    assert ck.observation["prediction_agents"] == "all"
    with pytest.raises(CheckpointError, match=r"observation\.prediction_agents is 'all'"):
        load_checkpoint(
            path, observation=ObservationConfig(prediction_agents=PredictionAgents.visible)
        )
    assert ck.extra["model_card"]["name"] == name
    assert ck.config["learner"]["mode"] == ("lifelong" if name == "lifelong" else "oneshot")


@pytest.mark.parametrize(
    ("option", "name"), [("primal2", "lifelong"), ("primal2_oneshot", "oneshot")]
)
def test_planner_options_select_the_shipped_models(option, name):
    cfg = compose_config(f"planner={option}")
    assert isinstance(cfg.planner, PolicyPlannerConfig)
    assert cfg.planner.name == "primal2" and cfg.planner.checkpoint == name


@pytest.mark.parametrize("name", sorted(models.SHIPPED))
def test_shipped_model_plans_valid_moves(name):
    grid = generate_maze(20, 0.3, 5, seed=3)
    mode = "lifelong" if name == "lifelong" else "oneshot"
    env = Environment(grid, 12, mode=mode, max_steps=16, seed=0)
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
