"""Reading demonstrations: episodes -> states -> observations, and the torch datasets.

Episode files hold states and actions, never observations. This module renders observations
(:class:`primal2.env.observation.Observer`) and valid-action masks
(:func:`primal2.env.conventions.valid_actions`) on the fly from the rebuilt states
(:class:`primal2.data.replay_state.EpisodeStates`), for any ``observation=`` and ``conventions=``
config, so one dataset serves every ablation.

- :class:`DatasetReader` lists the usable episodes of a dataset folder (checked against its
  manifest), a folder of ``.mcap`` files, one file, or a list of files, and yields them.
- :class:`EpisodeRenderer` renders one episode's states for one observation config.
- :class:`DemonstrationDataset` (map-style) has one item per recorded state ``(episode, t)``:
  the samples of all active agents at that step, rendered in one vectorized call.
  :func:`collate_agent_steps` concatenates items into a batch of agent-steps.
- :class:`AgentStepDataset` (iterable) yields single agent-step samples, sharded over DataLoader
  workers by episode, optionally shuffled.
- :func:`make_loader` builds a DataLoader of agent-step batches for either, with workers that are
  safe to start after the compiled kernels have run.

A sample is ``(maps (C, F, F) float32, goal_vector (3,) float32, valid (5,) bool, action int64)``:
what the agent saw, which actions the conventions allowed, and what the expert did. Samples are
kept whether or not the expert's action is valid under the conventions (experts do not follow
them); the learner's valid-action loss uses ``valid``.
"""

from __future__ import annotations

import warnings
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, IterableDataset, get_worker_info

from primal2.data.dataset import MANIFEST_NAME, DatasetError, Manifest
from primal2.data.episode_file import FORMAT_VERSION, Episode, read_episode, read_metadata
from primal2.data.replay_state import EpisodeStates
from primal2.env.config import ConventionsConfig, ObservationConfig
from primal2.env.conventions import blocking_map, valid_actions
from primal2.env.observation import Observer
from primal2.errors import EpisodeFormatError


# ----------------------------------------------------------------------------------- files
class DatasetReader:
    """The usable episodes of a source.

    Args:
        source: a dataset folder (with ``manifest.json``), a folder of ``.mcap`` files, one
            ``.mcap`` file, or a sequence of ``.mcap`` files.
        strict: raise on the first unusable file instead of skipping it with a warning.
        verify: with a manifest, check every file's sha256 against it.

    Attributes:
        files: ``(E,)`` paths of the usable episodes.
        steps: ``(E,)`` number of joint moves ``T`` of each.
        problems: one message per file that was left out, naming the file and what is wrong.

    Raises:
        DatasetError: a missing source, an unreadable manifest, or (``strict``) any bad file.
    """

    def __init__(
        self, source: str | Path | Sequence[str | Path], strict: bool = False, verify: bool = True
    ):
        self.files: list[Path] = []
        self.steps: list[int] = []
        self.problems: list[str] = []
        self.manifest: Manifest | None = None
        if isinstance(source, (str, Path)):
            src = Path(source)
            if not src.exists():
                raise DatasetError(f"{src}: no such dataset folder or episode file")
            if src.is_dir() and (src / MANIFEST_NAME).exists():
                self._from_manifest(src, verify)
            elif src.is_dir():
                self._from_files(sorted(src.glob("*.mcap")))
                if not self.files and not self.problems:
                    raise DatasetError(f"{src}: no .mcap episode files")
            else:
                self._from_files([src])
        else:
            self._from_files([Path(p) for p in source])
        if self.problems:
            if strict:
                raise DatasetError(self.problems[0])
            for p in self.problems:
                warnings.warn(f"skipping an episode file: {p}", stacklevel=2)

    def _from_manifest(self, folder: Path, verify: bool) -> None:
        try:
            m = Manifest.load(folder)
        except DatasetError as e:
            raise DatasetError(
                f"{e}; pass the .mcap files themselves to read them without the manifest"
            ) from None
        self.manifest = m
        listed = set()
        for i in sorted(m.episodes):
            entry = m.episodes[i]
            listed.add(entry["file"])
            problem = m.problem(i, hash_check=verify)
            if problem is None:
                self.files.append(folder / entry["file"])
                self.steps.append(int(entry["steps"]))
            else:
                self.problems.append(problem)
        for f in sorted(folder.glob("*.mcap")):
            if f.name not in listed:
                self.problems.append(f"{f}: not listed in {m.path} (unfinished or foreign)")

    def _from_files(self, paths: list[Path]) -> None:
        for p in paths:
            try:
                meta = read_metadata(p)
            except EpisodeFormatError as e:
                self.problems.append(str(e))
                continue
            version = meta.get("format_version")
            if version != FORMAT_VERSION:
                self.problems.append(
                    f"{p}: format_version {version!r}, but this primal2 reads version "
                    f"{FORMAT_VERSION}"
                )
                continue
            if not isinstance(meta.get("steps"), int):
                self.problems.append(f"{p}: no step count in its metadata (unfinished?)")
                continue
            self.files.append(p)
            self.steps.append(int(meta["steps"]))

    def __len__(self) -> int:
        return len(self.files)

    def episode(self, i: int) -> Episode:
        """Episode ``i`` as stored: world, per-step positions, goals, actions."""
        return read_episode(self.files[i])

    def states(self, i: int) -> EpisodeStates:
        """Episode ``i`` with its full state at every step."""
        return EpisodeStates(self.episode(i))

    def __iter__(self) -> Iterator[EpisodeStates]:
        for i in range(len(self)):
            yield self.states(i)


