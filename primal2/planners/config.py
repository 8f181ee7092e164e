"""The planners' schemas: ``planner=NAME`` (and ``expert=NAME``, the planner that records
demonstrations) selects one; its keys reach the planner's constructor typed."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Optional

from omegaconf import MISSING

from primal2.env.config import member
from primal2.errors import ConfigError
from primal2.policy.config import Precision


@dataclass
class PlannerConfig:
    """Keys every planner has."""

    name: str = MISSING
    """registry name of the planner"""
    time_limit: float = 60.0
    """seconds per planning call; a call over it ends a lifelong episode as timed out"""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_limit) and self.time_limit > 0):
            raise ConfigError(f"planner.time_limit={self.time_limit} must be > 0 seconds")


@dataclass
class RandomPlannerConfig(PlannerConfig):
    """Uniformly random actions (primal2.planners.simple)."""

    name: str = "random"
    valid_only: bool = True
    """sample uniformly among the valid actions (else among all five)"""
    seed: int = 0
    """seed of the action sampler"""


@dataclass
class GreedyPlannerConfig(PlannerConfig):
    """Each agent takes a shortest-path move, ignoring the others (primal2.planners.simple)."""

    name: str = "greedy"


@dataclass
class PIBTConfig(PlannerConfig):
    """PIBT, priority inheritance with backtracking (primal2.planners.pibt)."""

    name: str = "pibt"
    seed: int = 0
    """seed of the priority tie-breakers and of the tie-breaks among equally good cells"""
    conventions: bool = False
    """choose only among env.valid_actions() (the conventions= rules), for demonstrations that a
    convention-abiding policy can imitate"""


class Heuristic(str, Enum):
    """CBSH's admissible high-level heuristic (planner.heuristic)."""

    none = "none"
    cg = "cg"
    dg = "dg"
    wdg = "wdg"


@dataclass
class CBSHConfig(PlannerConfig):
    """CBSH-RCT, optimal conflict-based search with symmetry reasoning (primal2.planners.cbsh)."""

    name: str = "cbsh"
    prioritize_conflicts: bool = True
    """split cardinal conflicts first, then semi-cardinal, then non-cardinal (MDD classification)"""
    bypass: bool = True
    """adopt a child's paths into its parent when they cost the same and conflict less"""
    heuristic: Heuristic = Heuristic.wdg
    """admissible high-level heuristic: none, cg (conflict graph), dg (dependency graph) or wdg"""
    rectangle: bool = True
    """rectangle reasoning (barrier constraints for agents crossing an open area)"""
    corridor: bool = True
    """corridor reasoning (range constraints for agents meeting head on in a corridor)"""
    target: bool = True
    """target reasoning (length constraints for agents crossing a finished agent's goal)"""
    wdg_node_limit: int = 10
    """expansions of each two-agent search behind a WDG edge weight"""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.heuristic = member("planner.heuristic", Heuristic, self.heuristic)

    @classmethod
    def plain(cls, **keys) -> CBSHConfig:
        """Plain CBS: every technique off (``keys`` override, e.g. ``time_limit``)."""
        off = dict(prioritize_conflicts=False, bypass=False, heuristic=Heuristic.none)
        return cls(**{**off, "rectangle": False, "corridor": False, "target": False, **keys})


@dataclass
class PBSConfig(PlannerConfig):
    """Windowed priority-based search, RHCR (primal2.planners.pbs)."""

    name: str = "pbs"
    window: int = 5
    """w: conflicts are resolved within this many steps; beyond it agents follow shortest paths"""
    horizon: int = 5
    """h: replan every this many steps (and at every goal arrival)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.window < 1 or self.horizon < 1:
            raise ConfigError(
                f"planner.window={self.window} and planner.horizon={self.horizon} must be >= 1"
            )


@dataclass
class ODrMStarConfig(PlannerConfig):
    """ODrM*, recursive M* with operator decomposition (primal2.planners.odrmstar)."""

    name: str = "odrmstar"
    inflation: float = 2.0
    """ε >= 1: the open list is ordered by g + ε·h, and plans cost at most ε x the optimum (1: optimal)"""
    recursive: bool = True
    """rM*: collision sets merge only when they overlap, each set solved by its own sub-planner (false: plain M*)"""
    operator_decomposition: bool = True
    """one agent moves at a time inside a joint step (false: all moves of the colliding agents at once)"""
    col_set_memory: bool = True
    """agents coupled at a node stay coupled along their sub-planner's cached path (used at ε > 1)"""
    max_nodes: int = 8388608
    """search nodes per call (about 250 bytes each) before the call gives up as timed out"""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (math.isfinite(self.inflation) and self.inflation >= 1):
            raise ConfigError(f"planner.inflation={self.inflation} must be a number >= 1")
        if self.max_nodes < 16:
            raise ConfigError(f"planner.max_nodes={self.max_nodes} must be >= 16")


class Shield(str, Enum):
    """What resolves the learned policy's collisions (planner.shield)."""

    pibt = "pibt"


@dataclass
class PolicyPlannerConfig(PlannerConfig):
    """A learned policy as a decentralized planner (planner=primal2|primal;
    primal2.planners.learned)."""

    name: str = "primal2"
    checkpoint: Optional[str] = None
    """the .pt checkpoint to run: a path, or a shipped model's name (``lifelong``, ``oneshot``;
    see primal2.models); planner=primal2 defaults to lifelong. Its observation config must
    match observation="""
    greedy: bool = False
    """take each agent's most probable action; false (default, as the original): sample from the
    policy renormalised over the valid actions, seeded by planner.seed and env.seed"""
    mask_invalid: bool = True
    """choose among env.valid_actions() only (the policy renormalised over the valid actions)"""
    temperature: float = 1.0
    """sample from softmax(logits / temperature) (> 0; with greedy=false): 1 is the policy as
    trained, lower is closer to greedy, higher closer to uniform"""
    threads: int = 2
    """torch.set_num_threads for the forward passes"""
    precision: Precision = Precision.float32
    """float32, or bfloat16: the convolutions in bfloat16 (2.5-4.5x faster on a CPU with
    AVX512-BF16 or AMX; without them it runs, slower, with one warning; logits within about 1 %
    of float32's; see primal2.policy.precision)"""
    shield: Optional[Shield] = None
    """pibt: the policy's preferences rank PIBT's candidates, which resolves collisions and
    deadlocks (beyond the paper); null: the policy alone"""
    seed: int = 0
    """seed of the action sampler (with greedy=false)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.precision = member("planner.precision", Precision, self.precision)
        if self.shield is not None:
            self.shield = member("planner.shield", Shield, self.shield)
        if not self.temperature > 0:
            raise ConfigError(f"planner.temperature={self.temperature} must be > 0")
        if self.threads < 1:
            raise ConfigError(f"planner.threads={self.threads} must be >= 1")
