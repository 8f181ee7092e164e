"""The main job's first run and a later one: ``python -m primal2`` cold, then warm.

Cold is a fresh clone's first run: an empty numba cache (``NUMBA_CACHE_DIR`` in a new temporary
folder), so every kernel the job uses compiles. Warm reruns the same command with the cache the
cold run left. Each run is a
separate process, timed from its start to its exit (wall and CPU seconds); the summary JSON
gives the seconds the steps spent compiling kernels (``compile_seconds``) and planning.

    python benchmarks/bench_first_run.py [--warm 2] [-- EXTRA OVERRIDES...]

On a machine shared with other jobs the wall times grow with its load (printed beside them):
compare CPU seconds there, or rerun when it is idle.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: The goals on the 2-core development machine, seconds of wall time.
GOALS = {"cold": 30.0, "warm": 15.0}


def run_once(caches: Path, out: Path, extra: list[str]) -> dict:
    """One ``python -m primal2`` with its caches in ``caches``: wall and CPU seconds, the
    summary's compile and planning seconds, and the machine's load average at the start."""
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = str(caches / "numba")
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "primal2", f"hydra.run.dir={out}", *extra],
        cwd=caches,  # not the checkout: the package is imported as installed
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"python -m primal2 failed:\n{proc.stderr[-3000:]}")
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    return {
        "wall_s": round(wall, 2),
        "cpu_s": round(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime, 2),
        "compile_s": summary.get("compile_seconds"),
        "planning_s": round(summary["mean_step_seconds"] * summary["steps"], 2),
        "steps": summary["steps"],
        "load": round(load, 2),
        "compile_notice": "compiling its numba kernels" in proc.stderr,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warm", type=int, default=2, help="warm runs after the cold one")
    ap.add_argument("extra", nargs="*", help="overrides for every run (after --)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="primal2-first-run-") as tmp:
        caches = Path(tmp)
        for i in range(1 + args.warm):
            kind = "cold" if i == 0 else "warm"
            row = {"run": kind, **run_once(caches, caches / f"run{i}", args.extra)}
            rows.append(row)
            print(
                f"{kind:<5} wall {row['wall_s']:6.1f} s (goal {GOALS[kind]:.0f})  "
                f"cpu {row['cpu_s']:6.1f} s  compiling {row['compile_s'] or 0:5.1f} s  "
                f"planning {row['planning_s']:5.1f} s over {row['steps']} steps  "
                f"load {row['load']:.1f}" + ("  [notice shown]" if row["compile_notice"] else ""),
                flush=True,
            )
    print(json.dumps({"cpus": os.cpu_count(), "runs": rows}))


if __name__ == "__main__":
    main()
