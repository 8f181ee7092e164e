"""Conflicts, constraints and the symmetry reasoning of CBSH-RCT (Li et al., ICAPS 2020).

A *constraint* is a hashable tuple, one of

- ``("v", agent, cell, lo, hi)``: ``agent`` is not at ``cell`` at any time in ``[lo, hi]``
  (``hi = INF``: for ever from ``lo``). Standard vertex constraints, rectangle barriers (one-step
  ranges) and corridor range constraints are all of this kind;
- ``("e", agent, cell, action, t)``: ``agent`` does not leave ``cell`` by ``action`` at ``t``;
- ``("leq", agent, L)``: ``agent`` finishes by ``L`` (and so every other agent keeps off its goal
  from ``L`` on);
- ``("gt", agent, L)``: ``agent`` finishes after ``L``.

A *conflict* between two agents is classified with their MDDs as cardinal (both children cost
more), semi-cardinal (one does) or non-cardinal, and may be replaced by a stronger branching:

- **target reasoning** (stay semantics): an agent passes through another's goal after that one
  finished; branch on the finished agent's length, ``l <= t`` or ``l > t``;
- **corridor reasoning**: two agents meet head on in a corridor of ``k + 1`` cells between
  endpoints ``e1`` and ``e2`` (a two-ended corridor of :mod:`primal2.world.corridors`, so at
  least two cells: a lone two-neighbour cell between junctions is left to standard splitting); one of them has to wait for the other to get through, so one child
  keeps ``a1`` off ``e2`` during ``[0, min(t1' - 1, t2 + k)]`` and the other keeps ``a2`` off
  ``e1`` during ``[0, min(t2' - 1, t1 + k)]``, where ``t_i`` is the earliest arrival at the far
  endpoint and ``t_i'`` the earliest arrival there from outside the corridor;
- **rectangle reasoning** (RM, with MDDs): two agents that both move Manhattan-optimally to a
  vertex conflict from an entry cell, a singleton of each one's MDD (its start at t = 0, or a
  later one where it came round an obstacle first), cross a rectangle on the same
  anti-diagonals at the same times, so every pair of their crossing paths collides; barrier
  constraints on the rectangle's exit sides branch on which one gives way.

Soundness. Every branching here keeps every pair of conflict-free paths that the parent allows
in at least one child, so CBS stays optimal:

- target: ``l <= t`` or ``l > t`` always holds, and with ``l <= t`` nobody may stand on the goal
  after ``t``;
- corridor: an agent that reaches its far endpoint before ``t'`` came through the corridor; two
  opposite traversals whose time windows overlap collide, and if ``a2`` traverses first then
  ``a1`` reaches ``e2`` no earlier than ``t2 + k + 1`` (and symmetrically). One agent may start
  inside the corridor; if both do, ``a1`` must start nearer ``e1`` than ``a2`` (else they need
  not cross);
- rectangle: in the frame where both agents move down-right, let ``rank(x) = row + col``. Agent
  ``i`` enters at cell ``s_i`` at time ``T_i``, ``t - T_i`` Manhattan moves from the conflict
  ``(v, t)``, so ``rank(s_i) - T_i = rank(v) - t =: r0`` for both. A barrier cell ``u`` is kept
  for agent ``i`` only if every path at ``u`` at ``t(u) = rank(u) - r0`` passed ``s_i`` at
  ``T_i``: no other cell within ``T_i`` moves of the start is within ``t(u) - T_i`` moves of
  ``u`` (at ``T_i = 0`` this always holds). Such a path then moves down or right at every step
  from ``s_i`` to ``u``, on the anti-diagonal ``r0 + tau`` at each time ``tau``. Let ``V`` be
  the agent whose entry ``(a, b)`` is no lower and no further left than the other's ``(c, d)``
  (``a <= c``, ``b >= d``; entries that are not so placed are not a rectangle). The barrier of
  ``V`` is the row ``X``, columns ``b..Y``; the other's is the column ``Y``, rows ``c..X``. The
  other agent's staircase runs from ``(c, d)``, the top-left corner of ``[c, X] x [d, Y]``, to
  its right side; ``V``'s enters that box through its top side (at a column ``>= b >= d``) and
  leaves through its bottom side (at a column ``<= Y``), so the two share a cell ``w``, and
  both are there at time ``rank(w) - r0``: they collide. Dropping barrier cells keeps a
  branching sound, so each barrier keeps only the cells that pass the entry test.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from primal2.planners._cover import wvc_component
from primal2.planners.low_level import INF
from primal2.world.corridors import corridors

CARDINAL, SEMI, NON, UNKNOWN = 0, 1, 2, 3
PRIORITY_NAMES = ("cardinal", "semi-cardinal", "non-cardinal", "unknown")

#: Preference among branchings of equal priority (smaller first), as in CBSH2-RTC.
KIND_RANK = {"target": 0, "corridor": 1, "rectangle": 2, "standard": 3}

Constraint = tuple


@dataclass(slots=True)
class Conflict:
    """A conflict between agents ``a1`` and ``a2`` and how a CBS node branches on it.

    Attributes:
        a1, a2: the agents.
        t: the timestep (of the arrival, for an edge conflict).
        cell: the vertex (vertex conflict), or ``a1``'s cell at ``t - 1`` (edge conflict).
        cell2: -1 (vertex conflict), or ``a1``'s cell at ``t`` (edge conflict).
        priority: :data:`CARDINAL`, :data:`SEMI`, :data:`NON` or :data:`UNKNOWN`.
        kind: ``standard``, ``target``, ``corridor`` or ``rectangle``.
        cardinal_pair: the pair provably costs more than ``C1 + C2`` (for the CG heuristic).
        late_entry: a rectangle branching that an agent enters after t = 0.
        child1, child2: the constraints each child adds.
    """

    a1: int
    a2: int
    t: int
    cell: int
    cell2: int = -1
    priority: int = UNKNOWN
    kind: str = "standard"
    cardinal_pair: bool = False
    late_entry: bool = False
    child1: tuple = field(default_factory=tuple)
    child2: tuple = field(default_factory=tuple)

    @property
    def is_vertex(self) -> bool:
        return self.cell2 < 0

    def sort_key(self, prioritize: bool) -> tuple:
        if prioritize:
            return (self.priority, KIND_RANK[self.kind], self.t, self.a1, self.a2)
        return (self.t, self.a1, self.a2)


def standard_branches(c: Conflict, nbr: np.ndarray) -> None:
    """Fill ``c.child1/child2`` with the standard vertex or edge constraints."""
    if c.is_vertex:
        c.child1 = (("v", c.a1, c.cell, c.t, c.t),)
        c.child2 = (("v", c.a2, c.cell, c.t, c.t),)
    else:
        a_fwd = nbr[c.cell].tolist().index(c.cell2)
        a_back = nbr[c.cell2].tolist().index(c.cell)
        c.child1 = (("e", c.a1, c.cell, a_fwd, c.t - 1),)
        c.child2 = (("e", c.a2, c.cell2, a_back, c.t - 1),)


# ------------------------------------------------------------------------------ paths
def position(path: np.ndarray, t: int, stay: bool) -> int:
    """The agent's cell at ``t`` (-1 if it has vanished)."""
    if t < path.size:
        return int(path[t])
    return int(path[-1]) if stay else -1


