"""Episode files: one MCAP format for expert demonstrations and for every rollout.

Layout (see ``docs/episode-format.md``):

- metadata record ``primal2.episode``: ``format_version``, ``planner``, ``mode``, ``map``,
  ``num_agents``, ``seed``, the generator parameters where generated, and on completion ``steps``
  and ``complete``; values are strings (MCAP metadata is a string map), numbers and booleans are
  JSON-encoded;
- topic ``/world``: one message ``{"height", "width", "obstacles": [H strings, '.' free, '@'
  blocked]}``;
- topic ``/step``: one message per timestep t = 0..T, the state AFTER the joint move of step t:
  ``{"t", "positions", "goals", "active", "actions", "reached"}``; t = 0 is the initial state with
  empty ``actions``.

Messages are JSON with a JSON Schema, in zstd-compressed chunks, so generic MCAP tools and
``rerun mcap convert`` read them. Observations are not stored: they are rendered from states.

A file is written to ``NAME.mcap.tmp`` and renamed when finished, so a crash never leaves a
half-written file under the final name; Ctrl-C finishes the file with the steps so far.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from zstandard import ZstdError

from primal2.errors import EpisodeFormatError
from primal2.world.grid import Grid

if TYPE_CHECKING:
    from primal2.env.environment import Environment
    from primal2.planners.base import Planner
    from primal2.planners.episode import EpisodeResult
    from primal2.progress import Progress

FORMAT_VERSION = 1
#: What a damaged file raises inside the MCAP reader: bad records, CRCs and compressed chunks, and
#: MemoryError when a damaged length field asks the file reader for an impossible buffer, and
#: OverflowError when it asks for one larger than an index can address.
_READ_ERRORS = (
    McapError,
    ValueError,
    OSError,
    EOFError,
    KeyError,
    ZstdError,
    struct.error,
    MemoryError,
    OverflowError,
)
METADATA_NAME = "primal2.episode"

WORLD_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "primal2.World",
    "type": "object",
    "properties": {
        "height": {"type": "integer", "minimum": 1},
        "width": {"type": "integer", "minimum": 1},
        "obstacles": {"type": "array", "items": {"type": "string", "pattern": "^[.@]*$"}},
    },
    "required": ["height", "width", "obstacles"],
}

_CELL = {"type": "array", "items": {"type": "integer"}, "minItems": 2, "maxItems": 2}
STEP_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "primal2.Step",
    "type": "object",
    "properties": {
        "t": {"type": "integer", "minimum": 0},
        "positions": {"type": "array", "items": _CELL},
        "goals": {"type": "array", "items": _CELL},
        "active": {"type": "array", "items": {"type": "boolean"}},
        "actions": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 4}},
        "reached": {"type": "array", "items": {"type": "integer", "minimum": 0}},
    },
    "required": ["t", "positions", "goals", "active", "actions", "reached"],
}


def _encode_meta(meta: dict) -> dict[str, str]:
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in meta.items()}


def _decode_meta(meta: dict[str, str]) -> dict:
    out = {}
    for k, v in meta.items():
        try:
            out[k] = json.loads(v)
        except (json.JSONDecodeError, TypeError):
            out[k] = v
    return out


class EpisodeWriter:
    """Writes one episode file.

    Use as a context manager; :meth:`close` (also on an exception or Ctrl-C) finishes the file and
    moves it to its final name.

    Args:
        path: the final path (``.mcap``).
        grid: the world.
        meta: metadata fields (``planner``, ``mode``, ``map``, ``num_agents``, ``seed``, ...).
    """

    def __init__(self, path: str | Path, grid: Grid, meta: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.meta = {"format_version": FORMAT_VERSION, **meta}
        self._file = open(self.tmp, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="primal2")
        ws = self._writer.register_schema(
            "primal2.World", SchemaEncoding.JSONSchema, json.dumps(WORLD_SCHEMA).encode()
        )
        ss = self._writer.register_schema(
            "primal2.Step", SchemaEncoding.JSONSchema, json.dumps(STEP_SCHEMA).encode()
        )
        self._world_ch = self._writer.register_channel("/world", MessageEncoding.JSON, ws)
        self._step_ch = self._writer.register_channel("/step", MessageEncoding.JSON, ss)
        world = {"height": grid.height, "width": grid.width, "obstacles": grid.to_strings()}
        self._writer.add_message(self._world_ch, 0, json.dumps(world).encode(), 0)
        self.steps = 0
        self._closed = False

    def write_step(
        self,
        t: int,
        positions: np.ndarray,
        goals: np.ndarray,
        active: np.ndarray,
        actions: np.ndarray | None,
        reached: np.ndarray,
    ) -> None:
        """Append the state after the joint move of step ``t`` (``actions`` None at t = 0)."""
        msg = {
            "t": int(t),
            "positions": np.asarray(positions).tolist(),
            "goals": np.asarray(goals).tolist(),
            "active": np.asarray(active, dtype=bool).tolist(),
            "actions": [] if actions is None else np.asarray(actions).astype(int).tolist(),
            "reached": np.flatnonzero(reached).tolist(),
        }
        stamp = int(t) * 1_000_000  # one millisecond per step on the log timeline
        self._writer.add_message(
            self._step_ch, stamp, json.dumps(msg, separators=(",", ":")).encode(), stamp
        )
        self.steps = int(t)

    def close(self, complete: bool = True, extra: dict | None = None) -> Path:
        """Write the metadata, finish the file and move it to its final name."""
        if self._closed:
            return self.path
        self._closed = True
        meta = {**self.meta, **(extra or {}), "steps": self.steps, "complete": bool(complete)}
        self._writer.add_metadata(METADATA_NAME, _encode_meta(meta))
        self._writer.finish()
        self._file.close()
        os.replace(self.tmp, self.path)
        return self.path

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(complete=exc_type is None)


def write_rollout(
    path: str | Path,
    env: Environment,
    planner: Planner,
    meta: dict,
    track_valid: bool = False,
    progress: Progress | None = None,
) -> EpisodeResult:
    """Run one episode of ``planner`` (:func:`primal2.planners.episode.run_episode`, which
    advances ``progress`` by a step per step) and write it.

    The metadata gets, besides ``meta``, the planning time of every step (``step_seconds``) and
    ``timed_out`` / ``failed``. An interrupted run (Ctrl-C) is finished with ``complete: false``
    and its result has ``interrupted`` set.
    """
    from primal2.planners.episode import run_episode

    writer = EpisodeWriter(path, env.grid, meta)

    def on_step(e: Environment, actions: np.ndarray | None, reached: np.ndarray) -> None:
        s = e.state
        writer.write_step(s.t, s.positions, s.goals, s.active, actions, reached)

    try:
        result = run_episode(
            env, planner, on_step=on_step, track_valid=track_valid, progress=progress
        )
    except BaseException:
        writer.close(complete=False)
        raise
    writer.close(
        complete=not result.interrupted,
        extra={
            "step_seconds": [round(s, 6) for s in result.step_seconds],
            "timed_out": result.timed_out,
            "failed": result.failed,
        },
    )
    return result


@dataclass
class Episode:
    """An episode read back from a file. ``T`` steps, ``N`` agents.

    Attributes:
        meta: the metadata record.
        grid: the world.
        positions, goals: ``(T + 1, N, 2)`` int64.
        active: ``(T + 1, N)`` bool.
        actions: ``(T, N)`` int64, the joint move that led to state ``t + 1``.
        reached: ``(T + 1, N)`` bool, agents that reached their goal at ``t``.
    """

    meta: dict
    grid: Grid
    positions: np.ndarray
    goals: np.ndarray
    active: np.ndarray
    actions: np.ndarray
    reached: np.ndarray
    path: Path | None = None
    extra: dict = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def num_agents(self) -> int:
        return int(self.positions.shape[1])


class _JsonDecoderFactory(DecoderFactory):
    def decoder_for(self, message_encoding: str, schema):
        if message_encoding == MessageEncoding.JSON:
            return lambda data: json.loads(data)
        return None


def read_metadata(path: str | Path) -> dict:
    """The ``primal2.episode`` metadata of a file, raising :class:`EpisodeFormatError` if absent."""
    path = Path(path)
    if not path.exists():
        raise EpisodeFormatError(f"{path}: no such episode file")
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for rec in reader.iter_metadata():
                if rec.name == METADATA_NAME:
                    return _decode_meta(dict(rec.metadata))
    except _READ_ERRORS as e:
        raise EpisodeFormatError(
            f"{path}: not a readable MCAP file ({type(e).__name__}: {e})"
        ) from None
    raise EpisodeFormatError(f"{path}: no '{METADATA_NAME}' metadata (not a primal2 episode?)")


def _cells(path: Path, steps: list[dict], key: str) -> np.ndarray:
    """``(T + 1, N, 2)`` int64: every step's ``key`` list of ``[row, col]`` cells."""
    cells = np.array([m[key] for m in steps], dtype=np.int64)
    if cells.size == 0:  # no agents: np.array gives (T + 1, 0)
        cells = cells.reshape(len(steps), 0, 2)
    if cells.ndim != 3 or cells.shape[2] != 2:
        raise EpisodeFormatError(f"{path}: /step {key} are not one [row, col] pair per agent")
    return cells


