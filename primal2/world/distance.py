"""BFS distance fields to goal cells, computed in C and cached in a bounded table.

A distance field ``d_g`` holds, for every cell, the number of moves of a shortest 4-connected path
to goal ``g`` over the static obstacles, ignoring other agents. Blocked cells and cells of other
components hold :attr:`DistanceFields.unreachable`.

The fields are rows of one ``(capacity, H*W)`` table so that many agents' look-ups are a single
fancy-indexing gather. BFS runs compiled (:mod:`primal2.world._bfs`), many sources per call. The table is an LRU cache whose memory is bounded by ``max_bytes``; a single
request for more distinct goals than fit grows it to that working set.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from primal2.world._bfs import bfs_fields

if TYPE_CHECKING:
    from primal2.world.grid import Grid


#: The distance-field cache's default memory bound (env.distance_cache_mb sets another).
DEFAULT_CACHE_BYTES = 256 * 2**20


class DistanceFields:
    """An LRU cache of BFS distance fields of one grid.

    Args:
        grid: the static world.
        max_bytes: the memory bound of the table (soft: a single request may exceed it).
    """

    def __init__(self, grid: Grid, max_bytes: int = DEFAULT_CACHE_BYTES):
        self.grid = grid
        self.max_bytes = int(max_bytes)
        n_cells = grid.num_cells
        # Distances never exceed the number of free cells, so uint16 suffices on most maps.
        self.dtype = np.uint16 if grid.num_free < np.iinfo(np.uint16).max else np.int32
        self.unreachable = int(np.iinfo(self.dtype).max)
        self._row_bytes = n_cells * np.dtype(self.dtype).itemsize
        self.table = np.empty((0, n_cells), dtype=self.dtype)
        self._slot_of = np.full(n_cells, -1, dtype=np.int64)  # goal cell -> slot
        self._goal_of = np.empty(0, dtype=np.int64)  # slot -> goal cell (-1 free slot)
        self._stamp = np.empty(0, dtype=np.int64)
        self._clock = 0
        self.computed = 0  # number of BFS runs so far (for tests and benchmarks)
        self._free = np.zeros(n_cells, dtype=bool)
        self._free[grid.free_flat] = True
        self._neighbors = np.ascontiguousarray(grid.neighbors[:, 1:])

    @property
    def capacity(self) -> int:
        return int(self.table.shape[0])

    @property
    def nbytes(self) -> int:
        return int(self.table.nbytes)

    def _grow(self, rows: int) -> None:
        old = self.capacity
        if rows <= old:
            return
        table = np.empty((rows, self.table.shape[1]), dtype=self.dtype)
        table[:old] = self.table
        self.table = table
        self._goal_of = np.concatenate([self._goal_of, np.full(rows - old, -1, dtype=np.int64)])
        self._stamp = np.concatenate([self._stamp, np.full(rows - old, -1, dtype=np.int64)])

    def slots(self, goals: np.ndarray) -> np.ndarray:
        """Make sure the fields of ``goals`` are cached and return their table rows.

        Args:
            goals: ``(...)`` flat indices of free goal cells.

        Returns:
            ``(...)`` int64 row indices into :attr:`table`, valid until the next call.
        """
        goals = np.asarray(goals, dtype=np.int64)
        flat = goals.ravel()
        self._clock += 1
        uniq = np.unique(flat)
        missing = uniq[self._slot_of[uniq] < 0]
        if missing.size:
            if not self._free[missing].all():
                bad = missing[~self._free[missing]][0]
                cell = tuple(self.grid.unflat(bad).tolist())
                raise ValueError(f"goal cell {cell} is not a free cell")
            self._insert(missing, keep=uniq)
        slots = self._slot_of[flat]
        self._stamp[slots] = self._clock
        return slots.reshape(goals.shape)

    def _insert(self, goals: np.ndarray, keep: np.ndarray) -> None:
        free_slots = np.flatnonzero(self._goal_of < 0)
        need = goals.size - free_slots.size
        if need > 0:
            bound = max(1, self.max_bytes // max(self._row_bytes, 1))
            room = max(bound - self.capacity, 0)
            # Grow geometrically (within the bound) so that repeated growth stays linear.
            grow = min(room, max(need, self.capacity))
            if grow:
                self._grow(self.capacity + grow)
                need = max(need - grow, 0)
            if need > 0:
                # Evict the least recently used rows that this request does not use.
                in_use = np.zeros(self.capacity, dtype=bool)
                held = self._slot_of[keep]
                in_use[held[held >= 0]] = True
                candidates = np.flatnonzero(~in_use & (self._goal_of >= 0))
                if candidates.size < need:
                    self._grow(self.capacity + need - candidates.size)
                    take = candidates
                else:
                    order = np.argpartition(self._stamp[candidates], need - 1)[:need]
                    take = candidates[order]
                self._slot_of[self._goal_of[take]] = -1
                self._goal_of[take] = -1
            free_slots = np.flatnonzero(self._goal_of < 0)
        dst = free_slots[: goals.size]
        self.table[dst] = self.compute(goals)
        self._goal_of[dst] = goals
        self._slot_of[goals] = dst

    def compute(self, goals: np.ndarray) -> np.ndarray:
        """Run BFS from each goal, bypassing the cache.

        Args:
            goals: ``(K,)`` flat indices of free cells.

        Returns:
            ``(K, H*W)`` distances, :attr:`unreachable` where no path exists.
        """
        goals = np.asarray(goals, dtype=np.int64)
        out = np.empty((goals.size, self.grid.num_cells), dtype=self.dtype)
        if goals.size == 0:
            return out
        bfs_fields(self._neighbors, goals, out, self.unreachable)
        self.computed += goals.size
        return out

    def field(self, goal: int) -> np.ndarray:
        """``(H, W)`` distance field of one goal cell (a copy)."""
        slot = self.slots(np.array([goal]))[0]
        return self.table[slot].reshape(self.grid.shape).copy()

    def lookup(self, goals: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Distances from ``cells`` to ``goals``.

        Args:
            goals: ``(N,)`` flat goal cells.
            cells: ``(N, ...)`` flat cells, one row per goal.

        Returns:
            ``(N, ...)`` distances, :attr:`unreachable` where no path exists.
        """
        goals = np.asarray(goals, dtype=np.int64)
        cells = np.asarray(cells, dtype=np.int64)
        slots = self.slots(goals)
        idx = slots.reshape(slots.shape + (1,) * (cells.ndim - slots.ndim))
        return self.table[idx, cells]


def distance_fields(grid: Grid) -> DistanceFields:
    """The distance-field cache of ``grid``, made on first use and kept with the grid."""
    return grid.memo("distances", DistanceFields)


def bound_cache(grid: Grid, max_bytes: int) -> None:
    """Bound the memory of ``grid``'s distance-field cache (``env.distance_cache_mb``)."""
    distance_fields(grid).max_bytes = int(max_bytes)
