"""Test scenarios: fully seeded tasks that every planner faces identically (the paper's Sec. VI).

A :class:`Scenario` is a complete ``env`` config (``kind``, world parameters or map path,
``num_agents``, ``mode``, ``max_steps``, ``seed`` and the placement rules), kept as plain data
(:func:`primal2.plain.plain` of its :class:`~primal2.env.config.EnvConfig`) for files and hashes;
its environment is built from the typed config again (:func:`env_config`, :func:`build_env`,
through :mod:`primal2.env.factory`). The seed fixes the
world (when generated), the starts and first goals (unless a ``.scen`` gives them) and the whole
lifelong goal sequence (:class:`primal2.env.goals.GoalSequences` is a pure function of the seed),
so the same scenario is the same task for every planner, on every machine.

Scenario files are JSON Lines, one scenario per line::

    {"hash": "3f0c...", "suite": "smoke", "cell": "lifelong/maze-s10-d0.3-c1/n4", "index": 0,
     "env": {"kind": "maze", "size": 10, "density": 0.3, ..., "seed": 0}}

``hash`` is the content hash of ``env`` (map and scen paths reduced to their file names, so that
moving the maps does not change it); reading a file checks it. With ``materialize`` a line also
holds ``world`` (H strings, ``.`` free and ``@`` blocked), ``starts`` and ``goals`` (``[[row,
col], ...]``), ``goal_sequences`` (lifelong: per agent, the first ``max_steps // new_goal_distance
+ 3`` goals, which is more than any agent can reach in ``max_steps`` steps) and ``digest``: an
external planner can then run on exactly these tasks without this package. A materialized line
read back is checked against the world this package builds from ``env``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf.errors import OmegaConfBaseException

from primal2.env.config import (
    ConventionsConfig,
    EnvConfig,
    MazeEnvConfig,
    Mode,
    MovingAIEnvConfig,
    ObservationConfig,
    RewardConfig,
)
from primal2.env.environment import Environment
from primal2.env.factory import make_env, make_grid
from primal2.errors import ConfigError
from primal2.eval.config import SuiteWorld
from primal2.plain import from_plain, plain
from primal2.world.grid import Grid

#: Env keys every scenario carries, whatever its world (the common keys of EnvConfig).
COMMON_KEYS = tuple(f.name for f in dataclasses.fields(EnvConfig) if f.name != "distance_cache_mb")
#: Env keys that are run-time settings, not part of the task (left out of scenarios).
RUNTIME_KEYS = ("distance_cache_mb",)
#: The env schema of each world a scenario may have (a suite's worlds).
SCHEMAS: dict[str, type[EnvConfig]] = {
    SuiteWorld.maze.value: MazeEnvConfig,
    SuiteWorld.movingai.value: MovingAIEnvConfig,
}


@dataclass
class Scenario:
    """One seeded task.

    Attributes:
        env: the complete env config as plain values (``mode`` as its string).
        suite: the suite it belongs to.
        cell: the cell id (mode, world and team size), the unit of report tables.
        index: the scenario's index within its cell.
        hash: the content hash of ``env`` (set from ``env`` when empty).
        extra: materialized fields read from or written to a file (``world``, ``starts``,
            ``goals``, ``goal_sequences``, ``digest``).
    """

    env: dict
    suite: str = ""
    cell: str = ""
    index: int = 0
    hash: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.hash:
            self.hash = scenario_hash(self.env)

    @property
    def mode(self) -> Mode:
        return Mode(self.env["mode"])

    @property
    def num_agents(self) -> int:
        return int(self.env["num_agents"])

    def params(self) -> dict:
        """The descriptive parameters of results and report tables.

        ``map`` is the world's name (``maze`` for generated mazes, else the map's stem) and
        ``map_type`` its family (the stem's first word: ``maze``, ``warehouse``, ``random``...).
        """
        e = self.env
        out = {
            "suite": self.suite,
            "cell": self.cell,
            "index": self.index,
            "world": e["kind"],
            "mode": e["mode"],
            "num_agents": int(e["num_agents"]),
            "max_steps": int(e["max_steps"]),
            "seed": int(e["seed"]),
        }
        if e["kind"] == "maze":
            out.update(
                map="maze",
                map_type="maze",
                size=int(e["size"]),
                density=float(e["density"]),
                corridor_length=int(e["corridor_length"]),
            )
        else:
            stem = Path(e["map"]).stem
            out.update(
                map=stem,
                map_type=stem.split("-")[0],
                scen=None if not e.get("scen") else Path(e["scen"]).name,
            )
        return out

    def to_dict(self) -> dict:
        return {
            "hash": self.hash,
            "suite": self.suite,
            "cell": self.cell,
            "index": self.index,
            "env": self.env,
            **self.extra,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Scenario:
        known = {"hash", "suite", "cell", "index", "env"}
        return cls(
            env=dict(d["env"]),
            suite=str(d.get("suite", "")),
            cell=str(d.get("cell", "")),
            index=int(d.get("index", 0)),
            hash=str(d.get("hash", "")),
            extra={k: v for k, v in d.items() if k not in known},
        )


def scenario_hash(env: dict) -> str:
    """The content hash of an env dict: 16 hex digits of the SHA-256 of its canonical JSON, with
    map and scen paths reduced to their file names and run-time keys left out."""
    h = {k: v for k, v in env.items() if k not in RUNTIME_KEYS}
    for key in ("map", "scen"):
        if h.get(key):
            h[key] = Path(str(h[key])).name
    text = json.dumps(h, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def scenario_env(world: SuiteWorld, base: EnvConfig, **values: Any) -> dict:
    """A scenario's env as plain data: the ``world`` schema with every key of ``base`` when it is
    of the same world (else only its common keys, the placement rules and the seed), then
    ``values``; checked by the schema (an impossible value is a :class:`ConfigError` naming it).
    """
    schema = SCHEMAS[SuiteWorld(world).value]
    same = isinstance(base, schema)
    keys = [f.name for f in dataclasses.fields(schema) if f.name != "kind"]
    inherited = {k: getattr(base, k) for k in keys if same or k in COMMON_KEYS}
    env = schema(**{**inherited, **values})
    out = plain(env)
    for k in RUNTIME_KEYS:
        out.pop(k, None)
    return out


# ----------------------------------------------------------------------------------- files
def write_scenarios(path: str | Path, scenarios: list[Scenario], materialize: bool = False) -> Path:
    """Write scenarios as JSON Lines (materialized when asked: see the module docstring)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        for s in scenarios:
            d = s.to_dict()
            if materialize:
                d.update(materialize_scenario(s))
            f.write(json.dumps(d, separators=(",", ":")) + "\n")
    tmp.replace(path)
    return path


def read_scenarios(path: str | Path, maps_dir: str | Path | None = None) -> list[Scenario]:
    """Read a scenario file, checking every line's hash.

    Args:
        path: the ``.jsonl`` file.
        maps_dir: where to look for a map or scen file whose recorded path does not exist (by
            file name), e.g. a file written on another machine.

    Raises:
        ConfigError: a missing file, or a line that is not a scenario or whose hash disagrees
            with its ``env``, naming the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"suite.scenarios={path}: no such file")
    out = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
            env = d["env"]
            if not isinstance(env, dict) or "kind" not in env:
                raise KeyError("env.kind")
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise ConfigError(f"{path}:{lineno}: not a scenario line ({e})") from None
        want = scenario_hash(env)
        if d.get("hash") and d["hash"] != want:
            raise ConfigError(
                f"{path}:{lineno}: hash {d['hash']} disagrees with its env (content hash {want})"
            )
        s = Scenario.from_dict(d)
        for key in ("map", "scen"):
            p = s.env.get(key)
            if p and not Path(p).exists() and maps_dir is not None:
                alt = Path(maps_dir) / Path(p).name
                if alt.exists():
                    s.env[key] = str(alt)
        out.append(s)
    return out


# ----------------------------------------------------------------------------------- worlds
_GRIDS: OrderedDict[str, tuple[Grid, np.ndarray | None, np.ndarray | None]] = OrderedDict()
_GRID_CACHE_SIZE = 2


def env_config(scenario: Scenario, distance_cache_mb: int | None = None) -> EnvConfig:
    """The scenario's env as its typed config (for :func:`make_grid` and :func:`make_env`).

    Raises:
        ConfigError: an env that its world's schema refuses (an unknown world or key, a wrong
            type, an impossible value), naming the scenario.
    """
    values = dict(scenario.env)
    kind = values.get("kind")
    if kind not in SCHEMAS:
        raise ConfigError(
            f"scenario {scenario.hash}: env.kind={kind!r}; expected one of {', '.join(SCHEMAS)}"
        )
    if distance_cache_mb is not None:
        values["distance_cache_mb"] = int(distance_cache_mb)
    try:
        return from_plain(SCHEMAS[kind], values)
    except (OmegaConfBaseException, ConfigError) as e:
        first = str(e).strip().splitlines()[0]
        raise ConfigError(f"scenario {scenario.hash}: bad env ({first})") from None


def build_world(
    scenario: Scenario, distance_cache_mb: int | None = None
) -> tuple[Grid, np.ndarray | None, np.ndarray | None]:
    """The scenario's grid and given starts and goals (None: drawn from the seed).

    The last two worlds are cached per process: scenarios of one map (or of one maze seed at
    several team sizes) share the grid and its distance fields.
    """
    e = scenario.env
    world_keys = ["kind", "map", "size", "density", "corridor_length", "go_straight"]
    if e["kind"] == "maze":
        world_keys.append("seed")
    key = json.dumps(
        {
            "world": {k: e.get(k) for k in world_keys},
            "scen": e.get("scen"),
            "n": e["num_agents"] if e.get("scen") else None,
        },
        sort_keys=True,
    )
    if key in _GRIDS:
        _GRIDS.move_to_end(key)
        return _GRIDS[key]
    built = make_grid(env_config(scenario, distance_cache_mb))
    _GRIDS[key] = built
    while len(_GRIDS) > _GRID_CACHE_SIZE:
        _GRIDS.popitem(last=False)
    return built


def build_env(
    scenario: Scenario,
    observation: ObservationConfig | None = None,
    conventions: ConventionsConfig | None = None,
    rewards: RewardConfig | None = None,
    distance_cache_mb: int | None = None,
) -> Environment:
    """The scenario's environment, through :func:`primal2.env.factory.make_env`.

    Args:
        scenario: the task.
        observation, conventions, rewards: the planner's view of the world (not part of the
            task; their defaults where None).
        distance_cache_mb: the memory bound of the distance fields (default: the env schema's).
    """
    grid, starts, goals = build_world(scenario, distance_cache_mb)
    return make_env(
        env_config(scenario, distance_cache_mb),
        observation,
        conventions,
        rewards,
        grid=grid,
        starts=starts,
        goals=goals,
    )


def world_digest(grid: Grid, starts: np.ndarray, goals: np.ndarray) -> str:
    """16 hex digits of the SHA-256 of the obstacles, starts and first goals: equal digests mean
    the same task (with the seed, which fixes the later goals)."""
    h = hashlib.sha256()
    h.update(np.asarray(grid.shape, dtype=np.int64).tobytes())
    h.update(np.packbits(grid.obstacles).tobytes())
    h.update(np.asarray(starts, dtype=np.int64).tobytes())
    h.update(np.asarray(goals, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def env_digest(env: Environment) -> str:
    """:func:`world_digest` of an environment's world, starts and first goals."""
    env.reset()
    return world_digest(env.grid, env.state.positions, env.state.goals)


def goal_sequences(env: Environment, length: int) -> np.ndarray:
    """``(N, length, 2)`` the first ``length`` goals of every agent (the first goal included)."""
    env.reset()
    n = env.num_agents
    out = np.empty((n, length, 2), dtype=np.int64)
    out[:, 0] = env.state.goals
    agents = np.arange(n)
    for k in range(1, length):
        out[:, k] = env.goal_sequences.following(agents, np.full(n, k - 1), out[:, k - 1])
    return out


def materialize_scenario(scenario: Scenario) -> dict:
    """The fields of a materialized scenario line: ``world``, ``starts``, ``goals``,
    ``goal_sequences`` (lifelong) and ``digest``."""
    env = build_env(scenario)
    s = env.state
    out = {
        "world": env.grid.to_strings(),
        "starts": s.positions.tolist(),
        "goals": s.goals.tolist(),
        "digest": world_digest(env.grid, s.positions, s.goals),
    }
    if env.mode == Mode.lifelong:
        length = env.max_steps // env.goal_sequences.new_goal_distance + 3
        out["goal_sequences"] = goal_sequences(env, length).tolist()
    return out
