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
- **rectangle reasoning**: two agents that both move Manhattan-optimally from their starts to a
  vertex conflict cross a rectangle on the same anti-diagonals at the same times, so every pair
  of their crossing paths collides; barrier constraints on the rectangle's exit sides branch on
  which one gives way.

Soundness. Every branching here keeps every pair of conflict-free paths that the parent allows
in at least one child, so CBS stays optimal:

- target: ``l <= t`` or ``l > t`` always holds, and with ``l <= t`` nobody may stand on the goal
  after ``t``;
- corridor: an agent that reaches its far endpoint before ``t'`` came through the corridor; two
  opposite traversals whose time windows overlap collide, and if ``a2`` traverses first then
  ``a1`` reaches ``e2`` no earlier than ``t2 + k + 1`` (and symmetrically). One agent may start
  inside the corridor; if both do, ``a1`` must start nearer ``e1`` than ``a2`` (else they need
  not cross);
- rectangle: in the frame where both agents move down-right, let ``rank(x) = row + col``. An
  agent at a barrier cell ``u`` at its synchronised time ``t(u)`` has been on the synchronised
  anti-diagonal at every earlier step (a lower bound from reaching ``u`` in time, an upper bound
  from its start being on schedule at t = 0), so it moved down or right at every step. Two such
  agents are on the same anti-diagonal at every time; the difference of their columns starts
  positive and ends non-positive, changing by at most one per step, so they meet in one cell.
  The barrier of the agent that starts up-right is the row ``X``, columns ``<= Y``; the other's
  is the column ``Y``, rows ``<= X``. This restricts the published RM variant (which enters the
  rectangle at any MDD singleton) to agents on schedule from their start, the case the proof
  covers.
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
        a_fwd = int(np.flatnonzero(nbr[c.cell] == c.cell2)[0])
        a_back = int(np.flatnonzero(nbr[c.cell2] == c.cell)[0])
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
    """A rectangle branching: barrier cells ``(cell, t)`` of each agent, and its geometry."""

    barrier1: tuple
    barrier2: tuple
    area: int


def _sign(x: int) -> int:
    return (x > 0) - (x < 0)


def rectangle_branches(
    grid,
    t: int,
    v: int,
    s1: int,
    s2: int,
    p1: np.ndarray,
    p2: np.ndarray,
    exits1: list[int],
    exits2: list[int],
    stay: bool,
) -> list[Rectangle]:
    """Candidate rectangle branchings of a vertex conflict at ``(v, t)`` (see the module proof).

    Args:
        s1, s2: the agents' start cells; both must be ``t`` Manhattan moves from ``v``.
        p1, p2: the current paths (flat cells).
        exits1, exits2: exit times ``>= t`` to try (e.g. MDD singletons of each path).

    Returns:
        The branchings whose barriers block both current paths; the barriers are in the agents'
        order (``barrier1`` for the agent of ``s1``).
    """
    w = grid.width
    vr, vc = divmod(int(v), w)
    r1, c1 = divmod(int(s1), w)
    r2, c2 = divmod(int(s2), w)
    if abs(vr - r1) + abs(vc - c1) != t or abs(vr - r2) + abs(vc - c2) != t:
        return []
    out: list[Rectangle] = []
    for e1 in exits1:
        g1r, g1c = divmod(int(p1[e1]), w)
        if abs(g1r - vr) + abs(g1c - vc) != e1 - t:
            continue
        for e2 in exits2:
            g2r, g2c = divmod(int(p2[e2]), w)
            if abs(g2r - vr) + abs(g2c - vc) != e2 - t:
                continue
            rect = _rectangle(
                grid, t, (vr, vc), (r1, c1), (r2, c2), (g1r, g1c), (g2r, g2c), p1, p2, stay
            )
            if rect is not None:
                out.append(rect)
    return out


def _frame_sign(*deltas: int) -> int | None:
    """The common sign of displacements (None if they disagree; 1 if all are zero)."""
    signs = {_sign(d) for d in deltas} - {0}
    if len(signs) > 1:
        return None
    return signs.pop() if signs else 1


def _rectangle(grid, t, v, s1, s2, g1, g2, p1, p2, stay) -> Rectangle | None:
    sr = _frame_sign(v[0] - s1[0], v[0] - s2[0], g1[0] - v[0], g2[0] - v[0])
    sc = _frame_sign(v[1] - s1[1], v[1] - s2[1], g1[1] - v[1], g2[1] - v[1])
    if sr is None or sc is None:
        return None

    def to_frame(p):
        return (p[0] * sr, p[1] * sc)

    vf, s1f, s2f, g1f, g2f = map(to_frame, (v, s1, s2, g1, g2))
    if s1f == s2f:
        return None
    # The agent that starts up-right (smaller row in the frame) crosses the rectangle vertically.
    first_vertical = s1f[0] < s2f[0]
    sv, sh = (s1f, s2f) if first_vertical else (s2f, s1f)
    x = min(g1f[0], g2f[0])
    y = min(g1f[1], g2f[1])
    if y < sv[1] or x < sh[0]:
        return None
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

    def blocks(path, bar):
        return any(position(path, tt, stay) == cell for cell, tt in bar)

    if not bar1 or not bar2 or not blocks(p1, bar1) or not blocks(p2, bar2):
        return None
    area = (x - max(s1f[0], s2f[0]) + 1) * (y - max(s1f[1], s2f[1]) + 1)
    return Rectangle(bar1, bar2, int(area))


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
    eu = np.fromiter((index[u] for (u, _), _ in ranked), dtype=np.int64, count=len(ranked))
    ev = np.fromiter((index[v] for (_, v), _ in ranked), dtype=np.int64, count=len(ranked))
    ew = np.fromiter((x for _, x in ranked), dtype=np.int64, count=len(ranked))
    w[eu, ev] = ew
    w[ev, eu] = ew
    value, _exact = wvc_component(w, eu, ev, ew, max_nodes)
    return int(value)
