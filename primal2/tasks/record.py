"""``task=record``: expert demonstrations to ``dataset.root/dataset.name/``, on Ray, resumable.

``python -m primal2 task=record expert=odrmstar dataset.name=NAME dataset.episodes=N``

Episodes follow the paper's training randomization (see :mod:`primal2.data.dataset`). Rerunning
the same command resumes: finished episodes are kept and only the missing or damaged ones are
recorded. The LAST stdout line is one JSON object: ``folder``, ``expert``, ``episodes``,
``recorded``, ``skipped``, ``redone``, ``steps``, ``seconds``, ``steps_per_second``,
``timed_out``, ``workers``.
"""

from __future__ import annotations

import json

from primal2.config import Config
from primal2.data.dataset import record_dataset
from primal2.errors import ConfigError


def run(cfg: Config) -> dict:
    """Record ``cfg.dataset`` with ``cfg.expert``; print a summary line, then its JSON."""
    if cfg.expert is None:
        raise ConfigError("expert: no expert planner selected (e.g. expert=odrmstar)")
    summary = record_dataset(cfg.dataset, cfg.expert, cfg.ray, progress=cfg.task.progress)
    out = summary.as_dict()
    print(
        f"{out['folder']}: {out['recorded']} episodes recorded ({out['redone']} redone), "
        f"{out['skipped']} kept, {out['steps']} expert steps at {out['steps_per_second']:.1f}/s"
        + (f", {out['timed_out']} expert timeouts" if out["timed_out"] else "")
    )
    print(json.dumps(out))
    return out