def visits(path: np.ndarray, cell: int, lo: int, hi: int, stay: bool) -> bool:
    """Whether the path is at ``cell`` at some time in ``[lo, hi]``."""
    lo = max(lo, 0)
    last = path.size - 1
    if lo <= last and (path[lo : min(hi, last) + 1] == cell).any():
        return True
    return stay and hi > last and int(path[-1]) == cell


def violates(
    path: np.ndarray, agent: int, con: Constraint, goals: np.ndarray, stay: bool, nbr
) -> bool:
    """Whether ``agent``'s path breaks constraint ``con``."""
    kind = con[0]
    cost = path.size - 1
    if kind == "v":
        return con[1] == agent and visits(path, con[2], con[3], con[4], stay)
    if kind == "e":
        if con[1] != agent:
            return False
        t = con[4]
        return (
            t + 1 <= cost
            and int(path[t]) == con[2]
            and int(path[t + 1]) == int(nbr[con[2], con[3]])
        )
    if kind == "gt":
        return con[1] == agent and cost <= con[2]
    if kind == "leq":
        if con[1] == agent:
            return cost > con[2]
        return visits(path, int(goals[con[1]]), con[2], INF, stay)
    raise ValueError(f"unknown constraint {con!r}")


def forbidden_mask(
    cons: tuple, agent: int, cost: int, num_cells: int, goal: int, goals: np.ndarray, stay: bool
) -> np.ndarray | None:
    """``(cost + 1, C)`` bool MDD nodes that constraints ``cons`` forbid to ``agent``.

    Returns None when the constraints forbid every path of this cost outright (e.g. the agent's
    goal is banned after it finishes, or its length must exceed ``cost``).
    """
    mask = np.zeros((cost + 1, num_cells), dtype=bool)
    for con in cons:
        kind = con[0]
        if kind == "v" and con[1] == agent:
            cell, lo, hi = con[2], max(con[3], 0), con[4]
        elif kind == "leq" and con[1] != agent:
            cell, lo, hi = int(goals[con[1]]), con[2], INF
        elif kind == "gt" and con[1] == agent:
            if cost <= con[2]:
                return None
            continue
        elif kind == "leq":
            if cost > con[2]:
                return None
            continue
        else:
            continue
        if stay and cell == goal and hi > cost:
            return None
        if lo <= cost:
            mask[lo : min(hi, cost) + 1, cell] = True
    return mask


