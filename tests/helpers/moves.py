"""Checks of a joint move that every planner's tests share."""

from __future__ import annotations

import numpy as np

from primal2.world.grid import Grid


def joint_move_violations(grid: Grid, cells: np.ndarray, new: np.ndarray, active: np.ndarray):
    """What is wrong with a joint move ``cells -> new`` (flat, ``(N,)``), as messages."""
    out = []
    a = np.flatnonzero(active)
    step_ok = (grid.neighbors[cells[a]] == new[a, None]).any(axis=1)
    if not step_ok.all():
        out.append(f"agent {a[~step_ok][0]} makes no legal move")
    if np.unique(new[a]).size != a.size:
        out.append("vertex conflict")
    if (new[~active] != cells[~active]).any():
        out.append("an inactive agent moves")
    who = np.full(grid.num_cells, -1, dtype=np.int64)
    who[cells[a]] = a
    j = who[new[a]]  # the agent that stood where each agent goes
    other = (j >= 0) & (j != a)
    if (new[j[other]] == cells[a[other]]).any():
        out.append("swap conflict")
    return out
