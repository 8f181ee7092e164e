"""PRIMAL2 observations for all agents at once (the paper's Sec. IV-A, Fig. 3).

Each agent sees a square field of view of side ``F`` (11) centred on itself, as ``C`` channels, plus
a goal vector. Channels, in the original implementation's order, selected by
``observation.channels``:

=====  ================  ======================================================================
#      name              content
=====  ================  ======================================================================
1      ``agents``        1 where an active agent stands (self included)
2      ``own_goal``      1 at the agent's goal, if inside the view
3      ``others_goals``  1 at the goals of the other agents in view, clamped to the view's edge
4      ``obstacles``     1 on walls and off the map
5      ``path_length``   distance to own goal over static obstacles: positive values replaced by
                         their dense rank / number of distinct values, so in (0, 1]; 0 at the
                         goal; -1 on walls, off the map and where the goal is unreachable
6      ``blocking``      1 at endpoints of corridors that an agent inside moves toward
7      ``delta_x``       endpoint column minus the other endpoint's column (raw cells)
8      ``delta_y``       endpoint row minus the other endpoint's row (raw cells)
9...   ``predictions``   ``n_pred`` maps: how many other agents single-agent A* puts on each
                         cell 1..n_pred steps ahead (all tied shortest-path successors, going on
                         to the next goal after an arrival)
=====  ================  ======================================================================

``observation.prediction_agents`` says whose predictions count: ``all`` (the default) counts every
other agent whose predicted cells enter the view, wherever it stands, as the original code does
and the shipped models were trained; ``visible`` counts only the agents standing in the view (the
paper's "visible neighbouring agents").

Channels 6-8 are filled only at cells within ``corridor_radius`` (2) moves of the agent and never
for the corridor the agent is in (as in the original). PRIMAL (v1) uses channels 1-4.

Goal vector ``(N, 3)``: ``(dx / |d|, dy / |d|, min(|d|, 60))`` with ``d`` the offset from the agent
to its goal, x = column and y = row; ``(0, 0, 0)`` on the goal.

Vanished (inactive) agents get all-zero observations. Everything is computed for all agents at once
from gathers into padded maps; there is no Python loop over agents.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from primal2.env import _render
from primal2.env.config import Channel, Mode, ObservationConfig, PredictionAgents
from primal2.env.conventions import blocking_map
from primal2.env.state import State
from primal2.world.corridors import corridors
from primal2.world.distance import distance_fields

if TYPE_CHECKING:
    from primal2.world.grid import Grid

#: Teams smaller than this always render on the calling thread: for them starting and joining
#: threads costs more than it saves.
PARALLEL_MIN_AGENTS = 256
#: Threads that render larger teams: ``NUMBA_NUM_THREADS`` where the user sets it, else one. On a
#: busy 2-core machine two threads were 2-3x slower than one (each render waits for a
#: descheduled thread), and parallel workers (Ray) already fill the cores; on an idle machine two
#: threads render a 1024-agent team about 1.5x faster.
RENDER_THREADS = numba.config.NUMBA_NUM_THREADS if "NUMBA_NUM_THREADS" in os.environ else 1


def _spread(kernel: Callable[..., None], n: int, threads: int, *args: object) -> None:
    """``kernel(lo, hi, *args)`` over the agents ``0 <= i < n``: in one call, or in chunks of
    ``_render.CHUNK`` on ``threads`` Python threads (the kernels release the GIL)."""
    if threads <= 1 or n <= _render.CHUNK:
        kernel(0, n, *args)
        return
    bounds = range(0, n, _render.CHUNK)
    with ThreadPoolExecutor(threads) as pool:
        # list() re-raises a chunk's exception here.
        list(pool.map(lambda lo: kernel(lo, min(n, lo + _render.CHUNK), *args), bounds))


def channel_names(cfg: ObservationConfig) -> list[str]:
    """The names of the ``C`` channels, with ``predictions`` expanded to ``pred_1..pred_n``."""
    names = []
    for fam in cfg.channels:
        if fam == Channel.predictions:
            names += [f"pred_{t}" for t in range(1, cfg.n_pred + 1)]
        else:
            names.append(fam.value)
    return names


@dataclass
class Observation:
    """Observations of a team.

    Attributes:
        maps: ``(N, C, F, F)`` float32.
        goal_vector: ``(N, 3)`` float32.
    """

    maps: np.ndarray
    goal_vector: np.ndarray


class Observer:
    """Renders observations of every agent for one grid and one observation config."""

    def __init__(self, grid: Grid, cfg: ObservationConfig, mode: Mode = Mode.lifelong):
        self.grid = grid
        self.cfg = cfg
        self.mode = Mode(mode)
        self.names = channel_names(cfg)
        self.num_channels = len(self.names)
        self.visible_only = cfg.prediction_agents == PredictionAgents.visible
        self._obstacles = np.ascontiguousarray(grid.obstacles.ravel())
        index = {fam: -1 for fam in Channel}
        c = 0
        for fam in cfg.channels:
            index[fam] = c
            c += cfg.n_pred if fam == Channel.predictions else 1
        # The renderer's channel slots, in Channel's order (-1: not rendered).
        self._slots = np.array([index[fam] for fam in Channel], dtype=np.int64)
        cor = corridors(grid)
        self._endpoint = cor.is_endpoint.ravel()
        self._cid = cor.corridor_id.ravel()
        self._dx = cor.delta_x.ravel().astype(np.float32)
        self._dy = cor.delta_y.ravel().astype(np.float32)

    # ------------------------------------------------------------------------------------------
    def observe(self, state: State, blocking: np.ndarray | None = None) -> Observation:
        """Observations of every agent in ``state``.

        Args:
            state: the current state.
            blocking: the ``(H, W)`` blocking map of ``state``, if already computed.

        Returns:
            :class:`Observation` with ``maps (N, C, F, F)`` and ``goal_vector (N, 3)``.
        """
        threads = 1
        if state.num_agents >= PARALLEL_MIN_AGENTS:
            threads = max(1, min(RENDER_THREADS, numba.config.NUMBA_NUM_THREADS))
        return self._observe(state, blocking, threads)

    def _observe(self, state: State, blocking: np.ndarray | None, threads: int) -> Observation:
        grid, cfg = self.grid, self.cfg
        n, f = state.num_agents, cfg.fov
        h, w = grid.shape
        active = state.active
        pos = np.ascontiguousarray(state.positions, dtype=np.int64)
        goals = np.ascontiguousarray(state.goals, dtype=np.int64)
        occupant = np.full(grid.num_cells, -1, dtype=np.int64)
        occupant[grid.flat(pos[active])] = np.flatnonzero(active)
        dist = distance_fields(grid)
        k = cfg.n_pred if Channel.predictions in cfg.channels else 0
        want_path = Channel.path_length in cfg.channels
        goal_cells = grid.flat(goals)
        # One slots() call for every field this step needs, so none is evicted in between.
        need_next = np.zeros(n, dtype=bool)
        if k and self.mode == Mode.lifelong:
            d0 = dist.lookup(goal_cells, grid.flat(pos))
            need_next = active & (d0 < k)
        next_cells = grid.flat(state.next_goals[need_next])
        slot_goal = np.zeros(n, dtype=np.int64)
        slot_next = np.full(n, -1, dtype=np.int64)
        d_next = np.zeros(n, dtype=np.int64)
        if want_path or k:
            all_slots = dist.slots(np.concatenate([goal_cells, next_cells]))
            slot_goal = all_slots[:n]
            slot_next[need_next] = all_slots[n:]
            if need_next.any():
                d_next[need_next] = dist.table[all_slots[n:], goal_cells[need_next]]
        table = dist.table if (want_path or k) else np.zeros((1, 1), dtype=dist.dtype)
        pred = np.full((n, k, _render.max_predicted_cells(k)), -1, dtype=np.int64)
        # Visible neighbours only: the kernel sums their own lists, no global counts are needed.
        visible = self.visible_only
        counts = np.zeros((1 if visible else grid.num_cells, k), dtype=np.float32)
        if k:
            mode = {
                Mode.lifelong: _render.LIFELONG,
                Mode.oneshot: _render.ONESHOT,
                Mode.classic: _render.CLASSIC,
            }[self.mode]
            _spread(
                _render.predict,
                n,
                threads,
                pos,
                active,
                table,
                slot_goal,
                slot_next,
                d_next,
                dist.unreachable,
                h,
                w,
                k,
                mode,
                pred,
            )
            if not visible:
                _render.count_predictions(pred, counts)
        corridor = any(c in cfg.channels for c in ("blocking", "delta_x", "delta_y"))
        if corridor and blocking is None:
            blocking = blocking_map(grid, state)
        if blocking is None:
            blocking = np.zeros(grid.shape, dtype=bool)
        maps = np.zeros((n, self.num_channels, f, f), dtype=np.float32)
        _spread(
            _render.render,
            n,
            threads,
            maps,
            pos,
            goals,
            active,
            self._slots,
            h,
            w,
            occupant,
            self._obstacles,
            table,
            slot_goal,
            dist.unreachable,
            self._cid,
            self._endpoint,
            self._dx,
            self._dy,
            blocking.ravel(),
            cfg.corridor_radius if corridor else 0,
            counts,
            pred,
            visible,
        )
        return Observation(maps=maps, goal_vector=self.goal_vector(state))

    # ------------------------------------------------------------------------------------------
    def goal_vector(self, state: State) -> np.ndarray:
        """``(N, 3)`` float32 ``(dx/|d|, dy/|d|, min(|d|, max))``, x = column, y = row."""
        d = (state.goals - state.positions).astype(np.float64)
        dx, dy = d[:, 1], d[:, 0]
        mag = np.hypot(dx, dy)
        safe = np.where(mag > 0, mag, 1.0)
        out = np.stack([dx / safe, dy / safe, np.minimum(mag, self.cfg.max_goal_distance)], axis=1)
        out[~state.active] = 0.0
        return out.astype(np.float32)