# ----------------------------------------------------------------------------------- rendering
@dataclass
class AgentSteps:
    """The samples of the active agents of one recorded state. ``n`` active agents.

    Attributes:
        maps: ``(n, C, F, F)`` float32 observations.
        goal_vector: ``(n, 3)`` float32.
        valid: ``(n, 5)`` bool valid-action masks.
        action: ``(n,)`` int64 the expert's actions.
        agents: ``(n,)`` int64 agent ids.
    """

    maps: np.ndarray
    goal_vector: np.ndarray
    valid: np.ndarray
    action: np.ndarray
    agents: np.ndarray


class EpisodeRenderer:
    """Observations and valid-action masks of one episode's states.

    Args:
        states: the rebuilt states.
        observation: which channels (default: all PRIMAL2 channels).
        conventions: which conventions the masks apply (default: all).
    """

    def __init__(
        self,
        states: EpisodeStates,
        observation: ObservationConfig | None = None,
        conventions: ConventionsConfig | None = None,
    ):
        self.states = states
        self.observer = Observer(states.grid, observation or ObservationConfig(), states.mode)
        self.conventions = conventions or ConventionsConfig()

    def render(self, t: int) -> AgentSteps:
        """The samples of state ``t`` (``0 <= t < T``: a state the expert acted in)."""
        if not 0 <= t < self.states.num_steps:
            raise IndexError(f"t={t} is outside 0..{self.states.num_steps - 1}")
        grid = self.states.grid
        state = self.states.state(t)
        blocking = blocking_map(grid, state)
        obs = self.observer.observe(state, blocking=blocking)
        valid = valid_actions(grid, state, self.conventions, blocking=blocking)
        agents = np.flatnonzero(state.active)
        return AgentSteps(
            maps=obs.maps[agents],
            goal_vector=obs.goal_vector[agents],
            valid=valid[agents],
            action=self.states.actions[t, agents],
            agents=agents,
        )


def _as_tensors(s: AgentSteps) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    return (
        torch.from_numpy(s.maps),
        torch.from_numpy(s.goal_vector),
        torch.from_numpy(s.valid),
        torch.from_numpy(s.action),
    )


def collate_agent_steps(items: list[tuple]) -> tuple[torch.Tensor, ...]:
    """Concatenate :class:`DemonstrationDataset` items into one batch of ``B`` agent-steps:
    ``maps (B, C, F, F)``, ``goal_vector (B, 3)``, ``valid (B, 5)``, ``action (B,)``."""
    return tuple(torch.cat([it[k] for it in items]) for k in range(4))


# ----------------------------------------------------------------------------------- torch
class DemonstrationDataset(Dataset):
    """Map-style: item ``k`` is recorded state ``index[k] = (episode, t)``, as the tuple
    ``(maps (n, C, F, F), goal_vector (n, 3), valid (n, 5) bool, action (n,) int64)`` of its ``n``
    active agents. Use ``DataLoader(ds, batch_size=..., collate_fn=collate_agent_steps)``.

    Args:
        source: what :class:`DatasetReader` accepts, or a reader.
        observation, conventions: the configs to render with.
        strict: see :class:`DatasetReader`.
        cache_episodes: rebuilt episodes kept in memory (per DataLoader worker). A miss reads
            and rebuilds a whole episode, so fully random sampling wants this as large as the
            dataset (a 64-step, 8-agent episode of the training worlds holds about 3 MB, mostly
            its grid's move tables and distance fields); otherwise prefer
            :class:`AgentStepDataset` with its shuffle buffer.

    Attributes:
        reader: the episode files.
        index: ``(K, 2)`` int64 ``(episode, t)`` of every item.
    """

    def __init__(
        self,
        source: str | Path | Sequence[str | Path] | DatasetReader,
        observation: ObservationConfig | None = None,
        conventions: ConventionsConfig | None = None,
        strict: bool = False,
        cache_episodes: int = 8,
    ):
        self.reader = source if isinstance(source, DatasetReader) else DatasetReader(source, strict)
        self.observation = observation
        self.conventions = conventions
        self.cache_episodes = max(1, int(cache_episodes))
        steps = np.asarray(self.reader.steps, dtype=np.int64)
        ep = np.repeat(np.arange(steps.size), steps)
        t = np.arange(ep.size) - np.repeat(np.cumsum(steps) - steps, steps)
        self.index = np.stack([ep, t], axis=1)
        self._cache: OrderedDict[int, EpisodeRenderer] = OrderedDict()

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def renderer(self, episode: int) -> EpisodeRenderer:
        """The (cached) renderer of one episode."""
        r = self._cache.get(episode)
        if r is None:
            states = self.reader.states(episode)
            if states.num_steps != self.reader.steps[episode]:
                raise DatasetError(
                    f"{self.reader.files[episode]}: {states.num_steps} steps, but its listing "
                    f"says {self.reader.steps[episode]}"
                )
            r = EpisodeRenderer(states, self.observation, self.conventions)
            self._cache[episode] = r
            while len(self._cache) > self.cache_episodes:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(episode)
        return r

    def __getitem__(self, k: int) -> tuple[torch.Tensor, ...]:
        e, t = self.index[k]
        return _as_tensors(self.renderer(int(e)).render(int(t)))

    def __getstate__(self) -> dict:
        # DataLoader workers start with an empty cache instead of pickling rebuilt episodes.
        return {**self.__dict__, "_cache": OrderedDict()}


