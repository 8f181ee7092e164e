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

import numpy as np

from primal2.config import Config
from primal2.errors import ConfigError
from primal2.learn.config import A3CConfig
from primal2.learn.gradients import apply_gradient
from primal2.learn.session import TrainingSession
from primal2.learn.workers import IL, RL, TrainingWorker
from primal2.parallel import ActorPool, ray_session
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


def train_a3c(cfg: Config, session: TrainingSession, progress=None) -> TrainingSession:
    """Run A3C + imitation until the budget is spent (see the module docstring).

    Raises:
        ConfigError: ``cfg.learner`` is not an :class:`A3CConfig`.
    """
    learner = cfg.learner
    if not isinstance(learner, A3CConfig):
        raise ConfigError(f"learner={learner.name}: train_a3c needs learner=a3c")
    # At least one worker: the schema checked the counts.
    kinds = [RL] * learner.rl_workers + [IL] * learner.il_workers
    args = [TrainingWorker.args(cfg, kind, i) for i, kind in enumerate(kinds)]
    stats = _Stats()
    session.install_signal_handlers()
    try:
        if cfg.ray.enabled:
            _run_on_ray(cfg, args, session, stats, progress)
        else:
            workers = [TrainingWorker(*a) for a in args]
            next_episode = session.episode
            while not session.out_of_budget():
                w = workers[next_episode % len(workers)]
                result = w.job(_weights(session), next_episode)
                next_episode += 1
                _apply(learner, session, result, stats, progress)
    finally:
        session.restore_signal_handlers()
    return session


def _apply(
    learner: A3CConfig, session: TrainingSession, result: dict, stats: _Stats, progress
) -> None:
    """Apply one job's gradients, count the episode, log and checkpoint on schedule."""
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
    if session.episode % learner.log_every == 0:
        for k in list(stats.buf):
            session.metrics.log(session.episode, k, stats.flush(k))
    if session.episode % learner.checkpoint_every == 0:
        session.checkpoint("latest")
    if progress is not None:
        progress.update(1)


def _run_on_ray(
    cfg: Config, args: list[tuple], session: TrainingSession, stats: _Stats, progress
) -> None:
    """The workers as Ray actors, each given the newest weights with its next episode."""
    import ray

    learner = session.learner
    with ray_session(cfg.ray):
        pool = ActorPool(TrainingWorker, args)
        weights = ray.put(_weights(session))

        def on_result(episode: int, result: dict) -> None:
            nonlocal weights
            _apply(learner, session, result, stats, progress)
            weights = ray.put(_weights(session))

        def on_restart(index: int) -> None:
            session.metrics.log(session.episode, "events", {"worker_restarts": 1.0})

        try:
            pool.run(
                iter(range(session.episode, learner.max_episodes)),
                lambda worker, episode: worker.job.remote(weights, episode),
                on_result,
                session.out_of_budget,
                on_restart,
            )
        finally:
            pool.kill()
