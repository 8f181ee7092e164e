"""The env layer's schemas: worlds, placement, conventions, rewards, observation, and the
randomized training worlds (the ``env``, ``conventions``, ``rewards``, ``observation`` nodes and
``learner.worlds`` / ``dataset.worlds``).

Each key is a dataclass field with its type, its one default and a docstring under it; a value
that cannot work (a negative team, an even field of view) fails in ``__post_init__`` with the
key's name, so a composed config is checked once, at the door.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Optional, TypeVar

from omegaconf import MISSING

from primal2.errors import ConfigError
from primal2.world.maze import GO_STRAIGHT
from primal2.world.warehouse import WarehouseLayout


class Mode(str, Enum):
    """The MAPF variant an environment plays.

    - ``lifelong``: a new goal on every arrival; the episode runs ``max_steps`` steps.
    - ``oneshot``: the paper's variant; an agent vanishes on arrival and frees its cell, and the
      episode ends when all are gone.
    - ``classic``: standard MAPF; agents stay on their goals, and success is all of them there at
      the same time.
    """

    lifelong = "lifelong"
    oneshot = "oneshot"
    classic = "classic"


class WorldKind(str, Enum):
    """Where an env's world comes from (set by the ``env=`` option)."""

    maze = "maze"
    movingai = "movingai"
    warehouse = "warehouse"
    rooms = "rooms"
    obstacles = "obstacles"


E = TypeVar("E", bound=Enum)


def member(key: str, kind: type[E], value: object) -> E:
    """``value`` as a member of the enum ``kind``: a config built in Python, not composed by
    Hydra (which checks enums itself), may hold a member's string value.

    Raises:
        ConfigError: no member has that value, naming ``key`` and the choices.
    """
    try:
        return kind(value)
    except ValueError:
        known = ", ".join(str(m.value) for m in kind)
        raise ConfigError(f"{key}={value!r}: expected one of {known}") from None


def _at_least(key: str, value: float, low: float) -> None:
    if value < low:
        raise ConfigError(f"{key}={value} must be >= {low}")


# ------------------------------------------------------------------------------------- worlds
@dataclass
class EnvConfig:
    """Common keys of every world."""

    kind: WorldKind = MISSING
    """which world: maze, movingai or warehouse (set by the env/ option)"""
    num_agents: int = 8
    """team size"""
    mode: Mode = Mode.lifelong
    """lifelong (new goal on arrival), oneshot (agents vanish on arrival) or classic (agents stay)"""
    max_steps: int = 256
    """episode length limit in joint moves"""
    seed: int = 0
    """fixes the world (when generated), the starts and the whole goal sequence"""
    corridor_placement: bool = True
    """at most one agent starts inside any corridor (the paper's placement rule)"""
    start_goal_distance: float = 2.0
    """minimum Euclidean distance between an agent's start and its first goal"""
    new_goal_distance: int = 3
    """a lifelong goal lies at Chebyshev distance >= this from the goal just reached"""
    distance_cache_mb: int = 256
    """memory bound of the BFS distance-field cache"""

    def __post_init__(self) -> None:
        self.mode = member("env.mode", Mode, self.mode)
        _at_least("env.num_agents", self.num_agents, 1)
        _at_least("env.max_steps", self.max_steps, 1)
        _at_least("env.new_goal_distance", self.new_goal_distance, 1)
        _at_least("env.distance_cache_mb", self.distance_cache_mb, 0)


@dataclass
class MazeEnvConfig(EnvConfig):
    """The PRIMAL2 maze generator (a side of ``size`` gives ``(size // 2) * 2 + 3`` cells)."""

    kind: WorldKind = WorldKind.maze
    size: int = 40
    """requested side; the grid is (size // 2) * 2 + 3 cells wide, as in the original"""
    density: float = 0.3
    """nominal obstacle density in [0, 1); the real fraction is reported beside it"""
    corridor_length: int = 10
    """typical corridor length (the original's wall_components)"""
    go_straight: float = GO_STRAIGHT
    """probability that a growing wall keeps its direction"""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.density < 1.0:
            raise ConfigError(f"env.density={self.density} is outside [0, 1)")
        _at_least("env.size", self.size, 1)
        _at_least("env.corridor_length", self.corridor_length, 1)
        if not 0.0 <= self.go_straight <= 1.0:
            raise ConfigError(f"env.go_straight={self.go_straight} is outside [0, 1]")


