"""Compiled optimal two-agent search behind the WDG edge weights of CBSH-RCT.

:func:`pair_search` is A* over the joint states ``(cell1, done1, cell2, done2, t)`` of two agents,
each under its own constraint table (the CBS node's constraint sets), and returns the optimal sum
of the two costs: exactly the optimum of the two-agent CBS instance that
:meth:`primal2.planners.cbsh.CBSSearch._pair_weight` otherwise solves with a small CBS.

The joint space is the one CBS searches. Each agent moves as in
:func:`primal2.planners.low_level._space_time_astar` (its vertex, edge and permanent constraints,
its finish window ``[min_finish, max_finish]``); two agents conflict as in
:func:`primal2.planners.low_level._find_conflicts` (same cell at the same time, or a swap):

- *stay*: an agent at its goal may finish there (``done``) where its single-agent search may
  (inside the finish window, its goal never constrained from then on), and holds the goal for
  ever; it may also pass through and finish later. Its cost is its finish time;
- *vanish*: an agent vanishes on its first arrival at its goal, which must lie inside the finish
  window (an earlier arrival is not a move), and blocks nothing from the next step on. Its cost
  is the arrival time (an agent that starts on its goal with ``min_finish > 0`` leaves it first,
  as its single-agent search does).

``g`` is the sum of the finish times of the done agents and the current time of the others, and
``h`` the sum over the others of ``togo(cell, t)``, the agent's exact remaining cost under its own
constraints, the other agent ignored (:func:`cost_to_go`: the earliest finish time of a path of
the agent alone that is at ``cell`` at ``t`` and has not finished, minus ``t``, by dynamic
programming backwards over time; ``INF`` where none finishes). Why the search is exact:

- *admissible*: the agent's part of any joint continuation is a path of the agent alone under the
  same constraints, so it finishes no earlier than ``t + togo``, and the other's likewise;
- *consistent*: a step of an unfinished agent to an allowed ``n`` adds 1 to ``g``, and
  ``togo(cell, t) <= 1 + togo(n, t + 1)``, since the minimum over the moves from ``(cell, t)``
  includes that move; an agent that finishes at ``t + 1`` had ``togo(cell, t) <= 1``. So ``f``
  never decreases along a joint path, and A* expands no state twice at a lower ``g``;
- *pruning*: a state where an unfinished agent has ``togo = INF`` has no completion at all (its
  own path cannot finish, whatever the other does), so dropping it loses no joint solution;
- *finite*: past ``t_cap`` (the last time any constraint or finish bound of either agent mentions,
  plus one: :func:`time_invariant_from`) the instance is time invariant (``togo``'s last row holds
  for every later time), so states that differ only in their time beyond it share one entry, and
  the one of lower ``g`` dominates (its future costs the same).

So A* pops a state where both are done at exactly the optimum, or exhausts the joint states
(``PAIR_NONE``: no joint solution); past ``max_expansions`` the smallest ``f`` still open is a
lower bound of the optimum (every optimal joint path has a state in the open list at its optimal
``g``, whose ``f`` is at most the optimum). This is the increasing-cost search of ICTS for two
agents in one pass: the joint states of ``f = c1 + c2 + delta`` (``c``: the single-agent optima)
pair single-agent states whose slacks ``t + togo - c`` add up to ``delta``, the nodes of the
MDDs of cost ``c1 + d1`` and ``c2 + d2`` over the splits ``d1 + d2 = delta``; A* keeps each once,
instead of once per split as ICTS's pairwise tests would. With
the plain distance as ``h`` the plateaus of an agent's own detours (its constraints make it
wait) were searched as well; ``togo`` removes them, but not those of the pair's interaction: two
agents that cross a corridor of length ``L`` head on search every way of waiting up to ``L``.
"""

from __future__ import annotations

import numba
import numpy as np

from primal2.planners.low_level import INF, _grow, _heap_pop, _heap_push

#: Status codes of :func:`pair_search`.
PAIR_FOUND, PAIR_NONE, PAIR_LIMIT = 0, 1, 2

_KEY_F = 1 << 24
_MASK24 = (1 << 24) - 1


@numba.njit(cache=True, nogil=True)
def _slot(keys, key):
    """The slot of ``key`` in the open-addressing table ``keys`` (-1: empty), or the empty slot
    where it goes (linear probing; the size is a power of two)."""
    mask = keys.shape[0] - 1
    i = (key * 0x9E3779B1) & mask
    while keys[i] != -1 and keys[i] != key:
        i = (i + 1) & mask
    return i


@numba.njit(cache=True, nogil=True)
def _rehash(keys, vals):
    """The table at twice the size."""
    nk = np.full(2 * keys.shape[0], -1, dtype=np.int64)
    nv = np.empty(2 * keys.shape[0], dtype=np.int64)
    for i in range(keys.shape[0]):
        if keys[i] != -1:
            j = _slot(nk, keys[i])
            nk[j] = keys[i]
            nv[j] = vals[i]
    return nk, nv


