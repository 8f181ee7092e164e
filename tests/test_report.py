"""Report tables and plots from the fixture results (tests/fixtures/results/sweep)."""

from __future__ import annotations

import csv
import json
import shutil
import warnings
from pathlib import Path

import pytest
from helpers.config import compose_config

from primal2.errors import ConfigError
from primal2.eval.metrics import CellStats
from primal2.eval.report import (
    cell_rows,
    load_results,
    mean_over_worlds,
    parse_bins,
    plot_figures,
    relative_rows,
    relative_summary,
    table1_rows,
    write_report,
)

FIXTURE = Path(__file__).parent / "fixtures" / "results" / "sweep"
BINS = parse_bins(["4-64", "128-512", "1024-2048"])


def row(rows, **match):
    (r,) = [r for r in rows if all(r[k] == v for k, v in match.items())]
    return r


def test_load_results_reads_every_file_under_a_sweep():
    records = load_results(FIXTURE)
    assert len(records) == 14
    assert {r["label"] for r in records} == {"alpha", "beta"}


def test_table1_layout_and_cells():
    rows = table1_rows(load_results(FIXTURE), BINS)
    a = row(rows, suite="movingai", planner="alpha")
    cols = [k for k in a if "(" in k]
    assert cols == [
        "maze (4-64)",
        "maze (128-512)",
        "maze (1024-2048)",
        "warehouse (4-64)",
        "warehouse (128-512)",
        "warehouse (1024-2048)",
    ]
    # (0.2 + 0.4 + 1.0) / 3; every 128-512 episode timed out; a partial timeout still counts
    assert [a[c] for c in cols] == ["0.53", "-", "", "", "", "2.50"]
    b = row(rows, suite="movingai", planner="beta")
    assert [b[c] for c in cols] == ["0.10", "0.90", "", "", "", "3.36"]
    one = row(rows, suite="paper_oneshot", planner="alpha", metric="success")
    assert one["maze (4-64)"] == "0.50"
    one95 = row(rows, suite="paper_oneshot", planner="alpha", metric="success_95")
    assert one95["maze (4-64)"] == "0.50"  # 3 of 4 agents is below 95 %
    assert row(rows, suite="paper_oneshot", planner="beta", metric="success")["maze (4-64)"] == (
        "1.00"
    )


def test_cell_rows():
    rows = cell_rows(load_results(FIXTURE))
    t = row(rows, planner="alpha", world="maze-32-32-4", num_agents=128)
    assert (t["throughput"], t["timeouts"], t["episodes"], t["max_step_ms"]) == ("-", 2, 2, "62000")
    t = row(rows, planner="alpha", world="maze-32-32-4", num_agents=4)
    assert t["throughput"] == "0.30" and t["mean_step_ms"] == "20" and t["max_step_ms"] == "30"
    o = row(rows, planner="beta", world="maze-s20-d0.3-c1", num_agents=4)
    assert (o["success"], o["success_95"], o["makespan"], o["sum_of_costs"]) == (
        "1.00",
        "1.00",
        "6.5",
        "18.0",
    )
    o = row(rows, planner="alpha", world="maze-s20-d0.3-c1", num_agents=4)
    assert (o["makespan"], o["sum_of_costs"], o["throughput"]) == ("9.0", "24.0", o["throughput"])


def test_cell_rows_collision_rate():
    records = load_results(FIXTURE)
    # Results written before the collisions were scored have none: the cell is left empty.
    assert {r["collision_rate"] for r in cell_rows(records)} == {""}
    cell = [
        r
        for r in records
        if r["label"] == "alpha"
        and r["params"]["num_agents"] == 4
        and r["params"].get("map") == "maze-32-32-4"
    ]
    for r, rate in zip(cell, [0.1, 0.4], strict=True):
        r["metrics"]["collision_rate"] = rate
    t = row(cell_rows(records), planner="alpha", world="maze-32-32-4", num_agents=4)
    assert t["collision_rate"] == "0.250"


