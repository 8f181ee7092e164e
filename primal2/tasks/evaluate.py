"""``task=evaluate``: one planner on a test suite, into a resumable ``results.jsonl``.

``python -m primal2 task=evaluate suite=NAME planner=NAME`` expands the suite
(:mod:`primal2.eval.suites`; ``suite.scenarios=FILE`` runs a scenario file instead), writes the
scenarios to ``scenarios.jsonl`` in the run dir, runs the planner on every scenario not yet done
there (:mod:`primal2.eval.runner`; on Ray unless ``ray.enabled=false``), then writes the report
tables and plots (:mod:`primal2.eval.report`) into the run dir. A rerun with the same run dir
(``hydra.run.dir=DIR``) skips the finished scenarios.

Multirun sweeps give one run dir per job: ``python -m primal2 -m task=evaluate
planner=pibt,greedy env.density=0.3,0.65 env.corridor_length=1,10,20``; then ``task=report
path=MULTIRUN_DIR`` tables them all.

The LAST stdout line is one JSON object: ``suite``, ``planner`` (the label), ``scenarios``,
``skipped``, ``ran``, ``timeouts``, ``seconds``, ``workers``, ``results`` (the results file),
``scenario_file`` and ``report`` (the report's path, or null).
"""

from __future__ import annotations

import json
import sys
from typing import Any

from primal2.eval.report import markdown_table, write_report
from primal2.eval.runner import run_scenarios
from primal2.eval.scenarios import write_scenarios
from primal2.eval.suites import load_scenarios
from primal2.tasks.common import run_dir


def run(cfg: Any) -> dict:
    out_dir = run_dir()
    scenarios = load_scenarios(cfg)
    label = cfg.task.label or cfg.planner.name
    scenario_file = write_scenarios(
        out_dir / "scenarios.jsonl", scenarios, materialize=cfg.suite.materialize
    )
    summary: dict = {"suite": cfg.suite.name, "planner": label}
    if not scenarios:
        print(f"suite {cfg.suite.name}: no scenarios for these settings", file=sys.stderr)
    if cfg.task.scenarios_only:
        summary.update(scenarios=len(scenarios), scenario_file=str(scenario_file), report=None)
        print(json.dumps(summary))
        return summary
    done = run_scenarios(scenarios, cfg, out_dir, label=label, progress=cfg.task.progress)
    summary.update(done.as_dict())
    summary.pop("label", None)
    summary["scenario_file"] = str(scenario_file)
    summary["report"] = None
    if cfg.task.report and done.records:
        written = write_report(out_dir, records=done.records, plots=True)
        summary["report"] = written["report"]
        print(written["markdown"])
    elif done.records:
        from primal2.eval.report import cell_rows

        print(markdown_table(cell_rows(done.records)))
    print(json.dumps(summary))
    return summary
