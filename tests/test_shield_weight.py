"""The shield's ranking (planner.shield_weight): PIBT's candidates ordered by distance-to-goal +
weight * preference, ties by PIBT's own rules and then by the preference; exact on hand-drawn
worlds, and every joint move valid whatever the weight and the preferences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers.moves import joint_move_violations
from hypothesis import given, settings
from hypothesis import strategies as st

from primal2.env.collisions import resolve_moves
from primal2.env.environment import Environment
from primal2.errors import ConfigError
from primal2.planners._pibt import pibt_step
from primal2.planners.config import PIBTConfig, PolicyPlannerConfig
from primal2.planners.pibt import PIBTPlanner
from primal2.world.distance import distance_fields
from primal2.world.grid import Grid

CORRIDOR = ["@@@@@@@", "@.....@", "@@@@@@@"]


def step(grid: Grid, cells, goals, preference, weight, noise=None) -> np.ndarray:
    """One PIBT step in index order with ``preference (N, 5)``; the ``(N,)`` flat next cells."""
    cells = np.asarray(cells, dtype=np.int64)
    n = cells.size
    fields = distance_fields(grid)
    slots = fields.slots(np.asarray(goals, dtype=np.int64))
    occ_now = np.full(grid.num_cells, -1, dtype=np.int64)
    occ_next = np.full(grid.num_cells, -1, dtype=np.int64)
    nxt = np.empty(n, dtype=np.int64)
    pibt_step(
        grid.neighbors, fields.table, slots, cells, np.ones(n, dtype=bool),
        np.arange(n, dtype=np.int64), np.zeros((n, 5)) if noise is None else noise,
        occ_now, occ_next, nxt, np.ones((n, 5), dtype=bool),
        np.asarray(preference, dtype=np.float64), float(weight),
    )  # fmt: skip
    return nxt


def corridor_case():
    """One agent mid-corridor at (1, 3), its goal at (1, 5): right is 1 step from the goal, stay
    2, left 3. The preferences (as -log pi): stay 1, right 3, left 0 (at weight 0 the distance
    picks right, at inf the preference picks left)."""
    g = Grid.from_strings(CORRIDOR)
    here = int(g.flat(np.array([[1, 3]]))[0])
    right, left = (int(v) for v in g.flat(np.array([[1, 4], [1, 2]])))
    pref = np.full((1, 5), 50.0)  # blocked columns are never candidates anyway
    col = {int(u): a for a, u in enumerate(g.neighbors[here])}
    pref[0, col[here]], pref[0, col[right]], pref[0, col[left]] = 1.0, 3.0, 0.0
    goal = int(g.flat(np.array([[1, 5]]))[0])
    return g, here, right, left, goal, pref


ROOM = ["@@@@@", "@...@", "@...@", "@...@", "@@@@@"]


@pytest.mark.parametrize(
    "weight, wins",
    [
        # An agent at (2, 2) of a 3 x 3 room, its goal at (1, 3): up and right are 1 step from
        # it, stay 2, left and down 3. Preferences (as -log pi): up 2, right 1, stay 0, left
        # 0.6, down 4. Keys d + w*p for (up, right, stay, left, down):
        (0.0, "right"),  # (1, 1, 2, 3, 3): up and right tie; the preference picks right (1 < 2)
        (0.25, "right"),  # (1.5, 1.25, 2, 3.15, 4)
        (1.0, "right"),  # (3, 2, 2, 3.6, 7): right and stay tie; PIBT's rule, a cell nobody
        # stands on, picks right before the preference would pick stay
        (1.5, "stay"),  # (4, 2.5, 2, 3.9, 9)
        (math.inf, "stay"),  # the preference first: stay (0)
    ],
)
def test_the_weight_decides_the_candidate_as_computed_by_hand(weight, wins):
    g = Grid.from_strings(ROOM)
    here, goal = (int(v) for v in g.flat(np.array([[2, 2], [1, 3]])))
    cell = {
        name: int(g.flat(np.array([rc]))[0])
        for name, rc in {"up": (1, 2), "right": (2, 3), "stay": (2, 2), "left": (2, 1)}.items()
    }
    cell["down"] = int(g.flat(np.array([[3, 2]]))[0])
    cost = {"up": 2.0, "right": 1.0, "stay": 0.0, "left": 0.6, "down": 4.0}
    pref = np.zeros((1, 5))
    for a, u in enumerate(g.neighbors[here]):
        name = next(k for k, v in cell.items() if v == u)
        pref[0, a] = cost[name]
    nxt = step(g, [here], [goal], pref, weight)
    assert nxt[0] == cell[wins]


def test_all_zero_preferences_are_plain_pibt_whatever_the_weight():
    # A pushed agent steps aside: the same joint move at every weight as with no preference.
    g = Grid.from_strings(["@@@@@@@", "@.....@", "@@@.@@@", "@@@@@@@"])
    cells = g.flat(np.array([[1, 2], [1, 3]]))
    goals = g.flat(np.array([[1, 5], [1, 3]]))
    zero = np.zeros((2, 5))
    moves = {w: tuple(step(g, cells, goals, zero, w)) for w in (0.0, 0.5, 7.0, math.inf)}
    assert len(set(moves.values())) == 1
    # Agent 0 heads right; agent 1, on its goal in the way, is pushed into the pocket below.
    assert moves[0.0] == tuple(g.flat(np.array([[1, 3], [2, 3]])))


def test_planner_act_passes_the_weight():
    g, here, right, left, goal, pref = corridor_case()
    env = Environment(
        g,
        1,
        max_steps=4,
        seed=0,
        starts=g.unflat(np.array([here])),
        goals=g.unflat(np.array([goal])),
    )
    p = PIBTPlanner(PIBTConfig())
    p.reset(env)
    actions = {w: int(p.act(env, 1.0, preference=pref, weight=w)[0]) for w in (0.0, math.inf)}
    assert g.neighbors[here, actions[0.0]] == right
    assert g.neighbors[here, actions[math.inf]] == left


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    shape=st.tuples(st.integers(2, 8), st.integers(2, 8)),
    density=st.floats(0.0, 0.4),
    fill=st.floats(0.1, 1.0),
    weight=st.one_of(st.floats(0.0, 20.0), st.just(math.inf)),
)
def test_every_weighted_joint_move_is_valid(seed, shape, density, fill, weight):
    rng = np.random.default_rng(seed)
    grid = Grid(rng.random(shape) < density)
    free = grid.free_flat
    if free.size == 0:
        return
    n = max(1, int(fill * free.size))
    cells = rng.choice(free, n, replace=False)
    goals = rng.choice(free, n)
    pref = rng.exponential(2.0, (n, 5))  # like -log pi with Gumbel noise: any non-negative cost
    new = step(grid, cells, goals, pref, weight, noise=rng.random((n, 5)))
    # A legal move each, no vertex conflict, no swap.
    assert joint_move_violations(grid, cells, new, np.ones(n, dtype=bool)) == []
    # The env's collision rules accept the whole move: nobody is stopped.
    actions = (grid.neighbors[cells] == new[:, None]).argmax(axis=1)
    res, collided = resolve_moves(
        grid.move_table, cells, actions, np.ones(n, dtype=bool), grid.num_cells
    )
    np.testing.assert_array_equal(res, new)
    assert not collided.any()


@pytest.mark.parametrize("bad", [-0.5, float("nan")])
def test_a_negative_or_nan_weight_is_a_config_error(bad):
    with pytest.raises(ConfigError, match=r"planner\.shield_weight=(-0\.5|nan) must be >= 0"):
        PolicyPlannerConfig(shield_weight=bad)
    assert PolicyPlannerConfig(shield_weight=math.inf).shield_weight == math.inf
