"""DAgger (primal2.learn.dagger) and the imitation of labels the conventions forbid
(``learner.invalid_labels``): exact values on hand-made sequences, and a short run."""

from __future__ import annotations

import contextlib
import dataclasses

import numpy as np
import pytest
import torch
from helpers.config import TINY_TRAINING, compose_config

from primal2.config import Config
from primal2.errors import ConfigError
from primal2.learn.bc import _Sequences, bc_step
from primal2.learn.dagger import DaggerCollector, _Ring, mix, train_dagger
from primal2.learn.rollouts import ImitationEpisode
from primal2.learn.session import TrainingSession
from primal2.learn.training_log import read_metrics
from primal2.policy.config import InvalidLabels
from primal2.policy.losses import imitation_loss, imitation_targets
from primal2.policy.net import make_net

TINY = [
    *TINY_TRAINING,
    "learner=dagger",
    "expert=pibt",
    "learner.worlds.size_range=[10,12]",
    "learner.worlds.team_range=[4,6]",
    "learner.worlds.warehouse_fraction=0",
    "learner.episode_steps=12",
    "learner.batch_size=4",
    "learner.seq_len=8",
    "learner.dagger_steps=2",
    "learner.log_every=1",
    "ray.enabled=false",
]


def compose_cfg(*overrides: str) -> Config:
    return compose_config("task=train", *TINY, *overrides)


def collector_of(cfg: Config) -> DaggerCollector:
    return DaggerCollector(*DaggerCollector.args(cfg))


# ---------------------------------------------------------------------- invalid labels

ACTIONS = torch.tensor([1, 2, 0, 4])
VALID = torch.tensor(
    [
        [1, 1, 0, 0, 0],  # 1 allowed
        [1, 0, 0, 0, 0],  # 2 forbidden
        [1, 0, 0, 0, 0],  # staying is allowed
        [1, 1, 1, 1, 0],  # 4 forbidden
    ],
    dtype=torch.bool,
)


def test_keep_imitates_every_label():
    target, imitate = imitation_targets(ACTIONS, VALID, "keep")
    assert target.tolist() == [1, 2, 0, 4]
    assert imitate.tolist() == [True, True, True, True]


def test_drop_leaves_out_the_forbidden_labels():
    target, imitate = imitation_targets(ACTIONS, VALID, "drop")
    assert target.tolist() == [1, 2, 0, 4]
    assert imitate.tolist() == [True, False, True, False]


def test_stay_replaces_the_forbidden_labels_by_staying():
    target, imitate = imitation_targets(ACTIONS, VALID, "stay")
    assert target.tolist() == [1, 0, 0, 0]
    assert imitate.tolist() == [True, True, True, True]


def test_the_config_enum_is_accepted_and_a_typo_is_rejected():
    cfg = compose_cfg("learner.invalid_labels=drop")
    assert cfg.learner.invalid_labels is InvalidLabels.drop
    _, imitate = imitation_targets(ACTIONS, VALID, cfg.learner.invalid_labels)
    assert imitate.tolist() == [True, False, True, False]
    with pytest.raises(Exception, match="invalid_labels"):
        compose_cfg("learner.invalid_labels=skip")
    with pytest.raises(ValueError, match="skip"):
        imitation_targets(ACTIONS, VALID, "skip")


def _sequences(actions: np.ndarray, valid: np.ndarray) -> _Sequences:
    s, t = actions.shape
    rng = np.random.default_rng(0)
    return _Sequences(
        maps=rng.random((s, t, 11, 11, 11)).astype(np.float16),
        goal_vector=rng.random((s, t, 3)).astype(np.float32),
        actions=actions.astype(np.int64),
        valid=valid,
        mask=np.ones((s, t), dtype=bool),
    )


