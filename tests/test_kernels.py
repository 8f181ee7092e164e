"""A first run: compiling numba kernels is announced once and is not planning time."""

from __future__ import annotations

import io
import time

import numpy as np
from numba.core import event

from primal2 import kernels
from primal2.env.environment import Environment
from primal2.planners.base import Planner
from primal2.planners.episode import run_episode
from primal2.world.maze import generate_maze


def _compiling(seconds: float, module: str = "primal2.env._render") -> None:
    """What numba does on a cache miss: a "numba:compile" event around the work."""

    def kernel() -> None: ...

    kernel.__module__ = module

    class Dispatcher:
        py_func = kernel

    with event.trigger_event("numba:compile", data={"dispatcher": Dispatcher(), "args": ()}):
        time.sleep(seconds)


class _CompilesOnItsFirstStep(Planner):
    name = "compiles-once"

    def reset(self, env: Environment) -> None:
        self.calls = 0

    def act(self, env: Environment, time_limit: float | None = None) -> np.ndarray:
        self.calls += 1
        if self.calls == 1:
            _compiling(1.0)
        return np.zeros(env.num_agents, dtype=np.int64)


def test_compiling_on_the_first_step_is_not_a_timeout():
    env = Environment(generate_maze(10, 0.2, 3, seed=0), 2, max_steps=3, seed=0)
    result = run_episode(env, _CompilesOnItsFirstStep(), time_limit=0.5)
    assert not result.timed_out
    assert len(result.step_seconds) == 3 and result.step_seconds[0] < 0.5
    assert result.compile_seconds >= 1.0


def test_the_first_compile_of_a_primal2_kernel_is_announced_once(monkeypatch):
    out = io.StringIO()
    monkeypatch.setattr(kernels._CLOCK, "announced", False)
    monkeypatch.setattr(kernels._CLOCK, "stream", None)
    _compiling(0.0)  # before announce(): silent
    kernels.announce(out)
    _compiling(0.0, module="some_other_package")  # not ours: silent
    assert out.getvalue() == ""
    _compiling(0.0)
    _compiling(0.0)
    assert out.getvalue().splitlines() == [kernels.NOTICE]


def test_an_episode_reports_its_steps_and_goals_on_the_progress_stream():
    from primal2.planners.simple import GreedyPlanner
    from primal2.progress import Progress

    out = io.StringIO()
    env = Environment(generate_maze(10, 0.2, 3, seed=0), 3, max_steps=5, seed=0)
    with Progress(total=env.max_steps, desc="rollout", unit="step", stream=out, interval=0) as bar:
        result = run_episode(env, GreedyPlanner(), progress=bar)
    lines = out.getvalue().splitlines()
    assert [line.split(" [")[0] for line in lines] == [f"rollout: {t}/5 step" for t in range(1, 6)]
    goals = result.metrics["goals_reached"]
    assert lines[-1].split("] ")[1].startswith(f"goals={goals} goals_per_step={goals / 5:.3g} ")
    assert "\r" not in out.getvalue()