@dataclass
class MovingAIEnvConfig(EnvConfig):
    """A moving.ai benchmark map, with an optional scenario."""

    kind: WorldKind = WorldKind.movingai
    map: str = MISSING
    """path of the .map file"""
    scen: Optional[str] = None
    """path of a .scen file whose first num_agents rows give starts and first goals"""
    goals_file: Optional[str] = None
    """path of a goals file (JSON, from task=export) holding every agent's lifelong goal sequence"""


@dataclass
class WarehouseEnvConfig(EnvConfig):
    """A generated warehouse; the defaults (primal2.world.warehouse.WarehouseLayout) rebuild
    moving.ai's warehouse-10-20-10-2-1 exactly."""

    kind: WorldKind = WorldKind.warehouse
    corridor_placement: bool = False
    """at most one agent starts inside any corridor (off: a warehouse's aisles are its corridors)"""
    shelf_width: int = WarehouseLayout.shelf_width
    """cells per shelf along a row"""
    shelf_height: int = WarehouseLayout.shelf_height
    """cells per shelf across rows"""
    shelves_per_row: int = WarehouseLayout.shelves_per_row
    """shelves side by side"""
    shelf_rows: int = WarehouseLayout.shelf_rows
    """rows of shelves"""
    aisle_width: int = WarehouseLayout.aisle_width
    """free cells between neighbouring shelves"""
    margin: int = WarehouseLayout.margin
    """free columns left and right of the shelves"""
    name: str = WarehouseLayout.name
    """the world's name in episode files and reports"""

    def __post_init__(self) -> None:
        super().__post_init__()
        for key in ("shelf_width", "shelf_height", "shelves_per_row", "shelf_rows", "aisle_width"):
            _at_least(f"env.{key}", getattr(self, key), 1)
        _at_least("env.margin", self.margin, 0)


@dataclass
class RoomsEnvConfig(EnvConfig):
    """A generated world of rooms and doors (primal2.world.rooms; the training worlds' rooms)."""

    kind: WorldKind = WorldKind.rooms
    height: int = 32
    """rows of the world, its border included"""
    width: int = 32
    """columns of the world, its border included"""
    room_size_range: list[int] = field(default_factory=lambda: [3, 10])
    """[min, max] room side, drawn per row and column of rooms"""
    door_width_range: list[int] = field(default_factory=lambda: [1, 3])
    """[min, max] door width, drawn per door"""

    def __post_init__(self) -> None:
        super().__post_init__()
        _at_least("env.height", self.height, 3)
        _at_least("env.width", self.width, 3)
        _check_range("env.room_size_range", self.room_size_range, True, 1)
        _check_range("env.door_width_range", self.door_width_range, True, 1)


