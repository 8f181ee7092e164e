"""Training that scales: devices, experience-sending A3C, several worlds per worker, TensorBoard,
the learners' progress, worker-count checks, and (slow) a two-node Ray cluster that loses a node.
"""

from __future__ import annotations

import io
import threading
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

from primal2.errors import ConfigError
from primal2.learn.a3c import train_a3c
from primal2.learn.meter import Meter
from primal2.learn.rollouts import collect_rl_episode, collect_rl_episodes
from primal2.learn.session import TrainingSession
from primal2.learn.training_log import MetricsLog, read_metrics
from primal2.policy.device import resolve_device
from primal2.policy.net import InferenceNet, make_net
from primal2.progress import Progress

ROOT = Path(__file__).resolve().parents[1]
TINY_DATA = ROOT / "datasets" / "fixtures" / "tiny"
TINY = TINY_A3C
cuda = pytest.mark.cuda
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


compose_cfg = compose_a3c
env_of = training_episode


# ------------------------------------------------------------------------------ devices
@pytest.mark.parametrize(
    "override,key",
    [
        ("learner.device=gpu", "learner.device"),
        ("learner.device=cuda:x", "learner.device"),
        ("planner=primal2 planner.device=CUDA", "planner.device"),
    ],
)
def test_a_malformed_device_is_a_config_error_naming_the_key(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")) as e:
        compose_cfg(*override.split())
    assert "auto, cpu, cuda or cuda:N" in str(e.value) and "\n" not in str(e.value)


def test_auto_and_cpu_resolve_without_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto", "learner.device") == torch.device("cpu")
    assert resolve_device("cpu", "learner.device") == torch.device("cpu")


@pytest.mark.parametrize("value", ["cuda", "cuda:0"])
def test_cuda_without_cuda_is_a_config_error_naming_the_key(monkeypatch, value):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=rf"learner\.device={value}: torch sees no CUDA"):
        resolve_device(value, "learner.device")


def test_a_cuda_index_past_the_machines_gpus_is_a_config_error(monkeypatch):
    # A one-GPU machine, as torch reports it.
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("cuda", "planner.device") == torch.device("cuda", 0)
    assert resolve_device("auto", "planner.device") == torch.device("cuda", 0)
    with pytest.raises(ConfigError, match=r"planner\.device=cuda:7: this machine has 1 CUDA"):
        resolve_device("cuda:7", "planner.device")


def test_a_learner_on_a_missing_gpu_stops_before_writing(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    cfg = compose_cfg("learner.device=cuda", "ray.enabled=false")
    run = tmp_path / "run"
    with pytest.raises(ConfigError, match=r"learner\.device=cuda"):
        TrainingSession(cfg, run)
    assert not run.exists() or not any(run.iterdir())


def test_a_planner_on_a_missing_gpu_is_a_config_error(monkeypatch):
    from primal2.planners.base import make_planner
    from primal2.planners.config import PolicyPlannerConfig

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=r"planner\.device=cuda:1"):
        make_planner(PolicyPlannerConfig(checkpoint="lifelong", device="cuda:1"))


# ------------------------------------------------------------------------------ experience
def _train(tmp_path: Path, name: str, *overrides: str) -> TrainingSession:
    cfg = compose_cfg("ray.enabled=false", "learner.checkpoint_every=100", *overrides)
    session = TrainingSession(cfg, tmp_path / name)
    train_a3c(cfg, session)
    return session


@pytest.mark.parametrize("rl_update", ["episode", "segment"])
def test_experience_and_gradients_give_the_same_update(tmp_path, monkeypatch, rl_update):
    """The learner's losses on the workers' experience are the workers' gradients: the same
    weights after the same RL and imitation episodes, whichever side computes them (with the
    maps sent in float32; float16, the default, rounds the goal-distance channel)."""
    import primal2.learn.workers as workers

    monkeypatch.setattr(workers, "EXPERIENCE_MAPS", np.float32)
    common = ("learner.max_episodes=4", f"learner.rl_update={rl_update}", "learner.il_valid=true")
    a = _train(tmp_path, "exp", *common, "learner.update=experience")
    b = _train(tmp_path, "grad", *common, "learner.update=gradients")
    assert a.episode == b.episode == 4
    moved = False
    torch.manual_seed(a.cfg.learner.seed)
    init = make_net(a.cfg.policy, a.cfg.observation)
    for (name, p), q, p0 in zip(
        a.net.named_parameters(), b.net.parameters(), init.parameters(), strict=True
    ):
        torch.testing.assert_close(p, q, rtol=1e-3, atol=1e-5, msg=name)
        moved |= not torch.allclose(p, p0)
    assert moved
    rl = [r for r in read_metrics(a.metrics.path) if r["kind"] == "rl"]
    assert rl and {"value_loss", "policy_loss", "valid_loss", "entropy_loss"} <= set(rl[0])


