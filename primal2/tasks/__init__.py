"""One module per ``task=``: each has ``run(cfg: Config) -> dict``, the summary it prints last."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from primal2.errors import ConfigError

if TYPE_CHECKING:  # primal2.config imports primal2.tasks.config, and so this package
    from primal2.config import Config

TASKS = ("rollout", "record", "replay", "evaluate", "report", "export", "train", "average")


def run_task(cfg: Config) -> dict:
    """Run the task ``cfg.task.name`` on the typed config."""
    name = cfg.task.name
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; known: {', '.join(TASKS)}")
    return importlib.import_module(f"primal2.tasks.{name}").run(cfg)
