"""Reading episodes back: full states, observations for every ablation, torch datasets, bad files."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.config import compose_config
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch.utils.data import DataLoader

from primal2.data.config import DatasetConfig
from primal2.data.dataset import MANIFEST_NAME, DatasetError, record_dataset
from primal2.data.episode_file import EpisodeWriter, read_episode, write_rollout
from primal2.data.reader import (
    AgentStepDataset,
    DatasetReader,
    DemonstrationDataset,
    EpisodeRenderer,
    collate_agent_steps,
    make_loader,
    read_states,
)
from primal2.data.replay_state import EpisodeStates
from primal2.env.config import ConventionsConfig, ObservationConfig, TrainingWorldsConfig
from primal2.env.environment import Environment
from primal2.env.state import State
from primal2.errors import EpisodeFormatError
from primal2.parallel import RayConfig
from primal2.planners.base import make_planner
from primal2.planners.config import GreedyPlannerConfig, PIBTConfig, RandomPlannerConfig
from primal2.world.maze import generate_maze

STATE_FIELDS = [
    "positions",
    "prev_positions",
    "last_cells",
    "goals",
    "next_goals",
    "goal_index",
    "active",
    "goals_reached",
    "arrival_time",
]
ABLATIONS = {"primal2": 11, "no_corridor": 8, "primal1": 4}


def observation_cfg(name: str) -> ObservationConfig:
    """The shipped ``observation=NAME`` config, composed and typed as the CLI does it."""
    return compose_config(f"observation={name}").observation


def assert_same_state(a: State, b: State, where: str = "") -> None:
    assert a.t == b.t, where
    for f in STATE_FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f"{where}: {f} differs"


def planner(name: str):
    cfgs = {"greedy": GreedyPlannerConfig, "random": RandomPlannerConfig, "pibt": PIBTConfig}
    return make_planner(cfgs[name]())


def small_env(seed: int, mode: str = "lifelong", n: int = 6, steps: int = 24, size: int = 12):
    grid = generate_maze(size, 0.35, 4, seed=seed)
    return Environment(grid, n, mode=mode, max_steps=steps, seed=seed)


def write(tmp_path: Path, env: Environment, name: str, file: str = "ep.mcap") -> Path:
    path = tmp_path / file
    meta = {
        "planner": name,
        "mode": env.mode.value,
        "map": env.grid.name,
        "num_agents": env.num_agents,
        "seed": env.seed,
        "new_goal_distance": env.goal_sequences.new_goal_distance,
    }
    write_rollout(path, env, planner(name), meta)
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Three tiny greedy episodes recorded by task=record's code path (in-process)."""
    root = tmp_path_factory.mktemp("datasets")
    cfg = DatasetConfig(
        name="demo",
        root=str(root),
        episodes=3,
        max_steps=16,
        worlds=TrainingWorldsConfig(
            size_range=[10, 16], corridor_length_range=[3, 8], team_range=[6, 6]
        ),
    )
    record_dataset(cfg, GreedyPlannerConfig(), RayConfig(enabled=False), progress=False)
    return root / "demo"


# ----------------------------------------------------------------------------------- round trip
def test_recorded_states_and_actions_equal_a_fresh_rollout(dataset):
    reader = DatasetReader(dataset)
    assert len(reader) == 3 and reader.problems == []
    for states in reader:
        m = states.episode.meta
        grid = generate_maze(m["size"], m["density"], m["corridor_length"], seed=m["seed"])
        env = Environment(
            grid, m["num_agents"], mode=m["mode"], max_steps=m["max_steps"], seed=m["seed"]
        )
        expert = planner("greedy")
        env.reset()
        expert.reset(env)
        assert states.num_steps == 16 and np.array_equal(grid.obstacles, states.grid.obstacles)
        for t in range(states.num_steps + 1):
            assert_same_state(env.state, states.state(t), f"{states.episode.path} t={t}")
            if t < states.num_steps:
                actions = expert.act(env, 60.0)
                assert np.array_equal(actions, states.actions[t])
                env.step(actions)


