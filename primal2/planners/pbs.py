"""Windowed priority-based search, RHCR (Li et al. 2021; Ma et al. 2019), as ``planner=pbs``.

Priority-based search explores partial priority orders depth first: each node holds one path per
agent, each planned to avoid the paths of every agent of higher priority. At the first conflict
between agents ``i`` and ``j`` a node splits into ``i`` before ``j`` and ``j`` before ``i``; in each
child the agent that lost priority, and every agent below it whose path now collides with a
higher one, replans in topological order. The cheaper child is explored first. A node stores
only its change from its parent (the new priority pair and the rows it replanned); one working
state follows the search from node to node.

Windowed (the rolling-horizon scheme of RHCR, the paper's baseline with w = h = 5):

- conflicts are resolved only within the window of ``w`` steps: each agent replans by SIPP
  (:mod:`primal2.planners.sipp`) against the higher agents' cells and moves, read off one index
  of every agent's windowed path, with no table built per search;
- beyond the window an agent follows its individual shortest path (its BFS distance field), so a
  path's cost is its arrival time, or ``w + h(cell at w)``;
- the lifelong driver replans every ``h`` steps (``replan_every = horizon``) and at every goal
  arrival, as the paper does.

Goal semantics follow the env mode as in :mod:`primal2.planners.cbsh`: agents hold their goals in
classic mode and vanish on arrival otherwise. PBS is incomplete, and one window can hold a hard
tree. A failed window never ends the episode (RHCR's rule; the shorter window is ours): the tree
search stops when it is exhausted, when it has used ``planner.search_share`` of the call's time
limit, or after ``planner.expansions_per_agent`` expansions per agent; then the window is searched
again over ``planner.fallback_window`` steps (fewer conflicts to resolve); then ``planner.restarts``
random restarts plan the window by prioritized planning in a random total order (each agent
against the reservations of those before it; the first order in which every agent finds a path
is executed); and if none succeeds, the paths of the node whose first conflict came latest
are executed for one step with their conflicts resolved by waiting (the env's own collision
rules applied to the first step), or with ``planner.fallback=pibt`` one PIBT step is taken
instead, so the executed move is always collision-free and the next step replans. Agent pairs that failed both ways (RHCR's "nogoods") are split first in the rest
of the search. Only a call that cannot even plan its root (one path per agent) before the time
limit raises :class:`SolverTimeout`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from primal2.env.collisions import resolve_moves
from primal2.env.config import Mode
from primal2.planners.base import register_planner
from primal2.planners.config import PBSConfig, PIBTConfig, WindowFallback
from primal2.planners.driver import OneShotPlanner, Plan, SolverTimeout, path_actions
from primal2.planners.low_level import SpaceTimeAStar, warm_up
from primal2.planners.pibt import PIBTPlanner
from primal2.planners.sipp import WindowPaths, WindowSIPP, warm_up_sipp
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
def _first_conflict_indexed(head, nxt, paths):
    """:func:`_first_conflict` read off the index of :class:`~primal2.planners.sipp.WindowPaths`
    (``head``, ``nxt``), with no table built: the same ``(t, a, b)``."""
    n, steps = paths.shape
    num_cells = head.shape[0] // steps
    for t in range(steps):
        for a in range(n):
            c = paths[a, t]
            if c < 0:
                continue
            b = head[t * num_cells + c]
            while b >= 0:
                if b < a:
                    return t, b, a
                b = nxt[b * steps + t]
        if t > 0:
            for a in range(n):
                u, v = paths[a, t - 1], paths[a, t]
                if u < 0 or v < 0 or u == v:
                    continue
                # The agent at v at t - 1 (one at most: t - 1 had no vertex conflict).
                b = head[(t - 1) * num_cells + v]
                while b >= 0:
                    if b != a and paths[b, t] == u:
                        return t, min(a, b), max(a, b)
                    b = nxt[b * steps + t - 1]
    return -1, -1, -1


class _SearchOver(Exception):
    """The tree search used its share of the call's time."""


@dataclass
class PBSStats:
    """Counters of one search."""

    expanded: int = 0
    generated: int = 0
    low_level_searches: int = 0
    fallback: bool = False
    """the tree search failed (exhausted, or out of its share of time)"""
    restarts: int = 0
    """random restarts tried after a failed search"""
    shortened: bool = False
    """the window was planned again with planner.fallback_window steps, and solved"""
    restarted: bool = False
    """a random restart planned the window"""
    waited: bool = False
    """no restart succeeded: the best node's first step was executed, conflicts resolved by
    waiting"""
    runtime: float = 0.0