def _check_moves(
    path: Path,
    grid: Grid,
    positions: np.ndarray,
    goals: np.ndarray,
    active: np.ndarray,
    actions: np.ndarray,
) -> None:
    """Raise :class:`EpisodeFormatError` at the first step where an agent stands, or an active
    agent's goal lies, off the grid or in a wall, or an action is not one of 0..4.

    ``positions``, ``goals``: ``(T + 1, N, 2)``; ``active``: ``(T + 1, N)``; ``actions``:
    ``(T, N)``. Vanished one-shot agents keep their last cell and goal, so only the goals of
    inactive agents go unchecked.
    """
    bad = np.stack([~grid.is_free(positions), ~grid.is_free(goals) & active], axis=-1)
    if bad.any():
        t, a, k = np.argwhere(bad)[0]  # the first step, then agent, position before goal
        what, (r, c) = ("position", positions[t, a]) if k == 0 else ("goal", goals[t, a])
        where = "off the grid" if not grid.in_bounds(np.array([r, c])) else "in a wall"
        raise EpisodeFormatError(
            f"{path}: step {t}: agent {a}'s {what} (row={r}, col={c}) is {where} of the "
            f"{grid.height} x {grid.width} world"
        )
    wrong = np.argwhere((actions < 0) | (actions > 4))
    if wrong.size:
        t, a = wrong[0]
        raise EpisodeFormatError(
            f"{path}: step {t + 1}: agent {a}'s action {actions[t, a]} is not one of 0..4"
        )


