"""Episode randomization (the paper's Sec. V-A-3): every training episode gets its own maze.

World size, obstacle density and corridor length are drawn uniformly from their ranges; episode
``i`` of a run is a pure function of ``(seed, i)``, with the same draw as the demonstration
datasets (:func:`primal2.data.dataset.episode_spec`). Beyond the paper's 8-agent teams,
``learner.team_range`` draws team sizes log-uniformly and ``learner.warehouse_fraction`` of the
episodes play the warehouse (large-team imitation).
"""

from __future__ import annotations

from functools import lru_cache
from types import SimpleNamespace
from typing import Any

import numpy as np

from primal2.data.dataset import EpisodeSpec, episode_spec
from primal2.env.config import MazeEnvConfig, Mode
from primal2.env.environment import Environment
from primal2.env.factory import make_env
from primal2.errors import Primal2Error
from primal2.world.warehouse import generate_warehouse


@lru_cache(maxsize=1)
def _warehouse():
    return generate_warehouse()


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


def team_size(learner: Any, index: int, free_cells: int) -> int:
    """The team of training episode ``index``: ``learner.num_agents``, or a log-uniform draw from
    ``learner.team_range``, capped at ``learner.max_fill`` of the world's free cells."""
    rng = np.random.default_rng(np.random.SeedSequence([int(learner.seed), int(index), 31]))
    if learner.team_range:
        lo, hi = (int(v) for v in learner.team_range)
        n = round(float(np.exp(rng.uniform(np.log(lo), np.log(hi)))))
    else:
        n = int(learner.num_agents)
    return max(1, min(n, int(float(learner.max_fill) * free_cells)))


def on_warehouse(learner: Any, index: int) -> bool:
    """Whether training episode ``index`` plays the warehouse (``learner.warehouse_fraction``)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(learner.seed), int(index), 37]))
    return bool(rng.random() < float(learner.warehouse_fraction))


def training_env(cfg: Any, index: int, steps: int, attempts: int = 16) -> Environment:
    """The environment of training episode ``index`` with ``steps`` steps.

    ``cfg`` holds ``learner`` (the ranges, team size, mode and seed), ``observation``,
    ``conventions`` and ``rewards``. A drawn world too small for the team is redrawn (with the
    next sub-index) up to ``attempts`` times.
    """
    learner = cfg.learner
    mode = Mode(getattr(learner.mode, "value", learner.mode))
    if on_warehouse(learner, index):
        grid = _warehouse()
        seed = int(np.random.default_rng([int(learner.seed), int(index), 41]).integers(2**31 - 1))
        return Environment(
            grid,
            team_size(learner, index, grid.num_free),
            mode=mode,
            max_steps=steps,
            seed=seed,
            observation=cfg.observation,
            conventions=cfg.conventions,
            rewards=cfg.rewards,
            corridor_placement=False,
        )
    last: Exception | None = None
    for attempt in range(attempts):
        spec = training_spec(learner, index * attempts + attempt)
        size = (spec.size // 2) * 2 + 3
        env_cfg = MazeEnvConfig(
            size=spec.size,
            density=spec.density,
            corridor_length=spec.corridor_length,
            seed=spec.seed,
            num_agents=team_size(learner, index, int(size * size * (1 - spec.density))),
            mode=mode,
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
