"""Expert datasets: recording throughput, file size, and read speed with observations rendered.

Three figures, each the median of ``--reps`` runs in this process:

1. recording throughput, in expert steps per second, of ``task=record``'s code path on the
   paper's training randomization (8 agents, 64-step episodes), in this process and on Ray with
   1 and 2 workers (Ray started once per worker count, and warmed up, before timing); ratios
   against the 1-worker run;
2. bytes per step (and per agent-step) of the episode files: the timed expert's at 8 agents, and
   PIBT's (the expert for large teams) at 8 and 256 agents;
3. read speed, in agent-step samples per second with observations and valid-action masks
   rendered, of the map-style and iterable torch datasets for the ``primal2`` and ``primal1``
   observations, with the compiled kernels on 1 thread and on all; ratio against rebuilding the
   states alone (reading, decoding and :class:`EpisodeStates`).

    python benchmarks/bench_dataset.py [--quick] [--expert odrmstar] [--reps 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numba

from primal2.config import to_config
from primal2.data.config import DatasetConfig
from primal2.data.dataset import record_dataset
from primal2.data.reader import AgentStepDataset, DatasetReader, DemonstrationDataset
from primal2.env.config import ObservationConfig, TrainingWorldsConfig
from primal2.parallel import RayConfig, ray_session
from primal2.planners.config import PlannerConfig


def expert_cfg(name: str) -> PlannerConfig:
    """The shipped ``expert=NAME`` config, typed as task=record receives it."""
    from hydra import compose, initialize

    with initialize(version_base="1.3", config_path="../conf"):
        expert = to_config(compose("config", overrides=[f"expert={name}"])).expert
    assert expert is not None
    return expert


def dataset_cfg(root: Path, name: str, episodes: int, **worlds) -> DatasetConfig:
    """A dataset of the training randomization, with ``worlds`` keys overridden."""
    return DatasetConfig(
        name=name, root=str(root), episodes=episodes, worlds=TrainingWorldsConfig(**worlds)
    )


def recording(root: Path, expert: PlannerConfig, episodes: int, reps: int) -> dict[str, float]:
    """Median expert steps/s in-process and on Ray with 1 and 2 workers."""
    out = {}
    no_ray = RayConfig(enabled=False)
    warm = dataset_cfg(root, "warm", 2)
    record_dataset(warm, expert, no_ray, progress=False)
    rates = []
    for r in range(reps):
        s = record_dataset(dataset_cfg(root, f"local{r}", episodes), expert, no_ray, False)
        rates.append(s.steps_per_second)
    out["in-process"] = statistics.median(rates)
    for workers in (1, 2):
        cfg = RayConfig(num_cpus=workers, object_store_memory=10**9)
        # One session per worker count: the recordings inside it join it, so the warm-up's
        # workers (imports, compiled kernels) serve the timed runs.
        with ray_session(cfg):
            record_dataset(dataset_cfg(root, f"warm{workers}", 2 * workers), expert, cfg, False)
            rates = []
            for r in range(reps):
                ds = dataset_cfg(root, f"ray{workers}_{r}", episodes)
                rates.append(record_dataset(ds, expert, cfg, progress=False).steps_per_second)
            out[f"ray, {workers} worker{'s' if workers > 1 else ''}"] = statistics.median(rates)
    return out


def bytes_per_step(folder: Path) -> float:
    """Mean file bytes per recorded step of a dataset folder."""
    total = sum(f.stat().st_size for f in folder.glob("*.mcap"))
    return total / sum(DatasetReader(folder).steps)


def file_sizes(root: Path, expert: PlannerConfig, episodes: int) -> dict[int, float]:
    """Bytes per step of recorded episodes at 8 and 256 agents (256 on 73x73 mazes)."""
    no_ray = RayConfig(enabled=False)
    out = {}
    for agents, sizes, densities in ((8, [10, 70], [0.2, 0.7]), (256, [70, 70], [0.2, 0.4])):
        name = f"size{agents}"
        ds = dataset_cfg(
            root,
            name,
            episodes,
            team_range=[agents, agents],
            size_range=sizes,
            density_range=densities,
        )
        record_dataset(ds, expert, no_ray, progress=False)
        out[agents] = bytes_per_step(root / name)
    return out


def reading(folder: Path, reps: int) -> dict[str, float]:
    """Median agent-step samples/s of the torch datasets, and of rebuilding states only."""
    out = {}
    reader = DatasetReader(folder)
    samples = sum(reader.steps) * 8

    def timed(fn) -> float:
        runs = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            runs.append(samples / (time.perf_counter() - t0))
        return statistics.median(runs)

    out["states only (no rendering)"] = timed(
        lambda: [reader.states(i) for i in range(len(reader))]
    )
    for name, channels in (
        ("primal2", None),
        ("primal1", ["agents", "own_goal", "others_goals", "obstacles"]),
    ):
        obs = ObservationConfig() if channels is None else ObservationConfig(channels=channels)

        def map_style(obs=obs):
            ds = DemonstrationDataset(reader, observation=obs)
            for k in range(len(ds)):
                ds[k]

        def iterable(obs=obs):
            for _ in AgentStepDataset(reader, observation=obs):
                pass

        out[f"{name}: map-style, by state"] = timed(map_style)
        out[f"{name}: iterable, by agent-step"] = timed(iterable)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes (a smoke run)")
    ap.add_argument("--expert", default="odrmstar", help="expert=NAME (default odrmstar)")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    expert = expert_cfg(args.expert)
    episodes = 6 if args.quick else 64
    with tempfile.TemporaryDirectory(prefix="bench-dataset-") as tmp:
        root = Path(tmp)
        print(f"expert={args.expert}, 8 agents, 64-step episodes, sizes 10-70, {episodes} episodes")
        print(f"numba threads in this process: {numba.get_num_threads()} (Ray workers: 1)")
        rec = recording(root, expert, episodes, args.reps)
        base = rec["ray, 1 worker"]
        print("\n1. recording throughput (median expert steps/s)")
        for k, v in rec.items():
            print(f"   {k:<24} {v:9.1f} steps/s   x{v / base:.2f} vs ray 1 worker")
        print("\n2. file size (zstd JSON, 64-step episodes)")
        sizes = {(args.expert, 8): bytes_per_step(root / "local0")}
        for agents, per_step in file_sizes(
            root, expert_cfg("pibt"), 2 if args.quick else 4
        ).items():
            sizes[("pibt", agents)] = per_step
        for (name, agents), per_step in sizes.items():
            print(
                f"   {name:>8}, {agents:>3} agents: {per_step:7.0f} bytes/step"
                f"   {per_step / agents:6.1f} bytes/agent-step"
            )
        print("\n3. read speed (median agent-step samples/s, observations + valid masks rendered)")
        for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            numba.set_num_threads(threads)
            print(f"   numba threads: {threads}")
            reads = reading(root / "local0", args.reps)
            base = reads["states only (no rendering)"]
            for k, v in reads.items():
                print(f"   {k:<34} {v:9.0f} samples/s   x{v / base:.3f} vs states only")


if __name__ == "__main__":
    main()
