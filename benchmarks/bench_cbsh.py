"""CBSH-RCT against plain CBS: success within a time limit, runtime and search-tree size.

One-shot instances on generated mazes (the paper's one-shot setting: sizes 20 and 40, nominal
density 0.3, corridor length 10; placement of the env, so every solver meets the same seeded
instance). For each (size, team) cell, each solver prints its success rate within
``--time-limit`` seconds, the median runtime of its solved instances, and the median number of
expanded constraint-tree nodes on the instances every solver solved, with the ratio against plain
CBS (all techniques off) run in this process on the same instances.

The paper's limit is 60 s; the default here is shorter, since the benchmark runs many instances
on a small shared machine. Costs are classic MAPF (agents stay on their goals) by default, or
the paper's one-shot MAPF (agents vanish on arrival) with ``--mode oneshot``.

    python benchmarks/bench_cbsh.py [--time-limit 10] [--instances 5] [--sizes 20 40]
                                    [--agents 8 16 32 64] [--heuristics wdg dg] [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import time

from primal2.env.goals import place_agents
from primal2.planners.cbsh import CBSSearch
from primal2.planners.config import CBSHConfig, Heuristic
from primal2.planners.driver import NoSolution, SolverTimeout
from primal2.planners.low_level import SpaceTimeAStar, warm_up
from primal2.world.maze import generate_maze


def run(grid, starts, goals, options, stay: bool, limit: float) -> tuple[bool, float, int, int]:
    """``(solved, seconds, expanded nodes, cost)`` of one search."""
    search = CBSSearch(
        SpaceTimeAStar(grid),
        grid.flat(starts),
        grid.flat(goals),
        stay,
        options,
        deadline=time.perf_counter() + limit,
    )
    t0 = time.perf_counter()
    try:
        res = search.solve()
    except (SolverTimeout, NoSolution):
        return False, time.perf_counter() - t0, search.stats.expanded, -1
    return True, time.perf_counter() - t0, res.stats.expanded, res.cost


def median(xs) -> float:
    return statistics.median(xs) if xs else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--time-limit", type=float, default=10.0, help="seconds per instance")
    ap.add_argument("--instances", type=int, default=5, help="seeded instances per cell")
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 40])
    ap.add_argument("--agents", type=int, nargs="+", default=[8, 16, 32, 64])
    ap.add_argument(
        "--heuristics",
        nargs="+",
        choices=[h.value for h in Heuristic],
        default=[Heuristic.wdg.value, Heuristic.dg.value],
        help="CBSH-RCT variants",
    )
    ap.add_argument("--mode", choices=["classic", "oneshot"], default="classic")
    ap.add_argument("--density", type=float, default=0.3)
    ap.add_argument("--corridor-length", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="2 instances, 2 s, size 20, 8-16 agents")
    args = ap.parse_args()
    if args.quick:
        args.instances, args.time_limit, args.sizes, args.agents = 2, 2.0, [20], [8, 16]
    stay = args.mode == "classic"
    solvers = {"CBS": CBSHConfig.plain()}
    for h in args.heuristics:
        solvers[f"CBSH-RCT/{h}"] = CBSHConfig(heuristic=Heuristic(h))
    warm_up()
    print(
        f"{args.mode} MAPF on mazes (density {args.density}, corridor length "
        f"{args.corridor_length}), {args.instances} instances per cell, "
        f"{args.time_limit:g} s limit (paper: 60 s)"
    )
    header = f"{'size':>4} {'agents':>6} {'solver':<14} {'success':>7} {'med s':>7} "
    print(header + f"{'med nodes':>10} {'nodes vs CBS':>13}")
    for size in args.sizes:
        for n in args.agents:
            if size <= 20 and n >= 64:
                continue  # as in the paper: no 64+ agents in 20-sized worlds
            rows = {name: [] for name in solvers}
            for seed in range(args.instances):
                grid = generate_maze(size, args.density, args.corridor_length, seed=seed)
                starts, goals = place_agents(grid, n, seed)
                for name, opt in solvers.items():
                    rows[name].append(run(grid, starts, goals, opt, stay, args.time_limit))
                costs = {r[-1][3] for r in rows.values() if r[-1][0]}
                assert len(costs) <= 1, f"solvers disagree on the optimum: {costs}"
            both = [i for i in range(args.instances) if all(rows[s][i][0] for s in solvers)]
            base_nodes = median([rows["CBS"][i][2] for i in both])
            for name in solvers:
                r = rows[name]
                ok = [x for x in r if x[0]]
                nodes = median([r[i][2] for i in both])
                ratio = f"{nodes / base_nodes:.3f}" if both and base_nodes > 0 else "-"
                print(
                    f"{size:>4} {n:>6} {name:<14} {len(ok):>3}/{len(r):<3} "
                    f"{median([x[1] for x in ok]):>7.2f} {nodes:>10.0f} {ratio:>13}"
                )


if __name__ == "__main__":
    main()
