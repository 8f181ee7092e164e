"""The randomized training worlds (the paper's Sec. V-A-3), shared by training and recorded
demonstrations: every episode gets its own world and team.

Episode ``i`` of a run with seed ``s`` is a pure function of ``(s, i)`` and the
:class:`~primal2.env.config.TrainingWorldsConfig`. Its kind of world (:func:`world_kind`): with
probability ``warehouse_fraction`` the warehouse (env=warehouse's), ``warehouse_layout_fraction``
a warehouse of random shelf sizes, aisle widths and borders, ``rooms_fraction`` rooms and doors
(:mod:`primal2.world.rooms`), ``obstacles_fraction`` random obstacles around one connected free
space (:mod:`primal2.world.obstacles`), and otherwise the paper's maze, whose side, density and
corridor length are drawn uniformly from their ranges and its env seed from the same stream
(:func:`episode_spec`). The generated worlds draw their parameters from their own stream
(:func:`generated_config`). The team is log-uniform in ``team_range`` (whose upper end grows
from its min to its max over the first ``team_curriculum_episodes`` episodes) and capped at
``max_fill`` of the world's free cells (:func:`team_size`). A drawn world too small for its team
is drawn again from ``(s, i, attempt)``, so a learner and a recorder with the same seed and
worlds play the same episodes. With the defaults (mazes only, no curriculum) every episode is the
one drawn before the other kinds existed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum
from functools import lru_cache

import numpy as np

from primal2.env.config import (
    ConventionsConfig,
    EnvConfig,
    MazeEnvConfig,
    ObservationConfig,
    ObstaclesEnvConfig,
    RewardConfig,
    RoomsEnvConfig,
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


class TrainingWorld(str, Enum):
    """The kind of world of a training episode (:func:`world_kind`)."""

    maze = "maze"
    warehouse = "warehouse"
    warehouse_layout = "warehouse_layout"
    rooms = "rooms"
    obstacles = "obstacles"


#: The kinds other than the maze, in the order their fractions split ``[0, 1)``.
OTHER_WORLDS = (
    TrainingWorld.warehouse,
    TrainingWorld.warehouse_layout,
    TrainingWorld.rooms,
    TrainingWorld.obstacles,
)


def world_kind(worlds: TrainingWorldsConfig, seed: int, index: int) -> TrainingWorld:
    """The kind of world of episode ``index``: one uniform draw split by the ``*_fraction`` keys
    (the same draw that decided the warehouse before the other kinds existed)."""
    fractions = [float(getattr(worlds, f"{k.value}_fraction")) for k in OTHER_WORLDS]
    if sum(fractions) <= 0:
        return TrainingWorld.maze
    u = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 37])).random()
    edge = 0.0
    for kind, f in zip(OTHER_WORLDS, fractions, strict=True):
        edge += f
        if u < edge:
            return kind
    return TrainingWorld.maze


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


def team_upper(worlds: TrainingWorldsConfig, index: int) -> int:
    """The upper end of episode ``index``'s team range: ``team_range``'s max, or with
    ``team_curriculum_episodes = E``, ``min + (max - min) * min(1, index / E)`` rounded."""
    lo, hi = (int(v) for v in worlds.team_range)
    span = int(worlds.team_curriculum_episodes)
    if span <= 0:
        return hi
    return lo + round((hi - lo) * min(1.0, int(index) / span))


def team_size(worlds: TrainingWorldsConfig, seed: int, index: int, free_cells: int) -> int:
    """The team of episode ``index``: log-uniform in ``[min, team_upper]`` of ``team_range``,
    capped at ``max_fill`` of the world's ``free_cells``."""
    lo, hi = int(worlds.team_range[0]), team_upper(worlds, index)
    if lo == hi:
        n = lo
    else:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 31]))
        n = round(float(np.exp(rng.uniform(np.log(lo), np.log(hi)))))
    return max(1, min(n, int(float(worlds.max_fill) * free_cells)))


def on_warehouse(worlds: TrainingWorldsConfig, seed: int, index: int) -> bool:
    """Whether episode ``index`` plays the warehouse (``warehouse_fraction``)."""
    return world_kind(worlds, seed, index) == TrainingWorld.warehouse


def _draw(rng: np.random.Generator, r: list) -> int:
    return int(rng.integers(int(r[0]), int(r[1]) + 1))


