"""``task=export``: the env's world and scenario as moving.ai files, for planners outside primal2.

``python -m primal2 task=export env=maze env.num_agents=16 task.dir=scenarios/maze16`` writes
``STEM.map``, ``STEM.scen`` and ``STEM.goals.json`` (see :mod:`primal2.env.exchange`) and prints
the overrides that import them back. Its LAST stdout line is one JSON object: ``map``, ``scen``,
``goals_file``, ``num_agents``, ``mode``, ``max_steps``, ``seed``, ``goals_per_agent``
(``{"min", "max"}``) and ``overrides`` (the import's command-line overrides, one string).
"""

from __future__ import annotations

import json
from pathlib import Path

from primal2.config import Config
from primal2.env.exchange import export_scenario
from primal2.env.factory import make_env
from primal2.tasks.common import run_dir, task_keys
from primal2.tasks.config import ExportTaskConfig


def run(cfg: Config) -> dict:
    task = task_keys(cfg.task, ExportTaskConfig)
    env = make_env(cfg.env, cfg.observation, cfg.conventions, cfg.rewards)
    out_dir = Path(task.dir) if task.dir else run_dir()
    files = export_scenario(env, out_dir, stem=task.stem, goals=task.goals)
    overrides = " ".join(files.overrides(env))
    summary = {
        "map": str(files.map),
        "scen": str(files.scen),
        "goals_file": str(files.goals),
        "num_agents": files.num_agents,
        "mode": env.mode.value,
        "max_steps": env.max_steps,
        "seed": env.seed,
        "goals_per_agent": {
            "min": int(files.goals_per_agent.min()),
            "max": int(files.goals_per_agent.max()),
        },
        "overrides": overrides,
    }
    print(f"exported {env.grid.name} with {files.num_agents} agents to {out_dir}")
    print(f"import with: python -m primal2 {overrides}")
    print(json.dumps(summary))
    return summary
