"""``task=report path=DIR``: tables and plots of every ``results.jsonl`` under a run or multirun
dir, written into it or into ``task.out_dir`` (:mod:`primal2.eval.report`); ``task.planners``
keeps only some planners' results, e.g. one figure's; ``task.baseline=pibt`` adds each lifelong
cell's throughput relative to that planner's (``relative.csv`` and a table per suite).

Prints the Markdown report; the LAST stdout line is one JSON object: ``path``, ``records``,
``planners``, ``suites``, ``report``, ``table1``, ``cells``, ``plots`` (the written files) and,
with a baseline, ``relative``.
"""

from __future__ import annotations

import json
from pathlib import Path

from primal2.config import Config
from primal2.errors import ConfigError
from primal2.eval.report import load_results, write_report
from primal2.tasks.common import task_keys
from primal2.tasks.config import ReportTaskConfig


def select_planners(records: list[dict], planners: list[str]) -> list[dict]:
    """The records of the ``planners`` labels (all of them if empty).

    Raises:
        ConfigError: a label with no record, naming the labels there are.
    """
    if not planners:
        return records
    labels = {r["label"] for r in records}
    missing = [p for p in planners if p not in labels]
    if missing:
        raise ConfigError(
            f"task.planners: no results for {missing} (the planners there are: {sorted(labels)})"
        )
    return [r for r in records if r["label"] in planners]


def run(cfg: Config) -> dict:
    task = task_keys(cfg.task, ReportTaskConfig)
    if not cfg.path:
        raise ConfigError("task=report needs path=DIR (a run or multirun dir of task=evaluate)")
    records = select_planners(load_results(cfg.path, progress=task.progress), task.planners)
    out_dir = Path(task.out_dir) if task.out_dir else Path(cfg.path)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = write_report(
        out_dir,
        records=records,
        bins=task.bins,
        plots=task.plots,
        progress=task.progress,
        baseline=task.baseline,
    )
    print(written.pop("markdown"))
    summary = {
        "path": str(cfg.path),
        "out_dir": str(out_dir),
        "records": len(records),
        "planners": sorted({r["label"] for r in records}),
        "suites": sorted({r["params"].get("suite", "") for r in records}),
        **written,
    }
    print(json.dumps(summary))
    return summary