def generated_config(
    worlds: TrainingWorldsConfig,
    kind: TrainingWorld,
    seed: int,
    index: int,
    steps: int,
    attempt: int = 0,
) -> WarehouseEnvConfig | RoomsEnvConfig | ObstaclesEnvConfig:
    """The env config of episode ``index``'s generated world of ``kind`` (a warehouse layout,
    rooms or obstacles), with the worlds' placement rules; its ``num_agents`` is left at the
    default, for :func:`training_env` to set from the built world.

    Sides are drawn from ``size_range`` (as a maze's: ``(size // 2) * 2 + 3`` cells), the other
    parameters from their ranges, and the env seed from the same stream ``(seed, index, 43,
    attempt)``.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 43, int(attempt)]))
    h, w = (maze_side(_draw(rng, worlds.size_range)) for _ in range(2))
    rules = dict(
        mode=worlds.mode,
        max_steps=steps,
        start_goal_distance=worlds.start_goal_distance,
        new_goal_distance=worlds.new_goal_distance,
    )
    if kind == TrainingWorld.warehouse_layout:
        sw, sh = _draw(rng, worlds.shelf_width_range), _draw(rng, worlds.shelf_height_range)
        aisle, margin = _draw(rng, worlds.aisle_width_range), _draw(rng, worlds.margin_range)
        per_row = max(1, (w - 2 - 2 * margin + aisle) // (sw + aisle))
        rows = max(1, (h - 2 - aisle) // (sh + aisle))
        env_seed = int(rng.integers(0, 2**31 - 1))
        return WarehouseEnvConfig(
            shelf_width=sw,
            shelf_height=sh,
            shelves_per_row=per_row,
            shelf_rows=rows,
            aisle_width=aisle,
            margin=margin,
            name=f"warehouse-{sw}x{sh}-a{aisle}-m{margin}",
            seed=env_seed,
            **rules,
        )
    if kind == TrainingWorld.rooms:
        env_seed = int(rng.integers(0, 2**31 - 1))
        return RoomsEnvConfig(
            height=h,
            width=w,
            room_size_range=list(worlds.room_size_range),
            door_width_range=list(worlds.door_width_range),
            seed=env_seed,
            corridor_placement=worlds.corridor_placement,
            **rules,
        )
    if kind == TrainingWorld.obstacles:
        lo, hi = worlds.obstacle_density_range
        density = round(float(rng.uniform(lo, hi)), 4)
        env_seed = int(rng.integers(0, 2**31 - 1))
        return ObstaclesEnvConfig(
            height=h,
            width=w,
            density=density,
            seed=env_seed,
            corridor_placement=worlds.corridor_placement,
            **rules,
        )
    raise ValueError(f"{kind}: not a generated world")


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
) -> tuple[Environment, EnvConfig]:
    """The environment of episode ``index``, ``steps`` long, and its env config (a
    :class:`MazeEnvConfig`, :class:`WarehouseEnvConfig`, :class:`RoomsEnvConfig` or
    :class:`ObstaclesEnvConfig`).

    Raises:
        Primal2Error: no drawn world could hold the team in :data:`ATTEMPTS` draws.
    """
    kind = world_kind(worlds, seed, index)
    if kind not in (TrainingWorld.maze, TrainingWorld.warehouse):
        return _generated_env(worlds, kind, seed, index, steps, observation, conventions, rewards)
    if kind == TrainingWorld.warehouse:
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


def _generated_env(
    worlds: TrainingWorldsConfig,
    kind: TrainingWorld,
    seed: int,
    index: int,
    steps: int,
    observation: ObservationConfig | None,
    conventions: ConventionsConfig | None,
    rewards: RewardConfig | None,
) -> tuple[Environment, EnvConfig]:
    """:func:`training_env` for a generated world: build it, then size the team to it."""
    last: Exception | None = None
    for attempt in range(ATTEMPTS):
        cfg = generated_config(worlds, kind, seed, index, steps, attempt)
        grid = make_grid(cfg)[0]
        cfg = dataclasses.replace(cfg, num_agents=team_size(worlds, seed, index, grid.num_free))
        try:
            return make_env(cfg, observation, conventions, rewards, grid=grid), cfg
        except Primal2Error as e:
            last = e
    raise Primal2Error(
        f"training episode {index}: no {kind.value} world could hold the team ({last})"
    )


def generated_identity(worlds: TrainingWorldsConfig) -> dict:
    """The settings of the generated worlds and the team curriculum where they change an
    episode, as plain data (for a dataset's identity: empty with the defaults, so a dataset
    recorded before these settings keeps its identity)."""
    out: dict = {}
    groups = {
        "warehouse_layout_fraction": (
            "shelf_width_range",
            "shelf_height_range",
            "aisle_width_range",
            "margin_range",
        ),
        "rooms_fraction": ("room_size_range", "door_width_range"),
        "obstacles_fraction": ("obstacle_density_range",),
    }
    for fraction, ranges in groups.items():
        if getattr(worlds, fraction) > 0:
            out[fraction] = float(getattr(worlds, fraction))
            out.update({r: list(getattr(worlds, r)) for r in ranges})
    if out:
        out["max_fill"] = float(worlds.max_fill)  # it can cut the team on any such world
    if worlds.team_curriculum_episodes > 0:
        out["team_curriculum_episodes"] = int(worlds.team_curriculum_episodes)
    return out