def test_write_report_files(tmp_path):
    shutil.copytree(FIXTURE, tmp_path / "sweep")
    out = write_report(tmp_path / "sweep")
    md = Path(out["report"]).read_text()
    assert "| throughput | alpha | 0.53 | - |  |  |  | 2.50 |" in md
    assert "## paper_oneshot (oneshot)" in md and "## movingai (lifelong)" in md
    with open(out["table1"]) as f:
        t1 = list(csv.DictReader(f))
    assert row(t1, suite="movingai", planner="beta")["warehouse (1024-2048)"] == "3.36"
    with open(out["cells"]) as f:
        assert len(list(csv.DictReader(f))) == 9
    names = sorted(Path(p).name for p in out["plots"])
    assert names == [
        "movingai_lifelong_planning_time.png",
        "movingai_lifelong_throughput.png",
        "movingai_lifelong_throughput_mean.png",
        "paper_oneshot_oneshot_path_length.png",
        "paper_oneshot_oneshot_planning_time.png",
        "paper_oneshot_oneshot_success.png",
        "paper_oneshot_oneshot_success_mean.png",
    ]
    for p in out["plots"]:
        assert Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _stats(throughput, timeouts=0, episodes=1):
    return CellStats(episodes, timeouts, throughput, None, None, None, None, None, None)


def test_mean_over_worlds_skips_cells_without_a_value():
    worlds = {
        "maze-a": {"p": {4: _stats(0.2), 8: _stats(0.4)}, "q": {4: _stats(0.1)}},
        "maze-b": {"p": {4: _stats(0.6), 8: _stats(None, timeouts=1)}, "q": {4: _stats(0.3)}},
        "maze-c": {"p": {8: _stats(1.0, timeouts=1, episodes=2)}},
    }
    means = mean_over_worlds(worlds, "throughput")
    # p at 8: maze-b timed out everywhere (no value), maze-c only partly (it counts)
    assert means == {"p": {4: pytest.approx(0.4), 8: pytest.approx(0.7)}, "q": {4: 0.2}}


def test_last_record_of_a_scenario_wins(tmp_path):
    shutil.copytree(FIXTURE, tmp_path / "sweep")
    f = tmp_path / "sweep" / "1" / "results.jsonl"
    first = json.loads(f.read_text().splitlines()[0])
    first["metrics"]["throughput"] = 0.7
    with open(f, "a") as fh:
        fh.write(json.dumps(first) + "\n")
    records = load_results(tmp_path / "sweep")
    assert len(records) == 14
    rows = table1_rows(records, BINS)
    assert row(rows, suite="movingai", planner="beta")["maze (4-64)"] == "0.70"


def test_report_task(tmp_path, capsys):
    from primal2.tasks.report import run

    shutil.copytree(FIXTURE, tmp_path / "sweep")
    out = run(compose_config("task=report", f"path={tmp_path / 'sweep'}", "task.plots=false"))
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["records"] == 14 and last["planners"] == ["alpha", "beta"]
    assert last["plots"] == [] and Path(out["table1"]).is_file()


def _record(label, world, n, throughput, timed_out=False, suite="unseen"):
    metrics = {"mode": "lifelong", "num_agents": n, "steps": 100, "throughput": throughput}
    metrics |= {"goals_reached": None if throughput is None else round(throughput * 100)}
    metrics |= {"timed_out": timed_out, "failed": False}
    metrics |= dict.fromkeys(["arrived", "success", "success_95", "makespan", "sum_of_costs"])
    metrics |= {"mean_step_seconds": 0.01, "max_step_seconds": 0.01}
    params = {"suite": suite, "mode": "lifelong", "num_agents": n, "world": "movingai"}
    return {"label": label, "params": params | {"map": world}, "metrics": metrics}


def test_relative_throughput_pairs_the_same_cells():
    records = [
        _record("pibt", "room", 64, 1.0),
        _record("pibt", "room", 64, 3.0),  # the baseline's cell mean is 2.0
        _record("pol", "room", 64, 1.0),
        _record("pol", "room", 64, 2.0),  # 1.5 / 2.0
        _record("pibt", "room", 128, 4.0),
        _record("pol", "room", 128, 5.0),  # 1.25
        _record("pibt", "maze", 64, 2.0),
        _record("pol", "maze", 64, 0.5),  # 0.25
        _record("pibt", "maze", 128, 1.0, timed_out=True),
        _record("pol", "maze", 128, 1.0),  # the baseline timed out in every episode: no ratio
        _record("pol", "maze", 256, 1.0),  # no baseline here: no ratio
        _record("pibt", "other", 64, 1.0, suite="elsewhere"),
        _record("pol", "other", 64, 1.1, suite="elsewhere"),
    ]
    rows = relative_rows(records, "pibt")
    got = {(r["suite"], r["world"], r["num_agents"]): r["ratio"] for r in rows}
    assert got == {
        ("elsewhere", "other", 64): pytest.approx(1.1),
        ("unseen", "maze", 64): 0.25,
        ("unseen", "maze", 128): None,
        ("unseen", "maze", 256): None,
        ("unseen", "room", 64): 0.75,
        ("unseen", "room", 128): 1.25,
    }
    assert {r["planner"] for r in rows} == {"pol"}
    summary = relative_summary(rows)
    # room: (0.75 + 1.25) / 2; every cell: (0.25 + 0.75 + 1.25) / 3; the lowest: maze at 64
    assert summary["unseen"] == [
        {
            "planner": "pol",
            "maze": "0.25",
            "room": "1.00",
            "mean": "0.75",
            "min": "0.25",
            "cells": 3,
        }
    ]
    assert summary["elsewhere"][0]["mean"] == "1.10"
    with pytest.raises(ConfigError, match=r"task\.baseline=pbs: .*\['pibt', 'pol'\]"):
        relative_rows(records, "pbs")


