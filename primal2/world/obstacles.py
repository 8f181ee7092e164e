"""A generated world of random obstacles (like moving.ai's ``random-*`` maps): exactly
``round(density * H * W)`` blocked cells, and every free cell connected.

Obstacles fall on cells drawn uniformly without replacement; free cells cut off from the largest
4-connected free component are blocked, and as many blocked cells bordering that component are
freed again (drawn at random), so the fill is the requested one and the free space stays one
component.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from primal2.errors import ConfigError
from primal2.world.grid import Grid

_CROSS = ndimage.generate_binary_structure(2, 1)


def generate_obstacles(height: int, width: int, density: float, seed: int) -> Grid:
    """A seeded ``height`` x ``width`` world of random obstacles (no border wall).

    Args:
        height, width: the world's sides (each >= 1).
        density: the fraction of blocked cells, in [0, 1); the world holds exactly
            ``round(density * height * width)`` of them (at least one cell stays free).
        seed: the same arguments always give the same world.

    Returns:
        A :class:`Grid` named ``random`` whose free cells form one 4-connected component.

    Raises:
        ConfigError: a side below 1 or a density outside [0, 1).
    """
    if height < 1 or width < 1:
        raise ConfigError(f"a random-obstacles world needs sides >= 1, got {height} x {width}")
    if not 0.0 <= density < 1.0:
        raise ConfigError(f"density={density} is outside [0, 1)")
    rng = np.random.default_rng(seed)
    cells = height * width
    target = min(round(density * cells), cells - 1)
    z = np.zeros(cells, dtype=bool)
    z[rng.choice(cells, target, replace=False)] = True
    z = z.reshape(height, width)
    labels, count = ndimage.label(~z, structure=_CROSS)
    if count > 1:
        sizes = np.bincount(labels.ravel())[1:]
        z = labels != 1 + int(np.argmax(sizes))
    # Free again, a batch at a time, blocked cells that border the component: each joins it, so
    # the free space stays connected while the fill comes back down to the target.
    while int(z.sum()) > target:
        rim = np.flatnonzero((z & ndimage.binary_dilation(~z, structure=_CROSS)).ravel())
        take = rng.choice(rim, min(rim.size, int(z.sum()) - target), replace=False)
        z.flat[take] = False
    meta = {"density": float(density), "seed": int(seed), "obstacle_fraction": float(z.mean())}
    return Grid(z, name="random", meta=meta)