def test_auto_update_is_experience_on_a_gpu_and_gradients_on_a_cpu():
    from primal2.learn.a3c import resolve_update
    from primal2.learn.config import A3CConfig, A3CUpdate

    auto = A3CConfig()
    assert auto.update == A3CUpdate.auto
    assert resolve_update(auto, torch.device("cpu")) == A3CUpdate.gradients
    assert resolve_update(auto, torch.device("cuda", 0)) == A3CUpdate.experience
    for chosen in (A3CUpdate.experience, A3CUpdate.gradients):
        for device in (torch.device("cpu"), torch.device("cuda", 0)):
            assert resolve_update(A3CConfig(update=chosen), device) == chosen
    # Batched steps need the experience, wherever the learner runs.
    assert resolve_update(A3CConfig(batch_episodes=2), torch.device("cpu")) == (
        A3CUpdate.experience
    )
    with pytest.raises(ConfigError, match=r"learner\.batch_episodes=2 needs learner\.update"):
        A3CConfig(update=A3CUpdate.gradients, batch_episodes=2)


def test_batch_episodes_takes_one_step_per_batch(tmp_path):
    s = _train(
        tmp_path,
        "run",
        "learner.max_episodes=5",
        "learner.rl_update=episode",
        "learner.batch_episodes=2",
        "learner.il_workers=0",
    )
    assert s.episode == 5
    steps = {int(v["step"]) for v in s.optimizer.state_dict()["state"].values()}
    assert steps == {3}  # episodes 1+2, 3+4, and 5 flushed at the end


def test_several_worlds_per_worker_play_the_episodes_they_play_alone():
    cfg = compose_cfg()
    torch.manual_seed(0)
    net = InferenceNet(make_net(cfg.policy, cfg.observation))
    rngs = [np.random.default_rng(i) for i in range(3)]
    together = collect_rl_episodes([env_of(cfg, i, 16) for i in range(3)], net, rngs)
    for i, ep in enumerate(together):
        alone = collect_rl_episode(env_of(cfg, i, 16), net, np.random.default_rng(i))
        assert len(ep.segments) == len(alone.segments)
        for x, y in zip(ep.segments, alone.segments, strict=True):
            assert np.array_equal(x.actions, y.actions)
            np.testing.assert_allclose(x.values, y.values, atol=1e-5)
            assert np.array_equal(x.maps, y.maps)
        assert ep.stats["reward"] == pytest.approx(alone.stats["reward"])


def test_worlds_of_different_lengths_play_together():
    """One-shot worlds end when their team has arrived; the others play on."""
    cfg = compose_cfg("learner.worlds.mode=oneshot", "learner.worlds.size_range=[8,8]")
    torch.manual_seed(0)
    net = make_net(cfg.policy, cfg.observation)
    envs = [env_of(cfg, i, 64) for i in range(4)]
    eps = collect_rl_episodes(envs, net, [np.random.default_rng(i) for i in range(4)])
    lengths = [ep.stats["episode_length"] for ep in eps]
    for i, ep in enumerate(eps):
        alone = collect_rl_episode(env_of(cfg, i, 64), net, np.random.default_rng(i))
        assert ep.stats["episode_length"] == alone.stats["episode_length"]
        assert sum(len(s) for s in ep.segments) == sum(len(s) for s in alone.segments)
    assert all(n >= 1 for n in lengths)


def test_worlds_per_worker_counts_each_world_as_an_episode(tmp_path):
    s = _train(
        tmp_path,
        "run",
        "learner.max_episodes=5",
        "learner.worlds_per_worker=3",
        "learner.il_workers=0",
        "learner.log_every=1",
    )
    assert s.episode == 5
    rows = read_metrics(s.metrics.path)
    assert [r["episode"] for r in rows if r["kind"] == "train"] == [1, 2, 3, 4, 5]


