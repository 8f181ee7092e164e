"""Compiled kernels of ODrM*: recursive M* with operator decomposition (Wagner & Choset 2015).

The search runs in numba. Its whole state is one tuple of flat arrays (see :func:`make_state`), so
that every node costs a few array rows and no Python object:

- an agent's *vertex* is an ``int32``: a flat cell ``c`` (``0 <= c < H*W``) for an agent still on
  its way, ``H*W + goal`` for an agent that has *finished* on its goal, and ``2*H*W`` for an agent
  that has left the world. Two cost models:

  - ``classic`` (standard MAPF, agents stay): on its goal an agent may finish (cost 0; it then
    rests there for ever) or carry on; every other step, a move or a wait anywhere, costs 1. The
    cost of a joint path is then the true sum of costs: a wait on the goal is free only if the
    agent never leaves again;
  - ``vanish`` (the paper's one-shot variant, and the part of a lifelong plan executed before the
    first arrival triggers a replan): stepping onto the goal finishes the agent (cost 1), which
    holds its goal cell for that timestep only and then leaves the world (cost 0), so it blocks no
    one afterwards and several agents may share a goal;
- a *node* is a joint vertex of one (sub-)planner: its ``k`` vertices (standard node) or, under
  operator decomposition, the vertices of an unfinished joint step: the first ``r`` agents already
  moved, the others not yet, plus the cells the ``r`` movers came from (intermediate node);
- a *collision set* is a set of disjoint groups of agents, each group an interned sorted set of
  global agent ids, the set itself interned too (id 0 is the empty set); merges are cached;
- every group of two or more agents has its own sub-planner (a planner id) with its own nodes,
  found in the shared node hash table; sub-planner searches cache their solutions as forward
  pointers, so a later query from any node of a solved path is answered at once.

Only :func:`find_path` is recursive (a sub-planner's search runs inside the expansion of a node of
its parent); the helpers it calls never call it back, which keeps numba's disk cache usable.

Statuses: :data:`OK`, :data:`NO_SOLUTION`, :data:`TIMEOUT`, :data:`OVERFLOW` (a capacity ran out;
the caller grows the state and runs again).
"""

from __future__ import annotations

import heapq
import time

import numba
import numpy as np
from numba import types
from numba.typed import Dict

OK = 0
NO_SOLUTION = 1
TIMEOUT = 2
OVERFLOW = 3

#: g-value of a node not reached in the current search.
INF = 1 << 30

# ------------------------------------------------------------------ state tuple slots
NBR = 0  # (HW, 5) int32: the cell each action leads to, -1 if blocked (column 0 = stay)
DIST = 1  # (M, HW) int32: each agent's BFS distance to its goal, INF if unreachable
GOAL = 2  # (M,) int32: goal cells
PF = 3  # (2,) float64: inflation, deadline (time.perf_counter seconds)
PI = 4  # (5,) int64: recursive, operator decomposition, collision-set memory, M, vanish
N32 = 5  # (NC, 8) int32 node fields, see F_*
N64 = 6  # (NC, 5) int64 node fields, see L_*
NHASH = 7  # (NC,) uint64 node key hashes
CPOOL = 8  # (CC,) int32 node keys (vertices, then the movers' origins)
HTAB = 9  # (HC,) int64 hash buckets of the node table, -1 empty
EDGE = 10  # (EC, 2) int64 back-propagation lists: (predecessor node, next edge)
CNT = 11  # (16,) int64 counters, see K_*
P32 = 12  # (PC, 4) int32 planner fields, see Q_*
P64 = 13  # (PC,) int64 goal node of each planner, -1 until made
SPOOL = 14  # (SP,) int32 sorted agent ids of the interned groups
S64 = 15  # (SC, 4) int64 group fields: pool offset, size, planner (-1 none), next in hash chain
GPOOL = 16  # (GP,) int32 sorted group ids of the interned collision sets
G64 = 17  # (GC, 3) int64 collision-set fields: pool offset, number of groups, next in chain
S_INDEX = 18  # Dict hash -> first group id with that hash
G_INDEX = 19  # Dict hash -> first collision-set id with that hash
MERGE = 20  # Dict (c1, c2) -> merged collision set
EFFECT = 21  # Dict (col, prev) -> effective collision set
PAIR = 22  # Dict (a, b) -> collision set {{a, b}}
UF = 23  # (M,) int32 scratch union-find parents, -1 when unused
MARK = 24  # (M,) int32 scratch marks, -1 when unused
OCC = 25  # (HW, 4) int64 scratch occupancy: (stamp, agent) after and before a joint move

