"""Recording expert datasets: seeded episode draws, the manifest, resuming, bad input, Ray."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from primal2.data import dataset as dataset_module
from primal2.data.config import DatasetConfig
from primal2.data.dataset import (
    MANIFEST_NAME,
    DatasetError,
    Manifest,
    dataset_identity,
    record_dataset,
    sha256_file,
)
from primal2.data.episode_file import read_episode, read_metadata
from primal2.env.config import TrainingWorldsConfig
from primal2.env.randomization import episode_spec, team_size
from primal2.errors import ConfigError
from primal2.parallel import RayConfig, TaskFailed
from primal2.planners.config import (
    GreedyPlannerConfig,
    ODrMStarConfig,
    PIBTConfig,
    RandomPlannerConfig,
)
from primal2.world.maze import maze_side

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "datasets" / "fixtures" / "tiny"
WORLD_KEYS = {f.name for f in dataclasses.fields(TrainingWorldsConfig)}
#: The identity keys of every manifest written before team ranges and the warehouse existed.
IDENTITY_KEYS = [
    "seed",
    "size_range",
    "density_range",
    "corridor_length_range",
    "num_agents",
    "mode",
    "max_steps",
    "go_straight",
    "corridor_placement",
    "start_goal_distance",
    "new_goal_distance",
    "expert",
]


def tiny(tmp_path: Path, **kw) -> DatasetConfig:
    """A dataset of small, short episodes (a few ms each); ``dataset.worlds`` keys go there."""
    worlds = dict(
        size_range=[10, 14],
        density_range=[0.2, 0.5],
        corridor_length_range=[3, 6],
        team_range=[4, 4],
    )
    top = dict(name="demo", root=str(tmp_path), episodes=3, max_steps=10)
    for k, v in kw.items():
        (worlds if k in WORLD_KEYS else top)[k] = v
    return DatasetConfig(**top, worlds=TrainingWorldsConfig(**worlds))


NO_RAY = RayConfig(enabled=False)
GREEDY = GreedyPlannerConfig()


def record(tmp_path: Path, expert=GREEDY, ray=NO_RAY, **kw):
    return record_dataset(tiny(tmp_path, **kw), expert, ray, progress=False)


def trajectories(folder: Path) -> dict[str, tuple]:
    """Positions, goals and actions of every episode file (what must be reproducible)."""
    out = {}
    for f in sorted(folder.glob("*.mcap")):
        ep = read_episode(f)
        out[f.name] = (ep.positions.tolist(), ep.goals.tolist(), ep.actions.tolist())
    return out


# ----------------------------------------------------------------------------------- draws
def test_episode_specs_follow_the_seed_and_the_ranges():
    worlds = DatasetConfig(name="x").worlds
    specs = [episode_spec(worlds, 0, i) for i in range(200)]
    assert specs[7] == episode_spec(worlds, 0, 7)
    assert len({s.seed for s in specs}) == 200
    sizes = np.array([s.size for s in specs])
    dens = np.array([s.density for s in specs])
    cors = np.array([s.corridor_length for s in specs])
    assert sizes.min() >= 10 and sizes.max() <= 70 and len(set(sizes)) > 30
    assert dens.min() >= 0.2 and dens.max() <= 0.7
    assert cors.min() >= 3 and cors.max() <= 21 and {3, 21} <= set(cors)
    assert episode_spec(worlds, 1, 7) != specs[7]


# ----------------------------------------------------------------------------------- identity
def test_the_identity_keeps_its_keys_and_adds_new_settings_only_when_set():
    ident = dataset_identity(DatasetConfig(name="x"), GREEDY)
    assert list(ident) == IDENTITY_KEYS
    assert ident["num_agents"] == 8 and ident["mode"] == "lifelong"
    assert ident["expert"] == {"name": "greedy", "time_limit": 60.0}
    ranged = dataset_identity(tiny(Path("x"), team_range=[2, 6]), GREEDY)
    assert "num_agents" not in ranged and ranged["team_range"] == [2, 6]
    assert "max_fill" not in ranged and "warehouse_fraction" not in ranged
    mixed = dataset_identity(tiny(Path("x"), warehouse_fraction=0.25), GREEDY)
    assert mixed["warehouse_fraction"] == 0.25 and mixed["max_fill"] == 0.2
    # The cap cuts 400 agents on a 13x13 maze, so it decides the content; 4 agents it never cuts.
    assert dataset_identity(tiny(Path("x"), team_range=[400, 400]), GREEDY)["max_fill"] == 0.2
    assert "max_fill" not in dataset_identity(tiny(Path("x"), max_fill=0.05), GREEDY)


def test_the_shipped_fixture_resumes_and_its_episodes_record_again_the_same(tmp_path):
    """``datasets/fixtures/tiny`` was recorded by an earlier primal2 (whose PIBT had no
    ``conventions`` key); the command that made it must still resume it, and an episode
    recorded again must follow the same trajectory."""
    shutil.copytree(FIXTURE, tmp_path / "tiny")
    ds = DatasetConfig(
        name="tiny",
        root=str(tmp_path),
        episodes=3,
        max_steps=32,
        worlds=TrainingWorldsConfig(size_range=[10, 20]),
    )
    recorded = json.loads((FIXTURE / MANIFEST_NAME).read_text())["config"]
    ident = dataset_identity(ds, PIBTConfig())
    assert ident == {**recorded, "expert": {**recorded["expert"], "conventions": False}}
    s = record_dataset(ds, PIBTConfig(), NO_RAY, progress=False)
    assert (s.recorded, s.skipped) == (0, 3)
    (tmp_path / "tiny" / "episode_000001.mcap").unlink()
    s = record_dataset(ds, PIBTConfig(), NO_RAY, progress=False)
    assert (s.recorded, s.skipped, s.redone) == (1, 2, 1)
    assert trajectories(tmp_path / "tiny") == trajectories(FIXTURE)
    assert json.loads((tmp_path / "tiny" / MANIFEST_NAME).read_text())["config"] == recorded
    with pytest.raises(ConfigError, match=r"expert\.conventions: False -> True"):
        record_dataset(ds, PIBTConfig(conventions=True), NO_RAY, progress=False)


# ----------------------------------------------------------------------------------- recording
def test_record_writes_episodes_and_a_manifest(tmp_path):
    s = record(tmp_path)
    folder = tmp_path / "demo"
    assert (s.recorded, s.skipped, s.redone, s.steps) == (3, 0, 0, 30)
    m = json.loads((folder / MANIFEST_NAME).read_text())
    assert m["manifest_version"] == 1 and m["episode_format_version"] == 1
    assert m["expert"] == "greedy" and m["config"]["expert"]["name"] == "greedy"
    assert m["config"]["size_range"] == [10, 14] and m["config"]["max_steps"] == 10
    assert m["config"]["num_agents"] == 4
    assert [e["index"] for e in m["episodes"]] == [0, 1, 2]
    for e in m["episodes"]:
        path = folder / e["file"]
        spec = episode_spec(tiny(tmp_path).worlds, 0, e["index"])
        assert e["sha256"] == sha256_file(path) and e["bytes"] == path.stat().st_size
        assert e["seed"] == spec.seed and e["world"]["size"] == spec.size
        assert e["world"]["height"] == (spec.size // 2) * 2 + 3
        assert (e["steps"], e["agents"], e["timed_out"]) == (10, 4, False)
        meta = read_metadata(path)
        assert meta["planner"] == "greedy" and meta["seed"] == spec.seed
        assert meta["density"] == spec.density and meta["complete"] is True
        assert meta["dataset_index"] == e["index"] and len(meta["step_seconds"]) == 10
    assert not list(folder.glob("*.tmp"))


def test_a_team_range_draws_each_episodes_team_and_the_manifest_records_it(tmp_path):
    s = record(tmp_path, episodes=8, team_range=[2, 9])
    assert s.recorded == 8
    m = Manifest.load(tmp_path / "demo")
    assert m.data["config"]["team_range"] == [2, 9] and "num_agents" not in m.data["config"]
    worlds = tiny(tmp_path, team_range=[2, 9]).worlds
    agents = []
    for i, e in sorted(m.episodes.items()):
        ep = read_episode(tmp_path / "demo" / e["file"])
        side = maze_side(e["world"]["size"])
        drawn = team_size(worlds, 0, i, int(side * side * (1 - e["world"]["density"])))
        assert e["agents"] == ep.num_agents == ep.meta["num_agents"] == drawn
        agents.append(e["agents"])
    assert min(agents) >= 2 and max(agents) <= 9 and len(set(agents)) > 2


def test_a_team_larger_than_the_cap_is_cut_and_the_cap_enters_the_identity(tmp_path):
    s = record(tmp_path, team_range=[400, 400])
    m = Manifest.load(tmp_path / "demo")
    assert s.recorded == 3 and m.data["config"]["max_fill"] == 0.2
    for e in m.episodes.values():
        side = maze_side(e["world"]["size"])
        assert e["agents"] == int(0.2 * int(side * side * (1 - e["world"]["density"])))
    with pytest.raises(ConfigError, match=r"dataset\.worlds\.max_fill: 0\.2 -> 0\.1"):
        record(tmp_path, team_range=[400, 400], max_fill=0.1)


def test_warehouse_episodes_are_recorded_and_described(tmp_path):
    s = record(tmp_path, episodes=2, warehouse_fraction=1.0)
    m = Manifest.load(tmp_path / "demo")
    assert s.recorded == 2 and m.data["config"]["warehouse_fraction"] == 1.0
    for e in m.episodes.values():
        ep = read_episode(tmp_path / "demo" / e["file"])
        assert e["world"]["map"] == ep.meta["map"] and ep.meta["map"].startswith("warehouse")
        assert (e["world"]["height"], e["world"]["width"]) == (ep.grid.height, ep.grid.width)
        assert e["agents"] == ep.num_agents == 4 and e["seed"] == ep.meta["seed"]


def test_rerun_keeps_finished_episodes_and_redoes_damaged_ones(tmp_path):
    record(tmp_path, episodes=4)
    folder = tmp_path / "demo"
    before = trajectories(folder)
    hashes = {e["file"]: e["sha256"] for e in Manifest.load(folder).episodes.values()}
    # A truncated file under its final name, a half-written .tmp, and a file missing from the
    # manifest (finished just before a crash).
    data = (folder / "episode_000001.mcap").read_bytes()
    (folder / "episode_000001.mcap").write_bytes(data[: len(data) // 2])
    (folder / "episode_000002.mcap").rename(folder / "episode_000002.mcap.tmp")
    m = Manifest.load(folder)
    del m.episodes[3]
    m.save()
    s = record(tmp_path, episodes=4)
    assert (s.recorded, s.skipped, s.redone) == (3, 1, 3)
    assert trajectories(folder) == before
    after = Manifest.load(folder).episodes
    assert after[0]["sha256"] == hashes["episode_000000.mcap"]
    assert sorted(after) == [0, 1, 2, 3]
    assert all(Manifest.load(folder).problem(i) is None for i in after)
    assert not list(folder.glob("*.tmp"))
    again = record(tmp_path, episodes=4)
    assert (again.recorded, again.skipped) == (0, 4)


def test_more_episodes_extend_a_dataset(tmp_path):
    record(tmp_path, episodes=2)
    s = record(tmp_path, episodes=5)
    assert (s.recorded, s.skipped) == (3, 2)
    assert sorted(Manifest.load(tmp_path / "demo").episodes) == [0, 1, 2, 3, 4]


def test_a_changed_config_is_an_error(tmp_path):
    record(tmp_path)
    with pytest.raises(ConfigError, match=r"dataset\.worlds\.density_range.*another dataset\.name"):
        record(tmp_path, density_range=[0.2, 0.6])
    with pytest.raises(ConfigError, match=r"dataset\.worlds\.team_range: \[4, 4\] -> \[4, 8\]"):
        record(tmp_path, team_range=[4, 8])
    with pytest.raises(ConfigError, match=r"dataset\.seed: 0 -> 1"):
        record(tmp_path, seed=1)
    with pytest.raises(ConfigError, match=r"expert\.name: 'greedy' -> 'random'"):
        record(tmp_path, expert=RandomPlannerConfig())
    with pytest.raises(ConfigError, match=r"expert\.time_limit"):
        record(tmp_path, expert=GreedyPlannerConfig(time_limit=5.0))


def test_an_expert_key_the_manifest_lacks_counts_as_its_default(tmp_path):
    """A planner key added after a dataset was recorded: at its default the dataset resumes,
    at another value the error names it."""
    record(tmp_path, expert=RandomPlannerConfig())
    path = tmp_path / "demo" / MANIFEST_NAME
    m = json.loads(path.read_text())
    del m["config"]["expert"]["valid_only"]
    path.write_text(json.dumps(m))
    s = record(tmp_path, expert=RandomPlannerConfig())
    assert (s.recorded, s.skipped) == (0, 3)
    with pytest.raises(ConfigError, match=r"expert\.valid_only: True -> False"):
        record(tmp_path, expert=RandomPlannerConfig(valid_only=False))


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ({"size_range": [14, 10]}, "dataset.worlds.size_range"),
        ({"density_range": [0.2, 1.0]}, "dataset.worlds.density_range"),
        ({"corridor_length_range": [3]}, "dataset.worlds.corridor_length_range"),
        ({"team_range": [0, 0]}, "dataset.worlds.team_range"),
        ({"max_fill": 0.0}, "dataset.worlds.max_fill"),
        ({"warehouse_fraction": 2.0}, "dataset.worlds.warehouse_fraction"),
        ({"max_steps": 0}, "dataset.max_steps"),
        ({"episodes": -1}, "dataset.episodes"),
        ({"name": None}, "dataset.name is required"),
        ({"name": "../up"}, "dataset.name"),
    ],
)
def test_bad_dataset_configs_name_the_key(tmp_path, override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        record(tmp_path, **override)


def test_a_team_too_large_for_its_world_names_the_episode(tmp_path):
    with pytest.raises(
        ConfigError, match=r"dataset\.worlds: training episode 0: no world could hold the team"
    ):
        record(tmp_path, team_range=[400, 400], max_fill=1.0)
    assert Manifest.load(tmp_path / "demo").episodes == {}


@pytest.mark.parametrize("name", ["pibt", "odrmstar"])
def test_any_planner_can_be_the_expert(tmp_path, name):
    expert = {"pibt": PIBTConfig, "odrmstar": ODrMStarConfig}[name]()
    s = record(tmp_path, expert=expert, team_range=[6, 6], max_steps=16)
    assert s.recorded == 3 and s.timed_out == 0
    meta = read_metadata(tmp_path / "demo" / "episode_000000.mcap")
    assert meta["planner"] == name and meta["planner_config"]["name"] == name
    assert sum(e["goals_reached"] for e in Manifest.load(tmp_path / "demo").episodes.values())


def test_a_dead_ray_worker_keeps_what_finished_and_says_how_to_resume(tmp_path, monkeypatch):
    """A worker that dies (not a project error) ends the recording with a DatasetError naming
    the episode; the episodes committed before it stay in the manifest."""

    @contextlib.contextmanager
    def session(cfg):
        yield 2

    def tasks(fn, items, shared=(), *, cpus):
        items = list(items)
        yield items[0], fn(items[0], *shared)
        raise TaskFailed("its Ray worker failed (WorkerCrashedError: the worker died)", items[1])

    monkeypatch.setattr(dataset_module, "ray_session", session)
    monkeypatch.setattr(dataset_module, "task_map", tasks)
    with pytest.raises(DatasetError) as e:
        record(tmp_path, ray=RayConfig())
    assert str(e.value) == (
        "episode 1: its Ray worker failed (WorkerCrashedError: the worker died); the 1 episodes "
        "finished so far are kept, rerun the same command to resume"
    )
    assert sorted(Manifest.load(tmp_path / "demo").episodes) == [0]


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda m: m.update(manifest_version=9), "manifest_version 9"),
        (lambda m: m.update(episode_format_version=2), "format_version 2"),
        (lambda m: m.pop("config"), "no 'config'"),
        (lambda m: m["episodes"][0].pop("sha256"), "episode entry 0 lacks"),
    ],
)
def test_a_foreign_manifest_is_an_error(tmp_path, edit, match):
    record(tmp_path)
    path = tmp_path / "demo" / MANIFEST_NAME
    m = json.loads(path.read_text())
    edit(m)
    path.write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=match) as e:
        record(tmp_path)
    assert str(path) in str(e.value)


def test_an_unreadable_manifest_is_an_error(tmp_path):
    record(tmp_path)
    path = tmp_path / "demo" / MANIFEST_NAME
    path.write_text('{"manifest_version": 1, "epis')
    with pytest.raises(DatasetError, match="unreadable manifest") as e:
        record(tmp_path)
    assert str(path) in str(e.value)


# ----------------------------------------------------------------------------------- processes
def _cli(tmp_path: Path, *args: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "primal2",
        "task=record",
        "expert=greedy",
        "dataset.name=demo",
        f"dataset.root={tmp_path}",
        "dataset.worlds.size_range=[30,40]",
        "dataset.max_steps=64",
        f"hydra.run.dir={tmp_path}/run",
        *args,
    ]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["kill", "ctrl-c"])
def test_record_resumes_after_being_killed(tmp_path, sig):
    """Kill or interrupt ``task=record`` mid-way; the rerun records only what the manifest
    lacks."""
    episodes = 120
    cmd = _cli(tmp_path, f"dataset.episodes={episodes}", "ray.enabled=false")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    manifest = tmp_path / "demo" / MANIFEST_NAME
    deadline = time.monotonic() + 120
    done = 0
    while time.monotonic() < deadline and proc.poll() is None:
        if manifest.exists():
            try:
                done = len(json.loads(manifest.read_text())["episodes"])
            except (json.JSONDecodeError, KeyError):
                done = 0
            if done >= 3:
                break
        time.sleep(0.02)
    assert proc.poll() is None, "the recording finished before it could be killed"
    os.kill(proc.pid, sig)
    code = proc.wait(timeout=60)
    assert code == (130 if sig == signal.SIGINT else -signal.SIGKILL)
    kept = Manifest.load(tmp_path / "demo")
    assert 3 <= len(kept.episodes) < episodes
    # A file cut off mid-write, as a kill during the copy would leave it.
    (tmp_path / "demo" / "episode_000119.mcap.tmp").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 99)
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["skipped"] == len(kept.episodes)
    assert summary["recorded"] == episodes - len(kept.episodes)
    final = Manifest.load(tmp_path / "demo")
    assert sorted(final.episodes) == list(range(episodes))
    assert all(final.episodes[i]["sha256"] == kept.episodes[i]["sha256"] for i in kept.episodes)
    assert not list((tmp_path / "demo").glob("*.tmp"))


def test_record_cli_reports_bad_config_on_one_line(tmp_path):
    out = subprocess.run(
        _cli(tmp_path, "dataset.episodes=1", "dataset.worlds.density_range=[0.5,0.2]"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "error: dataset.worlds.density_range=[0.5, 0.2] must satisfy min <= max, within [0.0, 1.0)"
    ]


@pytest.mark.slow
def test_record_on_ray_matches_recording_in_process(tmp_path):
    ray_cfg = RayConfig(num_cpus=2, object_store_memory=10**9)
    s = record_dataset(tiny(tmp_path / "ray", episodes=4), GREEDY, ray_cfg, progress=False)
    assert (s.recorded, s.workers) == (4, 2)
    record_dataset(tiny(tmp_path / "local", episodes=4), GREEDY, NO_RAY, progress=False)
    assert trajectories(tmp_path / "ray" / "demo") == trajectories(tmp_path / "local" / "demo")
    import ray

    assert not ray.is_initialized()
