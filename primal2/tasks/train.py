"""``task=train``: train a policy (``learner=a3c`` or ``learner=dagger`` on Ray, or ``learner=bc``
from a dataset).

The ``+experiment=NAME`` files select this task. The run dir receives ``checkpoints/*.pt``,
``metrics.jsonl``, TensorBoard events (``tb/``) and ``training_curves.png``; the last stdout line is
a JSON summary. A run dir that already holds a run is continued with ``learner.resume=true`` or
replaced with ``learner.overwrite=true``; otherwise the run stops before writing anything
(:mod:`primal2.learn.preflight`), as it does for an impossible budget.
"""

from __future__ import annotations

import json

from primal2.config import Config
from primal2.errors import ConfigError
from primal2.learn.config import A3CConfig, BCConfig, DaggerConfig
from primal2.learn.session import TrainingSession
from primal2.progress import Progress
from primal2.tasks.common import run_dir
from primal2.tasks.config import TrainTaskConfig


def run(cfg: Config) -> dict:
    """Train under ``cfg.learner`` in the run dir; returns the summary it prints last."""
    learner = cfg.learner
    task = cfg.task
    if not isinstance(task, TrainTaskConfig):
        raise ConfigError(f"task={task.name}: primal2.tasks.train runs task=train")
    out = run_dir()
    if isinstance(learner, A3CConfig):
        from primal2.learn.a3c import train_a3c as train

        session = TrainingSession(cfg, out)
    elif isinstance(learner, BCConfig):  # DaggerConfig is a BCConfig: both use bc_lr
        import torch

        if isinstance(learner, DaggerConfig):
            from primal2.learn.dagger import train_dagger as train
        else:
            from primal2.learn.bc import train_bc as train

        session = TrainingSession(
            cfg,
            out,
            optimizer_factory=lambda net: torch.optim.NAdam(net.parameters(), lr=learner.bc_lr),
        )
    else:
        raise ConfigError(f"learner={learner.name}: expected a3c, bc or dagger")
    start = session.episode
    # On stderr: a bar on a terminal, a plain line every few seconds in a log; stdout keeps
    # the summary alone.
    # One bc "episode" of the budget is one optimizer step.
    plain_bc = isinstance(learner, BCConfig) and not isinstance(learner, DaggerConfig)
    progress = Progress(
        total=max(learner.max_episodes - start, 0),
        desc=f"train ({learner.name})",
        unit="step" if plain_bc else "ep",
        enabled=task.progress,
    )
    finished = False
    try:
        train(cfg, session, progress=progress)
        finished = True
    finally:
        progress.close()
        if finished:
            final = session.finish(plot=task.plot)
        else:
            # A run that failed keeps what it trained in latest.pt, but writes no final.pt.
            session.close(keep=session.episode > start)
    summary = {
        "learner": learner.name,
        "episodes": session.episode,
        "episodes_this_run": session.episode - start,
        "minutes": round(session.metrics.elapsed / 60.0, 3),
        "stopped_by_signal": session.stop_requested,
        "checkpoint": str(final),
        "metrics": str(session.metrics.path),
    }
    for key in ("val", "train"):
        if session.extra.get(key):
            summary[key] = session.extra[key]
    print(json.dumps(summary))
    return summary
