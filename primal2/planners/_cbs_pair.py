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
``h`` the sum over the others of ``max(distance to the goal, lb - t)``, where ``lb`` is a lower
bound of the agent's own cost (its single-agent optimum under its constraints): admissible, since
no path of the agent finishes before either, and consistent, since each step adds 1 per
unfinished agent to ``g`` and takes at most 1 per agent off ``h``. Past ``t_cap`` (the last
time any constraint or finish bound mentions, plus one) the instance is time-invariant, so states
that differ only in their time beyond it share one entry, and the one of lower ``g`` dominates
(its future costs the same): the state space is finite and the search ends. A* then pops a state
where both are done at the optimum; past ``max_expansions`` the smallest ``f`` still open is a
lower bound of it (every optimal joint path has a state in the open list at its optimal ``g``,
whose ``f`` is at most the optimum).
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
def _moves(nbr, h, unreachable, cell, t, ct, block_from, max_finish, out):
    """The cells one agent may step to from ``(cell, t)`` (its single-agent move rules); their
    number, written to ``out``."""
    k = 0
    nt = t + 1
    t_ct = ct.shape[0]
    for a in range(5):
        n = nbr[cell, a]
        if n < 0:
            continue
        hn = h[n]
        if hn >= unreachable or nt + hn > max_finish:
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
def pair_search(
    nbr,
    unreachable,
    stay,
    h1,
    start1,
    goal1,
    ct1,
    block1,
    min1,
    max1,
    lb1,
    h2,
    start2,
    goal2,
    ct2,
    block2,
    min2,
    max2,
    lb2,
    max_expansions,
):
    """The optimal sum of costs of two agents under their constraints (module docstring).

    Args:
        nbr: ``(C, 5)`` int64 neighbours (action 0: wait; -1: none).
        unreachable: the distance value of cells that cannot reach a goal.
        stay: classic semantics (hold the goal for ever) or vanish on arrival.
        h1, h2: ``(C,)`` int64 distances to each agent's goal.
        start1, goal1, start2, goal2: flat cells.
        ct1, ct2: ``(T_k, C)`` uint8 constraint tables, block1, block2: ``(C,)`` int64 the time
            from which a cell is blocked for ever (:func:`primal2.planners.low_level._constraint_table`).
        min1, max1, min2, max2: each agent's finish window (``max = INF``: none).
        lb1, lb2: lower bounds of each agent's own cost (its single-agent optimum under its
            constraints, or 0).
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
    t_cap = max(ct1.shape[0], ct2.shape[0], min1 + 1, min2 + 1, 1)
    if max1 < INF:
        t_cap = max(t_cap, max1 + 1)
    if max2 < INF:
        t_cap = max(t_cap, max2 + 1)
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
    if not _start_ok(h1, unreachable, start1, ct1, block1):
        return 1, INF, 0
    if not _start_ok(h2, unreachable, start2, ct2, block2) or start1 == start2:
        return 1, INF, 0
    opts1 = np.zeros(2, dtype=np.int64)
    opts2 = np.zeros(2, dtype=np.int64)
    k1 = _finish_options(start1 == goal1, 0, stay, min1, max1, last1, free1, opts1)
    k2 = _finish_options(start2 == goal2, 0, stay, min2, max2, last2, free2, opts2)
    for i in range(k1):
        for j in range(k2):
            d = opts1[i] | (opts2[j] << 1)
            f = (0 if d & 1 else max(h1[start1], lb1)) + (0 if d & 2 else max(h2[start2], lb2))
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
            k1 = _moves(nbr, h1, unreachable, c1, t, ct1, block1, max1, m1)
        if d & 2:
            k2 = 1
            m2[0] = c2
        else:
            k2 = _moves(nbr, h2, unreachable, c2, t, ct2, block2, max2, m2)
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
                            nf += max(h1[n1], lb1 - nt)
                        if not nd & 2:
                            nf += max(h2[n2], lb2 - nt)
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
def _start_ok(h, unreachable, start, ct, block):
    if h[start] >= unreachable or block[start] <= 0:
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
    """Load (or compile) the kernel once, on a 1 x 3 corridor, with the argument types of a real
    call (the distance fields' dtype included)."""
    from primal2.planners.low_level import SpaceTimeAStar
    from primal2.world.grid import Grid

    low = SpaceTimeAStar(Grid(np.zeros((1, 3), dtype=bool), name="warm-up"))
    ct = np.zeros((0, 3), dtype=np.uint8)
    block = np.full(3, INF, dtype=np.int64)
    h0, h2 = low.heuristic(0), low.heuristic(2)
    for stay in (True, False):
        pair_search(
            low.nbr,
            low.unreachable,
            stay,
            h2,
            0,
            2,
            ct,
            block,
            0,
            INF,
            0,
            h0,
            2,
            0,
            ct,
            block,
            0,
            INF,
            0,
            100,
        )
