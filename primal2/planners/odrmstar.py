"""ODrM*: recursive M* with operator decomposition, ``planner=odrmstar`` (the paper's Sec. V-A-2).

The paper's expert (ε = 2 for imitation demonstrations) and a centralized baseline (ε = 3 in
lifelong tests, ε = 10 one-shot, 60 s per call). Subdimensional expansion (Wagner & Choset 2015):

- every agent has an individually optimal policy: a step down its BFS distance field
  (``distance_fields(grid)``); agents outside the collision set of a search node follow it, and only
  the agents in the set branch over all their moves;
- a collision met below a node adds the colliding agents to the node's collision set and is
  back-propagated to every ancestor, reopening those whose set grew;
- recursion (rM*): collision sets merge only when they overlap; each disjoint set is handed to
  its own sub-planner, a recursive M* over those agents alone, whose optimal joint path the set
  then follows (sub-planner solutions are cached and reused from every node on them, and in the
  ``parked`` space from starts that differ from such a node only in wait counts); a planner
  branches itself only when its set covers all its agents;
- operator decomposition (OD, Standley 2010): within a joint step one agent moves at a time,
  through intermediate nodes, so a node has at most 5 children instead of 5^k;
- the open list is ordered by ``g + ε·h`` (``h``: the sum of the agents' distances), ties to the
  deeper node; ε = 1 is optimal for the sum of costs and ε > 1 stays within ε of the optimum;
- in classic mode at ε > 1 the race of the two state spaces (see :func:`solve`) has a third,
  greedier contestant, ``g + 3ε·h``, whose plan is taken only if it costs at most ε times an
  admissible bound of the optimum; small mazes add three-agent tables to the heuristic;
- vertex conflicts and swaps are forbidden; following into a cell vacated in the same step is
  allowed.

Costs (see :mod:`primal2.planners._mstar`): in ``classic`` mode the true sum of costs, 1 per move
or wait until an agent's last arrival. An agent on its goal may commit to it, and then stays for
good and waits for free; until it commits its waits there are charged, so an agent can still
step aside for another one and come back (the original od_mstar3 counted every wait on the goal
as free; ``costs="free_wait"`` of :func:`solve` reproduces that, for comparisons). In
``lifelong`` and ``oneshot`` modes an agent finishes on arrival and then leaves the world, which
is exactly what the executed part of a lifelong plan needs (the driver replans at the first
arrival) and is the paper's one-shot variant; several agents may then share a goal.

The search is compiled (numba, :mod:`primal2.planners._mstar`). ``planner.recursive=false`` gives
plain (OD)M*, ``planner.operator_decomposition=false`` the joint expansion (the ablations of
``benchmarks/bench_odrmstar.py``).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from primal2.env.config import Mode
from primal2.errors import ConfigError
from primal2.planners import _mstar
from primal2.planners.base import register_planner
from primal2.planners.config import ODrMStarConfig
from primal2.planners.driver import NoSolution, OneShotPlanner, Plan, SolverTimeout
from primal2.world.distance import distance_fields

if TYPE_CHECKING:
    from primal2.env.environment import Environment
    from primal2.world.grid import Grid

#: Nodes of the first attempt; a search that fills them grows its arrays 4x and carries on.
INITIAL_NODES = 1 << 14
#: The cost models of :func:`solve`: ``classic`` races ``parked`` and ``commit``, the two state
#: spaces of the true sum of costs (see :mod:`primal2.planners._mstar`).
COST_MODELS = {
    "classic": (_mstar.CLASSIC, _mstar.COMMIT),
    "parked": (_mstar.CLASSIC,),
    "commit": (_mstar.COMMIT,),
    "vanish": (_mstar.VANISH,),
    "free_wait": (_mstar.FREE_WAIT,),
}
#: Node budget of the first round of a race; each round gives every model 4x more.
RACE_NODES = 1 << 12
#: Pair tables: the most vertices per agent (free cells + 2) for which they are built (a table
#: holds V^2 joint vertices, its build takes about 25 V^2 edges), and the memory they may take.
PAIR_MAX_V = 720
PAIR_BYTES = 64 << 20
#: A planner builds the pair tables of its agents once it has expanded this many times V^2
#: nodes. A table costs about as much as V^2 / 20 expansions (24 ms at V = 577), but building
#: them earlier (0.1) made the benchmark grid slower: the search is sensitive to when they come.
PAIR_TRIGGER = 0.5
#: Triple tables: the most vertices per agent (free cells + 2) for which a three-agent planner
#: builds the cost to go of its agents over a region (its R0 * R1 * R2 joint vertices, at most
#: ``_mstar.TRIPLE_MAX_ENTRIES``; 0.34 s of CPU to build in full at V = 115), the memory they may
#: take, and the expansions of the planner after which it builds its table, as a fraction of
#: min(V, TRIPLE_TRIGGER_V)^3 (0.03 and 0.003 against 0.01 on the benchmark grid: 13/0.4/2 at
#: 0.5 s instead of 0.16 s, and four timeouts of 13 x 13 mazes, each building six tables).
TRIPLE_MAX_V = 720
TRIPLE_BYTES = 48 << 20
TRIPLE_TRIGGER = 0.01
TRIPLE_TRIGGER_V = 128
#: The region of a triple table: each agent's cells within this many steps of those it has held
#: in the planner's searches so far (-1: every cell). Outside it the table reads the pairs'
#: bound; inside it is exact where an optimal plan stays inside, a lower bound elsewhere (see
#: :func:`primal2.planners._mstar._build_triple`). Where the full table took 0.34 s (V = 115), the
#: region's takes a few tens of ms, with the same search at the same trigger.
TRIPLE_SLACK = 4
#: The race's third contestant (``costs="classic"``, ε > 1): a ``parked`` search ordered by
#: ``g + w·h`` with ``w`` this many times ε. It is greedier, and where the heuristic misses much
#: (agents that must make way in dense mazes) it often finds a plan with far fewer expansions.
#: Its plan is taken only if it costs at most ε times an admissible bound of the start's
#: optimum (see :func:`solve`), so it keeps the ε guarantee; otherwise it runs again, less
#: greedy (GREEDY_MIN_FACTOR).
GREEDY_FACTOR = 3.0
#: Its place in each round of the race (0: before the two ε searches).
GREEDY_POSITION = 1
#: A greedy plan over its bound restarts the contestant at once, in the same round, with its
#: factor halfway to 1, until the factor would fall below this; then the race goes on without it.
GREEDY_MIN_FACTOR = 1.25
_MODEL_NAMES = {_mstar.CLASSIC: "parked", _mstar.COMMIT: "commit"}


class _OutOfBudget(Exception):
    """A raced search filled its round's node budget."""


