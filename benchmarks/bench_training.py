"""Training speed: the whole A3C pipeline against the number of workers, and one training step.

``--what pipeline`` (the default) trains A3C on Ray with the shipped network's shape
(``policy=default``, random weights), RL workers only (``learner.il_workers=0``: imitation speed is
the expert's), 8 agents per world, 256-step lifelong episodes (2,048 agent-steps each) and
``learner.rl_update=episode``, for each ``learner.update`` (experience, gradients), each number of
workers in ``--workers`` and each ``learner.worlds_per_worker`` in ``--worlds``; on the CPU learner
and, where CUDA exists, on the GPU learner (``learner.device=cuda``). It prints learning
agent-steps/s and episodes/min (wall clock, after ``--warmup`` episodes), and the CPU seconds
per 1,000 agent-steps of the learner process and of the workers (CPU-time clocks, robust to
other load on a shared machine; the wall figures are not).

``--what step`` times one behaviour-cloning step as ``learner=bc`` and ``learner=dagger`` take
it: ``--batch`` windows of ``--steps`` steps unrolled through the network
(:meth:`Primal2Net.unroll`), the imitation loss with the conventions
(:func:`convention_imitation_loss`) plus the valid loss, backward, gradient clipping and an NAdam
step. For the paper-size net (128 channels / 512) and the shipped one (32 / 256), each in
``learner.precision=float32`` (the baseline), ``float32`` in NCHW layout (the layout before
training nets ran channels_last) and ``bfloat16`` (the convolutions under autocast;
:func:`primal2.policy.net.make_training_net`). They start from the same weights and take turns,
so they share the machine's noise; the figure is the median of ``--reps`` steps after a warm-up
step, with the ratio against float32. ``--clock cpu`` (the default) times this process's CPU
time: with ``--threads 1`` it is robust to other load on a shared machine.

    python benchmarks/bench_training.py [--workers 1,2] [--worlds 1,4] [--episodes 16]
                                        [--warmup 4] [--updates experience,gradients]
    python benchmarks/bench_training.py --what step [--batch 32] [--steps 32] [--reps 7]
                                        [--threads 1] [--clock cpu|wall]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import torch

from primal2.env.config import ObservationConfig
from primal2.policy.config import InvalidLabels, LossConfig, PolicyConfig, Precision
from primal2.policy.losses import convention_imitation_loss, make_optimizer, valid_loss
from primal2.policy.net import make_training_net
from primal2.policy.precision import cpu_features

NETS = {
    "paper 128ch/512": PolicyConfig(name="primal2_paper", conv_channels=128, hidden=512),
    "default 32ch/256": PolicyConfig(),
}
#: The variants of a step: (label, precision, channels_last)
VARIANTS = (
    ("float32", Precision.float32, True),
    ("float32 nchw", Precision.float32, False),
    ("bfloat16", Precision.bfloat16, True),
)


class Step:
    """One network, its optimizer and a fixed random batch of ``batch`` windows of ``steps``."""

    def __init__(
        self,
        policy: PolicyConfig,
        precision: Precision,
        batch: int,
        steps: int,
        channels_last: bool = True,
    ):
        torch.manual_seed(0)
        self.net = make_training_net(policy, ObservationConfig(), precision)
        if not channels_last:
            self.net.to(memory_format=torch.contiguous_format)
            self.net.channels_last = False
        self.loss_cfg = LossConfig()
        self.opt = make_optimizer(self.net, self.loss_cfg)
        spec = self.net.spec
        g = torch.Generator().manual_seed(1)
        shape = (steps, batch, spec.in_channels, spec.fov, spec.fov)
        self.maps = (torch.rand(shape, generator=g) < 0.3).float()
        self.goal = torch.randn(steps, batch, 3, generator=g)
        self.actions = torch.randint(0, 5, (steps * batch,), generator=g)
        self.valid = torch.rand(steps * batch, 5, generator=g) < 0.7
        self.valid[:, 0] = True

    def __call__(self) -> float:
        """One optimizer step; returns the loss."""
        logits = self.net.unroll(self.maps, self.goal).logits.reshape(-1, 5)
        loss, _, _ = convention_imitation_loss(logits, self.actions, self.valid, InvalidLabels.drop)
        loss = loss + self.loss_cfg.valid_coef * valid_loss(logits, self.valid)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.loss_cfg.grad_clip)
        self.opt.step()
        return float(loss.detach())


def step_main(args: argparse.Namespace) -> None:
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} threads, {args.clock} clock, batch "
        f"{args.batch} x {args.steps} steps, median of {args.reps} "
        f"(bfloat16 units: {'yes' if cpu_features().bf16_units else 'no'})\n"
    )
    head = f"{'net':<18} {'variant':<13} {'s/step':>8} {'samples/s':>10} {'x float32':>10}"
    print(head)
    print("-" * len(head))
    for name, policy in NETS.items():
        steps = {v[0]: Step(policy, v[1], args.batch, args.steps, v[2]) for v in VARIANTS}
        times: dict[str, list[float]] = {v: [] for v in steps}
        for f in steps.values():
            f()
        for _ in range(args.reps):
            for v, f in steps.items():
                t0 = clock()
                f()
                times[v].append(clock() - t0)
        med = {v: statistics.median(t) for v, t in times.items()}
        for v in steps:
            rate = args.batch * args.steps / med[v]
            base = med["float32"]
            print(f"{name:<18} {v:<13} {med[v]:8.3f} {rate:10.0f} {base / med[v]:10.2f}")
    print()


def pipeline_config(update: str, workers: int, worlds: int, episodes: int, device: str):
    """The benchmark's A3C config (see the module docstring)."""
    from hydra import compose, initialize

    from primal2.config import to_config

    with initialize(version_base="1.3", config_path="../conf"):
        return to_config(
            compose(
                "config",
                overrides=[
                    "task=train",
                    f"learner.update={update}",
                    "learner.rl_update=episode",
                    f"learner.rl_workers={workers}",
                    "learner.il_workers=0",
                    f"learner.worlds_per_worker={worlds}",
                    f"learner.max_episodes={episodes}",
                    "learner.rl_steps=256",
                    "learner.worlds.team_range=[8,8]",
                    "learner.checkpoint_every=100000",
                    "learner.log_every=100000",
                    "learner.tensorboard=false",
                    f"learner.device={device}",
                    f"ray.num_cpus={workers}",
                    "task.progress=false",
                ],
            )
        )


