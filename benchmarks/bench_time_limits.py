"""How closely the search planners keep their time limit: the wall time of a search that runs into
``planner.time_limit``, and its overshoot past the limit.

Each solver meets an instance it cannot finish within any of the limits: CBSH two agents swapping
the ends of a corridor (no solution, which CBS cannot prove), ODrM* 8 agents in a 23x23 maze at
ε = 1, windowed PBS 2048 agents in the warehouse. For each limit the benchmark prints the median
and the largest wall time of ``--repeats`` searches, their overshoot in milliseconds and the ratio
wall / limit; then the step time that the episode driver reports for the same timed-out search.
The tests check only that the limit is raised (tests/test_cbsh.py, test_odrmstar.py,
test_pbs.py); the wall-time bounds live here and in their ``slow`` tests, since a loaded machine
stalls a search past any tight bound.

    python benchmarks/bench_time_limits.py [--limits 0.1 0.5 1 2] [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from primal2.env.environment import Environment
from primal2.env.goals import place_agents
from primal2.planners.base import make_planner
from primal2.planners.cbsh import solve_cbsh
from primal2.planners.config import CBSHConfig, ODrMStarConfig, PBSConfig
from primal2.planners.driver import SolverTimeout
from primal2.planners.episode import run_episode
from primal2.planners.low_level import SpaceTimeAStar, warm_up
from primal2.planners.odrmstar import solve as solve_odrmstar
from primal2.planners.odrmstar import warm_up as warm_up_odrmstar
from primal2.planners.pbs import WindowedPBS
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze
from primal2.world.warehouse import generate_warehouse


def corridor_swap() -> Environment:
    grid = Grid.from_strings(["@@@@@@@@", "@......@", "@@@@@@@@"])
    starts, goals = np.array([[1, 1], [1, 6]]), np.array([[1, 6], [1, 1]])
    return Environment(grid, 2, "classic", 64, seed=0, starts=starts, goals=goals)


def maze_of_8() -> Environment:
    grid = generate_maze(20, 0.3, 10, seed=12)
    starts, goals = place_agents(grid, 8, 12)
    return Environment(grid, 8, "classic", 64, seed=0, starts=starts, goals=goals)


def crowded_warehouse() -> Environment:
    return Environment(generate_warehouse(), 2048, "lifelong", 8, seed=0)


def solvers() -> dict[str, tuple[Callable[[], Environment], Callable, Callable]]:
    """name: (instance, search(env, limit) that must time out, planner config for a limit)."""

    def cbsh(env, limit):
        s = env.state
        solve_cbsh(env.grid, s.positions, s.goals, True, CBSHConfig(), time_limit=limit)

    def odrmstar(env, limit):
        s = env.state
        solve_odrmstar(env.grid, s.positions, s.goals, 1.0, time.perf_counter() + limit)

    def pbs(env, limit):
        g, s = env.grid, env.state
        low = SpaceTimeAStar(g)
        deadline = time.perf_counter() + limit
        WindowedPBS(low, g.flat(s.positions), g.flat(s.goals), False, 5, deadline).solve()

    return {
        "CBSH": (corridor_swap, cbsh, lambda t: CBSHConfig(time_limit=t)),
        "ODrM*": (maze_of_8, odrmstar, lambda t: ODrMStarConfig(inflation=1.0, time_limit=t)),
        "PBS": (crowded_warehouse, pbs, lambda t: PBSConfig(time_limit=t)),
    }


def timed_out_search(search: Callable, env: Environment, limit: float) -> float:
    """Wall seconds of one search that must run into ``limit``."""
    t0 = time.perf_counter()
    try:
        search(env, limit)
    except SolverTimeout:
        return time.perf_counter() - t0
    raise RuntimeError(f"the instance was solved within {limit} s: it is too easy to measure")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--limits", type=float, nargs="+", default=[0.1, 0.5, 1.0, 2.0])
    ap.add_argument("--repeats", type=int, default=3, help="searches per (solver, limit)")
    ap.add_argument("--quick", action="store_true", help="limits 0.1 and 0.5, one repeat")
    args = ap.parse_args()
    if args.quick:
        args.limits, args.repeats = [0.1, 0.5], 1
    warm_up()
    warm_up_odrmstar()
    print(f"searches that run into their time limit, {args.repeats} per cell")
    print(
        f"{'solver':<6} {'limit s':>7} {'med s':>7} {'max s':>7} {'med over ms':>11} "
        f"{'max over ms':>11} {'max ratio':>9} {'driver step s':>13}"
    )
    for name, (instance, search, config) in solvers().items():
        env = instance()
        timed_out_search(search, env, 0.01)  # not measured: a first call may compile
        for limit in args.limits:
            walls = [timed_out_search(search, env, limit) for _ in range(args.repeats)]
            env = instance()
            res = run_episode(env, make_planner(config(limit)))
            assert res.timed_out and res.metrics["steps"] == 0
            over = [1000 * (w - limit) for w in walls]
            print(
                f"{name:<6} {limit:>7.2f} {statistics.median(walls):>7.3f} {max(walls):>7.3f} "
                f"{statistics.median(over):>11.1f} {max(over):>11.1f} "
                f"{max(walls) / limit:>9.3f} {res.step_seconds[-1]:>13.3f}"
            )


if __name__ == "__main__":
    main()