@numba.njit(cache=True, nogil=True)
def _goal_last(ct, goal):
    last = -1
    for t in range(ct.shape[0]):
        if ct[t, goal] & 1:
            last = t
    return last


@numba.njit(cache=True, nogil=True)
def _moves(nbr, togo, cell, t, ct, block_from, out):
    """The cells one agent may step to from ``(cell, t)`` (its single-agent move rules) from
    which it can still finish (``togo`` finite); their number, written to ``out``."""
    k = 0
    nt = t + 1
    t_ct = ct.shape[0]
    row = min(nt, togo.shape[0] - 1)
    for a in range(5):
        n = nbr[cell, a]
        if n < 0:
            continue
        if togo[row, n] >= INF:
            continue
        if t < t_ct and (ct[t, cell] & (2 << a)):
            continue
        if nt < t_ct and (ct[nt, n] & 1):
            continue
        if block_from[n] <= nt:
            continue
        out[k] = n
        k += 1
    return k


@numba.njit(cache=True, nogil=True)
def cost_to_go(nbr, goal, ct, block_from, min_finish, max_finish, stay):
    """The exact remaining cost of one agent under its constraints, per state (module docstring).

    Args:
        nbr: ``(C, 5)`` int64 neighbours (action 0: wait; -1: none).
        goal: the flat goal cell.
        ct: ``(T_k, C)`` uint8 constraint table, block_from: ``(C,)`` int64
            (:func:`primal2.planners.low_level._constraint_table`).
        min_finish, max_finish: the finish window (``max_finish = INF``: none).
        stay: classic semantics (hold the goal for ever) or vanish on arrival.

    Returns:
        ``togo (R, C)`` int64 with ``R = T + 1`` (``T``: :func:`time_invariant_from`): at row
        ``t < T``, the earliest finish time of a path that is at ``cell`` at ``t`` and has not
        finished before, minus ``t``; row ``T`` serves every ``t >= T`` (the instance is time
        invariant there). :data:`INF` where no such path finishes. At the goal under vanish, an
        arrival: 0 inside the finish window, else :data:`INF` (at ``t = 0``, an agent that
        starts there before its window leaves first).
    """
    num_cells = nbr.shape[0]
    t_ct = ct.shape[0]
    big = time_invariant_from(t_ct, min_finish, max_finish)
    togo = np.full((big + 1, num_cells), INF, dtype=np.int64)
    goal_last = _goal_last(ct, goal)
    free = block_from[goal] >= INF
    # Row `big`: a BFS to the goal over the cells never blocked for ever (every time bound lies
    # below `big`, so from there on only the permanent blocks remain), where the agent may still
    # finish at all (no latest finish, and under stay a goal never blocked).
    if max_finish >= INF and free:
        queue = np.empty(num_cells, dtype=np.int64)
        togo[big, goal] = 0
        queue[0] = goal
        head, tail = 0, 1
        while head < tail:
            v = queue[head]
            head += 1
            for a in range(1, 5):
                u = nbr[v, a]
                if u < 0 or togo[big, u] < INF or block_from[u] < INF:
                    continue
                togo[big, u] = togo[big, v] + 1
                queue[tail] = u
                tail += 1
    for t in range(big - 1, -1, -1):
        nt = t + 1
        for cell in range(num_cells):
            if nbr[cell, 0] < 0:
                continue
            best = INF
            ok = t >= min_finish and t <= max_finish
            if cell == goal:
                if stay:
                    if ok and t > goal_last and free:
                        best = t
                elif t > 0 or ok:
                    togo[t, cell] = 0 if ok else INF
                    continue
            for a in range(5):
                n = nbr[cell, a]
                if n < 0:
                    continue
                if t < t_ct and (ct[t, cell] & (2 << a)):
                    continue
                if nt < t_ct and (ct[nt, n] & 1):
                    continue
                if block_from[n] <= nt:
                    continue
                v = togo[nt, n]
                if v < INF and nt + v < best:
                    best = nt + v
            if best < INF:
                togo[t, cell] = best - t
    return togo


@numba.njit(cache=True, nogil=True)
def time_invariant_from(t_ct, min_finish, max_finish):
    """The time ``T`` from which an agent's instance no longer changes: past every row of its
    constraint table and every finish bound."""
    big = max(t_ct, min_finish + 1, 1)
    if max_finish < INF:
        big = max(big, max_finish + 1)
    return big


