"""The evaluation layer's schema: a test suite (``suite``, for ``task=evaluate``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Optional

from omegaconf import MISSING

from primal2.env.config import Mode
from primal2.errors import ConfigError


class SuiteWorld(str, Enum):
    """Where a suite's worlds come from (suite.world)."""

    maze = "maze"
    movingai = "movingai"


class Starts(str, Enum):
    """Where a moving.ai cell's starts and first goals come from (suite.starts)."""

    random = "random"
    scen = "scen"


@dataclass
class SuiteConfig:
    """A test suite: the scenario cells every planner faces (see primal2.eval.suites).

    Each list is one axis of the grid of cells, named explicitly; an empty list takes the single
    value of the matching env.* key (``team_sizes`` <- ``env.num_agents``, ``sizes`` <-
    ``env.size``, ...), so that a sweep over env.* keys sweeps a suite that leaves those axes empty.
    """

    name: str = MISSING
    """the suite's name in results and reports"""
    world: SuiteWorld = SuiteWorld.maze
    """maze (the generated worlds of the paper's Sec. VI) or movingai (maps under maps_dir)"""
    mode: Optional[Mode] = None
    """lifelong, oneshot or classic (None: env.mode)"""
    team_sizes: list[int] = field(default_factory=list)
    """team sizes (empty: [env.num_agents])"""
    sizes: list[int] = field(default_factory=list)
    """maze: requested world sides (empty: [env.size])"""
    densities: list[float] = field(default_factory=list)
    """maze: nominal obstacle densities (empty: [env.density])"""
    corridor_lengths: list[int] = field(default_factory=list)
    """maze: typical corridor lengths (empty: [env.corridor_length])"""
    max_agents: dict[int, int] = field(default_factory=dict)
    """maze: the largest team per world side; larger teams are left out (the paper's exclusions)"""
    maps: list[str] = field(default_factory=list)
    """movingai: map names under maps_dir, or .map paths (empty: [env.map])"""
    maps_dir: Optional[str] = None
    """movingai: the folder of the benchmark .map and .scen files (None: the maps shipped in the
    package, primal2/maps)"""
    starts: Starts = Starts.random
    """movingai: random (seeded placement) or scen (scenario i reads MAP-random-{i+1}.scen)"""
    max_fill: float = 0.7
    """movingai: teams larger than this fraction of a map's free cells are left out"""
    scenarios_per_cell: int = 50
    """scenarios per cell; scenario i of every cell has the seed `seed + i`"""
    seed: Optional[int] = None
    """base seed of the scenarios (None: env.seed)"""
    max_steps: Optional[int] = None
    """episode length (None: the paper's, by mode and world side)"""
    success_fraction: float = 0.95
    """one-shot: the fraction of the team that must arrive for the 95 % success metric"""
    subsets: int = 10
    """one-shot, centralized planners: random team subsets of that fraction tried for the 95 % metric"""
    scenarios: Optional[str] = None
    """a scenarios .jsonl file to run instead of the suite's cells"""
    materialize: bool = False
    """scenarios.jsonl also holds every world, its starts and goal sequences (for other planners)"""
    save_episodes: int = 1
    """the first k scenarios of every cell are saved as MCAP episodes (0: none)"""

    def __post_init__(self) -> None:
        if self.scenarios_per_cell < 1:
            raise ConfigError(f"suite.scenarios_per_cell={self.scenarios_per_cell} must be >= 1")
        if any(n < 1 for n in self.team_sizes):
            raise ConfigError(f"suite.team_sizes={list(self.team_sizes)}: every team needs >= 1")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"suite.max_steps={self.max_steps} must be >= 1")
        if not 0.0 < self.success_fraction <= 1.0:
            raise ConfigError(f"suite.success_fraction={self.success_fraction} must be in (0, 1]")
        if not 0.0 < self.max_fill <= 1.0:
            raise ConfigError(f"suite.max_fill={self.max_fill} must be in (0, 1]")
        if self.save_episodes < 0 or self.subsets < 0:
            raise ConfigError("suite.save_episodes and suite.subsets must be >= 0")