# ------------------------------------------------------------------------------ target
def target_roles(c: Conflict, paths: list[np.ndarray], goals: np.ndarray) -> tuple[int, int] | None:
    """``(finished, other)`` if ``c`` is a target conflict: a vertex conflict on the goal of an
    agent that had already finished there."""
    if not c.is_vertex:
        return None
    for a, b in ((c.a1, c.a2), (c.a2, c.a1)):
        if c.cell == int(goals[a]) and c.t >= paths[a].size - 1:
            return a, b
    return None


def target_branches(c: Conflict, finished: int, other: int) -> None:
    """Length constraints on the finished agent: ``l > t`` in child 1, ``l <= t`` in child 2."""
    c.a1, c.a2 = finished, other
    c.kind = "target"
    c.child1 = (("gt", finished, c.t),)
    c.child2 = (("leq", finished, c.t),)


# ------------------------------------------------------------------------------ corridor
@dataclass
class CorridorGeometry:
    """The two-ended corridors of a grid in flat cells.

    Attributes:
        corridor: ``(C,)`` int64 corridor id of each cell, -1 outside through-corridors.
        ends: ``(K, 2)`` int64 the end cells A and B.
        inner: ``(K, 2)`` int64 the corridor cell next to A and next to B.
        length: ``(K,)`` int64 cells per corridor (the ends are ``length - 1`` moves apart).
        index: ``(C,)`` int64 position of each corridor cell counted from end A (-1 outside).
        exit_action: ``(K, 2)`` int64 the action that moves from ``inner[k, j]`` to ``ends[k, j]``.
    """

    corridor: np.ndarray
    ends: np.ndarray
    inner: np.ndarray
    length: np.ndarray
    index: np.ndarray
    exit_action: np.ndarray

    @classmethod
    def of(cls, grid) -> CorridorGeometry:
        cor = corridors(grid)
        k = cor.num_corridors
        cid = np.full(grid.num_cells, -1, dtype=np.int64)
        ends = np.full((k, 2), -1, dtype=np.int64)
        inner = np.full((k, 2), -1, dtype=np.int64)
        exit_action = np.full((k, 2), -1, dtype=np.int64)
        nbr = grid.neighbors
        for i in range(k):
            if cor.num_endpoints[i] != 2 or cor.length[i] < 2:
                continue
            cells = grid.flat(cor.corridor_cells(i))
            cid[cells] = i
            ends[i] = (cells[0], cells[-1])
            inner[i] = (cells[1], cells[-2])
            for j in range(2):
                exit_action[i, j] = int(np.flatnonzero(nbr[inner[i, j]] == ends[i, j])[0])
        index = np.where(cid >= 0, cor.index.ravel(), -1).astype(np.int64)
        return cls(cid, ends, inner, cor.length.astype(np.int64), index, exit_action)


def corridor_of(c: Conflict, geom: CorridorGeometry) -> int:
    """The through-corridor holding the conflict's cell(s), or -1."""
    k = int(geom.corridor[c.cell])
    if k < 0:
        return -1
    if not c.is_vertex and int(geom.corridor[c.cell2]) != k:
        return -1
    return k


