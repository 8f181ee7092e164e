"""What every learner shows while it trains: a progress bar on stderr (episodes/min and the
latest losses; :class:`primal2.progress.Progress`) and a ``train`` record in the metrics
(episodes/min, learning agent-steps/s, worker restarts), from the first episode on."""

from __future__ import annotations

import time
from collections import deque

from primal2.learn.training_log import MetricsLog
from primal2.progress import Progress

#: The figures of the bar, in this order, where a learner has them (shorter names on the bar).
BAR_FIGURES = {
    "policy_loss": "policy",
    "value_loss": "value",
    "valid_loss": "valid",
    "imitation_loss": "imitation",
    "accuracy": "accuracy",
}


class Meter:
    """Counts a learner's episodes, their agent-steps and its workers' restarts.

    Args:
        metrics: the run's metrics log.
        progress: the bar (None: no bar).
        start: the episode count the run starts from (a resumed run's).
        log_every: episodes between two ``train`` records (and the first episode).
        window: episodes of the moving rates.
    """

    def __init__(
        self,
        metrics: MetricsLog,
        progress: Progress | None,
        start: int,
        log_every: int,
        window: int = 50,
    ):
        self.metrics = metrics
        self.progress = progress
        self.start = start
        self.log_every = log_every
        self.restarts = 0
        self.agent_steps = 0
        self._times: deque = deque(maxlen=window + 1)
        self._steps: deque = deque(maxlen=window + 1)
        self._times.append(time.monotonic())
        self._steps.append(0)
        self.figures: dict[str, float] = {}

    def due(self, episode: int) -> bool:
        """Whether episode ``episode`` (the count after it) gets its records: the run's first
        episode and every ``log_every``-th."""
        return episode == self.start + 1 or episode % self.log_every == 0

    def due_since(self, last: int, episode: int) -> bool:
        """Whether a record fell due after the count ``last`` and up to ``episode``."""
        if episode <= last:
            return False
        return last <= self.start < episode or episode // self.log_every > last // self.log_every

    def show(self, **figures: float) -> None:
        """The latest losses (``policy_loss``, ...) on the bar, without counting an episode."""
        self._keep(figures)
        if self.progress is not None and self.figures:
            self.progress.set(**self.figures)

    def _keep(self, figures: dict) -> None:
        for key, short in BAR_FIGURES.items():
            if figures.get(key) is not None:
                self.figures[short] = float(figures[key])

    def episode(self, episode: int, agent_steps: int = 0, figures: dict | None = None) -> None:
        """One more episode (the count is now ``episode``) of ``agent_steps`` learnt; the
        latest ``figures`` (losses) go to the bar; a ``train`` record when :meth:`due`."""
        self.agent_steps += int(agent_steps)
        self._times.append(time.monotonic())
        self._steps.append(self.agent_steps)
        self._keep(figures or {})
        if self.progress is not None:
            self.progress.update(1, **{"ep/min": self.episodes_per_minute(), **self.figures})
        if self.due(episode):
            self.record(episode)

    def restart(self, episode: int) -> None:
        """A worker died and is restarting."""
        self.restarts += 1
        if self.progress is not None:
            self.progress.note(f"a worker died and is restarting ({self.restarts} so far)")

    def episodes_per_minute(self) -> float:
        span = self._times[-1] - self._times[0]
        return 60.0 * (len(self._times) - 1) / span if span > 0 else 0.0

    def agent_steps_per_second(self) -> float:
        span = self._times[-1] - self._times[0]
        return (self._steps[-1] - self._steps[0]) / span if span > 0 else 0.0

    def record(self, episode: int) -> None:
        """The ``train`` record: episodes/min and learning agent-steps/s (moving, over the last
        episodes) and the worker restarts so far."""
        self.metrics.log(
            episode,
            "train",
            {
                "episodes_per_minute": self.episodes_per_minute(),
                "agent_steps_per_second": self.agent_steps_per_second(),
                "worker_restarts": float(self.restarts),
            },
        )
