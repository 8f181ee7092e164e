"""A brute-force optimal joint A* for tiny classic MAPF instances (2-3 agents), as a test oracle.

It shares no code with the planners it checks: its own BFS, its own successor generation and its
own conflict test. It searches the full joint space (every agent branches over its five actions at
once, no operator decomposition, no subdimensional expansion), so it is only for tiny grids.

Costs are the true sum of costs (SoC) of classic MAPF: each agent pays 1 per timestep until its
last arrival at its goal, so a wait on the goal is free only if the agent never leaves it again.
The search makes that exact with a *done* flag per agent: an agent standing on its goal may
*finish* (cost 0, and it stays on its goal for ever) or carry on (each step, wait or move, costs
1). Vertex conflicts (two agents in one cell) and swap conflicts (two agents trading cells) are
forbidden; following (moving into a cell vacated in the same step) and rotations are allowed.
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque

import numpy as np

from primal2.world.grid import Grid

#: (d_row, d_col) of the five actions, in the project's action order.
_MOVES = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))


def _bfs(free: np.ndarray, goal: tuple[int, int]) -> dict[tuple[int, int], int]:
    """Distances ``{cell: moves}`` to ``goal`` over the free cells (4-connected)."""
    h, w = free.shape
    dist = {goal: 0}
    queue = deque([goal])
    while queue:
        r, c = queue.popleft()
        for dr, dc in _MOVES[1:]:
            nr, nc = r + dr, c + dc
            if 0 <= nr < h and 0 <= nc < w and free[nr, nc] and (nr, nc) not in dist:
                dist[(nr, nc)] = dist[(r, c)] + 1
                queue.append((nr, nc))
    return dist


def _agent_options(free: np.ndarray, cell: tuple[int, int], done: bool, goal: tuple[int, int]):
    """``[(cell, done, cost)]``: where one agent can be one step later, and what that step costs."""
    if done:
        return [(cell, True, 0)]
    h, w = free.shape
    out = []
    for dr, dc in _MOVES:
        r, c = cell[0] + dr, cell[1] + dc
        if 0 <= r < h and 0 <= c < w and free[r, c]:
            out.append(((r, c), False, 1))
    if cell == goal:
        out.append((cell, True, 0))
    return out


def joint_astar(
    grid: Grid | list[str],
    starts: np.ndarray,
    goals: np.ndarray,
    max_expansions: int = 5_000_000,
) -> tuple[int | None, np.ndarray | None]:
    """The optimal sum of costs of a classic MAPF instance, by A* over the joint space.

    Args:
        grid: the world, or its rows (``.`` free, ``@`` blocked).
        starts: ``(M, 2)`` distinct free start cells ``(row, col)``.
        goals: ``(M, 2)`` distinct free goal cells.
        max_expansions: a guard against instances too big for brute force (raises
            ``RuntimeError`` when exceeded, so a test never mistakes it for unsolvable).

    Returns:
        ``(soc, paths)``: the optimal SoC and joint paths ``(T + 1, M, 2)`` int64 (``paths[0]`` are
        the starts; every agent stands on its goal at ``T``), or ``(None, None)`` when no joint
        plan exists.
    """
    if not isinstance(grid, Grid):
        grid = Grid.from_strings(list(grid))
    free = grid.free
    starts_t = tuple((int(r), int(c)) for r, c in np.asarray(starts).reshape(-1, 2))
    goals_t = tuple((int(r), int(c)) for r, c in np.asarray(goals).reshape(-1, 2))
    m = len(starts_t)
    dists = [_bfs(free, g) for g in goals_t]
    if any(s not in d for s, d in zip(starts_t, dists, strict=True)):
        return None, None

    def heuristic(state) -> int:
        return sum(0 if done else dists[i][cell] for i, (cell, done) in enumerate(state))

    start = tuple((s, False) for s in starts_t)
    best = {start: 0}
    parent: dict = {start: None}
    tie = itertools.count()
    open_list = [(heuristic(start), 0, next(tie), 0, start)]
    expansions = 0
    while open_list:
        _f, _neg_g, _, g, state = heapq.heappop(open_list)
        if g > best[state]:
            continue
        if all(done for _cell, done in state):
            return g, _trace(parent, state, m)
        expansions += 1
        if expansions > max_expansions:
            raise RuntimeError(f"joint_astar: more than {max_expansions} expansions")
        options = [
            _agent_options(free, cell, done, goals_t[i]) for i, (cell, done) in enumerate(state)
        ]
        for combo in itertools.product(*options):
            if _conflict(state, combo):
                continue
            nxt = tuple((cell, done) for cell, done, _cost in combo)
            ng = g + sum(cost for _c, _d, cost in combo)
            if ng < best.get(nxt, ng + 1):
                best[nxt] = ng
                parent[nxt] = state
                heapq.heappush(open_list, (ng + heuristic(nxt), -ng, next(tie), ng, nxt))
    return None, None


def _conflict(state, combo) -> bool:
    """True if the joint step ``state -> combo`` has a vertex or a swap conflict."""
    m = len(state)
    for i in range(m):
        for j in range(i + 1, m):
            if combo[i][0] == combo[j][0]:
                return True
            if combo[i][0] == state[j][0] and combo[j][0] == state[i][0]:
                return True
    return False


def _trace(parent: dict, state, m: int) -> np.ndarray:
    rows = []
    while state is not None:
        rows.append([cell for cell, _done in state])
        state = parent[state]
    rows.reverse()
    # Steps where every agent only finished on its goal move nobody: drop them at the end.
    while len(rows) > 1 and rows[-1] == rows[-2]:
        rows.pop()
    return np.array(rows, dtype=np.int64).reshape(len(rows), m, 2)


def true_soc(paths: np.ndarray, goals: np.ndarray) -> int:
    """The true sum of costs of joint paths ``(T + 1, M, 2)``: per agent, the timestep after which
    it never leaves its goal again (0 for an agent that never leaves it)."""
    paths = np.asarray(paths)
    goals = np.asarray(goals).reshape(1, -1, 2)
    off = ~(paths == goals).all(axis=2)  # (T+1, M)
    t = paths.shape[0]
    # Index of the last timestep off goal, + 1; 0 where never off goal.
    last_off = np.where(off.any(axis=0), t - np.argmax(off[::-1], axis=0), 0)
    return int(last_off.sum())


def plan_violations(
    grid: Grid | list[str], paths: np.ndarray, starts: np.ndarray, goals: np.ndarray
) -> list[str]:
    """Everything wrong with joint paths as a classic MAPF solution (an empty list if nothing).

    Checks: shape, the first row equals ``starts``, every cell free, every step a legal move (a
    wait or one 4-connected step), no vertex and no swap conflict, and all agents on their goals
    in the last row.
    """
    if not isinstance(grid, Grid):
        grid = Grid.from_strings(list(grid))
    paths = np.asarray(paths)
    starts = np.asarray(starts).reshape(-1, 2)
    goals = np.asarray(goals).reshape(-1, 2)
    m = starts.shape[0]
    out: list[str] = []
    if paths.ndim != 3 or paths.shape[1:] != (m, 2) or paths.shape[0] < 1:
        return [f"paths have shape {paths.shape}, expected (T + 1, {m}, 2)"]
    if not (paths[0] == starts).all():
        out.append("paths[0] is not the starts")
    if not grid.is_free(paths).all():
        t, i = np.argwhere(~grid.is_free(paths))[0]
        out.append(f"agent {i} is on a blocked cell {tuple(paths[t, i])} at t={t}")
    step = np.abs(np.diff(paths, axis=0)).sum(axis=2)  # (T, M)
    if (step > 1).any():
        t, i = np.argwhere(step > 1)[0]
        out.append(f"agent {i} jumps from {tuple(paths[t, i])} to {tuple(paths[t + 1, i])}")
    for t in range(paths.shape[0]):
        cells = [tuple(p) for p in paths[t]]
        if len(set(cells)) < m:
            out.append(f"vertex conflict at t={t}: {cells}")
        if t + 1 < paths.shape[0]:
            nxt = [tuple(p) for p in paths[t + 1]]
            for i in range(m):
                for j in range(i + 1, m):
                    if nxt[i] == cells[j] and nxt[j] == cells[i] and cells[i] != cells[j]:
                        out.append(f"agents {i} and {j} swap at t={t}")
    if not (paths[-1] == goals).all():
        out.append("not every agent ends on its goal")
    return out
