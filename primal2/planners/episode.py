"""Running one episode of one planner: the loop every task shares (rollout, record, evaluate)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from primal2.env.environment import Environment
from primal2.kernels import compile_seconds
from primal2.planners.base import Planner
from primal2.progress import Progress


@dataclass
class EpisodeResult:
    """What :func:`run_episode` measured.

    Attributes:
        metrics: ``Environment.metrics()`` at the end (throughput, success, makespan, ...).
        step_seconds: planning time of every step, in seconds (without the time spent compiling
            numba kernels on a first run: see ``compile_seconds``).
        timed_out: a planning call took longer than the planner's time limit.
        failed: the planner proved its instance unsolvable and stopped.
        interrupted: the run was stopped by Ctrl-C.
        valid_rate: fraction of active agents' actions that were valid under the conventions
            (only when ``track_valid``).
        compile_seconds: time the planning steps spent compiling numba kernels (0 once they are
            in the cache).
    """

    metrics: dict
    step_seconds: list[float] = field(default_factory=list)
    timed_out: bool = False
    failed: bool = False
    interrupted: bool = False
    valid_rate: float | None = None
    compile_seconds: float = 0.0

    @property
    def mean_step_seconds(self) -> float:
        return float(np.mean(self.step_seconds)) if self.step_seconds else 0.0

    @property
    def max_step_seconds(self) -> float:
        return float(np.max(self.step_seconds)) if self.step_seconds else 0.0


StepCallback = Callable[[Environment, "np.ndarray | None", np.ndarray], None]


def run_episode(
    env: Environment,
    planner: Planner,
    time_limit: float | None = None,
    on_step: StepCallback | None = None,
    track_valid: bool = False,
    progress: Progress | None = None,
) -> EpisodeResult:
    """Reset ``env``, then step ``planner`` until the episode ends.

    Args:
        env: the environment (reset here).
        planner: the planner (reset here).
        time_limit: seconds per planning call; a call over it ends the episode as timed out,
            counting throughput up to that point (the paper's rule). Default: the planner's
            ``time_limit`` config.
        on_step: called as ``on_step(env, actions, reached)`` after the reset (``actions`` None)
            and after every step, e.g. to write the episode file.
        track_valid: also measure the valid rate of the planner's actions.
        progress: advanced by one per step, with the goals reached so far, the goals per step
            and the planning milliseconds of the last step (the caller sets its total, e.g.
            ``env.max_steps``).

    Returns:
        :class:`EpisodeResult`. Ctrl-C ends the loop early with ``interrupted`` set; the caller
        finishes its files.
    """
    env.reset()
    env.warm_up()
    planner.reset(env)
    if time_limit is None:
        time_limit = planner.cfg.time_limit
    result = EpisodeResult(metrics={})
    valid_hits = valid_total = 0
    goals = 0
    if on_step is not None:
        on_step(env, None, np.zeros(env.num_agents, dtype=bool))
    try:
        while not env.done:
            mask = env.valid_actions() if track_valid else None
            c0 = compile_seconds()
            t0 = time.perf_counter()
            actions = planner.act(env, time_limit)
            compiling = compile_seconds() - c0
            result.compile_seconds += compiling
            # A first run compiles kernels inside the first steps: that is not planning time.
            dt = max(time.perf_counter() - t0 - compiling, 0.0)
            result.step_seconds.append(dt)
            if planner.last_info.get("timed_out") or dt > time_limit:
                result.timed_out = True
                break
            if planner.last_info.get("failed"):
                result.failed = True
                break
            actions = env.check_actions(actions)
            if mask is not None:
                act = env.state.active
                valid_hits += int(mask[np.flatnonzero(act), actions[act]].sum())
                valid_total += int(act.sum())
            res = env.step(actions)
            if on_step is not None:
                on_step(env, actions, res.reached)
            if progress is not None:
                goals += int(res.reached.sum())
                progress.update(
                    1, goals=goals, goals_per_step=goals / env.state.t, ms_per_step=dt * 1e3
                )
    except KeyboardInterrupt:
        result.interrupted = True
    result.metrics = env.metrics()
    if track_valid:
        result.valid_rate = valid_hits / valid_total if valid_total else 1.0
    return result
