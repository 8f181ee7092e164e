"""Compiled minimum weighted vertex cover of one connected component (the CG/DG/WDG heuristics).

:func:`wvc_component` minimises ``sum x_v`` over integers ``x_v >= 0`` with ``x_u + x_v >= w_uv``
by depth-first branch and bound over the vertices in a fixed order: each vertex takes every value
from what its assigned neighbours still need up to its heaviest unassigned edge, and a branch is
cut when its sum plus a greedy matching bound of the edges among the unassigned vertices reaches
the best cover found so far (first a greedy cover). The heuristic asks for it at every
constraint-tree node, so it runs compiled with flat arrays; :mod:`primal2.planners.cbs_reasoning`
keeps the graph handling in Python.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _matching_from(eu, ev, ew, first, used):
    """Greedy matching weight over the edges (in their order) whose ends are both ``>= first``."""
    used[:] = False
    total = 0
    for k in range(eu.shape[0]):
        u, v = eu[k], ev[k]
        if u >= first and v >= first and not used[u] and not used[v]:
            used[u] = True
            used[v] = True
            total += ew[k]
    return total


@numba.njit(cache=True, nogil=True)
def wvc_component(w, eu, ev, ew, max_nodes):
    """The minimum weighted vertex cover of one component, or its matching bound past the limit.

    Args:
        w: ``(n, n)`` int64 symmetric edge weights (0: no edge); vertices in branching order.
        eu, ev, ew: ``(E,)`` int64 the edges (vertex indices into ``w``) and weights, heaviest
            first; the order breaks ties of the greedy matching bound.
        max_nodes: search nodes before giving up with the matching bound (still admissible).

    Returns:
        ``(value, exact)``: the cover's total, and whether the search finished.
    """
    n = w.shape[0]
    used = np.zeros(n, dtype=np.bool_)
    bound = _matching_from(eu, ev, ew, 0, used)
    # Greedy upper bound: each vertex, in order, gives what its unmet edges still need.
    x = np.zeros(n, dtype=np.int64)
    best = 0
    for i in range(n):
        need = 0
        for j in range(n):
            if w[i, j] > 0:
                need = max(need, w[i, j] - x[j])
        x[i] = need
        best += need
    if best == bound:
        return bound, True
    x[:] = 0
    val = np.zeros(n + 1, dtype=np.int64)
    top = np.zeros(n + 1, dtype=np.int64)
    acc = np.zeros(n + 1, dtype=np.int64)
    nodes = 0
    # An explicit stack: "enter" visits level i with sum acc[i]; otherwise level i tries its
    # next value (and returns to level i - 1 when it has none left).
    i = 0
    enter = True
    while True:
        if enter:
            nodes += 1
            if nodes > max_nodes:
                return bound, False
            ok = True
            if i == n:
                if acc[i] < best:
                    best = acc[i]
                ok = False
            elif acc[i] + _matching_from(eu, ev, ew, i, used) >= best:
                ok = False
            if not ok:
                i -= 1
                enter = False
                if i < 0:
                    break
                continue
            lo = 0
            hi = 0
            for j in range(n):
                wij = w[i, j]
                if wij <= 0 or j == i:
                    continue
                if j < i:
                    lo = max(lo, wij - x[j])
                else:
                    hi = max(hi, wij)
            val[i] = lo - 1
            top[i] = max(lo, hi)
            enter = False
        v = val[i] + 1
        if v > top[i] or acc[i] + v >= best:
            i -= 1
            if i < 0:
                break
            continue
        val[i] = v
        x[i] = v
        acc[i + 1] = acc[i] + v
        i += 1
        enter = True
    return best, True
