"""DAgger (``learner=dagger``): imitation on the policy's own state distribution.

Behaviour cloning trains on the states the expert visits; a policy that errs drifts into states
the expert never shows it. DAgger (Ross, Gordon and Bagnell, 2011) lets the current policy act,
asks the expert what it would do in every visited state, and trains on all the labelled states
gathered so far. Here the policy acts for the whole team (decentralized, masked by the valid
actions and sampled, or with probability ``dagger_beta`` the expert's action is taken), the expert
(``expert=``, e.g. PIBT for large teams) plans the joint move of the same state, and the sequences
of ``agents_per_episode`` agents go into a buffer of ``dagger_buffer`` sequences (oldest out; a
recorded ``learner.dataset`` can seed it). A step where the expert timed out or failed (a
search-based expert such as ODrM* then answers "everyone waits") is played by the policy and left
out of the imitation loss; ``unlabelled_steps`` counts them per episode.

Collectors run on Ray workers with the latest weights while the learner takes behaviour-cloning
steps (:func:`primal2.learn.bc.bc_step`) on the buffer, ``dagger_steps`` per collected episode
(with and without Ray). Worlds follow the episode randomization
(:mod:`primal2.learn.randomization`: ``team_range``, ``warehouse_fraction``). One DAgger "episode"
of the budget is one collected episode.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from primal2.errors import ConfigError
from primal2.learn.bc import (
    _Sequences,
    _to_sequences,
    bc_step,
    load_sequences,
    mean_stats,
    windows,
)
from primal2.learn.randomization import training_env
from primal2.learn.rollouts import ImitationEpisode
from primal2.learn.session import TrainingSession
from primal2.learn.workers import run_job_pool
from primal2.policy.losses import sample_actions
from primal2.policy.net import make_training_net


class DaggerCollector:
    """Plays episodes with the policy and labels them with the expert."""

    def __init__(self, cfg: Any, worker_id: int = 0):
        from primal2.planners.base import make_planner

        self.cfg: DictConfig = cfg if isinstance(cfg, DictConfig) else OmegaConf.create(cfg)
        torch.set_num_threads(int(self.cfg.learner.threads))
        if self.cfg.get("expert") is None:
            raise ConfigError("learner=dagger needs an expert= planner (e.g. expert=pibt)")
        self.net = make_training_net(self.cfg)
        self.expert = make_planner(self.cfg.expert)
        self.worker_id = worker_id

    def pid(self) -> int:
        """The collector's process id (the job pool probes a restarting actor with it)."""
        return os.getpid()

    def collect(self, weights: dict, episode: int, beta: float) -> tuple[ImitationEpisode, dict]:
        """Episode ``episode`` with the policy of ``weights``; returns its labelled sequences."""
        self.net.load_state_dict(weights)
        learner = self.cfg.learner
        env = training_env(self.cfg, episode, learner.rl_steps)
        rng = np.random.default_rng(np.random.SeedSequence([int(learner.seed), episode, 53]))
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        env.reset()
        env.warm_up()
        self.expert.reset(env)
        n = env.num_agents
        cap = int(learner.agents_per_episode)
        keep = np.sort(rng.choice(n, size=min(cap, n), replace=False)) if cap else np.arange(n)
        state = self.net.initial_state(n)
        maps, goals, labels, valid, mask = [], [], [], [], []
        agree = total = unlabelled = 0
        limit = float(self.cfg.expert.get("time_limit", 60.0))
        while not env.done:
            obs = env.observe()
            v = env.valid_actions()
            label = env.check_actions(self.expert.act(env, limit))
            labelled = not self.expert.gave_up  # its "everyone waits" is no label
            unlabelled += not labelled
            with torch.inference_mode():
                out = self.net(torch.from_numpy(obs.maps), torch.from_numpy(obs.goal_vector), state)
                act = sample_actions(out.logits, torch.from_numpy(v), generator=gen).numpy()
            state = out.state
            active = env.state.active.copy()
            take_expert = (rng.random(n) < beta) & labelled
            act = np.where(take_expert, label, act)
            if labelled:
                agree += int((act == label)[active].sum())
                total += int(active.sum())
            maps.append(obs.maps[keep].astype(np.float16))
            goals.append(obs.goal_vector[keep])
            labels.append(label[keep])
            valid.append(v[keep])
            mask.append(active[keep] & labelled)
            env.step(np.where(active, act, 0))
        m = env.metrics()
        ep = ImitationEpisode(
            maps=np.stack(maps),
            goal_vector=np.stack(goals),
            actions=np.stack(labels),
            valid=np.stack(valid),
            mask=np.stack(mask),
        )
        lab = ep.actions[ep.mask]
        vm = ep.valid[ep.mask]
        stats = {
            "throughput": float(m["throughput"]),
            "team": float(n),
            "agreement": agree / max(total, 1),
            "expert_valid_rate": float(vm[np.arange(lab.size), lab].mean()) if lab.size else 1.0,
            "beta": float(beta),
            "unlabelled_steps": float(unlabelled),
        }
        return ep, stats


