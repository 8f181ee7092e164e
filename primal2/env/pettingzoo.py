"""A PettingZoo ``ParallelEnv`` over :class:`~primal2.env.environment.Environment`.

Install the extra first: ``pip install -e ".[pettingzoo]"`` (PettingZoo >= 1.24 with gymnasium
>= 1.0, which install beside numpy 2).

Agents are named ``agent_0 .. agent_{N-1}`` (ids in the environment's order). Each observation is a
dict:

- ``maps``: ``(C, F, F)`` float32, the selected channels of ``observation.channels`` (the paper's
  Sec. IV-A; ``C`` = 11 for PRIMAL2, 4 for PRIMAL v1), in that order;
- ``goal_vector``: ``(3,)`` float32, ``(dx / |d|, dy / |d|, min(|d|, 60))``;
- ``action_mask``: ``(5,)`` int8, 1 where the action is valid under the corridor conventions
  (PettingZoo's ``action_mask`` key, which ``parallel_api_test`` samples from).

Actions are ``Discrete(5)`` in our order, which is POGEMA's: 0 stay, 1 up, 2 down, 3 left,
4 right. An agent missing from the action dict stays. Rewards are the environment's (-0.3 per step
off goal, +5 on arrival, -2 for a collision). ``terminations``: one-shot agents on arrival (they
vanish and leave ``agents``), every agent when a classic team stands on its goals; lifelong agents
never terminate. ``truncations``: every remaining agent at ``max_steps``. ``infos`` per agent:
``throughput`` (team goals per step so far, as ``Environment.metrics`` counts them: in classic
mode the agents on their goals now), ``goals_reached`` (the agent's own arrivals), ``reached`` and
``collided`` (this step).

``state()`` is a global view for centralized critics: ``(3, H, W)`` float32 with obstacles, the
active agents' cells, and their goals.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, ClassVar

import numpy as np

try:
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as e:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        "primal2.env.pettingzoo needs PettingZoo: pip install -e '.[pettingzoo]'"
    ) from e

from primal2.env.config import Mode
from primal2.env.environment import Environment
from primal2.env.factory import make_env
from primal2.errors import Primal2Error
from primal2.resources import conf_dir

if TYPE_CHECKING:
    from primal2.config import Config

CONF_DIR = conf_dir()


def agent_name(i: int) -> str:
    """The PettingZoo name of agent ``i``."""
    return f"agent_{i}"


def channel_bounds(names: Sequence[str], height: int, width: int, num_agents: int):
    """Per-channel value bounds of the observation maps.

    Returns:
        ``(low, high)``, each ``(C,)`` float32: 0/1 indicator maps, path length in [-1, 1],
        delta x/y within the world's width/height, prediction counts up to ``num_agents - 1``.
    """
    low = np.zeros(len(names), dtype=np.float32)
    high = np.ones(len(names), dtype=np.float32)
    for c, name in enumerate(names):
        if name == "path_length":
            low[c] = -1.0
        elif name == "delta_x":
            low[c], high[c] = -(width - 1), width - 1
        elif name == "delta_y":
            low[c], high[c] = -(height - 1), height - 1
        elif name.startswith("pred_"):
            high[c] = max(num_agents - 1, 0)
    return low, high


class Primal2ParallelEnv(ParallelEnv):
    """The PettingZoo parallel API over one :class:`Environment`.

    Args:
        env: the environment (its world, team, mode, observation channels and conventions).
        render_mode: None or ``"ansi"`` (``render()`` returns the world as text).
        reseed: ``reset(seed=s)`` with a new ``s`` redraws starts, first goals and the lifelong
            goal sequences from ``s`` on the same world. Pass False for a fixed scenario (a
            ``.scen`` and a goals file): the seed then only seeds the spaces' samplers.
    """

    metadata: ClassVar[dict] = {
        "name": "primal2_v0",
        "render_modes": ["ansi"],
        "is_parallelizable": True,
    }

    def __init__(self, env: Environment, render_mode: str | None = None, reseed: bool = True):
        if render_mode not in (None, "ansi"):
            raise Primal2Error(f"render_mode={render_mode!r}: expected None or 'ansi'")
        self.env = env
        self.render_mode = render_mode
        self.reseed = reseed
        self.possible_agents = [agent_name(i) for i in range(env.num_agents)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        h, w = env.grid.shape
        names = env.observer.names
        f = env.observation_cfg.fov
        low, high = channel_bounds(names, h, w, env.num_agents)
        maps_low = np.broadcast_to(low[:, None, None], (len(names), f, f)).copy()
        maps_high = np.broadcast_to(high[:, None, None], (len(names), f, f)).copy()
        dmax = float(env.observation_cfg.max_goal_distance)
        self._obs_spaces = {
            a: spaces.Dict(
                {
                    "maps": spaces.Box(maps_low, maps_high, dtype=np.float32),
                    "goal_vector": spaces.Box(
                        np.array([-1, -1, 0], dtype=np.float32),
                        np.array([1, 1, dmax], dtype=np.float32),
                        dtype=np.float32,
                    ),
                    "action_mask": spaces.MultiBinary(5),
                }
            )
            for a in self.possible_agents
        }
        self._act_spaces = {a: spaces.Discrete(5) for a in self.possible_agents}
        self.state_space = spaces.Box(0.0, 1.0, shape=(3, h, w), dtype=np.float32)

    @classmethod
    def from_config(
        cls, cfg: Config, render_mode: str | None = None, reseed: bool = True
    ) -> Primal2ParallelEnv:
        """The adapter over the environment of a typed config (``env``, ``observation``,
        ``conventions``, ``rewards``; :func:`primal2.config.to_config` of a composed one)."""
        env = make_env(cfg.env, cfg.observation, cfg.conventions, cfg.rewards)
        return cls(env, render_mode=render_mode, reseed=reseed)

    # ------------------------------------------------------------------------------ spaces
    # One space object per agent, the same on every call (the API's rule for seeding).
    def observation_space(self, agent: str) -> spaces.Dict:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act_spaces[agent]

    @property
    def num_agents(self) -> int:
        return len(self.agents)

    @property
    def max_num_agents(self) -> int:
        return len(self.possible_agents)

    # ------------------------------------------------------------------------------ episode
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, dict], dict[str, dict]]:
        if seed is not None:
            if self.reseed and int(seed) != self.env.seed:
                self.env = self.env.reseeded(int(seed))
            for i, a in enumerate(self.possible_agents):
                self._act_spaces[a].seed(int(seed) + i)
                self._obs_spaces[a].seed(int(seed) + i)
        self.env.reset()
        self.agents = list(self.possible_agents)
        n = self.env.num_agents
        infos = self._infos(self.agents, np.zeros(n, dtype=bool), np.zeros(n, dtype=bool))
        return self._observations(self.agents), infos

    def step(self, actions: dict[str, int]):
        """One joint move. Returns ``(observations, rewards, terminations, truncations, infos)``,
        each keyed by the agents that were live before the move."""
        env = self.env
        if not self.agents:
            raise Primal2Error("step() after the episode ended: call reset() first")
        joint = np.zeros(env.num_agents, dtype=np.int64)
        for a, act in actions.items():
            i = self._index.get(a)
            if i is None:
                raise Primal2Error(f"unknown agent {a!r}; agents are {self.possible_agents[0]}..")
            joint[i] = int(act)
        live = list(self.agents)
        ids = np.array([self._index[a] for a in live], dtype=np.int64)
        res = env.step(joint)
        s = env.state
        over_time = s.t >= env.max_steps
        if env.mode == Mode.oneshot:
            term = res.reached[ids]
        elif env.mode == Mode.classic:
            term = np.full(ids.size, bool(s.on_goal().all()))
        else:
            term = np.zeros(ids.size, dtype=bool)
        trunc = ~term & over_time
        rewards = {a: float(res.rewards[i]) for a, i in zip(live, ids, strict=True)}
        terminations = {a: bool(x) for a, x in zip(live, term, strict=True)}
        truncations = {a: bool(x) for a, x in zip(live, trunc, strict=True)}
        observations = self._observations(live)
        infos = self._infos(live, res.reached, res.collided)
        self.agents = [a for a, t, u in zip(live, term, trunc, strict=True) if not (t or u)]
        return observations, rewards, terminations, truncations, infos

    def _observations(self, agents: list[str]) -> dict[str, dict]:
        obs = self.env.observe()
        mask = self.env.valid_actions().astype(np.int8)
        return {
            a: {
                "maps": obs.maps[i],
                "goal_vector": obs.goal_vector[i],
                "action_mask": mask[i],
            }
            for a, i in ((a, self._index[a]) for a in agents)
        }

    def _infos(self, agents: list[str], reached: np.ndarray, collided: np.ndarray) -> dict:
        s = self.env.state
        throughput = self.env.goals_done() / s.t if s.t else 0.0
        return {
            a: {
                "throughput": throughput,
                "goals_reached": int(s.goals_reached[i]),
                "reached": bool(reached[i]),
                "collided": bool(collided[i]),
            }
            for a, i in ((a, self._index[a]) for a in agents)
        }

    # ------------------------------------------------------------------------------ views
    def state(self) -> np.ndarray:
        """``(3, H, W)`` float32: obstacles, active agents' cells, and their goals."""
        s = self.env.state
        out = np.zeros(self.state_space.shape, dtype=np.float32)
        out[0] = self.env.grid.obstacles
        pos, goals = s.positions[s.active], s.goals[s.active]
        out[1, pos[:, 0], pos[:, 1]] = 1.0
        out[2, goals[:, 0], goals[:, 1]] = 1.0
        return out

    def render(self) -> str | None:
        """With ``render_mode="ansi"``: rows of ``@`` walls, ``.`` free, ``+`` goals, ``A``
        agents."""
        if self.render_mode is None:
            return None
        chars = np.where(self.env.grid.obstacles, "@", ".").astype("<U1")
        st = self.state()
        chars[st[2] > 0] = "+"
        chars[st[1] > 0] = "A"
        return "\n".join("".join(row) for row in chars)

    def close(self) -> None:
        pass


def parallel_env(
    overrides: Sequence[str] = (), render_mode: str | None = None, reseed: bool = True
) -> Primal2ParallelEnv:
    """The adapter for a world given as the command line's overrides.

    Example: ``parallel_env(["env=maze", "env.num_agents=16", "env.mode=oneshot"])``; the same
    keys as ``python -m primal2`` (``env``, ``observation``, ``conventions``, ``rewards``).
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    # The root config registers every schema on import.
    from primal2.config import to_config

    if GlobalHydra.instance().is_initialized():
        node = compose("config", overrides=list(overrides))
    else:
        with initialize_config_dir(
            version_base="1.3", config_dir=str(CONF_DIR), job_name="pettingzoo"
        ):
            node = compose("config", overrides=list(overrides))
    return Primal2ParallelEnv.from_config(to_config(node), render_mode=render_mode, reseed=reseed)
