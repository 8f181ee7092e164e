"""Scenario exchange: our worlds and tasks as moving.ai files, for planners outside primal2.

An export writes three files that together fix an episode's whole task:

- ``STEM.map``: the world (moving.ai map format, ``.`` free, ``@`` blocked);
- ``STEM.scen``: one row per agent, its start and its first goal (moving.ai scenario format,
  x = column, y = row);
- ``STEM.goals.json``: every agent's lifelong goal sequence, goal 0 first (equal to the scen's
  goal), as ``[x, y]`` pairs in the scen's convention::

      {"format": "primal2.goals", "version": 1, "map": "STEM.map", "scen": "STEM.scen",
       "height": H, "width": W, "num_agents": N, "mode": "lifelong", "max_steps": T,
       "seed": S, "new_goal_distance": 3, "cell": "[x, y] ...", "goals": [[[x, y], ...], ...]}

An external planner (C++ RHCR, LaCAM, ...) reads the map and the scen as usual and takes agent
``i``'s ``k``-th task from ``goals[i][k]``. Importing the three files back
(``env=movingai env.map=STEM.map env.scen=STEM.scen env.goals_file=STEM.goals.json``) gives an
:class:`~primal2.env.environment.Environment` whose goal sequence is the file's, so the episode
is step for step the exported one.

How many goals: the environment looks one goal ahead (an agent's next goal feeds the prediction
maps), so an agent that reaches goal ``k`` needs goals ``k + 1`` and ``k + 2``. By default an
export writes, per agent, every goal it could need within ``max_steps``: an arrival at goal ``k``
takes at least the sum of the Manhattan distances start -> goal 0 -> ... -> goal ``k`` (and at
least one step per goal), so goals are written until that bound passes ``max_steps``, plus the
two ahead. A fixed count (``goals=K``) writes exactly ``K`` per agent; an imported episode that
needs more raises :class:`GoalsExhausted`, naming the agent and the file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from primal2.env.config import EnvConfig, Mode
from primal2.errors import ConfigError, MapFormatError, Primal2Error
from primal2.world.grid import Grid
from primal2.world.movingai import read_map, read_scen, write_map, write_scen

if TYPE_CHECKING:
    from primal2.env.environment import Environment

GOALS_FORMAT = "primal2.goals"
GOALS_VERSION = 1
CELL_NOTE = "[x, y]: x = column, y = row (0-based, as in the .scen); goal 0 is the scen's goal"


class GoalsExhausted(Primal2Error):
    """An imported episode needs a goal beyond those its goals file holds."""


@dataclass
class ExportedScenario:
    """The files of one export.

    Attributes:
        map, scen, goals: the three paths.
        num_agents: team size.
        goals_per_agent: ``(N,)`` how many goals each agent has in the goals file.
    """

    map: Path
    scen: Path
    goals: Path
    num_agents: int
    goals_per_agent: np.ndarray

    def overrides(self, env: Environment) -> list[str]:
        """The command-line overrides that import this scenario back (``env=movingai ...``)."""
        return [
            "env=movingai",
            f"env.map={self.map}",
            f"env.scen={self.scen}",
            f"env.goals_file={self.goals}",
            f"env.num_agents={self.num_agents}",
            f"env.mode={env.mode.value}",
            f"env.max_steps={env.max_steps}",
            f"env.seed={env.seed}",
        ]


# ------------------------------------------------------------------------------------- export
def goal_lists(env: Environment, goals: int | None = None) -> list[np.ndarray]:
    """Every agent's first goals from ``env.goal_sequences``.

    Args:
        env: the environment (its first goals and seeded goal sequences).
        goals: exactly this many goals per agent; None: as many as ``env.max_steps`` may need
            (see the module docstring; one in one-shot and classic modes).

    Returns:
        ``N`` arrays ``(K_i, 2)`` int64 ``(row, col)``, goal 0 first.
    """
    lifelong = env.mode == Mode.lifelong
    if goals is not None and goals < 1:
        raise ConfigError(f"task.goals={goals} must be >= 1")
    if goals is not None and lifelong and goals < 2:
        raise ConfigError(
            f"task.goals={goals}: lifelong episodes need >= 2 goals per agent (the current one "
            "and the next one, which the observation looks ahead to)"
        )
    n = env.num_agents
    first = env.reset().goals.copy()
    if not lifelong and goals is None:
        return [first[i : i + 1].copy() for i in range(n)]
    seq = [first]
    starts = env.state.positions
    # bound[i]: a lower bound of the step at which agent i reaches its latest listed goal.
    bound = np.maximum(np.abs(first - starts).sum(axis=1), 1)
    prev_bound = np.zeros(n, dtype=np.int64)  # the same for the goal before it (0: the start)
    length = np.ones(n, dtype=np.int64)
    ids = np.arange(n)
    while True:
        if goals is None:
            need = prev_bound <= env.max_steps
        else:
            need = length < goals
        if not need.any():
            break
        agents = ids[need]
        cur = seq[-1][agents]
        nxt = env.goal_sequences.following(agents, length[agents] - 1, cur)
        step = np.full((n, 2), -1, dtype=np.int64)
        step[agents] = nxt
        seq.append(step)
        prev_bound[agents] = bound[agents]
        bound[agents] += np.maximum(np.abs(nxt - cur).sum(axis=1), 1)
        length[agents] += 1
    table = np.stack(seq, axis=1)  # (N, Kmax, 2), -1 past each agent's length
    return [table[i, : length[i]] for i in range(n)]


def export_scenario(
    env: Environment,
    out_dir: str | Path,
    stem: str | None = None,
    goals: int | None = None,
) -> ExportedScenario:
    """Write ``env``'s world, starts, first goals and goal sequences to moving.ai files.

    Args:
        env: the environment to export (any world: generated or read).
        out_dir: the folder (created if needed).
        stem: file names ``STEM.map``, ``STEM.scen``, ``STEM.goals.json`` (default: the grid's name).
        goals: goals per agent (default: as many as ``env.max_steps`` may need).

    Returns:
        :class:`ExportedScenario`.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = stem or env.grid.name
    lists = goal_lists(env, goals)
    state = env.reset()
    paths = ExportedScenario(
        map=out / f"{stem}.map",
        scen=out / f"{stem}.scen",
        goals=out / f"{stem}.goals.json",
        num_agents=env.num_agents,
        goals_per_agent=np.array([len(g) for g in lists], dtype=np.int64),
    )
    write_map(env.grid, paths.map)
    write_scen(paths.scen, env.grid, state.positions, state.goals, map_name=paths.map.name)
    doc = {
        "format": GOALS_FORMAT,
        "version": GOALS_VERSION,
        "map": paths.map.name,
        "scen": paths.scen.name,
        "height": env.grid.height,
        "width": env.grid.width,
        "num_agents": env.num_agents,
        "mode": env.mode.value,
        "max_steps": env.max_steps,
        "seed": env.seed,
        "new_goal_distance": int(getattr(env.goal_sequences, "new_goal_distance", 0)),
        "cell": CELL_NOTE,
        "goals": [g[:, ::-1].tolist() for g in lists],
    }
    # One agent per line keeps large files readable and diffable.
    body = ",\n".join(json.dumps(g, separators=(",", ":")) for g in doc.pop("goals"))
    head = json.dumps(doc, indent=1)[:-2]
    paths.goals.write_text(f'{head},\n "goals": [\n{body}\n ]\n}}\n')
    return paths


# ------------------------------------------------------------------------------------- import
class FileGoalSequences:
    """Goal sequences read from a goals file, with the interface of
    :class:`primal2.env.goals.GoalSequences` (``following``).

    Args:
        goals: ``N`` arrays ``(K_i, 2)`` int64 ``(row, col)``, goal 0 first.
        source: the file, for error messages.
        seed, new_goal_distance: as recorded in the file.
    """

    def __init__(
        self,
        goals: list[np.ndarray],
        source: str | Path,
        seed: int = 0,
        new_goal_distance: int = EnvConfig.new_goal_distance,
    ):
        self.source = Path(source)
        self.seed = int(seed)
        self.new_goal_distance = int(new_goal_distance)
        self.lengths = np.array([len(g) for g in goals], dtype=np.int64)
        kmax = int(self.lengths.max()) if len(goals) else 0
        self.table = np.full((len(goals), kmax, 2), -1, dtype=np.int64)
        for i, g in enumerate(goals):
            self.table[i, : len(g)] = g

    @property
    def num_agents(self) -> int:
        return int(self.lengths.size)

    def following(self, agents: np.ndarray, index: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Goal ``index + 1`` of each agent ``(M, 2)``.

        Raises:
            GoalsExhausted: an agent's sequence in the file ends before ``index + 1``.
        """
        agents = np.asarray(agents, dtype=np.int64)
        nxt = np.asarray(index, dtype=np.int64) + 1
        over = nxt >= self.lengths[agents]
        if over.any():
            k = int(np.flatnonzero(over)[0])
            a = int(agents[k])
            raise GoalsExhausted(
                f"{self.source}: agent {a} needs goal {int(nxt[k])} (0-based) but the file holds "
                f"{int(self.lengths[a])} goals for it (the environment looks one goal ahead); "
                "export more goals (task.goals=K, or leave it unset to cover env.max_steps)"
            )
        return self.table[agents, nxt].copy()


def read_goals(path: str | Path, grid: Grid | None = None) -> tuple[dict, list[np.ndarray]]:
    """Read a goals file.

    Returns:
        ``(header, goals)``: the file's fields other than ``goals``, and ``N`` arrays
        ``(K_i, 2)`` int64 ``(row, col)``.

    Raises:
        MapFormatError: a missing or unreadable file, another format or version, malformed goals,
            or (with ``grid``) a size that differs from the map's, or a goal off the map or in a
            wall, naming the file, the agent and the goal.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise MapFormatError(f"{path}: no such goals file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise MapFormatError(f"{path}: not a readable JSON goals file ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != GOALS_FORMAT:
        raise MapFormatError(f"{path}: not a primal2 goals file (expected format {GOALS_FORMAT!r})")
    if doc.get("version") != GOALS_VERSION:
        raise MapFormatError(
            f"{path}: goals file version {doc.get('version')!r}, this primal2 reads {GOALS_VERSION}"
        )
    raw = doc.pop("goals", None)
    if not isinstance(raw, list) or not raw:
        raise MapFormatError(f"{path}: 'goals' must be a non-empty list, one list per agent")
    goals = []
    for i, g in enumerate(raw):
        try:
            xy = np.asarray(g, dtype=np.int64)
        except (TypeError, ValueError):
            raise MapFormatError(
                f"{path}: goals of agent {i} are not integer [x, y] pairs"
            ) from None
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 1:
            raise MapFormatError(f"{path}: goals of agent {i} are not a list of [x, y] pairs")
        goals.append(xy[:, ::-1].copy())
    if grid is not None:
        if (doc.get("height"), doc.get("width")) != grid.shape:
            raise MapFormatError(
                f"{path}: written for a {doc.get('height')}x{doc.get('width')} map, but "
                f"{grid.name} is {grid.height}x{grid.width}"
            )
        for i, g in enumerate(goals):
            bad = np.flatnonzero(~grid.is_free(g))
            if bad.size:
                k = int(bad[0])
                where = "off the map" if not grid.in_bounds(g[k]) else "in a wall"
                raise MapFormatError(
                    f"{path}: goal {k} of agent {i} (x={g[k, 1]}, y={g[k, 0]}) is {where} of "
                    f"{grid.name}"
                )
    return doc, goals


def use_goals_file(env: Environment, path: str | Path) -> Environment:
    """Make ``env`` follow the goal sequences of a goals file, and reset it.

    The file's first ``env.num_agents`` agents are used (as with a scen's first rows). Each goal 0
    must be the agent's first goal in ``env`` (the scen's goal), and every goal must lie in the
    agent's connected component.

    Raises:
        MapFormatError: see :func:`read_goals`; fewer agents than ``env.num_agents``, a goal 0 that
            differs from the scenario's, or an unreachable goal, naming the file and the agent.
    """
    path = Path(path)
    grid = env.grid
    header, goals = read_goals(path, grid)
    n = env.num_agents
    if len(goals) < n:
        raise MapFormatError(f"{path}: holds goals for {len(goals)} agents but env.num_agents={n}")
    goals = goals[:n]
    state = env.reset()
    first = np.stack([g[0] for g in goals])
    differ = np.flatnonzero((first != state.goals).any(axis=1))
    if differ.size:
        a = int(differ[0])
        raise MapFormatError(
            f"{path}: goal 0 of agent {a} (x={first[a, 1]}, y={first[a, 0]}) differs from the "
            f"scenario's first goal (x={state.goals[a, 1]}, y={state.goals[a, 0]}); give the .scen "
            "exported with it (env.scen=...)"
        )
    comp = grid.components
    start_comp = comp[state.positions[:, 0], state.positions[:, 1]]
    for a, g in enumerate(goals):
        apart = np.flatnonzero(comp[g[:, 0], g[:, 1]] != start_comp[a])
        if apart.size:
            k = int(apart[0])
            raise MapFormatError(
                f"{path}: goal {k} of agent {a} (x={g[k, 1]}, y={g[k, 0]}) is unreachable from "
                "its start"
            )
    env.goal_sequences = FileGoalSequences(
        goals,
        path,
        seed=int(header.get("seed", env.seed)),
        new_goal_distance=int(header.get("new_goal_distance") or 3),
    )
    env.reset()
    return env


def import_scenario(
    map_path: str | Path,
    scen_path: str | Path,
    goals_path: str | Path | None = None,
    num_agents: int | None = None,
    **env_kwargs,
) -> Environment:
    """An :class:`Environment` on an exported (or any moving.ai) scenario.

    Args:
        map_path, scen_path: the moving.ai files.
        goals_path: a goals file; without it the lifelong goals after the first are drawn from
            ``seed`` as for any scen.
        num_agents: team size (default: the goals file's, else every scen row).
        env_kwargs: the other :class:`Environment` arguments (``mode``, ``max_steps``, ``seed``,
            ``observation``, ...); with a goals file, ``mode``, ``max_steps`` and ``seed`` default
            to the file's.
    """
    from primal2.env.environment import Environment

    grid = read_map(map_path)
    if goals_path is not None:
        header, _ = read_goals(goals_path, grid)
        num_agents = num_agents or int(header["num_agents"])
        for key in ("mode", "max_steps", "seed"):
            if key in header:
                env_kwargs.setdefault(key, header[key])
    if num_agents is None:
        lines = [ln for ln in Path(scen_path).read_text().splitlines()[1:] if ln.strip()]
        num_agents = len(lines)
    starts, goals = read_scen(scen_path, num_agents, grid)
    env = Environment(grid, num_agents, starts=starts, goals=goals, **env_kwargs)
    if goals_path is not None:
        use_goals_file(env, goals_path)
    return env
