"""Windowed PBS (w = h = 5) in lifelong MAPF: planning time per replan and throughput.

On the warehouse (``generate_warehouse()``, moving.ai's warehouse-10-20-10-2-1) and on moving.ai's
maze-32-32-4 (from the shared map folder, skipped when absent), for each team size: PBS's median
and largest planning time per replanning call (``solve`` alone), its mean planning time per step
(as in the rollout summary), its replans and waiting fallbacks, and its throughput over
``--steps`` steps, beside PIBT run in this process on the same seeded scenarios (the throughput
ratio PBS / PIBT). Medians over ``--seeds`` scenarios. An episode whose replan passes
``--time-limit`` ends there, as in the paper (throughput up to that step).

Paper anchors (C++): at 128 agents on the warehouse PBS takes ~3 s per step for throughput 1.27;
throughput 0.33 / 0.68 / 2.28 / >3.5 at 32 / 64 / 256 / 512 agents; on maze-32-32-4 0.53 / 1.09 /
1.76 / 0.90 / 0.62 at 32 / 64 / 128 / 256 / 512.

    python benchmarks/bench_pbs.py [--steps 128] [--seeds 2] [--agents 32 64 128 256 512]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from primal2.env.environment import Environment
from primal2.planners.base import make_planner
from primal2.planners.config import PBSConfig, PIBTConfig
from primal2.planners.episode import run_episode
from primal2.planners.low_level import warm_up
from primal2.world.movingai import read_map
from primal2.world.warehouse import generate_warehouse

MOVINGAI = Path(__file__).resolve().parents[2] / "shared" / "movingai"
PAPER = {
    "warehouse-10-20-10-2-1": {32: 0.33, 64: 0.68, 128: 1.27, 256: 2.28, 512: ">3.5"},
    "maze-32-32-4": {32: 0.53, 64: 1.09, 128: 1.76, 256: 0.90, 512: 0.62},
}


def pbs_episode(grid, n: int, steps: int, seed: int, limit: float) -> dict:
    env = Environment(grid, n, "lifelong", steps, seed=seed, corridor_placement=False)
    planner = make_planner(PBSConfig(time_limit=limit))
    calls: list[float] = []
    solve = planner.solve

    def timed(*a):
        t0 = time.perf_counter()
        try:
            return solve(*a)
        finally:
            calls.append(time.perf_counter() - t0)

    planner.solve = timed
    res = run_episode(env, planner)
    return {
        "replan_median": float(np.median(calls)),
        "replan_max": float(np.max(calls)),
        "step_mean": res.mean_step_seconds,
        "replans": len(calls),
        "fallbacks": planner.fallbacks,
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
    ap.add_argument("--steps", type=int, default=128, help="episode length")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--agents", type=int, nargs="+", default=[32, 64, 128, 256, 512])
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per replan")
    ap.add_argument("--quick", action="store_true", help="1 seed, 64 steps, 32-128 agents")
    args = ap.parse_args()
    if args.quick:
        args.seeds, args.steps, args.agents = 1, 64, [32, 128]
    worlds = [generate_warehouse()]
    maze = MOVINGAI / "maze-32-32-4.map"
    if maze.is_file():
        worlds.append(read_map(maze))
    else:
        print(f"{maze} not found: warehouse only")
    warm_up()
    print(f"lifelong, {args.steps} steps, medians over {args.seeds} seeds, w = h = 5")
    print(
        f"{'map':<24} {'agents':>6} {'replan med s':>12} {'replan max s':>12} {'step s':>8} "
        f"{'replans':>7} {'fallbk':>6} {'PBS thr':>7} {'PIBT thr':>8} {'ratio':>6} {'paper':>6}"
    )
    for grid in worlds:
        for n in args.agents:
            if n > grid.num_free // 2:
                continue
            runs = [pbs_episode(grid, n, args.steps, s, args.time_limit) for s in range(args.seeds)]
            base = [pibt_throughput(grid, n, args.steps, s) for s in range(args.seeds)]
            assert all(r["collisions"] == 0 for r in runs)

            def med(key, runs=runs):
                return statistics.median(r[key] for r in runs)

            thr, pibt = med("throughput"), statistics.median(base)
            note = " (timed out)" if any(r["timed_out"] for r in runs) else ""
            print(
                f"{grid.name:<24} {n:>6} {med('replan_median'):>12.3f} {med('replan_max'):>12.3f} "
                f"{med('step_mean'):>8.3f} {med('replans'):>7.0f} {med('fallbacks'):>6.0f} "
                f"{thr:>7.2f} {pibt:>8.2f} {thr / pibt if pibt else float('nan'):>6.2f} "
                f"{PAPER.get(grid.name, {}).get(n, '-')!s:>6}{note}"
            )


if __name__ == "__main__":
    main()
