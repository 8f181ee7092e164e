"""Evaluation harness speed: suite expansion, scenario set-up, harness overhead, Ray speed-up.

Prints medians over repeats, and ratios against a baseline measured in the same process:

- expanding ``paper_lifelong`` (8100 scenarios) and ``movingai``;
- building a scenario's environment with a cold world vs the per-process world cache;
- one scenario through :func:`primal2.eval.runner.evaluate_scenario` vs a bare
  :func:`primal2.planners.episode.run_episode` of the same environment (the harness's overhead);
- a batch of scenarios in this process vs on a local Ray cluster (``--workers``; Ray start-up
  reported apart);
- the report (tables and plots) of the batch's records.

Usage: ``python benchmarks/bench_suite.py [--quick] [--planner pibt] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

from primal2.config import Config, to_config
from primal2.eval import scenarios as scenario_mod
from primal2.eval.report import write_report
from primal2.eval.runner import _planner, evaluate_scenario, run_scenarios
from primal2.eval.scenarios import build_env
from primal2.eval.suites import expand_suite
from primal2.parallel import ray_session
from primal2.planners.episode import run_episode
from primal2.tasks.evaluate import evaluation_job

CONF = Path(__file__).resolve().parents[1] / "conf"
MOVINGAI = Path(__file__).resolve().parents[2] / "shared" / "movingai"


def cfg_of(*overrides: str) -> Config:
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        return to_config(compose("config", overrides=["task=evaluate", *overrides]))


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and scenarios")
    ap.add_argument("--planner", default="pibt")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    repeats = 3 if args.quick else 5
    batch = 6 if args.quick else 16

    # -------------------------------------------------------------------------- expansion
    cfg = cfg_of("suite=paper_lifelong")
    t = median_time(lambda: expand_suite(cfg.suite, cfg.env), repeats)
    n = len(expand_suite(cfg.suite, cfg.env))
    print(f"expand paper_lifelong: {n} scenarios in {t * 1e3:.0f} ms ({t / n * 1e6:.0f} us each)")
    if MOVINGAI.is_dir():
        mcfg = cfg_of("suite=movingai", f"suite.maps_dir={MOVINGAI}")
        t = median_time(lambda: expand_suite(mcfg.suite, mcfg.env), repeats)
        n = len(expand_suite(mcfg.suite, mcfg.env))
        print(f"expand movingai: {n} scenarios in {t * 1e3:.0f} ms")

    # -------------------------------------------------------------------------- set-up
    world = cfg_of(
        "suite=smoke",
        "suite.sizes=[80]",
        "suite.team_sizes=[256]",
        "env.density=0.3",
        "env.corridor_length=10",
        "suite.scenarios_per_cell=1",
    )
    (big,) = expand_suite(world.suite, world.env)
    view = (world.observation, world.conventions, world.rewards)

    def cold():
        scenario_mod._GRIDS.clear()
        build_env(big, *view)

    cold_t = median_time(cold, repeats)
    build_env(big, *view)
    warm_t = median_time(lambda: build_env(big, *view), repeats)
    print(
        f"build env (maze 83x83, 256 agents): cold {cold_t * 1e3:.1f} ms, cached world "
        f"{warm_t * 1e3:.1f} ms (cold / cached = {cold_t / warm_t:.1f}x)"
    )

    # -------------------------------------------------------------------------- overhead
    run = cfg_of(
        "suite=smoke",
        f"planner={args.planner}",
        "suite.sizes=[80]",
        "suite.team_sizes=[128]",
        f"suite.scenarios_per_cell={batch}",
        "suite.max_steps=192",
        "record.rerun=false",
        "ray.enabled=false",
    )
    sc = expand_suite(run.suite, run.env)
    job = evaluation_job(run)
    planner = _planner(job)
    evaluate_scenario(sc[0], job)  # compile and cache

    def bare():
        run_episode(build_env(sc[0], job.observation, job.conventions, job.rewards), planner)

    bare_t = median_time(bare, repeats)
    harness_t = median_time(lambda: evaluate_scenario(sc[0], job), repeats)
    saved_t = median_time(lambda: evaluate_scenario(sc[0], job, save_episode=True), repeats)
    print(
        f"one scenario ({args.planner}, 128 agents on 83x83, 192 steps): bare episode {bare_t * 1e3:.1f} ms, "
        f"harness {harness_t * 1e3:.1f} ms ({harness_t / bare_t:.2f}x), "
        f"with the MCAP episode {saved_t * 1e3:.1f} ms ({saved_t / bare_t:.2f}x)"
    )

    # -------------------------------------------------------------------------- parallel
    with tempfile.TemporaryDirectory() as tmp:
        # both sides time a second pass over the batch (imports and kernels already loaded)
        run_scenarios(sc, job, Path(tmp) / "serial-warm", run.ray, progress=False)
        t0 = time.perf_counter()
        serial = run_scenarios(sc, job, Path(tmp) / "serial", run.ray, progress=False)
        serial_t = time.perf_counter() - t0
        rcfg = cfg_of(
            "suite=smoke",
            f"planner={args.planner}",
            "suite.sizes=[80]",
            "suite.team_sizes=[128]",
            f"suite.scenarios_per_cell={batch}",
            "suite.max_steps=192",
            "ray.enabled=true",
            f"ray.num_cpus={args.workers}",
        )
        import ray

        rjob = evaluation_job(rcfg)
        t0 = time.perf_counter()
        with ray_session(rcfg.ray):
            start_t = time.perf_counter() - t0
            # a first batch warms the workers (imports, compiled kernels), a second is timed
            run_scenarios(sc, rjob, Path(tmp) / "warm", rcfg.ray, progress=False)
            t0 = time.perf_counter()
            par = run_scenarios(sc, rjob, Path(tmp) / "ray", rcfg.ray, progress=False)
            ray_t = time.perf_counter() - t0
        assert not ray.is_initialized()
        print(
            f"{len(sc)} scenarios: this process {serial_t:.2f} s, Ray x{par.workers} "
            f"{ray_t:.2f} s warm (speed-up {serial_t / ray_t:.2f}x); Ray start-up {start_t:.1f} s"
        )
        rep_t = median_time(
            lambda: write_report(Path(tmp) / "serial", serial.records, plots=False), repeats
        )
        plot_t = median_time(lambda: write_report(Path(tmp) / "serial", serial.records), 1)
        print(
            f"report of {len(serial.records)} records: tables {rep_t * 1e3:.0f} ms, "
            f"with plots {plot_t * 1e3:.0f} ms"
        )


if __name__ == "__main__":
    main()
