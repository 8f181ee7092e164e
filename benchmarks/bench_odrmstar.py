"""ODrM* solve times on the original's benchmark: 8 agents in 20- and 40-size mazes.

Instances: ``generate_maze(size, 0.3, 10, seed=i)`` (23x23 and 43x43 cells) with starts and goals
from ``place_agents(grid, 8, seed=i)``, i = 0..19; classic one-shot MAPF (agents stay on their
goals). For each ε and size: the median and max time of a ``solve()`` call (distance fields
included) and the number solved within the time limit; an unsolved instance counts at the limit.
Times are CPU seconds of this process (``time.process_time``; the machine is shared, so wall
times are noisier; they are printed too).

Objectives: ``classic``, the true sum of costs (ours, the default: waits on the goal are free
only if the agent stays), which races its two state spaces; ``parked`` alone, the search before
the race (before / after in the same run); and ``free_wait``, the original od_mstar3's cost
(every wait on the goal is free), on which the anchors below were measured. See
docs/baselines.md.

The ablation runs the same instances with M* variants, without operator decomposition, without
recursion, and without both, each against full ODrM* in the same process.

Anchors (the original od_mstar3, same kind of instances, 60 s): ε = 2, C++ 7 ms median / 33 ms
max and Python 13 ms / 0.64 s, both 20/20 (medians 5.5 / 18 ms at sizes 20 / 40); ε = 1, the C++
solves 15/20 and 18/20 (sizes 20 / 40), the Python 12/20 and 16/20.

    python benchmarks/bench_odrmstar.py                  # ε = 2 and 1, 60 s limit, ablation
    python benchmarks/bench_odrmstar.py --time-limit 5   # shorter limit
    python benchmarks/bench_odrmstar.py --quick          # 5 instances, 2 s limits
    python benchmarks/bench_odrmstar.py --grid --time-limit 1   # sizes 10-40 x densities 0.2-0.7

``--grid`` solves 8-agent mazes (corridor length 10) of every size and density at ε = 2 with the
true sum of costs, twice in the same process: without pair tables (``pair_tables=False``, the
former search) and with them, and prints the median and max CPU time per size and density, the
instances over 100 ms and the timeouts (named by size, density and seed). ``--against REV``
makes the before column ODrM* of git revision ``REV`` (its ``odrmstar`` and ``_mstar``, loaded
beside the current ones, both with their default settings), so a change is measured before and
after in one process; ``--seeds`` keeps only some seeds of each cell, and ``--worst N`` lists
the N slowest instances after, with their search statistics (the state space that answered,
the race's tries, expansions, pair tables, and the planners with the most expansions).

    python benchmarks/bench_odrmstar.py --grid --time-limit 1 --against HEAD --worst 20
"""

from __future__ import annotations

import argparse
import importlib
import time

import numpy as np
from revision import planner_modules_at

from primal2.env.goals import place_agents
from primal2.planners.driver import NoSolution, SolverTimeout
from primal2.planners.odrmstar import solve, warm_up
from primal2.world.maze import generate_maze

#: The modules of ODrM* that ``--against`` loads from another revision.
MODULES = ("_mstar", "odrmstar")

#: The original's figures, per (ε, size): {implementation: (median s, max s, solved of 20)}.
ANCHORS = {
    (2.0, 20): {"C++": (0.0055, None, 20)},
    (2.0, 40): {"C++": (0.018, None, 20)},
    (2.0, None): {"C++": (0.007, 0.033, 40), "Python": (0.013, 0.64, 40)},
    (1.0, 20): {"C++": (None, None, 15), "Python": (None, None, 12)},
    (1.0, 40): {"C++": (None, None, 18), "Python": (None, None, 16)},
}

VARIANTS = {
    "ODrM*": {},
    "rM* (no OD)": {"operator_decomposition": False},
    "ODM* (no recursion)": {"recursive": False},
    "M* (neither)": {"recursive": False, "operator_decomposition": False},
}


def instances(size: int, count: int, agents: int = 8, density: float = 0.3) -> list:
    out = []
    for seed in range(count):
        grid = generate_maze(size, density, 10, seed=seed)
        starts, goals = place_agents(grid, agents, seed)
        out.append((grid, starts, goals))
    return out


def load_revision(rev: str):
    """The ``odrmstar`` module of git revision ``rev`` (with its own ``_mstar`` kernels),
    importable beside the current one (benchmarks/revision.py, which keeps numba's disk cache
    valid for later runs of the same revision)."""
    module = importlib.import_module(f"{planner_modules_at(rev, MODULES, 'odrmstar')}.odrmstar")
    module.warm_up()
    return module


def run(cases: list, inflation: float, time_limit: float, impl=None, **variant) -> dict:
    """Solve every case (with ``impl.solve``, the current ``solve`` if None): CPU and wall times
    (the limit where unsolved), solved count, costs."""
    cpu, wall, costs, solved, all_stats = [], [], [], 0, []
    fn = solve if impl is None else impl.solve
    for grid, starts, goals in cases:
        stats: dict = {}
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            fn(grid, starts, goals, inflation, t0 + time_limit, stats=stats, **variant)
            solved += 1
            costs.append(stats["cost"])
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - t0)
        except (SolverTimeout, NoSolution):
            cpu.append(time_limit)
            wall.append(time_limit)
            costs.append(None)
        all_stats.append(stats)
    return {
        "cpu": np.array(cpu),
        "wall": np.array(wall),
        "solved": solved,
        "costs": costs,
        "stats": all_stats,
    }


