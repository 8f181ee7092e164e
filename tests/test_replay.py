"""``task=replay``: .mcap -> .rrd conversion, viewer spawning, and bad paths."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize
from omegaconf import OmegaConf

import primal2.config  # noqa: F401  (registers the structured configs)
from primal2.config import RandomPlannerConfig
from primal2.data.episode import write_rollout
from primal2.env.environment import Environment
from primal2.errors import ConfigError, EpisodeFormatError
from primal2.planners.base import make_planner
from primal2.tasks import replay
from primal2.world.maze import generate_maze

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def episode(tmp_path) -> Path:
    env = Environment(generate_maze(12, 0.3, 5, seed=1), 5, max_steps=15, seed=1)
    path = tmp_path / "run" / "episode.mcap"
    meta = {"planner": "random", "mode": "lifelong", "map": "maze", "num_agents": 5, "seed": 1}
    write_rollout(path, env, make_planner(OmegaConf.structured(RandomPlannerConfig())), meta)
    return path


def cfg(*overrides: str):
    with initialize(version_base="1.3", config_path="../conf"):
        return compose("config", overrides=["task=replay", *overrides])


def test_replay_converts_an_episode_beside_it(episode, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = replay.run(cfg(f"path={episode}"))
    rrd = episode.with_suffix(".rrd")
    assert out == {"path": str(episode), "rrd": str(rrd), "converted": True, "spawned": False}
    assert rrd.stat().st_size > 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert json.loads(lines[-1]) == out
    assert f"rerun --web-viewer {rrd}" in lines[-2] and "no display" in lines[-2]
    again = replay.run(cfg(f"path={rrd}"))
    assert again["converted"] is False and again["rrd"] == str(rrd)


def test_replay_output_and_spawn(episode, tmp_path, monkeypatch):
    started = []
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(replay, "spawn_viewer", started.append)
    target = tmp_path / "elsewhere" / "view.rrd"
    out = replay.run(cfg(f"path={episode}", f"replay.output={target}"))
    assert out["spawned"] is True and started == [target] and target.exists()
    out = replay.run(cfg(f"path={target}", "replay.spawn=false"))
    assert out["spawned"] is False and started == [target]


def test_the_viewer_command_is_the_rerun_cli():
    out = subprocess.run(
        [sys.executable, "-m", "rerun_cli", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0 and out.stdout.startswith("rerun-cli 0.41")


@pytest.mark.parametrize(
    ("name", "content", "error", "match"),
    [
        (None, None, ConfigError, "task=replay needs path=FILE"),
        ("missing.mcap", None, EpisodeFormatError, r"missing\.mcap: no such file"),
        ("notes.txt", b"hello", EpisodeFormatError, r"notes\.txt: expected an episode \.mcap"),
        ("junk.mcap", b"\x89MCAP0\r\nnot really", EpisodeFormatError, r"junk\.mcap: not a"),
        ("junk.rrd", b"RRF2 garbage", EpisodeFormatError, r"junk\.rrd: not a readable rerun"),
    ],
)
def test_bad_paths_name_the_file(tmp_path, name, content, error, match):
    overrides = ["replay.spawn=false"]
    if name is not None:
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
        overrides.append(f"path={path}")
    with pytest.raises(error, match=match):
        replay.run(cfg(*overrides))


def test_replay_cli_reports_a_corrupt_file_on_one_line(episode, tmp_path):
    data = episode.read_bytes()
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[: len(data) // 2])
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "primal2",
            "task=replay",
            f"path={bad}",
            "replay.spawn=false",
            f"hydra.run.dir={tmp_path}/run",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {bad}: not a readable MCAP file")
