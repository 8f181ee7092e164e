"""The corridor conventions: the blocking map and the valid-action masks (the paper's Sec. V-A-1).

Valid actions of an active agent always exclude moves into walls and off the map. The rules, each
switchable (``conventions.*`` in the config), add:

- ``no_following``: no move into a cell another agent holds now (the original's rule, on by
  default). Switched off, following an agent into the cell it leaves is valid, as the env allows.
- ``no_return``: outside corridors, no move back to the cell occupied one step ago. Staying is
  always valid there.
- ``corridor_blocking``: no entering a corridor at an endpoint whose blocking value is 1, that is,
  while an agent inside moves toward that endpoint (or is on it, or has not moved yet).
- ``no_reversing``: inside a corridor, no move back to the previous cell, and no waiting unless
  nothing else is possible; the tip of a dead end may turn back. At an endpoint, an agent leaving
  the corridor may also wait there, and one that has just entered may still step back out.

Inactive (vanished one-shot) agents may only stay.

The rules are compiled per-agent loops (numba): they run at every step of every episode, where
the numpy version of the same masks spent its time in dozens of small temporaries.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

if TYPE_CHECKING:
    from primal2.config import ConventionsConfig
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
    cor = grid.corridors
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
    cor = grid.corridors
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
            if (not is_endpoint[c] and not is_tip[c]) or leaving:
                for a in range(1, 5):
                    if neighbors[c, a] == lc:
                        mask[i, a] = False
            if not leaving:  # waiting inside only when nothing else is possible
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
    cor = grid.corridors
    if conventions.corridor_blocking and blocking is None:
        blocking = blocking_map(grid, state)
    if blocking is None:
        blocking = np.zeros(grid.shape, dtype=bool)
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
        bool(getattr(conventions, "no_following", True)),
        np.empty(grid.num_cells, dtype=bool),
        mask,
    )
    return mask
