"""The corridor conventions: the blocking map and the valid-action masks (the paper's Sec. V-A-1).

Valid actions of an active agent always exclude moves into walls, off the map, and into cells held
by other agents. The conventions, each switchable (``conventions.*`` in the config), add:

- ``no_return``: outside corridors, no move back to the cell occupied one step ago. Staying is
  always valid there.
- ``corridor_blocking``: no entering a corridor at an endpoint whose blocking value is 1, that is,
  while an agent inside moves toward that endpoint (or is on it, or has not moved yet).
- ``no_reversing``: inside a corridor, no move back to the previous cell, and no waiting unless
  nothing else is possible; the tip of a dead end may turn back. At an endpoint, an agent leaving
  the corridor may also wait there, and one that has just entered may still step back out.

Inactive (vanished one-shot) agents may only stay.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from primal2.config import ConventionsConfig
    from primal2.env.state import State
    from primal2.world.grid import Grid


def corridor_headings(grid: Grid, state: State) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each agent inside a corridor is heading.

    Returns:
        ``(corridor, toward_a, toward_b)``, each ``(N,)``: the corridor of each active agent (-1
        outside), and whether it moves toward endpoint A / B. An agent with no known direction (it
        has not moved since it was placed) counts as heading both ways, as in the original.
    """
    cor = grid.corridors
    pos = state.positions
    cid = np.where(state.active, cor.corridor_id[pos[:, 0], pos[:, 1]], -1)
    idx = cor.index[pos[:, 0], pos[:, 1]]
    last = state.last_cells
    known = last[:, 0] >= 0
    lr, lc = np.where(known, last[:, 0], 0), np.where(known, last[:, 1], 0)
    last_cid = np.where(known, cor.corridor_id[lr, lc], -1)
    last_idx = cor.index[lr, lc]
    inside = cid >= 0
    same = inside & known & (last_cid == cid)
    toward_b = same & (last_idx < idx)
    toward_a = same & (last_idx > idx)
    # Entered from outside: at endpoint A (heading to B) or at endpoint B. The endpoint, not the
    # decision point, tells which: both ends of a loop may open onto the same decision point.
    entered = inside & known & ~same
    ci = np.maximum(cid, 0)
    from_a = entered & (idx == 0)
    from_b = entered & (idx == cor.length[ci] - 1) & (cor.endpoint_b[ci, 0] >= 0)
    toward_b |= from_a
    toward_a |= from_b
    unknown = inside & ~known
    toward_a |= unknown
    toward_b |= unknown
    return cid, toward_a, toward_b


def blocking_map(grid: Grid, state: State) -> np.ndarray:
    """The blocking map, ``(H, W)`` bool, nonzero only at corridor endpoints.

    An endpoint is blocked when an agent inside its corridor moves toward it, stands on it, or has
    no known direction yet. The endpoint of a dead end is blocked when any agent is inside.
    """
    cor = grid.corridors
    out = np.zeros(grid.shape, dtype=bool)
    if cor.num_corridors == 0:
        return out
    cid, toward_a, toward_b = corridor_headings(grid, state)
    inside = cid >= 0
    pos = state.positions
    idx = cor.index[pos[:, 0], pos[:, 1]]
    length = cor.length[np.maximum(cid, 0)]
    dead = cor.dead_end[np.maximum(cid, 0)]
    block_a = np.zeros(cor.num_corridors, dtype=bool)
    block_b = np.zeros(cor.num_corridors, dtype=bool)
    hit_a = inside & (toward_a | (idx == 0) | dead)
    hit_b = inside & (toward_b | (idx == length - 1)) & ~dead
    block_a[cid[hit_a]] = True
    block_b[cid[hit_b]] = True
    a_ok = cor.endpoint_a[:, 0] >= 0
    b_ok = cor.endpoint_b[:, 0] >= 0
    ea, eb = cor.endpoint_a, cor.endpoint_b
    out[ea[a_ok, 0], ea[a_ok, 1]] |= block_a[a_ok]
    # A single-cell corridor has A == B: combine rather than overwrite.
    np.logical_or.at(out, (eb[b_ok, 0], eb[b_ok, 1]), block_b[b_ok])
    return out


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
    n = state.num_agents
    cor = grid.corridors
    cells = grid.flat(state.positions)
    active = state.active
    nbr = grid.neighbors[cells]  # (N, 5); column 0 is the cell itself
    occupied = np.zeros(grid.num_cells, dtype=bool)
    occupied[cells[active]] = True
    moves = (nbr[:, 1:] >= 0) & ~occupied[np.maximum(nbr[:, 1:], 0)]  # (N, 4)
    stay = np.ones(n, dtype=bool)

    cid_flat = cor.corridor_id.ravel()
    cid = cid_flat[cells]
    inside = cid >= 0

    outside_rules = ~inside if conventions.no_reversing else np.ones(n, dtype=bool)
    if conventions.no_return:
        prev = grid.flat(state.prev_positions)
        moves &= ~(outside_rules[:, None] & (nbr[:, 1:] == prev[:, None]))
    if conventions.corridor_blocking:
        if blocking is None:
            blocking = blocking_map(grid, state)
        tgt = np.maximum(nbr[:, 1:], 0)
        entering = (nbr[:, 1:] >= 0) & (cid_flat[tgt] >= 0) & (cid_flat[tgt] != cid[:, None])
        moves &= ~(entering & blocking.ravel()[tgt])

    if conventions.no_reversing and inside.any():
        last = state.last_cells
        known = last[:, 0] >= 0
        last_flat = np.where(known, grid.flat(np.maximum(last, 0)), -1)
        back = nbr[:, 1:] == last_flat[:, None]
        tip = cor.is_tip.ravel()[cells]
        at_end = cor.is_endpoint.ravel()[cells]
        leaving = at_end & known & (cid_flat[np.maximum(last_flat, 0)] == cid)
        interior = inside & ~at_end
        no_back = (interior & ~tip) | (inside & leaving)
        moves &= ~(no_back[:, None] & back)
        # Waiting inside a corridor only when nothing else is possible, except when leaving.
        must_move = inside & ~leaving
        stay = np.where(must_move, ~moves.any(axis=1), stay)

    mask = np.empty((n, 5), dtype=bool)
    mask[:, 0] = stay
    mask[:, 1:] = moves
    mask[~active] = False
    mask[~active, 0] = True
    return mask
