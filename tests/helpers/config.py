"""Composing the project's config in tests, and the small network and worlds training tests use."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from primal2.config import Config, to_config
from primal2.env.environment import Environment
from primal2.env.randomization import training_env

CONF = Path(__file__).resolve().parents[2] / "conf"

# A network and worlds small enough for a training step in well under a second.
TINY_TRAINING = [
    "learner.threads=1",
    "policy.conv_channels=8",
    "policy.hidden=32",
    "learner.tensorboard=false",
]


def compose_node(*overrides: str) -> DictConfig:
    """The composed root config (``conf/config.yaml``) with ``overrides``, as Hydra gives it."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def compose_config(*overrides: str) -> Config:
    """The composed root config with ``overrides``, typed (:func:`primal2.config.to_config`), as
    every task receives it."""
    return to_config(compose_node(*overrides))


# A3C on tiny mazes of 4 agents, with a greedy expert for its imitation episodes.
TINY_A3C = [
    *TINY_TRAINING,
    "learner.worlds.size_range=[10,14]",
    "learner.worlds.team_range=[4,4]",
    "learner.rl_steps=16",
    "learner.il_steps=12",
    "expert=greedy",
]


def compose_a3c(*overrides: str) -> Config:
    """``task=train`` with :data:`TINY_A3C` and ``overrides``, typed."""
    return compose_config("task=train", *TINY_A3C, *overrides)


def training_episode(cfg: Config, index: int, steps: int) -> Environment:
    """Training episode ``index`` of ``cfg.learner.worlds``, ``steps`` long."""
    env, _ = training_env(
        cfg.learner.worlds,
        cfg.learner.seed,
        index,
        steps,
        cfg.observation,
        cfg.conventions,
        cfg.rewards,
    )
    return env
