"""Compiled observation kernels (numba), one pass over a range of agents.

:mod:`primal2.env.observation` documents the channels; these kernels fill them, a team of 1024
in a few milliseconds (the numpy version of the same gathers spent most of its time in
temporaries of shape ``(N, F*F)``). Each kernel fills the agents ``lo <= i < hi`` and releases the
GIL, so larger teams render on several Python threads at once (how many:
``observation.RENDER_THREADS`` and ``observation.PARALLEL_MIN_AGENTS``). They are serial kernels,
not ``parallel=True`` ones: numba's parallel pass tripled their compile time on a first run (19 s
instead of 6 s of CPU on this project's 2-core machine) for a feature most runs leave off.
Predictions are short lists of flat cells per agent and step, not windows.
"""

from __future__ import annotations

import numba
import numpy as np

LIFELONG, ONESHOT, CLASSIC = 0, 1, 2


#: Agents per work item of a threaded render: small enough to balance the threads, large enough
#: that a call's set-up (its scratch buffers) is spread over many agents.
CHUNK = 64


@numba.njit(cache=True, nogil=True)
def _dense_rank(raw: np.ndarray, out: np.ndarray, scratch: np.ndarray) -> None:
    """``out = rank(raw) / distinct`` for positive entries (dense rank from 1), else ``raw``.

    Args:
        raw: ``(F, F)`` int64 distances (-1 where none, 0 at the goal).
        out: ``(F, F)`` float32 destination.
        scratch: int64 work space of at least ``F * F``; a counting pass over the value range is
            used when the range fits in it (the usual case in an 11x11 view), else a sort.
    """
    f = raw.shape[0]
    vmin = np.iinfo(np.int64).max
    vmax = 0
    for a in range(f):
        for b in range(f):
            v = raw[a, b]
            if v > 0:
                vmin = min(vmin, v)
                vmax = max(vmax, v)
    if vmax == 0:
        for a in range(f):
            for b in range(f):
                out[a, b] = raw[a, b]
        return
    span = vmax - vmin + 1
    if span <= scratch.shape[0]:
        rank = scratch[:span]
        rank[:] = 0
        for a in range(f):
            for b in range(f):
                if raw[a, b] > 0:
                    rank[raw[a, b] - vmin] = 1
        distinct = 0
        for x in range(span):
            distinct += rank[x]
            rank[x] = distinct
        inv = 1.0 / distinct
        for a in range(f):
            for b in range(f):
                v = raw[a, b]
                out[a, b] = rank[v - vmin] * inv if v > 0 else v
        return
    # A wide range (cells that are near in the view but far apart around walls): the distinct
    # values, kept sorted by insertion (at most F*F of them), then a binary search for each rank.
    # Written out rather than np.sort / np.searchsorted, whose compiled versions took most of
    # this kernel's compile time.
    srt = scratch[: f * f]
    distinct = 0
    for a in range(f):
        for b in range(f):
            v = raw[a, b]
            if v <= 0:
                continue
            q = distinct
            while q > 0 and srt[q - 1] > v:
                q -= 1
            if q > 0 and srt[q - 1] == v:
                continue
            for u in range(distinct, q, -1):
                srt[u] = srt[u - 1]
            srt[q] = v
            distinct += 1
    for a in range(f):
        for b in range(f):
            v = raw[a, b]
            if v <= 0:
                out[a, b] = v
                continue
            left, right = 0, distinct - 1
            while left < right:
                mid = (left + right) // 2
                if srt[mid] < v:
                    left = mid + 1
                else:
                    right = mid
            out[a, b] = (left + 1) / distinct


def max_predicted_cells(k: int) -> int:
    """An upper bound on the cells predicted for one agent at one step ``t <= k``.

    They lie within ``t`` moves of the agent with the parity of ``t`` (or repeat an earlier
    step's set), so ``(k + 1) ** 2`` bounds them.
    """
    return (k + 1) ** 2


