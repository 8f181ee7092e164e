"""Expert-demonstration datasets: recording on Ray workers, the manifest, and resuming.

A dataset is a folder ``ROOT/NAME/`` of episode files (the format of :mod:`primal2.data.episode_file`,
with the expert as ``planner``), one per episode, ``episode_000000.mcap`` ..., and a
``manifest.json``:

.. code-block:: json

    {"manifest_version": 1, "episode_format_version": 1, "name": "...",
     "expert": "odrmstar",
     "config": {"seed": 0, "size_range": [10, 70], ..., "expert": {...}},
     "episodes": [{"index": 0, "file": "episode_000000.mcap", "seed": 123, "world": {...},
                   "steps": 64, "agents": 8, "goals_reached": 11, "timed_out": false,
                   "failed": false, "expert_seconds": 0.41, "bytes": 9731, "sha256": "..."},
                  ...]}

Episodes follow the paper's training randomization (Sec. V-A-3), the worlds a learner trains on
(:func:`primal2.env.randomization.training_env`): each gets a maze whose size, density and
corridor length are drawn uniformly from ``dataset.worlds.*_range``, and a team from
``dataset.worlds.team_range``, from a seed derived from ``(dataset.seed, i)`` alone, so a rerun
rebuilds the same worlds, teams, starts and goal sequences.

Resuming: rerunning the same command skips every episode listed in the manifest whose file is
present with a matching hash. Anything else (a ``.mcap.tmp`` left by a crash, a file missing from
the manifest or whose hash disagrees) is recorded again. A config that differs from the
manifest's is an error, since mixing episodes of two configs would corrupt the dataset; raising
``dataset.episodes`` is allowed and records only the new episodes.

Files are only ever written by the driver process: a worker returns the bytes of its episode, the
driver writes them to ``*.mcap.tmp`` and renames them, so the dataset folder never holds a
half-written file under a final name, and workers of a remote cluster (``ray.address``) need no
shared file system.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from primal2.data.config import DatasetConfig
from primal2.data.episode_file import FORMAT_VERSION, write_rollout
from primal2.env.config import MazeEnvConfig, TrainingWorldsConfig
from primal2.env.factory import world_meta
from primal2.env.randomization import generated_identity, training_env
from primal2.errors import ConfigError, Primal2Error
from primal2.parallel import RayConfig, TaskFailed, ray_session, task_map
from primal2.plain import plain
from primal2.planners.base import make_planner
from primal2.planners.config import PlannerConfig
from primal2.progress import Progress
from primal2.world.maze import maze_side

MANIFEST_NAME = "manifest.json"
MANIFEST_VERSION = 1
#: Seconds between manifest rewrites while recording (a crash loses at most this much work).
MANIFEST_SAVE_INTERVAL = 1.0


class DatasetError(Primal2Error):
    """A dataset whose manifest is unreadable, of another version, or disagrees with its files."""


# ----------------------------------------------------------------------------------- identity
def dataset_identity(dataset: DatasetConfig, expert: PlannerConfig) -> dict:
    """What must match between a dataset's manifest and a rerun: everything that decides the
    content of an episode (so not ``name``, ``root`` or ``episodes``).

    The flat dict manifests have always held: ``seed``, ``size_range``, ``density_range``,
    ``corridor_length_range``, ``num_agents``, ``mode``, ``max_steps``, ``go_straight``,
    ``corridor_placement``, ``start_goal_distance``, ``new_goal_distance`` and ``expert`` (its
    full config). Settings that came later add a key only where they change an episode, so that
    a dataset recorded before them keeps its identity: ``team_range`` (instead of ``num_agents``)
    for a range of team sizes, ``warehouse_fraction`` when some episodes play the warehouse,
    ``max_fill`` when the cap can cut a team (see :func:`_cap_can_bind`), and the generated
    worlds' and team curriculum's keys where they are on
    (:func:`primal2.env.randomization.generated_identity`).
    """
    w = plain(dataset.worlds)
    lo, hi = w["team_range"]
    team = {"num_agents": lo} if lo == hi else {"team_range": [lo, hi]}
    identity = {
        "seed": int(dataset.seed),
        "size_range": w["size_range"],
        "density_range": w["density_range"],
        "corridor_length_range": w["corridor_length_range"],
        **team,
        "mode": w["mode"],
        "max_steps": int(dataset.max_steps),
        "go_straight": w["go_straight"],
        "corridor_placement": w["corridor_placement"],
        "start_goal_distance": w["start_goal_distance"],
        "new_goal_distance": w["new_goal_distance"],
    }
    if w["warehouse_fraction"] > 0:
        identity["warehouse_fraction"] = w["warehouse_fraction"]
    if _cap_can_bind(dataset.worlds):
        identity["max_fill"] = w["max_fill"]
    identity.update(generated_identity(dataset.worlds))
    return {**identity, "expert": plain(expert)}


def _cap_can_bind(worlds: TrainingWorldsConfig) -> bool:
    """Whether ``max_fill`` can cut a team below its draw: on the warehouse, or on the smallest,
    densest maze the ranges allow (the recorder had no cap before, so a cap that never binds
    leaves the episodes as they were)."""
    if worlds.warehouse_fraction > 0:
        return True
    side = maze_side(int(worlds.size_range[0]))
    # Drawn densities are rounded to 4 decimals, so none exceeds the rounded maximum.
    fewest_free = int(side * side * (1 - round(float(worlds.density_range[1]), 4)))
    return int(worlds.team_range[1]) > int(float(worlds.max_fill) * fewest_free)


def episode_file(index: int) -> str:
    """The file name of dataset episode ``index``."""
    return f"episode_{int(index):06d}.mcap"


# ----------------------------------------------------------------------------------- one episode
def record_episode(index: int, dataset: DatasetConfig, expert: PlannerConfig) -> tuple[dict, bytes]:
    """Run the expert on dataset episode ``index`` and return its manifest entry and the
    file's bytes.

    The episode is :func:`primal2.env.randomization.training_env`'s episode ``index`` of
    ``dataset.worlds`` and ``dataset.seed``. This runs on a Ray worker (or in the driver with
    ``ray.enabled=false``); it writes nothing outside a private temporary folder.

    Raises:
        ConfigError: no drawn world can hold the team, or the expert rejects its config.
    """
    try:
        env, env_cfg = training_env(dataset.worlds, dataset.seed, index, dataset.max_steps)
    except Primal2Error as e:
        raise ConfigError(f"dataset.worlds: {e}") from None
    planner = make_planner(expert)
    meta = {
        "planner": expert.name,
        **world_meta(env, env_cfg),
        "corridor_placement": env_cfg.corridor_placement,
        "start_goal_distance": env_cfg.start_goal_distance,
        "new_goal_distance": env_cfg.new_goal_distance,
        "dataset_index": int(index),
        "planner_config": plain(expert),
    }
    file = episode_file(index)
    with tempfile.TemporaryDirectory(prefix="primal2-record-") as tmp:
        path = Path(tmp) / file
        result = write_rollout(path, env, planner, meta)
        if result.interrupted:
            raise KeyboardInterrupt
        data = path.read_bytes()
    grid = env.grid
    if isinstance(env_cfg, MazeEnvConfig):
        world: dict[str, Any] = {
            "size": env_cfg.size,
            "density": env_cfg.density,
            "corridor_length": env_cfg.corridor_length,
        }
    else:
        world = {"map": grid.name}
    world.update(
        height=grid.height, width=grid.width, obstacle_fraction=round(grid.obstacle_fraction, 4)
    )
    entry = {
        "index": int(index),
        "file": file,
        "seed": env_cfg.seed,
        "world": world,
        "steps": int(result.metrics["steps"]),
        "agents": env.num_agents,
        "goals_reached": int(result.metrics["goals_reached"]),
        "timed_out": bool(result.timed_out),
        "failed": bool(result.failed),
        "expert_seconds": round(float(np.sum(result.step_seconds)), 6),
    }
    return entry, data


# ----------------------------------------------------------------------------------- manifest
def sha256_file(path: str | Path) -> str:
    """The hex sha256 of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Manifest:
    """The ``manifest.json`` of a dataset folder.

    Attributes:
        folder: the dataset folder.
        data: the manifest without its episodes.
        episodes: ``{index: entry}``.
    """

    def __init__(self, folder: Path, data: dict, episodes: dict[int, dict]):
        self.folder = Path(folder)
        self.data = data
        self.episodes = episodes
        self._saved_at = 0.0

    @property
    def path(self) -> Path:
        return self.folder / MANIFEST_NAME

    @classmethod
    def load(cls, folder: str | Path) -> Manifest:
        """Read and check a dataset's manifest.

        Raises:
            DatasetError: a missing, unparsable or foreign manifest, naming the file.
        """
        folder = Path(folder)
        path = folder / MANIFEST_NAME
        if not path.is_file():
            raise DatasetError(f"{path}: no such manifest (not a dataset folder?)")
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{path}: unreadable manifest ({e})") from None
        if not isinstance(data, dict):
            raise DatasetError(f"{path}: the manifest is not a JSON object")
        version = data.get("manifest_version")
        if version != MANIFEST_VERSION:
            raise DatasetError(
                f"{path}: manifest_version {version!r}, but this primal2 reads version "
                f"{MANIFEST_VERSION}"
            )
        ep_version = data.get("episode_format_version")
        if ep_version != FORMAT_VERSION:
            raise DatasetError(
                f"{path}: episodes of format_version {ep_version!r}, but this primal2 reads "
                f"version {FORMAT_VERSION}"
            )
        episodes: dict[int, dict] = {}
        raw = data.pop("episodes", [])
        if not isinstance(raw, list):
            raise DatasetError(f"{path}: 'episodes' must be a list")
        for k, e in enumerate(raw):
            if not isinstance(e, dict) or not {"index", "file", "sha256", "steps"} <= set(e):
                raise DatasetError(f"{path}: episode entry {k} lacks index, file, sha256 or steps")
            episodes[int(e["index"])] = e
        if "config" not in data:
            raise DatasetError(f"{path}: the manifest has no 'config'")
        return cls(folder, data, episodes)

    @classmethod
    def create(cls, folder: str | Path, name: str, identity: dict) -> Manifest:
        data = {
            "manifest_version": MANIFEST_VERSION,
            "episode_format_version": FORMAT_VERSION,
            "name": name,
            "expert": identity["expert"]["name"],
            "config": identity,
        }
        return cls(Path(folder), data, {})

    def check_identity(self, identity: dict, expert_defaults: dict | None = None) -> None:
        """Raise a :class:`ConfigError` naming the config keys where ``identity`` differs.

        ``expert_defaults`` (the expert schema's defaults, as plain data) stand in for expert
        keys the manifest lacks: a key added to a planner after the dataset was recorded keeps,
        at its default, the behaviour the planner had before it.
        """
        old = dict(self.data["config"])
        if expert_defaults and isinstance(old.get("expert"), dict):
            if old["expert"].get("name") == expert_defaults.get("name"):
                old["expert"] = {**expert_defaults, **old["expert"]}
        if old == identity:
            return
        before, after = _settings(old), _settings(identity)
        diffs = [
            f"{k}: {before.get(k)!r} -> {after.get(k)!r}"
            for k in sorted(set(before) | set(after))
            if before.get(k) != after.get(k)
        ]
        raise ConfigError(
            f"{self.path} was recorded with another config ({'; '.join(diffs)}); use another "
            "dataset.name, or restore the recorded config to resume"
        )

    def save(self, force: bool = True) -> None:
        """Write the manifest atomically (only every :data:`MANIFEST_SAVE_INTERVAL` s unless
        ``force``)."""
        now = time.monotonic()
        if not force and now - self._saved_at < MANIFEST_SAVE_INTERVAL:
            return
        self._saved_at = now
        # The header is indented; each episode takes one line, so the file reads and diffs well.
        head = json.dumps(self.data, indent=1)[:-2]
        rows = ",\n".join("  " + json.dumps(self.episodes[i]) for i in sorted(self.episodes))
        text = f'{head},\n "episodes": [\n{rows}\n ]\n}}\n' if rows else None
        if text is None:
            text = json.dumps({**self.data, "episodes": []}, indent=1) + "\n"
        tmp = self.path.with_name(MANIFEST_NAME + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, self.path)

    def problem(self, index: int, hash_check: bool = True) -> str | None:
        """Why listed episode ``index`` cannot be used (None if its file is sound)."""
        e = self.episodes[index]
        path = self.folder / e["file"]
        if not path.is_file():
            return f"{path}: listed in {self.path} but missing"
        if hash_check and sha256_file(path) != e["sha256"]:
            return f"{path}: content hash disagrees with {self.path} (corrupt or replaced)"
        return None


