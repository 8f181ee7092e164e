"""Safe-interval path planning (SIPP, Phillips & Likhachev 2011) for one window of PBS.

Windowed PBS (:mod:`primal2.planners.pbs`) replans one agent at a time against the windowed
paths of the agents above it. A space-time A* over a dense reservation table costs a
``(w + 1, H * W)`` table per search, however few agents the table holds. Here the paths of every
agent live in one index, :class:`WindowPaths`, which lists the agents at each ``(t, cell)``.
Each search reads its constraints from that index through a boolean mask of the agents above
the planning agent, so no table is ever built.

The search is SIPP. A state is a cell and a *safe interval*: a maximal run of times within the
window at which no higher agent stands on the cell and the number of other agents there (the
conflict avoidance count) stays the same. The interval is named by its first time step. Each
state keeps its earliest arrival, since waiting in a safe interval is always allowed. A move
into a neighbour's interval departs at the earliest time that is neither a vertex nor a swap
conflict with a higher agent. The semantics are those of the windowed space-time A* of
:mod:`primal2.planners.low_level`, and the costs are equal (tests/test_sipp.py):

- collisions with higher agents are avoided for ``t <= w``. A path that has not finished by
  ``w`` ends there, and costs ``w + h(cell at w)`` (the BFS distance field beyond the window);
- *vanish*: the first arrival at the goal ends the path, and costs its time;
- *stay*: an arrival at the goal ends the path once no higher agent uses the goal until ``w``.

Ties between paths of equal cost go to the one with the fewest conflicts with the other agents
(those neither above nor the agent itself), then to the deeper one. This tie-break is exact
within an interval, but only one arrival per interval is kept unless a later arrival has fewer
conflicts after waiting is counted, so it is a heuristic across intervals (as in RHCR).
"""

from __future__ import annotations

import numba
import numpy as np

from primal2.planners.low_level import (
    FOUND,
    NO_PATH,
    SearchResult,
    SpaceTimeAStar,
    StampedScratch,
    _grow,
    _heap_pop,
    _heap_push,
)

_KEY_F = 1 << 40
_KEY_C = 1 << 20
_MASK20 = (1 << 20) - 1


# ------------------------------------------------------------------------------------ index
@numba.njit(cache=True, nogil=True)
def _index_add(head, nxt, paths, a):
    """Put agent ``a``'s row of ``paths (N, w + 1)`` into the linked lists: ``head ((w + 1) *
    C,)`` holds the first agent at ``(t, cell)`` (-1: none), ``nxt (N * (w + 1),)`` the next."""
    steps = paths.shape[1]
    num_cells = head.shape[0] // steps
    for t in range(steps):
        c = paths[a, t]
        if c < 0:
            continue
        s = t * num_cells + c
        nxt[a * steps + t] = head[s]
        head[s] = a


@numba.njit(cache=True, nogil=True)
def _index_drop(head, nxt, paths, a):
    """Take agent ``a``'s row of ``paths`` out of the linked lists (the inverse of
    :func:`_index_add`, before the row changes)."""
    steps = paths.shape[1]
    num_cells = head.shape[0] // steps
    for t in range(steps):
        c = paths[a, t]
        if c < 0:
            continue
        s = t * num_cells + c
        if head[s] == a:
            head[s] = nxt[a * steps + t]
            continue
        b = head[s]
        while b >= 0:
            nb = nxt[b * steps + t]
            if nb == a:
                nxt[b * steps + t] = nxt[a * steps + t]
                break
            b = nb


@numba.njit(cache=True, nogil=True)
def _status(head, nxt, steps, num_cells, above, agent, t, c, soft):
    """-1 if an agent of ``above`` is at ``(t, c)``, else how many other agents are there
    (0 unless ``soft``)."""
    b = head[t * num_cells + c]
    k = 0
    while b >= 0:
        if above[b]:
            return -1
        if b != agent:
            k += 1
        b = nxt[b * steps + t]
    return k if soft else 0


@numba.njit(cache=True, nogil=True)
def _interval_start(head, nxt, steps, num_cells, above, agent, t, c, soft, st):
    """The first time of the safe interval of ``c`` that holds ``t`` (status ``st``)."""
    while t > 0 and _status(head, nxt, steps, num_cells, above, agent, t - 1, c, soft) == st:
        t -= 1
    return t


