"""Compiled kernels of ODrM*: recursive M* with operator decomposition (Wagner & Choset 2015).

The search runs in numba over flat arrays (see :func:`allocate`), so that a node costs a few
array rows and no Python object:

- an agent's *vertex* is an ``int32``; a flat cell ``c`` (``0 <= c < H*W``) is an agent on that
  cell, and the other codes depend on the cost model (``H*W`` is written ``HW``):

  - :data:`CLASSIC` (standard MAPF, agents stay on their goals; the true sum of costs): every move,
    and every wait off the goal, costs 1. An agent resting on its goal is *parked*: ``goal +
    HW * p`` after ``p`` waits there. Parking is free, but leaving the goal costs ``1 + p``: the
    waits are due after all, since the agent arrives again later. So a wait on the goal is free
    until the agent leaves it, and a path's cost is the true sum of costs (each agent's last
    arrival time). After ``pmax`` waits a parked agent stays for good (``goal + HW * (pmax +
    1)``), which keeps the search space finite;
  - :data:`COMMIT` (the same true sum of costs, another state space): every move and every wait
    costs 1, except that an agent on its goal may *commit* to it (``HW + goal``, cost 0) and then
    stays there for good, waiting for free. No counter: the vertex is the cell. Where an agent
    parked on a goal that lies on another's route must make way, :data:`CLASSIC` makes each of
    its waits a new vertex (the group's sub-planner is asked again at every step, each time from a
    new start), while here the collision with the committed agent is back-propagated to the nodes
    before it committed, which branch (a search from further back, but over fewer vertices):
    each model is fast on instances where the other is slow (see ``primal2.planners.odrmstar``);
  - :data:`VANISH` (the paper's one-shot variant, and the part of a lifelong plan executed before
    the first arrival triggers a replan): stepping onto the goal (``HW + goal``, cost 1) finishes
    the agent, which holds its goal cell for that timestep only and then leaves the world (``-1``,
    cost 0), so it blocks no one afterwards and several agents may share a goal;
  - :data:`FREE_WAIT` (the original od_mstar3's cost): a wait on the goal costs 0 even if the agent
    leaves later, so a path's cost is a lower bound of its sum of costs;
- a *node* is a joint vertex of one (sub-)planner: its ``k`` vertices (standard node) or, under
  operator decomposition, the vertices of an unfinished joint step: the first ``r`` agents already
  moved, the others not yet, plus the cells the ``r`` movers came from (intermediate node);
- a *collision set* is a set of disjoint groups of agents, each group an interned sorted set of
  global agent ids, the set itself interned too (id 0 is the empty set); merges are cached;
- every group of two or more agents has its own sub-planner (a planner id) with its own nodes,
  found in the shared node hash table; sub-planner searches cache their solutions as forward
  pointers, so a later query from any node of a solved path is answered at once.

A node whose agents all stand on their goals (parked, committed, finished or gone) ends a search. A
sub-search that exhausts its graph proves that no node it expanded has a solution (each was
reachable from its start): they are all marked :data:`DEAD`, so that later queries from any of
them (a committed agent in another's way, over and over along a path) are answered at once. In
:data:`CLASSIC`, a query from a start whose cells are those of a node on a solved path (only wait
counts of parked agents differ) replays that path where its cost stays within ε of the start's
heuristic (:func:`_reuse`).

Two choices keep numba fast and its disk cache sound:

- the state is a tuple of integers, the address and the row count of each array (the slots
  ``A_*``), and every function makes its array views from it (``numba.carray`` on the address).
  Such views carry no reference count: passing arrays themselves costs two atomic operations per
  array per call, which took most of the run time;
- a sub-planner's search does not recurse into compiled code (numba cannot cache a recursive
  function called from another compiled function): :func:`search` runs a stack of search frames,
  and an rM* expansion that needs a sub-planner's answer suspends its frame, runs the
  sub-search in the next frame, and is then redone (its sub-planner queries now hit the cache).

Statuses: :data:`OK`, :data:`NO_SOLUTION`, :data:`TIMEOUT`, :data:`GROW` (the node pools are
nearly full: the search stopped between two expansions, and :func:`grow` then :func:`resume`
carry on with larger ones) and :data:`OVERFLOW` (another pool ran out mid-expansion; the counters
name it, and the caller grows it and starts again).
"""

from __future__ import annotations

import time

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.core.extending import intrinsic

OK = 0
NO_SOLUTION = 1
TIMEOUT = 2
OVERFLOW = 3
NEED = 4  # an rM* expansion waits for a sub-planner's search (internal)
GROW = 5  # the node pools are nearly full: grow them (see grow) and resume the search

#: g-value of a node not reached in the current search.
INF = 1 << 30

#: cost models (see the module docstring)
CLASSIC = 0
VANISH = 1
FREE_WAIT = 2
COMMIT = 3

# ------------------------------------------------------------------ state slots
# T[2 * slot] is the array's address, T[2 * slot + 1] its number of rows.
A_NBR = 0  # (HW, 5) int32: the cell each action leads to, -1 if blocked (column 0 = stay)
A_DIST = 1  # (M, HW) int32: each agent's BFS distance to its goal, INF if unreachable
A_GOAL = 2  # (M,) int32: goal cells
A_PF = 3  # (2,) float64: inflation, time budget in seconds (then the deadline on _clock)
A_PI = 4  # (11,) int64: recursive, OD, collision-set memory, M, model, pmax, pair-table V,
# trigger, CLASSIC shortcut flags, triple-table trigger (-1: none; absent in a (9,) array),
# triple-table slack (-1: every cell; absent in a (10,) array)
A_N32 = 5  # (NC, 8) int32 node fields, see F_*
A_N64 = 6  # (NC, 6) int64 node fields, see L_*
A_CPOOL = 7  # (KC,) int32 node keys (vertices, then the movers' origins)
A_HTAB = 8  # (HC,) int64 hash buckets of the node table, -1 empty
A_EDGE = 9  # (EC, 2) int64 back-propagation lists: (predecessor node, next edge)
A_CNT = 10  # (32,) int64 counters, see K_*
A_P32 = 11  # (GC, 6) int32 planner fields, see Q_*
A_SPOOL = 12  # (SP,) int32 sorted agent ids of the interned groups
A_S64 = 13  # (GC, 4) int64 group fields: pool offset, size, planner (-1 none), next in hash chain
A_GPOOL = 14  # (GP,) int32 sorted group ids of the interned collision sets
A_G64 = 15  # (CC, 3) int64 collision-set fields: pool offset, number of groups, next in chain
# hash maps, (capacity, 2) int64 rows (key >= 0, value), key -1 empty; see _map_get
A_SMAP = 16  # group hash -> first group id with that hash
A_GMAP = 17  # collision-set hash -> first collision-set id with that hash
A_MERGE = 18  # (c1, c2) -> merged collision set (a cache)
A_EFFECT = 19  # (col, prev) -> effective collision set (a cache)
A_PAIR = 20  # (a, b) -> collision set {{a, b}} (a cache)
A_UF = 21  # (M,) int32 scratch union-find parents, -1 when unused
A_MARK = 22  # (M,) int32 scratch marks, -1 when unused
A_OCC = 23  # (HW, 4) int64 scratch occupancy: (stamp, agent) after and before a joint move
A_SCR = 24  # (6M + 8,) int32 scratch of one expansion
A_HKEY = 25  # (HK,) float64 open-list keys, a stack of binary heaps (one per search frame)
A_HVAL = 26  # (HK, 3) int64 open-list entries: (h, -sequence, node)
A_BPS = 27  # (BC, 2) int64 back-propagation stack
A_FR = 28  # (M + 2, 8) int64 search frames, see R_*
A_EXP = 29  # (XC,) int64 the nodes each search frame expanded, a stack (for the h update)
A_FIDX = 30  # (HW,) int32 each cell's index among the free cells, -1 for an obstacle
A_FREE = 31  # (F,) int32 the free cells
A_PTAB = 32  # (S * V * V,) int32 pair tables, see _build_pair (V = F + 2)
A_PSLOT = 33  # (M * M + 1,) int32 the pair table of agents (a, b), a < b, at a * M + b (-1 none),
# then the number of tables built
A_CANON = 34  # a map: canonical key hash -> a node of the current search (see _child)
A_SOLVED = 35  # a map: canonical key hash -> a standard node on a solved path (see _reuse)
A_TTAB = 36  # int32 pool of the triple tables, each its (3, V) region indices and then its
# R0 * R1 * R2 entries, see _build_triple
A_TKEY = 37  # (5 * S3 + 1,) int64 per triple table: the agents (a * M + b) * M + c, the offset of
# its entries in A_TTAB and its region sizes R0, R1, R2; then how many tables were built
NUM_SLOTS = 38

# node int32 fields
F_PLANNER = 0
F_R = 1  # agents already moved in this joint step (0: standard node)
F_G = 2  # cost from the search's start
F_H = 3  # heuristic (sum of the agents' distances), raised to the exact cost on solved paths
F_COL = 4  # collision set
F_PREV = 5  # collision set that the predecessor used when it reached this node (memory)
F_UPD = 6  # search counter of the planner when the node was last reset
F_FLAGS = 7
F_HEP = 8  # the tables built when F_H was computed (pair and triple tables, see _hep)
# node int64 fields
L_OFF = 0  # key offset in CPOOL
L_BACK = 1  # back pointer (itself at the start)
L_FWD = 2  # forward pointer along a solved path (itself at a goal node), -1 none
L_BP = 3  # head of the back-propagation list, -1 empty
L_HNEXT = 4  # next node in the hash bucket
L_HASH = 5  # key hash
# flags
OPEN = 1
CLOSED = 2
DEAD = 4  # no solution from this node: a sub-planner's search from it (or through it) ran dry
# planner fields
Q_GROUP = 0
Q_K = 1
Q_FULL = 2  # the collision set {all agents of the planner}
Q_UPD = 3
Q_SEARCHES = 4  # searches run (statistics)
Q_EXPANDED = 5  # expansions (statistics)
Q_PAIRS = 6  # bit 1: the pair tables of the planner's agents were built; bit 2: its triple table
# search frame fields
R_PLANNER = 0
R_INIT = 1
R_HBASE = 2  # the frame's heap occupies HKEY[hbase : hbase + hsize]
R_HSIZE = 3
R_PENDING = 4  # a node whose rM* expansion waits for a sub-search, -1 none
R_AGAIN = 5  # whether that expansion is a re-expansion
R_EDGES = 6  # edges in use when the frame started: a finished sub-search's edges are freed
R_EXP = 7  # the frame's expanded nodes are EXP[fr[d, R_EXP] : K_EXP]
# counters
K_NODES = 0
K_CPOOL = 1
K_EDGES = 2
K_GROUPS = 3
K_SPOOL = 4
K_COLSETS = 5
K_GPOOL = 6
K_PLANNERS = 7
K_SEQ = 8
K_POPS = 9
K_STATUS = 10
K_STAMP = 11
K_EXPANDED = 12
K_SEARCHES = 13
K_OVERFLOW = 14  # the pool that ran out, see POOL_*
K_BACKPROP = 15  # nodes visited by back-propagation
K_FAILS = 21  # sub-searches that exhausted their graph
K_FAIL_EXP = 22  # expansions of those sub-searches
K_DEADPAIR = 24  # nodes found dead by a pair table (statistics)
K_CANON = 25  # entries in the A_CANON map
K_DOMINATED = 26  # children replaced by a node that dominates them (statistics, see _child)
K_PAIR_NS = 27  # nanoseconds spent building pair tables (statistics)
K_SOLVED = 28  # entries in the A_SOLVED map
K_REUSED = 23  # sub-searches answered by another start's solved path (statistics, see _reuse)
K_EXP = 29  # entries in EXP
K_DEPTH = 30  # the search frame in progress
K_INIT = 31  # the top search's start node
K_MAPS = 16  # K_MAPS + slot - A_SMAP: entries in each hash map
#: pools (indices of the capacities given to :func:`allocate`)
POOL_NODES = 0
POOL_KEYS = 1
POOL_EDGES = 2
POOL_GROUPS = 3
POOL_COLSETS = 4

_HASH_MUL = np.uint64(0x100000001B3)
_HASH_SEED = np.uint64(0xCBF29CE484222325)


