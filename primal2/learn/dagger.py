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
(with and without Ray). Worlds follow the episode randomization of ``learner.worlds``
(:func:`primal2.env.randomization.training_env`: ``team_range``, ``warehouse_fraction``, ...).
One DAgger "episode" of the budget is one collected episode.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np
import torch

from primal2.config import Config
from primal2.env.config import ConventionsConfig, ObservationConfig, RewardConfig
from primal2.env.randomization import training_env
from primal2.errors import ConfigError
from primal2.learn.bc import (
    _Sequences,
    _to_sequences,
    bc_step,
    load_sequences,
    mean_stats,
    windows,
)
from primal2.learn.config import DaggerConfig
from primal2.learn.meter import Meter
from primal2.learn.rollouts import ImitationEpisode
from primal2.learn.session import TrainingSession
from primal2.parallel import ActorPool, RayConfig, node_id, ray_session
from primal2.planners.base import make_planner
from primal2.planners.config import PlannerConfig
from primal2.policy.config import PolicyConfig
from primal2.policy.losses import sample_actions
from primal2.policy.net import InferenceNet, make_training_net


class DaggerCollector:
    """Plays episodes with the policy and labels them with the expert.

    Args:
        learner: the DAgger learner (its worlds, episode length and agents kept per episode).
        policy: the network's widths.
        observation: the observation channels.
        conventions: the conventions of the valid-action masks.
        rewards: the reward constants.
        expert: the planner that labels every visited state.
        worker_id: the collector's index.

    Raises:
        ConfigError: no expert.
    """

    def __init__(
        self,
        learner: DaggerConfig,
        policy: PolicyConfig,
        observation: ObservationConfig,
        conventions: ConventionsConfig,
        rewards: RewardConfig,
        expert: PlannerConfig | None,
        worker_id: int = 0,
    ):
        torch.set_num_threads(learner.threads)
        if expert is None:
            raise ConfigError("learner=dagger needs an expert= planner (e.g. expert=pibt)")
        self.learner = learner
        self.observation = observation
        self.conventions = conventions
        self.rewards = rewards
        self.time_limit = expert.time_limit
        self.net = make_training_net(policy, observation, learner.precision)
        self.expert = make_planner(expert)
        self.worker_id = worker_id

    @classmethod
    def args(cls, cfg: Config, worker_id: int = 0) -> tuple:
        """The constructor's arguments for the nodes of ``cfg`` (whose learner is dagger)."""
        if not isinstance(cfg.learner, DaggerConfig):
            raise ConfigError(f"learner={cfg.learner.name}: a DaggerCollector needs learner=dagger")
        return (
            cfg.learner,
            cfg.policy,
            cfg.observation,
            cfg.conventions,
            cfg.rewards,
            cfg.expert,
            worker_id,
        )

    def pid(self) -> int:
        """The collector's process id (the actor pool probes a restarting actor with it)."""
        return os.getpid()

    def collect(self, weights: dict, episode: int, beta: float) -> tuple[ImitationEpisode, dict]:
        """Episode ``episode`` with the policy of ``weights``; returns its labelled sequences
        (``(T, K, ...)`` for the ``K`` agents kept) and its stats."""
        self.net.load_state_dict(weights)
        # The acting network needs no autograd: the oneDNN snapshot is faster on a CPU.
        acting = InferenceNet(self.net, precision=self.learner.precision)
        learner = self.learner
        env, _ = training_env(
            learner.worlds,
            learner.seed,
            episode,
            learner.episode_steps,
            self.observation,
            self.conventions,
            self.rewards,
        )
        rng = np.random.default_rng(np.random.SeedSequence([learner.seed, episode, 53]))
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        env.reset()
        env.warm_up()
        self.expert.reset(env)
        n = env.num_agents
        cap = learner.agents_per_episode
        keep = np.sort(rng.choice(n, size=min(cap, n), replace=False)) if cap else np.arange(n)
        state = acting.initial_state(n)
        maps, goals, labels, valid, mask = [], [], [], [], []
        agree = total = unlabelled = 0
        while not env.done:
            obs = env.observe()
            v = env.valid_actions()
            label = env.check_actions(self.expert.act(env, self.time_limit))
            labelled = not self.expert.gave_up  # its "everyone waits" is no label
            unlabelled += not labelled
            with torch.inference_mode():
                out = acting(torch.from_numpy(obs.maps), torch.from_numpy(obs.goal_vector), state)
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

    def job(self, weights: dict, episode: int, beta: float) -> tuple[ImitationEpisode, dict, dict]:
        """:meth:`collect` on a Ray actor: also says where it ran (``{"worker", "node"}``)."""
        ep, stats = self.collect(weights, episode, beta)
        return ep, stats, {"worker": self.worker_id, "node": node_id()}


def mix(weight: np.ndarray, n_seed: int, has_buffer: bool, fraction: float | None) -> np.ndarray:
    """Sampling weights ``(K,)`` of ``n_seed`` recorded sources followed (``has_buffer``) by the
    collected buffer: ``weight``, proportional to active agent steps, when ``fraction`` is None;
    otherwise the recorded sources share ``fraction`` (in [0, 1], ``learner.dataset_fraction``)
    of the draws (in proportion among them) and the buffer the rest. Returns a copy; all-zero
    when nothing can be drawn."""
    w = np.asarray(weight, dtype=np.float64).copy()
    if fraction is None or not has_buffer or n_seed == 0:
        return w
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


