"""What a training run checks before it writes anything: the learner's budgets and the run dir.

A fresh run (``learner.resume=false``) refuses a run dir that holds an earlier run's training
outputs (``checkpoints/*.pt``, ``metrics.jsonl``, ``tb/``, ``training_curves.png``), so that
rerunning a command without ``learner.resume=true`` never replaces hours of training;
``learner.overwrite=true`` deletes those outputs and starts afresh. :class:`TrainingSession
<primal2.learn.session.TrainingSession>` runs both checks; :class:`PreflightCallback` runs them
again on the command line, before Hydra writes the run's ``.hydra/`` files into the run dir.

This module imports neither torch nor Ray: the callback runs for every command.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from primal2.errors import ConfigError

#: learner key -> the smallest value that can train (a3c's worker counts are checked together).
_AT_LEAST = {
    "max_episodes": 1,
    "checkpoint_every": 1,
    "log_every": 1,
    "num_agents": 1,
    "rl_steps": 1,
    "il_steps": 1,
    "rl_workers": 0,
    "il_workers": 0,
    "critic_warmup": 0,
    "agents_per_episode": 0,
    "max_segment": 1,
    "threads": 1,
    "batch_size": 1,
    "seq_len": 1,
    "cache_mb": 1,
    "dagger_buffer": 1,
    "dagger_steps": 1,
    "dagger_workers": 1,
}

#: learner key -> (low, high, whether low itself is allowed): the closed or half-open range of a
#: fraction or rate.
_IN_RANGE = {
    "val_fraction": (0.0, 1.0, True),
    "warehouse_fraction": (0.0, 1.0, True),
    "max_fill": (0.0, 1.0, False),
    "dagger_beta": (0.0, 1.0, True),
    "dagger_decay": (0.0, 1.0, False),
    "dataset_fraction": (0.0, 1.0, True),
}


def check_learner(learner: Any) -> None:
    """Reject budgets and sizes with which a ``learner`` config (``cfg.learner``) cannot train
    (a run that trains nothing would still write an untrained ``final.pt``).

    Raises:
        ConfigError: naming the first key at fault and its value.
    """
    minutes = learner.get("max_minutes")
    if minutes is not None and not float(minutes) > 0:
        raise ConfigError(
            f"learner.max_minutes={minutes}: expected a number of minutes > 0 "
            "(or null for no time limit)"
        )
    for key, low in _AT_LEAST.items():
        value = learner.get(key)
        if value is not None and int(value) < low:
            raise ConfigError(f"learner.{key}={value}: expected an integer >= {low}")
    for key, (low, high, closed) in _IN_RANGE.items():
        value = learner.get(key)
        if value is None:
            continue
        v = float(value)
        if not (low <= v <= high) or (v == low and not closed):
            raise ConfigError(
                f"learner.{key}={value}: expected a value in {'[' if closed else '('}{low}, {high}]"
            )
    if float(learner.get("bc_lr", 1.0)) <= 0:
        raise ConfigError(f"learner.bc_lr={learner.bc_lr}: expected a learning rate > 0")
    if learner.get("name") == "a3c" and int(learner.rl_workers) + int(learner.il_workers) < 1:
        raise ConfigError(
            f"learner.rl_workers={learner.rl_workers} + learner.il_workers="
            f"{learner.il_workers}: a3c needs at least one worker"
        )
    if learner.get("resume") and learner.get("overwrite"):
        raise ConfigError(
            "learner.resume=true and learner.overwrite=true: choose one (continue the run in "
            "the run dir, or delete its outputs and start afresh)"
        )


def training_outputs(run_dir: str | Path) -> list[Path]:
    """The outputs of an earlier training run in ``run_dir``: its checkpoints, metrics log,
    TensorBoard events and curves (empty when there are none)."""
    d = Path(run_dir)
    found = sorted((d / "checkpoints").glob("*.pt"))
    found += [d / name for name in ("metrics.jsonl", "training_curves.png") if (d / name).exists()]
    if (d / "tb").is_dir() and any((d / "tb").iterdir()):
        found.append(d / "tb")
    return found


def check_run_dir(run_dir: str | Path, learner: Any) -> list[Path]:
    """Check that a run of ``learner`` may write into ``run_dir``; returns the earlier outputs
    that ``learner.overwrite=true`` will delete (:func:`clear_outputs`), else an empty list.

    Raises:
        ConfigError: a fresh run (``learner.resume=false``) in a run dir that holds an earlier
            run's outputs, without ``learner.overwrite=true``.
    """
    if learner.get("resume"):
        return []
    found = training_outputs(run_dir)
    if not found or learner.get("overwrite"):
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


def _run_dir_of(config: Any) -> Path | None:
    """The run dir a single (not multirun) job will use, or None if it cannot be told yet."""
    try:
        return Path(str(OmegaConf.select(config, "hydra.run.dir", throw_on_missing=True)))
    except Exception:  # an interpolation only Hydra's job can resolve: the session checks later
        return None


try:
    from hydra.experimental.callback import Callback as _Callback
except ImportError:  # pragma: no cover - Hydra is a dependency
    _Callback = object  # type: ignore[assignment,misc]


class PreflightCallback(_Callback):  # type: ignore[misc,valid-type]
    """Hydra callback (``hydra.callbacks.preflight`` in ``conf/config.yaml``): a ``task=train``
    run that fails :func:`check_learner` or :func:`check_run_dir` stops with a one-line error
    and exit status 2 before Hydra writes into the run dir (its ``.hydra/`` config included)."""

    def on_run_start(self, config: Any, **kwargs: Any) -> None:
        if OmegaConf.select(config, "task.name") != "train":
            return
        learner = config.learner
        try:
            check_learner(learner)
            run_dir = _run_dir_of(config)
            if run_dir is not None:
                check_run_dir(run_dir, learner)
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            sys.exit(2)