@numba.njit(cache=True, nogil=True)
def pair_search(
    nbr,
    stay,
    togo1,
    start1,
    goal1,
    ct1,
    block1,
    min1,
    max1,
    togo2,
    start2,
    goal2,
    ct2,
    block2,
    min2,
    max2,
    max_expansions,
):
    """The optimal sum of costs of two agents under their constraints (module docstring).

    Args:
        nbr: ``(C, 5)`` int64 neighbours (action 0: wait; -1: none).
        stay: classic semantics (hold the goal for ever) or vanish on arrival.
        togo1, togo2: ``(R_k, C)`` int64 each agent's :func:`cost_to_go`.
        start1, goal1, start2, goal2: flat cells.
        ct1, ct2: ``(T_k, C)`` uint8 constraint tables, block1, block2: ``(C,)`` int64 the time
            from which a cell is blocked for ever (:func:`primal2.planners.low_level._constraint_table`).
        min1, max1, min2, max2: each agent's finish window (``max = INF``: none).
        max_expansions: joint states expanded before giving up with a lower bound.

    Returns:
        ``(status, value, expanded)``: :data:`PAIR_FOUND` and the optimum, :data:`PAIR_NONE`
        (no joint solution; value :data:`INF`), or :data:`PAIR_LIMIT` and a lower bound.
    """
    num_cells = nbr.shape[0]
    last1 = _goal_last(ct1, goal1)
    last2 = _goal_last(ct2, goal2)
    free1 = block1[goal1] >= INF
    free2 = block2[goal2] >= INF
    t_cap = max(
        time_invariant_from(ct1.shape[0], min1, max1), time_invariant_from(ct2.shape[0], min2, max2)
    )
    r1 = togo1.shape[0] - 1
    r2 = togo2.shape[0] - 1
    span = t_cap + 1

    cap = 1024
    n_c1 = np.empty(cap, dtype=np.int64)
    n_c2 = np.empty(cap, dtype=np.int64)
    n_d = np.empty(cap, dtype=np.int64)  # bit 0: agent 1 done, bit 1: agent 2 done
    n_t = np.empty(cap, dtype=np.int64)
    n_g = np.empty(cap, dtype=np.int64)
    hk = np.empty(cap, dtype=np.int64)
    hv = np.empty(cap, dtype=np.int64)
    hs = 0
    nn = 0
    # Best g per joint state (time capped at t_cap), an open-addressing table: a typed dict
    # costs several times more per lookup in this loop.
    tk = np.full(4096, -1, dtype=np.int64)
    tv = np.empty(4096, dtype=np.int64)
    used = 0

    # Start states: each agent, where it starts on its goal, may (stay) or must (vanish) finish.
    if not _start_ok(start1, ct1, block1):
        return 1, INF, 0
    if not _start_ok(start2, ct2, block2) or start1 == start2:
        return 1, INF, 0
    opts1 = np.zeros(2, dtype=np.int64)
    opts2 = np.zeros(2, dtype=np.int64)
    k1 = _finish_options(start1 == goal1, 0, stay, min1, max1, last1, free1, opts1)
    k2 = _finish_options(start2 == goal2, 0, stay, min2, max2, last2, free2, opts2)
    for i in range(k1):
        for j in range(k2):
            d = opts1[i] | (opts2[j] << 1)
            f = (0 if d & 1 else togo1[0, start1]) + (0 if d & 2 else togo2[0, start2])
            if f >= INF:
                continue  # an unfinished agent that cannot finish from its start
            key = ((start1 * num_cells + start2) * 4 + d) * span
            i0 = _slot(tk, key)
            tk[i0] = key
            tv[i0] = 0
            used += 1
            n_c1[nn] = start1
            n_c2[nn] = start2
            n_d[nn] = d
            n_t[nn] = 0
            n_g[nn] = 0
            hs = _heap_push(hk, hv, hs, f * _KEY_F + _MASK24, nn)
            nn += 1

    m1 = np.empty(5, dtype=np.int64)
    m2 = np.empty(5, dtype=np.int64)
    expanded = 0
    while hs > 0:
        key0, nid, hs = _heap_pop(hk, hv, hs)
        f = key0 // _KEY_F
        c1, c2, d, t, g = n_c1[nid], n_c2[nid], n_d[nid], n_t[nid], n_g[nid]
        if d == 3:
            return 0, g, expanded
        skey = ((c1 * num_cells + c2) * 4 + d) * span + min(t, t_cap)
        if tv[_slot(tk, skey)] < g:
            continue  # stale
        if expanded >= max_expansions:
            return 2, f, expanded
        expanded += 1
        nt = t + 1
        # A done agent holds its goal (stay) or is gone (vanish); it stays put either way.
        if d & 1:
            k1 = 1
            m1[0] = c1
        else:
            k1 = _moves(nbr, togo1, c1, t, ct1, block1, m1)
        if d & 2:
            k2 = 1
            m2[0] = c2
        else:
            k2 = _moves(nbr, togo2, c2, t, ct2, block2, m2)
        gone1 = (not stay) and (d & 1) != 0
        gone2 = (not stay) and (d & 2) != 0
        for i in range(k1):
            n1 = m1[i]
            k1f = 1
            opts1[0] = d & 1
            if not d & 1:
                if n1 == goal1:
                    k1f = _finish_options(True, nt, stay, min1, max1, last1, free1, opts1)
                    if k1f == 0:
                        continue  # vanish: arrived outside its finish window
            for j in range(k2):
                n2 = m2[j]
                if not (gone1 or gone2) and n1 == n2:
                    continue  # vertex conflict
                if not (gone1 or gone2) and n1 == c2 and n2 == c1 and n1 != c1:
                    continue  # swap
                k2f = 1
                opts2[0] = (d >> 1) & 1
                if not d & 2:
                    if n2 == goal2:
                        k2f = _finish_options(True, nt, stay, min2, max2, last2, free2, opts2)
                        if k2f == 0:
                            continue
                for a in range(k1f):
                    for b in range(k2f):
                        nd = opts1[a] | (opts2[b] << 1)
                        ng = g + (0 if d & 1 else 1) + (0 if d & 2 else 1)
                        nf = ng
                        if not nd & 1:
                            nf += togo1[min(nt, r1), n1]
                        if not nd & 2:
                            nf += togo2[min(nt, r2), n2]
                        if nf >= INF:
                            continue
                        nkey = ((n1 * num_cells + n2) * 4 + nd) * span + min(nt, t_cap)
                        si = _slot(tk, nkey)
                        if tk[si] == nkey:
                            if tv[si] <= ng:
                                continue
                        else:
                            tk[si] = nkey
                            used += 1
                        tv[si] = ng
                        if 2 * used > tk.shape[0]:
                            tk, tv = _rehash(tk, tv)
                        if nn >= n_c1.shape[0]:
                            size = 2 * n_c1.shape[0]
                            n_c1 = _grow(n_c1, size)
                            n_c2 = _grow(n_c2, size)
                            n_d = _grow(n_d, size)
                            n_t = _grow(n_t, size)
                            n_g = _grow(n_g, size)
                        if hs >= hk.shape[0]:
                            size = 2 * hk.shape[0]
                            hk = _grow(hk, size)
                            hv = _grow(hv, size)
                        n_c1[nn] = n1
                        n_c2[nn] = n2
                        n_d[nn] = nd
                        n_t[nn] = nt
                        n_g[nn] = ng
                        # Ties go to the deeper state (larger g), as in the single-agent A*.
                        hs = _heap_push(hk, hv, hs, nf * _KEY_F + (_MASK24 - min(ng, _MASK24)), nn)
                        nn += 1
    return 1, INF, expanded


