"""Running a planner on scenarios, in parallel on Ray, into a resumable ``results.jsonl``.

Each scenario is one task (:func:`evaluate_scenario`): build its environment, play one episode
(:func:`primal2.planners.episode.run_episode`, with the planner's time limit per planning call),
score it (:mod:`primal2.eval.metrics`) and, for a centralized planner in one-shot mode that
failed, play the 95 % subsets. Tasks run on Ray workers (``ray.enabled``: a local cluster of
``ray.num_cpus`` CPUs, or the cluster at ``ray.address``; :func:`primal2.parallel.task_map`), or
one after another in this process. A worker receives the scenario and an :class:`EvalJob`, the
typed configs it needs.

``results.jsonl`` gets one JSON object per finished scenario, appended as it finishes::

    {"version": 1, "scenario": HASH, "agent": KEY, "label": "pibt", "planner": "pibt",
     "centralized": false, "params": {"suite", "cell", "index", "world", "map", "map_type",
     "mode", "num_agents", "max_steps", "seed", "size", "density", "corridor_length"},
     "metrics": {EpisodeScore fields, "subset_runs"}, "timings": {"setup_seconds",
     "episode_seconds", "mean_step_seconds", "max_step_seconds"}, "world": {"digest",
     "height", "width", "obstacle_fraction"}, "episode": "episodes/.../000-HASH.mcap" | null,
     "rerun": "episodes/.../000-HASH.rrd" | null, "planner_cfg": {...}}

``agent`` is the content hash of what decides the planner's behaviour (its label, its config, and
the observation and conventions configs). A rerun into the same file skips every scenario with a
record of the same ``agent``, so a crashed or interrupted run resumes where it stopped; a
half-written last line (a crash mid-write) is dropped.

Saved episodes (``suite.save_episodes``: the first k scenarios of each cell) are written by the
worker to a temporary file and returned as bytes, with a rerun recording (``.rrd``) unless
``record.rerun=false``; the driver writes them under ``episodes/LABEL/CELL/`` beside the results,
so remote workers need no shared file system.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from primal2.data.episode_file import read_episode, write_rollout
from primal2.env.config import (
    ConventionsConfig,
    EnvConfig,
    Mode,
    ObservationConfig,
    RewardConfig,
)
from primal2.env.environment import Environment
from primal2.env.factory import world_meta
from primal2.errors import ConfigError
from primal2.eval.config import SuiteConfig
from primal2.eval.metrics import EpisodeScore, agent_subsets, score_result
from primal2.eval.scenarios import Scenario, build_env, env_config, env_digest
from primal2.parallel import RayConfig, ray_session, task_map
from primal2.plain import plain
from primal2.planners.base import Planner, make_planner
from primal2.planners.config import PlannerConfig
from primal2.planners.episode import run_episode
from primal2.progress import Progress
from primal2.viz.config import VizConfig

RESULTS_NAME = "results.jsonl"
RECORD_VERSION = 1


# ----------------------------------------------------------------------------------- jobs
@dataclass
class EvalJob:
    """What a worker needs to play scenarios: the planner and its view of the world, and the
    rules of the metrics and of saved episodes (it travels to Ray workers as it is)."""

    label: str
    """the planner's name in results and reports"""
    planner: PlannerConfig
    """who acts"""
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    """the observation channels the planner sees"""
    conventions: ConventionsConfig = field(default_factory=ConventionsConfig)
    """the corridor conventions of the valid-action masks"""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """the reward constants"""
    distance_cache_mb: int = EnvConfig.distance_cache_mb
    """memory bound of the distance fields (env.distance_cache_mb)"""
    success_fraction: float = SuiteConfig.success_fraction
    """one-shot: the share of the team that must arrive for the relaxed success metric"""
    subsets: int = SuiteConfig.subsets
    """one-shot, centralized planners: team subsets tried for the relaxed success metric"""
    rerun: bool = False
    """saved episodes get a rerun recording (.rrd) too"""
    viz: VizConfig = field(default_factory=VizConfig)
    """what those recordings show"""


