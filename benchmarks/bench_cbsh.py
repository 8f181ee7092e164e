"""CBSH-RCT against plain CBS: success within a time limit, runtime and search-tree size.

One-shot instances on generated mazes (the paper's one-shot setting: sizes 20 and 40, nominal
density 0.3, corridor length 10; placement of the env, so every solver meets the same seeded
instance). For each (size, team) cell, each solver prints its success rate within
``--time-limit`` seconds, the median runtime of its solved instances, the median number of
expanded constraint-tree nodes on the instances every solver solved with the ratio against the
first solver (plain CBS, all techniques off, unless ``--no-plain``), and its expansions per CPU
second over all the cell's instances, solved or not (how fast it searches where it times out),
and its rectangle branchings over the cell's instances (``rect``; ``late``: those that an agent
enters after t = 0, at an MDD singleton of its path, which only ``rectangle_mdd`` finds), and
per instance the cost, or the lower bound of the optimum a search reached when it stopped
(``bound``).
``--maps NAME ...`` runs the MovingAI maps shipped in ``primal2/maps`` (e.g. ``maze-32-32-4``)
instead of generated mazes, with the environment's placement (seed = instance index), so
instance 0 is the first planning call of an episode of seed 0.

The paper's limit is 60 s; the default here is shorter, since the benchmark runs many instances
on a small shared machine. Costs are classic MAPF (agents stay on their goals) by default, or
the paper's one-shot MAPF (agents vanish on arrival) with ``--mode oneshot``. Times are CPU
seconds of this process (``time.process_time``), so other work on the machine does not inflate
them; the time limit itself is wall time, as a planning call's, or with ``--cpu-time`` CPU time
(on a loaded machine, both revisions of ``--against`` then get the same CPU time).

``--against REV`` also runs the CBSH-RCT variants of git revision ``REV`` (its ``cbsh``,
``cbs_reasoning``, ``low_level`` and, where it has them, ``_cover`` and ``_cbs_pair`` modules,
loaded beside the current ones) on the same instances, so a change is measured before and after in one process.
``--variant NAME:KEY=VALUE,...`` adds the current CBSH-RCT under other planner keys.
``--profile N`` then runs the current CBSH-RCT variants once more on the last cell's instances
under the profiler (outside the timings) and prints the N entries with the most own CPU time.

    python benchmarks/bench_cbsh.py [--time-limit 10] [--instances 5] [--sizes 20 40]
                                    [--agents 8 16 32 64] [--heuristics wdg dg] [--quick]
                                    [--mode oneshot] [--against HEAD] [--profile 15] [--no-plain]
                                    [--maps maze-32-32-4] [--cpu-time]
                                    [--variant nocbs:wdg_node_limit=0]
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import io
import pstats
import statistics
import sys
import time
from pathlib import Path

from revision import planner_modules_at

from primal2.env.goals import place_agents
from primal2.planners._cbs_pair import warm_up_pair
from primal2.planners.cbs_reasoning import warm_up_cover
from primal2.planners.cbsh import CBSSearch
from primal2.planners.config import CBSHConfig, Heuristic
from primal2.planners.driver import NoSolution, SolverTimeout
from primal2.planners.low_level import SpaceTimeAStar, warm_up
from primal2.world.distance import distance_fields
from primal2.world.maze import generate_maze
from primal2.world.movingai import read_map

ROOT = Path(__file__).resolve().parents[1]
#: The modules of CBSH-RCT that ``--against`` loads from another revision.
MODULES = ("low_level", "_cover", "_cbs_pair", "cbs_reasoning", "cbsh")


def load_revision(rev: str):
    """``(cbsh module, low_level module)`` of git revision ``rev``, importable beside the current
    ones (benchmarks/revision.py; a module the revision lacks, such as ``_cover``, is left out)."""
    pkg = planner_modules_at(rev, MODULES, "cbsh", missing_ok=True)
    return importlib.import_module(f"{pkg}.cbsh"), importlib.import_module(f"{pkg}.low_level")


def run(
    grid, starts, goals, options, stay: bool, limit: float, impl=None, profile=None, cpu=False
) -> tuple[bool, float, int, int, int, int, int]:
    """``(solved, CPU seconds, expanded nodes, cost, rectangle branchings, late ones, lower
    bound)`` of one search (``impl``: the ``(cbsh, low_level)`` modules to run, default the
    current ones; ``cpu``: ``limit`` counts CPU seconds of this process, not wall seconds)."""
    search_cls, low_cls = (
        (CBSSearch, SpaceTimeAStar) if impl is None else (impl[0].CBSSearch, impl[1].SpaceTimeAStar)
    )
    if cpu:
        search_cls = cpu_bound(search_cls, time.process_time() + limit)
    search = search_cls(
        low_cls(grid),
        grid.flat(starts),
        grid.flat(goals),
        stay,
        options,
        # Under --cpu-time, the two-agent sub-searches (own class) get no wall deadline either.
        deadline=None if cpu else time.perf_counter() + limit,
    )
    t0 = time.process_time()
    if profile is not None:
        profile.enable()
    try:
        res = search.solve()
    except (SolverTimeout, NoSolution):
        cpu = time.process_time() - t0
        return False, cpu, search.stats.expanded, -1, *rectangles(search), bound(search)
    finally:
        if profile is not None:
            profile.disable()
    cpu = time.process_time() - t0
    return True, cpu, res.stats.expanded, res.cost, *rectangles(search), res.cost


def cpu_bound(search_cls, deadline: float):
    """``search_cls`` with its deadline on this process's CPU clock (``time.process_time``), so
    that on a loaded machine a search of either revision gets the same CPU time."""

    def _check_time(self) -> None:
        if time.process_time() > deadline:
            raise SolverTimeout("past the CPU-time limit")

    return type(f"CPUBound{search_cls.__name__}", (search_cls,), {"_check_time": _check_time})


def bound(search) -> int:
    """The lower bound a stopped search reached: the largest ``f`` it popped, where it counts
    it, else (a former revision) the smallest ``f`` left open, which can exceed the bound by the
    node it was expanding."""
    lb = getattr(search.stats, "lower_bound", None)
    if lb is not None:
        return int(lb)
    return int(min(search._open)[0]) if search._open else -1


def rectangles(search) -> tuple[int, int]:
    """``(rectangle branchings, those entered after t = 0)`` of a search (0 where a former
    revision does not count the latter)."""
    stats = search.stats
    return stats.kinds.get("rectangle", 0), getattr(stats, "late_rectangles", 0)


def parse_variant(spec: str) -> tuple[str, dict]:
    """``("name", {key: value})`` of ``--variant name:key=value,...`` (ints, floats, true/false)."""
    name, _, body = spec.partition(":")
    keys = {}
    for item in filter(None, body.split(",")):
        key, sep, raw = item.partition("=")
        if not sep or key not in CBSHConfig.__dataclass_fields__:
            sys.exit(f"--variant {spec}: {item!r} is not KEY=VALUE of a planner key")
        low = raw.lower()
        if low in ("true", "false"):
            keys[key] = low == "true"
        else:
            try:
                keys[key] = int(raw)
            except ValueError:
                keys[key] = float(raw)
    return name, keys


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
    ap.add_argument(
        "--cpu-time",
        action="store_true",
        help="the time limit counts this process's CPU seconds (a loaded machine slows no one)",
    )
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME:KEY=VALUE,...",
        help="also run the current CBSH-RCT with these planner keys (e.g. nocbs:wdg_node_limit=0)",
    )
    ap.add_argument("--quick", action="store_true", help="2 instances, 2 s, size 20, 8-16 agents")
    ap.add_argument("--against", metavar="REV", help="also run CBSH-RCT of this git revision")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="print N profile rows")
    ap.add_argument("--no-plain", action="store_true", help="leave plain CBS out")
    ap.add_argument(
        "--maps", nargs="+", metavar="NAME", help="MovingAI maps of primal2/maps (not --sizes)"
    )
    args = ap.parse_args()
    if args.quick:
        args.instances, args.time_limit, args.sizes, args.agents = 2, 2.0, [20], [8, 16]
    stay = args.mode == "classic"
    cpu = args.cpu_time
    solvers: dict = {} if args.no_plain else {"CBS": (CBSHConfig.plain(), None)}
    old = load_revision(args.against) if args.against else None
    for h in args.heuristics:
        solvers[f"CBSH-RCT/{h}"] = (CBSHConfig(heuristic=Heuristic(h)), None)
        if old is not None:
            solvers[f"{h}@{args.against}"] = (CBSHConfig(heuristic=Heuristic(h)), old)
        for spec in args.variant:
            name, keys = parse_variant(spec)
            solvers[f"{h}/{name}"] = (CBSHConfig(heuristic=Heuristic(h), **keys), None)
    warm_up()
    warm_up_cover()
    warm_up_pair()
    if old is not None:
        # The former revision's kernels compile afresh in their temporary package.
        old[1].warm_up()
        if hasattr(old[0], "rs") and hasattr(old[0].rs, "warm_up_cover"):
            old[0].rs.warm_up_cover()
        if hasattr(old[0], "warm_up_pair"):
            old[0].warm_up_pair()
    profile = cProfile.Profile(time.process_time) if args.profile else None
    print(
        f"{args.mode} MAPF on mazes (density {args.density}, corridor length "
        f"{args.corridor_length}), {args.instances} instances per cell, "
        f"{args.time_limit:g} s limit (paper: 60 s), CPU seconds"
    )
    header = f"{'size':>4} {'agents':>6} {'solver':<14} {'success':>7} {'med s':>7} "
    header += f"{'med nodes':>10} {'nodes vs ' + next(iter(solvers)):>13} {'nodes/s':>8}"
    print(header + f" {'rect':>5} {'late':>5} {'bound':>9}")
    maps = {}
    for name in args.maps or []:
        path = ROOT / "primal2" / "maps" / f"{name}.map"
        if not path.exists():
            sys.exit(f"--maps: no map {name} in {path.parent}")
        maps[name] = read_map(path)
    worlds = list(maps) if maps else args.sizes
    for size in worlds:
        for n in args.agents:
            if not maps and size <= 20 and n >= 64:
                continue  # as in the paper: no 64+ agents in 20-sized worlds
            rows = {name: [] for name in solvers}
            last_cell = []
            for seed in range(args.instances):
                if maps:
                    grid = maps[size]
                else:
                    grid = generate_maze(size, args.density, args.corridor_length, seed=seed)
                starts, goals = place_agents(grid, n, seed)
                # Every solver meets warm distance fields (else the first one pays for them).
                distance_fields(grid).slots(grid.free_flat)
                last_cell.append((grid, starts, goals))
                for name, (opt, impl) in solvers.items():
                    rows[name].append(
                        run(grid, starts, goals, opt, stay, args.time_limit, impl, None, cpu)
                    )
                costs = {r[-1][3] for r in rows.values() if r[-1][0]}
                assert len(costs) <= 1, f"solvers disagree on the optimum: {costs}"
            both = [i for i in range(args.instances) if all(rows[s][i][0] for s in solvers)]
            first = next(iter(solvers))
            base_nodes = median([rows[first][i][2] for i in both])
            for name in solvers:
                r = rows[name]
                ok = [x for x in r if x[0]]
                nodes = median([r[i][2] for i in both])
                ratio = f"{nodes / base_nodes:.3f}" if both and base_nodes > 0 else "-"
                print(
                    f"{size:>4} {n:>6} {name:<14} {len(ok):>3}/{len(r):<3} "
                    f"{median([x[1] for x in ok]):>7.2f} {nodes:>10.0f} {ratio:>13} "
                    f"{sum(x[2] for x in r) / max(sum(x[1] for x in r), 1e-9):>8.0f} "
                    f"{sum(x[4] for x in r):>5} {sum(x[5] for x in r):>5} "
                    f"{'/'.join(str(x[6]) for x in r):>9}"
                )
    if profile is not None:
        # A separate pass: the profiler slows Python calls down, so it stays out of the timings.
        for grid, starts, goals in last_cell:
            for name, (opt, impl) in solvers.items():
                if impl is None and name != "CBS":
                    run(grid, starts, goals, opt, stay, args.time_limit, None, profile, cpu)
        out = io.StringIO()
        pstats.Stats(profile, stream=out).sort_stats("tottime").print_stats(args.profile)
        print("\nprofile of the current CBSH-RCT on the last cell's instances (own CPU time):")
        print(out.getvalue().split("\n\n", 1)[-1].strip())


if __name__ == "__main__":
    main()