# ------------------------------------------------------------------------------ tensorboard
def _scalars(run: Path) -> dict[str, list]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    return {tag: acc.Scalars(tag) for tag in acc.Tags()["scalars"]}


A3C_TAGS = {
    "rl/value_loss",
    "rl/policy_loss",
    "rl/valid_loss",
    "rl/entropy_loss",
    "rl/valid_rate",
    "rl/reward",
    "rl/episode_length",
    "rl/throughput",
    "il/imitation_loss",
    "il/imitation_accuracy",
    "train/episodes_per_minute",
    "train/worker_restarts",
}


def test_a3c_writes_tensorboard_events_from_the_first_episode(tmp_path):
    s = _train(
        tmp_path,
        "run",
        "learner.max_episodes=3",
        "learner.tensorboard=true",
        "learner.log_every=50",
    )
    s.metrics.close()
    scalars = _scalars(s.dir)
    assert A3C_TAGS <= set(scalars), A3C_TAGS - set(scalars)
    assert scalars["rl/policy_loss"][0].step == 1
    assert scalars["train/episodes_per_minute"][0].step == 1


def test_bc_and_dagger_write_tensorboard_events(tmp_path):
    from primal2.learn.bc import train_bc
    from primal2.learn.dagger import train_dagger

    bc = compose_config(
        "task=train",
        *TINY_TRAINING,
        "learner=bc",
        f"learner.dataset=[{TINY_DATA}]",
        "learner.max_episodes=3",
        "learner.tensorboard=true",
        "learner.batch_size=2",
        "learner.seq_len=4",
    )
    s = TrainingSession(bc, tmp_path / "bc")
    train_bc(bc, s)
    s.metrics.close()
    tags = set(_scalars(s.dir))
    assert {"bc/imitation_loss", "bc/valid_loss", "bc/accuracy", "bc/valid_rate"} <= tags
    assert {"train/episodes_per_minute", "train/worker_restarts"} <= tags
    dagger = compose_config(
        "task=train",
        *TINY_TRAINING,
        "learner=dagger",
        "expert=pibt",
        "learner.worlds.size_range=[10,12]",
        "learner.worlds.team_range=[4,4]",
        "learner.worlds.warehouse_fraction=0",
        "learner.episode_steps=8",
        "learner.batch_size=2",
        "learner.seq_len=4",
        "learner.dagger_steps=1",
        "learner.max_episodes=2",
        "learner.tensorboard=true",
        "ray.enabled=false",
    )
    s = TrainingSession(dagger, tmp_path / "dagger")
    train_dagger(dagger, s)
    s.metrics.close()
    scalars = _scalars(s.dir)
    assert {"dagger/agreement", "dagger/throughput", "bc/imitation_loss"} <= set(scalars)
    assert scalars["dagger/agreement"][0].step == 1


# ------------------------------------------------------------------------------ progress
def test_the_learners_progress_shows_episodes_per_minute_and_losses_in_plain_lines(tmp_path):
    stream = io.StringIO()
    bar = Progress(total=3, desc="train (a3c)", unit="ep", stream=stream, interval=0.0)
    assert bar.plain  # a StringIO is no terminal
    metrics = MetricsLog(tmp_path, tensorboard=False)
    meter = Meter(metrics, bar, start=0, log_every=10)
    for episode in (1, 2, 3):
        meter.episode(episode, 64, {"policy_loss": 0.5, "valid_loss": 0.25})
    bar.close()
    metrics.close()
    lines = stream.getvalue().splitlines()
    assert lines and all("\r" not in line for line in lines)
    assert "3/3 ep" in lines[-1] and "ep/min=" in lines[-1] and "policy=0.5" in lines[-1]
    assert "valid=0.25" in lines[-1]
    train = [r for r in read_metrics(tmp_path / "metrics.jsonl") if r["kind"] == "train"]
    assert [r["episode"] for r in train] == [1]  # the first episode, then every log_every


@pytest.mark.slow
def test_a_training_run_prints_progress_on_stderr_and_the_summary_last_on_stdout(tmp_path):
    import json
    import subprocess
    import sys

    run = tmp_path / "run"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "primal2",
            "task=train",
            *TINY,
            "ray.enabled=false",
            "learner.max_episodes=2",
            f"hydra.run.dir={run}",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout.strip().splitlines()[-1])["episodes"] == 2
    assert "train (a3c): 2/2 ep" in p.stderr and "\r" not in p.stderr


