"""Compiled PIBT step (numba): priority inheritance with backtracking over flat arrays.

One call plans one joint move for every active agent (Okumura et al., "Priority Inheritance with
Backtracking for Iterative Multi-agent Path Finding"). The recursion of the paper's ``PIBT(a_i,
a_j)`` runs on an explicit stack, so a chain of thousands of agents cannot overflow anything.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _sorted_candidates(
    i: int,
    cell: int,
    neighbors: np.ndarray,
    table: np.ndarray,
    slot: int,
    parent_slot: int,
    occ_now: np.ndarray,
    noise: np.ndarray,
    allowed: np.ndarray,
    preference: np.ndarray,
    cand: np.ndarray,
    keys: np.ndarray,
    weight: float = 0.0,
) -> int:
    """Write agent ``i``'s candidate cells (own cell and free neighbours whose action is
    ``allowed``) into ``cand[i]``, best first: lowest ``distance to its goal + weight *
    preference`` (``preference`` is all zeros for plain PIBT, a learned policy's ``-log pi`` for
    the shield); then, for an agent pushed by a parent (``parent_slot`` >= 0, the table row of the
    parent's goal), the cell farthest from the parent's goal, which steps out of the parent's way
    (into a side pocket rather than ahead of it along a corridor); then a cell nobody stands on
    now; then the lowest ``preference``; then ``noise``. With ``weight = inf``: lowest
    ``preference`` first, then the shortest distance, then the same. ``keys`` is ``(5, 5)``
    float64 scratch. Returns the number of candidates."""
    m = 0
    for a in range(5):
        u = neighbors[cell, a]
        if u < 0 or not allowed[i, a]:
            continue
        d = np.float64(table[slot, u])
        q = -np.float64(table[parent_slot, u]) if parent_slot >= 0 else 0.0
        o = 1.0 if occ_now[u] >= 0 else 0.0
        r = noise[i, a]
        # The sort keys (f, k1, k2, k3, r). All-zero preferences rank as plain PIBT, by
        # (distance, q, o, noise), whatever the weight.
        if weight == np.inf:
            f, k1, k2, k3 = preference[i, a], d, q, o
        else:
            f, k1, k2, k3 = d + weight * preference[i, a], q, o, preference[i, a]
        # Insertion into the sorted prefix (at most five entries).
        j = m
        while j > 0:
            pf, p1, p2 = keys[0, j - 1], keys[1, j - 1], keys[2, j - 1]
            p3, pr = keys[3, j - 1], keys[4, j - 1]
            if (pf, p1, p2, p3, pr) <= (f, k1, k2, k3, r):
                break
            keys[0, j], keys[1, j], keys[2, j], keys[3, j], keys[4, j] = pf, p1, p2, p3, pr
            cand[i, j] = cand[i, j - 1]
            j -= 1
        keys[0, j], keys[1, j], keys[2, j], keys[3, j], keys[4, j] = f, k1, k2, k3, r
        cand[i, j] = u
        m += 1
    return m


@numba.njit(cache=True, nogil=True)
def pibt_step(
    neighbors: np.ndarray,
    table: np.ndarray,
    slots: np.ndarray,
    cells: np.ndarray,
    active: np.ndarray,
    order: np.ndarray,
    noise: np.ndarray,
    occ_now: np.ndarray,
    occ_next: np.ndarray,
    next_cells: np.ndarray,
    allowed: np.ndarray,
    preference: np.ndarray,
    weight: float = 0.0,
) -> None:
    """Plan one joint move with PIBT.

    Args:
        neighbors: ``(H*W, 5)`` int64 ``Grid.neighbors`` (column 0 = own cell, -1 blocked).
        table: ``(R, H*W)`` distance-field table (``DistanceFields.table``).
        slots: ``(N,)`` int64 table row of each agent's goal (read for active agents only).
        cells: ``(N,)`` int64 flat current cells.
        active: ``(N,)`` bool; inactive agents are absent from the world.
        order: ``(M,)`` int64 the active agents, highest priority first.
        noise: ``(N, 5)`` float64 in [0, 1), the tie-break among equally good candidates.
        occ_now, occ_next: ``(H*W,)`` int64 scratch, all -1 on entry and on return.
        next_cells: ``(N,)`` int64 output: the flat cell of each agent after the move (its
            current cell for inactive agents).
        allowed: ``(N, 5)`` bool, the actions an agent may take (all True for plain PIBT; the
            valid-action masks for convention-abiding PIBT). An agent left with no allowed cell
            stays.
        preference: ``(N, 5)`` float64, the candidates' cost beside the distance to the goal
            (all zeros for plain PIBT; e.g. ``-log pi`` of a learned policy for the shield).
        weight: candidates are ranked by ``distance + weight * preference``, ties by PIBT's
            own rules, then by ``preference`` (0: PIBT, the preference in place of the noise);
            ``inf``: by ``preference`` first, ties by distance, then PIBT's rules.

    Every active agent gets a distinct next cell, no two agents swap cells, and every move goes
    to a free neighbour. An agent that wants the cell of a lower-priority agent makes that agent
    plan next with inherited priority (it must not take the parent's cell); if the child finds no
    cell, the parent tries its next candidate (backtracking), and an agent with no candidate left
    stays.
    """
    n = cells.shape[0]
    for i in range(n):
        next_cells[i] = -1
        if active[i]:
            occ_now[cells[i]] = i
    cand = np.empty((n, 5), dtype=np.int64)
    ncand = np.zeros(n, dtype=np.int64)
    pos = np.zeros(n, dtype=np.int64)  # next candidate to try, per agent on the stack
    stack = np.empty(n, dtype=np.int64)
    parent = np.empty(n, dtype=np.int64)
    keys = np.empty((5, 5), dtype=np.float64)

    for root in order:
        if next_cells[root] >= 0:
            continue
        stack[0] = root
        parent[0] = -1
        ncand[root] = _sorted_candidates(
            root,
            cells[root],
            neighbors,
            table,
            slots[root],
            -1,
            occ_now,
            noise,
            allowed,
            preference,
            cand,
            keys,
            weight,
        )
        pos[root] = 0
        depth = 1
        child_ok = False  # the result of the frame that just returned
        returned = False
        while depth > 0:
            i = stack[depth - 1]
            if returned and child_ok:
                # The child moved out of the way: i keeps the cell it reserved.
                depth -= 1
                continue
            returned = False
            pushed = False
            ok = False
            while pos[i] < ncand[i]:
                u = cand[i, pos[i]]
                pos[i] += 1
                if occ_next[u] >= 0:
                    continue
                p = parent[depth - 1]
                if p >= 0 and u == cells[p]:
                    continue  # no swap with the agent that pushed me
                occ_next[u] = i
                next_cells[i] = u
                k = occ_now[u]
                if k >= 0 and next_cells[k] < 0:
                    stack[depth] = k
                    parent[depth] = i
                    ncand[k] = _sorted_candidates(
                        k,
                        cells[k],
                        neighbors,
                        table,
                        slots[k],
                        slots[i],
                        occ_now,
                        noise,
                        allowed,
                        preference,
                        cand,
                        keys,
                        weight,
                    )
                    pos[k] = 0
                    depth += 1
                    pushed = True
                    break
                ok = True
                break
            if pushed:
                continue
            if not ok:
                # No cell left: stay (this overrides the parent's reservation of my cell).
                occ_next[cells[i]] = i
                next_cells[i] = cells[i]
            depth -= 1
            returned = True
            child_ok = ok

    for i in range(n):
        if active[i]:
            occ_now[cells[i]] = -1
            occ_next[next_cells[i]] = -1
        else:
            next_cells[i] = cells[i]
