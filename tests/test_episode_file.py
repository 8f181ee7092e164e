"""Episode files (MCAP): round trip, generic readability, and clear errors on bad files."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from primal2.data.episode_file import (
    FORMAT_VERSION,
    METADATA_NAME,
    STEP_SCHEMA,
    WORLD_SCHEMA,
    EpisodeWriter,
    read_episode,
    read_metadata,
)
from primal2.env.environment import Environment
from primal2.errors import EpisodeFormatError
from primal2.world.maze import generate_maze

META = {"planner": "random", "mode": "oneshot", "map": "maze", "num_agents": 6, "seed": 4}


def record(path: Path, steps: int = 40) -> tuple[Environment, list[dict]]:
    """Roll a random one-shot episode into ``path``; returns the env and the states written."""
    grid = generate_maze(10, 0.3, 4, seed=0)
    env = Environment(grid, 6, mode="oneshot", seed=4, max_steps=steps)
    rng = np.random.default_rng(0)
    states = []
    with EpisodeWriter(path, grid, {**META, "density": 0.3}) as w:
        s = env.state
        w.write_step(0, s.positions, s.goals, s.active, None, np.zeros(6, dtype=bool))
        states.append({"pos": s.positions.copy(), "act": None, "reached": np.zeros(6, bool)})
        while not env.done:
            m = env.valid_actions()
            a = (rng.random(m.shape) * m + m).argmax(axis=1)
            res = env.step(a)
            s = env.state
            w.write_step(s.t, s.positions, s.goals, s.active, a, res.reached)
            states.append({"pos": s.positions.copy(), "act": a, "reached": res.reached.copy()})
    return env, states


def test_round_trip(tmp_path):
    path = tmp_path / "ep.mcap"
    env, states = record(path)
    ep = read_episode(path)
    t = env.state.t
    assert ep.num_steps == t and ep.num_agents == 6 and ep.path == path
    assert ep.positions.shape == (t + 1, 6, 2) and ep.actions.shape == (t, 6)
    assert (ep.grid.obstacles == env.grid.obstacles).all() and ep.grid.name == "maze"
    for k, st in enumerate(states):
        assert (ep.positions[k] == st["pos"]).all()
        assert (ep.reached[k] == st["reached"]).all()
        if k:
            assert (ep.actions[k - 1] == st["act"]).all()
    assert (ep.active[-1] == env.state.active).all()
    assert (ep.goals[-1] == env.state.goals).all()
    assert ep.reached.sum() == env.metrics()["goals_reached"]
    m = ep.meta
    assert m["format_version"] == FORMAT_VERSION and m["planner"] == "random"
    assert m["num_agents"] == 6 and m["seed"] == 4 and m["density"] == 0.3
    assert m["steps"] == t and m["complete"] is True
    assert read_metadata(path) == m
    assert not (tmp_path / "ep.mcap.tmp").exists()


def test_generic_mcap_reading(tmp_path):
    path = tmp_path / "ep.mcap"
    env, _ = record(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"primal2.World", "primal2.Step"}
        assert all(s.encoding == "jsonschema" for s in schemas.values())
        assert json.loads(schemas["primal2.World"].data) == WORLD_SCHEMA
        assert json.loads(schemas["primal2.Step"].data) == STEP_SCHEMA
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {"/world", "/step"}
        assert all(c.message_encoding == "json" for c in channels.values())
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        counts = summary.statistics.channel_message_counts
        assert counts[channels["/world"].id] == 1
        assert counts[channels["/step"].id] == env.state.t + 1
        msgs = [(ch.topic, json.loads(m.data)) for _, ch, m in reader.iter_messages()]
        names = [rec.name for rec in reader.iter_metadata()]
    assert names == [METADATA_NAME]
    world = msgs[0][1]
    assert msgs[0][0] == "/world" and world["obstacles"] == env.grid.to_strings()
    assert (world["height"], world["width"]) == env.grid.shape
    steps = [m for topic, m in msgs if topic == "/step"]
    assert [m["t"] for m in steps] == list(range(len(steps)))
    assert steps[0]["actions"] == [] and len(steps[1]["actions"]) == 6
    jsonschema = pytest.importorskip("jsonschema")
    jsonschema.validate(world, WORLD_SCHEMA)
    for m in steps:
        jsonschema.validate(m, STEP_SCHEMA)


@pytest.mark.parametrize("keep", [0.0, 0.1, 0.5, 0.9, -1])
def test_truncated_files(tmp_path, keep):
    path = tmp_path / "ep.mcap"
    record(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: (len(data) - 1 if keep == -1 else int(len(data) * keep))])
    with pytest.raises(EpisodeFormatError, match=r"cut\.mcap") as info:
        read_episode(cut)
    assert "\n" not in str(info.value)


def test_garbage_and_missing_files(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(4000))
    with pytest.raises(EpisodeFormatError, match=r"junk\.mcap: not a readable MCAP file"):
        read_episode(junk)
    text = tmp_path / "text.mcap"
    text.write_text("hello\n" * 100)
    with pytest.raises(EpisodeFormatError, match=r"text\.mcap"):
        read_episode(text)
    with pytest.raises(EpisodeFormatError, match=r"none\.mcap: no such episode file"):
        read_episode(tmp_path / "none.mcap")


def test_foreign_mcap_and_other_versions(tmp_path):
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("something.else", {"a": "1"})
        w.finish()
    with pytest.raises(EpisodeFormatError, match=r"other\.mcap: no 'primal2\.episode' metadata"):
        read_episode(other)
    grid = generate_maze(4, 0.0, 1, seed=0)
    future = tmp_path / "future.mcap"
    w = EpisodeWriter(future, grid, {**META, "format_version": 99})
    w.write_step(0, [[1, 1]], [[1, 2]], [True], None, [False])
    w.close()
    with pytest.raises(EpisodeFormatError, match=r"future\.mcap: format_version 99"):
        read_episode(future)


def test_missing_steps_and_gaps(tmp_path):
    grid = generate_maze(4, 0.0, 1, seed=0)
    empty = tmp_path / "empty.mcap"
    EpisodeWriter(empty, grid, META).close()
    with pytest.raises(EpisodeFormatError, match=r"empty\.mcap: no /step messages"):
        read_episode(empty)
    gap = tmp_path / "gap.mcap"
    with EpisodeWriter(gap, grid, META) as w:
        w.write_step(0, [[1, 1]], [[1, 2]], [True], None, [False])
        w.write_step(2, [[1, 1]], [[1, 2]], [True], [0], [False])
    with pytest.raises(EpisodeFormatError, match=r"gap\.mcap: /step times are not 0\.\.T"):
        read_episode(gap)


def test_an_exception_finishes_the_file_as_incomplete(tmp_path):
    grid = generate_maze(4, 0.0, 1, seed=0)
    path = tmp_path / "crash.mcap"
    with pytest.raises(RuntimeError), EpisodeWriter(path, grid, META) as w:
        w.write_step(0, [[1, 1]], [[1, 2]], [True], None, [False])
        w.write_step(1, [[1, 2]], [[1, 2]], [True], [4], [True])
        raise RuntimeError("boom")
    ep = read_episode(path)
    assert ep.meta["complete"] is False and ep.meta["steps"] == 1
    assert ep.positions[-1].tolist() == [[1, 2]] and ep.reached[1].tolist() == [True]


def forged(path: Path, steps: list[tuple]) -> Path:
    """An episode of two agents on the 7 x 7 open maze (walls on the border), one
    ``(positions, goals, active, actions)`` per step."""
    grid = generate_maze(4, 0.0, 1, seed=0)
    with EpisodeWriter(path, grid, {**META, "num_agents": 2}) as w:
        for t, (pos, goals, active, actions) in enumerate(steps):
            w.write_step(t, pos, goals, active, actions, [False, False])
    return path


GOOD = ([[1, 1], [2, 2]], [[3, 3], [4, 4]], [True, True])


@pytest.mark.parametrize(
    ("step", "message"),
    [
        (
            ([[1, 1], [2, 9]], [[3, 3], [4, 4]], [True, True], [0, 4]),
            r"step 1: agent 1's position \(row=2, col=9\) is off the grid of the 7 x 7 world",
        ),
        (
            ([[-1, 1], [2, 2]], [[3, 3], [4, 4]], [True, True], [1, 0]),
            r"step 1: agent 0's position \(row=-1, col=1\) is off the grid",
        ),
        (
            ([[0, 1], [2, 2]], [[3, 3], [4, 4]], [True, True], [1, 0]),
            r"step 1: agent 0's position \(row=0, col=1\) is in a wall of the 7 x 7 world",
        ),
        (
            ([[1, 1], [2, 2]], [[3, 3], [6, 6]], [True, True], [0, 0]),
            r"step 1: agent 1's goal \(row=6, col=6\) is in a wall",
        ),
        (
            ([[1, 1], [2, 2]], [[3, 3], [4, 4]], [True, True], [0, 7]),
            r"step 1: agent 1's action 7 is not one of 0\.\.4",
        ),
    ],
    ids=["off-the-right", "off-the-top", "in-a-wall", "goal-in-a-wall", "action"],
)
def test_forged_cells_name_the_file_and_step(tmp_path, step, message):
    path = forged(tmp_path / "forged.mcap", [(*GOOD, None), step, (*GOOD, [0, 0])])
    with pytest.raises(EpisodeFormatError, match=r"forged\.mcap: " + message) as info:
        read_episode(path)
    assert "\n" not in str(info.value)


def test_the_first_bad_step_is_named_and_vanished_agents_goals_are_not_checked(tmp_path):
    wall = ([[1, 1], [0, 0]], [[3, 3], [4, 4]], [True, True], [0, 0])
    off = ([[1, 1], [9, 9]], [[3, 3], [4, 4]], [True, True], [0, 0])
    path = forged(tmp_path / "two.mcap", [(*GOOD, None), (*GOOD, [0, 0]), off, wall])
    with pytest.raises(EpisodeFormatError, match=r"two\.mcap: step 2: agent 1's position"):
        read_episode(path)
    # A vanished one-shot agent keeps its last cell; its goal is not looked at.
    gone = ([[1, 1], [2, 2]], [[3, 3], [-5, 40]], [True, False], [0, 0])
    ep = read_episode(forged(tmp_path / "gone.mcap", [(*GOOD, None), gone]))
    assert ep.active[1].tolist() == [True, False]


def test_malformed_cells_and_reached_ids(tmp_path):
    three = ([[1, 1, 1], [2, 2, 2]], [[3, 3], [4, 4]], [True, True])
    with pytest.raises(EpisodeFormatError, match=r"three\.mcap: /step positions are not one"):
        read_episode(forged(tmp_path / "three.mcap", [(*three, None)]))
    fewer = ([[1, 1], [2, 2]], [[3, 3], [4, 4]], [True])
    with pytest.raises(EpisodeFormatError, match=r"fewer\.mcap: /step positions, goals and"):
        read_episode(forged(tmp_path / "fewer.mcap", [(*fewer, None)]))
    # EpisodeWriter writes ids from a mask; a negative one takes a hand-made message.
    neg = tmp_path / "neg.mcap"
    with open(neg, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/world", "json", w.register_schema("primal2.World", "", b""))
        w.add_message(ch, 0, json.dumps({"height": 1, "width": 2, "obstacles": [".."]}).encode(), 0)
        ch = w.register_channel("/step", "json", w.register_schema("primal2.Step", "", b""))
        step = {"t": 0, "positions": [[0, 0]], "goals": [[0, 1]], "active": [True]}
        w.add_message(ch, 0, json.dumps({**step, "actions": [], "reached": [-1]}).encode(), 0)
        w.add_metadata(METADATA_NAME, {"format_version": str(FORMAT_VERSION)})
        w.finish()
    with pytest.raises(EpisodeFormatError, match=r"neg\.mcap: step 0: negative agent id"):
        read_episode(neg)
