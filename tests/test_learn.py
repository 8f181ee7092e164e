"""Training: A3C + imitation (in-process and on Ray), behaviour cloning, checkpoints, resume."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.config import (
    TINY_A3C,
    TINY_TRAINING,
    compose_a3c,
    compose_config,
    training_episode,
)

from primal2.config import Config
from primal2.learn.a3c import train_a3c
from primal2.learn.bc import train_bc
from primal2.learn.rollouts import collect_rl_episode, sample_valid
from primal2.learn.session import TrainingSession
from primal2.learn.training_log import read_metrics
from primal2.learn.workers import Kind, TrainingWorker
from primal2.policy.checkpoint import load_checkpoint
from primal2.policy.net import make_net

ROOT = Path(__file__).resolve().parents[1]
TINY = TINY_A3C


compose_cfg = compose_a3c
env_of = training_episode


def worker(cfg: Config, kind: Kind) -> TrainingWorker:
    return TrainingWorker(*TrainingWorker.args(cfg, kind))


def test_sample_valid_never_picks_an_invalid_action():
    rng = np.random.default_rng(0)
    probs = np.full((1000, 5), 0.2)
    valid = rng.random((1000, 5)) < 0.5
    valid[:, 0] = True
    a = sample_valid(probs, valid, rng)
    assert valid[np.arange(1000), a].all()
    # Uniform over the valid ones: each allowed action gets its share.
    only = np.zeros((20000, 5), dtype=bool)
    only[:, [0, 3]] = True
    a = sample_valid(np.full((20000, 5), 0.2), only, rng)
    assert set(np.unique(a)) == {0, 3}
    assert abs((a == 3).mean() - 0.5) < 0.02


def test_rl_episode_is_cut_into_segments_at_goals_and_at_the_end():
    cfg = compose_cfg("learner.rl_steps=40", "learner.max_segment=16")
    env = env_of(cfg, 3, 40)
    net = make_net(cfg.policy, cfg.observation)
    ep = collect_rl_episode(env, net, np.random.default_rng(0), max_segment=16)
    steps = sum(len(s) for s in ep.segments)
    assert env.num_agents == 4
    assert steps == 40 * env.num_agents  # lifelong: every agent acts every step
    assert all(len(s) <= 16 for s in ep.segments)
    terminal = [s for s in ep.segments if s.bootstrap == 0.0 and s.rewards[-1] > 0]
    assert len(terminal) == int(ep.stats["goals_reached"])  # one terminal segment per arrival
    assert ep.stats["sampled_valid_rate"] == 1.0
    for s in ep.segments:
        assert s.maps.shape[1:] == (11, 11, 11) and s.valid[np.arange(len(s)), s.actions].all()


def test_a3c_in_process_trains_logs_and_checkpoints(tmp_path):
    cfg = compose_cfg(
        "ray.enabled=false",
        "learner.max_episodes=4",
        "learner.checkpoint_every=2",
        "learner.log_every=1",
    )
    session = TrainingSession(cfg, tmp_path)
    before = [p.detach().clone() for p in session.net.parameters()]
    train_a3c(cfg, session)
    session.finish()
    assert session.episode == 4
    assert any(not torch.equal(a, b) for a, b in zip(before, session.net.parameters(), strict=True))
    kinds = {r["kind"] for r in read_metrics(tmp_path / "metrics.jsonl")}
    assert {"rl", "il"} <= kinds
    rl = next(r for r in read_metrics(tmp_path / "metrics.jsonl") if r["kind"] == "rl")
    for key in (
        "reward",
        "episode_length",
        "valid_rate",
        "throughput",
        "value_loss",
        "policy_loss",
        "valid_loss",
        "entropy_loss",
        "learning_rate",
    ):
        assert key in rl
    ck = load_checkpoint(tmp_path / "checkpoints" / "final.pt", cfg.observation, cfg.policy)
    assert ck.episode == 4
    assert (tmp_path / "training_curves.png").stat().st_size > 1000


def test_resume_continues_with_identical_step_count_and_optimizer_state(tmp_path):
    cfg = compose_cfg("ray.enabled=false", "learner.max_episodes=3", "learner.checkpoint_every=1")
    first = TrainingSession(cfg, tmp_path)
    train_a3c(cfg, first)
    first.checkpoint("latest")
    saved_opt = first.optimizer.state_dict()
    saved_net = {k: v.clone() for k, v in first.net.state_dict().items()}
    first.metrics.close()

    cfg2 = compose_cfg("ray.enabled=false", "learner.max_episodes=5", "learner.resume=true")
    again = TrainingSession(cfg2, tmp_path)
    assert again.episode == 3
    for k, v in again.net.state_dict().items():
        assert torch.equal(v, saved_net[k])
    opt = again.optimizer.state_dict()
    assert len(opt["state"]) == len(saved_opt["state"])
    for k, st in saved_opt["state"].items():
        for name, value in st.items():
            assert torch.equal(torch.as_tensor(opt["state"][k][name]), torch.as_tensor(value)), name
    train_a3c(cfg2, again)
    assert again.episode == 5


def test_critic_warmup_updates_the_value_head_only():
    cfg = compose_cfg("ray.enabled=false", "learner.critic_warmup=3", "learner.update=gradients")
    rl = worker(cfg, Kind.rl)
    weights = make_net(cfg.policy, cfg.observation).state_dict()
    names = [name for name, _ in rl.net.named_parameters()]
    for episode, warm in ((2, True), (3, False)):
        out = rl.job(weights, episode)
        assert out["stats"]["critic_warmup"] == float(warm) and out["gradients"]
        total = [
            sum(float(np.abs(g[i]).sum()) for g in out["gradients"]) for i in range(len(names))
        ]
        moved = {name for name, t in zip(names, total, strict=True) if t > 0}
        if warm:
            assert moved == {"value_head.weight"}
        else:
            assert {"value_head.weight", "policy_head.weight", "torso.0.weight"} <= moved


def test_episode_gradient_is_the_length_weighted_mean_of_the_segment_gradients():
    from primal2.learn.gradients import episode_gradient, segment_gradient

    cfg = compose_cfg("learner.rl_steps=40", "learner.max_segment=16")
    env = env_of(cfg, 3, 40)
    torch.manual_seed(0)
    net = make_net(cfg.policy, cfg.observation)
    ep = collect_rl_episode(env, net, np.random.default_rng(0), max_segment=16)
    lengths = np.array([len(s) for s in ep.segments], dtype=np.float64)
    assert len(set(lengths)) > 1  # padding is exercised
    per_segment = [segment_gradient(net, s, cfg.learner.loss)[0] for s in ep.segments]
    expected = [
        sum(w * g[i] for w, g in zip(lengths / lengths.sum(), per_segment, strict=True))
        for i in range(len(per_segment[0]))
    ]
    # Small chunks: several chunks of different widths add up to the same gradient.
    for chunk_steps in (1024, 20):
        got, terms = episode_gradient(net, ep.segments, cfg.learner.loss, chunk_steps=chunk_steps)
        for g, e in zip(got, expected, strict=True):
            np.testing.assert_allclose(g, e, rtol=1e-4, atol=1e-7)
    assert set(terms) >= {"total", "value", "policy", "valid", "entropy"}
    # Value head only (a critic warm-up, run without autograd below the head): the full
    # gradient's value-head part, and zero everywhere else.
    names = [name for name, _ in net.named_parameters()]
    head = names.index("value_head.weight")
    for fn in (
        lambda vho: episode_gradient(net, ep.segments, cfg.learner.loss, value_head_only=vho)[0],
        lambda vho: segment_gradient(net, ep.segments[0], cfg.learner.loss, vho)[0],
    ):
        full, warm = fn(False), fn(True)
        moved = {n for n, g in zip(names, warm, strict=True) if np.abs(g).sum() > 0}
        assert moved == {"value_head.weight"}
        np.testing.assert_allclose(warm[head], full[head], rtol=1e-5, atol=1e-8)


def test_rl_update_episode_sends_one_gradient_per_episode():
    weights = make_net(*_net_cfg()).state_dict()
    steps = {}
    for mode in ("segment", "episode"):
        rl = worker(
            compose_cfg(
                "ray.enabled=false", f"learner.rl_update={mode}", "learner.update=gradients"
            ),
            Kind.rl,
        )
        out = rl.job(weights, 5)
        steps[mode] = (len(out["gradients"]), out["stats"]["segments"])
        assert out["stats"]["optimizer_steps"] == len(out["gradients"])
    assert steps["episode"][0] == 1
    assert steps["segment"][0] == steps["segment"][1] == steps["episode"][1] >= 4


@pytest.mark.parametrize("il_valid", [True, False])
def test_a3c_imitation_episodes_follow_il_valid(il_valid):
    from primal2.learn.gradients import imitation_gradient
    from primal2.learn.rollouts import collect_imitation_episode
    from primal2.planners.base import make_planner

    cfg = compose_cfg(f"learner.il_valid={il_valid}", "learner.update=gradients")
    il = worker(cfg, Kind.il)
    weights = {k: v.clone() for k, v in il.net.state_dict().items()}
    out = il.job(weights, 0)
    assert out["kind"] == "il"
    assert ("valid_loss" in out["stats"]) == il_valid
    assert 0.0 <= out["stats"]["valid_rate"] <= 1.0
    # The worker's gradient is the imitation gradient with the valid loss exactly when il_valid.
    ep = collect_imitation_episode(env_of(cfg, 0, cfg.learner.il_steps), make_planner(cfg.expert))
    net = make_net(cfg.policy, cfg.observation)
    net.load_state_dict(weights)
    for with_valid in (True, False):
        g, _ = imitation_gradient(net, ep, cfg.learner.loss, with_valid, cfg.learner.invalid_labels)
        same = all(
            np.allclose(a, b, atol=1e-6) for a, b in zip(g, out["gradients"][0], strict=True)
        )
        assert same == (with_valid == il_valid)


@pytest.mark.parametrize("update", ["gradients", "experience"])
def test_an_imitation_worker_replays_a_recorded_dataset(update):
    tiny = ROOT / "datasets" / "fixtures" / "tiny"
    cfg = compose_cfg(
        "learner.il_source=dataset", f"learner.dataset=[{tiny}]", f"learner.update={update}"
    )
    il = worker(cfg, Kind.il)
    assert il.expert is None and len(il.reader) > 0
    out = il.job({k: v.clone() for k, v in il.net.state_dict().items()}, 3)
    if update == "gradients":
        assert out["kind"] == "il" and len(out["gradients"]) == 1
    else:
        assert out["kind"] == "il" and out["imitation"].maps.dtype == np.float16
        assert out["imitation"].mask.any()
    assert out["stats"]["episode_length"] > 0


def test_bc_valid_is_not_a_key_of_a3c():
    with pytest.raises(Exception, match=r"learner\.bc_valid"):
        compose_cfg("learner.bc_valid=false")


def _net_cfg():
    cfg = compose_cfg()
    return cfg.policy, cfg.observation


def test_rl_update_rejects_an_unknown_mode():
    with pytest.raises(Exception, match="rl_update"):
        compose_cfg("learner.rl_update=team")


def test_the_initial_weights_follow_learner_seed(tmp_path):
    def weights(seed: int, run: str) -> list[torch.Tensor]:
        cfg = compose_cfg("ray.enabled=false", f"learner.seed={seed}")
        return [p.detach().clone() for p in TrainingSession(cfg, tmp_path / run).net.parameters()]

    a, b, c = weights(3, "a"), weights(3, "b"), weights(4, "c")
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(torch.equal(x, z) for x, z in zip(a, c, strict=True))


def test_resume_without_a_checkpoint_is_a_clear_error(tmp_path):
    from primal2.errors import ConfigError

    cfg = compose_cfg("ray.enabled=false", "learner.resume=true")
    with pytest.raises(ConfigError, match=r"latest\.pt"):
        TrainingSession(cfg, tmp_path)


def _record_tiny_dataset(root: Path, name: str = "tiny") -> Path:
    from primal2.data.dataset import record_dataset

    cfg = compose_config(
        "task=record",
        "expert=greedy",
        f"dataset.name={name}",
        f"dataset.root={root}",
        "dataset.episodes=2",
        "dataset.worlds.size_range=[10,10]",
        "dataset.worlds.team_range=[4,4]",
        "dataset.max_steps=24",
        "ray.enabled=false",
    )
    record_dataset(cfg.dataset, cfg.expert, cfg.ray, progress=False)
    return root / name


@pytest.mark.slow
def test_bc_overfits_a_tiny_recorded_dataset(tmp_path):
    data = _record_tiny_dataset(tmp_path / "datasets")
    cfg = compose_config(
        "task=train",
        *TINY_TRAINING,
        "learner=bc",
        f"learner.dataset=[{data}]",
        "learner.max_episodes=800",
        "learner.seq_len=16",
        "learner.bc_valid=false",
        "learner.batch_size=4",
        "learner.val_fraction=0",
        "learner.bc_lr=3e-3",
        "learner.checkpoint_every=1000",
    )
    # lr 1e-2 for 500 steps ended anywhere in 0.90-0.97 (the weights' initialisation is not
    # seeded); 3e-3 for 800 steps reached 1.0 in every try.
    session = TrainingSession(
        cfg,
        tmp_path / "run",
        optimizer_factory=lambda n: torch.optim.NAdam(n.parameters(), lr=3e-3),
    )
    train_bc(cfg, session)
    assert session.extra["train"]["accuracy"] > 0.95


@pytest.mark.slow
def test_a3c_on_ray_survives_a_killed_worker(tmp_path):
    import ray

    cfg = compose_cfg(
        "learner.max_episodes=8",
        "learner.rl_workers=1",
        "learner.il_workers=1",
        "ray.num_cpus=2",
        "learner.checkpoint_every=100",
    )
    session = TrainingSession(cfg, tmp_path)
    killed = {}

    class Killer:
        """A progress object that kills one worker's process after the first episode."""

        def set(self, **figures):
            pass

        def note(self, text):
            pass

        def update(self, n=1, **figures):
            if killed or session.episode < 1:
                return
            import psutil

            # Only this test's own cluster: its workers descend from this driver's raylet.
            for proc in psutil.Process().children(recursive=True):
                with contextlib.suppress(psutil.Error):
                    if "ray::TrainingWorker" in " ".join(proc.cmdline()):
                        os.kill(proc.pid, signal.SIGKILL)
                        killed["pid"] = proc.pid
                        break

    train_a3c(cfg, session, progress=Killer())
    assert killed, "no worker was killed"
    assert session.episode == 8
    events = [r for r in read_metrics(tmp_path / "metrics.jsonl") if r["kind"] == "events"]
    # One killed worker is one restart, however many polls see it restarting.
    assert [e["worker_restarts"] for e in events] == [1.0]
    assert not ray.is_initialized()


