"""The corridor conventions: the blocking map and the valid-action masks (the paper's Sec. V-A-1).

Valid actions of an active agent always exclude moves into walls and off the map. The rules, each
switchable (``conventions.*`` in the config), add:

- ``no_following``: no move into a cell another agent holds now (the original's rule, on by
  default). Switched off, following an agent into the cell it leaves is valid, as the env allows.
- ``no_return``: no move back to the cell occupied one step ago (the paper's action-space rule,
  Sec. IV-B). Inside a corridor ``no_reversing``, when on, replaces it; with ``no_reversing`` off
  it holds inside corridors too (as in the original's valid actions without conventions), so an
  agent turns back there only after a wait. Staying is always valid outside corridors.
- ``corridor_blocking``: no entering a corridor at an endpoint whose blocking value is 1, that is,
  while an agent inside moves toward that endpoint (or is on it, or has not moved yet).
- ``no_reversing``: inside a corridor, no move back to the previous cell, and no waiting unless
  nothing else is possible; the tip of a dead end may turn back. At an endpoint, an agent leaving
  the corridor may also wait there, and one that has just entered may still step back out.

- ``reverse_in_deadlock``: the exception the paper states with ``no_reversing``, "unless there
  is a deadlock" (the original's code has none: its agents never reverse inside a corridor). A
  *queue* is a run of contiguous agents inside one corridor all heading the same way. Two kinds
  of deadlock are found (:func:`deadlocked`), and in each one queue yields:

  - *head-on*: the front of a queue faces the front of a queue heading the other way. The
    shorter queue yields (on a tie, the one heading to endpoint B; in a dead end, the one heading
    to the tip).
  - *jammed decision point*: an agent on a decision point may only wait (every way out is taken,
    blocked or its way back), while queues inside the two-ended corridors around it wait to leave
    onto its cell. The shortest of those queues yields (on a tie, the lowest corridor id).

  The agents of a yielding queue may reverse, and since waiting inside a corridor is valid only
  when nothing else is (for a yielding agent on an endpoint too), they turn back as soon as the
  cell behind them is free. Without this exception such agents wait forever.

Inactive (vanished one-shot) agents may only stay.

The rules are compiled per-agent loops (numba): they run at every step of every episode, where
the numpy version of the same masks spent its time in dozens of small temporaries.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

from primal2.world.corridors import corridors

if TYPE_CHECKING:
    from primal2.env.config import ConventionsConfig
    from primal2.env.state import State
    from primal2.world.grid import Grid


def _last_flat(grid: Grid, state: State) -> np.ndarray:
    """``(N,)`` int64 flat last cells, -1 before the first move."""
    last = state.last_cells
    return np.where(last[:, 0] >= 0, grid.flat(np.maximum(last, 0)), -1)


@numba.njit(cache=True, nogil=True)
def _headings(
    cells: np.ndarray,
    last: np.ndarray,
    active: np.ndarray,
    corridor_id: np.ndarray,
    index: np.ndarray,
    length: np.ndarray,
    two_ended: np.ndarray,
    cid: np.ndarray,
    toward_a: np.ndarray,
    toward_b: np.ndarray,
) -> None:
    """Fill ``cid``, ``toward_a``, ``toward_b`` ``(N,)`` (see :func:`corridor_headings`)."""
    for i in range(cells.shape[0]):
        c = cells[i]
        k = corridor_id[c] if active[i] else -1
        cid[i] = k
        toward_a[i] = False
        toward_b[i] = False
        if k < 0:
            continue
        lc = last[i]
        if lc < 0:  # not moved since it was placed: both ways, as in the original
            toward_a[i] = True
            toward_b[i] = True
        elif corridor_id[lc] == k:
            toward_b[i] = index[lc] < index[c]
            toward_a[i] = index[lc] > index[c]
        else:
            # Entered from outside: at endpoint A it heads to B, at endpoint B to A. The
            # endpoint, not the decision point, tells which: both ends of a loop may open onto
            # the same decision point.
            toward_b[i] = index[c] == 0
            toward_a[i] = two_ended[k] and index[c] == length[k] - 1


def corridor_headings(grid: Grid, state: State) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each agent inside a corridor is heading.

    Returns:
        ``(corridor, toward_a, toward_b)``, each ``(N,)``: the corridor of each active agent (-1
        outside), and whether it moves toward endpoint A / B. An agent with no known direction (it
        has not moved since it was placed) counts as heading both ways, as in the original.
    """
    cor = corridors(grid)
    n = state.num_agents
    cid = np.empty(n, dtype=np.int32)
    toward_a = np.empty(n, dtype=bool)
    toward_b = np.empty(n, dtype=bool)
    _headings(
        grid.flat(state.positions),
        _last_flat(grid, state),
        state.active,
        cor.corridor_id.ravel(),
        cor.index.ravel(),
        cor.length,
        cor.endpoint_b[:, 0] >= 0,
        cid,
        toward_a,
        toward_b,
    )
    return cid, toward_a, toward_b


