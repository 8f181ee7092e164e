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

Episodes follow the paper's training randomization (Sec. V-A-3): each gets a maze whose size,
density and corridor length are drawn uniformly from ``dataset.*_range``, from a seed derived from
``(dataset.seed, i)`` alone, so a rerun rebuilds the same worlds, starts and goal sequences.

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

import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from primal2.data.episode_file import FORMAT_VERSION, write_rollout
from primal2.env.config import (
    ConventionsConfig,
    MazeEnvConfig,
    Mode,
    ObservationConfig,
    RewardConfig,
)
from primal2.errors import ConfigError, Primal2Error

MANIFEST_NAME = "manifest.json"
MANIFEST_VERSION = 1
#: Seconds between manifest rewrites while recording (a crash loses at most this much work).
MANIFEST_SAVE_INTERVAL = 1.0


class DatasetError(Primal2Error):
    """A dataset whose manifest is unreadable, of another version, or disagrees with its files."""


# ----------------------------------------------------------------------------------- config
def to_plain(cfg: Any) -> dict:
    """A config node (DictConfig, dataclass instance or dict) as plain JSON-able containers."""
    if isinstance(cfg, dict):
        cfg = OmegaConf.create(cfg)
    elif dataclasses.is_dataclass(cfg):
        cfg = OmegaConf.structured(cfg)
    if not isinstance(cfg, DictConfig):
        raise TypeError(f"expected a config node, got {type(cfg).__name__}")
    return json.loads(json.dumps(OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)))


def _check_range(d: dict, key: str, integer: bool, low: float, high: float | None) -> None:
    r = d[key]
    if not isinstance(r, list) or len(r) != 2:
        raise ConfigError(f"dataset.{key}={r!r} must be a list [min, max]")
    lo, hi = r
    if integer and not (float(lo).is_integer() and float(hi).is_integer()):
        raise ConfigError(f"dataset.{key}={r!r} must hold integers")
    if lo > hi or lo < low or (high is not None and hi >= high):
        bound = f"[{low}, {high})" if high is not None else f">= {low}"
        raise ConfigError(f"dataset.{key}={r!r} must satisfy min <= max, within {bound}")


def dataset_identity(dataset: Any, expert: Any) -> dict:
    """What must match between a dataset's manifest and a rerun: everything that decides the
    content of an episode (so not ``name``, ``root`` or ``episodes``)."""
    d = to_plain(dataset)
    e = to_plain(expert)
    if not e.get("name"):
        raise ConfigError("expert: no expert planner selected (e.g. expert=odrmstar)")
    _check_range(d, "size_range", True, 1, None)
    _check_range(d, "density_range", False, 0.0, 1.0)
    _check_range(d, "corridor_length_range", True, 1, None)
    if d["num_agents"] < 1:
        raise ConfigError(f"dataset.num_agents={d['num_agents']} must be >= 1")
    if d["max_steps"] < 1:
        raise ConfigError(f"dataset.max_steps={d['max_steps']} must be >= 1")
    if d["episodes"] < 0:
        raise ConfigError(f"dataset.episodes={d['episodes']} must be >= 0")
    for k in ("name", "root", "episodes"):
        d.pop(k)
    return {**d, "expert": e}


@dataclass(frozen=True)
class EpisodeSpec:
    """The world of dataset episode ``index``, a pure function of ``(dataset.seed, index)``."""

    index: int
    seed: int
    size: int
    density: float
    corridor_length: int

    @property
    def file(self) -> str:
        return f"episode_{self.index:06d}.mcap"