# ------------------------------------------------------------------------------ workers
def test_more_workers_than_the_clusters_cpus_is_a_config_error(monkeypatch):
    import primal2.parallel as parallel

    monkeypatch.setattr(parallel, "cluster_cpus", lambda: 2)
    parallel.check_workers(2, "learner.rl_workers + learner.il_workers")
    with pytest.raises(ConfigError, match=r"learner\.rl_workers \+ learner\.il_workers=3: more"):
        parallel.check_workers(3, "learner.rl_workers + learner.il_workers")


@pytest.mark.slow
def test_a3c_with_more_workers_than_ray_cpus_stops_with_the_key(tmp_path):
    import ray

    cfg = compose_cfg("learner.rl_workers=2", "learner.il_workers=1", "ray.num_cpus=2")
    session = TrainingSession(cfg, tmp_path)
    with pytest.raises(ConfigError, match=r"learner\.rl_workers \+ learner\.il_workers=3"):
        train_a3c(cfg, session)
    assert not ray.is_initialized()


@pytest.mark.slow
def test_a3c_on_ray_logs_each_workers_node_and_learns_from_experience(tmp_path):
    import ray

    cfg = compose_cfg(
        "learner.max_episodes=6",
        "learner.rl_workers=1",
        "learner.il_workers=1",
        "learner.worlds_per_worker=2",
        "ray.num_cpus=2",
        "learner.log_every=1",
    )
    session = TrainingSession(cfg, tmp_path)
    train_a3c(cfg, session)
    assert session.episode == 6
    rows = read_metrics(tmp_path / "metrics.jsonl")
    workers = [r for r in rows if r["kind"] == "worker"]
    assert sorted(r["worker"] for r in workers) == [0, 1]
    assert all(len(r["node"]) == 56 for r in workers)  # Ray's hex node ids
    assert any(r["kind"] == "il" for r in rows) and any(r["kind"] == "rl" for r in rows)
    assert not ray.is_initialized()


# ------------------------------------------------------------------------------ two nodes
class _TwoNodes:
    """Ray's own test cluster: a head and a second node of one CPU each."""

    def __enter__(self):
        from ray.cluster_utils import Cluster

        self.cluster = Cluster(
            initialize_head=True,
            head_node_args={"num_cpus": 1, "object_store_memory": 200_000_000},
        )
        self.second = self.cluster.add_node(num_cpus=1, object_store_memory=200_000_000)
        self.cluster.wait_for_nodes()
        return self

    def remove_second_when(self, ready, timeout: float = 240.0) -> threading.Thread:
        """Remove the second node from a thread once ``ready()`` is true."""

        def watch() -> None:
            deadline = time.time() + timeout
            while not ready() and time.time() < deadline:
                time.sleep(0.2)
            self.cluster.remove_node(self.second)

        thread = threading.Thread(target=watch, daemon=True)
        thread.start()
        return thread

    def __exit__(self, *exc):
        import ray

        if ray.is_initialized():
            ray.shutdown()
        self.cluster.shutdown()


@pytest.mark.slow
def test_training_spreads_over_two_nodes_and_goes_on_when_one_leaves(tmp_path):
    with _TwoNodes() as two:
        cfg = compose_cfg(
            "learner.max_episodes=150",
            "learner.rl_workers=1",
            "learner.il_workers=1",
            "learner.log_every=1",
            f"ray.address={two.cluster.address}",
        )
        session = TrainingSession(cfg, tmp_path)
        second = two.second.node_id

        def from_second() -> bool:
            rows = read_metrics(tmp_path / "metrics.jsonl")
            nodes = {r["node"] for r in rows if r["kind"] == "worker"}
            return second in nodes and session.episode >= 4

        thread = two.remove_second_when(from_second)
        train_a3c(cfg, session)
        thread.join(timeout=60)
        assert session.episode == 150
        rows = read_metrics(tmp_path / "metrics.jsonl")
        nodes = {r["node"] for r in rows if r["kind"] == "worker"}
        assert second in nodes and len(nodes) >= 2  # both nodes ran workers
        restarts = [r["episode"] for r in rows if r["kind"] == "events"]
        # The second node's worker was lost mid-run, and the head's went on to the end.
        assert restarts and restarts[0] < 150
        session.finish(plot=False)
        assert (tmp_path / "checkpoints" / "final.pt").exists()