@numba.njit(cache=True, nogil=True)
def _blocking(
    cells: np.ndarray,
    cid: np.ndarray,
    toward_a: np.ndarray,
    toward_b: np.ndarray,
    index: np.ndarray,
    length: np.ndarray,
    dead_end: np.ndarray,
    endpoint_a: np.ndarray,
    endpoint_b: np.ndarray,
    out: np.ndarray,
) -> None:
    """Mark in ``out (H*W,)`` the endpoints that agents inside corridors block."""
    for i in range(cells.shape[0]):
        k = cid[i]
        if k < 0:
            continue
        idx = index[cells[i]]
        if toward_a[i] or idx == 0 or dead_end[k]:
            if endpoint_a[k] >= 0:
                out[endpoint_a[k]] = True
        if not dead_end[k] and (toward_b[i] or idx == length[k] - 1):
            if endpoint_b[k] >= 0:
                out[endpoint_b[k]] = True


def blocking_map(grid: Grid, state: State) -> np.ndarray:
    """The blocking map, ``(H, W)`` bool, nonzero only at corridor endpoints.

    An endpoint is blocked when an agent inside its corridor moves toward it, stands on it, or has
    no known direction yet. The endpoint of a dead end is blocked when any agent is inside.
    """
    cor = corridors(grid)
    out = np.zeros(grid.num_cells, dtype=bool)
    if cor.num_corridors == 0:
        return out.reshape(grid.shape)
    cid, toward_a, toward_b = corridor_headings(grid, state)
    ea, eb = cor.endpoint_a, cor.endpoint_b
    _blocking(
        grid.flat(state.positions),
        cid,
        toward_a,
        toward_b,
        cor.index.ravel(),
        cor.length,
        cor.dead_end,
        np.where(ea[:, 0] >= 0, grid.flat(np.maximum(ea, 0)), -1),
        np.where(eb[:, 0] >= 0, grid.flat(np.maximum(eb, 0)), -1),
        out,
    )
    return out.reshape(grid.shape)


@numba.njit(cache=True, nogil=True)
def _queue(
    start: int,
    step: int,
    heading_b: bool,
    k: int,
    at: np.ndarray,
    ccells: np.ndarray,
    offsets: np.ndarray,
    toward_a: np.ndarray,
    toward_b: np.ndarray,
) -> int:
    """Length of the run of contiguous agents from index ``start`` of corridor ``k``, stepping by
    ``step``, that all head strictly one way (to B if ``heading_b``, else to A)."""
    n = 0
    j = start
    length = offsets[k + 1] - offsets[k]
    while 0 <= j < length:
        a = at[ccells[offsets[k] + j]]
        if a < 0 or toward_a[a] == toward_b[a] or toward_b[a] != heading_b:
            break
        n += 1
        j += step
    return n


@numba.njit(cache=True, nogil=True)
def _deadlocked(
    cells: np.ndarray,
    cid: np.ndarray,
    toward_a: np.ndarray,
    toward_b: np.ndarray,
    index: np.ndarray,
    ccells: np.ndarray,
    offsets: np.ndarray,
    dead_end: np.ndarray,
    at: np.ndarray,
    out: np.ndarray,
) -> None:
    """Mark in ``out (N,)`` the agents of head-on queues that yield (see :func:`deadlocked`);
    ``at (H*W,)`` is the agent inside a corridor on each cell, -1 elsewhere."""
    for i in range(cells.shape[0]):
        k = cid[i]
        if k < 0 or toward_a[i] == toward_b[i]:
            continue
        b = toward_b[i]
        step = 1 if b else -1
        j = index[cells[i]]
        # the front of my queue, then the queue that faces it
        front = j + step * (_queue(j, step, b, k, at, ccells, offsets, toward_a, toward_b) - 1)
        facing = _queue(front + step, step, not b, k, at, ccells, offsets, toward_a, toward_b)
        if facing == 0:
            continue
        if dead_end[k]:
            yields = b  # heading to the tip: the queue that can get out
        else:
            mine = _queue(front, -step, b, k, at, ccells, offsets, toward_a, toward_b)
            yields = mine < facing or (mine == facing and b)
        if yields:
            out[i] = True


