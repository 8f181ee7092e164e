"""The blocking map and the valid-action masks of each corridor convention (paper Sec. V-A-1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from primal2.env.config import ConventionsConfig
from primal2.env.conventions import (
    blocking_map,
    corridor_headings,
    deadlocked,
    valid_actions,
)
from primal2.env.environment import Environment
from primal2.env.state import State
from primal2.world.corridors import corridors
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


def composed_conventions(*overrides: str) -> ConventionsConfig:
    from helpers.config import compose_config

    return compose_config(*overrides).conventions


def test_ablation_no_conventions_turns_back_inside_a_corridor_after_one_wait():
    # The paper's Fig. 7 variant 1 drops the corridor conventions (Sec. V-A-1) and keeps the
    # action space's no-return rule (Sec. IV-B), which then holds inside corridors too, as in
    # the original's valid actions without conventions.
    ablation = composed_conventions("+experiment=ablation_no_conventions")
    full = composed_conventions("+experiment=primal2")
    assert ablation.no_return and not ablation.corridor_blocking and not ablation.no_reversing
    env = Environment(U_TURN, 1, "lifelong", starts=[[5, 2]], goals=[[1, 1]], conventions=ablation)
    env.step(np.array([4]))  # right, along the corridor, to (5, 3)
    assert env.valid_actions()[0].tolist() == row("stay", "right")
    assert valid_actions(U_TURN, env.state, full)[0].tolist() == row("right")
    # Not straight back, but after one wait: the cell one step ago is then its own.
    env.step(np.array([0]))
    assert env.valid_actions()[0].tolist() == row("stay", "left", "right")
    assert valid_actions(U_TURN, env.state, full)[0].tolist() == row("right")
    env.step(np.array([3]))  # left: back toward (5, 2), inside the corridor
    assert env.state.positions.tolist() == [[5, 2]]
    # conventions.no_return=false lifts the rule too (everywhere): straight back at once.
    free = composed_conventions(
        "+experiment=ablation_no_conventions", "conventions.no_return=false"
    )
    env = Environment(U_TURN, 1, "lifelong", starts=[[5, 2]], goals=[[1, 1]], conventions=free)
    env.step(np.array([4]))
    assert env.valid_actions()[0].tolist() == row("stay", "left", "right")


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


# ------------------------------------------------------------------------------ deadlocks

ORIGINAL = ConventionsConfig(reverse_in_deadlock=False)
# A grid of two-ended corridors of two cells between decision points; (4, 4) is the middle one.
STREETS = Grid.from_strings(
    [
        "@@@@@@@@@",
        "@.......@",
        "@.@@.@@.@",
        "@.@@.@@.@",
        "@.......@",
        "@.@@.@@.@",
        "@.@@.@@.@",
        "@.......@",
        "@@@@@@@@@",
    ]
)


def test_head_on_the_queue_heading_to_b_yields_on_a_tie():
    # (5, 2) heads to B, (5, 3) to A: both wait forever under the original's rule.
    s = make_state([[5, 2], [5, 3]], last=[[5, 1], [5, 4]])
    assert mask(U_TURN, s, ORIGINAL) == [row("stay"), row("stay")]
    assert deadlocked(U_TURN, s).tolist() == [True, False]
    # The yielding agent must turn back; the other waits for it.
    assert mask(U_TURN, s, ALL) == [row("left"), row("stay")]


def test_head_on_the_shorter_queue_yields():
    # Two heading to B ((5, 1), (5, 2)) against one heading to A ((5, 3)).
    s = make_state([[5, 1], [5, 2], [5, 3]], last=[[4, 1], [5, 1], [5, 4]])
    assert deadlocked(U_TURN, s).tolist() == [False, False, True]
    assert mask(U_TURN, s, ALL) == [row("stay"), row("stay"), row("right")]
    # An agent behind a gap is not in the queue: one against one again, B yields.
    s = make_state([[5, 2], [5, 3], [5, 5]], last=[[5, 1], [5, 4], [5, 6]])
    assert deadlocked(U_TURN, s).tolist() == [True, False, False]


# A dead end of four cells, endpoint (3, 2) to the tip (6, 2), off the open area above.
DEAD_END = Grid.from_strings(
    ["@@@@@@@", "@.....@", "@.....@", "@@.@@@@", "@@.@@@@", "@@.@@@@", "@@.@@@@", "@@@@@@@"]
)


def test_head_on_in_a_dead_end_the_queue_heading_to_the_tip_yields():
    # Two heading in ((3, 2), (4, 2)) meet one heading out ((5, 2)): the queue heading in is the
    # longer, but only it can get out, so it yields; the one heading out waits.
    s = make_state([[3, 2], [4, 2], [5, 2]], last=[[2, 2], [3, 2], [6, 2]])
    assert deadlocked(DEAD_END, s).tolist() == [True, True, False]
    assert mask(DEAD_END, s, ALL) == [row("up"), row("stay"), row("stay")]


def test_a_yielding_agent_waits_while_the_cell_behind_is_taken():
    # (5, 2) yields, but (5, 1) behind it is held by an agent moving away (to A).
    s = make_state([[5, 2], [5, 3], [5, 1]], last=[[5, 1], [5, 4], [5, 2]])
    assert deadlocked(U_TURN, s).tolist() == [True, False, False]
    assert mask(U_TURN, s, ALL) == [row("stay"), row("stay"), row("up")]


def test_agents_moving_apart_or_not_yet_moved_are_not_deadlocked():
    s = make_state([[5, 2], [5, 3]], last=[[5, 3], [5, 2]])  # back to back
    assert not deadlocked(U_TURN, s).any()
    s = make_state([[5, 2], [5, 3]], last=[[5, 1], None])  # the second may go either way
    assert not deadlocked(U_TURN, s).any()


def test_a_jammed_decision_point_the_shortest_queue_yields():
    # (4, 4) may only wait: each of its four ways out is the endpoint of a corridor, held by an
    # agent about to leave onto it. The down corridor's queue is the shortest (1 agent), so it
    # turns back to leave by its far end. In the other queues (2 each), the agent that has just
    # entered at the far endpoint must step back out (as under the original's rule); the
    # others, and (4, 4), wait.
    s = make_state(
        [[4, 4], [3, 4], [2, 4], [5, 4], [4, 3], [4, 2], [4, 5], [4, 6]],
        last=[None, [2, 4], [1, 4], [6, 4], [4, 2], [4, 1], [4, 6], [4, 7]],
    )
    stay, up, left, right = row("stay"), row("up"), row("left"), row("right")
    assert mask(STREETS, s, ORIGINAL) == [stay, stay, up, stay, stay, left, stay, right]
    original = valid_actions(STREETS, s, ORIGINAL)
    yields = [False, False, False, True, False, False, False, False]
    assert deadlocked(STREETS, s, original).tolist() == yields
    assert mask(STREETS, s, ALL) == [stay, stay, up, row("down"), stay, left, stay, right]
    # Once it has turned back, (4, 4) may follow it down and the jam is over.
    s = make_state(
        [[4, 4], [3, 4], [2, 4], [6, 4], [4, 3], [4, 2], [4, 5], [4, 6]],
        last=[None, [2, 4], [1, 4], [5, 4], [4, 2], [4, 1], [4, 6], [4, 7]],
    )
    assert mask(STREETS, s, ALL)[0] == row("stay", "down")
    assert not deadlocked(STREETS, s, valid_actions(STREETS, s, ALL)).any()


def test_a_decision_point_with_a_way_out_is_not_jammed():
    s = make_state([[4, 4], [3, 4], [5, 4], [4, 3]], last=[None, [2, 4], [6, 4], [4, 2]])
    assert mask(STREETS, s, ALL)[0] == row("stay", "right")
    assert not deadlocked(STREETS, s, valid_actions(STREETS, s, ALL)).any()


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
    cor = corridors(grid)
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
    cor = corridors(grid)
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


def reference_deadlocked(grid: Grid, state: State, mask: np.ndarray | None = None) -> np.ndarray:
    """The yielding queues of ``reverse_in_deadlock``, corridor by corridor (see
    :func:`primal2.env.conventions.deadlocked`)."""
    cor = corridors(grid)
    n = state.num_agents
    out = np.zeros(n, dtype=bool)
    cid, toward_a, toward_b = reference_headings(grid, state)
    # +1 heading to B, -1 to A, 0 both ways (not moved yet)
    heading = toward_b.astype(int) - toward_a.astype(int)
    agent_at = {tuple(p): i for i, p in enumerate(state.positions.tolist()) if cid[i] >= 0}

    def lane(k: int) -> tuple[list[int], list[int]]:
        who = [agent_at.get(tuple(c), -1) for c in cor.corridor_cells(k).tolist()]
        return who, [heading[a] if a >= 0 else 0 for a in who]

    def run(h: list[int], j: int, step: int) -> list[int]:
        """Indices of the run of h[j]'s heading from j on, stepping by step."""
        out_idx = []
        while 0 <= j < len(h) and h[j] != 0 and (not out_idx or h[j] == h[out_idx[0]]):
            out_idx.append(j)
            j += step
        return out_idx

    for k in range(cor.num_corridors):
        who, h = lane(k)
        for j in range(len(h) - 1):
            if h[j] == 1 and h[j + 1] == -1:
                to_b, to_a = run(h, j, -1), run(h, j + 1, 1)
                b_yields = cor.dead_end[k] or len(to_b) <= len(to_a)
                for m in to_b if b_yields else to_a:
                    out[who[m]] = True
    if mask is None:
        return out
    for x in range(n):
        if not state.active[x] or cid[x] >= 0 or mask[x, 1:].any():
            continue
        options = []
        for a in range(1, 5):
            t = grid.neighbors[grid.flat(state.positions[x : x + 1])[0], a]
            if t < 0:
                continue
            j = agent_at.get(tuple(grid.unflat(t).tolist()), -1)
            if j < 0:
                continue
            k = cid[j]
            if cor.dead_end[k]:
                continue
            who, h = lane(k)
            i = int(cor.index.ravel()[t])
            if i == 0 and h[i] == -1:
                options.append((len(run(h, i, 1)), k, [who[m] for m in run(h, i, 1)]))
            elif i == len(h) - 1 and h[i] == 1:
                options.append((len(run(h, i, -1)), k, [who[m] for m in run(h, i, -1)]))
        if options:
            out[min(options)[2]] = True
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
    if not (conventions.no_reversing and conventions.reverse_in_deadlock):
        return _reference_masks(grid, state, conventions, blocking, None)
    head_on = reference_deadlocked(grid, state)
    mask = _reference_masks(grid, state, conventions, blocking, head_on)
    return _reference_masks(
        grid, state, conventions, blocking, reference_deadlocked(grid, state, mask)
    )


