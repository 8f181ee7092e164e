"""Windowed priority-based search, RHCR (Li et al. 2021; Ma et al. 2019), as ``planner=pbs``.

Priority-based search explores partial priority orders depth first: each node holds one path per
agent, each planned to avoid the paths of every agent of higher priority. At the first conflict
between agents ``i`` and ``j`` a node splits into ``i`` before ``j`` and ``j`` before ``i``; in each
child the agent that lost priority, and every agent below it whose path now collides with a
higher one, replans in topological order. The cheaper child is explored first.

Windowed (the rolling-horizon scheme of RHCR, the paper's baseline with w = h = 5):

- conflicts are resolved only within the window of ``w`` steps, against a reservation table
  ``(w + 1, H * W)`` of the higher agents' cells and moves (:mod:`primal2.planners.low_level`);
- beyond the window an agent follows its individual shortest path (its BFS distance field), so a
  path's cost is its arrival time, or ``w + h(cell at w)``;
- the lifelong driver replans every ``h`` steps (``replan_every = horizon``) and at every goal
  arrival, as the paper does.

Goal semantics follow the env mode as in :mod:`primal2.planners.cbsh`: agents hold their goals in
classic mode and vanish on arrival otherwise. PBS is incomplete: when its search tree is
exhausted, the planner falls back, as RHCR does, to the paths of the node whose first conflict
came latest, with their conflicts resolved by waiting (the env's own collision rules applied to
the first step), so the executed move is always collision-free and the next step replans. Agent
pairs that failed both ways (RHCR's "nogoods") are split first in the rest of the search. A call past its time limit
raises :class:`SolverTimeout`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from primal2.env.collisions import resolve_moves
from primal2.env.config import Mode
from primal2.planners.base import register_planner
from primal2.planners.config import PBSConfig
from primal2.planners.driver import OneShotPlanner, Plan, SolverTimeout, path_actions
from primal2.planners.low_level import ConflictTable, SpaceTimeAStar, warm_up
from primal2.world.grid import ACTION_DELTAS

if TYPE_CHECKING:
    from primal2.env.environment import Environment
    from primal2.world.grid import Grid


@numba.njit(cache=True, nogil=True)
def _first_conflict(paths, num_cells):
    """The earliest conflict among windowed paths.

    Args:
        paths: ``(N, w + 1)`` int64 flat cells, -1 where an agent is absent.

    Returns:
        ``(t, a, b)`` with ``a < b`` (``t = -1`` if conflict-free); ``t`` is the arrival step of
        a swap.
    """
    n, steps = paths.shape
    occ = np.full(num_cells, -1, dtype=np.int64)  # agent at each cell at t
    prev = np.full(num_cells, -1, dtype=np.int64)  # agent at each cell at t - 1
    for t in range(steps):
        for a in range(n):
            c = paths[a, t]
            if c < 0:
                continue
            if occ[c] >= 0:
                return t, min(a, occ[c]), max(a, occ[c])
            occ[c] = a
        if t > 0:
            # A swap: a moves u -> v while the agent that was at v moves v -> u.
            for a in range(n):
                u, v = paths[a, t - 1], paths[a, t]
                if u < 0 or v < 0 or u == v:
                    continue
                b = prev[v]
                if b >= 0 and b != a and paths[b, t] == u:
                    return t, min(a, b), max(a, b)
            for a in range(n):
                if paths[a, t - 1] >= 0:
                    prev[paths[a, t - 1]] = -1
        for a in range(n):
            if paths[a, t] >= 0:
                prev[paths[a, t]] = a
                occ[paths[a, t]] = -1
    return -1, -1, -1


@numba.njit(cache=True, nogil=True)
def _pair_conflict(paths, a, b):
    """The earliest conflict time between agents ``a`` and ``b`` (-1 if none)."""
    pa, pb = paths[a], paths[b]
    for t in range(paths.shape[1]):
        if pa[t] >= 0 and pa[t] == pb[t]:
            return t
        if (
            t > 0
            and pa[t] >= 0
            and pb[t] >= 0
            and pa[t] != pa[t - 1]
            and pa[t] == pb[t - 1]
            and pb[t] == pa[t - 1]
        ):
            return t
    return -1


@numba.njit(cache=True, nogil=True)
def _path_obeys(ct, path, nbr):
    """Whether a windowed path avoids every reserved cell and move of ``ct``."""
    steps = min(ct.shape[0], path.shape[0])
    for t in range(steps):
        c = path[t]
        if c < 0:
            return True
        if ct[t, c] & 1:
            return False
        if t + 1 < steps and path[t + 1] >= 0 and path[t + 1] != c:
            for a in range(1, 5):
                if nbr[c, a] == path[t + 1]:
                    if ct[t, c] & (2 << a):
                        return False
                    break
    return True


@dataclass
class PBSStats:
    """Counters of one search."""

    expanded: int = 0
    generated: int = 0
    low_level_searches: int = 0
    fallback: bool = False
    runtime: float = 0.0


class PBSNode:
    """A node: windowed paths ``(N, w + 1)``, costs ``(N,)`` and the priority closure
    ``higher (N, N)`` bool (``higher[i, j]``: ``j`` has priority over ``i``)."""

    __slots__ = ("costs", "higher", "paths")

    def __init__(self, paths: np.ndarray, costs: np.ndarray, higher: np.ndarray):
        self.paths = paths
        self.costs = costs
        self.higher = higher

    @property
    def cost(self) -> int:
        return int(self.costs.sum())

    def copy(self) -> PBSNode:
        return PBSNode(self.paths.copy(), self.costs.copy(), self.higher.copy())


class WindowedPBS:
    """One windowed PBS search.

    Args:
        low: the single-agent planner of the grid.
        starts, goals: ``(N,)`` flat cells.
        stay: agents hold their goals (classic) or vanish on arrival.
        window: ``w``.
        deadline: a ``time.perf_counter()`` value; past it :class:`SolverTimeout` is raised.
        conflict_avoidance: break ties between a replanning agent's best paths by the fewest
            conflicts with the agents it does not yield to.
    """

    def __init__(
        self,
        low: SpaceTimeAStar,
        starts: np.ndarray,
        goals: np.ndarray,
        stay: bool,
        window: int = 5,
        deadline: float | None = None,
        conflict_avoidance: bool = True,
    ):
        if window < 1:
            raise ValueError(f"window={window} must be >= 1")
        self.low = low
        self.starts = np.asarray(starts, dtype=np.int64)
        self.goals = np.asarray(goals, dtype=np.int64)
        self.n = int(self.starts.size)
        self.stay = bool(stay)
        self.window = int(window)
        self.deadline = deadline
        self.cat = bool(conflict_avoidance)
        self.stats = PBSStats()
        self.root: PBSNode | None = None
        self.best: PBSNode | None = None

    def _check_time(self) -> None:
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise SolverTimeout("PBS passed its deadline")

    def _pad(self, path: np.ndarray) -> np.ndarray:
        out = np.empty(self.window + 1, dtype=np.int64)
        k = min(path.size, self.window + 1)
        out[:k] = path[:k]
        out[k:] = path[-1] if self.stay else -1
        return out

    def _plan(
        self, agent: int, ct: np.ndarray | None, cat: ConflictTable | None = None
    ) -> tuple[np.ndarray, int] | None:
        res = self.low.search(
            int(self.starts[agent]),
            int(self.goals[agent]),
            stay=self.stay,
            cat=cat,
            window=self.window,
            ct=ct,
        )
        self.stats.low_level_searches += 1
        if not res.found:
            return None
        return self._pad(res.path), res.cost

    def _root(self) -> PBSNode:
        paths = np.empty((self.n, self.window + 1), dtype=np.int64)
        costs = np.empty(self.n, dtype=np.int64)
        for a in range(self.n):
            self._check_time()
            out = self._plan(a, None)
            if out is None:
                # No path within the window at all (the goal is unreachable): wait in place.
                out = (np.full(self.window + 1, self.starts[a], dtype=np.int64), 0)
            paths[a], costs[a] = out
        return PBSNode(paths, costs, np.zeros((self.n, self.n), dtype=bool))

    def _update(self, node: PBSNode, agent: int) -> bool:
        """Replan ``agent`` and every lower agent that now collides with a higher one."""
        lower = np.flatnonzero(node.higher[:, agent])
        todo = np.concatenate([[agent], lower])
        # Fewer agents above means earlier in every topological order of the priorities.
        order = todo[np.argsort(node.higher[todo].sum(axis=1), kind="stable")]
        for k in order:
            self._check_time()
            above = np.flatnonzero(node.higher[k])
            ct = self.low.reservation_table(node.paths, above)
            if k != agent and _path_obeys(ct, node.paths[k], self.low.nbr):
                continue
            # Among the paths that avoid the higher agents, take one that conflicts least with
            # the others (RHCR's tie-break): fewer conflicts, smaller trees.
            cat = None
            if self.cat:
                rest = np.ones(self.n, dtype=bool)
                rest[above] = False
                rest[k] = False
                cat = self.low.window_conflict_table(node.paths, np.flatnonzero(rest))
            out = self._plan(int(k), ct, cat)
            if out is None:
                return False
            node.paths[k], node.costs[k] = out
        return True

    def solve(self) -> tuple[np.ndarray, bool]:
        """Run the search.

        Returns:
            ``(paths, solved)``: ``(N, w + 1)`` flat cells (-1 where vanished); ``solved`` is
            False when the tree was exhausted, and the paths are then those of the node whose
            first conflict came latest (RHCR's best node), still conflicting.

        Raises:
            SolverTimeout: past the deadline.
        """
        t0 = time.perf_counter()
        try:
            root = self._root()
            self.root = root
            self.best = root
            best_t = -1
            nogood: list[tuple[int, int]] = []
            stack = [root]
            self.stats.generated = 1
            num_cells = self.low.num_cells
            while stack:
                self._check_time()
                node = stack.pop()
                t, i, j = _first_conflict(node.paths, num_cells)
                if t < 0:
                    return node.paths, True
                if t > best_t or (t == best_t and node.cost < self.best.cost):
                    self.best, best_t = node, t
                # Pairs that already failed both ways go first, so a hopeless branch fails fast.
                for a, b in nogood:
                    if _pair_conflict(node.paths, a, b) >= 0:
                        i, j = a, b
                        break
                self.stats.expanded += 1
                children = []
                for hi, lo in ((i, j), (j, i)):
                    if node.higher[hi, lo]:
                        continue  # lo already has priority over hi
                    child = node.copy()
                    above = child.higher[hi].copy()
                    above[hi] = True
                    below = child.higher[:, lo].copy()
                    below[lo] = True
                    child.higher[np.ix_(below, above)] = True
                    if self._update(child, lo):
                        children.append(child)
                        self.stats.generated += 1
                if not children and (i, j) not in nogood:
                    nogood.append((i, j))
                # Depth first, the cheaper child first.
                children.sort(key=lambda c: -c.cost)
                stack.extend(children)
            self.stats.fallback = True
            return self.best.paths, False
        finally:
            self.stats.runtime = time.perf_counter() - t0


def resolve_first_step(grid: Grid, paths: np.ndarray, stay: bool) -> np.ndarray:
    """A collision-free first step of conflicting windowed paths ``(N, w + 1)``: the env's own
    collision rules decide which moves go ahead and which agents wait. Returns ``(2, N)``."""
    cur = paths[:, 0]
    nxt = np.where(paths[:, 1] >= 0, paths[:, 1], cur)
    delta = grid.unflat(nxt) - grid.unflat(cur)
    actions = (delta[:, None, :] == ACTION_DELTAS[None]).all(axis=2).argmax(axis=1)
    active = np.ones(cur.size, dtype=bool)
    new, _ = resolve_moves(grid.move_table, cur, actions, active, grid.num_cells)
    return np.stack([cur, new])


@register_planner("pbs", PBSConfig)
class PBSPlanner(OneShotPlanner):
    """Windowed PBS through the lifelong driver; see the module docstring.

    ``last_stats`` holds the :class:`PBSStats` of the latest search; ``fallbacks`` counts the
    replans that fell back to waiting.
    """

    cfg: PBSConfig

    def reset(self, env: Environment) -> None:
        super().reset(env)
        self.replan_every = self.cfg.horizon
        warm_up()
        self._low = SpaceTimeAStar(env.grid)
        self.last_stats: PBSStats | None = None
        self.fallbacks = 0

    def solve(
        self, grid: Grid, starts: np.ndarray, goals: np.ndarray, deadline: float, env: Environment
    ) -> Plan:
        stay = env.mode == Mode.classic
        search = WindowedPBS(
            self._low, grid.flat(starts), grid.flat(goals), stay, self.cfg.window, deadline
        )
        try:
            flat, solved = search.solve()
        finally:
            self.last_stats = search.stats
        if not solved:
            self.fallbacks += 1
            flat = resolve_first_step(grid, flat, stay).T
        # Vanished agents hold their goal cell in the plan (the env has removed them).
        flat = np.where(flat >= 0, flat, grid.flat(goals)[:, None])
        plan = Plan(grid.unflat(flat.T))
        path_actions(plan.paths, 0)  # a malformed plan fails here, not in the env
        return plan
