"""Batched PRIMAL2 inference and decentralized planning steps: ms, FLOP/s, share of fp32 peak.

For each network width (the paper's 128-channel / 512 net, a 64-channel / 512 one and the
CPU-sized default 32 / 256), one team step of ``--agents`` agents (default 2048) on the 11-map
PRIMAL2 observation, in these variants:

- ``eager``: the training network, NCHW, under ``torch.inference_mode`` (the baseline);
- ``channels_last``: the same in NHWC memory layout;
- ``jit_frozen``: ``torch.jit.freeze`` + ``optimize_for_inference`` of the whole network;
- ``inference_net``: :class:`primal2.policy.net.InferenceNet`, what ``planner=primal2`` runs
  (oneDNN torso with weights packed once, fused LSTM gates);
- ``inference_bf16``: the same with the torso in bfloat16 (``planner.precision=bfloat16``; its
  share of the peak is of the bfloat16 matmul peak).

The FLOP count is analytic (2 x the multiply-adds of every convolution, FC layer, LSTM and head:
:meth:`NetSpec.multiply_adds`). The peak is the median ``torch.mm`` rate of two 4096 x 4096
matrices, measured in this process, in float32 (and in bfloat16 for the bfloat16 rows). Every
figure is the median of ``--reps`` timed runs after a warm-up, the variants interleaved so that
they share the machine's noise; the ratios are against ``eager`` of the same net.

With ``--planner`` (or ``--planner-only``, which skips the table above), also full decentralized
planning steps, ``planner=primal2`` on the lifelong warehouse (``warehouse-10-20-10-2-1``) with
``--agents`` agents, for the paper-size and the shipped (default) net, each from a checkpoint
of random weights written to a temporary folder (the time does not depend on the weights),
each in ``planner.precision=float32`` and ``bfloat16``. One step is split into the parts that
``planner=primal2`` runs (a check first asserts that they choose the actions ``planner.act``
chooses):

- ``observe``: ``env.observe()``, the maps and goal vectors (with the blocking map, which the
  masks reuse);
- ``masks``: ``env.valid_actions()``, the valid-action masks under the conventions;
- ``forward``: the batched :class:`InferenceNet` pass, carrying every agent's LSTM state;
- ``choice``: the masked greedy action choice;
- ``env``: ``env.step(actions)``;

then ``total``, the median of the per-step sums, and ``e2e``, an untouched
``env.step(planner.act(env))`` timed in the same turns as a check of the split. The network's
GFLOP per step, its achieved GFLOP/s and share of the matmul peak above are for ``forward``.
Each total is set against the goals, <= 1.0 s per step at 2048 agents with the paper-size net
and <= 0.3 s with the shipped one, and against the ~3 s per step that the paper reports.

``--clock cpu`` times the process's CPU time instead of wall time: robust to other load on a
shared machine, but it sums the threads, so with ``--threads`` > 1 it exceeds the wall time of
the multithreaded parts (use ``--threads 1`` to compare).

    python benchmarks/bench_inference.py [--agents 2048] [--threads 2] [--reps 7] [--quick]
                                         [--planner | --planner-only] [--clock wall|cpu]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from primal2.env.config import ObservationConfig
from primal2.env.environment import Environment
from primal2.planners.base import make_planner
from primal2.planners.config import PolicyPlannerConfig
from primal2.policy.checkpoint import save_checkpoint
from primal2.policy.config import PolicyConfig, Precision
from primal2.policy.losses import sample_actions
from primal2.policy.net import InferenceNet, NetSpec, Primal2Net, make_net
from primal2.policy.precision import Bfloat16Path, cpu_features
from primal2.world.warehouse import generate_warehouse

NETS = {
    "paper 128ch/512": NetSpec(in_channels=11, conv_channels=128, hidden=512, goal_fc=12),
    "mid 64ch/512": NetSpec(in_channels=11, conv_channels=64, hidden=512, goal_fc=12),
    "default 32ch/256": NetSpec(in_channels=11, conv_channels=32, hidden=256, goal_fc=12),
}


#: The clock of every figure: wall time, or this process's CPU time (``--clock cpu``; with
#: ``--threads 1`` it is robust to other load on a shared machine).
CLOCK = time.perf_counter


def matmul_peak(reps: int, n: int = 4096, dtype: torch.dtype = torch.float32) -> float:
    """Median GFLOP/s of an ``n x n`` by ``n x n`` ``torch.mm`` in ``dtype``."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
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


