"""The (L)MAPF environment: one grid, a team's state, and the step (the paper's Sec. III).

Actions ``(N,)`` int in 0..4: 0 stay, 1 up, 2 down, 3 left, 4 right (POGEMA's order; see
:mod:`primal2.world.grid`). A step resolves collisions (:mod:`primal2.env.collisions`), pays the
rewards (-0.3 per step off goal, +5 on arrival, -2 to a mover that collided), and then, by mode:

- ``lifelong``: arrived agents get their next goal at once;
- ``oneshot``: arrived agents vanish and free their cell; done when all are gone;
- ``classic``: agents stay on their goals; done when all stand on them at once.

Every mode also ends at ``max_steps``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from primal2.env.collisions import resolve_moves
from primal2.env.config import (
    ConventionsConfig,
    EnvConfig,
    Mode,
    ObservationConfig,
    RewardConfig,
)
from primal2.env.conventions import blocking_map, valid_actions
from primal2.env.goals import GoalSequences, place_agents
from primal2.env.observation import Observation, Observer
from primal2.env.state import State
from primal2.errors import ConfigError, Primal2Error
from primal2.world.distance import distance_fields
from primal2.world.grid import Grid


@dataclass
class StepResult:
    """What one step returns.

    Attributes:
        rewards: ``(N,)`` float32.
        reached: ``(N,)`` bool, agents that reached their goal in this step.
        collided: ``(N,)`` bool, movers that collided and stayed.
        done: the episode is over (all arrived, or ``max_steps`` reached).
    """

    rewards: np.ndarray
    reached: np.ndarray
    collided: np.ndarray
    done: bool


@dataclass
class EpisodeStats:
    """Running totals of an episode."""

    goals_reached: int = 0
    collisions: int = 0
    reached_per_step: list[int] = field(default_factory=list)


class Environment:
    """A team of agents on a grid.

    Args:
        grid: the static world.
        num_agents: team size.
        mode: lifelong, oneshot or classic.
        max_steps: episode length limit.
        seed: fixes starts, goals and the lifelong goal sequences.
        starts, goals: ``(N, 2)`` given starts and first goals (a scenario); drawn if None.
        observation: which channels :meth:`observe` renders.
        conventions: which conventions :meth:`valid_actions` applies.
        rewards: the reward constants.
        corridor_placement: at most one agent starts inside any corridor.
        start_goal_distance, new_goal_distance: see :class:`primal2.env.config.EnvConfig`.
    """

    def __init__(
        self,
        grid: Grid,
        num_agents: int,
        mode: Mode | str = EnvConfig.mode,
        max_steps: int = EnvConfig.max_steps,
        seed: int = EnvConfig.seed,
        starts: np.ndarray | None = None,
        goals: np.ndarray | None = None,
        observation: ObservationConfig | None = None,
        conventions: ConventionsConfig | None = None,
        rewards: RewardConfig | None = None,
        corridor_placement: bool = EnvConfig.corridor_placement,
        start_goal_distance: float = EnvConfig.start_goal_distance,
        new_goal_distance: int = EnvConfig.new_goal_distance,
    ):
        self.grid = grid
        self.num_agents = int(num_agents)
        self.mode = Mode(mode)
        self.max_steps = int(max_steps)
        self.seed = int(seed)
        if self.max_steps < 1:
            raise ConfigError(f"env.max_steps={max_steps} must be >= 1")
        self.observation_cfg = observation or ObservationConfig()
        self.conventions = conventions or ConventionsConfig()
        self.rewards = rewards or RewardConfig()
        self.corridor_placement = corridor_placement
        self.start_goal_distance = start_goal_distance
        self.goal_sequences = GoalSequences(grid, seed, new_goal_distance=new_goal_distance)
        if (starts is None) != (goals is None):
            raise ConfigError("give both starts and goals, or neither")
        if starts is None:
            starts, goals = place_agents(
                grid, self.num_agents, seed, start_goal_distance, corridor_rule=corridor_placement
            )
        else:
            starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
            goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
            self._check_scenario(starts, goals)
        self._starts, self._first_goals = starts, goals
        self._observer: Observer | None = None
        self.reset()

    # ---------------------------------------------------------------------------------- setup
    def _check_scenario(self, starts: np.ndarray, goals: np.ndarray) -> None:
        if starts.shape[0] != self.num_agents or goals.shape[0] != self.num_agents:
            raise ConfigError(
                f"scenario has {starts.shape[0]} starts and {goals.shape[0]} goals for "
                f"env.num_agents={self.num_agents}"
            )
        for what, arr in (("start", starts), ("goal", goals)):
            bad = np.flatnonzero(~self.grid.is_free(arr))
            if bad.size:
                raise ConfigError(
                    f"agent {bad[0]}'s {what} {tuple(arr[bad[0]].tolist())} is not a free cell"
                )
        flat = self.grid.flat(starts)
        if np.unique(flat).size != flat.size:
            raise ConfigError("two agents share a start cell")
        comp = self.grid.components
        apart = comp[starts[:, 0], starts[:, 1]] != comp[goals[:, 0], goals[:, 1]]
        if apart.any():
            a = int(np.flatnonzero(apart)[0])
            goal = tuple(goals[a].tolist())
            raise ConfigError(f"agent {a}'s goal {goal} is unreachable from its start")

    def reset(self) -> State:
        """Put the team back on its starts and first goals (the same every time)."""
        n = self.num_agents
        starts, goals = self._starts.copy(), self._first_goals.copy()
        index = np.zeros(n, dtype=np.int64)
        if self.mode == Mode.lifelong:
            next_goals = self.goal_sequences.following(np.arange(n), index, goals)
        else:
            next_goals = goals.copy()
        self.state = State(
            t=0,
            positions=starts,
            prev_positions=starts.copy(),
            last_cells=np.full((n, 2), -1, dtype=np.int64),
            goals=goals,
            next_goals=next_goals,
            goal_index=index,
            active=np.ones(n, dtype=bool),
            goals_reached=np.zeros(n, dtype=np.int64),
            arrival_time=np.full(n, -1, dtype=np.int64),
        )
        self.stats = EpisodeStats()
        self._blocking: np.ndarray | None = None
        # Agents that start on their goal (possible with given scenarios) arrive at t = 0.
        on = self.state.on_goal()
        if on.any() and self.mode != Mode.lifelong:
            self.state.arrival_time[on] = 0
        return self.state

    def reseeded(self, seed: int) -> Environment:
        """The same world, team, mode and rules, with the starts, first goals and lifelong goal
        sequences drawn from ``seed`` (a given scenario's starts and goals are not kept)."""
        return Environment(
            self.grid,
            num_agents=self.num_agents,
            mode=self.mode,
            max_steps=self.max_steps,
            seed=seed,
            observation=self.observation_cfg,
            conventions=self.conventions,
            rewards=self.rewards,
            corridor_placement=self.corridor_placement,
            start_goal_distance=self.start_goal_distance,
            new_goal_distance=self.goal_sequences.new_goal_distance,
        )

    def warm_up(self) -> None:
        """Compute the distance fields of the current and next goals (and load the compiled
        kernels) so that the first planning step is not charged for them."""
        s = self.state
        distance_fields(self.grid).slots(self.grid.flat(np.concatenate([s.goals, s.next_goals])))

    # ---------------------------------------------------------------------------------- views
    @property
    def observer(self) -> Observer:
        if self._observer is None:
            self._observer = Observer(self.grid, self.observation_cfg, self.mode)
        return self._observer

    def blocking(self) -> np.ndarray:
        """The ``(H, W)`` blocking map of the current state (cached until the next step)."""
        if self._blocking is None:
            self._blocking = blocking_map(self.grid, self.state)
        return self._blocking

    def observe(self) -> Observation:
        """Observations of every agent: maps ``(N, C, F, F)`` and goal vectors ``(N, 3)``."""
        return self.observer.observe(self.state, blocking=self.blocking())

    def valid_actions(self) -> np.ndarray:
        """``(N, 5)`` bool valid-action masks under the configured conventions."""
        return valid_actions(self.grid, self.state, self.conventions, blocking=self.blocking())

    @property
    def done(self) -> bool:
        s = self.state
        if s.t >= self.max_steps:
            return True
        if self.mode == Mode.oneshot:
            return not s.active.any()
        if self.mode == Mode.classic:
            return bool(s.on_goal().all())
        return False

    # ---------------------------------------------------------------------------------- step
    def check_actions(self, actions: np.ndarray) -> np.ndarray:
        """Validate and convert an action array, raising a clear error on a wrong shape/value."""
        a = np.asarray(actions)
        if a.shape != (self.num_agents,):
            raise Primal2Error(
                f"actions must have shape ({self.num_agents},), one per agent; got {a.shape}"
            )
        if a.size and (not np.issubdtype(a.dtype, np.integer)):
            if not np.all(np.equal(np.mod(a, 1), 0)):
                raise Primal2Error("actions must be integers in 0..4")
        a = a.astype(np.int64)
        if a.size and (a.min() < 0 or a.max() > 4):
            bad = int(np.flatnonzero((a < 0) | (a > 4))[0])
            raise Primal2Error(f"action {int(a[bad])} of agent {bad} is not in 0..4")
        return a

    def step(self, actions: np.ndarray) -> StepResult:
        """Apply one joint move.

        Args:
            actions: ``(N,)`` ints in 0..4 (inactive agents' actions are ignored).

        Returns:
            :class:`StepResult`.
        """
        a = self.check_actions(actions)
        s = self.state
        grid = self.grid
        cells = grid.flat(s.positions)
        new_cells, collided = resolve_moves(grid.move_table, cells, a, s.active, grid.num_cells)
        new_pos = grid.unflat(new_cells)
        moved = new_cells != cells
        was_on_goal = s.on_goal()
        t = s.t + 1

        last_cells = np.where(moved[:, None], s.positions, s.last_cells)
        on_goal = s.active & (new_pos == s.goals).all(axis=1)
        if self.mode == Mode.classic:
            reached = on_goal & ~was_on_goal
        else:
            reached = on_goal

        r = self.rewards
        step_cost = np.full(self.num_agents, r.step, dtype=np.float64)
        if r.idle is not None:
            step_cost[~moved] = r.idle
        rewards = np.where(on_goal, 0.0, step_cost) + r.goal * reached + r.collision * collided
        rewards = np.where(s.active, rewards, 0.0).astype(np.float32)

        goals, next_goals, index = s.goals, s.next_goals, s.goal_index
        active = s.active.copy()
        arrival = s.arrival_time.copy()
        if self.mode == Mode.lifelong and reached.any():
            ids = np.flatnonzero(reached)
            goals = goals.copy()
            next_goals = next_goals.copy()
            index = index.copy()
            goals[ids] = next_goals[ids]
            index[ids] += 1
            next_goals[ids] = self.goal_sequences.following(ids, index[ids], goals[ids])
        elif self.mode == Mode.oneshot:
            active &= ~reached
            arrival[reached] = t
        elif self.mode == Mode.classic:
            arrival[reached] = t
            arrival[~on_goal] = -1

        self.state = State(
            t=t,
            positions=new_pos,
            prev_positions=s.positions,
            last_cells=last_cells,
            goals=goals,
            next_goals=next_goals,
            goal_index=index,
            active=active,
            goals_reached=s.goals_reached + reached,
            arrival_time=arrival,
        )
        self._blocking = None
        n_reached = int(reached.sum())
        self.stats.goals_reached += n_reached
        self.stats.collisions += int(collided.sum())
        self.stats.reached_per_step.append(n_reached)
        return StepResult(rewards=rewards, reached=reached, collided=collided, done=self.done)

    # ---------------------------------------------------------------------------------- metrics
    def goals_done(self) -> int:
        """The team's goals reached so far, as the metrics count them.

        Lifelong and one-shot: every arrival (a one-shot agent arrives once). Classic: the agents
        standing on their goals now, at most ``num_agents``; an agent that leaves its goal and
        comes back counts once, as standard MAPF counts it (``stats.goals_reached`` keeps every
        arrival).
        """
        if self.mode == Mode.classic:
            return int(self.state.on_goal().sum())
        return self.stats.goals_reached

    def metrics(self) -> dict:
        """Episode metrics so far: throughput, success, makespan, sum of costs.

        - goals_reached: :meth:`goals_done` (classic: the agents on their goals now);
        - throughput: ``goals_reached`` per step (lifelong's objective);
        - success: one-shot, all agents arrived; classic, all on their goals; lifelong, None;
        - makespan: the step of the last arrival (None unless successful);
        - sum_of_costs: the sum of arrival steps (None unless successful).
        """
        s = self.state
        steps = s.t
        done = self.goals_done()
        out = {
            "steps": steps,
            "goals_reached": done,
            "throughput": done / steps if steps else 0.0,
            "collisions": self.stats.collisions,
            "success": None,
            "makespan": None,
            "sum_of_costs": None,
        }
        if self.mode == Mode.oneshot:
            ok = not s.active.any()
        elif self.mode == Mode.classic:
            ok = bool(s.on_goal().all())
        else:
            return out
        out["success"] = ok
        if ok:
            out["makespan"] = int(s.arrival_time.max()) if s.arrival_time.size else 0
            out["sum_of_costs"] = int(s.arrival_time.sum())
        return out