# ------------------------------------------------------------------------------ rectangle
@dataclass(frozen=True)
class Rectangle:
    """A rectangle branching: barrier cells ``(cell, t)`` of each agent, and its geometry
    (``late``: an agent enters it after t = 0, at an MDD singleton of its path)."""

    barrier1: tuple
    barrier2: tuple
    area: int
    late: bool = False


def rectangle_branches(
    grid,
    t: int,
    v: int,
    p1: np.ndarray,
    p2: np.ndarray,
    entries1: list[int],
    entries2: list[int],
    exits1: list[int],
    exits2: list[int],
    stay: bool,
    early1: dict[int, np.ndarray] | None = None,
    early2: dict[int, np.ndarray] | None = None,
) -> list[Rectangle]:
    """Candidate rectangle branchings of a vertex conflict at ``(v, t)`` (see the module proof).

    Args:
        p1, p2: the current paths (flat cells).
        entries1, entries2: entry times ``T <= t`` to try, each an MDD singleton of the path whose
            cell ``p[T]`` is ``t - T`` Manhattan moves from ``v`` (``T = 0``: the start cell).
        exits1, exits2: exit times ``>= t`` to try (e.g. MDD singletons of each path).
        early1, early2: for each entry time ``T > 0`` of ``entries1`` (``entries2``), a dict
            ``T -> (C,) int64`` of the grid distances (obstacles only) from the nearest of the
            cells other than ``p1[T]`` within ``T`` moves of the agent's start (all
            unreachable where there is none): such entries keep only the barrier cells that no
            path of the agent reaches on time except through its entry.

    Returns:
        The branchings whose barriers block both current paths; the barriers are in the agents'
        order (``barrier1`` for the agent of ``p1``).
    """
    w = grid.width
    vr, vc = divmod(int(v), w)
    out: list[Rectangle] = []
    goals1 = []
    for e1 in exits1:
        g1r, g1c = divmod(int(p1[e1]), w)
        if abs(g1r - vr) + abs(g1c - vc) == e1 - t:
            goals1.append((g1r, g1c))
    goals2 = []
    for e2 in exits2:
        g2r, g2c = divmod(int(p2[e2]), w)
        if abs(g2r - vr) + abs(g2c - vc) == e2 - t:
            goals2.append((g2r, g2c))
    seen: set = set()
    for t1 in entries1:
        s1 = divmod(int(p1[t1]), w)
        if abs(vr - s1[0]) + abs(vc - s1[1]) != t - t1:
            continue
        for t2 in entries2:
            s2 = divmod(int(p2[t2]), w)
            if abs(vr - s2[0]) + abs(vc - s2[1]) != t - t2:
                continue
            entry1 = (s1, t1, early1[t1] if t1 > 0 else _NONE)
            entry2 = (s2, t2, early2[t2] if t2 > 0 else _NONE)
            # _rectangle first asks for one sign per axis of the entries' and exits'
            # displacements; goals that break it with the entries alone are left out here,
            # before any call (it would return None before it records a geometry).
            neg_r, pos_r = vr - s1[0] < 0 or vr - s2[0] < 0, vr - s1[0] > 0 or vr - s2[0] > 0
            neg_c, pos_c = vc - s1[1] < 0 or vc - s2[1] < 0, vc - s1[1] > 0 or vc - s2[1] > 0
            if (neg_r and pos_r) or (neg_c and pos_c):
                continue
            cand1 = [g for g in goals1 if _fits(g, vr, vc, neg_r, pos_r, neg_c, pos_c)]
            cand2 = [g for g in goals2 if _fits(g, vr, vc, neg_r, pos_r, neg_c, pos_c)]
            for g1 in cand1:
                for g2 in cand2:
                    rect = _rectangle(grid, t, (vr, vc), entry1, entry2, g1, g2, p1, p2, stay, seen)
                    if rect is not None:
                        out.append(rect)
    return out


