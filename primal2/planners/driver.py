"""The lifelong driver: a one-shot MAPF solver turned into a planner for every env mode.

A centralized solver plans joint paths from the current positions to the current goals. The
driver replans

- whenever any agent reached its goal at the last step (the paper's protocol: a new goal in
  lifelong mode, a vanished agent in one-shot mode),
- every ``replan_every`` steps, for windowed planners (``h`` in RHCR),
- when the plan runs out,

and executes the plan between replans. ``paths[0]`` of a plan is the current joint position, so the
first action comes from ``paths[1]``: a replan never costs a wasted wait (the original M* baseline
counted the current cell as a step).

A solver that returns no plan within its time limit ends the episode as timed out (the paper's
rule: throughput up to that point); one that proves the instance unsolvable sets ``failed``.
"""

from __future__ import annotations

import time
from abc import abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from primal2.planners.base import Planner
from primal2.world.grid import ACTION_DELTAS

if TYPE_CHECKING:
    from primal2.env.environment import Environment
    from primal2.world.grid import Grid


class SolverTimeout(Exception):
    """A solver ran past its deadline."""


class NoSolution(Exception):
    """A solver proved that the instance has no solution."""


@dataclass
class Plan:
    """Joint paths ``(T + 1, M, 2)`` for the ``M`` planned agents; ``paths[0]`` are the starts.

    After its last row, every agent holds its last cell.
    """

    paths: np.ndarray

    @property
    def length(self) -> int:
        return int(self.paths.shape[0]) - 1


def path_actions(paths: np.ndarray, k: int) -> np.ndarray:
    """``(M,)`` actions that move from ``paths[k]`` to ``paths[k + 1]`` (stay past the end)."""
    if k + 1 >= paths.shape[0]:
        return np.zeros(paths.shape[1], dtype=np.int64)
    delta = paths[k + 1] - paths[k]
    # Map (d_row, d_col) to the action id: match against ACTION_DELTAS.
    eq = (delta[:, None, :] == ACTION_DELTAS[None, :, :]).all(axis=2)
    if not eq.any(axis=1).all():
        bad = int(np.flatnonzero(~eq.any(axis=1))[0])
        raise ValueError(f"plan moves agent {bad} by {tuple(delta[bad])} in one step")
    return eq.argmax(axis=1)


class OneShotPlanner(Planner):
    """Base of centralized planners run through the lifelong driver.

    Subclasses implement :meth:`solve`. ``replan_every`` (None: only on arrivals) makes a
    windowed planner replan every h steps.
    """

    centralized = True
    replan_every: int | None = None

    def reset(self, env: Environment) -> None:
        super().reset(env)
        self._plan: Plan | None = None
        self._agents: np.ndarray = np.zeros(0, dtype=np.int64)
        self._k = 0
        self._last_reached_total = -1
        self.replans = 0
        self.last_info = {}

    @abstractmethod
    def solve(
        self, grid: Grid, starts: np.ndarray, goals: np.ndarray, deadline: float, env: Environment
    ) -> Plan:
        """Plan joint paths from ``starts`` to ``goals`` (each ``(M, 2)``) before ``deadline``
        (a ``time.perf_counter()`` value).

        Raises:
            SolverTimeout: past the deadline.
            NoSolution: the instance is unsolvable.
        """

    def _needs_replan(self, env: Environment) -> bool:
        s = env.state
        total = int(s.goals_reached.sum())
        if self._plan is None or total != self._last_reached_total:
            return True
        if self._k >= self._plan.length:
            # Plan finished: in classic mode agents rest on their goals, elsewhere replan.
            return not bool(s.on_goal()[self._agents].all())
        if self.replan_every is not None and self._k >= self.replan_every:
            return True
        # Executed positions drifted from the plan (a collision the solver did not foresee).
        return not np.array_equal(s.positions[self._agents], self._plan.paths[self._k])

    def act(self, env: Environment, budget: float) -> np.ndarray:
        s = env.state
        actions = np.zeros(env.num_agents, dtype=np.int64)
        self.last_info = {}
        if self._needs_replan(env):
            agents = np.flatnonzero(s.active)
            if agents.size == 0:
                return actions
            deadline = time.perf_counter() + budget
            try:
                plan = self.solve(env.grid, s.positions[agents], s.goals[agents], deadline, env)
            except SolverTimeout:
                self.last_info = {"timed_out": True}
                return actions
            except NoSolution:
                self.last_info = {"failed": True}
                return actions
            self._plan, self._agents, self._k = plan, agents, 0
            self._last_reached_total = int(s.goals_reached.sum())
            self.replans += 1
        assert self._plan is not None
        actions[self._agents] = path_actions(self._plan.paths, self._k)
        self._k += 1
        return actions
