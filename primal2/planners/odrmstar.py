"""ODrM*: recursive M* with operator decomposition, ``planner=odrmstar`` (the paper's Sec. V-A-2).

The paper's expert (ε = 2 for imitation demonstrations) and a centralized baseline (ε = 3 in
lifelong tests, ε = 10 one-shot, 60 s per call). Subdimensional expansion (Wagner & Choset 2015):

- every agent has an individually optimal policy: a step down its BFS distance field
  (``grid.distances``); agents outside the collision set of a search node follow it, and only
  the agents in the set branch over all their moves;
- a collision met below a node adds the colliding agents to the node's collision set and is
  back-propagated to every ancestor, reopening those whose set grew;
- recursion (rM*): collision sets merge only when they overlap; each disjoint set is handed to
  its own sub-planner, a recursive M* over those agents alone, whose optimal joint path the set
  then follows (sub-planner solutions are cached and reused from every node on them); a planner
  branches itself only when its set covers all its agents;
- operator decomposition (OD, Standley 2010): within a joint step one agent moves at a time,
  through intermediate nodes, so a node has at most 6 children instead of 6^k;
- the open list is ordered by ``g + ε·h`` (``h``: the sum of the agents' distances), ties to the
  deeper node; ε = 1 is optimal for the sum of costs and ε > 1 stays within ε of the optimum;
- vertex conflicts and swaps are forbidden; following into a cell vacated in the same step is
  allowed.

Costs (see :mod:`primal2.planners._mstar`): in ``classic`` mode the true sum of costs, 1 per move
or wait until an agent's last arrival (a wait on the goal is free only if the agent never leaves
it again; the original od_mstar3 counted every wait on the goal as free). In ``lifelong`` and
``oneshot`` modes an agent finishes on arrival and then leaves the world, which is exactly what
the executed part of a lifelong plan needs (the driver replans at the first arrival) and is the
paper's one-shot variant; several agents may then share a goal.

The search is compiled (numba, :mod:`primal2.planners._mstar`). ``planner.recursive=false`` gives
plain (OD)M*, ``planner.operator_decomposition=false`` the joint expansion (the ablations of
``benchmarks/bench_odrmstar.py``).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from primal2.env.state import Mode
from primal2.errors import ConfigError
from primal2.planners import _mstar
from primal2.planners.base import register_planner
from primal2.planners.driver import NoSolution, OneShotPlanner, Plan, SolverTimeout

if TYPE_CHECKING:
    from primal2.env.environment import Environment
    from primal2.world.grid import Grid

#: Nodes of the first attempt; a search that runs out grows its arrays 4x and starts again.
INITIAL_NODES = 1 << 14


def check_settings(inflation: float, time_limit: float | None, prefix: str = "planner.") -> None:
    """Raise a :class:`ConfigError` naming the key for ε < 1 or a time limit <= 0."""
    if not (isinstance(inflation, int | float) and math.isfinite(inflation) and inflation >= 1):
        raise ConfigError(f"{prefix}inflation={inflation} must be a number >= 1")
    if time_limit is not None and not time_limit > 0:
        raise ConfigError(f"{prefix}time_limit={time_limit} must be > 0 seconds")


def solve(
    grid: Grid,
    starts: np.ndarray,
    goals: np.ndarray,
    inflation: float = 1.0,
    deadline: float | None = None,
    *,
    recursive: bool = True,
    operator_decomposition: bool = True,
    col_set_memory: bool = True,
    vanish: bool = False,
    max_nodes: int = 1 << 24,
    initial_nodes: int = INITIAL_NODES,
    stats: dict | None = None,
) -> np.ndarray:
    """Joint paths from ``starts`` to ``goals`` by ODrM*.

    Args:
        grid: the world.
        starts: ``(M, 2)`` distinct free cells ``(row, col)``.
        goals: ``(M, 2)`` free goal cells (distinct unless ``vanish``).
        inflation: ε >= 1; the solution costs at most ε times the optimum.
        deadline: a ``time.perf_counter()`` value; None for no limit.
        recursive: rM* (else plain M*, all colliding agents in one set).
        operator_decomposition: one agent at a time inside a joint step.
        col_set_memory: groups stay coupled along their sub-planner's cached path.
        vanish: an agent leaves the world once it reaches its goal (one-shot and lifelong), else
            it stays there (classic MAPF).
        max_nodes: search nodes (all planners together) before giving up as out of time.
        initial_nodes: the capacity of the first attempt.
        stats: if given, filled with ``expanded``, ``nodes``, ``planners``, ``searches``,
            ``attempts`` and ``cost`` (the solution's sum of costs).

    Returns:
        ``(T + 1, M, 2)`` int64 joint paths; ``paths[0]`` are the starts and every agent stands on
        its goal at ``T`` (in ``vanish`` mode an agent holds its goal after arriving).

    Raises:
        SolverTimeout: past the deadline, or ``max_nodes`` would be exceeded.
        NoSolution: a goal is unreachable, goals collide (classic), or the search space is
            exhausted.
    """
    check_settings(inflation, None, prefix="")
    starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    m = starts.shape[0]
    if goals.shape[0] != m:
        raise ValueError(f"{m} starts but {goals.shape[0]} goals")
    hw = grid.num_cells
    if m == 0:
        return np.zeros((1, 0, 2), dtype=np.int64)
    for what, arr in (("start", starts), ("goal", goals)):
        bad = np.flatnonzero(~grid.is_free(arr))
        if bad.size:
            raise ValueError(f"agent {bad[0]}'s {what} {tuple(arr[bad[0]])} is not a free cell")
    s_flat = grid.flat(starts)
    g_flat = grid.flat(goals)
    if np.unique(s_flat).size != m:
        raise ValueError("two agents share a start cell")
    if not vanish and np.unique(g_flat).size != m:
        raise NoSolution("two agents share a goal cell")
    fields = grid.distances
    slots = fields.slots(g_flat)
    table = fields.table[slots]
    unreachable = table[np.arange(m), s_flat] == fields.unreachable
    if unreachable.any():
        a = int(np.flatnonzero(unreachable)[0])
        raise NoSolution(f"agent {a}'s goal {tuple(goals[a])} is unreachable from its start")
    dist = table.astype(np.int32)
    dist[table == fields.unreachable] = _mstar.INF
    start_codes = s_flat.astype(np.int32)
    if vanish:
        start_codes = np.where(s_flat == g_flat, hw + s_flat, s_flat).astype(np.int32)
    nbr = grid.neighbors.astype(np.int32)
    t_end = math.inf if deadline is None else float(deadline)
    capacity = max(16, min(int(initial_nodes), int(max_nodes)))
    attempts = 0
    while True:
        attempts += 1
        state = _mstar.make_state(
            nbr,
            dist,
            g_flat.astype(np.int32),
            float(inflation),
            t_end,
            recursive,
            operator_decomposition,
            col_set_memory,
            vanish,
            capacity,
        )
        status, init = _mstar.solve(state, start_codes)
        if status != _mstar.OVERFLOW:
            break
        if capacity >= max_nodes:
            raise SolverTimeout(f"ODrM* needs more than max_nodes={max_nodes} search nodes")
        if time.perf_counter() > t_end:
            raise SolverTimeout("ODrM* ran past its deadline")
        capacity = min(4 * capacity, int(max_nodes))
    cnt = state[_mstar.CNT]
    if stats is not None:
        stats.update(
            expanded=int(cnt[_mstar.K_EXPANDED]),
            nodes=int(cnt[_mstar.K_NODES]),
            planners=int(cnt[_mstar.K_PLANNERS]),
            searches=int(cnt[_mstar.K_SEARCHES]),
            attempts=attempts,
            capacity=capacity,
        )
    if status == _mstar.TIMEOUT:
        raise SolverTimeout("ODrM* ran past its deadline")
    if status == _mstar.NO_SOLUTION:
        raise NoSolution("ODrM* exhausted the search space: the instance has no solution")
    codes = _mstar.extract(state, init, m).astype(np.int64)
    if stats is not None:
        stats["cost"] = int(state[_mstar.N32][init, _mstar.F_H])
    cells = np.where(codes < hw, codes, np.where(codes < 2 * hw, codes - hw, g_flat[None, :]))
    # Steps in which agents only finish move nobody: drop those at the end.
    keep = cells.shape[0]
    while keep > 1 and (cells[keep - 1] == cells[keep - 2]).all():
        keep -= 1
    return grid.unflat(cells[:keep])


@register_planner("odrmstar")
class ODrMStarPlanner(OneShotPlanner):
    """ODrM* through the lifelong driver (lifelong, one-shot), or one plan (classic).

    Config keys (``primal2.config.ODrMStarConfig``): ``inflation`` (ε), ``time_limit`` (seconds
    per call), ``recursive``, ``operator_decomposition``, ``col_set_memory``, ``max_nodes``.

    Attributes:
        stats: the search statistics of the latest call (see :func:`solve`).
    """

    def __init__(self, cfg: Any = None):
        super().__init__(cfg)
        self.inflation = float(_get(cfg, "inflation", 2.0))
        time_limit = _get(cfg, "time_limit", 60.0)
        check_settings(self.inflation, time_limit)
        self.recursive = bool(_get(cfg, "recursive", True))
        self.operator_decomposition = bool(_get(cfg, "operator_decomposition", True))
        self.col_set_memory = bool(_get(cfg, "col_set_memory", True))
        self.max_nodes = int(_get(cfg, "max_nodes", 1 << 24))
        if self.max_nodes < 16:
            raise ConfigError(f"planner.max_nodes={self.max_nodes} must be >= 16")
        self.stats: dict = {}
        self._capacity = INITIAL_NODES

    def reset(self, env: Environment) -> None:
        super().reset(env)
        self._vanish = env.mode != Mode.classic
        warm_up()

    def solve(
        self, grid: Grid, starts: np.ndarray, goals: np.ndarray, deadline: float, env: Environment
    ) -> Plan:
        self.stats = {}
        paths = solve(
            grid,
            starts,
            goals,
            self.inflation,
            deadline,
            recursive=self.recursive,
            operator_decomposition=self.operator_decomposition,
            col_set_memory=self.col_set_memory,
            vanish=self._vanish,
            max_nodes=self.max_nodes,
            initial_nodes=self._capacity,
            stats=self.stats,
        )
        # Start the next call at the size this one needed.
        self._capacity = max(self._capacity, self.stats.get("capacity", INITIAL_NODES))
        return Plan(paths)

    def _needs_replan(self, env: Environment) -> bool:
        if env.mode != Mode.classic:
            return super()._needs_replan(env)
        # Classic MAPF: one plan, executed to its end; replan only if execution drifted from it.
        s = env.state
        if self._plan is None:
            return True
        if self._k >= self._plan.length:
            return not bool(s.on_goal()[self._agents].all())
        return not np.array_equal(s.positions[self._agents], self._plan.paths[self._k])


def _get(cfg: Any, key: str, default: Any) -> Any:
    if cfg is None:
        return default
    value = getattr(cfg, key, None)
    return default if value is None else value


_WARM = False


def warm_up() -> None:
    """Load (or compile, on first use) the search kernels, so no planning call pays for it."""
    global _WARM
    if _WARM:
        return
    from primal2.world.grid import Grid

    grid = Grid.from_strings(["....", ".@..", "...."])
    for recursive in (True, False):
        for od in (True, False):
            for vanish in (False, True):
                solve(
                    grid,
                    [(0, 0), (0, 3), (2, 0)],
                    [(0, 3), (0, 0), (2, 3)],
                    2.0,
                    recursive=recursive,
                    operator_decomposition=od,
                    vanish=vanish,
                )
    _WARM = True