@numba.njit(cache=True, nogil=True)
def predict(
    lo: int,
    hi: int,
    positions: np.ndarray,
    active: np.ndarray,
    table: np.ndarray,
    slot_cur: np.ndarray,
    slot_next: np.ndarray,
    d_next_from_goal: np.ndarray,
    unreachable: int,
    height: int,
    width: int,
    k: int,
    mode: int,
    out: np.ndarray,
) -> None:
    """Single-agent A* predictions: ``out[i, t-1]`` lists the flat cells agent ``i`` may occupy
    ``t`` steps ahead (all tied shortest-path successors), padded with -1.

    Args:
        lo, hi: the agents ``lo <= i < hi`` are predicted (the rest of ``out`` is untouched).
        positions: ``(N, 2)`` cells.
        active: ``(N,)`` bool.
        table: ``(R, H*W)`` distance table; ``slot_cur[i]`` the row of agent i's goal,
            ``slot_next[i]`` the row of its next goal (-1 if not needed).
        d_next_from_goal: ``(N,)`` distance from the current goal to the next one.
        mode: LIFELONG, ONESHOT or CLASSIC (what happens after an arrival).
        out: ``(N, k, M)`` int64 with ``M >= max_predicted_cells(k)``, written in place.
    """
    m = out.shape[2]
    cur = np.empty(m, dtype=np.int64)
    nxt = np.empty(m, dtype=np.int64)
    for i in range(lo, hi):
        for t in range(k):
            for q in range(m):
                out[i, t, q] = -1
        if not active[i]:
            continue
        start = positions[i, 0] * width + positions[i, 1]
        v = table[slot_cur[i], start]
        d0 = -1 if v == unreachable else np.int64(v)
        cur[0] = start
        ncur = 1
        for t in range(1, k + 1):
            row = -1
            want = -1
            if d0 < 0:
                pass  # unreachable goal: predicted to stay
            elif t <= d0:
                row = slot_cur[i]
                want = d0 - t
            elif mode == LIFELONG and slot_next[i] >= 0:
                row = slot_next[i]
                want = d_next_from_goal[i] - (t - d0)
            elif mode == ONESHOT:
                break  # vanished on arrival: nothing more to predict
            nn = 0
            if row >= 0 and want >= 0:
                for q in range(ncur):
                    r, c = cur[q] // width, cur[q] % width
                    for j in range(4):
                        rr = r + (j == 1) - (j == 0)
                        cc = c + (j == 3) - (j == 2)
                        if rr < 0 or rr >= height or cc < 0 or cc >= width:
                            continue
                        cell = rr * width + cc
                        if table[row, cell] != want:
                            continue
                        seen = False
                        for u in range(nn):
                            if nxt[u] == cell:
                                seen = True
                                break
                        if not seen:
                            nxt[nn] = cell
                            nn += 1
            if nn == 0:  # no successor (arrived in classic mode, or nothing known): stay
                for q in range(ncur):
                    nxt[q] = cur[q]
                nn = ncur
            for q in range(nn):
                out[i, t - 1, q] = nxt[q]
                cur[q] = nxt[q]
            ncur = nn


@numba.njit(cache=True)
def count_predictions(pred: np.ndarray, counts: np.ndarray) -> None:
    """Sum every agent's predicted cells ``pred (N, k, M)`` into global ``counts (H*W, k)``."""
    n, k, m = pred.shape
    counts[:, :] = 0.0
    for i in range(n):
        for t in range(k):
            for q in range(m):
                c = pred[i, t, q]
                if c < 0:
                    break
                counts[c, t] += 1.0


