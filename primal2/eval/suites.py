"""Test suites: the grids of scenario cells of the paper's Sec. VI, expanded from ``suite.*``.

A suite (``conf/suite/NAME.yaml``, schema :class:`primal2.eval.config.SuiteConfig`) lists values per
axis: team sizes, and either maze world sides, densities and corridor lengths (``world: maze``) or
moving.ai maps (``world: movingai``). Every combination is a *cell*; every cell holds
``scenarios_per_cell`` scenarios whose seeds are ``seed + i``, so scenario ``i`` of every cell of
one world shares its maze across team sizes (and across planners: every planner faces identical
scenarios).

Each axis is named explicitly by the suite (``suite.team_sizes``, ``suite.sizes``,
``suite.densities``, ``suite.corridor_lengths``, ``suite.maps``); an axis left empty takes the
single value of the matching env key (``team_sizes`` <- ``env.num_agents``, ``sizes`` <-
``env.size``, ``densities`` <- ``env.density``, ``corridor_lengths`` <- ``env.corridor_length``,
``maps`` <- ``env.map``), as do ``suite.mode`` (None: ``env.mode``) and ``suite.seed`` (None:
``env.seed``). A listed axis is the suite's: a sweep narrows it with the suite key itself
(``-m suite=paper_lifelong suite.densities=[0.3],[0.65]``), and a sweep over ``env.*`` keys
sweeps the axes a suite leaves empty (``-m suite=smoke env.density=0.3,0.65``).

The other env keys (the placement rules ``corridor_placement``, ``start_goal_distance``,
``new_goal_distance``, and ``go_straight``) come from the env config as they are; ``env.scen``
and ``env.max_steps`` are not used: with ``suite.starts=scen``, scenario ``i`` of a moving.ai
cell reads ``MAP-random-{i+1}.scen`` beside the map, where it exists and has a row per agent
(else its starts are drawn from the seed).

Episode lengths follow the paper unless ``suite.max_steps`` is set: one-shot (and classic) 320 /
480 / 640 steps, lifelong 128 / 192 / 256 steps, for worlds of side <= 43 / <= 83 / larger cells
(the paper's 20 and 40 / 80 / 160 worlds are 23 and 43 / 83 / 163 cells; a moving.ai map counts
its longer side). Every planner gets the same step limit: the paper states its one-shot limits for
PRIMAL and PRIMAL2 and bounds its centralized planners by their 60 s timeout; here a centralized
plan longer than the limit counts as a failure too.

Left out: maze teams larger than ``max_agents[size]`` (the paper's exclusions: no >= 64 agents at
size 20, no >= 256 at 40, no 1024 at 80), and moving.ai teams larger than ``max_fill`` of the
map's free cells.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable
from pathlib import Path
from typing import Any

from primal2.env.config import EnvConfig, MazeEnvConfig, Mode, MovingAIEnvConfig
from primal2.errors import ConfigError
from primal2.eval.config import Starts, SuiteConfig, SuiteWorld
from primal2.eval.scenarios import Scenario, read_scenarios, scenario_env
from primal2.world.maze import maze_side
from primal2.world.movingai import read_map

#: Episode lengths by mode: ``(largest world side in cells, steps)``, the last for any side.
EPISODE_LENGTHS = {
    Mode.oneshot: ((43, 320), (83, 480), (None, 640)),
    Mode.classic: ((43, 320), (83, 480), (None, 640)),
    Mode.lifelong: ((43, 128), (83, 192), (None, 256)),
}


def paper_episode_length(mode: Mode | str, side: int) -> int:
    """The paper's episode length for a world of ``side`` cells (its longer side)."""
    for limit, steps in EPISODE_LENGTHS[Mode(mode)]:
        if limit is None or side <= limit:
            return steps
    raise AssertionError("unreachable")


def _axis(listed: list, fallback: Any, suite_key: str, env_key: str, env: EnvConfig) -> list:
    """A suite axis: its listed values, or else the single value of ``env.KEY`` (``fallback``,
    None where the env's world has no such key)."""
    if listed:
        return list(listed)
    if fallback is None:
        raise ConfigError(
            f"suite.{suite_key} is empty and env.{env_key} is not set (env.kind="
            f"{env.kind.value}); give suite.{suite_key}=[...]"
        )
    return [fallback]