@numba.njit(cache=True, nogil=True)
def _start_ok(start, ct, block):
    if block[start] <= 0:
        return False
    return not (ct.shape[0] > 0 and (ct[0, start] & 1))


@numba.njit(cache=True, nogil=True)
def _finish_options(at_goal, t, stay, min_finish, max_finish, goal_last, goal_free, out):
    """The ``done`` flags an agent may take on arriving at ``t`` (``at_goal``: on its goal),
    written to ``out``; their number (0: the arrival is not allowed at all)."""
    if not at_goal:
        out[0] = 0
        return 1
    ok = t >= min_finish and t <= max_finish
    if stay:
        out[0] = 0
        if ok and t > goal_last and goal_free:
            out[1] = 1
            return 2
        return 1
    if ok:
        out[0] = 1
        return 1
    if t == 0:
        out[0] = 0  # on its goal at the start, before it may finish: it leaves first
        return 1
    return 0


def warm_up_pair() -> None:
    """Load (or compile) the kernels once, on a 1 x 3 corridor, with the argument types of a real
    call (and the distances from a set of cells of the rectangle reasoning's entries)."""
    from primal2.planners.low_level import SpaceTimeAStar, _distances_from_set
    from primal2.world.grid import Grid

    low = SpaceTimeAStar(Grid(np.zeros((1, 3), dtype=bool), name="warm-up"))
    ct = np.zeros((0, 3), dtype=np.uint8)
    block = np.full(3, INF, dtype=np.int64)
    _distances_from_set(low.nbr, np.array([0], dtype=np.int64), low.unreachable)
    for stay in (True, False):
        togo2 = cost_to_go(low.nbr, 2, ct, block, 0, INF, stay)
        togo0 = cost_to_go(low.nbr, 0, ct, block, 0, INF, stay)
        pair_search(
            low.nbr, stay, togo2, 0, 2, ct, block, 0, INF, togo0, 2, 0, ct, block, 0, INF, 100
        )