@numba.njit(cache=True, nogil=True)
def _jammed(
    neighbors: np.ndarray,
    active: np.ndarray,
    mask: np.ndarray,
    cells: np.ndarray,
    cid: np.ndarray,
    toward_a: np.ndarray,
    toward_b: np.ndarray,
    index: np.ndarray,
    ccells: np.ndarray,
    offsets: np.ndarray,
    dead_end: np.ndarray,
    at: np.ndarray,
    out: np.ndarray,
) -> None:
    """Mark in ``out (N,)`` the queues that yield to a jammed decision point (see
    :func:`deadlocked`); ``at (H*W,)`` is the agent inside a corridor on each cell, -1 elsewhere."""
    n = cells.shape[0]
    for x in range(n):
        if not active[x] or cid[x] >= 0:
            continue
        if mask[x, 1] or mask[x, 2] or mask[x, 3] or mask[x, 4]:
            continue
        best = n + 1
        best_k = -1
        best_start = 0
        best_step = 0
        for a in range(1, 5):
            t = neighbors[cells[x], a]
            if t < 0 or at[t] < 0:
                continue
            j = at[t]
            k = cid[j]
            if toward_a[j] == toward_b[j] or dead_end[k]:
                continue
            idx = index[t]
            if toward_a[j] and idx == 0:
                step = 1
            elif toward_b[j] and idx == offsets[k + 1] - offsets[k] - 1:
                step = -1
            else:
                continue  # on the endpoint but heading inward
            q = _queue(idx, step, toward_b[j], k, at, ccells, offsets, toward_a, toward_b)
            if q < best or (q == best and k < best_k):
                best, best_k, best_start, best_step = q, k, idx, step
        for m in range(best if best_k >= 0 else 0):
            out[at[ccells[offsets[best_k] + best_start + m * best_step]]] = True


