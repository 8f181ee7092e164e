"""The dynamic state of an episode, as arrays (``N`` agents, ``(row, col)`` coordinates)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np


@dataclass
class State:
    """Everything that changes during an episode.

    Attributes:
        t: the number of joint moves made so far.
        positions: ``(N, 2)`` int64 current cells.
        prev_positions: ``(N, 2)`` int64 cells one step ago (equal to ``positions`` at t = 0).
        last_cells: ``(N, 2)`` int64 the last cell each agent occupied before its current one,
            whatever the waits since (``-1`` before its first move). It gives the direction of
            travel inside corridors.
        goals: ``(N, 2)`` int64 current goals.
        next_goals: ``(N, 2)`` int64 the goal after the current one (lifelong), else the goal.
        goal_index: ``(N,)`` int64 index of the current goal in each agent's goal sequence.
        active: ``(N,)`` bool; False for one-shot agents that have arrived and vanished.
        goals_reached: ``(N,)`` int64 goals reached so far per agent.
        arrival_time: ``(N,)`` int64 step of the last arrival on the current goal, -1 if none
            (one-shot: when it vanished; classic: since when it has stayed on its goal).
    """

    t: int
    positions: np.ndarray
    prev_positions: np.ndarray
    last_cells: np.ndarray
    goals: np.ndarray
    next_goals: np.ndarray
    goal_index: np.ndarray
    active: np.ndarray
    goals_reached: np.ndarray
    arrival_time: np.ndarray

    @property
    def num_agents(self) -> int:
        return int(self.positions.shape[0])

    def copy(self) -> State:
        return replace(
            self, **{f.name: np.copy(getattr(self, f.name)) for f in fields(self) if f.name != "t"}
        )

    def on_goal(self) -> np.ndarray:
        """``(N,)`` bool, active agents standing on their current goal."""
        return self.active & (self.positions == self.goals).all(axis=1)
