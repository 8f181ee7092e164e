"""``task=rollout``: one episode of one planner, written to ``episode.mcap``, with a summary line.

The LAST stdout line is one JSON object with at least: ``planner``, ``mode``, ``map``,
``num_agents``, ``steps``, ``goals_reached``, ``throughput``, ``success``, ``makespan``,
``sum_of_costs``, ``mean_step_seconds``, ``max_step_seconds`` (planning time, without the time
a first run spends compiling numba kernels: ``compile_seconds``, 0 once they are cached),
``episode`` (the MCAP path), and ``rrd`` (the rerun recording written beside it unless
``record.rerun=false``). Progress (steps, goals, goals per step) goes to stderr unless
``task.progress=false``.

``goals_reached`` counts arrivals in lifelong and one-shot mode; in classic mode it is the number
of agents on their goals at the end (at most ``num_agents``, all of them when ``success``), and
``throughput`` is ``goals_reached / steps`` in every mode.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from primal2.config import Config
from primal2.data.episode_file import read_episode, write_rollout
from primal2.env.environment import Environment
from primal2.env.factory import make_env, world_meta
from primal2.errors import ConfigError
from primal2.kernels import compile_seconds
from primal2.planners.base import make_planner
from primal2.planners.episode import EpisodeResult, run_episode
from primal2.progress import Progress
from primal2.tasks.common import run_dir, task_keys
from primal2.tasks.config import RolloutTaskConfig


def summarize(
    cfg: Config, env: Environment, result: EpisodeResult, episode_path: Path | None
) -> dict:
    """The rollout summary dict (the firm contract of ``DESIGN.md``)."""
    m = result.metrics
    out = {
        "planner": cfg.planner.name,
        "mode": env.mode.value,
        "map": env.grid.name,
        "num_agents": env.num_agents,
        "steps": m["steps"],
        "goals_reached": m["goals_reached"],
        "throughput": m["throughput"],
        "success": m["success"],
        "makespan": m["makespan"],
        "sum_of_costs": m["sum_of_costs"],
        "mean_step_seconds": result.mean_step_seconds,
        "max_step_seconds": result.max_step_seconds,
        "compile_seconds": round(compile_seconds(), 3),
        "timed_out": result.timed_out,
        "failed": result.failed,
        "collisions": m["collisions"],
        "seed": env.seed,
        "obstacle_fraction": round(env.grid.obstacle_fraction, 4),
        "episode": None if episode_path is None else str(episode_path),
    }
    if result.valid_rate is not None:
        out["valid_rate"] = result.valid_rate
    if result.interrupted:
        out["interrupted"] = True
    return out


def readable(summary: dict) -> str:
    """The rollout summary for people: the world, the figures and where the files are."""
    s = summary
    lines = [
        f"{s['planner']} on {s['map']} ({s['mode']}, {s['num_agents']} agents, seed {s['seed']})",
        f"  steps {s['steps']}, goals reached {s['goals_reached']}, "
        f"throughput {s['throughput']:.3f} goals/step",
    ]
    if s["mode"] != "lifelong":
        lines.append(
            f"  success {s['success']}, makespan {s['makespan']}, sum of costs {s['sum_of_costs']}"
        )
    extra = f", valid actions {s['valid_rate']:.2%}" if "valid_rate" in s else ""
    lines.append(f"  collisions {s['collisions']}{extra}")
    lines.append(
        f"  planning {s['mean_step_seconds'] * 1e3:.1f} ms/step "
        f"(max {s['max_step_seconds'] * 1e3:.1f})"
        + (", timed out" if s["timed_out"] else "")
        + (", failed" if s["failed"] else "")
    )
    if s["episode"] is not None:
        lines.append(f"episode: {s['episode']}")
    if s.get("rrd") is not None:
        lines.append(f"rerun recording: {s['rrd']}")
        lines.append(f"  open it with: rerun {s['rrd']}")
    elif s["episode"] is not None:
        lines.append(f"  replay it with: python -m primal2 task=replay path={s['episode']}")
    return "\n".join(lines)


def check_outputs(out_dir: Path, mcap: bool, rerun: bool, overwrite: bool) -> None:
    """Refuse to write over an episode already in ``out_dir`` unless ``overwrite``.

    Raises:
        ConfigError: naming the file and the ways out.
    """
    names = [n for n, on in (("episode.mcap", mcap), ("episode.rrd", rerun)) if on]
    present = [out_dir / n for n in names if (out_dir / n).exists()]
    if present and not overwrite:
        raise ConfigError(
            f"{present[0]} exists: this rollout would replace it; choose another hydra.run.dir "
            "(or record.out_dir), or pass record.overwrite=true"
        )


#: Seconds before a rollout shows its progress: a quick one prints only its summary.
PROGRESS_DELAY = 2.0


def rollout_progress(task: RolloutTaskConfig, planner: str, env: Environment) -> Progress:
    """The rollout's progress on stderr: steps out of ``env.max_steps``, goals and goals/step."""
    return Progress(
        total=env.max_steps,
        desc=f"rollout {planner}",
        unit="step",
        enabled=task.progress,
        delay=PROGRESS_DELAY,
    )


def run(cfg: Config) -> dict:
    task = task_keys(cfg.task, RolloutTaskConfig)
    out_dir = Path(cfg.record.out_dir) if cfg.record.out_dir else run_dir()
    check_outputs(out_dir, cfg.record.mcap, cfg.record.rerun, cfg.record.overwrite)
    env = make_env(cfg.env, cfg.observation, cfg.conventions, cfg.rewards)
    planner = make_planner(cfg.planner)
    episode_path = mcap_path = None
    scratch = None
    if cfg.record.mcap or cfg.record.rerun:
        if cfg.record.mcap:
            mcap_path = episode_path = out_dir / "episode.mcap"
        else:  # the rerun recording is made from an episode file: keep that one private
            scratch = tempfile.TemporaryDirectory(prefix="primal2-rollout-")
            mcap_path = Path(scratch.name) / "episode.mcap"
        meta = {
            "planner": cfg.planner.name,
            **world_meta(env, cfg.env),
            "new_goal_distance": env.goal_sequences.new_goal_distance,
        }
        with rollout_progress(task, cfg.planner.name, env) as progress:
            result = write_rollout(
                mcap_path, env, planner, meta, track_valid=True, progress=progress
            )
    else:
        with rollout_progress(task, cfg.planner.name, env) as progress:
            result = run_episode(env, planner, track_valid=True, progress=progress)
    rrd_path = None
    if cfg.record.rerun:
        from primal2.viz.rerun_log import log_episode

        rrd_path = log_episode(
            read_episode(mcap_path), out_dir / "episode.rrd", cfg.viz, result.step_seconds
        )
    if scratch is not None:
        scratch.cleanup()
    summary = summarize(cfg, env, result, episode_path)
    summary["rrd"] = None if rrd_path is None else str(rrd_path)
    if not task.quiet:
        print(readable(summary))
    print(json.dumps(summary))
    if result.interrupted:
        raise KeyboardInterrupt
    return summary
