"""Distributed A3C with imitation (the paper's Sec. V-B), on Ray.

The learner holds the global network. ``learner.rl_workers`` RL workers and ``learner.il_workers``
imitation workers (Ray actors, one CPU each) each run an episode with the latest weights and send
back gradients; the learner applies every gradient as it arrives (asynchronously, clipped, NAdam at
the episode's learning rate) and hands the new weights to the worker's next job. A worker that dies
is restarted by Ray (``max_restarts``) and its job is given again, so training goes on.

Ray is local by default (``ray.num_cpus``), or joins ``ray.address`` so the same command scales to a
cluster. With ``ray.enabled=false`` the workers take turns in the learner's process.
"""

from __future__ import annotations

import time
from collections import defaultdict, deque
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from primal2.learn.gradients import apply_gradient
from primal2.learn.session import TrainingSession
from primal2.learn.workers import IL, RL, TrainingWorker, run_job_pool
from primal2.policy.losses import set_learning_rate


def _weights(session: TrainingSession) -> dict:
    return {k: v.detach().clone() for k, v in session.net.state_dict().items()}


class _Stats:
    """Running means of the last ``log_every`` episodes per kind, for the metrics log."""

    def __init__(self) -> None:
        self.buf: dict[str, list[dict]] = defaultdict(list)
        self.times: deque = deque(maxlen=50)

    def add(self, kind: str, stats: dict) -> None:
        self.buf[kind].append(stats)
        self.times.append(time.monotonic())

    def flush(self, kind: str) -> dict:
        rows = self.buf.pop(kind, [])
        keys = {k for r in rows for k in r}
        out = {k: float(np.mean([r[k] for r in rows if k in r])) for k in keys}
        if len(self.times) > 1:
            out["episodes_per_second"] = (len(self.times) - 1) / (
                self.times[-1] - self.times[0] + 1e-9
            )
        return out


def train_a3c(cfg: Any, session: TrainingSession, progress=None) -> TrainingSession:
    """Run A3C + imitation until the budget is spent (see the module docstring)."""
    learner = cfg.learner
    plain = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else cfg
    # At least one worker: TrainingSession checked the counts (primal2.learn.preflight).
    kinds = [RL] * int(learner.rl_workers) + [IL] * int(learner.il_workers)
    stats = _Stats()
    next_episode = session.episode
    session.install_signal_handlers()
    try:
        if cfg.ray.enabled:
            _run_on_ray(cfg, plain, kinds, session, stats, progress)
        else:
            workers = [TrainingWorker(plain, k, i) for i, k in enumerate(kinds)]
            while not session.out_of_budget():
                w = workers[next_episode % len(workers)]
                result = w.job(_weights(session), next_episode)
                next_episode += 1
                _apply(cfg, session, result, stats, progress)
    finally:
        session.restore_signal_handlers()
    return session


def _apply(cfg: Any, session: TrainingSession, result: dict, stats: _Stats, progress) -> None:
    """Apply one job's gradients, count the episode, log and checkpoint on schedule."""
    learner = cfg.learner
    lr = set_learning_rate(session.optimizer, session.episode, learner.loss)
    norms = [
        apply_gradient(session.net, session.optimizer, g, learner.loss) for g in result["gradients"]
    ]
    session.episode += 1
    kind = result["kind"]
    s = dict(result["stats"])
    if norms:
        s["grad_norm"] = float(np.mean(norms))
    s["learning_rate"] = lr
    stats.add(kind, s)
    if session.episode % max(int(learner.log_every), 1) == 0:
        for k in list(stats.buf):
            session.metrics.log(session.episode, k, stats.flush(k))
    if session.episode % max(int(learner.checkpoint_every), 1) == 0:
        session.checkpoint("latest")
    if progress is not None:
        progress.update(1)


def _run_on_ray(cfg, plain, kinds, session: TrainingSession, stats: _Stats, progress) -> None:
    import ray

    from primal2.data.dataset import ray_session

    with ray_session(cfg.ray):
        actor = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=0)(TrainingWorker)
        workers = [actor.remote(plain, k, i) for i, k in enumerate(kinds)]
        weights = ray.put(_weights(session))

        def on_result(result: dict) -> None:
            nonlocal weights
            _apply(cfg, session, result, stats, progress)
            weights = ray.put(_weights(session))

        run_job_pool(
            session,
            workers,
            lambda w, ep: w.job.remote(weights, ep),
            on_result,
            int(cfg.learner.max_episodes),
        )
