"""Recording expert datasets: seeded episode draws, the manifest, resuming, bad input, Ray."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from primal2.data.config import DatasetConfig
from primal2.data.dataset import (
    MANIFEST_NAME,
    DatasetError,
    Manifest,
    dataset_identity,
    episode_spec,
    record_dataset,
    sha256_file,
)
from primal2.data.episode_file import read_episode, read_metadata
from primal2.errors import ConfigError
from primal2.parallel import RayConfig
from primal2.planners.config import (
    GreedyPlannerConfig,
    ODrMStarConfig,
    PIBTConfig,
    RandomPlannerConfig,
)

ROOT = Path(__file__).resolve().parents[1]


def tiny(tmp_path: Path, **kw) -> DatasetConfig:
    """A dataset of small, short episodes (a few ms each)."""
    base = dict(
        name="demo",
        root=str(tmp_path),
        episodes=3,
        size_range=[10, 14],
        density_range=[0.2, 0.5],
        corridor_length_range=[3, 6],
        num_agents=4,
        max_steps=10,
    )
    return OmegaConf.structured(DatasetConfig(**{**base, **kw}))


NO_RAY = OmegaConf.structured(RayConfig(enabled=False))
GREEDY = OmegaConf.structured(GreedyPlannerConfig())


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
    ident = dataset_identity(DatasetConfig(name="x"), GreedyPlannerConfig())
    specs = [episode_spec(ident, i) for i in range(200)]
    assert specs[7] == episode_spec(ident, 7)
    assert len({s.seed for s in specs}) == 200
    sizes = np.array([s.size for s in specs])
    dens = np.array([s.density for s in specs])
    cors = np.array([s.corridor_length for s in specs])
    assert sizes.min() >= 10 and sizes.max() <= 70 and len(set(sizes)) > 30
    assert dens.min() >= 0.2 and dens.max() <= 0.7
    assert cors.min() >= 3 and cors.max() <= 21 and {3, 21} <= set(cors)
    other = dataset_identity(DatasetConfig(name="x", seed=1), GreedyPlannerConfig())
    assert episode_spec(other, 7) != specs[7]


# ----------------------------------------------------------------------------------- recording
def test_record_writes_episodes_and_a_manifest(tmp_path):
    s = record(tmp_path)
    folder = tmp_path / "demo"
    assert (s.recorded, s.skipped, s.redone, s.steps) == (3, 0, 0, 30)
    m = json.loads((folder / MANIFEST_NAME).read_text())
    assert m["manifest_version"] == 1 and m["episode_format_version"] == 1
    assert m["expert"] == "greedy" and m["config"]["expert"]["name"] == "greedy"
    assert m["config"]["size_range"] == [10, 14] and m["config"]["max_steps"] == 10
    assert [e["index"] for e in m["episodes"]] == [0, 1, 2]
    ident = dataset_identity(tiny(tmp_path), GREEDY)
    for e in m["episodes"]:
        path = folder / e["file"]
        spec = episode_spec(ident, e["index"])
        assert e["sha256"] == sha256_file(path) and e["bytes"] == path.stat().st_size
        assert e["seed"] == spec.seed and e["world"]["size"] == spec.size
        assert e["world"]["height"] == (spec.size // 2) * 2 + 3
        assert (e["steps"], e["agents"], e["timed_out"]) == (10, 4, False)
        meta = read_metadata(path)
        assert meta["planner"] == "greedy" and meta["seed"] == spec.seed
        assert meta["density"] == spec.density and meta["complete"] is True
        assert meta["dataset_index"] == e["index"] and len(meta["step_seconds"]) == 10
    assert not list(folder.glob("*.tmp"))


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
    with pytest.raises(ConfigError, match=r"dataset\.density_range.*another dataset\.name"):
        record(tmp_path, density_range=[0.2, 0.6])
    with pytest.raises(ConfigError, match=r"expert\.name: 'greedy' -> 'random'"):
        record(tmp_path, expert=OmegaConf.structured(RandomPlannerConfig()))
    with pytest.raises(ConfigError, match=r"expert\.time_limit"):
        record(tmp_path, expert=OmegaConf.structured(GreedyPlannerConfig(time_limit=5.0)))


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ({"size_range": [14, 10]}, "dataset.size_range"),
        ({"density_range": [0.2, 1.0]}, "dataset.density_range"),
        ({"corridor_length_range": [3]}, "dataset.corridor_length_range"),
        ({"num_agents": 0}, "dataset.num_agents"),
        ({"name": None}, "dataset.name is required"),
        ({"name": "../up"}, "dataset.name"),
    ],
)
def test_bad_dataset_configs_name_the_key(tmp_path, override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        record(tmp_path, **override)


def test_a_team_too_large_for_its_world_names_the_episode(tmp_path):
    with pytest.raises(ConfigError, match=r"dataset episode 0 \(size 1\d, density"):
        record(tmp_path, num_agents=400)


@pytest.mark.parametrize("name", ["pibt", "odrmstar"])
def test_any_planner_can_be_the_expert(tmp_path, name):
    expert = OmegaConf.structured({"pibt": PIBTConfig, "odrmstar": ODrMStarConfig}[name]())
    s = record(tmp_path, expert=expert, num_agents=6, max_steps=16)
    assert s.recorded == 3 and s.timed_out == 0
    meta = read_metadata(tmp_path / "demo" / "episode_000000.mcap")
    assert meta["planner"] == name and meta["planner_config"]["name"] == name
    assert sum(e["goals_reached"] for e in Manifest.load(tmp_path / "demo").episodes.values())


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
        "dataset.size_range=[30,40]",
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
        _cli(tmp_path, "dataset.episodes=1", "dataset.density_range=[0.5,0.2]"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "error: dataset.density_range=[0.5, 0.2] must satisfy min <= max, within [0.0, 1.0)"
    ]


@pytest.mark.slow
def test_record_on_ray_matches_recording_in_process(tmp_path):
    ray_cfg = OmegaConf.structured(RayConfig(num_cpus=2, object_store_memory=10**9))
    s = record_dataset(tiny(tmp_path / "ray", episodes=4), GREEDY, ray_cfg, progress=False)
    assert (s.recorded, s.workers) == (4, 2)
    record_dataset(tiny(tmp_path / "local", episodes=4), GREEDY, NO_RAY, progress=False)
    assert trajectories(tmp_path / "ray" / "demo") == trajectories(tmp_path / "local" / "demo")
    import ray

    assert not ray.is_initialized()
