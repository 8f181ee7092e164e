"""Offline imitation (``learner=bc``): behaviour cloning of a recorded expert dataset.

On a small CPU this is the practical way to a good policy, before RL fine-tuning (``learner=a3c
learner.init=.../final.pt``). Each optimizer step takes ``batch_size`` windows of ``seq_len`` steps
of single agents (the LSTM unrolled from a zero state at the window's start) and minimises the
cross-entropy to the expert's actions, plus ``loss.valid_coef`` times the valid loss on the
convention masks (``bc_valid``). Observations are rendered from the recorded states for the run's
``observation=`` and ``conventions=`` configs and cached as float16.

For the budget, one bc "episode" is one optimizer step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from primal2.config import Config
from primal2.data.reader import DatasetReader
from primal2.env.config import ConventionsConfig, ObservationConfig
from primal2.errors import ConfigError
from primal2.learn.config import BCConfig
from primal2.learn.meter import Meter
from primal2.learn.rollouts import ImitationEpisode, imitation_from_states
from primal2.learn.session import TrainingSession
from primal2.policy.losses import convention_imitation_loss, valid_loss
from primal2.policy.net import Primal2Net
from primal2.progress import Progress


@dataclass
class _Sequences:
    """Every agent's sequence of a set of episodes, padded to the longest. ``S`` sequences."""

    maps: np.ndarray  # (S, T, C, F, F) float16
    goal_vector: np.ndarray  # (S, T, 3) float32
    actions: np.ndarray  # (S, T) int64
    valid: np.ndarray  # (S, T, 5) bool
    mask: np.ndarray  # (S, T) bool


def open_datasets(sources: Sequence[str]) -> DatasetReader:
    """One reader over the episodes of the dataset folders ``sources`` (``learner.dataset``)."""
    if not sources:
        raise ConfigError(
            "learner.dataset=[PATH, ...] is required: dataset folders made by task=record"
        )
    paths = list(sources)
    readers = [DatasetReader(p) for p in paths]
    files = [f for r in readers for f in r.files]
    if not files:
        raise ConfigError(f"learner.dataset={paths}: no usable episodes")
    return DatasetReader(files)


def _to_sequences(episodes: list[ImitationEpisode]) -> _Sequences:
    t_max = max(e.actions.shape[0] for e in episodes)
    s = sum(e.actions.shape[1] for e in episodes)
    c, f = episodes[0].maps.shape[2], episodes[0].maps.shape[3]
    out = _Sequences(
        maps=np.zeros((s, t_max, c, f, f), dtype=np.float16),
        goal_vector=np.zeros((s, t_max, 3), dtype=np.float32),
        actions=np.zeros((s, t_max), dtype=np.int64),
        valid=np.ones((s, t_max, 5), dtype=bool),
        mask=np.zeros((s, t_max), dtype=bool),
    )
    k = 0
    for e in episodes:
        t, n = e.actions.shape
        sl = slice(k, k + n)
        out.maps[sl, :t] = e.maps.transpose(1, 0, 2, 3, 4)
        out.goal_vector[sl, :t] = e.goal_vector.transpose(1, 0, 2)
        out.actions[sl, :t] = e.actions.T
        out.valid[sl, :t] = e.valid.transpose(1, 0, 2)
        out.mask[sl, :t] = e.mask.T
        k += n
    return out


def _bucket_bytes(ep: ImitationEpisode) -> int:
    return int(ep.maps.nbytes + ep.goal_vector.nbytes + ep.actions.nbytes + ep.valid.nbytes)