@pytest.mark.slow
def test_record_spreads_over_two_nodes_and_loses_nothing_when_one_leaves(tmp_path):
    from primal2.data.dataset import record_dataset
    from primal2.data.reader import DatasetReader

    with _TwoNodes() as two:
        cfg = compose_config(
            "task=record",
            "expert=pibt",
            f"dataset.root={tmp_path}",
            "dataset.name=two",
            "dataset.episodes=24",
            "dataset.max_steps=24",
            "dataset.worlds.size_range=[12,16]",
            f"ray.address={two.cluster.address}",
        )
        folder = tmp_path / "two"
        busy = {"both": False}

        def ready() -> bool:
            import ray

            # Each node has one CPU: none free means a task runs on each of them.
            if ray.is_initialized():
                busy["both"] |= ray.available_resources().get("CPU", 0.0) == 0.0
            return busy["both"] and folder.is_dir() and len(list(folder.glob("*.mcap"))) >= 3

        thread = two.remove_second_when(ready)
        summary = record_dataset(cfg.dataset, cfg.expert, cfg.ray, progress=False)
        thread.join(timeout=60)
        assert busy["both"]  # the second node took tasks before it left
        assert summary.recorded == 24
        assert len(DatasetReader(folder)) == 24


# ------------------------------------------------------------------------------ CUDA
@cuda
@needs_cuda
def test_the_inference_snapshot_on_cuda_matches_the_cpu():
    cfg = compose_cfg()
    torch.manual_seed(0)
    net = make_net(cfg.policy, cfg.observation)
    maps = (torch.rand(64, net.spec.in_channels, 11, 11) < 0.3).float()
    goal = torch.randn(64, 3)
    cpu = InferenceNet(net)(maps, goal)
    gpu = InferenceNet(net, device="cuda")(maps, goal)
    assert gpu.logits.device.type == "cuda" and gpu.state[0].device.type == "cuda"
    torch.testing.assert_close(gpu.logits.cpu(), cpu.logits, rtol=1e-3, atol=1e-4)


@cuda
@needs_cuda
def test_a_gpu_learner_trains_and_its_checkpoint_loads_on_the_cpu_and_back(tmp_path):
    from primal2.policy.checkpoint import load_checkpoint

    s = _train(tmp_path, "gpu", "learner.max_episodes=3", "learner.device=cuda")
    assert next(s.net.parameters()).device.type == "cuda"
    s.finish(plot=False)
    ck = load_checkpoint(s.dir / "checkpoints" / "final.pt", s.cfg.observation, s.cfg.policy)
    assert ck.build_net().lstm.weight.device.type == "cpu"
    # A CPU run resumed on the GPU: the weights and the optimizer state move there.
    c = _train(tmp_path, "cpu", "learner.max_episodes=2", "learner.device=cpu")
    c.finish(plot=False)
    cfg = compose_cfg(
        "ray.enabled=false", "learner.max_episodes=3", "learner.device=cuda", "learner.resume=true"
    )
    resumed = TrainingSession(cfg, tmp_path / "cpu")
    train_a3c(cfg, resumed)
    assert resumed.episode == 3
    state = resumed.optimizer.state_dict()["state"]
    assert all(v["exp_avg"].device.type == "cuda" for v in state.values())


@cuda
@needs_cuda
def test_the_planner_on_cuda_chooses_the_cpus_greedy_actions():
    from primal2.env.environment import Environment
    from primal2.planners.base import make_planner
    from primal2.planners.config import PolicyPlannerConfig
    from primal2.world.warehouse import generate_warehouse

    chosen = {}
    for device in ("cpu", "cuda"):
        env = Environment(generate_warehouse(), 256, mode="lifelong", max_steps=8, seed=0)
        planner = make_planner(
            PolicyPlannerConfig(checkpoint="lifelong", device=device, greedy=True)
        )
        env.reset()
        env.warm_up()
        planner.reset(env)
        actions = []
        while not env.done:
            a = planner.act(env, 60.0)
            actions.append(a)
            env.step(a)
        chosen[device] = np.stack(actions)
    # Float rounding may flip a near tie; nearly every action agrees.
    assert (chosen["cpu"] == chosen["cuda"]).mean() > 0.99