def ms(s: float | None) -> str:
    return "-" if s is None else f"{s * 1e3:.1f} ms"


def anchor_note(key: tuple, med: float, mx: float) -> str:
    notes = []
    for name, (a_med, a_max, a_solved) in ANCHORS.get(key, {}).items():
        text = f"{name} {ms(a_med)} / {ms(a_max)} / {a_solved}"
        ratios = []
        if a_med:
            ratios.append(f"median x{a_med / med:.1f}")
        if a_max:
            ratios.append(f"max x{a_max / mx:.1f}")
        if ratios:
            text += " (" + ", ".join(ratios) + " faster)"
        notes.append(text)
    return "; ".join(notes)


def table(cases: dict, eps_list: list, limit: float, costs: str) -> None:
    n = len(next(iter(cases.values())))
    print(f"\nODrM*, costs={costs}, time limit {limit:g} s, {n} instances per size")
    print(
        f"{'eps':>4} {'size':>5} {'median cpu':>11} {'max cpu':>11} {'median wall':>12} "
        f"{'max wall':>11} {'solved':>7}   anchors: median / max / solved"
    )
    for eps in eps_list:
        pooled = []
        for size, cs in cases.items():
            r = run(cs, eps, limit, costs=costs)
            pooled.append(r)
            med, mx = float(np.median(r["cpu"])), float(r["cpu"].max())
            note = anchor_note((eps, size), med, mx) if costs == "free_wait" else ""
            print(
                f"{eps:4g} {size:5d} {ms(med):>11} {ms(mx):>11} {ms(float(np.median(r['wall']))):>12} "
                f"{ms(float(r['wall'].max())):>11} {r['solved']:3d}/{len(r['cpu'])}   {note}"
            )
        if len(pooled) > 1:
            cpu = np.concatenate([r["cpu"] for r in pooled])
            wall = np.concatenate([r["wall"] for r in pooled])
            solved = sum(r["solved"] for r in pooled)
            med, mx = float(np.median(cpu)), float(cpu.max())
            note = anchor_note((eps, None), med, mx) if costs == "free_wait" else ""
            print(
                f"{eps:4g} {'all':>5} {ms(med):>11} {ms(mx):>11} {ms(float(np.median(wall))):>12} "
                f"{ms(float(wall.max())):>11} {solved:3d}/{len(cpu)}   {note}"
            )


def ablation(cases: dict, eps: float, limit: float, costs: str) -> None:
    print(
        f"\nablation, costs={costs}, eps={eps:g}, time limit {limit:g} s "
        "(ratio: median over instances of variant CPU time / ODrM* CPU time; SoC: total cost / ODrM*'s)"
    )
    print(
        f"{'variant':<22} {'size':>5} {'median cpu':>11} {'max cpu':>11} {'solved':>7} {'ratio':>7} {'SoC':>6}"
    )
    for size, cs in cases.items():
        base = None
        for name, variant in VARIANTS.items():
            r = run(cs, eps, limit, costs=costs, **variant)
            if base is None:
                base = r
            ratio = float(np.median(r["cpu"] / base["cpu"]))
            both = [
                (a, b)
                for a, b in zip(r["costs"], base["costs"], strict=True)
                if a is not None and b is not None
            ]
            soc = sum(a for a, _ in both) / max(sum(b for _, b in both), 1)
            print(
                f"{name:<22} {size:5d} {ms(float(np.median(r['cpu']))):>11} "
                f"{ms(float(r['cpu'].max())):>11} {r['solved']:3d}/{len(r['cpu'])} "
                f"{ratio:7.2f} {soc:6.3f}"
            )


