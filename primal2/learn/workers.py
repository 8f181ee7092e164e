"""Training workers (the paper's meta-agents): each plays one episode per job and returns gradients.

An RL worker runs a team of ``learner.num_agents`` with the current weights and returns one A3C
gradient per segment (:mod:`primal2.learn.rollouts`), or with ``learner.rl_update=episode`` one
for the whole episode (the segments' length-weighted mean). An imitation worker returns one
behaviour cloning gradient per expert episode, the expert being live (the ``expert=`` planner,
ODrM* eps=2 in the paper) or a recorded dataset. Workers run as Ray actors
(:mod:`primal2.learn.a3c`) or in the learner's own process.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from primal2.errors import ConfigError
from primal2.learn.gradients import episode_gradient, imitation_gradient
from primal2.learn.randomization import training_env
from primal2.learn.rollouts import (
    collect_imitation_episode,
    collect_rl_episode,
    imitation_from_states,
)
from primal2.policy.net import make_training_net

RL, IL = "rl", "il"


class TrainingWorker:
    """Plays episodes of one kind and computes their gradients.

    Args:
        cfg: the full config (a plain dict or a DictConfig).
        kind: ``rl`` or ``il``.
        worker_id: the worker's index, mixed into its random source.
    """

    def __init__(self, cfg: Any, kind: str, worker_id: int = 0):
        self.cfg: DictConfig = cfg if isinstance(cfg, DictConfig) else OmegaConf.create(cfg)
        learner = self.cfg.learner
        torch.set_num_threads(int(learner.threads))
        if kind not in (RL, IL):
            raise ConfigError(f"worker kind {kind!r}: expected rl or il")
        self.kind = kind
        self.worker_id = int(worker_id)
        self.net = make_training_net(self.cfg)
        self.expert = None
        self.reader = None
        if kind == IL:
            if learner.il_source == "live":
                from primal2.planners.base import make_planner

                if self.cfg.get("expert") is None:
                    raise ConfigError("learner.il_source=live needs an expert= planner")
                self.expert = make_planner(self.cfg.expert)
            elif learner.il_source == "dataset":
                from primal2.learn.bc import open_datasets

                self.reader = open_datasets(learner.dataset)
            else:
                raise ConfigError(
                    f"learner.il_source={learner.il_source!r}: expected live or dataset"
                )

    def pid(self) -> int:
        """The worker's process id (the job pool probes a restarting actor; tests kill it)."""
        return os.getpid()

    def job(self, weights: dict, episode: int) -> dict:
        """Play episode ``episode`` with ``weights`` and return its gradients.

        Returns:
            ``{"kind", "episode", "gradients": [list of arrays, ...], "stats": {...}}``; an
            imitation episode whose expert timed out from the start has no gradients.
        """
        self.net.load_state_dict(weights)
        learner = self.cfg.learner
        loss_cfg = learner.loss
        if self.kind == RL:
            env = training_env(self.cfg, episode, learner.rl_steps)
            rng = np.random.default_rng(np.random.SeedSequence([learner.seed, episode, 7]))
            ep = collect_rl_episode(env, self.net, rng, max_segment=learner.max_segment)
            warmup = episode < int(learner.critic_warmup)
            # One optimizer step per group: the whole episode, or each segment on its own.
            if getattr(learner.rl_update, "value", learner.rl_update) == "episode":
                groups = [ep.segments] if ep.segments else []
            else:
                groups = [[seg] for seg in ep.segments]
            grads, losses = [], []
            for group in groups:
                g, terms = episode_gradient(self.net, group, loss_cfg, warmup)
                grads.append(g)
                losses.append(terms)
            stats = dict(ep.stats)
            stats["critic_warmup"] = float(warmup)
            for key in ("value", "policy", "valid", "entropy"):
                if losses:
                    stats[f"{key}_loss"] = float(np.mean([t[key] for t in losses]))
            stats["segments"] = float(len(ep.segments))
            stats["optimizer_steps"] = float(len(grads))
            return {"kind": RL, "episode": episode, "gradients": grads, "stats": stats}
        if self.reader is not None:
            k = int(np.random.default_rng([learner.seed, episode]).integers(len(self.reader)))
            ep = imitation_from_states(
                self.reader.states(k), self.cfg.observation, self.cfg.conventions
            )
        else:
            env = training_env(self.cfg, episode, learner.il_steps)
            ep = collect_imitation_episode(
                env, self.expert, float(self.cfg.expert.get("time_limit", 60.0))
            )
        if ep is None:
            return {
                "kind": IL,
                "episode": episode,
                "gradients": [],
                "stats": {"expert_timed_out": 1.0},
            }
        g, stats = imitation_gradient(
            self.net, ep, loss_cfg, learner.il_valid, learner.invalid_labels
        )
        return {"kind": IL, "episode": episode, "gradients": [g], "stats": {**ep.stats, **stats}}


def run_job_pool(
    session: Any,
    actors: list,
    call: Callable[[Any, int], Any],
    on_result: Callable[[Any], None],
    limit: int,
    idle: Callable[[], bool] | None = None,
    probe: Callable[[Any], Any] = lambda actor: actor.pid.remote(),
) -> None:
    """Keep every Ray actor busy with one episode at a time until ``limit`` episodes have been
    handed out or the session's budget (:class:`primal2.learn.session.TrainingSession`) is spent.

    ``call(actor, episode)`` submits episode ``episode`` and returns its object ref;
    ``on_result(result)`` takes each finished one in the learner, after which the actor gets the
    next episode. An actor that dies is logged as one ``worker_restarts`` event; while Ray
    restarts it, ``probe(actor)`` (its ``pid()``) is sent until it answers, and every probe that
    fails meanwhile belongs to the same restart. Once it answers, it gets its episode again.
    Results that arrive past the budget are dropped. ``idle()``, if given, runs whenever nothing
    has finished and returns whether it did any work (if not, the pool waits up to a second). The
    actors are killed at the end, which also ends any job still running.
    """
    import ray

    died = (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError)
    next_episode = session.episode
    # ref -> (actor, its episode, whether the ref is a probe of a restarting actor)
    pending: dict = {}

    def submit(actor) -> None:
        nonlocal next_episode
        if next_episode < limit and not session.out_of_budget():
            pending[call(actor, next_episode)] = (actor, next_episode, False)
            next_episode += 1

    for actor in actors:
        submit(actor)
    while pending and not session.stop_requested:
        done, _ = ray.wait(list(pending), num_returns=1, timeout=0)
        if not done and (idle is None or not idle()):
            done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
        if not done:
            continue
        actor, episode, probing = pending.pop(done[0])
        try:
            result = ray.get(done[0])
        except died:
            if not probing:
                session.metrics.log(session.episode, "events", {"worker_restarts": 1.0})
            pending[probe(actor)] = (actor, episode, True)
            continue
        if probing:
            # Restarted: its lost episode again, unless the budget ran out meanwhile.
            if not session.out_of_budget():
                pending[call(actor, episode)] = (actor, episode, False)
            continue
        if session.out_of_budget():
            continue
        on_result(result)
        submit(actor)
    for actor in actors:
        ray.kill(actor)
