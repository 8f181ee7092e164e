"""The metrics of the paper's Sec. VI, per episode and per cell of scenarios.

One-shot MAPF (Sec. VI-A; also classic MAPF):

- ``success``: every agent arrived (the standard 100 % metric);
- ``success_95``: the paper's 95 % metric. A decentralized planner succeeds if at least
  ``ceil(0.95 N)`` agents arrive. A centralized planner (``Planner.centralized``) is given up to
  10 random subsets of ``ceil(0.95 N)`` agents, the others removed from the map, and succeeds if
  it solves any of them (:func:`agent_subsets`; the runner plays them). A full-team success counts
  as a 95 % success, and below 20 agents the subset is the whole team;
- ``makespan`` (the step of the last arrival) and ``sum_of_costs`` (the sum of arrival steps), for
  successful episodes.

In classic MAPF (agents stay on their goals) ``goals_reached`` is the number of agents on their
goals at the end, at most ``N`` and equal to ``arrived``: an agent that leaves its goal and comes
back counts once, and its cost counts from its last arrival. ``throughput`` follows it: agents on
their goals per step. (One-shot agents arrive once, so there too ``goals_reached`` is
``arrived``.)

Lifelong MAPF (Sec. VI-B):

- ``throughput``: goals reached per step. A planning call over the time limit (60 s per
  replanning instance) ends the episode as timed out, and its throughput counts the steps made up
  to the timeout, as the paper counts it ("early timeouts do not impact the throughput
  negatively"); an episode that timed out before its first step has no throughput (None);
- a cell whose episodes all timed out has no throughput: the report prints "-", as the paper's
  Table I does.

Planning time per step: the mean and the max over the steps of an episode, in seconds; a cell
gives the mean of its episodes' means and the max of their maxima.

Every mode:

- ``collision_rate``: the moves that collided (an agent chose a move and stayed: a wall, a swap,
  a contested cell lost, or a queue behind an agent that stays; :mod:`primal2.env.collisions`)
  per active agent-step. A centralized planner's joint moves never collide; a decentralized
  policy's collisions are the steps its agents lose to each other. A cell gives the mean over
  its episodes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from primal2.env.config import Mode

if TYPE_CHECKING:
    from primal2.data.episode_file import Episode
    from primal2.env.environment import Environment
    from primal2.planners.episode import EpisodeResult

SUCCESS_FRACTION = 0.95
"""the paper's relaxed success metric: 95 % of the team arrives"""


def required_arrivals(num_agents: int, fraction: float = SUCCESS_FRACTION) -> int:
    """``ceil(fraction * num_agents)``: the arrivals the relaxed success metric needs."""
    return math.ceil(fraction * num_agents - 1e-9)


def agent_subsets(
    num_agents: int, fraction: float = SUCCESS_FRACTION, count: int = 10, seed: int = 0
) -> list[np.ndarray]:
    """The team subsets a centralized planner is given for the relaxed success metric.

    Args:
        num_agents: team size ``N``.
        fraction: the share of the team in each subset (0.95).
        count: how many subsets (the paper's 10).
        seed: the scenario's seed; the subsets are a function of it alone, so every planner gets
            the same ones.

    Returns:
        ``count`` sorted int64 arrays of ``required_arrivals(N, fraction)`` distinct agent ids, or
        a single ``arange(N)`` when the subset is the whole team.
    """
    m = required_arrivals(num_agents, fraction)
    if m >= num_agents:
        return [np.arange(num_agents, dtype=np.int64)]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 95]))
    return [
        np.sort(rng.choice(num_agents, size=m, replace=False)).astype(np.int64)
        for _ in range(count)
    ]