def mix(weight: np.ndarray, n_seed: int, has_buffer: bool, fraction: float | None) -> np.ndarray:
    """Sampling weights ``(K,)`` of ``n_seed`` recorded sources followed (``has_buffer``) by the
    collected buffer: ``weight``, proportional to active agent steps, when ``fraction`` is None;
    otherwise the recorded sources share ``fraction`` of the draws (in proportion among them) and
    the buffer the rest. Returns a copy; all-zero when nothing can be drawn."""
    w = np.asarray(weight, dtype=np.float64).copy()
    if fraction is None or not has_buffer or n_seed == 0:
        return w
    if not 0.0 <= fraction <= 1.0:
        raise ConfigError(f"learner.dataset_fraction={fraction}: expected a value in [0, 1]")
    seed_total = w[:n_seed].sum()
    out = np.zeros_like(w)
    if seed_total > 0:
        out[:n_seed] = fraction * w[:n_seed] / seed_total
    out[n_seed] = 1.0 - fraction if w[n_seed] > 0 else 0.0
    return out


class _Ring:
    """A ring buffer of labelled agent sequences of one length ``T`` (``capacity`` of them; the
    oldest go first), allocated on the first episode."""

    def __init__(self, capacity: int, length: int):
        self.capacity = int(capacity)
        self.length = int(length)
        self.seqs: _Sequences | None = None
        self.size = 0
        self._next = 0

    def add(self, ep: ImitationEpisode) -> None:
        seqs = _to_sequences([ep])
        t = min(seqs.actions.shape[1], self.length)
        if self.seqs is None:
            c, f = seqs.maps.shape[2], seqs.maps.shape[3]
            cap, tl = self.capacity, self.length
            self.seqs = _Sequences(
                maps=np.zeros((cap, tl, c, f, f), dtype=np.float16),
                goal_vector=np.zeros((cap, tl, 3), dtype=np.float32),
                actions=np.zeros((cap, tl), dtype=np.int64),
                valid=np.ones((cap, tl, 5), dtype=bool),
                mask=np.zeros((cap, tl), dtype=bool),
            )
        for k in range(seqs.actions.shape[0]):
            r = self._next
            for name in ("maps", "goal_vector", "actions", "valid", "mask"):
                dst, src = getattr(self.seqs, name), getattr(seqs, name)
                dst[r, :t] = src[k, :t]
                if name == "mask":
                    dst[r, t:] = False
            self._next = (self._next + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def __len__(self) -> int:
        return self.size


def train_dagger(cfg: Any, session: TrainingSession, progress=None) -> TrainingSession:
    """DAgger until the budget is spent (see the module docstring)."""
    learner = cfg.learner
    torch.set_num_threads(max(int(learner.threads), 1))
    buffer = _Ring(int(learner.dagger_buffer), int(learner.rl_steps))
    seed: list[_Sequences] = []
    if learner.dataset:
        seed, _, info = load_sequences(cfg)
        session.metrics.log(session.episode, "data", {k: float(v) for k, v in info.items()})
    plain = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else cfg
    net, opt = session.net, session.optimizer
    for group in opt.param_groups:
        group["lr"] = float(learner.bc_lr)
    rng = np.random.default_rng([int(learner.seed), session.episode, 59])
    length = min(int(learner.seq_len), int(learner.rl_steps))
    window: list[dict] = []
    collected: list[dict] = []
    steps_per_episode = max(int(learner.dagger_steps), 1)

    def beta(ep: int) -> float:
        return float(learner.dagger_beta) * float(learner.dagger_decay) ** ep

    def weights() -> dict:
        return {k: v.detach().clone() for k, v in net.state_dict().items()}

    def ingest(ep: ImitationEpisode, stats: dict) -> None:
        buffer.add(ep)
        session.episode += 1
        collected.append(stats)
        if progress is not None:
            progress.update(1)
        if session.episode % max(int(learner.log_every), 1) == 0:
            session.metrics.log(
                session.episode, "dagger", {**mean_stats(collected), "buffer": float(len(buffer))}
            )
            collected.clear()
        if session.episode % max(int(learner.checkpoint_every), 1) == 0:
            session.checkpoint("latest")

    def train(k: int) -> None:
        # Each step draws from the recorded seed data or the collected buffer, in proportion
        # to their active agent steps or by learner.dataset_fraction.
        sources = list(seed)
        if len(buffer):
            sources.append(buffer.seqs)
        if not sources:
            return
        lengths, usable, weight = windows(sources)
        weight = mix(weight, len(seed), len(buffer) > 0, learner.dataset_fraction)
        if weight.sum() == 0:
            return
        for _ in range(k):
            j = int(rng.choice(len(sources), p=weight / weight.sum()))
            seg = min(length, sources[j].actions.shape[1])
            window.append(bc_step(net, opt, sources[j], usable[j], lengths[j], seg, rng, learner))
        if len(window) >= int(learner.log_every):
            session.metrics.log(session.episode, "bc", mean_stats(window))
            window.clear()

    session.install_signal_handlers()
    try:
        if not cfg.ray.enabled:
            collector = DaggerCollector(plain)
            while not session.out_of_budget():
                ep, stats = collector.collect(weights(), session.episode, beta(session.episode))
                ingest(ep, stats)
                train(steps_per_episode)
        else:
            _dagger_on_ray(cfg, plain, session, weights, beta, ingest, train, steps_per_episode)
    finally:
        session.restore_signal_handlers()
    return session


def _dagger_on_ray(cfg, plain, session, weights, beta, ingest, train, steps_per_episode) -> None:
    import ray

    from primal2.data.dataset import ray_session

    learner = cfg.learner
    with ray_session(cfg.ray):
        actor = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=0)(DaggerCollector)
        workers = [actor.remote(plain, i) for i in range(max(int(learner.dagger_workers), 1))]
        # The learner trains while the collectors play, but at most dagger_steps steps per
        # collected episode (one episode of lead per worker), so a small early buffer is not
        # over-trained.
        count = {"ingested": 0, "trained": 0}
        lead = steps_per_episode * len(workers)

        def idle() -> bool:
            allowance = steps_per_episode * count["ingested"] + lead - count["trained"]
            if allowance <= 0:
                return False
            k = min(steps_per_episode, allowance)
            train(k)
            count["trained"] += k
            return True

        def on_result(result: tuple) -> None:
            ingest(*result)
            count["ingested"] += 1

        run_job_pool(
            session,
            workers,
            lambda w, ep: w.collect.remote(ray.put(weights()), ep, beta(ep)),
            on_result,
            int(learner.max_episodes),
            idle,
        )