def _fits(g: tuple, vr: int, vc: int, neg_r: bool, pos_r: bool, neg_c: bool, pos_c: bool) -> bool:
    """Whether an exit ``g`` keeps one sign per axis with entries of these signs (``neg_r``:
    some entry displacement ``vr - sr`` is negative, ...), as :func:`_frame_sign` asks."""
    dr, dc = g[0] - vr, g[1] - vc
    return not (
        (neg_r and dr > 0) or (pos_r and dr < 0) or (neg_c and dc > 0) or (pos_c and dc < 0)
    )


_NONE = np.zeros(0, dtype=np.int64)


def _frame_sign(a: int, b: int, c: int, d: int) -> int | None:
    """The common sign of four displacements (None if they disagree; 1 if all are zero)."""
    neg = a < 0 or b < 0 or c < 0 or d < 0
    if neg and (a > 0 or b > 0 or c > 0 or d > 0):
        return None
    return -1 if neg else 1


def _through_entry(bar: tuple, entry: tuple) -> tuple:
    """The barrier cells ``(cell, t)`` that the agent can only reach at ``t`` through its entry.

    ``entry = (s, T, near)``: a path at ``u`` at ``t(u) = T + |s - u|`` was, at time ``T``, on
    a cell at most ``|s - u|`` moves from ``u``, one of the early cells (those other than ``s``
    no further than ``T`` from the start) or ``s``. Where no early cell is that close to ``u``
    (``near[u]``, the grid distance from the nearest of them, is larger), every such path passed
    ``s`` at ``T`` (the proof's schedule). Grid distances (obstacles only) bound the moves from
    below, so the test is conservative.
    """
    _, t_entry, near = entry
    if t_entry == 0:
        return bar  # every path is at its start at t = 0
    return tuple((cell, t) for cell, t in bar if near[cell] > t - t_entry)


def _rectangle(grid, t, v, entry1, entry2, g1, g2, p1, p2, stay, seen: set) -> Rectangle | None:
    """The rectangle of two entries and two exits, or None (also where ``seen``, the geometries
    tried so far, already holds its geometry: exits that give the same corner add nothing)."""
    s1, s2 = entry1[0], entry2[0]
    sr = _frame_sign(v[0] - s1[0], v[0] - s2[0], g1[0] - v[0], g2[0] - v[0])
    sc = _frame_sign(v[1] - s1[1], v[1] - s2[1], g1[1] - v[1], g2[1] - v[1])
    if sr is None or sc is None:
        return None

    # Into the frame where both axes point from the entries to the exits (inline: this runs
    # for every entry and exit pair).
    vf = (v[0] * sr, v[1] * sc)
    s1f = (s1[0] * sr, s1[1] * sc)
    s2f = (s2[0] * sr, s2[1] * sc)
    g1f = (g1[0] * sr, g1[1] * sc)
    g2f = (g2[0] * sr, g2[1] * sc)
    if s1f == s2f:
        return None
    # The agent whose entry is up-right of the other's (no lower, no further left, in the frame)
    # crosses the rectangle vertically; entries that are not so placed need not cross.
    if s1f[0] <= s2f[0] and s1f[1] >= s2f[1]:
        first_vertical = True
    elif s2f[0] <= s1f[0] and s2f[1] >= s1f[1]:
        first_vertical = False
    else:
        return None
    sv, sh = (s1f, s2f) if first_vertical else (s2f, s1f)
    x = min(g1f[0], g2f[0])
    y = min(g1f[1], g2f[1])
    if y < sv[1] or x < sh[0]:
        return None
    geometry = (entry1[1], entry2[1], sr, sc, x, y)
    if geometry in seen:
        return None
    seen.add(geometry)
    rank_v = vf[0] + vf[1]
    h, w = grid.shape
    free = grid.free

    def barrier(cells_frame):
        out = []
        for fr, fc in cells_frame:
            r, c = fr * sr, fc * sc
            if 0 <= r < h and 0 <= c < w and free[r, c]:
                out.append((r * w + c, t + fr + fc - rank_v))
        return tuple(out)

    bar_v = barrier([(x, c) for c in range(sv[1], y + 1)])
    bar_h = barrier([(r, y) for r in range(sh[0], x + 1)])
    bar1, bar2 = (bar_v, bar_h) if first_vertical else (bar_h, bar_v)
    bar1 = _through_entry(bar1, entry1)
    bar2 = _through_entry(bar2, entry2)

    def blocks(path, bar):
        return any(position(path, tt, stay) == cell for cell, tt in bar)

    if not bar1 or not bar2 or not blocks(p1, bar1) or not blocks(p2, bar2):
        return None
    area = (x - max(s1f[0], s2f[0]) + 1) * (y - max(s1f[1], s2f[1]) + 1)
    return Rectangle(bar1, bar2, int(area), entry1[1] > 0 or entry2[1] > 0)