@dataclass
class EpisodeScore:
    """The metrics of one episode (see the module docstring).

    Attributes:
        mode: the env mode.
        num_agents: team size.
        steps: joint moves made (up to a timeout, if any).
        goals_reached: goals reached in those steps (classic: agents on their goals at the end).
        throughput: ``goals_reached / steps`` (None when no step was made).
        arrived: one-shot/classic: agents that arrived (classic: on their goals at the end).
        success: one-shot/classic: all arrived (None in lifelong mode).
        success_95: one-shot/classic: the relaxed metric (None in lifelong mode).
        makespan: step of the last arrival (successful episodes only).
        sum_of_costs: sum of the arrival steps (successful episodes only).
        timed_out: a planning call went over the time limit.
        failed: the planner proved its instance unsolvable.
        mean_step_seconds: planning time per step, mean.
        max_step_seconds: planning time per step, max.
        collision_rate: moves that collided per active agent-step (None when not counted, or
            when no agent acted: an episode that timed out before its first step).
    """

    mode: str
    num_agents: int
    steps: int
    goals_reached: int
    throughput: float | None
    arrived: int | None
    success: bool | None
    success_95: bool | None
    makespan: int | None
    sum_of_costs: int | None
    timed_out: bool
    failed: bool
    mean_step_seconds: float
    max_step_seconds: float
    collision_rate: float | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def active_agent_steps(mode: Mode | str, steps: int, arrival_time: np.ndarray) -> int:
    """Agent-steps in which agents could act: ``steps * N``, except in one-shot mode, where an
    agent that arrived at step ``t`` (``arrival_time`` ``(N,)``, -1 if not) acted in ``t`` steps."""
    arrival = np.asarray(arrival_time, dtype=np.int64)
    if Mode(mode) != Mode.oneshot:
        return int(steps) * int(arrival.size)
    return int(np.where(arrival >= 0, np.minimum(arrival, steps), steps).sum())


def score_episode(
    mode: Mode | str,
    steps: int,
    goals_reached: int,
    arrival_time: np.ndarray,
    step_seconds: list[float] | np.ndarray = (),
    timed_out: bool = False,
    failed: bool = False,
    fraction: float = SUCCESS_FRACTION,
    collisions: int | None = None,
) -> EpisodeScore:
    """Score one episode.

    Args:
        mode: lifelong, oneshot or classic.
        steps: joint moves made.
        goals_reached: goals reached in total (classic: agents on their goals at the end, the
            count of ``arrival_time >= 0``).
        arrival_time: ``(N,)`` int, the step each agent arrived (one-shot: vanished; classic: since
            when it has stood on its goal), -1 if it has not. Unused in lifelong mode.
        step_seconds: planning time of every step.
        timed_out, failed: how the episode ended.
        fraction: the relaxed success fraction; the 95 % metric by arrivals (a centralized
            planner's subset runs replace ``success_95``: see :func:`agent_subsets`).
        collisions: moves that collided in the episode (None: not counted); the rate divides
            them by :func:`active_agent_steps`.
    """
    mode = Mode(mode)
    arrival_time = np.asarray(arrival_time, dtype=np.int64)
    n = int(arrival_time.size)
    secs = np.asarray(step_seconds, dtype=np.float64)
    score = EpisodeScore(
        mode=mode.value,
        num_agents=n,
        steps=int(steps),
        goals_reached=int(goals_reached),
        throughput=goals_reached / steps if steps > 0 else None,
        arrived=None,
        success=None,
        success_95=None,
        makespan=None,
        sum_of_costs=None,
        timed_out=bool(timed_out),
        failed=bool(failed),
        mean_step_seconds=float(secs.mean()) if secs.size else 0.0,
        max_step_seconds=float(secs.max()) if secs.size else 0.0,
    )
    agent_steps = active_agent_steps(mode, steps, arrival_time)
    if collisions is not None and agent_steps:
        score.collision_rate = collisions / agent_steps
    if mode == Mode.lifelong:
        return score
    arrived = arrival_time >= 0
    score.arrived = int(arrived.sum())
    score.success = bool(arrived.all())
    score.success_95 = score.arrived >= required_arrivals(n, fraction)
    if score.success:
        score.makespan = int(arrival_time.max()) if n else 0
        score.sum_of_costs = int(arrival_time.sum())
    return score


def score_result(
    env: Environment, result: EpisodeResult, fraction: float = SUCCESS_FRACTION
) -> EpisodeScore:
    """Score an environment after :func:`primal2.planners.episode.run_episode`."""
    s = env.state
    return score_episode(
        env.mode,
        steps=s.t,
        goals_reached=env.goals_done(),
        arrival_time=s.arrival_time,
        step_seconds=result.step_seconds,
        timed_out=result.timed_out,
        failed=result.failed,
        fraction=fraction,
        collisions=env.stats.collisions,
    )