def _settings(identity: dict) -> dict[str, Any]:
    """An identity's values under the config keys that set them (``dataset.worlds.team_range``
    for ``num_agents``), for messages that name what changed."""
    out: dict[str, Any] = {}
    for k, v in identity.items():
        if k == "expert" and isinstance(v, dict):
            out.update({f"expert.{j}": x for j, x in v.items()})
            continue
        if k == "num_agents":
            k, v = "team_range", [v, v]
        out[f"dataset.{k}" if k in ("seed", "max_steps") else f"dataset.worlds.{k}"] = v
    return out


# ----------------------------------------------------------------------------------- recording
@dataclass
class RecordSummary:
    """What :func:`record_dataset` did."""

    folder: str
    expert: str
    episodes: int
    recorded: int = 0
    skipped: int = 0
    redone: int = 0
    steps: int = 0
    seconds: float = 0.0
    timed_out: int = 0
    workers: int = 1

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds if self.seconds > 0 else 0.0

    def as_dict(self) -> dict:
        return {
            **dataclasses.asdict(self),
            "seconds": round(self.seconds, 3),
            "steps_per_second": round(self.steps_per_second, 2),
        }


def dataset_folder(dataset: DatasetConfig) -> Path:
    """``ROOT/NAME`` of a dataset config, raising a clear error when the name is missing."""
    name = dataset.name
    if not name:
        raise ConfigError("dataset.name is required (e.g. dataset.name=demos)")
    if Path(name).name != name or name in (".", ".."):
        raise ConfigError(f"dataset.name={name!r} must be a plain folder name")
    return Path(dataset.root) / name