def episode_spec(identity: dict, index: int) -> EpisodeSpec:
    """Draw episode ``index``'s world parameters and env seed (the training randomization)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(identity["seed"]), int(index)]))
    s_lo, s_hi = identity["size_range"]
    d_lo, d_hi = identity["density_range"]
    c_lo, c_hi = identity["corridor_length_range"]
    size = int(rng.integers(int(s_lo), int(s_hi) + 1))
    density = round(float(rng.uniform(d_lo, d_hi)), 4)
    corridor_length = int(rng.integers(int(c_lo), int(c_hi) + 1))
    seed = int(rng.integers(0, 2**31 - 1))
    return EpisodeSpec(int(index), seed, size, density, corridor_length)


# ----------------------------------------------------------------------------------- one episode
def record_episode(identity: dict, spec: EpisodeSpec) -> tuple[dict, bytes]:
    """Run the expert on one episode and return its manifest entry and the file's bytes.

    This runs on a Ray worker (or in the driver with ``ray.enabled=false``); it writes nothing
    outside a private temporary folder.

    Raises:
        Primal2Error: the world cannot hold the team, or the expert rejects the config.
    """
    from primal2.env.factory import make_env, world_meta
    from primal2.planners.base import make_planner

    expert = identity["expert"]
    env_cfg = MazeEnvConfig(
        size=spec.size,
        density=spec.density,
        corridor_length=spec.corridor_length,
        go_straight=identity["go_straight"],
        seed=spec.seed,
        num_agents=identity["num_agents"],
        mode=Mode(identity["mode"]),
        max_steps=identity["max_steps"],
        corridor_placement=identity["corridor_placement"],
        start_goal_distance=identity["start_goal_distance"],
        new_goal_distance=identity["new_goal_distance"],
    )
    try:
        env = make_env(
            SimpleNamespace(
                env=env_cfg,
                observation=ObservationConfig(),
                conventions=ConventionsConfig(),
                rewards=RewardConfig(),
            )
        )
    except Primal2Error as e:
        raise ConfigError(
            f"dataset episode {spec.index} (size {spec.size}, density {spec.density}, "
            f"corridor length {spec.corridor_length}): {e}"
        ) from None
    planner = make_planner(OmegaConf.create(expert))
    meta = {
        "planner": expert["name"],
        **world_meta(env, env_cfg),
        "corridor_placement": env_cfg.corridor_placement,
        "start_goal_distance": env_cfg.start_goal_distance,
        "new_goal_distance": env_cfg.new_goal_distance,
        "dataset_index": spec.index,
        "planner_config": expert,
    }
    with tempfile.TemporaryDirectory(prefix="primal2-record-") as tmp:
        path = Path(tmp) / spec.file
        result = write_rollout(path, env, planner, meta)
        if result.interrupted:
            raise KeyboardInterrupt
        data = path.read_bytes()
    entry = {
        "index": spec.index,
        "file": spec.file,
        "seed": spec.seed,
        "world": {
            "size": spec.size,
            "density": spec.density,
            "corridor_length": spec.corridor_length,
            "height": env.grid.height,
            "width": env.grid.width,
            "obstacle_fraction": round(env.grid.obstacle_fraction, 4),
        },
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

    def check_identity(self, identity: dict) -> None:
        """Raise a :class:`ConfigError` naming the keys where ``identity`` differs."""
        old = self.data["config"]
        if old == identity:
            return
        diffs = []
        for k in sorted(set(old) | set(identity)):
            if k == "expert" and isinstance(old.get(k), dict) and isinstance(identity.get(k), dict):
                for j in sorted(set(old[k]) | set(identity[k])):
                    if old[k].get(j) != identity[k].get(j):
                        diffs.append(f"expert.{j}: {old[k].get(j)!r} -> {identity[k].get(j)!r}")
            elif old.get(k) != identity.get(k):
                diffs.append(f"dataset.{k}: {old.get(k)!r} -> {identity.get(k)!r}")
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


# ----------------------------------------------------------------------------------- Ray
@contextlib.contextmanager
def ray_session(ray_cfg: Any) -> Iterator[int]:
    """Ray for the duration of a block: start a local cluster (``ray.num_cpus`` CPUs,
    ``ray.object_store_memory`` bytes, no dashboard) or join ``ray.address``; shut it down at the
    end unless it was already running. Yields the number of CPUs available to tasks.

    An address that nothing answers is a :class:`ConfigError` within seconds, not minutes of
    Ray's retries. A local cluster ends with the driver, even one killed with SIGKILL (see
    :mod:`primal2.data.ray_guard`).

    Ray's core installs its own SIGTERM handler, which aborts the process; the Python handlers
    of SIGINT and SIGTERM in place before ``ray.init`` (a training session's, which stop the run
    and checkpoint it) are put back after it."""
    import ray

    from primal2.data.ray_guard import Reaper, probe_address, short_join_timeouts

    owned = not ray.is_initialized()
    main = threading.current_thread() is threading.main_thread()
    handlers = (
        {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)} if main else {}
    )
    reaper = None
    if owned:
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "logging_level": logging.WARNING,
            "configure_logging": True,
        }
        address = ray_cfg.address if ray_cfg.address != "local" else None
        if address:
            probe_address(address)
            kwargs["address"] = address
            timeouts = short_join_timeouts()
        else:
            if ray_cfg.num_cpus < 1:
                raise ConfigError(f"ray.num_cpus={ray_cfg.num_cpus} must be >= 1")
            kwargs.update(
                num_cpus=int(ray_cfg.num_cpus),
                object_store_memory=int(ray_cfg.object_store_memory),
            )
            timeouts = contextlib.nullcontext()
            # The reaper reads /proc to find the session's processes.
            reaper = Reaper() if sys.platform.startswith("linux") else None
        try:
            with timeouts:
                context = ray.init(**kwargs)
        except BaseException as e:
            if reaper is not None:
                reaper.close()
            if not isinstance(e, (ConnectionError, ValueError, RuntimeError)):
                raise
            where = address or "a local cluster"
            raise ConfigError(f"ray: cannot start or join {where} ({e})") from None
        if reaper is not None:
            reaper.watch(context.address_info["session_dir"])
        for sig, handler in handlers.items():
            if handler is not None:
                signal.signal(sig, handler)
    try:
        yield max(1, int(ray.cluster_resources().get("CPU", 1)))
    finally:
        try:
            if owned:
                ray.shutdown()
        finally:
            if reaper is not None:
                reaper.close()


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


def dataset_folder(dataset: Any) -> Path:
    """``ROOT/NAME`` of a dataset config, raising a clear error when the name is missing."""
    name = dataset.name
    if not name:
        raise ConfigError("dataset.name is required (e.g. dataset.name=demos)")
    if Path(name).name != name or name in (".", ".."):
        raise ConfigError(f"dataset.name={name!r} must be a plain folder name")
    return Path(dataset.root) / name


def plan_resume(manifest: Manifest, identity: dict, episodes: int) -> tuple[list[int], int]:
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
        spec = episode_spec(identity, i)
        path = folder / spec.file
        if i in manifest.episodes:
            if manifest.problem(i) is None:
                continue
            del manifest.episodes[i]
            redone += 1
        elif path.exists() or spec.file in half_written:
            # Finished after the last manifest save, cut off mid-write, or foreign: redo it.
            redone += 1
        todo.append(i)
    return todo, redone


def record_dataset(dataset: Any, expert: Any, ray_cfg: Any, progress: bool = True) -> RecordSummary:
    """Record (or resume) a dataset: ``dataset.episodes`` expert episodes in ``ROOT/NAME``.

    Args:
        dataset: a :class:`primal2.config.DatasetConfig` node.
        expert: the expert's planner config node (any planner).
        ray_cfg: a :class:`primal2.config.RayConfig` node.
        progress: show a tqdm bar on stderr.

    Raises:
        ConfigError: a bad dataset config, or one that differs from the existing manifest.
        DatasetError: an unreadable manifest.
    """
    from tqdm import tqdm

    folder = dataset_folder(dataset)
    identity = dataset_identity(dataset, expert)
    folder.mkdir(parents=True, exist_ok=True)
    if (folder / MANIFEST_NAME).exists():
        manifest = Manifest.load(folder)
        manifest.check_identity(identity)
    else:
        manifest = Manifest.create(folder, dataset.name, identity)
        manifest.save()
    todo, redone = plan_resume(manifest, identity, int(dataset.episodes))
    summary = RecordSummary(
        folder=str(folder),
        expert=identity["expert"]["name"],
        episodes=int(dataset.episodes),
        skipped=int(dataset.episodes) - len(todo),
        redone=redone,
    )
    bar = tqdm(
        total=len(todo),
        unit="ep",
        desc=f"record {dataset.name}",
        disable=not progress,
        file=sys.stderr,
        mininterval=0.5,
        dynamic_ncols=True,
    )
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
        bar.set_postfix(steps_s=f"{summary.steps_per_second:.0f}", refresh=False)
        bar.update(1)

    specs = [episode_spec(identity, i) for i in todo]
    try:
        if specs and ray_cfg.enabled:
            _record_on_ray(identity, specs, ray_cfg, commit, summary)
        else:
            for spec in specs:
                commit(*record_episode(identity, spec))
    finally:
        bar.close()
        manifest.save()
        summary.seconds = time.perf_counter() - t0
    return summary


def _record_on_worker(identity: dict, spec: EpisodeSpec) -> tuple[dict, bytes]:
    """:func:`record_episode` on a Ray worker that holds one CPU.

    Compiled parallel kernels (observations, distance fields) run single-threaded there: with
    one thread team per worker, concurrent workers would oversubscribe the cores.
    """
    import numba

    numba.set_num_threads(1)
    return record_episode(identity, spec)


def _record_on_ray(identity: dict, specs: list[EpisodeSpec], ray_cfg: Any, commit, summary) -> None:
    """Run :func:`record_episode` on Ray workers, committing episodes as they finish."""
    import ray
    from ray.exceptions import RayError, RayTaskError

    with ray_session(ray_cfg) as cpus:
        summary.workers = cpus
        remote = ray.remote(num_cpus=1, max_retries=0)(_record_on_worker)
        ident_ref = ray.put(identity)
        pending = list(reversed(specs))
        in_flight: dict[Any, EpisodeSpec] = {}
        try:
            while pending or in_flight:
                while pending and len(in_flight) < 2 * cpus:
                    spec = pending.pop()
                    in_flight[remote.remote(ident_ref, spec)] = spec
                done, _ = ray.wait(list(in_flight), num_returns=1)
                for ref in done:
                    spec = in_flight.pop(ref)
                    try:
                        entry, data = ray.get(ref)
                    except RayTaskError as e:
                        cause = getattr(e, "cause", None)
                        if isinstance(cause, Primal2Error):
                            raise type(cause)(str(cause)) from None
                        raise
                    except RayError as e:
                        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
                        raise DatasetError(
                            f"episode {spec.index}: its Ray worker failed ({type(e).__name__}: "
                            f"{first}); the {summary.recorded} episodes finished so far are "
                            "kept, rerun the same command to resume"
                        ) from None
                    commit(entry, data)
        finally:
            for ref in in_flight:
                ray.cancel(ref, force=True)
