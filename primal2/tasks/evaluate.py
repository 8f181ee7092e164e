"""``task=evaluate``: one planner on a test suite, into a resumable ``results.jsonl``.

``python -m primal2 task=evaluate suite=NAME planner=NAME`` expands the suite
(:mod:`primal2.eval.suites`; ``suite.scenarios=FILE`` runs a scenario file instead), writes the
scenarios to ``scenarios.jsonl`` in the run dir, runs the planner on every scenario not yet done
there (:mod:`primal2.eval.runner`; on Ray unless ``ray.enabled=false``), then writes the report
tables and plots (:mod:`primal2.eval.report`) into the run dir. A rerun with the same run dir
(``hydra.run.dir=DIR``) skips the finished scenarios.

Multirun sweeps give one run dir per job: ``python -m primal2 -m task=evaluate
suite=paper_lifelong planner=pibt,greedy suite.densities=[0.3],[0.65]`` (a suite's listed axes
are swept with its own keys; ``env.*`` sweeps fill the axes it leaves empty, as
``suite=smoke env.density=0.3,0.65``); then ``task=report path=MULTIRUN_DIR`` tables them all.

The LAST stdout line is one JSON object: ``suite``, ``planner`` (the label), ``scenarios``,
``skipped``, ``ran``, ``timeouts``, ``seconds``, ``workers``, ``results`` (the results file),
``scenario_file`` and ``report`` (the report's path, or null).
"""

from __future__ import annotations

import json
import sys

from primal2.config import Config
from primal2.errors import ConfigError
from primal2.eval.config import SuiteConfig
from primal2.eval.report import cell_rows, markdown_table, write_report
from primal2.eval.runner import EvalJob, run_scenarios
from primal2.eval.scenarios import write_scenarios
from primal2.eval.suites import load_scenarios
from primal2.tasks.common import run_dir, task_keys
from primal2.tasks.config import EvaluateTaskConfig


def evaluation_job(cfg: Config) -> EvalJob:
    """What the workers of ``task=evaluate`` need from the config."""
    suite = the_suite(cfg)
    label = task_keys(cfg.task, EvaluateTaskConfig).label
    return EvalJob(
        label=label or cfg.planner.name,
        planner=cfg.planner,
        observation=cfg.observation,
        conventions=cfg.conventions,
        rewards=cfg.rewards,
        distance_cache_mb=cfg.env.distance_cache_mb,
        success_fraction=suite.success_fraction,
        subsets=suite.subsets,
        rerun=cfg.record.rerun,
        viz=cfg.viz,
    )


def the_suite(cfg: Config) -> SuiteConfig:
    """``cfg.suite``, which ``task=evaluate`` needs.

    Raises:
        ConfigError: no suite is selected.
    """
    if cfg.suite is None:
        raise ConfigError("task=evaluate needs a suite: give suite=NAME (smoke, paper_lifelong...)")
    return cfg.suite


def run(cfg: Config) -> dict:
    task = task_keys(cfg.task, EvaluateTaskConfig)
    suite = the_suite(cfg)
    out_dir = run_dir()
    scenarios = load_scenarios(suite, cfg.env)
    job = evaluation_job(cfg)
    scenario_file = write_scenarios(
        out_dir / "scenarios.jsonl", scenarios, materialize=suite.materialize
    )
    summary: dict = {"suite": suite.name, "planner": job.label}
    if not scenarios:
        print(f"suite {suite.name}: no scenarios for these settings", file=sys.stderr)
    if task.scenarios_only:
        summary.update(scenarios=len(scenarios), scenario_file=str(scenario_file), report=None)
        print(json.dumps(summary))
        return summary
    done = run_scenarios(
        scenarios,
        job,
        out_dir,
        cfg.ray,
        progress=task.progress,
        save_episodes=suite.save_episodes,
    )
    summary.update(done.as_dict())
    summary.pop("label", None)
    summary["scenario_file"] = str(scenario_file)
    summary["report"] = None
    if task.report and done.records:
        written = write_report(out_dir, records=done.records, plots=True, progress=task.progress)
        summary["report"] = written["report"]
        print(written["markdown"])
    elif done.records:
        print(markdown_table(cell_rows(done.records)))
    print(json.dumps(summary))
    return summary
