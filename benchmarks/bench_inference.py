"""Batched inference of the PRIMAL2 network: ms per team step, FLOP/s and the share of fp32 peak.

For each network width (the paper's 128-channel / 512 net, a 64-channel / 512 one and the
CPU-sized default 32 / 256), one team step of ``--agents`` agents (default 2048) on the 11-map
PRIMAL2 observation, in these variants:

- ``eager``: the training network, NCHW, under ``torch.inference_mode`` (the baseline);
- ``channels_last``: the same in NHWC memory layout;
- ``jit_frozen``: ``torch.jit.freeze`` + ``optimize_for_inference`` of the whole network;
- ``inference_net``: :class:`primal2.policy.net.InferenceNet`, what ``planner=primal2`` runs
  (oneDNN torso with weights packed once, fused LSTM gates).

The FLOP count is analytic (2 x the multiply-adds of every convolution, FC layer, LSTM and head:
:meth:`NetSpec.multiply_adds`). The peak is the median fp32 ``torch.mm`` rate of two 4096 x 4096
matrices, measured in this process. Every figure is the median of ``--reps`` timed runs after
a warm-up, the variants interleaved so that they share the machine's noise; the ratios are
against ``eager`` of the same net.

With ``--planner``, also one ``planner=primal2`` step (default net) of that many agents on the
warehouse, split into the env's observation, its valid-action masks and the network's part.

    python benchmarks/bench_inference.py [--agents 2048] [--threads 2] [--reps 7] [--quick]
                                         [--planner] [--clock wall|cpu]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import torch

from primal2.policy.net import InferenceNet, NetSpec, Primal2Net

NETS = {
    "paper 128ch/512": NetSpec(in_channels=11, conv_channels=128, hidden=512, goal_fc=12),
    "mid 64ch/512": NetSpec(in_channels=11, conv_channels=64, hidden=512, goal_fc=12),
    "default 32ch/256": NetSpec(in_channels=11, conv_channels=32, hidden=256, goal_fc=12),
}


#: The clock of every figure: wall time, or this process's CPU time (``--clock cpu``; with
#: ``--threads 1`` it is robust to other load on a shared machine).
CLOCK = time.perf_counter


def matmul_peak(reps: int, n: int = 4096) -> float:
    """Median fp32 GFLOP/s of an ``n x n`` by ``n x n`` ``torch.mm``."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    rates = []
    for _ in range(reps):
        t0 = CLOCK()
        torch.mm(a, b)
        rates.append(2 * n**3 / (CLOCK() - t0) / 1e9)
    return statistics.median(rates)


class _Tuple(torch.nn.Module):
    """The network with tensor-tuple inputs and outputs, as torch.jit.trace needs."""

    def __init__(self, net: Primal2Net):
        super().__init__()
        self.net = net

    def forward(self, maps, goal, h, c):
        out = self.net(maps, goal, (h, c))
        return out.logits, out.value, *out.state