def read_episode(path: str | Path) -> Episode:
    """Read an episode file written by :class:`EpisodeWriter`.

    Raises:
        EpisodeFormatError: a missing, truncated or corrupt file, another format version,
            messages that disagree with the format, or an agent off the grid or in a wall,
            naming the file (and the step).
    """
    path = Path(path)
    meta = read_metadata(path)
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise EpisodeFormatError(
            f"{path}: format_version {version!r}, but this primal2 reads version {FORMAT_VERSION}"
        )
    world = None
    steps: list[dict] = []
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[_JsonDecoderFactory()])
            for _schema, channel, _message, decoded in reader.iter_decoded_messages(
                topics=["/world", "/step"]
            ):
                if channel.topic == "/world":
                    world = decoded
                else:
                    steps.append(decoded)
    except _READ_ERRORS as e:
        raise EpisodeFormatError(
            f"{path}: corrupt or truncated ({type(e).__name__}: {e})"
        ) from None
    if world is None:
        raise EpisodeFormatError(f"{path}: no /world message")
    if not steps:
        raise EpisodeFormatError(f"{path}: no /step messages")
    try:
        grid = Grid.from_strings(world["obstacles"], name=str(meta.get("map", "grid")))
        steps.sort(key=lambda m: m["t"])
        ts = [m["t"] for m in steps]
        if ts != list(range(len(ts))):
            raise EpisodeFormatError(f"{path}: /step times are not 0..T (got {ts[:5]}...)")
        positions = _cells(path, steps, "positions")
        goals = _cells(path, steps, "goals")
        active = np.array([m["active"] for m in steps], dtype=bool)
        n = positions.shape[1]
        if goals.shape != positions.shape or active.shape != positions.shape[:2]:
            raise EpisodeFormatError(
                f"{path}: /step positions, goals and active disagree on the number of agents"
            )
        actions = np.array([m["actions"] for m in steps[1:]], dtype=np.int64).reshape(-1, n)
        reached = np.zeros(active.shape, dtype=bool)
        for t, m in enumerate(steps):
            ids = np.asarray(m["reached"], dtype=np.int64)
            if (ids < 0).any():  # a negative id would silently mark an agent from the end
                raise EpisodeFormatError(f"{path}: step {t}: negative agent id in 'reached'")
            reached[t, ids] = True
    except EpisodeFormatError:
        raise
    except (KeyError, ValueError, IndexError, TypeError, OverflowError) as e:
        raise EpisodeFormatError(
            f"{path}: messages do not match the episode format ({e})"
        ) from None
    if (grid.height, grid.width) != (world.get("height"), world.get("width")):
        raise EpisodeFormatError(f"{path}: /world size disagrees with its obstacle rows")
    _check_moves(path, grid, positions, goals, active, actions)
    return Episode(
        meta=meta,
        grid=grid,
        positions=positions,
        goals=goals,
        active=active,
        actions=actions,
        reached=reached,
        path=path,
    )
