"""The data layer's schema: an expert-demonstration dataset (``dataset``, for ``task=record``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from primal2.env.config import TrainingWorldsConfig
from primal2.errors import ConfigError


@dataclass
class DatasetConfig:
    """An expert-demonstration dataset (``task=record``), drawn with the paper's training
    randomization (Sec. V-A-3): every episode gets its own maze and team."""

    name: Optional[str] = None
    """the dataset's folder under `root` (required by task=record)"""
    root: str = "datasets"
    """where datasets live, relative to the working directory"""
    episodes: int = 100
    """number of episodes; raising it on an existing dataset records only the new ones"""
    seed: int = 0
    """episode i's world, starts and goals come from a seed derived from (seed, i)"""
    max_steps: int = 64
    """episode length (the paper's imitation episodes have 64 steps)"""
    worlds: TrainingWorldsConfig = field(default_factory=TrainingWorldsConfig)
    """the randomized worlds and teams (the same schema as learner.worlds)"""

    def __post_init__(self) -> None:
        if self.episodes < 0:
            raise ConfigError(f"dataset.episodes={self.episodes} must be >= 0")
        if self.max_steps < 1:
            raise ConfigError(f"dataset.max_steps={self.max_steps} must be >= 1")
        self.worlds.check("dataset.worlds")
