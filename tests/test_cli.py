"""The command line (``python -m primal2``), run in subprocesses as a user would."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from primal2.data.episode_file import read_episode

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).parent / "fixtures"
SUMMARY_KEYS = {
    "planner",
    "mode",
    "map",
    "num_agents",
    "steps",
    "goals_reached",
    "throughput",
    "success",
    "makespan",
    "sum_of_costs",
    "mean_step_seconds",
    "max_step_seconds",
    "episode",
}


def cli(tmp_path: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``python -m primal2 ARGS`` with its Hydra run dir in ``tmp_path`` (flags go first)."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    flags = [a for a in args if a.startswith("--") or a in ("job", "hydra", "all")]
    overrides = [a for a in args if a not in flags]
    return subprocess.run(
        [sys.executable, "-m", "primal2", *flags, *overrides, f"hydra.run.dir={tmp_path}"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def summary_of(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    out = json.loads(last)
    assert SUMMARY_KEYS <= set(out)
    return out


def check_episode(summary: dict) -> None:
    path = Path(summary["episode"])
    assert path.name == "episode.mcap" and path.exists()
    ep = read_episode(path)
    assert ep.num_steps == summary["steps"] and ep.num_agents == summary["num_agents"]
    assert int(ep.reached.sum()) == summary["goals_reached"]
    assert ep.meta["planner"] == summary["planner"] and ep.meta["mode"] == summary["mode"]
    assert ep.meta["map"] == summary["map"]


def user_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    """A user error: exit status 2, one line on stderr, no traceback."""
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr and len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


SMALL = ["env.size=10", "env.num_agents=6", "env.max_steps=30", "record.rerun=false"]


def test_rollout_greedy(tmp_path):
    proc = cli(tmp_path, "task=rollout", "planner=greedy", "env=maze", *SMALL)
    s = summary_of(proc)
    assert s["planner"] == "greedy" and s["mode"] == "lifelong" and s["map"] == "maze"
    assert s["num_agents"] == 6 and s["steps"] == 30
    assert s["throughput"] == pytest.approx(s["goals_reached"] / 30)
    assert s["success"] is None and s["makespan"] is None
    assert 0 <= s["mean_step_seconds"] <= s["max_step_seconds"]
    assert Path(s["episode"]).parent == tmp_path
    check_episode(s)
    assert "Traceback" not in proc.stderr


def test_misspelt_key_names_the_key(tmp_path):
    proc = cli(tmp_path, "task=rollout", "env.densty=0.5")
    assert proc.returncode != 0
    assert "env.densty" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "episode.mcap").exists()


def test_cfg_job_prints_the_config(tmp_path):
    proc = cli(tmp_path, "env.density=0.45", "--cfg", "job")
    assert proc.returncode == 0, proc.stderr
    assert "density: 0.45" in proc.stdout and "kind: maze" in proc.stdout
    assert "planner:" in proc.stdout and "observation:" in proc.stdout
    assert not (tmp_path / "episode.mcap").exists()


def test_density_out_of_range(tmp_path):
    user_error(cli(tmp_path, "env.size=10", "env.density=1.5"), "env.density=1.5")


@pytest.mark.slow
def test_rollout_random_oneshot(tmp_path):
    proc = cli(tmp_path, "task=rollout", "planner=random", "env.mode=oneshot", *SMALL)
    s = summary_of(proc)
    assert s["planner"] == "random" and s["mode"] == "oneshot"
    assert isinstance(s["success"], bool)
    if s["success"]:
        assert s["makespan"] == s["steps"]
    check_episode(s)


@pytest.mark.slow
def test_rollout_warehouse(tmp_path):
    proc = cli(tmp_path, "planner=greedy", "env=warehouse", "env.num_agents=64", "env.max_steps=10")
    s = summary_of(proc)
    assert s["map"] == "warehouse-10-20-10-2-1" and s["num_agents"] == 64 and s["steps"] == 10
    check_episode(s)


@pytest.mark.slow
def test_rollout_movingai_with_scenario(tmp_path, movingai_dir):
    m = movingai_dir / "maze-32-32-4.map"
    sc = movingai_dir / "maze-32-32-4-random-1.scen"
    proc = cli(
        tmp_path,
        "planner=greedy",
        "env=movingai",
        f"env.map={m}",
        f"env.scen={sc}",
        "env.num_agents=16",
        "env.mode=oneshot",
        "env.max_steps=40",
        "record.rerun=false",
    )
    s = summary_of(proc)
    assert s["map"] == "maze-32-32-4" and s["mode"] == "oneshot"
    check_episode(s)
    ep = read_episode(s["episode"])
    first = [ln.split("\t") for ln in sc.read_text().splitlines()[1:17]]
    assert ep.positions[0].tolist() == [[int(r[5]), int(r[4])] for r in first]


@pytest.mark.slow
def test_rollout_movingai_fixture_without_scenario(tmp_path):
    proc = cli(
        tmp_path,
        "env=movingai",
        f"env.map={FIXTURES / 'tiny.map'}",
        "env.num_agents=3",
        "env.corridor_placement=false",
        "env.max_steps=5",
        "record.rerun=false",
    )
    s = summary_of(proc)
    assert s["map"] == "tiny" and s["num_agents"] == 3


@pytest.mark.slow
@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["env=movingai", f"env.map={FIXTURES / 'ragged.map'}"], ["ragged.map:6", "ragged rows"]),
        (["env=movingai", f"env.map={FIXTURES / 'bad_header.map'}"], ["bad_header.map:2"]),
        (["env=movingai", f"env.map={FIXTURES / 'unknown_char.map'}"], ["unknown_char.map:6"]),
        (["env=movingai", f"env.map={FIXTURES / 'nothere.map'}"], ["nothere.map"]),
        (
            [
                "env=movingai",
                f"env.map={FIXTURES / 'tiny.map'}",
                f"env.scen={FIXTURES / 'short.scen'}",
                "env.num_agents=3",
            ],
            ["short.scen", "env.num_agents=3"],
        ),
        (
            [
                "env=movingai",
                f"env.map={FIXTURES / 'tiny.map'}",
                f"env.scen={FIXTURES / 'start_in_wall.scen'}",
                "env.num_agents=2",
            ],
            ["start_in_wall.scen:3", "in a wall"],
        ),
        (["env.size=4", "env.num_agents=100000"], ["env.num_agents=100000"]),
        (["planner.name=nosuchplanner"], ["nosuchplanner"]),
    ],
)
def test_user_errors(tmp_path, args, needles):
    user_error(cli(tmp_path, *args, "record.rerun=false"), *needles)


@pytest.mark.slow
def test_a_rollout_never_replaces_an_episode_unasked(tmp_path):
    """Rerunning a rollout into the same run dir keeps the first episode, unless
    record.overwrite=true."""
    args = ("task=rollout", "planner=greedy", "env.size=10", "env.num_agents=4", "env.max_steps=4")
    check_episode(summary_of(cli(tmp_path, *args, "record.rerun=false")))
    before = (tmp_path / "episode.mcap").read_bytes()
    again = cli(tmp_path, *args, "record.rerun=false", "env.seed=1")
    assert again.returncode == 2
    assert "episode.mcap exists" in again.stderr and "record.overwrite=true" in again.stderr
    assert (tmp_path / "episode.mcap").read_bytes() == before
    replaced = summary_of(
        cli(tmp_path, *args, "record.rerun=false", "env.seed=1", "record.overwrite=true")
    )
    assert replaced["seed"] == 1
    assert (tmp_path / "episode.mcap").read_bytes() != before


def test_rollout_outputs_are_checked_before_anything_runs(tmp_path):
    from primal2.errors import ConfigError
    from primal2.tasks.rollout import check_outputs

    check_outputs(tmp_path, mcap=True, rerun=True, overwrite=False)  # an empty folder
    (tmp_path / "episode.rrd").write_bytes(b"mine")
    check_outputs(tmp_path, mcap=True, rerun=False, overwrite=False)  # the .rrd is not written
    with pytest.raises(ConfigError, match=r"episode\.rrd exists.*record\.overwrite=true"):
        check_outputs(tmp_path, mcap=True, rerun=True, overwrite=False)
    check_outputs(tmp_path, mcap=True, rerun=True, overwrite=True)
    assert (tmp_path / "episode.rrd").read_bytes() == b"mine"
