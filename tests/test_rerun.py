"""Rerun recordings: what an episode's .rrd holds, that the rerun CLI accepts it, and rollouts."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.config import compose_config
from rerun.chunk import RrdReader

from primal2.data.episode_file import read_episode, write_rollout
from primal2.env.environment import Environment
from primal2.planners.base import make_planner
from primal2.planners.config import PIBTConfig, RandomPlannerConfig
from primal2.tasks import rollout
from primal2.viz.config import VizConfig
from primal2.viz.rerun_log import AGENT_CLASS, agent_colors, cell_centers, log_episode
from primal2.world.corridors import corridors
from primal2.world.maze import generate_maze

RERUN = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")


def episode_file(tmp_path: Path, mode: str = "lifelong", planner=None, n: int = 6) -> Path:
    env = Environment(generate_maze(14, 0.4, 6, seed=2), n, mode=mode, max_steps=30, seed=2)
    cfg = planner or RandomPlannerConfig()
    meta = {"planner": cfg.name, "mode": mode, "map": "maze", "num_agents": n, "seed": 2}
    path = tmp_path / f"{mode}.mcap"
    write_rollout(path, env, make_planner(cfg), meta)
    return path


def columns(rrd: Path, entity: str, component: str) -> dict[int, list]:
    """``{step: values}`` of one component of one entity (``-1``: static)."""
    out: dict[int, list] = {}
    for chunk in RrdReader(str(rrd)).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if component not in names:
            continue
        values = batch.column(names.index(component)).to_pylist()
        steps = batch.column(names.index("step")).to_pylist() if "step" in names else None
        for k, v in enumerate(values):
            out[-1 if steps is None else steps[k]] = v
    return out


def verify(rrd: Path) -> None:
    assert RERUN, "the rerun CLI of rerun-sdk is not installed"
    out = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_an_episode_recording_holds_the_world_agents_goals_and_metrics(tmp_path):
    path = episode_file(tmp_path)
    ep = read_episode(path)
    rrd = log_episode(ep, tmp_path / "ep.rrd")
    assert rrd.exists() and not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))
    verify(rrd)
    positions = columns(rrd, "/world/agents", "Points2D:positions")
    assert sorted(positions) == list(range(31))
    for t in (0, 7, 30):
        assert np.allclose(positions[t], cell_centers(ep.positions[t]))
    ids = columns(rrd, "/world/agents", "Points2D:class_ids")
    assert ids[5] == list(range(AGENT_CLASS, AGENT_CLASS + 6))
    goals = columns(rrd, "/world/goals", "Boxes2D:centers")
    assert np.allclose(goals[30], cell_centers(ep.goals[30]))
    # half_sizes is the boxes' required component: one per goal, or only one box is drawn.
    assert len(columns(rrd, "/world/goals", "Boxes2D:half_sizes")[30]) == 6
    context = columns(rrd, "/world", "AnnotationContext:context")[-1][0]
    agents = [c["class_description"]["info"] for c in context if c["class_id"] >= AGENT_CLASS]
    colors = agent_colors(6).astype(np.uint32)
    rgba = (colors[:, 0] << 24) | (colors[:, 1] << 16) | (colors[:, 2] << 8) | 255
    assert [a["label"] for a in agents] == [str(i) for i in range(6)]
    assert [a["color"] for a in agents] == rgba.tolist()
    image = columns(rrd, "/world/grid", "SegmentationImage:buffer")[-1][0]
    classes = np.array(image, dtype=np.uint8).reshape(ep.grid.shape)
    assert np.array_equal(classes == 1, ep.grid.obstacles)
    assert np.array_equal(classes == 2, corridors(ep.grid).corridor_id >= 0)
    throughput = columns(rrd, "/metrics/throughput", "Scalars:scalars")
    done = np.cumsum(ep.reached.sum(axis=1))
    assert np.isclose(throughput[30][0], done[30] / 30)
    planning = columns(rrd, "/metrics/planning_seconds", "Scalars:scalars")
    assert sorted(planning) == list(range(1, 31))
    assert np.isclose(planning[4][0], ep.meta["step_seconds"][3])
    assert columns(rrd, "/world/trails", "LineStrips2D:strips")
    assert columns(rrd, "/world/corridors/endpoints", "Points2D:positions")
    assert columns(rrd, "/episode", "TextDocument:text")
    assert len(RrdReader(str(rrd)).blueprints()) == 1


def test_vanished_agents_leave_the_picture(tmp_path):
    path = episode_file(tmp_path, mode="oneshot", planner=PIBTConfig(), n=8)
    ep = read_episode(path)
    rrd = log_episode(ep, tmp_path / "oneshot.rrd")
    verify(rrd)
    ids = columns(rrd, "/world/agents", "Points2D:class_ids")
    for t in range(ep.num_steps + 1):
        assert ids.get(t, []) == (np.flatnonzero(ep.active[t]) + AGENT_CLASS).tolist()
    active = columns(rrd, "/metrics/active_agents", "Scalars:scalars")
    assert active[ep.num_steps][0] == ep.active[-1].sum()


def test_viz_options_switch_overlays(tmp_path):
    ep = read_episode(episode_file(tmp_path))
    viz = VizConfig(trail=0, goal_lines=True, corridors=False)
    rrd = log_episode(ep, tmp_path / "opts.rrd", viz=viz, step_seconds=[])
    verify(rrd)
    assert not columns(rrd, "/world/trails", "LineStrips2D:strips")
    assert not columns(rrd, "/world/corridors/endpoints", "Points2D:positions")
    lines = columns(rrd, "/world/goal_lines", "LineStrips2D:strips")
    assert np.allclose(
        lines[3][0], [cell_centers(ep.positions[3, 0]), cell_centers(ep.goals[3, 0])]
    )
    image = np.array(columns(rrd, "/world/grid", "SegmentationImage:buffer")[-1][0])
    assert np.array_equal(image.reshape(ep.grid.shape), ep.grid.obstacles.astype(np.uint8))


def test_agent_colours_are_distinct():
    c = agent_colors(64)
    assert c.shape == (64, 3) and c.dtype == np.uint8
    assert len({tuple(x) for x in c.tolist()}) == 64


def _rollout_cfg(tmp_path: Path, *overrides: str):
    return compose_config(
        "env.size=12",
        "env.num_agents=4",
        "env.max_steps=20",
        "task.quiet=true",
        f"record.out_dir={tmp_path}",
        *overrides,
    )


def test_rollout_writes_a_recording_beside_the_episode(tmp_path, capsys):
    summary = rollout.run(_rollout_cfg(tmp_path))
    assert summary["episode"] == str(tmp_path / "episode.mcap")
    assert summary["rrd"] == str(tmp_path / "episode.rrd")
    verify(tmp_path / "episode.rrd")
    planning = columns(tmp_path / "episode.rrd", "/metrics/planning_seconds", "Scalars:scalars")
    assert len(planning) == 20
    assert len(read_episode(tmp_path / "episode.mcap").meta["step_seconds"]) == 20


@pytest.mark.parametrize(
    ("flags", "files"),
    [
        (["record.rerun=false"], ["episode.mcap"]),
        (["record.mcap=false"], ["episode.rrd"]),
        (["record.mcap=false", "record.rerun=false"], []),
    ],
)
def test_rollout_record_flags(tmp_path, flags, files):
    summary = rollout.run(_rollout_cfg(tmp_path, *flags))
    assert sorted(p.name for p in tmp_path.iterdir()) == files
    assert (summary["rrd"] is None) == ("episode.rrd" not in files)
    assert (summary["episode"] is None) == ("episode.mcap" not in files)
