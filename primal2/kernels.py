"""The compiled (numba) kernels' first run: a one-time notice, and the time spent compiling.

primal2's kernels compile on their first call with each argument type and are cached on disk
(numba's cache: ``__pycache__`` beside the sources, or ``NUMBA_CACHE_DIR``, or a user folder
where the sources are read-only); later runs load them in milliseconds. A first run spends its
first planning step compiling, so:

- :func:`announce` prints one line on stderr when a kernel starts compiling (the command line
  turns it on), so that a user can tell a first run from a hung one;
- :func:`compile_seconds` is the wall time spent compiling so far in this process, which
  :func:`primal2.planners.episode.run_episode` leaves out of a step's planning time (compiling is
  not planning, and must not end an episode as timed out).
"""

from __future__ import annotations

import sys
import time
from typing import IO, Optional

from numba.core import event

#: The line :func:`announce` prints.
NOTICE = (
    "primal2: compiling its numba kernels on this first run (this takes a while once); "
    "later runs load them from numba's cache"
)


class _CompileClock(event.Listener):
    """Counts the wall time of outermost numba compiles; announces the first of primal2's."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.stream: Optional[IO[str]] = None
        self.announced = False
        self._depth = 0
        self._start = 0.0

    def on_start(self, ev: event.Event) -> None:
        # Compiles run under numba's global (reentrant) compiler lock: one thread at a time, and a
        # nested compile (a kernel calling another) is on the same thread, so a counter suffices.
        if self._depth == 0:
            self._start = time.perf_counter()
            if self.stream is not None and not self.announced and _ours(ev):
                self.announced = True
                print(NOTICE, file=self.stream, flush=True)
        self._depth += 1

    def on_end(self, ev: event.Event) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.seconds += time.perf_counter() - self._start


def _ours(ev: event.Event) -> bool:
    dispatcher = (ev.data or {}).get("dispatcher")
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return module.startswith("primal2")


_CLOCK = _CompileClock()
event.register("numba:compile", _CLOCK)


def compile_seconds() -> float:
    """Seconds this process has spent compiling numba kernels (outermost compiles, wall time)."""
    return _CLOCK.seconds


def announce(stream: Optional[IO[str]] = None) -> None:
    """Print :data:`NOTICE` once on ``stream`` (default stderr) when a primal2 kernel first
    compiles in this process; nothing when every kernel loads from the cache."""
    _CLOCK.stream = stream if stream is not None else sys.stderr
