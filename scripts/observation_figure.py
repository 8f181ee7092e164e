"""A figure of one agent's observation, channel by channel (in the spirit of the paper's Fig. 3).

``python scripts/observation_figure.py --out docs/img/observation.png`` builds a lifelong
maze, lets a team walk a few steps (so that blocking and prediction maps have content), picks the
agent whose view shows the most channels, and draws the world with its field of view beside each
of its ``C`` observation maps and its goal vector. Everything drawn is the project's own
observation of that state (:meth:`primal2.env.environment.Environment.observe`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from primal2.env.environment import Environment
from primal2.planners.base import make_planner
from primal2.planners.config import GreedyPlannerConfig
from primal2.world.maze import generate_maze

LABELS = {
    "agents": "agents",
    "own_goal": "own goal",
    "others_goals": "others' goals",
    "obstacles": "obstacles",
    "path_length": "path length",
    "blocking": "blocking",
    "delta_x": "Δx",
    "delta_y": "Δy",
}


def interesting_agent(maps: np.ndarray, active: np.ndarray) -> int:
    """The active agent whose ``(N, C, F, F)`` maps have the most non-empty channels (ties: the
    most non-zero cells in channels 6 and later, then the lowest id)."""
    nonempty = (maps != 0).any(axis=(2, 3)).sum(axis=1)
    rich = (maps[:, 5:] != 0).sum(axis=(1, 2, 3))
    score = np.where(active, nonempty * 10_000 + rich, -1)
    return int(np.argmax(score))


def draw(env: Environment, agent: int, out: str | Path) -> Path:
    """Draw agent ``agent``'s current observation in ``env`` to the image file ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    obs = env.observe()
    names = env.observer.names
    maps = obs.maps[agent]
    f = env.observation_cfg.fov
    s = env.state
    ncol = 4
    nrow = int(np.ceil((len(names) + 1) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.6 * ncol, 2.7 * nrow), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()

    ax = axes[0, 0]
    ax.imshow(env.grid.obstacles, cmap="Greys", vmin=0, vmax=1.4, interpolation="nearest")
    act = np.flatnonzero(s.active)
    ax.scatter(s.positions[act, 1], s.positions[act, 0], s=12, c="tab:blue", zorder=3)
    r, c = s.positions[agent]
    gr, gc = s.goals[agent]
    ax.scatter([c], [r], s=30, c="tab:red", zorder=4)
    ax.scatter([gc], [gr], s=40, marker="*", c="tab:red", zorder=4)
    half = f // 2
    ax.add_patch(
        Rectangle((c - half - 0.5, r - half - 0.5), f, f, fill=False, ec="tab:red", lw=1.2)
    )
    gv = obs.goal_vector[agent]
    ax.set_title(
        f"agent {agent} (red), goal ★\ngoal vector ({gv[0]:.2f}, {gv[1]:.2f}, {gv[2]:.1f})",
        fontsize=8,
    )

    for k, name in enumerate(names):
        ax = axes[(k + 1) // ncol, (k + 1) % ncol]
        m = maps[k]
        if name in ("delta_x", "delta_y"):
            lim = max(1.0, float(np.abs(m).max()))
            img = ax.imshow(m, cmap="coolwarm", vmin=-lim, vmax=lim, interpolation="nearest")
        elif name == "path_length":
            img = ax.imshow(m, cmap="viridis", vmin=-1, vmax=1, interpolation="nearest")
        elif name.startswith("pred_"):
            img = ax.imshow(m, cmap="Blues", vmin=0, vmax=max(1.0, float(m.max())))
        else:
            img = ax.imshow(m, cmap="Greys", vmin=0, vmax=1, interpolation="nearest")
        if name in ("delta_x", "delta_y") or name.startswith("pred_"):
            for y, x in np.argwhere(m != 0):
                ax.text(x, y, f"{m[y, x]:g}", ha="center", va="center", fontsize=5)
        if name in ("path_length", "delta_x", "delta_y"):
            fig.colorbar(img, ax=ax, fraction=0.046, pad=0.04).ax.tick_params(labelsize=6)
        label = LABELS[name] if name in LABELS else f"prediction t+{name.split('_')[1]}"
        ax.set_title(f"{k + 1} {label}", fontsize=8)
        ax.set_axis_on()
        ax.set_xticks([])
        ax.set_yticks([])
        ax.add_patch(Rectangle((half - 0.5, half - 0.5), 1, 1, fill=False, ec="tab:red", lw=0.8))
    fig.suptitle(
        f"PRIMAL2 observation: {len(names)} maps of {f}x{f} around the agent (t = {s.t})",
        fontsize=10,
    )
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/img/observation.png", help="the image file to write")
    p.add_argument("--size", type=int, default=20, help="maze side (env.size)")
    p.add_argument("--density", type=float, default=0.3, help="nominal obstacle density")
    p.add_argument("--corridor-length", type=int, default=10, help="typical corridor length")
    p.add_argument("--agents", type=int, default=24, help="team size")
    p.add_argument("--steps", type=int, default=6, help="greedy steps before the snapshot")
    p.add_argument("--seed", type=int, default=11, help="world and team seed")
    p.add_argument("--agent", type=int, default=None, help="whose view (default: the richest)")
    args = p.parse_args(argv)
    grid = generate_maze(args.size, args.density, args.corridor_length, seed=args.seed)
    env = Environment(grid, args.agents, "lifelong", 1000, seed=args.seed)
    planner = make_planner(GreedyPlannerConfig())
    planner.reset(env)
    for _ in range(args.steps):
        env.step(planner.act(env, 60.0))
    agent = args.agent
    if agent is None:
        agent = interesting_agent(env.observe().maps, env.state.active)
    out = draw(env, agent, args.out)
    print(out)
    return out


if __name__ == "__main__":
    main()