def deadlocked(
    grid: Grid,
    state: State,
    mask: np.ndarray | None = None,
    headings: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """``(N,)`` bool: the agents of ``reverse_in_deadlock`` that may turn back in their corridor.

    Two queues meet head-on when the front agent of contiguous agents heading to one endpoint faces
    an agent heading to the other; the shorter queue (on a tie, the one heading to B) yields. In
    a dead end the queue heading to the tip always yields: it is the one that can get out.
    Agents with no known direction (not moved since placed) are in neither queue.

    Given the ``(N, 5)`` masks ``mask`` of that rule, a second kind is found too: an agent on a
    decision point that may only wait, while queues inside the two-ended corridors around it wait
    to leave onto its cell. The shortest of those queues (on a tie, the lowest corridor id) yields
    and leaves by the far end. (A queue in a dead end has no far end; it does not yield.)

    Args:
        grid: the world.
        state: the current state.
        mask: ``(N, 5)`` the valid-action masks with the head-on queues already exempt, or None
            for the head-on kind only.
        headings: :func:`corridor_headings` of ``state``, if already computed.

    Returns:
        ``(N,)`` bool, True for the agents of the yielding queues.
    """
    cor = corridors(grid)
    out = np.zeros(state.num_agents, dtype=bool)
    if cor.num_corridors == 0 or state.num_agents == 0:
        return out
    args = _queue_args(grid, state, headings)
    _deadlocked(*args, out)
    if mask is not None:
        _jammed(grid.neighbors, state.active, mask, *args, out)
    return out


def _queue_args(
    grid: Grid, state: State, headings: tuple[np.ndarray, np.ndarray, np.ndarray] | None
) -> tuple:
    """The arguments the queue kernels share: agent cells, headings, corridor layout, and the
    ``(H*W,)`` index of the agent inside a corridor on each cell (-1 elsewhere)."""
    cor = corridors(grid)
    cid, toward_a, toward_b = headings or corridor_headings(grid, state)
    cells = grid.flat(state.positions)
    at = np.full(grid.num_cells, -1, dtype=np.int64)
    inside = np.flatnonzero(cid >= 0)
    at[cells[inside]] = inside
    index = cor.index.ravel()
    ccells = grid.flat(cor.cells)
    return cells, cid, toward_a, toward_b, index, ccells, cor.offsets, cor.dead_end, at


@numba.njit(cache=True, nogil=True)
def _valid(
    neighbors: np.ndarray,
    cells: np.ndarray,
    prev: np.ndarray,
    last: np.ndarray,
    active: np.ndarray,
    corridor_id: np.ndarray,
    is_tip: np.ndarray,
    is_endpoint: np.ndarray,
    blocking: np.ndarray,
    no_return: bool,
    corridor_blocking: bool,
    no_reversing: bool,
    no_following: bool,
    may_reverse: np.ndarray,
    occupied: np.ndarray,
    mask: np.ndarray,
) -> None:
    """Fill ``mask (N, 5)``; ``occupied (H*W,)`` is scratch space."""
    n = cells.shape[0]
    occupied[:] = False
    for i in range(n):
        if active[i]:
            occupied[cells[i]] = True
    for i in range(n):
        mask[i, 0] = True
        for a in range(1, 5):
            mask[i, a] = False
        if not active[i]:
            continue
        c = cells[i]
        k = corridor_id[c]
        inside = k >= 0
        for a in range(1, 5):
            t = neighbors[c, a]
            if t < 0 or (no_following and occupied[t]):
                continue
            if no_return and not (no_reversing and inside) and t == prev[i]:
                continue
            if corridor_blocking and blocking[t] and corridor_id[t] >= 0 and corridor_id[t] != k:
                continue  # entering another corridor at a blocked endpoint
            mask[i, a] = True
        if no_reversing and inside:
            lc = last[i]
            leaving = is_endpoint[c] and lc >= 0 and corridor_id[lc] == k
            if ((not is_endpoint[c] and not is_tip[c]) or leaving) and not may_reverse[i]:
                for a in range(1, 5):
                    if neighbors[c, a] == lc:
                        mask[i, a] = False
            if not leaving or may_reverse[i]:  # waiting inside only when nothing else is possible
                mask[i, 0] = not (mask[i, 1] or mask[i, 2] or mask[i, 3] or mask[i, 4])


def valid_actions(
    grid: Grid,
    state: State,
    conventions: ConventionsConfig,
    blocking: np.ndarray | None = None,
) -> np.ndarray:
    """The valid-action masks of all agents.

    Args:
        grid: the world.
        state: the current state.
        conventions: which conventions apply.
        blocking: the ``(H, W)`` blocking map, if already computed for ``state``.

    Returns:
        ``(N, 5)`` bool, indexed by action (0 stay, 1 up, 2 down, 3 left, 4 right).
    """
    if conventions.corridor_blocking and blocking is None:
        blocking = blocking_map(grid, state)
    if blocking is None:
        blocking = np.zeros(grid.shape, dtype=bool)
    unlock = bool(conventions.no_reversing and conventions.reverse_in_deadlock)
    if not unlock or corridors(grid).num_corridors == 0:
        return _masks(grid, state, conventions, blocking, np.zeros(state.num_agents, dtype=bool))
    args = _queue_args(grid, state, None)
    yields = np.zeros(state.num_agents, dtype=bool)
    _deadlocked(*args, yields)
    mask = _masks(grid, state, conventions, blocking, yields)
    head_on = yields.copy()
    _jammed(grid.neighbors, state.active, mask, *args, yields)
    if (yields & ~head_on).any():
        mask = _masks(grid, state, conventions, blocking, yields)
    return mask


def _masks(
    grid: Grid,
    state: State,
    conventions: ConventionsConfig,
    blocking: np.ndarray,
    may_reverse: np.ndarray,
) -> np.ndarray:
    """``(N, 5)`` the masks of :func:`valid_actions`, with ``may_reverse (N,)`` exempt from the
    no-reversing rule."""
    cor = corridors(grid)
    mask = np.empty((state.num_agents, 5), dtype=bool)
    _valid(
        grid.neighbors,
        grid.flat(state.positions),
        grid.flat(state.prev_positions),
        _last_flat(grid, state),
        state.active,
        cor.corridor_id.ravel(),
        cor.is_tip.ravel(),
        cor.is_endpoint.ravel(),
        blocking.ravel(),
        bool(conventions.no_return),
        bool(conventions.corridor_blocking),
        bool(conventions.no_reversing),
        bool(conventions.no_following),
        may_reverse,
        np.empty(grid.num_cells, dtype=bool),
        mask,
    )
    return mask