@pytest.mark.parametrize("mode", ["lifelong", "oneshot", "classic"])
@pytest.mark.parametrize("expert", ["random", "pibt"])
def test_states_rebuild_in_every_mode(tmp_path, mode, expert):
    env = small_env(3, mode=mode, n=8, steps=40)
    path = write(tmp_path, env, expert)
    states = read_states(path)
    env.reset()
    replay = planner(expert)
    replay.reset(env)
    for t in range(states.num_steps + 1):
        assert_same_state(env.state, states.state(t), f"{mode} t={t}")
        if env.done:
            break
        env.step(replay.act(env, 60.0))
    assert t == states.num_steps
    if mode != "lifelong":
        assert (states.arrival_time >= 0).any()


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    seed=st.integers(0, 10_000),
    mode=st.sampled_from(["lifelong", "oneshot", "classic"]),
    n=st.integers(1, 10),
)
def test_rebuilt_states_match_the_environment(tmp_path, seed, mode, n):
    env = small_env(seed, mode=mode, n=n, steps=30, size=10 + seed % 7)
    path = write(tmp_path, env, "random", file=f"ep{seed}{mode}{n}.mcap")
    states = read_states(path)
    env.reset()
    replay = planner("random")
    replay.reset(env)
    for t in range(states.num_steps + 1):
        assert_same_state(env.state, states.state(t), f"t={t}")
        if t < states.num_steps:
            env.step(replay.act(env, 60.0))


# ----------------------------------------------------------------------------------- rendering
@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_rendered_observations_equal_the_environments(tmp_path, name):
    obs_cfg = observation_cfg(name)
    for conventions in (ConventionsConfig(), ConventionsConfig(False, False, False)):
        env = small_env(11, n=8, steps=30)
        env.observation_cfg = obs_cfg
        env.conventions = conventions
        env._observer = None
        path = write(tmp_path, env, "random")
        renderer = EpisodeRenderer(read_states(path), obs_cfg, conventions)
        env.reset()
        replay = planner("random")
        replay.reset(env)
        for t in range(renderer.states.num_steps):
            got = renderer.render(t)
            want = env.observe()
            assert got.maps.shape == (8, ABLATIONS[name], 11, 11)
            assert np.array_equal(got.maps, want.maps), f"{name} t={t}"
            assert np.array_equal(got.goal_vector, want.goal_vector)
            assert np.array_equal(got.valid, env.valid_actions())
            actions = replay.act(env, 60.0)
            assert np.array_equal(got.action, actions)
            env.step(actions)


def test_one_dataset_feeds_every_observation_config(dataset):
    for name, channels in ABLATIONS.items():
        ds = DemonstrationDataset(dataset, observation=observation_cfg(name))
        assert len(ds) == 3 * 16
        maps, goal_vector, valid, action = ds[5]
        assert maps.shape == (6, channels, 11, 11) and maps.dtype == torch.float32
        assert goal_vector.shape == (6, 3) and valid.shape == (6, 5) and valid.dtype == torch.bool
        assert action.dtype == torch.int64
        e, t = ds.index[5]
        assert torch.equal(action, torch.from_numpy(ds.reader.episode(e).actions[t]))
        loader = DataLoader(ds, batch_size=4, shuffle=True, collate_fn=collate_agent_steps)
        batch = next(iter(loader))
        assert batch[0].shape == (24, channels, 11, 11) and batch[3].shape == (24,)


def test_one_shot_items_hold_only_the_agents_still_there(tmp_path):
    env = small_env(5, mode="oneshot", n=8, steps=60)
    path = write(tmp_path, env, "pibt")
    states = read_states(path)
    ds = DemonstrationDataset([path])
    sizes = [ds[k][3].shape[0] for k in range(len(ds))]
    assert sizes == states.active[:-1].sum(axis=1).tolist()
    assert sizes[-1] < 8


def agent_steps(dataset: Path) -> Counter:
    """Every agent-step of a dataset, keyed by what identifies it, from the map-style dataset."""
    ds = DemonstrationDataset(dataset)
    out = Counter()
    for k in range(len(ds)):
        maps, gv, _valid, action = ds[k]
        out.update(sample_key((maps[i], gv[i], None, action[i])) for i in range(action.shape[0]))
    return out