@dataclass
class ObstaclesEnvConfig(EnvConfig):
    """A generated world of random obstacles, its free space connected (primal2.world.obstacles;
    the training worlds' random obstacles)."""

    kind: WorldKind = WorldKind.obstacles
    height: int = 32
    """rows of the world"""
    width: int = 32
    """columns of the world"""
    density: float = 0.1
    """fraction of blocked cells, in [0, 1)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        _at_least("env.height", self.height, 1)
        _at_least("env.width", self.width, 1)
        if not 0.0 <= self.density < 1.0:
            raise ConfigError(f"env.density={self.density} is outside [0, 1)")


# ------------------------------------------------------------------------------------- rules
@dataclass
class ConventionsConfig:
    """The corridor conventions of the valid-action masks (see primal2.env.conventions)."""

    no_return: bool = True
    """no move back to the cell occupied one step ago (the action space's rule); inside corridors
    no_reversing replaces it when on, else it holds there too"""
    corridor_blocking: bool = True
    """no entering a corridor at an endpoint whose blocking value is 1"""
    no_reversing: bool = True
    """inside a corridor, no reversing and no waiting unless nothing else is possible"""
    no_following: bool = True
    """no move into a cell another agent holds now (the original's rule; the env itself lets an
    agent follow into a cell vacated in the same step)"""
    reverse_in_deadlock: bool = True
    """with no_reversing: the paper's exception to it, "unless there is a deadlock". Where two
    queues meet head-on inside a corridor, or queues wait to leave onto a decision point whose
    agent may only wait, one queue turns back (primal2.env.conventions.deadlocked); false: the
    original's code, where nobody inside a corridor ever reverses"""


@dataclass
class RewardConfig:
    """Per-step rewards (the paper's Sec. IV-C)."""

    step: float = -0.3
    """every step off goal"""
    idle: Optional[float] = None
    """if set, replaces `step` for a wait off goal (PRIMAL v1 used -0.5)"""
    goal: float = 5.0
    """on arrival at a goal"""
    collision: float = -2.0
    """to a mover that collided and stayed"""


# ------------------------------------------------------------------------------------- observation
class Channel(str, Enum):
    """The observation's channel families, in the original's order (see primal2.env.observation)."""

    agents = "agents"
    own_goal = "own_goal"
    others_goals = "others_goals"
    obstacles = "obstacles"
    path_length = "path_length"
    blocking = "blocking"
    delta_x = "delta_x"
    delta_y = "delta_y"
    predictions = "predictions"


class PredictionAgents(str, Enum):
    """Whose predicted paths the prediction channels count (observation.prediction_agents)."""

    all = "all"
    visible = "visible"


@dataclass
class ObservationConfig:
    """Which observation channels, in which order (see primal2.env.observation)."""

    channels: list[Channel] = field(default_factory=lambda: list(Channel))
    """channel families in order; `predictions` expands to n_pred maps"""
    fov: int = 11
    """side of the square field of view (odd)"""
    n_pred: int = 3
    """number of A* prediction maps (future steps)"""
    prediction_agents: PredictionAgents = PredictionAgents.all
    """whose predicted cells the prediction maps count: all (every other agent whose prediction
    enters the view, as the original code and the shipped models) or visible (only the agents in
    the view, as the paper words it); a checkpoint without this key was trained with all"""
    corridor_radius: int = 2
    """corridor channels are filled only at cells within this many moves"""
    max_goal_distance: float = 60.0
    """the goal vector's magnitude is clipped here"""

    def __post_init__(self) -> None:
        unknown = [c for c in self.channels if c not in set(Channel)]
        if unknown:
            known = ", ".join(c.value for c in Channel)
            raise ConfigError(
                f"observation.channels: unknown channel {unknown[0]!r}; known: {known}"
            )
        self.channels = [Channel(c) for c in self.channels]
        if len(set(self.channels)) != len(self.channels):
            raise ConfigError("observation.channels: a channel appears twice")
        if self.fov < 1 or self.fov % 2 == 0:
            raise ConfigError(f"observation.fov={self.fov} must be odd and positive")
        if not 0 <= self.n_pred <= self.fov // 2:
            raise ConfigError(
                f"observation.n_pred={self.n_pred} must be in [0, fov // 2 = {self.fov // 2}]"
            )
        _at_least("observation.corridor_radius", self.corridor_radius, 0)
        self.prediction_agents = member(
            "observation.prediction_agents", PredictionAgents, self.prediction_agents
        )


# ------------------------------------------------------------------------------------- training worlds
@dataclass
class TrainingWorldsConfig:
    """The randomized worlds of training and recorded demonstrations (the paper's Sec. V-A-3):
    every episode gets its own maze (or, with the *_fraction keys, the warehouse, a warehouse of
    random layout, rooms and doors, or random obstacles) and team, drawn from the run's seed and
    the episode's index alone (primal2.env.randomization)."""

    size_range: list[int] = field(default_factory=lambda: [10, 70])
    """[min, max] requested maze side, drawn uniformly (integers, inclusive)"""
    density_range: list[float] = field(default_factory=lambda: [0.2, 0.7])
    """[min, max] nominal obstacle density, drawn uniformly, within [0, 1)"""
    corridor_length_range: list[int] = field(default_factory=lambda: [3, 21])
    """[min, max] typical corridor length, drawn uniformly (integers, inclusive)"""
    team_range: list[int] = field(default_factory=lambda: [8, 8])
    """[min, max] team size, drawn log-uniformly per episode ([8, 8]: the paper's 8 agents)"""
    max_fill: float = 0.2
    """teams are cut to this fraction of the world's free cells"""
    warehouse_fraction: float = 0.0
    """fraction of the episodes played on the warehouse (env=warehouse's world) instead of a maze"""
    warehouse_layout_fraction: float = 0.0
    """fraction of the episodes played on a generated warehouse of random layout (the ranges
    below; as many shelves as fit sides drawn from size_range)"""
    shelf_width_range: list[int] = field(default_factory=lambda: [2, 10])
    """random warehouses: [min, max] cells per shelf along a row"""
    shelf_height_range: list[int] = field(default_factory=lambda: [1, 3])
    """random warehouses: [min, max] cells per shelf across rows"""
    aisle_width_range: list[int] = field(default_factory=lambda: [1, 3])
    """random warehouses: [min, max] free cells between neighbouring shelves"""
    margin_range: list[int] = field(default_factory=lambda: [1, 8])
    """random warehouses: [min, max] free columns left and right of the shelves (the border)"""
    rooms_fraction: float = 0.0
    """fraction of the episodes played in a world of rooms and doors (primal2.world.rooms), each
    side drawn from size_range"""
    room_size_range: list[int] = field(default_factory=lambda: [3, 10])
    """rooms: [min, max] room side"""
    door_width_range: list[int] = field(default_factory=lambda: [1, 3])
    """rooms: [min, max] door width"""
    obstacles_fraction: float = 0.0
    """fraction of the episodes played among random obstacles (primal2.world.obstacles; the free
    space kept connected), each side drawn from size_range"""
    obstacle_density_range: list[float] = field(default_factory=lambda: [0.05, 0.3])
    """random obstacles: [min, max] fraction of blocked cells, drawn uniformly, within [0, 1)"""
    team_curriculum_episodes: int = 0
    """the upper end of team_range grows linearly from its min to its max over this many
    episodes (by episode index; 0: off, every episode draws from the whole range)"""
    mode: Mode = Mode.lifelong
    """env mode of every episode"""
    go_straight: float = GO_STRAIGHT
    """maze generator: probability that a growing wall keeps its direction"""
    corridor_placement: bool = True
    """at most one agent starts inside any corridor of a maze"""
    start_goal_distance: float = 2.0
    """minimum Euclidean distance between an agent's start and its first goal"""
    new_goal_distance: int = 3
    """a lifelong goal lies at Chebyshev distance >= this from the goal just reached"""

    def check(self, key: str) -> None:
        """Raise a :class:`ConfigError` naming ``key.FIELD`` (``learner.worlds``,
        ``dataset.worlds``) for an impossible value."""
        _check_range(f"{key}.size_range", self.size_range, integer=True, low=1)
        _check_range(f"{key}.density_range", self.density_range, integer=False, low=0.0, high=1.0)
        _check_range(f"{key}.corridor_length_range", self.corridor_length_range, True, 1)
        _check_range(f"{key}.team_range", self.team_range, integer=True, low=1)
        if not 0.0 < self.max_fill <= 1.0:
            raise ConfigError(f"{key}.max_fill={self.max_fill} must be in (0, 1]")
        fractions = ("warehouse", "warehouse_layout", "rooms", "obstacles")
        for name in fractions:
            v = getattr(self, f"{name}_fraction")
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{key}.{name}_fraction={v} must be in [0, 1]")
        total = sum(getattr(self, f"{name}_fraction") for name in fractions)
        if total > 1.0 + 1e-9:
            raise ConfigError(
                f"{key}.warehouse_fraction + warehouse_layout_fraction + rooms_fraction + "
                f"obstacles_fraction = {total:g} must be <= 1 (the rest plays mazes)"
            )
        for name in ("shelf_width", "shelf_height", "aisle_width", "room_size", "door_width"):
            _check_range(f"{key}.{name}_range", getattr(self, f"{name}_range"), True, 1)
        _check_range(f"{key}.margin_range", self.margin_range, True, 0)
        _check_range(f"{key}.obstacle_density_range", self.obstacle_density_range, False, 0.0, 1.0)
        _at_least(f"{key}.team_curriculum_episodes", self.team_curriculum_episodes, 0)
        if not 0.0 <= self.go_straight <= 1.0:
            raise ConfigError(f"{key}.go_straight={self.go_straight} is outside [0, 1]")
        _at_least(f"{key}.new_goal_distance", self.new_goal_distance, 1)


def _check_range(key: str, r: list, integer: bool, low: float, high: float | None = None) -> None:
    """A ``[min, max]`` list: two numbers, ``min <= max``, within ``[low, high)``."""
    if len(r) != 2:
        raise ConfigError(f"{key}={list(r)!r} must be a list [min, max]")
    lo, hi = r
    if integer and not (float(lo).is_integer() and float(hi).is_integer()):
        raise ConfigError(f"{key}={list(r)!r} must hold integers")
    if lo > hi or lo < low or (high is not None and hi >= high):
        bound = f"[{low}, {high})" if high is not None else f">= {low}"
        raise ConfigError(f"{key}={list(r)!r} must satisfy min <= max, within {bound}")
