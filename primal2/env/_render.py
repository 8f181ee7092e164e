"""Compiled observation kernels (numba), one pass over all agents.

:mod:`primal2.env.observation` documents the channels; these kernels fill them. They run in
parallel over agents (``prange``), so a team of 1024 renders in a few milliseconds; the numpy
version of the same gathers spent most of its time in temporaries of shape ``(N, F*F)``.
"""

from __future__ import annotations

import numba
import numpy as np

LIFELONG, ONESHOT, CLASSIC = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def _dilate(cur: np.ndarray, out: np.ndarray) -> None:
    s = cur.shape[0]
    for a in range(s):
        for b in range(s):
            v = cur[a, b]
            if a > 0:
                v = v or cur[a - 1, b]
            if a < s - 1:
                v = v or cur[a + 1, b]
            if b > 0:
                v = v or cur[a, b - 1]
            if b < s - 1:
                v = v or cur[a, b + 1]
            out[a, b] = v


@numba.njit(cache=True, nogil=True)
def _dense_rank(raw: np.ndarray, out: np.ndarray) -> None:
    """``out = rank(raw) / distinct`` for positive entries (dense rank from 1), else ``raw``.

    A counting pass over the value range when it is small (the usual case in an 11x11 view),
    else a sort.
    """
    m = raw.shape[0]
    vmin = np.iinfo(np.int64).max
    vmax = 0
    for q in range(m):
        v = raw[q]
        if v > 0:
            vmin = min(vmin, v)
            vmax = max(vmax, v)
    if vmax == 0:
        for q in range(m):
            out[q] = raw[q]
        return
    span = vmax - vmin + 1
    if span <= 16 * m:
        rank = np.zeros(span, dtype=np.int64)
        for q in range(m):
            if raw[q] > 0:
                rank[raw[q] - vmin] = 1
        distinct = 0
        for x in range(span):
            distinct += rank[x]
            rank[x] = distinct
        for q in range(m):
            v = raw[q]
            out[q] = rank[v - vmin] / distinct if v > 0 else v
        return
    srt = np.sort(raw)
    distinct = 0
    for q in range(m):
        if srt[q] > 0 and (distinct == 0 or srt[q] != srt[distinct - 1]):
            srt[distinct] = srt[q]
            distinct += 1
    for q in range(m):
        v = raw[q]
        out[q] = (np.searchsorted(srt[:distinct], v) + 1) / distinct if v > 0 else v