def plan_resume(manifest: Manifest, episodes: int) -> tuple[list[int], int]:
    """The episode indices still to record, and how many of them redo a bad or stray file.

    Leftover ``*.mcap.tmp`` files are deleted; listed episodes whose file is missing or whose
    hash disagrees are dropped from the manifest.
    """
    folder = manifest.folder
    half_written = set()
    for tmp in folder.glob("*.mcap.tmp"):
        half_written.add(tmp.name[: -len(".tmp")])
        tmp.unlink()
    todo, redone = [], 0
    for i in range(episodes):
        file = episode_file(i)
        if i in manifest.episodes:
            if manifest.problem(i) is None:
                continue
            del manifest.episodes[i]
            redone += 1
        elif (folder / file).exists() or file in half_written:
            # Finished after the last manifest save, cut off mid-write, or foreign: redo it.
            redone += 1
        todo.append(i)
    return todo, redone


def record_dataset(
    dataset: DatasetConfig, expert: PlannerConfig, ray: RayConfig, progress: bool = True
) -> RecordSummary:
    """Record (or resume) a dataset: ``dataset.episodes`` expert episodes in ``ROOT/NAME``.

    Args:
        dataset: what to record, and where.
        expert: the expert planner (any planner); it travels to the Ray workers as is.
        ray: where the episodes run (``ray.enabled=false``: one at a time in this process).
        progress: show the episodes done, the time left, the expert steps per second and the
            expert timeouts on stderr.

    Raises:
        ConfigError: a bad dataset config, or one that differs from the existing manifest.
        DatasetError: an unreadable manifest, or a Ray worker that died.
    """
    folder = dataset_folder(dataset)
    identity = dataset_identity(dataset, expert)
    folder.mkdir(parents=True, exist_ok=True)
    if (folder / MANIFEST_NAME).exists():
        manifest = Manifest.load(folder)
        manifest.check_identity(identity, plain(type(expert)()))
    else:
        manifest = Manifest.create(folder, dataset.name, identity)
        manifest.save()
    todo, redone = plan_resume(manifest, dataset.episodes)
    summary = RecordSummary(
        folder=str(folder),
        expert=expert.name,
        episodes=dataset.episodes,
        skipped=dataset.episodes - len(todo),
        redone=redone,
    )
    bar = Progress(total=len(todo), desc=f"record {dataset.name}", unit="ep", enabled=progress)
    t0 = time.perf_counter()

    def commit(entry: dict, data: bytes) -> None:
        path = folder / entry["file"]
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
        entry["bytes"] = len(data)
        entry["sha256"] = hashlib.sha256(data).hexdigest()
        manifest.episodes[entry["index"]] = entry
        manifest.save(force=False)
        summary.recorded += 1
        summary.steps += entry["steps"]
        summary.timed_out += int(entry["timed_out"])
        summary.seconds = time.perf_counter() - t0
        bar.update(1, steps_s=round(summary.steps_per_second), timeouts=summary.timed_out)

    try:
        if todo and ray.enabled:
            with ray_session(ray) as cpus:
                summary.workers = cpus
                try:
                    for _, (entry, data) in task_map(
                        record_episode, todo, (dataset, expert), cpus=cpus
                    ):
                        commit(entry, data)
                except TaskFailed as e:
                    raise DatasetError(
                        f"episode {e.item}: {e}; the {summary.recorded} episodes finished so "
                        "far are kept, rerun the same command to resume"
                    ) from None
        else:
            for i in todo:
                commit(*record_episode(i, dataset, expert))
    finally:
        bar.close()
        manifest.save()
        summary.seconds = time.perf_counter() - t0
    return summary
