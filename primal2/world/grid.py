"""The static world: a 4-connected grid of free and blocked cells.

Coordinates are ``(row, col)`` with row 0 at the top. A cell is also addressed by its flat index
``row * width + col``. Actions follow POGEMA's order:

=======  ======  ==============
action   name    (d_row, d_col)
=======  ======  ==============
0        stay    (0, 0)
1        up      (-1, 0)
2        down    (+1, 0)
3        left    (0, -1)
4        right   (0, +1)
=======  ======  ==============
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cached_property
from typing import Any, TypeVar

import numpy as np
from scipy import ndimage

T = TypeVar("T")

#: Action deltas ``(5, 2)`` in ``(d_row, d_col)``, indexed by action id.
ACTION_DELTAS = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int64)
ACTION_NAMES = ("stay", "up", "down", "left", "right")
#: The action that undoes each action (stay undoes stay).
OPPOSITE_ACTION = np.array([0, 2, 1, 4, 3], dtype=np.int64)
NUM_ACTIONS = 5
#: Map characters: moving.ai's passable terrain, and everything treated as blocked.
FREE_CHARS = ".G"
BLOCKED_CHARS = "@OTSW#"


class Grid:
    """Obstacles and everything derived from them alone.

    Args:
        obstacles: ``(H, W)`` bool, True where a cell is blocked.
        name: a label for logs and episode files (the map file's stem, or ``maze``).
        meta: generator parameters or the source path, copied into episode metadata.

    Derived properties are computed on first use and cached: the move table, free-neighbour
    degrees and connected components; other modules' analyses (corridors, BFS distance fields)
    are kept with the grid through :meth:`memo`.
    """

    def __init__(self, obstacles: np.ndarray, name: str = "grid", meta: dict | None = None):
        obstacles = np.asarray(obstacles, dtype=bool)
        if obstacles.ndim != 2 or obstacles.shape[0] < 1 or obstacles.shape[1] < 1:
            raise ValueError(
                f"obstacles must be a non-empty 2-D array, got shape {obstacles.shape}"
            )
        self.obstacles = obstacles
        self.obstacles.setflags(write=False)
        self.name = name
        self.meta = dict(meta or {})
        self._memo: dict[str, Any] = {}

    # ----------------------------------------------------------------------------- geometry
    @property
    def height(self) -> int:
        return int(self.obstacles.shape[0])

    @property
    def width(self) -> int:
        return int(self.obstacles.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def num_cells(self) -> int:
        return self.height * self.width

    @cached_property
    def free(self) -> np.ndarray:
        """``(H, W)`` bool, True on free cells."""
        return ~self.obstacles

    @cached_property
    def free_flat(self) -> np.ndarray:
        """``(F,)`` int64 flat indices of the free cells, ascending."""
        return np.flatnonzero(self.free.ravel())

    @property
    def num_free(self) -> int:
        return int(self.free_flat.size)

    @property
    def obstacle_fraction(self) -> float:
        """The real fraction of blocked cells (border included)."""
        return float(self.obstacles.mean())

    def flat(self, rc: np.ndarray) -> np.ndarray:
        """``(..., 2)`` ``(row, col)`` -> ``(...)`` flat indices."""
        rc = np.asarray(rc)
        return rc[..., 0].astype(np.int64) * self.width + rc[..., 1]

    def unflat(self, idx: np.ndarray) -> np.ndarray:
        """``(...)`` flat indices -> ``(..., 2)`` int64 ``(row, col)``."""
        idx = np.asarray(idx, dtype=np.int64)
        return np.stack(np.divmod(idx, self.width), axis=-1)

    def in_bounds(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc)
        return (
            (rc[..., 0] >= 0)
            & (rc[..., 0] < self.height)
            & (rc[..., 1] >= 0)
            & (rc[..., 1] < self.width)
        )

    def is_free(self, rc: np.ndarray) -> np.ndarray:
        """``(..., 2)`` -> ``(...)`` bool: in bounds and not blocked."""
        rc = np.asarray(rc)
        ok = self.in_bounds(rc)
        out = np.zeros(rc.shape[:-1], dtype=bool)
        out[ok] = self.free[rc[..., 0][ok], rc[..., 1][ok]]
        return out

    # ----------------------------------------------------------------------------- graph
    @cached_property
    def neighbors(self) -> np.ndarray:
        """``(H*W, 5)`` int64: the flat cell each action leads to, or -1 if blocked/out of bounds.

        Column 0 (stay) is the cell itself on free cells. Rows of blocked cells are all -1.
        """
        h, w = self.shape
        rows, cols = np.divmod(np.arange(h * w, dtype=np.int64), w)
        out = np.full((h * w, NUM_ACTIONS), -1, dtype=np.int64)
        free = self.free.ravel()
        for a, (dr, dc) in enumerate(ACTION_DELTAS):
            r, c = rows + dr, cols + dc
            ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            tgt = np.where(ok, r * w + c, 0)
            ok &= free[tgt] & free
            out[:, a] = np.where(ok, tgt, -1)
        out.setflags(write=False)
        return out

    @cached_property
    def move_table(self) -> np.ndarray:
        """``(H*W, 5)`` int64: where each action takes an agent; a blocked move stays put."""
        cells = np.arange(self.num_cells, dtype=np.int64)[:, None]
        out = np.where(self.neighbors >= 0, self.neighbors, cells)
        out.setflags(write=False)
        return out

    @cached_property
    def degree(self) -> np.ndarray:
        """``(H, W)`` int8: number of free 4-neighbours of each free cell (0 on obstacles)."""
        return (self.neighbors[:, 1:] >= 0).sum(axis=1).astype(np.int8).reshape(self.shape)

    @cached_property
    def components(self) -> np.ndarray:
        """``(H, W)`` int32 4-connected component label of each free cell, -1 on obstacles."""
        labels, _ = ndimage.label(self.free, structure=ndimage.generate_binary_structure(2, 1))
        labels = labels.astype(np.int32) - 1
        return labels

    @cached_property
    def component_sizes(self) -> np.ndarray:
        """``(K,)`` int64 number of cells in each component."""
        comp = self.components.ravel()
        return np.bincount(comp[comp >= 0])

    @property
    def num_components(self) -> int:
        return int(self.component_sizes.size)

    # ----------------------------------------------------------------------------- analyses
    def memo(self, key: str, build: Callable[[Grid], T]) -> T:
        """``build(self)``, computed on first use and kept with the grid under ``key``: the
        analyses of other modules (:func:`primal2.world.corridors.corridors`,
        :func:`primal2.world.distance.distance_fields`) live here without the grid knowing them."""
        if key not in self._memo:
            self._memo[key] = build(self)
        return self._memo[key]

    # ----------------------------------------------------------------------------- text
    def to_strings(self) -> list[str]:
        """One string per row, ``.`` free and ``@`` blocked (the episode file's ``/world``)."""
        table = np.array([".", "@"])
        return ["".join(row) for row in table[self.obstacles.astype(np.int64)]]

    @classmethod
    def from_strings(cls, rows: list[str], name: str = "grid", meta: dict | None = None) -> Grid:
        """Parse rows of :data:`FREE_CHARS` (free) and :data:`BLOCKED_CHARS` (blocked).

        Raises ``ValueError`` naming the row and column of ragged rows or unknown characters.
        """
        if not rows:
            raise ValueError("no rows")
        width = len(rows[0])
        for i, r in enumerate(rows):
            if len(r) != width:
                raise ValueError(f"row {i} has {len(r)} cells, expected {width} (ragged rows)")
        arr = np.array([list(r) for r in rows])
        bad = ~np.isin(arr, list(FREE_CHARS + BLOCKED_CHARS))
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise ValueError(f"unknown character {str(arr[r, c])!r} at row {r}, col {c}")
        return cls(np.isin(arr, list(BLOCKED_CHARS)), name=name, meta=meta)

    def __repr__(self) -> str:
        return f"Grid({self.name!r}, {self.height}x{self.width}, free={self.num_free})"
