"""Distributed A3C with imitation (the paper's Sec. V-B), on Ray.

The learner holds the global network on ``learner.device``. ``learner.rl_workers`` RL workers and
``learner.il_workers`` imitation workers (Ray actors, one CPU each, spread over the cluster's
nodes) each play episodes with the latest weights, which reach the object store once per update.

- ``learner.update=auto`` (default): ``experience`` with a CUDA learner, ``gradients`` with a
  CPU one (:func:`resolve_update`).
- ``learner.update=experience``: workers act with inference-only networks and send
  their episodes; the learner computes the A3C, valid and imitation losses on its device, in
  batches of whole episodes (``learner.rl_update=episode``, ``learner.batch_episodes`` episodes
  per step) or per segment (``rl_update=segment``), clips and takes the NAdam step.
- ``learner.update=gradients``: the paper's A3C; workers compute the gradients and the learner
  applies each one as it arrives.

Both give the same update for the same episodes (up to float rounding). A worker that dies is
restarted by Ray (``max_restarts``) and its job goes to the next free worker, so training goes on; each
worker's Ray node is logged (kind ``worker`` in ``metrics.jsonl``).

Ray is local by default (``ray.num_cpus``), or joins ``ray.address`` so the same command scales to a
cluster. With ``ray.enabled=false`` the workers take turns in the learner's process.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from primal2.config import Config
from primal2.errors import ConfigError
from primal2.learn.config import A3CConfig, A3CUpdate, RLUpdate
from primal2.learn.gradients import (
    apply_gradient,
    episode_backward,
    imitation_backward,
    optimizer_step,
)
from primal2.learn.meter import Meter
from primal2.learn.session import TrainingSession
from primal2.learn.workers import IL, RL, TrainingWorker
from primal2.parallel import END, ActorPool, ray_session
from primal2.policy.losses import set_learning_rate


class _Stats:
    """Running means of the episodes per kind since the last record, for the metrics log."""

    def __init__(self) -> None:
        self.buf: dict[str, list[dict]] = defaultdict(list)

    def add(self, kind: str, stats: dict) -> None:
        self.buf[kind].append(stats)

    def flush(self, kind: str) -> dict:
        rows = self.buf.pop(kind, [])
        keys = {k for r in rows for k in r}
        return {k: float(np.mean([r[k] for r in rows if k in r])) for k in keys}


class _Learner:
    """Takes the workers' results: applies their gradients, or computes the losses of their
    experience on the learner's device; counts, logs and checkpoints on schedule."""

    def __init__(self, learner: A3CConfig, session: TrainingSession, meter: Meter):
        self.learner = learner
        self.session = session
        self.meter = meter
        self.stats = _Stats()
        #: RL episodes waiting for their batched step: (results, warm-up flag)
        self.pending: list[dict] = []
        self.nodes: dict[int, str] = {}
        self.logged = session.episode  # the episode count of the last records
        self.version = 0  # bumped at every optimizer step
        self.learner_seconds = 0.0

    # ------------------------------------------------------------------------------ results
    def take(self, result: dict) -> None:
        """One episode's result (see :meth:`TrainingWorker.play`)."""
        session, learner = self.session, self.learner
        self._where(result)
        kind = result["kind"]
        s = dict(result["stats"])
        t0 = time.perf_counter()
        if "gradients" in result:
            lr = set_learning_rate(session.optimizer, session.episode, learner.loss)
            norms = [
                apply_gradient(session.net, session.optimizer, g, learner.loss)
                for g in result["gradients"]
            ]
            if norms:
                s["grad_norm"] = float(np.mean(norms))
                self.version += 1
            s["learning_rate"] = lr
            steps = self._agent_steps(s)
        elif kind == RL.value:
            steps = sum(len(seg) for seg in result["segments"])
            if learner.rl_update == RLUpdate.segment:
                s.update(self._segment_steps(result))
            else:
                warm = bool(s.get("critic_warmup", 0.0))
                if self.pending and bool(self.pending[0]["stats"]["critic_warmup"]) != warm:
                    self.flush()
                # Its learning rate is that of the episodes counted before it, as when applied.
                self.pending.append({**result, "stats": s, "lr_episode": session.episode})
        else:
            ep = result["imitation"]
            steps = int(ep.mask.sum()) if ep is not None else 0
            if ep is not None:
                s.update(self._imitation_step(ep))
        self.learner_seconds += time.perf_counter() - t0
        session.episode += 1
        if kind == IL.value or "gradients" in result or learner.rl_update == RLUpdate.segment:
            self._count(kind, s, steps)
        else:
            # Counted now, logged with its losses once its batch has stepped.
            self._count(None, s, steps)
            if len(self.pending) >= learner.batch_episodes:
                self.flush()
        if session.episode % learner.checkpoint_every == 0:
            self.flush()
            session.checkpoint("latest")

    def flush(self) -> None:
        """Take the optimizer step of the RL episodes waiting for their batch."""
        if not self.pending:
            return
        session, learner = self.session, self.learner
        t0 = time.perf_counter()
        batch, self.pending = self.pending, []
        segments = [seg for r in batch for seg in r["segments"]]
        warm = bool(batch[0]["stats"]["critic_warmup"])
        lr = set_learning_rate(session.optimizer, batch[0]["lr_episode"], learner.loss)
        terms: dict = {}
        norm = None
        if segments:
            terms = episode_backward(session.net, segments, learner.loss, warm)
            norm = optimizer_step(session.net, session.optimizer, learner.loss)
            self.version += 1
        self.learner_seconds += time.perf_counter() - t0
        for r in batch:
            s = r["stats"]
            for key in ("value", "policy", "valid", "entropy"):
                if key in terms:
                    s[f"{key}_loss"] = float(terms[key])
            if norm is not None:
                s["grad_norm"] = norm
            s["learning_rate"] = lr
            s["optimizer_steps"] = float(norm is not None) / len(batch)
            self._log(RL.value, s)
        self.meter.show(**{f"{k}_loss": v for k, v in terms.items()})

    # ------------------------------------------------------------------------------ steps
    def _segment_steps(self, result: dict) -> dict:
        """``rl_update=segment`` on experience: one step per segment, as the workers would."""
        session, learner = self.session, self.learner
        warm = bool(result["stats"].get("critic_warmup", 0.0))
        lr = set_learning_rate(session.optimizer, session.episode, learner.loss)
        losses, norms = [], []
        for seg in result["segments"]:
            losses.append(episode_backward(session.net, [seg], learner.loss, warm))
            norms.append(optimizer_step(session.net, session.optimizer, learner.loss))
            self.version += 1
        out = {"learning_rate": lr, "optimizer_steps": float(len(norms))}
        for key in ("value", "policy", "valid", "entropy"):
            if losses:
                out[f"{key}_loss"] = float(np.mean([t[key] for t in losses]))
        if norms:
            out["grad_norm"] = float(np.mean(norms))
        return out

    def _imitation_step(self, ep) -> dict:
        session, learner = self.session, self.learner
        lr = set_learning_rate(session.optimizer, session.episode, learner.loss)
        stats = imitation_backward(
            session.net, ep, learner.loss, learner.il_valid, learner.invalid_labels
        )
        stats["grad_norm"] = optimizer_step(session.net, session.optimizer, learner.loss)
        stats["learning_rate"] = lr
        self.version += 1
        return stats

    # ------------------------------------------------------------------------------ records
    @staticmethod
    def _agent_steps(stats: dict) -> int:
        return int(stats.get("agent_steps", 0))

    def _count(self, kind: str | None, stats: dict, steps: int) -> None:
        figures = stats if kind is not None else {}
        if kind is not None:
            self._log(kind, stats)
        self.meter.episode(self.session.episode, steps, figures)

    def _log(self, kind: str, stats: dict) -> None:
        self.stats.add(kind, stats)
        episode = self.session.episode
        if self.meter.due_since(self.logged, episode):
            self.logged = episode
            for k in list(self.stats.buf):
                self.session.metrics.log(episode, k, self.stats.flush(k))

    def _where(self, result: dict) -> None:
        """A ``worker`` record when a worker first reports, or reports from another node."""
        worker, node = result.get("worker"), result.get("node", "")
        if worker is None or self.nodes.get(worker) == node:
            return
        self.nodes[worker] = node
        self.session.metrics.log_info(
            self.session.episode, "worker", {"worker": int(worker), "node": node}
        )

    def close(self) -> None:
        """Step on what is still pending and write the last records."""
        self.flush()
        for k in list(self.stats.buf):
            self.session.metrics.log(self.session.episode, k, self.stats.flush(k))


