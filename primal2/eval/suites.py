"""Test suites: the grids of scenario cells of the paper's Sec. VI, expanded from ``suite.*``.

A suite (``conf/suite/NAME.yaml``, schema :class:`primal2.config.SuiteConfig`) lists values per
axis: team sizes, and either maze world sides, densities and corridor lengths (``world: maze``) or
moving.ai maps (``world: movingai``). Every combination is a *cell*; every cell holds
``scenarios_per_cell`` scenarios whose seeds are ``seed + i``, so scenario ``i`` of every cell of
one world shares its maze across team sizes (and across planners: every planner faces identical
scenarios).

The env keys select and restrict a suite:

1. an axis left empty (a suite key left None) takes the value of the matching ``env.*`` key:
   ``num_agents`` <- ``env.num_agents``, ``sizes`` <- ``env.size``, ``densities`` <-
   ``env.density``, ``corridor_lengths`` <- ``env.corridor_length``, ``maps`` <- ``env.map``,
   ``mode`` <- ``env.mode``, ``seed`` <- ``env.seed``;
2. an ``env.*`` key given on the command line (a Hydra override, sweeps included) replaces the
   axis with its single value, also where the suite lists values: ``-m suite=paper_lifelong
   env.density=0.3,0.65`` runs the paper suite one density per job, and ``env.max_steps=N``
   replaces the paper's episode length;
3. otherwise the suite's list holds.

The other env keys (the placement rules ``corridor_placement``, ``start_goal_distance``,
``new_goal_distance``, and ``go_straight``) come from the env config as they are; ``env.scen``
is not used: with ``suite.starts=scen``, scenario ``i`` of a moving.ai cell reads
``MAP-random-{i+1}.scen`` beside the map, where it exists and has a row per agent (else its
starts are drawn from the seed).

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

import itertools
from collections.abc import Collection
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from primal2.env.config import Mode
from primal2.errors import ConfigError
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


def env_overrides() -> set[str]:
    """The ``env.*`` keys given on the command line of this Hydra job (empty outside Hydra)."""
    from hydra.core.hydra_config import HydraConfig

    try:
        return env_override_keys(HydraConfig.get().overrides.task)
    except ValueError:
        return set()


def env_override_keys(overrides: Collection[str]) -> set[str]:
    """The ``env.*`` keys set by Hydra overrides (``env.density=0.3``, ``+env.x=1`` -> ``density``,
    ``x``); group choices such as ``env=movingai`` set no key."""
    out = set()
    for o in overrides:
        key = o.split("=", 1)[0].lstrip("+~")
        if key.startswith("env."):
            out.add(key[4:])
    return out


def _plain(node: Any) -> dict:
    return OmegaConf.to_container(node, resolve=True, enum_to_str=True) if node is not None else {}


class _Axes:
    """Resolves one axis by the three rules of the module docstring."""

    def __init__(self, suite: Any, env: dict, overrides: Collection[str]):
        self.suite, self.env, self.overrides = suite, env, set(overrides)

    def values(self, suite_key: str, env_key: str) -> list:
        listed = self.suite.get(suite_key)
        if env_key in self.overrides or listed is None or (isinstance(listed, list) and not listed):
            if env_key not in self.env or self.env[env_key] is None:
                raise ConfigError(
                    f"suite.{suite_key} is empty and env.{env_key} is not set (env.kind="
                    f"{self.env.get('kind')}); give suite.{suite_key}=..."
                )
            return [self.env[env_key]]
        return list(listed) if isinstance(listed, list) else [listed]


def expand_suite(suite_cfg: Any, env_cfg: Any, overrides: Collection[str] = ()) -> list[Scenario]:
    """The scenarios of a suite.

    Args:
        suite_cfg: a :class:`primal2.config.SuiteConfig` node.
        env_cfg: the ``env`` node (it fills the axes the suite leaves empty, and the placement
            rules).
        overrides: the ``env.*`` keys given on the command line (see :func:`env_overrides`).

    Returns:
        The scenarios, cell by cell (world, then team size, then index).

    Raises:
        ConfigError: an unknown world or start rule, a missing maps folder or map, or an axis that
            is empty with no env key to fill it.
    """
    suite = _plain(suite_cfg)
    env = _plain(env_cfg)
    axes = _Axes(suite, env, overrides)
    if suite.get("scenarios_per_cell", 1) < 1:
        raise ConfigError(f"suite.scenarios_per_cell={suite['scenarios_per_cell']} must be >= 1")
    mode = Mode(axes.values("mode", "mode")[0])
    base_seed = int(axes.values("seed", "seed")[0])
    team_sizes = [int(n) for n in axes.values("num_agents", "num_agents")]
    fixed_steps = env["max_steps"] if "max_steps" in axes.overrides else suite.get("max_steps")
    world = suite.get("world", "maze")
    common = {"mode": mode.value}
    out: list[Scenario] = []

    count = int(suite["scenarios_per_cell"])

    def add(cell: str, n: int, steps: int, i: int, **values: Any) -> None:
        e = scenario_env(
            world, env, **common, num_agents=n, max_steps=int(steps), seed=base_seed + i, **values
        )
        out.append(Scenario(env=e, suite=suite.get("name", ""), cell=cell, index=i))

    if world == "maze":
        sizes = [int(v) for v in axes.values("sizes", "size")]
        densities = [float(v) for v in axes.values("densities", "density")]
        lengths = [int(v) for v in axes.values("corridor_lengths", "corridor_length")]
        limits = {int(k): int(v) for k, v in (suite.get("max_agents") or {}).items()}
        for size, density, length in itertools.product(sizes, densities, lengths):
            steps = fixed_steps or paper_episode_length(mode, maze_side(size))
            for n in team_sizes:
                if size in limits and n > limits[size]:
                    continue
                cell = f"{mode.value}/maze-s{size}-d{density:g}-c{length}/n{n}"
                for i in range(count):
                    add(cell, n, steps, i, size=size, density=density, corridor_length=length)
    elif world == "movingai":
        starts = suite.get("starts", "random")
        if starts not in ("random", "scen"):
            raise ConfigError(f"suite.starts={starts!r}: expected random or scen")
        for map_path in resolve_maps(axes.values("maps", "map"), suite.get("maps_dir")):
            grid = read_map(map_path)
            steps = fixed_steps or paper_episode_length(mode, max(grid.shape))
            limit = float(suite.get("max_fill", 1.0)) * grid.num_free
            for n in team_sizes:
                if n > limit:
                    continue
                cell = f"{mode.value}/{map_path.stem}/n{n}"
                for i in range(count):
                    scen = scen_file(map_path, i, n) if starts == "scen" else None
                    add(cell, n, steps, i, map=str(map_path), scen=scen and str(scen))
    else:
        raise ConfigError(f"suite.world={world!r}: expected maze or movingai")
    return out


def resolve_maps(names: list[str], maps_dir: str | None) -> list[Path]:
    """``.map`` paths of map names (looked up in ``maps_dir``) or paths.

    Raises:
        ConfigError: naming the missing folder or map.
    """
    out = []
    for name in names:
        name = str(name)
        if name.endswith(".map") or "/" in name:
            path = Path(name)
        else:
            if not maps_dir or not Path(maps_dir).is_dir():
                raise ConfigError(
                    f"suite.maps_dir={maps_dir}: no such folder; point suite.maps_dir at the "
                    "moving.ai .map/.scen files"
                )
            path = Path(maps_dir) / f"{name}.map"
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


def load_scenarios(cfg: Any, overrides: Collection[str] | None = None) -> list[Scenario]:
    """The scenarios of ``task=evaluate``: ``suite.scenarios`` (a file) if set, else the suite's
    cells (:func:`expand_suite`, with this job's command-line ``env.*`` keys)."""
    if cfg.suite.scenarios:
        return read_scenarios(cfg.suite.scenarios, maps_dir=cfg.suite.maps_dir)
    if overrides is None:
        overrides = env_overrides()
    return expand_suite(cfg.suite, cfg.env, overrides)