def grid_table(args: argparse.Namespace) -> None:
    """Before and after, per size and density, in the same process: ``--against REV``'s ODrM*
    against the current one, else the current one without pair tables and with them."""
    if args.against:
        old = load_revision(args.against)
        sides = [("before", old, {}), ("after", None, {})]
        what = f"{args.against} | working tree"
    else:
        sides = [("before", None, {"pair_tables": False}), ("after", None, {})]
        what = "no pair tables | pair tables"
    print(
        f"\n8 agents, eps={args.ablation_eps:g}, costs=classic, {args.instances} seeds per cell, "
        f"time limit {args.time_limit:g} s wall; CPU ms (the limit where unsolved)"
    )
    print(
        f"{'size':>4} {'dens':>4} | {'median':>7} {'max':>7} {'>100ms':>6} {'t/o':>4} | "
        f"{'median':>7} {'max':>7} {'>100ms':>6} {'t/o':>4}   ({what})"
    )
    slow: dict[str, list] = {name: [] for name, _, _ in sides}
    totals = {name: [0, 0] for name, _, _ in sides}
    # Per instance, after: (cpu s, solved, size, density, seed, stats).
    every: list[tuple] = []
    for size in args.grid_sizes:
        for dens in args.grid_densities:
            cs = instances(size, args.instances, density=dens)
            seeds = range(len(cs)) if args.seeds is None else args.seeds
            cs = [cs[i] for i in seeds]
            cells = []
            for name, impl, kw in sides:
                r = run(cs, args.ablation_eps, args.time_limit, impl, costs="classic", **kw)
                cpu = r["cpu"]
                timeouts = [i for i, c in enumerate(r["costs"]) if c is None]
                over = [i for i in range(len(cpu)) if cpu[i] > 0.1 and i not in timeouts]
                slow[name] += [(size, dens, seeds[i], "timeout") for i in timeouts]
                slow[name] += [(size, dens, seeds[i], f"{cpu[i] * 1e3:.0f} ms") for i in over]
                totals[name][0] += len(over) + len(timeouts)
                totals[name][1] += len(timeouts)
                cells.append(
                    f"{float(np.median(cpu)) * 1e3:7.1f} {float(cpu.max()) * 1e3:7.1f} "
                    f"{len(over) + len(timeouts):6d} {len(timeouts):4d}"
                )
                if name == "after":
                    every += [
                        (cpu[i], r["costs"][i] is not None, size, dens, seeds[i], r["stats"][i])
                        for i in range(len(cpu))
                    ]
            print(f"{size:4d} {dens:4.1f} | {cells[0]} | {cells[1]}", flush=True)
    for name, _, _ in sides:
        print(
            f"{name}: {totals[name][0]} over 100 ms, {totals[name][1]} timeouts: "
            + ", ".join(f"{s}/{d:g}/seed {i}: {what}" for s, d, i, what in slow[name])
        )
    if args.worst:
        worst_table(every, args.worst)


def worst_table(every: list[tuple], n: int) -> None:
    """The ``n`` slowest instances (after) with their search statistics: the state space that
    answered, rounds of the race, expansions and nodes of that search, pair tables built and
    the seconds their builds took (every search of the race, triple tables included), triple
    tables built, the lower bound that certified a greedy plan (model ``greedy``) and the greedy
    plans rejected, sub-planner queries answered by a replayed path, and its three planners with
    the most expansions (agents, searches, expansions)."""
    print(f"\nthe {n} slowest instances (size/density/seed), after:")
    for cpu, solved, size, dens, seed, st in sorted(every, key=lambda e: -e[0])[:n]:
        top = sorted(st.get("per_planner", []), key=lambda q: -q[2])[:3]
        print(
            f"  {size}/{dens:g}/{seed}: {'' if solved else 'timeout, '}{cpu * 1e3:.0f} ms, "
            f"model {st.get('model')}, tries {st.get('tries')}, expanded {st.get('expanded')}, "
            f"nodes {st.get('nodes')}, tables {st.get('pair_tables')} "
            f"({st.get('pair_seconds', 0) * 1e3:.0f} ms), triples {st.get('triple_tables')}, "
            f"bound {st.get('bound')}, rejected {st.get('rejected')}, replays {st.get('reused')}, "
            f"top planners {top}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per instance")
    ap.add_argument("--instances", type=int, default=20)
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 40])
    ap.add_argument("--eps", type=float, nargs="+", default=[2.0, 1.0])
    ap.add_argument("--costs", nargs="+", default=["classic", "parked", "free_wait"])
    ap.add_argument("--ablation-eps", type=float, default=2.0)
    ap.add_argument("--ablation-time-limit", type=float, default=10.0)
    ap.add_argument("--ablation-costs", default="free_wait")
    ap.add_argument("--no-ablation", action="store_true")
    ap.add_argument("--quick", action="store_true", help="5 instances, 2 s limits")
    ap.add_argument("--grid", action="store_true", help="sizes x densities, before and after")
    ap.add_argument("--grid-sizes", type=int, nargs="+", default=[10, 13, 17, 20, 30, 40])
    ap.add_argument(
        "--grid-densities", type=float, nargs="+", default=[0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
    )
    ap.add_argument("--against", metavar="REV", help="--grid: before is ODrM* of this git revision")
    ap.add_argument("--worst", type=int, default=0, metavar="N", help="--grid: list N slowest")
    ap.add_argument(
        "--seeds", type=int, nargs="+", default=None, help="--grid: only these seeds per cell"
    )
    args = ap.parse_args()
    if args.quick:
        args.instances = 5
        args.time_limit = min(args.time_limit, 2.0)
        args.ablation_time_limit = min(args.ablation_time_limit, 2.0)
    warm_up()
    if args.grid:
        grid_table(args)
        return
    cases = {size: instances(size, args.instances) for size in args.sizes}
    print("8 agents, maze density 0.3, corridor length 10, classic one-shot MAPF")
    for costs in args.costs:
        table(cases, args.eps, args.time_limit, costs)
    if not args.no_ablation:
        ablation(cases, args.ablation_eps, args.ablation_time_limit, args.ablation_costs)


if __name__ == "__main__":
    main()