class PBSNode:
    """A node of the priority tree, stored as its change from its parent.

    Attributes:
        parent: the parent node (None at the root).
        pair: ``(hi, lo)``, the priority this node added (``hi`` above ``lo``; None at the root).
        agents: ``(K,)`` the agents it replanned (every agent at the root).
        paths: ``(K, w + 1)`` their new windowed rows.
        costs: ``(K,)`` their new costs.
        old_paths, old_costs: the same agents' rows and costs at the parent (to undo the change).
        cost: the sum of every agent's cost at this node.
        depth: the number of priority pairs on its branch.

    The full paths and priorities of a node are the root's with the changes along its branch
    applied (:meth:`WindowedPBS.paths_of`).
    """

    __slots__ = (
        "agents", "cost", "costs", "depth", "old_costs", "old_paths", "pair", "parent", "paths",
    )  # fmt: skip

    def __init__(
        self,
        parent: PBSNode | None,
        pair: tuple[int, int] | None,
        agents: np.ndarray,
        paths: np.ndarray,
        costs: np.ndarray,
        cost: int,
        old_paths: np.ndarray | None = None,
        old_costs: np.ndarray | None = None,
    ):
        self.parent = parent
        self.pair = pair
        self.agents = agents
        self.paths = paths
        self.costs = costs
        self.old_paths = old_paths
        self.old_costs = old_costs
        self.cost = int(cost)
        self.depth = 0 if parent is None else parent.depth + 1