@pytest.mark.parametrize("how", ["keep", "drop", "stay"])
def test_bc_step_imitates_by_the_rule(how):
    """The imitation loss of one step equals the cross-entropy on the targets of the rule."""
    torch.manual_seed(0)
    cfg = compose_cfg(f"learner.invalid_labels={how}", "learner.bc_valid=false")
    net = make_net(cfg.policy, cfg.observation)
    actions = np.array([[1, 2, 3, 4]])
    valid = np.ones((1, 4, 5), dtype=bool)
    valid[0, 1, 2] = valid[0, 3, 4] = False  # steps 1 and 3: the label is forbidden
    seqs = _sequences(actions, valid)
    maps = torch.from_numpy(seqs.maps.astype(np.float32)).transpose(0, 1)
    with torch.no_grad():
        logits = net.unroll(maps, torch.from_numpy(seqs.goal_vector).transpose(0, 1)).logits[:, 0]
    expected = {
        "keep": imitation_loss(logits, torch.tensor([1, 2, 3, 4])),
        "drop": imitation_loss(logits[[0, 2]], torch.tensor([1, 3])),
        "stay": imitation_loss(logits, torch.tensor([1, 0, 3, 0])),
    }[how]
    opt = torch.optim.SGD(net.parameters(), lr=0.0)
    learner = dataclasses.replace(cfg.learner, batch_size=1)
    stats = bc_step(
        net, opt, seqs, np.array([0]), np.array([4]), 4, np.random.default_rng(0), learner
    )
    assert stats["imitation_loss"] == pytest.approx(float(expected), rel=1e-5)
    assert stats["imitated"] == (0.5 if how == "drop" else 1.0)


def test_bc_step_with_every_label_dropped_still_trains_the_valid_head():
    cfg = compose_cfg("learner.invalid_labels=drop")
    net = make_net(cfg.policy, cfg.observation)
    valid = np.zeros((1, 3, 5), dtype=bool)
    valid[..., 0] = True
    seqs = _sequences(np.array([[1, 2, 3]]), valid)
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    before = [p.detach().clone() for p in net.parameters()]
    learner = dataclasses.replace(cfg.learner, batch_size=1)
    stats = bc_step(
        net, opt, seqs, np.array([0]), np.array([3]), 3, np.random.default_rng(0), learner
    )
    assert stats["imitation_loss"] == 0.0 and stats["imitated"] == 0.0
    assert stats["valid_loss"] > 0
    assert any(not torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))


# ---------------------------------------------------------------------- the data mix


def test_mix_in_proportion_to_active_steps_by_default():
    w = np.array([10.0, 30.0, 60.0])
    assert mix(w, 2, True, None).tolist() == [10.0, 30.0, 60.0]


def test_mix_gives_the_recorded_data_its_fraction():
    np.testing.assert_allclose(mix(np.array([10.0, 30.0, 60.0]), 2, True, 0.3), [0.075, 0.225, 0.7])
    # an empty buffer, or no recorded data: the weights as they are
    assert mix(np.array([10.0, 30.0]), 2, False, 0.3).tolist() == [10.0, 30.0]
    assert mix(np.array([5.0]), 0, True, 0.3).tolist() == [5.0]


def test_a_dataset_fraction_outside_0_1_is_rejected():
    with pytest.raises(ConfigError, match=r"learner\.dataset_fraction=1\.5"):
        compose_cfg("learner.dataset_fraction=1.5")


# ---------------------------------------------------------------------- the buffer


def _episode(t: int, n: int, action: int) -> ImitationEpisode:
    return ImitationEpisode(
        maps=np.zeros((t, n, 11, 11, 11), np.float32),
        goal_vector=np.zeros((t, n, 3), np.float32),
        actions=np.full((t, n), action, np.int64),
        valid=np.ones((t, n, 5), bool),
        mask=np.ones((t, n), bool),
    )


def test_ring_keeps_the_newest_sequences():
    ring = _Ring(capacity=3, length=4)
    ring.add(_episode(4, 2, action=1))
    ring.add(_episode(2, 2, action=2))  # a shorter episode: the rest of its rows is inactive
    assert len(ring) == 3
    assert ring.seqs.actions[:, 0].tolist() == [2, 1, 2]  # row 0 was overwritten
    assert ring.seqs.mask.sum(axis=1).tolist() == [2, 4, 2]
    ring.add(_episode(6, 1, action=3))  # longer than the buffer's length: cut
    assert ring.seqs.actions[1].tolist() == [3, 3, 3, 3]


# ---------------------------------------------------------------------- collection and training


def test_collector_labels_every_step_with_the_expert():
    cfg = compose_cfg("learner.agents_per_episode=3")
    collector = collector_of(cfg)
    weights = make_net(cfg.policy, cfg.observation).state_dict()
    ep, stats = collector.collect(weights, episode=0, beta=1.0)
    t, n = ep.actions.shape
    assert t == 12 and n == 3
    assert ep.maps.shape == (12, 3, 11, 11, 11) and ep.valid.shape == (12, 3, 5)
    assert stats["agreement"] == 1.0  # beta=1: every agent took the expert's action
    lab = ep.actions[ep.mask]
    assert stats["expert_valid_rate"] == pytest.approx(
        ep.valid[ep.mask][np.arange(lab.size), lab].mean()
    )
    assert 4 <= stats["team"] <= 6