class AgentStepDataset(IterableDataset):
    """Iterable: single agent-steps ``(maps (C, F, F), goal_vector (3,), valid (5,), action)``,
    episode by episode; DataLoader workers share the episodes out. The default collate stacks
    them into batches.

    Args:
        source: what :class:`DatasetReader` accepts, or a reader.
        observation, conventions: the configs to render with.
        shuffle: visit episodes in a random order, and draw samples from a shuffle buffer.
        shuffle_buffer: agent-steps held for shuffling.
        seed: base seed of the shuffling; :meth:`set_epoch` varies it per epoch.
        strict: see :class:`DatasetReader`.
    """

    def __init__(
        self,
        source: str | Path | Sequence[str | Path] | DatasetReader,
        observation: ObservationConfig | None = None,
        conventions: ConventionsConfig | None = None,
        shuffle: bool = False,
        shuffle_buffer: int = 4096,
        seed: int = 0,
        strict: bool = False,
    ):
        self.reader = source if isinstance(source, DatasetReader) else DatasetReader(source, strict)
        self.observation = observation
        self.conventions = conventions
        self.shuffle = shuffle
        self.shuffle_buffer = max(1, int(shuffle_buffer))
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _episodes(self) -> np.ndarray:
        info = get_worker_info()
        order = np.arange(len(self.reader))
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(order)
        if info is not None:
            order = order[info.id :: info.num_workers]
        return order

    def _unshuffled(self) -> Iterator[tuple]:
        for e in self._episodes():
            r = EpisodeRenderer(self.reader.states(int(e)), self.observation, self.conventions)
            for t in range(r.states.num_steps):
                maps, gv, valid, action = _as_tensors(r.render(t))
                for i in range(action.shape[0]):
                    yield maps[i], gv[i], valid[i], action[i]

    def __iter__(self) -> Iterator[tuple]:
        if not self.shuffle:
            yield from self._unshuffled()
            return
        info = get_worker_info()
        rng = np.random.default_rng([self.seed, self.epoch, 0 if info is None else info.id + 1])
        buf: list[tuple] = []
        for sample in self._unshuffled():
            if len(buf) < self.shuffle_buffer:
                buf.append(sample)
                continue
            j = int(rng.integers(len(buf)))
            yield buf[j]
            buf[j] = sample
        rng.shuffle(buf)
        yield from buf


def _worker_init(_worker_id: int) -> None:
    # One CPU per loader worker: its compiled parallel kernels run on one thread.
    import numba

    numba.set_num_threads(1)


def make_loader(
    dataset: DemonstrationDataset | AgentStepDataset,
    batch_size: int,
    num_workers: int = 0,
    shuffle: bool = False,
    **kwargs: Any,
) -> DataLoader:
    """A DataLoader of agent-step batches ``(maps, goal_vector, valid, action)`` for either dataset.

    For a :class:`DemonstrationDataset`, ``batch_size`` counts recorded states (each holds all
    its active agents) and ``shuffle`` shuffles them; an :class:`AgentStepDataset` shuffles
    itself (its ``shuffle`` argument). Workers are started by a fork server, not forked from this
    process: the compiled parallel kernels use GNU OpenMP, which does not survive a fork once it
    has run. Each worker runs those kernels on one thread.
    """
    if isinstance(dataset, DemonstrationDataset):
        kwargs.setdefault("collate_fn", collate_agent_steps)
        kwargs["shuffle"] = shuffle
    if num_workers > 0:
        kwargs.setdefault("multiprocessing_context", "forkserver")
        kwargs.setdefault("worker_init_fn", _worker_init)
    return DataLoader(dataset, batch_size=batch_size, num_workers=num_workers, **kwargs)


def read_states(path: str | Path) -> EpisodeStates:
    """One episode file's full states (a shortcut for :class:`EpisodeStates` of
    :func:`read_episode`)."""
    return EpisodeStates(read_episode(path))


__all__ = [
    "AgentStepDataset",
    "AgentSteps",
    "DatasetReader",
    "DemonstrationDataset",
    "EpisodeRenderer",
    "collate_agent_steps",
    "make_loader",
    "read_states",
]
