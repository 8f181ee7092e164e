"""``task=evaluate`` end to end: the smoke suite, identical scenarios, resuming, multirun, Ray."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers.config import compose_config

from primal2.data.episode_file import read_episode
from primal2.errors import ConfigError
from primal2.eval.metrics import score_recorded
from primal2.eval.report import load_results
from primal2.eval.runner import RESULTS_NAME, ResultsFile, run_scenarios
from primal2.eval.scenarios import read_scenarios, write_scenarios
from primal2.eval.suites import expand_suite
from primal2.tasks.evaluate import evaluation_job

ROOT = Path(__file__).resolve().parents[1]


def _has_ray_launcher() -> bool:
    try:
        return importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is not None
    except ModuleNotFoundError:
        return False


def cfg_of(*overrides: str):
    return compose_config("task=evaluate", "suite=smoke", "ray.enabled=false", *overrides)


def smoke(cfg):
    return expand_suite(cfg.suite, cfg.env)


def run_suite(cfg, out_dir):
    """The planner of ``cfg`` on its suite, as ``task=evaluate`` runs it (without the report)."""
    job = evaluation_job(cfg)
    return run_scenarios(
        smoke(cfg), job, out_dir, cfg.ray, progress=False, save_episodes=cfg.suite.save_episodes
    )


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "primal2", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_smoke_suite_two_planners_face_identical_scenarios(tmp_path):
    runs = {}
    for planner in ("greedy", "pibt"):
        cfg = cfg_of(f"planner={planner}", "record.rerun=false")
        s = run_suite(cfg, tmp_path / planner)
        assert s.ran == 4 and s.skipped == 0 and len(s.records) == 4
        runs[planner] = s.records
    key = [(r["scenario"], r["world"]["digest"], r["params"]["seed"]) for r in runs["greedy"]]
    assert key == [(r["scenario"], r["world"]["digest"], r["params"]["seed"]) for r in runs["pibt"]]
    for r in runs["pibt"]:
        m = r["metrics"]
        assert m["steps"] == 64 and m["throughput"] == m["goals_reached"] / 64
        assert r["label"] == "pibt" and not r["centralized"]
    # PIBT, unlike greedy, never deadlocks for long: it reaches more goals on every cell
    total = {p: sum(r["metrics"]["goals_reached"] for r in rs) for p, rs in runs.items()}
    assert total["pibt"] > total["greedy"]


def test_saved_episode_replays_to_the_recorded_metrics(tmp_path):
    cfg = cfg_of("planner=pibt", "env.mode=oneshot", "record.rerun=false")
    s = run_suite(cfg, tmp_path)
    saved = [r for r in s.records if r["episode"]]
    assert [r["params"]["index"] for r in saved] == [0, 0]  # the first scenario of each cell
    for r in saved:
        ep = read_episode(tmp_path / r["episode"])
        assert ep.meta["scenario"] == r["scenario"]
        again = score_recorded(ep)
        for k in ("steps", "success", "makespan", "sum_of_costs", "arrived", "collision_rate"):
            assert getattr(again, k) == r["metrics"][k]
    assert all(r["metrics"]["success"] is not None for r in s.records)


def test_resume_skips_finished_scenarios_and_repairs_a_torn_line(tmp_path):
    cfg = cfg_of("planner=greedy", "suite.save_episodes=0")
    first = run_suite(cfg, tmp_path)
    assert first.ran == 4
    again = run_suite(cfg, tmp_path)
    assert again.ran == 0 and again.skipped == 4 and len(again.records) == 4
    # a crash mid-write leaves half a line: that scenario runs again, the others do not
    path = tmp_path / RESULTS_NAME
    text = path.read_text()
    path.write_text(text[: len(text) - len(text.splitlines()[-1]) // 2 - 1])
    third = run_suite(cfg, tmp_path)
    assert third.ran == 1 and third.skipped == 3
    records = ResultsFile(path).load()
    assert len(records) == 4 and len({r["scenario"] for r in records}) == 4
    # another planner config is another agent: nothing is skipped
    other = cfg_of("planner=greedy", "planner.time_limit=30", "suite.save_episodes=0")
    assert run_suite(other, tmp_path).ran == 4


def test_evaluate_task_runs_a_scenario_file(tmp_path, monkeypatch):
    from primal2.tasks.evaluate import run

    cfg = cfg_of("suite.team_sizes=[4]", "suite.scenarios_per_cell=1")
    path = write_scenarios(tmp_path / "mine.jsonl", smoke(cfg), materialize=True)
    monkeypatch.chdir(tmp_path)
    out = run(cfg_of(f"suite.scenarios={path}", "task.report=false", "task.progress=false"))
    assert out["scenarios"] == 1 and out["ran"] == 1
    assert read_scenarios(tmp_path / "scenarios.jsonl")[0].hash == read_scenarios(path)[0].hash
    # a materialized world that this package no longer builds alike is refused
    d = json.loads(path.read_text())
    d["digest"] = "0" * 16
    path.write_text(json.dumps(d) + "\n")
    (tmp_path / RESULTS_NAME).unlink()
    with pytest.raises(ConfigError, match="differ from the file's"):
        run(cfg_of(f"suite.scenarios={path}", "task.report=false", "task.progress=false"))


def test_scenarios_only_writes_the_materialized_file_and_stops(tmp_path, monkeypatch, capsys):
    from primal2.tasks.evaluate import run

    monkeypatch.chdir(tmp_path)
    out = run(cfg_of("task.scenarios_only=true", "suite.materialize=true"))
    assert out["scenarios"] == 4 and out["report"] is None
    assert not (tmp_path / RESULTS_NAME).exists()
    lines = (tmp_path / "scenarios.jsonl").read_text().splitlines()
    first = json.loads(lines[0])
    assert len(lines) == 4 and {"world", "starts", "goals", "goal_sequences", "digest"} <= set(
        first
    )
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["scenarios"] == 4


@pytest.mark.slow
def test_multirun_two_jobs_then_report(tmp_path):
    sweep = tmp_path / "sweep"
    r = cli(
        "-m",
        "task=evaluate",
        "suite=smoke",
        "planner=greedy,random",
        "env.density=0.65",  # the smoke suite's densities are empty: the env key fills them
        "ray.enabled=false",
        "task.report=false",
        "task.progress=false",
        "suite.save_episodes=0",
        f"hydra.sweep.dir={sweep}",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    for job, planner in (("0", "greedy"), ("1", "random")):
        recs = ResultsFile(sweep / job / RESULTS_NAME).load()
        assert len(recs) == 4 and {x["label"] for x in recs} == {planner}
        assert {x["params"]["density"] for x in recs} == {0.65}
    records = load_results(sweep)
    assert len(records) == 8
    by_planner = {}
    for x in records:
        by_planner.setdefault(x["label"], set()).add(x["scenario"])
    assert by_planner["greedy"] == by_planner["random"]


LEAK_OVERRIDES = [
    "suite=movingai",
    "suite.maps=[maze-32-32-4,warehouse-10-20-10-2-1]",
    "suite.team_sizes=[4,256]",
    "suite.scenarios_per_cell=1",
    "planner=pbs",
    "planner.time_limit=3",
    "record.rerun=false",
]


def _leak_case(maps_dir: str, warm_first: bool) -> dict:
    """The warehouse scenario's metrics, in a process that first played a crowded maze
    (cut by the time limit) when ``warm_first``."""
    from primal2.eval.runner import evaluate_scenario

    cfg = cfg_of(*LEAK_OVERRIDES, f"suite.maps_dir={maps_dir}")
    sc = {(s.params()["map_type"], s.num_agents): s for s in smoke(cfg)}
    job = evaluation_job(cfg)
    if warm_first:
        evaluate_scenario(sc[("maze", 256)], job)
    record, _ = evaluate_scenario(sc[("warehouse", 4)], job)
    return record["metrics"]


@pytest.mark.slow
def test_worker_state_does_not_leak_between_maps(movingai_dir):
    """A worker plays scenarios of many maps with one planner instance and cached worlds; a
    scenario's result must not depend on what ran before it in that process."""
    code = (
        "import json, sys; sys.path.insert(0, 'tests'); import test_evaluate as t; "
        f"print(json.dumps(t._leak_case({str(movingai_dir)!r}, False)))"
    )
    fresh = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert fresh.returncode == 0, fresh.stderr[-2000:]
    alone = json.loads(fresh.stdout.strip().splitlines()[-1])
    after = _leak_case(str(movingai_dir), True)
    assert alone["goals_reached"] > 0
    for k in ("steps", "goals_reached", "timed_out"):
        assert after[k] == alone[k]


