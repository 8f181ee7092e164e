"""Building worlds and environments from the ``env`` config node."""

from __future__ import annotations

from typing import Any

import numpy as np

from primal2.env.environment import Environment
from primal2.env.state import Mode
from primal2.errors import ConfigError
from primal2.world.exchange import use_goals_file
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.movingai import read_map, read_scen
from primal2.world.warehouse import generate_warehouse


def make_grid(env_cfg: Any) -> tuple[Grid, np.ndarray | None, np.ndarray | None]:
    """The world of an ``env`` config, and the scenario's starts and goals if one is given.

    Returns:
        ``(grid, starts, goals)``; starts and goals are ``(N, 2)`` or None (drawn from the seed).
    """
    kind = env_cfg.kind
    starts = goals = None
    if kind == "maze":
        grid = generate_maze(
            env_cfg.size,
            env_cfg.density,
            env_cfg.corridor_length,
            seed=env_cfg.seed,
            go_straight=env_cfg.go_straight,
        )
    elif kind == "movingai":
        grid = read_map(env_cfg.map)
        if env_cfg.scen:
            starts, goals = read_scen(env_cfg.scen, env_cfg.num_agents, grid)
    elif kind == "warehouse":
        grid = generate_warehouse(
            env_cfg.shelf_width,
            env_cfg.shelf_height,
            env_cfg.shelves_per_row,
            env_cfg.shelf_rows,
            env_cfg.aisle_width,
            env_cfg.margin,
            name=env_cfg.name,
        )
    else:
        raise ConfigError(f"env.kind={kind!r}: expected maze, movingai or warehouse")
    grid.set_distance_cache_bytes(int(env_cfg.distance_cache_mb) * 2**20)
    return grid, starts, goals


def make_env(
    cfg: Any,
    grid: Grid | None = None,
    starts: np.ndarray | None = None,
    goals: np.ndarray | None = None,
) -> Environment:
    """An :class:`Environment` from a full config (``env``, ``observation``, ``conventions``,
    ``rewards``). A prebuilt ``grid`` (with its scenario's ``starts`` and ``goals``, if any) skips
    the world construction."""
    e = cfg.env
    if grid is None:
        grid, starts, goals = make_grid(e)
    env = Environment(
        grid,
        num_agents=e.num_agents,
        mode=Mode(e.mode.value if hasattr(e.mode, "value") else e.mode),
        max_steps=e.max_steps,
        seed=e.seed,
        starts=starts,
        goals=goals,
        observation=cfg.observation,
        conventions=cfg.conventions,
        rewards=cfg.rewards,
        corridor_placement=e.corridor_placement,
        start_goal_distance=e.start_goal_distance,
        new_goal_distance=e.new_goal_distance,
    )
    if getattr(e, "goals_file", None):
        # An imported scenario: the lifelong goals come from the file, not from the seed.
        use_goals_file(env, e.goals_file)
    return env


def world_meta(env: Environment, env_cfg: Any) -> dict:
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
    if env_cfg.kind == "maze":
        meta.update(
            size=env_cfg.size,
            density=env_cfg.density,
            corridor_length=env_cfg.corridor_length,
            go_straight=env_cfg.go_straight,
            interior_obstacle_fraction=env.grid.meta.get("interior_obstacle_fraction"),
        )
    elif env_cfg.kind == "movingai":
        meta.update(
            map_path=str(env_cfg.map),
            scen=None if env_cfg.scen is None else str(env_cfg.scen),
            goals_file=getattr(env_cfg, "goals_file", None),
        )
    return meta