def sample_key(sample) -> tuple:
    maps, gv, _valid, action = sample
    return float(maps.sum()), tuple(gv.tolist()), int(action)


def test_the_iterable_dataset_yields_every_agent_step_once(dataset):
    want = agent_steps(dataset)
    assert sum(want.values()) == 3 * 16 * 6
    plain = [sample_key(s) for s in AgentStepDataset(dataset)]
    assert Counter(plain) == want
    shuffled = AgentStepDataset(dataset, shuffle=True, shuffle_buffer=32, seed=3)
    order = [sample_key(s) for s in shuffled]
    assert Counter(order) == want and order != plain
    shuffled.set_epoch(1)
    assert [sample_key(s) for s in shuffled] != order
    batch = next(iter(make_loader(AgentStepDataset(dataset), batch_size=10)))
    assert batch[0].shape == (10, 11, 11, 11) and batch[2].shape == (10, 5)


@pytest.mark.slow
def test_both_datasets_work_in_dataloader_workers(dataset):
    want = agent_steps(dataset)
    loader = make_loader(AgentStepDataset(dataset), batch_size=10, num_workers=2)
    got = Counter()
    for maps, gv, valid, action in loader:
        assert maps.shape[1:] == (11, 11, 11) and valid.shape[1:] == (5,)
        got.update(sample_key((maps[i], gv[i], None, action[i])) for i in range(action.shape[0]))
    assert got == want
    ds = DemonstrationDataset(dataset, observation=observation_cfg("primal1"))
    ds[0]  # fills the cache, which must not travel to the workers
    loader = make_loader(ds, batch_size=8, num_workers=2, shuffle=True)
    assert sum(batch[3].shape[0] for batch in loader) == 3 * 16 * 6


# ----------------------------------------------------------------------------------- bad input
def test_a_truncated_file_is_skipped_and_the_others_stay_usable(tmp_path):
    paths = [write(tmp_path, small_env(s), "random", file=f"ep{s}.mcap") for s in range(3)]
    data = paths[1].read_bytes()
    paths[1].write_bytes(data[: len(data) // 3])
    with pytest.warns(UserWarning, match=r"ep1\.mcap"):
        reader = DatasetReader(tmp_path)
    assert reader.files == [paths[0], paths[2]]
    assert len(reader.problems) == 1 and str(paths[1]) in reader.problems[0]
    with pytest.raises(DatasetError, match=r"ep1\.mcap: not a readable MCAP file"):
        DatasetReader(tmp_path, strict=True)
    with pytest.raises(EpisodeFormatError, match=r"ep1\.mcap"):
        read_episode(paths[1])
    assert len(DemonstrationDataset(reader)) == 2 * 24


def test_corrupt_bytes_give_an_error_naming_the_file(tmp_path):
    path = write(tmp_path, small_env(1), "random")
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid - 200 : mid + 200] = bytes(400)
    path.write_bytes(bytes(data))
    with pytest.raises(EpisodeFormatError, match=str(path)):
        read_episode(path)


@pytest.fixture(scope="module")
def episode_bytes(tmp_path_factory) -> bytes:
    return write(tmp_path_factory.mktemp("fuzz"), small_env(6), "random").read_bytes()


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_any_damaged_file_gives_an_episode_format_error(tmp_path, episode_bytes, data):
    """Flipped bytes or a cut anywhere: a clear error naming the file, or (when the damage
    misses everything that is read) the same episode; never another exception."""
    raw = bytearray(episode_bytes)
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        at = data.draw(st.integers(0, len(raw) - 1))
        raw[at : at + 8] = bytes(data.draw(st.integers(0, 255)) for _ in raw[at : at + 8])
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(raw))
    try:
        ep = read_episode(path)
    except EpisodeFormatError as e:
        assert str(path) in str(e)
    else:
        assert ep.num_steps == 24


