"""The blocking map and the valid-action masks of each corridor convention (paper Sec. V-A-1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from primal2.config import ConventionsConfig
from primal2.env.conventions import blocking_map, corridor_headings, valid_actions
from primal2.env.state import State
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.warehouse import generate_warehouse

# One two-ended corridor, indices 0..9 from A (3, 1) to B (3, 6):
#   (3,1) (4,1) (5,1) (5,2) (5,3) (5,4) (5,5) (5,6) (4,6) (3,6)
# decision points (2, 1) and (2, 6).
U_TURN = Grid.from_strings(
    [
        "@@@@@@@@",
        "@......@",
        "@......@",
        "@.@@@@.@",
        "@.@@@@.@",
        "@......@",
        "@@@@@@@@",
    ]
)
# Three dead ends around the junction (4, 3): up (3,3) (2,3) tip (1,3); left (4,2) tip (4,1);
# right (4,4) tip (4,5).
T_JUNCTION = Grid.from_strings(
    [
        "@@@@@@@",
        "@@@.@@@",
        "@@@.@@@",
        "@@@.@@@",
        "@.....@",
        "@@@@@@@",
    ]
)
ALL = ConventionsConfig()
NONE = ConventionsConfig(no_return=False, corridor_blocking=False, no_reversing=False)


def only(**on: bool) -> ConventionsConfig:
    return ConventionsConfig(
        no_return=on.get("no_return", False),
        corridor_blocking=on.get("corridor_blocking", False),
        no_reversing=on.get("no_reversing", False),
    )


def make_state(positions, prev=None, last=None, active=None) -> State:
    """A state with the given cells; ``prev`` defaults to the positions (everyone waited),
    ``last`` to -1 (no move yet)."""
    pos = np.array(positions, dtype=np.int64).reshape(-1, 2)
    n = len(pos)
    prev = pos.copy() if prev is None else np.array(prev, dtype=np.int64).reshape(-1, 2)
    if last is None:
        last = np.full((n, 2), -1, dtype=np.int64)
    last = np.array([(-1, -1) if x is None else x for x in last], dtype=np.int64).reshape(-1, 2)
    return State(
        t=1,
        positions=pos,
        prev_positions=prev,
        last_cells=last,
        goals=pos.copy(),
        next_goals=pos.copy(),
        goal_index=np.zeros(n, dtype=np.int64),
        active=np.ones(n, dtype=bool) if active is None else np.array(active, dtype=bool),
        goals_reached=np.zeros(n, dtype=np.int64),
        arrival_time=np.full(n, -1, dtype=np.int64),
    )


def mask(grid, state, conv) -> list[list[bool]]:
    return valid_actions(grid, state, conv).tolist()


#                  stay   up     down   left   right
def row(*names: str) -> list[bool]:
    order = ("stay", "up", "down", "left", "right")
    return [n in names for n in order]


# ------------------------------------------------------------------------------ basic rules


def test_walls_and_agents_are_never_valid_targets():
    s = make_state([[1, 1], [1, 2]])
    for conv in (ALL, NONE):
        assert mask(U_TURN, s, conv)[0] == row("stay", "down")
        assert mask(U_TURN, s, conv)[1] == row("stay", "down", "right")


def test_inactive_agents_only_stay_and_do_not_block():
    s = make_state([[1, 1], [1, 2]], active=[True, False])
    m = mask(U_TURN, s, ALL)
    assert m[0] == row("stay", "down", "right")
    assert m[1] == row("stay")


# ------------------------------------------------------------------------------ no_return


def test_no_return_outside_corridors():
    # (2, 3) came from (2, 4) last step.
    s = make_state([[2, 3]], prev=[[2, 4]], last=[[2, 4]])
    assert mask(U_TURN, s, only(no_return=True))[0] == row("stay", "up", "left")
    assert mask(U_TURN, s, NONE)[0] == row("stay", "up", "left", "right")
    # After a wait, the cell one step ago is the agent's own: nothing is excluded.
    s = make_state([[2, 3]], prev=[[2, 3]], last=[[2, 4]])
    assert mask(U_TURN, s, only(no_return=True))[0] == row("stay", "up", "left", "right")


def test_no_return_applies_inside_corridors_without_no_reversing():
    # At (5, 3), moved from (5, 2) last step.
    s = make_state([[5, 3]], prev=[[5, 2]], last=[[5, 2]])
    assert mask(U_TURN, s, only(no_return=True))[0] == row("stay", "right")
    assert mask(U_TURN, s, NONE)[0] == row("stay", "left", "right")


# ------------------------------------------------------------------------------ blocking


def test_blocking_map_follows_the_direction_of_travel():
    # Agent at index 1 (4, 1) heading to A (it came from (5, 1)): A blocked, B free.
    s = make_state([[4, 1]], last=[[5, 1]])
    b = blocking_map(U_TURN, s)
    assert np.argwhere(b).tolist() == [[3, 1]]
    # Heading to B (it came from A): B blocked.
    s = make_state([[4, 1]], last=[[3, 1]])
    assert np.argwhere(blocking_map(U_TURN, s)).tolist() == [[3, 6]]
    # No known direction (it has not moved yet): both.
    s = make_state([[5, 3]])
    assert np.argwhere(blocking_map(U_TURN, s)).tolist() == [[3, 1], [3, 6]]
    # Standing on an endpoint after entering there blocks it too.
    s = make_state([[3, 6]], last=[[2, 6]])
    assert np.argwhere(blocking_map(U_TURN, s)).tolist() == [[3, 1], [3, 6]]
    # Agents outside corridors, and inactive agents, block nothing.
    s = make_state([[2, 3], [5, 3]], active=[True, False])
    assert not blocking_map(U_TURN, s).any()


def test_blocking_map_of_a_dead_end():
    # Any agent inside blocks the dead end's endpoint, whichever way it goes.
    cases = [
        ([1, 3], [2, 3], [3, 3]),
        ([2, 3], [1, 3], [3, 3]),
        ([3, 3], [4, 3], [3, 3]),
        ([4, 1], None, [4, 2]),
        ([4, 2], [4, 1], [4, 2]),
    ]
    for pos, last, endpoint in cases:
        s = make_state([pos], last=[last])
        assert np.argwhere(blocking_map(T_JUNCTION, s)).tolist() == [endpoint]


def test_corridor_blocking_mask():
    # Agent 0 waits at decision point (2, 1); agent 1 inside at (4, 1).
    toward_a = make_state([[2, 1], [4, 1]], last=[[2, 2], [5, 1]])
    toward_b = make_state([[2, 1], [4, 1]], last=[[2, 2], [3, 1]])
    on = only(corridor_blocking=True)
    assert mask(U_TURN, toward_a, on)[0] == row("stay", "up", "right")
    assert mask(U_TURN, toward_a, NONE)[0] == row("stay", "up", "down", "right")
    # Following an agent that moves away is allowed.
    assert mask(U_TURN, toward_b, on)[0] == row("stay", "up", "down", "right")
    # The agent inside moves freely along its own corridor whatever the blocking map says.
    assert mask(U_TURN, toward_a, on)[1] == row("stay", "up", "down")


def test_corridor_blocking_of_a_dead_end():
    s = make_state([[4, 3], [4, 1]], last=[[4, 4], [4, 2]])
    on = only(corridor_blocking=True)
    assert mask(T_JUNCTION, s, on)[0] == row("stay", "up", "right")
    assert mask(T_JUNCTION, s, NONE)[0] == row("stay", "up", "left", "right")


# ------------------------------------------------------------------------------ no_reversing


def test_no_reversing_inside():
    # (5, 3) heading to B: only forward; staying is invalid while a move is possible.
    s = make_state([[5, 3]], prev=[[5, 2]], last=[[5, 2]])
    assert mask(U_TURN, s, only(no_reversing=True))[0] == row("right")
    # It still holds after waits: the direction comes from the last cell, not the last step.
    s = make_state([[5, 3]], prev=[[5, 3]], last=[[5, 2]])
    assert mask(U_TURN, s, only(no_reversing=True))[0] == row("right")
    assert mask(U_TURN, s, NONE)[0] == row("stay", "left", "right")


def test_waiting_inside_only_when_nothing_else_is_possible():
    s = make_state([[5, 3], [5, 4]], last=[[5, 2], [5, 3]])
    m = mask(U_TURN, s, only(no_reversing=True))
    assert m[0] == row("stay")  # forward is occupied, back is forbidden
    assert m[1] == row("right")


def test_dead_end_tip_may_turn_back():
    s = make_state([[1, 3]], last=[[2, 3]])
    assert mask(T_JUNCTION, s, only(no_reversing=True))[0] == row("down")
    # With its only way out occupied, it waits.
    s = make_state([[1, 3], [2, 3]], last=[[2, 3], [3, 3]])
    assert mask(T_JUNCTION, s, ALL)[0] == row("stay")
    # On the way out of the dead end, no turning back toward the tip.
    s = make_state([[2, 3]], last=[[1, 3]])
    assert mask(T_JUNCTION, s, only(no_reversing=True))[0] == row("down")


def test_leaving_at_an_endpoint_may_wait():
    # At B (3, 6), coming from inside (4, 6): it may wait, and may not go back in.
    s = make_state([[3, 6]], prev=[[4, 6]], last=[[4, 6]])
    assert mask(U_TURN, s, only(no_reversing=True))[0] == row("stay", "up")
    assert mask(U_TURN, s, ALL)[0] == row("stay", "up")
    assert mask(U_TURN, s, NONE)[0] == row("stay", "up", "down")


def test_just_entered_at_an_endpoint_must_move_but_may_step_out():
    # At A (3, 1), having entered from the decision point (2, 1).
    s = make_state([[3, 1]], prev=[[2, 1]], last=[[2, 1]])
    assert mask(U_TURN, s, only(no_reversing=True))[0] == row("up", "down")
    assert mask(U_TURN, s, ALL)[0] == row("up", "down")
    # Both ways taken: it waits.
    s = make_state([[3, 1], [2, 1], [4, 1]], last=[[2, 1], None, None])
    assert mask(U_TURN, s, ALL)[0] == row("stay")


def test_unknown_direction_inside_may_go_either_way_but_must_move():
    s = make_state([[5, 3]])
    assert mask(U_TURN, s, only(no_reversing=True))[0] == row("left", "right")


@pytest.mark.parametrize(
    ("conv", "expect"),
    [
        (ALL, row("right")),
        (only(no_reversing=True), row("right")),
        (only(no_return=True), row("stay", "right")),
        (only(corridor_blocking=True), row("stay", "left", "right")),
        (NONE, row("stay", "left", "right")),
    ],
)
def test_each_convention_switches_alone(conv, expect):
    s = make_state([[5, 3]], prev=[[5, 2]], last=[[5, 2]])
    assert mask(U_TURN, s, conv)[0] == expect


# ------------------------------------------------------------------------------ headings


def test_corridor_headings():
    s = make_state(
        [[4, 1], [4, 1], [3, 1], [3, 6], [5, 3], [2, 2]],
        last=[[5, 1], [3, 1], [2, 1], [2, 6], None, [2, 3]],
    )
    # Agents 0 and 1 share a cell only for this look-up.
    cid, ta, tb = corridor_headings(U_TURN, s)
    assert cid.tolist() == [0, 0, 0, 0, 0, -1]
    assert ta.tolist() == [True, False, False, True, True, False]
    assert tb.tolist() == [False, True, True, False, True, False]


def test_corridor_headings_with_a_shared_decision_point():
    # A loop whose two endpoints (5, 2) and (5, 4) both open onto (5, 3).
    g = Grid.from_strings(
        [
            "@@@@@@@",
            "@.....@",
            "@.@@@.@",
            "@.@@@.@",
            "@.@.@.@",
            "@.....@",
            "@@@@@@@",
        ]
    )
    s = make_state([[5, 2], [5, 4]], last=[[5, 3], [5, 3]])
    _, ta, tb = corridor_headings(g, s)
    assert ta.tolist() == [False, True] and tb.tolist() == [True, False]


# ------------------------------------------------------------------------------ reference
# The same rules as whole-array numpy expressions: an independent formulation to compare the
# compiled per-agent loops against.


def reference_headings(grid: Grid, state: State) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each agent inside a corridor is heading.

    Returns:
        ``(corridor, toward_a, toward_b)``, each ``(N,)``: the corridor of each active agent (-1
        outside), and whether it moves toward endpoint A / B. An agent with no known direction (it
        has not moved since it was placed) counts as heading both ways, as in the original.
    """
    cor = grid.corridors
    pos = state.positions
    cid = np.where(state.active, cor.corridor_id[pos[:, 0], pos[:, 1]], -1)
    idx = cor.index[pos[:, 0], pos[:, 1]]
    last = state.last_cells
    known = last[:, 0] >= 0
    lr, lc = np.where(known, last[:, 0], 0), np.where(known, last[:, 1], 0)
    last_cid = np.where(known, cor.corridor_id[lr, lc], -1)
    last_idx = cor.index[lr, lc]
    inside = cid >= 0
    same = inside & known & (last_cid == cid)
    toward_b = same & (last_idx < idx)
    toward_a = same & (last_idx > idx)
    # Entered from outside: at endpoint A (heading to B) or at endpoint B. The endpoint, not the
    # decision point, tells which: both ends of a loop may open onto the same decision point.
    entered = inside & known & ~same
    ci = np.maximum(cid, 0)
    from_a = entered & (idx == 0)
    from_b = entered & (idx == cor.length[ci] - 1) & (cor.endpoint_b[ci, 0] >= 0)
    toward_b |= from_a
    toward_a |= from_b
    unknown = inside & ~known
    toward_a |= unknown
    toward_b |= unknown
    return cid, toward_a, toward_b


