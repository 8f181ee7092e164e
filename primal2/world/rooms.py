"""A generated world of rooms and doors: a grid of rectangular rooms of random sizes, separated by
one-cell walls, with doors of random widths between neighbouring rooms (like moving.ai's
``room-*`` maps, whose rooms are all one size and whose doors are one cell wide).

Every pair of neighbouring rooms along a random spanning tree gets a door, so every free cell is
connected; each other wall between neighbours gets one with probability ``door_probability``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from primal2.errors import ConfigError
from primal2.world.grid import Grid

#: A door: ``((row, col), (row, col))`` of two neighbouring rooms, then ``(offset, width)`` along
#: their wall, counted from its top (a vertical wall) or left (a horizontal one) end.
Door = tuple[tuple[tuple[int, int], tuple[int, int]], tuple[int, int]]


def _starts(sizes: Sequence[int]) -> list[int]:
    """First interior row (or column) of each room: after the border and the walls before it."""
    out, at = [], 1
    for s in sizes:
        out.append(at)
        at += int(s) + 1
    return out


def rooms_grid(
    rows: Sequence[int],
    cols: Sequence[int],
    doors: Mapping[tuple[tuple[int, int], tuple[int, int]], tuple[int, int]],
    name: str = "rooms",
    meta: dict | None = None,
) -> Grid:
    """The world of rooms ``rows[i]`` cells tall and ``cols[j]`` wide, with ``doors``.

    The grid is ``1 + sum(rows) + len(rows)`` by ``1 + sum(cols) + len(cols)`` cells: a wall
    border and a one-cell wall between neighbouring rooms.

    Args:
        rows: room heights, top to bottom (each >= 1).
        cols: room widths, left to right (each >= 1).
        doors: ``{(room, neighbour): (offset, width)}``, ``room = (i, j)`` and ``neighbour`` to
            its right ``(i, j + 1)`` or below ``(i + 1, j)``; the door opens ``width`` wall cells
            from ``offset`` (0 = the wall's top or left end), within the shared wall.
        name, meta: the grid's name, and metadata beside the room sizes.

    Raises:
        ValueError: a room size below 1, rooms that are not neighbours, or a door off the wall.
    """
    if not rows or not cols or min(rows) < 1 or min(cols) < 1:
        raise ValueError(f"rooms need sizes >= 1, got rows={list(rows)} cols={list(cols)}")
    r0, c0 = _starts(rows), _starts(cols)
    h, w = 1 + sum(rows) + len(rows), 1 + sum(cols) + len(cols)
    z = np.ones((h, w), dtype=bool)
    for i, rs in enumerate(rows):
        for j, cs in enumerate(cols):
            z[r0[i] : r0[i] + rs, c0[j] : c0[j] + cs] = False
    for ((i, j), (k, m)), (offset, width) in doors.items():
        if (k, m) == (i, j + 1) and m < len(cols):
            length, along, wall = rows[i], r0[i], c0[j] + cols[j]
        elif (k, m) == (i + 1, j) and k < len(rows):
            length, along, wall = cols[j], c0[j], r0[i] + rows[i]
        else:
            raise ValueError(f"rooms {(i, j)} and {(k, m)} are not right or below neighbours")
        if width < 1 or offset < 0 or offset + width > length:
            raise ValueError(f"door {(offset, width)} does not fit the wall of {length} cells")
        if m == j + 1:
            z[along + offset : along + offset + width, wall] = False
        else:
            z[wall, along + offset : along + offset + width] = False
    meta = {**(meta or {}), "rows": [int(v) for v in rows], "cols": [int(v) for v in cols]}
    meta["obstacle_fraction"] = float(z.mean())
    return Grid(z, name=name, meta=meta)


def _partition(total: int, lo: int, hi: int, rng: np.random.Generator) -> list[int]:
    """Room sizes with one wall between them filling ``total`` cells: sizes drawn in
    ``[lo, hi]``; a remainder too small for a room widens the last one."""
    sizes: list[int] = []
    left = total
    while left > 0:
        s = int(rng.integers(lo, hi + 1))
        if s >= left or left - s - 1 < lo:
            sizes.append(left)
            break
        sizes.append(s)
        left -= s + 1
    return sizes


def generate_rooms(
    height: int,
    width: int,
    room_range: Sequence[int],
    door_range: Sequence[int],
    seed: int,
    door_probability: float = 0.5,
) -> Grid:
    """A seeded world of rooms and doors, ``height`` x ``width`` cells (the border included).

    Args:
        height, width: the world's sides (each >= 3).
        room_range: ``[min, max]`` room side, drawn per row and per column of rooms (a last room
            may be wider, to fill the side).
        door_range: ``[min, max]`` door width, drawn per door (cut to the wall's length).
        seed: the same arguments always give the same world.
        door_probability: chance of a door in each wall between neighbours that the spanning
            tree of doors leaves closed.

    Returns:
        A :class:`Grid` named ``rooms`` whose free cells are all connected.

    Raises:
        ConfigError: sides below 3 or ranges below 1.
    """
    if height < 3 or width < 3:
        raise ConfigError(f"a rooms world needs sides >= 3, got {height} x {width}")
    (rlo, rhi), (dlo, dhi) = (int(v) for v in room_range), (int(v) for v in door_range)
    if rlo < 1 or dlo < 1 or rlo > rhi or dlo > dhi:
        raise ConfigError(f"room_range={list(room_range)} and door_range={list(door_range)}")
    rng = np.random.default_rng(seed)
    rows = _partition(height - 2, rlo, rhi, rng)
    cols = _partition(width - 2, rlo, rhi, rng)
    # A random spanning tree of the rooms' grid graph (Kruskal over a random order), then the
    # extra doors.
    pairs = [((i, j), (i, j + 1)) for i in range(len(rows)) for j in range(len(cols) - 1)]
    pairs += [((i, j), (i + 1, j)) for i in range(len(rows) - 1) for j in range(len(cols))]
    root = list(range(len(rows) * len(cols)))

    def find(x: int) -> int:
        while root[x] != x:
            root[x] = root[root[x]]
            x = root[x]
        return x

    tree: set[int] = set()
    for p in rng.permutation(len(pairs)):
        (i, j), (k, m) = pairs[p]
        a, b = find(i * len(cols) + j), find(k * len(cols) + m)
        if a != b:
            root[a] = b
            tree.add(int(p))
    doors = {}
    for p, (a, b) in enumerate(pairs):
        if p not in tree and rng.random() >= door_probability:
            continue
        length = rows[a[0]] if b[1] == a[1] + 1 else cols[a[1]]
        d = min(int(rng.integers(dlo, dhi + 1)), length)
        doors[(a, b)] = (int(rng.integers(0, length - d + 1)), d)
    meta = {"seed": int(seed), "room_range": [rlo, rhi], "door_range": [dlo, dhi]}
    return rooms_grid(rows, cols, doors, meta=meta)
