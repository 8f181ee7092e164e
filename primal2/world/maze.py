"""The PRIMAL2 maze generator (the paper's Sec. III-A world).

A requested side ``size`` gives a square grid of ``(size // 2) * 2 + 3`` cells, always odd, with a
wall border, exactly as in the original generator: the paper's "20/40/80/160" worlds are
23/43/83/163 cells wide.

Walls grow on the even lattice. ``int(H * W * density // corridor_length)`` wall seeds each start on
an even ``(row, col)`` cell and take ``corridor_length`` random-walk steps of two cells, filling the
cell in between. The first direction is uniform; after it the walk goes straight with probability
``go_straight``, never reverses, and otherwise turns left or right with equal chance. A step onto an
existing wall is skipped, so separate walls never join and the free space stays connected.

The nominal ``density`` is not the obstacle fraction. Inside the wall border, nominal 0.3 gives
about 0.25-0.34 and 0.65 about 0.36-0.42 (at size 40; longer corridors give less); counting the
border, as :attr:`Grid.obstacle_fraction` does, adds about 0.06 at size 40. Both real fractions go
into the grid's ``meta`` (``obstacle_fraction``, ``interior_obstacle_fraction``) and the episode
metadata.
"""

from __future__ import annotations

import numpy as np

from primal2.errors import ConfigError
from primal2.world.grid import Grid

_STEPS = ((0, -2), (0, 2), (-2, 0), (2, 0))
#: The original's probability that a growing wall keeps its direction.
GO_STRAIGHT = 0.8


def maze_side(size: int) -> int:
    """The number of cells per side that a requested ``size`` gives."""
    return (int(size) // 2) * 2 + 3


def generate_maze(
    size: int,
    density: float,
    corridor_length: int,
    seed: int,
    go_straight: float = GO_STRAIGHT,
) -> Grid:
    """Generate a seeded maze.

    Args:
        size: requested side (see the module docstring for the real side).
        density: nominal obstacle density in [0, 1).
        corridor_length: the typical corridor length (the original's ``wall_components``): the
            number of 2-cell steps each wall seed takes.
        seed: the random seed; the same arguments always give the same grid.
        go_straight: probability that a wall keeps its direction.

    Returns:
        A :class:`Grid` named ``maze`` whose ``meta`` holds the parameters and the real obstacle
        fractions (of all cells, and inside the wall border).
    """
    if not 0.0 <= density < 1.0:
        raise ConfigError(f"env.density={density} is outside [0, 1)")
    if size < 1:
        raise ConfigError(f"env.size={size} must be >= 1")
    if corridor_length < 1:
        raise ConfigError(f"env.corridor_length={corridor_length} must be >= 1")
    if not 0.0 <= go_straight <= 1.0:
        raise ConfigError(f"env.go_straight={go_straight} is outside [0, 1]")

    rng = np.random.default_rng(seed)
    n = maze_side(size)
    z = np.zeros((n, n), dtype=bool)
    z[0, :] = z[-1, :] = True
    z[:, 0] = z[:, -1] = True

    num_seeds = int(n * n * density // corridor_length)
    half = n // 2
    for _ in range(num_seeds):
        y, x = int(rng.integers(0, half)) * 2, int(rng.integers(0, half)) * 2
        z[y, x] = True
        last = (0, 0)
        for _ in range(corridor_length):
            options = [
                (dy, dx)
                for dy, dx in _STEPS
                if 0 <= y + dy < n and 0 <= x + dx < n and (dy, dx) != (-last[0], -last[1])
            ]
            if not options:
                continue
            if last == (0, 0):
                dy, dx = options[int(rng.integers(len(options)))]
            elif last in options and (len(options) == 1 or rng.random() < go_straight):
                dy, dx = last
            else:
                turns = [o for o in options if o != last]
                dy, dx = turns[int(rng.integers(len(turns)))]
            ny, nx = y + dy, x + dx
            if z[ny, nx]:
                continue
            z[ny, nx] = True
            z[y + dy // 2, x + dx // 2] = True
            y, x, last = ny, nx, (dy, dx)

    meta = {
        "size": int(size),
        "side": n,
        "density": float(density),
        "corridor_length": int(corridor_length),
        "go_straight": float(go_straight),
        "seed": int(seed),
        "obstacle_fraction": float(z.mean()),
        "interior_obstacle_fraction": float(z[1:-1, 1:-1].mean()),
    }
    return Grid(z, name="maze", meta=meta)