def reference_blocking(grid: Grid, state: State) -> np.ndarray:
    """The blocking map, ``(H, W)`` bool, nonzero only at corridor endpoints.

    An endpoint is blocked when an agent inside its corridor moves toward it, stands on it, or has
    no known direction yet. The endpoint of a dead end is blocked when any agent is inside.
    """
    cor = grid.corridors
    out = np.zeros(grid.shape, dtype=bool)
    if cor.num_corridors == 0:
        return out
    cid, toward_a, toward_b = reference_headings(grid, state)
    inside = cid >= 0
    pos = state.positions
    idx = cor.index[pos[:, 0], pos[:, 1]]
    length = cor.length[np.maximum(cid, 0)]
    dead = cor.dead_end[np.maximum(cid, 0)]
    block_a = np.zeros(cor.num_corridors, dtype=bool)
    block_b = np.zeros(cor.num_corridors, dtype=bool)
    hit_a = inside & (toward_a | (idx == 0) | dead)
    hit_b = inside & (toward_b | (idx == length - 1)) & ~dead
    block_a[cid[hit_a]] = True
    block_b[cid[hit_b]] = True
    a_ok = cor.endpoint_a[:, 0] >= 0
    b_ok = cor.endpoint_b[:, 0] >= 0
    ea, eb = cor.endpoint_a, cor.endpoint_b
    out[ea[a_ok, 0], ea[a_ok, 1]] |= block_a[a_ok]
    # A single-cell corridor has A == B: combine rather than overwrite.
    np.logical_or.at(out, (eb[b_ok, 0], eb[b_ok, 1]), block_b[b_ok])
    return out