@numba.njit(cache=True, nogil=True)
def _interval_end(head, nxt, steps, num_cells, above, agent, t, c, soft, st):
    """The last time (at most ``w = steps - 1``) of the safe interval of ``c`` that holds ``t``."""
    while (
        t < steps - 1 and _status(head, nxt, steps, num_cells, above, agent, t + 1, c, soft) == st
    ):
        t += 1
    return t


@numba.njit(cache=True, nogil=True)
def _swap(head, nxt, paths, above, agent, t, c, n, want_above):
    """Whether an agent (of ``above`` if ``want_above``, else another one outside it) moves
    ``n -> c`` while ``agent`` moves ``c -> n``, departing at ``t``."""
    steps = paths.shape[1]
    num_cells = head.shape[0] // steps
    b = head[t * num_cells + n]
    while b >= 0:
        if b != agent and above[b] == want_above and paths[b, t + 1] == c:
            return True
        b = nxt[b * steps + t]
    return False


@numba.njit(cache=True, nogil=True)
def _obeys(head, nxt, paths, above, agent):
    """Whether ``agent``'s row of ``paths`` avoids every cell and move of the ``above`` agents."""
    steps = paths.shape[1]
    num_cells = head.shape[0] // steps
    p = paths[agent]
    for t in range(steps):
        c = p[t]
        if c < 0:
            return True
        if _status(head, nxt, steps, num_cells, above, agent, t, c, False) < 0:
            return False
        if t + 1 < steps and p[t + 1] >= 0 and p[t + 1] != c:
            if _swap(head, nxt, paths, above, agent, t, c, p[t + 1], True):
                return False
    return True


