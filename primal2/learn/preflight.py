"""What a training run checks before it writes anything: its config and its run dir.

Impossible budgets and sizes (``learner.max_episodes=0``, ``learner.rl_workers=-1``) are
rejected by the learner schemas (:mod:`primal2.learn.config`) when the composed config becomes
dataclasses. A fresh run (``learner.resume=false``) refuses a run dir that holds an earlier run's
training outputs (``checkpoints/*.pt``, ``metrics.jsonl``, ``tb/``, ``training_curves.png``), so
that rerunning a command without ``learner.resume=true`` never replaces hours of training;
``learner.overwrite=true`` deletes those outputs and starts afresh. :class:`TrainingSession
<primal2.learn.session.TrainingSession>` checks the run dir; :class:`PreflightCallback` checks
both on the command line, before Hydra writes the run's ``.hydra/`` files into the run dir.

This module imports neither torch nor Ray: the callback runs for every command.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from primal2.config import to_config
from primal2.errors import ConfigError
from primal2.learn.config import LearnerConfig


def training_outputs(run_dir: str | Path) -> list[Path]:
    """The outputs of an earlier training run in ``run_dir``: its checkpoints, metrics log,
    TensorBoard events and curves (empty when there are none)."""
    d = Path(run_dir)
    found = sorted((d / "checkpoints").glob("*.pt"))
    found += [d / name for name in ("metrics.jsonl", "training_curves.png") if (d / name).exists()]
    if (d / "tb").is_dir() and any((d / "tb").iterdir()):
        found.append(d / "tb")
    return found


def check_run_dir(run_dir: str | Path, learner: LearnerConfig) -> list[Path]:
    """Check that a run of ``learner`` may write into ``run_dir``; returns the earlier outputs
    that ``learner.overwrite=true`` will delete (:func:`clear_outputs`), else an empty list.

    Raises:
        ConfigError: a fresh run (``learner.resume=false``) in a run dir that holds an earlier
            run's outputs, without ``learner.overwrite=true``.
    """
    if learner.resume:
        return []
    found = training_outputs(run_dir)
    if not found or learner.overwrite:
        return found
    names = ", ".join(str(p.relative_to(run_dir)) for p in found[:4])
    more = f" and {len(found) - 4} more" if len(found) > 4 else ""
    raise ConfigError(
        f"the run dir {run_dir} already holds a training run ({names}{more}); nothing was "
        "written: add learner.resume=true to continue it, or give another hydra.run.dir "
        "(learner.overwrite=true deletes it and starts afresh)"
    )


def clear_outputs(found: list[Path]) -> None:
    """Delete the earlier training outputs ``found`` by :func:`check_run_dir`."""
    for path in found:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def _run_dir_of(config: DictConfig) -> Path | None:
    """The run dir a single (not multirun) job will use, or None if it cannot be told yet."""
    try:
        return Path(str(OmegaConf.select(config, "hydra.run.dir", throw_on_missing=True)))
    except Exception:  # an interpolation only Hydra's job can resolve: the session checks later
        return None


def _typed_learner(config: DictConfig) -> LearnerConfig:
    """The composed config (with Hydra's own ``hydra`` node) checked by the schemas; returns
    its learner.

    Raises:
        ConfigError: an impossible value, naming its key.
    """
    job = config.copy()
    with read_write(job), open_dict(job):
        job.pop("hydra", None)
    return to_config(job).learner


try:
    from hydra.experimental.callback import Callback as _Callback
except ImportError:  # pragma: no cover - Hydra is a dependency
    _Callback = object  # type: ignore[assignment,misc]


class PreflightCallback(_Callback):  # type: ignore[misc,valid-type]
    """Hydra callback (``hydra.callbacks.preflight`` in ``conf/config.yaml``): a ``task=train``
    run whose config the schemas reject, or that fails :func:`check_run_dir`, stops with a
    one-line error and exit status 2 before Hydra writes into the run dir (its ``.hydra/``
    config included)."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        if OmegaConf.select(config, "task.name") != "train":
            return
        try:
            learner = _typed_learner(config)
            run_dir = _run_dir_of(config)
            if run_dir is not None:
                check_run_dir(run_dir, learner)
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            sys.exit(2)
