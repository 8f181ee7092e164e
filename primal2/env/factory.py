"""Building worlds and environments from the env layer's configs: the one place where an
``env`` config becomes a :class:`~primal2.world.grid.Grid` and an
:class:`~primal2.env.environment.Environment`."""

from __future__ import annotations

import numpy as np

from primal2.env.config import (
    ConventionsConfig,
    EnvConfig,
    MazeEnvConfig,
    MovingAIEnvConfig,
    ObservationConfig,
    ObstaclesEnvConfig,
    RewardConfig,
    RoomsEnvConfig,
    WarehouseEnvConfig,
)
from primal2.env.environment import Environment
from primal2.env.exchange import use_goals_file
from primal2.errors import ConfigError
from primal2.world.distance import bound_cache
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.movingai import read_map, read_scen
from primal2.world.obstacles import generate_obstacles
from primal2.world.rooms import generate_rooms
from primal2.world.warehouse import generate_warehouse


def make_grid(env: EnvConfig) -> tuple[Grid, np.ndarray | None, np.ndarray | None]:
    """The world of an ``env`` config, and the scenario's starts and goals if one is given.

    Returns:
        ``(grid, starts, goals)``; starts and goals are ``(N, 2)`` or None (drawn from the seed).
    """
    starts = goals = None
    if isinstance(env, MazeEnvConfig):
        grid = generate_maze(
            env.size, env.density, env.corridor_length, seed=env.seed, go_straight=env.go_straight
        )
    elif isinstance(env, MovingAIEnvConfig):
        grid = read_map(env.map)
        if env.scen:
            starts, goals = read_scen(env.scen, env.num_agents, grid)
    elif isinstance(env, WarehouseEnvConfig):
        grid = generate_warehouse(
            env.shelf_width,
            env.shelf_height,
            env.shelves_per_row,
            env.shelf_rows,
            env.aisle_width,
            env.margin,
            name=env.name,
        )
    elif isinstance(env, RoomsEnvConfig):
        grid = generate_rooms(
            env.height, env.width, env.room_size_range, env.door_width_range, seed=env.seed
        )
    elif isinstance(env, ObstaclesEnvConfig):
        grid = generate_obstacles(env.height, env.width, env.density, seed=env.seed)
    else:
        raise ConfigError(
            f"env.kind={env.kind!r}: expected maze, movingai, warehouse, rooms or obstacles"
        )
    bound_cache(grid, int(env.distance_cache_mb) * 2**20)
    return grid, starts, goals


def make_env(
    env: EnvConfig,
    observation: ObservationConfig | None = None,
    conventions: ConventionsConfig | None = None,
    rewards: RewardConfig | None = None,
    *,
    grid: Grid | None = None,
    starts: np.ndarray | None = None,
    goals: np.ndarray | None = None,
) -> Environment:
    """The :class:`Environment` of an ``env`` config, observed, masked and rewarded by the other
    three (their defaults where None). A prebuilt ``grid`` (with its scenario's ``starts`` and
    ``goals``, if any) skips the world construction."""
    if grid is None:
        grid, starts, goals = make_grid(env)
    out = Environment(
        grid,
        num_agents=env.num_agents,
        mode=env.mode,
        max_steps=env.max_steps,
        seed=env.seed,
        starts=starts,
        goals=goals,
        observation=observation,
        conventions=conventions,
        rewards=rewards,
        corridor_placement=env.corridor_placement,
        start_goal_distance=env.start_goal_distance,
        new_goal_distance=env.new_goal_distance,
    )
    if isinstance(env, MovingAIEnvConfig) and env.goals_file:
        # An imported scenario: the lifelong goals come from the file, not from the seed.
        use_goals_file(out, env.goals_file)
    return out


def world_meta(env: Environment, env_cfg: EnvConfig) -> dict:
    """Metadata describing an episode's world for episode files and summaries."""
    meta = {
        "map": env.grid.name,
        "mode": env.mode.value,
        "num_agents": env.num_agents,
        "seed": env.seed,
        "max_steps": env.max_steps,
        "height": env.grid.height,
        "width": env.grid.width,
        "obstacle_fraction": env.grid.obstacle_fraction,
    }
    if isinstance(env_cfg, MazeEnvConfig):
        meta.update(
            size=env_cfg.size,
            density=env_cfg.density,
            corridor_length=env_cfg.corridor_length,
            go_straight=env_cfg.go_straight,
            interior_obstacle_fraction=env.grid.meta.get("interior_obstacle_fraction"),
        )
    elif isinstance(env_cfg, MovingAIEnvConfig):
        meta.update(
            map_path=str(env_cfg.map),
            scen=None if env_cfg.scen is None else str(env_cfg.scen),
            goals_file=env_cfg.goals_file,
        )
    return meta