def _check_inflation(inflation: float) -> None:
    """Raise a :class:`ConfigError` for ε < 1 (the planner's config checks its own keys)."""
    if not (isinstance(inflation, int | float) and math.isfinite(inflation) and inflation >= 1):
        raise ConfigError(f"inflation={inflation} must be a number >= 1")


def solve(
    grid: Grid,
    starts: np.ndarray,
    goals: np.ndarray,
    inflation: float = 1.0,
    deadline: float | None = None,
    *,
    recursive: bool = True,
    operator_decomposition: bool = True,
    col_set_memory: bool = True,
    costs: str = "classic",
    max_nodes: int = ODrMStarConfig.max_nodes,
    initial_nodes: int = INITIAL_NODES,
    stats: dict | None = None,
    pair_tables: bool = True,
    prune_dominated: bool = False,
    reuse_solved: bool = True,
    greedy_factor: float = GREEDY_FACTOR,
    triple_tables: bool = True,
) -> np.ndarray:
    """Joint paths from ``starts`` to ``goals`` by ODrM*.

    Args:
        grid: the world.
        starts: ``(M, 2)`` distinct free cells ``(row, col)``.
        goals: ``(M, 2)`` free goal cells (distinct unless ``costs="vanish"``).
        inflation: ε >= 1; the solution costs at most ε times the optimum.
        deadline: a ``time.perf_counter()`` value; None for no limit.
        recursive: rM* (else plain M*, all colliding agents in one set).
        operator_decomposition: one agent at a time inside a joint step.
        col_set_memory: groups stay coupled along their sub-planner's cached path (ε > 1 only:
            it makes a node's successor depend on the path that reached it, which can cost
            optimality).
        costs: the cost model (:mod:`primal2.planners._mstar`): ``classic`` (agents stay on their
            goals; the true sum of costs: ``parked`` and ``commit``, its two state spaces, raced
            with growing node budgets), ``parked`` or ``commit`` alone, ``vanish`` (an agent
            leaves the world once it reaches its goal: one-shot and lifelong) or ``free_wait``
            (classic, but every wait on the goal is free, as in the original od_mstar3: a lower
            bound of the sum of costs).
        max_nodes: search nodes (all planners together) before giving up as out of time.
        initial_nodes: the capacity of the first attempt.
        pair_tables: (ε > 1 only) a planner that has expanded more nodes than a pair table
            costs builds the exact two-agent costs to go of its agents' pairs, and its heuristic
            adds their excess over the single-agent distances for disjoint pairs (a lower bound).
        prune_dominated: (``parked`` space) a child with the same cells as a node already
            reached in the search at no higher cost, and no fewer waits counted for any parked
            agent, is not searched again (see :func:`primal2.planners._mstar._child`; false: the
            former search, for comparisons).
        reuse_solved: (``parked`` space) a sub-planner asked from a start whose cells are those of
            a node on a path it already solved (only wait counts differ) replays that path when
            its cost stays within ε of the start's heuristic, instead of searching (see
            :func:`primal2.planners._mstar._reuse`; false: the former search).
        triple_tables: (with the pair tables, the true sum of costs, mazes of up to
            ``TRIPLE_MAX_V - 2`` free cells) a planner of three agents that has expanded
            ``TRIPLE_TRIGGER · min(V, TRIPLE_TRIGGER_V)^3`` nodes builds their three-agent costs
            to go (exact over the cells its searches have used, within ``TRIPLE_SLACK`` steps;
            a lower bound elsewhere; at most ``_mstar.TRIPLE_MAX_ENTRIES`` joint vertices), and
            every planner holding the three adds them to its heuristic, where the pair terms
            miss what the third agent costs the other two (false: pairs only).
        greedy_factor: (``costs="classic"``, ε > 1) the race's third contestant, a ``parked``
            search ordered by ``g + greedy_factor·ε·h``, is run beside the two ε searches; its
            plan, of cost ``C``, is taken only if ``C <= ε·L`` for an admissible lower bound
            ``L`` of the optimum from the starts: the sum of distances, or if that is not
            enough, the sum plus the best disjoint pairing's pair-table excess
            (:func:`primal2.planners._mstar.start_bound`). Then ``C <= ε·L <= ε·C*``: the
            guarantee of an ε search. A plan over that bound restarts the contestant at once
            with its factor halfway to 1, and drops it from the race once that factor would be
            below ``GREEDY_MIN_FACTOR``. 1 or less: no third contestant (the former race).
        stats: if given, filled with search statistics of the search that answered
            (``expanded``, ``nodes``, ``planners``, ``searches``, ``per_planner``: agents,
            searches and expansions of each planner), ``tries`` (rounds of the race),
            ``attempts`` (searches started: a raced search that fills its round's budget is
            resumed in the next round, not started again), ``dominated`` and ``reused`` (the
            two ``parked`` shortcuts above, counted), ``pair_seconds`` (the pair-table builds,
            every search of the race, also filled when the call times out), ``model`` (the
            state space that answered: ``parked``, ``commit`` or ``greedy``, the certified third
            contestant), ``rejected`` (plans of the greedy contestant over its bound),
            ``bound`` (the lower bound that certified the greedy plan) and ``cost``, the
            solution's cost.

    Returns:
        ``(T + 1, M, 2)`` int64 joint paths; ``paths[0]`` are the starts and every agent stands on
        its goal at ``T`` (with ``vanish`` costs an agent holds its goal after arriving).

    Raises:
        SolverTimeout: past the deadline, or ``max_nodes`` would be exceeded.
        NoSolution: a goal is unreachable, goals collide (classic), or the search space is
            exhausted.
    """
    _check_inflation(inflation)
    if costs not in COST_MODELS:
        raise ValueError(f"costs={costs!r}: expected one of {', '.join(COST_MODELS)}")
    vanish = costs == "vanish"
    starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    m = starts.shape[0]
    if goals.shape[0] != m:
        raise ValueError(f"{m} starts but {goals.shape[0]} goals")
    hw = grid.num_cells
    if m == 0:
        return np.zeros((1, 0, 2), dtype=np.int64)
    for what, arr in (("start", starts), ("goal", goals)):
        bad = np.flatnonzero(~grid.is_free(arr))
        if bad.size:
            raise ValueError(f"agent {bad[0]}'s {what} {tuple(arr[bad[0]])} is not a free cell")
    s_flat = grid.flat(starts)
    g_flat = grid.flat(goals)
    if np.unique(s_flat).size != m:
        raise ValueError("two agents share a start cell")
    if not vanish and np.unique(g_flat).size != m:
        raise NoSolution("two agents share a goal cell")
    fields = distance_fields(grid)
    slots = fields.slots(g_flat)
    table = fields.table[slots]
    unreachable = table[np.arange(m), s_flat] == fields.unreachable
    if unreachable.any():
        a = int(np.flatnonzero(unreachable)[0])
        raise NoSolution(f"agent {a}'s goal {tuple(goals[a])} is unreachable from its start")
    dist = table.astype(np.int32)
    dist[table == fields.unreachable] = _mstar.INF
    nbr = np.ascontiguousarray(grid.neighbors, dtype=np.int32)
    # Waits a parked agent may make before it stays for good: this keeps the search space
    # finite, so that an unsolvable instance ends in NoSolution.
    pmax = min(grid.num_free, (1 << 31) // hw - 3)
    t_end = math.inf if deadline is None else float(deadline)
    # The memory makes a node's successor depend on the path that reached it, which can cost
    # optimality: it serves inflated searches only.
    memory = col_set_memory and inflation > 1
    goal32 = g_flat.astype(np.int32)
    # The contestants of the race: (cost model, weight of h in the open-list key).
    contest = [(mdl, float(inflation)) for mdl in COST_MODELS[costs]]
    greedy = -1
    if costs == "classic" and inflation > 1 and greedy_factor > 1:
        greedy = min(GREEDY_POSITION, len(contest))
        contest.insert(greedy, (_mstar.CLASSIC, float(inflation * greedy_factor)))
    # A race: each contestant in turn with a node budget, 4x larger every round, so that the
    # call costs a few times what the faster one needs (each is slow where another is fast).
    rounds: list[tuple[int, int]] = []
    if len(contest) == 1:
        rounds.append((0, int(max_nodes)))
    else:
        budget = min(RACE_NODES, int(max_nodes))
        while True:
            rounds += [(c, budget) for c in range(len(contest))]
            if budget >= max_nodes:
                break
            budget = min(4 * budget, int(max_nodes))
    free = grid.free_flat.astype(np.int32)
    v = free.size + 2
    ntab = min(m * (m - 1) // 2, PAIR_BYTES // (4 * v * v)) if 2 <= m <= 64 else 0
    # The pair terms make the heuristic inconsistent (a pair counts only where both agents have
    # moved in the joint step, or neither), which can cost optimality: inflated searches only.
    if not pair_tables or v > PAIR_MAX_V or inflation == 1:
        ntab = 0
    pair_trigger = int(PAIR_TRIGGER * v * v)
    # Triple tables, where pair tables are on.
    per = _mstar.triple_table_room(v)
    ntri = min(m * (m - 1) * (m - 2) // 6, TRIPLE_BYTES // (4 * per)) if ntab and m >= 3 else 0
    # The true sum of costs only (the vanish costs of lifelong and one-shot calls keep the pairs).
    if v > TRIPLE_MAX_V or not triple_tables or costs not in ("classic", "parked", "commit"):
        ntri = 0
    triple_trigger = int(TRIPLE_TRIGGER * min(v, TRIPLE_TRIGGER_V) ** 3) if ntri else -1
    # The tables depend on the instance only: every search of the race shares them.
    tables: int | tuple = ntab
    attempts = grown = tries = 0
    # A raced search that fills its round's budget stops between two expansions (GROW) and is
    # kept: the next round grows its pools and resumes it, so no round redoes an earlier one.
    paused: dict[int, tuple] = {}
    pair_ns: dict[int, int] = {}
    rejected = 0
    dropped = False
    bound = None
    for step, (who, budget) in enumerate(rounds):
        if who == greedy and dropped:
            continue
        mdl, weight = contest[who]
        tries += 1
        start_codes = s_flat.astype(np.int32)
        if mdl == _mstar.VANISH:
            start_codes = np.where(s_flat == g_flat, hw + s_flat, s_flat).astype(np.int32)
        iparams = np.array(
            [
                recursive,
                operator_decomposition,
                memory,
                m,
                mdl,
                pmax,
                v if ntab else 0,
                pair_trigger,
                prune_dominated | reuse_solved << 1,
                triple_trigger,
                TRIPLE_SLACK,
            ],
            np.int64,
        )
        fparams = np.array([weight, 0.0], dtype=np.float64)
        nodes = max(16, min(int(initial_nodes), budget))
        caps = np.array([nodes, nodes * (m + 4), 2 * nodes, max(256, 4 * m), 1024], dtype=np.int64)
        try:
            while True:
                if who in paused:
                    state, arrays, caps, init = paused.pop(who)
                    status = _mstar.GROW
                else:
                    attempts += 1
                    fparams[1] = t_end - time.perf_counter()
                    state, arrays = _mstar.allocate(
                        nbr, dist, goal32, fparams, iparams, caps, free, tables, ntri
                    )
                    if ntab:
                        tables = tuple(
                            arrays[a]
                            for a in (_mstar.A_PTAB, _mstar.A_PSLOT, _mstar.A_TTAB, _mstar.A_TKEY)
                        )
                    status, init = _mstar.search(state, start_codes)
                while status == _mstar.GROW:
                    # Larger node pools, same search: it carries on where it stopped.
                    if time.perf_counter() > t_end:
                        raise SolverTimeout("ODrM* ran past its deadline")
                    try:
                        _grow_node_pools(caps, budget, budget < max_nodes)
                    except _OutOfBudget:
                        paused[who] = (state, arrays, caps, init)
                        raise
                    grown += 1
                    state, arrays = _mstar.grow(arrays, caps)
                    status, init = _mstar.resume(state)
                cnt = arrays[_mstar.A_CNT]
                if status != _mstar.OVERFLOW:
                    break
                # A pool ran out in the middle of an expansion: start again with it larger.
                pool = int(cnt[_mstar.K_OVERFLOW])
                if pool in (_mstar.POOL_NODES, _mstar.POOL_KEYS, _mstar.POOL_EDGES):
                    _grow_node_pools(caps, budget, budget < max_nodes)
                else:
                    caps[pool] *= 4
                if time.perf_counter() > t_end:
                    raise SolverTimeout("ODrM* ran past its deadline")
        except _OutOfBudget:
            continue
        finally:
            # Table builds, over every search of the race (also when the call times out).
            pair_ns[who] = int(arrays[_mstar.A_CNT][_mstar.K_PAIR_NS])
            if stats is not None:
                stats["pair_seconds"] = sum(pair_ns.values()) * 1e-9
        if who == greedy and status == _mstar.OK:
            bound = _certify(state, arrays, init, start_codes, inflation)
            pair_ns[who] = int(arrays[_mstar.A_CNT][_mstar.K_PAIR_NS])
            if stats is not None:
                stats["pair_seconds"] = sum(pair_ns.values()) * 1e-9
            if bound is None:
                # Over ε times the bound: a less greedy search at once, or the ε searches go on
                # alone.
                rejected += 1
                factor = (1.0 + weight / inflation) / 2
                dropped = factor < GREEDY_MIN_FACTOR
                if not dropped:
                    # At once, with this round's budget (the for loop reaches it next).
                    contest[who] = (mdl, float(inflation * factor))
                    rounds.insert(step + 1, (who, budget))
                continue
        break
    else:
        raise SolverTimeout(f"ODrM* needs more than max_nodes={max_nodes} search nodes")
    paused.clear()
    if stats is not None:
        stats.update(
            expanded=int(cnt[_mstar.K_EXPANDED]),
            nodes=int(cnt[_mstar.K_NODES]),
            edges=int(cnt[_mstar.K_EDGES]),
            back_propagated=int(cnt[_mstar.K_BACKPROP]),
            # Children replaced by a node of the same cells with fewer waits counted (parked).
            dominated=int(cnt[_mstar.K_DOMINATED]),
            # Sub-planner queries answered by replaying another start's solved path (parked).
            reused=int(cnt[_mstar.K_REUSED]),
            # Sub-searches that ran dry (no solution from their start), and their expansions.
            failed=int(cnt[_mstar.K_FAILS]),
            failed_expanded=int(cnt[_mstar.K_FAIL_EXP]),
            pair_tables=max(0, int(arrays[_mstar.A_PSLOT][-1])),
            triple_tables=int(arrays[_mstar.A_TKEY][-1]),
            dead_by_pairs=int(cnt[_mstar.K_DEADPAIR]),
            planners=int(cnt[_mstar.K_PLANNERS]),
            searches=int(cnt[_mstar.K_SEARCHES]),
            attempts=attempts,
            grown=grown,
            capacity=int(caps[_mstar.POOL_NODES]),
            # The race: rounds run, and the state space of the search that answered.
            tries=tries,
            model="greedy" if who == greedy else _MODEL_NAMES.get(mdl, costs),
            rejected=rejected,
            bound=bound,
            # Per planner: (agents, searches, expansions), the top planner first.
            per_planner=arrays[_mstar.A_P32][: cnt[_mstar.K_PLANNERS], [1, 4, 5]].tolist(),
        )
    if status == _mstar.TIMEOUT:
        raise SolverTimeout("ODrM* ran past its deadline")
    if status == _mstar.NO_SOLUTION:
        raise NoSolution("ODrM* exhausted the search space: the instance has no solution")
    codes, cost = _mstar.extract(state, init)
    del arrays  # the state addresses these arrays: they live until here
    if stats is not None:
        stats["cost"] = int(cost)
    codes = codes.astype(np.int64)
    cells = np.where((codes >= 0) & (codes < hw), codes, g_flat[None, :])
    # Steps in which agents only finish move nobody: drop those at the end.
    keep = cells.shape[0]
    while keep > 1 and (cells[keep - 1] == cells[keep - 2]).all():
        keep -= 1
    return grid.unflat(cells[:keep])


def _certify(
    state: tuple, arrays: list[np.ndarray], init: int, starts: np.ndarray, inflation: float
) -> int | None:
    """The admissible lower bound ``L`` of the optimum from ``starts`` that shows the greedy
    search's plan (from node ``init``) to cost at most ``inflation·L``, or None if it costs more
    than ``inflation`` times the best bound: the sum of distances, then, only where that is not
    enough, the sum with the best pairing's pair-table excess (tables are built for it)."""
    cost = int(arrays[_mstar.A_N32][init, _mstar.F_H])  # the exact cost of the solved path
    dist = arrays[_mstar.A_DIST]
    low = int(dist[np.arange(starts.size), starts].sum())
    if cost > inflation * low:
        low = int(_mstar.start_bound(state, starts))
    return low if cost <= inflation * low else None


def _grow_node_pools(caps: np.ndarray, max_nodes: int, raced: bool = False) -> None:
    """Grow the node pools of ``caps`` 4x (keys and edges with the nodes), up to ``max_nodes``
    (past it: :class:`SolverTimeout`, or the end of a raced search's round)."""
    nodes = int(caps[_mstar.POOL_NODES])
    if nodes >= max_nodes:
        if raced:
            raise _OutOfBudget
        raise SolverTimeout(f"ODrM* needs more than max_nodes={max_nodes} search nodes")
    factor = min(4.0, max_nodes / nodes)
    for q in (_mstar.POOL_NODES, _mstar.POOL_KEYS, _mstar.POOL_EDGES):
        caps[q] = int(caps[q] * factor)


@register_planner("odrmstar", ODrMStarConfig)
class ODrMStarPlanner(OneShotPlanner):
    """ODrM* through the lifelong driver (lifelong, one-shot), or one plan (classic).

    Config keys (:class:`primal2.planners.config.ODrMStarConfig`): ``inflation`` (ε),
    ``time_limit`` (seconds per call), ``recursive``, ``operator_decomposition``,
    ``col_set_memory``, ``max_nodes``, ``pair_tables``.

    Attributes:
        stats: the search statistics of the latest call (see :func:`solve`).
    """

    cfg: ODrMStarConfig

    def __init__(self, cfg: ODrMStarConfig | None = None):
        super().__init__(cfg)
        self.stats: dict = {}
        self._capacity = INITIAL_NODES

    def reset(self, env: Environment) -> None:
        super().reset(env)
        self._costs = "classic" if env.mode == Mode.classic else "vanish"
        warm_up()

    def solve(
        self, grid: Grid, starts: np.ndarray, goals: np.ndarray, deadline: float, env: Environment
    ) -> Plan:
        self.stats = {}
        paths = solve(
            grid,
            starts,
            goals,
            self.cfg.inflation,
            deadline,
            recursive=self.cfg.recursive,
            operator_decomposition=self.cfg.operator_decomposition,
            col_set_memory=self.cfg.col_set_memory,
            costs=self._costs,
            max_nodes=self.cfg.max_nodes,
            initial_nodes=self._capacity,
            pair_tables=self.cfg.pair_tables,
            stats=self.stats,
        )
        # Start the next call at the size this one needed.
        self._capacity = max(self._capacity, self.stats.get("capacity", INITIAL_NODES))
        return Plan(paths)

    def _needs_replan(self, env: Environment) -> bool:
        if env.mode != Mode.classic:
            return super()._needs_replan(env)
        # Classic MAPF: one plan, executed to its end; replan only if execution drifted from it.
        s = env.state
        if self._plan is None:
            return True
        if self._k >= self._plan.length:
            return not bool(s.on_goal()[self._agents].all())
        return not np.array_equal(s.positions[self._agents], self._plan.paths[self._k])


_WARM = False


def warm_up() -> None:
    """Load (or compile, on first use) the search kernels, so no planning call pays for it."""
    global _WARM
    if _WARM:
        return
    from primal2.world.grid import Grid

    grid = Grid.from_strings(["....", ".@..", "...."])
    # A tiny first capacity also runs the growth path (grow, rehash, resume).
    solve(grid, [(0, 0), (0, 3), (2, 0)], [(0, 3), (0, 0), (2, 3)], 2.0, initial_nodes=16)
    # The certificate of the race's greedy plans (only called where the distances do not do).
    fields = distance_fields(grid)
    goals = grid.flat(np.array([(0, 3), (0, 0)]))
    slots = fields.slots(goals)
    dist = fields.table[slots].astype(np.int32)
    free = grid.free_flat.astype(np.int32)
    v = free.size + 2
    nbr = np.ascontiguousarray(grid.neighbors, dtype=np.int32)
    iparams = np.array([1, 1, 1, 2, _mstar.CLASSIC, 4, v, 0, 2, -1], np.int64)
    caps = np.array([64, 384, 128, 256, 1024], np.int64)
    fparams = np.array([2.0, math.inf])
    state, arrays = _mstar.allocate(
        nbr, dist, goals.astype(np.int32), fparams, iparams, caps, free, 1
    )
    _mstar.start_bound(state, grid.flat(np.array([(0, 0), (0, 3)])).astype(np.int32))
    del arrays
    _WARM = True
