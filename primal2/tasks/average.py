"""``task=average``: the weighted mean of checkpoints' weights as a new checkpoint.

``python -m primal2 task=average 'task.checkpoints=[lifelong,oneshot]' task.out=soup.pt`` writes
``soup.pt`` (:func:`primal2.policy.averaging.write_average`); ``planner=primal2
planner.checkpoint=soup.pt`` then runs it. Its LAST stdout line is one JSON object:
``checkpoint`` (the file written) and ``sources`` (``checkpoint``, ``weight`` and ``episode`` of
each).
"""

from __future__ import annotations

import json

from primal2.config import Config
from primal2.errors import ConfigError
from primal2.policy.averaging import write_average
from primal2.tasks.common import run_dir
from primal2.tasks.config import AverageTaskConfig


def run(cfg: Config) -> dict:
    """Write the average of ``task.checkpoints``; returns the summary it prints last."""
    t = cfg.task
    if not isinstance(t, AverageTaskConfig):
        raise ConfigError(f"task={t.name}: primal2.tasks.average runs task=average")
    out = t.out if t.out else run_dir() / "averaged.pt"
    path, sources = write_average(t.checkpoints, out, t.weights)
    for s in sources:
        print(f"  {s['weight']:.3f} x {s['checkpoint']} (episode {s['episode']})")
    print(f"wrote {path}; run it with planner=primal2 planner.checkpoint={path}")
    summary = {"checkpoint": str(path), "sources": sources}
    print(json.dumps(summary))
    return summary
