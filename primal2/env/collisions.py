"""Vectorized resolution of a joint move.

Rules, applied to all agents at once:

1. A move into a wall or off the map stays put.
2. Two agents that would swap cells both stay.
3. Movers contesting one cell: the lowest id wins, the rest stay.
4. Chains: a mover whose target cell is held by an agent that ends up staying also stays; this is
   resolved to a fixpoint, so a blocked head stops the whole queue behind it.
5. Following into a cell vacated in the same step is legal, and so are rotations of three or more
   agents around a cycle.

Every mover that ends up staying has collided (the -2 reward goes to movers only).

The chain rule is a reachability question on a functional graph (each mover points at the agent in
its target cell), answered with pointer doubling in ``O(N log N)`` vectorized work.
"""

from __future__ import annotations

import numpy as np


def resolve_moves(
    move_table: np.ndarray,
    cells: np.ndarray,
    actions: np.ndarray,
    active: np.ndarray,
    num_cells: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Resolve one joint move.

    Args:
        move_table: ``(H*W, 5)`` where each action leads (``Grid.move_table``).
        cells: ``(N,)`` int64 flat current cells.
        actions: ``(N,)`` int64 actions in 0..4.
        active: ``(N,)`` bool; inactive agents neither move nor occupy cells.
        num_cells: ``H * W``.

    Returns:
        ``(new_cells, collided)``: ``(N,)`` int64 flat cells after the move, and ``(N,)`` bool
        True for agents that tried to move and stayed.
    """
    n = cells.size
    ids = np.arange(n)
    target = move_table[cells, actions]
    target = np.where(active, target, cells)
    moving = target != cells
    tried = active & (actions != 0)

    occupant = np.full(num_cells, -1, dtype=np.int64)
    occupant[cells[active]] = ids[active]

    fail = ~moving  # stayers (and wall bumps) stay
    movers = ids[moving]
    if movers.size:
        # Contest: the first (lowest id) mover per target cell wins.
        _, first = np.unique(target[movers], return_index=True)
        winner = np.zeros(n, dtype=bool)
        winner[movers[first]] = True
        fail |= moving & ~winner
        # Swap: the agent in my target cell wants my cell.
        ahead = np.where(moving, occupant[target], -1)
        has_ahead = ahead >= 0
        swap = np.zeros(n, dtype=bool)
        swap[has_ahead] = moving[ahead[has_ahead]] & (target[ahead[has_ahead]] == cells[has_ahead])
        fail |= swap
        # Chains: fail if anything along my pointer path fails.
        ptr = np.where(moving & ~fail, ahead, -1)
        # After k rounds each agent has seen 2**k agents of its path: log2(N) + 1 rounds cover any
        # chain; cycles (rotations) never reach a failure and keep pointing around the cycle.
        for _ in range(int(np.ceil(np.log2(n + 1))) + 1):
            has = ptr >= 0
            if not has.any():
                break
            p = ptr[has]
            new_fail = fail.copy()
            new_fail[has] |= fail[p]
            new_ptr = np.full(n, -1, dtype=np.int64)
            new_ptr[has] = ptr[p]
            # Drop pointers that already know they fail, or that cycle back to themselves.
            new_ptr[new_fail | (new_ptr == ids)] = -1
            fail, ptr = new_fail, new_ptr
    new_cells = np.where(fail, cells, target)
    collided = tried & (new_cells == cells)
    return new_cells, collided