def agent_key(job: EvalJob) -> str:
    """16 hex digits identifying what decides a planner's behaviour (label, planner config
    without :meth:`PlannerConfig.unused` keys, observation and conventions)."""
    unused = job.planner.unused()
    d = {
        "planner": {k: v for k, v in plain(job.planner).items() if k not in unused},
        "observation": plain(job.observation),
        "conventions": plain(job.conventions),
        "label": job.label,
    }
    text = json.dumps(d, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


_PLANNERS: dict[str, Planner] = {}

#: Torch threads of a planner on a Ray worker, which holds one CPU: with more, the workers that
#: plan at once on one machine oversubscribe its cores (on a loaded 2-core machine two workers
#: of 2 threads each took 2.4 s per 4-agent step, against 13 ms with 1 thread each).
WORKER_THREADS = 1


def _planner(job: EvalJob, threads: int | None = None) -> Planner:
    """The job's planner, built once per process (``reset`` prepares it for each episode);
    ``threads`` caps a learned planner's ``planner.threads``."""
    cfg = job.planner
    if threads is not None and getattr(cfg, "threads", threads) > threads:
        cfg = dataclasses.replace(cfg, threads=threads)
    key = json.dumps(plain(cfg), sort_keys=True)
    if key not in _PLANNERS:
        _PLANNERS.clear()
        _PLANNERS[key] = make_planner(cfg)
    return _PLANNERS[key]


def _subset_env(env: Environment, agents: np.ndarray) -> Environment:
    """The scenario with only ``agents`` (the others removed from the map)."""
    env.reset()
    s = env.state
    return Environment(
        env.grid,
        num_agents=len(agents),
        mode=env.mode,
        max_steps=env.max_steps,
        seed=env.seed,
        starts=s.positions[agents],
        goals=s.goals[agents],
        observation=env.observation_cfg,
        conventions=env.conventions,
        rewards=env.rewards,
        corridor_placement=False,
        new_goal_distance=env.goal_sequences.new_goal_distance,
    )


def evaluate_scenario(
    scenario: Scenario, job: EvalJob, save_episode: bool = False, threads: int | None = None
) -> tuple[dict, dict[str, bytes]]:
    """Play one scenario (on a worker or in this process).

    Args:
        scenario: the task.
        job: the planner and the rules.
        save_episode: also return the episode file's bytes (MCAP, and the rerun recording
            when ``job.rerun``).
        threads: at most this many torch threads for a learned planner (a Ray worker's
            :data:`WORKER_THREADS`); None: ``planner.threads`` as configured.

    Returns:
        ``(record, files)``: the results record (``episode`` still None) and, when
        ``save_episode``, ``{".mcap": bytes, ".rrd": bytes}``.

    Raises:
        ConfigError: a materialized scenario whose world this package no longer builds alike.
        KeyboardInterrupt: Ctrl-C during the episode (nothing is recorded).
    """
    planner = _planner(job, threads)
    t0 = time.perf_counter()
    env = build_env(scenario, job.observation, job.conventions, job.rewards, job.distance_cache_mb)
    digest = env_digest(env)
    if scenario.extra.get("digest") not in (None, digest):
        raise ConfigError(
            f"scenario {scenario.hash} ({scenario.cell} #{scenario.index}): the world, starts "
            f"and goals built here (digest {digest}) differ from the file's "
            f"({scenario.extra['digest']}); the generator has changed since it was written"
        )
    setup = time.perf_counter() - t0

    files: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory(prefix="primal2-eval-") as scratch:
        mcap = Path(scratch) / "episode.mcap"
        t1 = time.perf_counter()
        if save_episode:
            meta = {
                "planner": job.label,
                **world_meta(env, env_config(scenario)),
                "new_goal_distance": env.goal_sequences.new_goal_distance,
                "scenario": scenario.hash,
                "suite": scenario.suite,
            }
            result = write_rollout(mcap, env, planner, meta)
        else:
            result = run_episode(env, planner)
        episode_seconds = time.perf_counter() - t1
        if result.interrupted:
            raise KeyboardInterrupt
        score = score_result(env, result, job.success_fraction)
        subset_runs = relaxed_success(planner, env, score, job.success_fraction, job.subsets)
        if save_episode:
            files[".mcap"] = mcap.read_bytes()
            if job.rerun:
                from primal2.viz.rerun_log import log_episode

                rrd = log_episode(
                    read_episode(mcap), mcap.with_suffix(".rrd"), job.viz, result.step_seconds
                )
                files[".rrd"] = rrd.read_bytes()
    record = {
        "version": RECORD_VERSION,
        "scenario": scenario.hash,
        "agent": agent_key(job),
        "label": job.label,
        "planner": job.planner.name,
        "centralized": bool(planner.centralized),
        "params": scenario.params(),
        "metrics": {**score.as_dict(), "subset_runs": subset_runs},
        "timings": {
            "setup_seconds": setup,
            "episode_seconds": episode_seconds,
            "mean_step_seconds": score.mean_step_seconds,
            "max_step_seconds": score.max_step_seconds,
        },
        "world": {
            "digest": digest,
            "height": env.grid.height,
            "width": env.grid.width,
            "obstacle_fraction": round(env.grid.obstacle_fraction, 4),
        },
        "episode": None,
        "rerun": None,
        "planner_cfg": plain(job.planner),
    }
    return record, files


def relaxed_success(
    planner: Planner,
    env: Environment,
    score: EpisodeScore,
    fraction: float,
    subsets: int,
) -> int:
    """For a centralized planner in one-shot/classic mode, set ``score.success_95`` from up to
    ``subsets`` runs on random ``fraction`` subsets of the team (the paper's adaptation); returns
    how many were played."""
    if not planner.centralized or env.mode == Mode.lifelong:
        return 0
    if score.success:
        score.success_95 = True
        return 0
    teams = agent_subsets(env.num_agents, fraction, subsets, env.seed)
    if len(teams) == 1 and teams[0].size == env.num_agents:
        score.success_95 = False  # the subset is the whole team, already played
        return 0
    runs = 0
    score.success_95 = False
    for agents in teams:
        sub = _subset_env(env, agents)
        result = run_episode(sub, planner)
        runs += 1
        if result.interrupted:
            raise KeyboardInterrupt
        if score_result(sub, result).success:
            score.success_95 = True
            break
    return runs


# ----------------------------------------------------------------------------------- results
class ResultsFile:
    """The append-only ``results.jsonl`` of a run dir (see the module docstring)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def load(self, repair: bool = False) -> list[dict]:
        """The records; a half-written last line is skipped (and, with ``repair``, cut off so
        that the next record starts on a line of its own).

        Raises:
            ConfigError: a corrupt line other than the last, naming the file and line.
        """
        if not self.path.is_file():
            return []
        raw = self.path.read_bytes()
        lines = raw.split(b"\n")
        records: list[dict] = []
        keep = 0  # bytes of whole, valid lines
        for i, line in enumerate(lines):
            last = i == len(lines) - 1
            if line.strip():
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError:
                    if not last:
                        raise ConfigError(f"{self.path}:{i + 1}: corrupt results line") from None
                    break
            if not last:
                keep += len(line) + 1
            elif line.strip():  # a valid last line without its newline
                keep += len(line)
        if repair and raw and (keep != len(raw) or not raw.endswith(b"\n")):
            with open(self.path, "r+b") as f:
                f.truncate(keep)
                if keep and not raw[:keep].endswith(b"\n"):
                    f.seek(keep)
                    f.write(b"\n")
        return records

    def append(self, record: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps(record, separators=(",", ":")) + "\n")
            f.flush()


@dataclass
class RunSummary:
    """What :func:`run_scenarios` did."""

    label: str
    scenarios: int
    skipped: int = 0
    ran: int = 0
    timeouts: int = 0
    seconds: float = 0.0
    workers: int = 1
    results: str = ""
    records: list[dict] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict:
        return {
            "label": self.label,
            "scenarios": self.scenarios,
            "skipped": self.skipped,
            "ran": self.ran,
            "timeouts": self.timeouts,
            "seconds": round(self.seconds, 3),
            "workers": self.workers,
            "results": self.results,
        }


def episode_file(label: str, scenario: Scenario) -> str:
    """Where a saved episode goes, relative to the run dir."""
    cell = scenario.cell.replace("/", "_") or "cell"
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in label)
    return f"episodes/{safe}/{cell}/{scenario.index:03d}-{scenario.hash}.mcap"


def run_scenarios(
    scenarios: list[Scenario],
    job: EvalJob,
    out_dir: str | Path,
    ray: RayConfig,
    progress: bool = True,
    save_episodes: int = 0,
) -> RunSummary:
    """Run ``job.planner`` on every scenario not yet in ``out_dir/results.jsonl``.

    Args:
        scenarios: the tasks (duplicates by hash run once).
        job: the planner, its view of the world and the rules (:class:`EvalJob`).
        out_dir: the run dir.
        ray: where the scenarios run (``ray.enabled=false``: one after another in this process).
        progress: show the scenarios and cells done, the time left and the timeouts on stderr.
        save_episodes: save the first k scenarios of each cell (``suite.save_episodes``).

    Returns:
        :class:`RunSummary`, with this run's and the earlier records of this agent.

    Raises:
        Primal2Error: a scenario's own error (as raised on its worker).
        TaskFailed: a Ray worker that died, naming the scenario.
    """
    out_dir = Path(out_dir)
    key = agent_key(job)
    results = ResultsFile(out_dir / RESULTS_NAME)
    mine = {r["scenario"]: r for r in results.load(repair=True) if r.get("agent") == key}
    unique = list({s.hash: s for s in scenarios}.values())
    pending = [s for s in unique if s.hash not in mine]
    summary = RunSummary(
        label=job.label,
        scenarios=len(unique),
        skipped=len(unique) - len(pending),
        results=str(results.path),
    )
    t0 = time.perf_counter()
    # A cell is done when its last pending scenario is: the count of cells left is the figure
    # that tells how far a Table I sweep has come.
    left_in_cell = Counter(s.cell for s in pending)
    cells = len({s.cell for s in unique})
    cells_done = cells - len(left_in_cell)
    bar = Progress(
        total=len(pending),
        desc=f"evaluate {job.label}",
        unit="scenario",
        enabled=progress,
    )
    bar.set(cells=f"{cells_done}/{cells}")
    records = dict(mine)

    def commit(scenario: Scenario, record: dict, files: dict[str, bytes]) -> None:
        rel = episode_file(job.label, scenario)
        for suffix, data in files.items():
            path = (out_dir / rel).with_suffix(suffix)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_bytes(data)
            os.replace(tmp, path)
            record["episode" if suffix == ".mcap" else "rerun"] = str(Path(rel).with_suffix(suffix))
        results.append(record)
        records[scenario.hash] = record
        summary.ran += 1
        summary.timeouts += bool(record["metrics"]["timed_out"])
        nonlocal cells_done
        left_in_cell[scenario.cell] -= 1
        cells_done += left_in_cell[scenario.cell] == 0
        bar.update(1, cells=f"{cells_done}/{cells}", timeouts=summary.timeouts)

    tasks = [(s, s.index < save_episodes) for s in pending]
    try:
        if tasks and ray.enabled:
            summary.workers = _run_on_ray(tasks, job, ray, commit)
        else:
            for s, save in tasks:
                commit(s, *evaluate_scenario(s, job, save))
    finally:
        bar.close()
        summary.seconds = time.perf_counter() - t0
    summary.records = [records[s.hash] for s in unique if s.hash in records]
    return summary


def _evaluate_task(task: tuple[Scenario, bool], job: EvalJob) -> tuple[dict, dict[str, bytes]]:
    """One :func:`task_map` task: ``(scenario, save_episode)``, on a one-CPU worker."""
    return evaluate_scenario(task[0], job, task[1], threads=WORKER_THREADS)


def _run_on_ray(
    tasks: list[tuple[Scenario, bool]],
    job: EvalJob,
    ray: RayConfig,
    commit: Callable[[Scenario, dict, dict[str, bytes]], None],
) -> int:
    """Run :func:`evaluate_scenario` on Ray workers, committing results as they finish; returns
    the number of workers."""
    with ray_session(ray) as cpus:
        for (scenario, _save), (record, files) in task_map(
            _evaluate_task, tasks, shared=(job,), cpus=cpus
        ):
            commit(scenario, record, files)
    return cpus
