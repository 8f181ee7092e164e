"""PIBT on moving.ai's warehouse-10-20-10-2-1: planning time per step and LMAPF throughput.

Prints, per team size, PIBT's median planning time per step (``planner.act`` alone, as in the
rollout summary's step seconds) and the largest one, and its lifelong throughput over
``--steps`` steps, each beside the greedy planner run in the same process on the same seeded
scenarios, and the paper's PRIMAL2 and windowed-PBS throughputs for reference. Medians over
``--seeds`` scenarios.

    python benchmarks/bench_pibt.py [--steps 256] [--seeds 3]
"""

from __future__ import annotations

import argparse

import numpy as np

from primal2.env.environment import Environment
from primal2.planners.base import make_planner
from primal2.planners.config import GreedyPlannerConfig, PIBTConfig
from primal2.planners.episode import run_episode
from primal2.world.warehouse import generate_warehouse

TIMING_AGENTS = (256, 1024, 2048)
THROUGHPUT_AGENTS = (128, 512, 2048)
#: LMAPF throughput on this map, read off the paper's plots (see REFERENCE.md).
PAPER = {128: ("1.07", "1.27"), 512: ("1.88", ">3.5"), 2048: ("1.55", "-")}


def episode(grid, cfg, num_agents: int, steps: int, seed: int) -> tuple[float, float, float]:
    """``(median ms per planning step, max ms per planning step, throughput)`` of one lifelong
    episode."""
    env = Environment(grid, num_agents, max_steps=steps, seed=seed, corridor_placement=False)
    result = run_episode(env, make_planner(cfg))
    ms = np.asarray(result.step_seconds) * 1e3
    return float(np.median(ms)), float(ms.max()), result.metrics["throughput"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=256, help="lifelong episode length")
    ap.add_argument("--seeds", type=int, default=3, help="scenarios per team size")
    args = ap.parse_args()
    grid = generate_warehouse()
    pibt, greedy = PIBTConfig(), GreedyPlannerConfig()
    episode(grid, pibt, 64, 16, seed=99)  # load the compiled kernels
    agents = sorted(set(TIMING_AGENTS) | set(THROUGHPUT_AGENTS))
    print(f"{grid.name} {grid.height}x{grid.width}, {grid.num_free} free cells, "
          f"{args.steps} steps, median of {args.seeds} seeds")  # fmt: skip
    print(
        f"{'agents':>6} | {'pibt ms/step':>12} {'(max)':>8} {'greedy ms/step':>14} {'ratio':>6} | "
        f"{'pibt thr':>8} {'greedy thr':>10} {'ratio':>6} | {'paper PRIMAL2':>13} {'PBS':>5}"
    )
    for n in agents:
        runs = {
            name: np.array([episode(grid, cfg, n, args.steps, s) for s in range(args.seeds)])
            for name, cfg in (("pibt", pibt), ("greedy", greedy))
        }
        p_ms, p_max, p_thr = np.median(runs["pibt"], axis=0)
        g_ms, _, g_thr = np.median(runs["greedy"], axis=0)
        primal2, pbs = PAPER.get(n, ("", ""))
        timing = (
            f"{p_ms:12.3f} {p_max:8.2f} {g_ms:14.3f} {p_ms / g_ms:6.2f}"
            if n in TIMING_AGENTS
            else ""
        )
        thr = (
            f"{p_thr:8.3f} {g_thr:10.3f} {p_thr / max(g_thr, 1e-9):6.2f}"
            if n in THROUGHPUT_AGENTS
            else ""
        )
        print(f"{n:6d} | {timing:>44} | {thr:>26} | {primal2:>13} {pbs:>5}")


if __name__ == "__main__":
    main()
