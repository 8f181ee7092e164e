"""Environment speed: agent-steps per second of a full lifelong step loop, and peak memory.

One timed step = ``env.observe()`` (all 11 PRIMAL2 channels and the goal vector, for every agent)
+ ``env.valid_actions()`` + ``env.step()`` with uniformly random valid actions. Worlds: a 163x163
maze (size 160, density 0.3, corridor length 10) and warehouse-10-20-10-2-1; teams of 8 to 2048.
Prints the median over repetitions, the split between the three calls, and the speed-up over the
original PRIMAL2 environment (740 agent-steps/s at 128 agents on an 83x83 maze, measured with the
same loop; see REFERENCE.md). The peak RSS is that of this process, whose largest runs are the
2048-agent ones. Wall-clock and CPU-time rates are both printed: on a shared machine the first
depends on the load, and multi-threaded kernels suffer most. A second table gives the cost of the
valid-action masks with the corridor rule's deadlock exception (the default) against the
original's rule, on the same states.

    python benchmarks/bench_env.py [--quick] [--threads N]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from primal2.env import observation
from primal2.env.config import ConventionsConfig
from primal2.env.conventions import valid_actions
from primal2.env.environment import Environment
from primal2.world.maze import generate_maze
from primal2.world.warehouse import generate_warehouse

ORIGINAL_AGENT_STEPS_PER_S = 740.0
TEAMS = (8, 128, 1024, 2048)


def bench(grid, n: int, steps: int, reps: int, seed: int = 0) -> dict:
    env = Environment(grid, n, seed=seed, max_steps=10**9)
    rng = np.random.default_rng(seed)
    env.warm_up()
    env.observe()  # compiled kernels and the first distance fields
    rates, cpu_rates, parts = [], [], np.zeros(3)
    for _ in range(reps):
        t_obs = t_valid = t_step = 0.0
        cpu0 = time.process_time()
        for _ in range(steps):
            t0 = time.perf_counter()
            env.observe()
            t1 = time.perf_counter()
            mask = env.valid_actions()
            t2 = time.perf_counter()
            env.step((rng.random(mask.shape) * mask + mask).argmax(axis=1))
            t3 = time.perf_counter()
            t_obs += t1 - t0
            t_valid += t2 - t1
            t_step += t3 - t2
        total = t_obs + t_valid + t_step
        rates.append(n * steps / total)
        cpu_rates.append(n * steps / (time.process_time() - cpu0))
        parts += np.array([t_obs, t_valid, t_step]) / steps
    return {
        "rate": float(np.median(rates)),
        "cpu_rate": float(np.median(cpu_rates)),
        "ms": parts / reps * 1e3,
        "goals": env.stats.goals_reached,
    }


def masks_cost(grid, n: int, steps: int, calls: int, seed: int = 0) -> tuple[float, float]:
    """Median ms of ``valid_actions`` under the original's rule and under the default one."""
    env = Environment(grid, n, seed=seed, max_steps=10**9)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        mask = env.valid_actions()
        env.step((rng.random(mask.shape) * mask + mask).argmax(axis=1))
    blocking = env.blocking()
    out = []
    for rule in (ConventionsConfig(reverse_in_deadlock=False), ConventionsConfig()):
        valid_actions(env.grid, env.state, rule, blocking=blocking)  # compile
        times = []
        for _ in range(calls):
            t0 = time.perf_counter()
            valid_actions(env.grid, env.state, rule, blocking=blocking)
            times.append(time.perf_counter() - t0)
        out.append(float(np.median(times)) * 1e3)
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repetitions")
    ap.add_argument(
        "--threads",
        type=int,
        default=None,
        help="threads that render teams of 256+ agents (default: NUMBA_NUM_THREADS if set, else 1)",
    )
    args = ap.parse_args()
    if args.threads:
        observation.RENDER_THREADS = args.threads
    steps, reps = (5, 3) if args.quick else (20, 7)
    worlds = {
        "maze-160-0.3-10": generate_maze(160, 0.3, 10, seed=0),
        "warehouse-10-20-10-2-1": generate_warehouse(),
    }
    print(
        f"lifelong, observe + valid_actions + step, random valid actions; median of {reps} x "
        f"{steps} steps; render threads for 256+ agents: {observation.RENDER_THREADS}"
    )
    head = (
        f"{'world':<24} {'agents':>6} {'agent-steps/s':>14} {'vs 740':>8} {'per CPU-s':>10} "
        f"{'observe ms':>11} {'valid ms':>9} {'step ms':>8}"
    )
    print(head)
    print("-" * len(head))
    for name, grid in worlds.items():
        for n in TEAMS:
            r = bench(grid, n, steps, reps)
            obs, valid, step = r["ms"]
            print(
                f"{name:<24} {n:>6} {r['rate']:>14,.0f} "
                f"{r['rate'] / ORIGINAL_AGENT_STEPS_PER_S:>7.0f}x {r['cpu_rate']:>10,.0f} "
                f"{obs:>11.2f} {valid:>9.2f} {step:>8.2f}"
            )
    print()
    print("valid_actions with the deadlock exception (the default) against the original's rule,")
    print(f"the same states, after {steps} random valid steps; median of {5 * reps} calls")
    head = f"{'world':<24} {'agents':>6} {'original ms':>12} {'default ms':>11} {'ratio':>6}"
    print(head)
    print("-" * len(head))
    for name, grid in worlds.items():
        for n in TEAMS:
            original, default = masks_cost(grid, n, steps, 5 * reps)
            print(
                f"{name:<24} {n:>6} {original:>12.3f} {default:>11.3f} {default / original:>5.1f}x"
            )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
    print(f"peak RSS: {peak:,.0f} MiB (goal <= 2048 MiB)")
    print("goal: >= 100,000 agent-steps/s at 1024 agents")
    print(
        "agent-steps/s: per wall-clock second; per CPU-s: per second of CPU time summed over "
        "threads (the figure a busy, shared machine distorts least)"
    )


if __name__ == "__main__":
    main()