def _reference_masks(grid, state, conventions, blocking, may_reverse) -> np.ndarray:
    n = state.num_agents
    if may_reverse is None:
        may_reverse = np.zeros(n, dtype=bool)
    cor = corridors(grid)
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
        no_back = ((interior & ~tip) | (inside & leaving)) & ~may_reverse
        moves &= ~(no_back[:, None] & back)
        # Waiting inside a corridor only when nothing else is possible, except when leaving
        # (and not yielding).
        must_move = inside & (~leaving | may_reverse)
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
    flags=st.tuples(st.booleans(), st.booleans(), st.booleans(), st.booleans()),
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
    conv = ConventionsConfig(
        no_return=flags[0],
        corridor_blocking=flags[1],
        no_reversing=flags[2],
        reverse_in_deadlock=flags[3],
    )
    got_h = corridor_headings(grid, s)
    ref_h = reference_headings(grid, s)
    for got, ref in zip(got_h, ref_h, strict=True):
        assert got.tolist() == ref.tolist()
    assert (blocking_map(grid, s) == reference_blocking(grid, s)).all()
    assert (valid_actions(grid, s, conv) == reference_valid_actions(grid, s, conv)).all()


@settings(max_examples=100, deadline=None)
@given(
    world=st.integers(0, len(WORLDS) - 1),
    seed=st.integers(0, 2**32 - 1),
    fill=st.floats(0.3, 0.95),
)
def test_in_a_deadlock_only_turning_back_is_added(world, seed, fill):
    # Crowded states, where head-on queues and jammed decision points are common.
    grid = WORLDS[world]
    rng = np.random.default_rng(seed)
    cells = rng.choice(grid.free_flat, size=max(1, int(fill * grid.num_free)), replace=False)
    nb = grid.neighbors[cells, 1:]
    pick = nb[np.arange(cells.size), rng.integers(0, 4, size=cells.size)]
    last = [None if (t < 0 or rng.random() < 0.1) else grid.unflat(t).tolist() for t in pick]
    s = make_state(grid.unflat(cells), last=last)
    on, off = valid_actions(grid, s, ALL), valid_actions(grid, s, ORIGINAL)
    assert (on == reference_valid_actions(grid, s, ALL)).all()
    assert on.any(axis=1).all()
    changed = np.flatnonzero((on != off).any(axis=1))
    inside = corridors(grid).corridor_id.ravel()[cells] >= 0
    assert inside[changed].all()
    for i in changed:
        added = np.flatnonzero(on[i, 1:] & ~off[i, 1:]) + 1
        assert [grid.neighbors[cells[i], a] for a in added] == [
            grid.flat(s.last_cells[i : i + 1])[0]
        ]
        assert not (off[i, 1:] & ~on[i, 1:]).any()  # no move is taken away; only waiting