def test_another_format_version_is_refused(tmp_path):
    env = small_env(2)
    path = tmp_path / "v9.mcap"
    with EpisodeWriter(path, env.grid, {"format_version": 9, "mode": "lifelong"}) as w:
        s = env.state
        w.write_step(0, s.positions, s.goals, s.active, None, np.zeros(env.num_agents, bool))
    good = write(tmp_path, env, "random")
    with pytest.warns(UserWarning, match=r"v9\.mcap: format_version 9"):
        reader = DatasetReader([path, good])
    assert reader.files == [good]
    with pytest.raises(EpisodeFormatError, match=r"v9\.mcap: format_version 9"):
        read_episode(path)


def test_a_manifest_that_disagrees_with_its_files(dataset, tmp_path):
    folder = tmp_path / "copy"
    folder.mkdir()
    for f in dataset.iterdir():
        (folder / f.name).write_bytes(f.read_bytes())
    (folder / "episode_000000.mcap").unlink()
    other = folder / "episode_000001.mcap"
    other.write_bytes(other.read_bytes()[:-1] + b"\0")
    (folder / "stray.mcap").write_bytes((folder / "episode_000002.mcap").read_bytes())
    with pytest.warns(UserWarning):
        reader = DatasetReader(folder)
    assert reader.files == [folder / "episode_000002.mcap"]
    text = "\n".join(reader.problems)
    assert "episode_000000.mcap: listed in" in text and "but missing" in text
    assert "episode_000001.mcap: content hash disagrees" in text
    assert "stray.mcap: not listed in" in text
    assert len(DemonstrationDataset(reader)) == 16
    m = json.loads((folder / MANIFEST_NAME).read_text())
    m["episodes"][2]["steps"] = 99
    (folder / MANIFEST_NAME).write_text(json.dumps(m))
    with pytest.warns(UserWarning):
        ds = DemonstrationDataset(folder)
    with pytest.raises(DatasetError, match=r"episode_000002\.mcap: 16 steps, but its listing"):
        ds[0]


def test_a_missing_path_is_an_error(tmp_path):
    with pytest.raises(DatasetError, match=r"nope: no such dataset folder or episode file"):
        DatasetReader(tmp_path / "nope")
    with pytest.raises(EpisodeFormatError, match=r"gone\.mcap: no such episode file"):
        read_episode(tmp_path / "gone.mcap")
    with pytest.warns(UserWarning, match=r"gone\.mcap: no such episode file"):
        assert len(DatasetReader([tmp_path / "gone.mcap"])) == 0
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"no \.mcap episode files"):
        DatasetReader(tmp_path / "empty")


def test_goals_that_do_not_follow_the_seed_are_refused(tmp_path):
    env = small_env(4, n=4, steps=40)
    good = read_episode(write(tmp_path, env, "greedy"))
    assert good.reached.any()
    path = tmp_path / "forged.mcap"
    with EpisodeWriter(path, env.grid, {**good.meta, "seed": good.meta["seed"] + 1}) as w:
        for t in range(good.num_steps + 1):
            w.write_step(
                t,
                good.positions[t],
                good.goals[t],
                good.active[t],
                None if t == 0 else good.actions[t - 1],
                good.reached[t],
            )
    with pytest.raises(EpisodeFormatError, match=r"forged\.mcap: agent \d's goal .* goal sequence"):
        EpisodeStates(read_episode(path))


def test_the_shipped_fixture_dataset_still_reads():
    """``datasets/fixtures/tiny`` was recorded by an earlier primal2: it must stay readable, and
    its goals must still follow from its seeds."""
    folder = Path(__file__).resolve().parents[1] / "datasets" / "fixtures" / "tiny"
    reader = DatasetReader(folder, strict=True)
    assert len(reader) == 3 and reader.steps == [32, 32, 32]
    assert reader.manifest.data["expert"] == "pibt"
    for states in reader:
        assert states.num_agents == 8 and states.goals_reached[-1].sum() > 0
    ds = DemonstrationDataset(reader, observation=observation_cfg("no_corridor"))
    assert len(ds) == 96 and ds[95][0].shape == (8, 8, 11, 11)