def test_agent_keys_are_pinned():
    """A results file's ``agent`` key identifies a planner's behaviour across runs: the same
    planner, observation and conventions keep the same key, so a rerun resumes."""
    from primal2.eval.runner import agent_key

    assert agent_key(evaluation_job(cfg_of("planner=pibt"))) == "3514228b72fe622d"
    assert agent_key(evaluation_job(cfg_of("planner=pibt", "ray.num_cpus=1"))) == (
        "3514228b72fe622d"
    )
    assert agent_key(evaluation_job(cfg_of("planner=pibt", "task.label=mine"))) != (
        "3514228b72fe622d"
    )
    # The learned planner's key leaves out where it runs and the options of a shield that is
    # off; a shield whose ranking changed gets a key of its own.
    primal2 = agent_key(evaluation_job(cfg_of("planner=primal2")))
    assert primal2 == "463cc46e61289f01"
    assert agent_key(evaluation_job(cfg_of("planner=primal2", "planner.device=cpu"))) == primal2
    assert agent_key(evaluation_job(cfg_of("planner=primal2", "planner.shield_weight=2"))) == (
        primal2
    )
    shield = agent_key(evaluation_job(cfg_of("planner=primal2", "planner.shield=pibt")))
    assert shield not in (primal2, "2059682db703ba2c")