class WindowedPBS:
    """One windowed PBS search.

    The search keeps one working state, the full paths of the node at hand in a
    :class:`~primal2.planners.sipp.WindowPaths` and its priorities as direct edges, and moves it
    from node to node by applying (or undoing) the nodes' changes.

    Args:
        low: the single-agent planner of the grid (its distance fields are the heuristic).
        starts, goals: ``(N,)`` flat cells.
        stay: agents hold their goals (classic) or vanish on arrival.
        window: ``w``.
        deadline: a ``time.perf_counter()`` value; past it :class:`SolverTimeout` is raised.
        conflict_avoidance: break ties between a replanning agent's best paths by the fewest
            conflicts with the agents it does not yield to.
        search_deadline: a ``time.perf_counter()`` value; past it the tree search stops and
            :meth:`solve` returns the best node, as when the tree is exhausted (None: the
            deadline alone).
        sipp: the windowed single-agent planner (default: a new one on ``low``).
        max_expansions: past this many expansions the tree search stops as at
            ``search_deadline`` (None: no limit).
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
        search_deadline: float | None = None,
        sipp: WindowSIPP | None = None,
        max_expansions: int | None = None,
    ):
        if window < 1:
            raise ValueError(f"window={window} must be >= 1")
        self.low = low
        self.sipp = sipp if sipp is not None else WindowSIPP(low)
        self.starts = np.asarray(starts, dtype=np.int64)
        self.goals = np.asarray(goals, dtype=np.int64)
        self.n = int(self.starts.size)
        self.stay = bool(stay)
        self.window = int(window)
        self.deadline = deadline
        self.search_deadline = search_deadline
        self.max_expansions = max_expansions
        self._rooted = False
        self.cat = bool(conflict_avoidance)
        self.stats = PBSStats()
        self.root: PBSNode | None = None
        self.best: PBSNode | None = None
        self.wp = WindowPaths(np.full((self.n, self.window + 1), -1), low.num_cells)
        self.costs = np.zeros(self.n, dtype=np.int64)
        self._cur: PBSNode | None = None
        self._up: dict[int, list[int]] = {}  # agent -> the agents directly above it
        self._down: dict[int, list[int]] = {}  # agent -> the agents directly below it

    def _check_time(self) -> None:
        now = time.perf_counter()
        if self.deadline is not None and now > self.deadline:
            raise SolverTimeout("PBS passed its deadline")
        if self._rooted and self.search_deadline is not None and now > self.search_deadline:
            raise _SearchOver

    def _check_hard(self) -> None:
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise SolverTimeout("PBS passed its deadline")

    def _plan(self, agent: int, above: np.ndarray) -> tuple[np.ndarray, int] | None:
        """A windowed row ``(w + 1,)`` and its cost for ``agent`` against the ``above (N,)``
        bool agents of the working state (None: no path)."""
        res = self.sipp.search(
            self.wp, agent, int(self.starts[agent]), int(self.goals[agent]), self.stay, above,
            soft=self.cat,
        )  # fmt: skip
        self.stats.low_level_searches += 1
        if not res.found:
            return None
        row = np.empty(self.window + 1, dtype=np.int64)
        k = res.path.size
        row[:k] = res.path
        row[k:] = res.path[-1] if self.stay else -1
        return row, res.cost

    # --------------------------------------------------------------------- priorities
    def _closure(self, agent: int, edges: dict[int, list[int]]) -> list[int]:
        """Every agent reachable from ``agent`` along ``edges`` (``_up``: the agents above it,
        ``_down``: those below it), in order of discovery."""
        seen = {agent}
        out: list[int] = []
        todo = [agent]
        while todo:
            for b in edges.get(todo.pop(), ()):
                if b not in seen:
                    seen.add(b)
                    out.append(b)
                    todo.append(b)
        return out

    def _link(self, hi: int, lo: int) -> None:
        self._up.setdefault(lo, []).append(hi)
        self._down.setdefault(hi, []).append(lo)

    def _unlink(self, hi: int, lo: int) -> None:
        self._up[lo].remove(hi)
        self._down[hi].remove(lo)

    # --------------------------------------------------------------------- working state
    def _apply(self, node: PBSNode) -> None:
        """From ``node``'s parent's state to ``node``'s."""
        for a, row in zip(node.agents.tolist(), node.paths, strict=True):
            self.wp.set(a, row)
        self.costs[node.agents] = node.costs
        self._link(*node.pair)

    def _undo(self, node: PBSNode) -> None:
        """From ``node``'s state to its parent's."""
        for a, row in zip(node.agents.tolist(), node.old_paths, strict=True):
            self.wp.set(a, row)
        self.costs[node.agents] = node.old_costs
        self._unlink(*node.pair)

    def _goto(self, node: PBSNode) -> None:
        """Make the working state ``node``'s: up from the current node to the branches' common
        ancestor, then down to ``node`` (a depth-first search mostly moves one step)."""
        cur = self._cur
        if node is cur:
            return
        if cur is None:
            self._rebuild(node)
            return
        down = []
        a, b = cur, node
        while a.depth > b.depth:
            self._undo(a)
            a = a.parent
        while b.depth > a.depth:
            down.append(b)
            b = b.parent
        while a is not b:
            self._undo(a)
            a = a.parent
            down.append(b)
            b = b.parent
        for k in reversed(down):
            self._apply(k)
        self._cur = node

    def _rebuild(self, node: PBSNode) -> None:
        """Make the working state ``node``'s from its whole branch (after a restart)."""
        chain = []
        k: PBSNode | None = node
        while k is not None:
            chain.append(k)
            k = k.parent
        chain.reverse()
        paths = chain[0].paths.copy()
        self.costs[:] = chain[0].costs
        self._up.clear()
        self._down.clear()
        for k in chain[1:]:
            paths[k.agents] = k.paths
            self.costs[k.agents] = k.costs
            self._link(*k.pair)
        self.wp.reset(paths)  # only the rows that differ are re-indexed
        self._cur = node

    def paths_of(self, node: PBSNode) -> np.ndarray:
        """The full windowed paths ``(N, w + 1)`` of ``node`` (a copy)."""
        self._goto(node)
        return self.wp.paths.copy()

    def _root(self) -> PBSNode:
        paths = np.empty((self.n, self.window + 1), dtype=np.int64)
        costs = np.empty(self.n, dtype=np.int64)
        none = np.zeros(self.n, dtype=bool)
        for a in range(self.n):
            self._check_time()
            # Ties go to the fewest conflicts with the agents planned before.
            out = self._plan(a, none)
            if out is None:
                # No path within the window at all (the goal is unreachable): wait in place.
                out = (np.full(self.window + 1, self.starts[a], dtype=np.int64), 0)
            paths[a], costs[a] = out
            self.wp.set(a, paths[a])
        self.costs[:] = costs
        root = PBSNode(None, None, np.arange(self.n), paths, costs, int(costs.sum()))
        self._cur = root
        return root

    def _update(self, agent: int, saved: dict[int, tuple[np.ndarray, int]]) -> bool:
        """Replan ``agent`` and every lower agent that now collides with a higher one, in the
        working state; the former row and cost of each replanned agent go to ``saved``."""
        todo = [agent, *sorted(self._closure(agent, self._down))]
        above = {k: self._closure(k, self._up) for k in todo}
        # Fewer agents above means earlier in every topological order of the priorities.
        order = sorted(todo, key=lambda k: len(above[k]))
        mask = np.zeros(self.n, dtype=bool)
        for k in order:
            self._check_time()
            mask[:] = False
            mask[above[k]] = True
            if k != agent and self.wp.obeys(k, mask):
                continue
            out = self._plan(k, mask)
            if out is None:
                return False
            if k not in saved:
                saved[k] = (self.wp.paths[k].copy(), int(self.costs[k]))
            self.wp.set(k, out[0])
            self.costs[k] = out[1]
        return True

    def _child(self, node: PBSNode, hi: int, lo: int) -> PBSNode | None:
        """The child of ``node`` (the working state) with ``hi`` above ``lo`` (None if an agent
        finds no path). The working state is ``node``'s again on return."""
        self._link(hi, lo)
        saved: dict[int, tuple[np.ndarray, int]] = {}
        try:
            if not self._update(lo, saved):
                return None
            agents = np.array(sorted(saved), dtype=np.int64)
            old_paths = np.stack([saved[a][0] for a in agents.tolist()])
            old_costs = np.array([saved[a][1] for a in agents.tolist()], dtype=np.int64)
            costs = self.costs[agents].copy()
            return PBSNode(
                node, (hi, lo), agents, self.wp.paths[agents].copy(), costs,
                node.cost - int(old_costs.sum()) + int(costs.sum()), old_paths, old_costs,
            )  # fmt: skip
        finally:
            for a, (row, cost) in saved.items():
                self.wp.set(a, row)
                self.costs[a] = cost
            self._unlink(hi, lo)

    # --------------------------------------------------------------------- search
    def solve(self) -> tuple[np.ndarray, bool]:
        """Run the search.

        Returns:
            ``(paths, solved)``: ``(N, w + 1)`` flat cells (-1 where vanished); ``solved`` is
            False when the tree was exhausted or the search deadline passed, and the paths are
            then those of the node whose first conflict came latest (RHCR's best node), still
            conflicting.

        Raises:
            SolverTimeout: past the deadline.
        """
        t0 = time.perf_counter()
        try:
            root = self._root()
            self.root = root
            self.best = root
            self._rooted = True
            return self._search(root)
        except _SearchOver:
            self.stats.fallback = True
            assert self.best is not None
            return self.paths_of(self.best), False
        finally:
            self.stats.runtime = time.perf_counter() - t0

    def _search(self, root: PBSNode) -> tuple[np.ndarray, bool]:
        """The depth-first priority tree search below ``root`` (see :meth:`solve`)."""
        best_t = -1
        nogood: list[tuple[int, int]] = []
        stack = [root]
        self.stats.generated = 1
        wp = self.wp
        while stack:
            self._check_time()
            node = stack.pop()
            self._goto(node)
            t, i, j = _first_conflict_indexed(wp.head, wp.nxt, wp.paths)
            if t < 0:
                return wp.paths.copy(), True
            if t > best_t or (t == best_t and node.cost < self.best.cost):
                self.best, best_t = node, t
            if self.max_expansions is not None and self.stats.expanded >= self.max_expansions:
                raise _SearchOver
            # Pairs that already failed both ways go first, so a hopeless branch fails fast.
            for a, b in nogood:
                if _pair_conflict(wp.paths, a, b) >= 0:
                    i, j = a, b
                    break
            self.stats.expanded += 1
            children = []
            for hi, lo in ((i, j), (j, i)):
                if lo in self._closure(hi, self._up):
                    continue  # lo already has priority over hi
                child = self._child(node, hi, lo)
                if child is not None:
                    children.append(child)
                    self.stats.generated += 1
            if not children and (i, j) not in nogood:
                nogood.append((i, j))
            # Depth first, the cheaper child first.
            children.sort(key=lambda c: -c.cost)
            stack.extend(children)
        self.stats.fallback = True
        return self.paths_of(self.best), False

    def restart(self, rng: np.random.Generator) -> np.ndarray | None:
        """One random restart (RHCR's answer to a failed window): prioritized planning in a
        random total order, each agent against the paths of those planned before it (the root
        paths of the others, once :meth:`solve` has planned them, break ties).

        Returns:
            ``(N, w + 1)`` collision-free windowed paths, or None when an agent finds no path.

        Raises:
            SolverTimeout: past the deadline.
        """
        self.stats.restarts += 1
        if self.root is not None:
            self._goto(self.root)
        else:
            self.wp.reset(np.full_like(self.wp.paths, -1))
        self._cur = None  # the rows below are no node's
        above = np.zeros(self.n, dtype=bool)
        for a in rng.permutation(self.n).tolist():
            self._check_hard()
            out = self._plan(a, above)
            if out is None:
                return None
            self.wp.set(a, out[0])
            above[a] = True
        return self.wp.paths.copy()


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
    replans whose tree search failed, ``shortened`` those a search over the shorter
    ``planner.fallback_window`` then solved, ``restarted`` those a random restart planned,
    ``waited`` those that no restart planned, and ``pibt_steps`` those of them that took a PIBT
    step (``planner.fallback=pibt``).
    """

    cfg: PBSConfig

    def reset(self, env: Environment) -> None:
        super().reset(env)
        self.replan_every = self.cfg.horizon
        warm_up()
        warm_up_sipp()
        # The search's own kernels, so that no planning call pays for loading them.
        wp = WindowPaths(np.array([[0, 1], [1, 0]]), 2)
        _first_conflict_indexed(wp.head, wp.nxt, wp.paths)
        _pair_conflict(wp.paths, 0, 1)
        self._low = SpaceTimeAStar(env.grid)
        self._sipp = WindowSIPP(self._low)
        self._rng = np.random.default_rng([self.cfg.seed, env.seed])
        self._pibt: PIBTPlanner | None = None
        if self.cfg.fallback == WindowFallback.pibt:
            self._pibt = PIBTPlanner(PIBTConfig(seed=self.cfg.seed))
            self._pibt.reset(env)
        self.last_stats: PBSStats | None = None
        self.fallbacks = 0
        self.shortened = 0
        self.restarted = 0
        self.waited = 0
        self.pibt_steps = 0

    def _pibt_step(self, env: Environment, starts: np.ndarray) -> np.ndarray | None:
        """One PIBT step for the whole team as ``(N, 2)`` flat cells (``planner.fallback=pibt``),
        or None where the planned agents are not the env's team as it stands."""
        s = env.state
        if starts.shape != s.positions.shape or not (starts == s.positions).all():
            return None
        grid = env.grid
        actions = self._pibt.act(env, math.inf)
        cur = grid.flat(s.positions)
        nxt = np.where(s.active, grid.neighbors[cur, actions], cur)
        self.pibt_steps += 1
        return np.stack([cur, nxt], axis=1)

    def _short_window(
        self,
        grid: Grid,
        starts: np.ndarray,
        goals: np.ndarray,
        stay: bool,
        hard: float,
        budget_nodes: int | None,
    ) -> np.ndarray | None:
        """The failed window searched again with ``planner.fallback_window`` steps: ``(N, w' +
        1)`` collision-free paths, or None (no shorter window, or it failed as well)."""
        w = self.cfg.fallback_window
        if not 0 < w < self.cfg.window:
            return None
        now = time.perf_counter()
        search = WindowedPBS(
            self._low, grid.flat(starts), grid.flat(goals), stay, w, hard,
            search_deadline=now + self.cfg.search_share * max(0.0, hard - now),
            sipp=self._sipp, max_expansions=budget_nodes,
        )  # fmt: skip
        try:
            flat, solved = search.solve()
        except SolverTimeout:
            return None
        return flat if solved else None

    def solve(
        self, grid: Grid, starts: np.ndarray, goals: np.ndarray, deadline: float, env: Environment
    ) -> Plan:
        stay = env.mode == Mode.classic
        now = time.perf_counter()
        budget = max(0.0, deadline - now)
        per_agent = self.cfg.expansions_per_agent
        budget_nodes = None if math.isinf(per_agent) else max(1, math.ceil(per_agent * len(starts)))
        hard = now + 0.9 * budget
        search = WindowedPBS(
            self._low,
            grid.flat(starts),
            grid.flat(goals),
            stay,
            self.cfg.window,
            # The fallback must end inside the limit: the last tenth is kept for waiting.
            hard,
            search_deadline=now + self.cfg.search_share * budget,
            sipp=self._sipp,
            max_expansions=budget_nodes,
        )
        try:
            flat, solved = search.solve()
            if not solved:
                self.fallbacks += 1
                short = self._short_window(grid, starts, goals, stay, hard, budget_nodes)
                if short is not None:
                    flat, solved = short, True
                    search.stats.shortened = True
                    self.shortened += 1
            if not solved:
                for _ in range(self.cfg.restarts):
                    try:
                        paths = search.restart(self._rng)
                    except SolverTimeout:
                        break
                    if paths is not None:
                        flat, solved = paths, True
                        search.stats.restarted = True
                        self.restarted += 1
                        break
        finally:
            self.last_stats = search.stats
        if not solved:
            search.stats.waited = True
            self.waited += 1
            step = self._pibt_step(env, starts) if self._pibt is not None else None
            flat = resolve_first_step(grid, flat, stay).T if step is None else step
        # Vanished agents hold their goal cell in the plan (the env has removed them).
        flat = np.where(flat >= 0, flat, grid.flat(goals)[:, None])
        plan = Plan(grid.unflat(flat.T))
        path_actions(plan.paths, 0)  # a malformed plan fails here, not in the env
        return plan