class _Clock:
    """A progress object for the learner's meter: when each episode was counted."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.cpu: list[float] = []

    def update(self, n: int = 1, **figures: object) -> None:
        self.times.append(time.perf_counter())
        self.cpu.append(time.process_time())

    def set(self, **figures: object) -> None:
        pass

    def note(self, text: str) -> None:
        pass


def pipeline_run(update: str, workers: int, worlds: int, args, device: str) -> dict:
    """One training run; returns its rates after the warm-up episodes."""
    from primal2.learn import a3c
    from primal2.learn.a3c import train_a3c
    from primal2.learn.session import TrainingSession

    cfg = pipeline_config(update, workers, worlds, args.episodes, device)
    worker_cpu: list[float] = []
    take = a3c._Learner.take

    def counting(self, result: dict) -> None:
        worker_cpu.append(float(result["stats"].get("cpu_seconds", 0.0)))
        take(self, result)

    a3c._Learner.take = counting  # type: ignore[method-assign]
    clock = _Clock()
    try:
        with tempfile.TemporaryDirectory() as run:
            session = TrainingSession(cfg, run)
            train_a3c(cfg, session, progress=clock)
            session.metrics.close()
    finally:
        a3c._Learner.take = take  # type: ignore[method-assign]
    w = args.warmup
    per_episode = 8 * 256
    n = len(clock.times) - w
    wall = clock.times[-1] - clock.times[w - 1]
    cpu = clock.cpu[-1] - clock.cpu[w - 1]
    steps = n * per_episode
    return {
        "agent_steps_s": steps / wall,
        "episodes_min": 60.0 * n / wall,
        "learner_cpu_ms": 1e6 * cpu / steps,
        "worker_cpu_ms": 1e6 * sum(worker_cpu[w:]) / steps,
    }


def pipeline_main(args: argparse.Namespace) -> None:
    devices = (
        args.devices.split(",")
        if args.devices
        else (["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"A3C pipeline, policy=default, 8 agents x 256 steps per episode, {args.episodes} "
        f"episodes ({args.warmup} warm-up), torch {torch.__version__}, "
        f"{os.cpu_count()} CPUs, load average {load:.1f} at the start"
    )
    head = (
        f"{'learner':<7} {'update':<10} {'workers':>7} {'worlds':>6} {'agent-steps/s':>13} "
        f"{'episodes/min':>12} {'learner cpu ms/1k':>17} {'worker cpu ms/1k':>16}"
    )
    print(head)
    print("-" * len(head))
    for device in devices:
        for update in args.updates.split(","):
            for workers in (int(x) for x in args.workers.split(",")):
                for worlds in (int(x) for x in args.worlds.split(",")):
                    r = pipeline_run(update, workers, worlds, args, device)
                    print(
                        f"{device:<7} {update:<10} {workers:>7} {worlds:>6} "
                        f"{r['agent_steps_s']:>13.0f} {r['episodes_min']:>12.1f} "
                        f"{r['learner_cpu_ms']:>17.0f} {r['worker_cpu_ms']:>16.0f}",
                        flush=True,
                    )
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--what", choices=["pipeline", "step"], default="pipeline")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--worlds", default="1,4")
    ap.add_argument("--updates", default="experience,gradients")
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--devices", default="", help="learner devices (default: cpu, and cuda)")
    ap.add_argument("--warmup", type=int, default=4)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=32)
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--clock", choices=["wall", "cpu"], default="cpu")
    args = ap.parse_args()
    if args.what == "step":
        step_main(args)
    else:
        pipeline_main(args)


if __name__ == "__main__":
    main()
