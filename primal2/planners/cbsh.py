"""CBSH-RCT: optimal conflict-based search with heuristics and symmetry reasoning (``planner=cbsh``).

Conflict-based search (Sharon et al.) on the sum of costs: a best-first search over constraint
trees whose nodes hold one path per agent; a node with a conflict splits into two children, each
constraining one agent, and only that agent replans (:mod:`primal2.planners.low_level`). The paper
uses the CBSH-RCT variant of Li et al. (ICAPS 2020). Every technique is switchable from config:

- ``prioritize_conflicts``: split cardinal conflicts first, then semi-cardinal, then
  non-cardinal (classified with MDDs), else the earliest conflict;
- ``bypass``: adopt a child's paths into its parent when they cost the same and conflict less;
- ``heuristic``: an admissible high-level heuristic, ``none``, ``cg`` (minimum vertex cover of the
  cardinal conflict graph), ``dg`` (of the pairwise dependency graph, from joint MDDs) or ``wdg``
  (minimum weighted vertex cover, each dependent pair weighted by the extra cost of its optimal
  two-agent solution: a compiled joint A*, :mod:`primal2.planners._cbs_pair`, exact within
  ``wdg_joint_expansions`` states, else the larger of its bound and a small CBS's, or, under
  ``wdg_inherit``, of its bound and the pair's bound at the parent node; a node where either
  search proves that a pair has no joint solution is dropped, as it holds none);
- ``rectangle``, ``corridor``, ``target``: the symmetry reasoning of
  :mod:`primal2.planners.cbs_reasoning` (``rectangle_mdd``: rectangles entered at MDD
  singletons, RM, rather than only at the starts).

All of them keep the search optimal. Costs depend on the env mode: classic MAPF (agents stay on
their goals; 1 per move or wait until the last arrival) or, in one-shot and lifelong mode, the
paper's one-shot MAPF where an agent vanishes on arrival (lifelong replans at every arrival, so
each replanning instance is a one-shot instance). Target reasoning applies to classic mode only,
since vanished agents block nothing.

A search that passes its deadline raises :class:`SolverTimeout`.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import operator
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from primal2.env.config import Mode
from primal2.planners import cbs_reasoning as rs
from primal2.planners._cbs_pair import (
    PAIR_FOUND,
    PAIR_LIMIT,
    PAIR_NONE,
    cost_to_go,
    pair_search,
    warm_up_pair,
)
from primal2.planners.base import register_planner
from primal2.planners.cbs_reasoning import CARDINAL, NON, SEMI, Conflict
from primal2.planners.config import CBSHConfig, Heuristic
from primal2.planners.driver import NoSolution, OneShotPlanner, Plan, SolverTimeout
from primal2.planners.low_level import (
    INF,
    MDD,
    AgentConstraints,
    SpaceTimeAStar,
    _distances_from_set,
    pack_paths,
    warm_up,
)

#: Keys of :meth:`CBSSearch._choose` (C-level attribute reads).
_PRIORITY = operator.attrgetter("priority")
_TIME_ORDER = operator.attrgetter("t", "a1", "a2")


def _kind_rank(c: Conflict) -> int:
    return rs.KIND_RANK[c.kind]


if TYPE_CHECKING:
    from primal2.env.environment import Environment
    from primal2.world.grid import Grid


def classifies(opt: CBSHConfig) -> bool:
    """Whether a search under ``opt`` needs the MDD classification of its conflicts at all."""
    return (
        opt.prioritize_conflicts
        or opt.heuristic != Heuristic.none
        or opt.rectangle
        or opt.corridor
        or opt.target
    )


@dataclass
class CBSStats:
    """Counters of one search."""

    expanded: int = 0
    generated: int = 0
    bypasses: int = 0
    low_level_searches: int = 0
    mdds: int = 0
    runtime: float = 0.0
    kinds: dict = field(default_factory=dict)
    """branchings by kind (standard, target, corridor, rectangle)"""
    pair_searches: int = 0
    """compiled joint two-agent searches behind WDG edge weights (``wdg_joint_expansions``)"""
    pair_expanded: int = 0
    """joint states those searches expanded"""
    late_rectangles: int = 0
    """rectangle branchings (of ``kinds["rectangle"]``) entered after t = 0 by an agent, at an
    MDD singleton of its path (``rectangle_mdd``)"""
    pruned: int = 0
    """nodes dropped unexpanded since a pair of agents has no joint solution under their
    constraints there (:meth:`CBSSearch._heuristic`)"""
    lower_bound: int = 0
    """the lower bound of the optimum reached so far (the smallest ``f`` not yet expanded)"""


@dataclass
class CBSResult:
    """A finished search: paths (flat cells per agent, t = 0..cost) or a lower bound."""

    solved: bool
    paths: list[np.ndarray]
    cost: int
    lower_bound: int
    stats: CBSStats


class CBSNode:
    """A constraint-tree node. ``constraints`` are the ones added here; the rest are inherited."""

    __slots__ = (
        "classified",
        "conflicts",
        "constraints",
        "costs",
        "depth",
        "f",
        "g",
        "h",
        "h_done",
        "keys",
        "nid",
        "pair_h",
        "pair_lb",
        "pair_lb_own",
        "parent",
        "paths",
    )

    def __init__(self, parent, constraints, paths, conflicts, nid, costs=None):
        self.parent = parent
        self.constraints = constraints
        self.paths = paths
        self.costs = [p.size - 1 for p in paths] if costs is None else list(costs)
        self.g = int(sum(self.costs))
        self.h = 0
        self.f = self.g
        self.h_done = False
        self.conflicts = conflicts
        self.classified = False
        self.depth = 0 if parent is None else parent.depth + 1
        self.nid = nid
        self.keys: dict[int, frozenset] = {}
        # Heuristic edge weights of agent pairs (they depend on the two constraint sets only,
        # so a child keeps those of the agents it did not replan).
        self.pair_h: dict[tuple[int, int], int] = {}
        # Lower bounds of pairs' optimal two-agent costs (absolute, not extra costs). A child's
        # constraint sets hold its parent's, so the parent's bounds bound its pairs too. The
        # parent's dict is shared (it is complete before its children exist) until the child
        # writes its own (:meth:`CBSSearch._heuristic`), so unexpanded nodes hold no copy.
        self.pair_lb: dict[tuple[int, int], int] = {} if parent is None else parent.pair_lb
        self.pair_lb_own = parent is None


class _LRU:
    """A small bounded cache."""

    def __init__(self, size: int):
        self.size = size
        self.data: OrderedDict = OrderedDict()

    def get(self, key):
        v = self.data.get(key)
        if v is not None:
            self.data.move_to_end(key)
        return v

    def put(self, key, value) -> None:
        self.data[key] = value
        self.data.move_to_end(key)
        if len(self.data) > self.size:
            self.data.popitem(last=False)


class SharedCaches:
    """Caches shared by a search and its two-agent sub-searches (all keyed by constraint sets)."""

    def __init__(self, mdd_entries: int = 2048):
        self.mdd = _LRU(mdd_entries)
        self.dependent: dict = {}
        self.pair_cost: dict = {}
        self.arrival: dict = {}
        self.cons: dict = {}
        self.togo = _LRU(mdd_entries)


def find_conflicts(
    paths: list[np.ndarray], stay: bool, among: list[int] | None = None
) -> list[Conflict]:
    """Every vertex and edge conflict involving the agents ``among`` (default: all).

    A path holds its last cell for ever (``stay``) or ends there (vanish).
    """
    if len(paths) < 2:
        return []
    rows = SpaceTimeAStar.find_conflicts(paths, stay, among)
    return [Conflict(a1, a2, t, c, c2) for a1, a2, t, c, c2 in rows.tolist()]


class CBSSearch:
    """One CBS search (CBSH-RCT with the given options).

    Args:
        low: the single-agent planner of the grid.
        starts, goals: ``(M,)`` flat cells.
        stay: classic semantics (agents hold their goals) or vanish on arrival.
        options: the techniques.
        deadline: a ``time.perf_counter()`` value; past it :class:`SolverTimeout` is raised.
        max_expansions: stop with a lower bound after this many expansions (None: no limit).
        base: per-agent constraint keys every node starts from (for two-agent sub-searches).
        caches: shared caches (a new set if None).
        geometry: the corridor geometry of the grid (computed if needed and None).
        root_paths: shortest paths of the agents under ``base`` to start from (None: plan them;
            a two-agent sub-search takes them from its node).
    """

    def __init__(
        self,
        low: SpaceTimeAStar,
        starts: np.ndarray,
        goals: np.ndarray,
        stay: bool,
        options: CBSHConfig | None = None,
        deadline: float | None = None,
        max_expansions: int | None = None,
        base: list[frozenset] | None = None,
        caches: SharedCaches | None = None,
        geometry: rs.CorridorGeometry | None = None,
        root_paths: list[np.ndarray] | None = None,
    ):
        self.low = low
        self.grid = low.grid
        self.nbr = low.nbr
        self.starts = np.asarray(starts, dtype=np.int64)
        self.goals = np.asarray(goals, dtype=np.int64)
        self.m = int(self.starts.size)
        self.stay = bool(stay)
        self.opt = options or CBSHConfig()
        self.deadline = deadline
        self.max_expansions = max_expansions
        self.base = base or [frozenset()] * self.m
        self.caches = caches or SharedCaches()
        if self.opt.corridor and geometry is None:
            geometry = rs.CorridorGeometry.of(self.grid)
        self.geom = geometry
        self.root_paths = root_paths
        self.stats = CBSStats()
        self._pack_memo: tuple[list, tuple[np.ndarray, np.ndarray]] = ([], pack_paths([]))
        self._ids = itertools.count()
        self._open: list = []
        # Distances from the cells within T moves of a start but one, by (start, T, that cell)
        # (entries of the rectangle reasoning).
        self._within: dict[tuple[int, int, int], np.ndarray] = {}

    # ------------------------------------------------------------------------- constraints
    def _normalize(self, con: tuple, agent: int) -> tuple | None:
        kind = con[0]
        if kind == "v":
            return ("v", con[2], con[3], con[4]) if con[1] == agent else None
        if kind == "e":
            return ("e", con[2], con[3], con[4]) if con[1] == agent else None
        if kind == "gt":
            return ("min", con[2] + 1) if con[1] == agent else None
        if kind == "leq":
            if con[1] == agent:
                return ("max", con[2])
            return ("v", int(self.goals[con[1]]), con[2], INF)
        raise ValueError(f"unknown constraint {con!r}")

    def key(self, node: CBSNode, agent: int) -> frozenset:
        """The agent's constraint set at ``node`` (normalised, hashable)."""
        k = node.keys.get(agent)
        if k is not None:
            return k
        chain = []
        n = node
        while n is not None and agent not in n.keys:
            chain.append(n)
            n = n.parent
        k = self.base[agent] if n is None else n.keys[agent]
        for n in reversed(chain):
            new = [c for c in (self._normalize(c, agent) for c in n.constraints) if c is not None]
            if new:
                k = k | frozenset(new)
            n.keys[agent] = k
        return k

    def _inherit_keys(self, child: CBSNode, named) -> None:
        """Every agent's constraint set at a new child: its parent's, with the child's own
        constraints added for the agents ``named`` (the only ones they constrain). Kept whole
        at each node, :meth:`key` is one lookup instead of a walk up the tree."""
        parent = child.parent
        if len(parent.keys) < self.m:
            for a in range(self.m):
                self.key(parent, a)
        keys = dict(parent.keys)
        for a in named:
            new = [c for c in (self._normalize(c, a) for c in child.constraints) if c is not None]
            if new:
                keys[a] = keys[a] | frozenset(new)
        child.keys = keys

    def agent_constraints(self, key: frozenset) -> AgentConstraints:
        cached = self.caches.cons.get(key)
        if cached is not None:
            return cached
        vertex, edge = [], []
        lo, hi = 0, INF
        for c in key:
            if c[0] == "v":
                vertex.append(c[1:])
            elif c[0] == "e":
                edge.append(c[1:])
            elif c[0] == "min":
                lo = max(lo, c[1])
            else:
                hi = min(hi, c[1])
        out = AgentConstraints(
            np.array(vertex, dtype=np.int64).reshape(-1, 3),
            np.array(edge, dtype=np.int64).reshape(-1, 3),
            lo,
            hi,
        )
        self.caches.cons[key] = out
        return out

    # ------------------------------------------------------------------------- low level
    def _check_time(self) -> None:
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise SolverTimeout("CBSH passed its deadline")

    def _plan(self, agent: int, key: frozenset, paths: list[np.ndarray]) -> np.ndarray | None:
        """The agent's best path under its constraints, fewest conflicts with ``paths`` (the
        current paths, its own at index ``agent`` left out if present)."""
        cat = None
        if paths:
            cat = self.low.conflict_table(paths, self.stay, agent, self._packed(paths))
        res = self.low.search(
            int(self.starts[agent]),
            int(self.goals[agent]),
            self.agent_constraints(key),
            stay=self.stay,
            cat=cat,
        )
        self.stats.low_level_searches += 1
        return res.path if res.found else None

    def _packed(self, paths: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """:func:`pack_paths` of ``paths``, reused while they are the same path objects (both
        children of a node replan against their parent's paths)."""
        src, packed = self._pack_memo
        if len(src) != len(paths) or any(p is not q for p, q in zip(paths, src, strict=True)):
            packed = pack_paths(paths)
            self._pack_memo = (list(paths), packed)
        return packed

    def mdd(self, node: CBSNode, agent: int) -> MDD:
        key = self.key(node, agent)
        cost = node.costs[agent]
        ck = (int(self.starts[agent]), int(self.goals[agent]), key, cost, self.stay)
        m = self.caches.mdd.get(ck)
        if m is None:
            m = self.low.mdd(
                int(self.starts[agent]),
                int(self.goals[agent]),
                cost,
                self.agent_constraints(key),
                self.stay,
            )
            self.stats.mdds += 1
            self.caches.mdd.put(ck, m)
        return m

    # ------------------------------------------------------------------------- nodes
    def _push(self, node: CBSNode) -> None:
        heapq.heappush(self._open, (node.f, len(node.conflicts), node.nid, node))
        self.stats.generated += 1

    def _root(self) -> CBSNode:
        paths: list[np.ndarray] = []
        for a in range(self.m):
            if self.root_paths is not None:
                paths.append(self.root_paths[a])
                continue
            self._check_time()
            p = self._plan(a, self.base[a], paths)
            if p is None:
                raise NoSolution(f"agent {a} has no path to its goal")
            paths.append(p)
        node = CBSNode(None, (), paths, find_conflicts(paths, self.stay), next(self._ids))
        for a in range(self.m):
            node.keys[a] = self.base[a]
        return node

    def _child(self, parent: CBSNode, cons: tuple) -> CBSNode | None:
        child = CBSNode(parent, cons, list(parent.paths), [], next(self._ids), parent.costs)
        # Only a length bound ("leq") constrains agents other than the one it names.
        named = {c[1] for c in cons}
        if any(c[0] == "leq" for c in cons):
            named = range(self.m)
        self._inherit_keys(child, named)
        replan = sorted(
            a
            for a in named
            if any(
                rs.violates(parent.paths[a], a, c, self.goals, self.stay, self.nbr) for c in cons
            )
        )
        for a in replan:
            p = self._plan(a, self.key(child, a), child.paths)
            if p is None:
                return None
            child.paths[a] = p
            child.costs[a] = p.size - 1
        child.g = int(sum(child.costs))
        child.h = max(0, parent.f - child.g)
        child.f = child.g + child.h
        moved = set(replan)
        child.pair_h = {
            k: v for k, v in parent.pair_h.items() if k[0] not in moved and k[1] not in moved
        }
        kept = [c for c in parent.conflicts if c.a1 not in moved and c.a2 not in moved]
        new = find_conflicts(child.paths, self.stay, among=replan)
        child.conflicts = kept + new
        # New conflicts are unclassified; the kept ones are as the parent left them.
        child.classified = not new and all(c.priority != rs.UNKNOWN for c in kept)
        return child

    # ------------------------------------------------------------------------- classification
    def _classify(self, node: CBSNode) -> None:
        for c in node.conflicts:
            if c.priority == rs.UNKNOWN:
                self._check_time()
                self._classify_one(node, c)
        node.classified = True

    def _blocked(self, node: CBSNode, agent: int, cons: tuple) -> bool:
        """Whether the constraints raise the agent's cost (no MDD path survives them)."""
        cost = node.costs[agent]
        mask = rs.forbidden_mask(
            cons, agent, cost, self.low.num_cells, int(self.goals[agent]), self.goals, self.stay
        )
        if mask is None:
            return True
        return not self.low.mdd_has_path(self.mdd(node, agent), mask)

    def _classify_one(self, node: CBSNode, c: Conflict) -> None:
        opt = self.opt
        if not classifies(opt):
            c.priority = NON
            rs.standard_branches(c, self.nbr)
            return
        if opt.target and self.stay:
            roles = rs.target_roles(c, node.paths, self.goals)
            if roles is not None:
                rs.target_branches(c, *roles)
                other_up = self._blocked(node, c.a2, c.child2)
                c.priority = CARDINAL if other_up else SEMI
                c.cardinal_pair = other_up
                return
        m1, m2 = self.mdd(node, c.a1), self.mdd(node, c.a2)
        card1 = self._cardinal(m1, c, node.costs[c.a1])
        card2 = self._cardinal(m2, c, node.costs[c.a2])
        c.priority = CARDINAL if (card1 and card2) else SEMI if (card1 or card2) else NON
        c.cardinal_pair = card1 and card2
        # The standard branches wait for _choose: most conflicts are never branched on.
        if opt.corridor and self._corridor(node, c):
            return
        if opt.rectangle and c.is_vertex and c.priority != CARDINAL:
            self._rectangle(node, c, m1, m2)

    def _cardinal(self, m: MDD, c: Conflict, cost: int) -> bool:
        widths = m.widths
        if c.is_vertex:
            return c.t > cost or int(widths[c.t]) == 1
        return c.t <= cost and int(widths[c.t - 1]) == 1 and int(widths[c.t]) == 1

    def _entries(self, path: np.ndarray, widths: list[int], t: int, v: int) -> list[int]:
        """Entry times of the rectangle reasoning for a conflict at ``(v, t)``: MDD singletons
        ``T <= t`` of the path from which it moves Manhattan-optimally to ``v`` (the earliest
        and the latest before ``t``; only ``T = 0`` without ``rectangle_mdd``)."""
        w = self.grid.width
        vr, vc = divmod(int(v), w)
        r, col = np.divmod(path[: t + 1], w)
        steps = np.arange(t, -1, -1)
        onto = (np.abs(r - vr) + np.abs(col - vc) == steps) & (np.asarray(widths[: t + 1]) == 1)
        if not self.opt.rectangle_mdd:
            return [0] if onto[0] else []
        found = np.flatnonzero(onto[:t]) if t > 0 else np.flatnonzero(onto)
        if found.size == 0:
            return []
        return sorted({int(found[0]), int(found[-1])})

    def _early(self, agent: int, path: np.ndarray, entries: list[int]) -> dict[int, np.ndarray]:
        """For each entry time ``T > 0``: the ``(C,)`` grid distances from the nearest of the
        cells other than ``path[T]`` within ``T`` moves of the agent's start, where a path of
        the agent may be at ``T`` (cached: one BFS from them all, where the rectangle reasoning
        asked for one distance field per barrier cell)."""
        start = int(self.starts[agent])
        out = {}
        for t in entries:
            if t > 0:
                ck = (start, t, int(path[t]))
                near = self._within.get(ck)
                if near is None:
                    cells = np.flatnonzero(self.low.heuristic(start) <= t)
                    near = _distances_from_set(
                        self.nbr, cells[cells != path[t]], self.low.unreachable
                    )
                    self._within[ck] = near
                out[t] = near
        return out

    def _arrival(self, node: CBSNode, agent: int, target: int, banned: tuple[int, int]) -> int:
        key = self.key(node, agent)
        ck = (int(self.starts[agent]), key, target, banned)
        v = self.caches.arrival.get(ck)
        if v is None:
            cons = self.agent_constraints(key)
            start = int(self.starts[agent])
            # The exact distance field of the search (the banned move left out) bounds the
            # arrival from below; no path at all without constraints is none with them.
            h = (
                self.low.heuristic(target)
                if banned[0] < 0
                else self.low.heuristic_without(target, banned)
            )
            d = int(h[start])
            if d >= self.low.unreachable:
                v = INF
            elif (cons.vertex.size == 0 and cons.edge.size == 0) or self._arrives_at(
                node.paths[agent], target, d, banned
            ):
                v = d
            else:
                v = self.low.earliest_arrival(start, target, cons, banned)
            self.caches.arrival[ck] = v
        return v

    def _arrives_at(self, path: np.ndarray, target: int, d: int, banned: tuple[int, int]) -> bool:
        """Whether ``path`` is at ``target`` at time ``d`` without taking the ``banned`` move
        before. The agent's path at a node obeys all its constraints there (a child replans
        every agent whose path breaks its new ones; a bypass adopts paths that obey the
        parent's), so its prefix is a witness: the earliest arrival is at most ``d``, and with
        ``d`` the distance, exactly ``d``."""
        if d >= path.size or int(path[d]) != target:
            return False
        if banned[0] < 0:
            return True
        step = int(self.nbr[banned[0], banned[1]])
        head = path[: d + 1]
        return not bool(((head[:-1] == banned[0]) & (head[1:] == step)).any())

    def _corridor(self, node: CBSNode, c: Conflict) -> bool:
        g = self.geom
        k = rs.corridor_of(c, g)
        if k < 0:
            return False
        a1, a2 = c.a1, c.a2
        ends = (int(g.ends[k, 0]), int(g.ends[k, 1]))
        inner = (int(g.inner[k, 0]), int(g.inner[k, 1]))
        length = int(g.length[k]) - 1
        for e1i, e2i in ((0, 1), (1, 0)):
            e1, e2 = ends[e1i], ends[e2i]
            s1, s2 = int(self.starts[a1]), int(self.starts[a2])
            # Both inside and already past each other: they need not cross (see the proof).
            if int(g.corridor[s1]) == k and int(g.corridor[s2]) == k:
                i1, i2 = int(g.index[s1]), int(g.index[s2])
                if (i1 >= i2) if e1i == 0 else (i1 <= i2):
                    continue
            p1, p2 = node.paths[a1], node.paths[a2]
            # Both paths must reach the far endpoint at all (cheap, before any search; a path
            # that holds its last cell visits it, so this is visits() over [0, INF]).
            if not ((p1 == e2).any() and (p2 == e1).any()):
                continue
            ban1 = (inner[e2i], int(g.exit_action[k, e2i]))
            ban2 = (inner[e1i], int(g.exit_action[k, e1i]))
            t1 = self._arrival(node, a1, e2, (-1, -1))
            t2 = self._arrival(node, a2, e1, (-1, -1))
            if t1 >= INF or t2 >= INF:
                continue
            t1_out = self._arrival(node, a1, e2, ban1)
            t2_out = self._arrival(node, a2, e1, ban2)
            l1 = min(t1_out - 1, t2 + length)
            l2 = min(t2_out - 1, t1 + length)
            if l1 < 0 or l2 < 0:
                continue
            if not (rs.visits(p1, e2, 0, l1, self.stay) and rs.visits(p2, e1, 0, l2, self.stay)):
                continue
            c.kind = "corridor"
            c.child1 = (("v", a1, e2, 0, l1),)
            c.child2 = (("v", a2, e1, 0, l2),)
            up1 = self._blocked(node, a1, c.child1)
            up2 = self._blocked(node, a2, c.child2)
            pr = CARDINAL if (up1 and up2) else SEMI if (up1 or up2) else NON
            c.priority = min(c.priority, pr)
            c.cardinal_pair = c.cardinal_pair or (up1 and up2)
            return True
        return False

    def _rectangle(self, node: CBSNode, c: Conflict, m1: MDD, m2: MDD) -> bool:
        a1, a2 = c.a1, c.a2
        p1, p2 = node.paths[a1], node.paths[a2]
        if c.t >= p1.size or c.t >= p2.size:
            return False
        w1, w2 = m1.widths, m2.widths
        exits1 = [t for t in range(c.t, p1.size) if w1[t] == 1]
        exits2 = [t for t in range(c.t, p2.size) if w2[t] == 1]
        entries1 = self._entries(p1, w1, c.t, c.cell)
        entries2 = self._entries(p2, w2, c.t, c.cell)
        if not entries1 or not entries2:
            return False
        rects = rs.rectangle_branches(
            self.grid,
            c.t,
            c.cell,
            p1,
            p2,
            entries1,
            entries2,
            exits1,
            exits2,
            self.stay,
            self._early(a1, p1, entries1),
            self._early(a2, p2, entries2),
        )
        best = None
        for r in rects:
            ch1 = tuple(("v", a1, cell, t, t) for cell, t in r.barrier1)
            ch2 = tuple(("v", a2, cell, t, t) for cell, t in r.barrier2)
            up1 = self._blocked(node, a1, ch1)
            up2 = self._blocked(node, a2, ch2)
            pr = CARDINAL if (up1 and up2) else SEMI if (up1 or up2) else NON
            cand = (pr, -r.area, ch1, ch2, up1 and up2, r.late)
            if best is None or cand[:2] < best[:2]:
                best = cand
            if pr == CARDINAL:
                break
        if best is None or best[0] > c.priority:
            return False
        c.kind = "rectangle"
        c.priority = best[0]
        c.child1, c.child2 = best[2], best[3]
        c.cardinal_pair = c.cardinal_pair or best[4]
        c.late_entry = best[5]
        return True

    # ------------------------------------------------------------------------- heuristic
    def _heuristic(self, node: CBSNode) -> int:
        """The node's admissible ``h``, or :data:`INF` where (WDG) some pair of agents has no
        joint solution under its constraint sets at the node: then no node of its subtree is a
        solution, and :meth:`solve` drops it unexpanded.

        Why that is sound: a descendant's constraint set of every agent holds the node's (a
        child adds constraints; a bypass adopts paths that obey the node's own), so the paths of
        ``a`` and ``b`` in a solution below the node would be a conflict-free joint solution of
        the two under the node's sets. :meth:`_pair_optimum` returns :data:`INF` only where it
        proves there is none: the joint A* exhausted the finite joint state space (module
        docstring of :mod:`primal2.planners._cbs_pair`), or the two-agent CBSH exhausted its
        constraint tree, whose branchings each keep every conflict-free pair of paths in one
        child. So a dropped node holds no solution, and the optimum is still found."""
        kind = self.opt.heuristic
        if kind == "none" or not node.conflicts:
            return 0
        # The pairs in order of first conflict (``a1 < a2`` in every conflict), built in C: a
        # node holds a few hundred conflicts on a few dozen pairs.
        conflicts = node.conflicts
        pairs = dict.fromkeys([(c.a1, c.a2) for c in conflicts])
        cardinal = {(c.a1, c.a2) for c in conflicts if c.cardinal_pair}
        edges: dict[tuple[int, int], int] = {}
        for a, b in pairs:
            card = (a, b) in cardinal
            if kind == "cg":
                if card:
                    edges[(a, b)] = 1
                continue
            w = node.pair_h.get((a, b))
            if w is None:
                if not card and not self._dependent(node, a, b):
                    w = 0
                elif kind == "dg":
                    w = 1
                else:
                    w = max(1, self._pair_weight(node, a, b))
                node.pair_h[(a, b)] = w
                if w < INF:
                    if not node.pair_lb_own:
                        node.pair_lb = dict(node.pair_lb)
                        node.pair_lb_own = True
                    node.pair_lb[(a, b)] = node.costs[a] + node.costs[b] + w
            if w >= INF:
                return INF
            if w:
                edges[(a, b)] = w
        return rs.min_weighted_vertex_cover(edges)

    def _dependent(self, node: CBSNode, a: int, b: int) -> bool:
        ka, kb = self.key(node, a), self.key(node, b)
        ck = (
            int(self.starts[a]),
            int(self.goals[a]),
            ka,
            node.costs[a],
            int(self.starts[b]),
            int(self.goals[b]),
            kb,
            node.costs[b],
            self.stay,
        )
        v = self.caches.dependent.get(ck)
        if v is None:
            v = self.low.dependent(
                self.mdd(node, a),
                int(self.goals[a]),
                self.mdd(node, b),
                int(self.goals[b]),
                self.stay,
            )
            self.caches.dependent[ck] = v
        return v

    def _pair_weight(self, node: CBSNode, a: int, b: int) -> int:
        """The WDG edge weight of ``a`` and ``b`` at ``node``: the pair's extra cost over their
        two single-agent optima, or a lower bound of it (:data:`INF`: no joint solution)."""
        ka, kb = self.key(node, a), self.key(node, b)
        ck = (
            int(self.starts[a]),
            int(self.goals[a]),
            ka,
            int(self.starts[b]),
            int(self.goals[b]),
            kb,
            self.stay,
        )
        v = self.caches.pair_cost.get(ck)
        inherit = self.opt.wdg_inherit and self.opt.wdg_joint_expansions > 0
        floor = node.pair_lb.get((a, b), 0) if inherit else 0
        if v is None:
            v = max(floor, self._pair_optimum(node, a, b, ka, kb, floor))
            self.caches.pair_cost[ck] = v
        elif v < floor:
            # Both bound the optimum under these very sets (another node's ancestors gave less).
            v = floor
            self.caches.pair_cost[ck] = v
        if v >= INF:
            return INF
        return int(v - node.costs[a] - node.costs[b])

    def _pair_optimum(
        self, node: CBSNode, a: int, b: int, ka: frozenset, kb: frozenset, floor: int = 0
    ) -> int:
        """The optimal two-agent cost of ``a`` and ``b`` under ``ka`` and ``kb``, or a lower
        bound of it (:data:`INF`: no joint solution).

        First the compiled joint A* (:func:`primal2.planners._cbs_pair.pair_search`, up to
        ``wdg_joint_expansions`` states: exact where it finds a joint solution); past its limit,
        the larger of its bound and that of a two-agent CBSH of ``wdg_node_limit`` expansions
        (both bounds are admissible, so is their maximum; ``wdg_node_limit=0``: its bound
        alone). ``floor`` is a known lower bound (an ancestor's, ``wdg_inherit``): with one, the
        CBSH is skipped under ``wdg_inherit``. Where either search proves that the pair has no
        joint solution, :data:`INF` (the node is then dropped, :meth:`_heuristic`).
        """
        bound = 0
        limit = self.opt.wdg_joint_expansions
        if limit > 0:
            status, value = self._joint_pair(a, b, ka, kb, limit)
            if status == PAIR_FOUND or status == PAIR_NONE:
                return value
            if status == PAIR_LIMIT:
                bound = value
        if self.opt.wdg_node_limit == 0 or (self.opt.wdg_inherit and floor > 0):
            # No CBSH: the joint bound (the heuristic makes a weight of it at least 1, which a
            # dependent or cardinal pair costs), or the ancestor's.
            return max(bound, floor)
        return max(bound, floor, self._pair_cbs(node, a, b, ka, kb))

    def _joint_pair(
        self, a: int, b: int, ka: frozenset, kb: frozenset, limit: int
    ) -> tuple[int, int]:
        """``(status, value)`` of :func:`pair_search` for agents ``a`` and ``b``."""
        ca, cb = self.agent_constraints(ka), self.agent_constraints(kb)
        ct_a, block_a = ca.tables(self.low.num_cells)
        ct_b, block_b = cb.tables(self.low.num_cells)
        sa, ga, sb, gb = (
            int(self.starts[a]),
            int(self.goals[a]),
            int(self.starts[b]),
            int(self.goals[b]),
        )
        status, value, expanded = pair_search(
            self.nbr,
            self.stay,
            self._cost_to_go(ga, ka),
            sa,
            ga,
            ct_a,
            block_a,
            ca.min_finish,
            ca.max_finish,
            self._cost_to_go(gb, kb),
            sb,
            gb,
            ct_b,
            block_b,
            cb.min_finish,
            cb.max_finish,
            limit,
        )
        self.stats.pair_searches += 1
        self.stats.pair_expanded += int(expanded)
        return int(status), int(value)

    def _cost_to_go(self, goal: int, key: frozenset) -> np.ndarray:
        """:func:`primal2.planners._cbs_pair.cost_to_go` of an agent with this goal under ``key``
        (cached: it depends on nothing else)."""
        ck = (goal, key, self.stay)
        togo = self.caches.togo.get(ck)
        if togo is None:
            cons = self.agent_constraints(key)
            ct, block = cons.tables(self.low.num_cells)
            togo = cost_to_go(
                self.nbr, goal, ct, block, cons.min_finish, cons.max_finish, self.stay
            )
            self.caches.togo.put(ck, togo)
        return togo

    def _pair_cbs(self, node: CBSNode, a: int, b: int, ka: frozenset, kb: frozenset) -> int:
        """The lower bound (or optimum) of a two-agent CBSH of ``wdg_node_limit`` expansions."""
        sub_opts = dataclasses.replace(self.opt, prioritize_conflicts=True, heuristic=Heuristic.cg)
        sub = CBSSearch(
            self.low,
            self.starts[[a, b]],
            self.goals[[a, b]],
            self.stay,
            sub_opts,
            deadline=self.deadline,
            max_expansions=self.opt.wdg_node_limit,
            base=[ka, kb],
            caches=self.caches,
            geometry=self.geom,
            # The node's paths are shortest under these very constraint sets.
            root_paths=[node.paths[a], node.paths[b]],
        )
        try:
            res = sub.solve()
            v = res.lower_bound
        except NoSolution:
            v = INF
        self.stats.low_level_searches += sub.stats.low_level_searches
        return v

    # ------------------------------------------------------------------------- search
    def _choose(self, node: CBSNode) -> Conflict:
        """The conflict of least :meth:`Conflict.sort_key` (the first of them in the node's
        order). With priorities, the key's fields are compared one at a time, each among the
        conflicts least in the ones before (lexicographic, order kept): the same conflict,
        without a Python key per conflict."""
        conflicts = node.conflicts
        if self.opt.prioritize_conflicts:
            best = min(map(_PRIORITY, conflicts))
            top = [c for c in conflicts if c.priority == best]
            if len(top) > 1:
                kind = min(top, key=_kind_rank).kind
                top = [c for c in top if c.kind == kind]
            c = top[0] if len(top) == 1 else min(top, key=_TIME_ORDER)
        else:
            c = min(conflicts, key=_TIME_ORDER)
        if not c.child1:
            c.priority = NON if c.priority == rs.UNKNOWN else c.priority
            rs.standard_branches(c, self.nbr)
        return c

    def solve(self) -> CBSResult:
        """Run the search.

        Raises:
            SolverTimeout: past the deadline.
            NoSolution: an agent has no path at all, or the tree was exhausted.
        """
        t0 = time.perf_counter()
        root = self._root()
        self._push(root)
        try:
            while self._open:
                self._check_time()
                f, _, _, node = heapq.heappop(self._open)
                # Every open node's f is at least this one's (children's f are their parent's
                # or more), so the optimum is too.
                self.stats.lower_bound = max(self.stats.lower_bound, f)
                if not node.conflicts:
                    return self._result(True, node, node.g, t0)
                if not node.classified and classifies(self.opt):
                    self._classify(node)
                if not node.h_done:
                    node.h_done = True
                    h = self._heuristic(node)
                    if h >= INF:
                        self.stats.pruned += 1
                        continue
                    if node.g + h > node.f:
                        node.h = h
                        node.f = node.g + h
                        heapq.heappush(self._open, (node.f, len(node.conflicts), node.nid, node))
                        continue
                if self.max_expansions is not None and self.stats.expanded >= self.max_expansions:
                    heapq.heappush(self._open, (node.f, len(node.conflicts), node.nid, node))
                    return self._result(False, None, min(self._open)[0], t0)
                self._expand(node)
        finally:
            self.stats.runtime = time.perf_counter() - t0
        raise NoSolution("the constraint tree was exhausted")

    def _expand(self, node: CBSNode) -> None:
        self.stats.expanded += 1
        while True:
            conflict = self._choose(node)
            self.stats.kinds[conflict.kind] = self.stats.kinds.get(conflict.kind, 0) + 1
            self.stats.late_rectangles += conflict.late_entry
            children = []
            bypassed = False
            for cons in (conflict.child1, conflict.child2):
                self._check_time()
                child = self._child(node, cons)
                if child is None:
                    continue
                if (
                    self.opt.bypass
                    and conflict.priority != CARDINAL
                    and child.g == node.g
                    and len(child.conflicts) < len(node.conflicts)
                ):
                    # Bypass: the child's paths obey the parent's constraints too.
                    node.paths = child.paths
                    node.costs = child.costs
                    node.conflicts = child.conflicts
                    self.stats.bypasses += 1
                    bypassed = True
                    break
                children.append(child)
            if not bypassed:
                for child in children:
                    self._push(child)
                return
            if not node.conflicts:
                self._push(node)
                return
            if classifies(self.opt):
                self._classify(node)

    def _result(self, solved: bool, node: CBSNode | None, bound: int, t0: float) -> CBSResult:
        self.stats.runtime = time.perf_counter() - t0
        paths = node.paths if node is not None else []
        cost = node.g if node is not None else -1
        return CBSResult(solved, paths, cost, int(bound), self.stats)


def paths_to_plan(grid: Grid, paths: list[np.ndarray]) -> Plan:
    """Joint paths ``(T + 1, M, 2)`` from flat per-agent paths (each holds its last cell)."""
    horizon = max(p.size for p in paths)
    flat = np.empty((horizon, len(paths)), dtype=np.int64)
    for i, p in enumerate(paths):
        flat[: p.size, i] = p
        flat[p.size :, i] = p[-1]
    return Plan(grid.unflat(flat))


def solve_cbsh(
    grid: Grid,
    starts: np.ndarray,
    goals: np.ndarray,
    stay: bool = True,
    options: CBSHConfig | None = None,
    time_limit: float | None = None,
    low: SpaceTimeAStar | None = None,
) -> CBSResult:
    """Solve one MAPF instance optimally.

    Args:
        starts, goals: ``(M, 2)`` ``(row, col)``.
        stay: classic MAPF (True) or agents vanish on arrival.
        time_limit: seconds (None: none).

    Raises:
        SolverTimeout, NoSolution.
    """
    warm_up()
    rs.warm_up_cover()
    warm_up_pair()
    low = low or SpaceTimeAStar(grid)
    deadline = None if time_limit is None else time.perf_counter() + time_limit
    search = CBSSearch(low, grid.flat(starts), grid.flat(goals), stay, options, deadline=deadline)
    return search.solve()


@register_planner("cbsh", CBSHConfig)
class CBSHPlanner(OneShotPlanner):
    """CBSH-RCT (optimal) run through the lifelong driver; see the module docstring.

    ``last_stats`` holds the :class:`CBSStats` of the latest search.
    """

    cfg: CBSHConfig

    def reset(self, env: Environment) -> None:
        super().reset(env)
        warm_up()
        rs.warm_up_cover()
        warm_up_pair()
        self._low = SpaceTimeAStar(env.grid)
        self.last_stats: CBSStats | None = None

    def solve(
        self, grid: Grid, starts: np.ndarray, goals: np.ndarray, deadline: float, env: Environment
    ) -> Plan:
        stay = env.mode == Mode.classic
        search = CBSSearch(
            self._low, grid.flat(starts), grid.flat(goals), stay, self.cfg, deadline=deadline
        )
        try:
            res = search.solve()
        finally:
            self.last_stats = search.stats
        return paths_to_plan(grid, res.paths)
