"""One module per ``task=``: each has ``run(cfg)``."""

from __future__ import annotations

import importlib
from typing import Any

from primal2.errors import ConfigError

TASKS = ("rollout", "record", "replay", "evaluate", "report", "export", "train", "average")


def run_task(cfg: Any) -> Any:
    name = cfg.task.name
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; known: {', '.join(TASKS)}")
    return importlib.import_module(f"primal2.tasks.{name}").run(cfg)
