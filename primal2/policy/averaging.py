"""Weight averaging of checkpoints: one network whose every parameter is the weighted mean of
that parameter in several checkpoints of one shape (``task=average``).

Networks fine-tuned from a common ancestor lie in one basin of the loss, where the mean of their
weights is itself a working network and often better than each of them: a "model soup"
(Wortsman et al., ICML 2022), which costs no training. The shipped ``lifelong`` model is such a
mean (``primal2/models/README.md``). Averaging networks trained from different initialisations
gives noise, and nothing here can tell; evaluate the result.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from primal2.errors import CheckpointError, ConfigError
from primal2.policy.checkpoint import Checkpoint, load_checkpoint, save_checkpoint


def mixing_weights(weights: Sequence[float] | None, count: int) -> np.ndarray:
    """``(count,)`` float64 weights summing to 1: ``weights`` normalised, or equal ones when
    None or empty.

    Raises:
        ConfigError: a count mismatch, a negative or non-finite weight, or all zero (naming
            ``task.weights``).
    """
    if not weights:
        return np.full(count, 1.0 / count)
    w = np.asarray(list(weights), dtype=np.float64)
    if w.shape != (count,):
        raise ConfigError(f"task.weights has {w.size} entries for {count} checkpoints")
    if not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
        raise ConfigError(
            f"task.weights={w.tolist()}: the weights must be >= 0, finite and not all zero"
        )
    return w / w.sum()


def average_state(checkpoints: Sequence[Checkpoint], weights: np.ndarray) -> dict:
    """The weighted mean of the checkpoints' network states.

    Args:
        checkpoints: at least one, all of the first one's observation and policy widths.
        weights: ``(len(checkpoints),)`` weights summing to 1 (:func:`mixing_weights`).

    Returns:
        A ``state_dict`` of float32 tensors, keyed as the first checkpoint's.

    Raises:
        CheckpointError: a checkpoint of another shape; the message names its file and the
            first key that differs.
    """
    first = checkpoints[0]
    for ck in checkpoints[1:]:
        ck.check(first.observation, first.policy)
        if set(ck.net_state) != set(first.net_state):
            other = sorted(set(ck.net_state) ^ set(first.net_state))[0]
            raise CheckpointError(f"{ck.path}: tensor {other!r} is in one checkpoint only")
    out = {}
    for key, ref in first.net_state.items():
        total = torch.zeros(ref.shape, dtype=torch.float64)
        for ck, w in zip(checkpoints, weights, strict=True):
            t = ck.net_state[key]
            if t.shape != ref.shape:
                raise CheckpointError(
                    f"{ck.path}: {key} has shape {tuple(t.shape)}, {first.path} {tuple(ref.shape)}"
                )
            total += float(w) * t.double()
        out[key] = total.to(torch.float32)
    return out


def write_average(
    sources: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    weights: Sequence[float] | None = None,
    extra: dict | None = None,
) -> tuple[Path, list[dict]]:
    """Average the checkpoints ``sources`` (paths, or shipped models' names) into ``out``.

    The result keeps the first source's config and episode count, holds no optimizer state (it
    is a new network; fine-tuning it starts a fresh optimizer) and lists its sources in
    ``extra["averaged_from"]``, beside ``extra``. Returns the file written and that list
    (``checkpoint``, ``weight`` and ``episode`` of each source).

    Raises:
        ConfigError: no source, bad weights, or ``out`` that already exists (nothing is
            overwritten).
        CheckpointError: an unreadable source or one of another shape.
    """
    from primal2.models import resolve_checkpoint

    if not sources:
        raise ConfigError("task.checkpoints is empty: name at least one checkpoint to average")
    out = Path(out)
    if out.exists():
        raise ConfigError(f"{out}: already exists; task.out must name a new file")
    w = mixing_weights(weights, len(sources))
    checkpoints = [load_checkpoint(resolve_checkpoint(str(s))) for s in sources]
    state = average_state(checkpoints, w)
    net = checkpoints[0].build_net()
    net.load_state_dict(state)
    provenance = [
        {"checkpoint": str(s), "weight": float(x), "episode": ck.episode}
        for s, x, ck in zip(sources, w, checkpoints, strict=True)
    ]
    path = save_checkpoint(
        out,
        net,
        None,
        checkpoints[0].episode,
        checkpoints[0].config,
        {**(extra or {}), "averaged_from": provenance},
    )
    return path, provenance