def variants(spec: NetSpec, batch: int, bf16: bool = True) -> dict:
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
    fast_bf16 = InferenceNet(net, precision=Precision.bfloat16) if bf16 else None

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

    def inference_bf16():
        return fast_bf16(maps, goal, state).logits

    ref = eager()
    torch.testing.assert_close(inference_net(), ref, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(channels_last(), ref, atol=1e-4, rtol=1e-4)
    scale = float(ref.abs().max())
    torch.testing.assert_close(inference_bf16(), ref, atol=0.05 * scale, rtol=0.05)
    return {
        "eager": eager,
        "channels_last": channels_last,
        "jit_frozen": jit_frozen,
        "inference_net": inference_net,
        **({"inference_bf16": inference_bf16} if bf16 else {}),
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


#: The nets of the planning steps: (policy config, goal in seconds per step at 2048 agents).
PLANNER_NETS = {
    "paper 128ch/512": (
        PolicyConfig(name="primal2_paper", conv_channels=128, hidden=512, goal_fc=12),
        1.0,
    ),
    "default 32ch/256": (PolicyConfig(), 0.3),
}
#: The arithmetic of the planning steps' torsos (``planner.precision``).
PLANNER_PRECISIONS = (Precision.float32, Precision.bfloat16)
#: The paper's reported time per step at 2048 agents (seconds).
PAPER_STEP_S = 3.0
#: The parts of one planning step, in the order they run.
PARTS = ("observe", "masks", "forward", "choice", "env_step")


class PlanningRun:
    """One ``planner=primal2`` rollout (lifelong, on the warehouse) with a random-weight
    checkpoint of ``policy``'s shape, steppable in timed parts or end to end."""

    def __init__(
        self, policy: PolicyConfig, agents: int, threads: int, tmp: Path, precision: Precision
    ):
        obs = ObservationConfig()
        torch.manual_seed(0)
        net = make_net(policy, obs)
        self.spec = net.spec
        path = save_checkpoint(
            tmp / f"{policy.name}.pt", net, None, 0, {"observation": obs, "policy": policy}
        )
        self.env = Environment(
            generate_warehouse(), agents, mode="lifelong", max_steps=10**6, seed=0
        )
        self.planner = make_planner(
            PolicyPlannerConfig(checkpoint=str(path), threads=threads, precision=precision)
        )
        self.env.reset()
        self.env.warm_up()
        self.planner.reset(self.env)
        self.end_to_end()
        # The timed parts run exactly what planner.act runs: same actions from the same state.
        state, draws = self.planner.state, self.planner.generator.get_state()
        ref = self.planner.act(self.env, 60.0)
        self.planner.state = state
        self.planner.generator.set_state(draws)
        _, actions = self.timed_step()
        if not np.array_equal(actions, ref):
            raise AssertionError("the timed parts chose other actions than planner.act")

    def timed_step(self) -> tuple[dict[str, float], np.ndarray]:
        """One step in parts (seconds of each, as in :data:`PARTS`) and the actions taken."""
        env, planner, cfg = self.env, self.planner, self.planner.cfg
        idx = np.flatnonzero(env.state.active)
        actions = np.zeros(env.num_agents, dtype=np.int64)
        t0 = CLOCK()
        obs = env.observe()  # renders the blocking map too, which the masks then reuse
        t1 = CLOCK()
        valid = torch.from_numpy(env.valid_actions()[idx])
        t2 = CLOCK()
        with torch.inference_mode():
            logits = planner._forward(env, obs, idx)
            t3 = CLOCK()
            chosen = sample_actions(
                logits, valid, cfg.greedy, planner.generator, temperature=cfg.temperature
            )
        actions[idx] = chosen.numpy()
        t4 = CLOCK()
        env.step(actions)
        t5 = CLOCK()
        times = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
        return dict(zip(PARTS, times, strict=True)), actions

    def end_to_end(self) -> float:
        """Seconds of one untouched ``env.step(planner.act(env))``."""
        t0 = CLOCK()
        self.env.step(self.planner.act(self.env, 60.0))
        return CLOCK() - t0


def planning_steps(
    agents: int, reps: int, threads: int, tmp: Path, precisions=PLANNER_PRECISIONS
) -> dict[str, dict]:
    """Median seconds of each part of a decentralized planning step, and of an untouched
    ``env.step(planner.act(env))``, for each of :data:`PLANNER_NETS` in each of
    :data:`PLANNER_PRECISIONS`; they take turns."""
    runs = {
        (name, prec): PlanningRun(policy, agents, threads, tmp, prec)
        for name, (policy, _) in PLANNER_NETS.items()
        for prec in precisions
    }
    parts = {name: {k: [] for k in (*PARTS, "end_to_end")} for name in runs}
    for _ in range(reps):
        for name, run in runs.items():
            sec, _ = run.timed_step()
            for k, v in sec.items():
                parts[name][k].append(v)
            parts[name]["end_to_end"].append(run.end_to_end())
    out = {}
    for name, run in runs.items():
        med = {k: statistics.median(v) for k, v in parts[name].items()}
        med["total"] = statistics.median(
            map(sum, zip(*(parts[name][k] for k in PARTS), strict=True))
        )
        out[name] = {"spec": run.spec, "agents": int(run.env.state.active.sum()), **med}
    return out


def team_gflop(spec: NetSpec, agents: int) -> float:
    """GFLOP of one team forward step: 2 x the multiply-adds of every agent's step."""
    return 2 * spec.multiply_adds() * agents / 1e9


def print_planning(res: dict[tuple[str, Precision], dict], peaks: dict[Precision, float]) -> None:
    """The table of :func:`planning_steps` and each total against its goal and the paper;
    ``peaks``: the matmul peak of each precision."""
    head = (
        f"{'net':<18} {'precision':<9} {'observe':>8} {'masks':>6} {'forward':>8} "
        f"{'choice':>7} {'env':>6} {'total':>7} {'e2e':>7} {'GFLOP':>6} {'GFLOP/s':>8} "
        f"{'peak':>6}"
    )
    print(head)
    print("-" * len(head))
    for (name, prec), r in res.items():
        gflop = team_gflop(r["spec"], r["agents"])
        rate = gflop / r["forward"]
        ms = " ".join(
            f"{r[k] * 1e3:{w}.1f}"
            for k, w in zip((*PARTS, "total", "end_to_end"), WIDTHS, strict=True)
        )
        print(f"{name:<18} {prec.value:<9} {ms} {gflop:6.1f} {rate:8.1f} {rate / peaks[prec]:6.1%}")
    print()
    if any(r["agents"] != 2048 for r in res.values()):
        print("(the goals and the paper's figure are for 2048 agents)")
    for (name, prec), r in res.items():
        goal = PLANNER_NETS[name][1]
        verdict = "met" if r["total"] <= goal else "MISSED"
        print(
            f"{name}, {prec.value}: {r['total']:.3f} s/step, goal <= {goal:.1f} s {verdict} "
            f"({r['total'] / goal:.0%} of it); the paper's ~{PAPER_STEP_S:.0f} s / this = "
            f"{PAPER_STEP_S / r['total']:.1f}x"
        )
    print()


#: Column widths of the ms figures of :func:`print_planning` (parts, total, end to end).
WIDTHS = (8, 6, 8, 7, 6, 7, 7)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=2048)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument(
        "--quick", action="store_true", help="3 reps; the default net only in the variant table"
    )
    ap.add_argument(
        "--planner",
        action="store_true",
        help="also time full decentralized planning steps (both nets) on the warehouse",
    )
    ap.add_argument(
        "--planner-only", action="store_true", help="the planning steps only, no variant table"
    )
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall")
    ap.add_argument(
        "--bf16",
        choices=["auto", "on", "off"],
        default="auto",
        help="time the bfloat16 rows (auto: only where oneDNN has bfloat16 kernels; the plain "
        "PyTorch bfloat16 convolutions of other CPUs take many minutes at 2048 agents)",
    )
    args = ap.parse_args()
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    torch.set_num_threads(args.threads)
    reps = 3 if args.quick else args.reps
    nets = {k: v for k, v in NETS.items() if not args.quick or k.startswith("default")}
    peak = matmul_peak(reps)
    path = cpu_features().bfloat16_path
    bf16 = args.bf16 == "on" or (args.bf16 == "auto" and path is not Bfloat16Path.eager)
    peak16 = matmul_peak(reps, dtype=torch.bfloat16) if bf16 else float("nan")
    print(
        f"torch {torch.__version__}, {args.threads} threads, {args.agents} agents, {reps} reps, "
        f"{args.clock} clock"
    )
    print(
        f"matmul peak (4096^3 torch.mm, median): float32 {peak:.0f} GFLOP/s, bfloat16 "
        f"{peak16:.0f} GFLOP/s (bfloat16 units: {'yes' if cpu_features().bf16_units else 'no'})\n"
    )
    if not bf16:
        print(
            f"bfloat16 rows left out: this CPU runs bfloat16 convolutions as {path.value} "
            "PyTorch code (--bf16=on times them anyway)\n"
        )
    if not args.planner_only:
        head = (
            f"{'net':<18} {'variant':<14} {'ms/step':>9} {'GFLOP':>7} {'GFLOP/s':>8} "
            f"{'peak':>6} {'x eager':>8}"
        )
        print(head)
        print("-" * len(head))
        for name, spec in nets.items():
            gflop = team_gflop(spec, args.agents)
            med = time_interleaved(variants(spec, args.agents, bf16), reps)
            for k, sec in med.items():
                rate = gflop / sec
                share = rate / (peak16 if k.endswith("bf16") else peak)
                print(
                    f"{name:<18} {k:<14} {sec * 1e3:9.1f} {gflop:7.1f} {rate:8.1f} "
                    f"{share:6.1%} {med['eager'] / sec:8.2f}"
                )
            print()
    if args.planner or args.planner_only:
        print(
            f"Decentralized planning step, planner=primal2 on warehouse-10-20-10-2-1 (lifelong), "
            f"{args.agents} agents, ms (median of {reps} steps):"
        )
        with tempfile.TemporaryDirectory() as tmp:
            res = planning_steps(
                args.agents,
                reps,
                args.threads,
                Path(tmp),
                PLANNER_PRECISIONS if bf16 else (Precision.float32,),
            )
        print_planning(res, {Precision.float32: peak, Precision.bfloat16: peak16})
    print(f"float32 matmul peak after the runs: {matmul_peak(reps):.0f} GFLOP/s")


if __name__ == "__main__":
    main()