def test_a_ray_worker_plans_with_one_torch_thread():
    """A learned planner built for a one-CPU worker takes one torch thread (it sets them at
    each reset), whatever planner.threads says; in this process it takes planner.threads; a
    planner without threads is built as configured."""
    from primal2.eval.runner import WORKER_THREADS, _planner

    job = evaluation_job(cfg_of("planner=primal2", "planner.threads=2"))
    assert _planner(job, WORKER_THREADS).cfg.threads == 1
    assert _planner(job).cfg.threads == 2
    assert _planner(job, threads=4).cfg.threads == 2  # a cap, never more
    pibt = evaluation_job(cfg_of("planner=pibt"))
    assert _planner(pibt, WORKER_THREADS).cfg == pibt.planner


def test_unknown_suite_key_fails_with_its_name():
    with pytest.raises(Exception, match="densityy"):
        cfg_of("suite.densityy=[0.3]")


@pytest.mark.slow
def test_smoke_on_ray_matches_in_process(tmp_path):
    """Ray workers give the same results as this process (the planners are deterministic)."""
    local = cfg_of("planner=pibt", "record.rerun=false")
    a = run_suite(local, tmp_path / "local")
    ray_cfg = cfg_of("planner=pibt", "ray.enabled=true", "ray.num_cpus=2")
    b = run_suite(ray_cfg, tmp_path / "ray")
    assert b.workers == 2 and b.ran == 4
    strip = ("mean_step_seconds", "max_step_seconds")

    def metrics(records):
        return {
            x["scenario"]: {k: v for k, v in x["metrics"].items() if k not in strip}
            for x in records
        }

    assert metrics(a.records) == metrics(b.records)
    import ray

    assert not ray.is_initialized()  # shut down at the end
    rrd = [x["rerun"] for x in b.records if x["rerun"]]
    assert len(rrd) == 2 and all((tmp_path / "ray" / p).stat().st_size > 0 for p in rrd)


@pytest.mark.slow
@pytest.mark.skipif(
    not _has_ray_launcher(),
    reason="hydra-ray-launcher is not installed (pip install -e '.[sweep]')",
)
def test_multirun_on_the_ray_launcher(tmp_path):
    sweep = tmp_path / "sweep"
    r = cli(
        "-m",
        "hydra/launcher=ray",
        "+hydra.launcher.ray.init.num_cpus=2",
        "+hydra.launcher.ray.init.include_dashboard=false",
        "task=evaluate",
        "suite=smoke",
        "planner=greedy,pibt",
        "task.report=false",
        "task.progress=false",
        "suite.save_episodes=0",
        f"hydra.sweep.dir={sweep}",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    records = load_results(sweep)
    assert len(records) == 8 and {x["label"] for x in records} == {"greedy", "pibt"}


@pytest.mark.slow
def test_command_line_env_keys_fill_only_the_empty_axes(tmp_path):
    """An ``env.*`` key typed on the command line no longer replaces an axis the suite lists;
    it fills the axes the suite leaves empty."""
    narrow = [
        "suite.team_sizes=[4]",
        "suite.sizes=[20]",
        "suite.corridor_lengths=[10]",
        "suite.scenarios_per_cell=1",
        "task.scenarios_only=true",
    ]
    listed = cli(
        "task=evaluate",
        "suite=paper_lifelong",
        "env.density=0.65",
        "env.max_steps=9",
        *narrow,
        f"hydra.run.dir={tmp_path / 'listed'}",
        cwd=tmp_path,
    )
    assert listed.returncode == 0, listed.stderr[-2000:]
    sc = read_scenarios(tmp_path / "listed" / "scenarios.jsonl")
    assert sorted(s.env["density"] for s in sc) == [0.3, 0.65]
    assert {s.env["max_steps"] for s in sc} == {128}  # the paper's, not env.max_steps
    empty = cli(
        "task=evaluate",
        "suite=smoke",
        "env.density=0.65",
        *narrow,
        f"hydra.run.dir={tmp_path / 'empty'}",
        cwd=tmp_path,
    )
    assert empty.returncode == 0, empty.stderr[-2000:]
    sc = read_scenarios(tmp_path / "empty" / "scenarios.jsonl")
    assert {s.env["density"] for s in sc} == {0.65}


@pytest.mark.slow
def test_a_scenarios_error_on_a_ray_worker_is_raised_as_itself(tmp_path):
    """A project error raised on a worker (here a materialized world that this package builds
    differently) reaches the driver as that error, and the local cluster is shut down."""
    import ray

    cfg = cfg_of("suite.team_sizes=[4]", "suite.scenarios_per_cell=1")
    path = write_scenarios(tmp_path / "mine.jsonl", smoke(cfg), materialize=True)
    d = json.loads(path.read_text())
    d["digest"] = "0" * 16
    path.write_text(json.dumps(d) + "\n")
    ray_cfg = cfg_of(f"suite.scenarios={path}", "ray.enabled=true", "ray.num_cpus=1")
    scenarios = read_scenarios(path)
    with pytest.raises(ConfigError, match="differ from the file's"):
        run_scenarios(scenarios, evaluation_job(ray_cfg), tmp_path / "run", ray_cfg.ray)
    assert not ray.is_initialized()
    assert not (tmp_path / "run" / RESULTS_NAME).exists()
