"""The randomized training worlds (the paper's Sec. V-A-3), shared by training and recorded
demonstrations: every episode gets its own maze and team.

Episode ``i`` of a run with seed ``s`` is a pure function of ``(s, i)`` and the
:class:`~primal2.env.config.TrainingWorldsConfig`: its maze's side, density and corridor length
are drawn uniformly from their ranges and its env seed from the same stream
(:func:`episode_spec`), its team log-uniformly from ``team_range`` and capped at ``max_fill`` of
the world's free cells (:func:`team_size`), and with probability ``warehouse_fraction`` it plays
the warehouse instead (:func:`on_warehouse`). A drawn maze too small for its team is drawn again
from ``(s, i, attempt)``, so a learner and a recorder with the same seed and worlds play the
same episodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from primal2.env.config import (
    ConventionsConfig,
    MazeEnvConfig,
    ObservationConfig,
    RewardConfig,
    TrainingWorldsConfig,
    WarehouseEnvConfig,
)
from primal2.env.environment import Environment
from primal2.env.factory import make_env, make_grid
from primal2.errors import Primal2Error
from primal2.world.grid import Grid
from primal2.world.maze import maze_side

#: Draws of a maze too small for its team before the episode gives up.
ATTEMPTS = 16


@dataclass(frozen=True)
class EpisodeSpec:
    """The maze of episode ``index``: a pure function of ``(seed, index, attempt)``."""

    index: int
    seed: int
    size: int
    density: float
    corridor_length: int


def episode_spec(
    worlds: TrainingWorldsConfig, seed: int, index: int, attempt: int = 0
) -> EpisodeSpec:
    """Draw episode ``index``'s maze parameters and env seed."""
    key = [int(seed), int(index)] + ([int(attempt)] if attempt else [])
    rng = np.random.default_rng(np.random.SeedSequence(key))
    s_lo, s_hi = worlds.size_range
    d_lo, d_hi = worlds.density_range
    c_lo, c_hi = worlds.corridor_length_range
    size = int(rng.integers(int(s_lo), int(s_hi) + 1))
    density = round(float(rng.uniform(d_lo, d_hi)), 4)
    corridor_length = int(rng.integers(int(c_lo), int(c_hi) + 1))
    env_seed = int(rng.integers(0, 2**31 - 1))
    return EpisodeSpec(int(index), env_seed, size, density, corridor_length)


def team_size(worlds: TrainingWorldsConfig, seed: int, index: int, free_cells: int) -> int:
    """The team of episode ``index``: log-uniform in ``team_range``, capped at ``max_fill`` of
    the world's ``free_cells``."""
    lo, hi = (int(v) for v in worlds.team_range)
    if lo == hi:
        n = lo
    else:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 31]))
        n = round(float(np.exp(rng.uniform(np.log(lo), np.log(hi)))))
    return max(1, min(n, int(float(worlds.max_fill) * free_cells)))


def on_warehouse(worlds: TrainingWorldsConfig, seed: int, index: int) -> bool:
    """Whether episode ``index`` plays the warehouse (``warehouse_fraction``)."""
    if worlds.warehouse_fraction <= 0:
        return False
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 37]))
    return bool(rng.random() < float(worlds.warehouse_fraction))


@lru_cache(maxsize=1)
def _warehouse() -> Grid:
    return make_grid(WarehouseEnvConfig())[0]


def maze_config(
    worlds: TrainingWorldsConfig, seed: int, spec: EpisodeSpec, steps: int
) -> MazeEnvConfig:
    """The env config of a drawn maze, with its team and the worlds' placement rules."""
    side = maze_side(spec.size)
    return MazeEnvConfig(
        size=spec.size,
        density=spec.density,
        corridor_length=spec.corridor_length,
        go_straight=worlds.go_straight,
        seed=spec.seed,
        num_agents=team_size(worlds, seed, spec.index, int(side * side * (1 - spec.density))),
        mode=worlds.mode,
        max_steps=steps,
        corridor_placement=worlds.corridor_placement,
        start_goal_distance=worlds.start_goal_distance,
        new_goal_distance=worlds.new_goal_distance,
    )


def training_env(
    worlds: TrainingWorldsConfig,
    seed: int,
    index: int,
    steps: int,
    observation: ObservationConfig | None = None,
    conventions: ConventionsConfig | None = None,
    rewards: RewardConfig | None = None,
) -> tuple[Environment, MazeEnvConfig | WarehouseEnvConfig]:
    """The environment of episode ``index``, ``steps`` long, and its env config.

    Raises:
        Primal2Error: no drawn world could hold the team in :data:`ATTEMPTS` draws.
    """
    if on_warehouse(worlds, seed, index):
        grid = _warehouse()
        env_seed = int(np.random.default_rng([int(seed), int(index), 41]).integers(2**31 - 1))
        cfg = WarehouseEnvConfig(
            num_agents=team_size(worlds, seed, index, grid.num_free),
            mode=worlds.mode,
            max_steps=steps,
            seed=env_seed,
            start_goal_distance=worlds.start_goal_distance,
            new_goal_distance=worlds.new_goal_distance,
        )
        return make_env(cfg, observation, conventions, rewards, grid=grid), cfg
    last: Exception | None = None
    for attempt in range(ATTEMPTS):
        cfg = maze_config(worlds, seed, episode_spec(worlds, seed, index, attempt), steps)
        try:
            return make_env(cfg, observation, conventions, rewards), cfg
        except Primal2Error as e:
            last = e
    raise Primal2Error(f"training episode {index}: no world could hold the team ({last})")
