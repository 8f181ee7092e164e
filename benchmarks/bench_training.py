"""Training-step speed of the policy network in float32 and under bfloat16 autocast.

One behaviour-cloning step as ``learner=bc`` and ``learner=dagger`` take it: ``--batch`` windows
of ``--steps`` steps unrolled through the network (:meth:`Primal2Net.unroll`), the imitation loss
with the conventions (:func:`convention_imitation_loss`) plus the valid loss, backward, gradient
clipping and an NAdam step. For the paper-size net (128 channels / 512) and the shipped one
(32 / 256), each in ``learner.precision=float32`` (the baseline) and ``bfloat16`` (the
convolutions under autocast; :func:`primal2.policy.net.make_training_net`). Both precisions
start from the same weights and take turns, so they share the machine's noise; the figure is the
median of ``--reps`` steps after a warm-up step, with the ratio against float32 of the same net.

``--clock cpu`` (the default) times this process's CPU time: with ``--threads 1`` it is robust
to other load on a shared machine.

    python benchmarks/bench_training.py [--batch 32] [--steps 32] [--reps 7] [--threads 1]
                                        [--clock cpu|wall]
"""

from __future__ import annotations

import argparse
import statistics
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
PRECISIONS = (Precision.float32, Precision.bfloat16)


class Step:
    """One network, its optimizer and a fixed random batch of ``batch`` windows of ``steps``."""

    def __init__(self, policy: PolicyConfig, precision: Precision, batch: int, steps: int):
        torch.manual_seed(0)
        self.net = make_training_net(policy, ObservationConfig(), precision)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=32)
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--clock", choices=["wall", "cpu"], default="cpu")
    args = ap.parse_args()
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} threads, {args.clock} clock, batch "
        f"{args.batch} x {args.steps} steps, median of {args.reps} "
        f"(bfloat16 units: {'yes' if cpu_features().bf16_units else 'no'})\n"
    )
    head = f"{'net':<18} {'precision':<9} {'s/step':>8} {'samples/s':>10} {'x float32':>10}"
    print(head)
    print("-" * len(head))
    for name, policy in NETS.items():
        steps = {p: Step(policy, p, args.batch, args.steps) for p in PRECISIONS}
        times: dict[str, list[float]] = {p: [] for p in PRECISIONS}
        for f in steps.values():
            f()
        for _ in range(args.reps):
            for p, f in steps.items():
                t0 = clock()
                f()
                times[p].append(clock() - t0)
        med = {p: statistics.median(v) for p, v in times.items()}
        for p in PRECISIONS:
            rate = args.batch * args.steps / med[p]
            base = med[Precision.float32]
            print(f"{name:<18} {p.value:<9} {med[p]:8.3f} {rate:10.0f} {base / med[p]:10.2f}")
    print()


if __name__ == "__main__":
    main()
