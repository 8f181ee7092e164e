"""The low level of the centralized baselines: space-time A*, MDDs and reservation tables.

One agent plans a path in the time-expanded grid (cell, t) while honouring constraints:

- vertex constraints ``(cell, [lo, hi])``: not at ``cell`` at any time in the range (``hi`` may
  be :data:`INF`: from ``lo`` on for ever; a barrier is a set of one-step ranges);
- edge constraints ``(cell, action, t)``: not leaving ``cell`` by ``action`` at ``t`` (arriving
  at ``t + 1``);
- length constraints: the finish time must lie in ``[min_finish, max_finish]``.

Two goal semantics, as the environment plays them:

- *stay* (classic MAPF): an agent finishes when it reaches its goal for the last time and holds it
  for ever; the cost is that finish time (waiting on the goal is free until the agent leaves it),
  so a path may only end at ``t`` if the goal is not constrained after ``t``;
- *vanish* (the paper's one-shot MAPF, and lifelong replanning, which replans at every arrival):
  the agent disappears on its first visit to the goal, and the cost is that arrival time.

The heuristic is the agent's BFS distance field (``distance_fields(grid)``). Beyond the last constrained
timestep the search is time-invariant, so states ``(cell, t >= T_cap)`` share one slot: the
state space is bounded by ``(T_cap + 1) * H * W`` and the search always terminates.

Ties between shortest paths are broken by the fewest conflicts with the other agents' paths (a
conflict avoidance table), as CBS implementations do, then by depth.

With ``window = w > 0`` (windowed PBS, RHCR): collisions are avoided only for ``t <= w`` and a
path that has not finished by ``w`` is completed by the distance field, so its cost is
``w + h(cell at w)``.

Everything that loops runs compiled (numba); the Python side only packs arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from primal2.world.distance import distance_fields
from primal2.world.grid import Grid

#: "For ever" as a time: the upper end of open-ended ranges, and "no length bound".
INF = 1 << 30

_KEY_F = 1 << 40
_MAX_GEN = (1 << 31) - 1
_KEY_C = 1 << 20
_MASK20 = (1 << 20) - 1

# Status codes of a search.
FOUND, NO_PATH, NODE_LIMIT = 0, 1, 2


# ------------------------------------------------------------------------------------ tables
@numba.njit(cache=True, nogil=True)
def _constraint_table(num_cells, vertex, edge, horizon):
    """Dense constraint table of one agent.

    Args:
        vertex: ``(K, 3)`` int64 ``[cell, lo, hi]`` (``hi >= INF``: open-ended).
        edge: ``(E, 3)`` int64 ``[cell, action, t]`` (leaving ``cell`` by ``action`` at ``t``).
        horizon: rows of the table (every finite time bound is below it).

    Returns:
        ``(ct, block_from)``: ``ct (horizon, C)`` uint8 with bit 0 = vertex blocked at (t, cell)
        and bit ``1 + a`` = action ``a`` from (t, cell) blocked; ``block_from (C,)`` int64 the time
        from which a cell is blocked for ever (``INF``: never).
    """
    ct = np.zeros((horizon, num_cells), dtype=np.uint8)
    block_from = np.full(num_cells, INF, dtype=np.int64)
    for k in range(vertex.shape[0]):
        c, lo, hi = vertex[k, 0], vertex[k, 1], vertex[k, 2]
        lo = max(lo, 0)
        if hi >= INF:
            if lo < block_from[c]:
                block_from[c] = lo
        else:
            for t in range(lo, hi + 1):
                ct[t, c] |= 1
    for k in range(edge.shape[0]):
        c, a, t = edge[k, 0], edge[k, 1], edge[k, 2]
        if t >= 0:
            ct[t, c] |= np.uint8(2 << a)
    return ct, block_from


@numba.njit(cache=True, nogil=True)
def _action_between(nbr, u, v):
    for a in range(5):
        if nbr[u, a] == v:
            return a
    return -1


@numba.njit(cache=True, nogil=True)
def _conflict_avoidance_table(nbr, cells, offsets, exclude, stay, horizon):
    """Where the other agents are, for tie-breaking by conflicts.

    Args:
        cells: flat cells of the other agents' paths, concatenated.
        offsets: ``(M + 1,)`` path ``k`` is ``cells[offsets[k]:offsets[k+1]]`` (t = 0, 1, ...).
        exclude: the path left out (the planning agent's own; -1: none).
        stay: agents hold their last cell for ever after their path.
        horizon: rows of the tables (> every path's last timestep).

    Returns:
        ``(cat_v, cat_e, cat_from)``: ``cat_v (horizon, C)`` uint8 agents at (t, cell);
        ``cat_e (horizon, C)`` uint8 bit ``a`` set where leaving (t, cell) by ``a`` swaps with
        another agent; ``cat_from (C,)`` int64 time from which an agent holds the cell for ever.
    """
    num_cells = nbr.shape[0]
    cat_v = np.zeros((horizon, num_cells), dtype=np.uint8)
    cat_e = np.zeros((horizon, num_cells), dtype=np.uint8)
    cat_from = np.full(num_cells, INF, dtype=np.int64)
    for k in range(offsets.shape[0] - 1):
        if k == exclude:
            continue
        lo, hi = offsets[k], offsets[k + 1]
        for i in range(lo, hi):
            t = i - lo
            c = cells[i]
            if cat_v[t, c] < 255:
                cat_v[t, c] += 1
            if i + 1 < hi and cells[i + 1] != c:
                a = _action_between(nbr, cells[i + 1], c)
                if a >= 0:
                    cat_e[t, cells[i + 1]] |= np.uint8(1 << a)
        if stay and hi > lo:
            last = cells[hi - 1]
            t_end = hi - lo  # held from the step after the path's last row
            if t_end < cat_from[last]:
                cat_from[last] = t_end
    return cat_v, cat_e, cat_from


@numba.njit(cache=True, nogil=True)
def _reservation_table(nbr, paths, agents, horizon):
    """The reservation table of windowed PBS: the cells and moves taken by ``agents``.

    Args:
        paths: ``(N, w + 1)`` int64 flat cells per timestep, -1 where an agent is absent.
        agents: ``(K,)`` int64 the agents whose paths are reserved.
        horizon: rows of the table (``w + 1``).

    Returns:
        ``ct (horizon, C)`` uint8 in the layout of :func:`_constraint_table`.
    """
    num_cells = nbr.shape[0]
    ct = np.zeros((horizon, num_cells), dtype=np.uint8)
    steps = min(horizon, paths.shape[1])
    for k in range(agents.shape[0]):
        p = paths[agents[k]]
        for t in range(steps):
            c = p[t]
            if c < 0:
                continue
            ct[t, c] |= 1
            if t + 1 < steps:
                n = p[t + 1]
                if n >= 0 and n != c:
                    # A swap: leaving n towards c at t is forbidden.
                    a = _action_between(nbr, n, c)
                    if a >= 0:
                        ct[t, n] |= np.uint8(2 << a)
    return ct


@numba.njit(cache=True, nogil=True)
def _find_conflicts(cells, offsets, stay, among):
    """Every vertex and swap conflict involving an agent with ``among[a]``.

    Args:
        cells, offsets: the agents' paths concatenated (path ``a`` is
            ``cells[offsets[a]:offsets[a+1]]``).
        stay: a path holds its last cell for ever (else the agent vanishes after it).
        among: ``(N,)`` bool.

    Returns:
        ``(K, 5)`` int64 rows ``[a1, a2, t, cell, cell2]`` with ``a1 < a2``; ``cell2 = -1`` for a
        vertex conflict at ``(cell, t)``, else ``a1`` moves ``cell -> cell2`` arriving at ``t``
        while ``a2`` moves the other way.
    """
    n = offsets.shape[0] - 1
    horizon = 0
    for a in range(n):
        horizon = max(horizon, offsets[a + 1] - offsets[a])
    pos = np.empty((n, horizon), dtype=np.int64)
    for a in range(n):
        lo, hi = offsets[a], offsets[a + 1]
        for t in range(horizon):
            if t < hi - lo:
                pos[a, t] = cells[lo + t]
            else:
                pos[a, t] = cells[hi - 1] if stay else -(a + 1)
    out = np.empty((16, 5), dtype=np.int64)
    k = 0
    for a in range(n):
        if not among[a]:
            continue
        pa = pos[a]
        for b in range(n):
            if b == a or (among[b] and b < a):
                continue
            pb = pos[b]
            a1, a2 = min(a, b), max(a, b)
            p1 = pos[a1]
            for t in range(horizon):
                vertex = pa[t] == pb[t]
                swap = t > 0 and pa[t] != pa[t - 1] and pa[t] == pb[t - 1] and pb[t] == pa[t - 1]
                if vertex or swap:
                    if k >= out.shape[0]:
                        bigger = np.empty((2 * out.shape[0], 5), dtype=np.int64)
                        bigger[:k] = out[:k]
                        out = bigger
                    out[k, 0] = a1
                    out[k, 1] = a2
                    out[k, 2] = t
                    if vertex:
                        out[k, 3] = pa[t]
                        out[k, 4] = -1
                    else:
                        out[k, 3] = p1[t - 1]
                        out[k, 4] = p1[t]
                    k += 1
    return out[:k]


@numba.njit(cache=True, nogil=True)
def _window_conflict_table(nbr, paths, agents):
    """A conflict avoidance table of windowed paths ``(N, w + 1)`` (-1: absent) of ``agents``,
    in the layout of :func:`_conflict_avoidance_table` (nobody holds a cell past the window)."""
    num_cells = nbr.shape[0]
    steps = paths.shape[1]
    cat_v = np.zeros((steps, num_cells), dtype=np.uint8)
    cat_e = np.zeros((steps, num_cells), dtype=np.uint8)
    cat_from = np.full(num_cells, INF, dtype=np.int64)
    for k in range(agents.shape[0]):
        p = paths[agents[k]]
        for t in range(steps):
            c = p[t]
            if c < 0:
                break
            if cat_v[t, c] < 255:
                cat_v[t, c] += 1
            if t + 1 < steps and p[t + 1] >= 0 and p[t + 1] != c:
                a = _action_between(nbr, p[t + 1], c)
                if a >= 0:
                    cat_e[t, p[t + 1]] |= np.uint8(1 << a)
    return cat_v, cat_e, cat_from


@numba.njit(cache=True, nogil=True)
def _distances_without_move(nbr, target, banned_cell, banned_action, unreachable):
    """``(C,)`` int64 BFS distances to ``target`` when ``banned_cell`` never leaves by
    ``banned_action`` (``unreachable`` where no path exists): the exact heuristic of a search with
    a banned move, whose target may lie behind it."""
    num_cells = nbr.shape[0]
    dist = np.full(num_cells, unreachable, dtype=np.int64)
    queue = np.empty(num_cells, dtype=np.int64)
    dist[target] = 0
    queue[0] = target
    head, tail = 0, 1
    while head < tail:
        v = queue[head]
        head += 1
        for a in range(1, 5):
            u = nbr[v, a]
            if u < 0 or dist[u] != unreachable:
                continue
            if u == banned_cell and nbr[u, banned_action] == v:
                continue
            dist[u] = dist[v] + 1
            queue[tail] = u
            tail += 1
    return dist


@numba.njit(cache=True, nogil=True)
def _distances_from_set(nbr, sources, unreachable):
    """``(C,)`` int64 BFS distances from the nearest of ``sources`` (``(K,)`` flat cells), the
    minimum of their distance fields (the grid is undirected); ``unreachable`` where none
    reaches (everywhere, with no sources)."""
    num_cells = nbr.shape[0]
    dist = np.full(num_cells, unreachable, dtype=np.int64)
    queue = np.empty(num_cells, dtype=np.int64)
    tail = 0
    for i in range(sources.shape[0]):
        s = sources[i]
        if dist[s] != 0:
            dist[s] = 0
            queue[tail] = s
            tail += 1
    head = 0
    while head < tail:
        v = queue[head]
        head += 1
        for a in range(1, 5):
            u = nbr[v, a]
            if u < 0 or dist[u] != unreachable:
                continue
            dist[u] = dist[v] + 1
            queue[tail] = u
            tail += 1
    return dist


# ------------------------------------------------------------------------------------ heap
@numba.njit(cache=True, nogil=True)
def _heap_push(keys, vals, size, key, val):
    i = size
    keys[i] = key
    vals[i] = val
    while i > 0:
        p = (i - 1) >> 1
        if keys[p] <= keys[i]:
            break
        keys[p], keys[i] = keys[i], keys[p]
        vals[p], vals[i] = vals[i], vals[p]
        i = p
    return size + 1


@numba.njit(cache=True, nogil=True)
def _heap_pop(keys, vals, size):
    key, val = keys[0], vals[0]
    size -= 1
    if size > 0:
        keys[0] = keys[size]
        vals[0] = vals[size]
        i = 0
        while True:
            lft = 2 * i + 1
            if lft >= size:
                break
            m = lft
            if lft + 1 < size and keys[lft + 1] < keys[lft]:
                m = lft + 1
            if keys[i] <= keys[m]:
                break
            keys[m], keys[i] = keys[i], keys[m]
            vals[m], vals[i] = vals[i], vals[m]
            i = m
    return key, val, size


@numba.njit(cache=True, nogil=True)
def _grow(a, n):
    out = np.empty(n, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


# ------------------------------------------------------------------------------------ A*
@numba.njit(cache=True, nogil=True)
def _space_time_astar(
    nbr,
    h,
    unreachable,
    start,
    goal,
    ct,
    block_from,
    min_finish,
    max_finish,
    stay,
    window,
    cat_v,
    cat_e,
    cat_from,
    banned_cell,
    banned_action,
    t_cap,
    stamp,
    best_t,
    best_c,
    gen,
    max_nodes,
):
    """Space-time A* (see the module docstring). Returns ``(status, path, conflicts, expanded)``.

    ``stamp/best_t/best_c`` are a reusable workspace of at least ``(t_cap + 1) * C`` entries;
    ``gen`` marks the entries of this call.
    """
    num_cells = nbr.shape[0]
    t_ct = ct.shape[0]
    t_cat = cat_v.shape[0]
    empty = np.zeros(0, dtype=np.int64)
    # The last time the goal is blocked: a stay-path may only finish after it.
    goal_last = -1
    for t in range(t_ct):
        if ct[t, goal] & 1:
            goal_last = t
    goal_forever_free = block_from[goal] >= INF
    # Conflicts with others at the goal after t (a stay-path holds it for ever).
    fut = np.zeros(t_cat + 1, dtype=np.int64)
    for t in range(t_cat - 1, -1, -1):
        fut[t] = fut[t + 1] + cat_v[t, goal]
    tail = 1 if (stay and cat_from[goal] < INF) else 0

    cap = 1024
    n_cell = np.empty(cap, dtype=np.int64)
    n_t = np.empty(cap, dtype=np.int64)
    n_c = np.empty(cap, dtype=np.int64)
    n_par = np.empty(cap, dtype=np.int64)
    n_term = np.empty(cap, dtype=np.bool_)
    hk = np.empty(cap, dtype=np.int64)
    hv = np.empty(cap, dtype=np.int64)
    hs = 0
    nn = 0

    if h[start] >= unreachable:
        return NO_PATH, empty, 0, 0
    if (t_ct > 0 and (ct[0, start] & 1)) or block_from[start] <= 0:
        return NO_PATH, empty, 0, 0
    c0 = 0
    if t_cat > 0:
        c0 += cat_v[0, start]
    if stay and cat_from[start] <= 0:
        c0 += 1
    # The start itself may be terminal.
    term0 = False
    f0 = h[start]
    if start == goal:
        if stay:
            term0 = 0 >= min_finish and 0 <= max_finish and goal_last < 0 and goal_forever_free
            if term0:
                c0 += (fut[1] if t_cat > 1 else 0) + tail
        else:
            term0 = 0 >= min_finish and 0 <= max_finish
    n_cell[0] = start
    n_t[0] = 0
    n_c[0] = c0
    n_par[0] = -1
    n_term[0] = term0
    nn = 1
    hs = _heap_push(hk, hv, hs, f0 * _KEY_F + min(c0, _MASK20) * _KEY_C + _MASK20, 0)
    if not term0:
        stamp[start] = gen
        best_t[start] = 0
        best_c[start] = c0

    expanded = 0
    while hs > 0:
        _key, nid, hs = _heap_pop(hk, hv, hs)
        cell = n_cell[nid]
        t = n_t[nid]
        c = n_c[nid]
        if n_term[nid]:
            path = np.empty(t + 1, dtype=np.int64)
            k = nid
            while k >= 0:
                path[n_t[k]] = n_cell[k]
                k = n_par[k]
            return FOUND, path, c, expanded
        ti = min(t, t_cap)
        s = ti * num_cells + cell
        if stamp[s] == gen and (best_t[s] < t or (best_t[s] == t and best_c[s] < c)):
            continue  # stale entry
        expanded += 1
        if expanded > max_nodes:
            return NODE_LIMIT, empty, 0, expanded
        nt = t + 1
        for a in range(5):
            n = nbr[cell, a]
            if n < 0:
                continue
            hn = h[n]
            if hn >= unreachable:
                continue
            if nt + hn > max_finish:
                continue
            if cell == banned_cell and a == banned_action:
                continue
            if t < t_ct and (ct[t, cell] & (2 << a)):
                continue
            if nt < t_ct and (ct[nt, n] & 1):
                continue
            if block_from[n] <= nt:
                continue
            nc = c
            if nt < t_cat:
                nc += cat_v[nt, n]
            if stay and cat_from[n] <= nt:
                nc += 1
            if t < t_cat and (cat_e[t, cell] & (1 << a)):
                nc += 1
            term = False
            f = nt + hn
            if window > 0 and nt >= window:
                term = True
            if n == goal:
                if stay:
                    if (
                        nt >= min_finish
                        and nt <= max_finish
                        and nt > goal_last
                        and goal_forever_free
                    ):
                        term = True
                        nc += (fut[nt + 1] if nt + 1 <= t_cat else 0) + tail
                        f = nt
                else:
                    if nt >= min_finish and nt <= max_finish:
                        term = True
                        f = nt
                    elif not term:
                        continue  # the agent would vanish before it may finish
            if not term:
                ns = min(nt, t_cap) * num_cells + n
                if stamp[ns] == gen and (
                    best_t[ns] < nt or (best_t[ns] == nt and best_c[ns] <= nc)
                ):
                    continue
                stamp[ns] = gen
                best_t[ns] = nt
                best_c[ns] = nc
            if nn >= n_cell.shape[0]:
                m = 2 * n_cell.shape[0]
                n_cell = _grow(n_cell, m)
                n_t = _grow(n_t, m)
                n_c = _grow(n_c, m)
                n_par = _grow(n_par, m)
                n_term = _grow(n_term, m)
            if hs >= hk.shape[0]:
                m = 2 * hk.shape[0]
                hk = _grow(hk, m)
                hv = _grow(hv, m)
            n_cell[nn] = n
            n_t[nn] = nt
            n_c[nn] = nc
            n_par[nn] = nid
            n_term[nn] = term
            key = f * _KEY_F + min(nc, _MASK20) * _KEY_C + (_MASK20 - min(nt, _MASK20))
            hs = _heap_push(hk, hv, hs, key, nn)
            nn += 1
    return NO_PATH, empty, 0, expanded


# ------------------------------------------------------------------------------------ MDDs
@numba.njit(cache=True, nogil=True)
def _build_mdd(
    nbr, h, unreachable, start, goal, cost, ct, block_from, min_finish, max_finish, stay
):
    """The multi-valued decision diagram of all paths of exactly ``cost`` under the constraints.

    Returns:
        ``(nodes, moves)``: ``nodes (cost + 1, C)`` bool, (t, cell) on some such path;
        ``moves (cost, C)`` uint8, bit ``a`` where action ``a`` from (t, cell) stays in the MDD.
        ``nodes`` is all False if no path of that cost exists.
    """
    num_cells = nbr.shape[0]
    t_ct = ct.shape[0]
    fwd = np.zeros((cost + 1, num_cells), dtype=np.bool_)
    nodes = np.zeros((cost + 1, num_cells), dtype=np.bool_)
    moves = np.zeros((max(cost, 0), num_cells), dtype=np.uint8)
    if h[start] > cost:
        return nodes, moves
    fwd[0, start] = True
    frontier = np.empty(num_cells, dtype=np.int64)
    frontier[0] = start
    nf = 1
    nxt = np.empty(num_cells, dtype=np.int64)
    for t in range(cost):
        nx = 0
        for i in range(nf):
            cell = frontier[i]
            if not stay and cell == goal:
                continue  # vanished
            for a in range(5):
                n = nbr[cell, a]
                if n < 0 or h[n] >= unreachable or t + 1 + h[n] > cost:
                    continue
                if t < t_ct and (ct[t, cell] & (2 << a)):
                    continue
                if t + 1 < t_ct and (ct[t + 1, n] & 1):
                    continue
                if block_from[n] <= t + 1:
                    continue
                if not fwd[t + 1, n]:
                    fwd[t + 1, n] = True
                    nxt[nx] = n
                    nx += 1
        frontier, nxt = nxt, frontier
        nf = nx
    # The goal test at `cost`.
    ok = fwd[cost, goal] and cost >= min_finish and cost <= max_finish
    if ok and stay:
        for t in range(cost + 1, t_ct):
            if ct[t, goal] & 1:
                ok = False
        if block_from[goal] < INF:
            ok = False
    if not ok:
        return nodes, moves
    nodes[cost, goal] = True
    for t in range(cost - 1, -1, -1):
        for cell in range(num_cells):
            if not fwd[t, cell]:
                continue
            if not stay and cell == goal:
                continue
            for a in range(5):
                n = nbr[cell, a]
                if n < 0 or not nodes[t + 1, n]:
                    continue
                if t < t_ct and (ct[t, cell] & (2 << a)):
                    continue
                nodes[t, cell] = True
                moves[t, cell] |= np.uint8(1 << a)
    return nodes, moves


@numba.njit(cache=True, nogil=True)
def _mdd_has_path(nbr, nodes, moves, forbidden):
    """Whether some path of the MDD avoids the ``forbidden (cost + 1, C)`` bool nodes."""
    cost = nodes.shape[0] - 1
    num_cells = nbr.shape[0]
    reach = np.zeros((cost + 1, num_cells), dtype=np.bool_)
    for cell in range(num_cells):
        if nodes[0, cell] and not forbidden[0, cell]:
            reach[0, cell] = True
    for t in range(cost):
        any_ = False
        for cell in range(num_cells):
            if not reach[t, cell]:
                continue
            m = moves[t, cell]
            for a in range(5):
                if m & (1 << a):
                    n = nbr[cell, a]
                    if not forbidden[t + 1, n]:
                        reach[t + 1, n] = True
                        any_ = True
        if not any_:
            return False
    for cell in range(num_cells):
        if reach[cost, cell]:
            return True
    return False


@numba.njit(cache=True, nogil=True)
def _mdds_dependent(nbr, nodes1, moves1, goal1, nodes2, moves2, goal2, stay):
    """True if no pair of conflict-free paths exists in the two MDDs (the agents are dependent).

    Past its MDD, an agent holds its goal (``stay``) or is gone.
    """
    c1 = nodes1.shape[0] - 1
    c2 = nodes2.shape[0] - 1
    horizon = max(c1, c2)
    num_cells = nbr.shape[0]
    s1 = -1
    s2 = -1
    for cell in range(num_cells):
        if nodes1[0, cell]:
            s1 = cell
        if nodes2[0, cell]:
            s2 = cell
    if s1 < 0 or s2 < 0:
        return True
    stride = num_cells + 1
    level = np.empty(1, dtype=np.int64)
    level[0] = s1 * stride + s2
    # Each pair of the next level is kept once: a dense table over the two agents' next MDD
    # levels (indexed by each cell's rank in its level) rather than a sort of the candidates.
    rank1 = np.zeros(stride, dtype=np.int64)
    rank2 = np.zeros(stride, dtype=np.int64)
    for t in range(horizon):
        w1 = _level_ranks(nodes1, t + 1, goal1, stay, rank1)
        w2 = _level_ranks(nodes2, t + 1, goal2, stay, rank2)
        seen = np.zeros(w1 * w2, dtype=np.bool_)
        cand = np.empty(min(level.shape[0] * 25, w1 * w2), dtype=np.int64)
        k = 0
        for i in range(level.shape[0]):
            u1 = level[i] // stride
            u2 = level[i] % stride
            for a1 in range(5):
                if t < c1:
                    if not (moves1[t, u1] & (1 << a1)):
                        continue
                    n1 = nbr[u1, a1]
                else:
                    if a1 > 0:
                        break
                    n1 = u1 if stay else num_cells  # num_cells = gone
                for a2 in range(5):
                    if t < c2:
                        if u2 == num_cells or not (moves2[t, u2] & (1 << a2)):
                            continue
                        n2 = nbr[u2, a2]
                    else:
                        if a2 > 0:
                            break
                        n2 = u2 if stay else num_cells
                    if n1 < num_cells and n1 == n2:
                        continue
                    if n1 < num_cells and n2 < num_cells and n1 == u2 and n2 == u1 and n1 != n2:
                        continue
                    r = rank1[n1] * w2 + rank2[n2]
                    if seen[r]:
                        continue
                    seen[r] = True
                    cand[k] = n1 * stride + n2
                    k += 1
        if k == 0:
            return True
        level = cand[:k]
    return level.shape[0] == 0


@numba.njit(cache=True, nogil=True)
def _level_ranks(nodes, t, goal, stay, rank):
    """Rank each cell of MDD level ``t`` in ``rank`` (past the MDD: its one state, the goal or
    gone, which is ``rank.shape[0] - 1``) and return the level's width."""
    cost = nodes.shape[0] - 1
    if t > cost:
        rank[goal if stay else rank.shape[0] - 1] = 0
        return 1
    w = 0
    for cell in range(nodes.shape[1]):
        if nodes[t, cell]:
            rank[cell] = w
            w += 1
    return w


# ------------------------------------------------------------------------------------ Python
class AgentConstraints:
    """The constraints of one agent, as arrays (see the module docstring).

    Attributes:
        vertex: ``(K, 3)`` int64 ``[cell, lo, hi]``, ``hi = INF`` for "from lo on".
        edge: ``(E, 3)`` int64 ``[cell, action, t]``: not leaving ``cell`` by ``action`` at ``t``.
        min_finish: the earliest allowed finish time.
        max_finish: the latest allowed finish time (``INF``: none).
        last_time: the last finite time any constraint mentions (-1 if none).
    """

    __slots__ = ("_relaxed", "_tables", "edge", "last_time", "max_finish", "min_finish", "vertex")

    def __init__(
        self,
        vertex: np.ndarray | None = None,
        edge: np.ndarray | None = None,
        min_finish: int = 0,
        max_finish: int = INF,
    ):
        self.vertex = (
            _NO_ROWS if vertex is None else np.asarray(vertex, dtype=np.int64).reshape(-1, 3)
        )
        self.edge = _NO_ROWS if edge is None else np.asarray(edge, dtype=np.int64).reshape(-1, 3)
        self.min_finish = int(min_finish)
        self.max_finish = int(max_finish)
        last = self.min_finish if self.min_finish > 0 else -1
        for cell_lo_hi in self.vertex.tolist():
            last = max(last, cell_lo_hi[1] if cell_lo_hi[2] >= INF else cell_lo_hi[2])
        if self.edge.size:
            last = max(last, int(self.edge[:, 2].max()) + 1)
        self.last_time = last
        self._tables: dict = {}
        self._relaxed: AgentConstraints | None = None

    def relaxed(self) -> AgentConstraints:
        """The same vertex and edge constraints without the length constraints."""
        if self.min_finish == 0 and self.max_finish >= INF:
            return self
        if self._relaxed is None:
            self._relaxed = AgentConstraints(self.vertex, self.edge)
        return self._relaxed

    def tables(self, num_cells: int, horizon: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(ct (T, C) uint8, block_from (C,) int64)`` of :func:`_constraint_table`, cached."""
        if horizon is None:
            horizon = self.last_time + 1
        horizon = max(horizon, 0)
        # Keyed by the world's size too: the shared empty constraint set serves every grid.
        out = self._tables.get((num_cells, horizon))
        if out is None:
            out = _constraint_table(num_cells, self.vertex, self.edge, horizon)
            self._tables[(num_cells, horizon)] = out
        return out


_NO_ROWS = np.zeros((0, 3), dtype=np.int64)
_NO_CONSTRAINTS = AgentConstraints()


@dataclass
class ConflictTable:
    """The other agents' paths as a conflict avoidance table (tie-breaking only)."""

    cat_v: np.ndarray
    cat_e: np.ndarray
    cat_from: np.ndarray

    @property
    def horizon(self) -> int:
        return int(self.cat_v.shape[0])


@dataclass
class SearchResult:
    """What one low-level search found.

    Attributes:
        status: :data:`FOUND`, :data:`NO_PATH` or :data:`NODE_LIMIT`.
        path: ``(T + 1,)`` int64 flat cells for t = 0..T (empty unless found).
        cost: finish time (stay/vanish), or ``w + h(path[w])`` for a windowed path.
        conflicts: conflicts with the conflict table along the path.
        expanded: search nodes expanded.
    """

    status: int
    path: np.ndarray
    cost: int
    conflicts: int
    expanded: int

    @property
    def found(self) -> bool:
        return self.status == FOUND


class MDD:
    """All paths of one cost: ``nodes (cost + 1, C)`` bool and ``moves (cost, C)`` uint8 bits.

    Attributes:
        widths: ``(cost + 1,)`` number of cells per level, as a list of ints.
    """

    __slots__ = ("moves", "nodes", "widths")

    def __init__(self, nodes: np.ndarray, moves: np.ndarray):
        self.nodes = nodes
        self.moves = moves
        self.widths: list[int] = nodes.sum(axis=1).tolist()

    @property
    def cost(self) -> int:
        return int(self.nodes.shape[0]) - 1

    @property
    def empty(self) -> bool:
        return not bool(self.nodes[-1].any())


class StampedScratch:
    """Per-search arrays that no search clears: entry ``i`` of ``best`` and ``cost`` belongs to
    the current search where ``stamp[i] == gen``. Each search takes the next ``gen``; the stamps
    are zeroed only when ``gen`` would overflow."""

    def __init__(self) -> None:
        self.stamp = np.zeros(0, dtype=np.int32)
        self.best = np.zeros(0, dtype=np.int64)
        self.cost = np.zeros(0, dtype=np.int64)
        self.gen = 0

    def next_search(self, need: int) -> None:
        """Room for ``need`` entries (at least doubling when it grows), and a fresh ``gen``."""
        if self.stamp.size < need:
            size = max(need, 2 * self.stamp.size)
            self.stamp = np.zeros(size, dtype=np.int32)
            self.best = np.zeros(size, dtype=np.int64)
            self.cost = np.zeros(size, dtype=np.int64)
            self.gen = 0
        self.gen += 1
        if self.gen >= _MAX_GEN:
            self.stamp[:] = 0
            self.gen = 1


class SpaceTimeAStar:
    """The single-agent planner of one grid, with a reusable search workspace.

    Args:
        grid: the static world; its distance fields are the heuristic.
    """

    def __init__(self, grid: Grid):
        self.grid = grid
        self.nbr = np.ascontiguousarray(grid.neighbors)
        self.num_cells = grid.num_cells
        self.unreachable = int(distance_fields(grid).unreachable)
        self._scratch = StampedScratch()
        self._h: dict[int, np.ndarray] = {}
        self._h_banned: dict[tuple[int, int, int], np.ndarray] = {}
        self._never = np.full(self.num_cells, INF, dtype=np.int64)
        self.searches = 0
        self.expanded = 0

    # --------------------------------------------------------------------------- helpers
    def heuristic(self, goal: int) -> np.ndarray:
        """``(C,)`` BFS distances to ``goal`` (a flat cell), cached."""
        h = self._h.get(goal)
        if h is None:
            d = distance_fields(self.grid)
            slot = d.slots(np.array([goal]))[0]
            h = d.table[slot].copy()
            self._h[goal] = h
        return h

    def heuristic_without(self, goal: int, banned_move: tuple[int, int]) -> np.ndarray:
        """``(C,)`` distances to ``goal`` with the move ``(cell, action)`` banned, cached."""
        key = (int(goal), int(banned_move[0]), int(banned_move[1]))
        h = self._h_banned.get(key)
        if h is None:
            h = _distances_without_move(self.nbr, key[0], key[1], key[2], self.unreachable)
            self._h_banned[key] = h
        return h

    def constraint_table(
        self, cons: AgentConstraints, horizon: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(ct (T, C) uint8, block_from (C,) int64)`` of :func:`_constraint_table`."""
        return cons.tables(self.num_cells, horizon)

    def conflict_table(
        self,
        paths: list[np.ndarray],
        stay: bool,
        exclude: int = -1,
        packed: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> ConflictTable:
        """A conflict avoidance table of agents' paths (each ``(T_k + 1,)`` flat cells), leaving
        out path ``exclude`` (``packed``: the paths' :func:`pack_paths`, if already at hand)."""
        cells, offsets = pack_paths(paths) if packed is None else packed
        horizon = int(np.diff(offsets).max()) + 1 if len(paths) else 0
        v, e, f = _conflict_avoidance_table(self.nbr, cells, offsets, int(exclude), stay, horizon)
        return ConflictTable(v, e, f)

    @staticmethod
    def find_conflicts(
        paths: list[np.ndarray], stay: bool, among: list[int] | None = None
    ) -> np.ndarray:
        """``(K, 5)`` conflict rows of :func:`_find_conflicts` (``among``: default all agents)."""
        cells, offsets = pack_paths(paths)
        mask = np.ones(len(paths), dtype=np.bool_)
        if among is not None:
            mask[:] = False
            mask[list(among)] = True
        return _find_conflicts(cells, offsets, bool(stay), mask)

    def window_conflict_table(self, paths: np.ndarray, agents: np.ndarray) -> ConflictTable:
        """A conflict avoidance table of ``agents``' rows of windowed paths ``(N, w + 1)``."""
        v, e, f = _window_conflict_table(self.nbr, paths, np.asarray(agents, dtype=np.int64))
        return ConflictTable(v, e, f)

    def reservation_table(self, paths: np.ndarray, agents: np.ndarray) -> np.ndarray:
        """The PBS reservation table ``(w + 1, C)`` of ``agents``' rows of ``paths (N, w + 1)``."""
        return _reservation_table(
            self.nbr, paths, np.asarray(agents, dtype=np.int64), paths.shape[1]
        )

    # --------------------------------------------------------------------------- searches
    def search(
        self,
        start: int,
        goal: int,
        cons: AgentConstraints | None = None,
        stay: bool = True,
        cat: ConflictTable | None = None,
        window: int = 0,
        ct: np.ndarray | None = None,
        banned_move: tuple[int, int] = (-1, -1),
        max_nodes: int = 10_000_000,
    ) -> SearchResult:
        """A shortest path from ``start`` to ``goal`` (flat cells) under the constraints.

        Args:
            cons: the agent's constraints (default: none).
            stay: the goal semantics (stay for ever, or vanish on arrival).
            cat: other agents' paths for tie-breaking (default: none).
            window: plan collision-free up to this step only (0: no window).
            ct: a prebuilt constraint/reservation table, used instead of ``cons``' table (its
                vertex/edge layout; length constraints still come from ``cons``).
            banned_move: ``(cell, action)`` never taken, at any time.
            max_nodes: expansion limit (status :data:`NODE_LIMIT` past it).
        """
        cons = cons or _NO_CONSTRAINTS
        if ct is None:
            ct, block_from = cons.tables(self.num_cells)
        else:
            block_from = self._never
        if cat is None:
            cat = _EMPTY_CAT.get(self.num_cells)
        if banned_move[0] >= 0:
            h = self.heuristic_without(goal, banned_move)
        else:
            h = self.heuristic(goal)
        if window > 0:
            t_cap = window
        else:
            t_cap = max(ct.shape[0], cat.horizon, cons.min_finish + 1, 1)
        scratch = self._scratch
        scratch.next_search((t_cap + 1) * self.num_cells)
        status, path, conflicts, expanded = _space_time_astar(
            self.nbr,
            h,
            self.unreachable,
            int(start),
            int(goal),
            ct,
            block_from,
            int(cons.min_finish),
            int(cons.max_finish),
            bool(stay),
            int(window),
            cat.cat_v,
            cat.cat_e,
            cat.cat_from,
            int(banned_move[0]),
            int(banned_move[1]),
            int(t_cap),
            scratch.stamp,
            scratch.best,
            scratch.cost,
            scratch.gen,
            int(max_nodes),
        )
        self.searches += 1
        self.expanded += int(expanded)
        cost = 0
        if status == FOUND:
            cost = path.size - 1
            if window > 0 and path.size - 1 >= window and path[-1] != goal:
                cost = window + int(h[path[-1]])
        return SearchResult(int(status), path, cost, int(conflicts), int(expanded))

    def earliest_arrival(
        self,
        start: int,
        target: int,
        cons: AgentConstraints | None = None,
        banned_move: tuple[int, int] = (-1, -1),
    ) -> int:
        """The earliest time the agent can be at ``target`` under its vertex/edge constraints
        (its length constraints ignored), or :data:`INF`."""
        relaxed = (cons or _NO_CONSTRAINTS).relaxed()
        res = self.search(start, target, relaxed, stay=False, banned_move=banned_move)
        return res.cost if res.found else INF

    def mdd(self, start: int, goal: int, cost: int, cons: AgentConstraints, stay: bool) -> MDD:
        """The MDD of all paths of exactly ``cost`` under ``cons``."""
        ct, block_from = cons.tables(self.num_cells, max(cons.last_time + 1, cost + 1))
        nodes, moves = _build_mdd(
            self.nbr,
            self.heuristic(goal),
            self.unreachable,
            int(start),
            int(goal),
            int(cost),
            ct,
            block_from,
            int(cons.min_finish),
            int(cons.max_finish),
            bool(stay),
        )
        return MDD(nodes, moves)

    def mdd_has_path(self, mdd: MDD, forbidden: np.ndarray) -> bool:
        """Whether some path of ``mdd`` avoids ``forbidden (cost + 1, C)`` bool nodes."""
        return bool(_mdd_has_path(self.nbr, mdd.nodes, mdd.moves, forbidden))

    def dependent(self, m1: MDD, g1: int, m2: MDD, g2: int, stay: bool) -> bool:
        """True if the MDDs hold no pair of conflict-free paths (the agents are dependent)."""
        return bool(_mdds_dependent(self.nbr, m1.nodes, m1.moves, g1, m2.nodes, m2.moves, g2, stay))


def pack_paths(paths: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated flat cells and ``(M + 1,)`` offsets of a list of paths."""
    offsets = np.zeros(len(paths) + 1, dtype=np.int64)
    if not paths:
        return np.zeros(0, dtype=np.int64), offsets
    np.cumsum([p.size for p in paths], out=offsets[1:])
    return np.concatenate(paths).astype(np.int64, copy=False), offsets


_WARM = [False]


def warm_up() -> None:
    """Load (or compile) every kernel once per process, on a 2 x 3 world, so that no planning
    call pays for it (planners call this in ``reset``)."""
    if _WARM[0]:
        return
    _WARM[0] = True
    grid = Grid(np.zeros((2, 3), dtype=bool), name="warm-up")
    low = SpaceTimeAStar(grid)
    cons = AgentConstraints(np.array([[1, 1, 1], [4, 3, INF]]), np.array([[0, 4, 0]]), 0, INF)
    cat = low.conflict_table([np.array([2, 1]), np.array([3, 4, 5])], True)
    for stay in (True, False):
        res = low.search(0, 5, cons, stay=stay, cat=cat)
        low.search(
            0, 5, cons, stay=stay, window=2, ct=low.reservation_table(np.array([[2, 1, 1]]), [0])
        )
        low.earliest_arrival(0, 2, cons, banned_move=(1, 4))
        mdd = low.mdd(0, 5, res.cost, cons, stay)
        low.mdd_has_path(mdd, np.zeros_like(mdd.nodes))
        low.dependent(mdd, 5, low.mdd(3, 2, 1, AgentConstraints(), stay), 2, stay)
        low.find_conflicts([np.array([0, 1]), np.array([1, 0])], stay)


class _EmptyTables:
    def __init__(self) -> None:
        self._by_cells: dict[int, ConflictTable] = {}

    def get(self, num_cells: int) -> ConflictTable:
        t = self._by_cells.get(num_cells)
        if t is None:
            t = ConflictTable(
                np.zeros((0, num_cells), dtype=np.uint8),
                np.zeros((0, num_cells), dtype=np.uint8),
                np.full(num_cells, INF, dtype=np.int64),
            )
            self._by_cells[num_cells] = t
        return t


_EMPTY_CAT = _EmptyTables()