def test_a_step_the_expert_timed_out_on_is_played_by_the_policy_and_not_imitated():
    cfg = compose_cfg("learner.agents_per_episode=0")
    collector = collector_of(cfg)
    expert_act = collector.expert.act
    calls = []

    def act(env, budget):  # every third call times out, answering "everyone waits"
        calls.append(budget)
        if len(calls) % 3 == 0:
            collector.expert.last_info = {"timed_out": True}
            return np.zeros(env.num_agents, dtype=np.int64)
        collector.expert.last_info = {}
        return expert_act(env, budget)

    collector.expert.act = act
    weights = make_net(cfg.policy, cfg.observation).state_dict()
    ep, stats = collector.collect(weights, episode=0, beta=1.0)
    t = ep.actions.shape[0]
    timed_out = np.arange(t) % 3 == 2
    assert stats["unlabelled_steps"] == timed_out.sum() == 4
    assert not ep.mask[timed_out].any()  # no label on those steps
    assert ep.mask[~timed_out].all()  # nobody leaves in a lifelong episode
    assert stats["agreement"] == 1.0  # beta=1 takes the expert's action on labelled steps only


def test_dagger_trains_logs_and_checkpoints(tmp_path):
    cfg = compose_cfg(
        "learner.max_episodes=2", "learner.invalid_labels=drop", "learner.checkpoint_every=1"
    )
    session = TrainingSession(cfg, tmp_path)
    before = [p.detach().clone() for p in session.net.parameters()]
    train_dagger(cfg, session)
    session.finish()
    assert session.episode == 2
    assert any(not torch.equal(a, b) for a, b in zip(before, session.net.parameters(), strict=True))
    rows = read_metrics(tmp_path / "metrics.jsonl")
    dagger = [r for r in rows if r["kind"] == "dagger"]
    bc = [r for r in rows if r["kind"] == "bc"]
    assert [r["buffer"] for r in dagger][-1] > 0
    assert bc and all(0.0 <= r["imitated"] <= 1.0 for r in bc)
    assert (tmp_path / "checkpoints" / "final.pt").exists()


@pytest.mark.slow
def test_dagger_on_ray_trains_at_most_dagger_steps_per_episode(tmp_path, monkeypatch):
    import primal2.learn.dagger as dagger

    calls = []
    real = dagger.bc_step

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(dagger, "bc_step", counting)
    cfg = compose_cfg(
        "ray.enabled=true",
        "ray.num_cpus=2",
        "learner.max_episodes=3",
        "learner.dagger_steps=2",
        "learner.dagger_workers=1",
    )
    session = TrainingSession(cfg, tmp_path)
    train_dagger(cfg, session)
    session.finish()
    assert session.episode == 3
    # two steps per collected episode, plus one episode of lead for the one worker
    assert 0 < len(calls) <= 2 * (3 + 1)


@pytest.mark.slow
def test_dagger_on_ray_logs_one_restart_per_killed_collector(tmp_path):
    import os
    import signal

    import psutil

    cfg = compose_cfg(
        "ray.enabled=true", "ray.num_cpus=2", "learner.max_episodes=4", "learner.dagger_workers=1"
    )
    session = TrainingSession(cfg, tmp_path)
    killed = []

    class Killer:
        """A progress object that kills the collector's process after the first episode."""

        def set(self, **figures):
            pass

        def note(self, text):
            pass

        def update(self, n=1, **figures):
            if killed or session.episode < 1:
                return
            # Only this test's own cluster: its collectors descend from this driver's raylet.
            for proc in psutil.Process().children(recursive=True):
                with contextlib.suppress(psutil.Error):
                    if "ray::DaggerCollector" in " ".join(proc.cmdline()):
                        os.kill(proc.pid, signal.SIGKILL)
                        killed.append(proc.pid)
                        break

    train_dagger(cfg, session, progress=Killer())
    assert killed, "no collector was killed"
    assert session.episode == 4
    events = [r for r in read_metrics(tmp_path / "metrics.jsonl") if r["kind"] == "events"]
    assert [e["worker_restarts"] for e in events] == [1.0]
