"""Placement of starts and goals, and the seeded lifelong goal sequences.

Placement (the paper's Sec. V-A-3): first goals go on distinct free cells, then each agent gets a
start in its goal's connected component, not on another start, at least ``start_goal_distance``
(Euclidean) from its goal, and, with the corridor rule, with at most one agent starting inside any
corridor (endpoints included; decision points and open cells have no limit).

Lifelong goals are a pure function of ``(seed, agent id, goal index)``: goal ``k + 1`` of agent
``i`` is drawn by a counter-based hash from the free cells of the agent's component, rejecting
cells within Chebyshev distance ``new_goal_distance - 1`` of goal ``k`` (the original's "outside
the ±2 square"). Every planner therefore meets the same task sequence, whatever it does. Unlike
the original, a new goal may coincide with another agent's current goal: excluding those would
make the sequence depend on the planner.
"""

from __future__ import annotations

import numpy as np

from primal2.env.config import EnvConfig
from primal2.errors import ConfigError
from primal2.world.corridors import corridors
from primal2.world.grid import Grid

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """A vectorized splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        x = (x + np.uint64(0x9E3779B97F4A7C15)) & _MASK64
        x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _MASK64
        x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _MASK64
        return x ^ (x >> np.uint64(31))


def hash_uniform(seed: int, *keys: np.ndarray) -> np.ndarray:
    """Deterministic uniform floats in [0, 1) from a seed and integer key arrays (broadcast)."""
    h = _splitmix64(np.asarray([seed & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64))
    for k in keys:
        h = _splitmix64(h ^ np.asarray(k).astype(np.uint64))
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


class ComponentCells:
    """Free cells grouped by connected component, for uniform draws within a component."""

    def __init__(self, grid: Grid):
        comp = grid.components.ravel()
        free = grid.free_flat
        order = np.argsort(comp[free], kind="stable")
        self.cells = free[order]  # (F,) flat cells sorted by component
        self.sizes = grid.component_sizes
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(np.int64)
        self.component = comp

    def draw(self, components: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One cell per entry: ``u`` in [0, 1) picks uniformly within ``components``."""
        size = self.sizes[components]
        k = np.minimum((u * size).astype(np.int64), size - 1)
        return self.cells[self.offsets[components] + k]


def place_agents(
    grid: Grid,
    num_agents: int,
    seed: int,
    start_goal_distance: float = EnvConfig.start_goal_distance,
    corridor_rule: bool = EnvConfig.corridor_placement,
    max_rounds: int = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw starts and first goals.

    Returns:
        ``(starts, goals)``, each ``(N, 2)`` int64.

    Raises:
        ConfigError: more agents than free cells, or no placement that meets the rules.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5EED]))
    comps = ComponentCells(grid)
    eligible = grid.free_flat[grid.component_sizes[comps.component[grid.free_flat]] >= 2]
    if num_agents > eligible.size:
        raise ConfigError(
            f"env.num_agents={num_agents} exceeds the {eligible.size} free cells of {grid.name} "
            "(in components of two or more cells)"
        )
    if num_agents < 1:
        raise ConfigError(f"env.num_agents={num_agents} must be >= 1")
    goals = rng.choice(eligible, size=num_agents, replace=False)
    goal_comp = comps.component[goals]
    cid = corridors(grid).corridor_id.ravel()
    taken = np.zeros(grid.num_cells, dtype=bool)
    corridor_used = np.zeros(corridors(grid).num_corridors + 1, dtype=bool)  # last slot: outside
    starts = np.full(num_agents, -1, dtype=np.int64)
    min_d2 = float(start_goal_distance) ** 2
    gr, gc = np.divmod(goals, grid.width)

    def acceptable(agents: np.ndarray, cand: np.ndarray) -> np.ndarray:
        r, c = np.divmod(cand, grid.width)
        d2 = (r - gr[agents]) ** 2 + (c - gc[agents]) ** 2
        ok = ~taken[cand] & (d2 >= min_d2)
        if corridor_rule:
            ok &= (cid[cand] < 0) | ~corridor_used[cid[cand]]
        return ok

    todo = np.arange(num_agents)
    for _ in range(max_rounds):
        if todo.size == 0:
            break
        cand = comps.draw(goal_comp[todo], rng.random(todo.size))
        ok = acceptable(todo, cand)
        # Keep the first proposal per cell and, with the corridor rule, per corridor.
        idx = np.flatnonzero(ok)
        _, first = np.unique(cand[idx], return_index=True)
        idx = idx[first]
        if corridor_rule:
            inside = cid[cand[idx]] >= 0
            _, first_c = np.unique(cid[cand[idx[inside]]], return_index=True)
            idx = np.concatenate([idx[~inside], idx[inside][first_c]])
        starts[todo[idx]] = cand[idx]
        taken[cand[idx]] = True
        if corridor_rule:
            c_in = cid[cand[idx]]
            corridor_used[c_in[c_in >= 0]] = True
        todo = todo[starts[todo] < 0]
    # Exhaustive fallback for the few agents random proposals missed.
    for a in todo:
        pool = comps.cells[comps.offsets[goal_comp[a]] : comps.offsets[goal_comp[a] + 1]]
        ok = pool[acceptable(np.full(pool.size, a), pool)]
        if ok.size == 0:
            rule = (
                " with env.corridor_placement=true (at most one agent per corridor)"
                if corridor_rule
                else ""
            )
            raise ConfigError(
                f"cannot place env.num_agents={num_agents} agents on {grid.name}{rule}: agent {a} "
                "has no free start left"
            )
        starts[a] = ok[int(rng.integers(ok.size))]
        taken[starts[a]] = True
        if corridor_rule and cid[starts[a]] >= 0:
            corridor_used[cid[starts[a]]] = True
    return grid.unflat(starts), grid.unflat(goals)


