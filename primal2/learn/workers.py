"""Training workers (the paper's meta-agents): each plays one episode per job and returns gradients.

An RL worker runs a team drawn from ``learner.worlds`` with the current weights and returns one
A3C gradient per segment (:mod:`primal2.learn.rollouts`), or with ``learner.rl_update=episode``
one for the whole episode (the segments' length-weighted mean). An imitation worker returns one
behaviour cloning gradient per expert episode, the expert being live (the ``expert=`` planner,
ODrM* eps=2 in the paper) or a recorded dataset. Workers run as Ray actors
(:mod:`primal2.learn.a3c`) or in the learner's own process.
"""

from __future__ import annotations

import os
from enum import Enum

import numpy as np
import torch

from primal2.config import Config
from primal2.env.config import ConventionsConfig, ObservationConfig, RewardConfig
from primal2.env.environment import Environment
from primal2.env.randomization import training_env
from primal2.errors import ConfigError
from primal2.learn.bc import open_datasets
from primal2.learn.config import A3CConfig, ILSource, RLUpdate
from primal2.learn.gradients import episode_gradient, imitation_gradient
from primal2.learn.rollouts import (
    collect_imitation_episode,
    collect_rl_episode,
    imitation_from_states,
)
from primal2.planners.base import Planner, make_planner
from primal2.planners.config import PlannerConfig
from primal2.policy.config import PolicyConfig
from primal2.policy.net import make_training_net


class Kind(str, Enum):
    """What a worker's episodes are (also the ``kind`` of their metrics records)."""

    rl = "rl"
    il = "il"


RL, IL = Kind.rl, Kind.il


class TrainingWorker:
    """Plays episodes of one kind and computes their gradients.

    Args:
        learner: the A3C learner (its worlds, episode lengths, imitation source and losses).
        policy: the network's widths.
        observation: the observation channels.
        conventions: the conventions of the valid-action masks.
        rewards: the reward constants.
        expert: the live imitation expert (required by ``il`` workers with
            ``learner.il_source=live``).
        kind: ``rl`` or ``il``.
        worker_id: the worker's index.

    Raises:
        ConfigError: an ``il`` worker with ``learner.il_source=live`` and no expert.
    """

    def __init__(
        self,
        learner: A3CConfig,
        policy: PolicyConfig,
        observation: ObservationConfig,
        conventions: ConventionsConfig,
        rewards: RewardConfig,
        expert: PlannerConfig | None,
        kind: Kind,
        worker_id: int = 0,
    ):
        torch.set_num_threads(learner.threads)
        self.learner = learner
        self.observation = observation
        self.conventions = conventions
        self.rewards = rewards
        self.kind = kind
        self.worker_id = worker_id
        self.net = make_training_net(policy, observation, learner.precision)
        self.expert: Planner | None = None
        self.time_limit = expert.time_limit if expert is not None else 0.0
        self.reader = None
        if self.kind == IL:
            if learner.il_source == ILSource.live:
                if expert is None:
                    raise ConfigError("learner.il_source=live needs an expert= planner")
                self.expert = make_planner(expert)
            else:
                self.reader = open_datasets(learner.dataset)

    @classmethod
    def args(cls, cfg: Config, kind: Kind, worker_id: int = 0) -> tuple:
        """The constructor's arguments for the nodes of ``cfg`` (whose learner is a3c)."""
        if not isinstance(cfg.learner, A3CConfig):
            raise ConfigError(f"learner={cfg.learner.name}: a TrainingWorker needs learner=a3c")
        return (
            cfg.learner,
            cfg.policy,
            cfg.observation,
            cfg.conventions,
            cfg.rewards,
            cfg.expert,
            kind,
            worker_id,
        )

    def pid(self) -> int:
        """The worker's process id (the actor pool probes a restarting actor; tests kill it)."""
        return os.getpid()

    def _env(self, episode: int, steps: int) -> Environment:
        """Training episode ``episode`` of ``learner.worlds``, ``steps`` long."""
        env, _ = training_env(
            self.learner.worlds,
            self.learner.seed,
            episode,
            steps,
            self.observation,
            self.conventions,
            self.rewards,
        )
        return env

    def job(self, weights: dict, episode: int) -> dict:
        """Play episode ``episode`` with ``weights`` and return its gradients.

        Returns:
            ``{"kind", "episode", "gradients": [list of arrays, ...], "stats": {...}}``, ``kind``
            the metrics kind (``rl`` or ``il``); an imitation episode whose expert timed out
            from the start has no gradients.
        """
        self.net.load_state_dict(weights)
        learner = self.learner
        loss_cfg = learner.loss
        if self.kind == RL:
            env = self._env(episode, learner.rl_steps)
            rng = np.random.default_rng(np.random.SeedSequence([learner.seed, episode, 7]))
            ep = collect_rl_episode(env, self.net, rng, max_segment=learner.max_segment)
            warmup = episode < learner.critic_warmup
            # One optimizer step per group: the whole episode, or each segment on its own.
            if learner.rl_update == RLUpdate.episode:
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
            return {"kind": RL.value, "episode": episode, "gradients": grads, "stats": stats}
        if self.expert is not None:
            env = self._env(episode, learner.il_steps)
            ep = collect_imitation_episode(env, self.expert, self.time_limit)
        else:
            assert self.reader is not None  # learner.il_source=dataset (see __init__)
            k = int(np.random.default_rng([learner.seed, episode]).integers(len(self.reader)))
            ep = imitation_from_states(self.reader.states(k), self.observation, self.conventions)
        if ep is None:
            return {
                "kind": IL.value,
                "episode": episode,
                "gradients": [],
                "stats": {"expert_timed_out": 1.0},
            }
        g, stats = imitation_gradient(
            self.net, ep, loss_cfg, learner.il_valid, learner.invalid_labels
        )
        return {
            "kind": IL.value,
            "episode": episode,
            "gradients": [g],
            "stats": {**ep.stats, **stats},
        }