def load_sequences(
    learner: BCConfig,
    observation: ObservationConfig,
    conventions: ConventionsConfig,
    progress: bool = False,
) -> tuple[list[_Sequences], list[_Sequences], dict]:
    """Render ``learner.dataset`` into training and validation sequences (split by episode), for
    ``observation``'s channels and ``conventions``' masks.

    Episodes are grouped by their length, one :class:`_Sequences` per length, so that short
    episodes are not padded to the longest. At most ``learner.agents_per_episode`` agents of an
    episode are kept (drawn at random), and the rendered data must fit ``learner.cache_mb``.

    Raises:
        ConfigError: the rendered observations would exceed ``learner.cache_mb``.
    """
    reader = open_datasets(learner.dataset)
    rng = np.random.default_rng([learner.seed, 99])
    order = rng.permutation(len(reader))
    n_val = round(len(reader) * learner.val_fraction)
    n_val = min(n_val, len(reader) - 1)
    val_idx = set(order[:n_val].tolist())
    bar = Progress(total=len(reader), desc="rendering demonstrations", unit="ep", enabled=progress)
    train: dict[int, list[ImitationEpisode]] = {}
    val: dict[int, list[ImitationEpisode]] = {}
    steps = 0
    used = 0
    budget = learner.cache_mb * 2**20
    cap = learner.agents_per_episode
    for i in range(len(reader)):
        bar.update(1)
        states = reader.states(i)
        agents = None
        if cap and states.num_agents > cap:
            agents = np.sort(rng.choice(states.num_agents, size=cap, replace=False))
        ep = imitation_from_states(states, observation, conventions, agents)
        used += _bucket_bytes(ep)
        if used > budget:
            bar.close()
            raise ConfigError(
                f"learner.cache_mb={learner.cache_mb}: the rendered demonstrations of "
                f"learner.dataset pass it at episode {i + 1} of {len(reader)} "
                f"({reader.files[i]}); raise learner.cache_mb or lower "
                f"learner.agents_per_episode={cap}"
            )
        steps += int(ep.mask.sum())
        (val if i in val_idx else train).setdefault(ep.actions.shape[0], []).append(ep)
    bar.close()
    info = {
        "episodes": len(reader),
        "agent_steps": steps,
        "val_episodes": len(val_idx),
        "megabytes": used / 2**20,
    }

    def build(groups: dict[int, list[ImitationEpisode]]) -> list[_Sequences]:
        out = []
        for t in sorted(groups):
            out.append(_to_sequences(groups[t]))
            groups[t].clear()  # free the episodes as their bucket is built
        return out

    return build(train), build(val), info


def windows(sources: list[_Sequences]) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Per source: its sequences' active lengths ``(S,)`` and the usable ones (at least one
    active step); and the sources' sampling weights ``(K,)``, proportional to their active steps."""
    lengths = [s.mask.sum(axis=1) for s in sources]
    usable = [np.flatnonzero(n > 0) for n in lengths]
    weight = np.array([float(n.sum()) for n in lengths], dtype=np.float64)
    return lengths, usable, weight


def _batch(
    seqs: _Sequences,
    idx: np.ndarray,
    start: np.ndarray,
    length: int,
    device: torch.device | None = None,
):
    """Windows ``start (B,)`` + ``length`` of the sequences ``idx (B,)``, time first
    (``(L, B, ...)``), on ``device`` (the maps travel as float16 and are widened there)."""
    t = start[:, None] + np.arange(length)[None, :]  # (B, L)
    rows = idx[:, None]
    dev = device or torch.device("cpu")

    def put(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a)).to(dev, non_blocking=True)

    maps = put(seqs.maps[rows, t]).float().transpose(0, 1)
    goal = put(seqs.goal_vector[rows, t]).transpose(0, 1)
    actions = put(seqs.actions[rows, t]).T
    valid = put(seqs.valid[rows, t]).transpose(0, 1)
    mask = put(seqs.mask[rows, t]).T
    return maps, goal, actions, valid, mask


def _device(net: Primal2Net) -> torch.device:
    return net.lstm.weight.device


@torch.inference_mode()
def evaluate_sequences(
    net: Primal2Net, sources: _Sequences | list[_Sequences], batch: int = 64
) -> dict:
    """Accuracy against the expert and valid rate of the argmax action, on whole sequences."""
    hits = total = valid_hits = 0
    for seqs in [sources] if isinstance(sources, _Sequences) else sources:
        t_len = seqs.actions.shape[1]
        for k in range(0, seqs.actions.shape[0], batch):
            idx = np.arange(k, min(k + batch, seqs.actions.shape[0]))
            start = np.zeros(idx.size, np.int64)
            maps, goal, actions, valid, mask = _batch(seqs, idx, start, t_len, _device(net))
            out = net.unroll(maps, goal)
            best = out.logits.argmax(dim=-1)
            hits += int(((best == actions) & mask).sum())
            valid_hits += int((valid.gather(-1, best.unsqueeze(-1)).squeeze(-1) & mask).sum())
            total += int(mask.sum())
    return {"accuracy": hits / max(total, 1), "valid_rate": valid_hits / max(total, 1)}