def reference_valid_actions(
    grid: Grid,
    state: State,
    conventions: ConventionsConfig,
    blocking: np.ndarray | None = None,
) -> np.ndarray:
    """The valid-action masks of all agents.

    Args:
        grid: the world.
        state: the current state.
        conventions: which conventions apply.
        blocking: the ``(H, W)`` blocking map, if already computed for ``state``.

    Returns:
        ``(N, 5)`` bool, indexed by action (0 stay, 1 up, 2 down, 3 left, 4 right).
    """
    n = state.num_agents
    cor = grid.corridors
    cells = grid.flat(state.positions)
    active = state.active
    nbr = grid.neighbors[cells]  # (N, 5); column 0 is the cell itself
    occupied = np.zeros(grid.num_cells, dtype=bool)
    occupied[cells[active]] = True
    moves = (nbr[:, 1:] >= 0) & ~occupied[np.maximum(nbr[:, 1:], 0)]  # (N, 4)
    stay = np.ones(n, dtype=bool)

    cid_flat = cor.corridor_id.ravel()
    cid = cid_flat[cells]
    inside = cid >= 0

    outside_rules = ~inside if conventions.no_reversing else np.ones(n, dtype=bool)
    if conventions.no_return:
        prev = grid.flat(state.prev_positions)
        moves &= ~(outside_rules[:, None] & (nbr[:, 1:] == prev[:, None]))
    if conventions.corridor_blocking:
        if blocking is None:
            blocking = reference_blocking(grid, state)
        tgt = np.maximum(nbr[:, 1:], 0)
        entering = (nbr[:, 1:] >= 0) & (cid_flat[tgt] >= 0) & (cid_flat[tgt] != cid[:, None])
        moves &= ~(entering & blocking.ravel()[tgt])

    if conventions.no_reversing and inside.any():
        last = state.last_cells
        known = last[:, 0] >= 0
        last_flat = np.where(known, grid.flat(np.maximum(last, 0)), -1)
        back = nbr[:, 1:] == last_flat[:, None]
        tip = cor.is_tip.ravel()[cells]
        at_end = cor.is_endpoint.ravel()[cells]
        leaving = at_end & known & (cid_flat[np.maximum(last_flat, 0)] == cid)
        interior = inside & ~at_end
        no_back = (interior & ~tip) | (inside & leaving)
        moves &= ~(no_back[:, None] & back)
        # Waiting inside a corridor only when nothing else is possible, except when leaving.
        must_move = inside & ~leaving
        stay = np.where(must_move, ~moves.any(axis=1), stay)

    mask = np.empty((n, 5), dtype=bool)
    mask[:, 0] = stay
    mask[:, 1:] = moves
    mask[~active] = False
    mask[~active, 0] = True
    return mask