def test_report_task_with_a_baseline_writes_the_relative_table(tmp_path, capsys):
    from primal2.tasks.report import run

    shutil.copytree(FIXTURE, tmp_path / "sweep")
    cfg = compose_config(
        "task=report", f"path={tmp_path / 'sweep'}", "task.plots=false", "task.baseline=beta"
    )
    run(cfg)
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    with open(last["relative"]) as f:
        rel = list(csv.DictReader(f))
    # alpha over beta at 4 agents: (26 + 51) / 256 over 13 / 128; alpha timed out at 128, beta
    # lacks 64 and 1024
    assert [(r["world"], r["num_agents"], r["ratio"]) for r in rel] == [
        ("maze-32-32-4", "4", "2.9615"),
        ("maze-32-32-4", "64", ""),
        ("maze-32-32-4", "128", ""),
        ("warehouse-10-20-10-2-1", "1024", ""),
    ]
    md = Path(last["report"]).read_text()
    assert "Throughput over beta's in the same cells" in md
    assert "| alpha | 2.96 | - | 2.96 | 2.96 | 1 |" in md
    before = {p.name: p.read_bytes() for p in (tmp_path / "sweep").iterdir() if p.is_file()}
    with pytest.raises(ConfigError, match=r"task\.baseline=gamma"):
        run(compose_config("task=report", f"path={tmp_path / 'sweep'}", "task.baseline=gamma"))
    after = {p.name: p.read_bytes() for p in (tmp_path / "sweep").iterdir() if p.is_file()}
    assert after == before  # nothing written over


def test_report_task_keeps_the_planners_asked_for_and_writes_where_told(tmp_path, capsys):
    from primal2.tasks.report import run

    shutil.copytree(FIXTURE, tmp_path / "sweep")
    out = tmp_path / "figures" / "beta"
    run(
        compose_config(
            "task=report",
            f"path={tmp_path / 'sweep'}",
            "task.plots=false",
            "task.planners=[beta]",
            f"task.out_dir={out}",
        )
    )
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["planners"] == ["beta"] and last["records"] == 5
    assert Path(last["table1"]).parent == out and not (tmp_path / "sweep" / "table1.csv").exists()
    with open(last["table1"]) as f:
        assert {r["planner"] for r in csv.DictReader(f)} == {"beta"}
    with pytest.raises(ConfigError, match=r"task\.planners: no results for \['gamma'\].*'alpha'"):
        run(
            compose_config(
                "task=report", f"path={tmp_path / 'sweep'}", "task.planners=[beta,gamma]"
            )
        )


def test_a_task_run_without_its_option_names_the_key(tmp_path):
    """``task.name=report`` on the rollout's keys is refused in one line, not with a missing
    attribute."""
    from primal2.tasks import run_task

    cfg = compose_config("task.name=report", f"path={tmp_path}")
    with pytest.raises(ConfigError, match=r"task\.name=report needs its own keys: .*task=report"):
        run_task(cfg)


def test_report_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_results(tmp_path / "missing")
    with pytest.raises(ConfigError, match=r"no results\.jsonl"):
        load_results(tmp_path)
    with pytest.raises(ConfigError, match="lo-hi"):
        parse_bins(["4to64"])


def test_plots_of_cells_that_all_timed_out_warn_of_nothing(tmp_path):
    records = [r for r in load_results(FIXTURE) if r["metrics"]["timed_out"]]
    assert records and all(r["params"]["mode"] == "lifelong" for r in records)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib's "No artists with labels" among them
        paths = plot_figures(records, tmp_path)
    assert paths and all(p.stat().st_size > 0 for p in paths)
