"""Where the network runs: ``learner.device`` and ``planner.device`` resolved to a torch device.

``auto`` is the first CUDA device where torch sees one, else the CPU; ``cuda`` and ``cuda:N``
must exist on this machine. The syntax of the keys is checked when the config loads
(:func:`primal2.policy.config.check_device`); whether the device exists is checked here, when a
learner or planner starts, with a :class:`ConfigError` that names the key.

A Ray worker that holds no GPU sees none (Ray hides the devices from it), so ``auto`` is the CPU
on rollout workers.
"""

from __future__ import annotations

import torch

from primal2.errors import ConfigError
from primal2.policy.config import check_device


def resolve_device(value: str, key: str) -> torch.device:
    """The torch device of ``value`` (``auto | cpu | cuda | cuda:N``) on this machine.

    Raises:
        ConfigError: ``value`` is malformed, or names a CUDA device this machine does not have
            (the message names ``key``).
    """
    check_device(key, value)
    if value == "cpu":
        return torch.device("cpu")
    available = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if value == "auto":
        return torch.device("cuda", 0) if available else torch.device("cpu")
    if not available:
        raise ConfigError(
            f"{key}={value}: torch sees no CUDA device on this machine (use {key}=cpu or auto)"
        )
    index = int(value.partition(":")[2] or 0)
    if index >= available:
        raise ConfigError(
            f"{key}={value}: this machine has {available} CUDA device(s), "
            f"cuda:0 to cuda:{available - 1}"
        )
    return torch.device("cuda", index)
