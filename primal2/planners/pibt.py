"""PIBT: priority inheritance with backtracking (Okumura et al.), ``planner=pibt``.

Every step, agents in priority order pick the best free cell among their own cell and its free
neighbours by the BFS distance to their goal (``distance_fields(grid)``). An agent that wants the cell of
a lower-priority agent that has not planned yet makes it plan next, inheriting the priority; that
agent may not take its parent's cell (no swaps), and if it finds no cell the parent tries its next
candidate (backtracking). The joint move has no vertex conflicts and no swaps; following into a
cell being vacated, and rotations of three or more agents, are legal (:mod:`primal2.env.collisions`).

Ties among cells equally close to an agent's goal go, in order, to the cell farthest from the
goal of the agent pushing it (a pushed agent steps out of the way, into a side pocket, rather
than ahead of its pusher along a corridor), to a cell nobody stands on, and to seeded noise.

Priority: ``elapsed + tie``, where ``elapsed`` counts the steps since the agent last reached a
goal (reset to 0 on arrival, and held at 0 while a classic-MAPF agent stands on its goal, so it
can be pushed away and comes back), and ``tie`` is a distinct seeded fraction in [0, 1) per agent.
The highest-priority agent always moves along a shortest path on graphs where every edge lies on
a cycle (the warehouse); as an agent's priority grows while it is away from its goal, in lifelong
MAPF every agent keeps reaching goals there. PIBT is not complete for one-shot or classic MAPF: in
dead-end corridors agents can block each other for good.

Serves all three modes: vanished one-shot agents are absent from the world. The kernel is
:func:`primal2.planners._pibt.pibt_step`; a step for 2048 agents on the warehouse takes a few
milliseconds (``benchmarks/bench_pibt.py``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from primal2.planners._pibt import pibt_step
from primal2.planners.base import Planner, register_planner
from primal2.planners.config import PIBTConfig
from primal2.world.distance import distance_fields

if TYPE_CHECKING:
    from primal2.env.environment import Environment


@register_planner("pibt", PIBTConfig)
class PIBTPlanner(Planner):
    """PIBT over the grid's distance fields; ``planner.seed`` fixes the tie-breaks.

    Attributes:
        elapsed: ``(N,)`` int64 steps since each agent's last arrival (the priority's integer
            part).
        tie: ``(N,)`` float64 distinct fractions in [0, 1) (the priority's tie-breaker).
    """

    cfg: PIBTConfig

    def reset(self, env: Environment) -> None:
        super().reset(env)
        n = env.num_agents
        self.rng = np.random.default_rng(np.random.SeedSequence([self.cfg.seed, env.seed]))
        self.tie = self.rng.permutation(n).astype(np.float64) / max(n, 1)
        self.elapsed = np.zeros(n, dtype=np.int64)
        self._reached = env.state.goals_reached.copy()
        self._occ_now = np.full(env.grid.num_cells, -1, dtype=np.int64)
        self._occ_next = np.full(env.grid.num_cells, -1, dtype=np.int64)
        self._next = np.empty(n, dtype=np.int64)
        self._all = np.ones((n, 5), dtype=bool)
        self.last_info = {}
        # Load the compiled kernel now, so that the first timed step is not charged for it.
        none = np.zeros(0, dtype=np.int64)
        pibt_step(
            env.grid.neighbors,
            distance_fields(env.grid).table,
            none,
            none,
            np.zeros(0, dtype=bool),
            none,
            np.zeros((0, 5)),
            self._occ_now,
            self._occ_next,
            none,
            np.zeros((0, 5), dtype=bool),
            np.zeros((0, 5)),
            0.0,  # a float weight, as act passes: the same compiled signature
        )

    def priorities(self, env: Environment) -> np.ndarray:
        """Update and return the ``(N,)`` priorities ``elapsed + tie`` of the current state."""
        s = env.state
        arrived = s.goals_reached != self._reached
        self._reached = s.goals_reached.copy()
        self.elapsed = np.where(arrived | s.on_goal(), 0, self.elapsed + 1)
        return self.elapsed + self.tie

    def act(
        self,
        env: Environment,
        budget: float,
        preference: np.ndarray | None = None,
        weight: float = math.inf,
    ) -> np.ndarray:
        """The joint move; ``preference (N, 5)`` (lower first, e.g. a learned policy's
        ``-log pi`` for its shield) joins the distance to the goal in ranking each agent's
        candidates: by ``distance + weight * preference``, ties by PIBT's own rules and then by
        ``preference`` (``weight = inf``, the default: by ``preference``, ties by distance)."""
        grid, s = env.grid, env.state
        n = env.num_agents
        cells = grid.flat(s.positions)
        priority = self.priorities(env)
        agents = np.flatnonzero(s.active)
        order = agents[np.argsort(-priority[agents])]  # priorities are distinct
        slots = np.zeros(n, dtype=np.int64)
        slots[agents] = distance_fields(grid).slots(grid.flat(s.goals[agents]))
        noise = self.rng.random((n, 5))
        pibt_step(
            grid.neighbors,
            distance_fields(grid).table,
            slots,
            cells,
            s.active,
            order,
            noise,
            self._occ_now,
            self._occ_next,
            self._next,
            env.valid_actions() if self.cfg.conventions else self._all,
            np.zeros((n, 5)) if preference is None else np.asarray(preference, dtype=np.float64),
            float(weight),
        )
        # The action is the column of Grid.neighbors that leads to the planned cell (0 = stay).
        return (grid.neighbors[cells] == self._next[:, None]).argmax(axis=1).astype(np.int64)
