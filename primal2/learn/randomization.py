"""Episode randomization (the paper's Sec. V-A-3): every training episode gets its own maze.

World size, obstacle density and corridor length are drawn uniformly from their ranges; episode
``i`` of a run is a pure function of ``(seed, i)``, with the same draw as the demonstration
datasets (:func:`primal2.data.dataset.episode_spec`).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from primal2.config import MazeEnvConfig
from primal2.data.dataset import EpisodeSpec, episode_spec
from primal2.env.environment import Environment
from primal2.env.factory import make_env
from primal2.env.state import Mode
from primal2.errors import Primal2Error


def training_spec(learner: Any, index: int) -> EpisodeSpec:
    """The world parameters and env seed of training episode ``index``."""
    return episode_spec(
        {
            "seed": learner.seed,
            "size_range": list(learner.size_range),
            "density_range": list(learner.density_range),
            "corridor_length_range": list(learner.corridor_length_range),
        },
        index,
    )


def training_env(cfg: Any, index: int, steps: int, attempts: int = 16) -> Environment:
    """The environment of training episode ``index`` with ``steps`` steps.

    ``cfg`` holds ``learner`` (the ranges, team size, mode and seed), ``observation``,
    ``conventions`` and ``rewards``. A drawn world too small for the team is redrawn (with the
    next sub-index) up to ``attempts`` times.
    """
    learner = cfg.learner
    last: Exception | None = None
    for attempt in range(attempts):
        spec = training_spec(learner, index * attempts + attempt)
        env_cfg = MazeEnvConfig(
            size=spec.size,
            density=spec.density,
            corridor_length=spec.corridor_length,
            seed=spec.seed,
            num_agents=learner.num_agents,
            mode=Mode(getattr(learner.mode, "value", learner.mode)),
            max_steps=steps,
        )
        try:
            return make_env(
                SimpleNamespace(
                    env=env_cfg,
                    observation=cfg.observation,
                    conventions=cfg.conventions,
                    rewards=cfg.rewards,
                )
            )
        except Primal2Error as e:
            last = e
    raise Primal2Error(f"training episode {index}: no world could hold the team ({last})")