def allocate(
    nbr: np.ndarray,
    dist: np.ndarray,
    goal: np.ndarray,
    fparams: np.ndarray,
    iparams: np.ndarray,
    caps: np.ndarray,
    free: np.ndarray | None = None,
    tables: int | tuple[np.ndarray, ...] = 0,
    triples: int = 0,
) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """The arrays of a fresh search, and the state tuple that addresses them.

    Args:
        nbr: ``(H*W, 5)`` int32 ``Grid.neighbors``.
        dist: ``(M, H*W)`` int32 distances of each agent to its goal (:data:`INF` unreachable).
        goal: ``(M,)`` int32 goal cells.
        fparams: ``(2,)`` float64: the inflation ε >= 1 of the open-list key ``g + ε·h``, and the
            time budget in seconds (may be ``inf``).
        iparams: ``(11,)`` int64: recursive, operator decomposition, collision-set memory, M, the
            cost model (:data:`CLASSIC`, :data:`VANISH`, :data:`FREE_WAIT`, :data:`COMMIT`),
            ``pmax`` (:data:`CLASSIC`'s longest wait on a goal), ``V`` (the vertices of one agent
            in a pair table, ``F + 2``; 0: no pair tables), the expansions of a planner
            after which it builds the pair tables of its agents, and the flags of the
            :data:`CLASSIC` shortcuts (1: prune dominated children, see :func:`_child`; 2: replay
            solved paths, see :func:`_reuse`; an ``(8,)`` array has neither), and the
            expansions of a three-agent planner after which it builds its triple table (-1:
            none; a ``(9,)`` array has none), and the slack of the triple table's region (see
            :func:`_build_triple`; -1, or a ``(10,)`` array: every cell).
        caps: ``(5,)`` int64 capacities of the pools (see ``POOL_*``).
        free: ``(F,)`` the free cells (flat), for the pair tables.
        tables: the room for pair tables (of ``V * V`` entries each), or the ``(ptab, pslot)``
            or ``(ptab, pslot, ttab, tkey)`` arrays of an earlier search of the same instance,
            to reuse the tables it built.
        triples: the room for triple tables where ``tables`` is a number: how many, each of at
            most ``min(V**3, TRIPLE_MAX_ENTRIES)`` entries (see :func:`_build_triple`).

    Returns:
        ``(T, arrays)``: keep ``arrays`` alive while ``T`` is in use.
    """
    m = int(goal.shape[0])
    hw = int(nbr.shape[0])
    nc, kc, ec, gc, cc = (int(c) for c in caps)

    def pow2(n: int) -> int:
        return 1 << max(4, int(n - 1).bit_length())

    arrays: list[np.ndarray] = [None] * NUM_SLOTS  # type: ignore[list-item]
    arrays[A_NBR] = np.ascontiguousarray(nbr, dtype=np.int32)
    arrays[A_DIST] = np.ascontiguousarray(dist, dtype=np.int32)
    arrays[A_GOAL] = np.ascontiguousarray(goal, dtype=np.int32)
    arrays[A_PF] = np.ascontiguousarray(fparams, dtype=np.float64)
    arrays[A_PI] = np.ascontiguousarray(iparams, dtype=np.int64)
    arrays[A_N32] = np.empty((nc, 9), dtype=np.int32)
    arrays[A_N64] = np.empty((nc, 6), dtype=np.int64)
    arrays[A_CPOOL] = np.empty(kc, dtype=np.int32)
    arrays[A_HTAB] = np.full(pow2(2 * nc), -1, dtype=np.int64)
    arrays[A_EDGE] = np.empty((ec, 2), dtype=np.int64)
    arrays[A_CNT] = np.zeros(32, dtype=np.int64)
    arrays[A_P32] = np.empty((gc, 7), dtype=np.int32)
    arrays[A_SPOOL] = np.empty(gc * min(m, 8) + m, dtype=np.int32)
    arrays[A_S64] = np.empty((gc, 4), dtype=np.int64)
    arrays[A_GPOOL] = np.empty(4 * cc, dtype=np.int32)
    arrays[A_G64] = np.empty((cc, 3), dtype=np.int64)
    arrays[A_SMAP] = np.full((pow2(2 * gc), 2), -1, dtype=np.int64)
    arrays[A_GMAP] = np.full((pow2(2 * cc), 2), -1, dtype=np.int64)
    arrays[A_MERGE] = np.full((pow2(4 * cc), 2), -1, dtype=np.int64)
    arrays[A_EFFECT] = np.full((pow2(4 * cc), 2), -1, dtype=np.int64)
    arrays[A_PAIR] = np.full((pow2(2 * cc), 2), -1, dtype=np.int64)
    arrays[A_UF] = np.full(m, -1, dtype=np.int32)
    arrays[A_MARK] = np.full(m, -1, dtype=np.int32)
    arrays[A_OCC] = np.zeros((hw, 4), dtype=np.int64)
    arrays[A_SCR] = np.empty(6 * m + 8, dtype=np.int32)
    arrays[A_HKEY] = np.empty(2 * nc, dtype=np.float64)
    arrays[A_HVAL] = np.empty((2 * nc, 3), dtype=np.int64)
    arrays[A_BPS] = np.empty((ec, 2), dtype=np.int64)
    arrays[A_FR] = np.zeros((m + 2, 8), dtype=np.int64)
    arrays[A_EXP] = np.empty(2 * nc, dtype=np.int64)
    # The maps of the CLASSIC shortcuts, only as large as they need to be when in use.
    flags = int(iparams[8]) if iparams.shape[0] > 8 and int(iparams[4]) == CLASSIC else 0
    arrays[A_CANON] = np.full((pow2(2 * nc) if flags & 1 else 16, 2), -1, dtype=np.int64)
    arrays[A_SOLVED] = np.full((pow2(nc) if flags & 2 else 16, 2), -1, dtype=np.int64)
    free = np.zeros(0, dtype=np.int32) if free is None else np.asarray(free, dtype=np.int32)
    fidx = np.full(hw, -1, dtype=np.int32)
    fidx[free] = np.arange(free.size, dtype=np.int32)
    arrays[A_FIDX] = fidx
    arrays[A_FREE] = np.ascontiguousarray(free)
    v = free.size + 2
    if isinstance(tables, tuple) and len(tables) == 4:
        arrays[A_PTAB], arrays[A_PSLOT], arrays[A_TTAB], arrays[A_TKEY] = tables
    elif isinstance(tables, tuple):
        arrays[A_PTAB], arrays[A_PSLOT] = tables
    else:
        arrays[A_PTAB] = np.empty(max(1, tables * v * v), dtype=np.int32)
        arrays[A_PSLOT] = np.full(m * m + 1 if tables else 1, -1, dtype=np.int32)
        arrays[A_PSLOT][-1] = 0
    if arrays[A_TTAB] is None:
        # np.empty only reserves the pages: an instance that never builds a table never fills them.
        arrays[A_TTAB] = np.empty(max(1, triples * triple_table_room(v)), dtype=np.int32)
        arrays[A_TKEY] = np.zeros(TK * triples + 1, dtype=np.int64)
    state: list[int] = []
    for a in arrays:
        state += [a.ctypes.data, a.shape[0]]
    return tuple(state), arrays


#: The clock of the deadline check (the one behind ``time.perf_counter`` on Linux).
_CLOCK_ID = getattr(time, "CLOCK_MONOTONIC", 1)


@intrinsic
def _clock(typingctx):
    """Seconds on the monotonic clock, from ``clock_gettime`` (a vDSO call of ~40 ns; numba's
    object mode would take the GIL and unpickle a function at every call)."""

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        ts_type = ir.LiteralStructType([i64, i64])
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), ts_type.as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        ts = cgutils.alloca_once(builder, ts_type)
        builder.call(fn, [ir.Constant(ir.IntType(32), _CLOCK_ID), ts])
        sec = builder.sitofp(builder.load(cgutils.gep_inbounds(builder, ts, 0, 0)), ir.DoubleType())
        nsec = builder.sitofp(
            builder.load(cgutils.gep_inbounds(builder, ts, 0, 1)), ir.DoubleType()
        )
        return builder.fadd(sec, builder.fmul(nsec, ir.Constant(ir.DoubleType(), 1e-9)))

    return types.float64(), codegen


# ------------------------------------------------------------------ array views
def _pointer(dtype):
    """An intrinsic that reads an int64 address as a ``dtype *`` (the pools' views)."""
    ptype = types.CPointer(dtype)

    def ptr(typingctx, addr):
        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(ptype))

        return ptype(types.int64), codegen

    return intrinsic(ptr)


_ptr_i32 = _pointer(types.int32)
_ptr_i64 = _pointer(types.int64)
_ptr_f64 = _pointer(types.float64)


@numba.njit(cache=True, inline="always")
def _i32(T, slot):
    return numba.carray(_ptr_i32(T[2 * slot]), (T[2 * slot + 1],))


@numba.njit(cache=True, inline="always")
def _i64(T, slot):
    return numba.carray(_ptr_i64(T[2 * slot]), (T[2 * slot + 1],))


@numba.njit(cache=True, inline="always")
def _i32x(T, slot, cols):
    return numba.carray(_ptr_i32(T[2 * slot]), (T[2 * slot + 1], cols))


@numba.njit(cache=True, inline="always")
def _i64x(T, slot, cols):
    return numba.carray(_ptr_i64(T[2 * slot]), (T[2 * slot + 1], cols))


@numba.njit(cache=True, inline="always")
def _f64(T, slot):
    return numba.carray(_ptr_f64(T[2 * slot]), (T[2 * slot + 1],))


@numba.njit(cache=True, inline="always")
def _hw(T):
    return T[2 * A_NBR + 1]


@numba.njit(cache=True, inline="always")
def _nbr(T):
    return _i32x(T, A_NBR, 5)


@numba.njit(cache=True, inline="always")
def _dist(T):
    return _i32x(T, A_DIST, T[2 * A_NBR + 1])


@numba.njit(cache=True, inline="always")
def _n32(T):
    return _i32x(T, A_N32, 9)


@numba.njit(cache=True, inline="always")
def _n64(T):
    return _i64x(T, A_N64, 6)


@numba.njit(cache=True, inline="always")
def _edge(T):
    return _i64x(T, A_EDGE, 2)


@numba.njit(cache=True, inline="always")
def _p32(T):
    return _i32x(T, A_P32, 7)


@numba.njit(cache=True, inline="always")
def _s64(T):
    return _i64x(T, A_S64, 4)


@numba.njit(cache=True, inline="always")
def _g64(T):
    return _i64x(T, A_G64, 3)


@numba.njit(cache=True, inline="always")
def _map(T, slot):
    return _i64x(T, slot, 2)


@numba.njit(cache=True, inline="always")
def _occ(T):
    return _i64x(T, A_OCC, 4)


@numba.njit(cache=True, inline="always")
def _hval(T):
    return _i64x(T, A_HVAL, 3)


@numba.njit(cache=True, inline="always")
def _bps(T):
    return _i64x(T, A_BPS, 2)


@numba.njit(cache=True, inline="always")
def _fr(T):
    return _i64x(T, A_FR, 8)


# ------------------------------------------------------------------ per-agent graph
@numba.njit(cache=True, inline="always")
def _cell(v, hw, g):
    """The cell of an agent (goal ``g``) at vertex ``v``; -1 once it has left the world."""
    if v < 0:
        return -1
    if v < hw:
        return v
    return g


