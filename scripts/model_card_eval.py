"""The figures of the model card (primal2/models/README.md): lifelong throughput on the warehouse
and on generated mazes, the valid rate, and one-shot success, beside the baselines.

Every figure is a ``task=rollout`` episode composed from the project's configs, exactly as

    python -m primal2 task=rollout record.mcap=false record.rerun=false OVERRIDES...

would run it (one process here, so the network and the numba kernels load once). Each row of the
output is one episode's summary JSON line plus the ``cell`` and ``label`` it belongs to; the
table at the end gives per-cell means over the seeds.

    python scripts/model_card_eval.py --out results.jsonl [--seeds 3 | --seeds 10-13,20-23]
        [--only warehouse,maze,oneshot]
        [--lifelong PATH.pt] [--oneshot PATH.pt] [--primal1 PATH.pt] [--baselines]
        [--labels 'pibt,odrmstar eps=3']
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir

from primal2.env.config import Mode
from primal2.eval.suites import paper_episode_length
from primal2.world.maze import maze_side
from primal2.world.warehouse import generate_warehouse

ROOT = Path(__file__).resolve().parent.parent
QUIET = ["task=rollout", "record.mcap=false", "record.rerun=false", "task.quiet=true"]
MAZE_SIZE = 40
MAZE = ["env=maze", f"env.size={MAZE_SIZE}", "env.density=0.3", "env.corridor_length=10"]
# The paper's episode lengths (Sec. VI-B, primal2.eval.suites) for the worlds' longer sides.
MAZE_STEPS = paper_episode_length(Mode.lifelong, maze_side(MAZE_SIZE))
MAZE_ONESHOT_STEPS = paper_episode_length(Mode.oneshot, maze_side(MAZE_SIZE))
WAREHOUSE_STEPS = paper_episode_length(Mode.lifelong, max(generate_warehouse().shape))
# PRIMAL (v1) under its own rules (+experiment=primal1): no corridor conventions.
PRIMAL1 = [
    "planner=primal",
    "conventions.corridor_blocking=false",
    "conventions.no_reversing=false",
]


def rollout(overrides: list[str]) -> dict:
    from primal2.config import to_config
    from primal2.tasks import rollout as task

    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "conf")):
        cfg = to_config(compose("config", overrides=[*QUIET, *overrides]))
    return task.run(cfg)


def runs(args) -> list[tuple[str, str, list[str]]]:
    """``(cell, label, overrides)`` of every episode."""
    life = ["planner=primal2", f"planner.checkpoint={args.lifelong or 'lifelong'}"]
    one = ["planner=primal2_oneshot", f"planner.checkpoint={args.oneshot or 'oneshot'}"]
    shield = "planner.shield=pibt"
    original = "conventions.reverse_in_deadlock=false"  # the original's rule: never reverse
    held = ["planner=pibt", "planner.conventions=true"]  # PIBT among the valid actions only
    out = []
    only = set(args.only.split(","))

    def add(cell: str, label: str, world: list[str], *planner: str) -> None:
        out.append((cell, label, [*world, *planner]))

    for seed in args.seeds:
        s = f"env.seed={seed}"
        if "warehouse" in only:
            for n in (128, 512):
                wh = ["env=warehouse", f"env.num_agents={n}", f"env.max_steps={WAREHOUSE_STEPS}", s]
                cell = f"warehouse n={n}"
                add(cell, "primal2", wh, *life)
                add(cell, "primal2 unmasked", wh, *life, "planner.mask_invalid=false")
                add(cell, "primal2 + shield", wh, *life, shield)
                add(cell, "primal2 (original's rule)", wh, *life, original)
                if args.primal1:
                    add(cell, "primal1", wh, *PRIMAL1, f"planner.checkpoint={args.primal1}")
                if args.baselines:
                    add(cell, "pibt", wh, "planner=pibt")
                    add(cell, "pibt + conventions", wh, *held)
                    add(cell, "pibt + conventions (original's rule)", wh, *held, original)
        if "maze" in only:
            for n in (8, 16, 32):
                mz = [*MAZE, f"env.num_agents={n}", f"env.max_steps={MAZE_STEPS}", s]
                cell = f"maze-40 n={n}"
                add(cell, "primal2", mz, *life)
                add(cell, "primal2 unmasked", mz, *life, "planner.mask_invalid=false")
                add(cell, "primal2 + shield", mz, *life, shield)
                add(cell, "primal2 (original's rule)", mz, *life, original)
                if args.baselines:
                    add(cell, "pibt", mz, "planner=pibt")
                    add(cell, "pibt + conventions", mz, *held)
                    odrm = ["planner=odrmstar", "planner.inflation=3", "planner.time_limit=10"]
                    add(cell, "odrmstar eps=3", mz, *odrm)
        if "oneshot" in only:
            os_ = [
                *MAZE,
                "env.num_agents=64",
                "env.mode=oneshot",
                f"env.max_steps={MAZE_ONESHOT_STEPS}",
                s,
            ]
            cell = "oneshot maze-40 n=64"
            add(cell, "primal2_oneshot", os_, *one)
            add(cell, "primal2_oneshot + shield", os_, *one, shield)
            if args.baselines:
                odrm = ["planner=odrmstar", "planner.inflation=10", "planner.time_limit=60"]
                add(cell, "odrmstar eps=10", os_, *odrm)
                add(cell, "cbsh", os_, "planner=cbsh", "planner.time_limit=60")
    return out


def seed_list(text: str) -> list[int]:
    """``"3"``: seeds 0, 1, 2; ``"10-13,20"``: seeds 10, 11, 12, 13 and 20."""
    if text.isdigit():
        return list(range(int(text)))
    seeds = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        try:
            seeds.extend(range(int(lo), int(hi or lo) + 1))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"--seeds {text!r}: expected a count or seeds and ranges such as 10-13,20"
            ) from None
    return seeds


def table(rows: list[dict]) -> str:
    cells: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        cells.setdefault((r["cell"], r["label"]), []).append(r)
    lines = [
        "| cell | planner | episodes | throughput | success | valid rate | collisions | ms/step |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (cell, label), rs in cells.items():

        def mean(key, rs=rs):
            vals = [r[key] for r in rs if r.get(key) is not None]
            return statistics.fmean(vals) if vals else None

        ok = [r["success"] for r in rs if r["success"] is not None]
        success = f"{sum(ok)}/{len(ok)}" if ok else "-"
        valid = mean("valid_rate")
        lines.append(
            f"| {cell} | {label} | {len(rs)} | {mean('throughput'):.3f} | {success} | "
            f"{'-' if valid is None else f'{valid:.4f}'} | {mean('collisions'):.0f} | "
            f"{mean('mean_step_seconds') * 1e3:.1f} |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="JSON lines, appended (resumable)")
    p.add_argument(
        "--seeds", type=seed_list, default="3", help="a count (0..N-1) or a list: 10-13,20-23"
    )
    p.add_argument("--only", default="warehouse,maze,oneshot")
    p.add_argument("--lifelong", help="checkpoint (default: the shipped lifelong model)")
    p.add_argument("--oneshot", help="checkpoint (default: the shipped one-shot model)")
    p.add_argument("--primal1", help="a checkpoint trained with +experiment=primal1")
    p.add_argument("--baselines", action="store_true", help="also PIBT, ODrM*, CBSH-RCT")
    p.add_argument("--labels", help="only the runs whose label is one of these (comma-separated)")
    args = p.parse_args()
    done = set()
    rows = []
    if args.out.exists():
        for line in args.out.read_text().splitlines():
            r = json.loads(line)
            rows.append(r)
            done.add((r["cell"], r["label"], r["seed"]))
    for cell, label, overrides in runs(args):
        if args.labels and label not in args.labels.split(","):
            continue
        seed = int(next(o for o in overrides if o.startswith("env.seed=")).split("=")[1])
        if (cell, label, seed) in done:
            continue
        r = {"cell": cell, "label": label, **rollout(overrides)}
        rows.append(r)
        with args.out.open("a") as f:
            f.write(json.dumps(r) + "\n")
        print(
            f"{cell:<22} {label:<26} seed {seed}: throughput {r['throughput']:.3f}", file=sys.stderr
        )
    print(table(rows))


if __name__ == "__main__":
    main()