# node int32 fields
F_PLANNER = 0
F_R = 1  # agents already moved in this joint step (0: standard node)
F_G = 2  # cost from the search's start
F_H = 3  # heuristic (sum of the agents' distances), raised to the exact cost on solved paths
F_COL = 4  # collision set
F_PREV = 5  # collision set that the predecessor used when it reached this node (memory)
F_UPD = 6  # search counter of the planner when the node was last reset
F_FLAGS = 7
# node int64 fields
L_OFF = 0  # key offset in CPOOL
L_BACK = 1  # back pointer (itself at the start)
L_FWD = 2  # forward pointer along a solved path (itself at the goal), -1 none
L_BP = 3  # head of the back-propagation list, -1 empty
L_HNEXT = 4  # next node in the hash bucket
# flags
OPEN = 1
CLOSED = 2
DEAD = 4  # a sub-planner search from this node proved it has no solution
# planner fields
Q_GROUP = 0
Q_K = 1
Q_FULL = 2  # the collision set {all agents of the planner}
Q_UPD = 3
# counters
K_NODES = 0
K_CPOOL = 1
K_EDGES = 2
K_GROUPS = 3
K_SPOOL = 4
K_COLSETS = 5
K_GPOOL = 6
K_PLANNERS = 7
K_SEQ = 8
K_POPS = 9
K_STATUS = 10
K_STAMP = 11
K_EXPANDED = 12
K_SEARCHES = 13

_HASH_MUL = np.uint64(0x100000001B3)
_HASH_SEED = np.uint64(0xCBF29CE484222325)