def mean_stats(rows: list[dict]) -> dict:
    """Per-key means of a list of stats dicts."""
    return {k: float(np.mean([r[k] for r in rows if k in r])) for k in rows[0]} if rows else {}


def bc_step(
    net: Primal2Net,
    opt: torch.optim.Optimizer,
    seqs: _Sequences,
    usable: np.ndarray,
    lengths: np.ndarray,
    length: int,
    rng: np.random.Generator,
    learner: BCConfig,
) -> dict:
    """One behaviour-cloning step on ``learner.batch_size`` random windows of ``length`` steps of
    the ``usable (U,)`` sequences (``lengths (S,)`` active steps each); returns its stats."""
    idx = rng.choice(usable, size=learner.batch_size)
    start = rng.integers(0, np.maximum(lengths[idx] - length, 0) + 1)
    maps, goal, actions, valid, mask = _batch(seqs, idx, start, length, _device(net))
    out = net.unroll(maps, goal)
    logits = out.logits[mask]
    loss, _, imitate = convention_imitation_loss(
        logits, actions[mask], valid[mask], learner.invalid_labels
    )
    stats = {
        "imitation_loss": float(loss.detach()),
        "imitated": float(imitate.float().mean()),
        "agent_steps": float(mask.sum()),
    }
    if learner.bc_valid:
        lv = valid_loss(logits, valid[mask])
        loss = loss + learner.loss.valid_coef * lv
        stats["valid_loss"] = float(lv.detach())
    opt.zero_grad(set_to_none=True)
    loss.backward()
    stats["grad_norm"] = float(
        torch.nn.utils.clip_grad_norm_(net.parameters(), learner.loss.grad_clip)
    )
    opt.step()
    with torch.no_grad():
        best = logits.argmax(dim=-1)
        stats["accuracy"] = float((best == actions[mask]).float().mean())
        stats["valid_rate"] = float(valid[mask].gather(-1, best.unsqueeze(-1)).float().mean())
    return stats


def train_bc(cfg: Config, session: TrainingSession, progress=None) -> TrainingSession:
    """Behaviour cloning until the budget is spent (see the module docstring).

    Raises:
        ConfigError: ``cfg.learner`` is not a :class:`BCConfig`, or its dataset holds nothing
            to imitate.
    """
    learner = cfg.learner
    if not isinstance(learner, BCConfig):
        raise ConfigError(f"learner={learner.name}: train_bc needs learner=bc")
    torch.set_num_threads(learner.threads)
    train, val, info = load_sequences(
        learner,
        cfg.observation,
        cfg.conventions,
        progress=progress is not None and progress.enabled,
    )
    session.metrics.log(session.episode, "data", {k: float(v) for k, v in info.items()})
    # Windows that hold at least one active step; each step draws one source (episode length)
    # in proportion to its active steps.
    lengths, usable, weight = windows(train)
    if weight.sum() == 0:
        raise ConfigError(f"learner.dataset={learner.dataset}: no active agent steps to imitate")
    rng = np.random.default_rng([learner.seed, session.episode])
    net, opt = session.net, session.optimizer
    for group in opt.param_groups:
        group["lr"] = learner.bc_lr
    session.install_signal_handlers()
    window: list[dict] = []
    meter = Meter(session.metrics, progress, session.episode, learner.log_every)
    try:
        while not session.out_of_budget():
            j = int(rng.choice(len(train), p=weight / weight.sum()))
            length = min(learner.seq_len, train[j].actions.shape[1])
            stats = bc_step(net, opt, train[j], usable[j], lengths[j], length, rng, learner)
            window.append(stats)
            session.episode += 1
            if meter.due(session.episode):
                session.metrics.log(session.episode, "bc", mean_stats(window))
                window = []
            meter.episode(session.episode, int(stats["agent_steps"]), stats)
            if session.episode % learner.checkpoint_every == 0:
                if val:
                    session.metrics.log(session.episode, "bc_val", evaluate_sequences(net, val))
                session.checkpoint("latest")
    finally:
        session.restore_signal_handlers()
    if val:
        final = evaluate_sequences(net, val)
        session.metrics.log(session.episode, "bc_val", final)
        session.extra["val"] = final
    session.extra["train"] = (
        evaluate_sequences(net, train) if sum(t.actions.shape[0] for t in train) <= 4096 else {}
    )
    return session