@numba.njit(cache=True, parallel=True)
def predict(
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
    """Single-agent A* predictions: ``out[i, t-1]`` is the ``(2k+1)^2`` window around agent ``i``
    of the cells it may occupy ``t`` steps ahead (all tied shortest-path successors).

    Args:
        positions: ``(N, 2)`` cells.
        active: ``(N,)`` bool.
        table: ``(R, H*W)`` distance table; ``slot_cur[i]`` the row of agent i's goal,
            ``slot_next[i]`` the row of its next goal (-1 if not needed).
        d_next_from_goal: ``(N,)`` distance from the current goal to the next one.
        mode: LIFELONG, ONESHOT or CLASSIC (what happens after an arrival).
        out: ``(N, k, 2k+1, 2k+1)`` bool, written in place.
    """
    n = positions.shape[0]
    s = 2 * k + 1
    for i in numba.prange(n):
        for t in range(k):
            for a in range(s):
                for b in range(s):
                    out[i, t, a, b] = False
        if not active[i]:
            continue
        r0 = positions[i, 0]
        c0 = positions[i, 1]
        dcur = np.full((s, s), -1, dtype=np.int64)
        dnxt = np.full((s, s), -1, dtype=np.int64)
        for a in range(s):
            for b in range(s):
                r = r0 + a - k
                c = c0 + b - k
                if 0 <= r < height and 0 <= c < width:
                    v = table[slot_cur[i], r * width + c]
                    dcur[a, b] = -1 if v == unreachable else v
                    if slot_next[i] >= 0:
                        v2 = table[slot_next[i], r * width + c]
                        dnxt[a, b] = -1 if v2 == unreachable else v2
        d0 = dcur[k, k]
        # Three fixed buffers, copied between steps: numba hoists array allocations out of
        # loops, so rebinding ``cur = nxt`` to a fresh array each step would alias them.
        cur = np.zeros((s, s), dtype=np.bool_)
        nxt = np.zeros((s, s), dtype=np.bool_)
        grow = np.zeros((s, s), dtype=np.bool_)
        cur[k, k] = True
        for t in range(1, k + 1):
            _dilate(cur, grow)
            nxt[:, :] = False
            anyset = False
            if d0 < 0:
                pass  # unreachable goal: predicted to stay
            elif t <= d0:
                for a in range(s):
                    for b in range(s):
                        if grow[a, b] and dcur[a, b] == d0 - t:
                            nxt[a, b] = True
                            anyset = True
            elif mode == LIFELONG and slot_next[i] >= 0:
                want = d_next_from_goal[i] - (t - d0)
                for a in range(s):
                    for b in range(s):
                        if grow[a, b] and dnxt[a, b] >= 0 and dnxt[a, b] == want:
                            nxt[a, b] = True
                            anyset = True
            elif mode == ONESHOT:
                anyset = True  # vanished: an empty set, and nothing more to predict
            if not anyset:
                nxt[:, :] = cur
            for a in range(s):
                for b in range(s):
                    out[i, t - 1, a, b] = nxt[a, b]
            cur[:, :] = nxt


@numba.njit(cache=True)
def count_predictions(
    positions: np.ndarray, pred: np.ndarray, height: int, width: int, counts: np.ndarray
) -> None:
    """Sum every agent's predictions into global ``counts (k, H*W)``."""
    n, k, s, _ = pred.shape
    r = (s - 1) // 2
    counts[:, :] = 0.0
    for i in range(n):
        for t in range(k):
            for a in range(s):
                for b in range(s):
                    if pred[i, t, a, b]:
                        counts[t, (positions[i, 0] + a - r) * width + positions[i, 1] + b - r] += (
                            1.0
                        )


@numba.njit(cache=True, parallel=True)
def render(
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
) -> None:
    """Fill ``out (N, C, F, F)`` (zeroed by the caller) for every active agent.

    ``slots`` holds the channel index of each family, -1 when absent, in the order agents,
    own_goal, others_goals, obstacles, path_length, blocking, delta_x, delta_y, predictions (the
    first of ``k`` consecutive channels). Maps are flat ``(H*W,)``; ``occupant`` holds agent ids
    (-1 free); ``counts (k, H*W)`` the global predictions and ``pred (N, k, s, s)`` each agent's
    own, which is subtracted.
    """
    n = positions.shape[0]
    f = out.shape[2]
    p = f // 2
    s_agents, s_own, s_others, s_obst = slots[0], slots[1], slots[2], slots[3]
    s_path, s_block, s_dx, s_dy, s_pred = slots[4], slots[5], slots[6], slots[7], slots[8]
    k = counts.shape[0] if s_pred >= 0 else 0
    sp = pred.shape[2]
    rp = (sp - 1) // 2
    for i in numba.prange(n):
        if not active[i]:
            continue
        r0 = positions[i, 0]
        c0 = positions[i, 1]
        raw = np.full(f * f, -1, dtype=np.int64)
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
                if s_path >= 0 and not obstacles[cell]:
                    v = table[goal_slot[i], cell]
                    if v != unreachable:
                        raw[a * f + b] = v
                for t in range(k):
                    out[i, s_pred + t, a, b] = counts[t, cell]
        if s_own >= 0:
            gr = goals[i, 0] - r0 + p
            gc = goals[i, 1] - c0 + p
            if 0 <= gr < f and 0 <= gc < f:
                out[i, s_own, gr, gc] = 1.0
        if s_path >= 0:
            ranked = np.empty(f * f, dtype=np.float64)
            _dense_rank(raw, ranked)
            for a in range(f):
                for b in range(f):
                    out[i, s_path, a, b] = ranked[a * f + b]
        for t in range(k):
            for a in range(sp):
                for b in range(sp):
                    if pred[i, t, a, b]:
                        out[i, s_pred + t, a - rp + p, b - rp + p] -= 1.0
        if (s_block >= 0 or s_dx >= 0 or s_dy >= 0) and radius > 0:
            own = corridor_id[r0 * width + c0]
            sz = 2 * radius + 1
            dist = np.full((sz, sz), -1, dtype=np.int64)
            qa = np.empty(sz * sz, dtype=np.int64)
            qb = np.empty(sz * sz, dtype=np.int64)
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
