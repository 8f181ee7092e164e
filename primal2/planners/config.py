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
from primal2.policy.config import Precision, check_device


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

    def unused(self) -> set[str]:
        """Keys that do not decide this planner's actions: where and how fast it runs, or an
        option of a part that is off. Left out of the identity of its results (an evaluation
        resumes across machines and threads)."""
        return set()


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
    rectangle_mdd: bool = True
    """rectangle reasoning enters at MDD singletons of the paths (RM); false: at the starts only"""
    corridor: bool = True
    """corridor reasoning (range constraints for agents meeting head on in a corridor)"""
    target: bool = True
    """target reasoning (length constraints for agents crossing a finished agent's goal)"""
    wdg_node_limit: int = 10
    """expansions of the two-agent CBSH behind a WDG edge weight (where the joint A* gave up);
    0: no CBSH, the weight is the joint A*'s bound there (at least 1)"""
    wdg_joint_expansions: int = 5000
    """states the compiled joint A* of a WDG edge weight expands for the pair's exact optimum
    before it falls back to the two-agent CBSH (0: that CBSH only, the former weights)"""
    wdg_inherit: bool = True
    """where the joint A* gives up on a pair whose bound a parent node already knows, take the
    larger of the two bounds instead of running the two-agent CBSH"""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.heuristic = member("planner.heuristic", Heuristic, self.heuristic)
        if self.wdg_joint_expansions < 0:
            raise ConfigError(
                f"planner.wdg_joint_expansions={self.wdg_joint_expansions} must be >= 0"
            )
        if self.wdg_node_limit < 0:
            raise ConfigError(f"planner.wdg_node_limit={self.wdg_node_limit} must be >= 0")

    @classmethod
    def plain(cls, **keys) -> CBSHConfig:
        """Plain CBS: every technique off (``keys`` override, e.g. ``time_limit``)."""
        off = dict(prioritize_conflicts=False, bypass=False, heuristic=Heuristic.none)
        return cls(**{**off, "rectangle": False, "corridor": False, "target": False, **keys})


class WindowFallback(str, Enum):
    """What windowed PBS executes when no restart plans a failed window (planner.fallback)."""

    wait = "wait"
    pibt = "pibt"


@dataclass
class PBSConfig(PlannerConfig):
    """Windowed priority-based search, RHCR (primal2.planners.pbs)."""

    name: str = "pbs"
    window: int = 5
    """w: conflicts are resolved within this many steps; beyond it agents follow shortest paths"""
    horizon: int = 5
    """h: replan every this many steps (and at every goal arrival)"""
    search_share: float = 0.5
    """share of planner.time_limit the priority tree search may take in one call; past it, or when
    the tree is exhausted, the window falls back (RHCR): random restarts, then planner.fallback"""
    expansions_per_agent: float = 4.0
    """the tree search also stops after expanding this many nodes per agent of the call (a hard
    window; the window then falls back as when its share of time is used; inf: no limit)"""
    fallback_window: int = 0
    """a failed window is first searched again over this many steps (fewer conflicts, and the
    executed steps stay collision-free); 0 (default) or >= planner.window: not at all"""
    restarts: int = 8
    """random restarts after a failed search: prioritized planning in a random total order of
    priorities, the first collision-free one is executed"""
    seed: int = 0
    """seed of the restarts' random priority orders"""
    fallback: WindowFallback = WindowFallback.pibt
    """when no restart plans a failed window: pibt (default: one PIBT step for the team,
    collision-free by construction, then a replan) or wait (the best node's first step, its
    conflicts resolved by the env's rules; in a crowd the same window then fails again)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.expansions_per_agent > 0:  # also refuses nan
            raise ConfigError(
                f"planner.expansions_per_agent={self.expansions_per_agent} must be > 0"
            )
        if self.window < 1 or self.horizon < 1:
            raise ConfigError(
                f"planner.window={self.window} and planner.horizon={self.horizon} must be >= 1"
            )
        if not 0.0 < self.search_share < 1.0:
            raise ConfigError(f"planner.search_share={self.search_share} must be in (0, 1)")
        if self.restarts < 0:
            raise ConfigError(f"planner.restarts={self.restarts} must be >= 0")
        if self.fallback_window < 0:
            raise ConfigError(f"planner.fallback_window={self.fallback_window} must be >= 0")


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
    """search nodes per call (about 250 bytes each, 16-32 more in the parked space where solved
    paths are replayed) before the call gives up as timed out"""
    pair_tables: bool = True
    """at ε > 1, a sub-planner that has searched long builds its agents' exact two-agent costs to go and adds them to its heuristic (mazes of up to 718 free cells)"""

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
    """torch.set_num_threads for the forward passes (on a task=evaluate Ray worker, which holds
    one CPU, at most 1)"""
    device: str = "auto"
    """where the batched forward pass runs: auto (the first CUDA device where torch sees one,
    else the CPU; a Ray worker without a GPU sees none), cpu, cuda or cuda:N"""
    precision: Precision = Precision.float32
    """float32, or bfloat16: the convolutions in bfloat16 (2.5-4.5x faster on a CPU with
    AVX512-BF16 or AMX; without them it runs, slower, with one warning; logits within about 1 %
    of float32's; see primal2.policy.precision)"""
    shield: Optional[Shield] = None
    """pibt: PIBT ranks each agent's candidates by its distance to the goal and the policy's
    preference, which resolves collisions and deadlocks (beyond the paper); null: the policy alone"""
    shield_weight: float = 0.0
    """with shield=pibt: candidates rank by distance-to-goal + shield_weight * (-log pi), ties by
    PIBT's own rules, then by the policy (0: PIBT, the policy in place of its random tie-break;
    inf: the policy first, ties by distance, as the shield was before this key; the default was
    chosen on suite=unseen, docs/rules.md#the-pibt-shield)"""
    seed: int = 0
    """seed of the action sampler (with greedy=false)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.precision = member("planner.precision", Precision, self.precision)
        check_device("planner.device", self.device)
        if self.shield is not None:
            self.shield = member("planner.shield", Shield, self.shield)
        if not self.temperature > 0:
            raise ConfigError(f"planner.temperature={self.temperature} must be > 0")
        if not self.shield_weight >= 0:  # also refuses nan
            raise ConfigError(f"planner.shield_weight={self.shield_weight} must be >= 0 (or inf)")
        if self.threads < 1:
            raise ConfigError(f"planner.threads={self.threads} must be >= 1")

    def unused(self) -> set[str]:
        # The device is where the forward pass runs; the thread count stays in (results keyed
        # with it before the device existed keep resuming).
        return {"device"} | ({"shield_weight"} if self.shield is None else set())