def expand_suite(suite: SuiteConfig, env: EnvConfig) -> list[Scenario]:
    """The scenarios of a suite.

    Args:
        suite: the suite's axes and rules.
        env: the env config; it fills the axes the suite leaves empty, and gives the placement
            rules.

    Returns:
        The scenarios, cell by cell (world, then team size, then index).

    Raises:
        ConfigError: a missing maps folder or map, or an axis that is empty with no env key to
            fill it.
    """
    maze = env if isinstance(env, MazeEnvConfig) else None
    mode = Mode(suite.mode if suite.mode is not None else env.mode)
    base_seed = suite.seed if suite.seed is not None else env.seed
    team_sizes = _axis(suite.team_sizes, env.num_agents, "team_sizes", "num_agents", env)
    count = suite.scenarios_per_cell
    out: list[Scenario] = []

    def add(cell: str, n: int, steps: int, scens: Callable[[int], str | None] | None, **values):
        """The cell's scenarios: one env checked by the schema, then its seeds (and scens)."""
        one = scenario_env(
            suite.world, env, mode=mode, num_agents=n, max_steps=steps, seed=base_seed, **values
        )
        for i in range(count):
            e = {**one, "seed": base_seed + i}
            if scens is not None:
                e["scen"] = scens(i)
            out.append(Scenario(env=e, suite=suite.name, cell=cell, index=i))

    if suite.world == SuiteWorld.maze:
        sizes = _axis(suite.sizes, maze and maze.size, "sizes", "size", env)
        densities = _axis(suite.densities, maze and maze.density, "densities", "density", env)
        lengths = _axis(
            suite.corridor_lengths,
            maze and maze.corridor_length,
            "corridor_lengths",
            "corridor_length",
            env,
        )
        limits = {int(k): int(v) for k, v in suite.max_agents.items()}
        for size, density, length in itertools.product(sizes, densities, lengths):
            steps = suite.max_steps or paper_episode_length(mode, maze_side(size))
            for n in team_sizes:
                if size in limits and n > limits[size]:
                    continue
                cell = f"{mode.value}/maze-s{size}-d{density:g}-c{length}/n{n}"
                add(cell, n, steps, None, size=size, density=density, corridor_length=length)
    else:
        given = env.map if isinstance(env, MovingAIEnvConfig) else None
        scen_starts = suite.starts == Starts.scen
        for map_path in resolve_maps(_axis(suite.maps, given, "maps", "map", env), suite.maps_dir):
            grid = read_map(map_path)
            steps = suite.max_steps or paper_episode_length(mode, max(grid.shape))
            limit = suite.max_fill * grid.num_free
            for n in team_sizes:
                if n > limit:
                    continue
                cell = f"{mode.value}/{map_path.stem}/n{n}"
                scens = functools.partial(_scen_of, map_path, n) if scen_starts else None
                add(cell, n, steps, scens, map=str(map_path), scen=None)
    return out


#: The moving.ai maps that ship with the package (primal2/maps).
SHIPPED_MAPS = Path(__file__).resolve().parents[1] / "maps"


def resolve_maps(names: list[str], maps_dir: str | None) -> list[Path]:
    """``.map`` paths of map names (looked up in ``maps_dir``, then among the
    :data:`SHIPPED_MAPS`; ``maps_dir`` None: only there) or paths.

    Raises:
        ConfigError: naming the missing folder or map.
    """
    folder = Path(maps_dir) if maps_dir else SHIPPED_MAPS
    out = []
    for name in names:
        name = str(name)
        if name.endswith(".map") or "/" in name:
            path = Path(name)
        else:
            if not folder.is_dir():
                raise ConfigError(
                    f"suite.maps_dir={maps_dir}: no such folder; point suite.maps_dir at the "
                    "moving.ai .map/.scen files"
                )
            path = folder / f"{name}.map"
            if not path.is_file() and (SHIPPED_MAPS / f"{name}.map").is_file():
                path = SHIPPED_MAPS / f"{name}.map"  # e.g. suite=unseen's, beside another folder
        if not path.is_file():
            raise ConfigError(f"suite.maps: {name}: no such map file {path}")
        out.append(path)
    return out


_SCEN_ROWS: dict[Path, int] = {}


def scen_file(map_path: Path, index: int, num_agents: int) -> Path | None:
    """Scenario ``index``'s moving.ai scen, ``MAP-random-{index + 1}.scen`` beside the map, if it
    exists and has at least ``num_agents`` rows (else None: random starts)."""
    path = map_path.with_name(f"{map_path.stem}-random-{index + 1}.scen")
    if not path.is_file():
        return None
    if path not in _SCEN_ROWS:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
        _SCEN_ROWS[path] = len(lines) - int(bool(lines) and lines[0].lower().startswith("version"))
    return path if _SCEN_ROWS[path] >= num_agents else None


def _scen_of(map_path: Path, num_agents: int, index: int) -> str | None:
    path = scen_file(map_path, index, num_agents)
    return None if path is None else str(path)


def load_scenarios(suite: SuiteConfig, env: EnvConfig) -> list[Scenario]:
    """The scenarios of ``task=evaluate``: ``suite.scenarios`` (a file) if set, else the suite's
    cells (:func:`expand_suite`)."""
    if suite.scenarios:
        return read_scenarios(suite.scenarios, maps_dir=suite.maps_dir or SHIPPED_MAPS)
    return expand_suite(suite, env)