def test_a_head_on_meeting_in_an_episode_is_resolved():
    # Two rooms joined by the corridor (2, 4)-(2, 8). Both agents enter it at once (it is empty,
    # so neither endpoint is blocked) and contest (2, 6): agent 0 wins, agent 1 stays. Under the
    # original's rule they then wait forever.
    from primal2.env.environment import Environment

    grid = Grid.from_strings(
        ["@@@@@@@@@@@@@", "@...@@@@@...@", "@...........@", "@...@@@@@...@", "@@@@@@@@@@@@@"]
    )
    for conv, expect in ((ORIGINAL, [row("stay"), row("stay")]), (ALL, [row("left"), row("stay")])):
        env = Environment(
            grid, 2, mode="classic", starts=[[2, 3], [2, 9]], goals=[[2, 11], [2, 1]],
            conventions=conv,
        )  # fmt: skip
        for _ in range(3):
            env.step(np.array([4, 3]))  # both step in, then meet
        assert env.state.positions.tolist() == [[2, 6], [2, 7]]
        assert env.valid_actions().tolist() == expect
        if conv is ALL:  # agent 0 backs out, and agent 1 follows it through the corridor
            env.step(np.array([3, 0]))
            for _ in range(2):
                assert env.valid_actions()[:, 3].all()
                env.step(np.array([3, 3]))
            assert env.state.positions.tolist() == [[2, 3], [2, 5]]
