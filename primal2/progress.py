"""Progress of long jobs on stderr: a redrawn bar on a terminal, plain dated lines elsewhere.

Every long job (rollouts, record, evaluate, report, the learners) reports through
:class:`Progress`, so stdout keeps only the summary JSON, and logs that are not a terminal (CI,
``nohup``, a file) get an occasional plain line instead of carriage-return redraws::

    with Progress(total=256, desc="rollout", unit="step") as bar:
        for t in range(256):
            ...
            bar.update(1, goals_per_step=0.84)

Figures passed to :meth:`Progress.update` are shown beside the count (the latest value of each);
:meth:`Progress.note` prints one line above the bar (or as a line of its own).
"""

from __future__ import annotations

import sys
import time
from typing import IO, Optional

#: Seconds between two plain lines when stderr is not a terminal.
PLAIN_INTERVAL = 10.0


def _figure(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1e4 else f"{value:.0f}"
    return str(value)


def _duration(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """A count towards ``total`` (or open-ended) with the latest figures of the job.

    Args:
        total: the count at the end (``None``: unknown).
        desc: what is counted, shown first (``"evaluate"``).
        unit: the unit of the count (``"cell"``, ``"episode"``).
        enabled: ``False`` prints nothing (``task.progress=false``).
        stream: where to write (default ``sys.stderr``).
        plain: plain lines instead of a redrawn bar (default: when ``stream`` is not a terminal).
        interval: seconds between two plain lines.
        delay: seconds before anything is shown (a job that ends sooner prints nothing).
    """

    def __init__(
        self,
        total: Optional[int] = None,
        desc: str = "",
        unit: str = "it",
        enabled: bool = True,
        stream: Optional[IO[str]] = None,
        plain: Optional[bool] = None,
        interval: float = PLAIN_INTERVAL,
        delay: float = 0.0,
    ):
        self.total = total
        self.desc = desc
        self.unit = unit
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.plain = plain if plain is not None else not (isatty is not None and isatty())
        self.interval = interval
        self.delay = delay
        self.n = 0
        self.figures: dict[str, object] = {}
        self.start = time.monotonic()
        self._last_line = -float("inf")
        self._printed_n = 0
        self._bar = None
        if enabled and not self.plain:
            from tqdm import tqdm

            self._bar = tqdm(
                total=total,
                desc=desc,
                unit=unit,
                file=self.stream,
                dynamic_ncols=True,
                delay=delay,
            )

    # ------------------------------------------------------------------------------ counting
    def update(self, n: int = 1, **figures: object) -> None:
        """Advance the count by ``n`` and set the latest ``figures`` (name=value)."""
        self.n += n
        self.figures.update(figures)
        if not self.enabled:
            return
        if self._bar is not None:
            if figures:
                self._bar.set_postfix({k: _figure(v) for k, v in self.figures.items()}, False)
            self._bar.update(n)
            return
        now = time.monotonic()
        if now - self.start < self.delay:
            return
        # Nothing counted yet: no line until the job has run for an interval (a job that fails
        # at its start, e.g. on a config error, leaves its one-line error alone).
        started = self.n > 0 or now - self.start >= self.interval
        if (started and now - self._last_line >= self.interval) or self._done():
            self._last_line = now
            self._printed_n = self.n
            self._write(self.line())

    def set(self, **figures: object) -> None:
        """Set figures without advancing the count."""
        self.update(0, **figures)

    def note(self, message: str) -> None:
        """One line of text above the bar (or a line of its own)."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(message, file=self.stream)
        else:
            self._write(message)

    def close(self, final: bool = True) -> None:
        """End the bar; a plain log gets a last line with the final count (unless ``final`` is
        false, or the job ended within ``delay``)."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif final and self.n != self._printed_n and time.monotonic() - self.start >= self.delay:
            self._write(self.line())
        self.enabled = False

    # ------------------------------------------------------------------------------ text
    def line(self) -> str:
        """The plain line: ``desc: n/total unit [elapsed<left, rate] figures``."""
        elapsed = time.monotonic() - self.start
        count = f"{self.n}/{self.total}" if self.total is not None else f"{self.n}"
        rate = self.n / elapsed if elapsed > 0 else 0.0
        timing = _duration(elapsed)
        if self.total is not None and 0 < self.n < self.total and rate > 0:
            timing += f"<{_duration((self.total - self.n) / rate)}"
        figures = " ".join(f"{k}={_figure(v)}" for k, v in self.figures.items())
        head = f"{self.desc}: " if self.desc else ""
        return f"{head}{count} {self.unit} [{timing}, {rate:.3g} {self.unit}/s] {figures}".rstrip()

    def _done(self) -> bool:
        return self.total is not None and self.n >= self.total

    def _write(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        # On an error the error's own line is the last word: no final count after it.
        self.close(final=exc_type is None)
