"""The full environment :class:`State` at every step of a recorded episode.

An episode file stores, per step, positions, goals, active flags, actions and arrivals (see
:mod:`primal2.data.episode_file`). Everything else an observation or a valid-action mask needs is
rebuilt here, for all steps at once:

- ``prev_positions``: the positions one step earlier (the positions themselves at t = 0);
- ``last_cells``: the cell before the current one, whatever the waits since (-1 before the first
  move), from the position history;
- ``goal_index`` and ``goals_reached``: by counting arrivals;
- ``next_goals`` (lifelong): from the seeded goal sequences, :class:`GoalSequences` of the file's
  ``seed`` and ``new_goal_distance``; every goal change in the file is checked against them, so a
  file whose goals do not come from its seed is rejected rather than silently misread;
- ``arrival_time``: by replaying the mode's arrival rule.

The result equals the live environment's state at every step, field for field.
"""

from __future__ import annotations

import numpy as np

from primal2.data.episode_file import Episode
from primal2.env.config import Mode
from primal2.env.goals import GoalSequences
from primal2.env.state import State
from primal2.errors import EpisodeFormatError

#: ``new_goal_distance`` of files that do not record it (the env default).
DEFAULT_NEW_GOAL_DISTANCE = 3


class EpisodeStates:
    """The states ``t = 0..T`` of one episode. ``T`` steps, ``N`` agents.

    Args:
        episode: an episode read by :func:`primal2.data.episode_file.read_episode`.

    Attributes:
        episode: the episode (``grid``, ``actions (T, N)``, ``meta``).
        mode: its env mode.
        positions, prev_positions, last_cells, goals, next_goals: ``(T + 1, N, 2)`` int64.
        goal_index, goals_reached, arrival_time: ``(T + 1, N)`` int64.
        active: ``(T + 1, N)`` bool.

    Raises:
        EpisodeFormatError: the goals of a lifelong file disagree with its seed's goal sequences,
            or its steps are inconsistent (moves longer than one cell, goals that change without
            an arrival).
    """

    def __init__(self, episode: Episode):
        self.episode = episode
        meta = episode.meta
        self.grid = episode.grid
        self.mode = Mode(meta.get("mode", "lifelong"))
        self.seed = int(meta.get("seed", 0))
        self.new_goal_distance = int(meta.get("new_goal_distance", DEFAULT_NEW_GOAL_DISTANCE))
        pos, goals, active, reached = (
            episode.positions,
            episode.goals,
            episode.active,
            episode.reached,
        )
        t1, n = active.shape
        self.positions = pos
        self.goals = goals
        self.active = active
        self._check_moves()

        self.prev_positions = np.concatenate([pos[:1], pos[:-1]], axis=0)
        moved = np.zeros((t1, n), dtype=bool)
        moved[1:] = (pos[1:] != pos[:-1]).any(axis=2)
        # The step of each agent's latest move up to t (0: none yet); its cell before that move.
        last_move = np.maximum.accumulate(np.where(moved, np.arange(t1)[:, None], 0), axis=0)
        agents = np.arange(n)
        self.last_cells = np.where(
            (last_move > 0)[..., None], pos[np.maximum(last_move - 1, 0), agents], -1
        )
        self.goals_reached = np.cumsum(reached, axis=0, dtype=np.int64)
        if self.mode == Mode.lifelong:
            self.goal_index = self.goals_reached.copy()
            self.next_goals = self._lifelong_next_goals(reached)
        else:
            self.goal_index = np.zeros((t1, n), dtype=np.int64)
            self.next_goals = goals.copy()
            if (goals != goals[:1]).any():
                t, a = np.argwhere((goals != goals[:1]).any(axis=2))[0]
                self._fail(f"agent {a}'s goal changes at t={t} in {self.mode.value} mode")
        self.arrival_time = self._arrival_times(reached)

    # ------------------------------------------------------------------------------------------
    def _fail(self, what: str) -> None:
        raise EpisodeFormatError(f"{self.episode.path or 'episode'}: {what}")

    def _check_moves(self) -> None:
        step = np.abs(np.diff(self.positions, axis=0)).sum(axis=2)
        if (step > 1).any():
            t, a = np.argwhere(step > 1)[0]
            self._fail(f"agent {a} jumps {int(step[t, a])} cells between t={t} and t={t + 1}")

    def _lifelong_next_goals(self, reached: np.ndarray) -> np.ndarray:
        """``(T + 1, N, 2)`` the goal after the current one, checked against the file."""
        goals, index = self.goals, self.goal_index
        t1, n = index.shape
        changed = np.zeros((t1, n), dtype=bool)
        changed[1:] = (goals[1:] != goals[:-1]).any(axis=2)
        if (changed != reached).any():
            t, a = np.argwhere(changed != reached)[0]
            what = "changes without an arrival" if changed[t, a] else "stays after an arrival"
            self._fail(f"agent {a}'s goal {what} at t={t}")
        seq = GoalSequences(self.grid, self.seed, new_goal_distance=self.new_goal_distance)
        # One draw per distinct (agent, goal index): at t = 0 and at every arrival.
        event = changed.copy()
        event[0] = True
        ev_t, ev_a = np.nonzero(event)
        drawn = seq.following(ev_a, index[ev_t, ev_a], goals[ev_t, ev_a])
        values = np.empty((t1, n, 2), dtype=np.int64)
        values[ev_t, ev_a] = drawn
        src = np.maximum.accumulate(np.where(event, np.arange(t1)[:, None], 0), axis=0)
        next_goals = values[src, np.arange(n)]
        # Every goal taken in the file must be the one its predecessor's draw announced.
        arr_t, arr_a = np.nonzero(changed)
        bad = (goals[arr_t, arr_a] != next_goals[arr_t - 1, arr_a]).any(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            t, a = int(arr_t[k]), int(arr_a[k])
            self._fail(
                f"agent {a}'s goal {tuple(goals[t, a].tolist())} at t={t} is not the goal "
                f"{tuple(next_goals[t - 1, a].tolist())} of its goal sequence (seed {self.seed}, "
                f"new_goal_distance {self.new_goal_distance})"
            )
        return next_goals

    def _arrival_times(self, reached: np.ndarray) -> np.ndarray:
        """``(T + 1, N)`` the env's ``arrival_time`` at every step (one vectorized pass per t)."""
        t1, n = reached.shape
        out = np.full((t1, n), -1, dtype=np.int64)
        if self.mode == Mode.lifelong:
            return out
        on_goal = self.active & (self.positions == self.goals).all(axis=2)
        arrival = np.where(on_goal[0], 0, -1)
        out[0] = arrival
        for t in range(1, t1):
            arrival = np.where(reached[t], t, arrival)
            if self.mode == Mode.classic:
                # Stepping off the goal clears the arrival (active agents: the step's start).
                off = ~(self.active[t - 1] & (self.positions[t] == self.goals[t]).all(axis=1))
                arrival = np.where(off, -1, arrival)
            out[t] = arrival
        return out

    # ------------------------------------------------------------------------------------------
    @property
    def num_steps(self) -> int:
        """``T``: the number of joint moves (states ``0..T``)."""
        return int(self.active.shape[0]) - 1

    @property
    def num_agents(self) -> int:
        return int(self.active.shape[1])

    @property
    def actions(self) -> np.ndarray:
        """``(T, N)`` int64: the joint move taken in state ``t``."""
        return self.episode.actions

    def __len__(self) -> int:
        return self.num_steps + 1

    def state(self, t: int) -> State:
        """The :class:`State` after ``t`` joint moves (arrays are copies)."""
        if not 0 <= t <= self.num_steps:
            raise IndexError(f"t={t} is outside 0..{self.num_steps}")
        return State(
            t=int(t),
            positions=self.positions[t].copy(),
            prev_positions=self.prev_positions[t].copy(),
            last_cells=self.last_cells[t].copy(),
            goals=self.goals[t].copy(),
            next_goals=self.next_goals[t].copy(),
            goal_index=self.goal_index[t].copy(),
            active=self.active[t].copy(),
            goals_reached=self.goals_reached[t].copy(),
            arrival_time=self.arrival_time[t].copy(),
        )

    def __iter__(self):
        for t in range(len(self)):
            yield self.state(t)