def variants(spec: NetSpec, batch: int) -> dict:
    """Callables, each one team step of ``batch`` agents."""
    torch.manual_seed(0)
    net = Primal2Net(spec).eval()
    maps = torch.rand(batch, spec.in_channels, spec.fov, spec.fov)
    goal = torch.randn(batch, 3)
    state = net.initial_state(batch)
    cl_net = Primal2Net(spec).eval().to(memory_format=torch.channels_last)
    cl_net.load_state_dict(net.state_dict())
    cl_maps = maps.contiguous(memory_format=torch.channels_last)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(_Tuple(net).eval(), (maps[:2], goal[:2], *net.initial_state(2)))
        frozen = torch.jit.optimize_for_inference(torch.jit.freeze(traced))
    fast = InferenceNet(net)

    def eager():
        with torch.inference_mode():
            return net(maps, goal, state).logits

    def channels_last():
        with torch.inference_mode():
            return cl_net(cl_maps, goal, state).logits

    def jit_frozen():
        with torch.no_grad():
            return frozen(maps, goal, *state)[0]

    def inference_net():
        return fast(maps, goal, state).logits

    ref = eager()
    torch.testing.assert_close(inference_net(), ref, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(channels_last(), ref, atol=1e-4, rtol=1e-4)
    return {
        "eager": eager,
        "channels_last": channels_last,
        "jit_frozen": jit_frozen,
        "inference_net": inference_net,
    }


def time_interleaved(fns: dict, reps: int) -> dict[str, float]:
    """Median seconds per call of each callable, the callables taking turns."""
    for f in fns.values():
        f()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(reps):
        for k, f in fns.items():
            t0 = CLOCK()
            f()
            times[k].append(CLOCK() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def planner_step(agents: int, reps: int, tmp: Path) -> dict[str, float]:
    """Median seconds of ``planner=primal2`` (default net) per step on the warehouse, split into
    the observation, the valid-action masks and the rest (forward pass and action choice)."""
    from primal2.config import ObservationConfig, PolicyConfig, PolicyPlannerConfig
    from primal2.env.environment import Environment
    from primal2.planners.base import make_planner
    from primal2.policy.checkpoint import save_checkpoint
    from primal2.policy.net import make_net
    from primal2.world.warehouse import generate_warehouse

    obs, pol = ObservationConfig(), PolicyConfig()
    path = save_checkpoint(
        tmp / "default.pt", make_net(pol, obs), None, 0, {"observation": obs, "policy": pol}
    )
    env = Environment(generate_warehouse(), agents, max_steps=reps + 2, seed=0)
    planner = make_planner(PolicyPlannerConfig(checkpoint=str(path)))
    env.reset()
    env.warm_up()
    planner.reset(env)
    env.step(planner.act(env, 60.0))
    parts: dict[str, list[float]] = {"observe": [], "valid_actions": [], "act": []}
    for _ in range(reps):
        t0 = CLOCK()
        env.observe()
        t1 = CLOCK()
        env.valid_actions()
        t2 = CLOCK()
        actions = planner.act(env, 60.0)  # observes and masks again, then infers
        t3 = CLOCK()
        env.step(actions)
        parts["observe"].append(t1 - t0)
        parts["valid_actions"].append(t2 - t1)
        parts["act"].append(t3 - t2)
    return {k: statistics.median(v) for k, v in parts.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=2048)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="the default net only, 3 reps")
    ap.add_argument(
        "--planner", action="store_true", help="also time planner=primal2 steps on the warehouse"
    )
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall")
    args = ap.parse_args()
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    torch.set_num_threads(args.threads)
    reps = 3 if args.quick else args.reps
    nets = {k: v for k, v in NETS.items() if not args.quick or k.startswith("default")}
    peak = matmul_peak(reps)
    print(
        f"torch {torch.__version__}, {args.threads} threads, {args.agents} agents, {reps} reps, "
        f"{args.clock} clock"
    )
    print(f"fp32 matmul peak (4096^3 torch.mm, median): {peak:.0f} GFLOP/s\n")
    head = f"{'net':<18} {'variant':<14} {'ms/step':>9} {'GFLOP':>7} {'GFLOP/s':>8} {'peak':>6} {'x eager':>8}"
    print(head)
    print("-" * len(head))
    for name, spec in nets.items():
        gflop = 2 * spec.multiply_adds() * args.agents / 1e9
        med = time_interleaved(variants(spec, args.agents), reps)
        for k, sec in med.items():
            rate = gflop / sec
            print(
                f"{name:<18} {k:<14} {sec * 1e3:9.1f} {gflop:7.1f} {rate:8.1f} "
                f"{rate / peak:6.1%} {med['eager'] / sec:8.2f}"
            )
        print()
    if args.planner:
        with tempfile.TemporaryDirectory() as tmp:
            part = planner_step(args.agents, reps, Path(tmp))
        infer = part["act"] - part["observe"] - part["valid_actions"]
        print(
            f"planner=primal2 (default net) on warehouse-10-20-10-2-1, {args.agents} agents: "
            f"{part['act'] * 1e3:.0f} ms/step = observe {part['observe'] * 1e3:.0f} + valid "
            f"{part['valid_actions'] * 1e3:.0f} + forward and choice {infer * 1e3:.0f}"
        )
    print(f"fp32 matmul peak after the runs: {matmul_peak(reps):.0f} GFLOP/s")


if __name__ == "__main__":
    main()
