"""Training workers (the paper's meta-agents): each plays episodes with the latest weights and
returns their experience or their gradients.

An RL worker runs teams drawn from ``learner.worlds`` (``learner.worlds_per_worker`` worlds at
once, one batched forward pass for all their agents) with an inference-only snapshot of the
current weights (:class:`primal2.policy.net.InferenceNet`). With ``learner.update=experience``
it returns the segments (:mod:`primal2.learn.rollouts`; float16 observations) and the learner
computes the losses on its device; with ``learner.update=gradients`` it returns one A3C
gradient per segment, or with ``learner.rl_update=episode`` one for the whole episode (the
segments' length-weighted mean). An imitation worker returns each expert episode (the expert
live, the ``expert=`` planner, ODrM* eps=2 in the paper, or a recorded dataset), or its behaviour
cloning gradient. Workers run as Ray actors (:mod:`primal2.learn.a3c`) or in the learner's own
process; each result names the Ray node it ran on.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from enum import Enum

import numpy as np
import torch

from primal2.config import Config
from primal2.env.config import ConventionsConfig, ObservationConfig, RewardConfig
from primal2.env.environment import Environment
from primal2.env.randomization import training_env
from primal2.errors import ConfigError
from primal2.learn.bc import open_datasets
from primal2.learn.config import A3CConfig, A3CUpdate, ILSource, RLUpdate
from primal2.learn.gradients import episode_gradient, imitation_gradient
from primal2.learn.rollouts import (
    ImitationEpisode,
    RLEpisode,
    collect_imitation_episode,
    collect_rl_episodes,
    imitation_from_states,
)
from primal2.parallel import node_id
from primal2.planners.base import Planner, make_planner
from primal2.planners.config import PlannerConfig
from primal2.policy.config import PolicyConfig
from primal2.policy.net import InferenceNet, make_training_net


class Kind(str, Enum):
    """What a worker's episodes are (also the ``kind`` of their metrics records)."""

    rl = "rl"
    il = "il"


RL, IL = Kind.rl, Kind.il

#: The dtype of the observation maps that experience workers send: half the bytes of float32;
#: the maps are 0/1 except the goal-distance channel, whose float16 rounding (relative 1e-3) is
#: far below the noise of a policy gradient.
EXPERIENCE_MAPS = np.float16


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
        """Play episode ``episode`` with ``weights``; :meth:`play` of that one episode."""
        return self.play(weights, [episode])[0]

    def play(self, weights: dict, episodes: Sequence[int]) -> list[dict]:
        """Play ``episodes`` with ``weights`` (RL workers: at once, one batched forward pass;
        imitation workers: one after the other) and return one result per episode.

        Returns:
            per episode, ``{"kind", "episode", "stats", "worker", "node", ...}`` with
            ``"gradients": [list of arrays, ...]`` (``learner.update=gradients``; an imitation
            episode whose expert timed out from the start has none), or ``"segments":
            [Segment, ...]`` (RL) / ``"imitation": ImitationEpisode | None`` (imitation) with
            ``learner.update=experience``. ``kind`` is the metrics kind (``rl`` or ``il``);
            the stats hold the worker's CPU seconds (``cpu_seconds``, shared out evenly).
        """
        t0 = time.process_time()
        self.net.load_state_dict(weights)
        if self.kind == RL:
            out = self._rl(list(episodes))
        else:
            out = [self._il(e) for e in episodes]
        cpu = (time.process_time() - t0) / max(len(out), 1)
        node = node_id()
        for r in out:
            r["stats"]["cpu_seconds"] = cpu
            r["worker"] = self.worker_id
            r["node"] = node
        return out

    def _rl(self, episodes: list[int]) -> list[dict]:
        learner = self.learner
        envs = [self._env(e, learner.rl_steps) for e in episodes]
        rngs = [
            np.random.default_rng(np.random.SeedSequence([learner.seed, e, 7])) for e in episodes
        ]
        # The acting network needs no autograd: the oneDNN snapshot is faster on a CPU.
        acting = InferenceNet(self.net, precision=learner.precision)
        experience = learner.update == A3CUpdate.experience
        dtype = EXPERIENCE_MAPS if experience else np.float32
        eps = collect_rl_episodes(envs, acting, rngs, learner.max_segment, dtype)
        out = []
        for e, ep in zip(episodes, eps, strict=True):
            warmup = e < learner.critic_warmup
            stats = dict(ep.stats)
            stats["critic_warmup"] = float(warmup)
            stats["segments"] = float(len(ep.segments))
            if experience:
                out.append(
                    {"kind": RL.value, "episode": e, "segments": ep.segments, "stats": stats}
                )
            else:
                out.append(self._rl_gradients(e, ep, warmup, stats))
        return out

    def _rl_gradients(self, episode: int, ep: RLEpisode, warmup: bool, stats: dict) -> dict:
        learner = self.learner
        # One optimizer step per group: the whole episode, or each segment on its own.
        if learner.rl_update == RLUpdate.episode:
            groups = [ep.segments] if ep.segments else []
        else:
            groups = [[seg] for seg in ep.segments]
        grads, losses = [], []
        for group in groups:
            g, terms = episode_gradient(self.net, group, learner.loss, warmup)
            grads.append(g)
            losses.append(terms)
        for key in ("value", "policy", "valid", "entropy"):
            if losses:
                stats[f"{key}_loss"] = float(np.mean([t[key] for t in losses]))
        stats["optimizer_steps"] = float(len(grads))
        return {"kind": RL.value, "episode": episode, "gradients": grads, "stats": stats}

    def _il(self, episode: int) -> dict:
        learner = self.learner
        ep = self._imitation_episode(episode)
        if ep is not None:
            ep.stats["agent_steps"] = float(ep.mask.sum())
        if ep is None:
            stats = {"expert_timed_out": 1.0}
            if learner.update == A3CUpdate.experience:
                return {"kind": IL.value, "episode": episode, "imitation": None, "stats": stats}
            return {"kind": IL.value, "episode": episode, "gradients": [], "stats": stats}
        if learner.update == A3CUpdate.experience:
            ep.maps = ep.maps.astype(EXPERIENCE_MAPS)
            return {"kind": IL.value, "episode": episode, "imitation": ep, "stats": dict(ep.stats)}
        g, stats = imitation_gradient(
            self.net, ep, learner.loss, learner.il_valid, learner.invalid_labels
        )
        return {
            "kind": IL.value,
            "episode": episode,
            "gradients": [g],
            "stats": {**ep.stats, **stats},
        }

    def _imitation_episode(self, episode: int) -> ImitationEpisode | None:
        learner = self.learner
        if self.expert is not None:
            env = self._env(episode, learner.il_steps)
            return collect_imitation_episode(env, self.expert, self.time_limit)
        assert self.reader is not None  # learner.il_source=dataset (see __init__)
        k = int(np.random.default_rng([learner.seed, episode]).integers(len(self.reader)))
        return imitation_from_states(self.reader.states(k), self.observation, self.conventions)
