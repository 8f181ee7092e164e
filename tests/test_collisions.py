"""Every collision case, with its rewards, on tiny hand-drawn worlds (env/collisions.py rules)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from primal2.env.collisions import resolve_moves
from primal2.env.environment import Environment
from primal2.world.grid import Grid

STAY, UP, DOWN, LEFT, RIGHT = range(5)

# Rows 1-4, cols 1-4 free inside a wall border.
OPEN = Grid.from_strings(
    [
        "@@@@@@",
        "@....@",
        "@....@",
        "@....@",
        "@....@",
        "@@@@@@",
    ]
)
FAR_GOAL = (4, 4)


def env_for(starts, goals=None, mode="lifelong", grid=OPEN) -> Environment:
    """Agents on ``starts``; goals default to cells no test move reaches."""
    starts = np.asarray(starts)
    if goals is None:
        free = [tuple(rc) for rc in grid.unflat(grid.free_flat)]
        taken = {tuple(s) for s in starts.tolist()}
        goals = [rc for rc in reversed(free) if rc not in taken][: len(starts)]
    return Environment(grid, len(starts), mode=mode, starts=starts, goals=goals, max_steps=50)


def step(env: Environment, actions):
    res = env.step(np.asarray(actions))
    return env.state.positions.tolist(), res


def test_wall_bump_stays_and_is_a_collision():
    env = env_for([[1, 1]])
    pos, res = step(env, [UP])
    assert pos == [[1, 1]]
    assert res.collided.tolist() == [True]
    assert res.rewards.tolist() == pytest.approx([-2.3])
    pos, res = step(env, [LEFT])
    assert pos == [[1, 1]] and res.collided.tolist() == [True]


def test_map_bound_bump():
    g = Grid.from_strings(["....", "...."])
    env = env_for([[0, 0], [1, 3]], goals=[[1, 1], [0, 1]], grid=g)
    pos, res = step(env, [UP, RIGHT])
    assert pos == [[0, 0], [1, 3]]
    assert res.collided.tolist() == [True, True]
    pos, res = step(env, [LEFT, DOWN])
    assert pos == [[0, 0], [1, 3]] and res.collided.all()


def test_swap_both_stay():
    env = env_for([[1, 1], [1, 2]])
    pos, res = step(env, [RIGHT, LEFT])
    assert pos == [[1, 1], [1, 2]]
    assert res.collided.tolist() == [True, True]
    assert res.rewards.tolist() == pytest.approx([-2.3, -2.3])


@pytest.mark.parametrize("reverse", [False, True])
def test_contested_empty_cell_lowest_id_wins(reverse):
    starts = [[1, 1], [1, 3]]
    actions = [RIGHT, LEFT]
    if reverse:
        starts, actions = starts[::-1], actions[::-1]
    env = env_for(starts)
    pos, res = step(env, actions)
    assert pos[0] == [1, 2] and pos[1] == starts[1]
    assert res.collided.tolist() == [False, True]
    assert res.rewards.tolist() == pytest.approx([-0.3, -2.3])


def test_four_way_contest():
    # All four neighbours of (2, 2) step into it; agent 0 wins whichever side it comes from.
    starts = [[3, 2], [1, 2], [2, 1], [2, 3]]
    env = env_for(starts)
    pos, res = step(env, [UP, DOWN, RIGHT, LEFT])
    assert pos == [[2, 2], [1, 2], [2, 1], [2, 3]]
    assert res.collided.tolist() == [False, True, True, True]


def test_moving_into_a_staying_agent():
    env = env_for([[1, 1], [1, 2]])
    pos, res = step(env, [RIGHT, STAY])
    assert pos == [[1, 1], [1, 2]]
    assert res.collided.tolist() == [True, False]
    assert res.rewards.tolist() == pytest.approx([-2.3, -0.3])


def test_chain_with_blocked_head_all_stay():
    # Head against the wall.
    env = env_for([[1, 2], [1, 3], [1, 4]])
    pos, res = step(env, [RIGHT, RIGHT, RIGHT])
    assert pos == [[1, 2], [1, 3], [1, 4]]
    assert res.collided.tolist() == [True, True, True]
    # Head against a staying agent; ids in reverse order along the chain.
    env = env_for([[1, 3], [1, 2], [1, 1], [1, 4]])
    pos, res = step(env, [RIGHT, RIGHT, RIGHT, STAY])
    assert pos == [[1, 3], [1, 2], [1, 1], [1, 4]]
    assert res.collided.tolist() == [True, True, True, False]


def test_chain_with_moving_head_all_move():
    env = env_for([[1, 1], [1, 2], [1, 3]])
    pos, res = step(env, [RIGHT, RIGHT, RIGHT])
    assert pos == [[1, 2], [1, 3], [1, 4]]
    assert not res.collided.any()
    assert res.rewards.tolist() == pytest.approx([-0.3] * 3)
    # The same with the head id last and a turn in the chain.
    env = env_for([[2, 1], [1, 1], [1, 2]])
    pos, res = step(env, [UP, RIGHT, DOWN])
    assert pos == [[1, 1], [1, 2], [2, 2]] and not res.collided.any()


def test_following_into_a_vacated_cell():
    env = env_for([[1, 1], [1, 2]])
    pos, res = step(env, [RIGHT, DOWN])
    assert pos == [[1, 2], [2, 2]] and not res.collided.any()


def test_chain_behind_a_contest_loser():
    # Agent 0 wins (1, 3) from agent 1, so agent 1 stays and agent 2 behind it stays too.
    env = env_for([[2, 3], [1, 2], [1, 1]])
    pos, res = step(env, [UP, RIGHT, RIGHT])
    assert pos == [[1, 3], [1, 2], [1, 1]]
    assert res.collided.tolist() == [False, True, True]


def test_chain_into_a_swap():
    env = env_for([[1, 1], [1, 2], [1, 3]])
    pos, res = step(env, [RIGHT, RIGHT, LEFT])
    assert pos == [[1, 1], [1, 2], [1, 3]] and res.collided.all()


@pytest.mark.parametrize("clockwise", [True, False])
def test_rotation_of_four_in_a_square_is_legal(clockwise):
    starts = [[1, 1], [1, 2], [2, 2], [2, 1]]
    actions = [RIGHT, DOWN, LEFT, UP] if clockwise else [DOWN, LEFT, UP, RIGHT]
    env = env_for(starts)
    pos, res = step(env, actions)
    expect = [[1, 2], [2, 2], [2, 1], [1, 1]] if clockwise else [[2, 1], [1, 1], [1, 2], [2, 2]]
    assert pos == expect and not res.collided.any()


def test_rotation_broken_by_a_contest():
    # The square (1, 1) (1, 2) (2, 2) (2, 1) rotates clockwise (agents 1-4) while agent 0 at
    # (1, 3) steps into (1, 2) and wins it from agent 1: the whole rotation stalls, and agent 0
    # cannot enter the still occupied (1, 2).
    env = env_for([[1, 3], [1, 1], [1, 2], [2, 2], [2, 1]])
    actions = [LEFT, RIGHT, DOWN, LEFT, UP]
    pos, res = step(env, actions)
    assert pos == [[1, 3], [1, 1], [1, 2], [2, 2], [2, 1]]
    assert res.collided.all()


def test_oneshot_inactive_agents_neither_move_nor_block():
    env = env_for([[1, 1], [1, 3]], goals=[[1, 2], [4, 4]], mode="oneshot")
    pos, res = step(env, [RIGHT, STAY])
    assert res.reached.tolist() == [True, False]
    assert res.rewards.tolist() == pytest.approx([5.0, -0.3])
    assert env.state.active.tolist() == [False, True]
    # Agent 1 walks into the cell where agent 0 vanished; agent 0's action is ignored.
    pos, res = step(env, [DOWN, LEFT])
    assert pos == [[1, 2], [1, 2]]
    assert res.collided.tolist() == [False, False]
    assert res.rewards.tolist() == pytest.approx([0.0, -0.3])
    assert env.state.active.tolist() == [False, True]


def test_rewards_of_arrival_and_waiting():
    # Lifelong: arrival pays +5 (and no step cost) and hands out the next goal at once.
    env = env_for([[1, 1]], goals=[[1, 2]])
    first_next = env.state.next_goals.copy()
    _, res = step(env, [RIGHT])
    assert res.reached.tolist() == [True] and res.rewards.tolist() == pytest.approx([5.0])
    assert env.state.goals.tolist() == first_next.tolist()
    _, res = step(env, [STAY])
    assert res.rewards.tolist() == pytest.approx([-0.3])
    # Classic: staying on the goal costs nothing and is not a second arrival; a collision while
    # on the goal still costs -2.
    env = env_for([[1, 1]], goals=[[1, 2]], mode="classic")
    _, res = step(env, [RIGHT])
    assert res.rewards.tolist() == pytest.approx([5.0])
    _, res = step(env, [STAY])
    assert res.reached.tolist() == [False] and res.rewards.tolist() == pytest.approx([0.0])
    _, res = step(env, [UP])
    assert res.collided.tolist() == [True] and res.rewards.tolist() == pytest.approx([-2.0])


def test_idle_reward_option():
    from primal2.env.config import RewardConfig

    env = Environment(
        OPEN, 1, starts=[[1, 1]], goals=[[4, 4]], rewards=RewardConfig(idle=-0.5), max_steps=5
    )
    assert env.step(np.array([STAY])).rewards.tolist() == pytest.approx([-0.5])
    assert env.step(np.array([RIGHT])).rewards.tolist() == pytest.approx([-0.3])


# ------------------------------------------------------------------------------------- oracle


def oracle(grid: Grid, cells: np.ndarray, actions: np.ndarray, active: np.ndarray):
    """The rules of ``env/collisions.py`` applied one at a time, to a fixpoint."""
    n = len(cells)
    target = [
        int(grid.move_table[c, a]) if active[i] else int(c)
        for i, (c, a) in enumerate(zip(cells, actions, strict=True))
    ]
    moving = [target[i] != cells[i] for i in range(n)]
    occupant = {int(cells[i]): i for i in range(n) if active[i]}
    stay = {i for i in range(n) if not moving[i]}
    for i in range(n):
        if not moving[i]:
            continue
        # Contest: a lower-id mover wants the same cell.
        if any(moving[j] and target[j] == target[i] for j in range(i)):
            stay.add(i)
        j = occupant.get(target[i])
        if j is not None and moving[j] and target[j] == cells[i]:
            stay.add(i)
    changed = True
    while changed:
        changed = False
        for i in range(n):
            if i in stay:
                continue
            j = occupant.get(target[i])
            if j is not None and j in stay:
                stay.add(i)
                changed = True
    new = np.array([cells[i] if i in stay else target[i] for i in range(n)])
    tried = active & (actions != 0)
    return new, tried & (new == cells)


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 14),
)
def test_resolve_moves_matches_oracle(seed, n):
    rng = np.random.default_rng(seed)
    grid = Grid.from_strings(["....", "..@.", "....", ".@.."])
    cells = rng.choice(grid.free_flat, size=min(n, grid.num_free), replace=False)
    actions = rng.integers(0, 5, size=cells.size)
    active = rng.random(cells.size) < 0.85
    new, collided = resolve_moves(grid.move_table, cells, actions, active, grid.num_cells)
    ref_new, ref_collided = oracle(grid, cells, actions, active)
    assert new.tolist() == ref_new.tolist()
    assert collided.tolist() == ref_collided.tolist()
    # No two active agents share a cell, and no two swapped.
    assert np.unique(new[active]).size == active.sum()
    moved = new != cells
    for i in np.flatnonzero(moved):
        for j in np.flatnonzero(moved):
            assert not (new[i] == cells[j] and new[j] == cells[i])