def score_recorded(
    episode: Episode,
    mode: Mode | str | None = None,
    step_seconds: list[float] | np.ndarray = (),
    timed_out: bool = False,
    fraction: float = SUCCESS_FRACTION,
) -> EpisodeScore:
    """Score a recorded episode (:func:`primal2.data.episode_file.read_episode`) from its states.

    Args:
        episode: the trajectory: ``positions``/``goals`` ``(T + 1, N, 2)``, ``active`` and
            ``reached`` ``(T + 1, N)``, ``actions`` ``(T, N)`` (the collisions: an active agent
            that chose a move and is where it was).
        mode: the env mode (default: the file's metadata).
        step_seconds, timed_out, fraction: as :func:`score_episode`.
    """
    mode = Mode(mode or episode.meta["mode"])
    reached = np.asarray(episode.reached, dtype=bool)
    steps = int(reached.shape[0]) - 1
    t_last = np.where(reached.any(axis=0), reached.shape[0] - 1 - reached[::-1].argmax(axis=0), -1)
    goals_reached = int(reached.sum())
    if mode == Mode.oneshot:
        arrival = np.where(reached.any(axis=0), reached.argmax(axis=0), -1)
    elif mode == Mode.classic:
        on_goal = (episode.positions[-1] == episode.goals[-1]).all(axis=1)
        arrival = np.where(on_goal, np.maximum(t_last, 0), -1)
        goals_reached = int(on_goal.sum())  # agents on goals, not arrivals
    else:
        arrival = np.full(reached.shape[1], -1)
    pos = np.asarray(episode.positions)
    stayed = (pos[1:] == pos[:-1]).all(axis=-1)
    collisions = int((np.asarray(episode.active)[:-1] & (episode.actions != 0) & stayed).sum())
    return score_episode(
        mode,
        steps=steps,
        goals_reached=goals_reached,
        arrival_time=arrival,
        step_seconds=step_seconds,
        timed_out=timed_out,
        fraction=fraction,
        collisions=collisions,
    )


# ----------------------------------------------------------------------------------- cells
@dataclass
class CellStats:
    """Aggregates over the episodes of one cell (one planner, one world, one team size).

    Attributes:
        episodes: number of episodes.
        timeouts: episodes that timed out.
        throughput: mean throughput (None when every episode timed out, printed "-").
        success: share of successful episodes (one-shot; None in lifelong mode).
        success_95: share of successful episodes under the relaxed metric.
        makespan: mean makespan of the successful episodes (None if none).
        sum_of_costs: mean sum of costs of the successful episodes.
        mean_step_seconds: mean over episodes of the mean planning time per step.
        max_step_seconds: max over episodes of the max planning time per step.
        collision_rate: mean over the episodes that count it of their collision rates.
    """

    episodes: int
    timeouts: int
    throughput: float | None
    success: float | None
    success_95: float | None
    makespan: float | None
    sum_of_costs: float | None
    mean_step_seconds: float | None
    max_step_seconds: float | None
    collision_rate: float | None = None

    @property
    def all_timed_out(self) -> bool:
        return self.episodes > 0 and self.timeouts == self.episodes

    def as_dict(self) -> dict:
        return asdict(self)


def _mean(values: list) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def aggregate(metrics: list[dict]) -> CellStats:
    """Aggregate the :class:`EpisodeScore` dicts of one cell (see the module docstring)."""
    n = len(metrics)
    timeouts = sum(bool(m.get("timed_out")) for m in metrics)
    throughput = None if n and timeouts == n else _mean([m.get("throughput") for m in metrics])
    oneshot = [m for m in metrics if m.get("success") is not None]
    ok = [m for m in oneshot if m["success"]]
    return CellStats(
        episodes=n,
        timeouts=timeouts,
        throughput=throughput,
        success=_mean([float(m["success"]) for m in oneshot]) if oneshot else None,
        success_95=_mean([float(bool(m.get("success_95"))) for m in oneshot]) if oneshot else None,
        makespan=_mean([m["makespan"] for m in ok]),
        sum_of_costs=_mean([m["sum_of_costs"] for m in ok]),
        mean_step_seconds=_mean([m.get("mean_step_seconds") for m in metrics]),
        max_step_seconds=max((m.get("max_step_seconds") or 0.0 for m in metrics), default=None),
        collision_rate=_mean([m.get("collision_rate") for m in metrics]),
    )
