"""``task=train``: train a policy (``learner=a3c`` on Ray, or ``learner=bc`` from a dataset).

The ``+experiment=NAME`` files select this task. The run dir receives ``checkpoints/*.pt``,
``metrics.jsonl``, TensorBoard events (``tb/``) and ``training_curves.png``; the last stdout line is
a JSON summary. A run dir that already holds a run is continued with ``learner.resume=true`` or
replaced with ``learner.overwrite=true``; otherwise the run stops before writing anything
(:mod:`primal2.learn.preflight`), as it does for an impossible budget.
"""

from __future__ import annotations

import json
from typing import Any

from primal2.errors import ConfigError
from primal2.learn.session import TrainingSession
from primal2.tasks.common import run_dir


def run(cfg: Any) -> dict:
    from primal2.env.observation import validate

    learner = cfg.learner
    validate(cfg.observation)
    out = run_dir()
    if learner.name == "a3c":
        from primal2.learn.a3c import train_a3c as train

        session = TrainingSession(cfg, out)
    elif learner.name in ("bc", "dagger"):
        import torch

        if learner.name == "bc":
            from primal2.learn.bc import train_bc as train
        else:
            from primal2.learn.dagger import train_dagger as train

        session = TrainingSession(
            cfg,
            out,
            optimizer_factory=lambda net: torch.optim.NAdam(net.parameters(), lr=learner.bc_lr),
        )
    else:
        raise ConfigError(f"learner.name={learner.name!r}: expected a3c, bc or dagger")
    start = session.episode
    progress = None
    if cfg.task.progress:
        from tqdm import tqdm

        progress = tqdm(
            total=max(int(learner.max_episodes) - start, 0),
            desc=f"train ({learner.name})",
            unit="ep",
            dynamic_ncols=True,
        )
    finished = False
    try:
        train(cfg, session, progress=progress)
        finished = True
    finally:
        if progress is not None:
            progress.close()
        if finished:
            final = session.finish(plot=cfg.task.plot)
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
