"""``task=replay``: .mcap -> .rrd conversion, viewer spawning, and bad paths."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpers.config import compose_config

from primal2.data.episode_file import write_rollout
from primal2.env.environment import Environment
from primal2.errors import ConfigError, EpisodeFormatError
from primal2.planners.base import make_planner
from primal2.planners.config import RandomPlannerConfig
from primal2.tasks import replay
from primal2.world.maze import generate_maze

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def episode(tmp_path) -> Path:
    env = Environment(generate_maze(12, 0.3, 5, seed=1), 5, max_steps=15, seed=1)
    path = tmp_path / "run" / "episode.mcap"
    meta = {"planner": "random", "mode": "lifelong", "map": "maze", "num_agents": 5, "seed": 1}
    write_rollout(path, env, make_planner(RandomPlannerConfig()), meta)
    return path


def cfg(*overrides: str):
    return compose_config("task=replay", *overrides)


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


def foreign_rrd(path: Path) -> bytes:
    """A rerun recording made by another application at ``path``; returns its bytes."""
    import rerun as rr

    rec = rr.RecordingStream("someone_else")
    rec.save(path)
    rec.log("note", rr.TextDocument("mine"))
    rec.flush()
    rec.disconnect()
    return path.read_bytes()


@pytest.mark.parametrize("overwrite", [False, True])
def test_replay_never_writes_over_the_episode(episode, overwrite):
    before = episode.read_bytes()
    keys = [f"path={episode}", f"replay.output={episode}", "replay.spawn=false"]
    if overwrite:
        keys.append("replay.overwrite=true")
    with pytest.raises(ConfigError, match="is the episode being replayed") as info:
        replay.run(cfg(*keys))
    assert str(info.value) == (
        f"replay.output={episode} is the episode being replayed ({episode}); give another "
        "replay.output"
    )
    # through a link too
    link = episode.with_name("link.rrd")
    link.symlink_to(episode)
    with pytest.raises(ConfigError, match=r"link\.rrd is the episode being replayed"):
        replay.run(cfg(f"path={episode}", f"replay.output={link}", *keys[2:]))
    assert episode.read_bytes() == before


def test_replay_refuses_an_existing_output_unless_asked(episode, tmp_path):
    mine = tmp_path / "mine.rrd"
    mine.write_bytes(b"a user's file")
    keys = [f"path={episode}", f"replay.output={mine}", "replay.spawn=false"]
    with pytest.raises(ConfigError) as info:
        replay.run(cfg(*keys))
    assert str(info.value) == (
        f"replay.output={mine} exists; pass replay.overwrite=true to replace it, or another "
        "replay.output"
    )
    assert mine.read_bytes() == b"a user's file"
    out = replay.run(cfg(*keys, "replay.overwrite=true"))
    assert out["rrd"] == str(mine) and replay.rrd_application(mine) == "primal2"
    with pytest.raises(ConfigError, match=r"is a folder"):
        replay.run(cfg(f"path={episode}", f"replay.output={tmp_path}", "replay.spawn=false"))


def test_the_default_output_replaces_only_a_primal2_recording(episode):
    keys = [f"path={episode}", "replay.spawn=false"]
    rrd = episode.with_suffix(".rrd")
    replay.run(cfg(*keys))
    first = rrd.read_bytes()
    replay.run(cfg(*keys))  # re-replaying replaces the earlier recording
    assert replay.rrd_application(rrd) == "primal2" and rrd.read_bytes() != first
    for theirs in (b"notes that happen to end in .rrd", foreign_rrd(rrd)):
        rrd.write_bytes(theirs)
        with pytest.raises(ConfigError) as info:
            replay.run(cfg(*keys))
        assert str(info.value) == (
            f"{rrd} (the default replay.output) exists and is not a primal2 recording; pass "
            "replay.output=OTHER.rrd, or replay.overwrite=true to replace it"
        )
        assert rrd.read_bytes() == theirs
    replay.run(cfg(*keys, "replay.overwrite=true"))
    assert replay.rrd_application(rrd) == "primal2"


def test_a_failed_conversion_leaves_the_output_untouched(episode, tmp_path, monkeypatch):
    target = tmp_path / "view.rrd"
    target.write_bytes(b"the previous recording")

    def fail(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr("primal2.viz.rerun_log._log_agents", fail)
    keys = [f"path={episode}", f"replay.output={target}", "replay.overwrite=true"]
    with pytest.raises(RuntimeError, match="disk full"):
        replay.run(cfg(*keys, "replay.spawn=false"))
    assert target.read_bytes() == b"the previous recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "view.rrd"]
