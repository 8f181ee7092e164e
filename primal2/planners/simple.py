"""Two reference planners: ``random`` and ``greedy``."""

from __future__ import annotations

import numpy as np

from primal2.env.environment import Environment
from primal2.planners.base import Planner, register_planner
from primal2.planners.config import GreedyPlannerConfig, RandomPlannerConfig
from primal2.world.distance import distance_fields


@register_planner("random", RandomPlannerConfig)
class RandomPlanner(Planner):
    """Uniformly random actions, among the valid ones by default (``planner.valid_only``)."""

    cfg: RandomPlannerConfig

    def reset(self, env: Environment) -> None:
        super().reset(env)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.cfg.seed, env.seed]))

    def act(self, env: Environment, budget: float) -> np.ndarray:
        n = env.num_agents
        if self.cfg.valid_only:
            mask = env.valid_actions()
        else:
            mask = np.ones((n, 5), dtype=bool)
        # argmax of masked uniform noise = a uniform pick among the allowed actions
        return (self.rng.random((n, 5)) * mask + mask).argmax(axis=1)


@register_planner("greedy", GreedyPlannerConfig)
class GreedyPlanner(Planner):
    """Each agent steps along its distance field to its goal, and waits when the best cell is held.

    Ties go to the lowest action id. Other agents are ignored except as occupants of the one cell
    the agent wants, so greedy teams deadlock in corridors: it is a floor, not a baseline.
    """

    def act(self, env: Environment, budget: float) -> np.ndarray:
        grid, s = env.grid, env.state
        cells = grid.flat(s.positions)
        nbr = grid.neighbors[cells]  # (N, 5), column 0 = own cell
        dist = distance_fields(grid)
        d = dist.lookup(grid.flat(s.goals), np.maximum(nbr, 0)).astype(np.int64)
        d[nbr < 0] = np.iinfo(np.int64).max
        best = d.argmin(axis=1)
        occupied = np.zeros(grid.num_cells, dtype=bool)
        occupied[cells[s.active]] = True
        target = nbr[np.arange(cells.size), best]
        blocked = (best != 0) & occupied[np.maximum(target, 0)]
        return np.where(blocked | ~s.active, 0, best)
