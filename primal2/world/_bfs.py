"""Compiled breadth-first search (numba), the inner loop of the distance fields.

numba is a dependency because BFS is the hot path of lifelong MAPF (a new field at every goal
arrival): this queue-based BFS takes about 0.5 ms of CPU per field on a 163x163 maze, about 5x
faster than SciPy's compiled unweighted ``shortest_path`` (2.3-3 ms), and 0.04-0.07 ms on the
warehouse (10-15x); see ``benchmarks/bench_distance.py``.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def bfs_fields(neighbors: np.ndarray, goals: np.ndarray, out: np.ndarray, unreachable: int) -> None:
    """Fill ``out[k]`` with the BFS distances to ``goals[k]``.

    Args:
        neighbors: ``(H*W, 4)`` int64 flat neighbour of each cell per move, -1 if blocked.
        goals: ``(K,)`` int64 flat goal cells (free).
        out: ``(K, H*W)`` unsigned or signed integer table, written in place.
        unreachable: the value left where no path exists.
    """
    n = neighbors.shape[0]
    queue = np.empty(n, dtype=np.int64)
    for k in range(goals.shape[0]):
        d = out[k]
        d[:] = unreachable
        g = goals[k]
        d[g] = 0
        queue[0] = g
        head = 0
        tail = 1
        while head < tail:
            c = queue[head]
            head += 1
            dc = d[c] + 1
            for j in range(4):
                m = neighbors[c, j]
                if m >= 0 and d[m] == unreachable:
                    d[m] = dc
                    queue[tail] = m
                    tail += 1