WORLDS = [generate_maze(14, 0.6, 10, seed=s) for s in range(3)] + [
    generate_maze(10, 0.3, 3, seed=5),
    generate_warehouse(3, 1, 3, 3, 1, 2, name="small-warehouse"),
]


@settings(max_examples=120, deadline=None)
@given(
    world=st.integers(0, len(WORLDS) - 1),
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40),
    flags=st.tuples(st.booleans(), st.booleans(), st.booleans()),
)
def test_compiled_masks_match_the_numpy_reference(world, seed, n, flags):
    grid = WORLDS[world]
    rng = np.random.default_rng(seed)
    cells = rng.choice(grid.free_flat, size=min(n, grid.num_free), replace=False)
    pos = grid.unflat(cells)
    # Last cells: a random free neighbour, or none; the cell one step ago: the last cell or here.
    nb = grid.neighbors[cells, 1:]
    pick = nb[np.arange(cells.size), rng.integers(0, 4, size=cells.size)]
    last = [None if (t < 0 or rng.random() < 0.2) else grid.unflat(t).tolist() for t in pick]
    prev = [
        p if (x is None or rng.random() < 0.5) else x
        for p, x in zip(pos.tolist(), last, strict=True)
    ]
    active = rng.random(cells.size) < 0.9
    s = make_state(pos, prev=prev, last=last, active=active)
    conv = ConventionsConfig(no_return=flags[0], corridor_blocking=flags[1], no_reversing=flags[2])
    got_h = corridor_headings(grid, s)
    ref_h = reference_headings(grid, s)
    for got, ref in zip(got_h, ref_h, strict=True):
        assert got.tolist() == ref.tolist()
    assert (blocking_map(grid, s) == reference_blocking(grid, s)).all()
    assert (valid_actions(grid, s, conv) == reference_valid_actions(grid, s, conv)).all()