# ------------------------------------------------------------------------------------ SIPP
@numba.njit(cache=True, nogil=True)
def _sipp(
    nbr, h, unreachable, start, goal, stay, head, nxt, paths, above, agent, soft, stamp, best_g,
    best_c, gen,
):  # fmt: skip
    """SIPP over the window of ``paths (N, w + 1)`` (see the module docstring).

    Args:
        head, nxt: the index of ``paths`` (:func:`_index_add`).
        above: ``(N,)`` bool, the agents whose cells and moves are forbidden.
        agent: the planning agent's row (never counted as a conflict).
        soft: break ties by conflicts with the agents outside ``above``.
        stamp, best_g, best_c: a workspace of ``(w + 1) * C`` entries; ``gen`` marks this call.

    Returns:
        ``(status, path, conflicts, expanded)``: ``path (T + 1,)`` flat cells, ``T <= w``.
    """
    steps = paths.shape[1]
    w = steps - 1
    num_cells = nbr.shape[0]
    empty = np.zeros(0, dtype=np.int64)
    if h[start] >= unreachable:
        return NO_PATH, empty, 0, 0
    s0 = _status(head, nxt, steps, num_cells, above, agent, 0, start, soft)
    if s0 < 0:
        return NO_PATH, empty, 0, 0
    # The last time a higher agent is on the goal, and the conflicts on the goal after each t
    # (a stay-path holds the goal to the end of the window).
    goal_last = -1
    fut = np.zeros(steps + 1, dtype=np.int64)
    for t in range(w, -1, -1):
        sg = _status(head, nxt, steps, num_cells, above, agent, t, goal, soft)
        if sg < 0:
            if goal_last < 0:
                goal_last = t
            sg = 0
        fut[t] = fut[t + 1] + sg
    if start == goal and (not stay or goal_last < 0):
        path = np.full(1, start, dtype=np.int64)
        return FOUND, path, s0 + (fut[1] if stay else 0), 0

    cap = 256
    n_cell = np.empty(cap, dtype=np.int64)
    n_g = np.empty(cap, dtype=np.int64)
    n_lo = np.empty(cap, dtype=np.int64)
    n_c = np.empty(cap, dtype=np.int64)
    n_par = np.empty(cap, dtype=np.int64)
    n_term = np.empty(cap, dtype=np.bool_)
    hk = np.empty(cap, dtype=np.int64)
    hv = np.empty(cap, dtype=np.int64)
    n_cell[0] = start
    n_g[0] = 0
    n_lo[0] = 0
    n_c[0] = s0
    n_par[0] = -1
    n_term[0] = False
    nn = 1
    hs = _heap_push(hk, hv, 0, h[start] * _KEY_F + min(s0, _MASK20) * _KEY_C + _MASK20, 0)
    stamp[start] = gen  # the interval of the start begins at t = 0
    best_g[start] = 0
    best_c[start] = s0
    # Successors of one expansion: cell, arrival, conflicts, interval start (-1: terminal), f.
    sc = np.empty((5 * steps + 1, 5), dtype=np.int64)

    expanded = 0
    while hs > 0:
        _, nid, hs = _heap_pop(hk, hv, hs)
        cell = n_cell[nid]
        g = n_g[nid]
        c = n_c[nid]
        if n_term[nid]:
            path = np.empty(g + 1, dtype=np.int64)
            k = nid
            while k >= 0:
                p = n_par[k]
                if p >= 0:
                    for t in range(n_g[p], n_g[k]):
                        path[t] = n_cell[p]
                path[n_g[k]] = n_cell[k]
                k = p
            return FOUND, path, c, expanded
        st = _status(head, nxt, steps, num_cells, above, agent, g, cell, soft)
        s = n_lo[nid] * num_cells + cell
        if best_g[s] < g or (best_g[s] == g and best_c[s] < c):
            if best_c[s] + st * (g - best_g[s]) <= c:
                continue  # an earlier arrival waits here for no more conflicts
        expanded += 1
        hi = _interval_end(head, nxt, steps, num_cells, above, agent, g, cell, soft, st)
        m = 0
        # Waiting: to the end of the window inside this interval, or into the next one.
        if hi >= w:
            sc[m, 0], sc[m, 1], sc[m, 2], sc[m, 3] = cell, w, c + st * (w - g), -1
            sc[m, 4] = w + h[cell]
            m += 1
        else:
            sn = _status(head, nxt, steps, num_cells, above, agent, hi + 1, cell, soft)
            if sn >= 0:
                nc = c + st * (hi - g) + sn
                sc[m, 0], sc[m, 1], sc[m, 2], sc[m, 3] = cell, hi + 1, nc, hi + 1
                m += 1
        # Moves: every departure time within this interval, into each interval of the neighbour.
        for a in range(1, 5):
            n = nbr[cell, a]
            if n < 0 or h[n] >= unreachable:
                continue
            last = -1
            for d in range(g, min(hi, w - 1) + 1):
                ta = d + 1
                sn = _status(head, nxt, steps, num_cells, above, agent, ta, n, soft)
                if sn < 0 or _swap(head, nxt, paths, above, agent, d, cell, n, True):
                    continue
                ln = _interval_start(head, nxt, steps, num_cells, above, agent, ta, n, soft, sn)
                if not soft and ln == last:
                    continue  # an earlier departure reaches this interval earlier
                last = ln
                nc = c + st * (d - g) + sn
                if soft and _swap(head, nxt, paths, above, agent, d, cell, n, False):
                    nc += 1
                sc[m, 0], sc[m, 1], sc[m, 2], sc[m, 3] = n, ta, nc, ln
                m += 1
        for i in range(m):
            n, ta, nc, ln = sc[i, 0], sc[i, 1], sc[i, 2], sc[i, 3]
            term = ln < 0
            f = sc[i, 4] if term else ta + h[n]
            if n == goal and (not stay or ta > goal_last):
                term = True
                f = ta
                if stay:
                    nc += fut[ta + 1]
            elif ta >= w:
                term = True
                f = w + h[n]
            if not term:
                ns = ln * num_cells + n
                if stamp[ns] == gen:
                    bg, bc = best_g[ns], best_c[ns]
                    sn = _status(head, nxt, steps, num_cells, above, agent, ta, n, soft)
                    if bg <= ta and bc + sn * (ta - bg) <= nc:
                        continue
                    if ta <= bg and nc <= bc:
                        best_g[ns] = ta
                        best_c[ns] = nc
                else:
                    stamp[ns] = gen
                    best_g[ns] = ta
                    best_c[ns] = nc
            if nn >= n_cell.shape[0]:
                size = 2 * n_cell.shape[0]
                n_cell = _grow(n_cell, size)
                n_g = _grow(n_g, size)
                n_lo = _grow(n_lo, size)
                n_c = _grow(n_c, size)
                n_par = _grow(n_par, size)
                n_term = _grow(n_term, size)
                hk = _grow(hk, size)
                hv = _grow(hv, size)
            n_cell[nn] = n
            n_g[nn] = ta
            n_lo[nn] = ln
            n_c[nn] = nc
            n_par[nn] = nid
            n_term[nn] = term
            key = f * _KEY_F + min(nc, _MASK20) * _KEY_C + (_MASK20 - min(ta, _MASK20))
            hs = _heap_push(hk, hv, hs, key, nn)
            nn += 1
    return NO_PATH, empty, 0, expanded


