"""The A3C gradient of one RL episode: per segment (``learner.rl_update=segment``, the original's
update) against the whole episode at once (``learner.rl_update=episode``).

One lifelong episode of ``--agents`` agents and ``--steps`` steps is played once with the shipped
network's shape (random weights) on a training world of ``learner.worlds`` (a fixed team,
mazes of side 40), cut into segments as an RL worker cuts it. Then both updates
compute their gradients from the same segments, taking turns: ``segment`` runs one unroll and
backward per segment (batch 1), ``episode`` unrolls the segments together in padded chunks
(:func:`primal2.learn.gradients.episode_gradient`). Medians of ``--reps`` after a warm-up, CPU
time of this process (``--threads 1`` keeps it robust to other load), and the ratio against the
segment update.

    python benchmarks/bench_a3c_update.py [--agents 8,32,128] [--steps 64] [--reps 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from primal2.config import Config, to_config


def config(agents: int, steps: int) -> Config:
    from hydra import compose, initialize

    with initialize(version_base="1.3", config_path="../conf"):
        return to_config(
            compose(
                "config",
                overrides=[
                    "task=train",
                    f"learner.worlds.team_range=[{agents},{agents}]",
                    f"learner.rl_steps={steps}",
                    "learner.worlds.size_range=[40,40]",
                    "learner.worlds.max_fill=0.5",
                ],
            )
        )


def main() -> None:
    from primal2.env.randomization import training_env
    from primal2.learn.gradients import episode_gradient, segment_gradient
    from primal2.learn.rollouts import collect_rl_episode
    from primal2.policy.net import make_net

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", default="8,32,128")
    ap.add_argument("--steps", type=int, default=64)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"A3C gradient of one {args.steps}-step episode, CPU time, median of {args.reps}")
    print(f"{'agents':>7} {'segments':>9} {'segment s':>10} {'episode s':>10} {'speed-up':>9}")
    for agents in (int(a) for a in args.agents.split(",")):
        cfg = config(agents, args.steps)
        torch.manual_seed(0)
        net = make_net(cfg.policy, cfg.observation)
        learner = cfg.learner
        env, _ = training_env(
            learner.worlds,
            learner.seed,
            0,
            args.steps,
            cfg.observation,
            cfg.conventions,
            cfg.rewards,
        )
        ep = collect_rl_episode(env, net, np.random.default_rng(0))
        loss = cfg.learner.loss

        def per_segment(ep=ep, net=net, loss=loss) -> None:
            for seg in ep.segments:
                segment_gradient(net, seg, loss)

        def whole(ep=ep, net=net, loss=loss) -> None:
            episode_gradient(net, ep.segments, loss)

        times: dict[str, list[float]] = {"segment": [], "episode": []}
        for rep in range(args.reps + 1):
            for name, fn in (("segment", per_segment), ("episode", whole)):
                t0 = time.process_time()
                fn()
                if rep:
                    times[name].append(time.process_time() - t0)
        seg, epi = (statistics.median(times[k]) for k in ("segment", "episode"))
        print(f"{agents:>7} {len(ep.segments):>9} {seg:>10.3f} {epi:>10.3f} {seg / epi:>8.2f}x")


if __name__ == "__main__":
    main()
