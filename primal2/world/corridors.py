"""Corridor analysis (the paper's Sec. IV-A and Fig. 2).

A *corridor* is a maximal 4-connected run of free cells that each have one or two free neighbours,
at least :data:`MIN_CORRIDOR_LENGTH` cells long (as in the original implementation, a lone
two-neighbour cell between junctions is open space, not a corridor). Within a run every cell has at
most two run neighbours, so a corridor is a path (or, in a closed loop with no junction, a cycle).

- Its *endpoints* are its end cells that touch a cell outside the corridor.
- Those outside cells (three or more free neighbours) are its *decision points*: an agent there
  decides whether to enter.
- A corridor with a single endpoint is a *dead end*; the far end cell is its *tip*.
- *Stopping points* are the corridor cells where an agent leaving the corridor may wait: its
  endpoints (the original implementation's ``StoppingPoints``).
- Cells are ordered from endpoint A (index 0) to endpoint B (index L-1); a dead end runs from its
  endpoint to its tip.
- Delta maps, nonzero only at endpoints of two-ended corridors, in raw cells with x = column and
  y = row: ``delta_x[A] = A.col - B.col``, ``delta_y[A] = A.row - B.row`` and the negatives at B.
  Both are 0 at a dead end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from primal2.world.grid import Grid

#: Shortest run of one/two-neighbour cells that counts as a corridor.
MIN_CORRIDOR_LENGTH = 2


@dataclass(frozen=True)
class Corridors:
    """The corridors of one grid. ``K`` corridors, cell maps ``(H, W)``.

    Attributes:
        corridor_id: ``(H, W)`` int32 corridor of each cell, -1 outside corridors.
        index: ``(H, W)`` int32 position of each corridor cell along its corridor, -1 outside.
        length: ``(K,)`` int64 number of cells.
        num_endpoints: ``(K,)`` int8, 2 for through corridors, 1 for dead ends, 0 for isolated
            runs or loops.
        endpoint_a, endpoint_b: ``(K, 2)`` int64 ``(row, col)`` of the endpoints, -1 if absent
            (``endpoint_b`` of a dead end is absent).
        decision_a, decision_b: ``(K, 2)`` int64 the decision point outside each endpoint, -1 if
            absent.
        tip: ``(K, 2)`` int64 the tip of each dead end, -1 otherwise.
        cells: ``(sum L, 2)`` int64 all corridor cells, corridor by corridor, each from A to B.
        offsets: ``(K + 1,)`` int64, corridor ``k``'s cells are ``cells[offsets[k]:offsets[k+1]]``.
        is_endpoint, is_decision_point, is_tip: ``(H, W)`` bool.
        delta_x, delta_y: ``(H, W)`` int32 delta maps.
    """

    corridor_id: np.ndarray
    index: np.ndarray
    length: np.ndarray
    num_endpoints: np.ndarray
    endpoint_a: np.ndarray
    endpoint_b: np.ndarray
    decision_a: np.ndarray
    decision_b: np.ndarray
    tip: np.ndarray
    cells: np.ndarray
    offsets: np.ndarray
    is_endpoint: np.ndarray
    is_decision_point: np.ndarray
    is_tip: np.ndarray
    delta_x: np.ndarray
    delta_y: np.ndarray

    @property
    def num_corridors(self) -> int:
        return int(self.length.size)

    @property
    def dead_end(self) -> np.ndarray:
        """``(K,)`` bool, True for corridors with a single endpoint."""
        return self.num_endpoints == 1

    @property
    def stopping_points(self) -> np.ndarray:
        """``(K, 2, 2)`` the cells where a leaving agent may wait: ``[endpoint_a, endpoint_b]``."""
        return np.stack([self.endpoint_a, self.endpoint_b], axis=1)

    def corridor_cells(self, k: int) -> np.ndarray:
        """``(L, 2)`` the cells of corridor ``k`` from A to B."""
        return self.cells[self.offsets[k] : self.offsets[k + 1]]

    def inside(self, rc: np.ndarray) -> np.ndarray:
        """``(..., 2)`` -> ``(...)`` corridor id of each cell, -1 outside (or off the map)."""
        rc = np.asarray(rc)
        h, w = self.corridor_id.shape
        ok = (rc[..., 0] >= 0) & (rc[..., 0] < h) & (rc[..., 1] >= 0) & (rc[..., 1] < w)
        out = np.full(rc.shape[:-1], -1, dtype=np.int32)
        out[ok] = self.corridor_id[rc[..., 0][ok], rc[..., 1][ok]]
        return out


def find_corridors(grid: Grid) -> Corridors:
    """Analyse the corridors of ``grid`` (:func:`corridors` does it once per grid)."""
    h, w = grid.shape
    deg = grid.degree
    candidate = grid.free & (deg >= 1) & (deg <= 2)
    labels, n_runs = ndimage.label(candidate, structure=ndimage.generate_binary_structure(2, 1))
    sizes = np.bincount(labels.ravel(), minlength=n_runs + 1)
    nbr = grid.neighbors[:, 1:]
    lab_flat = labels.ravel()

    corridor_id = np.full((h, w), -1, dtype=np.int32)
    index = np.full((h, w), -1, dtype=np.int32)
    lengths, n_ends = [], []
    ea, eb, da, db, tips = [], [], [], [], []
    all_cells: list[np.ndarray] = []

    run_cells = np.argsort(lab_flat, kind="stable")
    starts = np.searchsorted(lab_flat[run_cells], np.arange(n_runs + 2))
    for run in range(1, n_runs + 1):
        if sizes[run] < MIN_CORRIDOR_LENGTH:
            continue
        members = run_cells[starts[run] : starts[run + 1]]
        member_nbrs = nbr[members]
        in_run = (member_nbrs >= 0) & (lab_flat[np.maximum(member_nbrs, 0)] == run)
        outside = (member_nbrs >= 0) & ~in_run
        run_deg = in_run.sum(axis=1)
        ends = members[run_deg < 2]
        ends_out = outside[run_deg < 2].any(axis=1)
        # Start the walk at an endpoint (the lower flat index), else at a tip, else anywhere.
        if ends_out.any():
            start = int(ends[ends_out].min())
        elif ends.size:
            start = int(ends.min())
        else:
            start = int(members.min())
        order = [start]
        prev, cur = -1, start
        member_set_lab = run
        while True:
            nxt = -1
            for m in nbr[cur]:
                if (
                    m >= 0
                    and m != prev
                    and lab_flat[m] == member_set_lab
                    and (len(order) < 2 or m != order[0])
                ):
                    nxt = int(m)
                    break
            if nxt < 0 or (len(order) > 1 and nxt == order[0]):
                break
            order.append(nxt)
            prev, cur = cur, nxt
            if len(order) >= members.size:
                break
        order_arr = np.asarray(order, dtype=np.int64)
        k = len(lengths)
        rr, cc = np.divmod(order_arr, w)
        corridor_id[rr, cc] = k
        index[rr, cc] = np.arange(order_arr.size)
        lengths.append(order_arr.size)
        all_cells.append(np.stack([rr, cc], axis=1))

        def outer(cell: int, run: int = run) -> int:
            for m in nbr[cell]:
                if m >= 0 and lab_flat[m] != run:
                    return int(m)
            return -1

        first, last = int(order_arr[0]), int(order_arr[-1])
        out_first = outer(first) if run_deg[members == first][0] < 2 else -1
        out_last = outer(last) if run_deg[members == last][0] < 2 else -1
        if order_arr.size == 1:
            # A single cell (only with MIN_CORRIDOR_LENGTH == 1): its two outside neighbours.
            outs = [int(m) for m in nbr[first] if m >= 0]
            out_first = outs[0] if outs else -1
            out_last = outs[1] if len(outs) > 1 else -1
        ends_here = [e for e, o in ((first, out_first), (last, out_last)) if o >= 0]
        n_ends.append(len(ends_here))
        tip = -1
        if len(ends_here) == 1 and order_arr.size > 1:
            tip = last
        a = first if out_first >= 0 else -1
        b = last if out_last >= 0 and len(ends_here) == 2 else -1
        ea.append(a)
        eb.append(b)
        da.append(out_first if a >= 0 else -1)
        db.append(out_last if b >= 0 else -1)
        tips.append(tip)

    def to_rc(flat: list[int]) -> np.ndarray:
        arr = np.asarray(flat, dtype=np.int64).reshape(-1)
        out = np.full((arr.size, 2), -1, dtype=np.int64)
        ok = arr >= 0
        out[ok] = np.stack(np.divmod(arr[ok], w), axis=1)
        return out

    endpoint_a, endpoint_b = to_rc(ea), to_rc(eb)
    decision_a, decision_b = to_rc(da), to_rc(db)
    tip = to_rc(tips)
    is_endpoint = np.zeros((h, w), dtype=bool)
    is_decision = np.zeros((h, w), dtype=bool)
    is_tip = np.zeros((h, w), dtype=bool)
    for arr, mask in (
        (endpoint_a, is_endpoint),
        (endpoint_b, is_endpoint),
        (decision_a, is_decision),
        (decision_b, is_decision),
        (tip, is_tip),
    ):
        ok = arr[:, 0] >= 0
        mask[arr[ok, 0], arr[ok, 1]] = True
    delta_x = np.zeros((h, w), dtype=np.int32)
    delta_y = np.zeros((h, w), dtype=np.int32)
    two = (endpoint_a[:, 0] >= 0) & (endpoint_b[:, 0] >= 0)
    a, b = endpoint_a[two], endpoint_b[two]
    # A single-cell corridor has A == B and zero deltas; adding keeps that exact.
    np.add.at(delta_x, (a[:, 0], a[:, 1]), a[:, 1] - b[:, 1])
    np.add.at(delta_y, (a[:, 0], a[:, 1]), a[:, 0] - b[:, 0])
    np.add.at(delta_x, (b[:, 0], b[:, 1]), b[:, 1] - a[:, 1])
    np.add.at(delta_y, (b[:, 0], b[:, 1]), b[:, 0] - a[:, 0])

    cells = np.concatenate(all_cells) if all_cells else np.zeros((0, 2), dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    return Corridors(
        corridor_id=corridor_id,
        index=index,
        length=np.asarray(lengths, dtype=np.int64),
        num_endpoints=np.asarray(n_ends, dtype=np.int8),
        endpoint_a=endpoint_a,
        endpoint_b=endpoint_b,
        decision_a=decision_a,
        decision_b=decision_b,
        tip=tip,
        cells=cells,
        offsets=offsets,
        is_endpoint=is_endpoint,
        is_decision_point=is_decision,
        is_tip=is_tip,
        delta_x=delta_x,
        delta_y=delta_y,
    )


def corridors(grid: Grid) -> Corridors:
    """The corridor analysis of ``grid``, computed on first use and kept with the grid."""
    return grid.memo("corridors", find_corridors)
