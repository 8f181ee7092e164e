"""``task=report path=DIR``: tables and plots of every ``results.jsonl`` under a run or multirun
dir, written into it (:mod:`primal2.eval.report`).

Prints the Markdown report; the LAST stdout line is one JSON object: ``path``, ``records``,
``planners``, ``suites``, ``report``, ``table1``, ``cells`` and ``plots`` (the written files).
"""

from __future__ import annotations

import json

from primal2.config import Config
from primal2.errors import ConfigError
from primal2.eval.report import load_results, write_report
from primal2.tasks.common import task_keys
from primal2.tasks.config import ReportTaskConfig


def run(cfg: Config) -> dict:
    task = task_keys(cfg.task, ReportTaskConfig)
    if not cfg.path:
        raise ConfigError("task=report needs path=DIR (a run or multirun dir of task=evaluate)")
    records = load_results(cfg.path, progress=task.progress)
    written = write_report(
        cfg.path, records=records, bins=task.bins, plots=task.plots, progress=task.progress
    )
    print(written.pop("markdown"))
    summary = {
        "path": str(cfg.path),
        "records": len(records),
        "planners": sorted({r["label"] for r in records}),
        "suites": sorted({r["params"].get("suite", "") for r in records}),
        **written,
    }
    print(json.dumps(summary))
    return summary