# ------------------------------------------------------------------------------------ Python
class WindowPaths:
    """The windowed paths of every agent ``(N, w + 1)`` (-1 where an agent is absent) and the
    index of who stands where, kept in step with every row change.

    Args:
        paths: the initial rows (copied).
        num_cells: cells of the world.
    """

    def __init__(self, paths: np.ndarray, num_cells: int):
        self.paths = np.array(paths, dtype=np.int64)
        n, steps = self.paths.shape
        self.num_cells = int(num_cells)
        self.head = np.full(steps * self.num_cells, -1, dtype=np.int64)
        self.nxt = np.full(n * steps, -1, dtype=np.int64)
        for a in range(n):
            _index_add(self.head, self.nxt, self.paths, a)

    def set(self, agent: int, row: np.ndarray) -> None:
        """Replace ``agent``'s row ``(w + 1,)``."""
        _index_drop(self.head, self.nxt, self.paths, agent)
        self.paths[agent] = row
        _index_add(self.head, self.nxt, self.paths, agent)

    def reset(self, paths: np.ndarray) -> None:
        """Replace every row (only the rows that differ are re-indexed)."""
        diff = np.flatnonzero((self.paths != paths).any(axis=1))
        for a in diff.tolist():
            self.set(a, paths[a])

    def obeys(self, agent: int, above: np.ndarray) -> bool:
        """Whether ``agent``'s row avoids every cell and move of the ``above (N,)`` agents."""
        return bool(_obeys(self.head, self.nxt, self.paths, above, int(agent)))


class WindowSIPP:
    """SIPP for windowed PBS on one grid, with a reusable workspace.

    Args:
        low: the grid's space-time A*, whose distance fields are the heuristic.
    """

    def __init__(self, low: SpaceTimeAStar):
        self.low = low
        self.nbr = low.nbr
        self._scratch = StampedScratch()
        self.searches = 0
        self.expanded = 0

    def search(
        self,
        wp: WindowPaths,
        agent: int,
        start: int,
        goal: int,
        stay: bool,
        above: np.ndarray,
        soft: bool = True,
    ) -> SearchResult:
        """A shortest windowed path for ``agent`` from ``start`` to ``goal`` (flat cells) that
        avoids the cells and moves of the ``above (N,)`` bool agents in ``wp``.

        Returns:
            a :class:`SearchResult` whose cost is the arrival time, or ``w + h(path[w])``.
        """
        scratch = self._scratch
        scratch.next_search(wp.head.size)
        h = self.low.heuristic(int(goal))
        status, path, conflicts, expanded = _sipp(
            self.nbr, h, self.low.unreachable, int(start), int(goal), bool(stay), wp.head, wp.nxt,
            wp.paths, above, int(agent), bool(soft), scratch.stamp, scratch.best, scratch.cost,
            scratch.gen,
        )  # fmt: skip
        self.searches += 1
        self.expanded += int(expanded)
        cost = 0
        w = wp.paths.shape[1] - 1
        if status == FOUND:
            cost = path.size - 1
            if path.size - 1 >= w and path[-1] != goal:
                cost = w + int(h[path[-1]])
        return SearchResult(int(status), path, cost, int(conflicts), int(expanded))


def warm_up_sipp() -> None:
    """Compile (or load) the kernels on a 2 x 3 world."""
    from primal2.world.grid import Grid

    grid = Grid(np.zeros((2, 3), dtype=bool), name="warm-up")
    low = SpaceTimeAStar(grid)
    wp = WindowPaths(np.array([[2, 1, 1], [3, 4, 5]]), grid.num_cells)
    sipp = WindowSIPP(low)
    above = np.array([True, False])
    for stay in (True, False):
        sipp.search(wp, 1, 0, 5, stay, above)
    wp.obeys(1, above)
    wp.set(1, np.array([3, 3, 4]))