def make_state(
    nbr: np.ndarray,
    dist: np.ndarray,
    goal: np.ndarray,
    inflation: float,
    deadline: float,
    recursive: bool,
    operator_decomposition: bool,
    col_set_memory: bool,
    vanish: bool,
    node_capacity: int,
) -> tuple:
    """A fresh search state.

    Args:
        nbr: ``(H*W, 5)`` int32 ``Grid.neighbors``.
        dist: ``(M, H*W)`` int32 distances of each agent to its goal (:data:`INF` unreachable).
        goal: ``(M,)`` int32 goal cells.
        inflation: the heuristic's weight ε >= 1 in the open-list key ``g + ε·h``.
        deadline: ``time.perf_counter()`` value past which the search gives up.
        recursive, operator_decomposition, col_set_memory: the variant.
        vanish: the cost model (see the module docstring), else ``classic``.
        node_capacity: nodes before :data:`OVERFLOW`.
    """
    m = int(goal.shape[0])
    hw = int(nbr.shape[0])
    nc = int(node_capacity)
    hc = 1 << max(4, int(2 * nc - 1).bit_length())
    gc = max(1024, 8 * m)
    return (
        np.ascontiguousarray(nbr, dtype=np.int32),
        np.ascontiguousarray(dist, dtype=np.int32),
        np.ascontiguousarray(goal, dtype=np.int32),
        np.array([inflation, deadline], dtype=np.float64),
        np.array([recursive, operator_decomposition, col_set_memory, m, vanish], dtype=np.int64),
        np.empty((nc, 8), dtype=np.int32),
        np.empty((nc, 5), dtype=np.int64),
        np.empty(nc, dtype=np.uint64),
        np.empty(nc * (m + 4) + 2 * m, dtype=np.int32),
        np.full(hc, -1, dtype=np.int64),
        np.empty((2 * nc, 2), dtype=np.int64),
        np.zeros(16, dtype=np.int64),
        np.empty((gc, 4), dtype=np.int32),
        np.full(gc, -1, dtype=np.int64),
        np.empty(gc * max(m, 2), dtype=np.int32),
        np.empty((gc, 4), dtype=np.int64),
        np.empty(4 * gc * max(m // 2, 1), dtype=np.int32),
        np.empty((4 * gc, 3), dtype=np.int64),
        Dict.empty(types.uint64, types.int64),
        Dict.empty(types.uint64, types.int64),
        Dict.empty(types.int64, types.int64),
        Dict.empty(types.int64, types.int64),
        Dict.empty(types.int64, types.int64),
        np.full(m, -1, dtype=np.int32),
        np.full(m, -1, dtype=np.int32),
        np.zeros((hw, 4), dtype=np.int64),
    )


@numba.njit(cache=True)
def _now() -> float:
    with numba.objmode(t="float64"):
        t = time.perf_counter()
    return t


# ------------------------------------------------------------------ per-agent graph
@numba.njit(cache=True, inline="always")
def _cell(v, hw):
    """The cell an agent at vertex ``v`` occupies, -1 once it has left the world."""
    if v < hw:
        return v
    if v < 2 * hw:
        return v - hw
    return -1


@numba.njit(cache=True, inline="always")
def _cost(u, v, hw, vanish):
    """Cost of one agent's step ``u -> v``: 1 while it is on its way, 0 once finished."""
    if vanish:
        return 1 if u < hw else 0
    return 0 if v >= hw else 1


@numba.njit(cache=True, inline="always")
def _hval(dist, i, v, hw):
    return 0 if v >= hw else dist[i, v]


@numba.njit(cache=True)
def _policy(nbr, dist, goal, i, v, vanish):
    """Agent ``i``'s individually optimal step from vertex ``v``: down its distance field (first
    action in the order up, down, left, right among the ties), then it finishes."""
    hw = nbr.shape[0]
    if v >= hw:
        return 2 * hw if vanish else v
    if v == goal[i]:
        return hw + v
    d = dist[i, v]
    for a in range(1, 5):
        m = nbr[v, a]
        if m >= 0 and dist[i, m] == d - 1:
            if vanish and m == goal[i]:
                return hw + m
            return m
    return v


@numba.njit(cache=True)
def _options(nbr, goal, i, u, out, vanish):
    """Every vertex agent ``i`` can reach from ``u`` in one step; returns how many (<= 6)."""
    hw = nbr.shape[0]
    if u >= hw:
        out[0] = 2 * hw if vanish else u
        return 1
    n = 0
    if u == goal[i]:
        out[0] = hw + u
        n = 1
    for a in range(5):
        m = nbr[u, a]
        if m >= 0:
            out[n] = hw + m if vanish and m == goal[i] else m
            n += 1
    return n


@numba.njit(cache=True, inline="always")
def _collide(ua, va, ub, vb, hw):
    """Vertex or swap conflict between the moves ``ua -> va`` and ``ub -> vb``."""
    pa = _cell(va, hw)
    pb = _cell(vb, hw)
    if pa < 0 or pb < 0:
        return False
    if pa == pb:
        return True
    return pa == _cell(ub, hw) and pb == _cell(ua, hw)


# ------------------------------------------------------------------ interning
@numba.njit(cache=True)
def _hash_ints(seed, arr, n):
    h = _HASH_SEED ^ np.uint64(seed)
    for t in range(n):
        h = (h ^ np.uint64(arr[t])) * _HASH_MUL
    h ^= h >> np.uint64(29)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(32)
    return h


@numba.njit(cache=True)
def _intern_group(T, agents, n):
    """The id of the group of ``n`` sorted agents ``agents[:n]`` (made on first sight)."""
    spool, s64, index, cnt = T[SPOOL], T[S64], T[S_INDEX], T[CNT]
    h = _hash_ints(n, agents, n)
    first = index[h] if h in index else -1
    s = first
    while s >= 0:
        if s64[s, 1] == n:
            off = s64[s, 0]
            same = True
            for t in range(n):
                if spool[off + t] != agents[t]:
                    same = False
                    break
            if same:
                return s
        s = s64[s, 3]
    s = cnt[K_GROUPS]
    off = cnt[K_SPOOL]
    if s >= s64.shape[0] or off + n > spool.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        return 0
    cnt[K_GROUPS] = s + 1
    cnt[K_SPOOL] = off + n
    for t in range(n):
        spool[off + t] = agents[t]
    s64[s, 0] = off
    s64[s, 1] = n
    s64[s, 2] = -1
    s64[s, 3] = first
    index[h] = s
    return s


@numba.njit(cache=True)
def _intern_colset(T, groups, n):
    """The id of the collision set of ``n`` sorted group ids ``groups[:n]``."""
    gpool, g64, index, cnt = T[GPOOL], T[G64], T[G_INDEX], T[CNT]
    h = _hash_ints(n + 7, groups, n)
    first = index[h] if h in index else -1
    c = first
    while c >= 0:
        if g64[c, 1] == n:
            off = g64[c, 0]
            same = True
            for t in range(n):
                if gpool[off + t] != groups[t]:
                    same = False
                    break
            if same:
                return c
        c = g64[c, 2]
    c = cnt[K_COLSETS]
    off = cnt[K_GPOOL]
    if c >= g64.shape[0] or off + n > gpool.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        return 0
    cnt[K_COLSETS] = c + 1
    cnt[K_GPOOL] = off + n
    for t in range(n):
        gpool[off + t] = groups[t]
    g64[c, 0] = off
    g64[c, 1] = n
    g64[c, 2] = first
    index[h] = c
    return c


@numba.njit(cache=True)
def _find(uf, a):
    while uf[a] != a:
        uf[a] = uf[uf[a]]
        a = uf[a]
    return a


@numba.njit(cache=True)
def _build_colset(T, touched, nt):
    """Intern the collision set whose groups are the union-find classes of ``touched[:nt]``
    (sorted), then clear the scratch arrays."""
    uf, mark = T[UF], T[MARK]
    roots = np.empty(nt, dtype=np.int64)
    ngroups = 0
    for t in range(nt):
        rt = _find(uf, touched[t])
        roots[t] = rt
        if mark[rt] < 0:
            mark[rt] = ngroups
            ngroups += 1
    counts = np.zeros(ngroups + 1, dtype=np.int64)
    for t in range(nt):
        counts[mark[roots[t]] + 1] += 1
    for gi in range(ngroups):
        counts[gi + 1] += counts[gi]
    members = np.empty(nt, dtype=np.int32)
    fill = counts[:ngroups].copy()
    for t in range(nt):
        gi = mark[roots[t]]
        members[fill[gi]] = touched[t]
        fill[gi] += 1
    ids = np.empty(ngroups, dtype=np.int32)
    for gi in range(ngroups):
        ids[gi] = _intern_group(T, members[counts[gi] :], counts[gi + 1] - counts[gi])
    for t in range(nt):
        mark[roots[t]] = -1
        uf[touched[t]] = -1
    ids.sort()
    return _intern_colset(T, ids, ngroups)


@numba.njit(cache=True)
def _merge(T, c1, c2):
    """The collision set holding both ``c1`` and ``c2``: groups that overlap are united (rM*), or
    everything becomes one group (plain M*)."""
    if c1 == c2 or c2 == 0:
        return c1
    if c1 == 0:
        return c2
    a = min(c1, c2)
    b = max(c1, c2)
    key = (a << 32) | b
    cache = T[MERGE]
    got = cache[key] if key in cache else -1
    if got >= 0:
        return got
    spool, s64, gpool, g64, uf = T[SPOOL], T[S64], T[GPOOL], T[G64], T[UF]
    recursive = T[PI][0]
    touched = np.empty(uf.shape[0], dtype=np.int64)
    nt = 0
    anchor = -1
    for c in (c1, c2):
        goff = g64[c, 0]
        for gi in range(g64[c, 1]):
            s = gpool[goff + gi]
            off = s64[s, 0]
            first = spool[off]
            for t in range(s64[s, 1]):
                ag = spool[off + t]
                if uf[ag] < 0:
                    uf[ag] = ag
                    touched[nt] = ag
                    nt += 1
                ra = _find(uf, ag)
                rf = _find(uf, first)
                if ra != rf:
                    uf[ra] = rf
            if not recursive:
                if anchor < 0:
                    anchor = first
                ra = _find(uf, anchor)
                rf = _find(uf, first)
                if ra != rf:
                    uf[rf] = ra
    out = _build_colset(T, np.sort(touched[:nt]), nt)
    cache[key] = out
    return out


@numba.njit(cache=True)
def _pair(T, a, b):
    """The collision set {{a, b}} of two colliding agents (global ids)."""
    if a > b:
        a, b = b, a
    key = (np.int64(a) << 32) | np.int64(b)
    cache = T[PAIR]
    got = cache[key] if key in cache else -1
    if got >= 0:
        return got
    buf = np.empty(2, dtype=np.int32)
    buf[0] = a
    buf[1] = b
    s = _intern_group(T, buf, 2)
    ids = np.empty(1, dtype=np.int32)
    ids[0] = s
    out = _intern_colset(T, ids, 1)
    cache[key] = out
    return out


@numba.njit(cache=True)
def _effective(T, col, prev):
    """The collision set to expand with, given the node's own ``col`` and the ``prev`` set its
    predecessor used to reach it (collision-set memory): a group of ``prev`` stays coupled (and
    keeps following its sub-planner's cached path) unless a group of ``col`` straddles it."""
    if prev == 0 or prev == col:
        return col
    key = (np.int64(col) << 32) | np.int64(prev)
    cache = T[EFFECT]
    got = cache[key] if key in cache else -1
    if got >= 0:
        return got
    spool, s64, gpool, g64, mark = T[SPOOL], T[S64], T[GPOOL], T[G64], T[MARK]
    npg = g64[prev, 1]
    poff = g64[prev, 0]
    ncg = g64[col, 1]
    coff = g64[col, 0]
    for pi in range(npg):
        s = gpool[poff + pi]
        for t in range(s64[s, 1]):
            mark[spool[s64[s, 0] + t]] = pi
    valid = np.ones(npg, dtype=np.bool_)
    inside = np.full(ncg, -1, dtype=np.int64)  # the prev group holding each col group
    for ci in range(ncg):
        s = gpool[coff + ci]
        off = s64[s, 0]
        n = s64[s, 1]
        m0 = mark[spool[off]]
        whole = m0 >= 0
        for t in range(n):
            mt = mark[spool[off + t]]
            if mt != m0:
                whole = False
        if whole:
            inside[ci] = m0
        else:
            for t in range(n):
                mt = mark[spool[off + t]]
                if mt >= 0:
                    valid[mt] = False
    ids = np.empty(npg + ncg, dtype=np.int32)
    n_ids = 0
    for pi in range(npg):
        if valid[pi]:
            ids[n_ids] = gpool[poff + pi]
            n_ids += 1
    for ci in range(ncg):
        if inside[ci] < 0 or not valid[inside[ci]]:
            ids[n_ids] = gpool[coff + ci]
            n_ids += 1
    for pi in range(npg):
        s = gpool[poff + pi]
        for t in range(s64[s, 1]):
            mark[spool[s64[s, 0] + t]] = -1
    out_ids = np.sort(ids[:n_ids])
    out = _intern_colset(T, out_ids, n_ids)
    cache[key] = out
    return out


@numba.njit(cache=True)
def _planner_of(T, s):
    """The planner of group ``s`` (made on first use)."""
    s64, p32, p64, cnt = T[S64], T[P32], T[P64], T[CNT]
    p = s64[s, 2]
    if p >= 0:
        return p
    p = cnt[K_PLANNERS]
    if p >= p32.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        return -1
    cnt[K_PLANNERS] = p + 1
    ids = np.empty(1, dtype=np.int32)
    ids[0] = s
    p32[p, Q_GROUP] = s
    p32[p, Q_K] = s64[s, 1]
    p32[p, Q_FULL] = _intern_colset(T, ids, 1)
    p32[p, Q_UPD] = 0
    p64[p] = -1
    s64[s, 2] = p
    return p


@numba.njit(cache=True)
def _agents(T, p):
    s = T[P32][p, Q_GROUP]
    off = T[S64][s, 0]
    return T[SPOOL][off : off + T[S64][s, 1]]


# ------------------------------------------------------------------ nodes
@numba.njit(cache=True)
def _reset(n32, n64, x, upd):
    n32[x, F_G] = INF
    n32[x, F_PREV] = 0
    n32[x, F_UPD] = upd
    n32[x, F_FLAGS] &= DEAD
    n64[x, L_BACK] = -1
    n64[x, L_BP] = -1


@numba.njit(cache=True)
def _get_node(T, p, r, key, n):
    """The node of planner ``p`` with OD index ``r`` and key ``key[:n]`` (``n = k + r``), reset
    for the planner's current search; made on first sight. -1 on overflow."""
    n32, n64, nhash, cpool, htab, cnt = T[N32], T[N64], T[NHASH], T[CPOOL], T[HTAB], T[CNT]
    upd = T[P32][p, Q_UPD]
    h = _hash_ints(p * 64 + r, key, n)
    slot = np.int64(h & np.uint64(htab.shape[0] - 1))
    x = htab[slot]
    while x >= 0:
        if nhash[x] == h and n32[x, F_PLANNER] == p and n32[x, F_R] == r:
            off = n64[x, L_OFF]
            same = True
            for t in range(n):
                if cpool[off + t] != key[t]:
                    same = False
                    break
            if same:
                if n32[x, F_UPD] != upd:
                    _reset(n32, n64, x, upd)
                return x
        x = n64[x, L_HNEXT]
    x = cnt[K_NODES]
    off = cnt[K_CPOOL]
    if x >= n32.shape[0] or off + n > cpool.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        return -1
    cnt[K_NODES] = x + 1
    cnt[K_CPOOL] = off + n
    for t in range(n):
        cpool[off + t] = key[t]
    ag = _agents(T, p)
    dist = T[DIST]
    hw = T[NBR].shape[0]
    hsum = 0
    for j in range(ag.shape[0]):
        hsum += _hval(dist, ag[j], key[j], hw)
    n32[x, F_PLANNER] = p
    n32[x, F_R] = r
    n32[x, F_H] = hsum
    n32[x, F_COL] = 0
    n32[x, F_FLAGS] = 0
    n64[x, L_OFF] = off
    n64[x, L_FWD] = -1
    n64[x, L_HNEXT] = htab[slot]
    nhash[x] = h
    htab[slot] = x
    _reset(n32, n64, x, upd)
    return x


@numba.njit(cache=True)
def _goal_node(T, p):
    p64 = T[P64]
    if p64[p] >= 0:
        x = p64[p]
        n32 = T[N32]
        if n32[x, F_UPD] != T[P32][p, Q_UPD]:
            _reset(n32, T[N64], x, T[P32][p, Q_UPD])
        return x
    ag = _agents(T, p)
    hw = T[NBR].shape[0]
    goal = T[GOAL]
    vanish = T[PI][4]
    key = np.empty(ag.shape[0], dtype=np.int32)
    for j in range(ag.shape[0]):
        key[j] = 2 * hw if vanish else hw + goal[ag[j]]
    x = _get_node(T, p, 0, key, ag.shape[0])
    if x >= 0:
        T[N64][x, L_FWD] = x
        p64[p] = x
    return x


@numba.njit(cache=True)
def _add_bp(T, child, parent):
    """Record ``parent`` as a way into ``child`` (once), for back-propagation."""
    n64, edge, cnt = T[N64], T[EDGE], T[CNT]
    e = n64[child, L_BP]
    while e >= 0:
        if edge[e, 0] == parent:
            return
        e = edge[e, 1]
    e = cnt[K_EDGES]
    if e >= edge.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        return
    cnt[K_EDGES] = e + 1
    edge[e, 0] = parent
    edge[e, 1] = n64[child, L_BP]
    n64[child, L_BP] = e


@numba.njit(cache=True)
def _push(T, heap, x):
    n32, cnt = T[N32], T[CNT]
    g = n32[x, F_G]
    h = n32[x, F_H]
    seq = cnt[K_SEQ]
    cnt[K_SEQ] = seq + 1
    heapq.heappush(heap, (g + T[PF][0] * h, np.int64(h), -seq, np.int64(x)))


@numba.njit(cache=True)
def _back_prop(T, x, col, heap):
    """Add ``col`` to node ``x``'s collision set and, where that changes a set, to the sets of
    all its predecessors (transitively), reopening every node whose set grew."""
    if col == 0:
        return
    n32, n64, edge = T[N32], T[N64], T[EDGE]
    stack = [(np.int64(x), np.int64(col))]
    while len(stack) > 0:
        y, c = stack.pop()
        old = np.int64(n32[y, F_COL])
        new = _merge(T, old, c)
        if new == old:
            continue
        n32[y, F_COL] = new
        if not n32[y, F_FLAGS] & OPEN:
            n32[y, F_FLAGS] |= OPEN
            _push(T, heap, y)
        e = n64[y, L_BP]
        while e >= 0:
            stack.append((edge[e, 0], new))
            e = edge[e, 1]


@numba.njit(cache=True)
def _relax(T, x, child, cost, inherit, heap):
    """Offer ``child`` the path through ``x`` at ``cost``; returns the child's collision set."""
    n32, n64 = T[N32], T[N64]
    _add_bp(T, child, x)
    ccol = np.int64(n32[child, F_COL])
    if n32[child, F_FLAGS] & CLOSED or cost >= n32[child, F_G]:
        return ccol
    n32[child, F_G] = cost
    n64[child, L_BACK] = x
    if inherit:
        n32[child, F_COL] = _merge(T, ccol, np.int64(n32[x, F_COL]))
    n32[child, F_FLAGS] |= OPEN
    _push(T, heap, child)
    return ccol


@numba.njit(cache=True)
def _branching(T, p, x):
    """``(k,)`` bool: the agents of planner ``p`` that branch at node ``x`` (every agent at the
    base of the recursion, the agents of the collision set in plain M*)."""
    k = T[P32][p, Q_K]
    out = np.zeros(k, dtype=np.bool_)
    if T[PI][0]:
        out[:] = True
        return out
    # Plain M* has a single planner over agents 0..M-1, so local index = global id.
    col = T[N32][x, F_COL]
    g64, gpool, s64, spool = T[G64], T[GPOOL], T[S64], T[SPOOL]
    for gi in range(g64[col, 1]):
        s = gpool[g64[col, 0] + gi]
        for t in range(s64[s, 1]):
            out[spool[s64[s, 0] + t]] = True
    return out


@numba.njit(cache=True)
def _expand_od(T, p, x, heap):
    """Operator decomposition: the next agent of the joint step takes each of its moves (or its
    policy step if it does not branch); the agents after it that do not branch follow their
    policies in the same node. Returns the collision set met."""
    nbr, dist, goal, n32, n64, cpool = T[NBR], T[DIST], T[GOAL], T[N32], T[N64], T[CPOOL]
    hw = nbr.shape[0]
    vanish = T[PI][4]
    ag = _agents(T, p)
    k = ag.shape[0]
    r = n32[x, F_R]
    off = n64[x, L_OFF]
    branch = _branching(T, p, x)
    key = np.empty(2 * k, dtype=np.int32)
    for t in range(k + r):
        key[t] = cpool[off + t]
    g0 = n32[x, F_G]
    col_acc = np.int64(0)
    opts = np.empty(6, dtype=np.int32)
    u = key[r]
    if branch[r]:
        nopt = _options(nbr, goal, ag[r], u, opts, vanish)
    else:
        opts[0] = _policy(nbr, dist, goal, ag[r], u, vanish)
        nopt = 1
    for oi in range(nopt):
        v = opts[oi]
        hit = False
        for a in range(r):
            if _collide(key[k + a], key[a], u, v, hw):
                col_acc = _merge(T, col_acc, _pair(T, ag[a], ag[r]))
                hit = True
        if hit:
            continue
        key[r] = v
        key[k + r] = u
        cost = g0 + _cost(u, v, hw, vanish)
        j = r + 1
        ok = True
        while j < k and not branch[j]:
            uu = key[j]
            vv = _policy(nbr, dist, goal, ag[j], uu, vanish)
            for a in range(j):
                if _collide(key[k + a], key[a], uu, vv, hw):
                    col_acc = _merge(T, col_acc, _pair(T, ag[a], ag[j]))
                    ok = False
            if not ok:
                break
            key[j] = vv
            key[k + j] = uu
            cost += _cost(uu, vv, hw, vanish)
            j += 1
        if ok:
            if j == k:
                child = _get_node(T, p, 0, key, k)
            else:
                child = _get_node(T, p, j, key, k + j)
            if child < 0:
                return col_acc
            col_acc = _merge(T, col_acc, _relax(T, x, child, cost, j < k, heap))
        # Restore the not-yet-moved part of the key for the next option.
        for t in range(r, min(j + 1, k)):
            key[t] = cpool[off + t]
    return col_acc


@numba.njit(cache=True)
def _expand_joint(T, p, x, heap):
    """Plain joint expansion (no operator decomposition): every combination of the branching
    agents' moves, the others on their policies, enumerated depth first with incremental
    conflict checks. Returns the collision set met."""
    nbr, dist, goal, n32, n64, cpool = T[NBR], T[DIST], T[GOAL], T[N32], T[N64], T[CPOOL]
    hw = nbr.shape[0]
    vanish = T[PI][4]
    ag = _agents(T, p)
    k = ag.shape[0]
    off = n64[x, L_OFF]
    branch = _branching(T, p, x)
    cur = cpool[off : off + k]
    opts = np.empty((k, 6), dtype=np.int32)
    nopt = np.empty(k, dtype=np.int64)
    for j in range(k):
        if branch[j]:
            nopt[j] = _options(nbr, goal, ag[j], cur[j], opts[j], vanish)
        else:
            opts[j, 0] = _policy(nbr, dist, goal, ag[j], cur[j], vanish)
            nopt[j] = 1
    key = np.empty(k, dtype=np.int32)
    choice = np.full(k, -1, dtype=np.int64)
    g0 = n32[x, F_G]
    col_acc = np.int64(0)
    j = 0
    while j >= 0:
        choice[j] += 1
        if choice[j] >= nopt[j]:
            choice[j] = -1
            j -= 1
            continue
        v = opts[j, choice[j]]
        hit = False
        for a in range(j):
            if _collide(cur[a], key[a], cur[j], v, hw):
                col_acc = _merge(T, col_acc, _pair(T, ag[a], ag[j]))
                hit = True
        if hit:
            continue
        key[j] = v
        if j < k - 1:
            j += 1
            continue
        cost = g0
        for t in range(k):
            cost += _cost(cur[t], key[t], hw, vanish)
        child = _get_node(T, p, 0, key, k)
        if child < 0:
            return col_acc
        col_acc = _merge(T, col_acc, _relax(T, x, child, cost, False, heap))
    return col_acc


@numba.njit(cache=True)
def _joint_conflicts(T, ag, cur, new):
    """The collision set of the joint move ``cur -> new`` (vertex and swap conflicts)."""
    occ, cnt = T[OCC], T[CNT]
    hw = T[NBR].shape[0]
    k = ag.shape[0]
    stamp = cnt[K_STAMP] + 1
    cnt[K_STAMP] = stamp
    col = np.int64(0)
    for j in range(k):
        c = _cell(new[j], hw)
        if c >= 0:
            if occ[c, 0] == stamp:
                col = _merge(T, col, _pair(T, ag[occ[c, 1]], ag[j]))
            else:
                occ[c, 0] = stamp
                occ[c, 1] = j
        b = _cell(cur[j], hw)
        if b >= 0:
            occ[b, 2] = stamp
            occ[b, 3] = j
    for j in range(k):
        c = _cell(new[j], hw)
        b = _cell(cur[j], hw)
        if c >= 0 and b >= 0 and c != b and occ[c, 2] == stamp:
            o = occ[c, 3]
            if _cell(new[o], hw) == b and o > j:
                col = _merge(T, col, _pair(T, ag[o], ag[j]))
    return col


@numba.njit(cache=True)
def _backtrack(T, x):
    """Set forward pointers from the search's start to ``x`` (which leads to the goal) and raise
    each node's heuristic to its now-known cost to go."""
    n32, n64 = T[N32], T[N64]
    prev = np.int64(-1)
    cur = np.int64(x)
    while True:
        if prev >= 0:
            n64[cur, L_FWD] = prev
            n32[cur, F_H] = n32[prev, F_H] + n32[prev, F_G] - n32[cur, F_G]
        back = n64[cur, L_BACK]
        if back == cur:
            return
        prev = cur
        cur = back


@numba.njit(cache=True)
def find_path(T, p, init):
    """Search planner ``p``'s graph from node ``init`` to its goal (or to any node already on a
    solved path). Sets forward pointers along the solution. Returns a status."""
    n32, n64, p32, cnt, cpool = T[N32], T[N64], T[P32], T[CNT], T[CPOOL]
    nbr, dist, goal = T[NBR], T[DIST], T[GOAL]
    recursive = T[PI][0]
    use_od = T[PI][1]
    memory = T[PI][2]
    vanish = T[PI][4]
    deadline = T[PF][1]
    hw = nbr.shape[0]
    cnt[K_SEARCHES] += 1
    p32[p, Q_UPD] += 1
    upd = p32[p, Q_UPD]
    if _goal_node(T, p) < 0:
        return OVERFLOW
    _reset(n32, n64, init, upd)
    n32[init, F_G] = 0
    n64[init, L_BACK] = init
    n32[init, F_FLAGS] |= OPEN
    heap = [(0.0, np.int64(0), np.int64(0), np.int64(init))]
    heap.pop()
    _push(T, heap, init)
    ag = _agents(T, p)
    k = ag.shape[0]
    full = p32[p, Q_FULL]
    while len(heap) > 0:
        cnt[K_POPS] += 1
        if (cnt[K_POPS] & 255) == 0 and _now() > deadline:
            return TIMEOUT
        x = heapq.heappop(heap)[3]
        fl = n32[x, F_FLAGS]
        if not fl & OPEN:
            continue
        n32[x, F_FLAGS] = (fl & ~OPEN) | CLOSED
        if n64[x, L_FWD] >= 0:
            _backtrack(T, x)
            return OK
        cnt[K_EXPANDED] += 1
        col = np.int64(n32[x, F_COL])
        if not recursive or n32[x, F_R] > 0 or col == full:
            if use_od:
                col_acc = _expand_od(T, p, x, heap)
            else:
                col_acc = _expand_joint(T, p, x, heap)
        else:
            # rM*: one successor. Agents outside the collision set follow their policies; each
            # group of the set follows its sub-planner's optimal joint path.
            eff = col
            if memory:
                e2 = _effective(T, col, np.int64(n32[x, F_PREV]))
                if e2 != full:
                    eff = e2
                if cnt[K_STATUS] != OK:
                    return cnt[K_STATUS]
            off = n64[x, L_OFF]
            cur = cpool[off : off + k]
            new = np.empty(k, dtype=np.int32)
            for j in range(k):
                new[j] = _policy(nbr, dist, goal, ag[j], cur[j], vanish)
            g64, gpool, s64, spool = T[G64], T[GPOOL], T[S64], T[SPOOL]
            ngroups = g64[eff, 1]
            goff = g64[eff, 0]
            loc = np.empty(k, dtype=np.int64)
            sub_key = np.empty(k, dtype=np.int32)
            blocked = False
            for gi in range(ngroups):
                s = gpool[goff + gi]
                soff = s64[s, 0]
                kg = s64[s, 1]
                # Both agent lists are sorted: map the group's agents to local indices.
                j = 0
                for t in range(kg):
                    a = spool[soff + t]
                    while ag[j] != a:
                        j += 1
                    loc[t] = j
                    sub_key[t] = cur[j]
                sp = _planner_of(T, s)
                if sp < 0 or cnt[K_STATUS] != OK:
                    return OVERFLOW
                sn = _get_node(T, sp, 0, sub_key, kg)
                if sn < 0:
                    return OVERFLOW
                if n64[sn, L_FWD] < 0:
                    if n32[sn, F_FLAGS] & DEAD:
                        blocked = True
                        break
                    status = find_path(T, sp, sn)
                    if status == NO_SOLUTION:
                        n32[sn, F_FLAGS] |= DEAD
                        blocked = True
                        break
                    if status != OK:
                        return status
                y = n64[sn, L_FWD]
                while n32[y, F_R] != 0:
                    y = n64[y, L_FWD]
                yoff = n64[y, L_OFF]
                for t in range(kg):
                    new[loc[t]] = cpool[yoff + t]
            col_acc = np.int64(0)
            if not blocked:
                col_acc = _joint_conflicts(T, ag, cur, new)
                if col_acc == 0:
                    child = _get_node(T, p, 0, new, k)
                    if child < 0:
                        return OVERFLOW
                    cost = n32[x, F_G]
                    for j in range(k):
                        cost += _cost(cur[j], new[j], hw, vanish)
                    before = n32[child, F_G]
                    col_acc = _relax(T, x, child, cost, False, heap)
                    if n32[child, F_G] < before:
                        n32[child, F_PREV] = eff
        _back_prop(T, x, col_acc, heap)
        if cnt[K_STATUS] != OK:
            return cnt[K_STATUS]
    return NO_SOLUTION


@numba.njit(cache=True)
def solve(T, starts):
    """Plan for all agents from ``starts`` (``(M,)`` int32 cells). Returns ``(status, init)``."""
    m = starts.shape[0]
    # Collision set 0 is the empty set.
    _intern_colset(T, np.empty(0, dtype=np.int32), 0)
    agents = np.arange(m).astype(np.int32)
    g = _intern_group(T, agents, m)
    p = _planner_of(T, g)
    if p < 0:
        return OVERFLOW, -1
    init = _get_node(T, p, 0, starts, m)
    if init < 0:
        return OVERFLOW, -1
    status = find_path(T, p, init)
    if status == OK and T[CNT][K_STATUS] != OK:
        status = T[CNT][K_STATUS]
    return status, init


@numba.njit(cache=True)
def extract(T, init, m):
    """``(L, M)`` int32 vertices of the joint path from ``init`` along the forward pointers."""
    n32, n64, cpool = T[N32], T[N64], T[CPOOL]
    count = 1
    x = init
    while n64[x, L_FWD] != x:
        x = n64[x, L_FWD]
        if n32[x, F_R] == 0:
            count += 1
    out = np.empty((count, m), dtype=np.int32)
    x = init
    row = 0
    while True:
        if n32[x, F_R] == 0:
            off = n64[x, L_OFF]
            for j in range(m):
                out[row, j] = cpool[off + j]
            row += 1
        if n64[x, L_FWD] == x:
            break
        x = n64[x, L_FWD]
    return out
