"""Windowed PBS (w = h = 5) in lifelong MAPF: planning time per replan and throughput.

On moving.ai's warehouse-10-20-10-2-1 (``generate_warehouse()``, the same grid) and on
maze-32-32-4 (from the shared map folder, skipped when absent), for each team size: PBS's median
and largest planning time per replanning call (``solve`` alone, CPU time of the process, so a
loaded machine does not inflate it; wall time beside it), its replans, failed tree searches
(``fallbk``) and waiting fallbacks, and its throughput over ``--steps`` steps, beside PIBT run in
this process on the same seeded scenarios (the throughput ratio PBS / PIBT). Medians over
``--seeds`` scenarios. An episode whose replan passes ``--time-limit`` ends there, as in the paper
(throughput up to that step).

``--before REV`` runs a former ``primal2/planners/pbs.py`` (a git revision, or a file holding the
module) on the same scenarios in the same process, one row each (``before`` / ``after``), so the
two are timed under the same load. ``--profile`` prints the top entries of a cProfile of each run.

Paper anchors (C++): at 128 agents on the warehouse PBS takes ~3 s per step for throughput 1.27;
throughput 0.33 / 0.68 / 2.28 / >3.5 at 32 / 64 / 256 / 512 agents; on maze-32-32-4 0.53 / 1.09 /
1.76 / 0.90 / 0.62 at 32 / 64 / 128 / 256 / 512.

    python benchmarks/bench_pbs.py [--steps 256] [--seeds 1] [--agents 128 512 1024] [--maze]
        [--before HEAD] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import importlib.util
import io
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np

from primal2.env.environment import Environment
from primal2.planners import pbs as pbs_now
from primal2.planners.base import make_planner, register_planner
from primal2.planners.config import PBSConfig, PIBTConfig
from primal2.planners.episode import run_episode
from primal2.planners.low_level import warm_up
from primal2.world.maze import generate_maze
from primal2.world.movingai import read_map
from primal2.world.warehouse import generate_warehouse

ROOT = Path(__file__).resolve().parents[1]
MOVINGAI = ROOT.parent / "shared" / "movingai"
PAPER = {
    "warehouse-10-20-10-2-1": {32: 0.33, 64: 0.68, 128: 1.27, 256: 2.28, 512: ">3.5"},
    "maze-32-32-4": {32: 0.53, 64: 1.09, 128: 1.76, 256: 0.90, 512: 0.62},
}


def load_before(rev: str) -> ModuleType:
    """A former ``primal2/planners/pbs.py``: the file ``rev``, or the module at git revision
    ``rev``. Loading it re-registers ``pbs``, so the current planner is registered again."""
    path = Path(rev)
    if not path.is_file():
        src = subprocess.run(
            ["git", "show", f"{rev}:primal2/planners/pbs.py"],
            cwd=ROOT, capture_output=True, text=True, check=True,
        ).stdout  # fmt: skip
        path = Path(tempfile.mkdtemp()) / "pbs_before.py"
        path.write_text(src)
    spec = importlib.util.spec_from_file_location("pbs_before", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["pbs_before"] = mod  # dataclasses look their module up here
    spec.loader.exec_module(mod)
    register_planner("pbs", PBSConfig)(pbs_now.PBSPlanner)
    return mod


def pbs_episode(
    grid, n: int, steps: int, seed: int, limit: float, module: ModuleType, profile: bool
) -> dict:
    env = Environment(grid, n, "lifelong", steps, seed=seed, corridor_placement=False)
    planner = module.PBSPlanner(PBSConfig(time_limit=limit))
    cpu: list[float] = []
    wall: list[float] = []
    solve = planner.solve

    def timed(*a):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return solve(*a)
        finally:
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - t0)

    planner.solve = timed
    prof = cProfile.Profile() if profile else None
    if prof is not None:
        prof.enable()
    res = run_episode(env, planner)
    if prof is not None:
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(8)
        print("\n".join(line for line in out.getvalue().splitlines()[6:] if line.strip()))
    return {
        "replan_median": float(np.median(cpu)),
        "replan_max": float(np.max(cpu)),
        "wall_max": float(np.max(wall)),
        "replans": len(cpu),
        "fallbacks": planner.fallbacks,
        "shortened": getattr(planner, "shortened", 0),
        "waited": getattr(planner, "waited", 0),
        "throughput": res.metrics["throughput"],
        "steps": res.metrics["steps"],
        "timed_out": res.timed_out,
        "collisions": res.metrics["collisions"],
    }


def pibt_throughput(grid, n: int, steps: int, seed: int) -> float:
    env = Environment(grid, n, "lifelong", steps, seed=seed, corridor_placement=False)
    return run_episode(env, make_planner(PIBTConfig())).metrics["throughput"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=256, help="episode length (the paper's 256)")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--agents", type=int, nargs="+", default=[128, 512, 1024])
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per replan")
    ap.add_argument("--maze", action="store_true", help="also maze-32-32-4 (at most 512 agents)")
    ap.add_argument("--before", default=None, help="git revision or file of a former pbs.py")
    ap.add_argument("--profile", action="store_true", help="cProfile's top entries per run")
    ap.add_argument("--quick", action="store_true", help="1 seed, 64 steps, 128 and 512 agents")
    args = ap.parse_args()
    if args.quick:
        args.seeds, args.steps, args.agents = 1, 64, [128, 512]
    worlds = [generate_warehouse()]
    maze = MOVINGAI / "maze-32-32-4.map"
    if args.maze:
        if maze.is_file():
            worlds.append(read_map(maze))
        else:
            print(f"{maze} not found: warehouse only")
    versions = [("after", pbs_now)]
    if args.before is not None:
        versions.insert(0, ("before", load_before(args.before)))
    warm_up()
    for _, module in versions:
        # Compile every kernel of each version (a file loaded by path has no numba cache yet).
        for mode in ("lifelong", "classic"):
            env = Environment(generate_maze(12, 0.3, 4, seed=0), 12, mode, 24, seed=0)
            run_episode(env, module.PBSPlanner(PBSConfig()))
    print(f"lifelong, {args.steps} steps, medians over {args.seeds} seeds, w = h = 5")
    print(
        f"{'map':<24} {'agents':>6} {'version':>7} {'med cpu s':>9} {'max cpu s':>9} "
        f"{'max wall':>8} {'replans':>7} {'fallbk':>6} {'short':>5} {'waited':>6} {'PBS thr':>7} "
        f"{'PIBT thr':>8} {'ratio':>6} {'paper':>6}"
    )
    for grid in worlds:
        for n in args.agents:
            if n > grid.num_free // 2:
                continue
            base = [pibt_throughput(grid, n, args.steps, s) for s in range(args.seeds)]
            pibt = statistics.median(base)
            for label, module in versions:
                runs = [
                    pbs_episode(grid, n, args.steps, s, args.time_limit, module, args.profile)
                    for s in range(args.seeds)
                ]
                assert all(r["collisions"] == 0 for r in runs)

                def med(key, runs=runs):
                    return statistics.median(r[key] for r in runs)

                thr = med("throughput")
                note = " (timed out)" if any(r["timed_out"] for r in runs) else ""
                print(
                    f"{grid.name:<24} {n:>6} {label:>7} {med('replan_median'):>9.3f} "
                    f"{med('replan_max'):>9.3f} {med('wall_max'):>8.3f} {med('replans'):>7.0f} "
                    f"{med('fallbacks'):>6.0f} {med('shortened'):>5.0f} {med('waited'):>6.0f} "
                    f"{thr:>7.2f} {pibt:>8.2f} "
                    f"{thr / pibt if pibt else float('nan'):>6.2f} "
                    f"{PAPER.get(grid.name, {}).get(n, '-')!s:>6}{note}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
