"""Composing the project's config in tests, and the small network and worlds training tests use."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from primal2.config import Config, to_config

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