def resolve_update(learner: A3CConfig, device: torch.device) -> A3CUpdate:
    """``learner.update``, with ``auto`` made concrete for the learner's ``device``: a GPU
    learner takes the workers' experience and computes the losses in large batches; a CPU
    learner lets the workers compute their own gradients, which spreads the loss work over
    every core instead of one process (on 2 cores, 1,838 against 1,501 agent-steps/s with two
    workers: docs/scaling.md). Batched steps (``learner.batch_episodes`` > 1) need the
    experience."""
    if learner.update != A3CUpdate.auto:
        return learner.update
    if device.type == "cuda" or learner.batch_episodes > 1:
        return A3CUpdate.experience
    return A3CUpdate.gradients


def train_a3c(cfg: Config, session: TrainingSession, progress=None) -> TrainingSession:
    """Run A3C + imitation until the budget is spent (see the module docstring).

    Raises:
        ConfigError: ``cfg.learner`` is not an :class:`A3CConfig`, or more workers than the Ray
            cluster has CPUs.
    """
    learner = cfg.learner
    if not isinstance(learner, A3CConfig):
        raise ConfigError(f"learner={learner.name}: train_a3c needs learner=a3c")
    if learner.update == A3CUpdate.auto:
        learner = replace(learner, update=resolve_update(learner, session.device))
        cfg = replace(cfg, learner=learner)
    # The learner's own threads: left at torch's default (every core) it would spin against
    # the workers for the same cores.
    torch.set_num_threads(learner.threads)
    # At least one worker: the schema checked the counts.
    kinds = [RL] * learner.rl_workers + [IL] * learner.il_workers
    args = [TrainingWorker.args(cfg, kind, i) for i, kind in enumerate(kinds)]
    meter = Meter(session.metrics, progress, session.episode, learner.log_every)
    taker = _Learner(learner, session, meter)
    jobs = _Jobs(session.episode, learner, kinds)
    session.install_signal_handlers()
    try:
        if cfg.ray.enabled:
            _run_on_ray(cfg, args, session, taker, jobs, meter)
        else:
            workers = [TrainingWorker(*a) for a in args]
            turn = 0
            while not session.out_of_budget():
                index = turn % len(workers)
                turn += 1
                job = jobs(index)
                if job is END:
                    break
                for result in workers[index].play(session.weights(), job):
                    taker.take(result)
                    if session.out_of_budget():
                        break
        taker.close()
    finally:
        session.restore_signal_handlers()
    session.extra["learner_seconds"] = taker.learner_seconds
    return session


