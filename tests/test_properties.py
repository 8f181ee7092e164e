"""Invariants of the environment over many random steps (hypothesis).

The default run takes 10^4 steps in total over random mazes and the warehouse, every mode, random
and valid-only actions; ``-m slow`` runs a ten times larger sweep.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from primal2.env.config import ConventionsConfig, Mode
from primal2.env.environment import Environment
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.warehouse import generate_warehouse

STEPS = 200


@cache
def world(kind: str, seed: int) -> Grid:
    if kind == "warehouse":
        return generate_warehouse()
    size, density, length = [(12, 0.3, 4), (16, 0.6, 10), (20, 0.45, 20), (9, 0.2, 1)][seed % 4]
    return generate_maze(size, density, length, seed=seed)


def run_and_check(env: Environment, rng: np.random.Generator, steps: int, valid_only: bool) -> int:
    """Step ``env`` with random actions, checking every invariant after every step; returns the
    number of steps taken."""
    grid = env.grid
    comp = grid.components
    free = grid.free.ravel()
    n = env.num_agents
    reached_per_agent = np.zeros(n, dtype=np.int64)
    gone = np.zeros(n, dtype=bool)
    taken = 0
    for _ in range(steps):
        if env.done:
            break
        # A step makes a new state and leaves the old one as it was.
        before = env.state
        positions_before = before.positions.copy()
        if valid_only:
            mask = env.valid_actions()
            assert mask.any(axis=1).all()  # every agent always has a valid action
            actions = (rng.random(mask.shape) * mask + mask).argmax(axis=1)
        else:
            actions = rng.integers(0, 5, size=n)
        res = env.step(actions)
        s = env.state
        taken += 1
        act = s.active
        pos = s.positions
        # Nothing lost.
        assert pos.shape == (n, 2) and s.goals.shape == (n, 2)
        assert (before.positions == positions_before).all() and s is not before
        # Nobody in a wall, nobody off the map, moves of at most one cell.
        assert grid.in_bounds(pos).all()
        old, new = grid.flat(before.positions), grid.flat(pos)
        assert free[new].all()
        assert (np.abs(pos - before.positions).sum(axis=1) <= 1).all()
        # No two active agents share a cell.
        assert np.unique(new[act]).size == act.sum()
        # No swaps: nobody moved into the cell of an agent that moved into theirs.
        was_at = np.full(grid.num_cells, -1)
        was_at[old[before.active]] = np.flatnonzero(before.active)
        movers = np.flatnonzero(old != new)
        j = was_at[new[movers]]
        assert not (new[j[j >= 0]] == old[movers[j >= 0]]).any()
        # Collisions only for movers that stayed; inactive agents never move.
        stayed = (pos == before.positions).all(axis=1)
        assert not (res.collided & ~stayed).any()
        assert not (res.collided & (actions == 0)).any()
        assert stayed[~before.active].all()
        # Reached agents stood on their goal of the step before.
        reached = res.reached
        assert (pos[reached] == before.goals[reached]).all()
        assert not (reached & ~before.active).any()
        reached_per_agent += reached
        assert (s.goals_reached == reached_per_agent).all()
        assert env.stats.goals_reached == reached_per_agent.sum()
        assert sum(env.stats.reached_per_step) == reached_per_agent.sum()
        if env.mode == Mode.oneshot:
            # Gone after arrival, and never back.
            gone |= reached
            assert (act == ~gone).all()
            assert (s.goals_reached <= 1).all()
        else:
            assert act.all()
        if env.mode == Mode.lifelong:
            new = reached
            assert (s.goal_index == s.goals_reached).all()
            if new.any():
                old, fresh = before.goals[new], s.goals[new]
                assert (np.abs(fresh - old).max(axis=1) >= 3).all() or grid.num_free < 9
                assert (comp[fresh[:, 0], fresh[:, 1]] == comp[old[:, 0], old[:, 1]]).all()
                assert grid.is_free(fresh).all()
                assert (fresh == before.next_goals[new]).all()
            assert (s.goals[~new] == before.goals[~new]).all()
        else:
            assert (s.goals == before.goals).all()
        assert res.done == env.done
    return taken


CONVENTIONS = [
    ConventionsConfig(),
    ConventionsConfig(no_return=False, corridor_blocking=False, no_reversing=False),
    ConventionsConfig(no_reversing=False),
]


def episodes(max_examples: int, steps: int):
    @settings(
        max_examples=max_examples,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
        derandomize=True,
    )
    @given(
        kind=st.sampled_from(["maze", "maze", "maze", "warehouse"]),
        world_seed=st.integers(0, 7),
        seed=st.integers(0, 2**31 - 1),
        n=st.integers(1, 48),
        mode=st.sampled_from(list(Mode)),
        valid_only=st.booleans(),
        conv=st.sampled_from(range(len(CONVENTIONS))),
    )
    def check(kind, world_seed, seed, n, mode, valid_only, conv):
        grid = world(kind, world_seed)
        if kind == "warehouse":
            n *= 8
        n = min(n, grid.num_free // 3)
        env = Environment(
            grid,
            n,
            mode=mode,
            seed=seed,
            max_steps=steps,
            conventions=CONVENTIONS[conv],
            corridor_placement=kind == "maze",
        )
        taken = run_and_check(env, np.random.default_rng(seed), steps, valid_only)
        check.steps += taken

    check.steps = 0
    return check


_default = episodes(max_examples=60, steps=STEPS)


def test_invariants_over_random_episodes():
    _default.steps = 0
    _default()
    # Episodes end early only in one-shot and classic modes; the total stays above 10^4.
    assert _default.steps >= 10_000


@pytest.mark.slow
def test_invariants_over_a_larger_sweep():
    big = episodes(max_examples=400, steps=2 * STEPS)
    big()
    assert big.steps >= 100_000