def train_dagger(cfg: Config, session: TrainingSession, progress=None) -> TrainingSession:
    """DAgger until the budget is spent (see the module docstring).

    Raises:
        ConfigError: ``cfg.learner`` is not a :class:`DaggerConfig`, or there is no expert.
    """
    learner = cfg.learner
    if not isinstance(learner, DaggerConfig):
        raise ConfigError(f"learner={learner.name}: train_dagger needs learner=dagger")
    torch.set_num_threads(learner.threads)
    buffer = _Ring(learner.dagger_buffer, learner.episode_steps)
    seed: list[_Sequences] = []
    if learner.dataset:
        seed, _, info = load_sequences(learner, cfg.observation, cfg.conventions)
        session.metrics.log(session.episode, "data", {k: float(v) for k, v in info.items()})
    net, opt = session.net, session.optimizer
    for group in opt.param_groups:
        group["lr"] = learner.bc_lr
    rng = np.random.default_rng([learner.seed, session.episode, 59])
    length = min(learner.seq_len, learner.episode_steps)
    window: list[dict] = []
    collected: list[dict] = []
    steps_per_episode = learner.dagger_steps

    def beta(ep: int) -> float:
        return learner.dagger_beta * learner.dagger_decay**ep

    meter = Meter(session.metrics, progress, session.episode, learner.log_every)
    version = {"steps": 0, "logged": False}

    def ingest(ep: ImitationEpisode, stats: dict) -> None:
        buffer.add(ep)
        session.episode += 1
        collected.append(stats)
        if meter.due(session.episode):
            session.metrics.log(
                session.episode, "dagger", {**mean_stats(collected), "buffer": float(len(buffer))}
            )
            collected.clear()
        meter.episode(session.episode, int(ep.mask.sum()), stats)
        if session.episode % learner.checkpoint_every == 0:
            session.checkpoint("latest")

    def train(k: int) -> None:
        # Each step draws from the recorded seed data or the collected buffer, in proportion
        # to their active agent steps or by learner.dataset_fraction.
        sources = list(seed)
        if len(buffer) and buffer.seqs is not None:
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
            version["steps"] += 1
        meter.show(**window[-1])
        # The first steps get their record at once, then every log_every steps.
        if len(window) >= learner.log_every or not version["logged"]:
            session.metrics.log(session.episode, "bc", mean_stats(window))
            window.clear()
            version["logged"] = True

    session.install_signal_handlers()
    try:
        if not cfg.ray.enabled:
            collector = DaggerCollector(*DaggerCollector.args(cfg))
            while not session.out_of_budget():
                ep, stats = collector.collect(
                    session.weights(), session.episode, beta(session.episode)
                )
                ingest(ep, stats)
                train(steps_per_episode)
        else:
            args = [DaggerCollector.args(cfg, i) for i in range(learner.dagger_workers)]
            _dagger_on_ray(cfg.ray, learner, args, session, meter, version, beta, ingest, train)
    finally:
        session.restore_signal_handlers()
    return session


def _dagger_on_ray(
    ray_cfg: RayConfig,
    learner: DaggerConfig,
    args: list[tuple],
    session: TrainingSession,
    meter: Meter,
    version: dict,
    beta: Callable[[int], float],
    ingest: Callable[[ImitationEpisode, dict], None],
    train: Callable[[int], None],
) -> None:
    """The collectors as Ray actors; the learner trains on the buffer while they play."""
    import ray

    steps_per_episode = learner.dagger_steps
    with ray_session(ray_cfg):
        pool = ActorPool(DaggerCollector, args, key="learner.dagger_workers")
        # The weights go to the object store once per change, however many collectors start
        # an episode with them.
        put = {"steps": -1, "ref": None}
        nodes: dict[int, str] = {}

        def weights() -> object:
            if put["steps"] != version["steps"]:
                put["steps"], put["ref"] = version["steps"], ray.put(session.weights())
            return put["ref"]

        # The learner trains while the collectors play, but at most dagger_steps steps per
        # collected episode (one episode of lead per worker), so a small early buffer is not
        # over-trained.
        count = {"ingested": 0, "trained": 0}
        lead = steps_per_episode * len(args)

        def idle() -> bool:
            allowance = steps_per_episode * count["ingested"] + lead - count["trained"]
            if allowance <= 0:
                return False
            k = min(steps_per_episode, allowance)
            train(k)
            count["trained"] += k
            return True

        def on_result(episode: int, result: tuple[ImitationEpisode, dict, dict]) -> None:
            ep, stats, where = result
            if nodes.get(where["worker"]) != where["node"]:
                nodes[where["worker"]] = where["node"]
                session.metrics.log_info(session.episode, "worker", where)
            ingest(ep, stats)
            count["ingested"] += 1

        def on_restart(index: int) -> None:
            meter.restart(session.episode)
            session.metrics.log(session.episode, "events", {"worker_restarts": 1.0})

        try:
            pool.run(
                iter(range(session.episode, learner.max_episodes)),
                lambda worker, ep: worker.job.remote(weights(), ep, beta(ep)),
                on_result,
                session.out_of_budget,
                on_restart,
                idle,
            )
        finally:
            pool.kill()