class _Jobs:
    """Hands out episode indices: ``learner.worlds_per_worker`` at a time to an RL worker, one
    to an imitation worker, until ``learner.max_episodes``."""

    def __init__(self, start: int, learner: A3CConfig, kinds: list):
        self.next = start
        self.learner = learner
        self.kinds = kinds

    def __call__(self, index: int) -> Any:
        count = self.learner.worlds_per_worker if self.kinds[index] == RL else 1
        stop = min(self.next + count, self.learner.max_episodes)
        if stop <= self.next:
            return END
        job = list(range(self.next, stop))
        self.next = stop
        return job


def _run_on_ray(
    cfg: Config,
    args: list[tuple],
    session: TrainingSession,
    taker: _Learner,
    jobs: _Jobs,
    meter: Meter,
) -> None:
    """The workers as Ray actors, each given the newest weights with its next job."""
    import ray

    with ray_session(cfg.ray):
        pool = ActorPool(TrainingWorker, args, key="learner.rl_workers + learner.il_workers")
        # The weights go to the object store once per update, whatever the number of workers.
        put = {"version": taker.version, "ref": ray.put(session.weights())}

        def weights() -> Any:
            if put["version"] != taker.version:
                put["version"], put["ref"] = taker.version, ray.put(session.weights())
            return put["ref"]

        def on_result(job: list[int], results: list[dict]) -> None:
            for result in results:
                if session.out_of_budget():
                    return
                taker.take(result)

        def on_restart(index: int) -> None:
            meter.restart(session.episode)
            session.metrics.log(session.episode, "events", {"worker_restarts": 1.0})

        try:
            pool.run(
                jobs,
                lambda worker, job: worker.play.remote(weights(), job),
                on_result,
                session.out_of_budget,
                on_restart,
            )
        finally:
            pool.kill()