def _train_cmd(run_dir: Path, *overrides: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "primal2",
        "task=train",
        *TINY,
        "ray.enabled=false",
        f"hydra.run.dir={run_dir}",
        "task.progress=false",
        *overrides,
    ]


def _sigterm_once_checkpointed(cmd: list[str], run: Path, cwd: Path) -> dict:
    """Start the training command ``cmd``, SIGTERM it once it has written latest.pt, and return
    its summary line (after checking that it exited cleanly)."""
    p = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        cwd=cwd,
    )
    latest = run / "checkpoints" / "latest.pt"
    deadline = time.time() + 240
    while not latest.exists() and time.time() < deadline:
        time.sleep(1)
    assert latest.exists()
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 0
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["stopped_by_signal"] is True
    return summary


@pytest.mark.slow
def test_sigterm_stops_a_ray_run_with_a_checkpoint(tmp_path):
    # Ray's core handles SIGTERM by aborting; the session's handler must win.
    run = tmp_path / "run"
    cmd = [c for c in _train_cmd(run, "learner.max_episodes=100000") if c != "ray.enabled=false"]
    summary = _sigterm_once_checkpointed(
        [*cmd, "ray.num_cpus=2", "learner.checkpoint_every=2"], run, tmp_path
    )
    final = load_checkpoint(run / "checkpoints" / "final.pt")
    assert final.episode == summary["episodes"] > 0


@pytest.mark.slow
def test_sigterm_checkpoints_and_sigkill_resumes(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    latest = run / "checkpoints" / "latest.pt"
    cmd = _train_cmd(run, "learner.max_episodes=100000", "learner.checkpoint_every=2")
    done = _sigterm_once_checkpointed(cmd, run, tmp_path)["episodes"]
    assert load_checkpoint(latest).episode == done

    # A SIGKILL loses at most the episodes since the last periodic checkpoint.
    p = subprocess.Popen(
        _train_cmd(
            run, "learner.max_episodes=100000", "learner.checkpoint_every=2", "learner.resume=true"
        ),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
        cwd=tmp_path,
    )
    deadline = time.time() + 240
    while load_checkpoint(latest).episode < done + 2 and time.time() < deadline:
        time.sleep(1)
    p.kill()
    p.wait()
    resumed_from = load_checkpoint(latest).episode
    assert resumed_from >= done + 2
    out = subprocess.run(
        _train_cmd(run, f"learner.max_episodes={resumed_from + 1}", "learner.resume=true"),
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1])["episodes"] == resumed_from + 1