@numba.njit(cache=True, inline="always")
def _cost(u, v, g, hw, model):
    """The cost of one agent's step ``u -> v`` (goal ``g``)."""
    if model == VANISH:
        return 1 if 0 <= u < hw else 0
    if model == FREE_WAIT:
        return 0 if u == g and v == g else 1
    if model == COMMIT:
        return 0 if v >= hw else 1  # committing to the goal, and staying committed, are free
    if (u == g or u >= hw) and v >= hw:
        return 0  # parking on the goal: its cost is due only if the agent leaves
    return 1 + (u // hw if u >= hw else 0)


@numba.njit(cache=True, inline="always")
def _hv(dist, i, v, hw):
    return 0 if v < 0 or v >= hw else dist[i, v]


@numba.njit(cache=True, inline="always")
def _at_goal(v, g, hw, model):
    if model == CLASSIC or model == COMMIT:
        return v == g or v >= hw
    if model == VANISH:
        return v < 0 or v >= hw
    return v == g


@numba.njit(cache=True, inline="always")
def _policy(nbr, dist, goal, i, v, model, pmax):
    """Agent ``i``'s individually optimal step from vertex ``v``: down its distance field (first
    action in the order up, down, left, right among the ties), then it rests on its goal (parks,
    or commits)."""
    hw = nbr.shape[0]
    g = goal[i]
    if v < 0:
        return v
    if v >= hw:
        if model == VANISH:
            return -1
        if model == COMMIT:
            return v
        return v + hw if v // hw <= pmax else v
    if v == g:
        if model == FREE_WAIT:
            return v
        return v + hw
    d = dist[i, v]
    for a in range(1, 5):
        m = nbr[v, a]
        if m >= 0 and dist[i, m] == d - 1:
            if model == VANISH and m == g:
                return hw + m
            return m
    return v


@numba.njit(cache=True, inline="always")
def _options(nbr, goal, i, u, out, model, pmax):
    """Every vertex agent ``i`` can reach from ``u`` in one step; returns how many (<= 6)."""
    hw = nbr.shape[0]
    g = goal[i]
    if u < 0:
        out[0] = u
        return 1
    if u >= hw:
        if model == VANISH:
            out[0] = -1
            return 1
        if model == COMMIT or u // hw > pmax:
            out[0] = u
            return 1
        out[0] = u + hw
        n = 1
        for a in range(1, 5):
            m = nbr[g, a]
            if m >= 0:
                out[n] = m
                n += 1
        return n
    n = 0
    for a in range(5):
        m = nbr[u, a]
        if m < 0:
            continue
        if a == 0 and m == g and model == CLASSIC:
            m = hw + m
        elif model == VANISH and m == g:
            m = hw + m
        out[n] = m
        n += 1
    if model == COMMIT and u == g:
        out[n] = hw + g  # commit: stay for good
        n += 1
    return n


@numba.njit(cache=True, inline="always")
def _collide(ua, va, ga, ub, vb, gb, hw):
    """Vertex or swap conflict between the moves ``ua -> va`` and ``ub -> vb`` (goals ``ga``,
    ``gb``)."""
    pa = _cell(va, hw, ga)
    pb = _cell(vb, hw, gb)
    if pa < 0 or pb < 0:
        return False
    if pa == pb:
        return True
    return pa == _cell(ub, hw, gb) and pb == _cell(ua, hw, ga)


# ------------------------------------------------------------------ hash maps
@numba.njit(cache=True, inline="always")
def _mix(key):
    h = np.uint64(key)
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


@numba.njit(cache=True, inline="always")
def _map_get(tab, key):
    """The value of ``key`` (>= 0) in the open-addressing map ``tab``, -1 if absent."""
    mask = tab.shape[0] - 1
    i = np.int64(_mix(key) & np.uint64(mask))
    while True:
        k = tab[i, 0]
        if k == key:
            return tab[i, 1]
        if k < 0:
            return np.int64(-1)
        i = (i + 1) & mask


@numba.njit(cache=True)
def _map_put(T, slot, key, value):
    """Set ``key`` (>= 0) to ``value`` in map ``slot``; False if the map is half full."""
    tab = _map(T, slot)
    cnt = _i64(T, A_CNT)
    mask = tab.shape[0] - 1
    i = np.int64(_mix(key) & np.uint64(mask))
    while True:
        k = tab[i, 0]
        if k == key:
            tab[i, 1] = value
            return True
        if k < 0:
            if 2 * (cnt[K_MAPS + slot - A_SMAP] + 1) > tab.shape[0]:
                return False
            cnt[K_MAPS + slot - A_SMAP] += 1
            tab[i, 0] = key
            tab[i, 1] = value
            return True
        i = (i + 1) & mask


@numba.njit(cache=True, inline="always")
def _hash_ints(seed, arr, n):
    h = _HASH_SEED ^ np.uint64(seed)
    for t in range(n):
        h = (h ^ np.uint64(arr[t] + 1)) * _HASH_MUL
    h ^= h >> np.uint64(29)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(32)
    return np.int64(h >> np.uint64(1))


# ------------------------------------------------------------------ interning
@numba.njit(cache=True, inline="always")
def _intern(T, pool, rows, link, items, n, salt, map_slot, k_rows, k_pool, what):
    """The row of ``rows`` that holds the sorted ids ``items[:n]`` (made on first sight).

    A row is ``(offset into pool, n, ...)`` with, in column ``link``, the next row of the same
    hash; ``salt`` separates the hashes of the two kinds of rows, and ``what`` names the pool
    that overflowed.
    """
    cnt = _i64(T, A_CNT)
    h = _hash_ints(salt, items, n)
    first = _map_get(_map(T, map_slot), h)
    r = first
    while r >= 0:
        if rows[r, 1] == n:
            off = rows[r, 0]
            same = True
            for t in range(n):
                if pool[off + t] != items[t]:
                    same = False
                    break
            if same:
                return r
        r = rows[r, link]
    r = cnt[k_rows]
    off = cnt[k_pool]
    if r >= rows.shape[0] or off + n > pool.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        cnt[K_OVERFLOW] = what
        return np.int64(0)
    cnt[k_rows] = r + 1
    cnt[k_pool] = off + n
    for t in range(n):
        pool[off + t] = items[t]
    rows[r, 0] = off
    rows[r, 1] = n
    rows[r, link] = first
    if not _map_put(T, map_slot, h, r):
        cnt[K_STATUS] = OVERFLOW
        cnt[K_OVERFLOW] = what
    return r


@numba.njit(cache=True)
def _intern_group(T, agents, n):
    """The id of the group of ``n`` sorted agents ``agents[:n]`` (made on first sight, with no
    plan yet: column 2 is -1)."""
    cnt = _i64(T, A_CNT)
    made = cnt[K_GROUPS]
    s64 = _s64(T)
    s = _intern(T, _i32(T, A_SPOOL), s64, 3, agents, n, n, A_SMAP, K_GROUPS, K_SPOOL, POOL_GROUPS)
    if cnt[K_GROUPS] > made:
        s64[s, 2] = -1
    return s


@numba.njit(cache=True)
def _intern_colset(T, groups, n):
    """The id of the collision set of ``n`` sorted group ids ``groups[:n]``."""
    gpool, g64 = _i32(T, A_GPOOL), _g64(T)
    return _intern(T, gpool, g64, 2, groups, n, n + 7, A_GMAP, K_COLSETS, K_GPOOL, POOL_COLSETS)


@numba.njit(cache=True)
def _find(uf, a):
    while uf[a] != a:
        uf[a] = uf[uf[a]]
        a = uf[a]
    return a


@numba.njit(cache=True)
def _build_colset(T, touched, nt):
    """Intern the collision set whose groups are the union-find classes of ``touched[:nt]``
    (sorted), then clear the scratch arrays."""
    uf, mark = _i32(T, A_UF), _i32(T, A_MARK)
    roots = np.empty(nt, dtype=np.int64)
    ngroups = 0
    for t in range(nt):
        rt = _find(uf, touched[t])
        roots[t] = rt
        if mark[rt] < 0:
            mark[rt] = ngroups
            ngroups += 1
    counts = np.zeros(ngroups + 1, dtype=np.int64)
    for t in range(nt):
        counts[mark[roots[t]] + 1] += 1
    for gi in range(ngroups):
        counts[gi + 1] += counts[gi]
    members = np.empty(nt, dtype=np.int32)
    fill = counts[:ngroups].copy()
    for t in range(nt):
        gi = mark[roots[t]]
        members[fill[gi]] = touched[t]
        fill[gi] += 1
    ids = np.empty(ngroups, dtype=np.int32)
    for gi in range(ngroups):
        ids[gi] = _intern_group(T, members[counts[gi] :], counts[gi + 1] - counts[gi])
    for t in range(nt):
        mark[roots[t]] = -1
        uf[touched[t]] = -1
    ids.sort()
    return _intern_colset(T, ids, ngroups)


@numba.njit(cache=True, inline="always")
def _merge(T, c1, c2):
    """The collision set holding both ``c1`` and ``c2``: groups that overlap are united (rM*), or
    everything becomes one group (plain M*)."""
    if c1 == c2 or c2 == 0:
        return c1
    if c1 == 0:
        return c2
    return _merge_sets(T, c1, c2)


@numba.njit(cache=True)
def _merge_sets(T, c1, c2):
    a = min(c1, c2)
    b = max(c1, c2)
    key = (a << 32) | b
    got = _map_get(_map(T, A_MERGE), key)
    if got >= 0:
        return got
    spool, s64, gpool, g64, uf = _i32(T, A_SPOOL), _s64(T), _i32(T, A_GPOOL), _g64(T), _i32(T, A_UF)
    recursive = _i64(T, A_PI)[0]
    touched = np.empty(uf.shape[0], dtype=np.int64)
    nt = 0
    anchor = -1
    for c in (c1, c2):
        goff = g64[c, 0]
        for gi in range(g64[c, 1]):
            s = gpool[goff + gi]
            off = s64[s, 0]
            first = spool[off]
            for t in range(s64[s, 1]):
                ag = spool[off + t]
                if uf[ag] < 0:
                    uf[ag] = ag
                    touched[nt] = ag
                    nt += 1
                ra = _find(uf, ag)
                rf = _find(uf, first)
                if ra != rf:
                    uf[ra] = rf
            if not recursive:
                if anchor < 0:
                    anchor = first
                ra = _find(uf, anchor)
                rf = _find(uf, first)
                if ra != rf:
                    uf[rf] = ra
    out = _build_colset(T, np.sort(touched[:nt]), nt)
    _map_put(T, A_MERGE, key, out)
    return out


@numba.njit(cache=True, inline="always")
def _pair(T, a, b):
    """The collision set {{a, b}} of two colliding agents (global ids)."""
    if a > b:
        a, b = b, a
    key = (np.int64(a) << 32) | np.int64(b)
    got = _map_get(_map(T, A_PAIR), key)
    if got >= 0:
        return got
    return _make_pair(T, a, b, key)


@numba.njit(cache=True)
def _make_pair(T, a, b, key):
    buf = np.empty(2, dtype=np.int32)
    buf[0] = a
    buf[1] = b
    s = _intern_group(T, buf, 2)
    ids = np.empty(1, dtype=np.int32)
    ids[0] = s
    out = _intern_colset(T, ids, 1)
    _map_put(T, A_PAIR, key, out)
    return out


@numba.njit(cache=True, inline="always")
def _effective(T, col, prev):
    """The collision set to expand with, given the node's own ``col`` and the ``prev`` set its
    predecessor used to reach it (collision-set memory): a group of ``prev`` stays coupled (and
    keeps following its sub-planner's cached path) unless a group of ``col`` straddles it."""
    if prev == 0 or prev == col:
        return col
    key = (np.int64(col) << 32) | np.int64(prev)
    got = _map_get(_map(T, A_EFFECT), key)
    if got >= 0:
        return got
    return _make_effective(T, col, prev, key)


@numba.njit(cache=True)
def _make_effective(T, col, prev, key):
    spool, s64, gpool, g64 = _i32(T, A_SPOOL), _s64(T), _i32(T, A_GPOOL), _g64(T)
    mark = _i32(T, A_MARK)
    npg = g64[prev, 1]
    poff = g64[prev, 0]
    ncg = g64[col, 1]
    coff = g64[col, 0]
    for pi in range(npg):
        s = gpool[poff + pi]
        for t in range(s64[s, 1]):
            mark[spool[s64[s, 0] + t]] = pi
    valid = np.ones(npg, dtype=np.bool_)
    inside = np.full(ncg, -1, dtype=np.int64)  # the prev group holding each col group
    for ci in range(ncg):
        s = gpool[coff + ci]
        off = s64[s, 0]
        n = s64[s, 1]
        m0 = mark[spool[off]]
        whole = m0 >= 0
        for t in range(n):
            if mark[spool[off + t]] != m0:
                whole = False
        if whole:
            inside[ci] = m0
        else:
            for t in range(n):
                mt = mark[spool[off + t]]
                if mt >= 0:
                    valid[mt] = False
    ids = np.empty(npg + ncg, dtype=np.int32)
    n_ids = 0
    for pi in range(npg):
        if valid[pi]:
            ids[n_ids] = gpool[poff + pi]
            n_ids += 1
    for ci in range(ncg):
        if inside[ci] < 0 or not valid[inside[ci]]:
            ids[n_ids] = gpool[coff + ci]
            n_ids += 1
    for pi in range(npg):
        s = gpool[poff + pi]
        for t in range(s64[s, 1]):
            mark[spool[s64[s, 0] + t]] = -1
    out_ids = np.sort(ids[:n_ids])
    out = _intern_colset(T, out_ids, n_ids)
    _map_put(T, A_EFFECT, key, out)
    return out


@numba.njit(cache=True, inline="always")
def _planner_of(T, s):
    """The planner of group ``s`` (made on first use)."""
    p = _s64(T)[s, 2]
    if p >= 0:
        return p
    return _make_planner(T, s)


@numba.njit(cache=True)
def _make_planner(T, s):
    s64, p32, cnt = _s64(T), _p32(T), _i64(T, A_CNT)
    p = cnt[K_PLANNERS]
    if p >= p32.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        cnt[K_OVERFLOW] = POOL_GROUPS
        return np.int64(-1)
    cnt[K_PLANNERS] = p + 1
    ids = np.empty(1, dtype=np.int32)
    ids[0] = s
    p32[p, Q_GROUP] = s
    p32[p, Q_K] = s64[s, 1]
    p32[p, Q_FULL] = _intern_colset(T, ids, 1)
    p32[p, Q_UPD] = 0
    p32[p, Q_SEARCHES] = 0
    p32[p, Q_EXPANDED] = 0
    p32[p, Q_PAIRS] = 0
    s64[s, 2] = p
    return p


@numba.njit(cache=True, inline="always")
def _agents(T, p):
    s = _p32(T)[p, Q_GROUP]
    s64 = _s64(T)
    off = s64[s, 0]
    return _i32(T, A_SPOOL)[off : off + s64[s, 1]]


# ------------------------------------------------------------------ nodes and open lists
@numba.njit(cache=True, inline="always")
def _reset(n32, n64, x, upd):
    n32[x, F_G] = INF
    n32[x, F_PREV] = 0
    n32[x, F_UPD] = upd
    n32[x, F_FLAGS] &= DEAD
    n64[x, L_BACK] = -1
    n64[x, L_BP] = -1


# ------------------------------------------------------------------ pair tables
# A pair table holds the exact cost to go of two agents alone (vertex and swap conflicts, the cost
# model's costs), for every joint vertex: a backward Dijkstra over the V * V joint vertices. Over
# disjoint pairs these costs add up to a lower bound of the group's cost to go (a plan of the group
# restricted to two agents is a plan of the pair), which is where the sum of single-agent
# distances is weakest: an agent that must step aside in a dead end, or wait for another to pass.
# A joint vertex the pair cannot solve proves its node dead at once. The tables of the true sum of
# costs are COMMIT's, which has no wait counters: a CLASSIC agent parked after p waits is looked
# up both as committed and as on its goal cell with p due (see _pair_index).
@numba.njit(cache=True, inline="always")
def _ntables(T):
    """The number of pair tables built."""
    return _i32(T, A_PSLOT)[T[2 * A_PSLOT + 1] - 1]


@numba.njit(cache=True, inline="always")
def _table_model(model):
    """The cost model of the pair tables: the true sum of costs of CLASSIC is bounded by COMMIT's
    (a parked agent's counted waits only add to the cost), with no wait counters."""
    return COMMIT if model == CLASSIC else model


@numba.njit(cache=True, inline="always")
def _vidx(T, v, model):
    """The index in a pair table (``0 <= i < V``) of an agent's vertex ``v``: its free cell, or
    ``F`` (committed, or finished on its goal this step; a CLASSIC agent parked on its goal maps
    to the goal cell, a lower bound), ``F + 1`` once it has left the world."""
    hw = _hw(T)
    f = T[2 * A_FREE + 1]
    if v < 0:
        return f + 1
    if v < hw:
        return _i32(T, A_FIDX)[v]
    if model == CLASSIC:
        return _i32(T, A_FIDX)[v % hw]
    return f


@numba.njit(cache=True, inline="always")
def _pair_index(T, u, model):
    """The pair-table indices that bound the cost to go of an agent at vertex ``u``:
    ``(i0, i1, due)``, where ``i1`` (-1 if none) has ``due`` more to pay. A :data:`CLASSIC`
    agent parked on its goal after ``p`` waits either stays for good (``i0``, the committed
    index) or leaves later (``i1``, the goal cell, with its ``p`` counted waits due); the goal
    cell alone would miss the waits."""
    hw = _hw(T)
    if model == CLASSIC and u >= hw:
        p = u // hw
        if p > _i64(T, A_PI)[5]:
            return T[2 * A_FREE + 1], np.int64(-1), np.int64(0)  # past pmax it stays for good
        return T[2 * A_FREE + 1], np.int64(_i32(T, A_FIDX)[u % hw]), np.int64(p)
    return np.int64(_vidx(T, u, model)), np.int64(-1), np.int64(0)


@numba.njit(cache=True, inline="always")
def _pair_cost(T, tab, ua, ub, model):
    """A lower bound, from one pair table ``tab`` (``V * V``), of the cost to go of two agents
    at vertices ``ua`` and ``ub`` (:data:`INF`: they cannot reach their goals): the least over
    the choices of :func:`_pair_index` (each parked agent stays or leaves)."""
    v = _i64(T, A_PI)[6]
    a0, a1, da = _pair_index(T, ua, model)
    b0, b1, db = _pair_index(T, ub, model)
    best = np.int64(tab[a0 * v + b0])
    if a1 >= 0:
        c = np.int64(tab[a1 * v + b0])
        if c < INF and c + da < best:
            best = c + da
    if b1 >= 0:
        c = np.int64(tab[a0 * v + b1])
        if c < INF and c + db < best:
            best = c + db
        if a1 >= 0:
            c = np.int64(tab[a1 * v + b1])
            if c < INF and c + da + db < best:
                best = c + da + db
    return best


@numba.njit(cache=True)
def _agent_rows(T, s, a, model, nv, inr, code, cell, home, rstart, rsrc, rto, rw, exits, out):
    """Row ``s`` of a group table's per-agent arrays, for agent ``a`` (:func:`_build_pair`,
    :func:`_build_triple`): the vertex code, cell and goal flag of each table index (``code``,
    ``cell``, ``home``: ``(k, V)``), and the steps between two vertices of the region ``inr[s]``
    (``(k, V)`` bool; all true: every vertex) in compressed rows by target (backward:
    ``rstart`` ``(k, V + 1)``, then source index, the vertex the step leads to and its cost in
    ``rsrc``, ``rto``, ``rw`` ``(k, 6 V)``); ``exits[s, i]``: vertex ``i`` of the region has a
    step out of it. ``nv``: the table's vertices under ``model``; ``out``: scratch ``(8,)``."""
    nbr, goal, free = _nbr(T), _i32(T, A_GOAL), _i32(T, A_FREE)
    hw = nbr.shape[0]
    f = free.shape[0]
    v = code.shape[1]
    g = goal[a]
    for i in range(f):
        code[s, i] = free[i]
    code[s, f] = hw + g
    code[s, f + 1] = -1
    for i in range(v):
        cell[s, i] = _cell(code[s, i], hw, g)
        home[s, i] = _at_goal(code[s, i], g, hw, model)
    for i in range(nv):
        if not inr[s, i]:
            continue
        for x in range(_options(nbr, goal, a, code[s, i], out, model, 0)):
            j = _vidx(T, out[x], model)
            if inr[s, j]:
                rstart[s, j + 1] += 1
            else:
                exits[s, i] = True
    for j in range(v):
        rstart[s, j + 1] += rstart[s, j]
    fill = rstart[s, :v].copy()
    for i in range(nv):
        if not inr[s, i]:
            continue
        u = code[s, i]
        for x in range(_options(nbr, goal, a, u, out, model, 0)):
            j = _vidx(T, out[x], model)
            if not inr[s, j]:
                continue
            e = fill[j]
            rsrc[s, e] = i
            rto[s, e] = out[x]
            rw[s, e] = _cost(u, out[x], g, hw, model)
            fill[j] = e + 1


@numba.njit(cache=True)
def _build_pair(T, a, b):
    """Build the pair table of agents ``a < b`` in the next free slot; False if there is none.

    Entry ``ia * V + ib`` is the least cost, under the table model, for the two agents to stand
    on their goals from vertices ``ia`` and ``ib`` (see :func:`_vidx`), :data:`INF` if they
    cannot (or if the joint vertex is itself a collision). A backward Dijkstra from the goal
    vertices over the joint graph, which is never stored: the predecessors of a joint vertex are
    the pairs of each agent's predecessors (a short list per agent) that do not collide. A joint
    step costs 0, 1 or 2, so the queue is three FIFO buckets (Dial's algorithm).
    """
    pi = _i64(T, A_PI)
    m = pi[3]
    model = _table_model(pi[4])
    v = pi[6]
    vv = v * v
    tab_all = _i32(T, A_PTAB)
    pslot = _i32(T, A_PSLOT)
    slot = pslot[m * m]
    if (slot + 1) * vv > tab_all.shape[0]:
        return False
    nbr, goal, free = _nbr(T), _i32(T, A_GOAL), _i32(T, A_FREE)
    hw = nbr.shape[0]
    f = free.shape[0]
    ags = (a, b)
    nv = f if model == FREE_WAIT else (f + 1 if model == COMMIT else f + 2)
    code = np.empty((2, v), dtype=np.int32)
    cell = np.empty((2, v), dtype=np.int32)
    home = np.zeros((2, v), dtype=np.bool_)
    rstart = np.zeros((2, v + 1), dtype=np.int32)
    rsrc = np.empty((2, 6 * v), dtype=np.int32)
    rto = np.empty((2, 6 * v), dtype=np.int32)
    rw = np.empty((2, 6 * v), dtype=np.int32)
    everywhere = np.ones((2, v), dtype=np.bool_)
    exits = np.zeros((2, v), dtype=np.bool_)
    out = np.empty(8, dtype=np.int32)
    for s in range(2):
        _agent_rows(
            T, s, ags[s], model, nv, everywhere, code, cell, home, rstart, rsrc, rto, rw, exits, out
        )
    ga, gb = goal[a], goal[b]
    tab = tab_all[slot * vv : (slot + 1) * vv]
    tab[:] = INF
    queue = np.empty((3, vv), dtype=np.int32)
    qlen = np.zeros(3, dtype=np.int64)
    for ia in range(nv):
        for ib in range(nv):
            if cell[0, ia] >= 0 and cell[0, ia] == cell[1, ib]:
                continue
            if home[0, ia] and home[1, ib]:
                tab[ia * v + ib] = 0
                queue[0, qlen[0]] = ia * v + ib
                qlen[0] += 1
    dcur = 0
    empty = 0
    while empty < 3:
        q = dcur % 3
        if qlen[q] == 0:
            empty += 1
            dcur += 1
            continue
        empty = 0
        t = 0
        # Zero-cost steps append to the bucket being read.
        while t < qlen[q]:
            tgt = queue[q, t]
            t += 1
            if tab[tgt] != dcur:
                continue
            ja = tgt // v
            jb = tgt - ja * v
            for ea in range(rstart[0, ja], rstart[0, ja + 1]):
                ia = rsrc[0, ea]
                ua = code[0, ia]
                va = rto[0, ea]
                ca = cell[0, ia]
                for eb in range(rstart[1, jb], rstart[1, jb + 1]):
                    ib = rsrc[1, eb]
                    if ca >= 0 and ca == cell[1, ib]:
                        continue
                    if home[0, ia] and home[1, ib]:
                        continue  # a goal vertex: the search ends there
                    nd = dcur + rw[0, ea] + rw[1, eb]
                    sidx = ia * v + ib
                    if nd >= tab[sidx]:
                        continue
                    if _collide(ua, va, ga, code[1, ib], rto[1, eb], gb, hw):
                        continue
                    tab[sidx] = nd
                    qb = nd % 3
                    queue[qb, qlen[qb]] = sidx
                    qlen[qb] += 1
        qlen[q] = 0
        dcur += 1
    pslot[a * m + b] = slot
    pslot[m * m] = slot + 1
    return True


# ------------------------------------------------------------------ triple tables
# A three-agent planner that has searched long builds the cost to go of its three agents alone
# over a region of joint vertices (R0 * R1 * R2 entries, the pair tables' backward Dijkstra over
# three agents). Every planner that holds the three adds it to its heuristic (see
# _node_h): the pair terms miss what the third agent costs the other two, as where three goals
# lie in one corridor and must be filled in one order.
#: The fields of a triple table in A_TKEY: agents, entry offset, region sizes.
TK = 5
#: The most entries of one triple table (its region's R0 * R1 * R2; the full table at V = 64):
#: a larger region is not built (the build is linear in its entries; 2^19 and 2^21 made the
#: benchmark grid's slowest instances slower, 17/0.3/13 at 560 ms against 258 ms).
TRIPLE_MAX_ENTRIES = 1 << 18


def triple_table_room(v: int) -> int:
    """The pool entries one triple table may take at ``v`` vertices per agent: its ``(3, V)``
    region indices, then at most :data:`TRIPLE_MAX_ENTRIES` entries."""
    return min(v**3, TRIPLE_MAX_ENTRIES) + 3 * v


@numba.njit(cache=True, inline="always")
def _ntriples(T):
    """The number of triple tables built."""
    return _i64(T, A_TKEY)[T[2 * A_TKEY + 1] - 1]


@numba.njit(cache=True, inline="always")
def _hep(T):
    """The tables a node's heuristic was computed with (it is recomputed when they change): both
    counts only grow, so their sum changes whenever a table is built."""
    return np.int32(_ntables(T) + _ntriples(T))


@numba.njit(cache=True)
def _triple_slot(T, ag):
    """The triple table of the three sorted agents ``ag``, -1 if none."""
    m = _i64(T, A_PI)[3]
    want = (np.int64(ag[0]) * m + ag[1]) * m + ag[2]
    tkey = _i64(T, A_TKEY)
    for s in range(_ntriples(T)):
        if tkey[TK * s] == want:
            return s
    return -1


@numba.njit(cache=True)
def _triple_outside(T, ag, ia, ib, ic):
    """The bound of a triple table's entry outside its region (see :func:`_build_triple`): the
    agents' distances, raised by the largest pair-table excess of the three pairs (``ag``
    sorted; table indices ``ia``, ``ib``, ``ic``), :data:`INF` if a pair cannot reach its goals."""
    pi = _i64(T, A_PI)
    m, v = pi[3], pi[6]
    free, dist = _i32(T, A_FREE), _dist(T)
    f = free.shape[0]
    idx = (ia, ib, ic)
    d = np.zeros(3, dtype=np.int64)
    for t in range(3):
        if idx[t] < f:
            d[t] = dist[ag[t], free[idx[t]]]
    total = d[0] + d[1] + d[2]
    best = total
    pslot, ptab = _i32(T, A_PSLOT), _i32(T, A_PTAB)
    for x, y, z in ((0, 1, 2), (0, 2, 1), (1, 2, 0)):
        sl = pslot[ag[x] * m + ag[y]]
        if sl < 0:
            continue
        c = np.int64(ptab[sl * v * v + idx[x] * v + idx[y]])
        if c >= INF:
            return np.int64(INF)
        if c + d[z] > best:
            best = c + d[z]
    return best


@numba.njit(cache=True)
def _triple_cost(T, s, ag, ua, ub, uc, model):
    """A lower bound, from triple table ``s`` of the sorted agents ``ag``, of the cost to go of
    the three at vertices ``ua``, ``ub``, ``uc``: the least over the choices of
    :func:`_pair_index` (each parked agent stays for good, or leaves later and pays its counted
    waits). An entry outside the table's region reads the pairs' bound (see
    :func:`_build_triple`)."""
    v = _i64(T, A_PI)[6]
    tk = _i64(T, A_TKEY)
    off, r1, r2 = tk[TK * s + 1], tk[TK * s + 3], tk[TK * s + 4]
    pool = _i32(T, A_TTAB)
    ridx = pool[off - 3 * v : off]
    idx = np.empty((3, 2), dtype=np.int64)
    due = np.empty((3, 2), dtype=np.int64)
    for t, u in enumerate((ua, ub, uc)):
        i0, i1, dd = _pair_index(T, u, model)
        idx[t, 0], idx[t, 1], due[t, 0], due[t, 1] = i0, i1, 0, dd
    best = np.int64(INF)
    for ca in range(2):
        if idx[0, ca] < 0:
            continue
        for cb in range(2):
            if idx[1, cb] < 0:
                continue
            for cc in range(2):
                if idx[2, cc] < 0:
                    continue
                ra = ridx[idx[0, ca]]
                rb = ridx[v + idx[1, cb]]
                rc = ridx[2 * v + idx[2, cc]]
                c = np.int64(-1)
                if ra >= 0 and rb >= 0 and rc >= 0:
                    c = np.int64(pool[off + (ra * r1 + rb) * r2 + rc])
                if c < 0:
                    c = _triple_outside(T, ag, idx[0, ca], idx[1, cb], idx[2, cc])
                if c < INF:
                    c += due[0, ca] + due[1, cb] + due[2, cc]
                    if c < best:
                        best = c
    return best


@numba.njit(cache=True)
def _triple_h(T, s, ag, r, key):
    """The triple table's bound of the cost to go of three agents ``ag`` of a planner's node:
    ``r`` of them (the first) have moved in this joint step, ``key`` holds their vertices
    (:data:`INF` if there is no way to the goals). A standard node (``r = 0``) reads the table.
    In an intermediate node the first ``r`` agents have moved in this joint step and the others
    not yet, and the table (indexed by joint vertices at one time step) cannot be read there:
    the bound is the least, over every option of each agent yet to move (a superset of the moves
    the search may take), of that move's cost plus the table's bound after the step. Every
    solution from the node completes the step with one of those options and then costs at least
    the table's bound, so this is admissible."""
    pi = _i64(T, A_PI)
    model, pmax = pi[4], pi[5]
    nbr, goal = _nbr(T), _i32(T, A_GOAL)
    hw = nbr.shape[0]
    if r == 0:
        return _triple_cost(T, s, ag, key[0], key[1], key[2], model)
    opts = np.empty((3, 8), dtype=np.int32)
    step = np.zeros((3, 8), dtype=np.int64)
    nopt = np.ones(3, dtype=np.int64)
    for j in range(3):
        if j < r:
            opts[j, 0] = key[j]
            continue
        nopt[j] = _options(nbr, goal, ag[j], key[j], opts[j], model, pmax)
        for o in range(nopt[j]):
            step[j, o] = _cost(key[j], opts[j, o], goal[ag[j]], hw, model)
    best = np.int64(INF)
    for oa in range(nopt[0]):
        for ob in range(nopt[1]):
            for oc in range(nopt[2]):
                c = _triple_cost(T, s, ag, opts[0, oa], opts[1, ob], opts[2, oc], model)
                if c < INF:
                    c += step[0, oa] + step[1, ob] + step[2, oc]
                    if c < best:
                        best = c
    return best


@numba.njit(cache=True)
def _build_triple(T, ag, p, slack):
    """Build the triple table of the three sorted agents ``ag`` in the next free slot; False if
    there is none, or no room for it in the pool (or its region has more than
    :data:`TRIPLE_MAX_ENTRIES` joint vertices). Its entry for vertices ``ia``, ``ib``, ``ic``
    (see :func:`_vidx`) bounds from below the least cost, under the table model, for the three
    to stand on their goals from there, :data:`INF` if they cannot (or the joint vertex is a
    collision): :func:`_build_pair`'s backward Dijkstra over three agents, a joint step costing
    0 to 3. The table stores the region's joint vertices only: in the pool, its ``(3, V)``
    region indices (each agent's vertex's index among its region's ``R`` vertices, -1 outside),
    then entry ``(ra * R1 + rb) * R2 + rc`` of the region indices (see :func:`_triple_cost`).

    The Dijkstra runs over a region only: each agent's cells that it holds in a node of
    planner ``p`` so far (the three-agent planner that builds the table, whose searches will
    stay there), its goal, and the cells within ``slack`` steps of those (``p < 0`` or
    ``slack < 0``: every cell, the exact table). An entry outside the region is -1 and reads
    :func:`_triple_outside`, the pairs' bound. Inside, a step out of the region costs the step
    plus that bound, so each entry is the optimum of a problem whose plans end where they first
    leave the region, paying a lower bound of the rest: at most the true optimum (a plan that
    stays inside pays its cost), and exact where an optimal plan stays inside. The sources are
    the goals (0) and the states with a step out (its cost), in order of cost: a sorted list
    merged with four FIFO buckets (Dial's algorithm)."""
    pi = _i64(T, A_PI)
    m = pi[3]
    model = _table_model(pi[4])
    v = pi[6]
    tkey = _i64(T, A_TKEY)
    slot = _ntriples(T)
    pool = _i32(T, A_TTAB)
    if slot >= (tkey.shape[0] - 1) // TK:
        return False
    # The table's entries follow the previous table's, after its own region indices.
    toff = 3 * v
    if slot > 0:
        q = TK * (slot - 1)
        toff += tkey[q + 1] + tkey[q + 2] * tkey[q + 3] * tkey[q + 4]
    nbr, goal, free = _nbr(T), _i32(T, A_GOAL), _i32(T, A_FREE)
    hw = nbr.shape[0]
    f = free.shape[0]
    nv = f if model == FREE_WAIT else (f + 1 if model == COMMIT else f + 2)
    code = np.empty((3, v), dtype=np.int32)
    cell = np.empty((3, v), dtype=np.int32)
    home = np.zeros((3, v), dtype=np.bool_)
    inr = np.ones((3, v), dtype=np.bool_)
    # Per agent, the steps between two vertices of the region in compressed rows by target
    # (backward: source index, the vertex the step leads to, its cost), and whether a vertex has
    # a step out of the region.
    rstart = np.zeros((3, v + 1), dtype=np.int32)
    rsrc = np.empty((3, 6 * v), dtype=np.int32)
    rto = np.empty((3, 6 * v), dtype=np.int32)
    rw = np.empty((3, 6 * v), dtype=np.int32)
    exits = np.zeros((3, v), dtype=np.bool_)
    out = np.empty(8, dtype=np.int32)
    queue1 = np.empty(hw, dtype=np.int64)
    if slack >= 0 and p >= 0:
        # Each agent's region: the cells it holds in the planner's nodes so far, and those
        # within ``slack`` steps of them.
        n32, n64, cpool = _n32(T), _n64(T), _i32(T, A_CPOOL)
        mark = np.full((3, hw), INF, dtype=np.int64)
        for x in range(_i64(T, A_CNT)[K_NODES]):
            if n32[x, F_PLANNER] != p:
                continue
            off = n64[x, L_OFF]
            for s in range(3):
                c = _cell(cpool[off + s], hw, goal[ag[s]])
                if c >= 0:
                    mark[s, c] = 0
        for s in range(3):
            qn = 0
            for c in range(hw):
                if mark[s, c] == 0:
                    queue1[qn] = c
                    qn += 1
            qh = 0
            while qh < qn:
                u = queue1[qh]
                qh += 1
                if mark[s, u] >= slack:
                    continue
                for x in range(1, 5):
                    w = nbr[u, x]
                    if w >= 0 and mark[s, w] == INF:
                        mark[s, w] = mark[s, u] + 1
                        queue1[qn] = w
                        qn += 1
            for i in range(f):
                inr[s, i] = mark[s, free[i]] < INF
            inr[s, _i32(T, A_FIDX)[goal[ag[s]]]] = True
    for s in range(3):
        _agent_rows(
            T, s, ag[s], model, nv, inr, code, cell, home, rstart, rsrc, rto, rw, exits, out
        )
    whole = True
    for s in range(3):
        for i in range(nv):
            whole = whole and inr[s, i]
    nreg = np.zeros(3, dtype=np.int64)
    reg = np.empty((3, v), dtype=np.int64)
    for s in range(3):
        for i in range(nv):
            if inr[s, i]:
                reg[s, nreg[s]] = i
                nreg[s] += 1
    r1, r2 = nreg[1], nreg[2]
    vol = nreg[0] * r1 * r2
    if vol > TRIPLE_MAX_ENTRIES or toff + vol > pool.shape[0]:
        return False
    ridx = pool[toff - 3 * v : toff]
    ridx[:] = -1
    for s in range(3):
        for r in range(nreg[s]):
            ridx[s * v + reg[s, r]] = r
    tab = pool[toff : toff + vol]
    # Collisions: INF over the whole maze, -1 (the pairs' bound) over a region, as outside it.
    tab[:] = INF if whole else -1
    queue = np.empty((4, nreg[0] * nreg[1] * nreg[2] + 1), dtype=np.int32)
    qlen = np.zeros(4, dtype=np.int64)
    # The states with a step out of the region, and their cost through it (sorted below).
    xval = np.empty(16, dtype=np.int64)
    xidx = np.empty(16, dtype=np.int64)
    nx = 0
    oa = np.empty((3, 8), dtype=np.int32)
    ow = np.empty((3, 8), dtype=np.int64)
    no = np.empty(3, dtype=np.int64)
    for ra in range(nreg[0]):
        ia = reg[0, ra]
        for rb in range(nreg[1]):
            ib = reg[1, rb]
            if cell[0, ia] >= 0 and cell[0, ia] == cell[1, ib]:
                continue
            for rc in range(nreg[2]):
                ic = reg[2, rc]
                if cell[2, ic] >= 0 and (cell[2, ic] == cell[0, ia] or cell[2, ic] == cell[1, ib]):
                    continue
                t = (ra * r1 + rb) * r2 + rc
                if home[0, ia] and home[1, ib] and home[2, ic]:
                    tab[t] = 0
                    queue[0, qlen[0]] = t
                    qlen[0] += 1
                    continue
                tab[t] = INF
                if not (exits[0, ia] or exits[1, ib] or exits[2, ic]):
                    continue
                # The cheapest joint step out of the region, plus the pairs' bound after it.
                idx = (ia, ib, ic)
                for s in range(3):
                    u = code[s, idx[s]]
                    no[s] = _options(nbr, goal, ag[s], u, oa[s], model, 0)
                    for x in range(no[s]):
                        ow[s, x] = _cost(u, oa[s, x], goal[ag[s]], hw, model)
                best = np.int64(INF)
                for xa in range(no[0]):
                    ja = _vidx(T, oa[0, xa], model)
                    for xb in range(no[1]):
                        jb = _vidx(T, oa[1, xb], model)
                        if _collide(
                            code[0, ia],
                            oa[0, xa],
                            goal[ag[0]],
                            code[1, ib],
                            oa[1, xb],
                            goal[ag[1]],
                            hw,
                        ):
                            continue
                        for xc in range(no[2]):
                            jc = _vidx(T, oa[2, xc], model)
                            if inr[0, ja] and inr[1, jb] and inr[2, jc]:
                                continue
                            if _collide(
                                code[0, ia],
                                oa[0, xa],
                                goal[ag[0]],
                                code[2, ic],
                                oa[2, xc],
                                goal[ag[2]],
                                hw,
                            ) or _collide(
                                code[1, ib],
                                oa[1, xb],
                                goal[ag[1]],
                                code[2, ic],
                                oa[2, xc],
                                goal[ag[2]],
                                hw,
                            ):
                                continue
                            c = _triple_outside(T, ag, ja, jb, jc)
                            if c < INF:
                                c += ow[0, xa] + ow[1, xb] + ow[2, xc]
                                if c < best:
                                    best = c
                if best < INF:
                    tab[t] = best
                    if nx == xval.shape[0]:
                        xval = np.concatenate((xval, np.empty(nx, dtype=np.int64)))
                        xidx = np.concatenate((xidx, np.empty(nx, dtype=np.int64)))
                    xval[nx] = best
                    xidx[nx] = t
                    nx += 1
    order = np.argsort(xval[:nx], kind="mergesort")
    nxt = 0
    dcur = 0
    empty = 0
    while empty < 4 or nxt < nx:
        q = dcur % 4
        # The states whose step out of the region costs dcur join the bucket being read.
        while nxt < nx and xval[order[nxt]] <= dcur:
            t = xidx[order[nxt]]
            nxt += 1
            if tab[t] == dcur:
                queue[q, qlen[q]] = t
                qlen[q] += 1
        if qlen[q] == 0:
            empty += 1
            dcur += 1
            continue
        empty = 0
        t = 0
        # Zero-cost steps append to the bucket being read.
        while t < qlen[q]:
            tgt = queue[q, t]
            t += 1
            if tab[tgt] != dcur:
                continue
            ja = reg[0, tgt // (r1 * r2)]
            jb = reg[1, (tgt // r2) % r1]
            jc = reg[2, tgt % r2]
            # A state in the queue has three distinct cells, so the step into it has no vertex
            # conflict: only the origins' cells and swaps are checked (see _collide).
            ta, tb, tc = cell[0, ja], cell[1, jb], cell[2, jc]
            for ea in range(rstart[0, ja], rstart[0, ja + 1]):
                ia = rsrc[0, ea]
                ca = cell[0, ia]
                for eb in range(rstart[1, jb], rstart[1, jb + 1]):
                    ib = rsrc[1, eb]
                    cb = cell[1, ib]
                    if ca >= 0 and ca == cb:
                        continue
                    if ta >= 0 and tb >= 0 and ta == cb and tb == ca:
                        continue
                    wab = dcur + rw[0, ea] + rw[1, eb]
                    base = (np.int64(ridx[ia]) * r1 + ridx[v + ib]) * r2
                    hab = home[0, ia] and home[1, ib]
                    for ec in range(rstart[2, jc], rstart[2, jc + 1]):
                        ic = rsrc[2, ec]
                        cc = cell[2, ic]
                        if cc >= 0 and (cc == ca or cc == cb):
                            continue
                        if hab and home[2, ic]:
                            continue  # a goal vertex: the search ends there
                        nd = wab + rw[2, ec]
                        sidx = base + ridx[2 * v + ic]
                        if nd >= tab[sidx]:
                            continue
                        if tc >= 0 and (
                            (ta >= 0 and ta == cc and tc == ca)
                            or (tb >= 0 and tb == cc and tc == cb)
                        ):
                            continue
                        tab[sidx] = nd
                        qb = nd % 4
                        queue[qb, qlen[qb]] = sidx
                        qlen[qb] += 1
        qlen[q] = 0
        dcur += 1
    q = TK * slot
    tkey[q] = (np.int64(ag[0]) * m + ag[1]) * m + ag[2]
    tkey[q + 1] = toff
    tkey[q + 2], tkey[q + 3], tkey[q + 4] = nreg[0], r1, r2
    tkey[tkey.shape[0] - 1] = slot + 1
    return True


@numba.njit(cache=True)
def _build_pairs(T, p):
    """Build the missing pair tables of planner ``p``'s agents (as long as there is room)."""
    t0 = _clock()
    _build_pairs_of(T, p)
    _i64(T, A_CNT)[K_PAIR_NS] += np.int64((_clock() - t0) * 1e9)


@numba.njit(cache=True)
def _build_pairs_of(T, p):
    p32 = _p32(T)
    p32[p, Q_PAIRS] |= 1
    ag = _agents(T, p)
    m = _i64(T, A_PI)[3]
    pslot = _i32(T, A_PSLOT)
    for i in range(ag.shape[0]):
        for j in range(i + 1, ag.shape[0]):
            if pslot[ag[i] * m + ag[j]] < 0 and not _build_pair(T, ag[i], ag[j]):
                return


@numba.njit(cache=True, inline="always")
def _maybe_build_pairs(T, p):
    """Build planner ``p``'s pair tables once it has expanded more nodes than a table costs, and
    a three-agent planner's triple table once it has expanded the triple trigger."""
    p32, pi = _p32(T), _i64(T, A_PI)
    if pi[6] > 0 and p32[p, Q_PAIRS] & 1 == 0 and p32[p, Q_K] >= 2 and p32[p, Q_EXPANDED] >= pi[7]:
        _build_pairs(T, p)
    if (
        p32[p, Q_K] == 3
        and p32[p, Q_PAIRS] & 2 == 0
        and T[2 * A_PI + 1] > 9
        and 0 <= pi[9] <= p32[p, Q_EXPANDED]
    ):
        p32[p, Q_PAIRS] |= 2
        t0 = _clock()
        slack = pi[10] if T[2 * A_PI + 1] > 10 else -1
        _build_triple(T, _agents(T, p), p, slack)
        _i64(T, A_CNT)[K_PAIR_NS] += np.int64((_clock() - t0) * 1e9)


@numba.njit(cache=True)
def _node_h(T, p, r, key):
    """The heuristic of planner ``p``'s node with OD index ``r`` and vertices ``key`` (see
    :func:`_node_h_pairs`), raised by the planner's triple table where it has one (three agents:
    see :func:`_triple_h`). Returns ``(h, dead)``."""
    hv, dead = _node_h_pairs(T, p, r, key, np.int64(0))
    if dead or _ntriples(T) == 0:
        return hv, dead
    ag = _agents(T, p)
    k = ag.shape[0]
    if k < 3 or k > 64:
        return hv, dead
    # Each triple table of three of the planner's agents: the triple's bound, plus the pair terms
    # and distances of the other agents (disjoint groups: their bounds add up).
    m = _i64(T, A_PI)[3]
    tkey = _i64(T, A_TKEY)
    dist, hw = _dist(T), _hw(T)
    pos = np.empty(3, dtype=np.int64)
    sub = np.empty(3, dtype=np.int32)
    sk = np.empty(3, dtype=np.int32)
    for s in range(_ntriples(T)):
        t = tkey[TK * s]
        want = (t // (m * m), (t // m) % m, t % m)
        n = 0
        for j in range(k):
            if n < 3 and ag[j] == want[n]:
                pos[n] = j
                n += 1
        if n < 3:
            continue
        mask = np.int64(0)
        single = np.int64(0)
        moved = 0
        for t3 in range(3):
            sub[t3] = ag[pos[t3]]
            sk[t3] = key[pos[t3]]
            mask |= np.int64(1) << pos[t3]
            single += _hv(dist, sub[t3], sk[t3], hw)
            if pos[t3] < r:
                moved += 1
        h3 = _triple_h(T, s, sub, moved, sk)
        if h3 >= INF:
            continue
        rest, _ = _node_h_pairs(T, p, r, key, mask)
        if rest - single + h3 > hv:
            hv = rest - single + h3
    return hv, dead


@numba.njit(cache=True)
def _node_h_pairs(T, p, r, key, excl):
    """The heuristic of planner ``p``'s node with OD index ``r`` and vertices ``key[:k]``: the sum
    of the agents' distances, plus the excess of the pair tables' costs over the two distances
    for a greedy set of disjoint pairs (both agents moved in this joint step, or neither).
    Returns ``(h, dead)``: ``dead`` is 0, or the collision set of a pair that cannot reach its
    goals from there. Such a node is dead, and the pair is in its collision set: a collision
    below it, which the predecessors must resolve by moving the two jointly. The agents of the
    bit mask ``excl`` (indices among the planner's agents) are left out of the pairs."""
    ag = _agents(T, p)
    dist = _dist(T)
    hw = _hw(T)
    k = ag.shape[0]
    hsum = np.int64(0)
    for j in range(k):
        hsum += _hv(dist, ag[j], key[j], hw)
    cnt = _i64(T, A_CNT)
    if _ntables(T) == 0 or k < 2 or k > 64:
        return hsum, np.int64(0)
    pi = _i64(T, A_PI)
    m = pi[3]
    model = pi[4]
    v = pi[6]
    vv = v * v
    pslot, ptab = _i32(T, A_PSLOT), _i32(T, A_PTAB)
    # Candidate pairs (excess, i, j); the list is short (only pairs with a table).
    ex = np.empty(min(k * (k - 1) // 2, 256), dtype=np.int64)
    pa = np.empty(ex.shape[0], dtype=np.int64)
    pb = np.empty(ex.shape[0], dtype=np.int64)
    n = 0
    for i in range(k):
        for j in range(i + 1, k):
            sl = pslot[ag[i] * m + ag[j]]
            if sl < 0 or (i < r) != (j < r) or n >= ex.shape[0] or (excl >> i | excl >> j) & 1:
                continue
            c = _pair_cost(T, ptab[sl * vv : (sl + 1) * vv], key[i], key[j], model)
            if c >= INF:
                cnt[K_DEADPAIR] += 1
                return hsum, _pair(T, ag[i], ag[j])
            e = c - _hv(dist, ag[i], key[i], hw) - _hv(dist, ag[j], key[j], hw)
            if e > 0:
                ex[n] = e
                pa[n] = i
                pb[n] = j
                n += 1
    used = np.int64(0)
    while n > 0:
        best = 0
        for t in range(1, n):
            if ex[t] > ex[best]:
                best = t
        hsum += ex[best]
        used |= (np.int64(1) << pa[best]) | (np.int64(1) << pb[best])
        w = 0
        for t in range(n):
            if not (used >> pa[t]) & 1 and not (used >> pb[t]) & 1:
                ex[w] = ex[t]
                pa[w] = pa[t]
                pb[w] = pb[t]
                w += 1
        n = w
    return hsum, np.int64(0)


@numba.njit(cache=True)
def start_bound(T, starts):
    """An admissible lower bound of the optimal cost from ``starts`` (``(M,)`` int32 vertices,
    every agent): the sum of the distances plus the largest sum, over the disjoint pairings of
    the agents, of each pair's excess ``c_ab - d_a - d_b`` from its pair table (the missing
    tables are built first, where there is room; a pair without one adds nothing).

    Admissible: let ``P`` be an optimal joint plan and ``{a, b}`` a pair of the pairing. ``P``
    restricted to ``a`` and ``b`` is a plan of the two alone (they do not collide in it), so the
    two pay at least ``c_ab`` in it, the pair's optimum under the table's model, which bounds the
    true sum of costs from below (see :func:`_table_model`); an agent outside the pairing pays at
    least its distance. The pairs are disjoint, so the sum of those bounds is at most the cost of
    ``P``; the bound holds for every pairing, hence for the best one. :data:`INF` when a pair
    cannot reach its goals at all. The best pairing is a maximum-weight matching, solved exactly
    over subsets for ``M <= 16`` and greedily (a pairing all the same) above.
    """
    pi, dist = _i64(T, A_PI), _dist(T)
    m = pi[3]
    hw = _hw(T)
    total = np.int64(0)
    for a in range(m):
        total += _hv(dist, a, starts[a], hw)
    if pi[6] == 0 or m < 2:
        return total
    model = pi[4]
    v = pi[6]
    vv = v * v
    pslot, cnt = _i32(T, A_PSLOT), _i64(T, A_CNT)
    t0 = _clock()
    ex = np.zeros((m, m), dtype=np.int64)
    for a in range(m):
        for b in range(a + 1, m):
            if pslot[a * m + b] < 0 and not _build_pair(T, a, b):
                continue
            sl = pslot[a * m + b]
            c = _pair_cost(T, _i32(T, A_PTAB)[sl * vv : (sl + 1) * vv], starts[a], starts[b], model)
            if c >= INF:
                cnt[K_PAIR_NS] += np.int64((_clock() - t0) * 1e9)
                return np.int64(INF)
            e = c - _hv(dist, a, starts[a], hw) - _hv(dist, b, starts[b], hw)
            ex[a, b] = max(e, 0)
            ex[b, a] = ex[a, b]
    cnt[K_PAIR_NS] += np.int64((_clock() - t0) * 1e9)
    if m <= 16:
        # best[s]: the heaviest matching inside the agent subset s (its lowest agent unmatched,
        # or matched with another agent of s).
        best = np.zeros(1 << m, dtype=np.int64)
        for s in range(1, 1 << m):
            a = 0
            while not (s >> a) & 1:
                a += 1
            rest = s & ~(1 << a)
            w = best[rest]
            for b in range(a + 1, m):
                if (rest >> b) & 1:
                    c = ex[a, b] + best[rest & ~(1 << b)]
                    if c > w:
                        w = c
            best[s] = w
        return total + best[(1 << m) - 1]
    used = np.zeros(m, dtype=np.bool_)
    while True:
        ba, bb, bw = -1, -1, np.int64(0)
        for a in range(m):
            for b in range(a + 1, m):
                if not used[a] and not used[b] and ex[a, b] > bw:
                    ba, bb, bw = a, b, ex[a, b]
        if ba < 0:
            return total
        used[ba] = True
        used[bb] = True
        total += bw


@numba.njit(cache=True)
def _lookup(T, p, r, key, n, h):
    """The node of planner ``p`` with OD index ``r``, key ``key[:n]`` and key hash ``h`` in the
    node hash table, -1 if there is none."""
    n32, n64, cpool, htab = _n32(T), _n64(T), _i32(T, A_CPOOL), _i64(T, A_HTAB)
    x = htab[h & (htab.shape[0] - 1)]
    while x >= 0:
        if n64[x, L_HASH] == h and n32[x, F_PLANNER] == p and n32[x, F_R] == r:
            off = n64[x, L_OFF]
            same = True
            for t in range(n):
                if cpool[off + t] != key[t]:
                    same = False
                    break
            if same:
                return x
        x = n64[x, L_HNEXT]
    return np.int64(-1)


@numba.njit(cache=True)
def _get_node(T, p, r, key, n):
    """The node of planner ``p`` with OD index ``r`` and key ``key[:n]`` (``n = k + r``), reset
    for the planner's current search; made on first sight. -1 on overflow."""
    n32, n64, cpool, htab, cnt = _n32(T), _n64(T), _i32(T, A_CPOOL), _i64(T, A_HTAB), _i64(T, A_CNT)
    upd = _p32(T)[p, Q_UPD]
    h = _hash_ints(p * 64 + r, key, n)
    slot = h & (htab.shape[0] - 1)
    x = _lookup(T, p, r, key, n, h)
    if x >= 0:
        if n32[x, F_UPD] != upd:
            _reset(n32, n64, x, upd)
            if n32[x, F_HEP] != _hep(T):
                # Pair tables were built since: the node's heuristic can only rise.
                hv, dead = _node_h(T, p, r, key)
                if hv > n32[x, F_H]:
                    n32[x, F_H] = hv
                if dead:
                    n32[x, F_FLAGS] |= DEAD
                    n32[x, F_COL] = _merge(T, np.int64(n32[x, F_COL]), dead)
                n32[x, F_HEP] = _hep(T)
        return x
    x = cnt[K_NODES]
    off = cnt[K_CPOOL]
    if x >= n32.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        cnt[K_OVERFLOW] = POOL_NODES
        return np.int64(-1)
    if off + n > cpool.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        cnt[K_OVERFLOW] = POOL_KEYS
        return np.int64(-1)
    cnt[K_NODES] = x + 1
    cnt[K_CPOOL] = off + n
    for t in range(n):
        cpool[off + t] = key[t]
    hv, dead = _node_h(T, p, r, key)
    n32[x, F_PLANNER] = p
    n32[x, F_R] = r
    n32[x, F_H] = hv
    n32[x, F_COL] = dead
    n32[x, F_FLAGS] = DEAD if dead else 0
    n32[x, F_HEP] = _hep(T)
    n64[x, L_OFF] = off
    n64[x, L_FWD] = -1
    n64[x, L_HNEXT] = htab[slot]
    n64[x, L_HASH] = h
    htab[slot] = x
    _reset(n32, n64, x, upd)
    return x


# ------------------------------------------------------------------ dominated parked states
# In CLASSIC, an agent parked on its goal after p waits (vertex goal + HW * p; its goal cell is
# p = 0) differs from the same agent parked after p' > p waits only in what leaving costs: 1 + p
# against 1 + p'. So two nodes of a planner with the same cells (vertices and movers' origins, the
# wait counts dropped: their *canonical key*) where every agent's count in node y is at most its
# count in node c stand in a simulation: every move sequence from c is one from y (same cells, so
# the same conflicts, policies and collisions; a count past pmax only removes options from c), at
# no greater cost, and it ends where c's ends or in a node that dominates it the same way. Hence
# the cost to go of y is at most c's, and if y was reached in this search at g(y) <= g(c), every
# path through c is matched by one through y costing no more: c need not be searched. Its parent
# is linked to y instead (back-propagation edge, y's collision set), exactly as for a duplicate of
# y reached at a cost no lower than g(y), so collisions met below y reach c's parent as they
# would have through c, and A*'s bounds (optimal at ε = 1, within ε above) are those of the
# search over the quotient graph. Without it, every extra wait of a parked agent makes a new node
# and the search below it is repeated once per count.
@numba.njit(cache=True, inline="always")
def _wait_count(v, hw):
    return v // hw if v >= hw else 0


@numba.njit(cache=True)
def _canon_hash(T, p, r, key, n):
    """The hash of the canonical key (wait counts dropped) of planner ``p``'s node with OD index
    ``r`` and key ``key[:n]``, or -1 if no agent of it stands on its goal (no other node has
    that canonical key)."""
    hw = _hw(T)
    ag = _agents(T, p)
    goal = _i32(T, A_GOAL)
    k = ag.shape[0]
    on_goal = False
    for t in range(n):
        if key[t] >= hw or (t < k and key[t] == goal[ag[t]]):
            on_goal = True
            break
    if not on_goal:
        return np.int64(-1)
    h = _HASH_SEED ^ np.uint64(p * 64 + r + 0x5A5A)
    for t in range(n):
        c = key[t] % hw if key[t] >= hw else key[t]
        h = (h ^ np.uint64(c + 1)) * _HASH_MUL
    return np.int64(_mix(h) >> np.uint64(1))


@numba.njit(cache=True)
def _dominates(T, y, p, r, key, n, cost):
    """Whether node ``y``, reached in planner ``p``'s current search, dominates the node of key
    ``key[:n]`` reached at ``cost`` (same canonical key, no higher counts, g(y) <= cost)."""
    n32, n64, cpool = _n32(T), _n64(T), _i32(T, A_CPOOL)
    if n32[y, F_PLANNER] != p or n32[y, F_R] != r or n32[y, F_UPD] != _p32(T)[p, Q_UPD]:
        return False
    if n32[y, F_G] > cost:
        return False
    hw = _hw(T)
    k = n - r
    off = n64[y, L_OFF]
    for t in range(n):
        a = cpool[off + t]
        b = key[t]
        if (a % hw if a >= hw else a) != (b % hw if b >= hw else b):
            return False
        if t < k and _wait_count(a, hw) > _wait_count(b, hw):
            return False
    return True


@numba.njit(cache=True)
def _canon_put(T, h, x, slot=A_CANON, count=K_CANON):
    """Make node ``x`` the representative of canonical hash ``h`` in map ``slot`` (A_CANON or
    A_SOLVED, its entries counted at ``count``; the map is cleared when half full: it only saves
    work)."""
    tab = _map(T, slot)
    cnt = _i64(T, A_CNT)
    mask = tab.shape[0] - 1
    i = np.int64(_mix(h) & np.uint64(mask))
    while True:
        k = tab[i, 0]
        if k == h:
            tab[i, 1] = x
            return
        if k < 0:
            if 2 * (cnt[count] + 1) > tab.shape[0]:
                tab[:] = -1
                cnt[count] = 0
                i = np.int64(_mix(h) & np.uint64(mask))
                continue
            cnt[count] += 1
            tab[i, 0] = h
            tab[i, 1] = x
            return
        i = (i + 1) & mask


@numba.njit(cache=True)
def _child(T, p, r, key, n, cost):
    """The node to relax for planner ``p``'s child of OD index ``r`` and key ``key[:n]`` reached
    at ``cost``: the child itself (made on first sight, see :func:`_get_node`), or, in CLASSIC,
    a node of the current search that dominates it (see above); -1 on overflow. The node with the
    lowest g per canonical key is kept as the one to compare with."""
    pi = _i64(T, A_PI)
    if pi[4] != CLASSIC or (pi.shape[0] > 8 and pi[8] & 1 == 0):
        return _get_node(T, p, r, key, n)
    h = _canon_hash(T, p, r, key, n)
    if h < 0:
        return _get_node(T, p, r, key, n)
    n32 = _n32(T)
    rep = _map_get(_map(T, A_CANON), h)
    live = rep >= 0 and _dominates(T, rep, p, r, key, n, INF - 1)
    if live and _dominates(T, rep, p, r, key, n, cost):
        # A solved path through the child itself is still worth taking.
        x = _find_node(T, p, r, key, n)
        if x < 0 or _n64(T)[x, L_FWD] < 0:
            _i64(T, A_CNT)[K_DOMINATED] += 1
            return rep
    x = _get_node(T, p, r, key, n)
    if x < 0:
        return x
    g = n32[x, F_G]
    if cost < g and not (n32[x, F_FLAGS] & CLOSED and _f64(T, A_PF)[0] != 1.0):
        g = cost
    if g < INF and (not live or g < n32[rep, F_G]):
        _canon_put(T, h, x)
    return x


@numba.njit(cache=True)
def _find_node(T, p, r, key, n):
    """The node of planner ``p`` with OD index ``r`` and key ``key[:n]``, -1 if there is none
    (nothing made or reset)."""
    return _lookup(T, p, r, key, n, _hash_ints(p * 64 + r, key, n))


@numba.njit(cache=True, inline="always")
def _heap_less(hkey, hval, i, j):
    if hkey[i] != hkey[j]:
        return hkey[i] < hkey[j]
    if hval[i, 0] != hval[j, 0]:
        return hval[i, 0] < hval[j, 0]
    return hval[i, 1] < hval[j, 1]


@numba.njit(cache=True, inline="always")
def _heap_swap(hkey, hval, i, j):
    tk = hkey[i]
    hkey[i] = hkey[j]
    hkey[j] = tk
    for c in range(3):
        tv = hval[i, c]
        hval[i, c] = hval[j, c]
        hval[j, c] = tv


@numba.njit(cache=True)
def _push(T, d, x):
    """Open node ``x`` in frame ``d``'s heap: key ``g + ε·h`` (``g + h`` on a solved path, see
    below), ties to the smaller ``h``, then to the newer node."""
    n32, cnt, fr = _n32(T), _i64(T, A_CNT), _fr(T)
    hkey, hval = _f64(T, A_HKEY), _hval(T)
    base = fr[d, R_HBASE]
    size = fr[d, R_HSIZE]
    i = base + size
    if i >= hkey.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        cnt[K_OVERFLOW] = POOL_NODES
        return
    g = n32[x, F_G]
    h = n32[x, F_H]
    seq = cnt[K_SEQ]
    cnt[K_SEQ] = seq + 1
    if _n64(T)[x, L_FWD] >= 0 and _i64(T, A_PI)[4] != VANISH:
        # On a solved path h is that path's cost to go: the key is the cost of a whole solution,
        # so a search from near a solved start takes the cached path instead of first expanding
        # the inflated heuristic's depression. In VANISH (the recorder's lifelong calls) the
        # eager cached paths made one call of 1,000 demonstration episodes time out (2.7 million
        # expansions, against 0.15 at most before): there the key stays inflated.
        hkey[i] = g + h
    else:
        hkey[i] = g + _f64(T, A_PF)[0] * h
    hval[i, 0] = h
    hval[i, 1] = -seq
    hval[i, 2] = x
    fr[d, R_HSIZE] = size + 1
    while i > base:
        parent = base + (i - base - 1) // 2
        if not _heap_less(hkey, hval, i, parent):
            break
        _heap_swap(hkey, hval, i, parent)
        i = parent


@numba.njit(cache=True)
def _pop(T, d):
    """The best node of frame ``d``'s heap, removed (-1 if the heap is empty)."""
    fr = _fr(T)
    hkey, hval = _f64(T, A_HKEY), _hval(T)
    base = fr[d, R_HBASE]
    size = fr[d, R_HSIZE]
    if size == 0:
        return np.int64(-1)
    x = hval[base, 2]
    size -= 1
    fr[d, R_HSIZE] = size
    if size == 0:
        return x
    last = base + size
    hkey[base] = hkey[last]
    for c in range(3):
        hval[base, c] = hval[last, c]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and _heap_less(hkey, hval, base + child + 1, base + child):
            child += 1
        if not _heap_less(hkey, hval, base + child, base + i):
            break
        _heap_swap(hkey, hval, base + i, base + child)
        i = child
    return x


@numba.njit(cache=True, inline="always")
def _add_bp(n64, edge, cnt, child, parent, again):
    """Record ``parent`` as a way into ``child``, for back-propagation. Only a parent expanded
    ``again`` in this search can have recorded it already (the lists are cleared per search)."""
    if again:
        e = n64[child, L_BP]
        while e >= 0:
            if edge[e, 0] == parent:
                return
            e = edge[e, 1]
    e = cnt[K_EDGES]
    if e >= edge.shape[0]:
        cnt[K_STATUS] = OVERFLOW
        cnt[K_OVERFLOW] = POOL_EDGES
        return
    cnt[K_EDGES] = e + 1
    edge[e, 0] = parent
    edge[e, 1] = n64[child, L_BP]
    n64[child, L_BP] = e


@numba.njit(cache=True)
def _back_prop(T, d, x, col):
    """Add ``col`` to node ``x``'s collision set and, where that changes a set, to the sets of
    all its predecessors (transitively), reopening every node whose set grew."""
    n32 = _n32(T)
    if col == 0 or _merge(T, np.int64(n32[x, F_COL]), col) == n32[x, F_COL]:
        return
    n64, edge, cnt, stack = _n64(T), _edge(T), _i64(T, A_CNT), _bps(T)
    stack[0, 0] = x
    stack[0, 1] = col
    top = 1
    while top > 0:
        top -= 1
        y = stack[top, 0]
        c = stack[top, 1]
        cnt[K_BACKPROP] += 1
        old = np.int64(n32[y, F_COL])
        new = _merge(T, old, c)
        if new == old:
            continue
        n32[y, F_COL] = new
        if not n32[y, F_FLAGS] & OPEN:
            n32[y, F_FLAGS] |= OPEN
            _push(T, d, y)
        e = n64[y, L_BP]
        while e >= 0:
            if top >= stack.shape[0]:
                cnt[K_STATUS] = OVERFLOW
                cnt[K_OVERFLOW] = POOL_EDGES
                return
            stack[top, 0] = edge[e, 0]
            stack[top, 1] = new
            top += 1
            e = edge[e, 1]


@numba.njit(cache=True, inline="always")
def _relax(T, d, x, child, cost, inherit, again):
    """Offer ``child`` the path through ``x`` at ``cost``; returns the child's collision set."""
    n32, n64 = _n32(T), _n64(T)
    _add_bp(n64, _edge(T), _i64(T, A_CNT), child, x, again)
    ccol = np.int64(n32[child, F_COL])
    if cost >= n32[child, F_G]:
        return ccol
    # Closed nodes are not reopened for a cheaper path under an inflated heuristic (the ε bound
    # holds without), but are at ε = 1, where heuristics raised by earlier searches
    # (see _raise_heuristics) may be inconsistent.
    if n32[child, F_FLAGS] & CLOSED and _f64(T, A_PF)[0] != 1.0:
        return ccol
    n32[child, F_G] = cost
    n64[child, L_BACK] = x
    if inherit:
        n32[child, F_COL] = _merge(T, ccol, np.int64(n32[x, F_COL]))
    n32[child, F_FLAGS] |= OPEN
    _push(T, d, child)
    return ccol


# ------------------------------------------------------------------ expansions
@numba.njit(cache=True, inline="always")
def _branching(T, p, x, out):
    """Fill ``out[:k]`` (1/0) with the agents of planner ``p`` that branch at node ``x`` (every
    agent at the base of the recursion, the agents of the collision set in plain M*)."""
    k = _p32(T)[p, Q_K]
    if _i64(T, A_PI)[0]:
        out[:k] = 1
        return out
    out[:k] = 0
    # Plain M* has a single planner over agents 0..M-1, so local index = global id.
    col = _n32(T)[x, F_COL]
    g64, gpool, s64, spool = _g64(T), _i32(T, A_GPOOL), _s64(T), _i32(T, A_SPOOL)
    for gi in range(g64[col, 1]):
        s = gpool[g64[col, 0] + gi]
        for t in range(s64[s, 1]):
            out[spool[s64[s, 0] + t]] = 1
    return out


@numba.njit(cache=True)
def _expand_od(T, d, p, x, again):
    """Operator decomposition: the next agent of the joint step takes each of its moves (or its
    policy step if it does not branch); the agents after it that do not branch follow their
    policies in the same node. Returns the collision set met."""
    nbr, dist, goal = _nbr(T), _dist(T), _i32(T, A_GOAL)
    n32, n64, cpool = _n32(T), _n64(T), _i32(T, A_CPOOL)
    pi = _i64(T, A_PI)
    model = pi[4]
    pmax = pi[5]
    m = pi[3]
    hw = nbr.shape[0]
    ag = _agents(T, p)
    k = ag.shape[0]
    r = n32[x, F_R]
    off = n64[x, L_OFF]
    scr = _i32(T, A_SCR)
    key = scr[: 2 * k]
    branch = _branching(T, p, x, scr[2 * m : 3 * m])
    opts = scr[3 * m : 3 * m + 8]
    for t in range(k + r):
        key[t] = cpool[off + t]
    g0 = n32[x, F_G]
    col_acc = np.int64(0)
    u = key[r]
    gr = goal[ag[r]]
    if branch[r]:
        nopt = _options(nbr, goal, ag[r], u, opts, model, pmax)
    else:
        opts[0] = _policy(nbr, dist, goal, ag[r], u, model, pmax)
        nopt = 1
    for oi in range(nopt):
        v = opts[oi]
        hit = False
        for a in range(r):
            if _collide(key[k + a], key[a], goal[ag[a]], u, v, gr, hw):
                col_acc = _merge(T, col_acc, _pair(T, ag[a], ag[r]))
                hit = True
        if hit:
            continue
        key[r] = v
        key[k + r] = u
        cost = g0 + _cost(u, v, gr, hw, model)
        j = r + 1
        ok = True
        while j < k and not branch[j]:
            uu = key[j]
            gj = goal[ag[j]]
            vv = _policy(nbr, dist, goal, ag[j], uu, model, pmax)
            for a in range(j):
                if _collide(key[k + a], key[a], goal[ag[a]], uu, vv, gj, hw):
                    col_acc = _merge(T, col_acc, _pair(T, ag[a], ag[j]))
                    ok = False
            if not ok:
                break
            key[j] = vv
            key[k + j] = uu
            cost += _cost(uu, vv, gj, hw, model)
            j += 1
        if ok:
            rj = 0 if j == k else j
            child = _child(T, p, rj, key, k + rj, cost)
            if child < 0:
                return col_acc
            col_acc = _merge(T, col_acc, _relax(T, d, x, child, cost, j < k, again))
        # Restore the not-yet-moved part of the key for the next option.
        for t in range(r, min(j + 1, k)):
            key[t] = cpool[off + t]
    return col_acc


@numba.njit(cache=True)
def _expand_joint(T, d, p, x, again):
    """Plain joint expansion (no operator decomposition): every combination of the branching
    agents' moves, the others on their policies, enumerated depth first with incremental
    conflict checks. Returns the collision set met."""
    nbr, dist, goal = _nbr(T), _dist(T), _i32(T, A_GOAL)
    n32, n64, cpool = _n32(T), _n64(T), _i32(T, A_CPOOL)
    pi = _i64(T, A_PI)
    model = pi[4]
    pmax = pi[5]
    hw = nbr.shape[0]
    ag = _agents(T, p)
    k = ag.shape[0]
    off = n64[x, L_OFF]
    branch = _branching(T, p, x, _i32(T, A_SCR)[2 * pi[3] :])
    cur = cpool[off : off + k]
    opts = np.empty((k, 6), dtype=np.int32)
    nopt = np.empty(k, dtype=np.int64)
    for j in range(k):
        if branch[j]:
            nopt[j] = _options(nbr, goal, ag[j], cur[j], opts[j], model, pmax)
        else:
            opts[j, 0] = _policy(nbr, dist, goal, ag[j], cur[j], model, pmax)
            nopt[j] = 1
    key = np.empty(k, dtype=np.int32)
    choice = np.full(k, -1, dtype=np.int64)
    g0 = n32[x, F_G]
    col_acc = np.int64(0)
    j = 0
    while j >= 0:
        choice[j] += 1
        if choice[j] >= nopt[j]:
            choice[j] = -1
            j -= 1
            continue
        v = opts[j, choice[j]]
        hit = False
        for a in range(j):
            if _collide(cur[a], key[a], goal[ag[a]], cur[j], v, goal[ag[j]], hw):
                col_acc = _merge(T, col_acc, _pair(T, ag[a], ag[j]))
                hit = True
        if hit:
            continue
        key[j] = v
        if j < k - 1:
            j += 1
            continue
        cost = g0
        for t in range(k):
            cost += _cost(cur[t], key[t], goal[ag[t]], hw, model)
        child = _child(T, p, 0, key, k, cost)
        if child < 0:
            return col_acc
        col_acc = _merge(T, col_acc, _relax(T, d, x, child, cost, False, again))
    return col_acc


@numba.njit(cache=True)
def _joint_conflicts(T, ag, cur, new):
    """The collision set of the joint move ``cur -> new`` (vertex and swap conflicts)."""
    occ, cnt, goal = _occ(T), _i64(T, A_CNT), _i32(T, A_GOAL)
    hw = _hw(T)
    k = ag.shape[0]
    stamp = cnt[K_STAMP] + 1
    cnt[K_STAMP] = stamp
    col = np.int64(0)
    for j in range(k):
        c = _cell(new[j], hw, goal[ag[j]])
        if c >= 0:
            if occ[c, 0] == stamp:
                col = _merge(T, col, _pair(T, ag[occ[c, 1]], ag[j]))
            else:
                occ[c, 0] = stamp
                occ[c, 1] = j
        b = _cell(cur[j], hw, goal[ag[j]])
        if b >= 0:
            occ[b, 2] = stamp
            occ[b, 3] = j
    for j in range(k):
        c = _cell(new[j], hw, goal[ag[j]])
        b = _cell(cur[j], hw, goal[ag[j]])
        if c >= 0 and b >= 0 and c != b and occ[c, 2] == stamp:
            o = occ[c, 3]
            if _cell(new[o], hw, goal[ag[o]]) == b and o > j:
                col = _merge(T, col, _pair(T, ag[o], ag[j]))
    return col


@numba.njit(cache=True)
def _expand_rm(T, d, p, x, again):
    """rM*'s expansion of a standard node whose collision set does not cover the planner: one
    successor. Agents outside the set follow their policies; each group of the set follows its
    sub-planner's optimal joint path.

    Returns ``(status, col, sub_planner, sub_node)``: :data:`NEED` with the sub-planner and node
    to search first when a group's path is not known yet (the expansion is then redone), else
    :data:`OK` and the collision set met.
    """
    nbr, dist, goal = _nbr(T), _dist(T), _i32(T, A_GOAL)
    n32, n64, cpool, cnt, p32 = _n32(T), _n64(T), _i32(T, A_CPOOL), _i64(T, A_CNT), _p32(T)
    pi = _i64(T, A_PI)
    model = pi[4]
    pmax = pi[5]
    m = pi[3]
    hw = nbr.shape[0]
    ag = _agents(T, p)
    k = ag.shape[0]
    col = np.int64(n32[x, F_COL])
    eff = col
    if pi[2]:
        e2 = _effective(T, col, np.int64(n32[x, F_PREV]))
        if e2 != p32[p, Q_FULL]:
            eff = e2
    off = n64[x, L_OFF]
    cur = cpool[off : off + k]
    scr = _i32(T, A_SCR)
    new = scr[3 * m + 8 : 4 * m + 8]
    loc = scr[4 * m + 8 : 5 * m + 8]
    sub_key = scr[5 * m + 8 : 6 * m + 8]
    for j in range(k):
        new[j] = _policy(nbr, dist, goal, ag[j], cur[j], model, pmax)
    g64, gpool, s64, spool = _g64(T), _i32(T, A_GPOOL), _s64(T), _i32(T, A_SPOOL)
    goff = g64[eff, 0]
    for gi in range(g64[eff, 1]):
        s = gpool[goff + gi]
        soff = s64[s, 0]
        kg = s64[s, 1]
        # Both agent lists are sorted: map the group's agents to local indices.
        j = 0
        for t in range(kg):
            a = spool[soff + t]
            while ag[j] != a:
                j += 1
            loc[t] = j
            sub_key[t] = cur[j]
        sp = _planner_of(T, s)
        if sp < 0 or cnt[K_STATUS] != OK:
            return OVERFLOW, np.int64(0), np.int64(-1), np.int64(-1)
        sn = _get_node(T, sp, 0, sub_key, kg)
        if sn < 0:
            return OVERFLOW, np.int64(0), np.int64(-1), np.int64(-1)
        if n64[sn, L_FWD] < 0:
            if n32[sn, F_FLAGS] & DEAD:
                return OK, np.int64(0), np.int64(-1), np.int64(-1)  # no successor
            if model != CLASSIC or pi.shape[0] <= 8 or pi[8] & 2 == 0 or not _reuse(T, sp, sn):
                return NEED, np.int64(0), sp, sn
            if cnt[K_STATUS] != OK:
                return OVERFLOW, np.int64(0), np.int64(-1), np.int64(-1)
        y = n64[sn, L_FWD]
        while n32[y, F_R] != 0:
            y = n64[y, L_FWD]
        if y != sn:  # at a goal node the group rests (its policy steps, already in new)
            yoff = n64[y, L_OFF]
            for t in range(kg):
                new[loc[t]] = cpool[yoff + t]
    col_acc = _joint_conflicts(T, ag, cur, new)
    if col_acc == 0:
        cost = n32[x, F_G]
        for j in range(k):
            cost += _cost(cur[j], new[j], goal[ag[j]], hw, model)
        child = _child(T, p, 0, new, k, cost)
        if child < 0:
            return OVERFLOW, np.int64(0), np.int64(-1), np.int64(-1)
        before = n32[child, F_G]
        col_acc = _relax(T, d, x, child, cost, False, again)
        if n32[child, F_G] < before:
            n32[child, F_PREV] = eff
    return OK, col_acc, np.int64(-1), np.int64(-1)


@numba.njit(cache=True)
def _left_extra(stint, left, diff):
    """The extra cost paid so far by the replay's agents that have left their goals."""
    e = np.int64(0)
    for t in range(stint.shape[0]):
        if stint[t] and left[t]:
            e += diff[t]
    return e


@numba.njit(cache=True)
def _replay_key(T, p, x, skey, stint, left, diff, i, key):
    """Fill ``key`` with the vertices of step ``i`` of the replay (see :func:`_reuse`) along the
    solved node ``x``: ``x``'s vertices, but an agent of ``stint`` that has not left its goal
    yet has its own count, ``i`` waits more than in ``skey``. Marks in ``left`` the agents
    that leave at this step; -1 if one of them can no longer leave (past ``pmax``)."""
    n64, cpool = _n64(T), _i32(T, A_CPOOL)
    hw = _hw(T)
    pmax = _i64(T, A_PI)[5]
    goal = _i32(T, A_GOAL)
    ag = _agents(T, p)
    xo = n64[x, L_OFF]
    for t in range(key.shape[0]):
        v = cpool[xo + t]
        g = goal[ag[t]]
        if stint[t] and not left[t]:
            c = _wait_count(skey[t], hw) + i
            if c > pmax:
                return -1  # it stays for good before the path's end: no replay
            if _at_goal(v, g, hw, CLASSIC):
                v = g + hw * c
            else:
                left[t] = True
        key[t] = v
    return 0


@numba.njit(cache=True)
def _reuse(T, p, sn):
    """Answer a query of planner ``p`` from its standard node ``sn`` with a solved path of
    another start of the same cells (CLASSIC; see the dominance note above ``_wait_count``):
    True if ``sn`` now leads along forward pointers to a goal node, False if a search is needed.

    Let ``y`` be a node on a solved path whose canonical key is ``sn``'s. An agent whose wait
    count differs between them stands on its goal in both; replayed from ``sn``, every step of
    ``y``'s path keeps its cells, so it stays conflict-free, and costs the same except that each
    such agent pays its own count when it first leaves its goal (``p_sn - p_y`` more, or less),
    provided its count is still at most ``pmax`` then. The replayed path is taken only if its
    cost ``C`` is at most ``ε · h(sn)``, with ``h`` admissible: then ``C <= ε · C*(sn)``, the
    bound a search from ``sn`` would give. Its nodes are made, with forward pointers and their
    exact costs to go, as a search's solution would leave them.
    """
    n32, n64, cpool, cnt = _n32(T), _n64(T), _i32(T, A_CPOOL), _i64(T, A_CNT)
    k = _p32(T)[p, Q_K]
    off = n64[sn, L_OFF]
    skey = cpool[off : off + k]
    h = _canon_hash(T, p, 0, skey, k)
    if h < 0:
        return False
    y = _map_get(_map(T, A_SOLVED), h)
    if y < 0 or y == sn or n32[y, F_PLANNER] != p or n32[y, F_R] != 0 or n64[y, L_FWD] < 0:
        return False
    hw = _hw(T)
    yoff = n64[y, L_OFF]
    # Agents whose count differs: their count in sn, and the difference they pay on leaving.
    diff = np.zeros(k, dtype=np.int64)
    stint = np.zeros(k, dtype=np.bool_)
    for t in range(k):
        a = cpool[yoff + t]
        b = skey[t]
        if (a % hw if a >= hw else a) != (b % hw if b >= hw else b):
            return False  # a hash collision
        if a != b:
            stint[t] = True
            diff[t] = _wait_count(b, hw) - _wait_count(a, hw)
    key = np.empty(k, dtype=np.int32)
    left = np.zeros(k, dtype=np.bool_)
    # First pass: validity and cost of the replay, up to its end or to the first replayed node
    # already on a solved path (whose own forward pointers are then kept).
    total = np.int64(n32[y, F_H])
    x = y
    i = 0
    stop = -1
    while n64[x, L_FWD] != x:
        x = n64[x, L_FWD]
        if n32[x, F_R] != 0:
            continue
        i += 1
        if _replay_key(T, p, x, skey, stint, left, diff, i, key) == -1:
            return False
        found = _find_node(T, p, 0, key, k)
        if found == sn or (found >= 0 and n32[found, F_FLAGS] & DEAD):
            return False
        if found >= 0 and n64[found, L_FWD] >= 0:
            stop = i
            # The cost of the replayed prefix, then the found node's own cost to go.
            total = n32[y, F_H] - n32[x, F_H] + _left_extra(stint, left, diff) + n32[found, F_H]
            break
    if stop < 0:
        total = np.int64(n32[y, F_H]) + _left_extra(stint, left, diff)
    if total > _f64(T, A_PF)[0] * n32[sn, F_H]:
        return False
    # Second pass: make the replayed nodes, each with its cost to go.
    left[:] = False
    cur = np.int64(sn)
    n32[sn, F_H] = total
    x = y
    i = 0
    while n64[x, L_FWD] != x:
        x = n64[x, L_FWD]
        if n32[x, F_R] != 0:
            continue
        i += 1
        _replay_key(T, p, x, skey, stint, left, diff, i, key)
        nx = _get_node(T, p, 0, key, k)
        if nx < 0:
            return False
        n64[cur, L_FWD] = nx
        cur = nx
        if i == stop:
            break
        n32[nx, F_H] = total - (n32[y, F_H] - n32[x, F_H] + _left_extra(stint, left, diff))
    if stop < 0:
        n64[cur, L_FWD] = cur
    cnt[K_REUSED] += 1
    return True


@numba.njit(cache=True)
def _backtrack(T, x):
    """Set forward pointers from the search's start to ``x`` (which leads to the goal) and raise
    each node's heuristic to its now-known cost to go."""
    n32, n64 = _n32(T), _n64(T)
    classic = _i64(T, A_PI)[4] == CLASSIC
    cpool = _i32(T, A_CPOOL)
    prev = np.int64(-1)
    cur = np.int64(x)
    while True:
        if prev >= 0:
            n64[cur, L_FWD] = prev
            n32[cur, F_H] = n32[prev, F_H] + n32[prev, F_G] - n32[cur, F_G]
        if classic and n32[cur, F_R] == 0:
            # Other starts of the same cells may follow this path (see _reuse).
            p = n32[cur, F_PLANNER]
            off = n64[cur, L_OFF]
            h = _canon_hash(T, p, 0, cpool[off : off + _p32(T)[p, Q_K]], _p32(T)[p, Q_K])
            if h >= 0:
                _canon_put(T, h, cur, A_SOLVED, K_SOLVED)
        back = n64[cur, L_BACK]
        if back == cur:
            return
        prev = cur
        cur = back


# ------------------------------------------------------------------ search
@numba.njit(cache=True)
def _start(T, d, p, init):
    """Open search frame ``d``: planner ``p`` from node ``init``, its heap above frame d-1's."""
    fr, p32, n32, n64, cnt = _fr(T), _p32(T), _n32(T), _n64(T), _i64(T, A_CNT)
    cnt[K_SEARCHES] += 1
    p32[p, Q_SEARCHES] += 1
    _maybe_build_pairs(T, p)
    p32[p, Q_UPD] += 1
    fr[d, R_PLANNER] = p
    fr[d, R_INIT] = init
    fr[d, R_HBASE] = 0 if d == 0 else fr[d - 1, R_HBASE] + fr[d - 1, R_HSIZE]
    fr[d, R_HSIZE] = 0
    fr[d, R_PENDING] = -1
    fr[d, R_EDGES] = cnt[K_EDGES]
    fr[d, R_EXP] = cnt[K_EXP]
    _reset(n32, n64, init, p32[p, Q_UPD])
    n32[init, F_G] = 0
    n64[init, L_BACK] = init
    n32[init, F_FLAGS] |= OPEN
    _push(T, d, init)
    if _i64(T, A_PI)[4] == CLASSIC:
        off = n64[init, L_OFF]
        key = _i32(T, A_CPOOL)[off : off + p32[p, Q_K]]
        h = _canon_hash(T, p, 0, key, key.shape[0])
        if h >= 0:
            _canon_put(T, h, init)


@numba.njit(cache=True, inline="always")
def _crowded(T, d, room):
    """Whether the node pools might run out in the next expansion (of at most ``room`` children
    of at most ``room`` key entries each)."""
    cnt, fr = _i64(T, A_CNT), _fr(T)
    heap = fr[d, R_HBASE] + fr[d, R_HSIZE]
    return (
        cnt[K_NODES] + room > T[2 * A_N32 + 1]
        or cnt[K_CPOOL] + room * room > T[2 * A_CPOOL + 1]
        or cnt[K_EDGES] + room > T[2 * A_EDGE + 1]
        or heap + cnt[K_NODES] + room > T[2 * A_HKEY + 1]
        or cnt[K_EXP] + 1 > T[2 * A_EXP + 1]
    )


@numba.njit(cache=True)
def _run(T, d):
    """Run frame ``d`` until it finds a solution (:data:`OK`), exhausts its graph
    (:data:`NO_SOLUTION`), needs a sub-search (:data:`NEED`, with the sub-planner and node), or
    stops (:data:`TIMEOUT`, :data:`GROW`, :data:`OVERFLOW`). Returns ``(status, sub_planner,
    sub_node)``."""
    fr, p32, n32, n64, cnt = _fr(T), _p32(T), _n32(T), _n64(T), _i64(T, A_CNT)
    cpool, goal = _i32(T, A_CPOOL), _i32(T, A_GOAL)
    pi = _i64(T, A_PI)
    recursive = pi[0]
    use_od = pi[1]
    model = pi[4]
    deadline = _f64(T, A_PF)[1]
    hw = _hw(T)
    p = fr[d, R_PLANNER]
    ag = _agents(T, p)
    k = ag.shape[0]
    full = p32[p, Q_FULL]
    no = np.int64(-1)
    # The most one OD or rM* expansion can add (back-propagation pushes at most one heap entry
    # per node).
    room = 8 + 2 * pi[3]
    if _crowded(T, d, room):
        return GROW, no, no
    x = fr[d, R_PENDING]
    if x >= 0:
        # Redo the expansion that waited for a sub-search.
        status, col_acc, sp, sn = _expand_rm(T, d, p, x, fr[d, R_AGAIN] != 0)
        if status != OK:
            return status, sp, sn
        fr[d, R_PENDING] = -1
        _back_prop(T, d, x, col_acc)
        if cnt[K_STATUS] != OK:
            return cnt[K_STATUS], no, no
    while True:
        cnt[K_POPS] += 1
        if (cnt[K_POPS] & 255) == 0:
            if _clock() > deadline:
                return TIMEOUT, no, no
            _maybe_build_pairs(T, p)
        if _crowded(T, d, room):
            return GROW, no, no
        x = _pop(T, d)
        if x < 0:
            return NO_SOLUTION, no, no
        fl = n32[x, F_FLAGS]
        if not fl & OPEN:
            continue
        if fl & DEAD:
            # An earlier sub-search proved that no solution goes on from here.
            n32[x, F_FLAGS] = (fl & ~OPEN) | CLOSED
            continue
        again = (fl & CLOSED) != 0
        n32[x, F_FLAGS] = (fl & ~OPEN) | CLOSED
        if n64[x, L_FWD] < 0 and n32[x, F_R] == 0:
            off = n64[x, L_OFF]
            done = True
            for j in range(k):
                if not _at_goal(cpool[off + j], goal[ag[j]], hw, model):
                    done = False
                    break
            if done:
                n64[x, L_FWD] = x
        if n64[x, L_FWD] >= 0:
            _backtrack(T, x)
            return OK, no, no
        cnt[K_EXPANDED] += 1
        p32[p, Q_EXPANDED] += 1
        _i64(T, A_EXP)[cnt[K_EXP]] = x
        cnt[K_EXP] += 1
        col = np.int64(n32[x, F_COL])
        if not recursive or n32[x, F_R] > 0 or col == full:
            if use_od:
                col_acc = _expand_od(T, d, p, x, again)
            else:
                col_acc = _expand_joint(T, d, p, x, again)
        else:
            status, col_acc, sp, sn = _expand_rm(T, d, p, x, again)
            if status == NEED:
                fr[d, R_PENDING] = x
                fr[d, R_AGAIN] = again
                return NEED, sp, sn
            if status != OK:
                return status, no, no
        _back_prop(T, d, x, col_acc)
        if cnt[K_STATUS] != OK:
            return cnt[K_STATUS], no, no


@numba.njit(cache=True)
def search(T, starts):
    """Plan for all agents from ``starts`` (``(M,)`` int32 vertices).

    Returns ``(status, init)``: on :data:`OK` the joint path runs from node ``init`` along the
    forward pointers (see :func:`extract`); on :data:`GROW` call :func:`grow`, then
    :func:`resume`.
    """
    m = starts.shape[0]
    cnt = _i64(T, A_CNT)
    pf = _f64(T, A_PF)
    pf[1] = _clock() + pf[1]
    # Collision set 0 is the empty set.
    _intern_colset(T, np.empty(0, dtype=np.int32), 0)
    g = _intern_group(T, np.arange(m).astype(np.int32), m)
    p = _planner_of(T, g)
    if p < 0:
        return OVERFLOW, np.int64(-1)
    init = _get_node(T, p, 0, starts, m)
    if init < 0:
        return OVERFLOW, np.int64(-1)
    cnt[K_INIT] = init
    cnt[K_DEPTH] = 0
    _start(T, 0, p, init)
    return _frames(T), init


@numba.njit(cache=True)
def resume(T):
    """Carry on a search that stopped with :data:`GROW`; returns ``(status, init)``."""
    return _frames(T), _i64(T, A_CNT)[K_INIT]


@numba.njit(cache=True)
def _frames(T):
    """Run the stack of search frames from frame ``K_DEPTH`` until the top search ends."""
    cnt, n32 = _i64(T, A_CNT), _n32(T)
    d = cnt[K_DEPTH]
    while True:
        cnt[K_DEPTH] = d
        status, sp, sn = _run(T, d)
        if status == OK and cnt[K_STATUS] != OK:
            status = cnt[K_STATUS]
        if status == NEED:
            d += 1
            _start(T, d, sp, sn)
            continue
        if status != OK and status != NO_SOLUTION:
            return status
        if d == 0:
            return status
        fr = _fr(T)
        if status == NO_SOLUTION:
            # Every node this search expanded was reachable from its start: none has a solution.
            n32[fr[d, R_INIT], F_FLAGS] |= DEAD
            exp = _i64(T, A_EXP)
            cnt[K_FAILS] += 1
            cnt[K_FAIL_EXP] += cnt[K_EXP] - fr[d, R_EXP]
            for t in range(fr[d, R_EXP], cnt[K_EXP]):
                n32[exp[t], F_FLAGS] |= DEAD
        elif _f64(T, A_PF)[0] == 1.0:
            _raise_heuristics(T, d)
        # Back-propagation lists live for one search (they are cleared when a node is reset), and
        # searches nest: the finished one's edges (and its list of expanded nodes) are free again.
        cnt[K_EDGES] = fr[d, R_EDGES]
        cnt[K_EXP] = fr[d, R_EXP]
        d -= 1


@numba.njit(cache=True)
def _raise_heuristics(T, d):
    """Adaptive A* (Koenig & Likhachev 2005): after an optimal (ε = 1) search of frame ``d``
    found the cost ``C`` from its start, every node ``n`` it expanded has a cost to go of at
    least ``C - g(n)`` (a path via ``n`` cheaper than ``C`` would contradict optimality). A
    sub-planner answers many queries toward the same goal from different starts, and the raised
    heuristics keep the later searches from re-expanding what the earlier ones proved."""
    fr, n32, exp = _fr(T), _n32(T), _i64(T, A_EXP)
    c = n32[fr[d, R_INIT], F_H]  # the start's exact cost to go, set by _backtrack
    for t in range(fr[d, R_EXP], _i64(T, A_CNT)[K_EXP]):
        x = exp[t]
        bound = c - n32[x, F_G]
        if bound > n32[x, F_H]:
            n32[x, F_H] = bound


@numba.njit(cache=True)
def rehash(T):
    """Rebuild the node hash table (after :func:`grow` gave it a new size)."""
    n64, htab = _n64(T), _i64(T, A_HTAB)
    mask = htab.shape[0] - 1
    htab[:] = -1
    for x in range(_i64(T, A_CNT)[K_NODES]):
        slot = n64[x, L_HASH] & mask
        n64[x, L_HNEXT] = htab[slot]
        htab[slot] = x


def grow(arrays: list[np.ndarray], caps: np.ndarray) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """Larger node pools (``caps``, the other pools unchanged) holding the search of
    ``arrays``; returns the new ``(T, arrays)`` (resume with :func:`resume`)."""
    old = arrays
    state, new = allocate(
        old[A_NBR],
        old[A_DIST],
        old[A_GOAL],
        old[A_PF],
        old[A_PI],
        caps,
        old[A_FREE],
        (old[A_PTAB], old[A_PSLOT], old[A_TTAB], old[A_TKEY]),
    )
    cnt = old[A_CNT]
    fr = old[A_FR]
    d = int(cnt[K_DEPTH])
    heap = int(fr[d, R_HBASE] + fr[d, R_HSIZE])
    used = {
        A_N32: int(cnt[K_NODES]),
        A_N64: int(cnt[K_NODES]),
        A_CPOOL: int(cnt[K_CPOOL]),
        A_EDGE: int(cnt[K_EDGES]),
        A_HKEY: heap,
        A_HVAL: heap,
        A_EXP: int(cnt[K_EXP]),
    }
    for slot in range(NUM_SLOTS):
        if slot in (
            A_NBR,
            A_DIST,
            A_GOAL,
            A_PF,
            A_PI,
            A_HTAB,
            A_BPS,
            A_PTAB,
            A_PSLOT,
            A_TTAB,
            A_TKEY,
            A_CANON,
            A_SOLVED,
        ):
            continue
        if slot in used:
            new[slot][: used[slot]] = old[slot][: used[slot]]
        else:
            new[slot][...] = old[slot]
    # The map of dominating nodes only saves work: the larger one starts empty.
    new[A_CNT][K_CANON] = 0
    new[A_CNT][K_SOLVED] = 0
    rehash(state)
    return state, new


@numba.njit(cache=True)
def extract(T, init):
    """``(path, cost)``: the ``(L, M)`` int32 vertices of the solved joint path from ``init``
    along the forward pointers, and its cost."""
    n32, n64, cpool = _n32(T), _n64(T), _i32(T, A_CPOOL)
    m = _i64(T, A_PI)[3]
    count = 1
    x = init
    while n64[x, L_FWD] != x:
        x = n64[x, L_FWD]
        if n32[x, F_R] == 0:
            count += 1
    out = np.empty((count, m), dtype=np.int32)
    x = init
    row = 0
    while True:
        if n32[x, F_R] == 0:
            off = n64[x, L_OFF]
            for j in range(m):
                out[row, j] = cpool[off + j]
            row += 1
        if n64[x, L_FWD] == x:
            break
        x = n64[x, L_FWD]
    return out, np.int64(n32[init, F_H])