class GoalSequences:
    """The seeded lifelong goal sequences of a team.

    Args:
        grid: the world.
        seed: the episode seed.
        new_goal_distance: a new goal lies at Chebyshev distance >= this from the goal just
            reached (3 in the paper's code: outside the ±2 square).
        max_attempts: rejection-sampling attempts before any other cell of the component is taken.
    """

    def __init__(
        self,
        grid: Grid,
        seed: int,
        new_goal_distance: int = EnvConfig.new_goal_distance,
        max_attempts: int = 64,
    ):
        self.grid = grid
        self.seed = int(seed)
        self.new_goal_distance = int(new_goal_distance)
        self.max_attempts = int(max_attempts)
        self._comps = ComponentCells(grid)

    def following(self, agents: np.ndarray, index: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The goal after ``goal``.

        Args:
            agents: ``(M,)`` agent ids.
            index: ``(M,)`` index of ``goal`` in each agent's sequence.
            goal: ``(M, 2)`` that goal.

        Returns:
            ``(M, 2)`` goal ``index + 1`` of each agent.
        """
        agents = np.asarray(agents, dtype=np.int64)
        index = np.asarray(index, dtype=np.int64)
        goal = np.asarray(goal, dtype=np.int64)
        out = np.empty_like(goal)
        comp = self._comps.component[self.grid.flat(goal)]
        todo = np.arange(agents.size)
        for attempt in range(self.max_attempts + 1):
            if todo.size == 0:
                break
            u = hash_uniform(self.seed, agents[todo], index[todo] + 1, np.full(todo.size, attempt))
            cand = self.grid.unflat(self._comps.draw(comp[todo], u))
            far = np.abs(cand - goal[todo]).max(axis=1) >= self.new_goal_distance
            if attempt == self.max_attempts:  # a tiny component: anything but the same cell
                far = (cand != goal[todo]).any(axis=1) | (self._comps.sizes[comp[todo]] == 1)
            out[todo[far]] = cand[far]
            todo = todo[~far]
        # Components of two cells can still miss by chance: take the other cell.
        for a in todo:
            pool = self._comps.cells[
                self._comps.offsets[comp[a]] : self._comps.offsets[comp[a] + 1]
            ]
            other = pool[pool != self.grid.flat(goal[a])]
            out[a] = self.grid.unflat(other[0] if other.size else pool[0])
        return out