@numba.njit(cache=True, nogil=True)
def render(
    lo: int,
    hi: int,
    out: np.ndarray,
    positions: np.ndarray,
    goals: np.ndarray,
    active: np.ndarray,
    slots: np.ndarray,
    height: int,
    width: int,
    occupant: np.ndarray,
    obstacles: np.ndarray,
    table: np.ndarray,
    goal_slot: np.ndarray,
    unreachable: int,
    corridor_id: np.ndarray,
    endpoint: np.ndarray,
    delta_x: np.ndarray,
    delta_y: np.ndarray,
    blocking: np.ndarray,
    radius: int,
    counts: np.ndarray,
    pred: np.ndarray,
    visible_only: bool,
) -> None:
    """Fill ``out (N, C, F, F)`` (zeroed by the caller) for every active agent ``lo <= i < hi``.

    ``slots`` holds the channel index of each family, -1 when absent, in the order agents,
    own_goal, others_goals, obstacles, path_length, blocking, delta_x, delta_y, predictions (the
    first of ``k`` consecutive channels). Maps are flat ``(H*W,)``; ``occupant`` holds agent ids
    (-1 free); ``pred (N, k, M)`` every agent's predicted cells (-1 padded). The prediction maps
    read ``counts (H*W, k)``, the global predictions, less the agent's own; with
    ``visible_only`` they sum instead the predictions of the other agents in the view (``counts``
    is unused).
    """
    f = out.shape[2]
    p = f // 2
    s_agents, s_own, s_others, s_obst = slots[0], slots[1], slots[2], slots[3]
    s_path, s_block, s_dx, s_dy, s_pred = slots[4], slots[5], slots[6], slots[7], slots[8]
    k = pred.shape[1] if s_pred >= 0 else 0
    mp = pred.shape[2]
    sz = 2 * radius + 1
    raw = np.empty((f, f), dtype=np.int64)
    scratch = np.empty(16 * f * f, dtype=np.int64)
    dist = np.empty((sz, sz), dtype=np.int64)
    qa = np.empty(sz * sz, dtype=np.int64)
    qb = np.empty(sz * sz, dtype=np.int64)
    for i in range(lo, hi):
        if not active[i]:
            continue
        r0 = positions[i, 0]
        c0 = positions[i, 1]
        raw[:] = -1
        for a in range(f):
            for b in range(f):
                r = r0 + a - p
                c = c0 + b - p
                inside = 0 <= r < height and 0 <= c < width
                if not inside:
                    if s_obst >= 0:
                        out[i, s_obst, a, b] = 1.0
                    continue
                cell = r * width + c
                if s_obst >= 0 and obstacles[cell]:
                    out[i, s_obst, a, b] = 1.0
                j = occupant[cell]
                if j >= 0:
                    if s_agents >= 0:
                        out[i, s_agents, a, b] = 1.0
                    if s_others >= 0 and j != i:
                        gr = min(max(goals[j, 0] - r0, -p), p) + p
                        gc = min(max(goals[j, 1] - c0, -p), p) + p
                        out[i, s_others, gr, gc] = 1.0
                    if visible_only and j != i:
                        # A neighbour in view: its predicted cells that fall in the view.
                        for t in range(k):
                            for q in range(mp):
                                pc = pred[j, t, q]
                                if pc < 0:
                                    break
                                pa = pc // width - r0 + p
                                pb = pc % width - c0 + p
                                if 0 <= pa < f and 0 <= pb < f:
                                    out[i, s_pred + t, pa, pb] += 1.0
                if s_path >= 0 and not obstacles[cell]:
                    v = table[goal_slot[i], cell]
                    if v != unreachable:
                        raw[a, b] = v
                if not visible_only:
                    for t in range(k):
                        cnt = counts[cell, t]
                        if cnt != 0.0:
                            out[i, s_pred + t, a, b] = cnt
        if s_own >= 0:
            gr = goals[i, 0] - r0 + p
            gc = goals[i, 1] - c0 + p
            if 0 <= gr < f and 0 <= gc < f:
                out[i, s_own, gr, gc] = 1.0
        if s_path >= 0:
            _dense_rank(raw, out[i, s_path], scratch)
        for t in range(0 if visible_only else k):  # the global counts include its own
            for q in range(mp):
                cell = pred[i, t, q]
                if cell < 0:
                    break
                out[i, s_pred + t, cell // width - r0 + p, cell % width - c0 + p] -= 1.0
        if (s_block >= 0 or s_dx >= 0 or s_dy >= 0) and radius > 0:
            own = corridor_id[r0 * width + c0]
            dist[:, :] = -1
            dist[radius, radius] = 0
            qa[0] = radius
            qb[0] = radius
            head, tail = 0, 1
            while head < tail:
                a0, b0 = qa[head], qb[head]
                head += 1
                if dist[a0, b0] == radius:
                    continue
                for da, db in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    a1, b1 = a0 + da, b0 + db
                    if a1 < 0 or a1 >= sz or b1 < 0 or b1 >= sz or dist[a1, b1] >= 0:
                        continue
                    r = r0 + a1 - radius
                    c = c0 + b1 - radius
                    if not (0 <= r < height and 0 <= c < width) or obstacles[r * width + c]:
                        continue
                    dist[a1, b1] = dist[a0, b0] + 1
                    qa[tail] = a1
                    qb[tail] = b1
                    tail += 1
            for q in range(1, tail):
                a1, b1 = qa[q], qb[q]
                cell = (r0 + a1 - radius) * width + (c0 + b1 - radius)
                if not endpoint[cell] or corridor_id[cell] == own:
                    continue
                oa, ob = a1 - radius + p, b1 - radius + p
                if oa < 0 or oa >= f or ob < 0 or ob >= f:
                    continue
                if s_block >= 0:
                    out[i, s_block, oa, ob] = 1.0 if blocking[cell] else 0.0
                if s_dx >= 0:
                    out[i, s_dx, oa, ob] = delta_x[cell]
                if s_dy >= 0:
                    out[i, s_dy, oa, ob] = delta_y[cell]
