"""Helpers shared by tasks."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

from hydra.core.hydra_config import HydraConfig

from primal2.errors import ConfigError
from primal2.tasks.config import TaskConfig

T = TypeVar("T", bound=TaskConfig)


def run_dir() -> Path:
    """The Hydra run dir of this job (the current directory outside Hydra)."""
    try:
        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:
        return Path.cwd()


def task_keys(task: TaskConfig, schema: type[T]) -> T:
    """``task`` as the task's own schema (its ``task.*`` keys come with its ``task=`` option).

    Raises:
        ConfigError: ``task.name`` names a task whose option was not selected.
    """
    if not isinstance(task, schema):
        raise ConfigError(
            f"task.name={task.name} needs its own keys: select it with task={task.name} "
            f"(got the keys of {type(task).__name__})"
        )
    return task