# ------------------------------------------------------------------------------ vertex covers
def _components(nodes: list[int], adj: dict[int, set[int]]) -> list[list[int]]:
    seen: set[int] = set()
    comps = []
    for n in nodes:
        if n in seen:
            continue
        stack, comp = [n], []
        seen.add(n)
        while stack:
            u = stack.pop()
            comp.append(u)
            for v in adj[u]:
                if v not in seen:
                    seen.add(v)
                    stack.append(v)
        comps.append(comp)
    return comps


def min_weighted_vertex_cover(edges: dict[tuple[int, int], int], max_nodes: int = 20_000) -> int:
    """The minimum of ``sum x_v`` over integers ``x_v >= 0`` with ``x_u + x_v >= w_uv``.

    With all weights 1 this is the minimum vertex cover (the CG/DG heuristics); with weights it is
    the WDG heuristic. Exact by branch and bound on each connected component; a component whose
    search exceeds ``max_nodes`` contributes its matching bound instead (still admissible).
    """
    edges = {k: w for k, w in edges.items() if w > 0}
    if not edges:
        return 0
    key = frozenset(edges.items())
    cached = _COVER_CACHE.get(key)
    if cached is None:
        cached = _min_cover(edges, max_nodes)
        if len(_COVER_CACHE) > 100_000:
            _COVER_CACHE.clear()
        _COVER_CACHE[key] = cached
    return cached


_COVER_CACHE: dict[frozenset, int] = {}


def warm_up_cover() -> None:
    """Load (or compile) the vertex-cover kernel once, so that no planning call pays for it."""
    triangle = {(0, 1): 1, (1, 2): 1, (0, 2): 1}
    _wvc_component([0, 1, 2], {0: {1, 2}, 1: {0, 2}, 2: {0, 1}}, triangle, 10)


def _min_cover(edges: dict[tuple[int, int], int], max_nodes: int) -> int:
    adj: dict[int, set[int]] = {}
    for u, v in edges:
        adj.setdefault(u, set()).add(v)
        adj.setdefault(v, set()).add(u)
    total = 0
    for comp in _components(list(adj), adj):
        members = set(comp)
        sub = {(u, v): w for (u, v), w in edges.items() if u in members}
        total += _wvc_component(comp, adj, sub, max_nodes)
    return total


def _wvc_component(comp, adj, edges, max_nodes) -> int:
    if len(edges) == 1:
        return next(iter(edges.values()))
    # Branch on the best-connected vertices first.
    order = sorted(comp, key=lambda n: -len(adj[n]))
    index = {n: i for i, n in enumerate(order)}
    n = len(order)
    w = np.zeros((n, n), dtype=np.int64)
    # Heaviest first, ties in the edges' order (a stable sort): the matching bound's order.
    ranked = sorted(edges.items(), key=lambda kv: -kv[1])
    # The search is a function of the branching order and the ranked edges alone, and a child
    # node's graph repeats its parent's components but the few it touched.
    key = (tuple(order), tuple(ranked), max_nodes)
    cached = _COMPONENT_CACHE.get(key)
    if cached is not None:
        return cached
    eu = np.fromiter((index[u] for (u, _), _ in ranked), dtype=np.int64, count=len(ranked))
    ev = np.fromiter((index[v] for (_, v), _ in ranked), dtype=np.int64, count=len(ranked))
    ew = np.fromiter((x for _, x in ranked), dtype=np.int64, count=len(ranked))
    w[eu, ev] = ew
    w[ev, eu] = ew
    value, _exact = wvc_component(w, eu, ev, ew, max_nodes)
    if len(_COMPONENT_CACHE) > 100_000:
        _COMPONENT_CACHE.clear()
    _COMPONENT_CACHE[key] = int(value)
    return int(value)


_COMPONENT_CACHE: dict[tuple, int] = {}
