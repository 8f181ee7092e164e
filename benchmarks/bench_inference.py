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

    python benchmarks/bench_inference.py [--agents 2048] [--threads 2] [--reps 7] [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import torch

from primal2.policy.net import InferenceNet, NetSpec, Primal2Net

NETS = {
    "paper 128ch/512": NetSpec(in_channels=11, conv_channels=128, hidden=512, goal_fc=12),
    "mid 64ch/512": NetSpec(in_channels=11, conv_channels=64, hidden=512, goal_fc=12),
    "default 32ch/256": NetSpec(in_channels=11, conv_channels=32, hidden=256, goal_fc=12),
}


def matmul_peak(reps: int, n: int = 4096) -> float:
    """Median fp32 GFLOP/s of an ``n x n`` by ``n x n`` ``torch.mm``."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    rates = []
    for _ in range(reps):
        t0 = time.perf_counter()
        torch.mm(a, b)
        rates.append(2 * n**3 / (time.perf_counter() - t0) / 1e9)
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
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=2048)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="the default net only, 3 reps")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    reps = 3 if args.quick else args.reps
    nets = {k: v for k, v in NETS.items() if not args.quick or k.startswith("default")}
    peak = matmul_peak(reps)
    print(f"torch {torch.__version__}, {args.threads} threads, {args.agents} agents, {reps} reps")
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
    print(f"fp32 matmul peak after the runs: {matmul_peak(reps):.0f} GFLOP/s")


if __name__ == "__main__":
    main()
